"""Human motion models: pure functions of a ``jax.random`` key and time.

Every model is a piecewise-linear path: ``sample_human(key, scenario, robot_start)`` draws a
:class:`HumanPath` (``K`` waypoints and the times the human is at them) and
``human_position(path, t)`` / ``human_velocity(path, t)`` read it at any time. Before the first
time the human stands at the first waypoint, after the last at the last one. The number of
waypoints ``K`` is fixed by the model, so a batch of paths is one pytree and everything jits and
vmaps.

Models (``scenario.human.model``):

- ``"careless"`` (the paper's experiment): the human walks in a straight line at constant speed
  toward the point of the robot's *nominal* path where the robot will be at ``crossing_time``
  (plus ``aim_offset`` along the path), arriving there at ``crossing_time``, and keeps going. It
  ignores the robot: under the nominal controller the two meet.
- ``"crossing"``: the human stands at a random point beyond one corridor wall, waits
  ``start_delay`` and then walks straight across the corridor (direction tilted by
  ``approach_angle`` from the corridor's normal), not aimed at the robot.
- ``"waypoints"``: the human walks at constant speed through ``n_waypoints`` points drawn
  uniformly in the corridor (the first in its far half, away from the robot's start).
- ``"static"``: the human stands at a random point of the corridor's far half.

The robot's nominal path is modelled as the start-goal line travelled with a trapezoidal speed
profile (accelerate at ``a_max`` to ``v_max``, cruise): the LQR nominal saturates at those limits.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from cbfkit_mj.hsr.scenario import Scenario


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


def num_waypoints(scenario: Scenario) -> int:
    """``K`` of the scenario's model (static: the same for every trial)."""
    model = scenario.human.model
    return {"careless": 2, "crossing": 3, "static": 2}.get(model, scenario.human.n_waypoints)


def nominal_progress(scenario: Scenario, t: jax.Array) -> jax.Array:
    """Distance [m] the nominal robot has covered along the start-goal line at time ``t`` [s]
    (trapezoidal speed profile, capped at the line's length)."""
    r = scenario.robot
    gx, gy = scenario.goal.position
    length = float(np.hypot(gx - r.start[0], gy - r.start[1]))
    t_acc = r.v_max / r.a_max
    s = jnp.where(t < t_acc, 0.5 * r.a_max * t**2, r.v_max * (t - 0.5 * t_acc))
    return jnp.clip(s, 0.0, length)


def _axes(scenario: Scenario) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Start point (2,), unit direction (2,) and left normal (2,) of the start-goal line (NumPy:
    static geometry)."""
    sx, sy, _ = scenario.robot.start
    gx, gy = scenario.goal.position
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
    gx, gy = scenario.goal.position
    return float(np.hypot(gx - start[0], gy - start[1])), float(
        np.max(np.abs((corners - start) @ n_hat))
    )


def _uniform(key: jax.Array, bounds: tuple[float, float], shape: tuple[int, ...] = ()) -> jax.Array:
    return jax.random.uniform(key, shape, minval=bounds[0], maxval=bounds[1])


def sample_human(
    key: jax.Array, scenario: Scenario, robot_start: jax.Array | None = None
) -> HumanPath:
    """Draw one human path for ``scenario`` from ``key``.

    ``robot_start: (2,)`` [m], the robot centre's actual start (after jitter), which the careless
    walker aims from; defaults to ``scenario.robot.start``. Returns a :class:`HumanPath` with
    ``K = num_waypoints(scenario)`` points.
    """
    h = scenario.human
    c = scenario.corridor
    t_end = scenario.simulation.duration
    start, t_hat, n_hat = _axes(scenario)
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
        return HumanPath(jnp.stack([p0, p1]), jnp.array([0.0, t_end]))

    if h.model == "crossing":
        length, reach = _line_extent(scenario)
        u = walking_dir(_uniform(k_ang, h.approach_angle))
        cross = start + t_hat * _uniform(k_pos, (0.0, length))
        p0 = cross - u * (reach + 2 * h.radius) / jnp.abs(jnp.dot(u, n_hat))
        t1 = jnp.minimum(_uniform(k_delay, h.start_delay), t_end)
        p1 = p0 + speed * (t_end - t1) * u
        return HumanPath(jnp.stack([p0, p0, p1]), jnp.array([0.0, t1, t_end + 1e-6]))

    k = num_waypoints(scenario)
    far = _far_half_box(scenario, start)
    if h.model == "static":
        p = _uniform_box(k_pos, far, ())
        return HumanPath(jnp.stack([p, p]), jnp.array([0.0, t_end]))

    # waypoints
    k_first, k_rest = jax.random.split(k_pos)
    first = _uniform_box(k_first, far, ())
    box = (c.xmin, c.xmax, c.ymin, c.ymax)
    rest = _uniform_box(k_rest, box, (k - 1,))
    points = jnp.concatenate([first[None], rest], axis=0)
    seg = jnp.linalg.norm(jnp.diff(points, axis=0), axis=1)
    times = jnp.concatenate([jnp.zeros(1), jnp.cumsum(seg) / jnp.maximum(speed, 1e-6)])
    # strictly increasing times keep interp well defined for coincident waypoints
    times = times + jnp.arange(k) * 1e-6
    return HumanPath(points, times)


def _far_half_box(scenario: Scenario, start: jax.Array) -> tuple[float, ...]:
    """The half of the corridor (split across its long axis) farther from the robot's start."""
    c = scenario.corridor
    if (c.xmax - c.xmin) >= (c.ymax - c.ymin):
        mid = (c.xmin + c.xmax) / 2
        near_low = scenario.robot.start[0] < mid
        return (mid, c.xmax, c.ymin, c.ymax) if near_low else (c.xmin, mid, c.ymin, c.ymax)
    mid = (c.ymin + c.ymax) / 2
    near_low = scenario.robot.start[1] < mid
    return (c.xmin, c.xmax, mid, c.ymax) if near_low else (c.xmin, c.xmax, c.ymin, mid)


def _uniform_box(key: jax.Array, box: tuple[float, ...], shape: tuple[int, ...]) -> jax.Array:
    kx, ky = jax.random.split(key)
    x = jax.random.uniform(kx, shape, minval=box[0], maxval=box[1])
    y = jax.random.uniform(ky, shape, minval=box[2], maxval=box[3])
    return jnp.stack([x, y], axis=-1)


__all__ = [
    "HumanPath",
    "human_position",
    "human_velocity",
    "sample_human",
    "num_waypoints",
    "nominal_progress",
]
