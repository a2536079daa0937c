"""Crowds and fleets in the closed loop: the obstacle set, the per-obstacle barriers, the
reciprocal and centralised fleet QPs against autodiff rows, the keep-right rule, the per-pair
metrics against the records, and the agents' summary on hand-built metrics."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cbfkit_mj.certificates.future_focused import future_focused_tube
from cbfkit_mj.hsr import constants as C
from cbfkit_mj.hsr import controller as HC
from cbfkit_mj.hsr import obstacles as OB
from cbfkit_mj.hsr.agent_metrics import agent_summary
from cbfkit_mj.hsr.closed_loop import simulate, trial_keys
from cbfkit_mj.hsr.fleet_controller import make_fleet_controller
from cbfkit_mj.hsr.geometry import base_centre
from cbfkit_mj.hsr.scenario import load_scenario, replace
from cbfkit_mj.hsr.totals import wilson_interval

FLEET = load_scenario("hsr_fleet")
CROWD = load_scenario("hsr_crowd")


def _two_robots(**fleet):
    """Two robots head-on along y = 0 (4 m apart), one person far away."""
    robots = [
        {"start": [-2.0, 0.0, 0.0], "goal": [2.5, 0.0]},
        {"start": [2.0, 0.05, math.pi], "goal": [-2.5, 0.05]},
    ]
    return replace(
        FLEET,
        robots=robots,
        human={"model": "static", "region": [-2.9, -2.6, 2.6, 2.9]},
        fleet={"keep_right": 0.0, **fleet},
        simulation={"duration": 14.0},
    )


def test_obstacle_set_orders_people_then_the_other_robots():
    obs = OB.obstacle_set(FLEET, 1)
    h = len(FLEET.people)
    assert obs.size == h + 2 and obs.robot == (-1,) * h + (0, 2)
    assert obs.safe[h:] == (FLEET.robot_safe_distance,) * 2
    assert obs.safe[:h] == FLEET.safe_distances
    # the reciprocal split: robots hold still in the drift and take the share rho
    assert obs.moving == (True,) * h + (False, False)
    assert obs.share[h:] == (FLEET.fleet_options.responsibility,) * 2
    central = replace(FLEET, fleet={"coordination": "centralised"})
    assert OB.obstacle_set(central, 1).moving == (True,) * (h + 2)
    np.testing.assert_array_equal(OB.others(3), [[1, 2], [0, 2], [0, 1]])
    names = OB.barrier_names(FLEET, 2)
    assert names[h : h + 2] == ("h_ff_r0", "h_ff_r1") and names[-1] == "h_v"
    with pytest.raises(ValueError, match="agent"):
        OB.obstacle_set(FLEET, 3)


def _rows(scenario, agent, x, cov, u):
    """Every barrier condition ``L_f h + L_g h u + alpha_k h`` by autodiff of the barriers over
    the controller's own dynamics (the shares in the class-K gains)."""
    obs = OB.obstacle_set(scenario, agent)
    funcs = HC.barrier_functions(scenario, agent)
    k = scenario.controller
    alphas = [s * k.alpha for s in obs.share] + [k.alpha] * 4 + [k.speed_alpha]
    tube = jax.vmap(lambda c: HC.tube_radii(c, HC.sigma_multiplier(scenario, "robust_cbf")))(cov)
    xa = jnp.concatenate([x, tube.reshape(-1), jnp.zeros(2, x.dtype)])
    f, g = HC.joint_dynamics(obs)(x)
    n_x = x.shape[0]
    out = []
    for h, a in zip(funcs, alphas, strict=True):
        grad = jax.grad(h, argnums=1)(0.0, xa)[:n_x]
        out.append(grad @ f + grad @ g @ u + a * h(0.0, xa))
    return jnp.stack(out)


