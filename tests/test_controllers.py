"""Controllers: the CBF-CLF-QP against closed-form solutions, infeasibility handling, the robust
CBF under worst-case disturbances, the risk-aware CBF's failure bound by Monte Carlo with a
Clopper-Pearson interval, and the nominal laws (proportional unicycle, LQR)."""

from __future__ import annotations

import itertools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg
from scipy import special, stats

from cbfkit_mj import simulator
from cbfkit_mj.certificates import (
    certificate_package,
    circle_obstacle,
    concatenate_certificates,
    exponential_lyapunov,
    goal_distance,
    half_plane,
    linear_class_k,
)
from cbfkit_mj.controllers import (
    failure_bound,
    linearize,
    lqr,
    lqr_gain,
    lqr_unicycle,
    proportional_unicycle,
    risk_aware_cbf_qp_controller,
    risk_margin,
    robust_cbf_qp_controller,
    sup_abs_brownian_tail,
    vanilla_cbf_clf_qp_controller,
)
from cbfkit_mj.controllers.robust import worst_case_margin
from cbfkit_mj.estimators import naive
from cbfkit_mj.integration import forward_euler
from cbfkit_mj.perturbations import stochastic
from cbfkit_mj.qp import INFEASIBLE, SOLVED
from cbfkit_mj.sensors import perfect
from cbfkit_mj.systems import double_integrator_dynamics, dynamic_unicycle
from cbfkit_mj.systems import single_integrator_dynamics as single_integrator

DATA_KEYS = {"u_nom", "h", "v", "status", "slack", "iterations", "residual"}


def _pkg(fn_factory, n, alpha):
    return certificate_package(fn_factory, n)(linear_class_k(alpha))


def _const(u):
    u = jnp.asarray(u)
    return lambda t, x: (u.astype(x.dtype), {})


def _batched(controller, xs):
    return jax.jit(jax.vmap(lambda x: controller(0.0, x)))(xs)


