"""The human-speed study: which human speeds each controller kind is safe against.

Runs the sweep grid ``cbfkit_mj/data/scenarios/human_speed.toml`` (the careless human at fixed
speeds 0.2 to 1.6 m/s, against the controller kinds ``cbf``, ``robust_cbf``, ``risk_cbf`` and
``nominal``) on the shipped scenario through the public sweep API
(:func:`cbfkit_mj.hsr.sweep.run_sweep`): every cell runs trials ``0 .. N-1`` of one seed, so the
cells differ only in the speed and the kind.

Per cell it keeps the collision rate (with its 95 % Wilson interval), the collisions while the
robot was moving (``|v| > 0.02 m/s``: the robot's fault, as opposed to a stopped robot being
walked into), the safe-set violation rate (the true centre distance below the CBF's safe
distance ``R`` at some step, with its interval), the goal rate and the mean time to goal.

Writes ``benchmarks/results/human_speed.json`` (settings, machine and its load before and
after, every row, the verdicts), ``docs/human_speed.md`` (table, figure, one sentence per kind
on the speeds it is safe against, derived from the numbers) and ``docs/human_speed.png``
(the five figures against the human speed, one line per kind).

Run: ``python benchmarks/human_speed.py`` (``--trials 256 --seed 0 --backend mujoco``; 32 cells
of 40 s trials, about 33 million control steps: tens of minutes on 2 idle CPU cores). A smoke
run (numbers meaningless: the human has not arrived within 2 s): ``--trials 8 --duration 2
--results /tmp/hs.json --doc /tmp/hs.md --figure /tmp/hs.png``. ``--replot`` rebuilds the page,
figure and verdicts from an existing results file without simulating.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
GRID = ROOT / "cbfkit_mj" / "data" / "scenarios" / "human_speed.toml"
RESULTS = ROOT / "benchmarks" / "results" / "human_speed.json"
DOC = ROOT / "docs" / "human_speed.md"
FIGURE = ROOT / "docs" / "human_speed.png"
SPEED_FIELD = "human.speed"
KIND_FIELD = "controller.kind"

#: the figures of a row plotted and tabulated: (row key, label, kind of value)
FIGURES = (
    ("collision_rate", "collision rate", "rate"),
    ("collisions_robot_moving_rate", "collision rate, robot moving", "rate"),
    ("safe_set_violation_rate", "safe-set violation rate", "rate"),
    ("goal_reached_rate", "goal rate", "rate"),
    ("time_to_goal_mean", "time to goal [s]", "seconds"),
)


def _shown(path: Path) -> str:
    """``path`` relative to the repository (or the current directory) for the reports."""
    p = path.resolve()
    for base in (ROOT, Path.cwd().resolve()):
        try:
            return p.relative_to(base).as_posix()
        except ValueError:
            continue
    return p.name


def _speed(value: Any) -> float:
    """A grid value of ``human.speed`` (``[v, v]`` or ``v``) as the speed [m/s]."""
    if isinstance(value, list | tuple):
        lo, hi = (float(v) for v in value)
        if lo != hi:
            raise ValueError(
                f"{SPEED_FIELD} must be fixed speeds [v, v] in this study, got {list(value)!r}"
            )
        return lo
    return float(value)


def study_rows(result: Any) -> list[dict[str, Any]]:
    """One plain row per cell of a :class:`cbfkit_mj.hsr.sweep.SweepResult`: ``kind``,
    ``human_speed`` [m/s] and the sweep row's figures, with ``collisions_robot_moving_rate``
    (``collisions_robot_moving / trials``) and its Wilson interval added."""
    from cbfkit_mj.hsr.totals import wilson_interval

    rows = []
    for cell, row in zip(result.cells, result.rows, strict=True):
        kind = str(row["controller"])
        v = _speed(cell[SPEED_FIELD])
        n = int(row["trials"])
        moving = row.get("collisions_robot_moving")
        out = {"name": f"{kind} at {v:g} m/s", "kind": kind, "human_speed": v, **row}
        out["collisions_robot_moving_rate"] = None if moving is None else moving / n
        out["collisions_robot_moving_rate_ci95"] = (
            None if moving is None else list(wilson_interval(int(moving), n))
        )
        if (
            row.get("safe_set_violation_rate_ci95") is None
            and row.get("safe_set_violations") is not None
        ):
            out["safe_set_violation_rate_ci95"] = list(
                wilson_interval(int(row["safe_set_violations"]), n)
            )
        rows.append(out)
    return rows


def _by_kind(rows: list[dict[str, Any]]) -> dict[str, list[dict[str, Any]]]:
    kinds: dict[str, list[dict[str, Any]]] = {}
    for r in rows:
        kinds.setdefault(r["kind"], []).append(r)
    return {k: sorted(v, key=lambda r: r["human_speed"]) for k, v in kinds.items()}


def speed_ranges(speeds: list[float], grid: list[float]) -> str:
    """``speeds`` (a subset of the sorted ``grid``) as runs of neighbouring grid values:
    ``"0.2-0.6, 1.2 m/s"``."""
    if not speeds:
        return "none"
    index = sorted(grid.index(v) for v in speeds)
    runs: list[list[int]] = [[index[0]]]
    for i in index[1:]:
        if i == runs[-1][-1] + 1:
            runs[-1].append(i)
        else:
            runs.append([i])
    parts = [f"{grid[r[0]]:g}" if len(r) == 1 else f"{grid[r[0]]:g}-{grid[r[-1]]:g}" for r in runs]
    return ", ".join(parts) + " m/s"


def _pct(x: float) -> str:
    return f"{100 * x:.3g} %"


def verdicts(rows: list[dict[str, Any]]) -> dict[str, str]:
    """One sentence per kind: the human speeds it is safe against (no collision in any trial),
    those it is not (with the collision rates), at which of those every collision came with the
    robot stopped, and where it kept out of the safe set. Derived from ``rows`` alone."""
    out = {}
    for kind, rs in _by_kind(rows).items():
        grid = [r["human_speed"] for r in rs]
        n = rs[0]["trials"]
        safe = [r for r in rs if r["collisions"] == 0]
        unsafe = [r for r in rs if r["collisions"] > 0]
        if not unsafe:
            bound = max(r["collision_rate_hi"] for r in rs)
            text = (
                f"`{kind}` is safe against every human speed tested "
                f"({speed_ranges(grid, grid)}): no collision in any of the {n} trials at "
                f"any speed (95 % upper bound {_pct(bound)} per speed)."
            )
        else:
            rates = [r["collision_rate"] for r in unsafe]
            span = (
                _pct(rates[0])
                if min(rates) == max(rates)
                else f"{_pct(min(rates))} to {_pct(max(rates))}"
            )
            where = speed_ranges([r["human_speed"] for r in unsafe], grid)
            if safe:
                text = (
                    f"`{kind}` is safe against human speeds "
                    f"{speed_ranges([r['human_speed'] for r in safe], grid)} (no collision "
                    f"in {n} trials at each) and not against {where} (collision rate "
                    f"{span} of {n} trials)."
                )
            else:
                text = (
                    f"`{kind}` is safe against none of the human speeds tested: it collided "
                    f"at {where} (collision rate {span} of {n} trials)."
                )
            if all(r.get("collisions_robot_moving") is not None for r in unsafe):
                stopped = [r["human_speed"] for r in unsafe if r["collisions_robot_moving"] == 0]
                moving = [r["human_speed"] for r in unsafe if r["collisions_robot_moving"] > 0]
                if not moving:
                    text += (
                        " In every collision the robot was standing still (the human "
                        "walked into it)."
                    )
                elif stopped:
                    text += (
                        f" At {speed_ranges(stopped, grid)} every collision came with the "
                        f"robot standing still; at {speed_ranges(moving, grid)} the robot "
                        f"was moving in some."
                    )
                else:
                    text += " At every one of them the robot was moving in some collision."
        if all(r.get("safe_set_violations") is not None for r in rs):
            kept = [r["human_speed"] for r in rs if r["safe_set_violations"] == 0]
            if len(kept) == len(rs):
                text += " It kept the safe distance R in every trial."
            elif kept:
                text += (
                    f" It kept the safe distance R in every trial at {speed_ranges(kept, grid)}."
                )
            else:
                text += " At every speed some trial came closer than the safe distance R."
        out[kind] = text
    return out


def _num(v: Any, kind: str) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    if kind == "rate":
        return f"{v:.3f}"
    if kind == "seconds":
        return f"{v:.2f}"
    return str(v)


def _ci(r: dict[str, Any], key: str) -> str:
    lo_hi = r.get(f"{key}_ci95")
    if lo_hi is None and f"{key}_lo" in r:
        lo_hi = [r[f"{key}_lo"], r[f"{key}_hi"]]
    if r.get(key) is None:
        return "-"
    if lo_hi is None:
        return f"{r[key]:.3f}"
    return f"{r[key]:.3f} [{lo_hi[0]:.3f}, {lo_hi[1]:.3f}]"


def markdown_table(rows: list[dict[str, Any]]) -> str:
    header = [
        "kind",
        "human speed [m/s]",
        "collision rate [95 % CI]",
        "collisions, robot moving",
        "safe-set violation rate [95 % CI]",
        "goal rate",
        "time to goal [s]",
    ]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for kind, rs in _by_kind(rows).items():
        for r in rs:
            moving = r.get("collisions_robot_moving")
            lines.append(
                "| "
                + " | ".join(
                    [
                        f"`{kind}`",
                        f"{r['human_speed']:g}",
                        _ci(r, "collision_rate"),
                        "-" if moving is None else f"{moving} of {r['trials']}",
                        _ci(r, "safe_set_violation_rate"),
                        _num(r["goal_reached_rate"], "rate"),
                        _num(r["time_to_goal_mean"], "seconds"),
                    ]
                )
                + " |"
            )
    return "\n".join(lines) + "\n"


def plot(rows: list[dict[str, Any]], path: Path, title: str) -> None:
    """Five panels against the human speed (:data:`FIGURES`), one line per kind; the rates
    with their 95 % Wilson intervals as bars."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, axes = plt.subplots(2, 3, figsize=(12.0, 6.6), dpi=110)
    panels = axes.ravel()
    kinds = _by_kind(rows)
    speeds = sorted({r["human_speed"] for r in rows})
    gap = min((b - a for a, b in zip(speeds, speeds[1:], strict=False)), default=1.0)
    for ax, (key, label, kind) in zip(panels, FIGURES, strict=False):
        for c, (name, rs) in enumerate(kinds.items()):
            # kinds side by side around each speed, so equal values stay visible
            shift = (c - (len(kinds) - 1) / 2) * 0.06 * gap
            x = np.asarray([r["human_speed"] for r in rs]) + shift
            y = np.asarray([np.nan if r.get(key) is None else r[key] for r in rs], float)
            yerr = None
            if kind == "rate":
                ci = [
                    r.get(f"{key}_ci95")
                    or ([r[f"{key}_lo"], r[f"{key}_hi"]] if f"{key}_lo" in r else None)
                    for r in rs
                ]
                if all(b is not None for b in ci):
                    lo = np.asarray([b[0] for b in ci])
                    hi = np.asarray([b[1] for b in ci])
                    yerr = [np.maximum(y - lo, 0), np.maximum(hi - y, 0)]
            ax.errorbar(x, y, yerr=yerr, color=f"C{c}", marker="o", capsize=3, label=name)
        ax.set_xlabel("human speed [m/s]")
        ax.set_ylabel(label)
        if kind == "rate":
            ax.set_ylim(-0.03, 1.03)
        ax.grid(alpha=0.3)
    for ax in panels[len(FIGURES) :]:
        ax.axis("off")
    handles, labels = panels[0].get_legend_handles_labels()
    panels[-1].legend(handles, labels, loc="center", title="controller kind", fontsize=9)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def render_markdown(report: dict[str, Any], figure: str) -> str:
    s = report["settings"]
    m = report["machine"]
    lines = [
        "# Human speed: which humans each controller is safe against",
        "",
        "Generated by `python benchmarks/human_speed.py` (do not edit by hand; the numbers are "
        f"in `{report['results_file']}`).",
        "",
        f"The careless human of `{s['scenario_file']}` walks at one fixed speed per cell "
        f"(`{s['grid_file']}`), from below the robot's top speed ({s['robot_v_max']:g} m/s) to "
        f"a run, against every controller kind: {s['trials']} trials per cell (trials "
        f"0..{s['trials'] - 1} of seed {s['seed']}, the same in every cell), {s['backend']} "
        f"backend, {s['duration']:g} s trials at dt = {s['dt']:g} s, {len(report['rows'])} "
        f"cells in {report['wall_s']:.0f} s on {m['cpu_count']} CPUs (load "
        f"{m['loadavg_start'][0]:.1f} at start, {m['loadavg_end'][0]:.1f} at the end).",
        "",
        "- *collision*: base and human touched (centre distance below "
        f"{s['collision_distance']:.3f} m, or MuJoCo contact) at some step;",
        "- *robot moving*: a contact that began while the robot moved at more than 0.02 m/s "
        "(its speed at the step before the contact: the robot's fault, as opposed to a "
        "stopped robot being walked into and pushed);",
        "- *safe-set violation*: the true centre distance went below the CBF's safe distance "
        f"R = {s['safe_distance']:.3f} m at some step;",
        "- *time to goal*: the mean over the trials that reached the goal. Intervals are 95 % "
        "Wilson intervals.",
        "",
        "## Verdicts",
        "",
        "A kind is *safe against* a human speed when none of its trials at that speed collided.",
        "",
        *[f"- {v}" for v in report["verdicts"].values()],
        "",
        "## Figures",
        "",
        f"![collision rate, collisions while moving, safe-set violation rate, goal rate and "
        f"time to goal against the human speed, one line per kind]({figure})",
        "",
        "## Table",
        "",
        report["table_markdown"],
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--trials", type=int, default=256, help="trials per cell (default 256)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--backend", choices=("mujoco", "mjx", "unicycle"), default="mujoco")
    ap.add_argument(
        "--duration", type=float, default=None, help="trial duration [s] (default: the scenario's)"
    )
    ap.add_argument(
        "--scenario",
        type=Path,
        default=None,
        help="base scenario TOML (default: the shipped hsr_corridor.toml)",
    )
    ap.add_argument("--grid", type=Path, default=GRID)
    ap.add_argument("--results", type=Path, default=RESULTS)
    ap.add_argument("--doc", type=Path, default=DOC)
    ap.add_argument("--figure", type=Path, default=FIGURE)
    ap.add_argument(
        "--replot",
        action="store_true",
        help="run nothing: rebuild the verdicts, table, figure and page from the rows of "
        "--results (after a change to this script's reports)",
    )
    args = ap.parse_args(argv)
    if args.trials < 1:
        ap.error(f"--trials must be >= 1, got {args.trials}")
    if args.replot:
        try:
            report = json.loads(args.results.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise SystemExit(
                f"--replot needs a results file, {_shown(args.results)}: {exc}"
            ) from exc
        write_reports(report, args)
        return 0

    import jax

    from cbfkit_mj._paths import DEFAULT_SCENARIO
    from cbfkit_mj.hsr import sweep
    from cbfkit_mj.hsr.scenario import load_scenario, replace

    scenario_file = Path(args.scenario or DEFAULT_SCENARIO)
    scenario = load_scenario(scenario_file)
    if args.duration is not None:
        scenario = replace(scenario, simulation={"duration": args.duration})
    grid = sweep.load_grid(args.grid)
    if set(grid.fields) != {KIND_FIELD, SPEED_FIELD}:
        raise SystemExit(
            f"the grid must sweep {KIND_FIELD} and {SPEED_FIELD}, got {list(grid.fields)}"
        )
    machine = {
        "platform": platform.platform(),
        "python": platform.python_version(),
        "cpu_count": os.cpu_count(),
        "jax": jax.__version__,
        "device": str(jax.devices()[0]),
        "loadavg_start": list(os.getloadavg()),
    }

    def progress(done: int, total: int) -> None:
        print(f"human_speed: {done}/{total} cells ({time.perf_counter() - t0:.0f} s)", flush=True)

    t0 = time.perf_counter()
    result = sweep.run_sweep(
        scenario, grid, args.trials, seed=args.seed, backend=args.backend, progress=progress
    )
    machine["loadavg_end"] = list(os.getloadavg())
    rows = study_rows(result)
    shown_argv = [_shown(Path(a)) if os.path.isabs(a) else a for a in (argv or sys.argv[1:])]
    report: dict[str, Any] = {
        "command": " ".join(["python benchmarks/human_speed.py", *shown_argv]),
        "machine": machine,
        "settings": {
            "scenario": scenario.name,
            "scenario_file": _shown(scenario_file),
            "grid_file": _shown(args.grid),
            "grid": grid.to_dict(),
            "trials": args.trials,
            "seed": args.seed,
            "backend": args.backend,
            "duration": scenario.simulation.duration,
            "dt": scenario.simulation.dt,
            "robot_v_max": scenario.robot.v_max,
            "collision_distance": scenario.collision_distance,
            "safe_distance": scenario.safe_distance,
        },
        "wall_s": result.wall_s,
        "rows": rows,
    }
    write_reports(report, args)
    return 0


def write_reports(report: dict[str, Any], args: argparse.Namespace) -> None:
    """Derive the verdicts and the table from ``report["rows"]``, then write the results JSON,
    the figure and the page (paths from ``args``)."""
    rows = report["rows"]
    s = report["settings"]
    report["verdicts"] = verdicts(rows)
    report["table_markdown"] = markdown_table(rows)
    report["results_file"] = _shown(args.results)
    title = (
        f"{s['scenario']}: careless human at fixed speeds, {s['trials']} trials/cell, "
        f"{s['backend']}, seed {s['seed']}"
    )
    plot(rows, args.figure, title)
    args.results.parent.mkdir(parents=True, exist_ok=True)
    args.results.write_text(json.dumps(report, indent=2) + "\n")
    figure_link = Path(os.path.relpath(args.figure.resolve(), args.doc.resolve().parent))
    args.doc.parent.mkdir(parents=True, exist_ok=True)
    args.doc.write_text(render_markdown(report, figure_link.as_posix()))
    print(report["table_markdown"])
    for v in report["verdicts"].values():
        print(v)
    print(f"wrote {_shown(args.results)}, {_shown(args.doc)}, {_shown(args.figure)}")


if __name__ == "__main__":
    sys.exit(main())