def test_decentralised_qp_keeps_every_row_with_the_robot_obstacles_held_in_the_drift():
    ctrl = jax.jit(HC.make_controller(FLEET, "robust_cbf", agent=0))
    obs = OB.obstacle_set(FLEET, 0)
    rng = np.random.default_rng(0)
    cov = jnp.broadcast_to(jnp.eye(4) * 1e-4, (obs.size, 4, 4))
    kept = 0
    for _ in range(40):
        robot = [rng.uniform(-2.0, 0.0), rng.uniform(-0.5, 0.5), rng.uniform(0.0, 0.2), 0.0]
        others = [
            [rng.uniform(0.3, 2.5), rng.uniform(-1.5, 1.5), *rng.normal(0, 0.2, 2)]
            for _ in range(obs.size)
        ]
        x = jnp.asarray(np.concatenate([robot, np.ravel(others)]), jnp.float32)
        u, data = ctrl(0.0, x, cov)
        if int(data["status"]) != 0 or int(data["fallback"]) != 0:
            continue
        kept += 1
        rows = np.asarray(_rows(FLEET, 0, x, cov, u))
        assert np.all(rows >= -1e-3 * (1 + np.abs(rows)))
        np.testing.assert_allclose(np.asarray(data["violation"]), -rows, atol=2e-3)
    assert kept >= 10
    # a robot obstacle's velocity is not in robot 0's drift (the other robot's own share)
    x = jnp.zeros(4 + 4 * obs.size).at[4 + 4 * (obs.size - 1) + 2].set(1.0)
    f, _ = HC.joint_dynamics(obs)(x)
    assert float(jnp.abs(f).sum()) == 0.0


def test_centralised_qp_holds_every_pair_row_with_both_inputs():
    sc = replace(FLEET, fleet={"coordination": "centralised", "keep_right": 0.0})
    ctrl = jax.jit(make_fleet_controller(sc, "robust_cbf"))
    m, o = len(sc.fleet), OB.num_obstacles(sc)
    robots = jnp.asarray([[-0.9, 0.0, 0.2, 0.0], [0.0, -0.9, 0.2, 1.5708], [0.9, 0.1, 0.2, 3.1]])
    z = jnp.zeros((m, o, 4)).at[:, 0, :2].set(jnp.asarray([5.0, 5.0]))  # the person far away
    cov = jnp.broadcast_to(jnp.eye(4) * 1e-4, (m, o, 4, 4))
    u, data = ctrl(0.0, robots, z, cov)
    assert int(data["status"][0]) in (0, 2)  # SOLVED or INACCURATE (qpax's float32 cap)
    tube = future_focused_tube(sc.controller.horizon, sc.robot_safe_distance, C.BASE_OFFSET)

    def h(ri, rj):
        vel = rj[2] * jnp.stack([jnp.cos(rj[3]), jnp.sin(rj[3])])
        return tube(0.0, jnp.concatenate([ri, base_centre(rj), vel]), 0.0, 0.0)

    def xdot(r, ui):
        return jnp.stack([r[2] * jnp.cos(r[3]), r[2] * jnp.sin(r[3]), ui[0], ui[1]])

    for i, j in ((0, 1), (0, 2), (1, 2)):
        gi, gj = jax.grad(h, argnums=(0, 1))(robots[i], robots[j])
        dh = gi @ xdot(robots[i], u[i]) + gj @ xdot(robots[j], u[j])
        assert float(dh + sc.controller.alpha * h(robots[i], robots[j])) >= -1e-3
    # the decentralised order of the rows: robot 1's h_ff toward robot 0 is pair (0, 1)
    np.testing.assert_allclose(
        float(data["h"][1, o - 2]), float(h(robots[0], robots[1])), rtol=1e-4
    )


def test_keep_right_is_the_lqr_answer_to_a_shifted_line():
    sc = replace(FLEET, fleet={"keep_right": 0.5})
    rule = HC.keep_right(sc, 0)
    me = OB.agent_scenario(sc, 0)
    robot = jnp.asarray([*me.robot.start[:2], 0.0, me.robot.start[2]], jnp.float32)
    heading = jnp.asarray([math.cos(me.robot.start[2]), math.sin(me.robot.start[2])])
    centre = base_centre(robot)
    o = OB.num_obstacles(sc)
    far = jnp.tile(centre + 20.0, (o, 1))
    assert np.all(np.asarray(rule(robot, far)) == 0.0)
    close = far.at[0].set(centre + 0.8 * heading)  # a person 0.8 m ahead
    K = HC.lqr_gain(me)
    l_max = abs(K[1, 3] * (math.pi / 4) / K[1, 1])  # the LQR's cross-track saturation
    shift = min(0.5, l_max)
    np.testing.assert_allclose(np.asarray(rule(robot, close)), -K[:, 1] * shift, rtol=1e-5)
    behind = far.at[0].set(centre - 0.8 * heading)
    assert np.all(np.asarray(rule(robot, behind)) == 0.0)
    assert HC.keep_right(replace(sc, fleet={"keep_right": 0.0}), 0) is None


