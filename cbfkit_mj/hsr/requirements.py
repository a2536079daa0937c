"""The HSR mission requirements as STL, and the signals of a trial they are judged on.

A trial of the HSR corridor (:mod:`cbfkit_mj.hsr.closed_loop`) is reduced to three signals, one
sample per control step (row ``k`` at ``t = k dt``, the same rows as a
:class:`~cbfkit_mj.hsr.closed_loop.StepRecord`):

- ``distance`` [m]: centre distance between the robot's base and the human;
- ``corridor_margin`` [m]: signed distance of the base's footprint (a disc of
  ``constants.BASE_RADIUS`` around the base centre) inside the corridor rectangle,
  ``min(cx - r - xmin, xmax - cx - r, cy - r - ymin, ymax - cy - r)`` (negative: a wall is hit);
- ``goal_distance`` [m]: distance of the base centre from the goal.

:func:`requirements` writes the mission over them with :func:`mission_formulas`
(``safety``, ``corridor``, ``reach``, ``mission``), with thresholds taken from the scenario: by
default the safety threshold is the *collision* distance (sum of the radii), so ``safety``
robustness ``< 0`` exactly when the closed loop's ``collision`` metric is set (on the unicycle
backend, which has no engine contacts).

Everything here is JAX and batched: :func:`signals` broadcasts over leading axes and
:func:`robustness_batch` is one ``jit(vmap(...))`` over a batch of traces, so a Monte Carlo gets
the robustness of every trial of a chunk in one call: :func:`robustness_metrics` gives the
per-trial metric columns ``robustness_<requirement>`` of a chunk's recorded trajectories and
:func:`robustness_summary` their batch statistics (:func:`trial_robustness` runs the trials
itself).
"""

from __future__ import annotations

import functools
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from cbfkit_mj import stl
from cbfkit_mj.hsr import constants as C
from cbfkit_mj.hsr.geometry import base_centre
from cbfkit_mj.hsr.scenario import Scenario

Array = jax.Array

SIGNAL_NAMES = ("distance", "corridor_margin", "goal_distance")
REQUIREMENTS = ("safety", "corridor", "reach", "mission")
SAFETY_THRESHOLDS = ("collision", "cbf")


def signals(scenario: Scenario, robot: Array, human: Array) -> dict[str, Array]:
    """The requirement signals of trajectories.

    ``robot: (..., T, M, 4)`` ``[x, y, v, theta]`` (axle midpoints of the ``M`` robots),
    ``human: (..., T, H, 2)`` the people's true positions [m]. Returns ``{"distance",
    "corridor_margin", "goal_distance"}``, each ``(..., T)`` [m] (see the module docstring),
    taken over every robot and person: the closest robot-person centre distance, the smallest
    corridor margin and the goal distance of the robot farthest from its goal, measured in the
    units of robot 0's tolerance (``max_i (d_i - tol_i) + tol_0``; one robot: ``d_0``).
    """
    robot = jnp.asarray(robot)
    human = jnp.asarray(human)
    centre = base_centre(robot)  # (..., T, M, 2)
    c = scenario.corridor
    r = C.BASE_RADIUS
    cx, cy = centre[..., 0], centre[..., 1]
    margin = jnp.min(
        jnp.stack([cx - r - c.xmin, c.xmax - cx - r, cy - r - c.ymin, c.ymax - cy - r]), axis=0
    )
    fleet = scenario.fleet
    goals = jnp.asarray([a.goal.position for a in fleet], centre.dtype)
    to_goal = jnp.linalg.norm(centre - goals, axis=-1)  # (..., T, M)
    if len(fleet) == 1:
        goal_distance = to_goal[..., 0]
    else:
        tols = jnp.asarray([a.goal.tolerance for a in fleet], centre.dtype)
        goal_distance = jnp.max(to_goal - tols, axis=-1) + fleet[0].goal.tolerance
    dist = jnp.linalg.norm(centre[..., :, None, :] - human[..., None, :, :], axis=-1)
    return {
        "distance": jnp.min(dist, axis=(-2, -1)),
        "corridor_margin": jnp.min(margin, axis=-1),
        "goal_distance": goal_distance,
    }


