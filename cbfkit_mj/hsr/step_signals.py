"""What one control step of the HSR closed loop shows its metrics: :class:`StepSignals`, read
off the true state of every robot and obstacle by :func:`step_signals` (which also folds the
robots' and pairs' :class:`~cbfkit_mj.hsr.agent_metrics.AgentMetrics`). The metric table of
:mod:`cbfkit_mj.hsr.metrics` reduces them over the steps of a trial.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from cbfkit_mj.hsr import constants as C
from cbfkit_mj.hsr.agent_metrics import AgentMetrics, fold_agents
from cbfkit_mj.hsr.commands import FALLBACK_BRAKE, FALLBACK_GUARD
from cbfkit_mj.hsr.geometry import base_centre
from cbfkit_mj.hsr.obstacles import num_people, obstacle_set
from cbfkit_mj.hsr.scenario import Scenario
from cbfkit_mj.qp.status import INACCURATE, INFEASIBLE

Array = jax.Array

#: a barrier condition counts as broken when its shortfall exceeds this (in the row's units)
VIOLATION_TOL = 1e-4
#: a speed counts as over the limit above this multiple of ``robot.v_max``
SPEED_LIMIT_TOL = 1.01
#: a collision at a speed ``|v|`` above this [m/s] is the moving robot's
MOVING_SPEED = 0.02
#: [s] a contact within this of the pair's last touch continues the same collision (a base
#: pushed by a person slides off and is met again; measured on hsr_crowd: such re-contacts
#: follow within 0.02-0.2 s)
CONTACT_GAP = 1.0
#: [rad] a base tilted further than this from upright is knocked over (see constants)
TIP_ANGLE = C.TIP_ANGLE


class StepSignals(NamedTuple):
    """What one control step shows the metrics, over every robot and obstacle (each ``()``).

    ``t`` [s]; ``distance`` [m] the true centre distance of the closest robot-person pair;
    ``touch`` some robot touched a person or another robot (engine contact, or a centre
    distance below the pair's contact distance); ``contact`` the engine's contact alone;
    ``goal`` every robot has come within its goal tolerance (by this step); ``penetration``
    [m] the largest signed depth of a base's footprint beyond the corridor (``> 0`` outside);
    ``speed`` [m/s] the largest ``|v|``; ``infeasible`` / ``inaccurate`` some robot's QP was;
    ``infeasible_ff`` some robot's QP was infeasible with one of its ``h_ff < 0`` (the
    future-focused CBF predicts contact within its horizon); ``infeasible_wall`` /
    ``infeasible_speed`` with its applied input breaking a corridor / the speed-limit condition
    by more than :data:`VIOLATION_TOL`; ``brake`` / ``guard`` some robot's supervisor braked
    for an infeasible QP / limited the input for an obstacle inside its safe distance;
    ``safe_margin`` [m] the smallest ``distance - R`` over every robot-obstacle pair (``R``
    the pair's safe distance: ``scenario.safe_distances`` for people,
    ``scenario.robot_safe_distance`` for robots); ``over_speed`` some robot's ``|v| >
    SPEED_LIMIT_TOL * v_max`` out of contact (at this and the previous step: a person pushing
    the base is not the base's speed); ``moving_collision`` a contact began (the pair had not
    touched for :data:`CONTACT_GAP`) while the robot moved at ``|v| > MOVING_SPEED`` at the step
    before (a person walking into a standing base pushes it: the speed during the contact is
    the push, not the robot's doing); ``approaching_collision`` a contact began while the robot
    drove *toward* that obstacle at more than ``MOVING_SPEED`` at the step before (its velocity
    ``v e(theta)`` along the unit vector to the obstacle: a base pushed by a person, which
    moves away from them, or one caught from behind while driving away, is not counted);
    ``approaching_violation`` some pair is below its ``R`` while the robot drives toward that
    obstacle at more than ``MOVING_SPEED`` (its own velocity along the line to it at this step:
    the breaches of the safe set the robot's motion makes worse, as opposed to a person walking
    into the standing or retreating base); ``tilt`` [rad] the largest tilt of a base from
    upright.
    """

    t: Array
    distance: Array
    touch: Array
    contact: Array
    goal: Array
    penetration: Array
    speed: Array
    infeasible: Array
    inaccurate: Array
    infeasible_ff: Array
    infeasible_wall: Array
    infeasible_speed: Array
    brake: Array
    guard: Array
    safe_margin: Array
    over_speed: Array
    moving_collision: Array
    approaching_collision: Array
    approaching_violation: Array
    tilt: Array


def step_signals(
    scenario: Scenario,
    t: Array,
    robot: Array,
    truth: Array,
    contact: Array,
    tilt: Array,
    data: Mapping[str, Array],
    agents: AgentMetrics,
) -> tuple[StepSignals, AgentMetrics, Array]:
    """The :class:`StepSignals` of one step, the robots' and pairs' metrics folded with it and
    the true centre distances ``(M, O)`` [m].

    ``t ()`` [s]; ``robot (M, 4)`` ``[x, y, v, theta]`` of the axle midpoints and ``truth (M, O,
    2)`` [m] every robot's obstacles' true centres (:func:`~cbfkit_mj.hsr.sensing.
    obstacle_truth`); ``contact (M, O)`` the engine's flags; ``tilt (M,)`` [rad] each base's
    tilt from upright (:func:`~cbfkit_mj.hsr.physics.robot_tilt`); ``data`` the controllers' dicts
    stacked over the robots (``status (M,)``, ``h (M, nb)``, ``violation (M, nb)``,
    ``fallback (M,)``; a missing ``fallback`` counts as ``FALLBACK_NONE``); ``agents`` the
    robots' and pairs' metrics so far (their speeds and touches of the previous step)."""
    obs = obstacle_set(scenario, 0)
    n_people = num_people(scenario)
    tilt = jnp.asarray(tilt, robot.dtype)
    n_obs = obs.size
    centre = base_centre(robot)
    dist = jnp.linalg.norm(centre[:, None, :] - truth, axis=-1)  # (M, O)
    goals = jnp.asarray([a.goal.position for a in scenario.fleet], robot.dtype)
    tols = jnp.asarray([a.goal.tolerance for a in scenario.fleet], robot.dtype)
    goal_dist = jnp.linalg.norm(centre - goals, axis=-1)
    at_goal = goal_dist <= tols
    c = scenario.corridor
    rad = C.BASE_RADIUS
    pen = jnp.max(
        jnp.stack(
            [
                c.xmin - (centre[:, 0] - rad),
                (centre[:, 0] + rad) - c.xmax,
                c.ymin - (centre[:, 1] - rad),
                (centre[:, 1] + rad) - c.ymax,
            ]
        ),
        axis=0,
    )  # (M,)
    fallback = data.get("fallback")
    fallback = jnp.zeros(robot.shape[0], jnp.int32) if fallback is None else fallback
    contact = jnp.asarray(contact, bool)
    touch = contact | (dist < jnp.asarray(obs.collision, dist.dtype))
    safe = jnp.stack([jnp.asarray(r, dist.dtype) for r in obs.safe])
    margin = dist - safe
    speed = jnp.abs(robot[:, 2])
    speed_cap = jnp.asarray(
        SPEED_LIMIT_TOL * np.asarray([a.robot.v_max for a in scenario.fleet]), robot.dtype
    )
    status = data["status"]
    infeasible = status == INFEASIBLE
    h, viol = data["h"], data["violation"]
    robot_touch = jnp.any(touch, axis=1)
    prev_touch = jnp.any(agents.pair_final_touch, axis=1)
    # a contact begins a collision when the pair has not touched for CONTACT_GAP (a base
    # pushed by a person slides off and is met again: one collision, not many)
    begins = touch & (t - agents.pair_last_touch > CONTACT_GAP)
    started = begins & (agents.final_speed[:, None] > MOVING_SPEED)
    # the robot's own velocity toward each obstacle [m/s]: v e(theta) . n (a base pushed by a
    # person moves away from them: negative)
    heading = jnp.stack([jnp.cos(robot[:, 3]), jnp.sin(robot[:, 3])], axis=-1)
    toward = (truth - centre[:, None, :]) / jnp.maximum(dist, 1e-9)[..., None]
    approach = robot[:, 2:3] * jnp.sum(heading[:, None, :] * toward, axis=-1)
    driven = begins & (agents.pair_final_approach > MOVING_SPEED)
    new_agents = fold_agents(
        agents,
        t,
        at_goal,
        goal_dist,
        speed,
        infeasible,
        dist,
        touch,
        margin < 0,
        started,
        driven,
        approach,
        tilt,
    )
    signals = StepSignals(
        t=t,
        distance=jnp.min(dist[:, :n_people]),
        touch=jnp.any(touch),
        contact=jnp.any(contact),
        goal=jnp.all(new_agents.goal_reached),
        penetration=jnp.max(pen),
        speed=jnp.max(speed),
        infeasible=jnp.any(infeasible),
        inaccurate=jnp.any(status == INACCURATE),
        infeasible_ff=jnp.any(infeasible & (jnp.min(h[:, :n_obs], axis=1) < 0)),
        infeasible_wall=jnp.any(
            infeasible & jnp.any(viol[:, n_obs : n_obs + 4] > VIOLATION_TOL, axis=1)
        ),
        infeasible_speed=jnp.any(infeasible & (viol[:, n_obs + 4] > VIOLATION_TOL)),
        brake=jnp.any(fallback == FALLBACK_BRAKE),
        guard=jnp.any(fallback == FALLBACK_GUARD),
        safe_margin=jnp.min(margin),
        over_speed=jnp.any((speed > speed_cap) & ~robot_touch & ~prev_touch),
        moving_collision=jnp.any(started),
        approaching_collision=jnp.any(driven),
        approaching_violation=jnp.any((margin < 0) & (approach > MOVING_SPEED)),
        tilt=jnp.max(tilt),
    )
    return signals, new_agents, dist


__all__ = [
    "CONTACT_GAP",
    "MOVING_SPEED",
    "SPEED_LIMIT_TOL",
    "TIP_ANGLE",
    "VIOLATION_TOL",
    "StepSignals",
    "step_signals",
]
