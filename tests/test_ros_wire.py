"""The Cyclone DDS mirror types speak the ROS 2 wire format.

Reference serializers: ``rosbags`` (pure-Python ROS 2 CDR, Jazzy message set) byte for byte,
and rclpy's own ``serialize_message`` (Fast CDR, run in a subprocess) on every byte that is not
alignment padding (Fast DDS leaves padding bytes uninitialised: compare values, not padding).
"""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

cyclonedds = pytest.importorskip("cyclonedds")
rosbags_typesys = pytest.importorskip("rosbags.typesys")

from cbfkit_mj.ros import dds  # noqa: E402

pytestmark = pytest.mark.ros

TS = rosbags_typesys.get_typestore(rosbags_typesys.Stores.ROS2_JAZZY)
BASE, NAME, ARRAY, SEQUENCE = 1, 2, 3, 4
SIZES = {"float64": 8, "int32": 4, "uint32": 4}


def fields(type_name: str) -> list[tuple[str, tuple]]:
    return TS.fielddefs[type_name][1]


def to_rosbags(type_name: str, value) -> object:
    """A mirror instance -> the rosbags message with the same values."""
    kwargs = {}
    for name, (node, desc) in fields(type_name):
        v = getattr(value, name)
        if node == BASE:
            kwargs[name] = v
        elif node == NAME:
            kwargs[name] = to_rosbags(desc, v)
        else:
            (sub_node, sub), _n = desc
            if sub_node == BASE:
                kwargs[name] = np.asarray(v, dtype=sub[0])
            else:
                kwargs[name] = [to_rosbags(sub, e) for e in v]
    return TS.types[type_name](**kwargs)


def data_mask(type_name: str, value) -> np.ndarray:
    """True for the bytes of the serialized message that carry data (XCDR1: each primitive is
    aligned to its size from the start of the payload, after the 4-byte encapsulation header);
    False for alignment padding."""
    mask: list[bool] = [True] * 4
    pos = 0

    def put(n: int, align: int) -> None:
        nonlocal pos
        pad = (-pos) % align
        mask.extend([False] * pad)
        mask.extend([True] * n)
        pos += pad + n

    def base(t: str, v) -> None:
        if t == "string":
            put(4, 4)
            put(len(v.encode()) + 1, 1)
        else:
            put(SIZES[t], SIZES[t])

    def node(kind: int, desc, v) -> None:
        if kind == BASE:
            base(desc[0], v)
        elif kind == NAME:
            walk(desc, v)
        else:
            (sub_node, sub), _n = desc
            if kind == SEQUENCE:
                put(4, 4)
            for e in v:
                node(sub_node, sub, e)

    def walk(tn: str, v) -> None:
        for name, (kind, desc) in fields(tn):
            node(kind, desc, getattr(v, name))

    walk(type_name, value)
    return np.array(mask)


# --- strategies -----------------------------------------------------------------------------

f64 = st.floats(allow_nan=False, width=64)
text = st.text(st.characters(codec="utf-8", exclude_characters="\x00"), max_size=12)
time_ = st.builds(dds.Time, st.integers(-(2**31), 2**31 - 1), st.integers(0, 2**32 - 1))
header = st.builds(dds.Header, time_, text)
vector3 = st.builds(dds.Vector3, f64, f64, f64)
twist = st.builds(dds.Twist, vector3, vector3)
pose = st.builds(
    dds.Pose, st.builds(dds.Point, f64, f64, f64), st.builds(dds.Quaternion, f64, f64, f64, f64)
)
pose_stamped = st.builds(dds.PoseStamped, header, pose)
cov = st.lists(f64, min_size=36, max_size=36)
odometry = st.builds(
    dds.Odometry,
    header,
    text,
    st.builds(dds.PoseWithCovariance, pose, cov),
    st.builds(dds.TwistWithCovariance, twist, cov),
)
float64_array = st.builds(
    dds.Float64MultiArray,
    st.builds(
        dds.MultiArrayLayout,
        st.lists(
            st.builds(
                dds.MultiArrayDimension, text, st.integers(0, 2**32 - 1), st.integers(0, 2**32 - 1)
            ),
            max_size=3,
        ),
        st.integers(0, 2**32 - 1),
    ),
    st.lists(f64, max_size=7),
)