# ---------------------------------------------------------------- vanilla CBF-CLF-QP
def test_cbf_qp_equals_closed_form_projection():
    """One active barrier, box inactive: ``u = u0 + max(0, c - a'u0) / (a'P^-1 a) P^-1 a``."""
    with jax.enable_x64(True):
        center, radius, alpha = np.array([0.5, -0.2]), 0.8, 2.0
        pmat = np.array([[2.0, 0.3], [0.3, 0.5]])
        u0 = np.array([-1.5, 0.7])
        bars = _pkg(lambda: circle_obstacle(center, radius), 2, alpha)
        ctrl = vanilla_cbf_clf_qp_controller(
            jnp.array([50.0, 50.0]), _const(u0), single_integrator(2), bars, p_mat=pmat
        )
        xs = jax.random.uniform(jax.random.key(0), (300, 2), jnp.float64, -3.0, 3.0)
        u, data = _batched(ctrl, xs)
        assert set(data) == DATA_KEYS
        xn = np.asarray(xs)
        d = xn - center
        h = np.sum(d * d, 1) - radius**2
        a = 2 * d  # L_g h (g = I), L_f h = 0
        c = -alpha * h
        pinv_a = np.linalg.solve(pmat, a.T).T
        lam = np.maximum(0.0, c - a @ u0) / np.einsum("bi,bi->b", a, pinv_a)
        want = u0 + lam[:, None] * pinv_a
        np.testing.assert_allclose(u, want, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(data["h"][:, 0], h, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(data["u_nom"], np.broadcast_to(u0, (300, 2)))
        assert np.all(data["status"] == SOLVED) and data["v"].shape == (300, 0)
        assert np.all(data["slack"] == 0.0) and np.all(data["residual"] <= 1e-9)
        assert np.sum(lam > 0) > 30 and np.sum(lam == 0) > 30  # both regimes were exercised


def test_clf_qp_with_slack_equals_closed_form():
    """CLF ``V = |x|^2``, ``gamma = c V``, slack cost ``p/2 delta^2`` (decision ``[u, delta]``):
    active ``lambda = (a'u0 + cV) / (a'a + 1/p)``, ``u = u0 - lambda a``, ``delta = lambda / p``.
    A barrier (disc at ``(3, 0)``) is inactive away from it; near it its row holds exactly and the
    slack relaxes only the CLF."""
    with jax.enable_x64(True):
        cc, pen = 1.5, 4.0
        u0 = np.array([0.8, -0.4])
        lyas = certificate_package(lambda: goal_distance((0.0, 0.0)), 2)(exponential_lyapunov(cc))
        bars = concatenate_certificates(_pkg(lambda: circle_obstacle((3.0, 0.0), 0.5), 2, 1.0))
        ctrl = vanilla_cbf_clf_qp_controller(
            jnp.array([50.0, 50.0]),
            _const(u0),
            single_integrator(2),
            bars,
            lyapunovs=lyas,
            slack_penalty=pen,
        )
        far = jax.random.uniform(jax.random.key(1), (300, 2), jnp.float64, -1.5, 1.5)
        near = jnp.stack([jnp.linspace(3.6, 4.5, 40), jnp.linspace(-0.3, 0.3, 40)], 1)
        u, data = _batched(ctrl, jnp.concatenate([far, near]))
        un, xn = np.asarray(u), np.asarray(jnp.concatenate([far, near]))
        v = np.sum(xn * xn, 1)
        a = 2 * xn
        lam = np.maximum(0.0, (a @ u0 + cc * v) / (np.sum(a * a, 1) + 1.0 / pen))
        free = slice(0, 300)  # barrier h = |x - (3, 0)|^2 - 1/4 >= 1.75 and inactive there
        np.testing.assert_allclose(un[free], u0 - lam[free, None] * a[free], rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(data["slack"][free], lam[free] / pen, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(data["v"][:, 0], v, rtol=1e-12)
        assert np.all(data["status"] == SOLVED)
        d = xn - [3.0, 0.0]
        h = np.sum(d * d, 1) - 0.25
        lgh_u = 2 * np.einsum("bi,bi->b", d, un)
        assert np.all(lgh_u >= -h - 1e-9)  # the barrier row is never relaxed
        assert np.any(np.abs(lgh_u + h[:]) < 1e-9)  # and is active near the disc
        lgv_u = np.einsum("bi,bi->b", a, un)
        assert np.all(lgv_u <= -cc * v + data["slack"] + 1e-9)  # the relaxed CLF row holds
        act = data["slack"] > 1e-6  # where relaxed, it is active: the slack is the least needed
        assert np.sum(act[300:]) > 5
        np.testing.assert_allclose(lgv_u[act], -cc * v[act] + data["slack"][act], atol=1e-9)


def test_infeasible_qp_returns_fallback_and_flag_never_nan():
    """``h = x`` far outside (``x = -3``) needs ``u >= 3`` but ``|u| <= 1``: least violation is
    ``u = 1``; with a CLF present the slack absorbs only the CLF, the barrier stays infeasible."""
    bars = _pkg(lambda: half_plane((1.0,), 0.0, indices=(0,)), 1, 1.0)
    ctrl = vanilla_cbf_clf_qp_controller(
        jnp.array([1.0]), _const([-0.5]), single_integrator(1), bars
    )
    xs = jnp.linspace(-5.0, 2.0, 71)[:, None]
    u, data = _batched(ctrl, xs)
    u, xn = np.asarray(u)[:, 0], np.asarray(xs)[:, 0]
    assert np.all(np.isfinite(u)) and np.all(np.abs(u) <= 1.0 + 1e-6)
    infeasible = xn < -1.0 - 1e-6  # need u >= -x > 1
    assert np.all(data["status"][infeasible] == INFEASIBLE)
    np.testing.assert_allclose(u[infeasible], 1.0, atol=1e-4)
    feasible = xn > -1.0 + 1e-6
    assert np.all(data["status"][feasible] == SOLVED)
    np.testing.assert_allclose(u[feasible], np.maximum(-0.5, -xn[feasible]), atol=1e-5)
    np.testing.assert_allclose(data["residual"][infeasible], -xn[infeasible] - 1.0, atol=1e-4)


def test_non_finite_state_is_flagged_invalid_input_not_solved():
    """A NaN state gives a finite input and the distinct INVALID_INPUT status; finite states in
    the same batch are unaffected."""
    from cbfkit_mj.qp import INVALID_INPUT

    bars = _pkg(lambda: half_plane((1.0,), 0.0, indices=(0,)), 1, 1.0)
    ctrl = vanilla_cbf_clf_qp_controller(
        jnp.array([1.0]), _const([-0.5]), single_integrator(1), bars
    )
    xs = jnp.asarray([[0.5], [float("nan")], [float("inf")], [2.0]])
    u, data = _batched(ctrl, xs)
    u = np.asarray(u)[:, 0]
    assert np.all(np.isfinite(u))
    np.testing.assert_array_equal(
        np.asarray(data["status"]), [SOLVED, INVALID_INPUT, INVALID_INPUT, SOLVED]
    )
    np.testing.assert_allclose(u[[0, 3]], [-0.5, -0.5], atol=1e-6)
    np.testing.assert_allclose(u[[1, 2]], [-0.5, -0.5], atol=1e-6)  # the clipped nominal


def test_auto_solver_uses_qpax_beyond_three_variables():
    """3 inputs + CLF slack = 4 decision variables: ``solver='auto'`` picks qpax; ``'exact'`` is
    refused. The qpax answer matches the closed form of the CLF test."""
    lyas = certificate_package(lambda: goal_distance((0.0, 0.0, 0.0), indices=(0, 1, 2)), 3)(
        exponential_lyapunov(1.0)
    )
    u0 = np.array([0.5, -0.2, 0.3])
    with pytest.raises(ValueError, match="exact"):
        vanilla_cbf_clf_qp_controller(
            jnp.ones(3) * 50, _const(u0), single_integrator(3), None, lyapunovs=lyas, solver="exact"
        )
    ctrl = vanilla_cbf_clf_qp_controller(
        jnp.ones(3) * 50, _const(u0), single_integrator(3), None, lyapunovs=lyas, slack_penalty=2.0
    )
    xs = jax.random.uniform(jax.random.key(2), (64, 3), jnp.float32, -1.0, 1.0)
    u, data = _batched(ctrl, xs)
    xn = np.asarray(xs, dtype=float)
    a, v = 2 * xn, np.sum(xn * xn, 1)
    lam = np.maximum(0.0, (a @ u0 + v) / (np.sum(a * a, 1) + 0.5))
    np.testing.assert_allclose(u, u0 - lam[:, None] * a, atol=2e-3)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"control_limits": [1.0, -1.0]}, "control_limits"),
        ({"control_limits": [1.0, float("nan")]}, "control_limits"),
        ({"p_mat": [[1.0, 0.0], [0.0, -1.0]]}, "p_mat"),
        ({"p_mat": [[1.0, 2.0], [0.0, 1.0]]}, "p_mat"),
        ({"p_mat": np.eye(3)}, "p_mat"),
        ({"barriers": [lambda t, x: x[0]]}, "barriers"),
        ({"solver": "cvxpy"}, "solver"),
        ({"slack_penalty": 0.0}, "slack_penalty"),
        ({"nominal_input": 3.0}, "nominal_input"),
    ],
)
def test_controller_bad_input_raises_value_error(kwargs, field):
    args = {
        "control_limits": [1.0, 1.0],
        "nominal_input": _const([0.0, 0.0]),
        "dynamics_func": single_integrator(2),
        "barriers": None,
        "p_mat": None,
    }
    extra = {k: kwargs[k] for k in ("solver", "slack_penalty") if k in kwargs}
    args.update({k: v for k, v in kwargs.items() if k not in extra})
    with pytest.raises(ValueError, match=field):
        vanilla_cbf_clf_qp_controller(**args, **extra)


