"""Crowds: the people's plans (sample_crowd), their state (crowd_step) and the social-force
walker, against closed forms and symmetries; the shipped crowd and fleet scenarios."""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cbfkit_mj.hsr import constants as C
from cbfkit_mj.hsr import humans as H
from cbfkit_mj.hsr.scenario import HUMAN_MODELS, Scenario, load_scenario, parse_scenario, replace
from cbfkit_mj.hsr.social_force import ARRIVAL_RADIUS, Walkers, social_step

DT = 0.01
OPEN = {"xmin": -20.0, "xmax": 20.0, "ymin": -20.0, "ymax": 20.0}  # walls out of reach


def _walkers(h: int, speed: float = 0.5, **kw: float) -> Walkers:
    base = dict(
        radius=0.25,
        speed=speed,
        relaxation_time=0.5,
        repulsion=2.0,
        repulsion_range=0.3,
        wall_repulsion=2.0,
        wall_range=0.2,
        max_speed_factor=1.3,
    )
    base.update(kw)
    return Walkers(**{k: jnp.full((h,), v, jnp.float32) for k, v in base.items()})


def _plan(routes: np.ndarray, walkers: Walkers, walls=(-20.0, 20.0, -20.0, 20.0)) -> H.CrowdPlan:
    """A plan of social walkers on the given routes ``(H, K, 2)``."""
    routes = jnp.asarray(routes, jnp.float32)
    h, k = routes.shape[:2]
    times = jnp.broadcast_to(jnp.arange(k, dtype=jnp.float32), (h, k))
    return H.CrowdPlan(
        paths=H.HumanPath(routes, times),
        social=jnp.ones(h, bool),
        stops=jnp.zeros(h, bool),
        route=jnp.full(h, k, jnp.int32),
        walls=jnp.asarray(walls, jnp.float32),
        **walkers._asdict(),
    )


@functools.partial(jax.jit, static_argnums=1)
def _run(plan: H.CrowdPlan, steps: int, robots: jax.Array) -> jax.Array:
    def body(state, k):
        nxt = H.crowd_step(plan, state, k.astype(jnp.float32) * DT, DT, robots, C.BASE_RADIUS)
        return nxt, nxt

    s0 = H.crowd_state0(plan)
    return jnp.concatenate([s0[None], jax.lax.scan(body, s0, jnp.arange(steps))[1]])


def _roll(plan: H.CrowdPlan, steps: int, robots: np.ndarray | None = None) -> np.ndarray:
    """``(steps + 1, H, 5)`` states from ``crowd_state0`` with robots standing at ``robots``."""
    robots = np.zeros((0, 2)) if robots is None else robots
    return np.asarray(_run(plan, steps, jnp.asarray(robots, jnp.float32)))


def _person(paths: H.HumanPath, j: int) -> H.HumanPath:
    return H.HumanPath(paths.points[j], paths.times[j])


def _read(fn, path: H.HumanPath, ts: jax.Array) -> np.ndarray:
    return np.asarray(jax.vmap(fn, in_axes=(None, 0))(path, ts))


def _check_padded(padded: H.HumanPath, own: H.HumanPath, ts: jax.Array, t_end: float) -> None:
    """``padded`` reads as ``own`` at the times ``ts``: bit for bit off ``own``'s last time
    (where interpolation may differ in the last bit), within 1e-5 m there."""
    k0 = own.times.shape[0]
    np.testing.assert_array_equal(padded.points[:k0], own.points)
    assert np.all(np.diff(np.asarray(padded.times)) > 0)
    if padded.times.shape[0] > k0:
        assert float(padded.times[k0]) > max(t_end, float(own.times[-1]))
    pos, ref = _read(H.human_position, padded, ts), _read(H.human_position, own, ts)
    off_end = np.asarray(ts != own.times[-1])
    np.testing.assert_array_equal(pos[off_end], ref[off_end])
    np.testing.assert_allclose(pos, ref, atol=1e-5)
    np.testing.assert_array_equal(
        _read(H.human_velocity, padded, ts), _read(H.human_velocity, own, ts)
    )
    later = jnp.asarray([t_end, t_end + 15.0, float(padded.times[-1]) + 1.0], jnp.float32)
    np.testing.assert_allclose(
        _read(H.human_position, padded, later), _read(H.human_position, own, later), atol=1e-5
    )


