"""Parameter sweeps of the HSR scenario: a grid of scenario overrides, one Monte Carlo per cell.

::

    cbfkit-mj sweep [SCENARIO] --grid GRID.toml --trials N --seed S --backend unicycle
                    [--controller cbf] [--ray ADDRESS | --ray local] [--ray-gpus N] --out DIR

The grid file (TOML or JSON) maps dotted scenario fields to lists of values; the sweep runs the
Cartesian product of the lists, in the file's order (the last field varies fastest)::

    "controller.alpha" = [0.5, 1.0, 2.0]
    "controller.horizon" = [1.0, 3.0]          # T of the future-focused CBF [s]
    "controller.safe_distance" = [0.5, 0.6]    # R of h_ff [m] (sets controller.safety_margin)
    "human.speed" = [[0.3, 0.6], [0.6, 0.9]]   # a range [lo, hi] per value (or one number)

(nested tables, ``[controller] alpha = [...]``, mean the same). Every cell is a validated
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
Wilson intervals, distances, QP infeasibility, wall time), ``sweep.json`` (the same plus the
grid and provenance) and, per swept field, ``rates_<field>.png``: collision rate and goal rate
against that field (mean over the other fields' cells, range as bars).
"""

from __future__ import annotations

import argparse
import csv
import itertools
import json
import math
import os
import time
import tomllib
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

ENGINES = ("local", "ray")
BACKENDS = ("mujoco", "mjx", "unicycle")
CONTROLLERS = ("cbf", "nominal")

# per-cell columns after the swept fields, in table order
RESULT_COLUMNS = (
    "trials", "collisions", "collision_rate", "collision_rate_lo", "collision_rate_hi",
    "goal_reached_rate", "goal_reached_rate_lo", "goal_reached_rate_hi", "min_distance",
    "min_distance_mean", "time_to_goal_mean", "corridor_violations", "qp_infeasible_trials",
    "qp_infeasible_fraction", "wall_s", "env_steps_per_s",
)


class SweepError(ValueError):
    """A bad grid file or grid value: the message names the field (or file) and the value."""


# --- the grid ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class Grid:
    """A sweep grid: ``fields`` (dotted scenario fields, ``"controller.alpha"``) and, for each,
    its ``values`` (a tuple of plain TOML/JSON values). ``cells()`` is their Cartesian product in
    order, the last field varying fastest."""

    fields: tuple[str, ...]
    values: tuple[tuple[Any, ...], ...]

    def cells(self) -> list[dict[str, Any]]:
        """Every cell as ``{field: value}``, ``len = prod(len(v) for v in values)``."""
        return [dict(zip(self.fields, combo, strict=True))
                for combo in itertools.product(*self.values)]

    def __len__(self) -> int:
        return math.prod(len(v) for v in self.values)

    def to_dict(self) -> dict[str, list[Any]]:
        return {f: [_plain(v) for v in vals] for f, vals in zip(self.fields, self.values,
                                                                  strict=True)}


def _plain(v: Any) -> Any:
    if isinstance(v, tuple | list):
        return [_plain(x) for x in v]
    return v


def _flatten(d: Mapping[str, Any], prefix: str = "") -> list[tuple[str, Any]]:
    out: list[tuple[str, Any]] = []
    for k, v in d.items():
        name = f"{prefix}.{k}" if prefix else str(k)
        if isinstance(v, Mapping):
            out.extend(_flatten(v, name))
        else:
            out.append((name, v))
    return out


