"""The field checks of the scenario schema (:mod:`cbfkit_mj.hsr.scenario`): each returns the
value, converted, or raises :class:`ScenarioError` naming the field, the value and the reason;
the cross-field checks of a whole scenario (:func:`check_consistency`, :func:`check_agents`);
and the boxes the people's points are drawn in (:func:`draw_boxes`), which the motion models
of :mod:`cbfkit_mj.hsr.humans` draw from and :func:`check_agents` keeps clear of the robots."""

from __future__ import annotations

import math
from collections.abc import Sequence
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


def _bool(path: str, value: Any) -> bool:
    if not isinstance(value, bool):
        raise ScenarioError(path, value, "must be true or false")
    return value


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


# --- geometry shared with the motion models -----------------------------------------------------


def far_half_box(corridor: Any, start: Sequence[float]) -> tuple[float, float, float, float]:
    """The half of the corridor (split across its long axis) farther from ``start (x, y)``,
    as ``(xmin, xmax, ymin, ymax)`` [m]."""
    c = corridor
    if (c.xmax - c.xmin) >= (c.ymax - c.ymin):
        mid = (c.xmin + c.xmax) / 2
        near_low = start[0] < mid
        return (mid, c.xmax, c.ymin, c.ymax) if near_low else (c.xmin, mid, c.ymin, c.ymax)
    mid = (c.ymin + c.ymax) / 2
    near_low = start[1] < mid
    return (c.xmin, c.xmax, mid, c.ymax) if near_low else (c.xmin, c.xmax, c.ymin, mid)


def draw_boxes(corridor: Any, start: Sequence[float], human: Any) -> tuple[tuple, tuple]:
    """``(first, rest)``: the boxes ``(xmin, xmax, ymin, ymax)`` [m] in which a static,
    waypoints or social-force person draws its first point and its other points (``start``:
    robot 0's nominal start). A social walker's boxes are cut to the corridor inset by
    ``radius + wall_range``, where the walls push at most ``wall_repulsion / e``."""
    c = corridor
    if human.region:
        first = rest = tuple(human.region)
    else:
        first, rest = far_half_box(c, start), (c.xmin, c.xmax, c.ymin, c.ymax)
    if human.model != "social_force":
        return first, rest
    m = human.radius + human.wall_range
    inset = (c.xmin + m, c.xmax - m, c.ymin + m, c.ymax - m)

    def cut(b: tuple) -> tuple:
        return (max(b[0], inset[0]), min(b[1], inset[1]), max(b[2], inset[2]), min(b[3], inset[3]))

    return cut(first), cut(rest)


def _box_distance(box: Sequence[float], x: float, y: float) -> float:
    dx = max(box[0] - x, 0.0, x - box[1])
    dy = max(box[2] - y, 0.0, y - box[3])
    return math.hypot(dx, dy)


# --- cross-field checks -------------------------------------------------------------------------


def check_agents(s: Any) -> None:
    """The cross-field checks of the agents of scenario ``s`` (raise :class:`ScenarioError`).

    Every person: a ``region`` inside the corridor; a social walker's boxes (see
    :func:`draw_boxes`) not empty and ``relaxation_time >= simulation.dt``. Every
    ``[[robots]]`` entry: the whole base (with ``start_jitter`` and
    ``controller.corridor_margin``) inside the corridor at its start and goal, the goal apart
    from the start; starts pairwise at least ``2 BASE_RADIUS + fleet.robot_margin`` apart plus
    both start jitters' reach, goals the same plus both tolerances. With ``[[humans]]`` or
    ``[[robots]]``: every person's first position at least its safe distance
    ``BASE_RADIUS + radius + controller.safety_margin`` from every robot's (jittered) start, as
    far as it is fixed before the draw: the boxes of static, waypoints and social-force people;
    a careless walker's distance from robot 0's path ``speed[0] crossing_time[0]
    cos(max |approach_angle|)`` (checked against robot 0); a crossing walker starts beyond a
    wall, ``2 radius`` out of the corridor (checked: ``radius + corridor_margin >=
    safety_margin``).
    """
    c = s.corridor
    margin = C.BASE_RADIUS + s.controller.corridor_margin
    people = [(f"humans[{j}]", h) for j, h in enumerate(s.humans)] or [("human", s.human)]
    lead = s.fleet[0].robot.start[:2]
    for p, h in people:
        if h.region and not (
            c.xmin <= h.region[0]
            and h.region[1] <= c.xmax
            and c.ymin <= h.region[2]
            and h.region[3] <= c.ymax
        ):
            raise ScenarioError(f"{p}.region", list(h.region), "must lie inside the corridor")
        if h.model == "social_force":
            for box in draw_boxes(c, lead, h):
                if box[0] > box[1] or box[2] > box[3]:
                    raise ScenarioError(
                        f"{p}.wall_range",
                        h.wall_range,
                        "leaves no room to draw the walker's points (region or corridor inset "
                        "by radius + wall_range is empty)",
                    )
            if h.relaxation_time < s.simulation.dt:
                raise ScenarioError(
                    f"{p}.relaxation_time",
                    h.relaxation_time,
                    f"must be >= simulation.dt ({s.simulation.dt})",
                )
    for i, fr in enumerate(s.robots):
        _check_fleet_robot(s, i, fr, margin)
    _check_apart(s)
    if s.humans or s.robots:
        for p, h in people:
            _check_person_start(s, p, h, lead)


