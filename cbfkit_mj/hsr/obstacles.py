"""What one robot of a scenario must keep clear of: its obstacle set.

A scenario has ``H >= 1`` people (``scenario.people``) and ``M >= 1`` robots
(``scenario.fleet``). Robot ``i`` sees ``O = H + M - 1`` obstacles, in a fixed order: the people
``0 .. H - 1``, then the other robots ``others(M)[i]`` in increasing index. Each obstacle is a
disc moving with a constant estimated velocity over the barrier's horizon; robot ``i`` keeps
one future-focused (tube) barrier per obstacle, so its CBF-QP has ``O + 5`` rows (``h_ff`` per
obstacle, the four walls, the speed limit).

**Why one barrier per obstacle** (and not a smooth minimum of them): the QP keeps every
``h_ff_o >= 0`` exactly, each with its own class-K condition, and tells which obstacle is binding;
a log-sum-exp combination is a single row whose zero level set lies *inside* the true safe
set by up to ``log(O) / kappa`` and whose gradient blends obstacles far apart. The QP grows by
one row per obstacle, which the exact solver handles up to :data:`EXACT_MAX_ROWS` rows; beyond
that ``controller.solver = "auto"`` picks the batched interior-point solver.

**Responsibility between robots** (decentralised, ``fleet.coordination = "decentralised"``):
the future-focused barrier ``h(x_i, x_j)`` of two robots changes as
``dh = grad_i h . x_i' + grad_j h . x_j'``. Robot ``i`` enforces only *its own* part,
``grad_i h . (f_i + g_i u_i) >= -rho alpha h`` (the other robot's estimated state enters the
barrier's value and gradient, but its motion is not in ``i``'s drift), and robot ``j`` the
rest with share ``1 - rho``; with every robot using the same ``rho = fleet.responsibility``
(default 1/2, the reciprocal split) and the same barrier, the two conditions add up to
``dh >= -alpha h``. People are not controlled: their constant-velocity motion is in the drift
and the robot takes the whole condition (share 1).

Everything here is static configuration (Python floats and tuples): it fixes shapes and row
counts at trace time.
"""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import numpy as np

from cbfkit_mj import _validate
from cbfkit_mj.hsr import constants as C
from cbfkit_mj.hsr.scenario import Scenario

#: the exact QP solver is used up to this many rows (``O + 5`` barrier rows); beyond it the
#: batched interior-point solver (``"auto"``)
EXACT_MAX_ROWS = 16


class ObstacleSet(NamedTuple):
    """Robot ``agent``'s obstacles (length ``O`` tuples): ``safe`` the safe distance ``R_o``
    [m] between the base centre and obstacle ``o``'s centre, ``collision`` the contact distance
    (sum of radii) [m], ``moving`` whether the obstacle's estimated velocity is in the drift
    (people: True; other robots under the reciprocal split: False), ``share`` the robot's share
    of the class-K decay, ``robot`` the index of the robot an obstacle is (``-1`` for people)."""

    agent: int
    safe: tuple[Any, ...]
    collision: tuple[float, ...]
    moving: tuple[bool, ...]
    share: tuple[Any, ...]
    robot: tuple[int, ...]

    @property
    def size(self) -> int:
        """``O``, the number of obstacles."""
        return len(self.safe)


def others(num_robots: int) -> np.ndarray:
    """``(M, M - 1)`` int32: row ``i`` lists the robots other than ``i``, in increasing order
    (robot ``i``'s obstacle, and contact column, ``H + c`` is robot ``others(M)[i, c]``)."""
    m = _validate.positive_int("num_robots", num_robots)
    return np.array([[j for j in range(m) if j != i] for i in range(m)], np.int32).reshape(
        m, max(m - 1, 0)
    )


def num_robots(scenario: Scenario) -> int:
    """``M``, the robots of the scenario."""
    return len(scenario.fleet)


def num_people(scenario: Scenario) -> int:
    """``H``, the people of the scenario."""
    return len(scenario.people)


def num_obstacles(scenario: Scenario) -> int:
    """``O = H + M - 1``, the obstacles every robot sees."""
    return num_people(scenario) + num_robots(scenario) - 1


def obstacle_set(scenario: Scenario, agent: int = 0) -> ObstacleSet:
    """The :class:`ObstacleSet` of robot ``agent`` (see the module docstring)."""
    m = num_robots(scenario)
    if not 0 <= int(agent) < m:
        raise ValueError(f"agent must be a robot index in [0, {m}), got {agent!r}")
    margin = scenario.controller.safety_margin
    safe = [C.BASE_RADIUS + h.radius + margin for h in scenario.people]
    collision = [C.BASE_RADIUS + h.radius for h in scenario.people]
    moving = [True] * len(safe)
    share: list[Any] = [1.0] * len(safe)
    robot = [-1] * len(safe)
    table = fleet_table(scenario)
    for j in others(m)[int(agent)]:
        safe.append(scenario.robot_safe_distance)
        collision.append(2 * C.BASE_RADIUS)
        reciprocal = table.coordination == "decentralised"
        moving.append(not reciprocal)
        share.append(table.responsibility if reciprocal else 1.0)
        robot.append(int(j))
    return ObstacleSet(
        int(agent), tuple(safe), tuple(collision), tuple(moving), tuple(share), tuple(robot)
    )


def fleet_table(scenario: Scenario) -> Any:
    """The scenario's ``[fleet]`` table (coordination, responsibility, margins, sensor)."""
    return scenario.fleet_options


def agent_scenario(scenario: Scenario, agent: int = 0) -> Scenario:
    """The scenario as robot ``agent`` sees it: ``robot`` and ``goal`` replaced by that robot's
    (its start, limits and goal: the LQR nominal and the limits of its QP). Robot 0 of a
    single-robot scenario is the scenario itself."""
    fleet = scenario.fleet
    if not 0 <= int(agent) < len(fleet):
        raise ValueError(f"agent must be a robot index in [0, {len(fleet)}), got {agent!r}")
    me = fleet[int(agent)]
    if me.robot == scenario.robot and me.goal == scenario.goal:
        return scenario
    return dataclasses.replace(scenario, robot=me.robot, goal=me.goal)


def barrier_names(scenario: Scenario, agent: int = 0) -> tuple[str, ...]:
    """Names of robot ``agent``'s ``O + 5`` barriers: ``h_ff`` (one obstacle) or ``h_ff_p{j}``
    per person and ``h_ff_r{j}`` per other robot, then ``h_r1..h_r4``, ``h_v``."""
    obs = obstacle_set(scenario, agent)
    walls = ("h_r1", "h_r2", "h_r3", "h_r4", "h_v")
    if obs.size == 1 and obs.robot[0] < 0:
        return ("h_ff", *walls)
    people = [f"h_ff_p{j}" for j, r in enumerate(obs.robot) if r < 0]
    robots = [f"h_ff_r{r}" for r in obs.robot if r >= 0]
    return (*people, *robots, *walls)


__all__ = [
    "EXACT_MAX_ROWS",
    "ObstacleSet",
    "agent_scenario",
    "barrier_names",
    "fleet_table",
    "num_obstacles",
    "num_people",
    "num_robots",
    "obstacle_set",
    "others",
]
