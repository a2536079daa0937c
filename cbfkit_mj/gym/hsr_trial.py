"""One HSR corridor trial as an environment's pure functions (the functional core of the HSR
environments), built from the lab's pieces.

The environment steps the closed loop of :mod:`cbfkit_mj.hsr.closed_loop` with the agent in
the controller's seat. Per control step ``k`` (``t = k dt``)::

    obs_k = [robot_k, z_k]                       # true robot, the human *estimate*
    u_k = agent(obs_k)                           # [a, omega] (or the safety filter's)
    v_ref = speed_command(v_ref, v, a, dt, ...)  # the loop's speed target (hsr/commands.py)
    w_ref = turn_command(w_ref, omega, dt, ...)  # the loop's yaw-rate target
    plant = step(plant, actuate(v_ref, w_ref), human_position(t + dt))
    y = sensor(human_position(t + dt), key_k+1)  # the loop's sensor (hsr/tracking.py)
    z_k+1 = kalman(k + 1, y, z_k)                # its Kalman filter, precomputed schedule

The trial (start pose, human path, sensor noise) is :func:`~cbfkit_mj.hsr.trial_loop.trial_init`
of the episode's key, so episode ``j`` of seed ``s`` is trial ``j`` of a closed-loop run with
seed ``s``. The safety filter is the lab's controller with an external nominal input
(:func:`~cbfkit_mj.hsr.controller.make_controller` with ``external_nominal=True``: the CBF-QP on
the estimate with the tube barrier, then the passive-safety supervisor), whose ``toward`` caps
the speed target as in the loop.

Every function here is per trial (no batch axis); :mod:`cbfkit_mj.gym.hsr_batch` vmaps them.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from cbfkit_mj.gym.safety_filter import FilterResult
from cbfkit_mj.hsr import sensing as S
from cbfkit_mj.hsr.commands import speed_command, turn_command
from cbfkit_mj.hsr.controller import CONTROLLER_KINDS, control_limits, make_controller
from cbfkit_mj.hsr.geometry import base_centre
from cbfkit_mj.hsr.plants import scenario_plant
from cbfkit_mj.hsr.scenario import Scenario
from cbfkit_mj.hsr.trial_loop import TrialInit, people_at, trial_init
from cbfkit_mj.systems import wrap_angle

Array = jax.Array
OBS_DIM = 8


class HSRTrial(NamedTuple):
    """The controller side of one trial between steps: ``init`` (:class:`TrialInit`: start,
    human path, sensor key), ``k ()`` int32 the control step the robot is at, ``z (4,)`` the
    human estimate ``[xh, yh, vxh, vyh]`` after measurement ``k``, ``cov (4, 4)`` its
    covariance, ``refs (2,)`` the last speed and yaw-rate targets ``[v_ref, w_ref]``."""

    init: TrialInit
    k: Array
    z: Array
    cov: Array
    refs: Array


class Signals(NamedTuple):
    """What one step reports, on the *true* state after it: ``obs (8,)``, ``reward ()``
    (progress of the base centre to the goal over ``v_max dt``: about 1 per step at top speed
    straight at it), ``goal ()`` bool (the centre within the goal tolerance), ``distance ()``
    the true centre distance robot-human [m], ``unsafe ()`` bool (``distance`` below the safe
    distance ``R``: the safe set left), ``collision ()`` bool (contact, or ``distance`` below
    the sum of radii), ``contact ()`` bool (the engine's flag), ``goal_distance ()`` [m],
    ``speed ()`` ``|v|`` [m/s]."""

    obs: Array
    reward: Array
    goal: Array
    distance: Array
    unsafe: Array
    collision: Array
    contact: Array
    goal_distance: Array
    speed: Array


class TrialFunctions(NamedTuple):
    """The per-trial functions of :func:`trial_functions` (see there)."""

    start: Callable[[Array], tuple[HSRTrial, Array, Array]]
    context: Callable[[HSRTrial, Array], tuple[Array, Array, Array]]
    act: Callable[[HSRTrial, Array, Array, Array], tuple[HSRTrial, Array, Array]]
    sense: Callable[[HSRTrial, Array, Array, Array], tuple[HSRTrial, Signals]]
    dt: float
    num_steps: int


def estimator(scenario: Scenario) -> Callable[[TrialInit, Array, Array], tuple[Array, Array]]:
    """``estimate(init, k, z) -> (z_k (4,), cov_k (4, 4))``: the closed loop's own sensor and
    constant-velocity Kalman filter on its schedule (:mod:`cbfkit_mj.hsr.sensing`, one robot
    and one person), so the agent sees what the loop's controller sees."""
    s = S.sensing(scenario)
    dt = scenario.simulation.dt

    def estimate_z(init: TrialInit, k: Array, z: Array) -> tuple[Array, Array]:
        dtype = z.dtype
        people, vel = person_at(init, k.astype(dtype) * dt, dtype)
        truth, velocity = S.obstacle_truth(jnp.zeros((1, 4), dtype), people[None], vel[None])
        y = S.measure(s, init.sensor_key, k, truth)
        z_new, cov = S.filter_step(s, k, y, z[None, None], truth, velocity)
        return z_new[0, 0], cov[0, 0]

    return estimate_z


def person_at(init: TrialInit, t: Array, dtype: Any) -> tuple[Array, Array]:
    """``(position (2,), velocity (2,))`` of the trial's one person at time ``t`` [s] (read off
    its path: the environments take path-based people only)."""
    zeros = jnp.zeros((init.crowd.social.shape[0], 4), dtype)
    pos, vel = people_at(init, zeros, t, dtype)
    return pos[0], vel[0]


def observation(robot: Array, z: Array) -> Array:
    """``(8,)``: ``robot (4,)`` ``[x, y, v, theta]`` (axle midpoint, ``theta`` wrapped to
    ``(-pi, pi]``) then the human estimate ``z (4,)`` ``[xh, yh, vxh, vyh]``."""
    return jnp.concatenate([robot.at[3].set(wrap_angle(robot[3])), z])


def trial_functions(scenario: Scenario, plant: str) -> TrialFunctions:
    """The pure per-trial functions of an HSR environment on ``plant`` (its ``actuate``):

    - ``start(key) -> (trial, robot0 (4,), human0 (2,))``: the trial of ``key``
      (:func:`~cbfkit_mj.hsr.trial_loop.trial_init`), with the first measurement folded in;
    - ``context(trial, robot (4,)) -> (t (), x8 (8,), cov (4, 4))``: what the controller sees;
    - ``act(trial, robot (4,), u (2,), toward ()) -> (trial, command (2,), human_next (2,))``:
      the speed and yaw-rate targets for ``u = [a, omega]`` (clipped to the action box;
      ``toward`` the supervisor's cap,
      0 for none), the plant's command for them and the human's position at ``t + dt``;
    - ``sense(trial, robot_prev (4,), robot (4,), contact ()) -> (trial, Signals)``: the next
      step's measurement and estimate, and the step's :class:`Signals` on the true state.
    """
    check_single_agent(scenario)
    dt = scenario.simulation.dt
    v_max = scenario.robot.v_max
    yaw_accel = scenario.robot.yaw_accel_max
    actuate = scenario_plant(scenario, plant).actuate
    estimate = estimator(scenario)
    limits = action_bounds(scenario)

    def start(key: Array) -> tuple[HSRTrial, Array, Array]:
        init = trial_init(key, scenario)
        robot0 = init.robot0[0]
        dtype = robot0.dtype
        k = jnp.zeros((), jnp.int32)
        z, cov = estimate(init, k, jnp.zeros(4, dtype))
        refs = jnp.stack([robot0[2], jnp.zeros((), dtype)])
        human0, _ = person_at(init, jnp.zeros((), dtype), dtype)
        return HSRTrial(init, k, z, cov, refs), robot0, human0

    def context(trial: HSRTrial, robot: Array) -> tuple[Array, Array, Array]:
        t = trial.k.astype(robot.dtype) * dt
        return t, jnp.concatenate([robot, trial.z]), trial.cov

    def act(
        trial: HSRTrial, robot: Array, u: Array, toward: Array
    ) -> tuple[HSRTrial, Array, Array]:
        lim = jnp.asarray(limits, robot.dtype)
        u = jnp.clip(u.astype(robot.dtype), -lim, lim)
        v_cmd = speed_command(trial.refs[0], robot[2], u[0], dt, v_max, toward=toward)
        w_cmd = turn_command(trial.refs[1], u[1], dt, yaw_accel)
        t_next = (trial.k + 1).astype(robot.dtype) * dt
        human_next, _ = person_at(trial.init, t_next, robot.dtype)
        trial = trial._replace(refs=jnp.stack([v_cmd, w_cmd]))
        return trial, actuate(v_cmd, w_cmd), human_next

    def sense(
        trial: HSRTrial, robot_prev: Array, robot: Array, contact: Array
    ) -> tuple[HSRTrial, Signals]:
        k = trial.k + 1
        z, cov = estimate(trial.init, k, trial.z)
        trial = trial._replace(k=k, z=z, cov=cov)
        progress = goal_distance(scenario, robot_prev) - goal_distance(scenario, robot)
        return trial, true_signals(scenario, trial, robot, contact, progress / (v_max * dt))

    return TrialFunctions(start, context, act, sense, dt, scenario.simulation.num_steps)


def check_single_agent(scenario: Scenario) -> None:
    """The HSR environments drive one robot among one path-based person: raise a
    ``ValueError`` naming the scenario's agents otherwise."""
    m, h = len(scenario.fleet), len(scenario.people)
    social = [p.model for p in scenario.people if p.model == "social_force"]
    stops = [p for p in scenario.people if p.stops_for_robots]
    if m != 1 or h != 1 or social or stops:
        raise ValueError(
            f"the HSR environments take one robot and one person walking a path; scenario "
            f"{scenario.name!r} has {m} robots and {h} people"
            + (" (a social-force walker)" if social else "")
            + (
                " (a person with stops_for_robots = true, which waits for the robot)"
                if stops
                else ""
            )
        )


def goal_distance(scenario: Scenario, robot: Array) -> Array:
    """Distance ``()`` [m] of the base centre of ``robot (4,)`` to the scenario's goal."""
    goal = jnp.asarray(scenario.goal.position, robot.dtype)
    return jnp.linalg.norm(base_centre(robot) - goal)


def true_signals(
    scenario: Scenario, trial: HSRTrial, robot: Array, contact: Array, reward: Array
) -> Signals:
    """The :class:`Signals` of ``trial`` at its step ``trial.k`` with the true ``robot (4,)``,
    the engine's ``contact ()`` and the step's ``reward ()`` (the human's true position from
    its path at ``t = k dt``; the observation from the trial's estimate)."""
    t = trial.k.astype(robot.dtype) * scenario.simulation.dt
    human, _ = person_at(trial.init, t, robot.dtype)
    dist = jnp.linalg.norm(base_centre(robot) - human)
    d_goal = goal_distance(scenario, robot)
    contact = jnp.asarray(contact, bool)
    return Signals(
        obs=observation(robot, trial.z),
        reward=jnp.asarray(reward, robot.dtype),
        goal=d_goal <= scenario.goal.tolerance,
        distance=dist,
        unsafe=dist < scenario.safe_distance,
        collision=contact | (dist < scenario.collision_distance),
        contact=contact,
        goal_distance=d_goal,
        speed=jnp.abs(robot[2]),
    )


def start_signals(scenario: Scenario, trial: HSRTrial, robot: Array, contact: Array) -> Signals:
    """The :class:`Signals` of a trial at its start (reward 0): what ``reset`` reports."""
    return true_signals(scenario, trial, robot, contact, jnp.zeros((), robot.dtype))


def filter_step(scenario: Scenario, kind: str) -> Callable[..., FilterResult]:
    """The HSR safety filter ``step(context, u_raw (2,)) -> FilterResult``, ``context = (t (),
    x8 (8,), cov (4, 4))``: the lab's controller of ``kind`` with the agent's ``u_raw`` as the
    nominal input (:func:`~cbfkit_mj.hsr.controller.make_controller` with
    ``external_nominal=True``: the CBF-QP, then the passive-safety supervisor). ``barriers``
    are the six barriers as enforced (``h_ff`` as the tube barrier; names
    :data:`~cbfkit_mj.hsr.controller.BARRIER_NAMES`), ``hint`` the supervisor's ``toward``,
    ``extra`` ``fallback ()`` and ``tube (2,)``."""
    if kind not in CONTROLLER_KINDS:
        raise ValueError(f"kind must be one of {CONTROLLER_KINDS}, got {kind!r}")
    controller = make_controller(scenario, kind, external_nominal=True)

    def step(context: tuple[Array, Array, Array], u_raw: Array) -> FilterResult:
        t, x8, cov = context
        u, data = controller(t, x8, cov, jnp.asarray(u_raw, x8.dtype))
        extra = {"fallback": data["fallback"], "tube": data["tube"]}
        return FilterResult(u, data["status"], data["h"], data["toward"], extra)

    return step


@functools.lru_cache(maxsize=16)
def filter_function(scenario: Scenario, kind: str, batched: bool) -> Callable[..., FilterResult]:
    """:func:`filter_step` jitted once per scenario and kind (vmapped over a leading ``N`` axis
    of the context and ``u_raw`` when ``batched``)."""
    step = filter_step(scenario, kind)
    return jax.jit(jax.vmap(step) if batched else step)


def observation_bounds(scenario: Scenario) -> tuple[np.ndarray, np.ndarray]:
    """``(low, high)`` ``(8,)`` float32 of the observation: robot and human positions within
    the corridor widened by how far anyone can walk or drive in a trial (and the careless
    human's approach from outside it) plus 10 m, the robot's speed within ``2 v_max + 1``,
    ``theta`` within ``[-pi, pi]``, the estimated human velocity within ``+-100`` m/s (a loose
    bound: the filter's first updates may overshoot)."""
    c, h = scenario.corridor, scenario.human
    duration = scenario.simulation.duration
    walk = h.speed[1] * (duration + max(h.crossing_time[1], h.start_delay[1]))
    reach = max(abs(c.xmin), abs(c.xmax), abs(c.ymin), abs(c.ymax)) + walk + 10.0
    reach += scenario.robot.v_max * duration
    speed = 2.0 * scenario.robot.v_max + 1.0
    high = np.array([reach, reach, speed, np.pi, reach, reach, 100.0, 100.0], np.float32)
    return -high, high


def action_bounds(scenario: Scenario) -> np.ndarray:
    """``[a_max, omega_max]`` ``(2,)`` float32: the action box ``|a| <= a_max``, ``|omega| <=
    omega_max`` (the QP's input box)."""
    return control_limits(scenario).astype(np.float32)


__all__ = [
    "OBS_DIM",
    "HSRTrial",
    "Signals",
    "TrialFunctions",
    "action_bounds",
    "check_single_agent",
    "estimator",
    "filter_function",
    "filter_step",
    "goal_distance",
    "observation",
    "observation_bounds",
    "start_signals",
    "trial_functions",
    "true_signals",
]
