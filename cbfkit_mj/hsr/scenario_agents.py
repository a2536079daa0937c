"""The agents of a scenario: the robot and its goal, the people, and the fleet of robots.

The ``[robot]``, ``[goal]`` and ``[human]`` tables describe one robot and one person (the
single-agent scenario). They are also the templates of the lists:

- ``[[humans]]`` (at most :data:`MAX_PEOPLE` entries): one table per person, taking every
  :class:`Human` field; a field an entry leaves out takes the ``[human]`` table's value.
- ``[[robots]]`` (at most :data:`MAX_ROBOTS` entries): one table per robot, taking the
  :class:`Robot` fields (defaults: the ``[robot]`` table's) plus ``goal`` ``(x, y)`` [m] and
  ``tolerance`` [m] (defaults: ``[goal]``'s), read into a :class:`FleetRobot`.
- ``[fleet]`` (:class:`Fleet`): how the robots share their robot-robot barriers.

Errors name the entry (``humans[3].speed``, ``robots[0].goal``); the cross-field checks of the
agents are :func:`cbfkit_mj.hsr.scenario_fields.check_agents`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
from typing import Any

from cbfkit_mj.hsr import constants as C
from cbfkit_mj.hsr.scenario_fields import (
    ScenarioError,
    _bool,
    _choice,
    _int,
    _interval,
    _nonneg,
    _number,
    _positive,
    _vector,
)

#: most people of a scenario (``[[humans]]`` entries)
MAX_PEOPLE = C.MAX_HUMANS
#: most robots of a scenario (``[[robots]]`` entries)
MAX_ROBOTS = C.MAX_ROBOTS
HUMAN_MODELS = ("careless", "crossing", "waypoints", "static", "social_force")
COORDINATIONS = ("decentralised", "centralised")


@dataclass(frozen=True)
class Robot:
    """Start pose of the base centre ``(x, y, theta)`` [m, m, rad], uniform jitter half-widths,
    and the control limits ``v_max`` [m/s], ``a_max`` [m/s^2], ``omega_max`` [rad/s],
    ``yaw_accel_max`` [rad/s^2] (the slew of the yaw-rate target, see
    :func:`cbfkit_mj.hsr.commands.turn_command`)."""

    start: tuple[float, float, float] = (0.0, 0.0, 0.0)
    start_jitter: tuple[float, float, float] = (0.05, 0.05, 0.05)
    v_max: float = C.MAX_SPEED
    a_max: float = 0.5
    omega_max: float = 1.0
    yaw_accel_max: float = 4.0

    @classmethod
    def parse(cls, d: Mapping[str, Any], p: str) -> Robot:
        start = _vector(f"{p}.start", d.get("start", list(cls.start)), 3)
        jitter = _vector(f"{p}.start_jitter", d.get("start_jitter", list(cls.start_jitter)), 3)
        for i, j in enumerate(jitter):
            if j < 0:
                raise ScenarioError(f"{p}.start_jitter[{i}]", j, "must be >= 0")
        v_max = _positive(f"{p}.v_max", d.get("v_max", cls.v_max))
        if v_max > C.MAX_SPEED + 1e-9:
            raise ScenarioError(
                f"{p}.v_max", d.get("v_max"), f"must be <= the HSR's top speed {C.MAX_SPEED} m/s"
            )
        a_max = _positive(f"{p}.a_max", d.get("a_max", cls.a_max))
        omega_max = _positive(f"{p}.omega_max", d.get("omega_max", cls.omega_max))
        # a wheel runs at (v +- omega * track / 2) / r: keep it within the wheel limit.
        wheel = (v_max + omega_max * C.WHEEL_TRACK / 2) / C.WHEEL_RADIUS
        if wheel > C.WHEEL_SPEED_LIMIT:
            raise ScenarioError(
                f"{p}.omega_max",
                d.get("omega_max"),
                f"with v_max needs {wheel:.1f} rad/s at a wheel, over the "
                f"{C.WHEEL_SPEED_LIMIT} rad/s limit",
            )
        yaw_accel = _positive(f"{p}.yaw_accel_max", d.get("yaw_accel_max", cls.yaw_accel_max))
        return cls(start, jitter, v_max, a_max, omega_max, yaw_accel)


@dataclass(frozen=True)
class Goal:
    """Goal of the base centre ``position (x, y)`` [m], reached within ``tolerance`` [m]."""

    position: tuple[float, float] = (5.0, 0.0)
    tolerance: float = 0.15

    @classmethod
    def parse(cls, d: Mapping[str, Any], p: str) -> Goal:
        return cls(
            _vector(f"{p}.position", d.get("position", list(cls.position)), 2),
            _positive(f"{p}.tolerance", d.get("tolerance", cls.tolerance)),
        )


@dataclass(frozen=True)
class Human:
    """A person (a mocap capsule of ``radius`` [m]).

    ``model``: ``"careless"`` (walks straight at the point of robot 0's nominal path where that
    robot will be at ``crossing_time``, shifted by ``aim_offset`` along the path, ignoring the
    robots), ``"crossing"`` (walks straight across the corridor from a random point after
    ``start_delay``), ``"waypoints"`` (walks through ``n_waypoints`` random points of the
    corridor), ``"static"`` (stands at a random point of the corridor) or ``"social_force"``
    (walks a route of ``n_waypoints`` random points as a social-force walker, reacting to the
    other people, the robots and the walls; see :mod:`cbfkit_mj.hsr.social_force`). Ranges
    are ``[lo, hi]`` sampled uniformly per trial: ``speed`` [m/s] (the social walker's desired
    speed), ``crossing_time`` [s], ``aim_offset`` [m], ``approach_angle`` [rad] (deviation of
    the walking direction from the corridor's normal), ``start_delay`` [s].

    The social walker's parameters: ``relaxation_time`` tau [s] (how fast it returns to its
    desired velocity), ``repulsion`` A [m/s^2] and ``repulsion_range`` B [m] of the push
    ``A exp((r_ij - d_ij) / B)`` from other people and robots, ``wall_repulsion`` [m/s^2] and
    ``wall_range`` [m] the same for the walls, ``max_speed_factor`` (speed capped at this times
    the desired speed, >= 1).

    ``stops_for_robots`` (path-based people: careless, crossing, waypoints; default false): the
    person waits where it is while its next step would bring it within ``STOP_GAP`` of a
    robot's base (:func:`~cbfkit_mj.hsr.humans.crowd_step`), then walks on along its path, late
    by the time it waited; false: it walks on through a robot in its way and pushes it (a mocap
    body has no force limit). The social walkers react to the robots anyway.

    ``region`` ``[xmin, xmax, ymin, ymax]`` [m] (inside the corridor), or ``[]`` (default):
    where the static, waypoints and social-force people draw their points; ``[]`` draws the
    first point in the corridor's half farther from robot 0's start and the others in the whole
    corridor (a social walker's points are kept ``radius + wall_range`` off the walls).
    """

    model: str = "careless"
    radius: float = C.HUMAN_RADIUS
    speed: tuple[float, float] = (0.3, 0.6)
    crossing_time: tuple[float, float] = (6.0, 16.0)
    aim_offset: tuple[float, float] = (-0.25, 0.25)
    approach_angle: tuple[float, float] = (-0.4, 0.4)
    start_delay: tuple[float, float] = (0.0, 10.0)
    n_waypoints: int = 4
    relaxation_time: float = 0.5
    repulsion: float = 2.0
    repulsion_range: float = 0.3
    wall_repulsion: float = 2.0
    wall_range: float = 0.2
    max_speed_factor: float = 1.3
    region: tuple[float, ...] = ()
    stops_for_robots: bool = False

    @classmethod
    def parse(cls, d: Mapping[str, Any], p: str) -> Human:
        model = _choice(f"{p}.model", d.get("model", cls.model), HUMAN_MODELS)
        radius = _positive(f"{p}.radius", d.get("radius", cls.radius))
        if radius > 1.0:
            raise ScenarioError(f"{p}.radius", d.get("radius"), "must be <= 1.0 m")
        speed = _interval(f"{p}.speed", d.get("speed", list(cls.speed)), lower=0.0)
        ctime = _interval(
            f"{p}.crossing_time", d.get("crossing_time", list(cls.crossing_time)), lower=0.0
        )
        aim = _interval(f"{p}.aim_offset", d.get("aim_offset", list(cls.aim_offset)))
        angle = _interval(f"{p}.approach_angle", d.get("approach_angle", list(cls.approach_angle)))
        if max(abs(angle[0]), abs(angle[1])) >= math.pi / 2:
            raise ScenarioError(
                f"{p}.approach_angle", d.get("approach_angle"), "must lie in (-pi/2, pi/2)"
            )
        delay = _interval(
            f"{p}.start_delay", d.get("start_delay", list(cls.start_delay)), lower=0.0
        )
        n_wp = _int(f"{p}.n_waypoints", d.get("n_waypoints", cls.n_waypoints), minimum=2)
        if model != "static" and speed[1] <= 0:
            raise ScenarioError(f"{p}.speed", d.get("speed"), "must have hi > 0")
        factor = _number(f"{p}.max_speed_factor", d.get("max_speed_factor", cls.max_speed_factor))
        if factor < 1.0:
            raise ScenarioError(f"{p}.max_speed_factor", factor, "must be >= 1")
        return cls(
            model=model,
            radius=radius,
            speed=speed,
            crossing_time=ctime,
            aim_offset=aim,
            approach_angle=angle,
            start_delay=delay,
            n_waypoints=n_wp,
            relaxation_time=_positive(
                f"{p}.relaxation_time", d.get("relaxation_time", cls.relaxation_time)
            ),
            repulsion=_nonneg(f"{p}.repulsion", d.get("repulsion", cls.repulsion)),
            repulsion_range=_positive(
                f"{p}.repulsion_range", d.get("repulsion_range", cls.repulsion_range)
            ),
            wall_repulsion=_nonneg(
                f"{p}.wall_repulsion", d.get("wall_repulsion", cls.wall_repulsion)
            ),
            wall_range=_positive(f"{p}.wall_range", d.get("wall_range", cls.wall_range)),
            max_speed_factor=factor,
            region=_region(f"{p}.region", d.get("region", list(cls.region))),
            stops_for_robots=_bool(
                f"{p}.stops_for_robots", d.get("stops_for_robots", cls.stops_for_robots)
            ),
        )


def _region(path: str, value: Any) -> tuple[float, ...]:
    if isinstance(value, list | tuple) and len(value) == 0:
        return ()
    if not isinstance(value, list | tuple) or len(value) != 4:
        raise ScenarioError(
            path, value, "must be [] or a list of 4 numbers [xmin, xmax, ymin, ymax]"
        )
    box = _vector(path, value, 4)
    if box[0] >= box[1] or box[2] >= box[3]:
        raise ScenarioError(path, value, "must have xmin < xmax and ymin < ymax")
    return box


@dataclass(frozen=True)
class Fleet:
    """How the robots of ``[[robots]]`` keep clear of each other.

    ``coordination``: ``"decentralised"`` (each robot runs its own CBF-QP and takes the share
    ``responsibility`` in (0, 1] of every robot-robot barrier's class-K decay) or
    ``"centralised"``; ``robot_margin`` [m] >= 0: the safe distance between two base centres is
    ``2 * BASE_RADIUS + robot_margin``; ``sensor_noise`` [m] >= 0: the std of a robot's
    measurement of another robot's base centre; ``keep_right`` [m] in [0, 2]: the rule of the
    road of every robot's nominal, which moves over this far to the right of its goal line
    while a person or robot is ahead within its look-ahead (0: off; see
    :func:`cbfkit_mj.hsr.controller.keep_right`): symmetric standoffs of CBF-QPs, where each
    robot stops facing the other, are broken toward the same side.
    """

    coordination: str = "decentralised"
    responsibility: float = 0.5
    robot_margin: float = 0.1
    sensor_noise: float = 0.03
    keep_right: float = 0.0

    @classmethod
    def parse(cls, d: Mapping[str, Any], p: str) -> Fleet:
        rho = _number(f"{p}.responsibility", d.get("responsibility", cls.responsibility))
        if not 0.0 < rho <= 1.0:
            raise ScenarioError(f"{p}.responsibility", rho, "must lie in (0, 1]")
        return cls(
            _choice(f"{p}.coordination", d.get("coordination", cls.coordination), COORDINATIONS),
            rho,
            _nonneg(f"{p}.robot_margin", d.get("robot_margin", cls.robot_margin)),
            _nonneg(f"{p}.sensor_noise", d.get("sensor_noise", cls.sensor_noise)),
            _keep_right(f"{p}.keep_right", d.get("keep_right", cls.keep_right)),
        )


def _keep_right(path: str, value: Any) -> float:
    v = _nonneg(path, value)
    if v > 2.0:
        raise ScenarioError(path, value, "must lie in [0, 2] m")
    return v


@dataclass(frozen=True)
class FleetRobot:
    """One robot of the fleet: its start and limits (``robot``) and its ``goal``."""

    robot: Robot
    goal: Goal


# --- the lists ----------------------------------------------------------------------------------


def plain(table: Any) -> dict[str, Any]:
    """A table's dataclass as a plain dict (lists for tuples)."""
    return {f.name: _plain_value(getattr(table, f.name)) for f in fields(table)}


def _plain_value(v: Any) -> Any:
    return [_plain_value(x) for x in v] if isinstance(v, tuple) else v


def _entries(name: str, value: Any, most: int, what: str) -> list[Mapping[str, Any]]:
    if not isinstance(value, list | tuple):
        raise ScenarioError(name, value, f"must be a list of tables ([[{name}]])")
    if len(value) > most:
        raise ScenarioError(name, len(value), f"must list at most {most} {what} (entries)")
    for i, entry in enumerate(value):
        if not isinstance(entry, Mapping):
            raise ScenarioError(f"{name}[{i}]", entry, "must be a table")
    return list(value)


def _check_entry_keys(where: str, entry: Mapping[str, Any], allowed: set[str]) -> None:
    for key in entry:
        if key not in allowed:
            raise ScenarioError(
                f"{where}.{key}",
                entry[key],
                f"unknown field (expected one of {', '.join(sorted(allowed))})",
            )


def parse_humans(value: Any, template: Human) -> tuple[Human, ...]:
    """The ``[[humans]]`` entries, each over the ``[human]`` table ``template``."""
    base = plain(template)
    allowed = set(base)
    out = []
    for i, entry in enumerate(_entries("humans", value, MAX_PEOPLE, "people")):
        _check_entry_keys(f"humans[{i}]", entry, allowed)
        out.append(Human.parse({**base, **entry}, f"humans[{i}]"))
    return tuple(out)


def parse_robots(value: Any, robot: Robot, goal: Goal) -> tuple[FleetRobot, ...]:
    """The ``[[robots]]`` entries, each over the ``[robot]`` and ``[goal]`` tables."""
    base = plain(robot)
    allowed = set(base) | {"goal", "tolerance"}
    out = []
    for i, entry in enumerate(_entries("robots", value, MAX_ROBOTS, "robots")):
        p = f"robots[{i}]"
        _check_entry_keys(p, entry, allowed)
        r = Robot.parse({**base, **{k: v for k, v in entry.items() if k in base}}, p)
        g = Goal(
            _vector(f"{p}.goal", entry.get("goal", list(goal.position)), 2),
            _positive(f"{p}.tolerance", entry.get("tolerance", goal.tolerance)),
        )
        out.append(FleetRobot(r, g))
    return tuple(out)


def humans_to_dicts(humans: Sequence[Human], template: Human) -> list[dict[str, Any]]:
    """The ``[[humans]]`` entries as plain dicts: each with the fields that differ from the
    ``template`` (so a change of ``[human]`` reaches the entries that do not set the field)."""
    base = plain(template)
    return [{k: v for k, v in plain(h).items() if v != base[k]} for h in humans]


def robots_to_dicts(robots: Sequence[FleetRobot], robot: Robot, goal: Goal) -> list[dict]:
    """The ``[[robots]]`` entries as plain dicts (the fields that differ from the templates)."""
    base = {**plain(robot), "goal": list(goal.position), "tolerance": goal.tolerance}
    out = []
    for fr in robots:
        d = {**plain(fr.robot), "goal": list(fr.goal.position), "tolerance": fr.goal.tolerance}
        out.append({k: v for k, v in d.items() if v != base[k]})
    return out


def entry_dict(entry: Any) -> Any:
    """A ``[[humans]]`` / ``[[robots]]`` entry given as a :class:`Human` or :class:`FleetRobot`
    as the plain dict the parser reads; any other value unchanged."""
    if isinstance(entry, Human):
        return plain(entry)
    if isinstance(entry, FleetRobot):
        return {
            **plain(entry.robot),
            "goal": list(entry.goal.position),
            "tolerance": entry.goal.tolerance,
        }
    return entry


__all__ = [
    "COORDINATIONS",
    "HUMAN_MODELS",
    "MAX_PEOPLE",
    "MAX_ROBOTS",
    "Fleet",
    "FleetRobot",
    "Goal",
    "Human",
    "Robot",
    "parse_humans",
    "parse_robots",
]
