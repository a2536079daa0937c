"""Per-trial metrics of the HSR closed loop: one table, from the scan carry to the summary.

Every metric is a row of :data:`METRICS`: its ``name``, a per-step ``signal`` of the true state
(:class:`StepSignals`), the ``reduce`` rule that folds the signal over the steps of a trial
(which fixes its dtype and initial value, :data:`REDUCTIONS`) and the ``summary`` entries it
contributes to a run's summary. Cross-metric per-trial predicates (a trial with an infeasible
QP that also collided, ...) are the rows of :data:`DERIVED`. Everything else derives from
these two tables:

- the scan carry :class:`TrialMetrics` (its fields, in table order), :func:`metrics0` and the
  per-step :func:`update_metrics`;
- the totals of a batch and the summary numbers read from them alone
  (:mod:`cbfkit_mj.hsr.totals`), so the Monte Carlo summary, the streaming summary and the
  Rerun batch statistics agree by construction.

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

from cbfkit_mj.hsr.agent_metrics import AgentMetrics, agents0
from cbfkit_mj.hsr.obstacles import num_obstacles, num_robots
from cbfkit_mj.hsr.scenario import Scenario
from cbfkit_mj.hsr.step_signals import (
    MOVING_SPEED,
    SPEED_LIMIT_TOL,
    TIP_ANGLE,
    VIOLATION_TOL,
    StepSignals,
    step_signals,
)

Array = jax.Array

#: infeasible steps before this time [s] come while the Kalman filter's velocity estimate still
#: settles from its prior (its gains settle to 5 % of their steady state in ~0.5 s at 100 Hz)
EARLY_S = 1.0


class Reduction(NamedTuple):
    """How a per-step signal folds into a per-trial value: ``kind`` of the result
    (``"bool"``, ``"int"`` (int32) or ``"float"`` (the state's dtype)), its ``initial`` value
    and ``fold(old, signal, t) -> new``."""

    kind: str
    initial: float
    fold: Callable[[Array, Array, Array], Array]


#: the reduction rules: ``any`` (the signal held at some step), ``count`` (steps at which it
#: held), ``min`` / ``max`` (extremum of a value; ``max`` of non-negative values from 0),
#: ``first`` (the time [s] of the first step at which it held, ``inf`` if none) and ``last`` /
#: ``last_flag`` (the value / flag at the trial's final step)
REDUCTIONS: dict[str, Reduction] = {
    "any": Reduction("bool", False, lambda old, x, t: old | x),
    "count": Reduction("int", 0, lambda old, x, t: old + x.astype(jnp.int32)),
    "min": Reduction("float", math.inf, lambda old, x, t: jnp.minimum(old, x)),
    "max": Reduction("float", 0.0, lambda old, x, t: jnp.maximum(old, x)),
    "first": Reduction(
        "float", math.inf, lambda old, x, t: jnp.where(x & ~jnp.isfinite(old), t, old)
    ),
    "last": Reduction("float", 0.0, lambda old, x, t: x),
    "last_flag": Reduction("bool", False, lambda old, x, t: x),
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
        lambda s: s.infeasible,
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
        lambda s: s.inaccurate,
        (("qp_inaccurate_steps", "sum"),),
        "steps with an inaccurate QP solution",
    ),
    Metric("max_speed", "max", lambda s: s.speed, (("max_speed", "max"),), "[m/s] largest |v|"),
    Metric(
        "qp_infeasible_ff_steps",
        "count",
        lambda s: s.infeasible_ff,
        (("qp_infeasible_ff_steps", "sum"),),
        "infeasible steps with h_ff < 0 (the future-focused CBF predicts contact within "
        "its horizon)",
    ),
    Metric(
        "qp_infeasible_wall_steps",
        "count",
        lambda s: s.infeasible_wall,
        (("qp_infeasible_wall_steps", "sum"),),
        "infeasible steps at which the applied input breaks a corridor condition "
        "(h_r1..h_r4) by more than VIOLATION_TOL",
    ),
    Metric(
        "qp_infeasible_speed_steps",
        "count",
        lambda s: s.infeasible_speed,
        (("qp_infeasible_speed_steps", "sum"),),
        "infeasible steps at which the applied input breaks the speed-limit condition by "
        "more than VIOLATION_TOL",
    ),
    Metric(
        "qp_infeasible_first_t",
        "first",
        lambda s: s.infeasible,
        (("qp_infeasible_first_t_min", "min"),),
        "[s] time of the first infeasible step (inf if none)",
    ),
    Metric(
        "safe_set_violation",
        "any",
        lambda s: s.safe_margin < 0,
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
        lambda s: jnp.maximum(-s.safe_margin, 0.0),
        (("safe_set_violation_depth_max", "max"),),
        "[m] deepest excursion below R, max over steps of max(R - distance, 0)",
    ),
    Metric(
        "safe_set_violation_approaching",
        "any",
        lambda s: s.approaching_violation,
        (("safe_set_violations_robot_approaching", "count"),),
        "the true centre distance was below R at some step while the robot drove toward that "
        "person or robot at more than MOVING_SPEED (its own velocity along the line to them: a "
        "breach its motion deepened, as opposed to being walked into)",
    ),
    Metric(
        "speed_limit_violation",
        "any",
        lambda s: s.over_speed,
        (("speed_limit_violations", "count"),),
        "|v| > SPEED_LIMIT_TOL * v_max at some step out of contact (at this and the previous "
        "step: a person pushing the base is not the base's speed)",
    ),
    Metric(
        "collision_robot_moving",
        "any",
        lambda s: s.moving_collision,
        (("collisions_robot_moving", "count"),),
        "a contact that began (the pair apart for CONTACT_GAP before) while the robot moved "
        "at |v| > MOVING_SPEED (its speed at the step before the contact: the robot's fault, "
        "as opposed to a stopped robot being walked into and pushed)",
    ),
    Metric(
        "collision_robot_approaching",
        "any",
        lambda s: s.approaching_collision,
        (("collisions_robot_approaching", "count"),),
        "a contact that began while the robot drove toward that person or robot at more than "
        "MOVING_SPEED (its velocity along the line to them at the step before the contact; a "
        "base pushed by a person moves away from them and is not counted)",
    ),
    Metric(
        "max_tilt",
        "max",
        lambda s: s.tilt,
        (("max_tilt", "max"),),
        "[rad] largest tilt of a base from upright (0 on the unicycle)",
    ),
    Metric(
        "tipped",
        "any",
        lambda s: s.tilt > TIP_ANGLE,
        (("tipped", "count"), ("tipped_rate_ci95", "rate_ci95")),
        "a base tilted past TIP_ANGLE from upright at some step: knocked over (a person "
        "walking into a standing base pushes it over rather than stopping)",
    ),
    Metric(
        "final_speed",
        "last",
        lambda s: s.speed,
        (),
        "[m/s] |v| at the trial's last step",
    ),
    Metric(
        "final_touch",
        "last_flag",
        lambda s: s.touch,
        (),
        "base and human touching at the trial's last step",
    ),
    Metric(
        "fallback_brake_steps",
        "count",
        lambda s: s.brake,
        (("fallback_brake_steps", "sum"),),
        "steps at which an infeasible QP made the base brake toward a stop",
    ),
    Metric(
        "guard_steps",
        "count",
        lambda s: s.guard,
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


def metrics0(dtype: Any, scenario: Scenario | None = None) -> tuple[TrialMetrics, AgentMetrics]:
    """The initial :class:`TrialMetrics` of a trial (float metrics in ``dtype``) and the
    :class:`~cbfkit_mj.hsr.agent_metrics.AgentMetrics` of its robots and pairs (``scenario``
    fixes their shapes; default one robot and one person)."""
    dtypes = {"bool": jnp.bool_, "int": jnp.int32, "float": dtype}

    def init(m: Metric) -> Array:
        r = REDUCTIONS[m.reduce]
        return jnp.asarray(r.initial, dtypes[r.kind])

    m, o = (1, 1) if scenario is None else (num_robots(scenario), num_obstacles(scenario))
    return TrialMetrics(*(init(spec) for spec in METRICS)), agents0(dtype, m, o)


def update_metrics(
    m: TrialMetrics,
    agents: AgentMetrics,
    scenario: Scenario,
    t: Array,
    robot: Array,
    truth: Array,
    contact: Array,
    tilt: Array,
    data: Mapping[str, Array],
) -> tuple[TrialMetrics, AgentMetrics, Array]:
    """Fold one step into the metrics (arguments as :func:`step_signals`) -> (metrics, the
    robots' and pairs' metrics, true centre distances ``(M, O)`` [m])."""
    s, agents, dist = step_signals(scenario, t, robot, truth, contact, tilt, data, agents)
    new = []
    for spec in METRICS:
        old = getattr(m, spec.name)
        x = spec.signal(s)
        new.append(REDUCTIONS[spec.reduce].fold(old, x, t).astype(old.dtype))
    return TrialMetrics(*new), agents, dist


__all__ = [
    "DERIVED",
    "EARLY_S",
    "METRICS",
    "METRIC_NAMES",
    "MOVING_SPEED",
    "REDUCTIONS",
    "SPEED_LIMIT_TOL",
    "SUMMARY_KEYS",
    "TIP_ANGLE",
    "VIOLATION_TOL",
    "Derived",
    "Metric",
    "Reduction",
    "StepSignals",
    "TrialMetrics",
    "metrics0",
    "step_signals",
    "update_metrics",
]