def safety_distance(scenario: Scenario, threshold: str | float = "collision") -> float:
    """Safety threshold [m]: ``"collision"`` (sum of radii, :attr:`Scenario.collision_distance`),
    ``"cbf"`` (the CBF's ``R``, :attr:`Scenario.safe_distance`) or a number > 0."""
    if isinstance(threshold, str):
        if threshold not in SAFETY_THRESHOLDS:
            raise ValueError(
                f"threshold must be one of {SAFETY_THRESHOLDS} or a number > 0, got {threshold!r}"
            )
        return scenario.collision_distance if threshold == "collision" else scenario.safe_distance
    v = float(threshold)
    if not (math.isfinite(v) and v > 0):
        raise ValueError(
            f"threshold must be one of {SAFETY_THRESHOLDS} or a number > 0, got {threshold!r}"
        )
    return v


def mission_formulas(safe_distance: float, goal_tolerance: float, goal_time: float) -> dict:
    """The HSR mission requirements over the signals ``distance`` [m] (robot-human centre
    distance), ``corridor_margin`` [m] (signed distance of the footprint inside the corridor)
    and ``goal_distance`` [m].

    Returns ``{name: Formula}``: ``safety`` (always distance >= safe_distance), ``corridor``
    (always inside the corridor), ``reach`` (eventually within ``goal_time`` s at the goal), and
    ``mission`` (all three).
    """
    safety = stl.Always(stl.Predicate("distance", ">=", float(safe_distance)))
    corridor = stl.Always(stl.Predicate("corridor_margin", ">=", 0.0))
    reach = stl.Eventually(
        stl.Predicate("goal_distance", "<=", float(goal_tolerance)), (0.0, float(goal_time))
    )
    return {
        "safety": safety,
        "corridor": corridor,
        "reach": reach,
        "mission": stl.And((safety, corridor, reach)),
    }


def requirements(
    scenario: Scenario, safety: str | float = "collision", goal_time: float | None = None
) -> dict[str, stl.Formula]:
    """The mission requirements of ``scenario`` as STL formulas (``{name: Formula}`` with names
    :data:`REQUIREMENTS`).

    ``safety``: the safety threshold (:func:`safety_distance`); ``goal_time`` [s]: the deadline of
    ``reach`` (default: the trial's duration). The goal tolerance is ``scenario.goal.tolerance``.
    """
    d = safety_distance(scenario, safety)
    T = scenario.simulation.duration if goal_time is None else float(goal_time)
    if not (math.isfinite(T) and T > 0):
        raise ValueError(f"goal_time must be a number > 0, got {goal_time!r}")
    return mission_formulas(d, scenario.goal.tolerance, T)


@functools.partial(jax.jit, static_argnames=("phi", "dt"))
def robustness_batch(phi: stl.Formula, sigs: dict[str, Array], dt: float) -> Array:
    """Robustness ``(B,)`` of ``phi`` over a batch of traces ``{name: (B, T)}`` sampled every
    ``dt`` [s] (``stl.robustness(...)[0]`` of each trace, under ``vmap``)."""
    return jax.vmap(lambda s: stl.robustness(phi, s, dt)[0])(sigs)


@functools.partial(jax.jit, static_argnames=("scenario", "items"))
def _trajectory_robustness(
    scenario: Scenario, items: tuple[tuple[str, stl.Formula], ...], robot: Array, human: Array
) -> dict[str, Array]:
    sigs = signals(scenario, robot, human)
    dt = scenario.simulation.dt
    return {
        name: jax.vmap(lambda s, phi=phi: stl.robustness(phi, s, dt)[0])(sigs)
        for name, phi in items
    }


