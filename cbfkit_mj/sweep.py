"""Parameter sweeps of the HSR scenario: a grid of scenario overrides, one Monte Carlo per cell.

::

    cbfkit-mj sweep [SCENARIO] --grid GRID.toml --trials N --seed S --backend unicycle
                    [--controller KIND ...] [--ray ADDRESS | --ray local] [--ray-gpus N] --out DIR

The grid file (TOML or JSON) maps dotted scenario fields to lists of values; the sweep runs the
Cartesian product of the lists, in the file's order (the last field varies fastest)::

    "controller.alpha" = [0.5, 1.0, 2.0]
    "controller.horizon" = [1.0, 3.0]          # T of the future-focused CBF [s]
    "controller.safe_distance" = [0.5, 0.6]    # R of h_ff [m] (sets controller.safety_margin)
    "human.speed" = [[0.3, 0.6], [0.6, 0.9]]   # a range [lo, hi] per value (or one number)
    "controller.kind" = ["cbf", "robust_cbf", "risk_cbf", "nominal"]

(nested tables, ``[controller] alpha = [...]``, mean the same). The controller of a cell is its
scenario's ``controller.kind``: a ``controller.kind`` axis runs every kind in one sweep, and so
does ``--controller`` with several kinds (which adds that axis, first); one ``--controller``
kind runs that kind in every cell. Every cell is a validated
scenario (:func:`cbfkit_mj.hsr.scenario.replace`), so a bad field or value is a one-line error
before anything runs. Every cell runs the same trials ``0 .. N-1`` of the same seed (common random
numbers): cell ``c`` gives what ``run_monte_carlo(cell_scenario(c), N, seed)`` gives (bit for bit
when both run the trials in batches of one size; to float32 rounding otherwise), and differences
between cells are the parameters', not the noise's.

Cells run locally one after the other (each one sharded over every local JAX device by
:mod:`cbfkit_mj.scale` on the ``unicycle`` and ``mjx`` backends) or as Ray tasks (``--ray
ADDRESS`` of a running cluster, or ``--ray local`` to start a private one whose daemons all
listen on 127.0.0.1 only; ``--ray-gpus N`` GPUs per task on a GPU cluster). Each cell compiles
its own closed loop (its scenario is a compile-time constant): a few seconds on a CPU, so cells
of a few hundred trials are compile-bound. Outputs in
``DIR``: ``sweep.csv`` and ``sweep.md`` (one row per cell: the swept values, rates with 95 %
Wilson intervals, safe-set violations (centre distance below the CBF's safe distance R), speed
limit violations, collisions while the robot moved, distances, QP infeasibility, wall time),
``sweep.json`` (the same plus the grid and provenance) and, per swept field,
``rates_<field>.png``: collision rate and goal rate against that field (mean over the other
fields' cells, range as bars; one pair of lines per kind where the grid sweeps the kind).

The grid, the Ray tasks and the outputs live in :mod:`cbfkit_mj.sweeping` (``grid``, ``ray``,
``outputs``); this module runs the cells and is their public face.
"""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cbfkit_mj.sweeping.grid import (
    DERIVED_FIELDS,
    KIND_FIELD,
    Grid,
    SweepError,
    _controllers,
    _plain,
    cell_scenario,
    check_grid,
    load_grid,
    parse_grid,
    with_controllers,
)
from cbfkit_mj.sweeping.outputs import _cell_text, markdown_table, plot_rates, write_outputs
from cbfkit_mj.sweeping.ray import _run_ray, start_local_ray

ENGINES = ("local", "ray")
BACKENDS = ("mujoco", "mjx", "unicycle")

# per-cell columns after the swept fields, in table order
RESULT_COLUMNS = (
    "controller",
    "trials",
    "collisions",
    "collision_rate",
    "collision_rate_lo",
    "collision_rate_hi",
    "collisions_robot_moving",
    "safe_set_violations",
    "safe_set_violation_rate",
    "safe_set_violation_rate_ci95",
    "safe_set_violation_depth_max",
    "speed_limit_violations",
    "goal_reached_rate",
    "goal_reached_rate_lo",
    "goal_reached_rate_hi",
    "time_to_goal_mean",
    "min_distance",
    "min_distance_mean",
    "corridor_violations",
    "qp_infeasible_trials",
    "qp_infeasible_fraction",
    "wall_s",
    "env_steps_per_s",
)
#: summary keys of :func:`cbfkit_mj.hsr.montecarlo.summarize` copied into a row as they are
#: (``None`` where a summary lacks them)
SAFETY_KEYS = (
    "collisions_robot_moving",
    "safe_set_violations",
    "safe_set_violation_rate",
    "safe_set_violation_rate_ci95",
    "safe_set_violation_depth_max",
    "speed_limit_violations",
)