def parse_grid(data: Mapping[str, Any]) -> Grid:
    """Validate a mapping ``{dotted field: [values]}`` (tables may nest) into a :class:`Grid`.

    Raises :class:`SweepError` for an empty grid, a field that is not ``table.field``, a value
    that is not a non-empty list, or repeated values of one field.
    """
    if not isinstance(data, Mapping):
        raise SweepError(f"grid must be a table of dotted fields, got {data!r}")
    items = _flatten(data)
    if not items:
        raise SweepError("grid must name at least one field, got an empty table")
    fields: list[str] = []
    values: list[tuple[Any, ...]] = []
    for name, vals in items:
        if name.count(".") != 1 or not all(name.split(".")):
            raise SweepError(f"grid field must be 'table.field' (e.g. 'controller.alpha'), "
                             f"got {name!r}")
        if name in fields:
            raise SweepError(f"grid field {name!r} is given twice")
        if not isinstance(vals, list) or not vals:
            raise SweepError(f"grid.{name} must be a non-empty list of values, got {vals!r}")
        frozen = tuple(_freeze(v) for v in vals)
        if len(set(map(repr, frozen))) != len(frozen):
            raise SweepError(f"grid.{name} has repeated values, got {vals!r}")
        fields.append(name)
        values.append(frozen)
    return Grid(tuple(fields), tuple(values))


def _freeze(v: Any) -> Any:
    return tuple(_freeze(x) for x in v) if isinstance(v, list | tuple) else v


def load_grid(path: str | Path) -> Grid:
    """Read a grid file: ``.json`` as JSON, anything else as TOML (see :func:`parse_grid`)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise SweepError(f"grid file {str(p)!r} cannot be read ({exc})") from exc
    try:
        data = json.loads(text) if p.suffix.lower() == ".json" else tomllib.loads(text)
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as exc:
        raise SweepError(f"grid file {str(p)!r} is not valid "
                         f"{'JSON' if p.suffix.lower() == '.json' else 'TOML'} ({exc})") from exc
    return parse_grid(data)


# grid fields that are not scenario fields but set one: name -> (scenario field, doc)
DERIVED_FIELDS = {
    "controller.safe_distance": ("controller.safety_margin",
                                 "R of h_ff [m]: sets safety_margin = R - r_robot - r_human"),
}


def cell_scenario(scenario: Any, cell: Mapping[str, Any]) -> Any:
    """``scenario`` with the cell's dotted fields replaced, validated again (a bad value raises
    :class:`~cbfkit_mj.hsr.scenario.ScenarioError` naming the field).

    ``controller.safe_distance`` (the ``R`` of ``h_ff`` [m], see :data:`DERIVED_FIELDS`) sets
    ``controller.safety_margin = R - r_robot - r_human`` with the cell's human radius; it must
    leave the margin ``>= 0`` and cannot be swept together with ``controller.safety_margin``.
    """
    from cbfkit_mj.hsr import constants as C
    from cbfkit_mj.hsr.scenario import ScenarioError, replace

    tables: dict[str, dict[str, Any]] = {}
    derived = {}
    for name, value in cell.items():
        if name in DERIVED_FIELDS:
            derived[name] = _plain(value)
            continue
        table, key = name.split(".")
        tables.setdefault(table, {})[key] = _plain(value)
    out = replace(scenario, **tables)
    if "controller.safe_distance" in derived:
        r = derived["controller.safe_distance"]
        if "safety_margin" in tables.get("controller", {}):
            raise ScenarioError("controller.safe_distance", r,
                                "cannot be swept together with controller.safety_margin")
        if isinstance(r, bool) or not isinstance(r, int | float):
            raise ScenarioError("controller.safe_distance", r, "must be a number [m]")
        margin = float(r) - C.BASE_RADIUS - out.human.radius
        if not margin >= -1e-12:
            raise ScenarioError("controller.safe_distance", r,
                                f"must be >= r_robot + r_human = "
                                f"{C.BASE_RADIUS + out.human.radius:g} m")
        out = replace(out, controller={"safety_margin": max(0.0, margin)})
    return out


def check_grid(scenario: Any, grid: Grid) -> list[Any]:
    """Every cell's scenario (validating them all before anything runs)."""
    return [cell_scenario(scenario, cell) for cell in grid.cells()]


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


