"""The numeric fields of a scenario that the closed loop takes as traced values.

A compiled closed loop is keyed by its scenario. Cells of a sweep, falsification candidates and
repeated Monte Carlo calls often differ only in numbers (gains, margins, the human's ranges):
:func:`split` separates those numbers (:data:`TRACED_FIELDS`) from the rest of the scenario, so
the programs of :mod:`cbfkit_mj.hsr.closed_loop` are keyed by the *skeleton* (the scenario with
those fields at fixed placeholder values) and take the numbers as an argument: scenarios with the
same skeleton share one compiled program. :func:`join` puts the numbers (traced, inside the
program) back into the skeleton. The values are validated where the scenario is loaded; inside
the program the validators pass traced values through.

Fields outside the table (the corridor, the robot's limits, the timestep, the sensor noise whose
Kalman schedule is computed on the host, the LQR weights, the controller kind, ...) stay part of
the program's key: changing one compiles again.

The ``[[humans]]`` and ``[[robots]]`` entries (``scenario.humans``, ``scenario.robots``) are not
traced: :func:`split` and :func:`join` leave both tuples as they are, so they are part of the
skeleton (another crowd or fleet compiles again). The traced ``human.*`` fields are those of the
``[human]`` table, which moves the people only when the scenario has no ``[[humans]]`` entries
(with entries, the loop's people are the entries, fixed at load).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from cbfkit_mj.hsr.scenario import Scenario

#: ``(table, field)`` of the traced numeric fields: scalars, or ``(lo, hi)`` ranges
TRACED_FIELDS = (
    ("controller", "horizon"),
    ("controller", "safety_margin"),
    ("controller", "alpha"),
    ("controller", "speed_alpha"),
    ("controller", "sigma_bound"),
    ("human", "speed"),
    ("human", "crossing_time"),
    ("human", "aim_offset"),
    ("human", "approach_angle"),
    ("human", "start_delay"),
)


def _placeholder(value: Any) -> Any:
    return (1.0, 1.0) if isinstance(value, tuple) else 1.0


def split(scenario: Scenario) -> tuple[Scenario, dict[str, np.ndarray]]:
    """``(skeleton, params)``: the scenario with every :data:`TRACED_FIELDS` entry at a fixed
    placeholder (hashable: the programs' key), and those entries' values ``{"table.field":
    float32 array ()` or `(2,)}``."""
    values = {(t, n): getattr(getattr(scenario, t), n) for t, n in TRACED_FIELDS}
    params = {f"{t}.{n}": np.asarray(v, np.float32) for (t, n), v in values.items()}
    return _with_fields(scenario, {f: _placeholder(v) for f, v in values.items()}), params


def join(skeleton: Scenario, params: dict[str, Any]) -> Scenario:
    """The skeleton with the entries of ``params`` (traced values inside a program; ranges as
    ``(lo, hi)`` pairs of scalars) put back: the scenario the program computes with."""
    values = {}
    for table, name in TRACED_FIELDS:
        v = params[f"{table}.{name}"]
        was = getattr(getattr(skeleton, table), name)
        values[table, name] = (v[0], v[1]) if isinstance(was, tuple) else v
    return _with_fields(skeleton, values)


def _with_fields(scenario: Scenario, values: dict[tuple[str, str], Any]) -> Scenario:
    """``scenario`` with the fields ``{(table, field): value}`` replaced (no validation: the
    values may be placeholders or traced)."""
    tables: dict[str, dict[str, Any]] = {}
    for (table, name), value in values.items():
        tables.setdefault(table, {})[name] = value
    changes = {t: dataclasses.replace(getattr(scenario, t), **f) for t, f in tables.items()}
    return dataclasses.replace(scenario, **changes)


__all__ = ["TRACED_FIELDS", "join", "split"]
