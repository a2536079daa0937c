"""Bridge parameters: a frozen dataclass loaded from a YAML or TOML file (no ROS import).

Every topic is a parameter; the defaults follow the HSR ROS 2 interfaces (its manual):
the robot subscribes ``geometry_msgs/Twist`` on ``/omni_base_controller/cmd_vel`` (best-effort,
it stops after 0.5 s without commands) and publishes ``nav_msgs/Odometry`` on
``/omni_base_controller/wheel_odom`` (reliable, 30 Hz, ``odom`` -> ``base_footprint_wheel``).
The human comes from motion capture as ``geometry_msgs/PoseStamped`` (best-effort).

A file holds a flat table of the fields below plus an optional ``topics`` table. A ROS 2
parameter file (``node_name: {ros__parameters: {...}}``, or ``/**``) is accepted as well:

.. code-block:: yaml

    cbf_safety_filter:
      ros__parameters:
        rate_hz: 20.0
        controller: robust_cbf
        world_to_odom: [1.0, 0.5, 0.0]
        topics:
          human_pose: /vrpn_mocap/human/pose
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cbfkit_mj._validate import one_of, positive
from cbfkit_mj.ros.messages import PlanarTransform

TRANSPORTS = ("auto", "rclpy", "dds")
TRIGGERS = ("timer", "odometry")
NOMINALS = ("goal", "cmd_vel")
#: the controller kinds of :data:`cbfkit_mj.hsr.scenario.CONTROLLER_KINDS` the bridge runs: all
#: but the planner kinds (``mppi_cbf`` plans in the batched lab); not imported here: the HSR
#: package loads JAX
CONTROLLERS = ("cbf", "robust_cbf", "risk_cbf", "nominal")


@dataclass(frozen=True)
class Topics:
    """ROS topic names (a name without a leading ``/`` resolves to ``/<name>``).

    The diagnostics go to ``<diagnostics>/h`` (``std_msgs/Float64MultiArray``, one entry per
    barrier, names in ``layout.dim[0].label`` comma-separated), ``<diagnostics>/qp_status``
    (``std_msgs/Int32``: 0 solved, 1 infeasible, 2 inaccurate, -1 not run),
    ``<diagnostics>/fallback`` (``std_msgs/Int32``: 0 none, 1 brake (infeasible QP: braking
    toward a stop), 2 guard (a person inside the safe distance: the input is limited so the
    base does not approach), -1 not run), ``<diagnostics>/solve_time`` (``std_msgs/Float64``
    [s]), ``<diagnostics>/status`` (``std_msgs/String``: ``ok`` with the QP status and the
    fallback, or the watchdog reason; fallback and drop counts) and
    ``<diagnostics>/state`` (``std_msgs/Float64MultiArray``: ``x8``, ``u``, ``u_nom``, ``v_cmd``,
    ``omega_cmd``; see :data:`cbfkit_mj.ros.rclpy_node.STATE_LABELS`).
    """

    cmd_vel: str = "/omni_base_controller/cmd_vel"
    odometry: str = "/omni_base_controller/wheel_odom"
    human_pose: str = "/vrpn_mocap/human/pose"
    nominal_cmd_vel: str = "cmd_vel_nominal"
    goal: str = "goal_pose"
    diagnostics: str = "cbf_safety_filter"

    def diag(self, leaf: str) -> str:
        return f"{self.diagnostics.rstrip('/')}/{leaf}"


@dataclass(frozen=True)
class BridgeParams:
    """Parameters of the safety-filter bridge (SI units).

    - ``scenario``: scenario TOML of the controller (barriers, limits, goal); empty: the
      shipped default.
    - ``rate_hz``: command rate [Hz] (also the control period ``dt = 1 / rate_hz`` of the
      command and of the controller's braking fallback). ``trigger``: ``timer`` (publish at
      ``rate_hz``) or ``odometry`` (one command per odometry message, the timer still runs the
      watchdog).
    - ``controller``: the controller kind, one of :data:`CONTROLLERS` (``None``: the
      scenario's ``controller.kind``; ``nominal`` is no safety filter at all).
    - ``nominal``: ``goal`` (internal LQR toward the scenario goal or the last goal message) or
      ``cmd_vel`` (filter the Twist on ``topics.nominal_cmd_vel``).
    - Frames: ``odom_frame`` / ``base_frame`` (odometry ``header.frame_id`` / ``child_frame_id``,
      an empty ``base_frame`` accepts any), ``world_frame`` (human pose and scenario);
      ``world_to_odom = [x, y, yaw]`` [m, m, rad] is the pose of the odom frame in the world.
    - ``axle_offset`` [m]: base centre ahead of the axle midpoint (the control point).
      ``lateral_compensation``: publish ``linear.y = axle_offset * omega`` so an omnidirectional
      base (the real HSR) moves its axle midpoint exactly as the unicycle model.
    - Watchdog [s]: ``odom_timeout``, ``human_timeout``, ``nominal_timeout`` (``cmd_vel`` mode);
      a stale or missing input -> zero velocity and a status message.
    - Human filter (constant-velocity Kalman, ``None``: from the scenario's ``sensor`` and
      ``estimator`` tables): ``human_position_std`` [m] of a pose fix (motion capture: a few
      mm), ``human_accel_noise`` [m^2/s^3], ``human_velocity_std`` [m/s] prior.
    - Limits (``None``: from the scenario): ``v_min <= 0 <= v_max`` [m/s] (``v_min =
      -v_max``), ``omega_max`` [rad/s], ``yaw_accel_max`` [rad/s^2] (slew of the yaw-rate
      target).
    - ``cmd_vel_reliable``: reliable command writer (matches best-effort and reliable readers).
      Subscriptions are best-effort (they accept both kinds of writer).
    """

    topics: Topics = field(default_factory=Topics)
    scenario: str = ""
    node_name: str = "cbf_safety_filter"
    rate_hz: float = 20.0
    trigger: str = "timer"
    nominal: str = "goal"
    controller: str | None = None
    odom_frame: str = "odom"
    base_frame: str = "base_footprint_wheel"
    world_frame: str = "world"
    world_to_odom: tuple[float, float, float] = (0.0, 0.0, 0.0)
    axle_offset: float = 0.11
    lateral_compensation: bool = True
    odom_timeout: float = 0.3
    human_timeout: float = 0.5
    nominal_timeout: float = 0.5
    human_position_std: float | None = None
    human_accel_noise: float | None = None
    human_velocity_std: float | None = None
    v_min: float | None = None
    v_max: float | None = None
    omega_max: float | None = None
    yaw_accel_max: float | None = None
    cmd_vel_reliable: bool = True
    queue_depth: int = 5

    def __post_init__(self) -> None:
        positive("rate_hz", self.rate_hz)
        one_of("trigger", self.trigger, TRIGGERS)
        one_of("nominal", self.nominal, NOMINALS)
        if self.controller is not None:
            one_of("controller", self.controller, CONTROLLERS)
        for name in ("odom_timeout", "human_timeout", "nominal_timeout"):
            positive(name, getattr(self, name))
        for name in ("human_position_std", "human_accel_noise", "human_velocity_std"):
            if getattr(self, name) is not None:
                positive(name, getattr(self, name))
        w = self.world_to_odom
        if (
            not isinstance(w, tuple)
            or len(w) != 3
            or not all(isinstance(v, int | float) and math.isfinite(v) for v in w)
        ):
            raise ValueError(f"world_to_odom must be 3 finite numbers [x, y, yaw], got {w!r}")
        if not (isinstance(self.axle_offset, int | float) and math.isfinite(self.axle_offset)):
            raise ValueError(f"axle_offset must be a finite number, got {self.axle_offset!r}")
        for name in ("v_min", "v_max", "omega_max", "yaw_accel_max"):
            v = getattr(self, name)
            if v is not None and not (isinstance(v, int | float) and math.isfinite(v)):
                raise ValueError(f"{name} must be a finite number or unset, got {v!r}")
        if self.v_min is not None and self.v_max is not None and self.v_min > self.v_max:
            raise ValueError(f"v_min must be <= v_max, got {self.v_min!r} > {self.v_max!r}")
        if self.v_min is not None and self.v_min > 0:
            raise ValueError(
                f"v_min must be <= 0 (the base must be able to stop), got {self.v_min!r}"
            )
        if self.v_max is not None and self.v_max < 0:
            raise ValueError(
                f"v_max must be >= 0 (the base must be able to stop), got {self.v_max!r}"
            )
        for name in ("omega_max", "yaw_accel_max"):
            if getattr(self, name) is not None:
                positive(name, getattr(self, name))
        if (
            isinstance(self.queue_depth, bool)
            or not isinstance(self.queue_depth, int)
            or self.queue_depth < 1
        ):
            raise ValueError(f"queue_depth must be an integer >= 1, got {self.queue_depth!r}")
        for name in ("scenario", "node_name", "odom_frame", "base_frame", "world_frame"):
            if not isinstance(getattr(self, name), str):
                raise ValueError(f"{name} must be a string, got {getattr(self, name)!r}")
        for name in ("lateral_compensation", "cmd_vel_reliable"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be true or false, got {getattr(self, name)!r}")

    @property
    def dt(self) -> float:
        """Control period ``1 / rate_hz`` [s]."""
        return 1.0 / self.rate_hz

    @property
    def world_from_odom(self) -> PlanarTransform:
        return PlanarTransform(*(float(v) for v in self.world_to_odom))

    @property
    def resolved(self) -> bool:
        """Whether every scenario-dependent field is set (see :func:`resolve`)."""
        return None not in (
            self.controller,
            self.v_min,
            self.v_max,
            self.omega_max,
            self.yaw_accel_max,
            self.human_position_std,
            self.human_accel_noise,
            self.human_velocity_std,
        )


def resolve(params: BridgeParams, scenario: Any) -> BridgeParams:
    """Fill the fields left unset (``None``) from a :class:`cbfkit_mj.hsr.scenario.Scenario`:
    ``controller = controller.kind``, ``v_max = robot.v_max``, ``v_min = -v_max``,
    ``omega_max = robot.omega_max``, ``yaw_accel_max = robot.yaw_accel_max``,
    ``human_position_std = sensor.position_noise``, ``human_accel_noise =
    estimator.accel_noise``, ``human_velocity_std = estimator.initial_velocity_std``."""
    r = scenario.robot
    v_max = r.v_max if params.v_max is None else params.v_max
    fill = {
        "controller": scenario.controller.kind,
        "v_max": v_max,
        "v_min": -v_max if params.v_min is None else params.v_min,
        "omega_max": r.omega_max if params.omega_max is None else params.omega_max,
        "yaw_accel_max": r.yaw_accel_max,
        "human_position_std": scenario.sensor.position_noise,
        "human_accel_noise": scenario.estimator.accel_noise,
        "human_velocity_std": scenario.estimator.initial_velocity_std,
    }
    changes = {k: v for k, v in fill.items() if getattr(params, k) is None}
    if changes.get("human_position_std", 1.0) == 0.0:
        changes["human_position_std"] = 1e-3  # a perfect sensor: the filter's 1 mm floor
    return dataclasses.replace(params, **changes)


def params_from_mapping(data: Mapping[str, Any]) -> BridgeParams:
    """Build :class:`BridgeParams` from a plain mapping (unknown keys -> ``ValueError``)."""
    data = _unwrap_ros(data)
    known = {f.name for f in dataclasses.fields(BridgeParams)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ValueError(f"unknown bridge parameter(s) {unknown}; known: {sorted(known)}")
    kwargs = dict(data)
    if "topics" in kwargs:
        topics = kwargs["topics"]
        if not isinstance(topics, Mapping):
            raise ValueError(f"topics must be a table of topic names, got {topics!r}")
        tknown = {f.name for f in dataclasses.fields(Topics)}
        bad = sorted(set(topics) - tknown)
        if bad:
            raise ValueError(f"unknown topic parameter(s) {bad}; known: {sorted(tknown)}")
        for k, v in topics.items():
            if not isinstance(v, str) or not v.strip("/"):
                raise ValueError(f"topics.{k} must be a non-empty topic name, got {v!r}")
        kwargs["topics"] = Topics(**topics)
    if "world_to_odom" in kwargs and isinstance(kwargs["world_to_odom"], list):
        kwargs["world_to_odom"] = tuple(kwargs["world_to_odom"])
    for name in (
        "rate_hz",
        "odom_timeout",
        "human_timeout",
        "nominal_timeout",
        "human_position_std",
        "human_accel_noise",
        "human_velocity_std",
        "axle_offset",
        "v_min",
        "v_max",
        "omega_max",
        "yaw_accel_max",
    ):
        v = kwargs.get(name)
        if isinstance(v, int) and not isinstance(v, bool):
            kwargs[name] = float(v)
    return BridgeParams(**kwargs)


def _unwrap_ros(data: Mapping[str, Any]) -> Mapping[str, Any]:
    """``{node: {ros__parameters: {...}}}`` -> ``{...}`` (one node only)."""
    if not isinstance(data, Mapping):
        raise ValueError(f"bridge parameters must be a table, got {type(data).__name__}")
    if len(data) == 1:
        (only,) = data.values()
        if isinstance(only, Mapping) and "ros__parameters" in only:
            inner = only["ros__parameters"]
            if not isinstance(inner, Mapping):
                raise ValueError("ros__parameters must be a table")
            return inner
    return data


def load_params(path: str | Path) -> BridgeParams:
    """Read a ``.toml``, ``.yaml`` or ``.yml`` parameter file.

    Raises ``ValueError`` naming the file and the problem (unreadable, bad syntax, unknown or
    invalid parameter).
    """
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ValueError(f"params file {str(path)!r} cannot be read: {exc.strerror}") from None
    suffix = path.suffix.lower()
    try:
        if suffix == ".toml":
            data = tomllib.loads(text)
        elif suffix in (".yaml", ".yml"):
            try:
                import yaml
            except ModuleNotFoundError:  # pragma: no cover - PyYAML comes with ROS 2
                raise ValueError(
                    "YAML params need PyYAML (pip install pyyaml); or use a .toml file"
                ) from None
            data = yaml.safe_load(text) or {}
        else:
            raise ValueError(f"params file must end in .toml, .yaml or .yml, got {str(path)!r}")
    except (tomllib.TOMLDecodeError, _yaml_error()) as exc:
        raise ValueError(f"params file {str(path)!r} is not valid: {exc}") from None
    try:
        return params_from_mapping(data)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"params file {str(path)!r}: {exc}") from None


def _yaml_error() -> type[Exception]:
    try:
        import yaml

        return yaml.YAMLError
    except ModuleNotFoundError:  # pragma: no cover
        return tomllib.TOMLDecodeError
