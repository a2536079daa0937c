"""Pure core of the ROS 2 safety-filter bridge: no ROS import, no I/O.

Everything here reads messages **by attribute** (``msg.header.stamp.sec``,
``msg.pose.pose.position.x``, ...), so the same code runs on rclpy messages and on the
Cyclone DDS mirror types of :mod:`cbfkit_mj.ros.dds`. The imperative shell
(:mod:`cbfkit_mj.ros.rclpy_node`) feeds received messages to the ``on_*`` handlers, calls
:func:`prepare`, the control law and :func:`finish` at every tick, and publishes the result.

Conventions (ROS REP 103/105, SI units):

- ``odom`` frame: where the wheel odometry lives; ``world`` frame: where the scenario (corridor,
  goal) and the motion-capture human pose live. ``world_from_odom = (x, y, yaw)`` is the pose of
  the odom frame in the world frame [m, m, rad].
- Odometry reports the **base centre** (``base_footprint``); the control state is the **axle
  midpoint** ``p = c - d (cos th, sin th)`` with ``d = axle_offset`` (a true unicycle point).
- Control state ``x8 = [x, y, v, theta, xh, yh, vxh, vyh]`` [m, m, m/s, rad, m, m, m/s, m/s];
  control ``u = [a, omega]`` [m/s^2, rad/s]; the command is ``v_cmd = clip(v + a dt)``.

Bad input never raises out of a handler: a message that is malformed (missing field, wrong
type), non-finite, in the wrong frame or out of order is dropped and counted per kind
``"<source>:<reason>"``; the handler returns the :class:`InputError` the **first** time a kind is
seen so the shell logs it once (later ones are only counted; the counts go out on the status
topic).

:func:`make_safety_filter` builds the control law from a scenario (the HSR CBF-QP of
:mod:`cbfkit_mj.hsr.controller`, JAX, compiled on first use); tests inject any callable instead.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING, Any, NamedTuple, Protocol

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from cbfkit_mj.ros.params import BridgeParams

# Drop reasons (the second half of a drop kind "<source>:<reason>").
MALFORMED = "malformed"
NONFINITE = "nonfinite"
WRONG_FRAME = "frame"
OUT_OF_ORDER = "order"
INVALID = "invalid"

# Watchdog / bridge status strings (published on <diagnostics>/status).
OK = "ok"
WAITING_ODOMETRY = "waiting_odometry"
STALE_ODOMETRY = "stale_odometry"
WAITING_HUMAN = "waiting_human"
STALE_HUMAN = "stale_human"
WAITING_NOMINAL = "waiting_nominal"
STALE_NOMINAL = "stale_nominal"
CONTROLLER_ERROR = "controller_error"

NO_QP = -1  # qp_status published when the controller did not run (watchdog stop)


# --------------------------------------------------------------------------------------------
# Transport interface (implemented by rclpy_node.RclpyTransport and dds.DdsTransport)
# --------------------------------------------------------------------------------------------
class Transport(Protocol):
    """What the bridge and the simulated robot need from a ROS 2 transport.

    Type names are ROS names (``"geometry_msgs/msg/Twist"``); topic names are ROS names
    (``"/omni_base_controller/cmd_vel"``, relative names resolve to ``/name``).
    """

    name: str

    def message(self, type_name: str) -> Any:
        """A new, zero-initialised message whose fields are set by attribute."""

    def publisher(self, topic: str, type_name: str, *, reliable: bool,
                  depth: int = 1) -> Callable[[Any], None]:
        """A function that publishes one message on ``topic``."""

    def subscribe(self, topic: str, type_name: str, callback: Callable[[Any], None], *,
                  reliable: bool = False, depth: int = 5) -> None:
        """Call ``callback(msg)`` from :meth:`spin_once` for each received message."""

    def spin_once(self, timeout: float) -> None:
        """Wait up to ``timeout`` [s] for input and run the callbacks of what arrived."""

    def now(self) -> float:
        """Monotonic time [s] (for the watchdog and the loop rate)."""

    def log(self, level: str, text: str) -> None:
        """Log one line (``level`` in ``debug, info, warn, error``)."""

    def close(self) -> None:
        """Release the participant / node."""


# --------------------------------------------------------------------------------------------
# Messages -> numbers
# --------------------------------------------------------------------------------------------
class InputError(ValueError):
    """A message that cannot be used: ``kind = "<source>:<reason>"``."""

    def __init__(self, source: str, reason: str, detail: str):
        super().__init__(f"{source}: {reason}: {detail}")
        self.source, self.reason, self.detail = source, reason, detail

    @property
    def kind(self) -> str:
        return f"{self.source}:{self.reason}"


class OdomSample(NamedTuple):
    """Planar wheel odometry of the base centre in the odom frame.

    ``stamp`` [s] (header), ``x, y`` [m], ``theta`` [rad], ``v`` forward speed [m/s] and
    ``omega`` yaw rate [rad/s] (both in the child frame, REP 105).
    """

    stamp: float
    x: float
    y: float
    theta: float
    v: float
    omega: float


class PoseSample(NamedTuple):
    """A planar pose: ``stamp`` [s], ``x, y`` [m], ``theta`` [rad], ``frame`` (header frame_id)."""

    stamp: float
    x: float
    y: float
    theta: float
    frame: str


def _num(source: str, obj: Any, *path: str) -> float:
    """``float(obj.<path>)``; missing or non-numeric -> InputError(malformed)."""
    value = obj
    try:
        for name in path:
            value = getattr(value, name)
        if isinstance(value, bool | str | bytes) or value is None:
            raise TypeError(type(value).__name__)
        return float(value)
    except (AttributeError, TypeError, ValueError, OverflowError) as exc:
        raise InputError(source, MALFORMED, f"field {'.'.join(path)}: {exc!r}") from None


def _str(source: str, obj: Any, *path: str) -> str:
    value = obj
    try:
        for name in path:
            value = getattr(value, name)
    except AttributeError as exc:
        raise InputError(source, MALFORMED, f"field {'.'.join(path)}: {exc!r}") from None
    if not isinstance(value, str):
        raise InputError(source, MALFORMED, f"field {'.'.join(path)} is not a string")
    return value


def _finite(source: str, **values: float) -> None:
    bad = [k for k, v in values.items() if not math.isfinite(v)]
    if bad:
        raise InputError(source, NONFINITE, "non-finite " + ", ".join(bad))


def _frame(source: str, field: str, got: str, want: str) -> None:
    if want and got.lstrip("/") != want.lstrip("/"):
        raise InputError(source, WRONG_FRAME, f"{field} is {got!r}, expected {want!r}")


def stamp_seconds(source: str, header: Any) -> float:
    """``header.stamp`` (``int32 sec``, ``uint32 nanosec``) as seconds."""
    sec = _num(source, header, "stamp", "sec")
    nsec = _num(source, header, "stamp", "nanosec")
    if not (0 <= nsec < 1e9):
        raise InputError(source, MALFORMED, f"stamp.nanosec out of range: {nsec}")
    return sec + 1e-9 * nsec


def seconds_to_stamp(t: float) -> tuple[int, int]:
    """Seconds -> ``(sec, nanosec)`` with ``0 <= nanosec < 1e9`` (floor for negative times)."""
    total = int(round(t * 1e9))
    sec, nsec = divmod(total, 1_000_000_000)
    return int(sec), int(nsec)


def yaw_from_quaternion(x: float, y: float, z: float, w: float) -> float:
    """Heading [rad] of the body x-axis projected on the ground plane (ZYX yaw).

    The quaternion need not be normalised; its norm must be > 0.
    """
    return math.atan2(2.0 * (w * z + x * y), w * w + x * x - y * y - z * z)


def quaternion_from_yaw(yaw: float) -> tuple[float, float, float, float]:
    """``(x, y, z, w)`` of a pure rotation by ``yaw`` [rad] about z."""
    return 0.0, 0.0, math.sin(0.5 * yaw), math.cos(0.5 * yaw)


def _orientation_yaw(source: str, pose: Any) -> float:
    qx = _num(source, pose, "orientation", "x")
    qy = _num(source, pose, "orientation", "y")
    qz = _num(source, pose, "orientation", "z")
    qw = _num(source, pose, "orientation", "w")
    _finite(source, qx=qx, qy=qy, qz=qz, qw=qw)
    if qx * qx + qy * qy + qz * qz + qw * qw < 1e-12:
        raise InputError(source, MALFORMED, "orientation quaternion has zero norm")
    return yaw_from_quaternion(qx, qy, qz, qw)


def read_odometry(msg: Any, odom_frame: str = "odom", base_frame: str = "",
                  source: str = "odometry") -> OdomSample:
    """``nav_msgs/Odometry`` -> :class:`OdomSample`.

    Raises :class:`InputError` when a field is missing or not a number (``malformed``), a value
    is NaN/inf (``nonfinite``), or ``header.frame_id`` differs from ``odom_frame`` /
    ``child_frame_id`` from ``base_frame`` (``frame``; an empty expected name accepts any).
    """
    stamp = stamp_seconds(source, _get(source, msg, "header"))
    _frame(source, "header.frame_id", _str(source, msg, "header", "frame_id"), odom_frame)
    _frame(source, "child_frame_id", _str(source, msg, "child_frame_id"), base_frame)
    pose = _get(source, msg, "pose", "pose")
    x = _num(source, pose, "position", "x")
    y = _num(source, pose, "position", "y")
    v = _num(source, msg, "twist", "twist", "linear", "x")
    omega = _num(source, msg, "twist", "twist", "angular", "z")
    _finite(source, x=x, y=y, v=v, omega=omega)
    theta = _orientation_yaw(source, pose)
    return OdomSample(stamp, x, y, theta, v, omega)


def read_pose_stamped(msg: Any, frames: tuple[str, ...], source: str = "pose") -> PoseSample:
    """``geometry_msgs/PoseStamped`` -> :class:`PoseSample`; ``header.frame_id`` must be one of
    ``frames`` (leading ``/`` ignored). Errors as in :func:`read_odometry`."""
    stamp = stamp_seconds(source, _get(source, msg, "header"))
    frame = _str(source, msg, "header", "frame_id")
    if not any(frame.lstrip("/") == f.lstrip("/") for f in frames):
        raise InputError(source, WRONG_FRAME, f"header.frame_id is {frame!r}, expected one of "
                                               f"{list(frames)}")
    pose = _get(source, msg, "pose")
    x = _num(source, pose, "position", "x")
    y = _num(source, pose, "position", "y")
    _finite(source, x=x, y=y)
    try:
        theta = _orientation_yaw(source, pose)
    except InputError as exc:
        # A position-only mocap rigid body may publish a zero quaternion: keep the position.
        if exc.reason != MALFORMED or "zero norm" not in exc.detail:
            raise
        theta = 0.0
    return PoseSample(stamp, x, y, theta, frame.lstrip("/"))


def read_twist(msg: Any, source: str = "nominal") -> tuple[float, float]:
    """``geometry_msgs/Twist`` -> ``(v, omega)`` = ``(linear.x, angular.z)`` [m/s, rad/s]."""
    v = _num(source, msg, "linear", "x")
    omega = _num(source, msg, "angular", "z")
    _finite(source, v=v, omega=omega)
    return v, omega


def _get(source: str, obj: Any, *path: str) -> Any:
    try:
        for name in path:
            obj = getattr(obj, name)
    except AttributeError as exc:
        raise InputError(source, MALFORMED, f"field {'.'.join(path)}: {exc!r}") from None
    return obj


# --------------------------------------------------------------------------------------------
# Frames
# --------------------------------------------------------------------------------------------
class PlanarTransform(NamedTuple):
    """Pose of frame B in frame A: ``(x, y, yaw)`` [m, m, rad]; maps B coordinates to A."""

    x: float = 0.0
    y: float = 0.0
    yaw: float = 0.0

    def apply(self, x: float, y: float, theta: float = 0.0) -> tuple[float, float, float]:
        """A-frame coordinates of the B-frame pose ``(x, y, theta)``."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return self.x + c * x - s * y, self.y + s * x + c * y, wrap_angle(theta + self.yaw)

    def rotate(self, vx: float, vy: float) -> tuple[float, float]:
        """A-frame components of the B-frame vector ``(vx, vy)``."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return c * vx - s * vy, s * vx + c * vy

    def inverse(self) -> PlanarTransform:
        """Pose of A in B."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return PlanarTransform(-(c * self.x + s * self.y), s * self.x - c * self.y, -self.yaw)


