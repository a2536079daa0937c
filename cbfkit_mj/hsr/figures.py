"""PNG figures of an HSR Monte Carlo run, after the paper's (Figs. "experiment paths" and
"distance between HSR and human").

- ``paths.png``: xy paths of robot (base centre) and human for one trial (the worst kept trial by
  default) in the corridor, with their footprint circles every 0.25 s, fading from light (start)
  to dark (end), the goal and the walls.
- ``paths_grid.png``: the same, small, for the kept trials, worst first (at most 6 panels; the
  title says how many of the kept trials it shows).
- ``distance.png``: centre distance over time for every kept trial, with the contact distance
  (sum of radii) and the CBF's safe distance ``R`` as labelled lines: the whole range, and
  zoomed on the band around ``R`` (:func:`zoom_band`) so that dips below ``R`` show.
- ``min_distance_hist.png``: histogram of each trial's minimum distance, whole and zoomed on the
  same band, with the count of trials below ``R`` and its 95 % Wilson interval.
- ``controls.png``: ``a`` and ``omega`` of the CBF-QP against the nominal, and the barrier values,
  for the same trial as ``paths.png``.

Every figure shows the Monte Carlo result's kept trials (``result.trajectories``: the trials
:func:`cbfkit_mj.hsr.totals.select_kept` keeps, the same ones a Rerun recording of the result
holds), ranked by the batch's ``min_distance``, and states their count. Figures are drawn on
``matplotlib.figure.Figure`` objects with the Agg canvas (no pyplot state, no display needed).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import PatchCollection
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Rectangle
from matplotlib.ticker import MaxNLocator

from cbfkit_mj.hsr import constants as C
from cbfkit_mj.hsr.results import MonteCarloResult
from cbfkit_mj.hsr.totals import wilson_interval, worst_first

FOOTPRINT_PERIOD = 0.25  # s between footprint circles (the paper's figure)
#: the zoomed distance panels show ``R - ZOOM_BELOW`` to ``R + ZOOM_ABOVE`` [m]
ZOOM_BELOW = 0.15
ZOOM_ABOVE = 0.3
#: panels of ``paths_grid.png`` at most
GRID_PANELS = 6


def _centre(robot: np.ndarray) -> np.ndarray:
    th = robot[..., 3]
    return robot[..., :2] + C.BASE_OFFSET * np.stack([np.cos(th), np.sin(th)], axis=-1)


def _save(fig: Figure, path: Path) -> Path:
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


def _draw_paths(ax, result: MonteCarloResult, k: int, legend: bool = True) -> None:
    tr = result.trajectories
    sc = result.scenario
    c = sc.corridor
    ax.add_patch(
        Rectangle((c.xmin, c.ymin), c.xmax - c.xmin, c.ymax - c.ymin, fill=False, lw=1.5, ec="0.3")
    )
    centre = _centre(tr.robot[k])
    human = tr.human[k]
    dt = sc.simulation.dt
    every = max(1, int(round(FOOTPRINT_PERIOD / dt)))
    idx = np.arange(0, centre.shape[0], every)
    shade = np.linspace(0.15, 0.9, idx.size)
    robots = PatchCollection(
        [Circle(tuple(centre[i]), C.BASE_RADIUS) for i in idx],
        facecolor="none",
        edgecolor=[(0.1, 0.3, 0.9, a) for a in shade],
        lw=0.6,
    )
    humans = PatchCollection(
        [Circle(tuple(human[i]), sc.human.radius) for i in idx],
        facecolor="none",
        edgecolor=[(0.9, 0.4, 0.1, a) for a in shade],
        lw=0.6,
    )
    ax.add_collection(robots)
    ax.add_collection(humans)
    ax.plot(centre[:, 0], centre[:, 1], color=(0.1, 0.3, 0.9), lw=1.2, label="HSR (base centre)")
    ax.plot(human[:, 0], human[:, 1], color=(0.9, 0.4, 0.1), lw=1.2, label="human")
    ax.plot(*sc.goal.position, marker="*", ms=12, color="green", ls="none", label="goal")
    ax.add_patch(Circle(sc.goal.position, sc.goal.tolerance, fill=False, ec="green", ls="--"))
    m = 0.6
    ax.set_xlim(c.xmin - m, c.xmax + m)
    ax.set_ylim(c.ymin - 1.5 * m, c.ymax + 1.5 * m)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    trial = int(tr.trial_index[k])
    md = float(tr.distance[k].min())
    ax.set_title(f"trial {trial}: min distance {md:.3f} m", fontsize=9)
    if legend:
        ax.legend(loc="upper right", fontsize=7)


def plot_paths(result: MonteCarloResult, path: Path, k: int | None = None) -> Path:
    """``paths.png`` for kept trial ``k`` (default: the worst kept trial)."""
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
    return _save(fig, path)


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
    return _save(paths_grid_figure(result, max_trials), path)


def zoom_band(scenario) -> tuple[float, float]:
    """The distance band [m] the zoomed panels show: ``R - ZOOM_BELOW`` to ``R + ZOOM_ABOVE``
    (``R`` the safe distance; the contact distance lies inside it)."""
    r = scenario.safe_distance
    lo = min(r - ZOOM_BELOW, scenario.collision_distance - 0.05)
    return lo, r + ZOOM_ABOVE


def _distance_lines(ax, scenario, vertical: bool = False, text: bool = True) -> None:
    """The safe distance ``R`` and the contact distance as labelled lines (horizontal, or
    vertical for a histogram's x axis)."""
    for value, name, style in (
        (scenario.safe_distance, "safe distance R", dict(color="orange", ls="--")),
        (scenario.collision_distance, "contact", dict(color="red", ls="-")),
    ):
        label = f"{name} = {value:.3f} m"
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


def _below_r(result: MonteCarloResult) -> np.ndarray:
    """``(B,)`` bool: the trials whose true centre distance went below ``R``."""
    m = result.metrics
    if "safe_set_violation" in m:
        return np.asarray(m["safe_set_violation"], bool)
    return result.min_distance < result.scenario.safe_distance


def plot_distance(result: MonteCarloResult, path: Path) -> Path:
    """``distance.png``: centre distance over time of the kept trials, the whole range above
    and, below, zoomed on the band around ``R`` (:func:`zoom_band`) with the region below
    ``R`` shaded and the steps below it marked."""
    return _save(distance_figure(result), path)


def distance_figure(result: MonteCarloResult) -> Figure:
    """The figure of :func:`plot_distance`."""
    tr = result.trajectories
    sc = result.scenario
    r = sc.safe_distance
    fig = Figure(figsize=(8, 6.5))
    full, zoom = fig.subplots(2, 1, sharex=True, gridspec_kw={"height_ratios": [1, 1.4]})
    worst = worst_kept(result)
    others = [k for k in range(len(tr)) if k != worst]
    for ax in (full, zoom):
        for k in [*others, worst]:
            bold = k == worst
            if bold:
                label = f"trial {int(tr.trial_index[k])} (worst kept)"
            else:
                label = f"the other {len(others)} kept" if k == others[0] else None
            ax.plot(
                tr.t,
                tr.distance[k],
                lw=1.6 if bold else 0.7,
                alpha=1.0 if bold else 0.5,
                color="C0" if bold else "0.5",
                label=label,
            )
    _distance_lines(full, sc, text=False)
    full.set_ylim(0, max(3.0, r * 2))
    full.set_ylabel("distance [m]")
    full.legend(fontsize=7, loc="upper right")
    lo, hi = zoom_band(sc)
    zoom.axhspan(lo, r, color="red", alpha=0.07, lw=0)
    below = tr.distance < r
    if below.any():
        zoom.plot(
            np.broadcast_to(tr.t, tr.distance.shape)[below],
            tr.distance[below],
            ".",
            color="red",
            ms=2,
            label="below R",
        )
    _distance_lines(zoom, sc)
    zoom.set_ylim(lo, hi)
    zoom.set_xlabel("t [s]")
    zoom.set_ylabel("distance [m] (band around R)")
    zoom.legend(fontsize=7, loc="upper left")
    n_below = int(below.any(axis=1).sum())
    full.set_title(
        f"{result.controller} controller: distance between HSR and human "
        f"({kept_text(result)}; {n_below} of them below R)",
        fontsize=10,
    )
    fig.tight_layout()
    return fig


def plot_min_distance_hist(result: MonteCarloResult, path: Path) -> Path:
    """``min_distance_hist.png``: histogram of the per-trial minimum distance, the whole range
    (left) and the band around ``R`` (right, :func:`zoom_band`, 5 mm bins; the trials outside
    the band are counted in its title)."""
    sc = result.scenario
    md = np.asarray(result.min_distance, np.float64)
    fig = Figure(figsize=(11, 4))
    full, zoom = fig.subplots(1, 2, gridspec_kw={"width_ratios": [1, 1.3]})
    bins = max(10, min(60, int(np.sqrt(md.size)) * 2))
    full.hist(md, bins=bins, color="C0", alpha=0.8)
    _distance_lines(full, sc, vertical=True, text=False)
    full.set_xlabel("minimum centre distance [m]")
    full.set_ylabel("trials")
    full.yaxis.set_major_locator(MaxNLocator(integer=True))
    full.legend(fontsize=7)
    lo, hi = zoom_band(sc)
    r = sc.safe_distance
    edges = np.arange(lo, hi + 0.0025, 0.005)
    inside = (md >= lo) & (md <= hi)
    zoom.axvspan(lo, r, color="red", alpha=0.07, lw=0)
    zoom.hist(md[inside], bins=edges, color="C0", alpha=0.8)
    _distance_lines(zoom, sc, vertical=True)
    zoom.set_xlim(lo, hi)
    zoom.yaxis.set_major_locator(MaxNLocator(integer=True))
    zoom.set_xlabel("minimum centre distance [m] (band around R)")
    zoom.set_title(
        f"{int((md < lo).sum())} trials below, {int((md > hi).sum())} above the band", fontsize=8
    )
    n_col = int(result.collision.sum())
    n_below = int(_below_r(result).sum())
    rlo, rhi = wilson_interval(n_below, md.size)
    fig.suptitle(
        f"minimum distance over {md.size} trials ({result.controller}): "
        f"{n_col} collisions, {n_below} below R "
        f"(rate {n_below / md.size:.3g}, 95 % CI [{rlo:.3g}, {rhi:.3g}])",
        fontsize=10,
    )
    fig.tight_layout()
    return _save(fig, path)


def plot_controls(result: MonteCarloResult, path: Path, k: int | None = None) -> Path:
    """``controls.png``: inputs vs nominal and barrier values of kept trial ``k``."""
    k = worst_kept(result) if k is None else int(k)
    tr = result.trajectories
    fig = Figure(figsize=(8, 7))
    axes = [fig.add_subplot(3, 1, i + 1) for i in range(3)]
    names = ("a [m/s^2]", "omega [rad/s]")
    for j in range(2):
        axes[j].plot(tr.t, tr.u_nom[k, :, j], color="0.5", lw=0.8, label="nominal (LQR)")
        axes[j].plot(tr.t, tr.u[k, :, j], color="C0", lw=0.9, label="applied")
        axes[j].set_ylabel(names[j])
    infeasible = tr.status[k] == 1
    if infeasible.any():  # marked at the input applied there (the QP's fallback)
        for j, ax in enumerate(axes[:2]):
            ax.plot(
                tr.t[infeasible],
                tr.u[k, infeasible, j],
                "x",
                color="red",
                ms=4,
                label="QP infeasible",
            )
    axes[0].legend(fontsize=7, loc="upper right")
    for j, name in enumerate(tr.h_names):
        axes[2].plot(tr.t, tr.h[k, :, j], lw=0.8, label=name)
    axes[2].axhline(0.0, color="k", lw=0.6)
    axes[2].set_yscale("symlog", linthresh=0.1)
    axes[2].set_ylabel("barrier value")
    axes[2].set_xlabel("t [s]")
    axes[2].legend(fontsize=7, ncol=3, loc="upper right")
    axes[0].set_title(f"trial {int(tr.trial_index[k])}: controls and barriers", fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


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
    "FOOTPRINT_PERIOD",
    "GRID_PANELS",
    "ZOOM_ABOVE",
    "ZOOM_BELOW",
    "distance_figure",
    "kept_min_distance",
    "kept_text",
    "kept_worst_first",
    "paths_grid_figure",
    "plot_controls",
    "plot_distance",
    "plot_min_distance_hist",
    "plot_paths",
    "plot_paths_grid",
    "worst_kept",
    "write_figures",
    "zoom_band",
]
