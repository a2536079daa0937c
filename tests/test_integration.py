"""Integrators: convergence orders, Euler-Maruyama on Ornstein-Uhlenbeck, perturbations."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.linalg import expm

from cbfkit_mj import estimators, integration, perturbations, sensors
from cbfkit_mj import simulator as sim

A = np.array([[0.0, 1.0], [-4.0, -0.6]])  # lightly damped oscillator
X0 = np.array([1.0, 0.5])
T_END = 2.0


def _error(integrator, dt):
    """Global error at T_END of ``integrator`` on x' = A x (float64)."""
    steps = round(T_END / dt)
    a = jnp.asarray(A)

    def body(x, _):
        return integrator(x, lambda xx: a @ xx, dt), None

    xt = jax.lax.scan(body, jnp.asarray(X0), None, length=steps)[0]
    return float(np.linalg.norm(np.asarray(xt) - expm(A * T_END) @ X0))


def test_rk4_error_falls_16x_when_dt_halves():
    with jax.enable_x64(True):
        e = [_error(integration.runge_kutta_4, dt) for dt in (0.04, 0.02, 0.01)]
    r1, r2 = e[0] / e[1], e[1] / e[2]
    assert 14.0 < r1 < 18.0 and 14.0 < r2 < 18.0, e


def test_euler_error_falls_2x_when_dt_halves():
    with jax.enable_x64(True):
        e = [_error(integration.forward_euler, dt) for dt in (0.004, 0.002, 0.001)]
    r1, r2 = e[0] / e[1], e[1] / e[2]
    assert 1.8 < r1 < 2.2 and 1.8 < r2 < 2.2, e
    with jax.enable_x64(True):  # Euler-Maruyama without noise is Euler
        em = _error(integration.euler_maruyama, 0.002)
    assert em == pytest.approx(e[1], rel=1e-12)


def test_integrators_take_array_or_callable():
    x = jnp.array([1.0, 2.0])
    xdot = jnp.array([0.5, -1.0])
    np.testing.assert_allclose(integration.forward_euler(x, xdot, 0.1), [1.05, 1.9], rtol=1e-6)
    np.testing.assert_allclose(
        integration.forward_euler(x, lambda z: xdot, 0.1), [1.05, 1.9], rtol=1e-6
    )
    # constant field: RK4 is exact
    np.testing.assert_allclose(
        integration.runge_kutta_4(x, lambda z: xdot, 0.1), [1.05, 1.9], rtol=1e-6
    )
    with pytest.raises(TypeError, match="callable"):
        integration.runge_kutta_4(x, xdot, 0.1)
    g = jnp.array([[1.0], [2.0]])
    dw = jnp.array([0.3])
    np.testing.assert_allclose(
        integration.euler_maruyama(x, xdot, 0.1, g, dw), [1.35, 2.5], rtol=1e-6
    )
    np.testing.assert_allclose(
        integration.euler_maruyama(x, xdot, 0.1, lambda z: g, dw), [1.35, 2.5], rtol=1e-6
    )
    with pytest.raises(ValueError, match="dw"):
        integration.euler_maruyama(x, xdot, 0.1, g)


# ----------------------------------------------------------------------------- OU process

THETA, MU, SIG = 2.0, 0.5, 0.4  # dx = THETA (MU - x) dt + SIG dW
STAT_VAR = SIG**2 / (2 * THETA)


def _ou_dynamics(x):
    return THETA * (MU - x), jnp.zeros((1, 1), x.dtype)


def _zero_controller(t, x):
    return jnp.zeros(1, x.dtype), {}


def _ou_diffusion(x):
    return jnp.full((1, 1), SIG, x.dtype)


def _check_moments(samples, mean, var, n_sigma=4.5):
    n = samples.size
    m_hat, v_hat = samples.mean(), samples.var(ddof=1)
    assert abs(m_hat - mean) < n_sigma * np.sqrt(var / n), (m_hat, mean)
    assert abs(v_hat - var) < n_sigma * var * np.sqrt(2.0 / (n - 1)), (v_hat, var)