def test_auto_solver_takes_qpax_beyond_the_exact_rows():
    people = CROWD.to_dict()["humans"]
    small = replace(CROWD, controller={"solver": "auto"})
    big = replace(small, humans=people + people[:4])  # 12 people: 17 rows
    assert HC.qp_solver(small) == "exact" and HC.qp_solver(big) == "qpax"
    assert HC.qp_solver(replace(big, controller={"solver": "exact"})) == "exact"
    for sc in (small, big):
        o = OB.num_obstacles(sc)
        assert len(HC.barrier_functions(sc)) == o + 5
        ctrl = jax.jit(HC.make_controller(sc, "robust_cbf"))
        person = jnp.asarray([5.0, 1.0, 0.0, 0.0])
        x = jnp.concatenate([jnp.asarray([0.0, 0.0, 0.1, 0.0]), jnp.tile(person, o)])
        u, data = ctrl(0.0, x, jnp.broadcast_to(jnp.eye(4) * 1e-4, (o, 4, 4)))
        # nobody near: the nominal is feasible and both solvers return it
        assert int(data["status"]) in (0, 2)
        np.testing.assert_allclose(np.asarray(u), np.asarray(data["u_nom"]), atol=1e-3)


def test_two_robots_head_on_keep_apart_and_the_pair_metrics_are_the_records():
    sc = _two_robots()
    roll = simulate(sc, trial_keys(0, 4), "unicycle", "robust_cbf")
    rec, a = roll.record, roll.agents
    h = len(sc.people)
    assert rec.robot.shape[2:] == (2, 4) and rec.distance.shape[2:] == (2, h + 1)
    # per-pair reductions equal the records'
    np.testing.assert_allclose(a.pair_min_distance, rec.distance.min(axis=1), rtol=1e-6)
    below = rec.distance < np.asarray(OB.obstacle_set(sc, 0).safe)[None, None, None]
    np.testing.assert_array_equal(a.pair_violation_steps, below.sum(axis=1))
    # the two robots see the same distance to each other
    np.testing.assert_allclose(rec.distance[:, :, 0, h], rec.distance[:, :, 1, h], atol=1e-6)
    # no robot-robot contact, and the trial-level metrics fold the pairs
    assert not a.pair_collision[:, :, h].any()
    assert float(a.pair_min_distance[:, :, h].min()) > 2 * C.BASE_RADIUS
    np.testing.assert_allclose(
        roll.metrics.min_distance, a.pair_min_distance[:, :, :h].min(axis=(1, 2)), rtol=1e-6
    )
    np.testing.assert_array_equal(roll.metrics.goal_reached, a.goal_reached.all(axis=1))


