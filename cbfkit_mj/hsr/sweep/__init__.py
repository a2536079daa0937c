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
:mod:`cbfkit_mj.hsr.streaming` on the ``unicycle`` and ``mjx`` backends) or as Ray tasks (``--ray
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

The package: :mod:`~cbfkit_mj.hsr.sweep.grid` (the grid file and its cells),
:mod:`~cbfkit_mj.hsr.sweep.run` (one cell, the sweep), :mod:`~cbfkit_mj.hsr.sweep.ray` (cells as
Ray tasks), :mod:`~cbfkit_mj.hsr.sweep.outputs` (tables, report, plots) and
:mod:`~cbfkit_mj.hsr.sweep.cli` (``cbfkit-mj sweep``); this ``__init__`` re-exports the public API.
"""

from __future__ import annotations

from typing import Any

from cbfkit_mj.hsr.sweep.grid import (
    DERIVED_FIELDS,
    KIND_FIELD,
    Grid,
    SweepError,
    cell_scenario,
    check_grid,
    load_grid,
    parse_grid,
    with_controllers,
)
from cbfkit_mj.hsr.sweep.outputs import markdown_table, plot_rates, write_outputs
from cbfkit_mj.hsr.sweep.ray import start_local_ray
from cbfkit_mj.hsr.sweep.run import (
    ENGINES,
    RESULT_COLUMNS,
    SAFETY_KEYS,
    SweepResult,
    cell_row,
    run_cell,
    run_sweep,
)


def __getattr__(name: str) -> Any:
    if name == "CONTROLLERS":  # the controller kinds a sweep can run
        from cbfkit_mj.hsr.scenario import CONTROLLER_KINDS

        return CONTROLLER_KINDS
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "DERIVED_FIELDS",
    "ENGINES",
    "Grid",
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
    "run_cell",
    "run_sweep",
    "start_local_ray",
    "with_controllers",
    "write_outputs",
]