def test_controller_checks_dynamics_shapes_at_trace_time():
    ctrl = vanilla_cbf_clf_qp_controller(
        [1.0, 1.0, 1.0], _const([0.0, 0.0, 0.0]), single_integrator(2), None
    )
    with pytest.raises(ValueError, match="dynamics_func"):
        ctrl(0.0, jnp.zeros(2))


# ---------------------------------------------------------------- robust CBF
def _worst_case(w):
    """Adversarial disturbance: a constant ``w`` pushing into the wall."""
    return lambda x, u, f, g: lambda key: jnp.full_like(x, w)


def test_robust_cbf_keeps_safe_under_worst_case_disturbance():
    """``x' = u + w``, ``|w| <= 0.5``, wall ``h = x``, nominal pushing in. Vanilla settles at the
    closed-form ``x* = -w_max / alpha``; the robust row ``u >= -alpha x + |L_M h| w_max`` keeps
    ``x >= 0`` (Euler: ``x_{k+1} >= (1 - alpha dt) x_k``)."""
    alpha, wmax, dt = 2.0, 0.5, 0.01
    bars = _pkg(lambda: half_plane((1.0,), 0.0, indices=(0,)), 1, alpha)
    nominal = _const([-1.0])
    vanilla = vanilla_cbf_clf_qp_controller([3.0], nominal, single_integrator(1), bars)
    robust = robust_cbf_qp_controller(
        [3.0], nominal, single_integrator(1), bars, M=[[1.0]], w_max=wmax
    )
    x0s = jnp.array([[1.0], [0.3], [0.0]])
    common = (dt, 600, single_integrator(1), forward_euler)
    xv, *_ = simulator.monte_carlo(
        x0s, *common, vanilla, perfect, naive, perturbation=_worst_case(-wmax)
    )
    xr, _, _, _, keys, vals = simulator.monte_carlo(
        x0s, *common, robust, perfect, naive, perturbation=_worst_case(-wmax)
    )
    data = dict(zip(keys, vals, strict=True))
    assert xr.min() >= 0.0
    np.testing.assert_allclose(xv[:, -1, 0], -wmax / alpha, atol=1e-3)
    np.testing.assert_allclose(data["margin"], wmax, rtol=1e-6)
    assert np.all(data["status"] == SOLVED)


