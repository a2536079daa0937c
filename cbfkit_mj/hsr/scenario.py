"""Typed schema of an HSR scenario, loaded from TOML and validated at load time.

A scenario is a tree of frozen dataclasses (hashable, so it can key compiled programs). Every table
and field has a default (the shipped ``hsr_corridor.toml`` spells them out), unknown
keys are errors (so a typo never goes unnoticed), and every bad value raises
:class:`ScenarioError` naming the dotted field, the value and what was expected::

    >>> load_scenario("hsr_corridor").human.speed
    (0.3, 0.6)

Several people and robots: ``[[humans]]`` and ``[[robots]]`` (arrays of tables) list them, each
entry over the ``[human]`` / ``[robot]`` and ``[goal]`` tables as templates, and ``[fleet]``
says how the robots share their barriers (see :mod:`cbfkit_mj.hsr.scenario_agents`). A
scenario without the lists has one person (``human``) and one robot (``robot``, ``goal``):
:attr:`Scenario.people` and :attr:`Scenario.fleet` give the agents either way.

Units are SI: metres, seconds, radians, m/s, m/s^2, rad/s.
"""

from __future__ import annotations

import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from cbfkit_mj.hsr import constants as C
from cbfkit_mj.hsr.scenario_agents import (
    HUMAN_MODELS,
    Fleet,
    FleetRobot,
    Goal,
    Human,
    Robot,
    entry_dict,
    humans_to_dicts,
    parse_humans,
    parse_robots,
    plain,
    robots_to_dicts,
)
from cbfkit_mj.hsr.scenario_fields import (
    ScenarioError,
    _bool,
    _choice,
    _int,
    _nonneg,
    _number,
    _positive,
    _risk,
    _sigma_bound,
    _string,
    _vector,
    check_agents,
)
from cbfkit_mj.hsr.scenario_fields import check_consistency as _check_consistency
from cbfkit_mj.hsr.scenario_planner import Planner

# --- schema ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Simulation:
    """``dt``: control period [s]; ``duration``: length of a trial [s]."""

    dt: float = 0.01
    duration: float = 40.0

    @property
    def num_steps(self) -> int:
        """Control steps per trial, ``round(duration / dt)``."""
        return int(round(self.duration / self.dt))

    @classmethod
    def parse(cls, d: Mapping[str, Any], p: str) -> Simulation:
        dt = _positive(f"{p}.dt", d.get("dt", cls.dt))
        duration = _positive(f"{p}.duration", d.get("duration", cls.duration))
        if duration < dt:
            raise ScenarioError(f"{p}.duration", d.get("duration"), f"must be >= dt ({dt})")
        return cls(dt, duration)


@dataclass(frozen=True)
class Physics:
    """MuJoCo options: ``n_substeps`` physics steps per control step; the physics timestep
    ``simulation.dt / n_substeps`` must be at most 0.01 s (the wheel servo's stability limit
    under Euler is ~0.012 s; see the shipped ``hsr_corridor.toml``)."""

    n_substeps: int = 1

    @classmethod
    def parse(cls, d: Mapping[str, Any], p: str) -> Physics:
        return cls(_int(f"{p}.n_substeps", d.get("n_substeps", cls.n_substeps)))


@dataclass(frozen=True)
class Corridor:
    """The admissible rectangle (the wall planes) ``[xmin, xmax] x [ymin, ymax]`` [m]."""

    xmin: float = -1.0
    xmax: float = 6.0
    ymin: float = -1.0
    ymax: float = 1.0

    @classmethod
    def parse(cls, d: Mapping[str, Any], p: str) -> Corridor:
        vals = {
            k: _number(f"{p}.{k}", d.get(k, getattr(cls, k)))
            for k in ("xmin", "xmax", "ymin", "ymax")
        }
        for lo, hi in (("xmin", "xmax"), ("ymin", "ymax")):
            if vals[hi] - vals[lo] <= 2 * C.BASE_RADIUS + 0.05:
                raise ScenarioError(
                    f"{p}.{hi}",
                    d.get(hi, vals[hi]),
                    f"must exceed {lo} + the robot's diameter + 0.05 m "
                    f"({vals[lo] + 2 * C.BASE_RADIUS + 0.05:.3f})",
                )
        return cls(**vals)


