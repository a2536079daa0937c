"""The ``mpc_cbf`` controller kind: a linearised MPC with discrete-time CBF constraints plans
the nominal input, the robust CBF-QP filters it."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import quadprog

from cbfkit_mj.hsr import mpc_planner as MP
from cbfkit_mj.hsr import planner as HP
from cbfkit_mj.hsr.closed_loop import simulate, trial_keys
from cbfkit_mj.hsr.controller import joint_dynamics
from cbfkit_mj.hsr.scenario import (
    CONTROLLER_KINDS,
    PLANNER_KINDS,
    ScenarioError,
    load_scenario,
    parse_scenario,
    replace,
)
from cbfkit_mj.planners.mpc import discrete_step, mpc_qp
from cbfkit_mj.qp import SOLVED

SC = load_scenario("hsr_corridor")


def _quadprog(P, q, A, b):
    """float64 reference of ``min 1/2 z'Pz + q'z  s.t.  A z <= b``: ``(z, multipliers)``."""
    P, q, A, b = (np.array(a, float) for a in (P, q, A, b))
    z, _, _, _, lag, _ = quadprog.solve_qp(P, -q, -A.T, -b, 0)
    return z, lag


def _soft_reference(qp, b: int, n_steps: int, rho: float):
    """The soft-row QP over ``[U, s]`` written out from its definition, solved by quadprog."""
    nu = qp.P.shape[0]
    E = np.kron(np.eye(b), np.ones((n_steps, 1)))
    P = np.block([[np.asarray(qp.P), np.zeros((nu, b))], [np.zeros((b, nu)), np.eye(b)]])
    q = np.concatenate([np.asarray(qp.q), np.full(b, rho)])
    eye = np.eye(nu)
    A = np.block(
        [
            [np.asarray(qp.G), -E],
            [eye, np.zeros((nu, b))],
            [-eye, np.zeros((nu, b))],
            [np.zeros((b, nu)), -np.eye(b)],
        ]
    )
    rhs = np.concatenate([np.asarray(qp.h), np.asarray(qp.ub), -np.asarray(qp.lb), np.zeros(b)])
    return _quadprog(P, q, A, rhs)


def _instance(rng):
    """A random HSR state ``x8`` (robot in the corridor, a person 0.75-2 m ahead walking at up to
    about 0.6 m/s), a warm start ``(N_p, 2)`` within the input box and a time."""
    v_max = SC.robot.v_max
    th = rng.uniform(-0.5, 0.5)
    robot = [rng.uniform(0.0, 4.0), rng.uniform(-0.4, 0.4), rng.uniform(0.0, v_max), th]
    ang = th + rng.uniform(-0.8, 0.8)
    dist = rng.uniform(0.75, 2.0)
    person = [robot[0] + dist * np.cos(ang), robot[1] + dist * np.sin(ang)]
    vel = rng.normal(size=2) * 0.35
    lim = np.array([SC.robot.a_max, SC.robot.omega_max])
    warm = rng.uniform(-1, 1, (SC.planner.mpc_horizon, 2)) * lim * 0.6
    return np.array([*robot, *person, *vel]), warm, float(rng.uniform(0.0, 20.0))


def test_plan_qp_matches_quadprog_on_random_hsr_instances():
    """The planner's solution of its QP equals quadprog's (float64, 1e-5) on random instances;
    where the hard QP is feasible with per-barrier multiplier sums below ``mpc_slack_weight``,
    it is the hard QP's solution too (the exact penalty); float32 (the loop's dtype) within
    1e-3; the prediction keeps every barrier's discrete CBF decay."""
    rng = np.random.default_rng(0)
    planner = MP.hsr_mpc_planner(SC)
    cfg = MP.mpc_config(SC)
    fns = MP.plan_barriers(SC)
    b, n_steps, rho = len(fns), cfg.horizon, cfg.slack_weight
    step = discrete_step(MP.centre_dynamics(), cfg.dt)
    gam = np.asarray(cfg.gamma)[:, None]
    errs, hard_errs, errs32 = [], [], []
    with jax.enable_x64(True):

        @jax.jit
        def run(x8, warm, t):
            qp = mpc_qp(cfg, step, fns, t, MP.to_centre(x8), warm)
            u, new_plan, data = planner.plan(warm, t, x8, jax.random.key(0))
            return qp, u, new_plan, data

        for _ in range(12):
            x8, warm, t = _instance(rng)
            qp, u, new_plan, data = run(jnp.asarray(x8), jnp.asarray(warm), t)
            U = np.asarray(data["u_plan"]).ravel()
            ref, _ = _soft_reference(qp, b, n_steps, rho)
            errs.append(np.abs(U - ref[: U.size]).max())
            np.testing.assert_allclose(np.asarray(u), U[:2])
            np.testing.assert_allclose(
                np.asarray(new_plan), np.asarray(MP.shift_plan(data["u_plan"], 0.5))
            )
            eye = np.eye(U.size)
            A = np.concatenate([np.asarray(qp.G), eye, -eye])
            rhs = np.concatenate([np.asarray(qp.h), np.asarray(qp.ub), -np.asarray(qp.lb)])
            try:
                hard, lag = _quadprog(qp.P, qp.q, A, rhs)
            except ValueError:
                continue  # the hard QP is infeasible
            if lag[: b * n_steps].reshape(b, n_steps).sum(1).max() < 0.9 * rho:
                hard_errs.append(np.abs(U - hard).max())
                assert int(data["status"]) == SOLVED
                hp = np.asarray(data["h_pred"])
                assert np.all(hp[:, 1:] >= (1 - gam) * hp[:, :-1] - 1e-6)
    assert max(errs) < 1e-5, errs
    assert len(hard_errs) >= 6 and max(hard_errs) < 1e-5, hard_errs
    # float32, the loop's dtype, 30 interior-point iterations
    run32 = jax.jit(lambda x8, w, t: planner.plan(w, t, x8, jax.random.key(0))[2]["u_plan"])
    rng = np.random.default_rng(1)
    for _ in range(6):
        x8, warm, t = _instance(rng)
        with jax.enable_x64(True):
            qp = mpc_qp(cfg, step, fns, t, MP.to_centre(jnp.asarray(x8)), jnp.asarray(warm))
            ref, _ = _soft_reference(qp, b, n_steps, rho)
        U = np.asarray(run32(jnp.asarray(x8, jnp.float32), jnp.asarray(warm, jnp.float32), t))
        errs32.append(np.abs(U.ravel() - ref[: U.size]).max())
    assert max(errs32) < 1e-3, errs32