def wrap_angle(a: float) -> float:
    """Angle wrapped to ``[-pi, pi)``."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def robot_state(odom: OdomSample, world_from_odom: PlanarTransform,
                axle_offset: float) -> np.ndarray:
    """Control state ``(4,) [x, y, v, theta]`` of the axle midpoint in the world frame.

    The base centre ``c`` (odometry) maps to the axle midpoint ``c - d (cos th, sin th)``; the
    forward speed is the same for every point on the heading axis of a rigid body.
    """
    cx, cy, th = world_from_odom.apply(odom.x, odom.y, odom.theta)
    return np.array([cx - axle_offset * math.cos(th), cy - axle_offset * math.sin(th), odom.v,
                     th])


def centre_pose(x4: np.ndarray, axle_offset: float) -> tuple[float, float, float]:
    """Base-centre pose ``(x, y, theta)`` of the axle-midpoint state ``x4 = [x, y, v, theta]``."""
    x, y, _, th = (float(v) for v in x4)
    return x + axle_offset * math.cos(th), y + axle_offset * math.sin(th), th


# --------------------------------------------------------------------------------------------
# Human state estimate (constant-velocity Kalman filter with the period taken from the stamps)
# --------------------------------------------------------------------------------------------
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


def update_human_track(track: HumanTrack | None, stamp: float, x: float, y: float,
                       filt: HumanFilter) -> HumanTrack:
    """Fold one position fix ``(x, y)`` taken at ``stamp`` [s] into the track.

    The first fix starts ``z = [x, y, 0, 0]``, ``cov = diag(s^2, s^2, sv^2, sv^2)``. Later ones
    predict over ``dt = stamp - track.stamp`` with the constant-velocity model (per axis
    ``F = [[1, dt], [0, 1]]``, ``Q = q [[dt^3/3, dt^2/2], [dt^2/2, dt]]``) and update with
    ``H = [I 0]``, ``R = s^2 I`` (Joseph form). This is the recursion of
    :func:`cbfkit_mj.hsr.controller.constant_velocity_kalman` with ``dt`` read from the stamps
    (motion capture does not arrive on the control clock). ``stamp`` must increase.
    """
    s2 = max(float(filt.position_std), 1e-3) ** 2
    meas = np.array([x, y], dtype=float)
    if track is None:
        sv2 = float(filt.velocity_std) ** 2
        return HumanTrack(stamp, np.concatenate([meas, [0.0, 0.0]]),
                          np.diag([s2, s2, sv2, sv2]), 1)
    dt = stamp - track.stamp
    if not dt > 0.0:
        raise ValueError(f"stamp must increase, got {stamp} after {track.stamp}")
    eye2 = np.eye(2)
    F = np.kron(np.array([[1.0, dt], [0.0, 1.0]]), eye2)
    Q = filt.accel_noise * np.kron(np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]]), eye2)
    H = np.hstack([eye2, np.zeros((2, 2))])
    R = s2 * eye2
    zp = F @ track.z
    cp = F @ track.cov @ F.T + Q
    S = H @ cp @ H.T + R
    K = np.linalg.solve(S, H @ cp).T
    zn = zp + K @ (meas - H @ zp)
    ikh = np.eye(4) - K @ H
    cn = ikh @ cp @ ikh.T + K @ R @ K.T
    return HumanTrack(stamp, zn, cn, track.count + 1)


# --------------------------------------------------------------------------------------------
# Commands
# --------------------------------------------------------------------------------------------
def velocity_command(u: np.ndarray, v: float, dt: float, v_min: float, v_max: float,
                     omega_max: float) -> tuple[float, float]:
    """``u = [a, omega]`` -> ``(v_cmd, omega_cmd)`` with ``v_cmd = clip(v + a dt, v_min, v_max)``
    and ``omega_cmd = clip(omega, -omega_max, omega_max)`` [m/s, rad/s]."""
    a, omega = float(u[0]), float(u[1])
    return (min(max(v + a * dt, v_min), v_max), min(max(omega, -omega_max), omega_max))


def nominal_from_twist(v_nom: float, omega_nom: float, v: float, dt: float) -> np.ndarray:
    """A nominal velocity command -> nominal control ``(2,) [a, omega]``: the acceleration that
    reaches ``v_nom`` in one control period ``dt``."""
    return np.array([(v_nom - v) / dt, omega_nom])


def twist_fields(v_cmd: float, omega_cmd: float, lateral_offset: float = 0.0
                 ) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """``(linear, angular)`` of the base-frame Twist that moves the axle midpoint as a unicycle.

    A rigid body turning at ``omega`` with the axle midpoint moving forward at ``v`` moves its
    centre (``lateral_offset = d`` ahead of the axle) at ``(v, d omega)`` in the body frame. An
    omnidirectional base (the real HSR) needs the lateral term; a differential drive ignores
    it. ``lateral_offset = 0`` gives the plain ``(v, 0, 0), (0, 0, omega)``.
    """
    return (v_cmd, lateral_offset * omega_cmd, 0.0), (0.0, 0.0, omega_cmd)


def fill_twist(msg: Any, linear: tuple[float, float, float],
               angular: tuple[float, float, float]) -> Any:
    """Set ``msg.linear`` / ``msg.angular`` by attribute (rclpy or DDS mirror); returns ``msg``."""
    msg.linear.x, msg.linear.y, msg.linear.z = (float(v) for v in linear)
    msg.angular.x, msg.angular.y, msg.angular.z = (float(v) for v in angular)
    return msg


# --------------------------------------------------------------------------------------------
# Bridge state machine
# --------------------------------------------------------------------------------------------
class BridgeState(NamedTuple):
    """Everything the bridge remembers between messages (immutable; handlers return a new one).

    ``*_rx`` are receive times on the transport's monotonic clock [s] (the watchdog uses them,
    so clock offsets between machines do not matter); ``drops`` counts dropped messages per kind.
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