def test_euler_maruyama_ou_stationary_moments():
    """Start in the stationary law; after 2 time constants mean and variance are unchanged.
    (The scheme's own stationary variance SIG^2 / (THETA (2 - THETA dt)) is within 1 % here,
    far inside the statistical bound.)"""
    b, dt, steps = 4000, 0.005, 400
    x0s = MU + np.sqrt(STAT_VAR) * np.random.default_rng(0).standard_normal((b, 1))
    x, *_ = sim.monte_carlo(
        x0s,
        dt,
        steps,
        _ou_dynamics,
        integration.euler_maruyama,
        _zero_controller,
        sensors.perfect,
        estimators.naive,
        diffusion=_ou_diffusion,
        key=jax.random.PRNGKey(1),
    )
    _check_moments(x[:, -1, 0], MU, STAT_VAR)
    _check_moments(x[:, steps // 2, 0], MU, STAT_VAR)


def test_ou_transient_moments_and_perturbation_route():
    """From x0 = 2: mean MU + (x0 - MU) e^{-THETA t}, variance STAT_VAR (1 - e^{-2 THETA t});
    both the diffusion= route (euler_maruyama) and the perturbations.stochastic route (forward
    Euler) reproduce them."""
    b, dt, steps = 4000, 0.005, 100
    t = steps * dt
    mean = MU + (2.0 - MU) * np.exp(-THETA * t)
    var = STAT_VAR * (1.0 - np.exp(-2 * THETA * t))
    x0s = np.full((b, 1), 2.0)
    xa, *_ = sim.monte_carlo(
        x0s,
        dt,
        steps,
        _ou_dynamics,
        integration.euler_maruyama,
        _zero_controller,
        sensors.perfect,
        estimators.naive,
        diffusion=_ou_diffusion,
        key=jax.random.PRNGKey(2),
    )
    xb, *_ = sim.monte_carlo(
        x0s,
        dt,
        steps,
        _ou_dynamics,
        integration.forward_euler,
        _zero_controller,
        sensors.perfect,
        estimators.naive,
        perturbation=perturbations.stochastic(_ou_diffusion, dt),
        key=jax.random.PRNGKey(3),
    )
    _check_moments(xa[:, -1, 0], mean, var)
    _check_moments(xb[:, -1, 0], mean, var)


# ----------------------------------------------------------------------------- perturbations


def test_perturbations_shapes_and_scales():
    x, u = jnp.zeros(2), jnp.zeros(1)
    f, g = jnp.zeros(2), jnp.zeros((2, 1))
    keys = jax.random.split(jax.random.PRNGKey(0), 20000)
    np.testing.assert_array_equal(perturbations.none(x, u, f, g)(keys[0]), [0.0, 0.0])
    s = jnp.array([[0.3], [0.6]])
    dt = 0.01
    w = np.asarray(jax.vmap(perturbations.stochastic(lambda z: s, dt)(x, u, f, g))(keys))
    # Euler increment dt * w has covariance S S^T dt
    np.testing.assert_allclose(np.cov((dt * w).T), np.asarray(s @ s.T) * dt, rtol=0.05)
    d = np.asarray(jax.vmap(perturbations.bounded_disturbance(np.eye(2), 0.3)(x, u, f, g))(keys))
    assert np.abs(d).max() <= 0.3 + 1e-7
    np.testing.assert_allclose(d.var(0), 0.3**2 / 3.0, rtol=0.05)  # uniform on [-0.3, 0.3]
    with pytest.raises(ValueError, match="w_max"):
        perturbations.bounded_disturbance(np.eye(2), [0.1, 0.1, 0.1])
    with pytest.raises(ValueError, match="dt"):
        perturbations.stochastic(lambda z: s, 0.0)
