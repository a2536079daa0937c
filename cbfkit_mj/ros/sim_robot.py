"""A simulated HSR on the wire: the MuJoCo scene publishes what the real robot and the motion
capture publish, and obeys the velocity command, over any :class:`~cbfkit_mj.ros.core.Transport`.

Per control step ``k`` (``dt = scenario.simulation.dt``):

- ``nav_msgs/Odometry`` on ``topics.odometry`` (reliable, like the HSR's wheel odometry): the base
  centre in the odom frame (``world_to_odom`` of the params), ``child_frame_id = base_frame``,
  twist in the child frame (``linear.x = v``, ``linear.y = d omega``, ``angular.z = omega``).
- ``geometry_msgs/PoseStamped`` on ``topics.human_pose`` (best-effort, like a mocap driver) in the
  world frame: the human of trial ``trial`` of ``seed`` (the same draw as
  :func:`cbfkit_mj.hsr.closed_loop.trial_init`), with the scenario's position noise.
- ``geometry_msgs/Twist`` from ``topics.cmd_vel`` (best-effort subscription, like the HSR) becomes
  wheel-speed targets ``unicycle_to_wheels(linear.x, angular.z)`` (a differential drive ignores
  ``linear.y``); the speed is capped at the HSR's top speed; no command for ``cmd_timeout``
  (0.5 s, the HSR's) -> zero.

Two clocks: ``lockstep`` (faster than real time: after publishing step ``k`` it waits for one
command, applies it and steps; stamps advance by ``dt`` per step) or real time (steps every
``dt`` of wall time with the latest command; stamps are wall-clock). Before the first step the
world is paused (stamps advance, nothing moves) until the bridge reports ``ok`` on
``<diagnostics>/status``.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from cbfkit_mj.ros import core
from cbfkit_mj.ros.core import Transport
from cbfkit_mj.ros.params import BridgeParams
from cbfkit_mj.ros.rclpy_node import ODOMETRY, POSE_STAMPED, STRING, TWIST, stamp_fields

HSR_COMMAND_TIMEOUT = 0.5  # s: the HSR base stops after this long without a command


class SimRobot:
    """The simulated robot and human (see the module docstring).

    ``params``: the bridge parameters (topics, frames, ``world_to_odom``, ``axle_offset``) so the
    two sides agree; ``scenario``: the HSR scenario; ``seed``, ``trial``: which trial's start pose,
    human path and sensor noise; ``human_noise``: position noise std [m] of the published human
    pose (``None``: ``scenario.sensor.position_noise``).
    """

    def __init__(
        self,
        transport: Transport,
        params: BridgeParams,
        scenario: Any,
        seed: int = 0,
        trial: int = 0,
        human_noise: float | None = None,
    ):
        import jax

        from cbfkit_mj.hsr.closed_loop import hsr_model, trial_init, trial_keys
        from cbfkit_mj.hsr.plants import make_plant

        self.transport, self.params, self.scenario = transport, params, scenario
        self.dt = scenario.simulation.dt
        self.n_steps = scenario.simulation.num_steps
        key = trial_keys(int(seed), int(trial) + 1)[int(trial)]
        init = trial_init(key, scenario)
        if len(scenario.fleet) != 1 or len(scenario.people) != 1:
            raise ValueError(
                f"the simulated robot drives one robot among one person; scenario "
                f"{scenario.name!r} has {len(scenario.fleet)} robots and "
                f"{len(scenario.people)} people"
            )
        if scenario.people[0].stops_for_robots:
            raise ValueError(
                "the simulated robot's person walks its path as drawn; scenario "
                f"{scenario.name!r} sets human.stops_for_robots = true (use the closed loop)"
            )
        self.robot0 = np.asarray(init.robot0, dtype=float)[0]  # robot 0 of (M = 1, 4)
        self.path_points = np.asarray(init.crowd.paths.points, dtype=float)[0]  # person 0
        self.path_times = np.asarray(init.crowd.paths.times, dtype=float)[0]
        std = scenario.sensor.position_noise if human_noise is None else float(human_noise)
        ks = jax.vmap(lambda k: jax.random.normal(jax.random.fold_in(init.sensor_key, k), (2,)))
        self.noise = std * np.asarray(ks(np.arange(self.n_steps + 1)), dtype=float)
        self.backend = make_plant("mujoco", model=hsr_model(scenario), nthread=1)
        from cbfkit_mj.hsr.physics import unicycle_to_wheels

        self._wheels = jax.jit(unicycle_to_wheels)
        # compile / allocate everything the loop uses before the clock starts (one trial of
        # one robot and one person: the plant's (B, M, ...) and (B, H, ...) axes of size 1)
        warm = self.backend.reset(self.robot0[None, None], self.path_points[None, :1])
        still = np.asarray(self._wheels(np.zeros((1, 1)), np.zeros((1, 1))))
        self.backend.step(warm, still, self.path_points[None, :1])
        self.odom_from_world = params.world_from_odom.inverse()

        tp = params.topics
        self._pub_odom = transport.publisher(tp.odometry, ODOMETRY, reliable=True, depth=5)
        self._pub_human = transport.publisher(tp.human_pose, POSE_STAMPED, reliable=False)
        transport.subscribe(tp.cmd_vel, TWIST, self._on_cmd, reliable=False, depth=1)
        transport.subscribe(tp.diag("status"), STRING, self._on_status, reliable=False, depth=5)
        self._cmd: tuple[float, float, float] | None = None
        self._cmd_rx = -math.inf
        self._cmd_count = 0
        self._bridge_status = ""

    # ---- wire -------------------------------------------------------------------------------
    def _on_cmd(self, msg: Any) -> None:
        try:
            v, omega = core.read_twist(msg, source="cmd_vel")
        except core.InputError:
            return
        self._cmd = (v, omega, self.transport.now())
        self._cmd_rx = self.transport.now()
        self._cmd_count += 1

    def _on_status(self, msg: Any) -> None:
        data = getattr(msg, "data", "")
        if isinstance(data, str):
            self._bridge_status = data

    def human_position(self, t: float) -> np.ndarray:
        """True human position ``(2,)`` [m] at ``t`` [s] (the piecewise-linear path)."""
        return np.array(
            [
                np.interp(t, self.path_times, self.path_points[:, 0]),
                np.interp(t, self.path_times, self.path_points[:, 1]),
            ]
        )

    def publish(self, robot: np.ndarray, omega: float, human_xy: np.ndarray, stamp: float) -> None:
        """Publish the odometry of ``robot (4,)`` (axle midpoint, world) and the human pose."""
        tr, p = self.transport, self.params
        cx, cy, th = core.centre_pose(robot, p.axle_offset)
        ox, oy, oth = self.odom_from_world.apply(cx, cy, th)
        odom = tr.message(ODOMETRY)
        stamp_fields(odom.header, stamp, p.odom_frame)
        odom.child_frame_id = p.base_frame or "base_footprint_wheel"
        odom.pose.pose.position.x, odom.pose.pose.position.y = float(ox), float(oy)
        qx, qy, qz, qw = core.quaternion_from_yaw(oth)
        o = odom.pose.pose.orientation
        o.x, o.y, o.z, o.w = qx, qy, qz, qw
        odom.twist.twist.linear.x = float(robot[2])
        odom.twist.twist.linear.y = float(p.axle_offset * omega)
        odom.twist.twist.angular.z = float(omega)
        pose = tr.message(POSE_STAMPED)
        stamp_fields(pose.header, stamp, p.world_frame)
        pose.pose.position.x, pose.pose.position.y = float(human_xy[0]), float(human_xy[1])
        self._pub_human(pose)
        self._pub_odom(odom)

    # ---- run --------------------------------------------------------------------------------
    def run(
        self,
        lockstep: bool = True,
        duration: float | None = None,
        cmd_timeout: float = HSR_COMMAND_TIMEOUT,
        startup_timeout: float = 120.0,
        record: bool = True,
    ) -> dict[str, Any]:
        """Simulate ``duration`` [s] (default: the scenario's) and return the summary
        (:func:`summarize`) plus, with ``record``, the trajectory arrays."""
        from cbfkit_mj.hsr import constants as hc

        tr, dt = self.transport, self.dt
        n = self.n_steps if duration is None else max(1, int(round(duration / dt)))
        n = min(n, self.n_steps)
        if lockstep and abs(self.params.dt - dt) > 1e-9:
            tr.log(
                "warn",
                f"lockstep at simulation.dt = {dt:g} s, but the params' rate_hz = "
                f"{self.params.rate_hz:g} gives the bridge dt = {self.params.dt:g} s "
                f"(its commands integrate over that period): set rate_hz = "
                f"{1.0 / dt:g}",
            )
        h0 = self.human_position(0.0)
        state = self.backend.reset(self.robot0[None, None], h0[None, None])
        robot = np.asarray(self.backend.observe(state)[0][0, 0], dtype=float)

        # paused world until the bridge is up and computing
        wall0 = time.time()
        t_start = tr.now()
        stamp0 = 0.0 if lockstep else wall0
        while not self._bridge_status.startswith(core.OK):
            if tr.now() - t_start > startup_timeout:
                raise TimeoutError(
                    f"no 'ok' status from the bridge on "
                    f"{self.params.topics.diag('status')} within "
                    f"{startup_timeout:.0f} s (last: {self._bridge_status!r})"
                )
            stamp = (stamp0 + (tr.now() - t_start)) if lockstep else time.time()
            self.publish(robot, 0.0, h0 + self.noise[0], stamp)
            tr.spin_once(0.05)
        startup_s = tr.now() - t_start
        settle = tr.now() + 0.1
        while tr.now() < settle:  # let replies to the paused world arrive, then forget them
            tr.spin_once(settle - tr.now())
        self._cmd = None
        base = (stamp0 + (tr.now() - t_start) + dt) if lockstep else None

        rec_t, rec_robot, rec_human, rec_cmd, rec_contact = [], [], [], [], []
        timeouts, prev_th, omega_meas = 0, float(robot[3]), 0.0
        t_loop = tr.now()
        next_wall = tr.now()
        for k in range(n):
            t = k * dt
            robot, contact = self.backend.observe(state)
            robot, contact = np.asarray(robot[0, 0], float), bool(contact[0, 0].any())
            if k > 0:
                omega_meas = core.wrap_angle(float(robot[3]) - prev_th) / dt
            prev_th = float(robot[3])
            xh = self.human_position(t)
            stamp = base + t if base is not None else time.time()
            if lockstep:
                self._cmd = None
            self.publish(robot, omega_meas, xh + self.noise[k], stamp)
            if lockstep:
                deadline = tr.now() + cmd_timeout
                while self._cmd is None and tr.now() < deadline:
                    tr.spin_once(deadline - tr.now())
                cmd = self._cmd
            else:
                next_wall += dt
                while tr.now() < next_wall:
                    tr.spin_once(next_wall - tr.now())
                cmd = self._cmd if tr.now() - self._cmd_rx <= cmd_timeout else None
            if cmd is None:
                timeouts += 1
                v_cmd, w_cmd = 0.0, 0.0
            else:
                v_cmd, w_cmd = cmd[0], cmd[1]
            v_cmd = min(max(v_cmd, -hc.MAX_SPEED), hc.MAX_SPEED)
            wheels = np.asarray(self._wheels(np.array([[v_cmd]]), np.array([[w_cmd]])), float)
            rec_t.append(t)
            rec_robot.append(robot)
            rec_human.append(xh)
            rec_cmd.append((v_cmd, w_cmd))
            rec_contact.append(contact)
            state = self.backend.step(state, wheels, self.human_position(t + dt)[None, None])
        loop_s = tr.now() - t_loop
        # zero command on the way out is the bridge's job; report
        out = summarize(
            self.scenario,
            np.asarray(rec_t),
            np.asarray(rec_robot),
            np.asarray(rec_human),
            np.asarray(rec_contact),
            self.params.axle_offset,
        )
        out.update(
            steps=n,
            dt=dt,
            lockstep=bool(lockstep),
            cmd_timeouts=timeouts,
            commands_received=self._cmd_count,
            startup_s=startup_s,
            loop_s=loop_s,
            realtime_factor=(n * dt / loop_s) if loop_s > 0 else math.inf,
        )
        if record:
            out["record"] = {
                "t": rec_t,
                "robot": np.asarray(rec_robot).tolist(),
                "human": np.asarray(rec_human).tolist(),
                "cmd": np.asarray(rec_cmd).tolist(),
            }
        return out


def summarize(
    scenario: Any,
    t: np.ndarray,
    robot: np.ndarray,
    human: np.ndarray,
    contact: np.ndarray,
    axle_offset: float,
) -> dict[str, Any]:
    """Metrics of a run (the definitions of :class:`cbfkit_mj.hsr.closed_loop.TrialMetrics`):
    ``collision`` (engine contact or centre distance below the sum of radii), ``min_distance``
    [m], ``goal_reached``, ``time_to_goal`` [s] (``None`` if never), ``corridor_violation``."""
    from cbfkit_mj.hsr import constants as hc

    th = robot[:, 3]
    centre = robot[:, :2] + axle_offset * np.stack([np.cos(th), np.sin(th)], axis=1)
    dist = np.linalg.norm(centre - human, axis=1)
    goal = np.linalg.norm(centre - np.asarray(scenario.goal.position), axis=1)
    reached = goal <= scenario.goal.tolerance
    c = scenario.corridor
    r = hc.BASE_RADIUS
    pen = np.max(
        np.stack(
            [
                c.xmin - (centre[:, 0] - r),
                centre[:, 0] + r - c.xmax,
                c.ymin - (centre[:, 1] - r),
                centre[:, 1] + r - c.ymax,
            ]
        ),
        axis=0,
    )
    return {
        "collision": bool(np.any(contact) or np.any(dist < scenario.collision_distance)),
        "contact": bool(np.any(contact)),
        "min_distance": float(np.min(dist)),
        "goal_reached": bool(np.any(reached)),
        "time_to_goal": float(t[np.argmax(reached)]) if np.any(reached) else None,
        "corridor_violation": bool(np.any(pen > 0)),
        "max_speed": float(np.max(np.abs(robot[:, 2]))),
    }


def write_summary(path: str | Path, summary: dict[str, Any]) -> None:
    """Write the summary as JSON."""
    Path(path).write_text(json.dumps(summary, indent=1))


__all__ = ["HSR_COMMAND_TIMEOUT", "SimRobot", "summarize", "write_summary"]
