"""Messages and frames of the ROS 2 bridge: the transport interface, messages -> numbers,
frames, numbers -> Twist. No ROS import, no I/O.

Everything here reads messages **by attribute** (``msg.header.stamp.sec``,
``msg.pose.pose.position.x``, ...), so the same code runs on rclpy messages and on the
Cyclone DDS mirror types of :mod:`cbfkit_mj.ros.dds`.

Conventions (ROS REP 103/105, SI units):

- ``odom`` frame: where the wheel odometry lives; ``world`` frame: where the scenario (corridor,
  goal) and the motion-capture human pose live. ``world_from_odom = (x, y, yaw)`` is the pose of
  the odom frame in the world frame [m, m, rad].
- Odometry reports the **base centre** (``base_footprint``); the control state is the **axle
  midpoint** ``p = c - d (cos th, sin th)`` with ``d = axle_offset`` (a true unicycle point).

A message that cannot be used raises :class:`InputError` of kind ``"<source>:<reason>"``
(``reason`` one of :data:`MALFORMED`, :data:`NONFINITE`, :data:`WRONG_FRAME`,
:data:`OUT_OF_ORDER`, :data:`INVALID`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, NamedTuple, Protocol

import numpy as np

# Drop reasons (the second half of a drop kind "<source>:<reason>").
MALFORMED = "malformed"
NONFINITE = "nonfinite"
WRONG_FRAME = "frame"
OUT_OF_ORDER = "order"
INVALID = "invalid"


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

    def publisher(
        self, topic: str, type_name: str, *, reliable: bool, depth: int = 1
    ) -> Callable[[Any], None]:
        """A function that publishes one message on ``topic``."""

    def subscribe(
        self,
        topic: str,
        type_name: str,
        callback: Callable[[Any], None],
        *,
        reliable: bool = False,
        depth: int = 5,
    ) -> None:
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


def read_odometry(
    msg: Any, odom_frame: str = "odom", base_frame: str = "", source: str = "odometry"
) -> OdomSample:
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
        raise InputError(
            source, WRONG_FRAME, f"header.frame_id is {frame!r}, expected one of {list(frames)}"
        )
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


def robot_state(
    odom: OdomSample, world_from_odom: PlanarTransform, axle_offset: float
) -> np.ndarray:
    """Control state ``(4,) [x, y, v, theta]`` of the axle midpoint in the world frame.

    The base centre ``c`` (odometry) maps to the axle midpoint ``c - d (cos th, sin th)``; the
    forward speed is the same for every point on the heading axis of a rigid body.
    """
    cx, cy, th = world_from_odom.apply(odom.x, odom.y, odom.theta)
    return np.array([cx - axle_offset * math.cos(th), cy - axle_offset * math.sin(th), odom.v, th])


def centre_pose(x4: np.ndarray, axle_offset: float) -> tuple[float, float, float]:
    """Base-centre pose ``(x, y, theta)`` of the axle-midpoint state ``x4 = [x, y, v, theta]``."""
    x, y, _, th = (float(v) for v in x4)
    return x + axle_offset * math.cos(th), y + axle_offset * math.sin(th), th


# --------------------------------------------------------------------------------------------
# Numbers -> Twist
# --------------------------------------------------------------------------------------------
def twist_fields(
    v_cmd: float, omega_cmd: float, lateral_offset: float = 0.0
) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """``(linear, angular)`` of the base-frame Twist that moves the axle midpoint as a unicycle.

    A rigid body turning at ``omega`` with the axle midpoint moving forward at ``v`` moves its
    centre (``lateral_offset = d`` ahead of the axle) at ``(v, d omega)`` in the body frame. An
    omnidirectional base (the real HSR) needs the lateral term; a differential drive ignores
    it. ``lateral_offset = 0`` gives the plain ``(v, 0, 0), (0, 0, omega)``.
    """
    return (v_cmd, lateral_offset * omega_cmd, 0.0), (0.0, 0.0, omega_cmd)


def fill_twist(
    msg: Any, linear: tuple[float, float, float], angular: tuple[float, float, float]
) -> Any:
    """Set ``msg.linear`` / ``msg.angular`` by attribute (rclpy or DDS mirror); returns ``msg``."""
    msg.linear.x, msg.linear.y, msg.linear.z = (float(v) for v in linear)
    msg.angular.x, msg.angular.y, msg.angular.z = (float(v) for v in angular)
    return msg


__all__ = [
    "INVALID",
    "MALFORMED",
    "NONFINITE",
    "OUT_OF_ORDER",
    "WRONG_FRAME",
    "InputError",
    "OdomSample",
    "PlanarTransform",
    "PoseSample",
    "Transport",
    "centre_pose",
    "fill_twist",
    "quaternion_from_yaw",
    "read_odometry",
    "read_pose_stamped",
    "read_twist",
    "robot_state",
    "seconds_to_stamp",
    "stamp_seconds",
    "twist_fields",
    "wrap_angle",
    "yaw_from_quaternion",
]
