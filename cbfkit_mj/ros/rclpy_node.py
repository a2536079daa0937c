"""The safety-filter node: a transport-agnostic shell over :mod:`cbfkit_mj.ros.core`, and the
rclpy transport.

:class:`SafetyFilterNode` subscribes the odometry, the human pose and the nominal (a Twist or a
goal), and at every tick publishes the filtered ``Twist`` and the diagnostics. It runs on any
:class:`cbfkit_mj.ros.core.Transport`: :class:`RclpyTransport` here (ROS 2 Jazzy rclpy: the
PyPI wheels in a venv, or the system rclpy on a robot PC) or
:class:`cbfkit_mj.ros.dds.DdsTransport` (Cyclone DDS, no ROS). rclpy is imported only when an
:class:`RclpyTransport` is built.

The node never raises on input: bad messages are dropped and counted by the core, a controller
exception gives zero velocity with status ``controller_error``; on shutdown it publishes a few
zero commands.
"""

from __future__ import annotations

import importlib
import signal
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from cbfkit_mj.ros import core
from cbfkit_mj.ros.core import InputError, SafetyFilter, Transport
from cbfkit_mj.ros.params import BridgeParams

TWIST = "geometry_msgs/msg/Twist"
ODOMETRY = "nav_msgs/msg/Odometry"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
FLOAT64 = "std_msgs/msg/Float64"
FLOAT64_ARRAY = "std_msgs/msg/Float64MultiArray"
INT32 = "std_msgs/msg/Int32"
STRING = "std_msgs/msg/String"

DIAG_DEPTH = 10  # history of the diagnostics writers [samples]

FALLBACK_LOG = {
    core.FALLBACK_BRAKE: "infeasible QP: braking toward a stop",
    core.FALLBACK_GUARD: "a person inside the safe distance: input limited so the base does not "
    "approach",
}

STATE_LABELS = (
    "x",
    "y",
    "v",
    "theta",
    "xh",
    "yh",
    "vxh",
    "vyh",
    "a",
    "omega",
    "a_nom",
    "omega_nom",
    "v_cmd",
    "omega_cmd",
)
"""Entries of ``<diagnostics>/state`` (NaN where the controller did not run)."""


# --------------------------------------------------------------------------------------------
# rclpy transport
# --------------------------------------------------------------------------------------------
class RclpyTransport:
    """:class:`cbfkit_mj.ros.core.Transport` over one rclpy node in its own context.

    ``args``: ROS arguments (``["--ros-args", "-r", "old:=new", ...]``), so topic remapping and
    ``use_sim_time`` work as for any ROS node. ``domain_id``: default ``ROS_DOMAIN_ID``.
    """

    name = "rclpy"

    def __init__(
        self,
        node_name: str = "cbfkit_mj",
        args: list[str] | None = None,
        domain_id: int | None = None,
    ):
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor

        self._rclpy = rclpy
        self._context = Context()
        kwargs = {} if domain_id is None else {"domain_id": int(domain_id)}
        rclpy.init(args=["cbfkit_mj", *(args or [])], context=self._context, **kwargs)
        self._node = rclpy.create_node(node_name, context=self._context)
        self._executor = SingleThreadedExecutor(context=self._context)
        self._executor.add_node(self._node)
        self._events = 0
        self._closed = False

    def _type(self, type_name: str) -> type:
        parts = type_name.split("/")
        if len(parts) != 3:
            raise ValueError(f"type name must look like 'pkg/msg/Type', got {type_name!r}")
        module = importlib.import_module(f"{parts[0]}.{parts[1]}")
        try:
            return getattr(module, parts[2])
        except AttributeError:
            raise ValueError(f"unknown message type {type_name!r}") from None

    def _qos(self, reliable: bool, depth: int) -> Any:
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

        return QoSProfile(
            history=HistoryPolicy.KEEP_LAST,
            depth=depth,
            reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
            durability=DurabilityPolicy.VOLATILE,
        )

    def message(self, type_name: str) -> Any:
        return self._type(type_name)()

    def publisher(
        self, topic: str, type_name: str, *, reliable: bool, depth: int = 1
    ) -> Callable[[Any], None]:
        pub = self._node.create_publisher(self._type(type_name), topic, self._qos(reliable, depth))
        return pub.publish

    def subscribe(
        self,
        topic: str,
        type_name: str,
        callback: Callable[[Any], None],
        *,
        reliable: bool = False,
        depth: int = 5,
    ) -> None:
        def counted(msg: Any) -> None:
            self._events += 1
            callback(msg)

        self._node.create_subscription(
            self._type(type_name), topic, counted, self._qos(reliable, depth)
        )

    def spin_once(self, timeout: float) -> None:
        """Wait up to ``timeout`` [s] for a callback, then run every callback already ready."""
        self._executor.spin_once(timeout_sec=max(0.0, timeout))
        for _ in range(64):
            before = self._events
            self._executor.spin_once(timeout_sec=0.0)
            if self._events == before:
                break

    def now(self) -> float:
        return time.monotonic()

    def clock(self) -> float:
        """ROS time [s] for message stamps (simulated time under ``use_sim_time``)."""
        return self._node.get_clock().now().nanoseconds * 1e-9

    def log(self, level: str, text: str) -> None:
        # rclpy ties a severity to each call site: one call per level, on separate lines
        logger = self._node.get_logger()
        if level == "debug":
            logger.debug(text)
        elif level == "warn":
            logger.warning(text)
        elif level == "error":
            logger.error(text)
        else:
            logger.info(text)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._executor.shutdown()
        self._node.destroy_node()
        if self._context.ok():
            self._rclpy.shutdown(context=self._context)


