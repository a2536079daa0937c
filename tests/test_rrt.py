"""RRT* on maps of circles and rectangles: collision-free paths (checked densely, independently
of the planner's exact checks), end points, cost monotone in the iterations (the tree's), near
straight-line cost, determinism, no-path results; the waypoint controller under the CBF-QP."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cbfkit_mj import estimators, integration, sensors, simulator
from cbfkit_mj.certificates import circle_obstacle, concatenate_certificates, linear_class_k
from cbfkit_mj.certificates.package import collection_from_function
from cbfkit_mj.controllers import vanilla_cbf_clf_qp_controller
from cbfkit_mj.planners.rrt import (
    RRTConfig,
    make_world,
    path_length,
    plan_rrt_star,
    segment_clearance,
)
from cbfkit_mj.planners.waypoints import waypoint_controller
from cbfkit_mj.systems import kinematic_unicycle

WORLD = make_world(
    (0.0, 10.0, 0.0, 8.0),
    circles=[((3.0, 4.0), 1.0), ((6.5, 2.0), 0.8), ((2.0, 1.5), 0.5)],
    rectangles=[((5.0, 5.5), (0.4, 2.0), 0.3), ((8.0, 5.0), (1.0, 0.3)), ((4.5, 1.0), (0.3, 1.0))],
)
START, GOAL = np.array([0.5, 0.5]), np.array([9.5, 7.5])
RADIUS = 0.2


def _dense_clearance(world, path, step=1e-3):
    """Least clearance [m] of a polyline, from points every ``step`` m: distance to each disc
    and to each rectangle (in its frame), and to the walls of the bounds."""
    pts = [
        a + (b - a) * s[:, None]
        for a, b in zip(path[:-1], path[1:], strict=True)
        for s in [np.linspace(0.0, 1.0, max(2, int(np.linalg.norm(b - a) / step) + 1))]
    ]
    p = np.concatenate(pts)
    x0, x1, y0, y1 = world.bounds
    out = np.min(np.stack([p[:, 0] - x0, x1 - p[:, 0], p[:, 1] - y0, y1 - p[:, 1]]))
    for c in world.circles:
        out = min(out, (np.linalg.norm(p - np.array(c.center), axis=1) - c.radius).min())
    for r in world.rectangles:
        co, si = np.cos(r.angle), np.sin(r.angle)
        q = p - np.array(r.center)
        q = np.stack([co * q[:, 0] + si * q[:, 1], -si * q[:, 0] + co * q[:, 1]], 1)
        out_d = np.linalg.norm(np.maximum(np.abs(q) - np.array(r.half_size), 0.0), axis=1)
        inside = np.all(np.abs(q) <= np.array(r.half_size), axis=1)
        out = min(out, np.where(inside, -1.0, out_d).min())
    return out


@pytest.fixture(scope="module")
def plans():
    key = jax.random.key(0)
    cfg = lambda it: RRTConfig(iterations=it, robot_radius=RADIUS)  # noqa: E731
    return {it: plan_rrt_star(WORLD, START, GOAL, key, cfg(it)) for it in (300, 700, 1500)}


def test_path_is_collision_free_and_connects_start_to_goal(plans):
    for plan in plans.values():
        assert plan.found
        np.testing.assert_array_equal(plan.path[0], START)
        np.testing.assert_array_equal(plan.path[-1], GOAL)
        np.testing.assert_array_equal(plan.raw_path[0], START)
        np.testing.assert_array_equal(plan.raw_path[-1], GOAL)
        assert _dense_clearance(WORLD, plan.path) >= RADIUS - 1e-9
        assert _dense_clearance(WORLD, plan.raw_path) >= RADIUS - 1e-9
        assert abs(plan.cost - path_length(plan.path)) < 1e-9
        assert plan.cost <= plan.raw_cost + 1e-9
        assert len(plan.path) >= 3, "the map blocks the straight line"


def test_tree_cost_never_increases_with_iterations(plans):
    """Same key: a shorter run is a prefix of a longer one, so the tree's best cost is
    non-increasing. (The shortcut path's cost has no such guarantee; it is only <= raw.)"""
    raw = [plans[it].raw_cost for it in sorted(plans)]
    assert all(b <= a + 1e-12 for a, b in zip(raw, raw[1:], strict=False))
    assert raw[-1] < raw[0], "more iterations should improve this map's path"
    # the tree costs are the path lengths through the parents
    p = plans[1500]
    i = np.arange(1, len(p.nodes))
    np.testing.assert_allclose(
        p.costs[i],
        p.costs[p.parents[i]] + np.linalg.norm(p.nodes[i] - p.nodes[p.parents[i]], axis=1),
    )


def test_same_key_same_path_other_key_other_tree(plans):
    cfg = RRTConfig(iterations=300, robot_radius=RADIUS)
    again = plan_rrt_star(WORLD, START, GOAL, jax.random.key(0), cfg)
    np.testing.assert_array_equal(again.path, plans[300].path)
    np.testing.assert_array_equal(again.nodes, plans[300].nodes)
    other = plan_rrt_star(WORLD, START, GOAL, jax.random.key(1), cfg)
    assert other.nodes.shape != again.nodes.shape or not np.array_equal(other.nodes, again.nodes)


def test_near_straight_line_costs():
    empty = make_world((0.0, 10.0, 0.0, 8.0))
    plan = plan_rrt_star(empty, START, GOAL, jax.random.key(3), RRTConfig(iterations=50))
    assert abs(plan.cost - np.linalg.norm(GOAL - START)) < 1e-9
    # a small disc on the line: the detour is tiny; the tree alone gets within 5 %
    mid = 0.5 * (START + GOAL)
    world = make_world((0.0, 10.0, 0.0, 8.0), circles=[(tuple(mid), 0.1)])
    plan = plan_rrt_star(world, START, GOAL, jax.random.key(3), RRTConfig(iterations=1500))
    line = np.linalg.norm(GOAL - START)
    assert plan.found and plan.cost < line * 1.01 and plan.raw_cost < line * 1.05
    assert _dense_clearance(world, plan.path) >= 0.0


def test_infeasible_goal_and_no_path():
    with pytest.raises(ValueError, match="goal"):
        plan_rrt_star(WORLD, START, (3.0, 4.0), jax.random.key(0), RRTConfig(robot_radius=0.1))
    with pytest.raises(ValueError, match="start"):
        plan_rrt_star(WORLD, (3.0, 4.95), GOAL, jax.random.key(0), RRTConfig(robot_radius=0.1))
    # a goal walled in by four rectangles: free but unreachable
    cage = make_world(
        (0.0, 6.0, 0.0, 6.0),
        rectangles=[((4.5, 3.0), (0.1, 1.1)), ((2.5, 3.0), (0.1, 1.1)),
                    ((3.5, 4.0), (1.1, 0.1)), ((3.5, 2.0), (1.1, 0.1))],
    )  # fmt: skip
    plan = plan_rrt_star(cage, (0.5, 0.5), (3.5, 3.0), jax.random.key(0), RRTConfig(iterations=300))
    assert not plan.found and plan.cost == np.inf and plan.path.shape == (0, 2)


def test_segment_clearance_closed_forms():
    world = make_world((-5, 5, -5, 5), circles=[((0.0, 0.0), 1.0)],
                       rectangles=[((3.0, 0.0), (0.5, 1.0), np.pi / 2)])  # fmt: skip
    # a horizontal segment at y = 2 passes 1 m above the disc; the rotated box spans y in +-0.5
    assert abs(float(segment_clearance(world, (-2.0, 2.0), (1.0, 2.0))) - 1.0) < 1e-12
    assert abs(float(segment_clearance(world, (2.0, 1.0), (4.0, 1.0))) - 0.5) < 1e-12
    assert float(segment_clearance(world, (2.0, 0.0), (4.0, 0.0))) == -np.inf
    assert abs(float(segment_clearance(world, (-1.5, 0.5), (1.5, 0.5))) + 0.5) < 1e-12
    # corner-to-segment case: the corner (4, 0.5) of the box is nearest to this diagonal
    d = float(segment_clearance(world, (4.5, 0.5), (4.0, 1.0)))
    assert abs(d - np.sqrt(0.125)) < 1e-12


def test_bad_config():
    bad = [
        ({"iterations": 0}, "iterations"),
        ({"step_size": 0}, "step_size"),
        ({"goal_bias": 1.0}, "goal_bias"),
        ({"robot_radius": -1}, "robot_radius"),
    ]
    for kwargs, field in bad:
        with pytest.raises(ValueError, match=field):
            RRTConfig(**kwargs)
    with pytest.raises(ValueError, match="bounds"):
        make_world((1.0, 0.0, 0.0, 1.0))


def test_waypoint_controller_under_cbf_qp_follows_the_plan():
    """A kinematic unicycle follows the RRT* path with the CBF-QP (a disc barrier per circle on
    a look-ahead point ``ell`` ahead, so that the turn rate enters) and reaches the goal. The
    plan keeps ``RADIUS + 2 ell + 0.05`` from the obstacles, so that it does not fight the
    barriers."""
    ell = 0.1
    cfg = RRTConfig(iterations=800, robot_radius=RADIUS + 2 * ell + 0.05)
    path = plan_rrt_star(WORLD, START, GOAL, jax.random.key(0), cfg).path
    dyn = kinematic_unicycle()
    nominal = waypoint_controller(path, "kinematic", switch_radius=0.3, v_max=1.0)

    def disc(c, r):
        def h(t, x):
            q = x[:2] + ell * jnp.stack([jnp.cos(x[2]), jnp.sin(x[2])]) - jnp.asarray(c)
            return jnp.dot(q, q) - r**2

        return collection_from_function(h, linear_class_k(2.0), 3)

    bars = concatenate_certificates(
        *[disc(c.center, c.radius + RADIUS + ell) for c in WORLD.circles]
    )
    ctrl = vanilla_cbf_clf_qp_controller(jnp.array([1.0, 3.0]), nominal, dyn, bars)
    x0 = jnp.array([*START, np.arctan2(*(path[1] - path[0])[::-1])])
    x, u, _, _, keys, vals = simulator.execute(
        x0=x0, dt=0.02, num_steps=900, dynamics=dyn, integrator=integration.forward_euler,
        controller=ctrl, sensor=sensors.perfect, estimator=estimators.naive,
    )  # fmt: skip
    data = dict(zip(keys, vals, strict=True))
    assert np.linalg.norm(np.asarray(x[-1, :2]) - GOAL) < 0.1
    for c in WORLD.circles:
        h = np.asarray(jax.vmap(circle_obstacle(c.center, c.radius + RADIUS), (None, 0))(0.0, x))
        assert h.min() >= 0.0
    assert np.all(np.asarray(data["status"]) == 0)
    # the robot (its disc) stays clear of every obstacle, rectangles included
    assert _dense_clearance(WORLD, np.asarray(x[:, :2])) >= RADIUS - 1e-3
    # the target waypoint only advances along the run
    idx = np.asarray(jax.vmap(nominal)(jnp.zeros(len(x)), x)[1]["index"])
    assert np.all(np.diff(idx) >= 0) and idx[-1] == len(path) - 1
