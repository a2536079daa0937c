"""Sweep grids: a table of dotted scenario fields and their values, and the cells it makes.

A grid maps fields (``"controller.alpha"``, ``"human.speed"``, ``"controller.kind"``) to lists
of values; its cells are their Cartesian product, each a validated scenario
(:func:`cell_scenario`). See :mod:`cbfkit_mj.hsr.sweep` for the file format.
"""

from __future__ import annotations

import itertools
import json
import math
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

#: the grid field that picks a cell's controller (a scenario field)
KIND_FIELD = "controller.kind"


def _controllers() -> tuple[str, ...]:
    """The controller kinds (``cbfkit_mj.hsr.scenario.CONTROLLER_KINDS``, imported on first use:
    this module stays light to import)."""
    from cbfkit_mj.hsr.scenario import CONTROLLER_KINDS

    return CONTROLLER_KINDS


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
        return [
            dict(zip(self.fields, combo, strict=True)) for combo in itertools.product(*self.values)
        ]

    def __len__(self) -> int:
        return math.prod(len(v) for v in self.values)

    def to_dict(self) -> dict[str, list[Any]]:
        return {
            f: [_plain(v) for v in vals] for f, vals in zip(self.fields, self.values, strict=True)
        }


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
            raise SweepError(
                f"grid field must be 'table.field' (e.g. 'controller.alpha'), got {name!r}"
            )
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
        raise SweepError(
            f"grid file {str(p)!r} is not valid "
            f"{'JSON' if p.suffix.lower() == '.json' else 'TOML'} ({exc})"
        ) from exc
    return parse_grid(data)


# grid fields that are not scenario fields but set one: name -> (scenario field, doc)
DERIVED_FIELDS = {
    "controller.safe_distance": (
        "controller.safety_margin",
        "R of h_ff [m]: sets safety_margin = R - r_robot - r_human",
    ),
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
            raise ScenarioError(
                "controller.safe_distance",
                r,
                "cannot be swept together with controller.safety_margin",
            )
        if isinstance(r, bool) or not isinstance(r, int | float):
            raise ScenarioError("controller.safe_distance", r, "must be a number [m]")
        margin = float(r) - C.BASE_RADIUS - out.human.radius
        if not margin >= -1e-12:
            raise ScenarioError(
                "controller.safe_distance",
                r,
                f"must be >= r_robot + r_human = {C.BASE_RADIUS + out.human.radius:g} m",
            )
        out = replace(out, controller={"safety_margin": max(0.0, margin)})
    return out


def check_grid(scenario: Any, grid: Grid) -> list[Any]:
    """Every cell's scenario (validating them all before anything runs)."""
    return [cell_scenario(scenario, cell) for cell in grid.cells()]


def with_controllers(grid: Grid, controller: str | Sequence[str] | None) -> tuple[Grid, str | None]:
    """The grid and per-cell controller of a sweep run with ``controller``: ``None`` keeps the
    grid (each cell runs its scenario's ``controller.kind``: the base scenario's, or the grid's
    ``controller.kind`` axis); one kind runs it in every cell; a sequence of kinds adds a
    ``controller.kind`` axis in front. Raises :class:`SweepError` for an unknown kind, repeated
    kinds, or kinds given both here and in the grid."""
    if controller is None:
        return grid, None
    kinds = (controller,) if isinstance(controller, str) else tuple(controller)
    for k in kinds:
        if k not in _controllers():
            raise SweepError(f"controller must be one of {', '.join(_controllers())}, got {k!r}")
    if not kinds or len(set(kinds)) != len(kinds):
        raise SweepError(f"controller must name distinct kinds, got {list(kinds)!r}")
    if KIND_FIELD in grid.fields:
        raise SweepError(
            f"controller {list(kinds)!r} cannot be given together with the grid's "
            f"{KIND_FIELD} axis {list(grid.values[grid.fields.index(KIND_FIELD)])!r}"
        )
    if isinstance(controller, str):
        return grid, controller
    return Grid((KIND_FIELD, *grid.fields), (kinds, *grid.values)), None


__all__ = [
    "DERIVED_FIELDS",
    "KIND_FIELD",
    "Grid",
    "SweepError",
    "cell_scenario",
    "check_grid",
    "load_grid",
    "parse_grid",
    "with_controllers",
]
