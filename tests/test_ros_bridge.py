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
import os
import re
import signal
import subprocess
import sys
import time
from importlib import resources
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("cyclonedds")
if importlib.util.find_spec("rclpy") is None:  # not imported here: rclpy runs in subprocesses
    pytest.skip("rclpy is not installed (the ros extra)", allow_module_level=True)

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


@pytest.fixture
def ros_env(monkeypatch, jax_cache) -> dict[str, str]:
    """Environment of this test's processes (and of this process, for the probe)."""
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
        monkeypatch.setenv(k, v)
    return {**os.environ, **env}


def start(args: list[str], env: dict[str, str], log: Path) -> subprocess.Popen:
    return subprocess.Popen([*CLI, *args], env=env, stdout=log.open("w"),
                            stderr=subprocess.STDOUT)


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
    params.write_text('rate_hz = 50.0\ntrigger = "odometry"\n'
                      "world_to_odom = [0.4, -0.3, 0.5]\n")
    b = start(["bridge", "--transport", bridge, "--network", "loopback", "--params", str(params)],
              ros_env, tmp_path / "bridge.log")
    out = tmp_path / "sim.json"
    try:
        sim = subprocess.run(
            [*CLI, "simrobot", "--transport", robot, "--params", str(params), "--seed", "0",
             "--trial", str(TRIAL), "--duration", "9", "--out", str(out)],
            env=ros_env, capture_output=True, text=True, timeout=400)
    finally:
        rc_bridge = stop(b)
    log = (tmp_path / "bridge.log").read_text()
    assert sim.returncode == 0, sim.stdout + sim.stderr + log
    assert rc_bridge == 0, log
    s = json.loads(out.read_text())
    from cbfkit_mj.ros.cli import load_inputs

    _, scenario = load_inputs(str(params))
    assert s["steps"] == round(9 / scenario.simulation.dt)
    assert s["cmd_timeouts"] == 0 and s["commands_received"] >= s["steps"]  # lockstep held
    assert not s["collision"], s
    assert scenario.collision_distance < s["min_distance"] < 1.0  # they did meet
    robot_xy = np.asarray(s["record"]["robot"])[:, :2]
    assert robot_xy[-1, 0] - robot_xy[0, 0] > 0.8  # and the robot went on toward the goal
    assert "controller failed" not in log and "Traceback" not in log


# --- fixed scene: closed form, best-effort QoS, watchdog, bad input ------------------------

SCENE = np.array([1.0, 0.0, 0.15, 0.1, 2.4, 0.25, 0.0, 0.0])  # x8: the human stands ahead
WORLD_TO_ODOM = (0.7, -0.4, 0.6)
HUMAN_TIMEOUT = 0.4
REMAP = "/mocap/person_1/pose"


def closed_form(scenario, x8: np.ndarray, dt: float) -> tuple[float, float]:
    """The CBF-QP's answer when exactly one barrier row is active and the box is not:
    ``u = u0 + max(0, -(Lf h + Lg h u0 + alpha h)) / |Lg h|^2 Lg h'`` -> ``(v + a dt, omega)``."""
    import jax.numpy as jnp

    from cbfkit_mj.controllers.cbf_clf_qp import evaluate_certificates
    from cbfkit_mj.hsr.controller import (
        barrier_collection,
        control_limits,
        joint_dynamics,
        lqr_nominal,
    )

    x = jnp.asarray(x8, jnp.float32)
    f, g = joint_dynamics()(x)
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
    return float(np.clip(x8[2] + u[0] * dt, -scenario.robot.v_max, scenario.robot.v_max)), \
        float(u[1])


