"""ROS 2 on the wire without ROS: Cyclone DDS mirror types and a DDS transport.

A ROS 2 message travels as a plain DDS sample (little-endian XCDR1, no keys) of a struct named
``<pkg>::msg::dds_::<Type>_`` on topic ``rt/<ros name without the leading slash>``. The
dataclasses below mirror the Jazzy message definitions field by field, so a Cyclone peer and a
Fast DDS (rclpy) peer exchange samples directly; ``tests/test_ros_wire.py`` checks their
serialized bytes against ``rosbags``.

:class:`DdsTransport` has the interface of :class:`cbfkit_mj.ros.core.Transport`, like the rclpy
one. Cyclone reads its configuration from ``CYCLONEDDS_URI``; when that is unset the transport
uses the shipped ``cbfkit_mj/data/cyclonedds_lo.xml`` (loopback only, multicast off). On a
robot network, point ``CYCLONEDDS_URI`` at a configuration for that network.
"""

import logging
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib import resources
from typing import Any

from cyclonedds.core import (
    InstanceState,
    Policy,
    Qos,
    ReadCondition,
    SampleState,
    ViewState,
    WaitSet,
)
from cyclonedds.domain import DomainParticipant
from cyclonedds.idl import IdlStruct
from cyclonedds.idl.types import array, float64, int32, sequence, uint32
from cyclonedds.internal import InvalidSample
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from cyclonedds.util import duration

_log = logging.getLogger("cbfkit_mj.ros")


# --------------------------------------------------------------------------------------------
# Mirror types (ROS 2 Jazzy field order and defaults)
# --------------------------------------------------------------------------------------------
@dataclass
class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: int32 = 0
    nanosec: uint32 = 0


