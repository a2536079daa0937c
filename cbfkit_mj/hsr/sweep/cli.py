"""``cbfkit-mj sweep``: the command line of :mod:`cbfkit_mj.hsr.sweep`."""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

from cbfkit_mj.cli.args import (
    UsageError,
    add_backend_argument,
    add_controller_argument,
    add_scenario_argument,
    controller_choices,
    positive_int,
)
from cbfkit_mj.hsr.sweep.grid import SweepError, check_grid, load_grid, with_controllers
from cbfkit_mj.hsr.sweep.outputs import markdown_table, write_outputs
from cbfkit_mj.hsr.sweep.run import run_sweep

# --- the subcommand ------------------------------------------------------------------------------


def register(subparsers: Any) -> None:
    """Add the ``sweep`` subcommand to ``cbfkit-mj``."""
    p = subparsers.add_parser(
        "sweep",
        help="parameter sweep of an HSR scenario (locally or on Ray)",
        description="Run a Monte Carlo per cell of a grid of scenario parameters (controller "
        "alpha, horizon T, safety margin, human speed, ...) and write one table "
        "(CSV + Markdown) and plots of collision and goal rates.",
    )
    add_scenario_argument(p)
    p.add_argument(
        "--grid",
        required=True,
        metavar="FILE",
        help="TOML or JSON file mapping dotted scenario fields to lists of values",
    )
    p.add_argument(
        "--trials", type=positive_int, default=256, help="trials per cell (default: %(default)s)"
    )
    p.add_argument("--seed", type=int, default=0, help="random seed (default: %(default)s)")
    add_backend_argument(p, default="unicycle", help="physics (default: %(default)s)")
    kinds = controller_choices()
    add_controller_argument(
        p,
        nargs="+",
        default=None,
        metavar="KIND",
        help=f"controller kind(s) ({', '.join(kinds)}): one runs in every "
        "cell, several add a controller.kind axis (default: each cell's "
        "controller.kind, i.e. the scenario's or the grid's)",
    )
    p.add_argument(
        "--chunk-size",
        type=positive_int,
        default=None,
        help="trials per compiled batch (default: from the memory budget)",
    )
    p.add_argument(
        "--memory-budget",
        type=float,
        default=None,
        metavar="GB",
        help="memory a chunk may use on each device [GiB] (default: half the free "
        "GPU memory, or a share of the host's)",
    )
    p.add_argument(
        "--ray",
        default=None,
        metavar="ADDRESS",
        help="run the cells as Ray tasks: a cluster address, or 'local' to start a "
        "private Ray on 127.0.0.1",
    )
    p.add_argument(
        "--ray-gpus",
        type=float,
        default=0.0,
        metavar="N",
        help="GPUs each Ray task (cell) asks for (default: %(default)s)",
    )
    p.add_argument(
        "--out", default="out/sweep", metavar="DIR", help="output directory (default: %(default)s)"
    )
    p.add_argument("--quiet", action="store_true", help="print nothing but errors")
    p.set_defaults(func=_main)


def _main(args: argparse.Namespace) -> int:
    from cbfkit_mj.hsr.scenario import ScenarioError, load_scenario

    try:
        scenario = load_scenario(args.scenario)
    except ScenarioError as exc:
        raise UsageError(f"scenario {args.scenario}: {exc}") from exc
    controller = args.controller
    if controller is not None and len(controller) == 1:
        controller = controller[0]
    try:
        grid, _ = with_controllers(load_grid(args.grid), controller)
        check_grid(scenario, grid)
    except ScenarioError as exc:
        raise UsageError(f"grid {args.grid}: {exc}") from exc
    except SweepError as exc:
        raise UsageError(str(exc)) from exc
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out must be a directory, got the file {str(out)!r}")
    budget = None
    if args.memory_budget is not None:
        if not (args.memory_budget > 0 and math.isfinite(args.memory_budget)):
            raise UsageError(f"--memory-budget must be > 0 GB, got {args.memory_budget!r}")
        budget = int(args.memory_budget * 2**30)

    def show(done: int, total: int) -> None:
        if not args.quiet:
            print(f"sweep: {done}/{total} cells done", flush=True)

    try:
        result = run_sweep(
            scenario,
            grid,
            args.trials,
            seed=args.seed,
            backend=args.backend,
            controller=controller,
            ray_address=args.ray,
            chunk_size=args.chunk_size,
            memory_budget=budget,
            progress=show,
            ray_gpus_per_cell=args.ray_gpus,
        )
    except (SweepError, ValueError) as exc:
        raise UsageError(str(exc)) from exc
    report = write_outputs(result, out)
    if not args.quiet:
        print(markdown_table(*result.table()), end="")
        print(
            f"wrote {out / 'sweep.csv'}, {out / 'sweep.md'}, {out / 'sweep.json'}, "
            f"{len(report['figures'])} plots ({result.wall_s:.1f} s, "
            f"{result.trials_per_s:.0f} trials/s)"
        )
    return 0


__all__ = ["register"]