def record_robustness(
    scenario: Scenario, robot: Any, human: Any, formulas: dict[str, stl.Formula] | None = None
) -> dict[str, np.ndarray]:
    """Robustness ``{name: (B,)}`` of recorded trials: ``robot (B, T, M, 4)``, ``human (B, T,
    H, 2)`` (a :class:`~cbfkit_mj.hsr.closed_loop.StepRecord`'s or ``Trajectories``' fields),
    all requirements in one compiled call (cached per scenario, formulas and batch shape).
    ``formulas`` defaults to :func:`requirements` of the scenario."""
    formulas = requirements(scenario) if formulas is None else formulas
    robot, human = jnp.asarray(robot), jnp.asarray(human)
    m, h = len(scenario.fleet), len(scenario.people)
    if robot.ndim != 4 or robot.shape[-2:] != (m, 4):
        raise ValueError(f"robot must have shape (B, T, {m}, 4), got {robot.shape}")
    if human.shape != robot.shape[:2] + (h, 2):
        raise ValueError(f"human must have shape {robot.shape[:2] + (h, 2)}, got {human.shape}")
    rho = _trajectory_robustness(scenario, tuple(formulas.items()), robot, human)
    return {name: np.asarray(v) for name, v in rho.items()}


METRIC_PREFIX = "robustness_"


def robustness_metrics(
    scenario: Scenario, robot: Any, human: Any, formulas: dict[str, stl.Formula] | None = None
) -> dict[str, np.ndarray]:
    """Per-trial metric columns of a Monte Carlo chunk: ``{"robustness_<name>": (B,)}`` [m] of
    every requirement (default :func:`requirements`) over the chunk's recorded trajectories
    ``robot (B, T, M, 4)``, ``human (B, T, H, 2)``, in one batched JAX call per requirement."""
    rho = record_robustness(scenario, robot, human, formulas)
    return {f"{METRIC_PREFIX}{name}": v for name, v in rho.items()}


def robustness_summary(metrics: dict[str, Any]) -> dict[str, float | int]:
    """Batch statistics of the ``robustness_<name>`` columns of ``metrics`` (``(B,)`` each; other
    keys are ignored): ``robustness_<name>_min`` [m], ``robustness_<name>_mean`` [m] and
    ``<name>_violations`` (trials of robustness ``< 0``)."""
    out: dict[str, float | int] = {}
    for key, values in metrics.items():
        if not key.startswith(METRIC_PREFIX):
            continue
        v = np.asarray(values, dtype=np.float64).reshape(-1)
        name = key[len(METRIC_PREFIX) :]
        out[f"{key}_min"] = float(v.min())
        out[f"{key}_mean"] = float(v.mean())
        out[f"{name}_violations"] = int(np.sum(v < 0))
    return out


def trial_robustness(
    scenario: Scenario,
    keys: Array,
    backend: str = "unicycle",
    kind: str = "cbf",
    formulas: dict[str, stl.Formula] | None = None,
    chunk_size: int | None = None,
) -> dict[str, np.ndarray]:
    """Run the trials of ``keys (B,)`` with :func:`cbfkit_mj.hsr.closed_loop.simulate` in chunks
    of ``chunk_size`` (default the scenario's) and return the robustness ``{name: (B,)}`` of every
    trial, computed per chunk in one batched JAX call."""
    from cbfkit_mj.hsr.closed_loop import simulate

    n = int(keys.shape[0])
    chunk = int(scenario.montecarlo.chunk_size if chunk_size is None else chunk_size)
    if chunk < 1:
        raise ValueError(f"chunk_size must be >= 1, got {chunk_size!r}")
    parts: list[dict[str, np.ndarray]] = []
    for lo in range(0, n, chunk):
        roll = simulate(scenario, keys[lo : lo + chunk], backend, kind, record=True)
        parts.append(record_robustness(scenario, roll.record.robot, roll.record.human, formulas))
    return {name: np.concatenate([p[name] for p in parts]) for name in parts[0]}


__all__ = [
    "mission_formulas",
    "METRIC_PREFIX",
    "REQUIREMENTS",
    "SAFETY_THRESHOLDS",
    "SIGNAL_NAMES",
    "record_robustness",
    "requirements",
    "robustness_batch",
    "robustness_metrics",
    "robustness_summary",
    "safety_distance",
    "signals",
    "trial_robustness",
]