def test_robust_margin_is_worst_case_over_hypercube():
    """The tightening is ``|grad h M| w_max``, minus the minimum of ``grad h M w`` over the box."""
    with jax.enable_x64(True):
        m_mat = np.array([[1.0, -0.5, 0.0], [0.2, 2.0, -1.0]])
        wmax = np.array([0.3, 0.1, 0.2])
        grad = np.asarray(jax.random.normal(jax.random.key(3), (50, 2), jnp.float64))
        got = worst_case_margin(jnp.asarray(grad), jnp.asarray(m_mat), jnp.asarray(wmax))
        corners = np.array(list(itertools.product((-1, 1), repeat=3))) * wmax
        worst = -np.min(grad @ m_mat @ corners.T, axis=1)
        np.testing.assert_allclose(got, worst, rtol=1e-12)
    bars = _pkg(lambda: half_plane((1.0,), 0.0, indices=(0,)), 1, 1.0)
    with pytest.raises(ValueError, match="w_max"):
        robust_cbf_qp_controller(
            [1.0], _const([0.0]), single_integrator(1), bars, M=[[1.0]], w_max=[-1.0]
        )
    with pytest.raises(ValueError, match="w_max"):
        robust_cbf_qp_controller(
            [1.0], _const([0.0]), single_integrator(1), bars, M=[[1.0]], w_max=[1.0, 2.0]
        )


# ---------------------------------------------------------------- risk-aware CBF
def test_sup_abs_brownian_tail_series():
    """The image series equals the eigenfunction series ``1 - 4/pi sum (-1)^j/(2j+1)
    exp(-(2j+1)^2 pi^2 / (8 c^2))`` and lies between ``2 erfc(c/sqrt2) - P(both)`` and
    ``2 erfc(c/sqrt2)``; risk_margin inverts it."""
    for c in (0.5, 1.0, 1.96, 2.5, 3.5):
        j = np.arange(200)
        eig = 1 - 4 / np.pi * np.sum(
            (-1.0) ** j / (2 * j + 1) * np.exp(-((2 * j + 1) ** 2) * np.pi**2 / (8 * c * c))
        )
        rho = sup_abs_brownian_tail(c)
        assert rho == pytest.approx(eig, abs=1e-12)
        one_sided = special.erfc(c / math.sqrt(2))  # P(sup B >= c), reflection principle
        assert one_sided <= rho <= 2 * one_sided + 1e-15
    for p in (0.01, 0.05, 0.2):
        d = risk_margin(p, horizon=2.0, eta=0.3)
        assert failure_bound(d, 2.0, 0.3) == pytest.approx(p, rel=1e-9)
    for bad in (0.0, 1.0, -0.1):
        with pytest.raises(ValueError, match="p_bound"):
            risk_margin(bad, 1.0, 1.0)