@dataclass(frozen=True)
class Sensor:
    """Position sensor of the human: isotropic Gaussian noise of std ``position_noise`` [m]."""

    position_noise: float = 0.03

    @classmethod
    def parse(cls, d: Mapping[str, Any], p: str) -> Sensor:
        return cls(_nonneg(f"{p}.position_noise", d.get("position_noise", cls.position_noise)))


ESTIMATORS = ("kalman", "ground_truth")


@dataclass(frozen=True)
class Estimator:
    """Estimator of the human state ``[xh, yh, vxh, vyh]``.

    ``kind``: ``"kalman"`` (constant-velocity Kalman filter on the noisy positions; white
    acceleration of spectral density ``accel_noise`` [m^2/s^3], prior velocity std
    ``initial_velocity_std`` [m/s]) or ``"ground_truth"`` (true position and velocity: a reference
    for studies only).
    """

    kind: str = "kalman"
    accel_noise: float = 0.02
    initial_velocity_std: float = 0.5

    @classmethod
    def parse(cls, d: Mapping[str, Any], p: str) -> Estimator:
        return cls(
            _choice(f"{p}.kind", d.get("kind", cls.kind), ESTIMATORS),
            _positive(f"{p}.accel_noise", d.get("accel_noise", cls.accel_noise)),
            _positive(
                f"{p}.initial_velocity_std", d.get("initial_velocity_std", cls.initial_velocity_std)
            ),
        )


#: ``auto``: the exact solver up to ``obstacles.EXACT_MAX_ROWS`` barrier rows, qpax beyond
QP_SOLVERS = ("exact", "qpax", "osqp", "auto")
#: controller kinds: the paper's CBF-QP on the estimate (``cbf``), tightened by a ``k``-sigma
#: bound of the estimator's covariance (``robust_cbf``) or by the radius of risk level ``p``
#: (``risk_cbf``), and the nominal LQR alone (``nominal``); see cbfkit_mj.hsr.controller
CONTROLLER_KINDS = ("cbf", "robust_cbf", "risk_cbf", "mppi_cbf", "mpc_cbf", "nominal")
#: the kinds whose nominal input is planned (``[planner]``), not the LQR
PLANNER_KINDS = ("mppi_cbf", "mpc_cbf")


