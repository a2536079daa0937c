"""PNG figures of an HSR Monte Carlo run of ``M >= 1`` robots and ``H >= 1`` people, after the
paper's (Figs. "experiment paths" and "distance between HSR and human").

- ``paths.png``: xy paths of every robot (base centre; one colour per robot, its goal marked
  and, with several robots, its start) and every person for one trial (the worst kept trial
  by default) in the corridor, with their footprint circles (base radius, each person's
  radius) every 0.25 s, fading from light (start) to dark (end), and the walls.
- ``paths_grid.png``: the same, small, for the kept trials, worst first (at most 6 panels; the
  title says how many of the kept trials it shows).
- ``distance.png`` (:mod:`cbfkit_mj.hsr.figures_distance`): centre distances over time, per
  robot, with every pair's contact and safe distance ``R`` as labelled lines: the whole
  range, and zoomed on the band around ``R`` so that dips below ``R`` show. One robot and one
  person: every kept trial's distance; otherwise the worst kept trial's distance to every
  obstacle (beyond :data:`~cbfkit_mj.hsr.figures_common.PAIR_LINES_MAX` obstacles a robot
  shows its minimum over the people, over the robots and its worst pair) over the other kept
  trials' closest-obstacle distance.
- ``min_distance_hist.png``: histogram of each trial's minimum distance (closest robot-person
  pair), whole and zoomed on the same band, with the count of trials below ``R``, its 95 %
  Wilson interval and, with several pairs, the run's worst pair.
- ``controls.png``: per robot (one column each) ``a`` and ``omega`` of the CBF-QP against the
  nominal, and its barrier values (``h_ff`` per obstacle, or beyond ``PAIR_LINES_MAX``
  obstacles their minimum with the binding obstacle noted), for the same trial as
  ``paths.png``.

Every figure shows the Monte Carlo result's kept trials (``result.trajectories``, shapes in
:class:`~cbfkit_mj.hsr.trajectories.Trajectories`: the trials
:func:`cbfkit_mj.hsr.totals.select_kept` keeps, the same ones a Rerun recording of the result
holds), ranked by the batch's ``min_distance``, and states their count. Figures are drawn on
``matplotlib.figure.Figure`` objects with the Agg canvas (no pyplot state, no display needed);
every agent's curve carries a gid (``robot_i``, ``person_j``, ``robot_i/<barrier>``) to find it
by.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.collections import PatchCollection
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Rectangle

from cbfkit_mj.hsr import constants as C
from cbfkit_mj.hsr.agent_views import base_centres, obstacle_color, person_color, robot_color
from cbfkit_mj.hsr.figures_common import (
    FOOTPRINT_PERIOD,
    GRID_PANELS,
    PAIR_LINES_MAX,
    kept_text,
    kept_worst_first,
    pairs,
    save,
    worst_kept,
)
from cbfkit_mj.hsr.figures_distance import plot_distance, plot_min_distance_hist
from cbfkit_mj.hsr.results import MonteCarloResult

#: colour of the goal of a lone robot
_GOAL_COLOR = "green"


def _footprints(ax: Any, xy: np.ndarray, radius: float, idx: np.ndarray, rgb: tuple) -> None:
    shade = np.linspace(0.15, 0.9, idx.size)
    ax.add_collection(
        PatchCollection(
            [Circle(tuple(xy[i]), radius) for i in idx],
            facecolor="none",
            edgecolor=[(*rgb, a) for a in shade],
            lw=0.6,
        )
    )


def _draw_paths(ax: Any, result: MonteCarloResult, k: int, legend: bool = True) -> None:
    """Trial ``k``'s paths into ``ax``: every robot's (gid ``robot_i``) and person's (gid
    ``person_j``) line, footprints, goals (and starts, with several robots)."""
    p = pairs(result)
    tr = result.trajectories
    sc = result.scenario
    c = sc.corridor
    ax.add_patch(
        Rectangle((c.xmin, c.ymin), c.xmax - c.xmin, c.ymax - c.ymin, fill=False, lw=1.5, ec="0.3")
    )
    centre = base_centres(tr.robot[k])  # (T, M, 2)
    human = np.asarray(tr.human[k], np.float64)  # (T, H, 2)
    every = max(1, int(round(FOOTPRINT_PERIOD / sc.simulation.dt)))
    idx = np.arange(0, centre.shape[0], every)
    M, H = p.shapes.robots, p.shapes.people
    for i in range(M):
        _footprints(ax, centre[:, i], C.BASE_RADIUS, idx, robot_color(i))
    for j, person in enumerate(sc.people):
        _footprints(ax, human[:, j], person.radius, idx, person_color(j))
    for i in range(M):
        name = "HSR (base centre)" if M == 1 else f"robot {i}"
        ax.plot(
            centre[:, i, 0],
            centre[:, i, 1],
            color=robot_color(i),
            lw=1.2,
            label=name,
            gid=f"robot_{i}",
        )
    for j in range(H):
        name = "human" if H == 1 else f"person {j}"
        ax.plot(
            human[:, j, 0],
            human[:, j, 1],
            color=person_color(j),
            lw=1.2,
            label=name,
            gid=f"person_{j}",
        )
    for i, member in enumerate(sc.fleet):
        goal, colour = member.goal, _GOAL_COLOR if M == 1 else robot_color(i)
        ax.plot(
            *goal.position,
            marker="*",
            ms=12,
            color=colour,
            ls="none",
            label="goal" if M == 1 else ("goals" if i == 0 else None),
            gid=f"robot_{i}/goal",
        )
        ax.add_patch(Circle(goal.position, goal.tolerance, fill=False, ec=colour, ls="--"))
        if M > 1:
            ax.plot(
                *centre[0, i],
                marker="o",
                ms=6,
                mfc="white",
                mec=robot_color(i),
                ls="none",
                label="starts" if i == 0 else None,
                gid=f"robot_{i}/start",
            )
    m = 0.6
    ax.set_xlim(c.xmin - m, c.xmax + m)
    ax.set_ylim(c.ymin - 1.5 * m, c.ymax + 1.5 * m)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    d = np.asarray(tr.distance[k], np.float64)  # (T, M, O)
    title = f"trial {int(tr.trial_index[k])}: min distance {float(d.min()):.3f} m"
    if not p.single:
        i, o = np.unravel_index(int(np.argmin(d.min(axis=0))), d.shape[1:])
        title += f" (robot {int(i)} - {p.obstacles[int(i)][int(o)].label})"
    ax.set_title(title, fontsize=9)
    if legend:
        ax.legend(loc="upper right", fontsize=7, ncol=1 if M + H <= 3 else 2)


def paths_figure(result: MonteCarloResult, k: int | None = None) -> Figure:
    """The figure of :func:`plot_paths`."""
    k = worst_kept(result) if k is None else int(k)
    sc = result.scenario
    c = sc.corridor
    width = 10.0
    height = max(3.0, width * (c.ymax - c.ymin + 1.8) / (c.xmax - c.xmin + 1.2))
    fig = Figure(figsize=(width, height))
    ax = fig.add_subplot()
    _draw_paths(ax, result, k)
    which = f"the worst of {kept_text(result)}" if k == worst_kept(result) else kept_text(result, 1)
    fig.suptitle(
        f"{sc.name}: {result.controller} controller, {result.backend} backend, {which} "
        f"(circles every {FOOTPRINT_PERIOD} s)",
        fontsize=10,
    )
    fig.tight_layout()
    return fig


def plot_paths(result: MonteCarloResult, path: Path, k: int | None = None) -> Path:
    """``paths.png`` for kept trial ``k`` (default: the worst kept trial)."""
    return save(paths_figure(result, k), path)


def paths_grid_figure(result: MonteCarloResult, max_trials: int = GRID_PANELS) -> Figure:
    """The figure of :func:`plot_paths_grid`."""
    order = kept_worst_first(result)[:max_trials]
    n = len(order)
    cols = min(2, n)
    rows = int(np.ceil(n / cols))
    fig = Figure(figsize=(7 * cols, 2.8 * rows + 0.4))
    for j, k in enumerate(order):
        ax = fig.add_subplot(rows, cols, j + 1)
        _draw_paths(ax, result, int(k), legend=(j == 0))
    fig.suptitle(
        f"{result.scenario.name}, {result.controller} controller: {kept_text(result, n)}, "
        "worst first",
        fontsize=10,
    )
    fig.tight_layout()
    return fig


def plot_paths_grid(result: MonteCarloResult, path: Path, max_trials: int = GRID_PANELS) -> Path:
    """``paths_grid.png``: up to ``max_trials`` kept trials, worst first; the title says how
    many of the kept trials are shown."""
    return save(paths_grid_figure(result, max_trials), path)


def _barriers(ax: Any, t: np.ndarray, h: np.ndarray, names: list[str], p: Any, i: int) -> None:
    """Robot ``i``'s barriers ``h (T, nb)`` named ``names`` (gid ``robot_i/<name>``): every
    one, or beyond ``PAIR_LINES_MAX`` obstacles the minimum of the ``h_ff`` rows (gid
    ``robot_i/h_ff_min``) with its binding obstacle at its lowest value marked."""
    obstacles = p.obstacles[i]
    ff = [c for c, n in enumerate(names) if str(n).startswith("h_ff")]
    if len(ff) != len(obstacles):
        raise ValueError(
            f"result.trajectories.h_names[{i}] must name one h_ff barrier per obstacle "
            f"(O = {len(obstacles)}), got {names!r}"
        )
    colour = {} if p.single else {c: obstacle_color(obstacles[n]) for n, c in enumerate(ff)}
    if len(ff) > PAIR_LINES_MAX:
        sub = h[:, ff]
        low = int(np.argmin(sub.min(axis=1)))
        binding = obstacles[int(np.argmin(sub[low]))]
        ax.plot(
            t,
            sub.min(axis=1),
            lw=1.1,
            color="k",
            gid=f"robot_{i}/h_ff_min",
            label=f"min h_ff over {len(ff)} obstacles (binding: {binding.label} "
            f"at t = {t[low]:.2f} s)",
        )
        ax.plot([t[low]], [sub[low].min()], "o", ms=4, color=obstacle_color(binding))
    rest = [c for c in range(len(names)) if c not in ff]
    for n, c in enumerate(rest):  # walls and speed limit: greys, apart from the obstacles
        if not p.single:
            colour[c] = str(round(0.15 + 0.45 * n / max(1, len(rest) - 1), 2))
    for c, name in enumerate(names):
        if c in ff and len(ff) > PAIR_LINES_MAX:
            continue
        style = {} if p.single else {"color": colour[c], "ls": "-" if c in ff else ":"}
        lw = 0.8 if p.single or c in ff else 1.1
        ax.plot(t, h[:, c], lw=lw, label=name, gid=f"robot_{i}/{name}", **style)


def controls_figure(result: MonteCarloResult, k: int | None = None) -> Figure:
    """The figure of :func:`plot_controls`: one column per robot, rows ``a``, ``omega`` (applied
    vs nominal, infeasible QP steps marked) and the barrier values (symlog)."""
    k = worst_kept(result) if k is None else int(k)
    p = pairs(result)
    tr = result.trajectories
    M = p.shapes.robots
    fig = Figure(figsize=(8, 7) if M == 1 else (5.5 * M, 7.5))
    grid = fig.subplots(3, M, squeeze=False)
    names = ("a [m/s^2]", "omega [rad/s]")
    for i in range(M):
        axes = grid[:, i]
        u, u_nom = np.asarray(tr.u[k, :, i]), np.asarray(tr.u_nom[k, :, i])
        for j in range(2):
            axes[j].plot(tr.t, u_nom[:, j], color="0.5", lw=0.8, label="nominal (LQR)")
            axes[j].plot(
                tr.t,
                u[:, j],
                color="C0" if M == 1 else robot_color(i),
                lw=0.9,
                label="applied",
                gid=f"robot_{i}/u_{j}",
            )
            axes[j].set_ylabel(names[j])
        infeasible = np.asarray(tr.status[k, :, i]) == 1
        if infeasible.any():  # marked at the input applied there (the QP's fallback)
            for j, ax in enumerate(axes[:2]):
                ax.plot(
                    tr.t[infeasible],
                    u[infeasible, j],
                    "x",
                    color="red",
                    ms=4,
                    label="QP infeasible",
                )
        axes[0].legend(fontsize=7, loc="upper right")
        _barriers(axes[2], tr.t, np.asarray(tr.h[k, :, i]), list(tr.h_names[i]), p, i)
        axes[2].axhline(0.0, color="k", lw=0.6)
        axes[2].set_yscale("symlog", linthresh=0.1)
        axes[2].set_ylabel("barrier value")
        axes[2].set_xlabel("t [s]")
        axes[2].legend(fontsize=7, ncol=3, loc="upper right")
        if M > 1:
            axes[0].set_title(f"robot {i}", fontsize=10, color=robot_color(i))
    if M == 1:
        grid[0, 0].set_title(f"trial {int(tr.trial_index[k])}: controls and barriers", fontsize=10)
    else:
        fig.suptitle(f"trial {int(tr.trial_index[k])}: controls and barriers", fontsize=10)
    fig.tight_layout()
    return fig


def plot_controls(result: MonteCarloResult, path: Path, k: int | None = None) -> Path:
    """``controls.png``: inputs vs nominal and barrier values of kept trial ``k``."""
    return save(controls_figure(result, k), path)


def write_figures(result: MonteCarloResult, out_dir: str | Path) -> list[Path]:
    """Write every figure of the module docstring into ``out_dir``; returns their paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = [
        plot_paths(result, out / "paths.png"),
        plot_distance(result, out / "distance.png"),
        plot_min_distance_hist(result, out / "min_distance_hist.png"),
        plot_controls(result, out / "controls.png"),
    ]
    if len(result.trajectories) > 1:
        paths.append(plot_paths_grid(result, out / "paths_grid.png"))
    return paths


__all__ = [
    "controls_figure",
    "paths_figure",
    "paths_grid_figure",
    "plot_controls",
    "plot_distance",
    "plot_min_distance_hist",
    "plot_paths",
    "plot_paths_grid",
    "write_figures",
]
