"""Argument checks at the edge of the public API (never inside traced code).

Each check raises ``ValueError`` naming the argument and the value it received, so a user sees
``dt must be > 0, got -0.01`` instead of a NaN or an error deep inside JAX.
"""

from __future__ import annotations

from typing import Any

import numpy as np


def _short(value: Any) -> str:
    text = (
        np.array2string(np.asarray(value), threshold=12, precision=4)
        if _is_arraylike(value)
        else repr(value)
    )
    return text if len(text) < 200 else text[:197] + "..."


def _is_arraylike(value: Any) -> bool:
    return hasattr(value, "shape") or isinstance(value, list | tuple)


def as_array(
    name: str, value: Any, shape: tuple[int | str | None, ...] | None = None, finite: bool = True
) -> np.ndarray:
    """Return ``value`` as a float NumPy array, checking its shape and finiteness.

    ``shape`` may contain ``None`` or a dimension's name (a ``str``, e.g. ``"n"``) for any size
    along that axis; the error message shows the name (``None`` as ``"any"``).
    """
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a numeric array, got {_short(value)}") from exc
    if shape is not None:
        ok = arr.ndim == len(shape) and all(
            s is None or isinstance(s, str) or s == a
            for s, a in zip(shape, arr.shape, strict=False)
        )
        if not ok:
            raise ValueError(f"{name} must have shape {shape_text(shape)}, got shape {arr.shape}")
    if finite and not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {_short(arr)}")
    return arr


def shape_text(shape: tuple[int | str | None, ...]) -> str:
    """``shape`` for a message, with ``None`` as ``any``: ``(4, 4)``, ``(B, 4)``, ``(any)``."""
    return "(" + ", ".join("any" if s is None else str(s) for s in shape) + ")"


def traced(value: Any) -> bool:
    """Whether ``value`` is a JAX tracer (a value inside a compiled program, e.g. a scenario
    field of :mod:`cbfkit_mj.hsr.scenario_params`): it has no value to check here and was
    checked where it was made; the number validators pass it through unchanged."""
    return any(c.__name__ == "Tracer" for c in type(value).__mro__)


def finite(name: str, value: Any) -> float:
    """Check ``value`` is a finite number."""
    if traced(value):
        return value
    try:
        v = float(value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a finite number, got {value!r}") from exc
    if not np.isfinite(v):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    return v


def nonnegative(name: str, value: Any) -> float:
    """Check ``value`` is a finite number >= 0."""
    v = finite(name, value)
    if traced(v):
        return v
    if v < 0:
        raise ValueError(f"{name} must be >= 0, got {value!r}")
    return v


def probability(name: str, value: Any) -> float:
    """Check ``value`` is a probability in the open interval (0, 1)."""
    try:
        v = float(value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a probability in (0, 1), got {value!r}") from exc
    if not (0.0 < v < 1.0):
        raise ValueError(f"{name} must be a probability in (0, 1), got {value!r}")
    return v


def positive(name: str, value: Any) -> float:
    """Check ``value`` is a finite number > 0."""
    if traced(value):
        return value
    try:
        v = float(value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a number > 0, got {value!r}") from exc
    if not np.isfinite(v) or v <= 0:
        raise ValueError(f"{name} must be > 0, got {value!r}")
    return v


def positive_int(name: str, value: Any) -> int:
    """Check ``value`` is an integer >= 1."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
        raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
    return int(value)


def one_of(name: str, value: Any, choices: tuple[str, ...]) -> str:
    """Check ``value`` is one of ``choices``."""
    if value not in choices:
        raise ValueError(f"{name} must be one of {choices}, got {value!r}")
    return value
