"""The field checks of the scenario schema (:mod:`cbfkit_mj.hsr.scenario`): each returns the
value, converted, or raises :class:`ScenarioError` naming the field, the value and the reason."""

from __future__ import annotations

import math
from typing import Any

from cbfkit_mj.hsr import constants as C


class ScenarioError(ValueError):
    """A scenario field with a bad value: ``ScenarioError(field, value, reason)``.

    ``field`` is the dotted path (``"human.speed"``), ``value`` what the file gave, ``reason``
    what was expected. ``str(err)`` reads ``human.speed: must be ..., got [..]``.
    """

    def __init__(self, field: str, value: Any, reason: str):
        self.field = field
        self.value = value
        self.reason = reason
        super().__init__(f"{field}: {reason}, got {value!r}")


# --- field checks (raise ScenarioError) ---------------------------------------------------------


def _number(path: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ScenarioError(path, value, "must be a number")
    v = float(value)
    if not math.isfinite(v):
        raise ScenarioError(path, value, "must be finite")
    return v


def _positive(path: str, value: Any) -> float:
    v = _number(path, value)
    if v <= 0:
        raise ScenarioError(path, value, "must be > 0")
    return v


def _nonneg(path: str, value: Any) -> float:
    v = _number(path, value)
    if v < 0:
        raise ScenarioError(path, value, "must be >= 0")
    return v


def _int(path: str, value: Any, minimum: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ScenarioError(path, value, f"must be an integer >= {minimum}")
    if value < minimum:
        raise ScenarioError(path, value, f"must be an integer >= {minimum}")
    return int(value)


def _vector(path: str, value: Any, n: int) -> tuple[float, ...]:
    if not isinstance(value, list | tuple) or len(value) != n:
        raise ScenarioError(path, value, f"must be a list of {n} numbers")
    return tuple(_number(f"{path}[{i}]", v) for i, v in enumerate(value))


def _interval(path: str, value: Any, lower: float | None = None) -> tuple[float, float]:
    """A ``[lo, hi]`` range with ``lo <= hi`` (a single number means ``[v, v]``)."""
    if isinstance(value, int | float) and not isinstance(value, bool):
        value = [value, value]
    lo, hi = _vector(path, value, 2)
    if lo > hi:
        raise ScenarioError(path, value, "must be [lo, hi] with lo <= hi")
    if lower is not None and lo < lower:
        raise ScenarioError(path, value, f"must lie in [{lower}, inf)")
    return lo, hi


def _choice(path: str, value: Any, choices: tuple[str, ...]) -> str:
    if value not in choices:
        raise ScenarioError(path, value, f"must be one of {', '.join(choices)}")
    return value


def _string(path: str, value: Any) -> str:
    if not isinstance(value, str):
        raise ScenarioError(path, value, "must be a string")
    return value


def _sigma_bound(path: str, value: Any) -> float:
    v = _nonneg(path, value)
    if v > 10.0:
        raise ScenarioError(path, value, "must lie in [0, 10] (standard deviations)")
    return v


def _risk(path: str, value: Any) -> float:
    v = _number(path, value)
    if not 0.0 < v < 0.5:
        raise ScenarioError(path, value, "must be a probability in (0, 0.5)")
    return v


# --- cross-field checks ---


def _inside(c: Any, x: float, y: float, margin: float) -> bool:
    return (c.xmin + margin <= x <= c.xmax - margin) and (c.ymin + margin <= y <= c.ymax - margin)


def check_consistency(s: Any) -> None:
    """The cross-field checks of a whole scenario (start and goal inside the corridor, ...)."""
    c = s.corridor
    margin = C.BASE_RADIUS + s.controller.corridor_margin
    sx, sy, _ = s.robot.start
    jx, jy, _ = s.robot.start_jitter
    for x in (sx - jx, sx + jx):
        for y in (sy - jy, sy + jy):
            if not _inside(c, x, y, margin):
                raise ScenarioError(
                    "robot.start",
                    list(s.robot.start),
                    "must keep the whole base (with start_jitter and "
                    "controller.corridor_margin) inside the corridor",
                )
    gx, gy = s.goal.position
    if not _inside(c, gx, gy, margin):
        raise ScenarioError(
            "goal.position",
            list(s.goal.position),
            "must keep the whole base (with controller.corridor_margin) inside the corridor",
        )
    if math.hypot(gx - sx, gy - sy) < 1e-6:
        raise ScenarioError("goal.position", list(s.goal.position), "must differ from robot.start")
    if s.simulation.dt / s.physics.n_substeps > 0.01 + 1e-12:
        raise ScenarioError(
            "physics.n_substeps",
            s.physics.n_substeps,
            f"must make the physics timestep simulation.dt / n_substeps <= 0.01 s "
            f"(dt = {s.simulation.dt})",
        )


__all__ = ["ScenarioError", "check_consistency"]
