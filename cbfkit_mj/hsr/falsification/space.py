"""The behaviour space searched by the falsifier: the human's ranges and the sensor noise.

:func:`search_space` reads the box off a scenario (the ranges of ``scenario.human`` that its
model reads, the sensor noise level, the human's side); :func:`with_behaviour` widens or moves
the human's speed and aim ranges first (``cbfkit-mj falsify --speed LO HI --aim LO HI``), so a
search can cover humans slower than the robot or aimed well behind or ahead of it.
:func:`worst_case_scenario` collapses the box to one candidate, as a scenario file.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from cbfkit_mj._validate import positive_int
from cbfkit_mj.hsr.scenario import Scenario

Array = jax.Array

# the human ranges each model reads (scenario.human fields)
MODEL_PARAMETERS = {
    "careless": ("speed", "crossing_time", "aim_offset", "approach_angle"),
    "crossing": ("speed", "approach_angle", "start_delay"),
    "waypoints": ("speed",),
    "static": (),
}
NOISE = "sensor.position_noise"


@dataclass(frozen=True)
class SearchSpace:
    """Box of behaviour parameters: ``names`` (dotted scenario fields, ``"human.speed"``,
    ``"sensor.position_noise"``), ``low`` / ``high`` (same order, SI units), and ``sides``
    whether the side the human comes from (``+1`` left of the start-goal line, ``-1`` right) is
    searched too.

    The noise level takes one of ``noise_levels`` values evenly spaced over its range
    (:meth:`noise_grid`): the closed loop's Kalman gains and covariances of each level are
    computed on the host exactly as ``cbfkit-mj run`` computes them (a gain that differs in its
    last bit can change the outcome of a trial on the edge of safety). The human's parameters
    are continuous.
    """

    names: tuple[str, ...]
    low: tuple[float, ...]
    high: tuple[float, ...]
    sides: bool
    noise_levels: int = 16

    @property
    def dim(self) -> int:
        return len(self.names)

    def noise_grid(self) -> np.ndarray:
        """The noise levels ``(noise_levels,)`` [m] (float32-representable, as float64)."""
        if NOISE not in self.names:
            return np.zeros(0)
        i = self.names.index(NOISE)
        grid = np.linspace(self.low[i], self.high[i], self.noise_levels)
        return grid.astype(np.float32).astype(np.float64)

    def noise_index(self, u: Array) -> Array:
        """Index ``(...)`` int32 into :meth:`noise_grid` of unit-cube point(s) ``u (..., dim)``."""
        i = self.names.index(NOISE)
        x = jnp.clip(u[..., i], 0.0, 1.0) * (self.noise_levels - 1)
        return jnp.round(x).astype(jnp.int32)

    def to_physical(self, u: Array) -> Array:
        """Unit-cube point(s) ``u (..., dim)`` -> parameters ``(..., dim)`` (the noise level
        snapped to its grid)."""
        lo = jnp.asarray(self.low, u.dtype)
        hi = jnp.asarray(self.high, u.dtype)
        theta = lo + u * (hi - lo)
        if NOISE in self.names:
            level = jnp.asarray(self.noise_grid(), u.dtype)[self.noise_index(u)]
            theta = theta.at[..., self.names.index(NOISE)].set(level)
        return theta


def search_space(
    scenario: Scenario,
    noise_range: tuple[float, float] | None | bool = None,
    noise_levels: int = 16,
) -> SearchSpace:
    """The behaviour space of ``scenario``: the ranges of ``scenario.human`` that its model reads
    and that are not a single value, the human's side (``careless`` and ``crossing`` models), and
    the sensor noise std [m] over ``noise_range`` (``None``: ``[0.5, 2] x`` the scenario's, if
    that is > 0; ``False``: not searched) on a grid of ``noise_levels >= 2`` values. The noise
    range must lie in ``[1e-3, inf)`` (the filter floors the noise at 1 mm)."""
    positive_int("noise_levels", noise_levels)
    if noise_levels < 2:
        raise ValueError(f"noise_levels must be an integer >= 2, got {noise_levels!r}")
    h = scenario.human
    names, low, high = [], [], []
    for f in MODEL_PARAMETERS[h.model]:
        lo, hi = getattr(h, f)
        if hi > lo:
            names.append(f"human.{f}")
            low.append(float(lo))
            high.append(float(hi))
    sigma = scenario.sensor.position_noise
    if noise_range is None and sigma > 0:
        noise_range = (max(0.5 * sigma, 1e-3), 2.0 * sigma)
    if noise_range is not None and noise_range is not False:
        lo, hi = (float(v) for v in noise_range)
        if not (math.isfinite(lo) and math.isfinite(hi) and 1e-3 <= lo <= hi):
            raise ValueError(
                f"noise_range must be [lo, hi] with 1e-3 <= lo <= hi, got {noise_range!r}"
            )
        if hi > lo:
            names.append(NOISE)
            low.append(lo)
            high.append(hi)
    return SearchSpace(
        tuple(names),
        tuple(low),
        tuple(high),
        h.model in ("careless", "crossing"),
        int(noise_levels),
    )


def _scenario_at(scenario: Scenario, space: SearchSpace, theta: Array) -> Scenario:
    """``scenario`` with the searched human ranges collapsed to ``theta (dim,)`` (possibly traced
    values: only for :func:`cbfkit_mj.hsr.closed_loop.trial_init`, which draws ``uniform(lo, hi)``
    and so returns exactly ``theta`` for ``lo == hi``)."""
    changes = {
        n.split(".", 1)[1]: (theta[i], theta[i])
        for i, n in enumerate(space.names)
        if n.startswith("human.")
    }
    return dataclasses.replace(scenario, human=dataclasses.replace(scenario.human, **changes))


def worst_case_scenario(
    scenario: Scenario,
    space: SearchSpace,
    params: dict[str, float],
    name: str | None = None,
    description: str | None = None,
) -> Scenario:
    """The validated scenario that reproduces a candidate: the searched ranges collapsed to
    ``params`` (``{name: value}``, values as evaluated, float32 round-trips exactly)."""
    from cbfkit_mj.hsr.scenario import replace

    human = {
        n.split(".", 1)[1]: [float(params[n])] * 2 for n in space.names if n.startswith("human.")
    }
    tables: dict[str, Any] = {"human": human}
    if NOISE in space.names:
        tables["sensor"] = {"position_noise": float(params[NOISE])}
    if name is not None:
        tables["name"] = name
    if description is not None:
        tables["description"] = description
    return replace(scenario, **tables)


#: bounds of the ranges :func:`with_behaviour` accepts: walking to running speeds [m/s], and
#: aim offsets within this many metres of where the nominal robot will be [m]
SPEED_LIMITS = (0.0, 3.0)
AIM_LIMIT = 5.0


def _pair(
    field: str, value: Any, lo_bound: float, hi_bound: float, unit: str
) -> tuple[float, float]:
    """``value`` as a ``(lo, hi)`` pair of finite numbers within ``[lo_bound, hi_bound]``."""
    if isinstance(value, str) or not hasattr(value, "__len__") or len(value) != 2:
        raise ValueError(f"{field} must be a range [lo, hi] [{unit}], got {value!r}")
    try:
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError) as exc:
        raise ValueError(
            f"{field} must be a range [lo, hi] of numbers [{unit}], got {list(value)!r}"
        ) from exc
    if (
        isinstance(value[0], bool)
        or isinstance(value[1], bool)
        or not (math.isfinite(lo) and math.isfinite(hi))
    ):
        raise ValueError(
            f"{field} must be a range [lo, hi] of finite numbers [{unit}], got {list(value)!r}"
        )
    if lo > hi:
        raise ValueError(f"{field} must be [lo, hi] with lo <= hi, got {[lo, hi]!r}")
    if lo < lo_bound or hi > hi_bound:
        raise ValueError(
            f"{field} must lie in [{lo_bound:g}, {hi_bound:g}] {unit}, got {[lo, hi]!r}"
        )
    return lo, hi


def with_behaviour(scenario: Scenario, speed: Any = None, aim_offset: Any = None) -> Scenario:
    """``scenario`` with the human's ``speed`` range [m/s] and/or ``aim_offset`` range [m]
    replaced (``None``: kept), validated again; the falsifier then searches the new ranges.

    ``speed = [lo, hi]`` must lie in :data:`SPEED_LIMITS` with ``hi > 0`` (``lo`` may be below
    the robot's top speed: a human slower than the robot); ``aim_offset = [lo, hi]`` within
    ``+-``:data:`AIM_LIMIT` (e.g. ``[-1.5, 1.5]``: from 1.5 m behind to 1.5 m ahead of where the
    nominal robot will be), and only for the ``careless`` model, the one that reads it. Errors
    are ``ValueError`` naming the field and the value.
    """
    if not isinstance(scenario, Scenario):
        raise ValueError(f"scenario must be a Scenario, got {type(scenario).__name__}")
    from cbfkit_mj.hsr.scenario import replace

    model = scenario.human.model
    human: dict[str, list[float]] = {}
    if speed is not None:
        lo, hi = _pair("human.speed", speed, *SPEED_LIMITS, "m/s")
        if "speed" not in MODEL_PARAMETERS[model]:
            raise ValueError(
                f"human.speed is not read by the {model!r} human model, got {[lo, hi]!r}"
            )
        if hi <= 0:
            raise ValueError(f"human.speed must have hi > 0 m/s, got {[lo, hi]!r}")
        human["speed"] = [lo, hi]
    if aim_offset is not None:
        lo, hi = _pair("human.aim_offset", aim_offset, -AIM_LIMIT, AIM_LIMIT, "m")
        if "aim_offset" not in MODEL_PARAMETERS[model]:
            raise ValueError(
                f"human.aim_offset is read by the 'careless' human model only "
                f"(the scenario's is {model!r}), got {[lo, hi]!r}"
            )
        human["aim_offset"] = [lo, hi]
    return replace(scenario, human=human) if human else scenario


__all__ = [
    "AIM_LIMIT",
    "MODEL_PARAMETERS",
    "NOISE",
    "SPEED_LIMITS",
    "SearchSpace",
    "search_space",
    "with_behaviour",
    "worst_case_scenario",
]
