"""The run summary's ``agents`` section in a Monte Carlo recording: per robot, per
robot-obstacle pair, the worst pair and the missed goals
(:func:`cbfkit_mj.hsr.agent_metrics.agent_summary`), as static scalars under
``batch/agents/`` and as markdown tables in ``batch/summary``.

See :mod:`cbfkit_mj.hsr.recording` for the entity layout.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from cbfkit_mj.hsr.agent_views import TrajectoryShapes
from cbfkit_mj.hsr.recording.scene import Scene

#: per-robot fields of the summary, ``(B, M)`` arrays of ``result.agents``
_ROBOT_FIELDS = (
    "goal_reached",
    "time_to_goal",
    "qp_infeasible_steps",
    "final_speed",
    "max_tilt",
)
#: per-pair fields, ``(B, M, O)``
_PAIR_FIELDS = (
    "pair_min_distance",
    "pair_collision",
    "pair_collision_moving",
    "pair_safe_violation",
    "pair_violation_steps",
    "pair_final_distance",
)


def agents_summary(
    result: Any, scene: Scene, shapes: TrajectoryShapes, trials: int
) -> dict[str, Any] | None:
    """The ``agents`` section of ``result`` (its ``agents``: per-trial arrays ``(B, M)`` per
    robot and ``(B, M, O)`` per pair, keyed by the fields of
    :class:`~cbfkit_mj.hsr.agent_metrics.AgentMetrics`), with the pairs' safe distances of
    ``scene`` (NaN where the scene has none); ``None`` without ``result.agents``. Raises
    ``ValueError`` naming the field and its shape when an array does not fit ``trials`` B and
    the trajectories' ``M``, ``O``."""
    agents = getattr(result, "agents", None)
    if agents is None:
        return None
    M, O, H = shapes.robots, shapes.obstacles, shapes.people
    for names, want, text in (
        (_ROBOT_FIELDS, (trials, M), "(B, M)"),
        (_PAIR_FIELDS, (trials, M, O), "(B, M, O)"),
    ):
        for name in names:
            if name not in agents:
                raise ValueError(f"result.agents must have {name!r} {text} = {want}, got None")
            got = np.shape(agents[name])
            if got != want:
                raise ValueError(
                    f"result.agents[{name!r}] must have shape {text} = {want}, got shape {got}"
                )
    from cbfkit_mj.hsr.agent_metrics import agent_summary
    from cbfkit_mj.hsr.totals import wilson_interval

    people = [math.nan if r is None else r for r in scene.per_agent("safe_distances", H)]
    robot = math.nan if scene.robot_safe_distance is None else scene.robot_safe_distance
    safe = [*people, *([robot] * (M - 1))]
    return agent_summary(agents, safe, H, wilson_interval)


def _pair_entity(pair: str) -> str:
    """``"robot 0 - person 2"`` -> ``"robot_0-person_2"``."""
    return pair.replace(" - ", "-").replace(" ", "_")


def _numbers(prefix: str, row: dict[str, Any], skip: tuple[str, ...]) -> dict[str, float]:
    out: dict[str, float] = {}
    for key, value in row.items():
        if key in skip or value is None or isinstance(value, str):
            continue
        if isinstance(value, list):
            out[f"{prefix}/{key}_lo"], out[f"{prefix}/{key}_hi"] = (float(v) for v in value)
        else:
            out[f"{prefix}/{key}"] = float(value)
    return out


def agents_scalars(summary: dict[str, Any] | None) -> dict[str, float]:
    """The numbers of an ``agents`` section by entity path below ``batch/agents/``:
    ``robot_i/<key>`` (``goal_reached``, its rate and ``_lo`` / ``_hi`` interval,
    ``time_to_goal_mean`` [s] where reached, ``collisions``, ``tipped``,
    ``qp_infeasible_steps``),
    ``pairs/robot_i-person_j/<key>`` (and ``robot_i-robot_j``: ``safe_distance`` [m],
    ``collisions``, ``collisions_robot_moving``, ``safe_set_violations``, its rate and interval,
    ``violation_steps``, ``min_distance`` [m]), ``goal_missed/trials`` and
    ``goal_missed/<reason>``; empty for ``None``."""
    if summary is None:
        return {}
    out: dict[str, float] = {}
    for row in summary["robots"]:
        out.update(_numbers(f"robot_{row['robot']}", row, ("robot",)))
    for row in summary["pairs"]:
        out.update(_numbers(f"pairs/{_pair_entity(row['pair'])}", row, ("pair", "kind")))
    missed = summary["goal_missed"]
    out["goal_missed/trials"] = float(missed["trials"])
    for reason, n in missed["reasons"].items():
        out[f"goal_missed/{reason}"] = float(n)
    return out


def _cell(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def agents_markdown(summary: dict[str, Any]) -> list[str]:
    """Markdown lines of an ``agents`` section: a table of the robots, one of the pairs (the
    worst pair in bold) and the missed goals with their reasons."""
    lines = [
        "## Robots",
        "",
        "| robot | goal reached | rate [95 % CI] | mean time to goal [s] | collisions "
        "| knocked over | QP infeasible steps |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in summary["robots"]:
        lo, hi = r["goal_reached_rate_ci95"]
        lines.append(
            f"| {r['robot']} | {r['goal_reached']} | {r['goal_reached_rate']:.3g} "
            f"[{lo:.3g}, {hi:.3g}] | {_cell(r['time_to_goal_mean'])} | {r['collisions']} "
            f"| {r['tipped']} | {r['qp_infeasible_steps']} |"
        )
    lines += [
        "",
        f"## Pairs (worst: {summary['worst_pair']})",
        "",
        "| pair | R [m] | min distance [m] | below R (trials) | rate [95 % CI] | steps below R "
        "| collisions | collisions, robot moving |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for p in summary["pairs"]:
        name = f"**{p['pair']}**" if p["pair"] == summary["worst_pair"] else p["pair"]
        lo, hi = p["safe_set_violation_rate_ci95"]
        lines.append(
            f"| {name} | {_cell(p['safe_distance'])} | {_cell(p['min_distance'])} "
            f"| {p['safe_set_violations']} | {p['safe_set_violation_rate']:.3g} "
            f"[{lo:.3g}, {hi:.3g}] | {p['violation_steps']} | {p['collisions']} "
            f"| {p['collisions_robot_moving']} |"
        )
    missed = summary["goal_missed"]
    reasons = ", ".join(f"{k.replace('_', ' ')} {v}" for k, v in missed["reasons"].items())
    lines += ["", f"Trials in which a robot missed its goal: {missed['trials']} ({reasons})."]
    return lines


__all__ = ["agents_markdown", "agents_scalars", "agents_summary"]