def cell_row(summary: Mapping[str, Any]) -> dict[str, Any]:
    """The table columns (:data:`RESULT_COLUMNS`) of one cell from a Monte Carlo summary
    (:func:`cbfkit_mj.hsr.montecarlo.summarize` or :func:`cbfkit_mj.scale.summarize_streaming`)."""
    n = int(summary["trials"])
    c_lo, c_hi = wilson_interval(int(summary["collisions"]), n)
    g_lo, g_hi = wilson_interval(int(summary["goal_reached"]), n)
    return {
        "trials": n,
        "collisions": int(summary["collisions"]),
        "collision_rate": float(summary["collision_rate"]),
        "collision_rate_lo": c_lo,
        "collision_rate_hi": c_hi,
        "goal_reached_rate": float(summary["goal_reached_rate"]),
        "goal_reached_rate_lo": g_lo,
        "goal_reached_rate_hi": g_hi,
        "min_distance": float(summary["min_distance"]),
        "min_distance_mean": float(summary["min_distance_mean"]),
        "time_to_goal_mean": summary["time_to_goal_mean"],
        "corridor_violations": int(summary["corridor_violations"]),
        "qp_infeasible_trials": int(summary["qp_infeasible_trials"]),
        "qp_infeasible_fraction": float(summary["qp_infeasible_fraction"]),
        "wall_s": float(summary["wall_s"]),
        "env_steps_per_s": float(summary["env_steps_per_s"]),
    }


def run_cell(scenario_dict: Mapping[str, Any], cell: Mapping[str, Any], trials: int, seed: int,
             backend: str, controller: str, chunk_size: int | None = None,
             memory_budget: int | None = None, return_metrics: bool = False) -> dict[str, Any]:
    """Run one cell: trials ``0 .. trials-1`` of ``seed`` on the cell's scenario.

    ``scenario_dict`` is ``Scenario.to_dict()`` (plain data, so the call can travel to a Ray
    worker). The ``unicycle`` and ``mjx`` backends run through :func:`cbfkit_mj.scale.run_streaming`
    (sharded over the local devices, metrics only, no trajectories), ``mujoco`` through
    :func:`cbfkit_mj.hsr.montecarlo.run_monte_carlo`. Returns ``{"cell", "row", "summary"}`` and,
    with ``return_metrics``, ``"metrics"`` (per-trial NumPy arrays).
    """
    from cbfkit_mj.hsr.scenario import parse_scenario

    scenario = cell_scenario(parse_scenario(scenario_dict), cell)
    if backend == "mujoco":
        from cbfkit_mj.hsr.montecarlo import run_monte_carlo, summarize

        result = run_monte_carlo(scenario, trials, seed=seed, backend=backend,
                                 controller=controller, chunk_size=chunk_size, keep_worst=0,
                                 keep_sample=0)
        summary = summarize(result)
        metrics = result.metrics
    else:
        from cbfkit_mj.scale import run_streaming

        result = run_streaming(scenario, trials, seed=seed, backend=backend,
                               controller=controller, chunk_size=chunk_size,
                               memory_budget=memory_budget, keep_worst=0, keep_sample=0)
        summary = result.summary()
        metrics = result.metrics
    out: dict[str, Any] = {"cell": {k: _plain(v) for k, v in cell.items()},
                           "row": cell_row(summary),
                           "summary": {k: v for k, v in summary.items()
                                       if not isinstance(v, np.ndarray)}}
    if return_metrics:
        out["metrics"] = {k: np.asarray(v) for k, v in metrics.items()}
    return out


# --- the sweep ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class SweepResult:
    """A finished sweep: the ``grid``, one ``cells[i]`` dict and ``rows[i]`` table row per cell
    (in :meth:`Grid.cells` order), per-cell ``metrics`` (per-trial arrays, when asked for),
    ``engine``, ``wall_s`` of the whole sweep and ``trials_per_s`` over it."""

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
        rows = [[_cell_text(c[f]) for f in self.grid.fields] + [r[k] for k in RESULT_COLUMNS]
                for c, r in zip(self.cells, self.rows, strict=True)]
        return header, rows