CASES = [
    ("geometry_msgs/msg/Twist", twist),
    ("geometry_msgs/msg/PoseStamped", pose_stamped),
    ("nav_msgs/msg/Odometry", odometry),
    ("std_msgs/msg/Float64MultiArray", float64_array),
    ("std_msgs/msg/String", st.builds(dds.String, text)),
    ("std_msgs/msg/Int32", st.builds(dds.Int32, st.integers(-(2**31), 2**31 - 1))),
    ("std_msgs/msg/Float64", st.builds(dds.Float64, f64)),
]


# --- tests ----------------------------------------------------------------------------------


@pytest.mark.parametrize("type_name", sorted(dds.MESSAGE_TYPES))
def test_mirror_names_and_fields_match_the_ros_definition(type_name):
    cls = dds.MESSAGE_TYPES[type_name]
    pkg, _, name = type_name.split("/")
    assert cls.__idl_typename__ == f"{pkg}::msg::dds_::{name}_" == dds.dds_type_name(type_name)
    assert [f.name for f in dataclasses.fields(cls)] == [n for n, _ in fields(type_name)]
    assert not getattr(cls, "__idl_keylist__", None)  # ROS 2 types have no keys
    # defaults equal the ROS defaults (rosbags serializes its default-constructed message)
    default = cls()
    assert default.serialize() == bytes(TS.serialize_cdr(to_rosbags(type_name, default), type_name))


def test_topic_names():
    assert dds.dds_topic_name("/omni_base_controller/cmd_vel") == "rt/omni_base_controller/cmd_vel"
    assert dds.dds_topic_name("cmd_vel_nominal") == "rt/cmd_vel_nominal"
    for bad in ("", "/", "~/x", "a b", "a//b"):
        with pytest.raises(ValueError, match="topic"):
            dds.dds_topic_name(bad)


@pytest.mark.parametrize("type_name, strategy", CASES, ids=[c[0] for c in CASES])
def test_mirror_bytes_equal_rosbags(type_name, strategy):
    @settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
    @given(msg=strategy)
    def check(msg):
        ours = msg.serialize()
        ref = bytes(TS.serialize_cdr(to_rosbags(type_name, msg), type_name))
        assert ours[:2] == b"\x00\x01"  # CDR little-endian (XCDR1), as ROS 2 writes
        assert ours == ref
        back = type(msg).deserialize(ref)
        assert back.serialize() == ref
        assert data_mask(type_name, msg).size == len(ref)

    check()


RCLPY_SCRIPT = textwrap.dedent("""
    import importlib, json, sys
    from rclpy.serialization import serialize_message

    def cls_of(type_name):
        pkg, sub, name = type_name.split("/")
        return getattr(importlib.import_module(pkg + "." + sub), name)

    def fill(msg, data):
        types = msg.get_fields_and_field_types()
        for key, value in data.items():
            if isinstance(value, dict):
                fill(getattr(msg, key), value)
            elif isinstance(value, list) and value and isinstance(value[0], dict):
                elem = types[key][len("sequence<"):-1].replace("/", "/msg/")
                items = []
                for v in value:
                    m = cls_of(elem)()
                    fill(m, v)
                    items.append(m)
                setattr(msg, key, items)
            else:
                setattr(msg, key, value)

    out = []
    for type_name, data in json.load(sys.stdin):
        msg = cls_of(type_name)()
        fill(msg, data)
        out.append(serialize_message(msg).hex())
    print(json.dumps(out))
""")


