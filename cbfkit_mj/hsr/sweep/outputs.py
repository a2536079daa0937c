"""Outputs of a sweep: the table (CSV, Markdown), the JSON report and the rate plots."""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from cbfkit_mj.hsr.sweep.grid import KIND_FIELD, _freeze

#: a :class:`cbfkit_mj.hsr.sweep.SweepResult` (not imported here: that module imports this one)
SweepResult = Any


def _cell_text(v: Any, short: bool = False) -> Any:
    """A value for a table cell: lists as ``[a, b]`` (floats to 4 digits if ``short``)."""
    if isinstance(v, list | tuple):
        return (
            "[" + ", ".join(_fmt(x) if short and isinstance(x, float) else str(x) for x in v) + "]"
        )
    return v


def _fmt(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        return f"{v:.4g}"
    return str(v)


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    """A GitHub Markdown table."""
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(_fmt(v) for v in row) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def _axis(values: Sequence[Any]) -> tuple[np.ndarray, list[str] | None]:
    """x positions of a field's values: the numbers themselves, or 0..n-1 with labels."""
    if all(isinstance(v, int | float) and not isinstance(v, bool) for v in values):
        return np.asarray(values, float), None
    return np.arange(len(values), dtype=float), [str(_cell_text(v)) for v in values]


def _mean_range(result: SweepResult, key: str, match: dict[str, Any]) -> tuple[float, float, float]:
    """Mean, min and max of row ``key`` over the cells whose fields equal ``match``."""
    vals = [
        r[key]
        for c, r in zip(result.cells, result.rows, strict=True)
        if all(repr(_freeze(c[f])) == repr(v) for f, v in match.items()) and r.get(key) is not None
    ]
    if not vals:
        return (math.nan,) * 3
    return float(np.mean(vals)), float(np.min(vals)), float(np.max(vals))


def plot_rates(result: SweepResult, out_dir: str | Path) -> list[Path]:
    """One PNG per swept field: collision rate and goal rate against its values (mean over the
    other fields' cells; bars span their min..max). With a ``controller.kind`` axis, every other
    field's plot has one pair of lines per kind (collision rate solid, goal rate dashed).
    Returns the paths written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    fields = result.grid.fields
    kinds = result.grid.values[fields.index(KIND_FIELD)] if KIND_FIELD in fields else (None,)
    paths = []
    for j, name in enumerate(fields):
        values = result.grid.values[j]
        x, labels = _axis(values)
        fig, ax = plt.subplots(figsize=(5.0, 3.4), dpi=110)
        groups = (None,) if name == KIND_FIELD else kinds
        for g, kind in enumerate(groups):
            for key, colour, label, style in (
                ("collision_rate", "tab:red", "collision rate", "-"),
                ("goal_reached_rate", "tab:green", "goal rate", "--"),
            ):
                if kind is not None:
                    colour, label = f"C{g}", f"{kind}: {label}"
                match = {} if kind is None else {KIND_FIELD: kind}
                stats = np.asarray([_mean_range(result, key, {**match, name: v}) for v in values])
                m = stats[:, 0]
                ax.errorbar(
                    x,
                    m,
                    yerr=[m - stats[:, 1], stats[:, 2] - m],
                    color=colour,
                    marker="o",
                    capsize=3,
                    label=label,
                    linestyle=style,
                )
        ax.set_xlabel(name)
        ax.set_ylabel("rate over trials")
        ax.set_ylim(-0.03, 1.03)
        if labels is not None:
            ax.set_xticks(x, labels)
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=7)
        ax.set_title(
            f"{result.scenario_name}: {result.controller}, {result.backend}, "
            f"{result.trials} trials/cell",
            fontsize=9,
        )
        fig.tight_layout()
        path = out / f"rates_{name.replace('.', '_')}.png"
        fig.savefig(path)
        plt.close(fig)
        paths.append(path)
    return paths


def write_outputs(result: SweepResult, out_dir: str | Path) -> dict[str, Any]:
    """Write ``sweep.csv``, ``sweep.md``, ``sweep.json`` and the rate plots into ``out_dir``.
    Returns the JSON report."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    header, rows = result.table()
    with open(out / "sweep.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        w.writerows(rows)
    title = (
        f"# Sweep of {result.scenario_name}\n\ncontroller {result.controller}, "
        f"{result.backend} backend, seed {result.seed}, {result.trials} trials per cell, "
        f"{len(rows)} cells, {result.engine} engine, {result.wall_s:.1f} s "
        f"({result.trials_per_s:.0f} trials/s)\n\n"
    )
    (out / "sweep.md").write_text(title + markdown_table(header, rows))
    figures = plot_rates(result, out)
    report = {
        "scenario": result.scenario_name,
        "backend": result.backend,
        "controller": result.controller,
        "seed": result.seed,
        "trials": result.trials,
        "engine": result.engine,
        "grid": result.grid.to_dict(),
        "cells": len(rows),
        "wall_s": result.wall_s,
        "trials_per_s": result.trials_per_s,
        "env_steps_per_s": result.env_steps_per_s,
        "rows": [
            {**{f: c[f] for f in result.grid.fields}, **r}
            for c, r in zip(result.cells, result.rows, strict=True)
        ],
        "figures": [p.name for p in figures],
    }
    (out / "sweep.json").write_text(json.dumps(report, indent=2) + "\n")
    return report


__all__ = ["markdown_table", "plot_rates", "write_outputs"]