def make_transport(kind: str, node_name: str, ros_args: list[str] | None = None) -> Transport:
    """``"rclpy"``, ``"dds"`` or ``"auto"`` (rclpy when it imports, else DDS)."""
    if kind not in ("auto", "rclpy", "dds"):
        raise ValueError(f"transport must be one of ('auto', 'rclpy', 'dds'), got {kind!r}")
    if kind == "auto":
        try:
            import rclpy  # noqa: F401
        except ImportError:
            kind = "dds"
        else:
            kind = "rclpy"
    if kind == "rclpy":
        return RclpyTransport(node_name, ros_args)
    if ros_args:
        raise ValueError(
            "ROS arguments (--ros-args ...) need the rclpy transport; with dds "
            "set the topics in the params file"
        )
    from cbfkit_mj.ros.dds import DdsTransport

    return DdsTransport(node_name=node_name)


def stamp_fields(msg_header: Any, t: float, frame_id: str) -> None:
    """Set ``header.stamp`` from ``t`` [s] and ``header.frame_id``."""
    sec, nsec = core.seconds_to_stamp(t)
    msg_header.stamp.sec = sec
    msg_header.stamp.nanosec = nsec
    msg_header.frame_id = frame_id


# --------------------------------------------------------------------------------------------
# the node
# --------------------------------------------------------------------------------------------
class SafetyFilterNode:
    """The bridge on one transport (see the module docstring).

    ``params`` must be resolved (:func:`cbfkit_mj.ros.params.resolve`); ``safety`` is the
    controller side (:func:`cbfkit_mj.ros.core.make_safety_filter`).
    """

    def __init__(self, transport: Transport, params: BridgeParams, safety: SafetyFilter):
        if not params.resolved:
            raise ValueError("params must be resolved against the scenario (params.resolve)")
        self.transport, self.params, self.safety = transport, params, safety
        self.state = core.BridgeState()
        self.last: core.StepOutput | None = None
        self.last_status = ""
        self._logged_errors: set[str] = set()
        self._logged_fallbacks: set[int] = set()
        tp, q = params.topics, params.queue_depth
        transport.subscribe(tp.odometry, ODOMETRY, self._handler(core.on_odometry), depth=q)
        transport.subscribe(tp.human_pose, POSE_STAMPED, self._handler(core.on_human_pose), depth=q)
        if params.nominal == "cmd_vel":
            transport.subscribe(tp.nominal_cmd_vel, TWIST, self._handler(core.on_nominal), depth=q)
        else:
            transport.subscribe(tp.goal, POSE_STAMPED, self._goal_handler, depth=q)
        self._pub_cmd = transport.publisher(tp.cmd_vel, TWIST, reliable=params.cmd_vel_reliable)
        # diagnostics: reliable, a few ticks of history so a recorder sees every step
        diag = {"reliable": True, "depth": DIAG_DEPTH}
        self._pub_h = transport.publisher(tp.diag("h"), FLOAT64_ARRAY, **diag)
        self._pub_state = transport.publisher(tp.diag("state"), FLOAT64_ARRAY, **diag)
        self._pub_qp = transport.publisher(tp.diag("qp_status"), INT32, **diag)
        self._pub_fallback = transport.publisher(tp.diag("fallback"), INT32, **diag)
        self._pub_time = transport.publisher(tp.diag("solve_time"), FLOAT64, **diag)
        self._pub_status = transport.publisher(tp.diag("status"), STRING, reliable=True, depth=5)
        self._odom_arrived = False

    # ---- input ----------------------------------------------------------------------------
    def _handler(
        self, fn: Callable[..., tuple[core.BridgeState, InputError | None]]
    ) -> Callable[[Any], None]:
        is_odom = fn is core.on_odometry

        def callback(msg: Any) -> None:
            before = self.state.odom
            self.state, err = fn(self.state, msg, self.transport.now(), self.params)
            self._log_drop(err)
            if is_odom and self.state.odom is not before:
                self._odom_arrived = True

        return callback

    def _goal_handler(self, msg: Any) -> None:
        self.state, err = core.on_goal(
            self.state, msg, self.transport.now(), self.params, check=self.safety.check_goal
        )
        self._log_drop(err)
        if err is None and self.state.goal is not None:
            self.transport.log("info", f"new goal {self.state.goal} (world frame)")

    def _log_drop(self, err: InputError | None) -> None:
        if err is not None:  # first time of this kind: log once, later only counted
            self.transport.log(
                "warn",
                f"dropping {err.kind} messages (logged once, counted on "
                f"{self.params.topics.diag('status')}): {err.detail}",
            )

    # ---- one tick ---------------------------------------------------------------------------
    def tick(self) -> core.StepOutput:
        """Compute and publish one command and its diagnostics."""
        timing = {"s": 0.0}

        def timed(*args: Any) -> Any:
            t0 = time.perf_counter()
            try:
                return self.safety.law(*args)
            finally:
                timing["s"] = time.perf_counter() - t0

        self.state, out = core.step(
            self.state,
            self.transport.now(),
            self.params,
            timed,
            on_error=self._log_controller_error,
        )
        self._log_fallback(out)
        self._publish(out, timing["s"])
        self.last = out
        return out

    def _log_controller_error(self, exc: Exception) -> None:
        key = f"{type(exc).__name__}: {exc}"
        if key not in self._logged_errors:
            self._logged_errors.add(key)
            self.transport.log("error", f"controller failed (zero velocity): {key}")

    def _log_fallback(self, out: core.StepOutput) -> None:
        text = FALLBACK_LOG.get(out.fallback)
        if text is not None and out.fallback not in self._logged_fallbacks:
            self._logged_fallbacks.add(out.fallback)
            self.transport.log(
                "warn", f"{text} (logged once, counted on {self.params.topics.diag('status')})"
            )

    def _publish(self, out: core.StepOutput, solve_time: float) -> None:
        tr = self.transport
        self._pub_cmd(core.fill_twist(tr.message(TWIST), out.linear, out.angular))
        h = tr.message(FLOAT64_ARRAY)
        dim = tr.message("std_msgs/msg/MultiArrayDimension")
        dim.label = ",".join(self.safety.h_names) if out.h.size else ""
        dim.size = dim.stride = int(out.h.size)
        h.layout.dim = [dim]
        h.data = [float(v) for v in out.h]
        self._pub_h(h)
        nan2 = [float("nan")] * 2
        st = tr.message(FLOAT64_ARRAY)
        sdim = tr.message("std_msgs/msg/MultiArrayDimension")
        sdim.label = ",".join(STATE_LABELS)
        sdim.size = sdim.stride = len(STATE_LABELS)
        st.layout.dim = [sdim]
        x8 = [float("nan")] * 8 if out.x8 is None else [float(v) for v in out.x8]
        u = nan2 if out.u is None else [float(v) for v in out.u]
        un = nan2 if out.u_nom is None else [float(v) for v in out.u_nom[:2]]
        st.data = x8 + u + un + [float(out.v_cmd), float(out.omega_cmd)]
        self._pub_state(st)
        qp = tr.message(INT32)
        qp.data = int(out.qp_status)
        self._pub_qp(qp)
        fb = tr.message(INT32)
        fb.data = int(out.fallback)
        self._pub_fallback(fb)
        ts = tr.message(FLOAT64)
        ts.data = float(solve_time)
        self._pub_time(ts)
        text = core.status_text(out, self.state.drops, self.state.fallbacks)
        msg = tr.message(STRING)
        msg.data = text
        self._pub_status(msg)
        if out.status != self.last_status:
            level = "info" if out.status == core.OK else "warn"
            tr.log(level, f"status {self.last_status or '-'} -> {text}")
            self.last_status = out.status

    def publish_zero(self, repeat: int = 3) -> None:
        """Publish a zero Twist ``repeat`` times (used on shutdown)."""
        for _ in range(repeat):
            lin, ang = core.twist_fields(0.0, 0.0)
            self._pub_cmd(core.fill_twist(self.transport.message(TWIST), lin, ang))
            self.transport.spin_once(0.01)

    # ---- loop -------------------------------------------------------------------------------
    def warm_up(self) -> float:
        """Compile the control law, the human filter and the command once on a representative
        state; returns the seconds taken."""
        sc = self.safety.scenario
        cx, cy, th = sc.robot.start
        d = self.params.axle_offset
        x8 = np.array(
            [
                cx - d * np.cos(th),
                cy - d * np.sin(th),
                0.0,
                th,
                sc.goal.position[0],
                sc.goal.position[1],
                0.0,
                0.0,
            ]
        )
        p = self.params
        filt = core.HumanFilter(p.human_position_std, p.human_accel_noise, p.human_velocity_std)
        t0 = time.perf_counter()
        track = core.update_human_track(None, 0.0, x8[4], x8[5], filt)
        track = core.update_human_track(track, p.dt, x8[4], x8[5], filt)
        u_nom = np.zeros(2) if p.nominal == "cmd_vel" else None
        self.safety.law(0.0, x8, track.cov, u_nom, None)
        core.velocity_command(
            np.zeros(2), 0.0, 0.0, 0.0, p.dt, p.v_min, p.v_max, p.omega_max, p.yaw_accel_max
        )
        return time.perf_counter() - t0

    def spin(
        self, duration: float | None = None, should_stop: Callable[[], bool] | None = None
    ) -> None:
        """Run until ``duration`` [s] elapsed, ``should_stop()`` is true, or SIGINT/SIGTERM."""
        stop = {"flag": False}

        def on_signal(signum: int, frame: Any) -> None:
            stop["flag"] = True

        old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        tr, period = self.transport, self.params.dt
        start = tr.now()
        next_tick = start + period
        try:
            while not stop["flag"] and not (should_stop and should_stop()):
                now = tr.now()
                if duration is not None and now - start >= duration:
                    break
                tr.spin_once(max(0.0, min(next_tick - now, 0.05)))
                now = tr.now()
                if self.params.trigger == "odometry" and self._odom_arrived:
                    self._odom_arrived = False
                    self.tick()
                    next_tick = now + period
                elif now >= next_tick:
                    if self.params.trigger == "timer":
                        self.tick()
                    elif core.watchdog(self.state, now, self.params)[0] != core.OK:
                        self.tick()  # odometry trigger: the timer still enforces the watchdog
                    next_tick = max(next_tick + period, now)
        finally:
            for s, h in old.items():
                signal.signal(s, h)
            self.publish_zero()


def run_bridge(
    transport: Transport, params: BridgeParams, safety: SafetyFilter, duration: float | None = None
) -> SafetyFilterNode:
    """Build the node, compile the law, spin (see :meth:`SafetyFilterNode.spin`)."""
    node = SafetyFilterNode(transport, params, safety)
    secs = node.warm_up()
    tp = params.topics
    transport.log(
        "info",
        f"safety filter ready on {transport.name} (compiled in {secs:.1f} s): "
        f"{tp.odometry} + {tp.human_pose} -> {tp.cmd_vel} at "
        f"{params.rate_hz:g} Hz ({params.trigger}), controller "
        f"{safety.kind or params.controller}, nominal {params.nominal}",
    )
    if (safety.kind or params.controller) == "nominal":
        transport.log(
            "warn",
            "controller 'nominal': no safety filter (the nominal input within the limits only)",
        )
    node.spin(duration)
    return node
