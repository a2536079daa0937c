"""Linear MPC with discrete CBF constraints: the condensed QP against quadprog and an
independent rollout, the CBF rows on the prediction, a closed loop, infeasible and invalid
inputs, configuration errors."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import quadprog

from cbfkit_mj import estimators, integration, sensors, simulator
from cbfkit_mj.certificates import circle_obstacle, half_plane
from cbfkit_mj.planners.mpc import (
    MPCConfig,
    discrete_step,
    linear_step,
    mpc_controller,
    mpc_planner,
    mpc_qp,
    shift_inputs,
)
from cbfkit_mj.qp import INFEASIBLE, INVALID_INPUT, SOLVED, solve_qp
from cbfkit_mj.systems import double_integrator, kinematic_unicycle


def _quadprog(P, q, G, h, lb, ub):
    """float64 reference: the QP, or None where quadprog finds it infeasible."""
    P, q, G, h, lb, ub = (np.array(a, float) for a in (P, q, G, h, lb, ub))
    fin_u, fin_l = np.isfinite(ub), np.isfinite(lb)
    eye = np.eye(len(q))
    A = np.concatenate([G, eye[fin_u], -eye[fin_l]])
    b = np.concatenate([h, ub[fin_u], -lb[fin_l]])
    try:
        return quadprog.solve_qp(P, -q, -A.T, -b, 0)[0]
    except ValueError:
        return None


def _random_instance(rng, n=4, m=2):
    """A well-conditioned random discrete linear model, weights, a half-plane and a disc."""
    A = np.eye(n) + 0.1 * rng.normal(size=(n, n))
    A /= max(1.0, np.abs(np.linalg.eigvals(A)).max() / 1.02)
    B = 0.2 * rng.normal(size=(n, m))
    cfg = MPCConfig(
        horizon=int(rng.integers(3, 9)),
        dt=0.1,
        Q=rng.uniform(0.2, 2.0, n),
        R=rng.uniform(0.2, 1.0, m),
        QN=rng.uniform(1.0, 5.0, n),
        u_min=-rng.uniform(0.5, 1.5, m),
        u_max=rng.uniform(0.5, 1.5, m),
        gamma=float(rng.uniform(0.1, 0.9)),
        x_ref=rng.normal(size=n) * 2,
    )
    nrm = rng.normal(size=2)
    bars = [
        half_plane(nrm, float(rng.uniform(-1.5, -0.5)) * np.linalg.norm(nrm)),
        circle_obstacle(rng.normal(size=2), float(rng.uniform(0.2, 0.6))),
    ]
    return cfg, (A, B), bars


def test_qp_matches_quadprog_on_random_instances():
    """Random models, weights, barriers and states (one compiled program: the model and the
    barriers are traced arguments), and the planner end to end on one random instance."""
    rng = np.random.default_rng(0)
    cfg0, _, _ = _random_instance(rng)
    cfg = MPCConfig(6, 0.1, cfg0.Q, cfg0.R, cfg0.QN, cfg0.u_min, cfg0.u_max, 0.4, cfg0.x_ref)
    errs, active, compared = [], 0, 0
    with jax.enable_x64(True):

        @jax.jit
        def build_and_solve(A, B, nrm, off, c, r, x):
            wall = lambda t, x: nrm @ x[:2] - off  # noqa: E731
            disc = lambda t, x: jnp.sum((x[:2] - c) ** 2) - r**2  # noqa: E731
            step = lambda x, u: A @ x + B @ u  # noqa: E731
            qp = mpc_qp(cfg, step, [wall, disc], 0.0, x)
            return qp, solve_qp(*qp[:6], backend="qpax")

        for _ in range(40):
            _, (A, B), _ = _random_instance(rng)
            nrm = rng.normal(size=2)
            off = float(rng.uniform(-1.5, -0.5)) * np.linalg.norm(nrm)
            args = (A, B, nrm, off, rng.normal(size=2), rng.uniform(0.2, 0.6), rng.normal(size=4))
            qp, (U, st) = build_and_solve(*(jnp.asarray(a, jnp.float64) for a in args))
            ref = _quadprog(*qp[:6])
            if ref is None:
                continue
            assert int(st.status) == SOLVED
            errs.append(np.abs(np.asarray(U) - ref).max())
            active += int(np.any(np.asarray(qp.G) @ ref > np.asarray(qp.h) - 1e-7))
            compared += 1
        _, (A, B), bars = _random_instance(rng)
        plan = jax.jit(mpc_planner(cfg, matrices=(A, B), barriers=bars))
        build = jax.jit(lambda x: mpc_qp(cfg, linear_step(A, B), bars, 0.0, x))
        for _ in range(5):
            x = jnp.asarray(rng.normal(size=4), jnp.float64)
            ref = _quadprog(*build(x)[:6])
            if ref is None:
                continue
            _, data = plan(0.0, x, jnp.zeros((cfg.horizon, cfg.m)))
            assert int(data["status"]) == SOLVED
            errs.append(np.abs(np.asarray(data["u_plan"]).ravel() - ref).max())
            compared += 1
    assert compared >= 30
    assert active >= 5, "too few instances with an active CBF row to test anything"
    assert max(errs) < 1e-5


def test_unconstrained_equals_closed_form_and_independent_rollout():
    """No barriers, no box: U = -P^-1 q, and the condensed cost equals the cost of a plain
    rollout of the model (its gradient vanishes at U)."""
    rng = np.random.default_rng(1)
    with jax.enable_x64(True):
        cfg, (A, B), _ = _random_instance(rng)
        cfg = MPCConfig(cfg.horizon, cfg.dt, cfg.Q, cfg.R, cfg.QN, x_ref=cfg.x_ref)
        x0 = jnp.asarray(rng.normal(size=4))
        qp = jax.jit(lambda x: mpc_qp(cfg, linear_step(A, B), [], 0.0, x))(x0)
        U_cf = -np.linalg.solve(np.asarray(qp.P), np.asarray(qp.q))
        u, data = jax.jit(mpc_controller(cfg, matrices=(A, B)))(0.0, x0)
        np.testing.assert_allclose(np.asarray(data["u_plan"]).ravel(), U_cf, atol=1e-8)
        Q, R, QN, xr = (np.asarray(a) for a in (cfg.Q, cfg.R, cfg.QN, cfg.x_ref))

        def cost(U):
            x, J = x0, 0.0
            for k in range(cfg.horizon):
                uk = U[k * cfg.m : (k + 1) * cfg.m]
                J = J + uk @ R @ uk
                x = jnp.asarray(A) @ x + jnp.asarray(B) @ uk
                W = QN if k == cfg.horizon - 1 else Q
                J = J + (x - xr) @ W @ (x - xr)
            return J

        U_cf = jnp.asarray(U_cf)
        assert abs(float(cost(U_cf)) - float(data["objective"])) < 1e-8 * (1 + float(cost(U_cf)))
        assert float(jnp.abs(jax.grad(cost)(U_cf)).max()) < 1e-7
        # the predicted trajectory is the rollout
        x = np.asarray(x0)
        for k in range(cfg.horizon):
            x = A @ x + B @ np.asarray(U_cf[k * cfg.m : (k + 1) * cfg.m])
            np.testing.assert_allclose(np.asarray(data["x_pred"][k + 1]), x, atol=1e-9)


def test_cbf_condition_holds_on_the_prediction():
    dyn = double_integrator(2)
    cfg = MPCConfig(
        horizon=15, dt=0.1, Q=[1, 1, 0.1, 0.1], R=[0.05, 0.05], QN=[20, 20, 1, 1],
        u_min=-2.0, u_max=2.0, gamma=0.25, x_ref=[3.0, 0.0, 0.0, 0.0],
    )  # fmt: skip
    wall = half_plane([-1.0, 0.0], -1.0)  # x <= 1
    disc = circle_obstacle([1.6, 0.1], 0.4)
    with jax.enable_x64(True):
        x0 = jnp.asarray([0.0, 0.0, 0.8, 0.0])
        # the wall: affine h, the rows are the discrete CBF condition exactly
        _, data = jax.jit(mpc_controller(cfg, dyn, [wall]))(0.0, x0)
        hp = np.asarray(data["h_pred"][0])
        assert int(data["status"]) == SOLVED
        assert np.all(hp[1:] >= (1 - cfg.gamma) * hp[:-1] - 1e-7)
        assert np.any(np.abs(hp[1:] - (1 - cfg.gamma) * hp[:-1]) < 1e-6), "no active row"
        # the prediction is the exact flow of the double integrator (RK4 of a linear model)
        x = np.asarray(x0)
        for k, uk in enumerate(np.asarray(data["u_plan"])):
            x = np.asarray(double_integrator.flow(jnp.asarray(x), jnp.asarray(uk), cfg.dt))
            np.testing.assert_allclose(np.asarray(data["x_pred"][k + 1]), x, atol=1e-9)
        # the disc: convex h, the rows bound h along the prediction by the CBF decay
        _, data = jax.jit(
            mpc_controller(
                cfg,
                dyn,
                [disc],
            )
        )(0.0, x0)
        hp = np.asarray(data["h_pred"][0])
        assert int(data["status"]) == SOLVED
        assert np.all(hp >= (1 - cfg.gamma) ** np.arange(cfg.horizon + 1) * hp[0] - 1e-7)
        assert np.abs(np.asarray(data["x_pred"][:, 1])).max() > 0.05, "no detour"


def test_closed_loop_double_integrator_avoids_and_reaches_goal():
    dyn = double_integrator(2)
    goal = np.array([4.0, 0.0])
    cfg = MPCConfig(
        horizon=12, dt=0.1, Q=[1, 1, 0.2, 0.2], R=[0.1, 0.1], QN=[10, 10, 2, 2],
        u_min=-1.5, u_max=1.5, gamma=0.3, x_ref=[*goal, 0.0, 0.0],
    )  # fmt: skip
    obstacle = circle_obstacle([2.0, 0.15], 0.6)
    ctrl = mpc_controller(cfg, dyn, [obstacle])
    x, u, _, _, keys, vals = simulator.execute(
        x0=jnp.zeros(4), dt=cfg.dt, num_steps=120, dynamics=dyn,
        integrator=integration.runge_kutta_4, controller=ctrl, sensor=sensors.perfect,
        estimator=estimators.naive,
    )  # fmt: skip
    data = dict(zip(keys, vals, strict=True))
    h = np.asarray(jax.vmap(obstacle, (None, 0))(0.0, x))
    assert h.min() >= 0.0
    assert np.linalg.norm(np.asarray(x[-1, :2]) - goal) < 0.05
    assert np.all(np.asarray(data["status"]) == SOLVED)
    assert np.all(np.abs(np.asarray(u)) <= 1.5 + 1e-6)


def test_warm_started_unicycle_avoids_obstacle():
    dyn = kinematic_unicycle()
    goal = np.array([3.0, 0.0])
    cfg = MPCConfig(
        horizon=10, dt=0.1, Q=[2, 2, 0], R=[0.1, 0.05], QN=[20, 20, 0],
        u_min=[-1.0, -2.0], u_max=[1.0, 2.0], gamma=0.3, x_ref=[*goal, 0.0],
        u_ref=[0.5, 0.0], iterations=2,
    )  # fmt: skip
    obstacle = circle_obstacle([1.5, 0.1], 0.5)
    plan = mpc_planner(cfg, dyn, [obstacle])
    step = discrete_step(dyn, cfg.dt)

    def body(carry, _):
        x, U = carry
        u, data = plan(0.0, x, U)
        return (step(x, u), shift_inputs(data["u_plan"])), (x, data["status"])

    U0 = jnp.tile(jnp.asarray([0.5, 0.0]), (cfg.horizon, 1))
    (xf, _), (xs, status) = jax.jit(lambda x0: jax.lax.scan(body, (x0, U0), None, length=80))(
        jnp.zeros(3)
    )
    h = np.asarray(jax.vmap(obstacle, (None, 0))(0.0, xs))
    assert h.min() >= 0.0
    assert np.linalg.norm(np.asarray(xf[:2]) - goal) < 0.15
    assert np.mean(np.asarray(status) == SOLVED) > 0.95


def test_infeasible_fallback_invalid_input_and_vmap():
    """Moving at 2 m/s towards a wall 0.1 m away with |a| <= 0.5: no input keeps the discrete
    CBF condition; the fallback brakes as hard as allowed and the status says INFEASIBLE. A NaN
    state gives INVALID_INPUT and finite outputs. The vmapped controller equals single calls."""
    dyn = double_integrator(1)
    cfg = MPCConfig(horizon=8, dt=0.1, Q=[1, 0.1], R=[0.1], u_min=-0.5, u_max=0.5, gamma=0.2)
    wall = half_plane([-1.0, 0.0], -0.1)  # p <= 0.1
    ctrl = jax.jit(mpc_controller(cfg, dyn, [wall]))
    u, data = ctrl(0.0, jnp.asarray([0.0, 2.0]))
    assert int(data["status"]) == INFEASIBLE
    assert np.all(np.isfinite(np.asarray(data["u_plan"])))
    np.testing.assert_allclose(np.asarray(u), [-0.5], atol=1e-3)
    assert np.all(np.abs(np.asarray(data["u_plan"])) <= 0.5 + 1e-6)
    u, data = ctrl(0.0, jnp.asarray([jnp.nan, 2.0]))
    assert int(data["status"]) == INVALID_INPUT
    assert np.all(np.isfinite(np.asarray(u))) and np.all(np.isfinite(np.asarray(data["u_plan"])))
    xs = jnp.asarray([[0.0, 2.0], [-1.0, 0.3], [-0.5, -0.2], [0.05, 0.0], [np.nan, 0.0]])
    ub, db = jax.jit(jax.vmap(mpc_controller(cfg, dyn, [wall]), (None, 0)))(0.0, xs)
    assert [int(v) for v in db["status"]] == [INFEASIBLE, SOLVED, SOLVED, SOLVED, INVALID_INPUT]
    for i in range(len(xs)):
        np.testing.assert_allclose(np.asarray(ub[i]), np.asarray(ctrl(0.0, xs[i])[0]), atol=2e-4)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"horizon": 0}, "horizon"),
        ({"dt": -0.1}, "dt"),
        ({"Q": [[1, 2], [0, 1]]}, "Q"),
        ({"R": [0.0]}, "R"),
        ({"QN": [1.0, 1.0]}, "QN"),
        ({"u_min": 1.0, "u_max": 0.0}, "u_min"),
        ({"gamma": 1.5}, "gamma"),
        ({"x_ref": [1.0, 2.0]}, "x_ref"),
        ({"iterations": 0}, "iterations"),
        ({"integrator": "midpoint"}, "integrator"),
        ({"solver": "exact"}, "solver"),
    ],
)
def test_bad_config_names_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        MPCConfig(**kwargs)


def test_bad_model_arguments():
    cfg = MPCConfig(Q=[1, 1, 1, 1], R=[1, 1])
    with pytest.raises(ValueError, match="exactly one"):
        mpc_controller(cfg)
    with pytest.raises(ValueError, match="dynamics must return"):
        mpc_controller(cfg, kinematic_unicycle())
    with pytest.raises(ValueError, match="matrices"):
        mpc_controller(cfg, matrices=(np.eye(3), np.zeros((3, 2))))
    with pytest.raises(ValueError, match="barriers"):
        mpc_controller(cfg, double_integrator(2), [lambda t, x: x])
