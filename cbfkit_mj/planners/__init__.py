"""Predictive control and planning on the core: MPPI (plain, with barrier costs and the CBF-QP
filter, with an STL cost), a linear MPC with CBF constraints, and a sampling planner (RRT*)
with a waypoint-following nominal controller.

Names are loaded on first access (``cbfkit_mj.planners.mppi`` imports ``mppi_planner`` then).
"""

from __future__ import annotations

import importlib
from typing import Any

_NAMES = {
    "mppi_planner": (
        "MPPIConfig",
        "Planner",
        "mppi",
        "mppi_cbf",
        "mppi_stl",
        "mppi_weights",
        "rollout",
        "OK",
        "INVALID_STATE",
        "NO_FINITE_SAMPLE",
    ),
    "mppi_loop": ("MPPITrajectory", "simulate_mppi"),
    "mppi_costs": (
        "barrier_cost",
        "barrier_values",
        "cbf_projection_filter",
        "cbf_qp_filter",
        "first_passage_cost",
        "goal_tracking_cost",
        "quadratic_stage_cost",
        "quadratic_terminal_cost",
        "stl_cost",
        "sum_costs",
        "trajectory_cost",
    ),
    "mpc": (
        "MPCConfig",
        "MPCQP",
        "discrete_step",
        "linear_step",
        "mpc_controller",
        "mpc_planner",
        "mpc_qp",
        "predict",
        "shift_inputs",
    ),
    "rrt": (
        "Circle",
        "Plan",
        "RRTConfig",
        "Rectangle",
        "World",
        "in_bounds",
        "make_world",
        "obstacles_as_arrays",
        "path_length",
        "plan_rrt_star",
        "point_free",
        "segment_clearance",
        "segment_free",
        "shortcut_path",
    ),
    "waypoints": ("waypoint_controller",),
}

_LAZY = {name: f"cbfkit_mj.planners.{module}" for module, names in _NAMES.items() for name in names}


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'cbfkit_mj.planners' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))


__all__ = sorted(_LAZY)