def test_centre_model_is_the_joint_model_in_centre_coordinates():
    """Rolling the loop's joint model (axle midpoint) and mapping to the centre equals rolling
    the plan's centre model from the mapped state (the change of coordinates is exact)."""
    rng = np.random.default_rng(2)
    dt = 0.01
    joint = discrete_step(joint_dynamics(), dt)
    centre = discrete_step(MP.centre_dynamics(), dt)
    x = jnp.asarray([0.3, -0.2, 0.15, 0.4, 2.0, 0.5, -0.3, 0.2])
    xc = MP.to_centre(x)
    for u in rng.uniform(-1, 1, (200, 2)) * np.array([0.5, 1.0]):
        x, xc = joint(x, jnp.asarray(u)), centre(xc, jnp.asarray(u))
    np.testing.assert_allclose(np.asarray(MP.to_centre(x)), np.asarray(xc), atol=2e-5)


def test_warm_start_shift_and_replanning_period():
    """``shift_plan`` reads the plan ``shift`` steps later (interpolated, the end held);
    ``planned_nominal`` replans the MPC at ``k = 0, N, 2N`` and holds the input in between."""
    u = jnp.arange(10.0).reshape(5, 2)
    np.testing.assert_allclose(
        np.asarray(MP.shift_plan(u, 0.5)), [[1, 2], [3, 4], [5, 6], [7, 8], [8, 9]]
    )
    np.testing.assert_allclose(
        np.asarray(MP.shift_plan(u, 2.0)), [[4, 5], [6, 7], [8, 9], [8, 9], [8, 9]]
    )
    assert MP.plan_shift(SC) == pytest.approx(0.5)
    planner = MP.hsr_mpc_planner(SC)
    n = planner.replan_every
    x8 = jnp.array([0.0, 0.0, 0.0, 0.0, 4.0, 0.9, 0.0, 0.0], jnp.float32)
    carry = HP.planner_carry(planner, jnp.float32)
    step = jax.jit(
        lambda c, k: HP.planned_nominal(
            planner, c, k, k * 0.01, x8.at[0].add(k * 1e-3), jax.random.key(0)
        )
    )
    held = []
    for k in range(2 * n + 1):
        carry, u_k = step(carry, jnp.int32(k))
        held.append(np.asarray(u_k))
    held = np.array(held)
    np.testing.assert_array_equal(held[1:n], np.repeat(held[:1], n - 1, axis=0))
    # from rest, facing the goal, the person far: full acceleration toward the goal
    assert held[0][0] == pytest.approx(SC.robot.a_max, rel=1e-3)
    # the heading is read modulo 2 pi (no unwinding of whole turns)
    plan = jax.jit(lambda x: planner.plan(carry[0], 0.0, x, jax.random.key(0))[0])
    x = x8.at[2].set(0.15).at[3].set(0.3)
    np.testing.assert_allclose(
        np.asarray(plan(x.at[3].add(4 * np.pi))), np.asarray(plan(x)), atol=1e-4
    )