def test_risk_aware_rows_include_ito_term_and_margin():
    """For ``h = 1 - x^2`` and ``sigma = s``: ``1/2 tr(sigma' H sigma) = -s^2``; the QP row is
    ``-L_g h u <= L_f h + ito + alpha (h - Delta)`` (closed form ``u`` with ``u0 = 0``)."""
    s_, alpha = 0.3, 2.0
    bars = certificate_package(lambda: lambda t, x: 1.0 - x[0] ** 2, 1)(linear_class_k(alpha))
    ctrl = risk_aware_cbf_qp_controller(
        [50.0],
        _const([0.0]),
        single_integrator(1),
        bars,
        sigma=[[s_]],
        p_bound=0.05,
        horizon=1.0,
        eta=0.1,
    )
    delta = ctrl.margins[0]  # (a row test: eta is not a bound of |h' sigma| here)
    assert delta == pytest.approx(risk_margin(0.05, 1.0, 0.1))
    assert ctrl.bounds[0] == pytest.approx(0.05) and ctrl.p_bound == pytest.approx(0.05)
    xs = jnp.linspace(-0.98, 0.98, 50)[:, None]
    u, data = _batched(ctrl, xs)
    np.testing.assert_allclose(data["ito"][:, 0], -(s_**2), rtol=1e-6)
    np.testing.assert_allclose(data["margin"][:, 0], delta, rtol=1e-6)
    xn, un = np.asarray(xs, dtype=float)[:, 0], np.asarray(u, dtype=float)[:, 0]
    # generator condition -2 x u - s^2 >= -alpha (1 - x^2 - Delta)
    need = alpha * (1 - xn**2 - delta) - s_**2  # -2 x u >= -need
    assert np.sum(need < 0) >= 4 and np.sum(need > 0) >= 4  # active and inactive rows
    np.testing.assert_allclose(-2 * xn * un, np.maximum(0.0, -need), atol=1e-5)


def _clopper_pearson(k, n, conf=0.99):
    a = 1 - conf
    lo = 0.0 if k == 0 else stats.beta.ppf(a / 2, k, n - k + 1)
    hi = 1.0 if k == n else stats.beta.ppf(1 - a / 2, k + 1, n - k)
    return lo, hi


def test_risk_aware_failure_probability_below_bound():
    """SDE ``dx = u dt + sigma dW``, wall ``h = x`` (``eta = sigma``), nominal pushing into it.
    Over ``T = 1 s`` the empirical failure rate (Euler-Maruyama, ``dt = 2 ms``) must lie below the
    risk-aware controller's bound ``p`` with a 99 % Clopper-Pearson interval, while the vanilla
    CBF-QP (no margin, no Ito term) fails far more often than ``p``."""
    sigma, p, horizon, dt, n_trials = 0.3, 0.1, 1.0, 2e-3, 1000
    steps = int(round(horizon / dt))
    bars = _pkg(lambda: half_plane((1.0,), 0.0, indices=(0,)), 1, 0.5)
    nominal = _const([-1.0])
    dyn = single_integrator(1)
    ra = risk_aware_cbf_qp_controller(
        [5.0], nominal, dyn, bars, sigma=[[sigma]], p_bound=p, horizon=horizon, eta=sigma
    )
    delta = float(ra.margins[0])
    assert delta == pytest.approx(sigma * math.sqrt(horizon) * 1.959, rel=2e-3)
    x0s = np.full((n_trials, 1), delta)
    noise = stochastic(lambda x: jnp.array([[sigma]], x.dtype), dt)
    key = jax.random.key(2024)

    def failures(controller):
        x, *_ = simulator.monte_carlo(
            x0s,
            dt,
            steps,
            dyn,
            forward_euler,
            controller,
            perfect,
            naive,
            perturbation=noise,
            key=key,
            chunk_size=n_trials,
        )
        return int(np.sum(x[:, :, 0].min(axis=1) < 0.0))

    k_ra = failures(ra)
    lo, hi = _clopper_pearson(k_ra, n_trials)
    assert hi < p, (k_ra, lo, hi)
    assert k_ra > 0  # the bound is not vacuous here: failures do occur
    vanilla = vanilla_cbf_clf_qp_controller([5.0], nominal, dyn, bars)
    k_v = failures(vanilla)
    lo_v, _ = _clopper_pearson(k_v, n_trials)
    assert lo_v > hi, (k_ra, k_v)  # significantly more failures without the margin
    print(
        f"risk-aware failures {k_ra}/{n_trials} CP99 [{lo:.4f}, {hi:.4f}] < p = {p}; "
        f"vanilla {k_v}/{n_trials}"
    )


