"""What the figures of :mod:`cbfkit_mj.hsr.figures` and :mod:`cbfkit_mj.hsr.figures_distance`
share: which kept trials they show (worst first), every robot's obstacles with their safe and
contact distances, the zoomed distance band and the labelled reference lines.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from cbfkit_mj.hsr.agent_views import (
    Obstacle,
    TrajectoryShapes,
    check_trajectories,
    obstacles_of,
)
from cbfkit_mj.hsr.obstacles import obstacle_set
from cbfkit_mj.hsr.results import MonteCarloResult
from cbfkit_mj.hsr.totals import worst_first

FOOTPRINT_PERIOD = 0.25  # s between footprint circles (the paper's figure)
#: the zoomed distance panels show ``R - ZOOM_BELOW`` to ``R + ZOOM_ABOVE`` [m]
ZOOM_BELOW = 0.15
ZOOM_ABOVE = 0.3
#: panels of ``paths_grid.png`` at most
GRID_PANELS = 6
#: a robot with more obstacles than this gets its per-kind minima and its worst pair drawn
#: instead of one curve per obstacle
PAIR_LINES_MAX = 6
#: colour of the robot-robot safe distance lines
ROBOT_SAFE_COLOR = (0.55, 0.2, 0.75)


def save(fig: Figure, path: Path) -> Path:
    """Draw ``fig`` on the Agg canvas into ``path`` (PNG, 120 dpi)."""
    FigureCanvasAgg(fig)
    fig.savefig(path, dpi=120)
    return path


def kept_min_distance(result: MonteCarloResult) -> np.ndarray:
    """``(K,)`` the batch's ``min_distance`` [m] of the kept trials (``trial_index`` counts from
    ``result.first_trial``)."""
    tr = result.trajectories
    pos = np.asarray(tr.trial_index, np.int64) - int(getattr(result, "first_trial", 0))
    return np.asarray(result.min_distance, np.float64)[pos]


def kept_worst_first(result: MonteCarloResult) -> np.ndarray:
    """Positions (in ``result.trajectories``) of the kept trials, smallest minimum distance
    first, ties by trial index (the order :func:`cbfkit_mj.hsr.totals.select_kept` ranks by)."""
    return worst_first(kept_min_distance(result), result.trajectories.trial_index)


def worst_kept(result: MonteCarloResult) -> int:
    """Position (in ``result.trajectories``) of the kept trial with the smallest distance."""
    return int(kept_worst_first(result)[0])


def kept_text(result: MonteCarloResult, shown: int | None = None) -> str:
    """``"K kept of B trials"``, or ``"N of K kept trials (of B)"`` if only ``shown`` are."""
    k, b = len(result.trajectories), result.trials
    if shown is None or shown >= k:
        return f"{k} kept trial{'s' if k != 1 else ''} of {b}"
    return f"{shown} of {k} kept trials (of {b})"


class Pairs(NamedTuple):
    """Every robot's obstacles: ``obstacles[i]`` robot ``i``'s ``O`` :class:`Obstacle`, ``safe
    (M, O)`` and ``contact (M, O)`` the pairs' safe distance ``R`` and contact distance (sum of
    radii) [m]; ``shapes`` the trajectories' sizes."""

    obstacles: list[list[Obstacle]]
    safe: np.ndarray
    contact: np.ndarray
    shapes: TrajectoryShapes

    @property
    def single(self) -> bool:
        """One robot and one person (``M = H = 1``): the single-agent figures."""
        return self.shapes.robots == 1 and self.shapes.people == 1


def pairs(result: MonteCarloResult) -> Pairs:
    """The checked trajectories' sizes and every robot-obstacle pair of ``result.scenario``
    (:func:`cbfkit_mj.hsr.obstacles.obstacle_set`). Raises ``ValueError`` when a trajectory
    field has the wrong shape or the trajectories hold other agents than the scenario."""
    shapes = check_trajectories(result.trajectories, "result.trajectories")
    sc = result.scenario
    m, h = len(sc.fleet), len(sc.people)
    if (shapes.robots, shapes.people) != (m, h):
        raise ValueError(
            f"result.trajectories must hold the scenario's M = {m} robots and H = {h} people "
            f"(robot (K, T, M, 4), human (K, T, H, 2)), got M = {shapes.robots}, "
            f"H = {shapes.people}"
        )
    sets = [obstacle_set(sc, i) for i in range(m)]
    return Pairs(
        obstacles=[obstacles_of(h, m, i) for i in range(m)],
        safe=np.array([s.safe for s in sets], np.float64).reshape(m, shapes.obstacles),
        contact=np.array([s.collision for s in sets], np.float64).reshape(m, shapes.obstacles),
        shapes=shapes,
    )


