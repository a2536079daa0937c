"""One cell of a sweep (:func:`run_cell`, :func:`cell_row`) and the sweep (:func:`run_sweep`,
:class:`SweepResult`); see :mod:`cbfkit_mj.hsr.sweep` for the grid file and the outputs."""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from cbfkit_mj.hsr.closed_loop import BACKENDS
from cbfkit_mj.hsr.sweep.grid import (
    Grid,
    _plain,
    cell_scenario,
    check_grid,
    with_controllers,
)
from cbfkit_mj.hsr.sweep.outputs import _cell_text
from cbfkit_mj.hsr.sweep.ray import _run_ray
from cbfkit_mj.hsr.totals import wilson_interval

ENGINES = ("local", "ray")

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
    "safe_set_violations_robot_approaching",
    "speed_limit_violations",
    "tipped",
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
    "safe_set_violations_robot_approaching",
    "speed_limit_violations",
    "tipped",
)


# --- one cell ----------------------------------------------------------------------------------


def _number(v: Any) -> Any:
    """A summary value as plain JSON data (NumPy scalars and arrays unwrapped)."""
    if isinstance(v, np.ndarray | list | tuple):
        return [_number(x) for x in v]
    if isinstance(v, np.generic):
        return v.item()
    return v


def cell_row(summary: Mapping[str, Any]) -> dict[str, Any]:
    """The table columns (:data:`RESULT_COLUMNS`) of one cell from a Monte Carlo summary
    (:func:`cbfkit_mj.hsr.montecarlo.summarize` or
    :func:`cbfkit_mj.hsr.streaming.summarize_streaming`):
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
    worker). The ``unicycle`` and ``mjx`` backends run through
    :func:`cbfkit_mj.hsr.streaming.run_streaming`
    (sharded over the local devices, metrics only, no trajectories), ``mujoco`` through
    :func:`cbfkit_mj.hsr.montecarlo.run_monte_carlo`. Returns ``{"cell", "row", "summary"}`` and,
    with ``return_metrics``, ``"metrics"`` (per-trial NumPy arrays).
    """
    from cbfkit_mj.hsr.scenario import parse_scenario

    scenario = cell_scenario(parse_scenario(scenario_dict), cell)
    kind = scenario.controller.kind if controller is None else controller
    if backend == "mujoco":
        from cbfkit_mj.hsr.montecarlo import run_monte_carlo
        from cbfkit_mj.hsr.results import summarize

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
        from cbfkit_mj.hsr.streaming import run_streaming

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
        chunk_size, memory_budget: per cell, see :func:`cbfkit_mj.hsr.streaming.run_streaming`.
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


__all__ = [
    "ENGINES",
    "RESULT_COLUMNS",
    "SAFETY_KEYS",
    "SweepResult",
    "cell_row",
    "run_cell",
    "run_sweep",
]