def _cell_text(v: Any) -> Any:
    if isinstance(v, list | tuple):
        return "[" + ", ".join(str(x) for x in v) + "]"
    return v


def run_sweep(scenario: Any, grid: Grid, trials: int, seed: int = 0, backend: str = "unicycle",
              controller: str = "cbf", ray_address: str | None = None,
              chunk_size: int | None = None, memory_budget: int | None = None,
              return_metrics: bool = False, ray_init_kwargs: Mapping[str, Any] | None = None,
              progress: Callable[[int, int], None] | None = None,
              ray_gpus_per_cell: float = 0.0) -> SweepResult:
    """Run every cell of ``grid`` on ``scenario`` (see the module docstring).

    Args:
        scenario: the base :class:`~cbfkit_mj.hsr.scenario.Scenario`.
        grid: the :class:`Grid`; every cell is validated before anything runs.
        trials, seed: trials ``0 .. trials-1`` of ``seed`` in every cell.
        backend, controller: as for :func:`cbfkit_mj.hsr.montecarlo.run_monte_carlo`.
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
    one_of("controller", controller, CONTROLLERS)
    if isinstance(ray_gpus_per_cell, bool) or not isinstance(ray_gpus_per_cell, int | float) \
            or not ray_gpus_per_cell >= 0:
        raise ValueError(f"ray_gpus_per_cell must be a number >= 0, got {ray_gpus_per_cell!r}")
    check_grid(scenario, grid)
    cells = grid.cells()
    base = scenario.to_dict()
    args = (trials, int(seed), backend, controller, chunk_size, memory_budget, return_metrics)
    t0 = time.perf_counter()
    if ray_address is None:
        outs = []
        for i, cell in enumerate(cells):
            outs.append(run_cell(base, cell, *args))
            if progress is not None:
                progress(i + 1, len(cells))
        engine = "local"
    else:
        outs = _run_ray(base, cells, args, ray_address, dict(ray_init_kwargs or {}), progress,
                        float(ray_gpus_per_cell))
        engine = "ray"
    wall = time.perf_counter() - t0
    rows = []
    for o in outs:
        row = dict(o["row"])
        row["steps_per_trial"] = o["summary"].get("steps_per_trial")
        rows.append(row)
    return SweepResult(
        grid=grid, cells=[o["cell"] for o in outs], rows=rows,
        metrics=[o["metrics"] for o in outs] if return_metrics else None,
        scenario_name=scenario.name, backend=backend, controller=controller, seed=int(seed),
        trials=trials, engine=engine, wall_s=wall)


def _import_ray() -> Any:
    try:
        import ray
    except ModuleNotFoundError as exc:  # pragma: no cover - ray is the 'cluster' extra
        raise SweepError("--ray needs the 'ray' package (pip install 'cbfkit-mj[cluster]')") \
            from exc
    return ray


# Ray takes 127.0.0.1 for a mistake and swaps in the machine's external address, on which its
# daemons then listen, unless "clusters" are off (as Ray does on macOS and Windows): then every
# daemon binds loopback only.
_RAY_CLUSTER_ENV = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"


def start_local_ray(num_cpus: int | None = None, **init_kwargs: Any) -> Any:
    """Start a private single-node Ray on this machine, every daemon bound to 127.0.0.1 (no
    dashboard, nothing reachable from the network). Returns the ``ray.init`` context; stop it
    with ``ray.shutdown()``. ``init_kwargs`` go to ``ray.init``."""
    ray = _import_ray()
    from ray._private import ray_constants

    kwargs: dict[str, Any] = {"address": "local", "include_dashboard": False,
                              "log_to_driver": False, "_node_ip_address": "127.0.0.1"}
    if num_cpus is not None:
        kwargs["num_cpus"] = int(num_cpus)
    kwargs.update(init_kwargs)
    saved_env = os.environ.get(_RAY_CLUSTER_ENV)
    saved_const = ray_constants.ENABLE_RAY_CLUSTER
    os.environ[_RAY_CLUSTER_ENV] = "0"  # read by the daemons Ray starts
    ray_constants.ENABLE_RAY_CLUSTER = False  # read by this process (Ray already imported)
    try:
        with warnings.catch_warnings():
            # Ray starts its daemons by fork + exec; JAX warns about any fork once it runs
            warnings.filterwarnings("ignore", message=r"os\.fork\(\) was called",
                                    category=RuntimeWarning)
            return ray.init(**kwargs)
    finally:
        ray_constants.ENABLE_RAY_CLUSTER = saved_const
        if saved_env is None:
            os.environ.pop(_RAY_CLUSTER_ENV, None)
        else:
            os.environ[_RAY_CLUSTER_ENV] = saved_env


def _run_ray(base: dict[str, Any], cells: list[dict[str, Any]], args: tuple,
             address: str, init_kwargs: dict[str, Any],
             progress: Callable[[int, int], None] | None, gpus: float = 0.0
             ) -> list[dict[str, Any]]:
    ray = _import_ray()
    started = False
    if not ray.is_initialized():
        if address == "local":
            start_local_ray(**init_kwargs)
        else:
            with warnings.catch_warnings():
                warnings.filterwarnings("ignore", message=r"os\.fork\(\) was called",
                                        category=RuntimeWarning)
                ray.init(**{"address": address, "log_to_driver": False, **init_kwargs})
        started = True
    try:
        remote = ray.remote(num_cpus=1, num_gpus=gpus)(run_cell)
        pending = {remote.remote(base, cell, *args): i for i, cell in enumerate(cells)}
        outs: list[dict[str, Any] | None] = [None] * len(cells)
        refs = list(pending)
        done = 0
        while refs:
            ready, refs = ray.wait(refs, num_returns=1)
            for ref in ready:
                outs[pending[ref]] = ray.get(ref)
                done += 1
                if progress is not None:
                    progress(done, len(cells))
        return [o for o in outs if o is not None]
    finally:
        if started:
            ray.shutdown()


# --- outputs -----------------------------------------------------------------------------------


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


def plot_rates(result: SweepResult, out_dir: str | Path) -> list[Path]:
    """One PNG per swept field: collision rate and goal rate against its values (mean over the
    other fields' cells; bars span their min..max). Returns the paths written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    paths = []
    for j, name in enumerate(result.grid.fields):
        values = result.grid.values[j]
        x, labels = _axis(values)
        fig, ax = plt.subplots(figsize=(5.0, 3.4), dpi=110)
        for key, colour, label in (("collision_rate", "tab:red", "collision rate"),
                                   ("goal_reached_rate", "tab:green", "goal rate")):
            mean, lo, hi = [], [], []
            for v in values:
                rates = [r[key] for c, r in zip(result.cells, result.rows, strict=True)
                         if repr(_freeze(c[name])) == repr(v)]
                mean.append(float(np.mean(rates)))
                lo.append(float(np.min(rates)))
                hi.append(float(np.max(rates)))
            m = np.asarray(mean)
            ax.errorbar(x, m, yerr=[m - np.asarray(lo), np.asarray(hi) - m], color=colour,
                        marker="o", capsize=3, label=label)
        ax.set_xlabel(name)
        ax.set_ylabel("rate over trials")
        ax.set_ylim(-0.03, 1.03)
        if labels is not None:
            ax.set_xticks(x, labels)
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=8)
        ax.set_title(f"{result.scenario_name}: {result.controller}, {result.backend}, "
                     f"{result.trials} trials/cell", fontsize=9)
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
    title = (f"# Sweep of {result.scenario_name}\n\n{result.controller} controller, "
             f"{result.backend} backend, seed {result.seed}, {result.trials} trials per cell, "
             f"{len(rows)} cells, {result.engine} engine, {result.wall_s:.1f} s "
             f"({result.trials_per_s:.0f} trials/s)\n\n")
    (out / "sweep.md").write_text(title + markdown_table(header, rows))
    figures = plot_rates(result, out)
    report = {
        "scenario": result.scenario_name, "backend": result.backend,
        "controller": result.controller, "seed": result.seed, "trials": result.trials,
        "engine": result.engine, "grid": result.grid.to_dict(), "cells": len(rows),
        "wall_s": result.wall_s, "trials_per_s": result.trials_per_s,
        "env_steps_per_s": result.env_steps_per_s,
        "rows": [{**{f: c[f] for f in result.grid.fields}, **r}
                 for c, r in zip(result.cells, result.rows, strict=True)],
        "figures": [p.name for p in figures],
    }
    (out / "sweep.json").write_text(json.dumps(report, indent=2) + "\n")
    return report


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
        "sweep", help="parameter sweep of an HSR scenario (locally or on Ray)",
        description="Run a Monte Carlo per cell of a grid of scenario parameters (controller "
                    "alpha, horizon T, safety margin, human speed, ...) and write one table "
                    "(CSV + Markdown) and plots of collision and goal rates.")
    p.add_argument("scenario", nargs="?", default=str(DEFAULT_SCENARIO), metavar="SCENARIO",
                   help="scenario TOML (default: %(default)s)")
    p.add_argument("--grid", required=True, metavar="FILE",
                   help="TOML or JSON file mapping dotted scenario fields to lists of values")
    p.add_argument("--trials", type=_positive_int, default=256,
                   help="trials per cell (default: %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default: %(default)s)")
    p.add_argument("--backend", choices=BACKENDS, default="unicycle",
                   help="physics (default: %(default)s)")
    p.add_argument("--controller", choices=CONTROLLERS, default="cbf",
                   help="the CBF-QP or the nominal LQR alone (default: %(default)s)")
    p.add_argument("--chunk-size", type=_positive_int, default=None,
                   help="trials per compiled batch (default: from the memory budget)")
    p.add_argument("--memory-budget", type=float, default=None, metavar="GB",
                   help="memory a chunk may use on each device [GiB] (default: half the free "
                        "GPU memory, or a share of the host's)")
    p.add_argument("--ray", default=None, metavar="ADDRESS",
                   help="run the cells as Ray tasks: a cluster address, or 'local' to start a "
                        "private Ray on 127.0.0.1")
    p.add_argument("--ray-gpus", type=float, default=0.0, metavar="N",
                   help="GPUs each Ray task (cell) asks for (default: %(default)s)")
    p.add_argument("--out", default="out/sweep", metavar="DIR",
                   help="output directory (default: %(default)s)")
    p.add_argument("--quiet", action="store_true", help="print nothing but errors")
    p.set_defaults(func=_main)