def zoom_band(scenario: Any, safe: Any = None, contact: Any = None) -> tuple[float, float]:
    """The distance band [m] the zoomed panels show: ``min R - ZOOM_BELOW`` to ``max R +
    ZOOM_ABOVE`` over the safe distances ``safe`` (default: the scenario's ``R``), reaching
    below the smallest contact distance of ``contact`` (default: the scenario's)."""
    safe = [scenario.safe_distance] if safe is None else [float(v) for v in np.ravel(safe)]
    contact = (
        [scenario.collision_distance] if contact is None else [float(v) for v in np.ravel(contact)]
    )
    lo = min(min(safe) - ZOOM_BELOW, min(contact) - 0.05)
    return lo, max(safe) + ZOOM_ABOVE


def _who(group: list[Obstacle], every: list[Obstacle]) -> str:
    if len(group) == len(every):
        return ""
    kinds = {o.kind for o in group}
    if len(kinds) == 1 and len(group) == sum(o.kind in kinds for o in every) and len(group) > 1:
        return " (people)" if kinds == {"person"} else " (robots)"
    if len(group) > 3:
        n = {"person": "people", "robot": "robots"}.get(next(iter(kinds)), "obstacles")
        return f" ({len(group)} {n if len(kinds) == 1 else 'obstacles'})"
    return " (" + ", ".join(o.label for o in group) + ")"


def reference_lines(
    obstacles: list[Obstacle], safe: Any, contact: Any
) -> list[tuple[float, str, dict[str, Any]]]:
    """``(value, label, style)`` of the distinct safe distances ``safe (O,)`` (dashed; orange,
    robot pairs purple) and contact distances ``contact (O,)`` (red) of ``obstacles``, each
    label naming the obstacles it belongs to unless it is all of them."""
    out = []
    for values, name, style in (
        (safe, "safe distance R", {"color": "orange", "ls": "--"}),
        (contact, "contact", {"color": "red", "ls": "-"}),
    ):
        groups: dict[float, list[Obstacle]] = {}
        for o, v in zip(obstacles, np.ravel(values), strict=True):
            groups.setdefault(round(float(v), 9), []).append(o)
        for v, group in groups.items():
            s = dict(style)
            if name.startswith("safe") and all(o.kind == "robot" for o in group):
                s = {"color": ROBOT_SAFE_COLOR, "ls": "-."}
            out.append((v, f"{name} = {v:.3f} m{_who(group, obstacles)}", s))
    return out


def draw_reference_lines(
    ax: Any,
    lines: list[tuple[float, str, dict[str, Any]]],
    vertical: bool = False,
    text: bool = True,
) -> None:
    """``lines`` (:func:`reference_lines`) as labelled lines (horizontal, or vertical for a
    histogram's x axis), annotated beside the axis where ``text``."""
    for value, label, style in lines:
        line = ax.axvline if vertical else ax.axhline
        line(value, lw=1.2, label=label, **style)
        if not text:
            continue
        if vertical:
            ax.annotate(
                label,
                (value, 0.98),
                xycoords=ax.get_xaxis_transform(),
                xytext=(-3, 0),
                textcoords="offset points",
                rotation=90,
                va="top",
                ha="right",
                fontsize=7,
                color=style["color"],
            )
        else:
            ax.annotate(
                label,
                (0.995, value),
                xycoords=ax.get_yaxis_transform(),
                xytext=(0, 3),
                textcoords="offset points",
                va="bottom",
                ha="right",
                fontsize=7,
                color=style["color"],
            )


__all__ = [
    "FOOTPRINT_PERIOD",
    "GRID_PANELS",
    "PAIR_LINES_MAX",
    "ZOOM_ABOVE",
    "ZOOM_BELOW",
    "Pairs",
    "draw_reference_lines",
    "kept_min_distance",
    "kept_text",
    "kept_worst_first",
    "pairs",
    "reference_lines",
    "save",
    "worst_kept",
    "zoom_band",
]