class Probe:
    """The robot and the motion capture, played by a Cyclone participant in this process."""

    def __init__(self, params):
        from cbfkit_mj.ros.dds import DdsTransport

        self.tr = DdsTransport(node_name="probe")
        self.p = params
        tp = params.topics
        self.pub_odom = self.tr.publisher(tp.odometry, "nav_msgs/msg/Odometry", reliable=True)
        self.pub_human = self.tr.publisher(tp.human_pose, "geometry_msgs/msg/PoseStamped",
                                           reliable=False)  # best-effort, like a mocap node
        self.cmd, self.state, self.status = [], [], []
        self.tr.subscribe(tp.cmd_vel, "geometry_msgs/msg/Twist", self.cmd.append)
        self.tr.subscribe(tp.diag("state"), "std_msgs/msg/Float64MultiArray", self.state.append)
        self.tr.subscribe(tp.diag("status"), "std_msgs/msg/String",
                          lambda m: self.status.append((time.monotonic(), m.data)))
        self.t0 = time.time()

    def odom(self, x4: np.ndarray, frame: str = "odom", nan: bool = False) -> None:
        cx, cy, th = core.centre_pose(x4, self.p.axle_offset)
        ox, oy, oth = PlanarTransform(*WORLD_TO_ODOM).inverse().apply(cx, cy, th)
        m = self.tr.message("nav_msgs/msg/Odometry")
        m.header.stamp.sec, m.header.stamp.nanosec = core.seconds_to_stamp(time.time() - self.t0)
        m.header.frame_id, m.child_frame_id = frame, "base_footprint_wheel"
        m.pose.pose.position.x = float("nan") if nan else ox
        m.pose.pose.position.y = oy
        (m.pose.pose.orientation.x, m.pose.pose.orientation.y, m.pose.pose.orientation.z,
         m.pose.pose.orientation.w) = core.quaternion_from_yaw(oth)
        m.twist.twist.linear.x = float(x4[2])
        self.pub_odom(m)

    def human(self, xy: np.ndarray, frame: str = "world") -> None:
        m = self.tr.message("geometry_msgs/msg/PoseStamped")
        m.header.stamp.sec, m.header.stamp.nanosec = core.seconds_to_stamp(time.time() - self.t0)
        m.header.frame_id = frame
        m.pose.position.x, m.pose.position.y = float(xy[0]), float(xy[1])
        self.pub_human(m)

    def run(self, seconds: float, until=None, odom: bool = True, human: bool = True) -> bool:
        """Publish the scene (odometry ~30 Hz, human ~50 Hz) for up to ``seconds``."""
        end = time.monotonic() + seconds
        k = 0
        while time.monotonic() < end:
            if human:
                self.human(SCENE[4:6])
            if odom and k % 2 == 0:
                self.odom(SCENE[:4])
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
        f"    human_timeout: {HUMAN_TIMEOUT}\n    odom_timeout: 0.3\n")
    from cbfkit_mj.ros.cli import load_inputs

    params, scenario = load_inputs(str(params_file))
    assert params.rate_hz == 20.0 and params.trigger == "timer"  # the defaults
    # ROS remapping reaches the node: the probe publishes the human on the remapped name
    bridge = start(["bridge", "--transport", "rclpy", "--network", "loopback", "--params",
                    str(params_file), "--ros-args", "-r", f"{params.topics.human_pose}:={REMAP}"],
                   ros_env, tmp_path / "bridge.log")
    v_cf, w_cf = closed_form(scenario, SCENE, params.dt)  # while the bridge starts
    probe = Probe(dataclasses.replace(
        params, topics=dataclasses.replace(params.topics, human_pose=REMAP)))
    try:
        def ok_for_a_while() -> bool:
            oks = [s for _, s in probe.status if s.split()[0] == core.OK]
            return len(oks) >= 10

        assert probe.run(300.0, until=ok_for_a_while), (tmp_path / "bridge.log").read_text()
        probe.cmd.clear()
        probe.state.clear()
        probe.run(0.5)
        # the bridge saw the scene through the frames: x8 on <diag>/state
        x8 = np.asarray(probe.state[-1].data[:8])
        np.testing.assert_allclose(x8, SCENE, atol=1e-9)
        cmd = probe.cmd[-1]
        assert cmd.linear.x == pytest.approx(v_cf, abs=2e-5)
        assert cmd.angular.z == pytest.approx(w_cf, abs=2e-5)
        assert cmd.linear.y == pytest.approx(params.axle_offset * w_cf, abs=2e-6)
        # it did filter: the nominal (LQR) asks for a = 0.14 m/s^2 here
        assert abs(w_cf) > 0.05 and v_cf < SCENE[2] + 0.1 * params.dt

        # watchdog: the human pose stops -> zero velocity and a status message
        probe.status.clear()
        n_before = len(probe.cmd)
        assert probe.run(5.0, human=False,
                         until=lambda: any(s.startswith(core.STALE_HUMAN)
                                           for _, s in probe.status))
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
            return any("odometry:nonfinite=3" in s and "human_pose:frame=3" in s
                       for _, s in probe.status[-5:])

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
    p = subprocess.run([*CLI, "bridge", "--transport", "dds", "--params", str(bad)],
                       env=ros_env, capture_output=True, text=True, timeout=120)
    assert p.returncode == 2
    assert p.stderr.strip().splitlines() == [
        f"cbfkit-mj: error: params file {str(bad)!r}: rate_hz must be > 0, got -2.0"]
