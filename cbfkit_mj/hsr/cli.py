"""``cbfkit-mj run`` and ``cbfkit-mj montecarlo``: the HSR experiment from the command line.

::

    cbfkit-mj montecarlo [SCENARIO] --trials N --seed S --backend {mujoco,mjx,unicycle}
                         [--controller {cbf,robust_cbf,risk_cbf,mppi_cbf,mpc_cbf,nominal}]
                         --out DIR
                         [--rerun FILE.rrd]
    cbfkit-mj run [SCENARIO] [--seed S] [--trial I] ... (one trial, the same outputs)

``SCENARIO`` (a TOML file or a shipped name) defaults to the shipped ``hsr_corridor``,
``--controller`` to its ``controller.kind``. Outputs in ``DIR``:
``summary.json``, ``trials.csv`` (per-trial metrics), ``scenario.json`` (the validated
scenario), ``timing.json`` (when the first step ran, i.e. everything had compiled, and when the
simulation ended), the PNG figures of :mod:`cbfkit_mj.hsr.figures`, and with ``--rerun`` a Rerun
recording. A bad scenario or argument is a one-line error with exit code 2.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
import time
from pathlib import Path
from typing import Any

from cbfkit_mj.cli.args import (
    UsageError,
    add_backend_argument,
    add_controller_argument,
    add_scenario_argument,
    nonneg_int,
    positive_int,
)


def _common(p: argparse.ArgumentParser, default_out: str) -> None:
    add_scenario_argument(p)
    p.add_argument("--seed", type=int, default=0, help="random seed (default: %(default)s)")
    add_backend_argument(
        p,
        default="mujoco",
        help="physics: MuJoCo C, MJX or the pure-JAX unicycle (default: %(default)s)",
    )
    add_controller_argument(
        p,
        default=None,
        help="a CBF-QP kind or the nominal LQR alone (default: the scenario's controller.kind)",
    )
    p.add_argument(
        "--out", default=default_out, metavar="DIR", help="output directory (default: %(default)s)"
    )
    p.add_argument(
        "--rerun",
        default=None,
        metavar="FILE.rrd",
        help="also write a Rerun recording of the kept trials",
    )
    p.add_argument(
        "--nthread", type=positive_int, default=None, help="MuJoCo C threads (default: all CPUs)"
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--quiet", action="store_true", help="print nothing but errors")


def register(subparsers: Any) -> None:
    """Add the ``run`` and ``montecarlo`` subcommands to ``cbfkit-mj``."""
    mc = subparsers.add_parser(
        "montecarlo",
        help="Monte Carlo trials of an HSR scenario",
        description="Run N closed-loop trials of an HSR scenario (a CBF-QP or the nominal "
        "LQR), write summary.json, trials.csv and figures.",
    )
    _common(mc, "out/montecarlo")
    mc.add_argument(
        "--trials", type=positive_int, default=1024, help="number of trials (default: %(default)s)"
    )
    mc.add_argument(
        "--chunk-size",
        type=positive_int,
        default=None,
        help="trials per compiled batch (default: the scenario's)",
    )
    mc.add_argument(
        "--keep-worst",
        type=nonneg_int,
        default=None,
        help="full trajectories kept for the worst trials (default: the scenario's)",
    )
    mc.add_argument(
        "--keep-sample",
        type=nonneg_int,
        default=None,
        help="full trajectories kept for the first trials (default: the scenario's)",
    )
    mc.set_defaults(func=_montecarlo)

    run = subparsers.add_parser(
        "run",
        help="one trial of an HSR scenario",
        description="Run one closed-loop trial of an HSR scenario and write the same outputs as "
        "montecarlo.",
    )
    _common(run, "out/run")
    run.add_argument(
        "--trial",
        type=nonneg_int,
        default=0,
        help="which trial of the seed's sequence to run (default: %(default)s)",
    )
    run.set_defaults(func=_run)


# --- the commands ------------------------------------------------------------------------------


def _load(path: str) -> Any:
    from cbfkit_mj.hsr.scenario import ScenarioError, load_scenario

    try:
        return load_scenario(path)
    except ScenarioError as exc:
        raise UsageError(f"scenario {path}: {exc}") from exc


def _out_dir(path: str) -> Path:
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out must be a directory, got the file {str(out)!r}")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"--out {str(out)!r} cannot be created ({exc.strerror})") from exc
    return out


def _check_rerun(path: str | None) -> Path | None:
    if path is None:
        return None
    p = Path(path)
    if p.suffix != ".rrd":
        raise UsageError(f"--rerun must name a .rrd file, got {path!r}")
    if p.exists() and p.is_dir():
        raise UsageError(f"--rerun must name a file, got the directory {path!r}")
    return p


#: the progress bar's label until the first steps are done (XLA compiles the closed loop first)
COMPILING_LABEL = "compiling (XLA)"
#: its label once steps are being done
RUNNING_LABEL = "simulating"


def _progress(total: int, enabled: bool, console: Any = None):
    """A rich progress bar over env steps (a no-op context when disabled), on stderr unless
    ``console`` is given. Labelled :data:`COMPILING_LABEL` until the first callback (the
    compilation of the closed loop takes seconds to a minute), then :data:`RUNNING_LABEL`."""
    from contextlib import nullcontext

    if not enabled:
        return nullcontext(None)
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    class _Bar:
        def __init__(self) -> None:
            from rich.console import Console

            self.progress = Progress(
                TextColumn("[bold]{task.description}"),
                BarColumn(),
                MofNCompleteColumn(),
                TextColumn("env steps"),
                TimeElapsedColumn(),
                TimeRemainingColumn(),
                console=console if console is not None else Console(stderr=True),
                transient=False,
            )
            self.task = None
            self.started = False

        def advance(self, n: int) -> None:
            if not self.started:
                self.started = True
                self.progress.update(self.task, description=RUNNING_LABEL)
            self.progress.advance(self.task, n)

        def __enter__(self):
            self.progress.__enter__()
            self.task = self.progress.add_task(COMPILING_LABEL, total=total)
            return self.advance

        def __exit__(self, *exc: Any) -> None:
            self.progress.__exit__(*exc)

    return _Bar()


class _Timing:
    """When the simulation reached its first step (everything compiled) and its end, written to
    ``timing.json``: ``first_step_unix`` / ``done_unix`` (``time.time()``), and
    ``first_step_s`` / ``simulate_s`` since the simulation was started [s]."""

    def __init__(self) -> None:
        self.start = time.time()
        self.first: float | None = None

    def wrap(self, advance: Any) -> Any:
        def progress(n: int) -> None:
            if self.first is None:
                self.first = time.time()
            if advance is not None:
                advance(n)

        return progress

    def write(self, path: Path) -> None:
        done = time.time()
        first = done if self.first is None else self.first
        record = {
            "first_step_unix": first,
            "done_unix": done,
            "first_step_s": round(first - self.start, 4),
            "simulate_s": round(done - self.start, 4),
        }
        path.write_text(json.dumps(record, indent=2) + "\n")


def controller_kind(args: argparse.Namespace, scenario: Any) -> str:
    """The controller kind to run: ``--controller``, else the scenario's ``controller.kind``."""
    return scenario.controller.kind if args.controller is None else args.controller