def _drop(state: BridgeState, err: InputError) -> tuple[BridgeState, InputError | None]:
    drops = dict(state.drops)
    first = err.kind not in drops
    drops[err.kind] = drops.get(err.kind, 0) + 1
    return state._replace(drops=drops), (err if first else None)


def on_odometry(state: BridgeState, msg: Any, now: float, params: BridgeParams
                ) -> tuple[BridgeState, InputError | None]:
    """Handle one odometry message received at ``now``: store it, or drop and count it.

    Returns the new state and, the first time a drop kind occurs, the :class:`InputError`
    (its ``kind`` and ``detail`` are what the shell logs once); otherwise ``None``.
    """
    try:
        odom = read_odometry(msg, params.odom_frame, params.base_frame)
        if state.odom is not None and odom.stamp < state.odom.stamp:
            raise InputError("odometry", OUT_OF_ORDER,
                             f"stamp {odom.stamp} before {state.odom.stamp}")
    except InputError as err:
        return _drop(state, err)
    first = odom.stamp if state.first_stamp is None else state.first_stamp
    return state._replace(odom=odom, odom_rx=now, first_stamp=first), None


def on_human_pose(state: BridgeState, msg: Any, now: float, params: BridgeParams
                  ) -> tuple[BridgeState, InputError | None]:
    """Handle one human ``PoseStamped`` (world frame): update the velocity estimate."""
    try:
        pose = read_pose_stamped(msg, (params.world_frame,), source="human_pose")
        if state.human is not None and not pose.stamp > state.human.stamp:
            raise InputError("human_pose", OUT_OF_ORDER,
                             f"stamp {pose.stamp} not after {state.human.stamp}")
    except InputError as err:
        return _drop(state, err)
    track = update_human_track(state.human, pose.stamp, pose.x, pose.y,
                               HumanFilter(params.human_position_std, params.human_accel_noise,
                                           params.human_velocity_std))
    return state._replace(human=track, human_rx=now), None