# ---------------------------------------------------------------- nominal controllers
def test_proportional_unicycle_is_the_papers_law():
    ctrl = proportional_unicycle((-2.0, -2.0), kp=1.0)
    xs = jax.random.normal(jax.random.key(5), (100, 4)) * 2
    u, data = jax.vmap(lambda x: ctrl(0.0, x))(xs)
    x = np.asarray(xs, dtype=float)
    thd = np.arctan2(-2.0 - x[:, 1], -2.0 - x[:, 0])
    err = np.arctan2(np.sin(thd - x[:, 3]), np.cos(thd - x[:, 3]))
    d = np.hypot(x[:, 0] + 2, x[:, 1] + 2)
    np.testing.assert_allclose(u, np.stack([d - x[:, 2], err], 1), atol=2e-5)
    kin = proportional_unicycle((1.0, 0.0), kp=2.0, k_omega=3.0, model="kinematic", v_max=0.5)
    uk, _ = jax.vmap(lambda x: kin(0.0, x))(xs[:, :3])
    thd = np.arctan2(-x[:, 1], 1.0 - x[:, 0])
    err = np.arctan2(np.sin(thd - x[:, 2]), np.cos(thd - x[:, 2]))
    dk = np.hypot(x[:, 0] - 1, x[:, 1])
    np.testing.assert_allclose(
        uk, np.stack([np.clip(2 * dk * np.cos(err), -0.5, 0.5), 3 * err], 1), atol=2e-5
    )


def test_lqr_gain_closed_form_and_riccati_residual():
    # double integrator, Q = I, R = 1: K = [1, sqrt(3)]
    k, s = lqr_gain([[0.0, 1.0], [0.0, 0.0]], [[0.0], [1.0]], np.eye(2), [[1.0]])
    np.testing.assert_allclose(k, [[1.0, math.sqrt(3.0)]], rtol=1e-10)
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(4, 4)), rng.normal(size=(4, 2))
    q, r = np.eye(4), np.diag([1.0, 2.0])
    k, s = lqr_gain(a, b, q, r)
    res = a.T @ s + s @ a - s @ b @ np.linalg.solve(r, b.T) @ s + q
    assert np.max(np.abs(res)) < 1e-8 * max(1.0, np.max(np.abs(s)))
    np.testing.assert_allclose(s, scipy.linalg.solve_continuous_are(a, b, q, r))
    assert np.max(np.linalg.eigvals(a - b @ k).real) < 0
    with pytest.raises(ValueError, match="stabilis"):
        lqr_gain([[1.0]], [[0.0]], [[1.0]], [[1.0]])
    with pytest.raises(ValueError, match="R must"):
        lqr_gain([[0.0]], [[1.0]], [[1.0]], [[0.0]])
    # linearisation of the double integrator is exact; the controller is u = -K x
    am, bm = linearize(double_integrator_dynamics(1), [0.0, 0.0], [0.0])
    np.testing.assert_allclose(am, [[0, 1], [0, 0]], atol=1e-7)
    np.testing.assert_allclose(bm, [[0], [1]], atol=1e-7)
    ctrl = lqr(am, bm, np.eye(2), [[1.0]])
    np.testing.assert_allclose(
        ctrl(0.0, jnp.array([1.0, 2.0]))[0], [-(1.0 + 2 * math.sqrt(3.0))], rtol=1e-5
    )


def test_lqr_unicycle_feedback_linearises_and_reaches_goal():
    ctrl = lqr_unicycle((-2.0, -2.0), v_min=0.05)
    xs = np.asarray(jax.random.normal(jax.random.key(6), (100, 4)), dtype=float) * 2
    xs[:, 2] = np.sign(xs[:, 2]) * (np.abs(xs[:, 2]) + 0.1)  # |v| >= v_min: exact inversion
    u, data = jax.vmap(lambda x: ctrl(0.0, x))(jnp.asarray(xs, jnp.float32))
    u, mu = np.asarray(u, dtype=float), np.asarray(data["mu"], dtype=float)
    c, s, v = np.cos(xs[:, 3]), np.sin(xs[:, 3]), xs[:, 2]
    pdd = np.stack([u[:, 0] * c - v * u[:, 1] * s, u[:, 0] * s + v * u[:, 1] * c], 1)
    np.testing.assert_allclose(pdd, mu, rtol=1e-4, atol=1e-4)
    k = ctrl.gain
    z = np.concatenate([xs[:, :2] + 2.0, np.stack([v * c, v * s], 1)], 1)
    np.testing.assert_allclose(mu, -z @ k.T, rtol=1e-4, atol=1e-4)
    x, *_ = simulator.execute(
        jnp.array([2.0, 2.0, 0.1, -3 * math.pi / 4 + 0.3]),
        0.01,
        1500,
        dynamic_unicycle(),
        forward_euler,
        ctrl,
        perfect,
        naive,
    )
    assert np.hypot(x[-1, 0] + 2, x[-1, 1] + 2) < 0.05