# --- plans ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("model", HUMAN_MODELS)
def test_one_person_draws_exactly_as_sample_human(model):
    s = replace(Scenario(), human={"model": model})
    for seed in range(3):
        key = jax.random.key(seed)
        start = jnp.array([0.03, -0.02], jnp.float32)
        path = H.sample_human(key, s, robot_start=start)
        plan = H.sample_crowd(key, s, start[None])
        np.testing.assert_array_equal(plan.paths.points[0], path.points)
        np.testing.assert_array_equal(plan.paths.times[0], path.times)
        # one [[humans]] entry equal to the template draws the same numbers
        entry = H.sample_crowd(key, replace(s, humans=[{}]), start[None])
        np.testing.assert_array_equal(entry.paths.points, plan.paths.points)
        # the people's state on the path is human_position / human_velocity, bit for bit
        if model != "social_force":
            state = H.crowd_state0(plan)
            for k in (0, 1, 750, 1999):
                t = jnp.float32(k * DT)
                state = H.crowd_step(plan, state, t, DT, jnp.zeros((1, 2)), C.BASE_RADIUS)
                np.testing.assert_array_equal(
                    H.crowd_position(state)[0], H.human_position(path, t + DT)
                )
                np.testing.assert_array_equal(
                    H.crowd_velocity(state)[0], H.human_velocity(path, t + DT)
                )


def test_several_people_draw_from_fold_in_with_their_own_entries():
    s = replace(
        Scenario(),
        human={"model": "waypoints", "n_waypoints": 5},
        humans=[{"model": "careless"}, {}, {"model": "crossing", "radius": 0.3}],
    )
    key = jax.random.key(11)
    starts = jnp.array([[0.02, 0.01]], jnp.float32)
    plan = H.sample_crowd(key, s, starts)
    assert plan.paths.points.shape == (3, 5, 2) and plan.paths.times.shape == (3, 5)
    np.testing.assert_array_equal(plan.route, [2, 5, 3])
    np.testing.assert_allclose(plan.radius, [0.25, 0.25, 0.3])
    assert plan.walkers.radius is plan.radius
    t_grid = jnp.arange(s.simulation.num_steps + 1, dtype=jnp.float32) * DT
    for j, h in enumerate(s.humans):
        own = H.sample_human(jax.random.fold_in(key, j), s, starts[0], human=h)
        _check_padded(_person(plan.paths, j), own, t_grid, s.simulation.duration)
    # the careless person aims at robot 0's nominal path from robot 0's actual start
    assert not np.array_equal(
        H.sample_crowd(key, s, starts + 0.01).paths.points[0], plan.paths.points[0]
    )


def test_plans_jit_vmap_and_are_pure_functions_of_the_key():
    s = load_scenario("hsr_crowd")
    draw = _drawer(s)
    starts, a = _draws("hsr_crowd")
    b = draw(jax.random.split(jax.random.key(0), len(starts)), jnp.asarray(starts))
    jax.tree.map(np.testing.assert_array_equal, a, b)  # same keys, same plans
    keys = jax.random.split(jax.random.key(0), len(starts))
    one = H.sample_crowd(keys[3], s, jnp.asarray(starts[3]))  # one trial, not batched
    jax.tree.map(lambda x, y: np.testing.assert_allclose(x[3], y, rtol=1e-6, atol=1e-6), a, one)
    c = draw(jax.random.split(jax.random.key(6), len(starts)), jnp.asarray(starts))
    assert not np.allclose(a.paths.points, c.paths.points)
    few = jax.tree.map(lambda x: x[:8], a)
    states = jax.jit(jax.vmap(H.crowd_state0))(few)
    step = jax.jit(jax.vmap(H.crowd_step, in_axes=(0, 0, None, None, 0, None)))
    nxt = step(few, states, jnp.float32(0.0), DT, jnp.asarray(starts[:8]), C.BASE_RADIUS)
    assert nxt.shape == (8, 8, 5) and np.all(np.isfinite(nxt))


# --- the social-force walker -------------------------------------------------------------------


