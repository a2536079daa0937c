"""Estimators: KF against the Riccati fixed point and its own covariance (NEES); EKF and UKF
equal the KF on a linear-Gaussian model; filters in the closed loop."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.linalg import solve_discrete_are

from cbfkit_mj import estimators, integration, sensors
from cbfkit_mj import simulator as sim
from cbfkit_mj.systems import models, unicycle

DT = 0.05
A = np.array([[0.0, 1.0], [-2.0, -0.5]])
B = np.array([[0.0], [1.0]])
C = np.array([[1.0, 0.0]])
Q = np.diag([0.01, 0.04])  # intensity: per-step covariance Q dt
R = np.array([[0.09]])
G = np.linalg.cholesky(Q)  # diffusion with G G^T = Q


def _linear_dynamics(x):
    return jnp.asarray(A, x.dtype) @ x, jnp.asarray(B, x.dtype)


def _data(steps=200, seed=0):
    """A noisy trajectory of the linear model: measurements y (T, 1), inputs u (T, 1)."""
    rng = np.random.default_rng(seed)
    x = np.array([1.0, 0.0])
    ys, us = [], []
    for k in range(steps):
        u = np.array([np.sin(0.1 * k)])
        x = x + DT * (A @ x + B @ u) + G @ rng.standard_normal(2) * np.sqrt(DT)
        ys.append(C @ x + np.sqrt(R[0, 0]) * rng.standard_normal(1))
        us.append(u)
    return np.array(ys), np.array(us)


def _run_filter(est, ys, us, z0, c0):
    def body(carry, yu):
        z, c = est(0.0, yu[0], carry[0], yu[1], carry[1])
        return (z, c), (z, c)

    return jax.lax.scan(
        body, (jnp.asarray(z0), jnp.asarray(c0)), (jnp.asarray(ys), jnp.asarray(us))
    )[1]


def test_naive_returns_measurement():
    y, c = estimators.naive(0.0, jnp.ones(3), jnp.zeros(3), jnp.zeros(1), jnp.eye(3))
    np.testing.assert_array_equal(y, np.ones(3))
    np.testing.assert_array_equal(c, np.eye(3))


def test_kalman_covariance_reaches_riccati_fixed_point():
    with jax.enable_x64(True):
        kf = estimators.kalman_filter(A, B, C, Q, R, DT)
        ys, us = _data(400)
        _, cs = _run_filter(kf, ys, us, np.zeros(2), np.eye(2))
    F = np.eye(2) + A * DT
    P = solve_discrete_are(F.T, C.T, Q * DT, R)  # steady prior covariance
    post = P - P @ C.T @ np.linalg.solve(C @ P @ C.T + R, C @ P)
    np.testing.assert_allclose(cs[-1], post, rtol=1e-6, atol=1e-12)


@pytest.mark.parametrize("which", ["ekf", "ukf"])
def test_ekf_and_ukf_equal_kalman_on_linear_model(which):
    with jax.enable_x64(True):
        kf = estimators.kalman_filter(A, B, C, Q, R, DT)
        if which == "ekf":
            other = estimators.extended_kalman_filter(_linear_dynamics, DT, Q, R, measurement=C)
        else:
            other = estimators.unscented_kalman_filter(
                _linear_dynamics, DT, Q, R, measurement=lambda x: jnp.asarray(C) @ x
            )
        ys, us = _data(150, seed=1)
        z0, c0 = np.array([0.5, -0.2]), np.diag([0.3, 0.2])
        zk, ck = _run_filter(kf, ys, us, z0, c0)
        zo, co = _run_filter(other, ys, us, z0, c0)
    np.testing.assert_allclose(zo, zk, rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(co, ck, rtol=1e-9, atol=1e-12)


def test_ukf_equals_kalman_with_singular_start_and_other_alpha():
    """c0 = 0 (exact start, as the simulator's default) and alpha = 0.5 still equal the KF."""
    with jax.enable_x64(True):
        kf = estimators.kalman_filter(A, B, C, Q, R, DT)
        ukf = estimators.unscented_kalman_filter(
            _linear_dynamics, DT, Q, R, measurement=C, alpha=0.5, kappa=1.0
        )
        ys, us = _data(50, seed=2)
        zk, ck = _run_filter(kf, ys, us, np.zeros(2), np.zeros((2, 2)))
        zu, cu = _run_filter(ukf, ys, us, np.zeros(2), np.zeros((2, 2)))
    np.testing.assert_allclose(zu, zk, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(cu, ck, rtol=1e-8, atol=1e-12)


def _lin_ctrl(t, x):
    return jnp.sin(0.1 * t / DT)[None].astype(x.dtype), {}


def test_kalman_filter_in_loop_is_consistent_nees():
    """In the simulator (linear sensor + SDE perturbation) the KF's covariance matches its
    actual error: the mean normalised estimation error squared is 2 (the state size)."""
    b, steps = 400, 100
    model = models.sde(_linear_dynamics, G)
    kf = estimators.kalman_filter(A, B, C, Q, R, DT)
    x0s = np.tile([1.0, 0.0], (b, 1))
    x, u, z, p, *_ = sim.monte_carlo(
        x0s,
        DT,
        steps,
        _linear_dynamics,
        integration.forward_euler,
        _lin_ctrl,
        sensors.linear(C),
        kf,
        perturbation=model.perturbation(DT),
        sigma=R,
        key=jax.random.PRNGKey(7),
    )
    # z[:, k] estimates the state at the start of step k, i.e. x[:, k - 1]
    err = x[:, -2, :] - z[:, -1, :]
    pinv = np.linalg.inv(p[0, -1])
    nees = np.einsum("bi,ij,bj->b", err, pinv, err)
    # chi^2_2 mean 2, sd 2 / sqrt(b): 5 sigma bound
    assert abs(nees.mean() - 2.0) < 5 * 2.0 / np.sqrt(b), nees.mean()
    # and the filter beats the raw measurement of x1
    assert np.sqrt(np.mean(err[:, 0] ** 2)) < 0.8 * np.sqrt(R[0, 0])


def test_ekf_tracks_partially_observed_unicycle():
    """Position-only noisy measurements of the dynamic unicycle: the EKF recovers speed and
    heading, and its position error is below the sensor's."""
    dyn = unicycle.dynamic_unicycle()
    ctrl = unicycle.dynamic_goal_controller(kp=1.0, xg=3.0, yg=2.0)
    c_mat = np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0]])
    r = np.eye(2) * 0.05**2
    dt = 0.02
    q = np.diag([1e-4, 1e-4, 1e-2, 1e-2])
    ekf = estimators.extended_kalman_filter(dyn, dt, q, r, measurement=c_mat)
    ukf = estimators.unscented_kalman_filter(dyn, dt, q, r, measurement=c_mat)
    x0 = np.array([0.0, 0.0, 0.5, 0.3])
    for est in (ekf, ukf):
        x, u, z, p, *_ = sim.execute(
            x0,
            dt,
            300,
            dyn,
            integration.forward_euler,
            ctrl,
            sensors.linear(c_mat, r),
            est,
            key=jax.random.PRNGKey(4),
            c0=np.diag([0.01, 0.01, 0.1, 0.1]),
        )
        err = x[100:-1] - z[101:]
        assert np.sqrt(np.mean(err[:, :2] ** 2)) < 0.05
        assert np.sqrt(np.mean(err[:, 2] ** 2)) < 0.1  # speed [m/s], never measured
        assert np.sqrt(np.mean(err[:, 3] ** 2)) < 0.1  # heading [rad], never measured
        assert np.all(np.linalg.eigvalsh(p[-1]) > 0)


def test_filter_argument_errors():
    with pytest.raises(ValueError, match="Q"):
        estimators.kalman_filter(A, B, C, np.eye(3), R, DT)
    with pytest.raises(ValueError, match="dt"):
        estimators.extended_kalman_filter(_linear_dynamics, 0.0, Q, R)
    with pytest.raises(ValueError, match="dynamics"):
        estimators.unscented_kalman_filter(None, DT, Q, R)
    # the naive estimator cannot run behind a partial sensor: clear error from the simulator
    with pytest.raises(ValueError, match="estimator must return z of shape"):
        sim.execute(
            np.zeros(2),
            DT,
            5,
            _linear_dynamics,
            integration.forward_euler,
            _lin_ctrl,
            sensors.linear(C),
            estimators.naive,
        )
