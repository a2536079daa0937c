"""Pure core of the ROS 2 safety-filter bridge: the bridge state machine, the watchdog and the
control step. No ROS import, no I/O.

The imperative shell (:mod:`cbfkit_mj.ros.rclpy_node`) feeds received messages to the ``on_*``
handlers and calls :func:`step` at every tick (:func:`prepare`, the control law,
:func:`finish`, :func:`advance`), then publishes the result. Messages are read by
:mod:`cbfkit_mj.ros.messages`; the numerics (the safety filter, the human track, the velocity
command) are :mod:`cbfkit_mj.ros.control`, whose JAX loads on first use. The names of both are
re-exported here.

- Control state ``x8 = [x, y, v, theta, xh, yh, vxh, vyh]`` [m, m, m/s, rad, m, m, m/s, m/s]
  (axle midpoint in the world frame, then the human's estimate), ``cov (4, 4)`` the estimate's
  covariance; control ``u = [a, omega]`` [m/s^2, rad/s].
- Command (:func:`velocity_command`): the speed target integrates ``a`` from the last target,
  ``v_cmd = speed_command(v_ref, v, a, dt, v_max, toward)``, and the yaw-rate target is slew
  limited, ``omega_cmd = turn_command(omega_ref, omega, dt, yaw_accel_max)``
  (:mod:`cbfkit_mj.hsr.commands`); ``dt = 1 / rate_hz``. After a stop (watchdog, controller
  error) and at the first step the targets restart from the measured speed and zero.
- Fallback (``data["fallback"]`` of the controller): :data:`FALLBACK_BRAKE` (infeasible QP,
  braking toward a stop), :data:`FALLBACK_GUARD` (a person seen inside the safe distance: the
  input is limited so the base does not approach); counted per kind in
  :attr:`BridgeState.fallbacks` and reported by :func:`status_text`.

Bad input never raises out of a handler: a message that is malformed (missing field, wrong
type), non-finite, in the wrong frame or out of order is dropped and counted per kind
``"<source>:<reason>"``; the handler returns the :class:`InputError` the **first** time a kind is
seen so the shell logs it once (later ones are only counted; the counts go out on the status
topic).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

from cbfkit_mj.ros.control import (
    ControlLaw,
    HumanFilter,
    HumanTrack,
    SafetyFilter,
    make_safety_filter,
    nominal_from_twist,
    update_human_track,
    velocity_command,
)
from cbfkit_mj.ros.messages import (
    INVALID,
    MALFORMED,
    NONFINITE,
    OUT_OF_ORDER,
    WRONG_FRAME,
    InputError,
    OdomSample,
    PlanarTransform,
    PoseSample,
    Transport,
    centre_pose,
    fill_twist,
    quaternion_from_yaw,
    read_odometry,
    read_pose_stamped,
    read_twist,
    robot_state,
    seconds_to_stamp,
    stamp_seconds,
    twist_fields,
    wrap_angle,
    yaw_from_quaternion,
)

if TYPE_CHECKING:  # pragma: no cover
    from cbfkit_mj.ros.params import BridgeParams

# Watchdog / bridge status strings (published on <diagnostics>/status).
OK = "ok"
WAITING_ODOMETRY = "waiting_odometry"
STALE_ODOMETRY = "stale_odometry"
WAITING_HUMAN = "waiting_human"
STALE_HUMAN = "stale_human"
WAITING_NOMINAL = "waiting_nominal"
STALE_NOMINAL = "stale_nominal"
CONTROLLER_ERROR = "controller_error"

NO_QP = -1  # qp_status / fallback published when the controller did not run (watchdog stop)

#: ``data["fallback"]`` of :func:`cbfkit_mj.hsr.controller.make_controller`
FALLBACK_NONE, FALLBACK_BRAKE, FALLBACK_GUARD = 0, 1, 2
FALLBACK_NAMES = {
    NO_QP: "none",
    FALLBACK_NONE: "none",
    FALLBACK_BRAKE: "brake",
    FALLBACK_GUARD: "guard",
}
#: ``data["status"]`` of the QP (:mod:`cbfkit_mj.qp.status`)
QP_NAMES = {NO_QP: "none", 0: "solved", 1: "infeasible", 2: "inaccurate"}


# --------------------------------------------------------------------------------------------
# Bridge state machine
# --------------------------------------------------------------------------------------------
class BridgeState(NamedTuple):
    """Everything the bridge remembers between messages (immutable; handlers return a new one).

    ``*_rx`` are receive times on the transport's monotonic clock [s] (the watchdog uses them,
    so clock offsets between machines do not matter); ``drops`` counts dropped messages per kind.
    ``v_ref, omega_ref`` [m/s, rad/s] are the last speed and yaw-rate targets sent (``None``
    after a stop: the next step starts from the measured speed and zero yaw rate);
    ``fallbacks`` counts the steps per fallback (``"brake"``, ``"guard"``).
    """

    odom: OdomSample | None = None
    odom_rx: float | None = None
    first_stamp: float | None = None
    human: HumanTrack | None = None
    human_rx: float | None = None
    nominal: tuple[float, float] | None = None
    nominal_rx: float | None = None
    goal: tuple[float, float] | None = None
    drops: Mapping[str, int] = {}
    ticks: int = 0
    v_ref: float | None = None
    omega_ref: float | None = None
    fallbacks: Mapping[str, int] = {}


def _drop(state: BridgeState, err: InputError) -> tuple[BridgeState, InputError | None]:
    drops = dict(state.drops)
    first = err.kind not in drops
    drops[err.kind] = drops.get(err.kind, 0) + 1
    return state._replace(drops=drops), (err if first else None)


def on_odometry(
    state: BridgeState, msg: Any, now: float, params: BridgeParams
) -> tuple[BridgeState, InputError | None]:
    """Handle one odometry message received at ``now``: store it, or drop and count it.

    Returns the new state and, the first time a drop kind occurs, the :class:`InputError`
    (its ``kind`` and ``detail`` are what the shell logs once); otherwise ``None``.
    """
    try:
        odom = read_odometry(msg, params.odom_frame, params.base_frame)
        if state.odom is not None and odom.stamp < state.odom.stamp:
            raise InputError(
                "odometry", OUT_OF_ORDER, f"stamp {odom.stamp} before {state.odom.stamp}"
            )
    except InputError as err:
        return _drop(state, err)
    first = odom.stamp if state.first_stamp is None else state.first_stamp
    return state._replace(odom=odom, odom_rx=now, first_stamp=first), None


def on_human_pose(
    state: BridgeState, msg: Any, now: float, params: BridgeParams
) -> tuple[BridgeState, InputError | None]:
    """Handle one human ``PoseStamped`` (world frame): update the velocity estimate."""
    try:
        pose = read_pose_stamped(msg, (params.world_frame,), source="human_pose")
        if state.human is not None and not pose.stamp > state.human.stamp:
            raise InputError(
                "human_pose", OUT_OF_ORDER, f"stamp {pose.stamp} not after {state.human.stamp}"
            )
    except InputError as err:
        return _drop(state, err)
    track = update_human_track(
        state.human,
        pose.stamp,
        pose.x,
        pose.y,
        HumanFilter(params.human_position_std, params.human_accel_noise, params.human_velocity_std),
    )
    return state._replace(human=track, human_rx=now), None


def on_nominal(
    state: BridgeState, msg: Any, now: float, params: BridgeParams
) -> tuple[BridgeState, InputError | None]:
    """Handle one nominal ``Twist`` (``cmd_vel_nominal``)."""
    try:
        v, omega = read_twist(msg, source="nominal")
    except InputError as err:
        return _drop(state, err)
    return state._replace(nominal=(v, omega), nominal_rx=now), None


def on_goal(
    state: BridgeState,
    msg: Any,
    now: float,
    params: BridgeParams,
    check: Callable[[np.ndarray], None] | None = None,
) -> tuple[BridgeState, InputError | None]:
    """Handle a goal ``PoseStamped`` in the world or the odom frame (stored in world
    coordinates). ``check(goal (2,))`` may reject it by raising ``ValueError`` (kind
    ``goal:invalid``)."""
    try:
        pose = read_pose_stamped(msg, (params.world_frame, params.odom_frame), source="goal")
        x, y = pose.x, pose.y
        if pose.frame == params.odom_frame.lstrip("/") and pose.frame != params.world_frame.lstrip(
            "/"
        ):
            x, y, _ = params.world_from_odom.apply(x, y)
        if check is not None:
            try:
                check(np.array([x, y]))
            except ValueError as exc:
                raise InputError("goal", INVALID, str(exc)) from None
    except InputError as err:
        return _drop(state, err)
    return state._replace(goal=(x, y)), None


def watchdog(state: BridgeState, now: float, params: BridgeParams) -> tuple[str, float]:
    """``(status, age)``: the first input that is missing or older than its timeout, and its
    age [s] (``0`` when waiting for a first message or when all is fresh)."""
    checks = [
        (state.odom_rx, params.odom_timeout, WAITING_ODOMETRY, STALE_ODOMETRY),
        (state.human_rx, params.human_timeout, WAITING_HUMAN, STALE_HUMAN),
    ]
    if params.nominal == "cmd_vel":
        checks.append((state.nominal_rx, params.nominal_timeout, WAITING_NOMINAL, STALE_NOMINAL))
    for rx, timeout, waiting, stale in checks:
        if rx is None:
            return waiting, 0.0
        if now - rx > timeout:
            return stale, now - rx
    return OK, 0.0


class Prepared(NamedTuple):
    """Inputs of one control step: ``status`` (:data:`OK` or a watchdog status), ``age`` [s] of the
    stale input, controller time ``t`` [s] (odometry stamp since the first one), ``x8 (8,)``,
    ``cov (4, 4)`` of the human estimate, ``u_nom (2,)`` (external nominal, or ``None`` for the
    internal LQR), ``goal (2,)`` or ``None`` (the scenario goal) and the targets ``v_ref``,
    ``omega_ref`` the command starts from."""

    status: str
    age: float
    t: float
    x8: np.ndarray | None
    u_nom: np.ndarray | None
    goal: np.ndarray | None
    cov: np.ndarray | None = None
    v_ref: float = 0.0
    omega_ref: float = 0.0


def prepare(state: BridgeState, now: float, params: BridgeParams) -> Prepared:
    """Check the watchdog and assemble the controller inputs."""
    status, age = watchdog(state, now, params)
    if status != OK:
        return Prepared(status, age, 0.0, None, None, None)
    assert state.odom is not None and state.human is not None and state.first_stamp is not None
    x4 = robot_state(state.odom, params.world_from_odom, params.axle_offset)
    x8 = np.concatenate([x4, state.human.z])
    v_ref = float(x4[2]) if state.v_ref is None else state.v_ref
    omega_ref = 0.0 if state.omega_ref is None else state.omega_ref
    u_nom = None
    if params.nominal == "cmd_vel":
        assert state.nominal is not None
        u_nom = nominal_from_twist(*state.nominal, v=v_ref, dt=params.dt)
    goal = None if state.goal is None else np.asarray(state.goal, dtype=float)
    return Prepared(
        OK,
        0.0,
        state.odom.stamp - state.first_stamp,
        x8,
        u_nom,
        goal,
        state.human.cov,
        v_ref,
        omega_ref,
    )


class StepOutput(NamedTuple):
    """One tick's result: the command and what goes on the diagnostics topics.

    ``v_cmd, omega_cmd`` [m/s, rad/s]; ``linear, angular`` the Twist fields; ``h (k,)`` barrier
    values (empty when the controller did not run); ``qp_status`` (:data:`NO_QP` when it did not
    run); ``status`` string; ``u, u_nom (2,)`` or ``None``; ``x8`` or ``None``; ``fallback``
    (``FALLBACK_*``, :data:`NO_QP` when the controller did not run); ``toward`` (``+1``/``-1``:
    forward/backward motion approaches a person inside the safe distance, ``0``: no cap).
    """

    status: str
    age: float
    v_cmd: float
    omega_cmd: float
    linear: tuple[float, float, float]
    angular: tuple[float, float, float]
    h: np.ndarray
    qp_status: int
    u: np.ndarray | None
    u_nom: np.ndarray | None
    x8: np.ndarray | None
    fallback: int = NO_QP
    toward: float = 0.0


def stop_output(status: str, age: float = 0.0) -> StepOutput:
    """Zero velocity with ``status`` (watchdog or controller error)."""
    lin, ang = twist_fields(0.0, 0.0)
    return StepOutput(status, age, 0.0, 0.0, lin, ang, np.zeros(0), NO_QP, None, None, None)


def finish(prep: Prepared, u: Any, data: Mapping[str, Any], params: BridgeParams) -> StepOutput:
    """Controller output ``u (2,) [a, omega]`` and its ``data`` -> the command
    (:func:`velocity_command` from the targets in ``prep``).

    A non-finite or mis-shaped ``u`` (or ``data["toward"]``) gives zero velocity with status
    ``controller_error``. Missing ``data`` keys: no barrier values, :data:`NO_QP`, no fallback.
    """
    assert prep.x8 is not None
    try:
        u = np.asarray(u, dtype=float).reshape(2)
        toward = float(np.asarray(data.get("toward", 0.0), dtype=float).reshape(()))
    except (TypeError, ValueError):
        return stop_output(CONTROLLER_ERROR)
    if not (np.all(np.isfinite(u)) and np.isfinite(toward)):
        return stop_output(CONTROLLER_ERROR)
    v_cmd, omega_cmd = velocity_command(
        u,
        float(prep.x8[2]),
        prep.v_ref,
        prep.omega_ref,
        params.dt,
        params.v_min,
        params.v_max,
        params.omega_max,
        params.yaw_accel_max,
        toward,
    )
    lin, ang = twist_fields(
        v_cmd, omega_cmd, params.axle_offset if params.lateral_compensation else 0.0
    )
    h = np.asarray(data.get("h", np.zeros(0)), dtype=float).reshape(-1)
    qp = int(np.asarray(data.get("status", NO_QP)))
    fallback = int(np.asarray(data.get("fallback", FALLBACK_NONE)))
    u_nom = data.get("u_nom", prep.u_nom)
    u_nom = None if u_nom is None else np.asarray(u_nom, dtype=float).reshape(-1)
    return StepOutput(
        OK, 0.0, v_cmd, omega_cmd, lin, ang, h, qp, u, u_nom, prep.x8, fallback, toward
    )


def advance(state: BridgeState, out: StepOutput) -> BridgeState:
    """The state after publishing ``out``: the targets it sent (reset after a stop) and the
    fallback counts."""
    if out.status != OK:
        return state._replace(v_ref=None, omega_ref=None)
    fallbacks = state.fallbacks
    if out.fallback in (FALLBACK_BRAKE, FALLBACK_GUARD):
        name = FALLBACK_NAMES[out.fallback]
        fallbacks = {**fallbacks, name: fallbacks.get(name, 0) + 1}
    return state._replace(v_ref=out.v_cmd, omega_ref=out.omega_cmd, fallbacks=fallbacks)


def step(
    state: BridgeState,
    now: float,
    params: BridgeParams,
    law: ControlLaw,
    on_error: Callable[[Exception], None] | None = None,
) -> tuple[BridgeState, StepOutput]:
    """:func:`prepare`, ``law(t, x8, cov, u_nom, goal)``, :func:`finish`, :func:`advance`.

    A law (or a command) that raises gives zero velocity with status ``controller_error``;
    ``on_error(exc)`` sees the exception.
    """
    prep = prepare(state, now, params)
    state = state._replace(ticks=state.ticks + 1)
    if prep.status != OK:
        out = stop_output(prep.status, prep.age)
        return advance(state, out), out
    try:
        u, data = law(prep.t, prep.x8, prep.cov, prep.u_nom, prep.goal)
        out = finish(prep, u, data, params)
    except Exception as exc:  # noqa: BLE001 - the node must never crash on a bad step
        if on_error is not None:
            on_error(exc)
        out = stop_output(CONTROLLER_ERROR)
    return advance(state, out), out


def status_text(
    out: StepOutput, drops: Mapping[str, int], fallbacks: Mapping[str, int] | None = None
) -> str:
    """One line for ``<diagnostics>/status``:
    ``"<status> [age=<s>] [qp=<qp> fallback=<none|brake|guard>] [fallbacks=brake=<n>,guard=<n>]
    [dropped=<kind>=<n>,...]"`` (``qp``/``fallback`` when the controller ran; ``fallbacks``,
    the steps counted so far, once there is one)."""
    parts = [out.status]
    if out.status.startswith("stale"):
        parts.append(f"age={out.age:.3f}")
    if out.status == OK:
        parts.append(f"qp={QP_NAMES.get(out.qp_status, str(out.qp_status))}")
        parts.append(f"fallback={FALLBACK_NAMES.get(out.fallback, str(out.fallback))}")
    if fallbacks and any(fallbacks.values()):
        parts.append(
            "fallbacks=" + ",".join(f"{k}={fallbacks.get(k, 0)}" for k in ("brake", "guard"))
        )
    if drops:
        parts.append("dropped=" + ",".join(f"{k}={n}" for k, n in sorted(drops.items())))
    return " ".join(parts)


__all__ = [
    "CONTROLLER_ERROR",
    "FALLBACK_BRAKE",
    "FALLBACK_GUARD",
    "FALLBACK_NAMES",
    "FALLBACK_NONE",
    "INVALID",
    "MALFORMED",
    "NONFINITE",
    "NO_QP",
    "OK",
    "OUT_OF_ORDER",
    "QP_NAMES",
    "STALE_HUMAN",
    "STALE_NOMINAL",
    "STALE_ODOMETRY",
    "WAITING_HUMAN",
    "WAITING_NOMINAL",
    "WAITING_ODOMETRY",
    "WRONG_FRAME",
    "BridgeState",
    "ControlLaw",
    "HumanFilter",
    "HumanTrack",
    "InputError",
    "OdomSample",
    "PlanarTransform",
    "PoseSample",
    "Prepared",
    "SafetyFilter",
    "StepOutput",
    "Transport",
    "advance",
    "centre_pose",
    "fill_twist",
    "finish",
    "make_safety_filter",
    "nominal_from_twist",
    "on_goal",
    "on_human_pose",
    "on_nominal",
    "on_odometry",
    "prepare",
    "quaternion_from_yaw",
    "read_odometry",
    "read_pose_stamped",
    "read_twist",
    "robot_state",
    "seconds_to_stamp",
    "stamp_seconds",
    "status_text",
    "step",
    "stop_output",
    "twist_fields",
    "update_human_track",
    "velocity_command",
    "watchdog",
    "wrap_angle",
    "yaw_from_quaternion",
]
