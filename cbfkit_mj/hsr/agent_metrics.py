"""Per-robot and per-pair metrics of the HSR closed loop (crowds and fleets).

The trial-level metrics (:mod:`cbfkit_mj.hsr.metrics`) fold every robot and every obstacle
into one number per trial (any robot collided, the closest robot-person pair, ...).
:class:`AgentMetrics` keeps them apart, reduced in the same scan carry: per robot ``(M,)`` and
per robot-obstacle pair ``(M, O)`` (robot ``i``'s obstacles: the people, then the other robots,
:mod:`cbfkit_mj.hsr.obstacles`). Every pair of robots appears twice (``(i, j)`` and
``(j, i)``), with the same distances.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from cbfkit_mj.hsr.constants import TIP_ANGLE

Array = jax.Array


class AgentMetrics(NamedTuple):
    """Per robot ``(M,)``: ``goal_reached`` (bool, came within its goal tolerance), ``time_to_goal``
    [s] (first such time, ``inf`` if never), ``max_speed`` [m/s], ``qp_infeasible_steps``
    (int32), ``final_speed`` [m/s] and ``final_goal_distance`` [m] (at the last step),
    ``max_tilt`` [rad] (its largest tilt from upright). Per pair ``(M, O)``:
    ``pair_min_distance`` [m] (smallest true centre distance), ``pair_collision`` (touched at
    some step), ``pair_collision_moving`` (a contact began while the robot moved, see
    :data:`~cbfkit_mj.hsr.metrics.MOVING_SPEED`), ``pair_collision_approaching`` (one began
    while the robot drove toward that obstacle), ``pair_safe_violation`` (the distance went
    below the pair's safe distance ``R``), ``pair_violation_steps`` (int32, steps below ``R``),
    ``pair_last_touch`` [s] (the last time the pair touched, ``-inf`` if never),
    ``pair_final_touch`` and ``pair_final_distance`` [m] and ``pair_final_approach`` [m/s] (the
    robot's velocity toward the obstacle; at the last step)."""

    goal_reached: Array
    time_to_goal: Array
    max_speed: Array
    qp_infeasible_steps: Array
    final_speed: Array
    final_goal_distance: Array
    max_tilt: Array
    pair_min_distance: Array
    pair_collision: Array
    pair_collision_moving: Array
    pair_collision_approaching: Array
    pair_safe_violation: Array
    pair_violation_steps: Array
    pair_last_touch: Array
    pair_final_touch: Array
    pair_final_distance: Array
    pair_final_approach: Array


def agents0(dtype: Any, num_robots: int, num_obstacles: int) -> AgentMetrics:
    """The initial :class:`AgentMetrics` of ``num_robots`` robots with ``num_obstacles`` each."""
    m, o = int(num_robots), int(num_obstacles)

    def full(shape: tuple[int, ...], value: Any, dt: Any) -> Array:
        return jnp.full(shape, value, dt)

    return AgentMetrics(
        goal_reached=full((m,), False, jnp.bool_),
        time_to_goal=full((m,), math.inf, dtype),
        max_speed=full((m,), 0.0, dtype),
        qp_infeasible_steps=full((m,), 0, jnp.int32),
        final_speed=full((m,), 0.0, dtype),
        final_goal_distance=full((m,), math.inf, dtype),
        max_tilt=full((m,), 0.0, dtype),
        pair_min_distance=full((m, o), math.inf, dtype),
        pair_collision=full((m, o), False, jnp.bool_),
        pair_collision_moving=full((m, o), False, jnp.bool_),
        pair_collision_approaching=full((m, o), False, jnp.bool_),
        pair_safe_violation=full((m, o), False, jnp.bool_),
        pair_violation_steps=full((m, o), 0, jnp.int32),
        pair_last_touch=full((m, o), -math.inf, dtype),
        pair_final_touch=full((m, o), False, jnp.bool_),
        pair_final_distance=full((m, o), math.inf, dtype),
        pair_final_approach=full((m, o), 0.0, dtype),
    )


def fold_agents(
    a: AgentMetrics,
    t: Array,
    at_goal: Array,
    goal_distance: Array,
    speed: Array,
    infeasible: Array,
    distance: Array,
    touch: Array,
    below_safe: Array,
    started: Array,
    driven: Array,
    approach: Array,
    tilt: Array,
) -> AgentMetrics:
    """Fold one step (time ``t`` [s]; per robot ``at_goal``, ``goal_distance`` [m], ``speed``
    [m/s], ``infeasible``, ``tilt`` [rad]; per pair ``distance`` [m], ``touch``,
    ``below_safe``, ``started`` a contact begun while moving, ``driven`` one begun while
    driving toward the obstacle, ``approach`` [m/s] the robot's velocity toward it) into
    ``a``."""
    reached = a.goal_reached | at_goal
    return AgentMetrics(
        goal_reached=reached,
        time_to_goal=jnp.where(at_goal & ~jnp.isfinite(a.time_to_goal), t, a.time_to_goal).astype(
            a.time_to_goal.dtype
        ),
        max_speed=jnp.maximum(a.max_speed, speed).astype(a.max_speed.dtype),
        qp_infeasible_steps=a.qp_infeasible_steps + infeasible.astype(jnp.int32),
        final_speed=speed.astype(a.final_speed.dtype),
        final_goal_distance=goal_distance.astype(a.final_goal_distance.dtype),
        max_tilt=jnp.maximum(a.max_tilt, tilt).astype(a.max_tilt.dtype),
        pair_min_distance=jnp.minimum(a.pair_min_distance, distance).astype(
            a.pair_min_distance.dtype
        ),
        pair_collision=a.pair_collision | touch,
        pair_collision_moving=a.pair_collision_moving | started,
        pair_collision_approaching=a.pair_collision_approaching | driven,
        pair_safe_violation=a.pair_safe_violation | below_safe,
        pair_violation_steps=a.pair_violation_steps + below_safe.astype(jnp.int32),
        pair_last_touch=jnp.where(touch, t, a.pair_last_touch).astype(a.pair_last_touch.dtype),
        pair_final_touch=touch,
        pair_final_distance=distance.astype(a.pair_final_distance.dtype),
        pair_final_approach=approach.astype(a.pair_final_approach.dtype),
    )


# --- the summary (host side) -------------------------------------------------------------------

#: a robot that missed its goal and ended slower than this [m/s] counts as stopped
STOPPED_SPEED = 0.02
#: ... and as stopped by an obstacle when within this of the pair's safe distance [m], beyond
#: the distance the future-focused barrier keeps clear at top speed (``horizon * v_max``)
BLOCKED_GAP = 0.25


def obstacle_labels(num_people: int, num_robots: int, agent: int) -> list[str]:
    """Names of robot ``agent``'s obstacles: ``person j``, then ``robot j`` for the others."""
    others = [j for j in range(num_robots) if j != agent]
    return [f"person {j}" for j in range(num_people)] + [f"robot {j}" for j in others]


def agent_totals(
    a: Any, safe: list[float], num_people: int, lookahead: float = 0.0
) -> dict[str, Any]:
    """The mergeable totals of :func:`agent_summary` over the trials of ``a`` (the trials'
    :class:`AgentMetrics` as NumPy ``(B, M)`` / ``(B, M, O)`` arrays, fields by name): counts
    and sums per robot ``(M,)`` and per pair ``(M, O)``, the smallest pair distances, and the
    missed goals by reason. Two runs' totals add with :func:`merge_agent_totals` (a streamed
    run reduces its chunks this way)."""
    reached = np.asarray(a["goal_reached"], bool)
    n = reached.shape[0]
    o = np.asarray(a["pair_min_distance"]).shape[2]
    ttg = np.asarray(a["time_to_goal"], np.float64)
    fin = np.isfinite(ttg)
    missed = ~reached
    # a knocked-over base is the reason it missed its goal, whatever else holds at the end
    tipped = np.asarray(a["max_tilt"]) > TIP_ANGLE
    gap = np.asarray(a["pair_final_distance"]) - np.asarray(safe)[None, None, :]
    near = gap < lookahead + BLOCKED_GAP
    stopped = np.asarray(a["final_speed"]) < STOPPED_SPEED
    by_robot = ~tipped & (
        stopped & near[:, :, num_people:].any(axis=2) if o > num_people else np.zeros_like(stopped)
    )
    by_person = stopped & ~tipped & ~by_robot & near[:, :, :num_people].any(axis=2)

    def count(name: str) -> np.ndarray:
        return np.asarray(a[name]).sum(axis=0).astype(np.int64)

    return {
        "trials": int(n),
        "goal_reached": reached.sum(axis=0).astype(np.int64),
        "time_to_goal_sum": np.where(fin, ttg, 0.0).sum(axis=0),
        "robot_collisions": np.asarray(a["pair_collision"]).any(axis=2).sum(axis=0),
        "qp_infeasible_steps": count("qp_infeasible_steps"),
        "tipped": tipped.sum(axis=0).astype(np.int64),
        "pair_collision": count("pair_collision"),
        "pair_collision_moving": count("pair_collision_moving"),
        "pair_collision_approaching": count("pair_collision_approaching"),
        "pair_safe_violation": count("pair_safe_violation"),
        "pair_violation_steps": count("pair_violation_steps"),
        "pair_min_distance": np.asarray(a["pair_min_distance"], np.float64).min(axis=0),
        "missed_trials": int(missed.any(axis=1).sum()),
        "knocked_over": int((missed & tipped).sum()),
        "stopped_by_robot": int((missed & by_robot).sum()),
        "stopped_by_person": int((missed & by_person).sum()),
        "still_moving": int((missed & ~tipped & ~stopped).sum()),
        "stopped_elsewhere": int((missed & ~tipped & stopped & ~by_robot & ~by_person).sum()),
    }


def merge_agent_totals(x: dict[str, Any] | None, y: dict[str, Any]) -> dict[str, Any]:
    """Totals of two disjoint sets of trials (``x`` may be ``None``: ``y``)."""
    if x is None:
        return y
    return {k: np.minimum(x[k], y[k]) if k == "pair_min_distance" else x[k] + y[k] for k in x}


def agent_summary_from_totals(
    tot: dict[str, Any], safe: list[float], num_people: int, wilson: Any
) -> dict[str, Any]:
    """:func:`agent_summary` from the run's :func:`agent_totals`."""
    n = int(tot["trials"])
    m, o = np.asarray(tot["pair_collision"]).shape
    robots = []
    for i in range(m):
        k = int(tot["goal_reached"][i])
        robots.append(
            {
                "robot": i,
                "goal_reached": k,
                "goal_reached_rate": k / n,
                "goal_reached_rate_ci95": list(wilson(k, n)),
                "time_to_goal_mean": float(tot["time_to_goal_sum"][i] / k) if k else None,
                "collisions": int(tot["robot_collisions"][i]),
                "qp_infeasible_steps": int(tot["qp_infeasible_steps"][i]),
                "tipped": int(tot["tipped"][i]),
            }
        )
    pairs = []
    for i in range(m):
        labels = obstacle_labels(num_people, m, i)
        for c in range(o):
            if c >= num_people and int(labels[c].split()[1]) < i:
                continue  # each robot pair once
            k = int(tot["pair_safe_violation"][i, c])
            pairs.append(
                {
                    "pair": f"robot {i} - {labels[c]}",
                    "kind": "person" if c < num_people else "robot",
                    "safe_distance": float(safe[c]),
                    "collisions": int(tot["pair_collision"][i, c]),
                    "collisions_robot_moving": int(tot["pair_collision_moving"][i, c]),
                    "collisions_robot_approaching": int(tot["pair_collision_approaching"][i, c]),
                    "safe_set_violations": k,
                    "safe_set_violation_rate": k / n,
                    "safe_set_violation_rate_ci95": list(wilson(k, n)),
                    "violation_steps": int(tot["pair_violation_steps"][i, c]),
                    "min_distance": float(tot["pair_min_distance"][i, c]),
                }
            )
    worst = max(pairs, key=lambda p: (p["safe_set_violations"], -p["min_distance"]))
    reasons = {
        k: int(tot[k])
        for k in (
            "knocked_over",
            "stopped_by_robot",
            "stopped_by_person",
            "still_moving",
            "stopped_elsewhere",
        )
    }
    return {
        "robots": robots,
        "pairs": pairs,
        "worst_pair": worst["pair"],
        "goal_missed": {"trials": int(tot["missed_trials"]), "reasons": reasons},
    }


def agent_summary(
    a: Any, safe: list[float], num_people: int, wilson: Any, lookahead: float = 0.0
) -> dict[str, Any]:
    """JSON-ready per-robot and per-pair numbers of a run: ``a`` the trials' :class:`AgentMetrics`
    as NumPy ``(B, M)`` / ``(B, M, O)`` arrays (fields by name), ``safe (O,)`` the pairs' safe
    distances [m], ``wilson(successes, n) -> (lo, hi)`` the rate interval, ``lookahead`` [m]
    the clearance the barrier keeps ahead of a robot at top speed (``horizon * v_max``).

    ``robots``: per robot ``goal_reached`` (trials), its rate and 95 % interval,
    ``time_to_goal_mean`` [s] (over the trials that reached it), ``collisions`` (trials in which
    it touched someone), ``qp_infeasible_steps``, ``tipped`` (trials in which it was tilted past
    :data:`~cbfkit_mj.hsr.constants.TIP_ANGLE`: knocked over). ``pairs``: every robot-person
    pair and every robot pair once, with ``collisions``, ``collisions_robot_moving``,
    ``safe_set_violations`` (trials below the pair's ``safe_distance``), its rate and interval,
    ``violation_steps`` and ``min_distance`` [m]. ``worst_pair``: the pair with the most
    safe-set violations (ties: the smallest minimum distance). ``goal_missed``: trials in which
    some robot never reached its goal, and for every (trial, robot) that missed it the reason:
    ``knocked_over`` (tilted past the tip angle at some step: whatever followed),
    ``stopped_by_robot`` / ``stopped_by_person`` (ended slower than :data:`STOPPED_SPEED` within
    ``lookahead +`` :data:`BLOCKED_GAP` of a pair's safe distance: a deadlock or a standoff),
    ``still_moving`` (ran out of time), ``stopped_elsewhere``."""
    tot = agent_totals(a, safe, num_people, lookahead)
    return agent_summary_from_totals(tot, safe, num_people, wilson)


__all__ = [
    "BLOCKED_GAP",
    "STOPPED_SPEED",
    "AgentMetrics",
    "agent_summary",
    "agent_summary_from_totals",
    "agent_totals",
    "agents0",
    "fold_agents",
    "merge_agent_totals",
    "obstacle_labels",
]