def on_nominal(state: BridgeState, msg: Any, now: float, params: BridgeParams
               ) -> tuple[BridgeState, InputError | None]:
    """Handle one nominal ``Twist`` (``cmd_vel_nominal``)."""
    try:
        v, omega = read_twist(msg, source="nominal")
    except InputError as err:
        return _drop(state, err)
    return state._replace(nominal=(v, omega), nominal_rx=now), None


def on_goal(state: BridgeState, msg: Any, now: float, params: BridgeParams,
            check: Callable[[np.ndarray], None] | None = None
            ) -> tuple[BridgeState, InputError | None]:
    """Handle a goal ``PoseStamped`` in the world or the odom frame (stored in world
    coordinates). ``check(goal (2,))`` may reject it by raising ``ValueError`` (kind
    ``goal:invalid``)."""
    try:
        pose = read_pose_stamped(msg, (params.world_frame, params.odom_frame), source="goal")
        x, y = pose.x, pose.y
        if (pose.frame == params.odom_frame.lstrip("/")
                and pose.frame != params.world_frame.lstrip("/")):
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
    checks = [(state.odom_rx, params.odom_timeout, WAITING_ODOMETRY, STALE_ODOMETRY),
              (state.human_rx, params.human_timeout, WAITING_HUMAN, STALE_HUMAN)]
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
    ``u_nom (2,)`` (external nominal, or ``None`` for the internal LQR) and ``goal (2,)`` or
    ``None`` (the scenario goal)."""

    status: str
    age: float
    t: float
    x8: np.ndarray | None
    u_nom: np.ndarray | None
    goal: np.ndarray | None


def prepare(state: BridgeState, now: float, params: BridgeParams) -> Prepared:
    """Check the watchdog and assemble the controller inputs."""
    status, age = watchdog(state, now, params)
    if status != OK:
        return Prepared(status, age, 0.0, None, None, None)
    assert state.odom is not None and state.human is not None and state.first_stamp is not None
    x4 = robot_state(state.odom, params.world_from_odom, params.axle_offset)
    x8 = np.concatenate([x4, state.human.z])
    u_nom = None
    if params.nominal == "cmd_vel":
        assert state.nominal is not None
        u_nom = nominal_from_twist(*state.nominal, v=x4[2], dt=params.dt)
    goal = None if state.goal is None else np.asarray(state.goal, dtype=float)
    return Prepared(OK, 0.0, state.odom.stamp - state.first_stamp, x8, u_nom, goal)


class StepOutput(NamedTuple):
    """One tick's result: the command and what goes on the diagnostics topics.

    ``v_cmd, omega_cmd`` [m/s, rad/s]; ``linear, angular`` the Twist fields; ``h (k,)`` barrier
    values (empty when the controller did not run); ``qp_status`` (:data:`NO_QP` when it did not
    run); ``status`` string; ``u, u_nom (2,)`` or ``None``; ``x8`` or ``None``.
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