@dataclass(frozen=True)
class Controller:
    """CBF-QP of the paper: ``min 1/2 ||u - u0||^2`` s.t. ``Lf h + Lg h u >= -alpha h`` for
    ``h_ff`` (``horizon`` T [s], safe distance ``R = r_robot + r_human + safety_margin`` [m]) and
    ``h_r1..h_r4`` (walls moved in by the robot radius + ``corridor_margin`` [m]); the speed limit
    ``|v| <= v_max`` enters as two more rows with gain ``speed_alpha`` [1/s].
    ``lqr_q`` (4,) weighs the error ``[along-track, cross-track, speed, heading]`` of the base
    centre w.r.t. the goal, ``lqr_r`` (2,) the inputs ``[a, omega]``; the gain is the LQR of the
    dynamic unicycle linearised at speed ``v_max`` along the start-goal line.

    ``kind`` (one of :data:`CONTROLLER_KINDS`) picks the controller; ``sigma_bound`` is the
    ``k`` of ``robust_cbf`` (the human's position and velocity errors are bounded by ``k``
    standard deviations of the Kalman filter's covariance), ``risk`` the per-step probability
    ``p`` in (0, 0.5) of ``risk_cbf`` (see :mod:`cbfkit_mj.hsr.controller`);
    ``stopping_guard`` widens the passive-safety supervisor's reach by how far an obstacle
    closing in at its estimated speed travels while the base brakes to a stop (see
    :func:`cbfkit_mj.hsr.commands.passive_safety`; off by default, on in the crowd and fleet
    scenarios, where people turn and start walking faster than a constant-velocity model
    foresees).
    """

    horizon: float = 3.0
    safety_margin: float = 0.1
    corridor_margin: float = 0.02
    alpha: float = 1.0
    speed_alpha: float = 10.0
    lqr_q: tuple[float, float, float, float] = (1.0, 4.0, 2.0, 1.0)
    lqr_r: tuple[float, float] = (1.0, 1.0)
    solver: str = "exact"
    kind: str = "robust_cbf"
    sigma_bound: float = 3.0
    risk: float = 0.05
    stopping_guard: bool = False

    @classmethod
    def parse(cls, d: Mapping[str, Any], p: str) -> Controller:
        q = _vector(f"{p}.lqr_q", d.get("lqr_q", list(cls.lqr_q)), 4)
        r = _vector(f"{p}.lqr_r", d.get("lqr_r", list(cls.lqr_r)), 2)
        for i, w in enumerate(q):
            if w < 0:
                raise ScenarioError(f"{p}.lqr_q[{i}]", w, "must be >= 0")
        for i, w in enumerate(r):
            if w <= 0:
                raise ScenarioError(f"{p}.lqr_r[{i}]", w, "must be > 0")
        return cls(
            _positive(f"{p}.horizon", d.get("horizon", cls.horizon)),
            _nonneg(f"{p}.safety_margin", d.get("safety_margin", cls.safety_margin)),
            _nonneg(f"{p}.corridor_margin", d.get("corridor_margin", cls.corridor_margin)),
            _positive(f"{p}.alpha", d.get("alpha", cls.alpha)),
            _positive(f"{p}.speed_alpha", d.get("speed_alpha", cls.speed_alpha)),
            q,
            r,
            _choice(f"{p}.solver", d.get("solver", cls.solver), QP_SOLVERS),
            _choice(f"{p}.kind", d.get("kind", cls.kind), CONTROLLER_KINDS),
            _sigma_bound(f"{p}.sigma_bound", d.get("sigma_bound", cls.sigma_bound)),
            _risk(f"{p}.risk", d.get("risk", cls.risk)),
            _bool(f"{p}.stopping_guard", d.get("stopping_guard", cls.stopping_guard)),
        )


@dataclass(frozen=True)
class MonteCarlo:
    """Batching of a Monte Carlo run: trials per compiled chunk, and which full trajectories are
    kept (the ``keep_worst`` trials of smallest minimum distance and the first ``keep_sample``)."""

    chunk_size: int = 1024
    keep_worst: int = 8
    keep_sample: int = 8

    @classmethod
    def parse(cls, d: Mapping[str, Any], p: str) -> MonteCarlo:
        return cls(
            _int(f"{p}.chunk_size", d.get("chunk_size", cls.chunk_size)),
            _int(f"{p}.keep_worst", d.get("keep_worst", cls.keep_worst), minimum=0),
            _int(f"{p}.keep_sample", d.get("keep_sample", cls.keep_sample), minimum=0),
        )


