"""The bridge on the wire, across transports, all on loopback.

Every test gets its own ``ROS_DOMAIN_ID``; ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, the
shipped Fast DDS profile (UDP on 127.0.0.1 only) and the shipped Cyclone configuration (pinned
to ``lo``, multicast off, via ``CYCLONEDDS_URI``) keep every packet on this machine. The bridge
and the simulated robot run as subprocesses (rclpy and Cyclone in one process may clash, and the
rclpy wheels need the venv's interpreter); the probe of the fixed-scene test is a Cyclone
participant in this process (no rclpy here).
"""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import math
import os
import re
import signal
import subprocess
import sys
import time
from importlib import resources
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pytest

pytest.importorskip("cyclonedds")
if importlib.util.find_spec("rclpy") is None:  # not imported here: rclpy runs in subprocesses
    pytest.skip("rclpy is not installed (the ros extra)", allow_module_level=True)

from cbfkit_mj.hsr.constants import SPEED_COMMAND_BAND  # noqa: E402
from cbfkit_mj.ros import core  # noqa: E402
from cbfkit_mj.ros.core import PlanarTransform  # noqa: E402

pytestmark = pytest.mark.ros

DATA = resources.files("cbfkit_mj") / "data"
CLI = [sys.executable, "-m", "cbfkit_mj.ros.cli"]
_DOMAIN = [20 + os.getpid() % 60]


def _domain() -> int:
    _DOMAIN[0] += 1
    return 20 + _DOMAIN[0] % 80


