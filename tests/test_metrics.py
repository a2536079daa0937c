"""The per-trial metric table (cbfkit_mj.hsr.metrics): per-step values on hand-built
trajectories, the summary's Wilson interval, and summarize == the streaming summary."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cbfkit_mj.hsr import constants as C
from cbfkit_mj.hsr import metrics as M
from cbfkit_mj.hsr import step_signals as SS
from cbfkit_mj.hsr import totals as T
from cbfkit_mj.hsr.commands import FALLBACK_BRAKE, FALLBACK_GUARD
from cbfkit_mj.hsr.controller import BARRIER_NAMES
from cbfkit_mj.hsr.scenario import Scenario, replace

S = Scenario()
R = S.safe_distance
V_MAX = S.robot.v_max
NB = len(BARRIER_NAMES)
Z95 = 1.959963984540054


@jax.jit
def _fold(robot, human, contact, status, fallback, tilt):
    """Fold a ``(T, ...)`` trajectory of true states through the per-step update."""
    dtype = robot.dtype

    def body(carry, xs):
        m, agents = carry
        k, r, h, c, st, fb, tl = xs
        data = {  # one robot: every leaf with its robot axis (M = 1)
            "status": st[None],
            "h": jnp.ones((1, NB), dtype),
            "violation": jnp.zeros((1, NB), dtype),
            "fallback": fb[None],
            "tube": jnp.zeros((1, 1, 2), dtype),
        }
        t = k.astype(dtype) * S.simulation.dt
        m, agents, dist = M.update_metrics(
            m, agents, S, t, r[None], h[None, None], c[None, None], tl[None], data
        )
        return (m, agents), dist[0, 0]

    steps = jnp.arange(robot.shape[0])
    (m, _), dist = jax.lax.scan(
        body, M.metrics0(dtype, S), (steps, robot, human, contact, status, fallback, tilt)
    )
    return m, dist


def trial(distances=(2.0,), speeds=None, contact=None, status=None, fallback=None, tilt=None):
    """A trial whose true centre distance and speed are the given ones at each step: the base
    centre sits at the origin (axle midpoint at ``-BASE_OFFSET``, heading 0; both float32
    exact, so the distance is the human's x exactly), the human on the x axis."""
    d = np.asarray(distances, np.float32)
    T = d.shape[0]
    v = np.zeros(T, np.float32) if speeds is None else np.asarray(speeds, np.float32)
    robot = np.zeros((T, 4), np.float32)
    robot[:, 0] = -np.float32(C.BASE_OFFSET)
    robot[:, 2] = v
    human = np.stack([d, np.zeros(T, np.float32)], axis=-1)
    contact = np.zeros(T, bool) if contact is None else np.asarray(contact, bool)
    status = np.zeros(T, np.int32) if status is None else np.asarray(status, np.int32)
    fallback = np.zeros(T, np.int32) if fallback is None else np.asarray(fallback, np.int32)
    tilt = np.zeros(T, np.float32) if tilt is None else np.asarray(tilt, np.float32)
    m, dist = _fold(
        jnp.asarray(robot),
        jnp.asarray(human),
        jnp.asarray(contact),
        jnp.asarray(status),
        jnp.asarray(fallback),
        jnp.asarray(tilt),
    )
    np.testing.assert_array_equal(np.asarray(dist), d)  # the distances asked for, exactly
    return jax.tree.map(np.asarray, m)


def test_safe_set_violation_counts_strict_dips_below_r():
    dip = trial([2.0, 1.0, R - 0.001, 0.8, 1.5])
    assert bool(dip.safe_set_violation)
    assert float(dip.safe_set_violation_depth) == pytest.approx(0.001, abs=2e-7)
    assert float(dip.min_distance) == pytest.approx(R - 0.001, abs=1e-7)
    assert not bool(dip.collision)  # 0.564 m is no contact (0.465 m)
    deeper = trial([R - 0.001, R - 0.25, R - 0.01])
    assert float(deeper.safe_set_violation_depth) == pytest.approx(0.25, abs=1e-6)
    for touch in (R, R + 1e-6):  # touching R is not a violation
        m = trial([2.0, touch, touch, 1.0])
        assert not bool(m.safe_set_violation), touch
        assert float(m.safe_set_violation_depth) == 0.0, touch


def test_a_breach_of_r_counts_as_the_robots_when_it_drives_toward_that_person():
    """The person is ahead on the robot's heading: ``v > MOVING_SPEED`` drives toward them."""
    below = R - 0.01
    for v, approaching in ((0.1, True), (0.03, True), (0.02, False), (0.0, False), (-0.1, False)):
        m = trial([2.0, below, 2.0], speeds=[0.0, v, 0.0])
        assert bool(m.safe_set_violation), v
        assert bool(m.safe_set_violation_approaching) is approaching, v
    # driving toward them above R is no breach; a breach while standing after driving is not
    assert not bool(trial([2.0, R, R + 0.1], speeds=[0.2, 0.2, 0.2]).safe_set_violation_approaching)
    late = trial([2.0, 1.0, below], speeds=[0.2, 0.2, 0.0])
    assert bool(late.safe_set_violation) and not bool(late.safe_set_violation_approaching)


def test_a_base_tilted_past_the_tip_angle_counts_as_knocked_over():
    tip = np.float32(M.TIP_ANGLE)
    below = np.nextafter(tip, np.float32(0))
    above = np.nextafter(tip, np.float32(4))
    rocked = trial([2.0] * 4, tilt=[0.0, 0.05, below, 0.01])
    assert not bool(rocked.tipped)
    assert float(rocked.max_tilt) == float(below)  # the worst step, not the last
    over = trial([2.0] * 4, tilt=[0.0, above, 0.2, 0.0])  # it need not stay down
    assert bool(over.tipped) and float(over.max_tilt) == float(above)
    upright = trial([2.0] * 3)
    assert not bool(upright.tipped) and float(upright.max_tilt) == 0.0


def test_speed_limit_violation_is_above_one_percent_over_v_max():
    for factor, over in ((1.0, False), (1.009, False), (1.02, True), (-1.02, True)):
        m = trial([2.0] * 3, speeds=[0.0, factor * V_MAX, 0.5 * V_MAX])
        assert bool(m.speed_limit_violation) is over, factor
        assert float(m.max_speed) == pytest.approx(abs(factor) * V_MAX, rel=1e-6)
    # a person pushing the base (in contact now or at the previous step) is not its speed
    near = S.collision_distance - 0.1
    pushed = trial([2.0, near, near, 2.0, 2.0], speeds=[0.0, 0.0, 2 * V_MAX, 2 * V_MAX, 0.0])
    assert bool(pushed.collision) and not bool(pushed.speed_limit_violation)
    rolled_on = trial([2.0, near, 2.0, 2.0, 2.0], speeds=[0.0, 0.0, 0.0, 0.0, 2 * V_MAX])
    assert bool(rolled_on.speed_limit_violation)  # two steps after the contact: counted


def test_collision_robot_moving_is_judged_by_the_speed_before_the_contact():
    near = S.collision_distance - 0.1
    for v, moving in ((0.01, False), (-0.01, False), (0.1, True), (-0.1, True)):
        m = trial([2.0, 2.0, near, 2.0], speeds=[0.2, v, 0.0, 0.2])
        assert bool(m.collision), v
        assert bool(m.collision_robot_moving) is moving, v
    # a standing base walked into and pushed: the speed during the contact is the push
    m = trial([2.0, near, near, near], speeds=[0.0, 0.0, 0.5, 0.9])
    assert bool(m.collision) and not bool(m.collision_robot_moving)
    # the engine's contact flag is a collision too, at any distance
    m = trial([2.0, 2.0], speeds=[0.1, 0.1], contact=[False, True])
    assert bool(m.collision) and bool(m.contact) and bool(m.collision_robot_moving)
    # moving, but no touch: no collision
    m = trial([2.0, S.collision_distance + 1e-3], speeds=[0.2, 0.2])
    assert not bool(m.collision) and not bool(m.collision_robot_moving)
    # the carry holds the last step's speed and touch
    m = trial([2.0, near], speeds=[0.1, -0.05])
    assert float(m.final_speed) == pytest.approx(0.05) and bool(m.final_touch)


def test_collision_robot_approaching_needs_the_robot_driving_toward_the_person():
    """The person stands ahead on +x and the base faces +x: a positive speed drives toward
    them, a negative one away (a base pushed back by the person, or backing off)."""
    near = S.collision_distance - 0.1
    for v, moving, approaching in (
        (0.1, True, True),
        (-0.1, True, False),  # moving, but away from the person
        (0.01, False, False),
    ):
        m = trial([2.0, 2.0, near, 2.0], speeds=[0.2, v, 0.0, 0.2])
        assert bool(m.collision_robot_moving) is moving, v
        assert bool(m.collision_robot_approaching) is approaching, v
    # a contact after CONTACT_GAP apart, begun while the base moves away from the person
    apart = int(round(SS.CONTACT_GAP / S.simulation.dt)) + 1
    m = trial([2.0, near] + [2.0] * apart + [near], speeds=[0.0, 0.0] + [-0.3] * apart + [-0.2])
    assert bool(m.collision_robot_moving) and not bool(m.collision_robot_approaching)


def test_a_contact_within_the_gap_continues_the_same_collision():
    """A base pushed by a person slides off and is met again: while the pair has touched
    within CONTACT_GAP, a new contact is the same collision, not one begun while moving; further
    apart it is a new one."""
    near = S.collision_distance - 0.1
    gap = int(round(SS.CONTACT_GAP / S.simulation.dt))
    # the touches are apart + 1 steps apart (a step of exactly CONTACT_GAP is left out)
    for apart, new in ((1, False), (gap - 2, False), (gap, True), (gap + 5, True)):
        d = [2.0, near] + [2.0] * apart + [near]
        v = [0.0, 0.0] + [0.3] * apart + [0.3]
        m = trial(d, speeds=v)
        assert bool(m.collision), apart
        assert bool(m.collision_robot_moving) is new, apart
        assert bool(m.collision_robot_approaching) is new, apart


def test_fallback_counters_and_qp_counts_are_exact():
    fb = [
        0,
        FALLBACK_BRAKE,
        FALLBACK_BRAKE,
        FALLBACK_GUARD,
        0,
        FALLBACK_GUARD,
        FALLBACK_GUARD,
        FALLBACK_BRAKE,
        0,
    ]
    status = [0, 1, 1, 0, 2, 0, 0, 1, 0]
    m = trial([2.0] * len(fb), fallback=fb, status=status)
    assert int(m.fallback_brake_steps) == 3 and int(m.guard_steps) == 3
    assert int(m.qp_infeasible_steps) == 3 and int(m.qp_inaccurate_steps) == 1
    assert float(m.qp_infeasible_first_t) == pytest.approx(1 * S.simulation.dt)
    none = trial([2.0] * 4)
    assert int(none.fallback_brake_steps) == 0 and int(none.guard_steps) == 0
    assert math.isinf(float(none.qp_infeasible_first_t))


def test_table_builds_the_carry():
    assert M.TrialMetrics._fields == M.METRIC_NAMES
    m0, _ = M.metrics0(jnp.float32)
    for spec in M.METRICS:
        x = getattr(m0, spec.name)
        assert {"bool": jnp.bool_, "int": jnp.int32, "float": jnp.float32}[spec.kind] == x.dtype
    from cbfkit_mj.hsr import closed_loop as cl
    from cbfkit_mj.hsr import montecarlo as mc
    from cbfkit_mj.hsr import trial_loop as tl

    assert cl.TrialMetrics is M.TrialMetrics and mc.METRIC_NAMES == M.METRIC_NAMES
    assert tl._update_metrics is M.update_metrics and tl._metrics0 is M.metrics0


# --- the summary -------------------------------------------------------------------------------


def _wilson_closed_form(k: int, n: int) -> tuple[float, float]:
    """The Wilson score interval in the form (2 n p + z^2 -+ z sqrt(z^2 + 4 n p (1 - p)))
    / (2 (n + z^2))."""
    p, z2 = k / n, Z95 * Z95
    root = Z95 * math.sqrt(z2 + 4 * n * p * (1 - p))
    return ((2 * n * p + z2 - root) / (2 * (n + z2)), (2 * n * p + z2 + root) / (2 * (n + z2)))


@pytest.mark.parametrize("k, n", [(0, 4096), (5, 100), (100, 100)])
def test_summary_rate_interval_is_the_wilson_interval(k, n):
    flags = np.zeros(n, bool)
    flags[:k] = True
    depth = np.where(flags, 0.002, 0.0)
    s = T.summary_stats(
        T.host_totals({"safe_set_violation": flags, "safe_set_violation_depth": depth})
    )
    assert s["safe_set_violations"] == k
    assert s["safe_set_violation_rate"] == k / n
    lo, hi = s["safe_set_violation_rate_ci95"]
    want = _wilson_closed_form(k, n)
    assert (lo, hi) == pytest.approx(want, abs=1e-12)
    if k == 0:
        assert lo == 0.0 and hi == pytest.approx(Z95**2 / (n + Z95**2), rel=1e-12)
    assert s["safe_set_violation_depth_max"] == (0.002 if k else 0.0)


def test_summary_of_a_partial_table_and_kept_trials():
    md = np.array([0.7, 0.5, 0.9, 0.5])
    steps = np.array([0, 3, 0, 1], np.int32)
    s = T.summary_stats(
        T.host_totals({"min_distance": md, "qp_infeasible_steps": steps}), steps_per_trial=10
    )
    assert s == {
        "min_distance": 0.5,
        "min_distance_mean": pytest.approx(0.65),
        "qp_infeasible_steps": 4,
        "qp_infeasible_steps_max": 3,
        "qp_infeasible_fraction": pytest.approx(4 / 40),
        "qp_infeasible_trials": 2,
        "qp_infeasible_min_distance": 0.5,
    }
    index = np.array([12, 10, 11, 13])
    # the two smallest minimum distances (tie by trial number) and trial 10 (the sample)
    assert T.select_kept(md, index, 2, 1, first=10).tolist() == [1, 3]
    assert T.select_kept(md, index, 1, 2, first=10).tolist() == [1, 2]


def test_summarize_and_streaming_summary_agree_key_for_key():
    """One compiled program (unicycle, CBF-QP, 8 trials of 0.6 s in which the human crosses at
    once): the per-trial metrics through montecarlo.summarize, and the on-device totals through
    the streaming summary, give the same summary."""
    from cbfkit_mj.hsr import results, streaming
    from cbfkit_mj.hsr.results import ROBUSTNESS_NAMES, summarize

    s = replace(
        S,
        simulation={"duration": 0.6},
        human={"crossing_time": [1.0, 3.0], "aim_offset": [-0.5, 0.5]},
    )
    common = dict(
        seed=3, backend="unicycle", controller="cbf", chunk_size=8, keep_worst=0, keep_sample=0
    )
    kept = streaming.run_streaming(s, 8, keep_metrics=True, **common)
    totals = streaming.run_streaming(s, 8, keep_metrics=False, **common)
    a = summarize(kept.to_monte_carlo())
    b = totals.summary()
    timing = {"wall_s", "env_steps_per_s", "chunk_wall_s", "steady_env_steps_per_s"}
    extra = {"chunk_size", "n_devices", "trajectory_wall_s", "peak_device_bytes", "agents"}
    assert set(b) - timing - extra == set(results.TOTALS_SUMMARY_KEYS)
    # the agents section: from the totals merged over chunks, the same with or without the
    # per-trial metrics (tests/test_crowd_fleet.py checks it against run_monte_carlo's)
    assert b["agents"] == kept.summary()["agents"]
    assert b["agents"]["robots"][0]["goal_reached"] == int(kept.metrics["goal_reached"].sum())
    assert set(a) - timing == set(results.TOTALS_SUMMARY_KEYS)  # no robustness: no trajectories
    assert not set(ROBUSTNESS_NAMES) & set(kept.metrics)
    for key in results.TOTALS_SUMMARY_KEYS:
        x, y = a[key], b[key]
        assert type(y) is type(x), key
        if isinstance(x, float | list):  # float32 sums on the device, float64 on the host
            assert y == pytest.approx(x, rel=1e-6, abs=1e-7), key
        else:
            assert y == x, key
    # the summary's values are the per-trial metrics' (and the run exercises the new ones)
    m = kept.metrics
    assert a["controller"] == "cbf"
    assert a["safe_set_violations"] == int(m["safe_set_violation"].sum()) > 0
    assert a["safe_set_violation_rate_ci95"] == pytest.approx(
        _wilson_closed_form(a["safe_set_violations"], 8)
    )
    np.testing.assert_array_equal(m["safe_set_violation"], m["min_distance"] < s.safe_distance)
    np.testing.assert_allclose(
        m["safe_set_violation_depth"],
        np.maximum(s.safe_distance - m["min_distance"], 0.0),
        atol=1e-6,
    )
    assert a["safe_set_violation_depth_max"] == pytest.approx(
        s.safe_distance - a["min_distance"], abs=1e-6
    )
    assert a["fallback_brake_steps"] == int(m["fallback_brake_steps"].sum()) > 0
    # an infeasible QP always brakes (passive safety): one fallback step per infeasible step
    np.testing.assert_array_equal(m["fallback_brake_steps"], m["qp_infeasible_steps"])
    assert a["collisions_robot_moving"] <= a["collisions"]
    assert "braked toward a stop" in a["qp_infeasible_explanation"]