def test_lone_walker_reaches_its_points_at_its_desired_speed():
    # closed form from rest: s(t) = v0 (t - tau (1 - exp(-t / tau))), so the walker is within
    # ARRIVAL_RADIUS of a point L away at t = (L - ARRIVAL_RADIUS) / v0 + tau (e^(-t/tau) ~ 0)
    v0, tau = 0.5, 0.5
    route = np.array([[[0.0, 0.0], [5.0, 0.0], [5.0, 4.0]]])
    states = _roll(_plan(route, _walkers(1, v0, relaxation_time=tau)), 3000)
    w = states[:, 0, 4]
    t_first = np.argmax(w == 2) * DT
    assert t_first == pytest.approx((5.0 - ARRIVAL_RADIUS) / v0 + tau, abs=0.03)
    mid = int(6.0 / DT)  # well after the relaxation, before the first point
    assert np.linalg.norm(states[mid, 0, 2:4]) == pytest.approx(v0, rel=1e-3)
    np.testing.assert_allclose(states[mid, 0, 1], 0.0, atol=1e-6)  # straight at the point
    # it turns at the first point, walks the second leg at v0 and stops at the last point
    assert np.all(np.diff(w) >= 0) and w[-1] == 2
    np.testing.assert_allclose(states[-1, 0, :2], [5.0, 4.0], atol=0.02)
    assert np.linalg.norm(states[-1, 0, 2:4]) < 0.01
    assert np.max(np.linalg.norm(states[:, 0, 2:4], axis=-1)) <= 1.3 * v0 + 1e-5


def test_walker_speed_is_capped():
    route = np.array([[[0.0, 0.0], [10.0, 0.0]]])
    plan = _plan(route, _walkers(1, 0.5, relaxation_time=0.05, max_speed_factor=1.0))
    state = H.crowd_state0(plan).at[0, 2].set(3.0)  # pushed to 3 m/s
    nxt = H.crowd_step(plan, state, jnp.float32(0.0), DT, jnp.zeros((0, 2)), C.BASE_RADIUS)
    assert float(jnp.linalg.norm(nxt[0, 2:4])) == pytest.approx(0.5, rel=1e-5)


@pytest.mark.parametrize("v0", [0.4, 0.6])
def test_walkers_heading_at_each_other_deviate_and_keep_apart(v0):
    # 6 m apart, 0.1 m off a head-on course: the walkers step aside and pass each other
    route = np.array([[[-3.0, 0.05], [6.0, 0.05]], [[3.0, -0.05], [-6.0, -0.05]]])
    states = _roll(_plan(route, _walkers(2, v0)), 4000)
    xy = states[:, :, :2]
    gap = np.linalg.norm(xy[:, 0] - xy[:, 1], axis=-1)
    assert gap.min() > 2 * 0.25  # never touching
    passing = np.argmin(np.abs(xy[:, 0, 0] - xy[:, 1, 0]))
    assert xy[passing, 0, 1] > 0.2 and xy[passing, 1, 1] < -0.2  # each stepped to its side
    # symmetric under the half-turn that swaps them
    np.testing.assert_allclose(xy[:, 0], -xy[:, 1], atol=1e-4)
    assert xy[-1, 0, 0] > 5.5 and xy[-1, 1, 0] < -5.5  # both got past


def test_repulsion_from_a_robot_is_symmetric_under_mirroring():
    route = np.array([[[-3.0, 0.0], [3.0, 0.0]]])
    plan = _plan(route, _walkers(1, 0.5))
    above = _roll(plan, 1500, robots=np.array([[0.0, 0.35]]))
    below = _roll(plan, 1500, robots=np.array([[0.0, -0.35]]))
    np.testing.assert_allclose(above[..., 0], below[..., 0], atol=1e-5)
    np.testing.assert_allclose(above[..., 1], -below[..., 1], atol=1e-5)
    assert above[:, 0, 1].min() < -0.2  # the robot above pushed the walker down
    alone = _roll(plan, 1500)
    np.testing.assert_allclose(alone[:, 0, 1], 0.0, atol=1e-6)
    # kept off the robot's base
    d = np.linalg.norm(above[:, 0, :2] - np.array([0.0, 0.35]), axis=-1)
    assert d.min() > C.BASE_RADIUS + 0.25


