"""Typed parameters of a generated model: ``"name: type"`` keys and their default values."""

from __future__ import annotations

import keyword
from typing import Any

from ._expressions import CONSTANTS, FUNCTIONS, PARAM_TYPES, RESERVED, CodegenError, Param


def parse_param(field_name: str, key: Any, value: Any) -> Param:
    """Parse a ``"name: type"`` key and its default value into a :class:`Param`."""
    if not isinstance(key, str):
        raise CodegenError(
            field_name, f"parameter keys must be strings like 'kp: float', got {key!r}"
        )
    name, sep, type_ = key.partition(":")
    name, type_ = name.strip(), type_.strip()
    if not name.isidentifier() or keyword.iskeyword(name):
        raise CodegenError(
            field_name, f"parameter name {name!r} (from key {key!r}) is not a valid identifier"
        )
    if name in RESERVED or name in FUNCTIONS or name in CONSTANTS or name.startswith("__"):
        raise CodegenError(
            field_name,
            f"parameter name {name!r} is reserved (it names the "
            "state, time, a function or the generated code's own "
            "variables)",
        )
    if not sep:
        type_ = "Array" if isinstance(value, list | tuple) else "float"
    aliases = {"jax.Array": "Array", "jnp.ndarray": "Array", "ndarray": "Array"}
    type_ = aliases.get(type_, type_)
    if type_ not in PARAM_TYPES:
        raise CodegenError(
            field_name, f"parameter {name!r} has type {type_!r}; supported types are {PARAM_TYPES}"
        )
    return Param(name, type_, _check_default(field_name, name, type_, value))


def _check_default(field_name: str, name: str, type_: str, value: Any) -> Any:
    if value is None:
        return None
    if type_ == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            raise CodegenError(field_name, f"parameter {name!r} is an int, got default {value!r}")
        return int(value)
    if type_ == "float":
        try:
            number = float(value)
        except (TypeError, ValueError):
            number = None
        if (
            isinstance(value, bool)
            or number is None
            or number != number
            or number in (float("inf"), float("-inf"))
        ):
            raise CodegenError(field_name, f"parameter {name!r} is a float, got default {value!r}")
        return number

    def to_tuple(v: Any) -> Any:
        if hasattr(v, "tolist"):
            v = v.tolist()
        if isinstance(v, list | tuple):
            return tuple(to_tuple(e) for e in v)
        if isinstance(v, bool) or not isinstance(v, int | float) or v != v:
            raise CodegenError(
                field_name, f"parameter {name!r} is an Array of numbers, got default {value!r}"
            )
        return float(v)

    out = to_tuple(value)
    if not isinstance(out, tuple) or not out:
        raise CodegenError(field_name, f"parameter {name!r} is an Array, got default {value!r}")
    return out
