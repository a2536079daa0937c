"""The nominal input of the HSR robots: the LQR goal-reaching law of the paper's experiment and
its rule of the road (:func:`keep_right`), which the CBF-QP of
:mod:`cbfkit_mj.hsr.controller` then filters."""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from cbfkit_mj.controllers.nominal import lqr_gain as controllers_lqr_gain
from cbfkit_mj.hsr import constants as C
from cbfkit_mj.hsr.geometry import base_centre
from cbfkit_mj.hsr.obstacles import agent_scenario, obstacle_set
from cbfkit_mj.hsr.scenario import Scenario

Array = jax.Array


def lqr_gain(scenario: Scenario) -> np.ndarray:
    """LQR gain ``K (2, 4)`` of the dynamic unicycle's base centre linearised along the
    start-goal line at speed ``v_ref = v_max``.

    Error state ``e = [s, l, v, psi]`` (along-track and cross-track position of the base centre
    relative to the goal [m], speed [m/s], heading relative to the line [rad])::

        s' = v,   l' = v_ref psi + d omega,   v' = a,   psi' = omega

    ``K = R^-1 B' S`` with ``S`` the stabilising solution of the continuous algebraic Riccati
    equation (:func:`cbfkit_mj.controllers.lqr_gain`).
    """
    d = C.BASE_OFFSET
    vr = scenario.robot.v_max
    A = np.array([[0, 0, 1, 0], [0, 0, 0, vr], [0, 0, 0, 0], [0, 0, 0, 0]], dtype=float)
    B = np.array([[0, 0], [0, d], [1, 0], [0, 1]], dtype=float)
    K, _ = controllers_lqr_gain(
        A, B, np.diag(scenario.controller.lqr_q), np.diag(scenario.controller.lqr_r)
    )
    return K


def lqr_nominal(scenario: Scenario) -> Callable[[Array, Array], tuple[Array, dict[str, Array]]]:
    """``nominal(t, x (>= 4,)) -> (u0 (2,), {})``: ``u0 = -K e`` (:func:`lqr_gain`).

    Far from the goal the along-track error is saturated at ``|s| <= K_av v_max / K_as`` (so the
    law cruises at exactly ``v_max`` instead of asking for huge accelerations) and the cross-track
    error at the value that asks for a 45 degree heading correction; near the goal and the line it
    is the plain LQR.
    """
    K = lqr_gain(scenario)
    k_s, k_v = K[0, 0], K[0, 2]
    k_l, k_psi = K[1, 1], K[1, 3]
    s_max = abs(k_v * scenario.robot.v_max / k_s) if k_s != 0 else np.inf
    l_max = abs(k_psi * (np.pi / 4) / k_l) if k_l != 0 else np.inf
    sx, sy, _ = scenario.robot.start
    gx, gy = scenario.goal.position
    heading = float(np.arctan2(gy - sy, gx - sx))
    t_hat = np.array([np.cos(heading), np.sin(heading)])
    n_hat = np.array([-t_hat[1], t_hat[0]])
    goal = np.array([gx, gy])
    Kj = jnp.asarray(K)

    def nominal(t: Array, x: Array) -> tuple[Array, dict[str, Array]]:
        del t
        th = x[3]
        err = base_centre(x) - goal
        s = jnp.clip(err @ t_hat, -s_max, s_max)
        lat = jnp.clip(err @ n_hat, -l_max, l_max)
        psi = jnp.arctan2(jnp.sin(th - heading), jnp.cos(th - heading))
        e = jnp.stack([s, lat, x[2], psi])
        return -(Kj.astype(x.dtype) @ e), {}

    return nominal


#: [m] over which the rule of the road fades in (:func:`keep_right`)
RAMP = 0.25


def keep_right(scenario: Scenario, agent: int = 0) -> Callable[[Array, Array], Array] | None:
    """The rule of the road of robot ``agent``'s nominal: ``bias(robot (4,), obstacles (O, 2))
    -> du (2,)`` [m/s^2, rad/s], or ``None`` where ``fleet.keep_right = 0`` (the default).

    The LQR acts on the cross-track error ``l`` of the base centre w.r.t. the start-goal line
    (:func:`lqr_nominal`: ``u = -K e``). The bias ``-K[:, 1] b w`` is the LQR's answer to the
    line shifted by ``b w`` to the right (``b = fleet.keep_right`` [m], at most the LQR's
    cross-track saturation): the robot moves over to the right while an obstacle is ahead
    (within 60 degrees of its heading) and close, ``w = max_o clip((L - (d_o - R_o)) / RAMP, 0,
    1)`` with ``L = 2 horizon v_max + 0.5 m`` (twice the barrier's look-ahead at top speed),
    and back once it is past. Robots that all keep right pass each other right side to right
    side instead of stopping face to face. It only shapes the nominal input: the CBF-QP still
    filters it, so the guarantee is unchanged.
    """
    shift = float(scenario.fleet_options.keep_right)
    if shift == 0.0:
        return None
    me = agent_scenario(scenario, agent)
    K = lqr_gain(me)
    l_max = abs(K[1, 3] * (np.pi / 4) / K[1, 1]) if K[1, 1] != 0 else np.inf
    gain = K[:, 1] * min(shift, l_max)
    safe = obstacle_set(scenario, agent).safe
    look = 2 * scenario.controller.horizon * me.robot.v_max + 0.5  # horizon may be traced

    def bias(robot: Array, obstacles: Array) -> Array:
        e = jnp.stack([jnp.cos(robot[3]), jnp.sin(robot[3])])
        r = obstacles - base_centre(robot)[None, :]
        d = jnp.linalg.norm(r, axis=-1)
        ahead = (r @ e) > 0.5 * d
        gap = d - jnp.stack([jnp.asarray(v, d.dtype) for v in safe])
        near = jnp.clip((look - gap) / RAMP, 0, 1)
        w = jnp.max(jnp.where(ahead, near, 0.0))
        return (-jnp.asarray(gain, robot.dtype) * w).astype(robot.dtype)

    return bias


__all__ = ["RAMP", "keep_right", "lqr_gain", "lqr_nominal"]
