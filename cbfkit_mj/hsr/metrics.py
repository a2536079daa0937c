"""Per-trial metrics of the HSR closed loop: one table, from the scan carry to the summary.

Every metric is a row of :data:`METRICS`: its ``name``, a per-step ``signal`` of the true state
(:class:`StepSignals`), the ``reduce`` rule that folds the signal over the steps of a trial
(which fixes its dtype and initial value, :data:`REDUCTIONS`) and the ``summary`` entries it
contributes to a run's summary. Cross-metric per-trial predicates (a trial with an infeasible
QP that also collided, ...) are the rows of :data:`DERIVED`. Everything else derives from
these two tables:

- the scan carry :class:`TrialMetrics` (its fields, in table order), :func:`metrics0` and the
  per-step :func:`update_metrics`;
- the totals of a batch (:func:`trial_totals` on the devices, :func:`host_totals` on NumPy
  arrays): for every metric, by its kind, ``<name>.count`` (bool), ``<name>.sum`` and
  ``<name>.max`` (int), ``<name>.min``, ``<name>.max``, ``<name>.sum`` and ``<name>.finite``
  (float: ``min`` of all trials, ``max`` / ``sum`` / count of the finite values), and every
  derived total under its own name; they merge over chunks and devices by :func:`total_kind`;
- the summary numbers (:func:`summary_stats`), from those totals alone, so the Monte Carlo
  summary (:func:`cbfkit_mj.hsr.montecarlo.summarize`), the streaming summary
  (:func:`cbfkit_mj.scale.summarize_streaming`) and the Rerun batch statistics
  (:mod:`cbfkit_mj.recording`) agree by construction.

Distances are centre to centre [m] on the true robot and human positions (the controller sees
only the estimate); ``R`` is ``scenario.safe_distance``, the contact distance
``scenario.collision_distance`` (sum of radii).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from cbfkit_mj.hsr import constants as C
from cbfkit_mj.hsr.controller import FALLBACK_BRAKE, FALLBACK_GUARD
from cbfkit_mj.hsr.scenario import Scenario
from cbfkit_mj.qp.status import INACCURATE, INFEASIBLE
from cbfkit_mj.sweep import wilson_interval

Array = jax.Array

#: a barrier condition counts as broken when its shortfall exceeds this (in the row's units)
VIOLATION_TOL = 1e-4
#: a speed counts as over the limit above this multiple of ``robot.v_max``
SPEED_LIMIT_TOL = 1.01
#: a collision at a speed ``|v|`` above this [m/s] is the moving robot's
MOVING_SPEED = 0.02
#: infeasible steps before this time [s] come while the Kalman filter's velocity estimate still
#: settles from its prior (its gains settle to 5 % of their steady state in ~0.5 s at 100 Hz)
EARLY_S = 1.0


class StepSignals(NamedTuple):
    """What one control step shows the metrics (each ``()`` unless noted).

    ``t`` [s]; ``distance`` [m] true centre distance robot-human; ``touch`` base and human
    touched (engine contact, or ``distance`` below the contact distance); ``contact`` the
    engine's contact alone; ``goal`` the base centre within the goal tolerance;
    ``penetration`` [m] signed depth of the base's footprint beyond the corridor (``> 0``
    outside); ``speed`` [m/s] ``|v|``; ``status`` QP status; ``h (nb,)`` barrier values and
    ``violation (nb,)`` their conditions' shortfall at the applied input (order of
    ``BARRIER_NAMES``); ``fallback`` int32 the supervisor's branch (``FALLBACK_*`` of
    :mod:`cbfkit_mj.hsr.controller`); ``safe_distance`` ``R`` [m] and ``v_max`` [m/s] of the
    scenario.
    """

    t: Array
    distance: Array
    touch: Array
    contact: Array
    goal: Array
    penetration: Array
    speed: Array
    status: Array
    h: Array
    violation: Array
    fallback: Array
    safe_distance: float
    v_max: float


class Reduction(NamedTuple):
    """How a per-step signal folds into a per-trial value: ``kind`` of the result
    (``"bool"``, ``"int"`` (int32) or ``"float"`` (the state's dtype)), its ``initial`` value
    and ``fold(old, signal, t) -> new``."""

    kind: str
    initial: float
    fold: Callable[[Array, Array, Array], Array]


#: the reduction rules: ``any`` (the signal held at some step), ``count`` (steps at which it
#: held), ``min`` / ``max`` (extremum of a value; ``max`` of non-negative values from 0) and
#: ``first`` (the time [s] of the first step at which it held, ``inf`` if none)
REDUCTIONS: dict[str, Reduction] = {
    "any": Reduction("bool", False, lambda old, x, t: old | x),
    "count": Reduction("int", 0, lambda old, x, t: old + x.astype(jnp.int32)),
    "min": Reduction("float", math.inf, lambda old, x, t: jnp.minimum(old, x)),
    "max": Reduction("float", 0.0, lambda old, x, t: jnp.maximum(old, x)),
    "first": Reduction(
        "float", math.inf, lambda old, x, t: jnp.where(x & ~jnp.isfinite(old), t, old)
    ),
}


@dataclass(frozen=True)
class Metric:
    """One per-trial metric: ``name``, per-step ``signal(StepSignals) -> ()``, ``reduce`` (a
    key of :data:`REDUCTIONS`), ``summary``: ``(key, stat)`` pairs of the run summary (see
    :func:`summary_stats` for the stats) and ``doc`` (meaning and unit)."""

    name: str
    reduce: str
    signal: Callable[[StepSignals], Array]
    summary: tuple[tuple[str, str], ...]
    doc: str

    @property
    def kind(self) -> str:
        """``"bool"``, ``"int"`` or ``"float"``."""
        return REDUCTIONS[self.reduce].kind


METRICS: tuple[Metric, ...] = (
    Metric(
        "collision",
        "any",
        lambda s: s.touch,
        (("collisions", "count"), ("collision_rate", "rate")),
        "base and human touched (engine contact, or centre distance below the sum of radii) "
        "at some step",
    ),
    Metric(
        "contact",
        "any",
        lambda s: s.contact,
        (("contacts", "count"),),
        "the physics engine reported contact at some step",
    ),
    Metric(
        "goal_reached",
        "any",
        lambda s: s.goal,
        (("goal_reached", "count"), ("goal_reached_rate", "rate")),
        "the base centre came within the goal tolerance",
    ),
    Metric(
        "time_to_goal",
        "first",
        lambda s: s.goal,
        (("time_to_goal_mean", "finite_mean"), ("time_to_goal_max", "max")),
        "[s] first time within the goal tolerance (inf if never)",
    ),
    Metric(
        "min_distance",
        "min",
        lambda s: s.distance,
        (("min_distance", "min"), ("min_distance_mean", "mean")),
        "[m] smallest true centre distance",
    ),
    Metric(
        "corridor_violation",
        "any",
        lambda s: s.penetration > 0,
        (("corridor_violations", "count"),),
        "the base's footprint left the corridor",
    ),
    Metric(
        "corridor_penetration",
        "max",
        lambda s: jnp.maximum(s.penetration, 0.0),
        (("corridor_penetration_max", "max"),),
        "[m] how far the footprint went beyond the corridor at worst (0 if never)",
    ),
    Metric(
        "qp_infeasible_steps",
        "count",
        lambda s: s.status == INFEASIBLE,
        (
            ("qp_infeasible_steps", "sum"),
            ("qp_infeasible_steps_max", "max"),
            ("qp_infeasible_fraction", "step_fraction"),
        ),
        "steps with an infeasible QP",
    ),
    Metric(
        "qp_inaccurate_steps",
        "count",
        lambda s: s.status == INACCURATE,
        (("qp_inaccurate_steps", "sum"),),
        "steps with an inaccurate QP solution",
    ),
    Metric("max_speed", "max", lambda s: s.speed, (("max_speed", "max"),), "[m/s] largest |v|"),
    Metric(
        "qp_infeasible_ff_steps",
        "count",
        lambda s: (s.status == INFEASIBLE) & (s.h[0] < 0),
        (("qp_infeasible_ff_steps", "sum"),),
        "infeasible steps with h_ff < 0 (the future-focused CBF predicts contact within "
        "its horizon)",
    ),
    Metric(
        "qp_infeasible_wall_steps",
        "count",
        lambda s: (s.status == INFEASIBLE) & jnp.any(s.violation[1:5] > VIOLATION_TOL),
        (("qp_infeasible_wall_steps", "sum"),),
        "infeasible steps at which the applied input breaks a corridor condition "
        "(h_r1..h_r4) by more than VIOLATION_TOL",
    ),
    Metric(
        "qp_infeasible_speed_steps",
        "count",
        lambda s: (s.status == INFEASIBLE) & (s.violation[5] > VIOLATION_TOL),
        (("qp_infeasible_speed_steps", "sum"),),
        "infeasible steps at which the applied input breaks the speed-limit condition by "
        "more than VIOLATION_TOL",
    ),
    Metric(
        "qp_infeasible_first_t",
        "first",
        lambda s: s.status == INFEASIBLE,
        (("qp_infeasible_first_t_min", "min"),),
        "[s] time of the first infeasible step (inf if none)",
    ),
    Metric(
        "safe_set_violation",
        "any",
        lambda s: s.distance < s.safe_distance,
        (
            ("safe_set_violations", "count"),
            ("safe_set_violation_rate", "rate"),
            ("safe_set_violation_rate_ci95", "rate_ci95"),
        ),
        "the true centre distance went strictly below R at some step",
    ),
    Metric(
        "safe_set_violation_depth",
        "max",
        lambda s: jnp.maximum(s.safe_distance - s.distance, 0.0),
        (("safe_set_violation_depth_max", "max"),),
        "[m] deepest excursion below R, max over steps of max(R - distance, 0)",
    ),
    Metric(
        "speed_limit_violation",
        "any",
        lambda s: s.speed > SPEED_LIMIT_TOL * s.v_max,
        (("speed_limit_violations", "count"),),
        "|v| > SPEED_LIMIT_TOL * v_max at some step",
    ),
    Metric(
        "collision_robot_moving",
        "any",
        lambda s: s.touch & (s.speed > MOVING_SPEED),
        (("collisions_robot_moving", "count"),),
        "a collision at a step with |v| > MOVING_SPEED (the robot's fault, as opposed to a "
        "stopped robot being walked into)",
    ),
    Metric(
        "fallback_brake_steps",
        "count",
        lambda s: s.fallback == FALLBACK_BRAKE,
        (("fallback_brake_steps", "sum"),),
        "steps at which an infeasible QP made the base brake toward a stop",
    ),
    Metric(
        "guard_steps",
        "count",
        lambda s: s.fallback == FALLBACK_GUARD,
        (("guard_steps", "sum"),),
        "steps at which a person seen inside the safe distance limited the input",
    ),
)

METRIC_NAMES: tuple[str, ...] = tuple(m.name for m in METRICS)
_BY_NAME = {m.name: m for m in METRICS}


@dataclass(frozen=True)
class Derived:
    """A cross-metric per-trial value, totalled under ``name`` (also its summary key):
    ``value(metrics, xp) -> (B,)`` of the metrics ``needs`` (``xp`` is ``numpy`` or
    ``jax.numpy``), reduced over the trials by ``reduce``: ``"count"`` (trials where it holds)
    or ``"min"`` (smallest value; ``None`` in the summary where no trial has a finite one)."""

    name: str
    reduce: str
    needs: tuple[str, ...]
    value: Callable[[Mapping[str, Any], Any], Any]
    doc: str


DERIVED: tuple[Derived, ...] = (
    Derived(
        "qp_infeasible_trials",
        "count",
        ("qp_infeasible_steps",),
        lambda m, xp: m["qp_infeasible_steps"] > 0,
        "trials with an infeasible QP step",
    ),
    Derived(
        "collisions_in_infeasible_trials",
        "count",
        ("collision", "qp_infeasible_steps"),
        lambda m, xp: m["collision"] & (m["qp_infeasible_steps"] > 0),
        "trials with an infeasible QP step that collided",
    ),
    Derived(
        "qp_infeasible_min_distance",
        "min",
        ("min_distance", "qp_infeasible_steps"),
        lambda m, xp: xp.where(m["qp_infeasible_steps"] > 0, m["min_distance"], xp.inf),
        "[m] smallest minimum distance of the trials with an infeasible QP step",
    ),
    Derived(
        "qp_infeasible_early_trials",
        "count",
        ("qp_infeasible_first_t",),
        lambda m, xp: m["qp_infeasible_first_t"] < EARLY_S,
        "trials whose first infeasible step came before EARLY_S",
    ),
)

#: summary keys of :func:`summary_stats`, in order
SUMMARY_KEYS: tuple[str, ...] = (
    *(key for m in METRICS for key, _ in m.summary),
    *(d.name for d in DERIVED),
)

TrialMetrics = NamedTuple("TrialMetrics", [(m.name, Array) for m in METRICS])
TrialMetrics.__module__ = __name__
TrialMetrics.__doc__ = (
    "Per-trial results (each ``()`` per trial, ``(B,)`` batched), reduced over the steps of a "
    "trial; the rows of :data:`METRICS`:\n\n"
    + "\n".join(f"- ``{m.name}`` ({m.kind}, {m.reduce}): {m.doc}" for m in METRICS)
)


# --- the scan carry ----------------------------------------------------------------------------


def metrics0(dtype: Any) -> TrialMetrics:
    """The initial :class:`TrialMetrics` of a trial (float metrics in ``dtype``)."""
    dtypes = {"bool": jnp.bool_, "int": jnp.int32, "float": dtype}

    def init(m: Metric) -> Array:
        r = REDUCTIONS[m.reduce]
        return jnp.asarray(r.initial, dtypes[r.kind])

    return TrialMetrics(*(init(m) for m in METRICS))


def step_signals(
    scenario: Scenario,
    t: Array,
    robot: Array,
    human: Array,
    contact: Array,
    data: Mapping[str, Array],
) -> StepSignals:
    """The :class:`StepSignals` of one step: ``t ()`` [s], ``robot (4,)`` ``[x, y, v, theta]``
    of the axle midpoint and ``human (2,)`` [m] the true states, ``contact ()`` the engine's
    flag, ``data`` the controller's dict (``status``, ``h``, ``violation``, ``fallback``; a
    missing ``fallback`` counts as ``FALLBACK_NONE``)."""
    th = robot[3]
    centre = robot[:2] + C.BASE_OFFSET * jnp.stack([jnp.cos(th), jnp.sin(th)])
    dist = jnp.linalg.norm(centre - human)
    goal = jnp.linalg.norm(centre - jnp.asarray(scenario.goal.position)) <= scenario.goal.tolerance
    c = scenario.corridor
    rad = C.BASE_RADIUS
    pen = jnp.max(
        jnp.stack(
            [
                c.xmin - (centre[0] - rad),
                (centre[0] + rad) - c.xmax,
                c.ymin - (centre[1] - rad),
                (centre[1] + rad) - c.ymax,
            ]
        )
    )
    fallback = data.get("fallback")
    fallback = jnp.zeros((), jnp.int32) if fallback is None else fallback
    contact = jnp.asarray(contact, bool)
    return StepSignals(
        t=t,
        distance=dist,
        touch=contact | (dist < scenario.collision_distance),
        contact=contact,
        goal=goal,
        penetration=pen,
        speed=jnp.abs(robot[2]),
        status=data["status"],
        h=data["h"],
        violation=data["violation"],
        fallback=fallback,
        safe_distance=scenario.safe_distance,
        v_max=scenario.robot.v_max,
    )


def update_metrics(
    m: TrialMetrics,
    scenario: Scenario,
    t: Array,
    robot: Array,
    human: Array,
    contact: Array,
    data: Mapping[str, Array],
) -> tuple[TrialMetrics, Array]:
    """Fold one step into the metrics (arguments as :func:`step_signals`) -> (metrics,
    true centre distance ``()`` [m])."""
    s = step_signals(scenario, t, robot, human, contact, data)
    new = []
    for spec in METRICS:
        old = getattr(m, spec.name)
        x = spec.signal(s)
        new.append(REDUCTIONS[spec.reduce].fold(old, x, t).astype(old.dtype))
    return TrialMetrics(*new), s.distance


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
    "DERIVED",
    "EARLY_S",
    "METRICS",
    "METRIC_NAMES",
    "MOVING_SPEED",
    "REDUCTIONS",
    "SPEED_LIMIT_TOL",
    "SUMMARY_KEYS",
    "VIOLATION_TOL",
    "Derived",
    "Metric",
    "Reduction",
    "StepSignals",
    "TrialMetrics",
    "host_totals",
    "metrics0",
    "select_kept",
    "step_signals",
    "summary_stats",
    "total_kind",
    "trial_totals",
    "update_metrics",
    "wilson_interval",
    "worst_first",
]