def _execute(
    args: argparse.Namespace,
    trials: int,
    first_trial: int = 0,
    chunk: int | None = None,
    keep_worst: int | None = None,
    keep_sample: int | None = None,
) -> int:
    scenario = _load(args.scenario)
    out = _out_dir(args.out)
    rerun = _check_rerun(args.rerun)
    from cbfkit_mj.hsr.montecarlo import run_monte_carlo
    from cbfkit_mj.hsr.results import metrics_table, summarize

    show = not (args.no_progress or args.quiet)
    timing = _Timing()
    try:
        with _progress(trials * scenario.simulation.num_steps, show) as advance:
            result = run_monte_carlo(
                scenario,
                trials,
                seed=args.seed,
                backend=args.backend,
                controller=controller_kind(args, scenario),
                chunk_size=chunk,
                keep_worst=keep_worst,
                keep_sample=keep_sample,
                progress=timing.wrap(advance),
                nthread=args.nthread,
                first_trial=first_trial,
            )
    except ValueError as exc:
        raise UsageError(str(exc)) from exc
    timing.write(out / "timing.json")
    summary = summarize(result)
    summary["scenario_file"] = str(args.scenario)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    (out / "scenario.json").write_text(json.dumps(scenario.to_dict(), indent=2) + "\n")
    header, rows = metrics_table(result)
    with open(out / "trials.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        w.writerows(rows)
    from cbfkit_mj.hsr.figures import write_figures  # matplotlib: imported once there is a result

    figures = write_figures(result, out)
    if rerun is not None:
        from cbfkit_mj.hsr.recording import record_monte_carlo

        rerun.parent.mkdir(parents=True, exist_ok=True)
        record_monte_carlo(result, rerun)
    if not args.quiet:
        _print_summary(summary, out, figures, rerun)
    return 0


def _title_lines(phrases: list[str], width: int) -> list[str]:
    """``phrases`` joined by ``", "`` into lines of at most ``width`` characters, broken only
    between phrases (a phrase longer than ``width`` gets a line of its own)."""
    lines: list[str] = []
    for phrase in phrases:
        if lines and len(lines[-1]) + 2 + len(phrase) <= width:
            lines[-1] += ", " + phrase
        else:
            if lines:
                lines[-1] += ","
            lines.append(phrase)
    return lines


def _summary_rows(summary: dict[str, Any]) -> list[tuple[str, Any]]:
    """``(label, value)`` rows of the terminal summary (``None``: no value)."""

    def fmt(v: Any) -> str:
        if isinstance(v, float):
            return f"{v:.4g}"
        return str(v)

    def rate_ci(rate: str, ci: str) -> str | None:
        if summary.get(rate) is None:
            return None
        lo, hi = summary[ci]
        return f"{fmt(float(summary[rate]))} [{fmt(float(lo))}, {fmt(float(hi))}]"

    rows = [
        ("trials", summary["trials"]),
        ("collisions", summary["collisions"]),
        ("collisions, robot moving", summary.get("collisions_robot_moving")),
        ("collisions, robot driving toward them", summary.get("collisions_robot_approaching")),
        ("collision rate", summary["collision_rate"]),
        ("goal reached rate", summary["goal_reached_rate"]),
        ("mean time to goal [s]", summary["time_to_goal_mean"]),
        ("min distance [m]", summary["min_distance"]),
        ("collision distance [m]", summary["collision_distance"]),
        ("safe distance R [m]", summary["safe_distance"]),
        ("safe-set violations (d < R)", summary.get("safe_set_violations")),
        (
            "safe-set violation rate [95 % CI]",
            rate_ci("safe_set_violation_rate", "safe_set_violation_rate_ci95"),
        ),
        ("max safe-set violation depth [m]", summary.get("safe_set_violation_depth_max")),
        (
            "safe-set violations, robot approaching",
            summary.get("safe_set_violations_robot_approaching"),
        ),
        ("speed-limit violations", summary.get("speed_limit_violations")),
        ("bases knocked over (tilt > 45 deg)", summary.get("tipped")),
        ("corridor violations", summary["corridor_violations"]),
        ("QP infeasible steps", summary["qp_infeasible_steps"]),
        ("trials with an infeasible QP", summary["qp_infeasible_trials"]),
        ("env steps / s", summary["env_steps_per_s"]),
        ("wall time [s]", summary["wall_s"]),
    ]
    agents = summary.get("agents")
    if agents and (len(agents["robots"]) > 1 or len(agents["pairs"]) > 1):
        # crowds and fleets: every robot's goal rate, the worst pair, the missed goals
        rows += [
            (f"robot {r['robot']} goal rate", r["goal_reached_rate"]) for r in agents["robots"]
        ]
        worst = next(p for p in agents["pairs"] if p["pair"] == agents["worst_pair"])
        rows += [
            (f"worst pair: {worst['pair']}, trials below R", worst["safe_set_violations"]),
            ("trials where a robot missed its goal", agents["goal_missed"]["trials"]),
        ]
    return [(name, None if v is None else fmt(v)) for name, v in rows]


def _print_summary(
    summary: dict[str, Any], out: Path, figures: list[Path], rerun: Path | None
) -> None:
    from rich.markup import escape
    from rich.table import Table

    console = _console()
    phrases = [
        f"{summary['scenario']}: {summary['controller']} controller",
        f"{summary['backend']} backend",
        f"seed {summary['seed']}",
    ]
    # rich wraps a title to the table's width: break it between phrases only, and make the
    # table at least as wide as its longest line
    lines = _title_lines(phrases, max(20, console.width - 4))
    table = Table(
        title=escape("\n".join(lines)), min_width=min(console.width, max(len(x) for x in lines) + 4)
    )
    table.add_column("metric", no_wrap=True)
    table.add_column("value", justify="right", no_wrap=True)
    for name, v in _summary_rows(summary):
        table.add_row(escape(name), "-" if v is None else escape(v))
    console.print(table)
    # file names are never wrapped (a wrapped path cannot be copied or grepped)
    console.print(
        escape(
            f"wrote {out / 'summary.json'}, {out / 'trials.csv'}, "
            f"{len(figures)} figures" + (f", {rerun}" if rerun else "")
        ),
        soft_wrap=True,
        highlight=False,
    )


#: width of the summary when stdout is not a terminal (a pipe, a file, a test's capture)
PLAIN_WIDTH = 100


def _console() -> Any:
    """A rich console on stdout: the terminal's width on a TTY; otherwise a fixed
    :data:`PLAIN_WIDTH` columns and no colour codes, whatever ``COLUMNS`` says."""
    from rich.console import Console

    if sys.stdout.isatty():
        return Console(file=sys.stdout)
    return Console(file=sys.stdout, width=PLAIN_WIDTH, no_color=True, color_system=None)


def _montecarlo(args: argparse.Namespace) -> int:
    return _execute(
        args,
        args.trials,
        chunk=args.chunk_size,
        keep_worst=args.keep_worst,
        keep_sample=args.keep_sample,
    )


def _run(args: argparse.Namespace) -> int:
    return _execute(args, 1, first_trial=args.trial, keep_worst=1, keep_sample=1)


__all__ = ["register"]
