"""The distance figures of an HSR Monte Carlo run (see :mod:`cbfkit_mj.hsr.figures`):
``distance.png`` (true centre distances over time) and ``min_distance_hist.png`` (the
per-trial minimum distance).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

from cbfkit_mj.hsr.agent_metrics import agent_summary
from cbfkit_mj.hsr.agent_views import obstacle_color, pair_label
from cbfkit_mj.hsr.figures_common import (
    PAIR_LINES_MAX,
    Pairs,
    draw_reference_lines,
    kept_text,
    pairs,
    reference_lines,
    save,
    worst_kept,
    zoom_band,
)
from cbfkit_mj.hsr.results import MonteCarloResult
from cbfkit_mj.hsr.totals import wilson_interval

#: colours of the per-kind minima a robot with many obstacles gets instead of one curve each
_MIN_COLORS = {"person": (0.9, 0.4, 0.1), "robot": (0.0, 0.55, 0.45)}


def _below_r(result: MonteCarloResult) -> np.ndarray:
    """``(B,)`` bool: the trials whose true centre distance went below ``R``."""
    m = result.metrics
    if "safe_set_violation" in m:
        return np.asarray(m["safe_set_violation"], bool)
    return result.min_distance < result.scenario.safe_distance


def plot_distance(result: MonteCarloResult, path: Path) -> Path:
    """``distance.png`` (:func:`distance_figure`)."""
    return save(distance_figure(result), path)


def _worst_curves(ax: Any, t: np.ndarray, d: np.ndarray, p: Pairs, i: int, trial: int) -> None:
    """Robot ``i``'s distances ``d (T, O)`` [m] in the worst kept trial: one curve per obstacle
    (up to :data:`PAIR_LINES_MAX`), else the minimum over the people, over the robots and the
    worst pair (smallest ``d - R``) highlighted. Curves carry the gid ``robot_i/<what>``."""
    obstacles = p.obstacles[i]
    if p.single:
        ax.plot(
            t,
            d[:, 0],
            lw=1.6,
            color="C0",
            label=f"trial {trial} (worst kept)",
            gid=f"robot_{i}/{obstacles[0].entity}",
        )
        return
    if len(obstacles) <= PAIR_LINES_MAX:
        for c, o in enumerate(obstacles):
            ax.plot(
                t,
                d[:, c],
                lw=1.4,
                color=obstacle_color(o),
                label=f"{o.label} (R = {p.safe[i, c]:.3f} m)",
                gid=f"robot_{i}/{o.entity}",
            )
        return
    for kind, name in (("person", "people"), ("robot", "robots")):
        cols = [c for c, o in enumerate(obstacles) if o.kind == kind]
        if cols:
            ax.plot(
                t,
                d[:, cols].min(axis=1),
                lw=1.3,
                color=_MIN_COLORS[kind],
                label=f"min over {name}",
                gid=f"robot_{i}/min_{name}",
            )
    gap = (d - p.safe[i][None, :]).min(axis=0)
    c = int(np.argmin(gap))
    ax.plot(
        t,
        d[:, c],
        lw=2.2,
        color="k",
        alpha=0.8,
        gid=f"robot_{i}/worst",
        label=f"worst pair: {pair_label(i, obstacles[c])} (min d - R = {gap[c]:.3f} m)",
    )


def _pair_lines(ax: Any, p: Pairs, i: int, label: bool) -> None:
    """Robot ``i``'s safe distances as dashed lines, each in its obstacle's colour (gid
    ``robot_i/R/<obstacle>``; beyond ``PAIR_LINES_MAX`` obstacles the distinct values,
    labelled), and its distinct contact distances as dotted red lines."""
    obstacles = p.obstacles[i]
    if len(obstacles) <= PAIR_LINES_MAX:
        for c, o in enumerate(obstacles):
            ax.axhline(
                p.safe[i, c],
                color=obstacle_color(o),
                ls="--",
                lw=1.0,
                gid=f"robot_{i}/R/{o.entity}",
            )
    else:
        lines = reference_lines(obstacles, p.safe[i], p.contact[i])
        safe = [(v, lab, st) for v, lab, st in lines if lab.startswith("safe")]
        for v, lab, style in safe:
            ax.axhline(v, lw=1.0, label=lab if label else None, **style)
    for n, v in enumerate(sorted(set(np.round(p.contact[i], 9)))):
        ax.axhline(
            v,
            color="red",
            ls=":",
            lw=0.9,
            label="contact (sum of radii)" if label and not n else None,
        )


def distance_figure(result: MonteCarloResult) -> Figure:
    """Centre distances over time, per robot two panels: the whole range, and zoomed on the
    band around its safe distances (:func:`~cbfkit_mj.hsr.figures_common.zoom_band`) with the
    region below the smallest ``R`` shaded and the steps below a pair's ``R`` marked.

    The worst kept trial is drawn in colour: with one robot and one person (``M = H = 1``)
    its distance to the person; otherwise one curve per obstacle of the robot (up to
    :data:`~cbfkit_mj.hsr.figures_common.PAIR_LINES_MAX` obstacles; beyond that the minimum
    over the people, over the other robots and the worst pair), with every pair's safe
    distance as a dashed line. The other kept trials are thin grey curves (their distance to
    the closest obstacle). Curves are tagged with the gid ``robot_i/person_j`` (or
    ``robot_j``, ``min_people``, ``min_robots``, ``worst``; grey ones ``robot_i/trial_N``)."""
    p = pairs(result)
    tr = result.trajectories
    sc = result.scenario
    M = p.shapes.robots
    d_all = np.asarray(tr.distance, np.float64)  # (K, T, M, O)
    fig = Figure(figsize=(8, 6.5) if p.single else (10, 4.4 * M + 0.6))
    axes = fig.subplots(
        2 * M, 1, sharex=True, squeeze=False, gridspec_kw={"height_ratios": [1, 1.4] * M}
    )[:, 0]
    worst = worst_kept(result)
    others = [k for k in range(len(tr)) if k != worst]
    trial = int(tr.trial_index[worst])
    n_below = int((d_all < p.safe[None, None]).any(axis=(1, 2, 3)).sum())
    for i in range(M):
        full, zoom = axes[2 * i], axes[2 * i + 1]
        safe, contact = p.safe[i], p.contact[i]
        lines = reference_lines(p.obstacles[i], safe, contact)
        closest = d_all[:, :, i, :].min(axis=2)  # (K, T)
        for ax in (full, zoom):
            for k in others:
                what = "" if p.single else " (closest obstacle)"
                ax.plot(
                    tr.t,
                    closest[k],
                    lw=0.7,
                    alpha=0.5,
                    color="0.5",
                    label=f"the other {len(others)} kept{what}" if k == others[0] else None,
                    gid=f"robot_{i}/trial_{int(tr.trial_index[k])}",
                )
            _worst_curves(ax, tr.t, d_all[worst, :, i, :], p, i, trial)
        if p.single:
            draw_reference_lines(full, lines, text=False)
        else:
            _pair_lines(full, p, i, label=True)
            _pair_lines(zoom, p, i, label=False)
        full.set_ylim(0, max(3.0, float(safe.max()) * 2))
        full.set_ylabel("distance [m]" if p.single else f"robot {i}: distance [m]")
        full.legend(fontsize=7, loc="upper right", ncol=1 if p.single else 2)
        lo, hi = zoom_band(sc, safe, contact)
        zoom.axhspan(lo, float(safe.min()), color="red", alpha=0.07, lw=0)
        below = d_all[:, :, i, :] < safe[None, None, :]
        if below.any():
            zoom.plot(
                np.broadcast_to(tr.t[None, :, None], below.shape)[below],
                d_all[:, :, i, :][below],
                ".",
                color="red",
                ms=2,
                label="below R",
            )
        if p.single:
            draw_reference_lines(zoom, lines)
            zoom.legend(fontsize=7, loc="upper left")
        elif below.any():
            zoom.legend(handles=zoom.get_lines()[-1:], fontsize=7, loc="upper left")
        zoom.set_ylim(lo, hi)
        zoom.set_ylabel("distance [m] (band around R)")
    axes[-1].set_xlabel("t [s]")
    if p.single:
        title = (
            f"{result.controller} controller: distance between HSR and human "
            f"({kept_text(result)}; {n_below} of them below R)"
        )
        axes[0].set_title(title, fontsize=10)
    else:
        fig.suptitle(
            f"{result.controller} controller: distance of every robot to its obstacles, trial "
            f"{trial} (worst kept) in colour\nover the closest obstacle of the other "
            f"{len(others)} ({kept_text(result)}; {n_below} of them below a pair's R)",
            fontsize=10,
        )
    fig.tight_layout()
    return fig


def _worst_pair_text(result: MonteCarloResult, p: Pairs) -> str:
    """``"; worst pair robot 0 - person 2 (3 trials below R, min 0.41 m)"`` from the run's
    per-pair metrics (``result.agents``), ``""`` without them or with one pair."""
    agents = getattr(result, "agents", None)
    if agents is None or (p.shapes.robots == 1 and p.shapes.obstacles == 1):
        return ""
    s = agent_summary(agents, list(p.safe[0]), p.shapes.people, wilson_interval)
    worst = next(q for q in s["pairs"] if q["pair"] == s["worst_pair"])
    return (
        f"; worst pair {worst['pair']} ({worst['safe_set_violations']} trials below R, "
        f"min {worst['min_distance']:.3f} m)"
    )


def plot_min_distance_hist(result: MonteCarloResult, path: Path) -> Path:
    """``min_distance_hist.png`` (:func:`min_distance_hist_figure`)."""
    return save(min_distance_hist_figure(result), path)


def min_distance_hist_figure(result: MonteCarloResult) -> Figure:
    """Histogram of the per-trial minimum distance (closest robot-person pair) [m], the whole
    range (left) and the band around the people's safe distances (right, 5 mm bins; the
    trials outside the band are counted in its title); the title counts the collisions and
    the trials below ``R`` with its 95 % Wilson interval and, with several pairs and the
    run's per-pair metrics, names the worst pair."""
    p = pairs(result)
    sc = result.scenario
    H = p.shapes.people
    people = p.obstacles[0][:H]
    lines = reference_lines(people, p.safe[0, :H], p.contact[0, :H])
    md = np.asarray(result.min_distance, np.float64)
    fig = Figure(figsize=(11, 4))
    full, zoom = fig.subplots(1, 2, gridspec_kw={"width_ratios": [1, 1.3]})
    bins = max(10, min(60, int(np.sqrt(md.size)) * 2))
    full.hist(md, bins=bins, color="C0", alpha=0.8)
    draw_reference_lines(full, lines, vertical=True, text=False)
    full.set_xlabel("minimum centre distance [m]")
    full.set_ylabel("trials")
    full.yaxis.set_major_locator(MaxNLocator(integer=True))
    full.legend(fontsize=7)
    lo, hi = zoom_band(sc, p.safe[0, :H], p.contact[0, :H])
    r = float(p.safe[0, :H].min())
    edges = np.arange(lo, hi + 0.0025, 0.005)
    inside = (md >= lo) & (md <= hi)
    zoom.axvspan(lo, r, color="red", alpha=0.07, lw=0)
    zoom.hist(md[inside], bins=edges, color="C0", alpha=0.8)
    draw_reference_lines(zoom, lines, vertical=True)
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
        f"(rate {n_below / md.size:.3g}, 95 % CI [{rlo:.3g}, {rhi:.3g}])"
        + _worst_pair_text(result, p),
        fontsize=10,
    )
    fig.tight_layout()
    return fig


__all__ = [
    "distance_figure",
    "min_distance_hist_figure",
    "plot_distance",
    "plot_min_distance_hist",
]