def stop_output(status: str, age: float = 0.0) -> StepOutput:
    """Zero velocity with ``status`` (watchdog or controller error)."""
    lin, ang = twist_fields(0.0, 0.0)
    return StepOutput(status, age, 0.0, 0.0, lin, ang, np.zeros(0), NO_QP, None, None, None)


def finish(prep: Prepared, u: Any, data: Mapping[str, Any], params: BridgeParams) -> StepOutput:
    """Controller output ``u (2,) [a, omega]`` and its ``data`` -> the command.

    A non-finite or mis-shaped ``u`` gives zero velocity with status ``controller_error``.
    """
    assert prep.x8 is not None
    try:
        u = np.asarray(u, dtype=float).reshape(2)
    except (TypeError, ValueError):
        return stop_output(CONTROLLER_ERROR)
    if not np.all(np.isfinite(u)):
        return stop_output(CONTROLLER_ERROR)
    v_cmd, omega_cmd = velocity_command(u, float(prep.x8[2]), params.dt, params.v_min,
                                        params.v_max, params.omega_max)
    lin, ang = twist_fields(v_cmd, omega_cmd,
                            params.axle_offset if params.lateral_compensation else 0.0)
    h = np.asarray(data.get("h", np.zeros(0)), dtype=float).reshape(-1)
    qp = int(np.asarray(data.get("status", NO_QP)))
    u_nom = data.get("u_nom", prep.u_nom)
    u_nom = None if u_nom is None else np.asarray(u_nom, dtype=float).reshape(-1)
    return StepOutput(OK, 0.0, v_cmd, omega_cmd, lin, ang, h, qp, u, u_nom, prep.x8)