def test_agent_summary_counts_pairs_once_and_explains_missed_goals():
    b, m, h = 4, 2, 1
    o = h + m - 1
    safe = [0.565, 0.53]
    a = {
        "goal_reached": np.array([[1, 1], [1, 0], [0, 0], [1, 1]], bool),
        "time_to_goal": np.array([[10, 12], [11, np.inf], [np.inf, np.inf], [9, 13]], float),
        "qp_infeasible_steps": np.zeros((b, m), np.int32),
        "final_speed": np.array([[0, 0], [0, 0.1], [0.0, 0.0], [0, 0]]),
        "pair_min_distance": np.full((b, m, o), 2.0),
        "pair_collision": np.zeros((b, m, o), bool),
        "pair_collision_moving": np.zeros((b, m, o), bool),
        "pair_collision_approaching": np.zeros((b, m, o), bool),
        "pair_safe_violation": np.zeros((b, m, o), bool),
        "pair_violation_steps": np.zeros((b, m, o), np.int32),
        "pair_final_distance": np.full((b, m, o), 3.0),
        "max_tilt": np.full((b, m), 0.05),
    }
    a["pair_safe_violation"][3, 0, 0] = True
    a["pair_min_distance"][3, 0, 0] = 0.4
    a["pair_final_distance"][2, :, 1] = 0.7  # trial 2: both stopped 0.17 m beyond R
    s = agent_summary(a, safe, h, wilson_interval, lookahead=0.0)
    assert [r["goal_reached"] for r in s["robots"]] == [3, 2]
    assert s["robots"][0]["time_to_goal_mean"] == pytest.approx(10.0)
    assert [p["pair"] for p in s["pairs"]] == [
        "robot 0 - person 0",
        "robot 0 - robot 1",
        "robot 1 - person 0",
    ]
    assert s["worst_pair"] == "robot 0 - person 0"
    assert s["pairs"][0]["safe_set_violations"] == 1
    assert s["goal_missed"]["trials"] == 2
    assert s["goal_missed"]["reasons"] == {
        "knocked_over": 0,
        "stopped_by_robot": 2,
        "stopped_by_person": 0,
        "still_moving": 1,
        "stopped_elsewhere": 0,
    }
    assert [r["tipped"] for r in s["robots"]] == [0, 0]
    # robot 0 of trial 2 was knocked over: that, not the standoff, is why it missed its goal;
    # robot 0 of trial 0 tipped past the angle too but reached its goal first
    a["max_tilt"][2, 0] = np.nextafter(C.TIP_ANGLE, 4.0)
    a["max_tilt"][0, 0] = 3.0
    a["max_tilt"][1, 1] = C.TIP_ANGLE  # at the angle is not past it
    s = agent_summary(a, safe, h, wilson_interval, lookahead=0.0)
    assert [r["tipped"] for r in s["robots"]] == [2, 0]
    assert s["goal_missed"]["reasons"] == {
        "knocked_over": 1,
        "stopped_by_robot": 1,
        "stopped_by_person": 0,
        "still_moving": 1,
        "stopped_elsewhere": 0,
    }


def test_mjx_fused_fleet_loop_traces_with_the_unicycle_shapes():
    """The GPU path for a fleet among people, traced (not compiled) for a batch of 2: the
    same carry (estimates, metrics, crowd state, per-pair metrics) and records."""
    from cbfkit_mj.hsr.closed_loop import _fused_programs

    short = replace(FLEET, simulation={"duration": 0.2})
    keys = trial_keys(0, 2)
    shapes = {}
    for backend in ("mjx", "unicycle"):
        start, segment = _fused_programs(short, backend, "robust_cbf", True, 10)
        inits, carry = jax.eval_shape(start, keys)
        carry, rec = jax.eval_shape(segment, inits, carry, jnp.int32(0))
        shapes[backend] = (
            jax.tree.map(lambda a: (a.shape, a.dtype), carry[1]),
            jax.tree.map(lambda a: (a.shape, a.dtype), rec),
        )
    assert shapes["mjx"] == shapes["unicycle"]
    m, h = len(short.fleet), len(short.people)
    assert shapes["mjx"][1].robot == ((2, 10, m, 4), jnp.float32)
    assert shapes["mjx"][1].distance == ((2, 10, m, h + m - 1), jnp.float32)


def test_streamed_agents_section_is_the_monte_carlo_one():
    """The agents section of a streamed run (totals merged over chunks of 3 trials) equals the
    one of the same trials run in one batch: every count, minimum and mean."""
    from cbfkit_mj.hsr.montecarlo import run_monte_carlo
    from cbfkit_mj.hsr.results import summarize_streaming
    from cbfkit_mj.hsr.streaming import run_streaming

    sc = _two_robots()
    whole = run_monte_carlo(sc, 6, seed=3, backend="unicycle", controller="robust_cbf")
    want = whole.summary()["agents"]
    for keep in (True, False):
        streamed = run_streaming(
            sc,
            6,
            seed=3,
            backend="unicycle",
            controller="robust_cbf",
            chunk_size=3,
            keep_metrics=keep,
        )
        got = summarize_streaming(streamed)["agents"]
        assert [p["pair"] for p in got["pairs"]] == [p["pair"] for p in want["pairs"]]
        assert got["goal_missed"] == want["goal_missed"] and got["worst_pair"] == want["worst_pair"]
        for g, w in zip(got["robots"] + got["pairs"], want["robots"] + want["pairs"], strict=True):
            assert g.keys() == w.keys()
            for k in g:
                if isinstance(w[k], float):
                    assert g[k] == pytest.approx(w[k], rel=1e-6), k
                else:
                    assert g[k] == w[k], k
