"""Falsification of the HSR mission requirements: search for the human behaviour that breaks them.

A *candidate* is a point of the scenario's behaviour space (:class:`SearchSpace`, in
:mod:`cbfkit_mj.falsification.space`; ``--speed`` and ``--aim`` replace the scenario's speed and
aim ranges, :func:`with_behaviour`): the human's
parameters that the scenario draws from ranges (for the ``careless`` walker: ``speed``,
``crossing_time``, ``aim_offset`` and ``approach_angle``, i.e. speed, timing, start point and
heading), the sensor noise level ``sensor.position_noise`` (its realisation and the robot's start
jitter come from the trial seed), and the side of the corridor the human comes from. Its cost is
the STL robustness (:mod:`cbfkit_mj.requirements`) of the closed-loop trial, computed in JAX in
the same compiled program as the simulation, batched over candidates.

Two searches minimise it:

- :func:`falsify` with ``method="cem"``: the cross-entropy method. Generation 0 is uniform over
  the box; each later one samples a diagonal Gaussian (clipped to the box) and a Bernoulli side
  fitted to the elite (the lowest ``elite_frac`` of the generation plus the best so far), smoothed
  by ``smoothing``. One generation is one batched simulation.
- ``method="gradient"``: projected Adam on the box (through a logistic map) with the exact
  gradient of the robustness through the whole closed loop (sensor, Kalman filter, CBF-QP,
  plant), from ``starts`` random starting points at once; every iterate is one evaluation. On
  the ``"unicycle"`` plant the gradient is reverse-mode (``jax.value_and_grad``); on ``"mjx"`` it
  is forward-mode (``jax.jacfwd``, one tangent per searched parameter), because MJX's constraint
  solver is a ``lax.while_loop``, which reverse-mode autodiff cannot transpose (MuJoCo issue
  #2259); ``grad_mode`` picks either where both work.

Every candidate is reproducible from a scenario file: :func:`worst_case_scenario` collapses the
searched ranges to the candidate's values, and trial 0 of the candidate's seed
(``closed_loop.trial_keys(seed, 1)[0]``) is exactly the evaluated trial, so
``cbfkit-mj run worst_case.toml --seed S --backend unicycle --controller KIND`` replays it (the
scenario schema has no seed field: the seed is written in the file's header comment and the JSON
report). :func:`write_report` replays it that way and records the difference. The search runs
the same closed loop with the same Kalman gains (see :class:`SearchSpace` for the noise level),
but its behaviour parameters are traced values where ``run`` has constants, so the two compiled
programs may round differently in the last bit: on the unicycle the replay gave the search's
robustness to <= 3e-7 m, except on trials at the edge of safety (many infeasible QP steps),
where such differences grew to ~3e-4 m. On MJX a trial agrees with ``run``'s until base and
human touch; after that, contact amplifies the differences (a few millimetres). The verdict
(violated or not) reproduced in every case we ran.

A candidate's trial is the closed loop of :func:`cbfkit_mj.hsr.closed_loop.simulate` itself (its
trial init, its controller side ``closed_loop._make_loop`` and its plant, driven by one
``lax.scan`` with the behaviour parameters as traced values), so the search evaluates what
``cbfkit-mj run`` replays, for every controller kind. A searched noise level is a traced value of
the same loop (``_make_loop(..., noise_levels=...)``: the sensor's std, and the Kalman gains and
covariances of ``run``'s schedule at that level); the test suite checks such trials against
:func:`~cbfkit_mj.hsr.closed_loop.simulate` (equal to float32 rounding).

The pieces live in :mod:`cbfkit_mj.falsification` (``space``, ``trial``, ``search``,
``report``); this module is their public face and the ``cbfkit-mj falsify`` command.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from cbfkit_mj.falsification.report import (
    comparison,
    report_markdown,
    reproduce,
    reproduce_command,
    scenario_toml,
    write_report,
)
from cbfkit_mj.falsification.search import GRAD_MODES, METHODS, FalsificationResult, falsify
from cbfkit_mj.falsification.space import (
    MODEL_PARAMETERS,
    NOISE,
    SearchSpace,
    search_space,
    with_behaviour,
    worst_case_scenario,
)
from cbfkit_mj.falsification.trial import (
    CONTROLLERS,
    SEARCH_BACKENDS,
    candidate_keys,
    candidate_sides,
    evaluate_candidates,
)
from cbfkit_mj.requirements import REQUIREMENTS

#: ``--compare``: every controller kind, the nominal baseline first
COMPARE_ORDER = ("nominal", *(k for k in CONTROLLERS if k != "nominal"))


# --- command line ------------------------------------------------------------------------------


def register(subparsers: Any) -> None:
    """Add the ``falsify`` subcommand to ``cbfkit-mj``."""
    from cbfkit_mj._paths import DEFAULT_SCENARIO

    p = subparsers.add_parser(
        "falsify",
        help="search for the human behaviour that violates a requirement",
        description="Minimise the STL robustness of an HSR requirement over the human's "
        "behaviour parameters (the scenario's ranges) and the sensor noise, with the "
        "cross-entropy method or gradients through the differentiable closed loop "
        "(unicycle or MJX physics); write the worst case (scenario TOML, figures, "
        "Rerun file) and a report.",
    )
    p.add_argument(
        "scenario",
        nargs="?",
        default=str(DEFAULT_SCENARIO),
        metavar="SCENARIO",
        help="scenario TOML (default: %(default)s)",
    )
    p.add_argument(
        "--requirement",
        choices=REQUIREMENTS,
        default="safety",
        help="requirement to falsify (default: %(default)s)",
    )
    p.add_argument(
        "--budget",
        type=_positive_int,
        default=300,
        help="closed-loop trials to simulate (default: %(default)s)",
    )
    p.add_argument(
        "--controller",
        choices=CONTROLLERS,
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
        type=_positive_int,
        default=None,
        help="CEM candidates per generation (default: clip(budget // 6, 8, 128))",
    )
    p.add_argument(
        "--starts",
        type=_positive_int,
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
        type=_positive_int,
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
    p.add_argument(
        "--confirm-backend",
        choices=("mujoco", "mjx", "unicycle"),
        default=None,
        help="also replay the worst case on this backend",
    )
    p.add_argument("--no-rerun", action="store_true", help="do not write worst_case.rrd")
    p.add_argument("--quiet", action="store_true", help="print nothing but errors")
    p.set_defaults(func=_main)


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {text!r}") from exc
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {text!r}")
    return v


def _pair_text(values: Any) -> str:
    return " ".join(f"{v:g}" for v in values)


def _main(args: argparse.Namespace) -> int:
    from cbfkit_mj.cli import UsageError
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


__all__ = [
    "COMPARE_ORDER",
    "CONTROLLERS",
    "GRAD_MODES",
    "METHODS",
    "MODEL_PARAMETERS",
    "NOISE",
    "SEARCH_BACKENDS",
    "FalsificationResult",
    "SearchSpace",
    "candidate_keys",
    "candidate_sides",
    "comparison",
    "evaluate_candidates",
    "falsify",
    "register",
    "report_markdown",
    "reproduce",
    "reproduce_command",
    "scenario_toml",
    "search_space",
    "with_behaviour",
    "worst_case_scenario",
    "write_report",
]
