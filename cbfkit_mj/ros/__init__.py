"""ROS 2 bridge: the CBF safety filter as a node for the Toyota HSR (ROS 2 Jazzy).

- :mod:`cbfkit_mj.ros.messages`: messages -> numbers, frames, numbers -> Twist, the transport
  interface; no ROS import.
- :mod:`cbfkit_mj.ros.core`: the pure core (human track, state machine, watchdog, control
  step); no ROS import.
- :mod:`cbfkit_mj.ros.control`: the JAX side (the safety filter of a controller kind, the
  human Kalman filter, the speed and yaw-rate commands), loaded on first use.
- :mod:`cbfkit_mj.ros.params`: :class:`BridgeParams` from a YAML/TOML file (HSR defaults).
- :mod:`cbfkit_mj.ros.rclpy_node`: the node shell and the rclpy transport (imports rclpy only
  when used).
- :mod:`cbfkit_mj.ros.dds`: Cyclone DDS mirrors of the ROS 2 messages and a DDS transport (no
  ROS needed).
- :mod:`cbfkit_mj.ros.sim_robot`: the MuJoCo HSR on the wire.

Run with ``cbfkit-mj bridge --transport {auto,rclpy,dds} --params FILE`` and
``cbfkit-mj simrobot``; see ``docs/ros_bridge.md``. Importing this package imports neither rclpy
nor Cyclone DDS.
"""

from cbfkit_mj.ros.core import (
    BridgeState,
    HumanFilter,
    HumanTrack,
    InputError,
    OdomSample,
    PlanarTransform,
    PoseSample,
    SafetyFilter,
    StepOutput,
    Transport,
    make_safety_filter,
    read_odometry,
    read_pose_stamped,
    read_twist,
    robot_state,
    twist_fields,
    update_human_track,
    velocity_command,
    watchdog,
)
from cbfkit_mj.ros.params import BridgeParams, Topics, load_params, params_from_mapping, resolve

__all__ = [
    "BridgeParams",
    "BridgeState",
    "HumanFilter",
    "HumanTrack",
    "InputError",
    "OdomSample",
    "PlanarTransform",
    "PoseSample",
    "SafetyFilter",
    "StepOutput",
    "Topics",
    "Transport",
    "load_params",
    "make_safety_filter",
    "params_from_mapping",
    "read_odometry",
    "read_pose_stamped",
    "read_twist",
    "resolve",
    "robot_state",
    "twist_fields",
    "update_human_track",
    "velocity_command",
    "watchdog",
]