def _main(args: argparse.Namespace) -> int:
    from cbfkit_mj.cli import UsageError
    from cbfkit_mj.hsr.scenario import ScenarioError, load_scenario

    try:
        scenario = load_scenario(args.scenario)
    except ScenarioError as exc:
        raise UsageError(f"scenario {args.scenario}: {exc}") from exc
    try:
        grid = load_grid(args.grid)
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
        result = run_sweep(scenario, grid, args.trials, seed=args.seed, backend=args.backend,
                           controller=args.controller, ray_address=args.ray,
                           chunk_size=args.chunk_size, memory_budget=budget, progress=show,
                           ray_gpus_per_cell=args.ray_gpus)
    except (SweepError, ValueError) as exc:
        raise UsageError(str(exc)) from exc
    report = write_outputs(result, out)
    if not args.quiet:
        print(markdown_table(*result.table()), end="")
        print(f"wrote {out / 'sweep.csv'}, {out / 'sweep.md'}, {out / 'sweep.json'}, "
              f"{len(report['figures'])} plots ({result.wall_s:.1f} s, "
              f"{result.trials_per_s:.0f} trials/s)")
    return 0


__all__ = [
    "Grid",
    "DERIVED_FIELDS",
    "RESULT_COLUMNS",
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
    "write_outputs",
]