def __getattr__(name: str) -> Any:
    if name == "CONTROLLERS":  # the controller kinds a sweep can run
        return _controllers()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


# --- one cell ----------------------------------------------------------------------------------


def wilson_interval(successes: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """95 % Wilson score interval of a binomial rate ``successes / n``."""
    if n <= 0:
        return (math.nan, math.nan)
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


def _number(v: Any) -> Any:
    """A summary value as plain JSON data (NumPy scalars and arrays unwrapped)."""
    if isinstance(v, np.ndarray | list | tuple):
        return [_number(x) for x in v]
    if isinstance(v, np.generic):
        return v.item()
    return v


def cell_row(summary: Mapping[str, Any]) -> dict[str, Any]:
    """The table columns (:data:`RESULT_COLUMNS`) of one cell from a Monte Carlo summary
    (:func:`cbfkit_mj.hsr.montecarlo.summarize` or :func:`cbfkit_mj.scale.summarize_streaming`):
    the ``controller`` kind, collision and goal rates with 95 % Wilson intervals, the
    :data:`SAFETY_KEYS` as the summary gives them (``None`` where it lacks one),
    ``time_to_goal_mean`` [s] over the trials that reached the goal, distances [m], QP
    infeasibility and throughput."""
    n = int(summary["trials"])
    c_lo, c_hi = wilson_interval(int(summary["collisions"]), n)
    g_lo, g_hi = wilson_interval(int(summary["goal_reached"]), n)
    row = {
        "controller": summary.get("controller"),
        "trials": n,
        "collisions": int(summary["collisions"]),
        "collision_rate": float(summary["collision_rate"]),
        "collision_rate_lo": c_lo,
        "collision_rate_hi": c_hi,
        **{k: _number(summary.get(k)) for k in SAFETY_KEYS},
        "goal_reached_rate": float(summary["goal_reached_rate"]),
        "goal_reached_rate_lo": g_lo,
        "goal_reached_rate_hi": g_hi,
        "time_to_goal_mean": _number(summary.get("time_to_goal_mean")),
        "min_distance": float(summary["min_distance"]),
        "min_distance_mean": float(summary["min_distance_mean"]),
        "corridor_violations": int(summary["corridor_violations"]),
        "qp_infeasible_trials": int(summary["qp_infeasible_trials"]),
        "qp_infeasible_fraction": float(summary["qp_infeasible_fraction"]),
        "wall_s": float(summary["wall_s"]),
        "env_steps_per_s": float(summary["env_steps_per_s"]),
    }
    return {k: row[k] for k in RESULT_COLUMNS}


def run_cell(
    scenario_dict: Mapping[str, Any],
    cell: Mapping[str, Any],
    trials: int,
    seed: int,
    backend: str,
    controller: str | None = None,
    chunk_size: int | None = None,
    memory_budget: int | None = None,
    return_metrics: bool = False,
) -> dict[str, Any]:
    """Run one cell: trials ``0 .. trials-1`` of ``seed`` on the cell's scenario with
    ``controller`` (default the cell scenario's ``controller.kind``).

    ``scenario_dict`` is ``Scenario.to_dict()`` (plain data, so the call can travel to a Ray
    worker). The ``unicycle`` and ``mjx`` backends run through :func:`cbfkit_mj.scale.run_streaming`
    (sharded over the local devices, metrics only, no trajectories), ``mujoco`` through
    :func:`cbfkit_mj.hsr.montecarlo.run_monte_carlo`. Returns ``{"cell", "row", "summary"}`` and,
    with ``return_metrics``, ``"metrics"`` (per-trial NumPy arrays).
    """
    from cbfkit_mj.hsr.scenario import parse_scenario

    scenario = cell_scenario(parse_scenario(scenario_dict), cell)
    kind = scenario.controller.kind if controller is None else controller
    if backend == "mujoco":
        from cbfkit_mj.hsr.montecarlo import run_monte_carlo, summarize

        result = run_monte_carlo(
            scenario,
            trials,
            seed=seed,
            backend=backend,
            controller=kind,
            chunk_size=chunk_size,
            keep_worst=0,
            keep_sample=0,
        )
        summary = summarize(result)
        metrics = result.metrics
    else:
        from cbfkit_mj.scale import run_streaming

        result = run_streaming(
            scenario,
            trials,
            seed=seed,
            backend=backend,
            controller=kind,
            chunk_size=chunk_size,
            memory_budget=memory_budget,
            keep_worst=0,
            keep_sample=0,
        )
        summary = result.summary()
        metrics = result.metrics
    out: dict[str, Any] = {
        "cell": {k: _plain(v) for k, v in cell.items()},
        "row": cell_row({"controller": kind, **summary}),
        "summary": {k: v for k, v in summary.items() if not isinstance(v, np.ndarray)},
    }
    if return_metrics:
        out["metrics"] = {k: np.asarray(v) for k, v in metrics.items()}
    return out


# --- the sweep ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class SweepResult:
    """A finished sweep: the ``grid``, one ``cells[i]`` dict and ``rows[i]`` table row per cell
    (in :meth:`Grid.cells` order), per-cell ``metrics`` (per-trial arrays, when asked for),
    ``controller`` the kinds run (comma-separated, in order of appearance), ``engine``,
    ``wall_s`` of the whole sweep and ``trials_per_s`` over it."""

    grid: Grid
    cells: list[dict[str, Any]]
    rows: list[dict[str, Any]]
    metrics: list[dict[str, np.ndarray]] | None
    scenario_name: str
    backend: str
    controller: str
    seed: int
    trials: int
    engine: str
    wall_s: float

    @property
    def trials_per_s(self) -> float:
        return len(self.rows) * self.trials / self.wall_s

    @property
    def env_steps_per_s(self) -> float:
        n_steps = self.rows[0].get("steps_per_trial", 0) if self.rows else 0
        return self.trials_per_s * n_steps

    def table(self) -> tuple[list[str], list[list[Any]]]:
        """``(header, rows)``: the swept fields then :data:`RESULT_COLUMNS`."""
        header = [*self.grid.fields, *RESULT_COLUMNS]
        rows = [
            [_cell_text(c[f]) for f in self.grid.fields]
            + [_cell_text(r.get(k), short=True) for k in RESULT_COLUMNS]
            for c, r in zip(self.cells, self.rows, strict=True)
        ]
        return header, rows


def run_sweep(
    scenario: Any,
    grid: Grid,
    trials: int,
    seed: int = 0,
    backend: str = "unicycle",
    controller: str | Sequence[str] | None = None,
    ray_address: str | None = None,
    chunk_size: int | None = None,
    memory_budget: int | None = None,
    return_metrics: bool = False,
    ray_init_kwargs: Mapping[str, Any] | None = None,
    progress: Callable[[int, int], None] | None = None,
    ray_gpus_per_cell: float = 0.0,
) -> SweepResult:
    """Run every cell of ``grid`` on ``scenario`` (see the module docstring).

    Args:
        scenario: the base :class:`~cbfkit_mj.hsr.scenario.Scenario`.
        grid: the :class:`Grid`; every cell is validated before anything runs.
        trials, seed: trials ``0 .. trials-1`` of ``seed`` in every cell.
        backend: as for :func:`cbfkit_mj.hsr.montecarlo.run_monte_carlo`.
        controller: ``None`` (default): every cell runs its scenario's ``controller.kind`` (the
            base scenario's, or the grid's ``controller.kind`` axis); one kind: that kind in
            every cell; several kinds: a ``controller.kind`` axis in front of the grid's (see
            :func:`with_controllers`; the result's ``grid`` includes it).
        ray_address: ``None`` runs the cells here, one after the other; otherwise each cell is a
            Ray task: ``"local"`` starts a private Ray on 127.0.0.1 (shut down at the end), any
            other value is passed to ``ray.init(address=...)`` (``"auto"``, ``"ray://host:10001"``).
            If Ray is already initialised in this process it is used as it is.
        chunk_size, memory_budget: per cell, see :func:`cbfkit_mj.scale.run_streaming`.
        return_metrics: keep every cell's per-trial metrics in the result.
        ray_init_kwargs: extra ``ray.init`` arguments (e.g. ``num_cpus``).
        progress: called as ``progress(done_cells, total_cells)``.
        ray_gpus_per_cell: GPUs each Ray task asks for (Ray hides the GPUs from tasks that ask
            for none, so a GPU sweep on Ray needs this >= 1; the cell shards over those it gets).
    """
    from cbfkit_mj._validate import one_of, positive_int

    trials = positive_int("trials", trials)
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer):
        raise ValueError(f"seed must be an integer, got {seed!r}")
    one_of("backend", backend, BACKENDS)
    grid, kind = with_controllers(grid, controller)
    if (
        isinstance(ray_gpus_per_cell, bool)
        or not isinstance(ray_gpus_per_cell, int | float)
        or not ray_gpus_per_cell >= 0
    ):
        raise ValueError(f"ray_gpus_per_cell must be a number >= 0, got {ray_gpus_per_cell!r}")
    check_grid(scenario, grid)
    cells = grid.cells()
    base = scenario.to_dict()
    args = (trials, int(seed), backend, kind, chunk_size, memory_budget, return_metrics)
    t0 = time.perf_counter()
    if ray_address is None:
        outs = []
        for i, cell in enumerate(cells):
            outs.append(run_cell(base, cell, *args))
            if progress is not None:
                progress(i + 1, len(cells))
        engine = "local"
    else:
        outs = _run_ray(
            run_cell,
            base,
            cells,
            args,
            ray_address,
            dict(ray_init_kwargs or {}),
            progress,
            float(ray_gpus_per_cell),
        )
        engine = "ray"
    wall = time.perf_counter() - t0
    rows = []
    for o in outs:
        row = dict(o["row"])
        row["steps_per_trial"] = o["summary"].get("steps_per_trial")
        rows.append(row)
    kinds = list(dict.fromkeys(str(r["controller"]) for r in rows))
    return SweepResult(
        grid=grid,
        cells=[o["cell"] for o in outs],
        rows=rows,
        metrics=[o["metrics"] for o in outs] if return_metrics else None,
        scenario_name=scenario.name,
        backend=backend,
        controller=", ".join(kinds),
        seed=int(seed),
        trials=trials,
        engine=engine,
        wall_s=wall,
    )


