"""``cbfkit-mj falsify``: the command line of :mod:`cbfkit_mj.hsr.falsification`."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from cbfkit_mj.cli.args import (
    UsageError,
    add_backend_argument,
    add_controller_argument,
    add_scenario_argument,
    positive_int,
)
from cbfkit_mj.hsr.falsification.report import comparison, write_report
from cbfkit_mj.hsr.falsification.search import GRAD_MODES, METHODS, FalsificationResult, falsify
from cbfkit_mj.hsr.falsification.space import search_space, with_behaviour
from cbfkit_mj.hsr.falsification.trial import COMPARE_ORDER, SEARCH_BACKENDS
from cbfkit_mj.hsr.requirements import REQUIREMENTS

# --- the subcommand ------------------------------------------------------------------------------


def register(subparsers: Any) -> None:
    """Add the ``falsify`` subcommand to ``cbfkit-mj``."""
    p = subparsers.add_parser(
        "falsify",
        help="search for the human behaviour that violates a requirement",
        description="Minimise the STL robustness of an HSR requirement over the human's "
        "behaviour parameters (the scenario's ranges) and the sensor noise, with the "
        "cross-entropy method or gradients through the differentiable closed loop "
        "(unicycle or MJX physics); write the worst case (scenario TOML, figures, "
        "Rerun file) and a report.",
    )
    add_scenario_argument(p)
    p.add_argument(
        "--requirement",
        choices=REQUIREMENTS,
        default="safety",
        help="requirement to falsify (default: %(default)s)",
    )
    p.add_argument(
        "--budget",
        type=positive_int,
        default=300,
        help="closed-loop trials to simulate (default: %(default)s)",
    )
    add_controller_argument(
        p,
        default=None,
        help="controller under test (default: the scenario's controller.kind)",
    )
    p.add_argument(
        "--method",
        choices=METHODS,
        default="cem",
        help="cross-entropy method or gradient descent (default: %(default)s)",
    )
    p.add_argument("--seed", type=int, default=0, help="search seed (default: %(default)s)")
    p.add_argument(
        "--out",
        default="out/falsify",
        metavar="DIR",
        help="output directory (default: %(default)s)",
    )
    p.add_argument(
        "--backend",
        choices=SEARCH_BACKENDS,
        default="unicycle",
        help="plant of the search (default: %(default)s)",
    )
    p.add_argument(
        "--grad-mode",
        choices=GRAD_MODES,
        default=None,
        help="gradient: reverse- or forward-mode autodiff (default: reverse on the "
        "unicycle, forward on mjx)",
    )
    p.add_argument(
        "--population",
        type=positive_int,
        default=None,
        help="CEM candidates per generation (default: clip(budget // 6, 8, 128))",
    )
    p.add_argument(
        "--starts",
        type=positive_int,
        default=None,
        help="gradient: parallel starting points (default: min(16, budget))",
    )
    p.add_argument(
        "--speed",
        type=float,
        nargs=2,
        default=None,
        metavar=("LO", "HI"),
        help="human speed range searched [m/s], e.g. 0.05 1.6 (slower and faster "
        "than the robot; default: the scenario's human.speed)",
    )
    p.add_argument(
        "--aim",
        type=float,
        nargs=2,
        default=None,
        metavar=("LO", "HI"),
        help="aim offset range searched [m] along the robot's path, e.g. -1.5 1.5 "
        "(careless human; default: the scenario's human.aim_offset)",
    )
    p.add_argument(
        "--noise-range",
        type=float,
        nargs=2,
        default=None,
        metavar=("LO", "HI"),
        help="sensor noise std range [m] (default: 0.5x..2x the scenario's)",
    )
    p.add_argument(
        "--noise-levels",
        type=positive_int,
        default=16,
        help="noise levels searched over the range (default: %(default)s)",
    )
    p.add_argument(
        "--no-noise-search", action="store_true", help="keep the scenario's sensor noise level"
    )
    p.add_argument(
        "--safety",
        choices=("collision", "cbf"),
        default="collision",
        help="safety threshold: sum of radii or the CBF's R (default: %(default)s)",
    )
    p.add_argument(
        "--goal-time",
        type=float,
        default=None,
        help="deadline of 'reach' [s] (default: the trial's duration)",
    )
    p.add_argument(
        "--duration", type=float, default=None, help="override the scenario's trial duration [s]"
    )
    p.add_argument(
        "--compare",
        action="store_true",
        help="falsify every controller kind with the same budget and write "
        "comparison.md / comparison.json (one subdirectory per kind)",
    )
    add_backend_argument(
        p,
        "--confirm-backend",
        default=None,
        help="also replay the worst case on this backend",
    )
    p.add_argument("--no-rerun", action="store_true", help="do not write worst_case.rrd")
    p.add_argument("--quiet", action="store_true", help="print nothing but errors")
    p.set_defaults(func=_main)


def _pair_text(values: Any) -> str:
    return " ".join(f"{v:g}" for v in values)


def _main(args: argparse.Namespace) -> int:
    from cbfkit_mj.hsr.scenario import ScenarioError, load_scenario, replace

    try:
        scenario = load_scenario(args.scenario)
        if args.duration is not None:
            scenario = replace(scenario, simulation={"duration": args.duration})
    except ScenarioError as exc:
        raise UsageError(f"scenario {args.scenario}: {exc}") from exc
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out must be a directory, got the file {str(out)!r}")
    try:
        scenario = with_behaviour(scenario, speed=args.speed, aim_offset=None)
    except ValueError as exc:
        raise UsageError(f"--speed {_pair_text(args.speed)}: {exc}") from exc
    try:
        scenario = with_behaviour(scenario, speed=None, aim_offset=args.aim)
    except ValueError as exc:
        raise UsageError(f"--aim {_pair_text(args.aim)}: {exc}") from exc
    try:
        noise: Any = (
            False
            if args.no_noise_search
            else (None if args.noise_range is None else tuple(args.noise_range))
        )
        space = search_space(scenario, noise, args.noise_levels)
        kinds = COMPARE_ORDER if args.compare else (args.controller or scenario.controller.kind,)
        results: dict[str, FalsificationResult] = {}
        summaries: dict[str, Any] = {}
        for kind in kinds:
            res = falsify(
                scenario,
                args.requirement,
                args.budget,
                kind,
                args.method,
                args.seed,
                args.backend,
                space,
                args.safety,
                args.goal_time,
                args.population,
                starts=args.starts,
                grad_mode=args.grad_mode,
            )
            target = out / kind if args.compare else out
            summaries[kind] = write_report(
                res, target, rerun=not args.no_rerun, confirm_backend=args.confirm_backend
            )
            results[kind] = res
    except ValueError as exc:
        raise UsageError(str(exc)) from exc
    except OSError as exc:
        raise UsageError(f"--out {str(out)!r}: {exc.strerror}") from exc
    if args.compare:
        md, rows = comparison(results)
        (out / "comparison.md").write_text(md)
        (out / "comparison.json").write_text(json.dumps(rows, indent=2) + "\n")
    if not args.quiet:
        for kind, s in summaries.items():
            state = "FALSIFIED" if s["falsified"] else "not falsified"
            where = (out / kind if args.compare else out) / s["scenario_file"]
            print(
                f"{kind}: {args.requirement} {state}, lowest robustness {s['robustness']:.6g} m "
                f"after {s['evaluations']} evaluations (replay {s['replay']['robustness']:.6g}"
                f"); worst case {where} --seed {s['seed']}"
            )
        if args.compare:
            print(comparison(results)[0], end="")
    return 0


__all__ = ["register"]