def test_walls_keep_a_walker_inside():
    # a route along the wall: the walker is held off it
    route = np.array([[[0.0, 0.0], [4.0, 0.95], [8.0, 0.95]]])
    states = _roll(_plan(route, _walkers(1, 0.6), walls=(-1.0, 9.0, -1.0, 1.0)), 3000)
    assert states[:, 0, 1].max() < 1.0 - 0.25 + 0.05
    assert states[-1, 0, 4] == 2  # it gave the unreachable points up and went on


def test_no_nan_when_people_coincide():
    route = np.array(
        [[[1.0, 1.0], [5.0, 1.0]], [[1.0, 1.0], [-5.0, 1.0]], [[1.0, 1.0], [1.0, 6.0]]]
    )
    states = _roll(_plan(route, _walkers(3, 0.5)), 300, robots=np.array([[1.0, 1.0]]))
    assert np.all(np.isfinite(states))
    xy = states[:, :, :2]
    first = np.linalg.norm(xy[1] - xy[1][:, None], axis=-1)[np.triu_indices(3, 1)]
    last = np.linalg.norm(xy[-1] - xy[-1][:, None], axis=-1)[np.triu_indices(3, 1)]
    assert np.all(last > first)  # pushed apart
    # the push itself is finite at zero distance (float32, exponents capped)
    xy0 = jnp.ones((2, 2), jnp.float32)
    x1, v1 = social_step(
        xy0,
        jnp.zeros((2, 2)),
        xy0 + 1.0,
        jnp.zeros(2, bool),
        _walkers(2, 0.5, repulsion_range=0.001),
        jnp.ones((1, 2)),
        jnp.float32(C.BASE_RADIUS),
        jnp.array([-5.0, 5.0, -5.0, 5.0]),
        jnp.float32(DT),
    )
    assert np.all(np.isfinite(x1)) and np.all(np.isfinite(v1))


def test_path_people_ignore_everyone_and_social_walkers_react_to_them():
    s = replace(
        Scenario(),
        corridor=OPEN,
        human={"model": "static", "region": [2.0, 2.0001, 0.0, 0.0001]},
        humans=[{}, {"model": "social_force", "region": [1.0, 1.0001, 0.0, 0.0001]}],
    )
    plan = H.sample_crowd(jax.random.key(0), s, jnp.zeros((1, 2)))
    # a route through the standing person: the walker goes around and keeps clear of them
    plan = plan._replace(
        paths=plan.paths._replace(points=plan.paths.points.at[1, 1].set(jnp.array([4.0, 0.05]))),
        route=plan.route.at[1].set(2),
    )
    states = _roll(plan, 3000)
    assert np.all(states[:, 0, :2] == states[0, 0, :2])  # standing still
    d = np.linalg.norm(states[:, 1, :2] - states[:, 0, :2], axis=-1)
    assert d.min() > 0.5
    assert states[-1, 1, 0] > 3.5


@jax.jit
def _run_moving(plan: H.CrowdPlan, robots: jax.Array) -> jax.Array:
    """``(T + 1, H, 5)`` states with the robots at ``robots[k] (M, 2)`` during step ``k``."""

    def body(state, xs):
        k, r = xs
        nxt = H.crowd_step(plan, state, k.astype(jnp.float32) * DT, DT, r, C.BASE_RADIUS)
        return nxt, nxt

    s0 = H.crowd_state0(plan)
    steps = jnp.arange(robots.shape[0])
    return jnp.concatenate([s0[None], jax.lax.scan(body, s0, (steps, robots))[1]])


def _walker_at_a_robot(stops: bool) -> H.CrowdPlan:
    """One path-based person walking ``(0, 0) -> (4, 0)`` at 1 m/s from ``t = 0``."""
    plan = _plan(np.array([[[0.0, 0.0], [4.0, 0.0]]]), _walkers(1))
    times = jnp.array([[0.0, 4.0]], jnp.float32)
    return plan._replace(
        paths=plan.paths._replace(times=times), social=jnp.zeros(1, bool), stops=jnp.array([stops])
    )