ControlLaw = Callable[[float, np.ndarray, "np.ndarray | None", "np.ndarray | None"],
                      tuple[Any, Mapping[str, Any]]]
"""``law(t, x8, u_nom, goal) -> (u (2,), data)``: the safety filter. ``u_nom = None`` means the
internal (LQR) nominal toward ``goal`` (``None``: the scenario goal)."""


class SafetyFilter(NamedTuple):
    """The controller side of the bridge, built by :func:`make_safety_filter`.

    ``law``: a :data:`ControlLaw` (NumPy in, NumPy out, compiled on first use);
    ``check_goal(goal (2,)) -> None`` raises ``ValueError`` for a goal the scenario rejects;
    ``h_names``: names of the entries of ``data["h"]``; ``scenario``: the scenario it was built
    from.
    """

    law: ControlLaw
    check_goal: Callable[[np.ndarray], None]
    h_names: tuple[str, ...]
    scenario: Any


def make_safety_filter(scenario: Any, nominal: str = "goal") -> SafetyFilter:
    """The HSR CBF-QP of :mod:`cbfkit_mj.hsr.controller` as a bridge control law.

    ``nominal="goal"``: exactly :func:`~cbfkit_mj.hsr.controller.make_controller` (LQR nominal
    toward the scenario goal). A goal from the goal topic rebuilds the controller with that goal
    and the start-goal line from the robot's current centre (one compile per new goal; the
    scenario's validation applies: a goal outside the corridor is rejected).

    ``nominal="cmd_vel"``: the same barriers, conditions, limits and QP, with the nominal input
    ``u_nom = [a_nom, omega_nom]`` supplied by the caller (from the nominal Twist, see
    :func:`nominal_from_twist`). It runs on the augmented state ``[x8, u_nom]`` whose last two
    entries have zero dynamics, so the certificate rows are those of ``x8``.
    """
    import jax
    import jax.numpy as jnp

    from cbfkit_mj.certificates import concatenate_certificates
    from cbfkit_mj.certificates.package import collection_from_function
    from cbfkit_mj.controllers import vanilla_cbf_clf_qp_controller
    from cbfkit_mj.hsr import constants as hc
    from cbfkit_mj.hsr import scenario as hs
    from cbfkit_mj.hsr.controller import (
        BARRIER_NAMES,
        barrier_collection,
        control_limits,
        joint_dynamics,
        make_controller,
    )

    if nominal not in ("goal", "cmd_vel"):
        raise ValueError(f"nominal must be one of ('goal', 'cmd_vel'), got {nominal!r}")

    def to_numpy(out: tuple[Any, Mapping[str, Any]]) -> tuple[np.ndarray, dict[str, Any]]:
        u, data = jax.block_until_ready(out)
        return np.asarray(u, dtype=float), {k: np.asarray(v) for k, v in data.items()}

    def goal_scenario(goal: np.ndarray, x8: np.ndarray | None) -> Any:
        changes: dict[str, Any] = {"goal": {"position": [float(goal[0]), float(goal[1])]}}
        if x8 is not None:
            cx, cy, th = centre_pose(x8[:4], hc.BASE_OFFSET)
            try:
                return hs.replace(scenario, robot={"start": [cx, cy, th],
                                                   "start_jitter": [0.0, 0.0, 0.0]}, **changes)
            except hs.ScenarioError:
                pass  # robot too close to a wall for a "start": keep the scenario's line start
        return hs.replace(scenario, **changes)

    def check_goal(goal: np.ndarray) -> None:
        goal_scenario(np.asarray(goal, dtype=float), None)

    if nominal == "goal":
        compiled: dict[tuple[float, float] | None, Callable] = {}

        def law(t: float, x8: np.ndarray, u_nom: np.ndarray | None,
                goal: np.ndarray | None) -> tuple[np.ndarray, dict[str, Any]]:
            key = None if goal is None else (float(goal[0]), float(goal[1]))
            ctrl = compiled.get(key)
            if ctrl is None:
                sc = scenario if goal is None else goal_scenario(np.asarray(goal), x8)
                if len(compiled) >= 8:
                    compiled.pop(next(k for k in compiled if k is not None))
                ctrl = compiled[key] = jax.jit(make_controller(sc, "cbf"))
            return to_numpy(ctrl(jnp.asarray(t, jnp.float32), jnp.asarray(x8, jnp.float32)))

        return SafetyFilter(law, check_goal, tuple(BARRIER_NAMES), scenario)

    base = barrier_collection(scenario)
    lifted = [
        collection_from_function(lambda t, x, f=f: f(t, x[:8]), cond, n=10)
        for f, cond in zip(base.functions, base.conditions, strict=True)
    ]
    barriers = concatenate_certificates(*lifted)
    dyn8 = joint_dynamics()

    def dynamics10(x: Any) -> tuple[Any, Any]:
        f, g = dyn8(x[:8])
        return (jnp.concatenate([f, jnp.zeros(2, f.dtype)]),
                jnp.concatenate([g, jnp.zeros((2, 2), g.dtype)], axis=0))

    qp = vanilla_cbf_clf_qp_controller(
        control_limits=control_limits(scenario),
        nominal_input=lambda t, x: (x[8:10], {}),
        dynamics_func=dynamics10,
        barriers=barriers,
        solver=scenario.controller.solver,
    )

    @jax.jit
    def filtered(t: Any, x10: Any) -> tuple[Any, dict[str, Any]]:
        u, data = qp(t, x10)
        return u, {k: data[k] for k in ("u_nom", "h", "status", "slack", "iterations",
                                        "residual")}

    def law_cmd(t: float, x8: np.ndarray, u_nom: np.ndarray | None,
                goal: np.ndarray | None) -> tuple[np.ndarray, dict[str, Any]]:
        if u_nom is None:
            raise ValueError("the cmd_vel safety filter needs a nominal input u_nom (2,)")
        x10 = np.concatenate([np.asarray(x8, dtype=float), np.asarray(u_nom, dtype=float)])
        return to_numpy(filtered(jnp.asarray(t, jnp.float32), jnp.asarray(x10, jnp.float32)))

    return SafetyFilter(law_cmd, check_goal, tuple(BARRIER_NAMES), scenario)


def step(state: BridgeState, now: float, params: BridgeParams, law: ControlLaw
         ) -> tuple[BridgeState, StepOutput]:
    """:func:`prepare`, the control law, :func:`finish` (a law that raises -> zero velocity)."""
    prep = prepare(state, now, params)
    state = state._replace(ticks=state.ticks + 1)
    if prep.status != OK:
        return state, stop_output(prep.status, prep.age)
    try:
        u, data = law(prep.t, prep.x8, prep.u_nom, prep.goal)
    except Exception:  # noqa: BLE001 - the node must never crash on a bad step
        return state, stop_output(CONTROLLER_ERROR)
    return state, finish(prep, u, data, params)


def status_text(out: StepOutput, drops: Mapping[str, int]) -> str:
    """One line for ``<diagnostics>/status``: ``"<status> age=<s> dropped=<kind>:<n>,..."``."""
    parts = [out.status]
    if out.status.startswith("stale"):
        parts.append(f"age={out.age:.3f}")
    if drops:
        parts.append("dropped=" + ",".join(f"{k}={n}" for k, n in sorted(drops.items())))
    return " ".join(parts)