def test_planner_fields_validate_with_the_field_and_value():
    assert "mpc_cbf" in CONTROLLER_KINDS and "mpc_cbf" in PLANNER_KINDS
    for name in ("hsr_corridor", "hsr_crowd", "hsr_fleet"):  # shipped files stay valid
        assert load_scenario(name).planner.mpc_horizon == 10
    bad = [
        ({"mpc_gamma": 1.5}, "planner.mpc_gamma", "1.5"),
        ({"mpc_gamma": 0.0}, "planner.mpc_gamma", "0.0"),
        ({"mpc_horizon": 0}, "planner.mpc_horizon", "0"),
        ({"mpc_step": -0.1}, "planner.mpc_step", "-0.1"),
        ({"mpc_input_weight": [0.0, 1.0]}, r"planner.mpc_input_weight\[0\]", "0.0"),
        ({"mpc_goal_weight": -1.0}, "planner.mpc_goal_weight", "-1.0"),
        ({"mpc_slack_weight": 0}, "planner.mpc_slack_weight", "0"),
        ({"mpc_horizon_steps": 5}, "planner.mpc_horizon_steps", "5"),
    ]
    for table, field, value in bad:
        with pytest.raises(ScenarioError, match=rf"{field}: .*got {value}"):
            parse_scenario({"planner": table})
    sc = replace(SC, planner={"mpc_horizon": 6, "mpc_step": 0.05})
    assert MP.mpc_config(sc).horizon == 6 and MP.plan_shift(sc) == pytest.approx(2.0)


def test_mpc_config_rates_per_barrier_and_soft_rows_need_qpax():
    from cbfkit_mj.planners.mpc import MPCConfig, mpc_planner

    assert MPCConfig(gamma=[0.3, 1.0]).gamma == (0.3, 1.0)
    with pytest.raises(ValueError, match="gamma"):
        MPCConfig(gamma=(0.3, 1.5))
    with pytest.raises(ValueError, match="one rate per barrier"):
        mpc_planner(MPCConfig(Q=[1.0] * 8, R=[1.0, 1.0], gamma=(0.3,)), MP.centre_dynamics(), [])
    with pytest.raises(ValueError, match="slack_weight"):
        MPCConfig(solver="osqp", slack_weight=10.0)
    with pytest.raises(ValueError, match="max_iter"):
        MPCConfig(max_iter=0)


def test_multi_agent_scenarios_and_the_bridge_refuse_the_kind():
    from cbfkit_mj.ros.control import make_safety_filter

    with pytest.raises(ValueError, match="mpc_cbf"):
        simulate(load_scenario("hsr_crowd"), trial_keys(0, 1), "unicycle", "mpc_cbf")
    with pytest.raises(ValueError, match="mpc_cbf"):
        make_safety_filter(SC, kind="mpc_cbf")


def test_closed_loop_unicycle_safe_and_no_slower_than_the_lqr_nominal():
    """Eight trials of the default scenario (unicycle plant, 29 s): no collision, no trial
    closer than R on the true state, the goal reached, and a mean time to goal no later than
    ``robust_cbf``'s (the same QP on the LQR nominal) and within 1.5 s of ``cbf``'s."""
    sc = replace(SC, simulation={"duration": 29.0})
    keys = trial_keys(0, 8)
    m = simulate(sc, keys, "unicycle", "mpc_cbf", record=False).metrics
    ref = simulate(sc, keys, "unicycle", "robust_cbf", record=False).metrics
    cbf = simulate(sc, keys, "unicycle", "cbf", record=False).metrics
    assert not np.any(m.collision)
    assert int(np.sum(m.safe_set_violation)) == 0
    assert np.all(m.min_distance >= sc.safe_distance - 1e-4)
    assert np.all(np.isfinite(m.time_to_goal)) and np.all(np.isfinite(ref.time_to_goal))
    assert np.mean(m.time_to_goal) <= np.mean(ref.time_to_goal)
    assert np.mean(m.time_to_goal) <= np.mean(cbf.time_to_goal) + 1.5


def test_runs_on_mujoco():
    """Two short trials on the MuJoCo plant: the planned nominal accelerates toward the goal
    and the base moves, with no contact."""
    sc = replace(SC, simulation={"duration": 3.0})
    roll = simulate(sc, trial_keys(0, 2), "mujoco", "mpc_cbf", record=True)
    rec = roll.record
    assert np.all(rec.u_nom[:, 0, 0, 0] > 0.3)
    assert np.all(rec.robot[:, -1, 0, 0] - rec.robot[:, 0, 0, 0] > 0.3)
    assert not np.any(roll.metrics.collision)
