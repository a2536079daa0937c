"""What the HSR base is told: the supervisor after the QP and the shaping of its commands.

- :func:`passive_safety`: an infeasible QP brakes toward a stop; a person seen inside the safe
  distance is never approached (``FALLBACK_*`` name the branch taken).
- :func:`speed_command`, :func:`turn_command`: the speed and yaw-rate targets a
  velocity-commanded base receives for the dynamic unicycle's ``[a, omega]``.
- :func:`unicycle_step`: the dynamic unicycle plant itself (the ``"unicycle"`` backend).

The same functions run in the batched loop and on the ROS bridge.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from cbfkit_mj.hsr import constants as C
from cbfkit_mj.hsr.geometry import base_centre
from cbfkit_mj.hsr.scenario import Scenario

Array = jax.Array

#: ``data["fallback"]``: the QP's solution was applied / the QP was infeasible and the base
#: brakes / a person is seen inside the safe distance and the input was limited to not approach
FALLBACK_NONE, FALLBACK_BRAKE, FALLBACK_GUARD = 0, 1, 2

#: [m] the stop zone's clearance beyond the contact distance and the distance a moving obstacle
#: may cover while the base stops (:func:`passive_safety`)
STOP_MARGIN = 0.05
#: [m/s] an obstacle whose speed bound (estimate plus error) is below this stands still: it
#: has no stop zone (two robots at rest next to each other may part)
STILL_SPEED = 0.02


def passive_safety(
    scenario: Scenario,
    robot: Array,
    obstacles: Array,
    reach: Array,
    u: Array,
    infeasible: Array,
    dt: float,
    velocities: Array | None = None,
    contact_reach: Array | None = None,
    velocity_error: Array | None = None,
) -> tuple[Array, Array, Array]:
    """The safety supervisor after the QP: ``-> (u (2,), toward (), fallback ())``.

    ``robot (4,)`` ``[x, y, v, theta]``; ``obstacles (O, 2)`` [m] the estimated centres of the
    robot's obstacles (people, other robots); ``reach (O,)`` [m] the distance inside which
    each may be within its safe distance: ``R_o + eps_p_o`` (the tube radius). With
    ``controller.stopping_guard`` and the obstacles' estimated ``velocities (O, 2)`` [m/s],
    each reach grows by ``max(c_o, 0) (|v| / a_max + dt)``, ``c_o`` the speed at which obstacle
    ``o`` closes in on the base centre: the distance it covers while the base brakes to a
    stop, so that a person who turns toward the base meets it at rest (passive safety).

    With ``controller.stopping_guard``, ``contact_reach (O,)`` [m] (each obstacle's contact
    distance, the sum of radii, plus the error radius of its estimated position) and the bounds
    ``velocity_error (O,)`` [m/s] on the errors of the estimated velocities, a *stop zone*
    closes both directions: an obstacle that may be moving (its speed bound ``s_o +
    velocity_error_o > STILL_SPEED``, ``s_o`` the estimated speed) within ``contact_reach_o +
    (s_o + velocity_error_o) (|v| / a_max + 2 dt) + STOP_MARGIN`` of the base centre (what it
    may cover, in any heading, while the base stops: people turn) makes the base brake to a
    stop whichever side it is on. Driving away from someone faster than the base (``v_max``
    0.222 m/s is below walking speed) would only meet them with the base moving. A base in the
    stop zone of a person standing next to it waits for them to leave: the zone lies inside the
    safe distance (the QP keeps the base out of it), so only a person who came that close, or
    a push, puts it there.

    - An infeasible QP (no input meets every condition) brakes toward a stop at up to
      ``a_max`` (``a = clip(-v / dt, -a_max, a_max)``), keeping the QP fallback's ``omega``: a
      base that cannot keep its barrier stops (passive safety) instead of trading the speed
      limit or the walls away; the speed target stays within ``+-v_max``
      (:func:`speed_command`).
    - When the estimated centre distance to an obstacle is inside its ``reach`` (it may be
      inside the safe distance), the input is limited so that the base's centre does not
      approach it: with ``n`` the unit vector from the centre to the obstacle, forward motion
      approaches when ``e(theta).n > 0`` (then ``a <= clip(-v/dt)``: brake or back away),
      backward motion when ``<= 0`` (``a >= clip(-v/dt)``); the turn rate is zeroed where
      ``omega d (e_perp.n) > 0`` (turning swings the centre, ``d`` ahead of the axle, toward
      it). ``toward`` tells :func:`speed_command` which directions are closed: ``+1`` forward,
      ``-1`` backward, ``2`` both (obstacles inside ahead and behind), ``0`` none. This is the
      explicit treatment of ``h_ff``'s non-smooth point at ``v = 0``: there ``dh_ff/dv``
      jumps between ``0`` (backing away) and ``2 T r0.e`` (driving on), the QP row loses its
      input and its fallback is arbitrary; the supervisor never is.
    """
    a_max = scenario.robot.a_max
    v, th = robot[2], robot[3]
    e = jnp.stack([jnp.cos(th), jnp.sin(th)])
    e_perp = jnp.stack([-jnp.sin(th), jnp.cos(th)])
    to_obstacle = obstacles - base_centre(robot)[None, :]
    dist = jnp.linalg.norm(to_obstacle, axis=-1)
    n = to_obstacle / jnp.maximum(dist, 1e-9)[:, None]
    brake = jnp.clip(-v / dt, -a_max, a_max)
    a = jnp.where(infeasible, brake, u[0])
    omega = u[1]
    guard = scenario.controller.stopping_guard and velocities is not None
    stop = jnp.zeros((), bool)
    if guard and contact_reach is not None and velocity_error is not None:
        err_v = jnp.asarray(velocity_error, dist.dtype)
        s_o = jnp.linalg.norm(velocities, axis=-1)
        t_stop = jnp.abs(v) / a_max + 2 * dt
        zone = jnp.asarray(contact_reach, dist.dtype) + (s_o + err_v) * t_stop + STOP_MARGIN
        stop = jnp.any((s_o + err_v > STILL_SPEED) & (dist < zone))
    if guard:
        closing = jnp.maximum(-jnp.sum(velocities * n, axis=-1), 0.0)
        reach = reach + closing * (jnp.abs(v) / a_max + dt)
    inside = dist < reach
    c_fwd = n @ e
    fwd = jnp.any(inside & (c_fwd > 0)) | stop
    behind = jnp.any(inside & (c_fwd <= 0)) | stop
    a = jnp.where(fwd, jnp.minimum(a, brake), a)
    a = jnp.where(behind, jnp.maximum(a, brake), a)
    back = jnp.any(inside & (c_fwd < 0)) | stop
    toward = jnp.where(fwd & back, 2.0, jnp.where(fwd, 1.0, jnp.where(back, -1.0, 0.0)))
    toward = toward.astype(robot.dtype)
    swing = jnp.any(inside & (omega * (n @ e_perp) > 0))
    omega = jnp.where(swing, 0.0, omega)
    out = jnp.stack([a, omega]).astype(u.dtype)
    changed = jnp.any(jnp.abs(out - u) > 1e-9)
    fallback = jnp.where(
        infeasible,
        FALLBACK_BRAKE,
        jnp.where((jnp.any(inside) | stop) & changed, FALLBACK_GUARD, FALLBACK_NONE),
    )
    return out, toward, fallback.astype(jnp.int32)


def unicycle_step(robot: Array, u: Array, dt: float, v_max: float) -> Array:
    """One Euler step of the dynamic unicycle ``robot (..., 4)`` under ``u (..., 2) = [a, omega]``,
    the speed saturated at ``|v| <= v_max`` (the speed target of :func:`speed_command` reached
    within the step)."""
    x, y, v, th = robot[..., 0], robot[..., 1], robot[..., 2], robot[..., 3]
    v_next = jnp.clip(v + u[..., 0] * dt, -v_max, v_max)
    return jnp.stack(
        [x + dt * v * jnp.cos(th), y + dt * v * jnp.sin(th), v_next, th + dt * u[..., 1]], axis=-1
    )


def speed_command(
    v_ref: Array,
    v: Array,
    a: Array,
    dt: float,
    v_max: float,
    band: float = C.SPEED_COMMAND_BAND,
    toward: Array | float = 0.0,
) -> Array:
    """Forward-speed target ``(...)`` [m/s] for the wheel servos that realises the acceleration
    ``a (...)`` [m/s^2] of the dynamic unicycle.

    The target integrates ``a`` from the previous target ``v_ref (...)`` [m/s] (the speed
    reference of a velocity-commanded base), held within ``band`` [m/s] of the measured speed
    ``v (...)`` (no wind-up when the base is blocked or pushed) and within ``+-v_max``::

        v_cmd = clip(clip(v_ref + a dt, v - band, v + band), -v_max, v_max)

    Anchoring the target to the measured speed instead (``v_cmd = v + a dt``) asks a servo of
    time constant ``tau`` for only ``a dt`` more speed per step, which it realises as an
    acceleration of about ``a (1 - exp(-dt / tau))``: measured 68-72 % of ``a`` for the MuJoCo
    HSR at ``dt = 0.01 s`` (``tau`` ~ 12 ms), a slower braking than the CBF assumes. With the
    integrated reference the base realises 99.8 % of ``a``, lagging by ``tau`` (a few
    millimetres at top speed). For
    an ideal plant (``v`` reaches ``v_cmd`` within the step, the ``"unicycle"`` backend) both
    are the same: ``v_ref = v``.

    ``toward`` (``()``, from the controller's ``data["toward"]``) keeps a person the controller
    sees inside the safe distance from being approached: ``+1`` (forward motion is toward the
    person) caps the target at ``max(v, 0)``, ``-1`` (backward motion is) floors it at
    ``min(v, 0)``, ``2`` (someone ahead and someone behind) does both: the base may brake,
    stand or move away, never gain speed toward the person, and a base at rest is never
    commanded toward them. ``0``: no cap.
    """
    lo = v - band
    hi = v + band
    cmd = jnp.clip(jnp.clip(v_ref + a * dt, lo, hi), -v_max, v_max)
    cmd = jnp.where(toward > 0, jnp.minimum(cmd, jnp.maximum(v, 0.0)), cmd)
    return jnp.where((toward < 0) | (toward > 1.5), jnp.maximum(cmd, jnp.minimum(v, 0.0)), cmd)


def turn_command(omega_ref: Array, omega: Array, dt: float, yaw_accel_max: float) -> Array:
    """Yaw-rate target ``(...)`` [rad/s]: the controller's ``omega (...)`` reached from the last
    target ``omega_ref (...)`` at no more than ``yaw_accel_max`` [rad/s^2]::

        omega_cmd = clip(omega, omega_ref - yaw_accel_max dt, omega_ref + yaw_accel_max dt)

    A step in the yaw-rate target jerks the drive wheels, and the base's forward speed
    overshoots: measured on the MuJoCo HSR at top speed, a step of 1 rad/s gives +15 % over
    ``v_max`` (2 rad/s: +29 %), a ramp at 4 rad/s^2 +0.3 %, at 8 rad/s^2 +5 %.
    """
    step = yaw_accel_max * dt
    return jnp.clip(omega, omega_ref - step, omega_ref + step)


__all__ = [
    "STILL_SPEED",
    "STOP_MARGIN",
    "FALLBACK_BRAKE",
    "FALLBACK_GUARD",
    "FALLBACK_NONE",
    "passive_safety",
    "speed_command",
    "turn_command",
    "unicycle_step",
]