@dataclass(frozen=True)
class Scenario:
    """A whole HSR scenario (see the module docstring); build with :func:`load_scenario`."""

    name: str = "hsr_corridor"
    description: str = ""
    simulation: Simulation = field(default_factory=Simulation)
    physics: Physics = field(default_factory=Physics)
    corridor: Corridor = field(default_factory=Corridor)
    robot: Robot = field(default_factory=Robot)
    goal: Goal = field(default_factory=Goal)
    human: Human = field(default_factory=Human)
    sensor: Sensor = field(default_factory=Sensor)
    estimator: Estimator = field(default_factory=Estimator)
    controller: Controller = field(default_factory=Controller)
    planner: Planner = field(default_factory=Planner)
    montecarlo: MonteCarlo = field(default_factory=MonteCarlo)
    #: the ``[fleet]`` table
    fleet_options: Fleet = field(default_factory=Fleet, metadata={"table": "fleet"})
    #: the ``[[humans]]`` entries (empty: the one person is ``human``)
    humans: tuple[Human, ...] = ()
    #: the ``[[robots]]`` entries (empty: the one robot is ``robot`` with ``goal``)
    robots: tuple[FleetRobot, ...] = ()

    @property
    def people(self) -> tuple[Human, ...]:
        """The ``H`` people: the ``[[humans]]`` entries, else ``(human,)``."""
        return self.humans or (self.human,)

    @property
    def fleet(self) -> tuple[FleetRobot, ...]:
        """The ``M`` robots: the ``[[robots]]`` entries, else ``(FleetRobot(robot, goal),)``."""
        return self.robots or (FleetRobot(self.robot, self.goal),)

    @property
    def safe_distance(self) -> float:
        """``R`` of ``h_ff``: robot radius + human radius + safety margin [m]."""
        return C.BASE_RADIUS + self.human.radius + self.controller.safety_margin

    @property
    def collision_distance(self) -> float:
        """Centre distance below which robot and human touch: the sum of radii [m]."""
        return C.BASE_RADIUS + self.human.radius

    @property
    def safe_distances(self) -> tuple[float, ...]:
        """``(H,)`` safe distances [m] of a robot and each person: ``BASE_RADIUS + radius +
        controller.safety_margin``."""
        return tuple(C.BASE_RADIUS + h.radius + self.controller.safety_margin for h in self.people)

    @property
    def collision_distances(self) -> tuple[float, ...]:
        """``(H,)`` contact distances [m] of a robot and each person: the sums of radii."""
        return tuple(C.BASE_RADIUS + h.radius for h in self.people)

    @property
    def robot_safe_distance(self) -> float:
        """Safe distance of two base centres [m]: ``2 BASE_RADIUS + fleet.robot_margin``."""
        return 2 * C.BASE_RADIUS + self.fleet_options.robot_margin

    @property
    def robot_collision_distance(self) -> float:
        """Centre distance below which two bases touch [m]: ``2 BASE_RADIUS``."""
        return 2 * C.BASE_RADIUS

    def to_dict(self) -> dict[str, Any]:
        """Plain nested dict (lists for tuples), the inverse of :func:`parse_scenario`: tables
        by their TOML names (``fleet``), the ``humans`` / ``robots`` lists (only when not empty)
        as lists of dicts holding the fields that differ from the templates."""
        out: dict[str, Any] = {"name": self.name, "description": self.description}
        for name, f in _TABLES.items():
            out[name] = plain(getattr(self, f.name))
        if self.humans:
            out["humans"] = humans_to_dicts(self.humans, self.human)
        if self.robots:
            out["robots"] = robots_to_dicts(self.robots, self.robot, self.goal)
        return out


#: the tables by their TOML names (``[fleet]`` is the field ``fleet_options``)
_TABLES = {
    f.metadata.get("table", f.name): f
    for f in fields(Scenario)
    if f.name not in ("name", "description", "humans", "robots")
}
_LISTS = ("humans", "robots")


def _check_keys(path: str, d: Mapping[str, Any], cls: type) -> None:
    allowed = {f.name for f in fields(cls)}
    if cls is Scenario:
        allowed = {"name", "description", *_TABLES, *_LISTS}
    for key in d:
        if key not in allowed:
            where = f"{path}.{key}" if path else key
            raise ScenarioError(
                where, d[key], f"unknown field (expected one of {', '.join(sorted(allowed))})"
            )