def test_a_person_that_stops_for_robots_waits_short_of_contact_then_walks_on_late():
    reach = C.BASE_RADIUS + 0.25  # contact distance of base and person
    blocked, away = 300, 500  # the robot stands at (2, 0) for 3 s, then 3 m aside
    robots = np.zeros((blocked + away, 1, 2), np.float32)
    robots[:blocked] = [2.0, 0.0]
    robots[blocked:] = [2.0, 3.0]
    ghost = np.asarray(_run_moving(_walker_at_a_robot(False), jnp.asarray(robots)))
    wait = np.asarray(_run_moving(_walker_at_a_robot(True), jnp.asarray(robots)))
    # without it the person walks through the robot, on time
    assert np.min(np.abs(ghost[:, 0, 0] - 2.0)) < 0.01
    np.testing.assert_allclose(ghost[-1, 0, :2], [4.0, 0.0], atol=1e-6)
    # with it: it stops STOP_GAP clear of contact (within one step of 1 cm), velocity 0
    x = wait[: blocked + 1, 0, 0]
    gap = 2.0 - x - reach
    assert gap.min() >= H.STOP_GAP - 1e-5 and gap.min() < H.STOP_GAP + 0.01 + 1e-5
    held = wait[blocked, 0]
    np.testing.assert_array_equal(held[2:4], 0.0)
    t_stop = (2.0 - reach - gap.min()) / 1.0  # when it reached that point [s]
    assert held[4] == pytest.approx(blocked * DT - t_stop, abs=DT + 1e-5)  # the time waited
    # the robot leaves: it walks on at its speed, late by the time it waited
    after = wait[blocked + 1 :, 0]
    assert np.all(np.diff(after[:, 0]) >= 0) and after[-1, 0] == pytest.approx(4.0, abs=1e-5)
    arrive = blocked + 1 + int(np.argmax(after[:, 0] >= 4.0 - 1e-5))
    assert arrive * DT == pytest.approx(4.0 + held[4], abs=2 * DT)
    np.testing.assert_allclose(after[5, 2:4], [1.0, 0.0], atol=1e-5)


def test_a_waiting_person_may_step_away_from_a_robot():
    """Already inside the gap (the robot came to it), a step that opens the gap is taken."""
    plan = _walker_at_a_robot(True)
    robots = np.tile(np.array([[[-0.47, 0.0]]], np.float32), (50, 1, 1))  # just behind it
    states = np.asarray(_run_moving(plan, jnp.asarray(robots)))
    np.testing.assert_allclose(states[-1, 0, 0], 0.5, atol=1e-5)  # walked on from t = 0
    assert np.all(states[:, 0, 4] == 0.0)  # never waited


# --- the shipped scenarios ---------------------------------------------------------------------


@functools.cache
def _drawer(s: Scenario):
    return jax.jit(jax.vmap(lambda k, r: H.sample_crowd(k, s, r)))


@functools.cache
def _draws(name: str, n: int = 256) -> tuple[np.ndarray, H.CrowdPlan]:
    """``(starts (n, M, 2), plans)``: the robots' jittered starts and the people's plans of
    trials drawn from key 0."""
    s = load_scenario(name)
    rng = np.random.default_rng(0)
    out = []
    for fr in s.fleet:
        start = np.asarray(fr.robot.start[:2])
        jit = np.asarray(fr.robot.start_jitter[:2])
        out.append(start + rng.uniform(-1, 1, (n, 2)) * jit)
    starts = np.stack(out, axis=1).astype(np.float32)
    keys = jax.random.split(jax.random.key(0), n)
    return starts, _drawer(s)(keys, jnp.asarray(starts))


@pytest.mark.parametrize("name", ["hsr_crowd", "hsr_fleet"])
def test_people_start_clear_of_every_robot(name):
    s = load_scenario(name)
    starts, plans = _draws(name)
    xy0 = np.asarray(jax.vmap(H.crowd_state0)(plans))[:, :, :2]  # (n, H, 2)
    d = np.linalg.norm(xy0[:, :, None] - starts[:, None], axis=-1)  # (n, H, M)
    safe = np.asarray(s.safe_distances)[None, :, None]
    assert np.all(d >= safe)


