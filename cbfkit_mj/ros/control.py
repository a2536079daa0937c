"""The numerics of the ROS 2 bridge: the safety filter, the human track and the velocity
command, each compiled once.

Importing this module imports no JAX (the pure core and the command line stay light); JAX loads
when a function here is first called.

- :func:`make_safety_filter`: the controller of :func:`cbfkit_mj.hsr.controller.make_controller`
  of a kind in :data:`cbfkit_mj.hsr.scenario.CONTROLLER_KINDS` as a bridge control law
  ``law(t, x8, cov, u_nom, goal) -> (u, data)`` (NumPy in, NumPy out).
- :func:`update_human_track` (:func:`human_prior`, :func:`human_update`): the constant-velocity
  Kalman filter of :func:`cbfkit_mj.hsr.tracking.cv_kalman_prior` /
  :func:`~cbfkit_mj.hsr.tracking.cv_kalman_update` on the host, with the period taken from the
  pose stamps (traced: one compile per noise setting, not per message).
- :func:`velocity_command` (:func:`command`): :func:`cbfkit_mj.hsr.commands.speed_command`
  and :func:`~cbfkit_mj.hsr.commands.turn_command` of one control step, within the bridge's
  limits; :func:`nominal_from_twist`.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Mapping
from typing import Any, NamedTuple

import numpy as np

NOMINALS = ("goal", "cmd_vel")

ControlLaw = Callable[..., tuple[Any, Mapping[str, Any]]]
"""``law(t, x8 (8,), cov (4, 4), u_nom (2,) | None, goal (2,) | None) -> (u (2,), data)``: the
safety filter. ``cov`` is the covariance of the human estimate ``x8[4:8]``; ``u_nom = None``
means the internal (LQR) nominal toward ``goal`` (``None``: the scenario goal)."""


class SafetyFilter(NamedTuple):
    """The controller side of the bridge, built by :func:`make_safety_filter`.

    ``law``: a :data:`ControlLaw` (compiled on first use); ``check_goal(goal (2,)) -> None``
    raises ``ValueError`` for a goal the scenario rejects; ``h_names``: names of the entries of
    ``data["h"]``; ``scenario``: the scenario it was built from; ``kind``: the controller kind;
    ``traces()``: how many times a controller has been traced (compiled) so far.
    """

    law: ControlLaw
    check_goal: Callable[[np.ndarray], None]
    h_names: tuple[str, ...]
    scenario: Any
    kind: str = ""
    traces: Callable[[], int] = lambda: 0


def make_safety_filter(
    scenario: Any, nominal: str = "goal", kind: str | None = None, dt: float | None = None
) -> SafetyFilter:
    """The HSR controller of :func:`cbfkit_mj.hsr.controller.make_controller` as a bridge law.

    ``kind`` (default ``scenario.controller.kind``): ``cbf``, ``robust_cbf``, ``risk_cbf`` or
    ``nominal``; ``dt`` [s] (default ``scenario.simulation.dt``): the control period, used by
    the braking fallback (pass the bridge's ``1 / rate_hz``).

    ``nominal="goal"``: the controller with its LQR nominal toward the scenario goal. A goal
    from the goal topic rebuilds the controller with that goal and the start-goal line from the
    robot's current centre (one compile per new goal, at most 8 kept; the scenario's validation
    applies: a goal outside the corridor is rejected).

    ``nominal="cmd_vel"``: the same controller with ``external_nominal=True``: the nominal
    input ``u_nom = [a_nom, omega_nom]`` is the caller's (from the nominal Twist, see
    :func:`cbfkit_mj.ros.core.nominal_from_twist`).

    Every call runs float32 inputs of fixed shapes through one compiled function: a message
    never triggers a recompile (``traces()`` counts them).
    """
    import jax
    import jax.numpy as jnp

    from cbfkit_mj.hsr import constants as hc
    from cbfkit_mj.hsr import scenario as hs
    from cbfkit_mj.hsr.controller import BARRIER_NAMES, make_controller

    if nominal not in NOMINALS:
        raise ValueError(f"nominal must be one of {NOMINALS}, got {nominal!r}")
    kind = scenario.controller.kind if kind is None else kind
    if kind not in hs.CONTROLLER_KINDS:
        raise ValueError(f"controller must be one of {hs.CONTROLLER_KINDS}, got {kind!r}")
    if kind in hs.PLANNER_KINDS:
        raise ValueError(
            f"controller {kind!r} plans its nominal input in the batched lab; on the bridge "
            "use 'robust_cbf' (the same CBF-QP) with your planner's command as the nominal "
            "(nominal 'cmd_vel')"
        )
    robots, people = len(scenario.fleet), len(scenario.people)
    if robots != 1 or people != 1:
        raise ValueError(
            f"the bridge filters one robot's command around one tracked person; scenario "
            f"{scenario.name!r} has {robots} robots and {people} people (crowds and fleets run "
            "in the batched lab)"
        )
    dt = float(scenario.simulation.dt if dt is None else dt)
    if not dt > 0:
        raise ValueError(f"dt must be > 0, got {dt!r}")
    traces = [0]

    def compile_(sc: Any) -> Callable[..., Any]:
        ctrl = make_controller(sc, kind, dt=dt, external_nominal=nominal == "cmd_vel")

        def traced(*args: Any) -> Any:
            traces[0] += 1
            return ctrl(*args)

        return jax.jit(traced)

    def call(ctrl: Callable[..., Any], *args: Any) -> tuple[np.ndarray, dict[str, Any]]:
        u, data = jax.block_until_ready(ctrl(*(jnp.asarray(a, jnp.float32) for a in args)))
        return np.asarray(u, dtype=float), {k: np.asarray(v) for k, v in data.items()}

    def goal_scenario(goal: np.ndarray, x8: np.ndarray | None) -> Any:
        changes: dict[str, Any] = {"goal": {"position": [float(goal[0]), float(goal[1])]}}
        if x8 is not None:
            cx, cy, th = _centre(x8, hc.BASE_OFFSET)
            try:
                start = {"start": [cx, cy, th], "start_jitter": [0.0, 0.0, 0.0]}
                return hs.replace(scenario, robot=start, **changes)
            except hs.ScenarioError:
                pass  # robot too close to a wall for a "start": keep the scenario's line start
        return hs.replace(scenario, **changes)

    def check_goal(goal: np.ndarray) -> None:
        goal_scenario(np.asarray(goal, dtype=float), None)

    def count() -> int:
        return traces[0]

    names = tuple(BARRIER_NAMES)
    if nominal == "cmd_vel":
        filtered = compile_(scenario)

        def law_cmd(
            t: float, x8: np.ndarray, cov: np.ndarray, u_nom: np.ndarray | None, goal: Any
        ) -> tuple[np.ndarray, dict[str, Any]]:
            if u_nom is None:
                raise ValueError("the cmd_vel safety filter needs a nominal input u_nom (2,)")
            return call(filtered, t, x8, cov, u_nom)

        return SafetyFilter(law_cmd, check_goal, names, scenario, kind, count)

    compiled: dict[tuple[float, float] | None, Callable[..., Any]] = {}

    def law(
        t: float, x8: np.ndarray, cov: np.ndarray, u_nom: Any, goal: np.ndarray | None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        key = None if goal is None else (float(goal[0]), float(goal[1]))
        ctrl = compiled.get(key)
        if ctrl is None:
            sc = scenario if goal is None else goal_scenario(np.asarray(goal), x8)
            if len(compiled) >= 8:
                compiled.pop(next(k for k in compiled if k is not None))
            ctrl = compiled[key] = compile_(sc)
        return call(ctrl, t, x8, cov)

    return SafetyFilter(law, check_goal, names, scenario, kind, count)


def _centre(x8: np.ndarray, offset: float) -> tuple[float, float, float]:
    x, y, th = float(x8[0]), float(x8[1]), float(x8[3])
    return x + offset * float(np.cos(th)), y + offset * float(np.sin(th)), th


# --------------------------------------------------------------------------------------------
# Human state estimate (constant-velocity Kalman filter, the period taken from the stamps)
# --------------------------------------------------------------------------------------------
def human_prior(
    y: np.ndarray, position_std: float, velocity_std: float
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`cbfkit_mj.hsr.tracking.cv_kalman_prior` of the first fix ``y (2,)``, as NumPy."""
    from cbfkit_mj.hsr.tracking import cv_kalman_prior

    z, c = cv_kalman_prior(np.asarray(y, dtype=float), float(position_std), float(velocity_std))
    return np.asarray(z, dtype=float), np.asarray(c, dtype=float)