def parse_scenario(data: Mapping[str, Any]) -> Scenario:
    """Validate a nested mapping (as read from TOML) into a :class:`Scenario`."""
    if not isinstance(data, Mapping):
        raise ScenarioError("<scenario>", data, "must be a table")
    _check_keys("", data, Scenario)
    kwargs: dict[str, Any] = {
        "name": _string("name", data.get("name", Scenario.name)),
        "description": _string("description", data.get("description", "")),
    }
    for name, f in _TABLES.items():
        cls = f.default_factory  # type: ignore[misc]
        table = data.get(name, {})
        if not isinstance(table, Mapping):
            raise ScenarioError(name, table, "must be a table")
        _check_keys(name, table, cls)
        kwargs[f.name] = cls.parse(table, name)
    kwargs["humans"] = parse_humans(data.get("humans", []), kwargs["human"])
    kwargs["robots"] = parse_robots(data.get("robots", []), kwargs["robot"], kwargs["goal"])
    scenario = Scenario(**kwargs)
    _check_consistency(scenario)
    check_agents(scenario)
    return scenario


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario TOML file, or a shipped scenario by name.

    ``path`` is a file, else the name of a shipped scenario (``"hsr_corridor"`` or
    ``"hsr_corridor.toml"``, see :func:`cbfkit_mj._paths.shipped_scenarios`): an existing file
    wins over a shipped name. Neither a file nor a shipped name, an unreadable file, malformed
    TOML or a bad field raise :class:`ScenarioError` (the first lists the shipped names).
    """
    from cbfkit_mj._paths import shipped_scenarios

    p = Path(path)
    if not p.exists() and p.parent == Path("."):
        shipped = shipped_scenarios()
        name = p.stem if p.suffix == ".toml" else p.name
        if name in shipped:
            p = shipped[name]
        else:
            raise ScenarioError(
                "<file>",
                str(path),
                "is neither a scenario file nor a shipped "
                f"scenario (shipped: {', '.join(shipped) or 'none'})",
            )
    try:
        text = p.read_bytes()
    except OSError as exc:
        reason = f"cannot be read ({exc.strerror})"
        if not p.exists():
            reason += f"; shipped scenarios by name: {', '.join(shipped_scenarios()) or 'none'}"
        raise ScenarioError("<file>", str(p), reason) from exc
    try:
        data = tomllib.loads(text.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ScenarioError("<file>", str(p), f"is not valid TOML ({exc})") from exc
    if not data:
        raise ScenarioError(
            "<file>",
            str(p),
            "is empty (a scenario file needs at least one "
            "table, e.g. [human]; fields it leaves out take their defaults)",
        )
    return parse_scenario(data)


def replace(scenario: Scenario, **tables: Mapping[str, Any]) -> Scenario:
    """A copy of ``scenario`` with some fields changed, validated again.

    ``replace(s, human={"speed": [0.8, 1.0]}, simulation={"duration": 10.0})``; a table's
    changes are merged into it, a list (``humans=[{...}, ...]``, ``robots=[...]``; entries as
    dicts or :class:`Human` / :class:`FleetRobot`) replaces the list. A change of ``human``
    (``robot``, ``goal``) reaches the entries that do not set the field themselves.
    """
    data = scenario.to_dict()
    for name, changes in tables.items():
        if name in ("name", "description"):
            data[name] = changes
            continue
        if name in _LISTS:
            if not isinstance(changes, list | tuple):
                raise ScenarioError(name, changes, f"must be a list of tables ([[{name}]])")
            data[name] = [entry_dict(e) for e in changes]
            continue
        if name not in data or not isinstance(data[name], dict):
            raise ScenarioError(name, changes, "unknown table")
        data[name] = {**data[name], **dict(changes)}
    return parse_scenario(data)


__all__ = [
    "ScenarioError",
    "Scenario",
    "Simulation",
    "Physics",
    "Corridor",
    "Robot",
    "Goal",
    "Human",
    "Sensor",
    "Estimator",
    "Controller",
    "MonteCarlo",
    "CONTROLLER_KINDS",
    "PLANNER_KINDS",
    "Planner",
    "HUMAN_MODELS",
    "Fleet",
    "FleetRobot",
    "load_scenario",
    "parse_scenario",
    "replace",
]