def sample_messages() -> list[tuple[str, object]]:
    h = dds.Header(dds.Time(1797152150, 349200123), "odom")
    odom = dds.Odometry(h, "base_footprint_wheel")
    odom.pose.pose.position = dds.Point(1.25, -0.5, 0.0)
    odom.pose.pose.orientation = dds.Quaternion(0.0, 0.0, 0.3826834, 0.9238795)
    odom.pose.covariance = [0.01 * i for i in range(36)]
    odom.twist.twist.linear.x, odom.twist.twist.angular.z = 0.2, -0.1
    odom.twist.covariance[35] = 0.5
    ps = dds.PoseStamped(dds.Header(dds.Time(3, 4), "world"))  # odd-length frame: padding
    ps.pose.position = dds.Point(2.0, 0.1, 1.0)
    tw = dds.Twist(dds.Vector3(0.15, 0.0165, 0.0), dds.Vector3(0.0, 0.0, 0.15))
    arr = dds.Float64MultiArray(
        dds.MultiArrayLayout([dds.MultiArrayDimension("h_ff,h_r1", 2, 2)]), [0.5, -1.0]
    )
    return [
        ("geometry_msgs/msg/Twist", tw),
        ("geometry_msgs/msg/PoseStamped", ps),
        ("nav_msgs/msg/Odometry", odom),
        ("std_msgs/msg/Float64MultiArray", arr),
    ]


def test_rclpy_bytes_equal_the_mirrors_outside_padding():
    if importlib.util.find_spec("rclpy") is None:  # rclpy itself runs in the subprocess only
        pytest.skip("rclpy is not installed (the ros extra)")
    samples = sample_messages()
    spec = json.dumps([(t, dataclasses.asdict(m)) for t, m in samples])
    proc = subprocess.run(
        [sys.executable, "-c", RCLPY_SCRIPT],
        input=spec,
        text=True,
        capture_output=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    rclpy_bytes = [bytes.fromhex(h) for h in json.loads(proc.stdout.strip().splitlines()[-1])]
    for (type_name, msg), theirs in zip(samples, rclpy_bytes, strict=True):
        ours = msg.serialize()
        mask = data_mask(type_name, msg)
        assert ours == bytes(TS.serialize_cdr(to_rosbags(type_name, msg), type_name))
        assert not mask.all() or type_name.endswith("Twist")  # the samples exercise padding
        # Fast CDR may pad the end to 4 bytes; the encapsulation kind must match
        assert len(ours) <= len(theirs) <= len(ours) + 3
        assert theirs[:2] == ours[:2]
        a, b = np.frombuffer(ours, np.uint8), np.frombuffer(theirs[: len(ours)], np.uint8)
        assert np.array_equal(a[mask], b[mask]), type_name
        assert dds.MESSAGE_TYPES[type_name].deserialize(theirs) == msg


def test_shipped_network_configs_stay_on_loopback():
    import xml.etree.ElementTree as ET
    from importlib import resources

    data = resources.files("cbfkit_mj") / "data"
    cyc = ET.parse(str(data / "cyclonedds_lo.xml")).getroot()
    ns = {"c": "https://cdds.io/config"}
    general = cyc.find("c:Domain/c:General", ns)
    assert [i.get("name") for i in general.findall("c:Interfaces/c:NetworkInterface", ns)] == ["lo"]
    assert general.find("c:AllowMulticast", ns).text == "false"
    assert [p.get("address") for p in cyc.findall("c:Domain/c:Discovery/c:Peers/c:Peer", ns)] == [
        "127.0.0.1"
    ]
    fast = ET.parse(str(data / "fastdds_lo.xml")).getroot()
    fns = {"f": "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"}
    assert [a.text for a in fast.iter(f"{{{fns['f']}}}address")] == ["127.0.0.1"]
    assert fast.find(".//f:useBuiltinTransports", fns).text == "false"
    assert dds.shipped_cyclone_config().endswith("cyclonedds_lo.xml")