@pytest.fixture(scope="session")
def jax_cache(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("jax_cache")


def set_ros_env(mp: pytest.MonkeyPatch, jax_cache: Path) -> dict[str, str]:
    """A fresh ROS domain on loopback for the test's processes (and this process, for the
    probe); returns the subprocess environment."""
    env = {
        "ROS_DOMAIN_ID": str(_domain()),
        "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
        "FASTRTPS_DEFAULT_PROFILES_FILE": str(DATA / "fastdds_lo.xml"),
        "CYCLONEDDS_URI": "file://" + str(DATA / "cyclonedds_lo.xml"),
        "JAX_PLATFORMS": "cpu",
        "JAX_COMPILATION_CACHE_DIR": str(jax_cache),
        "PYTHONUNBUFFERED": "1",
    }
    for k, v in env.items():
        mp.setenv(k, v)
    return {**os.environ, **env}


@pytest.fixture
def ros_env(monkeypatch, jax_cache) -> dict[str, str]:
    """Environment of this test's processes (and of this process, for the probe)."""
    return set_ros_env(monkeypatch, jax_cache)


def start(args: list[str], env: dict[str, str], log: Path) -> subprocess.Popen:
    return subprocess.Popen([*CLI, *args], env=env, stdout=log.open("w"), stderr=subprocess.STDOUT)


def stop(proc: subprocess.Popen, timeout: float = 30.0) -> int:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    try:
        return proc.wait(timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        return proc.wait(10)


# --- closed loop: bridge and simulated robot on different transports -----------------------

TRIAL = 15  # seed 0: the careless walker meets the robot's nominal path early (nominal LQR
#             alone: first touch at 5.3 s, closest 0.05 m, in the default scenario)


@pytest.mark.parametrize("bridge, robot", [("rclpy", "dds"), ("dds", "rclpy")])
def test_bridged_closed_loop_has_no_collision(tmp_path, ros_env, bridge, robot):
    params = tmp_path / "bridge.toml"
    # lockstep: one command per odometry message at the simulation's period (100 Hz)
    params.write_text('rate_hz = 100.0\ntrigger = "odometry"\nworld_to_odom = [0.4, -0.3, 0.5]\n')
    b = start(
        ["bridge", "--transport", bridge, "--network", "loopback", "--params", str(params)],
        ros_env,
        tmp_path / "bridge.log",
    )
    out = tmp_path / "sim.json"
    try:
        sim = subprocess.run(
            [
                *CLI,
                "simrobot",
                "--transport",
                robot,
                "--params",
                str(params),
                "--seed",
                "0",
                "--trial",
                str(TRIAL),
                "--duration",
                "9",
                "--out",
                str(out),
            ],
            env=ros_env,
            capture_output=True,
            text=True,
            timeout=400,
        )
    finally:
        rc_bridge = stop(b)
    log = (tmp_path / "bridge.log").read_text()
    assert sim.returncode == 0, sim.stdout + sim.stderr + log
    assert rc_bridge == 0, log
    s = json.loads(out.read_text())
    from cbfkit_mj.ros.cli import load_inputs

    bridge_params, scenario = load_inputs(str(params))
    assert bridge_params.dt == scenario.simulation.dt
    assert s["steps"] == round(9 / scenario.simulation.dt)
    assert s["cmd_timeouts"] == 0 and s["commands_received"] >= s["steps"]  # lockstep held
    assert not s["collision"], s
    assert scenario.collision_distance < s["min_distance"] < 1.0  # they did meet
    robot_xy = np.asarray(s["record"]["robot"])[:, :2]
    # and the robot went on toward the goal (the shipped robust_cbf, in-process MuJoCo: 0.79 m
    # in these 9 s; cbf: 1.11 m)
    assert robot_xy[-1, 0] - robot_xy[0, 0] > 0.6
    assert f"controller {scenario.controller.kind}," in log
    assert "controller failed" not in log and "Traceback" not in log


# --- fixed scene: closed form, best-effort QoS, watchdog, bad input ------------------------

SCENE = np.array([1.0, 0.0, 0.15, 0.1, 2.4, 0.25, 0.0, 0.0])  # x8: the human stands ahead
WORLD_TO_ODOM = (0.7, -0.4, 0.6)
HUMAN_TIMEOUT = 0.4
REMAP = "/mocap/person_1/pose"


def closed_form(scenario, x8: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(u, u0)``: the CBF-QP's answer (kind ``cbf``: no tube) when exactly one barrier row is
    active and the box is not, ``u = u0 + max(0, -(Lf h + Lg h u0 + alpha h)) / |Lg h|^2 Lg h'``,
    and the LQR nominal ``u0``."""
    import jax.numpy as jnp

    from cbfkit_mj.controllers.cbf_clf_qp import evaluate_certificates
    from cbfkit_mj.hsr.controller import (
        barrier_collection,
        control_limits,
        joint_dynamics,
        lqr_nominal,
    )

    # the QP's state [x8, eps_p, eps_v, u0]: zero tube radii, constant entries
    x = jnp.asarray(np.concatenate([x8, np.zeros(4)]), jnp.float32)
    f8, g8 = joint_dynamics()(x[:8])
    f = jnp.concatenate([f8, jnp.zeros(4, f8.dtype)])
    g = jnp.concatenate([g8, jnp.zeros((4, 2), g8.dtype)])
    rows = evaluate_certificates(barrier_collection(scenario), jnp.float32(0.0), x, f, g)
    u0 = np.asarray(lqr_nominal(scenario)(0.0, x)[0], dtype=float)
    lg, rhs = np.asarray(rows.lg, float), np.asarray(rows.lf + rows.cond, float)
    margin = lg @ u0 + rhs
    active = np.flatnonzero(margin < 0)
    assert active.tolist() == [0], margin  # precondition: only h_ff binds
    a = lg[0]
    u = u0 - margin[0] / (a @ a) * a
    assert np.all(np.abs(u) < control_limits(scenario))  # precondition: box inactive
    assert np.all(lg @ u + rhs >= -1e-6)
    return u, u0


class Probe:
    """The robot, the motion capture (and a planner, in cmd_vel mode), played by a Cyclone
    participant in this process: publishes ``scene`` (x8 in the world) and ``nominal``."""

    def __init__(
        self,
        params,
        scene: np.ndarray = SCENE,
        world_to_odom: tuple[float, float, float] = WORLD_TO_ODOM,
    ):
        from cbfkit_mj.ros.dds import DdsTransport

        self.tr = DdsTransport(node_name="probe")
        self.p = params
        self.scene = np.asarray(scene, dtype=float)
        self.odom_from_world = PlanarTransform(*world_to_odom).inverse()
        self.nominal: tuple[float, float] | None = None
        tp = params.topics
        self.pub_odom = self.tr.publisher(tp.odometry, "nav_msgs/msg/Odometry", reliable=True)
        self.pub_human = self.tr.publisher(
            tp.human_pose, "geometry_msgs/msg/PoseStamped", reliable=False
        )  # best-effort, like a mocap node
        self.pub_nominal = self.tr.publisher(
            tp.nominal_cmd_vel, "geometry_msgs/msg/Twist", reliable=False
        )
        self.cmd, self.state, self.status, self.fallback = [], [], [], []
        self.tr.subscribe(tp.cmd_vel, "geometry_msgs/msg/Twist", self.cmd.append)
        self.tr.subscribe(
            tp.diag("state"),
            "std_msgs/msg/Float64MultiArray",
            self.state.append,
            reliable=True,
            depth=50,
        )  # every tick, in order
        self.tr.subscribe(
            tp.diag("fallback"), "std_msgs/msg/Int32", lambda m: self.fallback.append(m.data)
        )
        self.tr.subscribe(
            tp.diag("status"),
            "std_msgs/msg/String",
            lambda m: self.status.append((time.monotonic(), m.data)),
        )
        self.t0 = time.time()

    def clear(self) -> None:
        for seen in (self.cmd, self.state, self.status, self.fallback):
            seen.clear()

    def odom(self, x4: np.ndarray, frame: str = "odom", nan: bool = False) -> None:
        cx, cy, th = core.centre_pose(x4, self.p.axle_offset)
        ox, oy, oth = self.odom_from_world.apply(cx, cy, th)
        m = self.tr.message("nav_msgs/msg/Odometry")
        m.header.stamp.sec, m.header.stamp.nanosec = core.seconds_to_stamp(time.time() - self.t0)
        m.header.frame_id, m.child_frame_id = frame, "base_footprint_wheel"
        m.pose.pose.position.x = float("nan") if nan else ox
        m.pose.pose.position.y = oy
        (
            m.pose.pose.orientation.x,
            m.pose.pose.orientation.y,
            m.pose.pose.orientation.z,
            m.pose.pose.orientation.w,
        ) = core.quaternion_from_yaw(oth)
        m.twist.twist.linear.x = float(x4[2])
        self.pub_odom(m)

    def human(self, xy: np.ndarray, frame: str = "world") -> None:
        m = self.tr.message("geometry_msgs/msg/PoseStamped")
        m.header.stamp.sec, m.header.stamp.nanosec = core.seconds_to_stamp(time.time() - self.t0)
        m.header.frame_id = frame
        m.pose.position.x, m.pose.position.y = float(xy[0]), float(xy[1])
        self.pub_human(m)

    def run(self, seconds: float, until=None, odom: bool = True, human: bool = True) -> bool:
        """Publish the scene (odometry and nominal ~30 Hz, human ~50 Hz) for up to
        ``seconds``."""
        end = time.monotonic() + seconds
        k = 0
        while time.monotonic() < end:
            if human:
                self.human(self.scene[4:6])
            if odom and k % 2 == 0:
                self.odom(self.scene[:4])
            if self.nominal is not None and k % 2 == 0:
                tw = self.tr.message("geometry_msgs/msg/Twist")
                tw.linear.x, tw.angular.z = self.nominal
                self.pub_nominal(tw)
            k += 1
            self.tr.spin_once(0.015)
            if until is not None and until():
                return True
        return until is None


def test_fixed_scene_closed_form_best_effort_pose_and_watchdog(tmp_path, ros_env):
    params_file = tmp_path / "bridge.yaml"
    params_file.write_text(
        "cbf_safety_filter:\n  ros__parameters:\n"
        f"    world_to_odom: [{', '.join(map(str, WORLD_TO_ODOM))}]\n"
        f"    human_timeout: {HUMAN_TIMEOUT}\n    odom_timeout: 0.3\n"
    )
    from cbfkit_mj.ros.cli import load_inputs

    params, scenario = load_inputs(str(params_file), None, "cbf")
    assert params.rate_hz == 20.0 and params.trigger == "timer"  # the defaults
    # ROS remapping reaches the node: the probe publishes the human on the remapped name
    bridge = start(
        [
            "bridge",
            "--transport",
            "rclpy",
            "--network",
            "loopback",
            "--params",
            str(params_file),
            "--controller",
            "cbf",
            "--ros-args",
            "-r",
            f"{params.topics.human_pose}:={REMAP}",
        ],
        ros_env,
        tmp_path / "bridge.log",
    )
    u_cf, u0 = closed_form(scenario, SCENE)  # while the bridge starts
    dt, band = params.dt, SPEED_COMMAND_BAND
    slew = params.yaw_accel_max * dt
    probe = Probe(
        dataclasses.replace(params, topics=dataclasses.replace(params.topics, human_pose=REMAP))
    )
    try:

        def ok_for_a_while() -> bool:
            oks = [s for _, s in probe.status if s.split()[0] == core.OK]
            return len(oks) >= 10

        assert probe.run(300.0, until=ok_for_a_while), (tmp_path / "bridge.log").read_text()
        probe.clear()
        probe.run(0.5)
        rows = [np.asarray(m.data) for m in probe.state]
        assert len(rows) >= 5 and all(np.isfinite(r[8]) for r in rows)
        # the bridge saw the scene through the frames: x8 on <diag>/state (the human through
        # the float32 Kalman filter)
        np.testing.assert_allclose(rows[-1][:4], SCENE[:4], atol=1e-9)
        np.testing.assert_allclose(rows[-1][4:8], SCENE[4:8], atol=1e-6)
        # the controller's u is the QP's closed form
        np.testing.assert_allclose(rows[-1][8:10], u_cf, atol=2e-5)
        # it did filter: the nominal (LQR) asks for a = 0.14 m/s^2 here
        assert abs(u_cf[1]) > 0.05 and u_cf[0] < u0[0] - 0.05
        # the command, tick by tick: the speed target integrates a from the last target
        # (within the band around the measured speed), the yaw-rate target slews
        for prev, cur in zip(rows, rows[1:], strict=False):
            v_want = min(
                max(prev[12] + cur[8] * dt, SCENE[2] - band), SCENE[2] + band, params.v_max
            )
            w_want = min(max(cur[9], prev[13] - slew), prev[13] + slew)
            assert cur[12] == pytest.approx(v_want, abs=1e-6)
            assert cur[13] == pytest.approx(w_want, abs=1e-6)
        # the commands on the wire are the diagnosed targets (the two topics are received
        # independently, so match the last commands against every diagnosed row)
        cmds = probe.cmd[-10:]
        assert cmds and any(
            abs(c.linear.x - r[12]) < 1e-12 and abs(c.angular.z - r[13]) < 1e-12
            for c in cmds
            for r in rows
        )
        cmd = cmds[-1]
        assert cmd.linear.y == pytest.approx(params.axle_offset * cmd.angular.z, abs=1e-9)
        oks = [s for _, s in probe.status if s.split()[0] == core.OK]
        assert oks and all("qp=solved fallback=none" in s for s in oks), oks[-3:]

        # watchdog: the human pose stops -> zero velocity and a status message
        probe.clear()
        n_before = len(probe.cmd)
        assert probe.run(
            5.0,
            human=False,
            until=lambda: any(s.startswith(core.STALE_HUMAN) for _, s in probe.status),
        )
        stale = next(s for _, s in probe.status if s.startswith(core.STALE_HUMAN))
        age = float(re.search(r"age=([0-9.]+)", stale).group(1))
        # the status line prints the age to 1 ms (core.status_line): allow its rounding
        assert HUMAN_TIMEOUT - 5e-4 <= age <= HUMAN_TIMEOUT + params.dt + 0.1
        probe.run(0.3, human=False)
        after = probe.cmd[n_before:][-3:]
        assert after and all(c.linear.x == 0.0 and c.angular.z == 0.0 for c in after)

        # bad input: dropped, counted on the status topic, logged once; the node survives
        for _ in range(3):
            probe.odom(SCENE[:4], nan=True)
            probe.human(SCENE[4:6], frame="map")
            probe.tr.spin_once(0.05)

        def counted() -> bool:
            return any(
                "odometry:nonfinite=3" in s and "human_pose:frame=3" in s
                for _, s in probe.status[-5:]
            )

        assert probe.run(5.0, until=counted), probe.status[-3:]
        probe.status.clear()
        assert probe.run(60.0, until=ok_for_a_while)  # recovers when good input resumes
    finally:
        probe.tr.close()
        rc = stop(bridge)
    log = (tmp_path / "bridge.log").read_text()
    assert rc == 0, log
    assert log.count("dropping odometry:nonfinite") == 1, log
    assert log.count("dropping human_pose:frame") == 1, log
    assert "Traceback" not in log


def test_bridge_cli_errors_are_one_line(tmp_path, ros_env):
    bad = tmp_path / "bad.toml"
    bad.write_text("rate_hz = -2.0\n")
    p = subprocess.run(
        [*CLI, "bridge", "--transport", "dds", "--params", str(bad)],
        env=ros_env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert p.returncode == 2
    assert p.stderr.strip().splitlines() == [
        f"cbfkit-mj: error: params file {str(bad)!r}: rate_hz must be > 0, got -2.0"
    ]


# --- a person inside the safe distance, on the wire -------------------------------------------

GUARD_KINDS = ("cbf", "robust_cbf", "risk_cbf")
GUARD_CENTRE = np.array([1.5, 0.1])  # base centre in the world [m]
GUARD_BEARING = 0.2  # direction from the base centre to the person, world frame [rad]
GUARD_DISTANCE = 0.45  # centre distance [m]: inside the safe distance R = 0.565 m


def guard_scene(heading: float, axle_offset: float) -> np.ndarray:
    """x8 of a base at rest, its centre at GUARD_CENTRE with ``heading``, and a static person."""
    person = GUARD_CENTRE + GUARD_DISTANCE * np.array(
        [math.cos(GUARD_BEARING), math.sin(GUARD_BEARING)]
    )
    axle = GUARD_CENTRE - axle_offset * np.array([math.cos(heading), math.sin(heading)])
    return np.array([axle[0], axle[1], 0.0, heading, person[0], person[1], 0.0, 0.0])


class GuardRun(NamedTuple):
    kind: str
    probe: Probe
    params: object
    log: Path


@pytest.fixture(scope="module", params=GUARD_KINDS)
def guard_bridge(request, tmp_path_factory, jax_cache):
    """A bridge of one controller kind (``--controller``) in cmd_vel mode, and the probe."""
    from cbfkit_mj.ros.cli import load_inputs

    kind = request.param
    tmp = tmp_path_factory.mktemp(f"guard_{kind}")
    with pytest.MonkeyPatch.context() as mp:
        env = set_ros_env(mp, jax_cache)
        params_file = tmp / "bridge.toml"
        params_file.write_text(
            'rate_hz = 50.0\nnominal = "cmd_vel"\n'
            f"world_to_odom = [{', '.join(map(str, WORLD_TO_ODOM))}]\n"
        )
        params, scenario = load_inputs(str(params_file), None, kind)
        assert params.controller == kind
        assert GUARD_DISTANCE < scenario.safe_distance == pytest.approx(0.565)
        log = tmp / "bridge.log"
        bridge = start(
            [
                "bridge",
                "--transport",
                "rclpy",
                "--network",
                "loopback",
                "--params",
                str(params_file),
                "--controller",
                kind,
            ],
            env,
            log,
        )
        probe = Probe(params, guard_scene(GUARD_BEARING, params.axle_offset))
        try:
            yield GuardRun(kind, probe, params, log)
        finally:
            probe.tr.close()
            rc = stop(bridge)
        text = log.read_text()
        assert rc == 0, text
        assert f"controller {kind}" in text
        assert "controller failed" not in text and "Traceback" not in text


def watch_guard(run: GuardRun, heading: float, forward: float) -> None:
    """The base at rest faces the person (``forward = +1``) or turns its back to them (``-1``);
    the nominal drives at them at full speed. Two seconds of commands must not approach."""
    probe, p = run.probe, run.params
    probe.scene = guard_scene(heading, p.axle_offset)
    probe.nominal = (forward * p.v_max, 0.0)

    def on_scene() -> bool:
        rows = [m.data for m in probe.state[-3:]]
        return len(rows) == 3 and all(
            math.isfinite(r[8]) and abs(core.wrap_angle(r[3] - heading)) < 1e-6 for r in rows
        )

    assert probe.run(300.0, until=on_scene), run.log.read_text()
    probe.run(0.3)  # what was computed for the previous scene is gone
    probe.clear()
    probe.run(2.0)
    speeds = np.array([c.linear.x for c in probe.cmd])
    assert speeds.size >= 30, speeds.size
    if forward > 0:
        assert speeds.max() <= 0.0, speeds
    else:
        assert speeds.min() >= 0.0, speeds
    rows = np.array([m.data for m in probe.state])
    ok = rows[np.isfinite(rows[:, 8])]
    assert len(ok) >= 30
    # the bridge saw the scene: this heading, at rest, the person inside the safe distance
    centre = ok[:, :2] + p.axle_offset * np.stack([np.cos(ok[:, 3]), np.sin(ok[:, 3])], axis=1)
    np.testing.assert_allclose(
        np.linalg.norm(ok[:, 4:6] - centre, axis=1), GUARD_DISTANCE, atol=1e-5
    )
    np.testing.assert_allclose(ok[:, 2], 0.0, atol=0.0)
    assert np.all(forward * ok[:, 12] <= 0.0)
    # the status reports the QP status and the fallback of each step, and counts fallbacks
    oks = [s for _, s in probe.status if s.split()[0] == core.OK]
    assert len(oks) >= 10
    for line in oks:
        qp = re.search(r" qp=(\w+)", line).group(1)
        fb = re.search(r" fallback=(\w+)", line).group(1)
        assert qp in core.QP_NAMES.values() and fb in ("none", "brake", "guard"), line
        assert (fb == "brake") == (qp == "infeasible"), line
    assert len(probe.fallback) >= 30 and set(probe.fallback) <= {0, 1, 2}
    if {1, 2} & set(probe.fallback):
        assert any(" fallbacks=brake=" in line for line in oks)


def test_a_person_ahead_is_never_approached(guard_bridge):
    watch_guard(guard_bridge, GUARD_BEARING, +1.0)


def test_a_person_behind_is_never_approached(guard_bridge):
    watch_guard(guard_bridge, core.wrap_angle(GUARD_BEARING + math.pi), -1.0)
