"""Human motion models: pure functions of a ``jax.random`` key and time.

Every model draws a piecewise-linear path: ``sample_human(key, scenario, robot_start)`` draws a
:class:`HumanPath` (``K`` waypoints and the times the human is at them) and
``human_position(path, t)`` / ``human_velocity(path, t)`` read it at any time. Before the first
time the human stands at the first waypoint, after the last at the last one. The number of
waypoints ``K`` is fixed by the model, so a batch of paths is one pytree and everything jits and
vmaps.

Models (``human.model`` of the ``[human]`` table or of a ``[[humans]]`` entry):

- ``"careless"`` (the paper's experiment): the human walks in a straight line at constant speed
  toward the point of robot 0's *nominal* path where that robot will be at ``crossing_time``
  (plus ``aim_offset`` along the path), arriving there at ``crossing_time``, and keeps going. It
  ignores the robots: under the nominal controller it and robot 0 meet.
- ``"crossing"``: the human stands at a random point beyond one corridor wall, waits
  ``start_delay`` and then walks straight across the corridor (direction tilted by
  ``approach_angle`` from the corridor's normal), not aimed at the robot.
- ``"waypoints"``: the human walks at constant speed through ``n_waypoints`` points drawn
  uniformly in the corridor (the first in its far half, away from robot 0's start), or in its
  ``region``.
- ``"static"``: the human stands at a random point of the corridor's far half (or ``region``).
- ``"social_force"``: a route of ``n_waypoints`` points drawn as the waypoints model draws them
  (kept ``radius + wall_range`` off the walls) and a desired speed drawn from ``speed``; the
  walker reacts to the other people, the robots and the walls
  (:mod:`cbfkit_mj.hsr.social_force`). Its path (``sample_human``) is the route at the desired
  speed: how it walks with no one around, less the relaxation to that speed.

The robot's nominal path is modelled as robot 0's start-goal line travelled with a trapezoidal
speed profile (accelerate at ``a_max`` to ``v_max``, cruise): the LQR nominal saturates at
those limits. Robot 0 is ``scenario.fleet[0]`` (the ``[robot]`` and ``[goal]`` tables without
``[[robots]]``).

**Crowds.** :func:`sample_crowd` draws the plans of all ``H`` people of a trial
(:class:`CrowdPlan`); their state (:data:`CrowdState`, ``(H, 5)``) starts at
:func:`crowd_state0` and moves by :func:`crowd_step`, one control step at a time: the
path-based people along their paths, the social walkers integrated.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from cbfkit_mj.hsr.scenario import Human, Scenario
from cbfkit_mj.hsr.scenario_fields import draw_boxes
from cbfkit_mj.hsr.social_force import ARRIVAL_RADIUS, Walkers, social_step, stalled


class HumanPath(NamedTuple):
    """Piecewise-linear path: ``points (K, 2)`` [m] reached at increasing ``times (K,)`` [s]."""

    points: jax.Array
    times: jax.Array


def human_position(path: HumanPath, t: jax.Array) -> jax.Array:
    """Position ``(2,)`` [m] at time ``t`` [s] (held before the first and after the last time)."""
    return jnp.stack(
        [jnp.interp(t, path.times, path.points[:, 0]), jnp.interp(t, path.times, path.points[:, 1])]
    )


def human_velocity(path: HumanPath, t: jax.Array) -> jax.Array:
    """Velocity ``(2,)`` [m/s] at time ``t`` [s]: that of the segment containing ``t`` (zero
    outside ``[times[0], times[-1]]``; right-continuous at the waypoints)."""
    k = path.times.shape[0]
    i = jnp.clip(jnp.searchsorted(path.times, t, side="right") - 1, 0, k - 2)
    dt = path.times[i + 1] - path.times[i]
    seg = (path.points[i + 1] - path.points[i]) / jnp.where(dt > 0, dt, 1.0)
    inside = (t >= path.times[0]) & (t < path.times[-1]) & (dt > 0)
    return jnp.where(inside, seg, 0.0)


def num_waypoints(scenario: Scenario, human: Human | None = None) -> int:
    """``K`` of a person's model (``human``, default ``scenario.human``; static: the same for
    every trial)."""
    h = scenario.human if human is None else human
    return {"careless": 2, "crossing": 3, "static": 2}.get(h.model, h.n_waypoints)


def nominal_progress(scenario: Scenario, t: jax.Array) -> jax.Array:
    """Distance [m] the nominal robot 0 has covered along its start-goal line at time ``t`` [s]
    (trapezoidal speed profile, capped at the line's length)."""
    lead = scenario.fleet[0]
    r = lead.robot
    gx, gy = lead.goal.position
    length = float(np.hypot(gx - r.start[0], gy - r.start[1]))
    t_acc = r.v_max / r.a_max
    s = jnp.where(t < t_acc, 0.5 * r.a_max * t**2, r.v_max * (t - 0.5 * t_acc))
    return jnp.clip(s, 0.0, length)


def _axes(scenario: Scenario) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Start point (2,), unit direction (2,) and left normal (2,) of robot 0's start-goal line
    (NumPy: static geometry)."""
    lead = scenario.fleet[0]
    sx, sy, _ = lead.robot.start
    gx, gy = lead.goal.position
    start = np.array([sx, sy])
    d = np.array([gx - sx, gy - sy])
    t_hat = d / np.linalg.norm(d)
    n_hat = np.array([-t_hat[1], t_hat[0]])
    return start, t_hat, n_hat


def _line_extent(scenario: Scenario) -> tuple[float, float]:
    """Length of the start-goal line [m] and the largest distance of a corridor corner from it."""
    c = scenario.corridor
    start, t_hat, n_hat = _axes(scenario)
    corners = np.array([[c.xmin, c.ymin], [c.xmin, c.ymax], [c.xmax, c.ymin], [c.xmax, c.ymax]])
    gx, gy = scenario.fleet[0].goal.position
    return float(np.hypot(gx - start[0], gy - start[1])), float(
        np.max(np.abs((corners - start) @ n_hat))
    )


def _uniform(key: jax.Array, bounds: tuple[float, float], shape: tuple[int, ...] = ()) -> jax.Array:
    return jax.random.uniform(key, shape, minval=bounds[0], maxval=bounds[1])


def sample_human(
    key: jax.Array,
    scenario: Scenario,
    robot_start: jax.Array | None = None,
    human: Human | None = None,
) -> HumanPath:
    """Draw one human path for ``scenario`` from ``key``.

    ``robot_start: (2,)`` [m], robot 0's actual base-centre start (after jitter), which the
    careless walker aims from; defaults to robot 0's nominal start. ``human``: the person (a
    ``[[humans]]`` entry), default ``scenario.human``. Returns a :class:`HumanPath` with
    ``K = num_waypoints(scenario, human)`` points.
    """
    return _sample(key, scenario, robot_start, human)[0]


def _sample(
    key: jax.Array, scenario: Scenario, robot_start: jax.Array | None, human: Human | None
) -> tuple[HumanPath, jax.Array]:
    """``(path, speed ())``: the path of :func:`sample_human` and the speed [m/s] drawn."""
    h = scenario.human if human is None else human
    t_end = scenario.simulation.duration
    start, t_hat, n_hat = _axes(scenario)
    lead = scenario.fleet[0].robot.start[:2]
    if robot_start is not None:
        start = jnp.asarray(robot_start, dtype=jnp.result_type(float))
    k_speed, k_time, k_aim, k_ang, k_side, k_pos, k_delay = jax.random.split(key, 7)
    speed = _uniform(k_speed, h.speed)
    side = jnp.where(jax.random.bernoulli(k_side), 1.0, -1.0)  # +1: comes from the left

    def walking_dir(angle: jax.Array) -> jax.Array:
        # toward the line from side `side`, tilted by `angle`
        base = -side * n_hat
        ca, sa = jnp.cos(angle), jnp.sin(angle)
        return jnp.array([ca * base[0] - sa * base[1], sa * base[0] + ca * base[1]])

    if h.model == "careless":
        t_c = _uniform(k_time, h.crossing_time)
        target = start + t_hat * (nominal_progress(scenario, t_c) + _uniform(k_aim, h.aim_offset))
        u = walking_dir(_uniform(k_ang, h.approach_angle))
        p0 = target - speed * t_c * u
        p1 = target + speed * (t_end - t_c) * u
        return HumanPath(jnp.stack([p0, p1]), jnp.array([0.0, t_end])), speed

    if h.model == "crossing":
        length, reach = _line_extent(scenario)
        u = walking_dir(_uniform(k_ang, h.approach_angle))
        cross = start + t_hat * _uniform(k_pos, (0.0, length))
        p0 = cross - u * (reach + 2 * h.radius) / jnp.abs(jnp.dot(u, n_hat))
        t1 = jnp.minimum(_uniform(k_delay, h.start_delay), t_end)
        p1 = p0 + speed * (t_end - t1) * u
        return HumanPath(jnp.stack([p0, p0, p1]), jnp.array([0.0, t1, t_end + 1e-6])), speed

    k = num_waypoints(scenario, h)
    first_box, rest_box = draw_boxes(scenario.corridor, lead, h)
    if h.model == "static":
        p = _uniform_box(k_pos, first_box, ())
        return HumanPath(jnp.stack([p, p]), jnp.array([0.0, t_end])), speed

    # waypoints, social_force
    k_first, k_rest = jax.random.split(k_pos)
    first = _uniform_box(k_first, first_box, ())
    rest = _uniform_box(k_rest, rest_box, (k - 1,))
    points = jnp.concatenate([first[None], rest], axis=0)
    seg = jnp.linalg.norm(jnp.diff(points, axis=0), axis=1)
    times = jnp.concatenate([jnp.zeros(1), jnp.cumsum(seg) / jnp.maximum(speed, 1e-6)])
    # strictly increasing times keep interp well defined for coincident waypoints
    times = times + jnp.arange(k) * 1e-6
    return HumanPath(points, times), speed


def _uniform_box(key: jax.Array, box: tuple[float, ...], shape: tuple[int, ...]) -> jax.Array:
    kx, ky = jax.random.split(key)
    x = jax.random.uniform(kx, shape, minval=box[0], maxval=box[1])
    y = jax.random.uniform(ky, shape, minval=box[2], maxval=box[3])
    return jnp.stack([x, y], axis=-1)


# --- crowds -------------------------------------------------------------------------------------

#: the people's state ``(H, 5)`` ``[x, y, vx, vy, w]``: position [m], velocity [m/s] and, for a
#: social walker, the index ``w`` of the route point it heads for (a float), for a path-based
#: person the time ``w`` [s] it has waited for robots (it is on its path at ``t - w``; 0 unless
#: it ``stops_for_robots``); :func:`crowd_position` and :func:`crowd_velocity` read it
CrowdState = jax.Array

#: [m] a person that ``stops_for_robots`` keeps this clear of a robot's base (beyond contact)
STOP_GAP = 0.05


class CrowdPlan(NamedTuple):
    """The ``H`` people of one trial.

    ``paths``: a :class:`HumanPath` stacked over the people, ``points (H, K, 2)`` [m], ``times
    (H, K)`` [s] (``K`` the largest of the people's; see :func:`pad_path`): a path-based
    person's path, a social walker's route at its desired speed. ``social (H,)`` bool: the
    social walkers. ``stops (H,)`` bool: the path-based people that wait for robots in their way
    (``stops_for_robots``). ``route (H,)`` int32: the number of route points of each path before
    its padding. ``walls (4,)`` ``[xmin, xmax, ymin, ymax]`` [m]: the corridor. Then the fields
    of :class:`~cbfkit_mj.hsr.social_force.Walkers`, each ``(H,)`` (:attr:`walkers` gathers
    them): ``radius`` [m] (every person's), ``speed`` [m/s] (the speed drawn from ``speed``: a
    social walker's desired speed), ``relaxation_time`` [s], ``repulsion`` [m/s^2],
    ``repulsion_range`` [m], ``wall_repulsion`` [m/s^2], ``wall_range`` [m],
    ``max_speed_factor``.
    """

    paths: HumanPath
    social: jax.Array
    stops: jax.Array
    route: jax.Array
    walls: jax.Array
    radius: jax.Array
    speed: jax.Array
    relaxation_time: jax.Array
    repulsion: jax.Array
    repulsion_range: jax.Array
    wall_repulsion: jax.Array
    wall_range: jax.Array
    max_speed_factor: jax.Array

    @property
    def walkers(self) -> Walkers:
        """The social walkers' parameters as :class:`~cbfkit_mj.hsr.social_force.Walkers`."""
        return Walkers(*(getattr(self, f) for f in Walkers._fields))


def pad_path(path: HumanPath, k: int, t_end: float) -> HumanPath:
    """``path`` (``K0 <= k`` points) padded to ``k`` points by repeating its last point at
    times 1 s, 2 s, ... after ``max(times[-1], t_end)``: ``human_position`` and
    ``human_velocity`` read the same values at every time (the padded segments do not move);
    at ``t = times[-1]`` itself the position may differ in its last bit (it is interpolated on
    the zero segment that follows instead of at the end of the last one)."""
    k0 = path.times.shape[0]
    if k0 == k:
        return path
    if k0 > k:
        raise ValueError(f"k must be >= the path's {k0} points, got {k}")
    last = jnp.maximum(path.times[-1], jnp.asarray(t_end, path.times.dtype))
    extra = last + jnp.arange(1, k - k0 + 1, dtype=path.times.dtype)
    points = jnp.concatenate([path.points, jnp.repeat(path.points[-1:], k - k0, axis=0)])
    return HumanPath(points, jnp.concatenate([path.times, extra]))


def sample_crowd(key: jax.Array, scenario: Scenario, robot_starts: jax.Array) -> CrowdPlan:
    """Draw the plans of the scenario's people (``scenario.people``) for one trial.

    ``robot_starts (M, 2)`` [m]: the robots' actual base-centre starts; careless people aim at
    robot 0's nominal path from ``robot_starts[0]`` (the other robots are not aimed at). One
    person draws from ``key`` exactly as ``sample_human(key, scenario, robot_starts[0])`` does;
    with ``H > 1`` person ``j`` draws from ``jax.random.fold_in(key, j)`` with its own
    ``[[humans]]`` entry. Returns a :class:`CrowdPlan`.
    """
    people = scenario.people
    lead = jnp.asarray(robot_starts)[0]
    if len(people) == 1:
        draws = [_sample(key, scenario, lead, scenario.humans[0] if scenario.humans else None)]
    else:
        draws = [
            _sample(jax.random.fold_in(key, j), scenario, lead, h) for j, h in enumerate(people)
        ]
    k = max(p.times.shape[0] for p, _ in draws)
    t_end = scenario.simulation.duration
    padded = [pad_path(p, k, t_end) for p, _ in draws]
    paths = HumanPath(jnp.stack([p.points for p in padded]), jnp.stack([p.times for p in padded]))
    dtype = paths.points.dtype

    def per_person(name: str) -> jax.Array:
        return jnp.stack([jnp.asarray(getattr(h, name), dtype) for h in people])

    c = scenario.corridor
    return CrowdPlan(
        paths=paths,
        social=jnp.asarray([h.model == "social_force" for h in people]),
        stops=jnp.asarray([h.stops_for_robots and h.model != "social_force" for h in people]),
        route=jnp.asarray([p.times.shape[0] for p, _ in draws], jnp.int32),
        walls=jnp.asarray([c.xmin, c.xmax, c.ymin, c.ymax], dtype),
        radius=per_person("radius"),
        speed=jnp.stack([jnp.asarray(v, dtype) for _, v in draws]),
        relaxation_time=per_person("relaxation_time"),
        repulsion=per_person("repulsion"),
        repulsion_range=per_person("repulsion_range"),
        wall_repulsion=per_person("wall_repulsion"),
        wall_range=per_person("wall_range"),
        max_speed_factor=per_person("max_speed_factor"),
    )


def on_paths(plan: CrowdPlan, t: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Positions and velocities ``(H, 2)`` of every person on its path at ``t`` [s]: one time
    ``()`` for all, or one per person ``(H,)``."""
    t_axis = 0 if jnp.ndim(t) else None
    pos = jax.vmap(human_position, in_axes=(0, t_axis))(plan.paths, t)
    vel = jax.vmap(human_velocity, in_axes=(0, t_axis))(plan.paths, t)
    return pos, vel


def crowd_state0(plan: CrowdPlan) -> CrowdState:
    """The people's state ``(H, 5)`` at ``t = 0``: the path-based people on their paths, the
    social walkers at rest at their first route point, heading for the second."""
    dtype = plan.paths.points.dtype
    pos, vel = on_paths(plan, jnp.zeros((), plan.paths.times.dtype))
    social = plan.social[:, None]
    xy = jnp.where(social, plan.paths.points[:, 0], pos)
    v = jnp.where(social, 0.0, vel)
    w = jnp.where(plan.social, 1.0, 0.0).astype(dtype)
    return jnp.concatenate([xy, v, w[:, None]], axis=-1).astype(dtype)


def crowd_step(
    plan: CrowdPlan,
    state: CrowdState,
    t: jax.Array,
    dt: float,
    robots_xy: jax.Array,
    robot_radius: float,
) -> CrowdState:
    """The people's state ``(H, 5)`` at ``t + dt`` [s] from ``state`` at ``t``.

    Path-based people: ``human_position(path_j, t + dt - w_j)`` and ``human_velocity(path_j, t +
    dt - w_j)`` (``w_j`` the time waited so far, 0 unless ``plan.stops[j]``); one that
    ``stops`` waits instead (stays, velocity 0, ``w_j += dt``) where that next position is
    within ``STOP_GAP`` beyond contact (``robot_radius + radius_j``) of some robot base centre
    ``robots_xy (M, 2)`` [m] and closer to it than where it stands (it may always step away).
    Social walkers: one semi-implicit Euler step of
    :func:`~cbfkit_mj.hsr.social_force.social_step`, reacting to every other person (at
    ``state``), every robot base centre ``robots_xy (M, 2)`` [m] of radius ``robot_radius`` [m]
    and the corridor walls; a walker within ``ARRIVAL_RADIUS`` of its route point, or held
    still short of it (:func:`~cbfkit_mj.hsr.social_force.stalled`), heads for the next one
    (at the last one it arrives and stays).
    """
    dtype = state.dtype
    xy, v = state[:, :2], state[:, 2:4]
    waited = jnp.where(plan.social, 0.0, state[:, 4]).astype(plan.paths.times.dtype)
    ahead, vel = (x.astype(dtype) for x in on_paths(plan, t + dt - waited))
    robots = jnp.asarray(robots_xy, dtype).reshape(-1, 2)
    reach = jnp.asarray(robot_radius, dtype) + plan.radius.astype(dtype)  # (H,)

    def gap(p: jax.Array) -> jax.Array:  # (H,) [m] beyond contact to the nearest robot
        d = jnp.linalg.norm(p[:, None, :] - robots[None], axis=-1)
        return jnp.min(d, axis=1, initial=jnp.inf) - reach

    g_ahead = gap(ahead)
    wait = plan.stops & (g_ahead < STOP_GAP) & (g_ahead < gap(xy))
    pos = jnp.where(wait[:, None], xy, ahead)
    vel = jnp.where(wait[:, None], 0.0, vel)
    waited = jnp.where(wait, waited + jnp.asarray(dt, waited.dtype), waited).astype(dtype)
    w = jnp.where(plan.social, state[:, 4], 0.0).astype(jnp.int32)
    h = state.shape[0]
    target = plan.paths.points[jnp.arange(h), w].astype(dtype)
    final = w >= plan.route - 1
    walkers = jax.tree.map(lambda a: a.astype(dtype), plan.walkers)
    xy_s, v_s = social_step(
        xy,
        v,
        target,
        final,
        walkers,
        jnp.asarray(robots_xy, dtype).reshape(-1, 2),
        jnp.asarray(robot_radius, dtype),
        plan.walls.astype(dtype),
        jnp.asarray(dt, dtype),
    )
    reached = jnp.sum((xy_s - target) ** 2, axis=-1) < ARRIVAL_RADIUS**2
    reached = reached | stalled(v, v_s, walkers, jnp.asarray(dt, dtype))
    w_next = jnp.where(plan.social & reached & ~final, w + 1, w).astype(dtype)
    social = plan.social[:, None]
    return jnp.concatenate(
        [
            jnp.where(social, xy_s, pos.astype(dtype)),
            jnp.where(social, v_s, vel.astype(dtype)),
            jnp.where(plan.social, w_next, waited)[:, None],
        ],
        axis=-1,
    )


def crowd_position(state: CrowdState) -> jax.Array:
    """``(H, 2)`` positions [m] of the people's ``state (H, 5)``."""
    return state[:, :2]


def crowd_velocity(state: CrowdState) -> jax.Array:
    """``(H, 2)`` velocities [m/s] of the people's ``state (H, 5)`` (the ground-truth
    estimator's)."""
    return state[:, 2:4]


__all__ = [
    "CrowdPlan",
    "CrowdState",
    "HumanPath",
    "crowd_position",
    "crowd_state0",
    "crowd_step",
    "crowd_velocity",
    "pad_path",
    "sample_crowd",
    "human_position",
    "human_velocity",
    "sample_human",
    "num_waypoints",
    "nominal_progress",
    "on_paths",
]