# --- command line ------------------------------------------------------------------------------


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {text!r}") from exc
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {text!r}")
    return v


def register(subparsers: Any) -> None:
    """Add the ``sweep`` subcommand to ``cbfkit-mj``."""
    from cbfkit_mj._paths import DEFAULT_SCENARIO

    p = subparsers.add_parser(
        "sweep",
        help="parameter sweep of an HSR scenario (locally or on Ray)",
        description="Run a Monte Carlo per cell of a grid of scenario parameters (controller "
        "alpha, horizon T, safety margin, human speed, ...) and write one table "
        "(CSV + Markdown) and plots of collision and goal rates.",
    )
    p.add_argument(
        "scenario",
        nargs="?",
        default=str(DEFAULT_SCENARIO),
        metavar="SCENARIO",
        help="scenario TOML (default: %(default)s)",
    )
    p.add_argument(
        "--grid",
        required=True,
        metavar="FILE",
        help="TOML or JSON file mapping dotted scenario fields to lists of values",
    )
    p.add_argument(
        "--trials", type=_positive_int, default=256, help="trials per cell (default: %(default)s)"
    )
    p.add_argument("--seed", type=int, default=0, help="random seed (default: %(default)s)")
    p.add_argument(
        "--backend", choices=BACKENDS, default="unicycle", help="physics (default: %(default)s)"
    )
    kinds = _controllers()
    p.add_argument(
        "--controller",
        choices=kinds,
        nargs="+",
        default=None,
        metavar="KIND",
        help=f"controller kind(s) ({', '.join(kinds)}): one runs in every "
        "cell, several add a controller.kind axis (default: each cell's "
        "controller.kind, i.e. the scenario's or the grid's)",
    )
    p.add_argument(
        "--chunk-size",
        type=_positive_int,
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
    from cbfkit_mj.cli import UsageError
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


__all__ = [
    "Grid",
    "DERIVED_FIELDS",
    "KIND_FIELD",
    "RESULT_COLUMNS",
    "SAFETY_KEYS",
    "SweepError",
    "SweepResult",
    "cell_row",
    "cell_scenario",
    "check_grid",
    "load_grid",
    "markdown_table",
    "parse_grid",
    "plot_rates",
    "register",
    "run_cell",
    "run_sweep",
    "start_local_ray",
    "wilson_interval",
    "with_controllers",
    "write_outputs",
]