@functools.lru_cache(maxsize=16)
def _kalman_update(position_std: float, accel_noise: float) -> Callable[..., Any]:
    import jax

    from cbfkit_mj.hsr.tracking import cv_kalman_update

    def update(z: Any, c: Any, y: Any, dt: Any) -> Any:
        return cv_kalman_update(z, c, y, dt, position_std, accel_noise)

    return jax.jit(update)


def human_update(
    z: np.ndarray,
    cov: np.ndarray,
    y: np.ndarray,
    dt: float,
    position_std: float,
    accel_noise: float,
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`cbfkit_mj.hsr.tracking.cv_kalman_update` over ``dt`` [s] (traced) with the fix
    ``y (2,)``; NumPy in, NumPy out."""
    fn = _kalman_update(float(position_std), float(accel_noise))
    zn, cn = fn(
        np.asarray(z, np.float32),
        np.asarray(cov, np.float32),
        np.asarray(y, np.float32),
        np.float32(dt),
    )
    return np.asarray(zn, dtype=float), np.asarray(cn, dtype=float)


class HumanTrack(NamedTuple):
    """Estimate ``z (4,) = [xh, yh, vxh, vyh]`` [m, m/s] (world frame) with covariance
    ``cov (4, 4)``, at ``stamp`` [s] (the last pose), after ``count`` poses."""

    stamp: float
    z: np.ndarray
    cov: np.ndarray
    count: int


class HumanFilter(NamedTuple):
    """Noise figures of the human filter: ``position_std`` [m] of a pose fix (floored at 1 mm),
    ``accel_noise`` [m^2/s^3] (white acceleration), ``velocity_std`` [m/s] prior of the velocity."""

    position_std: float
    accel_noise: float
    velocity_std: float


def update_human_track(
    track: HumanTrack | None, stamp: float, x: float, y: float, filt: HumanFilter
) -> HumanTrack:
    """Fold one position fix ``(x, y)`` taken at ``stamp`` [s] into the track.

    The first fix is :func:`cbfkit_mj.hsr.tracking.cv_kalman_prior` (``z = [x, y, 0, 0]``,
    ``cov = diag(s^2, s^2, sv^2, sv^2)``); later ones are one
    :func:`cbfkit_mj.hsr.tracking.cv_kalman_update` over ``dt = stamp - track.stamp``
    (motion capture does not arrive on the control clock). ``stamp`` must increase.
    """
    meas = np.array([x, y], dtype=float)
    if track is None:
        z, cov = human_prior(meas, filt.position_std, filt.velocity_std)
        return HumanTrack(stamp, z, cov, 1)
    dt = stamp - track.stamp
    if not dt > 0.0:
        raise ValueError(f"stamp must increase, got {stamp} after {track.stamp}")
    z, cov = human_update(track.z, track.cov, meas, dt, filt.position_std, filt.accel_noise)
    return HumanTrack(stamp, z, cov, track.count + 1)


# --------------------------------------------------------------------------------------------
# Velocity commands
# --------------------------------------------------------------------------------------------
@functools.lru_cache(maxsize=16)
def _command(dt: float, v_max: float, yaw_accel_max: float) -> Callable[..., Any]:
    import jax

    from cbfkit_mj.hsr.commands import speed_command, turn_command

    def shape(v_ref: Any, v: Any, a: Any, omega_ref: Any, omega: Any, toward: Any) -> Any:
        return (
            speed_command(v_ref, v, a, dt, v_max, toward=toward),
            turn_command(omega_ref, omega, dt, yaw_accel_max),
        )

    return jax.jit(shape)


def command(
    v_ref: float,
    v: float,
    a: float,
    omega_ref: float,
    omega: float,
    toward: float,
    dt: float,
    v_max: float,
    yaw_accel_max: float,
) -> tuple[float, float]:
    """``(speed_command(v_ref, v, a, dt, v_max, toward=toward), turn_command(omega_ref, omega,
    dt, yaw_accel_max))`` [m/s, rad/s] of :mod:`cbfkit_mj.hsr.commands` (float32)."""
    fn = _command(float(dt), float(v_max), float(yaw_accel_max))
    args = (v_ref, v, a, omega_ref, omega, toward)
    v_cmd, omega_cmd = fn(*(np.float32(x) for x in args))
    return float(v_cmd), float(omega_cmd)


def velocity_command(
    u: np.ndarray,
    v: float,
    v_ref: float,
    omega_ref: float,
    dt: float,
    v_min: float,
    v_max: float,
    omega_max: float,
    yaw_accel_max: float,
    toward: float = 0.0,
) -> tuple[float, float]:
    """``u = [a, omega]`` -> ``(v_cmd, omega_cmd)`` [m/s, rad/s]:

    ``v_cmd = clip(speed_command(v_ref, v, a, dt, max(|v_min|, |v_max|), toward), v_min,
    v_max)`` and ``omega_cmd = turn_command(omega_ref, clip(omega, +-omega_max), dt,
    yaw_accel_max)`` (:mod:`cbfkit_mj.hsr.commands`). ``v`` is the measured speed, ``v_ref``
    and ``omega_ref`` the last targets; ``toward`` the controller's ``data["toward"]``. With
    ``v_min <= 0 <= v_max`` (the params insist) the clamp keeps what ``toward`` guarantees: no
    speed gained toward a person inside the safe distance.
    """
    a, omega = float(u[0]), float(u[1])
    omega = min(max(omega, -omega_max), omega_max)
    v_lim = max(abs(v_min), abs(v_max))
    v_cmd, omega_cmd = command(v_ref, v, a, omega_ref, omega, toward, dt, v_lim, yaw_accel_max)
    return min(max(v_cmd, v_min), v_max), min(max(omega_cmd, -omega_max), omega_max)


def nominal_from_twist(v_nom: float, omega_nom: float, v: float, dt: float) -> np.ndarray:
    """A nominal velocity command -> nominal control ``(2,) [a, omega]``: the acceleration that
    takes the speed target ``v`` (the last one sent) to ``v_nom`` in one control period ``dt``."""
    return np.array([(v_nom - v) / dt, omega_nom])


__all__ = [
    "NOMINALS",
    "ControlLaw",
    "HumanFilter",
    "HumanTrack",
    "SafetyFilter",
    "command",
    "human_prior",
    "human_update",
    "make_safety_filter",
    "nominal_from_twist",
    "update_human_track",
    "velocity_command",
]