def _check_fleet_robot(s: Any, i: int, fr: Any, margin: float) -> None:
    sx, sy, _ = fr.robot.start
    jx, jy, _ = fr.robot.start_jitter
    for x in (sx - jx, sx + jx):
        for y in (sy - jy, sy + jy):
            if not _inside(s.corridor, x, y, margin):
                raise ScenarioError(
                    f"robots[{i}].start",
                    list(fr.robot.start),
                    "must keep the whole base (with start_jitter and "
                    "controller.corridor_margin) inside the corridor",
                )
    gx, gy = fr.goal.position
    if not _inside(s.corridor, gx, gy, margin):
        raise ScenarioError(
            f"robots[{i}].goal",
            list(fr.goal.position),
            "must keep the whole base (with controller.corridor_margin) inside the corridor",
        )
    if math.hypot(gx - sx, gy - sy) < 1e-6:
        raise ScenarioError(f"robots[{i}].goal", list(fr.goal.position), "must differ from start")


def _check_apart(s: Any) -> None:
    need = 2 * C.BASE_RADIUS + s.fleet_options.robot_margin
    team = s.robots
    for j in range(len(team)):
        for i in range(j):
            a, b = team[i], team[j]
            reach = math.hypot(*a.robot.start_jitter[:2]) + math.hypot(*b.robot.start_jitter[:2])
            d = math.dist(a.robot.start[:2], b.robot.start[:2])
            if d < need + reach:
                raise ScenarioError(
                    f"robots[{j}].start",
                    list(b.robot.start),
                    f"must be at least 2 * BASE_RADIUS + fleet.robot_margin + both start_jitter "
                    f"reaches = {need + reach:.3f} m from robots[{i}].start ({d:.3f} m apart)",
                )
            tol = a.goal.tolerance + b.goal.tolerance
            d = math.dist(a.goal.position, b.goal.position)
            if d < need + tol:
                raise ScenarioError(
                    f"robots[{j}].goal",
                    list(b.goal.position),
                    f"must be at least 2 * BASE_RADIUS + fleet.robot_margin + both tolerances "
                    f"= {need + tol:.3f} m from robots[{i}].goal ({d:.3f} m apart)",
                )


def _check_person_start(s: Any, p: str, h: Any, lead: Sequence[float]) -> None:
    safe = C.BASE_RADIUS + h.radius + s.controller.safety_margin
    if h.model in ("static", "waypoints", "social_force"):
        first, _ = draw_boxes(s.corridor, lead, h)
        for i, fr in enumerate(s.fleet):
            x, y, _ = fr.robot.start
            d = _box_distance(first, x, y) - math.hypot(*fr.robot.start_jitter[:2])
            if d < safe:
                raise ScenarioError(
                    f"{p}.region" if h.region else f"{p}.model",
                    list(h.region) if h.region else h.model,
                    f"must start at least the safe distance {safe:.3f} m from robot {i}'s start "
                    f"(its first point is drawn in {[round(v, 3) for v in first]}, "
                    f"{d:.3f} m from the jittered start)",
                )
    elif h.model == "careless":
        angle = max(abs(h.approach_angle[0]), abs(h.approach_angle[1]))
        d = h.speed[0] * h.crossing_time[0] * math.cos(angle)
        if d < safe:
            raise ScenarioError(
                f"{p}.crossing_time",
                list(h.crossing_time),
                f"must start the careless walker at least the safe distance {safe:.3f} m from "
                f"robot 0 (speed[0] * crossing_time[0] * cos(max |approach_angle|) = {d:.3f} m)",
            )
    elif h.model == "crossing" and h.radius + s.controller.corridor_margin < (
        s.controller.safety_margin
    ):
        raise ScenarioError(
            f"{p}.radius",
            h.radius,
            "must be >= controller.safety_margin - corridor_margin (a crossing walker waits "
            "2 radius beyond a wall)",
        )


__all__ = ["ScenarioError", "check_agents", "check_consistency", "draw_boxes", "far_half_box"]