@dataclass
class Header(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    stamp: Time = field(default_factory=Time)
    frame_id: str = ""


@dataclass
class Float64(IdlStruct, typename="std_msgs::msg::dds_::Float64_"):
    data: float64 = 0.0


@dataclass
class Int32(IdlStruct, typename="std_msgs::msg::dds_::Int32_"):
    data: int32 = 0


@dataclass
class String(IdlStruct, typename="std_msgs::msg::dds_::String_"):
    data: str = ""


@dataclass
class MultiArrayDimension(IdlStruct, typename="std_msgs::msg::dds_::MultiArrayDimension_"):
    label: str = ""
    size: uint32 = 0
    stride: uint32 = 0


@dataclass
class MultiArrayLayout(IdlStruct, typename="std_msgs::msg::dds_::MultiArrayLayout_"):
    dim: sequence[MultiArrayDimension] = field(default_factory=list)
    data_offset: uint32 = 0


@dataclass
class Float64MultiArray(IdlStruct, typename="std_msgs::msg::dds_::Float64MultiArray_"):
    layout: MultiArrayLayout = field(default_factory=MultiArrayLayout)
    data: sequence[float64] = field(default_factory=list)


@dataclass
class Vector3(IdlStruct, typename="geometry_msgs::msg::dds_::Vector3_"):
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0


@dataclass
class Twist(IdlStruct, typename="geometry_msgs::msg::dds_::Twist_"):
    linear: Vector3 = field(default_factory=Vector3)
    angular: Vector3 = field(default_factory=Vector3)


@dataclass
class Point(IdlStruct, typename="geometry_msgs::msg::dds_::Point_"):
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0


@dataclass
class Quaternion(IdlStruct, typename="geometry_msgs::msg::dds_::Quaternion_"):
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0
    w: float64 = 1.0  # ROS default: the identity rotation


@dataclass
class Pose(IdlStruct, typename="geometry_msgs::msg::dds_::Pose_"):
    position: Point = field(default_factory=Point)
    orientation: Quaternion = field(default_factory=Quaternion)


@dataclass
class PoseStamped(IdlStruct, typename="geometry_msgs::msg::dds_::PoseStamped_"):
    header: Header = field(default_factory=Header)
    pose: Pose = field(default_factory=Pose)


def _zeros36() -> list[float]:
    return [0.0] * 36


@dataclass
class PoseWithCovariance(IdlStruct, typename="geometry_msgs::msg::dds_::PoseWithCovariance_"):
    pose: Pose = field(default_factory=Pose)
    covariance: array[float64, 36] = field(default_factory=_zeros36)


@dataclass
class TwistWithCovariance(IdlStruct, typename="geometry_msgs::msg::dds_::TwistWithCovariance_"):
    twist: Twist = field(default_factory=Twist)
    covariance: array[float64, 36] = field(default_factory=_zeros36)


@dataclass
class Odometry(IdlStruct, typename="nav_msgs::msg::dds_::Odometry_"):
    header: Header = field(default_factory=Header)
    child_frame_id: str = ""
    pose: PoseWithCovariance = field(default_factory=PoseWithCovariance)
    twist: TwistWithCovariance = field(default_factory=TwistWithCovariance)


MESSAGE_TYPES: dict[str, type[IdlStruct]] = {
    "builtin_interfaces/msg/Time": Time,
    "std_msgs/msg/Header": Header,
    "std_msgs/msg/Float64": Float64,
    "std_msgs/msg/Int32": Int32,
    "std_msgs/msg/String": String,
    "std_msgs/msg/MultiArrayDimension": MultiArrayDimension,
    "std_msgs/msg/MultiArrayLayout": MultiArrayLayout,
    "std_msgs/msg/Float64MultiArray": Float64MultiArray,
    "geometry_msgs/msg/Vector3": Vector3,
    "geometry_msgs/msg/Twist": Twist,
    "geometry_msgs/msg/Point": Point,
    "geometry_msgs/msg/Quaternion": Quaternion,
    "geometry_msgs/msg/Pose": Pose,
    "geometry_msgs/msg/PoseStamped": PoseStamped,
    "geometry_msgs/msg/PoseWithCovariance": PoseWithCovariance,
    "geometry_msgs/msg/TwistWithCovariance": TwistWithCovariance,
    "nav_msgs/msg/Odometry": Odometry,
}
"""ROS type name -> mirror dataclass."""


def dds_type_name(ros_type: str) -> str:
    """``"geometry_msgs/msg/Twist"`` -> ``"geometry_msgs::msg::dds_::Twist_"``."""
    pkg, kind, name = _split_type(ros_type)
    return f"{pkg}::{kind}::dds_::{name}_"


def _split_type(ros_type: str) -> tuple[str, str, str]:
    parts = ros_type.split("/")
    if len(parts) != 3 or not all(parts):
        raise ValueError(f"type name must look like 'pkg/msg/Type', got {ros_type!r}")
    return parts[0], parts[1], parts[2]


def dds_topic_name(ros_topic: str) -> str:
    """ROS topic name -> DDS topic name: ``"/a/b"`` and ``"a/b"`` -> ``"rt/a/b"``.

    Only absolute or relative names in the root namespace are supported (no ``~``).
    """
    if not isinstance(ros_topic, str) or not ros_topic.strip("/"):
        raise ValueError(f"topic must be a non-empty ROS name, got {ros_topic!r}")
    if ros_topic.startswith("~") or any(c.isspace() for c in ros_topic) or "//" in ros_topic:
        raise ValueError(
            f"topic must be a plain ROS name (no '~', spaces or '//'), got {ros_topic!r}"
        )
    return "rt/" + ros_topic.strip("/")


def shipped_cyclone_config() -> str:
    """``file://`` URI of the shipped loopback-only Cyclone configuration."""
    path = resources.files("cbfkit_mj") / "data" / "cyclonedds_lo.xml"
    return "file://" + str(path)


# --------------------------------------------------------------------------------------------
# Transport
# --------------------------------------------------------------------------------------------
class DdsTransport:
    """The :class:`cbfkit_mj.ros.core.Transport` interface over one Cyclone DDS participant.

    ``domain_id``: the ROS domain (default: ``ROS_DOMAIN_ID``, else 0). Callbacks run inside
    :meth:`spin_once`. A sample that cannot be decoded reaches its callback as ``None`` (the
    bridge counts it as malformed).
    """

    name = "dds"

    def __init__(self, domain_id: int | None = None, node_name: str = "cbfkit_mj"):
        if "CYCLONEDDS_URI" not in os.environ:
            os.environ["CYCLONEDDS_URI"] = shipped_cyclone_config()
        if domain_id is None:
            domain_id = int(os.environ.get("ROS_DOMAIN_ID", "0") or 0)
        self.node_name = node_name
        self._dp = DomainParticipant(domain_id)
        self._topics: dict[str, Topic] = {}
        self._readers: list[tuple[DataReader, Callable[[Any], None]]] = []
        self._writers: list[DataWriter] = []
        self._waitset = WaitSet(self._dp)
        self._closed = False

    def _topic(self, ros_topic: str, type_name: str) -> Topic:
        name = dds_topic_name(ros_topic)
        cls = MESSAGE_TYPES.get(type_name)
        if cls is None:
            raise ValueError(f"type_name must be one of {sorted(MESSAGE_TYPES)}, got {type_name!r}")
        topic = self._topics.get(name)
        if topic is None:
            topic = self._topics[name] = Topic(self._dp, name, cls)
        elif topic.data_type is not cls:
            raise ValueError(f"topic {ros_topic!r} already used with another type")
        return topic

    def message(self, type_name: str) -> Any:
        try:
            return MESSAGE_TYPES[type_name]()
        except KeyError:
            raise ValueError(
                f"type_name must be one of {sorted(MESSAGE_TYPES)}, got {type_name!r}"
            ) from None

    def publisher(
        self, topic: str, type_name: str, *, reliable: bool, depth: int = 1
    ) -> Callable[[Any], None]:
        rel = (
            Policy.Reliability.Reliable(max_blocking_time=duration(milliseconds=100))
            if reliable
            else Policy.Reliability.BestEffort
        )
        qos = Qos(rel, Policy.History.KeepLast(depth), Policy.Durability.Volatile)
        writer = DataWriter(self._dp, self._topic(topic, type_name), qos=qos)
        self._writers.append(writer)
        return writer.write

    def subscribe(
        self,
        topic: str,
        type_name: str,
        callback: Callable[[Any], None],
        *,
        reliable: bool = False,
        depth: int = 5,
    ) -> None:
        rel = (
            Policy.Reliability.Reliable(max_blocking_time=duration(milliseconds=100))
            if reliable
            else Policy.Reliability.BestEffort
        )
        qos = Qos(rel, Policy.History.KeepLast(depth), Policy.Durability.Volatile)
        reader = DataReader(self._dp, self._topic(topic, type_name), qos=qos)
        self._waitset.attach(
            ReadCondition(reader, SampleState.Any | ViewState.Any | InstanceState.Any)
        )
        self._readers.append((reader, callback))

    def spin_once(self, timeout: float) -> None:
        if self._readers:
            self._waitset.wait(duration(seconds=max(0.0, timeout)))
        else:
            time.sleep(max(0.0, timeout))
        for reader, callback in self._readers:
            for _ in range(64):  # bounded: a reader that keeps failing cannot stall the loop
                try:
                    samples = reader.take(N=1)
                except Exception:  # noqa: BLE001 - undecodable sample: report it as malformed
                    callback(None)
                    continue
                if not samples:
                    break
                sample = samples[0]
                if isinstance(sample, InvalidSample):  # dispose / unregister notices
                    continue
                callback(sample)

    def now(self) -> float:
        return time.monotonic()

    def clock(self) -> float:
        """Wall-clock time [s] for message stamps."""
        return time.time()

    def log(self, level: str, text: str) -> None:
        _emit(self.node_name, level, text)

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._readers.clear()
            self._writers.clear()
            self._topics.clear()
            self._waitset = None  # type: ignore[assignment]
            self._dp = None  # type: ignore[assignment]


def _emit(node: str, level: str, text: str) -> None:
    lvl = {
        "debug": logging.DEBUG,
        "info": logging.INFO,
        "warn": logging.WARNING,
        "error": logging.ERROR,
    }.get(level, logging.INFO)
    if _log.handlers or logging.getLogger().handlers:
        _log.log(lvl, "[%s] %s", node, text)
    else:
        print(f"[{level.upper()}] [{node}] {text}", file=sys.stderr, flush=True)