def test_crowd_scenario_careless_people_meet_the_nominal_robot():
    s = load_scenario("hsr_crowd")
    assert len(s.people) == 8 and s.controller.kind == "robust_cbf"
    models = [h.model for h in s.people]
    assert models.count("careless") == 3 and {"crossing", "social_force", "static"} <= set(models)
    c = s.corridor
    assert (c.xmax - c.xmin, c.ymax - c.ymin) == (10.0, 4.0)
    length = math.dist(s.robot.start[:2], s.goal.position)
    assert length / s.robot.v_max < s.simulation.duration - 20.0  # time for detours
    # the standing people are off the robot's line by more than the settled robust tube's
    # disc (R + 3 sigma_p + 3 s * 3 sigma_v = 1.17 m): the robot passes them without stopping
    for h in (h for h in s.people if h.model == "static"):
        assert min(abs(h.region[2]), abs(h.region[3])) > 1.2
    starts, plans = _draws("hsr_crowd")
    t = jnp.arange(0.0, s.simulation.duration, 0.05, dtype=jnp.float32)
    # the nominal robot from its jittered start, along the start-goal direction (+x)
    along = np.stack([np.asarray(H.nominal_progress(s, t)), np.zeros(t.shape)], axis=-1)
    robot = starts[:, 0][:, None] + along[None]  # (n, T, 2)
    careless = [j for j, m in enumerate(models) if m == "careless"]
    meet_times = []
    for j in careless:
        path = H.HumanPath(plans.paths.points[:, j], plans.paths.times[:, j])
        pos = np.asarray(
            jax.vmap(jax.vmap(H.human_position, in_axes=(None, 0)), (0, None))(path, t)
        )
        d = np.linalg.norm(pos - robot, axis=-1)
        assert np.all(d.min(axis=1) < s.collision_distances[j])  # every trial: they meet
        meet_times.append(np.median(np.asarray(t)[d.argmin(axis=1)]))
    assert np.all(np.diff(meet_times) > 5.0)  # at different times down the corridor


def test_fleet_scenario_paths_cross_near_the_centre():
    s = load_scenario("hsr_fleet")
    assert len(s.fleet) == 3 and len(s.people) == 1 and s.people[0].model == "crossing"
    assert s.fleet_options.coordination == "decentralised"
    lines = []
    for fr in s.fleet:
        a = np.asarray(fr.robot.start[:2])
        b = np.asarray(fr.goal.position)
        assert 4.5 < np.linalg.norm(b - a) < 5.5
        heading = np.arctan2(*(b - a)[::-1])
        assert fr.robot.start[2] == pytest.approx(heading, abs=1e-3)  # facing the goal
        lines.append((a, b))
    for i in range(3):
        for k in range(i + 1, 3):
            (a, b), (p, q) = lines[i], lines[k]
            # the intersection of the two segments
            m = np.column_stack([b - a, p - q])
            u, w = np.linalg.solve(m, p - a)
            assert 0 < u < 1 and 0 < w < 1
            assert np.linalg.norm(a + u * (b - a)) < 0.5  # near the centre
            assert abs(u - w) < 0.1  # reached at about the same time by both nominal robots
    # the nominal robots all reach the centre within a second of each other
    arrive = [np.linalg.norm(a) / s.fleet[i].robot.v_max for i, (a, _) in enumerate(lines)]
    assert max(arrive) - min(arrive) < 1.0
    assert parse_scenario(s.to_dict()) == s


def test_in_the_closed_loop_people_that_stop_for_robots_never_walk_into_one():
    """``hsr_crowd`` on the unicycle (no contact physics: a person walks through a base), the
    same 32 trials with and without ``stops_for_robots``: without, people walk into the standing
    base; with, none comes closer than ``STOP_GAP`` beyond contact (within one 1 cm step)."""
    from cbfkit_mj.hsr.closed_loop import simulate
    from cbfkit_mj.hsr.trial_loop import trial_keys

    crowd = replace(load_scenario("hsr_crowd"), simulation={"duration": 40.0})
    stops = replace(crowd, human={"stops_for_robots": True})
    runs = [
        simulate(s, trial_keys(0, 32), "unicycle", "robust_cbf", record=False)
        for s in (crowd, stops)
    ]
    walk_on, wait = (r.metrics for r in runs)
    assert int(np.sum(walk_on.collision)) > 0 and not np.any(walk_on.collision_robot_moving)
    assert not np.any(wait.collision)
    reach = C.BASE_RADIUS + min(h.radius for h in stops.people)
    assert float(np.min(wait.min_distance)) >= reach + H.STOP_GAP - 0.011
