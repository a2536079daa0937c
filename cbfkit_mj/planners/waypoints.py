"""Waypoint following for the unicycle models: a nominal controller for the CBF-QP.

``waypoint_controller(waypoints, ...) -> controller(t, x) -> (u, data)`` for the kinematic
unicycle (``x = [px, py, theta]``, ``u = [v, omega]``) or the dynamic unicycle
(``x = [px, py, v, theta]``, ``u = [a, omega]``) of :mod:`cbfkit_mj.systems.unicycle`.

**Which waypoint.** The controller is a pure function of the state (no memory), so the active
waypoint is read off the position ``p``: the polyline's segment nearest to ``p`` (ties to the
later segment) gives the target, its end waypoint; if ``p`` is within ``switch_radius`` [m] of
that target the next waypoint is the target (the last waypoint, the goal, stays the target).
So the robot advances to the next waypoint once it is within the switching radius, and a
detour (the CBF-QP pushing it off the path) resumes at the nearest segment. A path that passes
close to itself may make the nearest segment a later one: keep such paths apart by more than
the detours.

**The law.** With ``d`` the distance to the target, ``L`` the path length left after it and
``e = wrap(atan2(target - p) - theta)`` the heading error::

    v_des = clip(kv (d + L) cos(e), -v_max, v_max)       (slows down only near the goal)
    kinematic:  u = [v_des, kw e]
    dynamic:    u = [ka (v_des - v), kw e]

``data``: ``target (2,)`` [m], ``index ()`` int32 (target waypoint), ``distance ()`` [m] to
the goal along the path (``d + L``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from cbfkit_mj import _validate
from cbfkit_mj.systems._common import wrap_angle

Array = jax.Array
MODELS = ("kinematic", "dynamic")


def waypoint_controller(
    waypoints: Any,
    model: str = "kinematic",
    switch_radius: float = 0.3,
    kv: float = 1.0,
    kw: float = 2.0,
    ka: float = 2.0,
    v_max: float = 1.0,
) -> Callable[[Array, Array], tuple[Array, dict[str, Array]]]:
    """Nominal waypoint follower (see the module docstring).

    Args:
        waypoints: ``(K, 2)`` [m], ``K >= 1``, the path from start to goal (e.g. an RRT* plan).
        model: ``"kinematic"`` (state ``(3,)``) or ``"dynamic"`` (state ``(4,)``) unicycle.
        switch_radius: > 0 [m], distance at which the next waypoint becomes the target.
        kv: > 0 [1/s] speed gain; kw: > 0 [1/s] turn gain; ka: > 0 [1/s] speed-tracking gain
            (dynamic model); v_max: > 0 [m/s] speed limit of the law.

    Returns ``controller(t, x) -> (u (2,), data)``; pure, jit/vmap-able.
    """
    wp = _validate.as_array("waypoints", waypoints, shape=("K", 2))
    if len(wp) < 1:
        raise ValueError("waypoints must hold at least one waypoint, got shape (0, 2)")
    _validate.one_of("model", model, MODELS)
    rs = _validate.positive("switch_radius", switch_radius)
    kv = _validate.positive("kv", kv)
    kw = _validate.positive("kw", kw)
    ka = _validate.positive("ka", ka)
    vmax = _validate.positive("v_max", v_max)
    if len(wp) == 1:
        wp = np.vstack([wp, wp])
    seg = np.linalg.norm(np.diff(wp, axis=0), axis=1)
    # remaining[i]: path length from waypoint i to the goal
    remaining = np.concatenate([np.cumsum(seg[::-1])[::-1], [0.0]])
    K = len(wp)
    theta_i = 2 if model == "kinematic" else 3

    def controller(t: Array, x: Array) -> tuple[Array, dict[str, Array]]:
        dtype = x.dtype
        w = jnp.asarray(wp, dtype)
        rem = jnp.asarray(remaining, dtype)
        p = x[:2]
        a, b = w[:-1], w[1:]
        d = b - a
        dd = jnp.sum(d * d, axis=1)
        s = jnp.clip(jnp.sum((p - a) * d, axis=1) / jnp.where(dd > 0, dd, 1.0), 0.0, 1.0)
        dist = jnp.linalg.norm(p - (a + s[:, None] * d), axis=1)
        # nearest segment, ties to the later one (argmin of the reversed distances)
        seg_i = (K - 2) - jnp.argmin(dist[::-1])
        target_i = seg_i + 1
        close = jnp.linalg.norm(w[target_i] - p) < rs
        target_i = jnp.where(close & (target_i < K - 1), target_i + 1, target_i)
        target = w[target_i]
        e_vec = target - p
        d_t = jnp.sqrt(jnp.sum(e_vec**2) + jnp.asarray(1e-18, dtype))
        heading = jnp.arctan2(e_vec[1], e_vec[0])
        err = wrap_angle(heading - x[theta_i])
        togo = d_t + rem[target_i]
        v_des = jnp.clip(kv * togo * jnp.cos(err), -vmax, vmax)
        first = v_des if model == "kinematic" else ka * (v_des - x[2])
        u = jnp.stack([first, kw * err]).astype(dtype)
        data = {"target": target, "index": target_i.astype(jnp.int32), "distance": togo}
        return u, data

    return controller


__all__ = ["waypoint_controller", "MODELS"]
