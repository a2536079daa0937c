"""``cbfkit-mj bridge`` and ``cbfkit-mj simrobot``: the ROS 2 safety filter and the simulated
HSR on the wire.

Nothing heavy is imported here: rclpy, Cyclone DDS, JAX and MuJoCo load when a command runs.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
from importlib import resources
from typing import Any

from cbfkit_mj.cli.args import add_controller_argument
from cbfkit_mj.ros.params import CONTROLLERS

NETWORKS = ("default", "loopback")


def _data_file(name: str) -> str:
    return str(resources.files("cbfkit_mj") / "data" / name)


def use_loopback() -> None:
    """Keep every DDS packet on the loopback interface (set before any participant exists).

    ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` alone still lets Fast DDS announce and multicast
    on the external interfaces; the shipped Fast DDS profile whitelists 127.0.0.1 and the shipped
    Cyclone configuration pins Cyclone to ``lo`` with multicast off.
    """
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ["FASTRTPS_DEFAULT_PROFILES_FILE"] = _data_file("fastdds_lo.xml")
    os.environ["CYCLONEDDS_URI"] = "file://" + _data_file("cyclonedds_lo.xml")


def _common(p: argparse.ArgumentParser, network_default: str) -> None:
    p.add_argument(
        "--transport",
        choices=("auto", "rclpy", "dds"),
        default="auto",
        help="rclpy (ROS 2), dds (Cyclone DDS speaking the ROS 2 wire format, no "
        "ROS needed) or auto (rclpy if it imports)",
    )
    p.add_argument(
        "--params",
        metavar="FILE",
        default=None,
        help="bridge parameters (.yaml/.yml/.toml); default: the HSR defaults",
    )
    p.add_argument(
        "--scenario",
        metavar="FILE",
        default=None,
        help="scenario TOML (overrides the params' scenario)",
    )
    p.add_argument(
        "--network",
        choices=NETWORKS,
        default=network_default,
        help=f"loopback: keep all DDS traffic on 127.0.0.1 (default {network_default})",
    )


def register(subparsers: Any) -> None:
    """Add the ``bridge`` and ``simrobot`` subcommands."""
    b = subparsers.add_parser(
        "bridge",
        help="run the CBF safety filter as a ROS 2 node (rclpy or DDS)",
        description="Subscribe odometry and the human pose, publish the CBF-filtered velocity "
        "command and diagnostics. Arguments after --ros-args go to rclpy "
        "(remapping: --ros-args -r /omni_base_controller/cmd_vel:=/cmd).",
    )
    _common(b, "default")
    add_controller_argument(
        b,
        choices=CONTROLLERS,
        default=None,
        help="controller kind (overrides the params' controller; default: the "
        "scenario's controller.kind)",
    )
    b.add_argument(
        "--duration",
        type=float,
        default=None,
        metavar="S",
        help="stop after S seconds (default: run until Ctrl-C / SIGTERM)",
    )
    b.add_argument(
        "--ros-args",
        dest="ros_args",
        nargs=argparse.REMAINDER,
        default=None,
        metavar="ARG",
        help="the rest of the line goes to rclpy (rclpy transport)",
    )
    b.set_defaults(func=_bridge)

    s = subparsers.add_parser(
        "simrobot",
        help="simulated HSR (MuJoCo) publishing odometry and the human pose",
        description="The MuJoCo HSR scene on the wire: publishes odometry and the human's pose "
        "and obeys the velocity command, for testing the bridge end to end.",
    )
    _common(s, "loopback")
    s.add_argument("--seed", type=int, default=0, help="seed of the trial draw (default 0)")
    s.add_argument("--trial", type=int, default=0, help="trial index within the seed")
    clock = s.add_mutually_exclusive_group()
    clock.add_argument(
        "--lockstep",
        dest="lockstep",
        action="store_true",
        default=True,
        help="wait for one command per step (faster than real time; default)",
    )
    clock.add_argument(
        "--realtime",
        dest="lockstep",
        action="store_false",
        help="step on the wall clock with the latest command",
    )
    s.add_argument(
        "--duration",
        type=float,
        default=None,
        metavar="S",
        help="simulated seconds (default: the scenario's duration)",
    )
    s.add_argument(
        "--human-noise",
        type=float,
        default=None,
        metavar="M",
        help="std of the published human position [m] (default: the scenario's)",
    )
    s.add_argument(
        "--startup-timeout",
        type=float,
        default=120.0,
        metavar="S",
        help="how long to wait for the bridge's first 'ok' status",
    )
    s.add_argument(
        "--out",
        metavar="FILE.json",
        default=None,
        help="write the run's summary (and trajectory) as JSON",
    )
    s.set_defaults(func=_simrobot)


def load_inputs(
    params_path: str | None = None, scenario_path: str | None = None, controller: str | None = None
) -> tuple[Any, Any]:
    """``(params, scenario)`` as the commands load them: the params file (default
    :class:`~cbfkit_mj.ros.params.BridgeParams`), ``controller`` (if given) replacing its
    ``controller``, the scenario from ``scenario_path``, else the params' ``scenario``, else the
    shipped default; params resolved against the scenario.
    Raises ``ValueError`` (``ScenarioError`` included)."""
    import dataclasses

    from cbfkit_mj._paths import DEFAULT_SCENARIO
    from cbfkit_mj.hsr.scenario import Scenario, load_scenario
    from cbfkit_mj.ros.params import BridgeParams, load_params, resolve

    params = load_params(params_path) if params_path else BridgeParams()
    if controller is not None:
        params = dataclasses.replace(params, controller=controller)
    path = scenario_path or params.scenario or None
    if path is None and DEFAULT_SCENARIO.is_file():
        path = str(DEFAULT_SCENARIO)
    scenario = load_scenario(path) if path else Scenario()
    return resolve(params, scenario), scenario


def _load(args: argparse.Namespace) -> tuple[Any, Any]:
    from cbfkit_mj.cli.args import UsageError

    try:
        return load_inputs(args.params, args.scenario, getattr(args, "controller", None))
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def _transport(kind: str, node_name: str, ros_args: list[str] | None) -> Any:
    from cbfkit_mj.cli.args import UsageError
    from cbfkit_mj.ros.rclpy_node import make_transport

    try:
        return make_transport(kind, node_name, ros_args)
    except ImportError as exc:
        raise UsageError(
            f"transport {kind!r} is not available ({exc}); install the ros extra "
            f"(pip install 'cbfkit-mj[ros]') or use --transport dds"
        ) from None
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def _logging() -> None:
    if not logging.getLogger().handlers:
        logging.basicConfig(
            level=logging.INFO, format="[%(levelname)s] %(message)s", stream=sys.stderr
        )


def _bridge(args: argparse.Namespace) -> int:
    ros_args = None if args.ros_args is None else ["--ros-args", *args.ros_args]
    if args.network == "loopback":
        use_loopback()
    _logging()
    params, scenario = _load(args)
    from cbfkit_mj.ros.core import make_safety_filter
    from cbfkit_mj.ros.rclpy_node import run_bridge

    safety = make_safety_filter(scenario, params.nominal, params.controller, dt=params.dt)
    transport = _transport(args.transport, params.node_name, ros_args)
    try:
        run_bridge(transport, params, safety, duration=args.duration)
    finally:
        transport.close()
    return 0


def _simrobot(args: argparse.Namespace) -> int:
    from cbfkit_mj.cli.args import UsageError

    if args.network == "loopback":
        use_loopback()
    _logging()
    params, scenario = _load(args)
    if args.human_noise is not None and not args.human_noise >= 0:
        raise UsageError(f"--human-noise must be >= 0, got {args.human_noise}")
    if args.duration is not None and not args.duration > 0:
        raise UsageError(f"--duration must be > 0, got {args.duration}")
    if args.seed < 0 or args.trial < 0:
        raise UsageError(f"--seed and --trial must be >= 0, got {args.seed}, {args.trial}")
    from cbfkit_mj.ros.sim_robot import SimRobot, write_summary

    transport = _transport(args.transport, "hsr_sim", None)
    try:
        robot = SimRobot(
            transport,
            params,
            scenario,
            seed=args.seed,
            trial=args.trial,
            human_noise=args.human_noise,
        )
        try:
            summary = robot.run(
                lockstep=args.lockstep,
                duration=args.duration,
                startup_timeout=args.startup_timeout,
                record=args.out is not None,
            )
        except TimeoutError as exc:
            raise UsageError(str(exc)) from None
    finally:
        transport.close()
    brief = {k: v for k, v in summary.items() if k != "record"}
    print(
        " ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in brief.items())
    )
    if args.out:
        write_summary(args.out, summary)
    return 0


def main(argv: list[str] | None = None) -> int:
    """``python -m cbfkit_mj.ros.cli {bridge,simrobot} ...``: the two ROS commands alone (the
    same as ``cbfkit-mj bridge`` / ``cbfkit-mj simrobot``)."""
    from cbfkit_mj.cli.args import dispatch

    parser = argparse.ArgumentParser(prog="cbfkit-mj")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    register(sub)
    args = parser.parse_args(argv)
    return dispatch(args)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
