"""The social-force walker (Helbing & Molnar 1995): pure functions of arrays.

A walker ``i`` at ``x_i`` with velocity ``v_i`` heads for a target point at its desired speed
``v0_i`` and is pushed off the other people, the robots and the corridor walls:

    a_i = (v0_i e_i - v_i) / tau_i
          + sum_j A_i exp((r_i + r_j - d_ij) / B_i) n_ij          (other people j, robots j)
          + sum_w W_i exp((r_i - d_iw) / B_w,i) n_w                (the four walls w)

``e_i`` the unit vector to the target, ``d_ij`` the centre distance, ``n_ij`` the unit vector
from ``j`` to ``i``, ``d_iw`` the distance of the centre from wall ``w`` and ``n_w`` the wall's
inward normal. A walker heads for the next point of its route within
:data:`ARRIVAL_RADIUS` of the current one, or when it is held still short of it
(:func:`stalled`: someone stands there, or the pushes balance the drive). At the last point of
its route the walker arrives: its desired speed is ``min(v0, dist / tau)``, so it comes to rest
there. One step of ``dt`` is semi-implicit Euler
(``v += a dt``, the speed capped at ``max_speed_factor v0``, then ``x += v dt``).

Float32-safe: the exponents are capped at :data:`MAX_EXPONENT` (a push of at most
``A e^20``, then the speed cap), and two coincident centres push apart along a fixed direction
(``+-y`` by index for two people, ``+y`` away from a robot) instead of dividing by zero.
Shapes: ``H`` people, ``M`` robots; positions [m], velocities [m/s], accelerations [m/s^2].
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

Array = jax.Array

#: a walker switches to the next point of its route within this distance [m]
ARRIVAL_RADIUS = 0.3
#: a walker held still (speed below this fraction of v0 and acceleration below it of v0 / tau)
#: gives its route point up
STALL_FRACTION = 0.1
#: cap of the repulsion exponents (float32: exp(20) ~ 5e8)
MAX_EXPONENT = 20.0
_TINY = 1e-12


class Walkers(NamedTuple):
    """Per-person parameters of the social-force walker, each ``(H,)``: ``radius`` r [m],
    ``speed`` the desired speed v0 [m/s], ``relaxation_time`` tau [s], ``repulsion`` A
    [m/s^2], ``repulsion_range`` B [m], ``wall_repulsion`` W [m/s^2], ``wall_range`` B_w [m],
    ``max_speed_factor`` (the speed cap over v0)."""

    radius: Array
    speed: Array
    relaxation_time: Array
    repulsion: Array
    repulsion_range: Array
    wall_repulsion: Array
    wall_range: Array
    max_speed_factor: Array


def _away(diff: Array, fallback: Array) -> tuple[Array, Array]:
    """``(unit (..., 2), distance (...))`` of the vectors ``diff (..., 2)``; ``fallback`` where
    a vector is zero."""
    d2 = jnp.sum(diff**2, axis=-1)
    d = jnp.sqrt(jnp.maximum(d2, _TINY))
    unit = jnp.where((d2 > _TINY)[..., None], diff / d[..., None], fallback)
    # sqrt(d2) itself has an infinite derivative at 0 (a person and themself): keep gradients
    # finite for the falsifier, which differentiates through the loop
    return unit, jnp.where(d2 > _TINY, d, 0.0)


def _push(strength: Array, reach: Array, gap: Array) -> Array:
    return strength * jnp.exp(jnp.minimum(gap / reach, MAX_EXPONENT))


def people_repulsion(xy: Array, walkers: Walkers) -> Array:
    """``(H, 2)`` push on each person from every other person: ``xy (H, 2)``."""
    h = xy.shape[0]
    idx = jnp.arange(h)
    side = jnp.where(idx[:, None] > idx[None, :], 1.0, -1.0).astype(xy.dtype)
    fallback = side[..., None] * jnp.array([0.0, 1.0], xy.dtype)
    n, d = _away(xy[:, None, :] - xy[None, :, :], fallback)
    r = walkers.radius[:, None] + walkers.radius[None, :]
    mag = _push(walkers.repulsion[:, None], walkers.repulsion_range[:, None], r - d)
    mag = jnp.where(idx[:, None] == idx[None, :], 0.0, mag)
    return jnp.sum(mag[..., None] * n, axis=1)


def robot_repulsion(xy: Array, walkers: Walkers, robots_xy: Array, robot_radius: Array) -> Array:
    """``(H, 2)`` push on each person from the robots' base centres ``robots_xy (M, 2)`` of
    radius ``robot_radius`` [m] (a scalar)."""
    fallback = jnp.array([0.0, 1.0], xy.dtype)
    n, d = _away(xy[:, None, :] - robots_xy[None, :, :].astype(xy.dtype), fallback)
    r = walkers.radius[:, None] + robot_radius
    mag = _push(walkers.repulsion[:, None], walkers.repulsion_range[:, None], r - d)
    return jnp.sum(mag[..., None] * n, axis=1)


def wall_repulsion(xy: Array, walkers: Walkers, walls: Array) -> Array:
    """``(H, 2)`` push on each person from the corridor walls ``walls (4,)`` ``[xmin, xmax,
    ymin, ymax]`` [m], along their inward normals."""
    d = jnp.stack(
        [xy[:, 0] - walls[0], walls[1] - xy[:, 0], xy[:, 1] - walls[2], walls[3] - xy[:, 1]],
        axis=-1,
    )
    normals = jnp.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]], xy.dtype)
    mag = _push(
        walkers.wall_repulsion[:, None], walkers.wall_range[:, None], walkers.radius[:, None] - d
    )
    return mag @ normals


def desired_velocity(xy: Array, target: Array, final: Array, walkers: Walkers) -> Array:
    """``(H, 2)`` desired velocity toward ``target (H, 2)``: ``v0 e``, and ``min(v0, dist /
    tau) e`` where ``final (H,)`` (the last point of the route: arrive and stop)."""
    e, dist = _away(target - xy, jnp.zeros(2, xy.dtype))
    speed = jnp.where(
        final, jnp.minimum(walkers.speed, dist / walkers.relaxation_time), walkers.speed
    )
    return speed[:, None] * e


def social_acceleration(
    xy: Array,
    v: Array,
    target: Array,
    final: Array,
    walkers: Walkers,
    robots_xy: Array,
    robot_radius: Array,
    walls: Array,
) -> Array:
    """``(H, 2)`` acceleration [m/s^2] of the walkers at ``xy (H, 2)``, ``v (H, 2)`` heading
    for ``target (H, 2)`` (``final (H,)``: the route's last point), see the module docstring."""
    drive = (desired_velocity(xy, target, final, walkers) - v) / walkers.relaxation_time[:, None]
    return (
        drive
        + people_repulsion(xy, walkers)
        + robot_repulsion(xy, walkers, robots_xy, robot_radius)
        + wall_repulsion(xy, walkers, walls)
    )


def social_step(
    xy: Array,
    v: Array,
    target: Array,
    final: Array,
    walkers: Walkers,
    robots_xy: Array,
    robot_radius: Array,
    walls: Array,
    dt: Array,
) -> tuple[Array, Array]:
    """One semi-implicit Euler step of ``dt`` [s]: ``(xy (H, 2), v (H, 2))`` after it (the
    speed capped at ``max_speed_factor * speed``)."""
    a = social_acceleration(xy, v, target, final, walkers, robots_xy, robot_radius, walls)
    v_new = v + a * dt
    cap = walkers.max_speed_factor * walkers.speed
    s = jnp.sqrt(jnp.sum(v_new**2, axis=-1))
    scale = jnp.where(s > cap, cap / jnp.maximum(s, _TINY), 1.0)
    v_new = v_new * scale[:, None]
    return xy + v_new * dt, v_new


def stalled(v: Array, v_new: Array, walkers: Walkers, dt: Array) -> Array:
    """``(H,)`` whether a step from ``v (H, 2)`` to ``v_new (H, 2)`` left a walker held still
    by the forces: speed below ``STALL_FRACTION v0`` and acceleration below ``STALL_FRACTION
    v0 / tau`` (a point occupied by someone, a local minimum of the pushes; a walker at rest at
    its start accelerates at ``v0 / tau`` and is not held)."""
    lim = STALL_FRACTION * walkers.speed
    speed = jnp.sqrt(jnp.sum(v_new**2, axis=-1))
    accel = jnp.sqrt(jnp.sum((v_new - v) ** 2, axis=-1)) / dt
    return (speed < lim) & (accel < lim / walkers.relaxation_time)


__all__ = [
    "ARRIVAL_RADIUS",
    "MAX_EXPONENT",
    "STALL_FRACTION",
    "Walkers",
    "desired_velocity",
    "people_repulsion",
    "robot_repulsion",
    "social_acceleration",
    "social_step",
    "stalled",
    "wall_repulsion",
]
