"""Totals and summary numbers of a batch of HSR trials, read off the metric table
(:data:`cbfkit_mj.hsr.metrics.METRICS`, :data:`~cbfkit_mj.hsr.metrics.DERIVED`).

- :func:`trial_totals` (on the devices) and :func:`host_totals` (on NumPy arrays): for every
  metric, by its kind, ``<name>.count`` (bool), ``<name>.sum`` and ``<name>.max`` (int),
  ``<name>.min``, ``<name>.max``, ``<name>.sum`` and ``<name>.finite`` (float), and every derived
  total under its own name; they merge over chunks and devices by :func:`total_kind`;
- :func:`summary_stats`: the summary numbers from those totals alone, so the Monte Carlo
  summary, the streaming summary and the Rerun batch statistics agree by construction;
  rates carry a 95 % Wilson score interval (:func:`wilson_interval`);
- :func:`select_kept` / :func:`worst_first`: which trials a run keeps (the worst by minimum
  distance and the first few).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import jax.numpy as jnp
import numpy as np

from cbfkit_mj.hsr.metrics import DERIVED, METRIC_NAMES, METRICS, Metric

_BY_NAME = {m.name: m for m in METRICS}


# --- totals ------------------------------------------------------------------------------------


def total_kind(name: str) -> str:
    """How a total merges over chunks and devices: ``"sum"``, ``"min"`` or ``"max"``."""
    if name.endswith(".min"):
        return "min"
    if name.endswith(".max"):
        return "max"
    for d in DERIVED:
        if d.name == name:
            return "min" if d.reduce == "min" else "sum"
    return "sum"


def merge_totals(acc: Mapping[str, Any] | None, new: Mapping[str, Any]) -> dict[str, Any]:
    """The totals of two disjoint sets of trials (``acc`` may be ``None``: ``new``), each key
    merged by its :func:`total_kind` (chunks of a streamed run, blocks of runs)."""
    if acc is None:
        return dict(new)
    merge = {"sum": lambda a, b: a + b, "min": min, "max": max}
    return {k: merge[total_kind(k)](acc[k], new[k]) for k in new}


def trial_totals(
    m: Mapping[str, Any],
    valid: Any,
    xp: Any = jnp,
    keepdims: bool = False,
    int_dtype: Any = None,
    float_dtype: Any = None,
) -> dict[str, Any]:
    """Totals of the trials with ``valid (B,)`` of per-trial metrics ``m`` (``{name: (B,)}``;
    names not in :data:`METRICS` are ignored, missing ones and the derived totals that need
    them are left out). ``xp``: ``jax.numpy`` (on the devices; ``keepdims=True`` gives ``(1,)``
    totals) or ``numpy``. Values are cast by the table's kind: bool, ``int_dtype`` (default
    int32), ``float_dtype`` (default: as given)."""
    int_dtype = xp.int32 if int_dtype is None else int_dtype

    def count(b: Any) -> Any:
        return xp.sum(xp.where(valid, b, False).astype(int_dtype), keepdims=keepdims)

    def fmin(x: Any) -> Any:
        return xp.min(xp.where(valid, x, xp.inf), keepdims=keepdims)

    cast: dict[str, Any] = {}
    out: dict[str, Any] = {"trials": count(xp.ones_like(valid))}
    for spec in METRICS:
        if spec.name not in m:
            continue
        x = m[spec.name]
        name = spec.name
        if spec.kind == "bool":
            x = x.astype(bool)
            out[f"{name}.count"] = count(x)
        elif spec.kind == "int":
            x = x.astype(int_dtype)
            out[f"{name}.sum"] = xp.sum(xp.where(valid, x, 0), keepdims=keepdims)
            out[f"{name}.max"] = xp.max(
                xp.where(valid, x, xp.iinfo(x.dtype).min), keepdims=keepdims
            )
        else:
            x = x if float_dtype is None else x.astype(float_dtype)
            fin = valid & xp.isfinite(x)
            out[f"{name}.min"] = fmin(x)
            out[f"{name}.max"] = xp.max(xp.where(fin, x, -xp.inf), keepdims=keepdims)
            out[f"{name}.sum"] = xp.sum(xp.where(fin, x, 0.0), keepdims=keepdims)
            out[f"{name}.finite"] = count(fin)
        cast[name] = x
    for d in DERIVED:
        if all(n in cast for n in d.needs):
            v = d.value(cast, xp)
            out[d.name] = count(v) if d.reduce == "count" else fmin(v)
    return out


def host_totals(m: Mapping[str, Any]) -> dict[str, int | float]:
    """:func:`trial_totals` of every trial of NumPy per-trial metrics (``(B,)`` each, any
    numeric dtype), as Python numbers (int64 / float64 sums)."""
    arrays = {k: np.asarray(v).reshape(-1) for k, v in m.items() if k in _BY_NAME}
    if not arrays:
        raise ValueError(f"m must hold at least one of {METRIC_NAMES}, got {sorted(m)}")
    n = next(iter(arrays.values())).shape[0]
    tot = trial_totals(arrays, np.ones(n, bool), np, int_dtype=np.int64, float_dtype=np.float64)
    return {
        k: (int(v) if np.issubdtype(np.asarray(v).dtype, np.integer) else float(v))
        for k, v in tot.items()
    }


# --- the summary -------------------------------------------------------------------------------


def wilson_interval(successes: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """95 % Wilson score interval of a binomial rate ``successes / n``."""
    if n <= 0:
        return (math.nan, math.nan)
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


_MISSING = object()


def _finite_or_none(v: float) -> float | None:
    return float(v) if math.isfinite(v) else None


def _stat(
    stat: str, spec: Metric, t: Mapping[str, Any], n: int, steps_per_trial: int | None
) -> Any:
    """One summary number of metric ``spec`` from totals ``t`` of ``n`` trials."""
    name = spec.name
    needs = {
        "count": ".count",
        "rate": ".count",
        "rate_ci95": ".count",
        "sum": ".sum",
        "step_fraction": ".sum",
        "max": ".max",
        "min": ".min",
        "mean": ".sum",
        "finite_mean": ".sum",
    }[stat]
    if f"{name}{needs}" not in t or (stat == "step_fraction" and not steps_per_trial):
        return _MISSING
    if stat == "count":
        return int(t[f"{name}.count"])
    if stat == "rate":
        return t[f"{name}.count"] / n
    if stat == "rate_ci95":
        return list(wilson_interval(int(t[f"{name}.count"]), n))
    if stat == "sum":
        return int(t[f"{name}.sum"])
    if stat == "step_fraction":
        return t[f"{name}.sum"] / (n * steps_per_trial)
    if stat == "max":
        v = t[f"{name}.max"]
        return int(v) if spec.kind == "int" else _finite_or_none(v)
    if stat == "min":
        return _finite_or_none(t[f"{name}.min"])
    if stat == "mean":
        return t[f"{name}.sum"] / n
    finite = int(t[f"{name}.finite"])  # finite_mean: over the trials where it is finite
    return t[f"{name}.sum"] / finite if finite else None


def summary_stats(totals: Mapping[str, Any], steps_per_trial: int | None = None) -> dict[str, Any]:
    """The summary numbers of a run from its totals (:func:`trial_totals` /
    :func:`host_totals`, merged): for every ``(key, stat)`` of :data:`METRICS` whose totals are
    present, and every derived total. Stats: ``count`` (trials where a bool metric held),
    ``rate`` (``count / trials``), ``rate_ci95`` (``[lo, hi]``, the 95 % Wilson score interval
    of that rate), ``sum``, ``max`` / ``min`` (``None`` where no trial has a finite value),
    ``mean`` (over all trials), ``finite_mean`` (over the trials with a finite value, ``None``
    if none) and ``step_fraction`` (``sum / (trials * steps_per_trial)``, left out without
    ``steps_per_trial``)."""
    n = int(totals["trials"])
    out: dict[str, Any] = {}
    for spec in METRICS:
        for key, stat in spec.summary:
            v = _stat(stat, spec, totals, n, steps_per_trial)
            if v is not _MISSING:
                out[key] = v
    for d in DERIVED:
        if d.name in totals:
            v = totals[d.name]
            out[d.name] = int(v) if d.reduce == "count" else _finite_or_none(v)
    return out


# --- kept trials -------------------------------------------------------------------------------


def worst_first(min_distance: np.ndarray, index: np.ndarray) -> np.ndarray:
    """Positions ``(N,)`` ordering trials by minimum distance, smallest first, ties by trial
    index ``index (N,)``."""
    return np.lexsort((np.asarray(index), np.asarray(min_distance)))


def select_kept(
    min_distance: np.ndarray, index: np.ndarray, keep_worst: int, keep_sample: int, first: int = 0
) -> np.ndarray:
    """Positions (into ``index (N,)``) of the trials to keep: the ``keep_worst`` smallest
    minimum distances ``min_distance (N,)`` [m] (ties by trial index) and the trials
    ``first .. first + keep_sample - 1``, in trial order."""
    index = np.asarray(index)
    pick = set(worst_first(min_distance, index)[:keep_worst].tolist())
    pick |= set(np.nonzero(index < first + keep_sample)[0].tolist())
    return np.asarray(sorted(pick, key=lambda i: index[i]), dtype=np.int64)


__all__ = [
    "host_totals",
    "merge_totals",
    "select_kept",
    "summary_stats",
    "total_kind",
    "trial_totals",
    "wilson_interval",
    "worst_first",
]
