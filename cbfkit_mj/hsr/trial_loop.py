"""One trial of the HSR closed loop, before any plant: its keys (:func:`trial_keys`), its
initial state and human path (:func:`trial_init`), and the per-step controller side
(``controller_side``: sensor -> Kalman filter -> CBF-QP -> supervisor -> speed and turn commands ->
metrics), which :mod:`cbfkit_mj.hsr.closed_loop` drives with each plant.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from cbfkit_mj.hsr import constants as C
from cbfkit_mj.hsr.agent_metrics import AgentMetrics
from cbfkit_mj.hsr.commands import speed_command, turn_command
from cbfkit_mj.hsr.controller import make_controller
from cbfkit_mj.hsr.fleet_controller import FLEET_KINDS, make_fleet_controller
from cbfkit_mj.hsr.geometry import base_centre
from cbfkit_mj.hsr.humans import (
    CrowdPlan,
    crowd_state0,
    crowd_step,
    on_paths,
    sample_crowd,
)
from cbfkit_mj.hsr.metrics import TrialMetrics
from cbfkit_mj.hsr.metrics import metrics0 as _metrics0
from cbfkit_mj.hsr.metrics import update_metrics as _update_metrics
from cbfkit_mj.hsr.mpc_planner import hsr_mpc_planner
from cbfkit_mj.hsr.obstacles import num_obstacles, num_people, num_robots
from cbfkit_mj.hsr.planner import hsr_planner, planned_nominal, planner_carry, planner_key
from cbfkit_mj.hsr.scenario import PLANNER_KINDS, Scenario
from cbfkit_mj.hsr.sensing import filter_step, measure, obstacle_truth, sensing
from cbfkit_mj.hsr.tracking import KalmanSchedule, kalman_schedule

Array = jax.Array


class TrialInit(NamedTuple):
    """Initial conditions of a trial: ``robot0 (M, 4)`` ``[x, y, v, theta]`` of every robot's
    axle midpoint, the people's ``crowd`` plan (:class:`~cbfkit_mj.hsr.humans.CrowdPlan`: ``H``
    paths, the social walkers' parameters) and the ``sensor_key`` of the measurement noise."""

    robot0: Array
    crowd: CrowdPlan
    sensor_key: Array


class StepRecord(NamedTuple):
    """One step of a recorded trajectory (``(B, T, ...)`` stacked; ``M`` robots, ``H`` people,
    ``O = H + M - 1`` obstacles per robot, ``nb = O + 5`` barriers): ``robot (M, 4)``, ``human
    (H, 2)`` true positions, ``human_est (M, O, 4)`` every robot's estimates of its obstacles,
    ``measurement (M, O, 2)``, ``u (M, 2)`` applied, ``u_nom (M, 2)``, ``h (M, nb)``, ``status
    (M,)``, ``slack (M,)``, ``distance (M, O)`` true centre distances [m] to the obstacles,
    ``contact (M, O)``."""

    robot: Array
    human: Array
    human_est: Array
    measurement: Array
    u: Array
    u_nom: Array
    h: Array
    status: Array
    slack: Array
    distance: Array
    contact: Array


class Rollout(NamedTuple):
    """Output of :func:`simulate`: ``metrics`` (NumPy, ``(B,)`` each), ``record`` (NumPy
    :class:`StepRecord` ``(B, T, ...)`` or ``None``), ``t (T,)`` [s] and ``agents`` (NumPy
    :class:`~cbfkit_mj.hsr.agent_metrics.AgentMetrics`, ``(B, M)`` / ``(B, M, O)``)."""

    metrics: TrialMetrics
    record: StepRecord | None
    t: np.ndarray
    agents: AgentMetrics | None = None


def trial_keys(seed: int, n: int, first: int = 0) -> Array:
    """Keys of trials ``first .. first + n - 1`` of a run with ``seed``: trial ``i`` gets
    ``fold_in(key(seed), i)`` whatever the number of trials."""
    base = jax.random.key(int(seed))
    return jax.vmap(lambda i: jax.random.fold_in(base, i))(
        jnp.arange(int(first), int(first) + int(n), dtype=jnp.uint32)
    )


def trial_init(key: Array, scenario: Scenario) -> TrialInit:
    """Draw a trial's initial conditions: every robot's start pose jittered uniformly within its
    ``start_jitter`` (base centre; robot ``i`` of several draws with ``fold_in(k_start, i)``),
    speed 0, and the people's plan (:func:`~cbfkit_mj.hsr.humans.sample_crowd`)."""
    k_start, k_human, k_sensor = jax.random.split(key, 3)
    fleet = scenario.fleet
    poses, centres = [], []
    for i, agent in enumerate(fleet):
        r = agent.robot
        k_i = k_start if len(fleet) == 1 else jax.random.fold_in(k_start, i)
        jitter = jax.random.uniform(k_i, (3,), minval=-1.0, maxval=1.0) * jnp.asarray(
            r.start_jitter
        )
        cx, cy, th = jnp.asarray(r.start) + jitter
        poses.append(
            jnp.stack(
                [
                    cx - C.BASE_OFFSET * jnp.cos(th),
                    cy - C.BASE_OFFSET * jnp.sin(th),
                    jnp.zeros_like(cx),
                    th,
                ]
            )
        )
        centres.append(jnp.stack([cx, cy]))
    crowd = sample_crowd(k_human, scenario, jnp.stack(centres))
    return TrialInit(jnp.stack(poses), crowd, k_sensor)


def people_at(init: TrialInit, state: Array, t: Array, dtype: Any) -> tuple[Array, Array]:
    """``(positions (H, 2), velocities (H, 2))`` of the people at time ``t`` [s]: the path-based
    ones read off their paths at ``t``, the social walkers and those that stop for robots
    (``init.crowd.stops``: late on their paths by the time they waited) from the crowd ``state
    (H, 5)`` at ``t``."""
    pos, vel = (x.astype(dtype) for x in on_paths(init.crowd, t))
    moved = (init.crowd.social | init.crowd.stops)[:, None]
    return (
        jnp.where(moved, state[:, :2].astype(dtype), pos),
        jnp.where(moved, state[:, 2:4].astype(dtype), vel),
    )


class ControllerSide(NamedTuple):
    """The per-trial controller side of the loop (unbatched pure functions): ``init(key) ->
    TrialInit``; ``ctrl_init(init[, noise_std]) -> carry``; ``ctrl_step(init, k, robot (M, 4),
    contact (M, O), tilt (M,), carry) -> (carry, v_cmd (M,), omega (M,), people_next (H, 2),
    StepRecord)`` (``tilt`` [rad] each base's tilt from upright, for the metrics alone); ``dt``
    the control step [s]."""

    init: Callable[[Array], TrialInit]
    ctrl_init: Callable[[TrialInit], Any]
    ctrl_step: Callable[..., Any]
    dt: float


def controller_side(
    scenario: Scenario, kind: str, noise_levels: tuple[float, ...] | None = None
) -> ControllerSide:
    """Per-trial controller side of the loop: the people's motion, every robot's sensor,
    estimators and controller, the commands and the metrics.

    The controller carry is ``(z (M, O, 4), refs (M, 2), metrics, crowd (H, 4), agents, ...)``:
    every
    robot's estimates of its obstacles (:mod:`cbfkit_mj.hsr.sensing`), the speed and yaw-rate
    targets of the last step (:func:`~cbfkit_mj.hsr.commands.speed_command`,
    :func:`~cbfkit_mj.hsr.commands.turn_command`), the metrics (``carry[2]``), the people's
    state (:func:`~cbfkit_mj.hsr.humans.crowd_step`: the social walkers react to the robots'
    true positions) and the robots' and pairs' metrics (``carry[4]``,
    :class:`~cbfkit_mj.hsr.agent_metrics.AgentMetrics`); for the planner kinds (``mppi_cbf``, one
    robot and one person) it ends with the planner's ``(plan, held input)``
    (:func:`~cbfkit_mj.hsr.planner.planned_nominal`: MPPI replans every
    ``planner.replan_every`` steps, the robust CBF-QP filters every step).
    Each robot runs its own controller (:func:`~cbfkit_mj.hsr.controller.make_controller` with
    ``agent=i``: decentralised, see :mod:`cbfkit_mj.hsr.obstacles` for the split of
    responsibility between robots), or, with ``fleet.coordination = "centralised"``, one QP
    serves every robot (:func:`~cbfkit_mj.hsr.fleet_controller.make_fleet_controller`).

    With ``noise_levels`` (increasing stds [m]) the people's sensor noise std is a traced
    per-trial value instead of ``scenario.sensor.position_noise``: ``ctrl_init(init, noise_std
    ())`` takes it, and the carry gains an element after the crowd state (the std and its
    place among the levels). The sensor uses the std itself; the Kalman gains and covariances
    are those of :func:`~cbfkit_mj.hsr.tracking.kalman_schedule` at every level (computed on
    the host, as the untraced loop computes them), interpolated linearly between neighbouring
    levels in the form ``(1 - w) a + w b``. At a level (``noise_std`` equal to
    ``float32(level)``) the weight is exactly 0 or 1, so every step is the untraced loop's for
    ``sensor.position_noise = level``, bit for bit; between levels the filter is an
    interpolation of two Kalman filters.
    """
    dt = scenario.simulation.dt
    planned = kind in PLANNER_KINDS
    n_robots, n_people = num_robots(scenario), num_people(scenario)
    if planned and (n_robots > 1 or n_people > 1):
        raise ValueError(
            f"controller kind {kind!r} plans for one robot among one person; this scenario has "
            f"{n_robots} robots and {n_people} people (use cbf, robust_cbf, risk_cbf or nominal)"
        )
    n_obs = num_obstacles(scenario)
    social = any(h.model == "social_force" for h in scenario.people)
    stops = any(h.stops_for_robots and h.model != "social_force" for h in scenario.people)
    central = (
        n_robots > 1
        and scenario.fleet_options.coordination == "centralised"
        and kind in FLEET_KINDS
    )
    fleet = make_fleet_controller(scenario, kind) if central else None
    controllers = (
        [
            make_controller(scenario, kind, external_nominal=planned, agent=i)
            for i in range(n_robots)
        ]
        if not central
        else []
    )
    planner = (
        (hsr_mpc_planner(scenario) if kind == "mpc_cbf" else hsr_planner(scenario))
        if planned
        else None
    )
    est = scenario.estimator
    n_steps = scenario.simulation.num_steps
    sense = sensing(scenario)
    v_max = np.asarray([a.robot.v_max for a in scenario.fleet])
    yaw_accel = np.asarray([a.robot.yaw_accel_max for a in scenario.fleet])
    traced = noise_levels is not None
    if traced:
        levels = np.asarray([float(v) for v in noise_levels], np.float64)
        if (
            levels.ndim != 1
            or levels.size < 1
            or not np.all(np.isfinite(levels))
            or np.any(levels < 0)
            or np.any(np.diff(levels) <= 0)
        ):
            raise ValueError(
                "noise_levels must be a non-empty increasing sequence of stds "
                f">= 0 [m], got {noise_levels!r}"
            )
        tables = [
            kalman_schedule(dt, float(v), est.accel_noise, est.initial_velocity_std, n_steps)
            for v in levels
        ]
        if levels.size == 1:  # one level: a degenerate interval [level, level]
            levels, tables = np.repeat(levels, 2), tables * 2
        gain_table = np.stack([s.gains for s in tables])  # (L, N, 2)
        cov_table = np.stack([s.cov for s in tables])  # (L, N + 1, 3)

    def noise_place(std: Array, dtype: Any) -> tuple[Array, Array, Array]:
        """``(std, i, w)``: the std as ``dtype``, and ``levels[i] <= std <= levels[i + 1]`` with
        the weight ``w`` of ``levels[i + 1]`` (clipped to [0, 1] outside the levels)."""
        std = jnp.asarray(std, dtype)
        lv = jnp.asarray(levels, dtype)
        i = jnp.clip(jnp.searchsorted(lv, std, side="right") - 1, 0, lv.shape[0] - 2)
        width = lv[i + 1] - lv[i]
        w = jnp.where(width > 0, (std - lv[i]) / jnp.where(width > 0, width, 1), 0)
        return std, i.astype(jnp.int32), jnp.clip(w, 0, 1).astype(dtype)

    def step_schedule(noise: tuple[Array, Array, Array], k: Array, dtype: Any) -> Any:
        """The schedule of update ``k`` alone (one row, so the shared helpers index row 0)."""
        _, i, w = noise

        def row(table: np.ndarray, j: Array) -> Array:
            t = jnp.asarray(table, dtype)
            j = jnp.clip(j, 0, t.shape[1] - 1)
            return (1 - w) * t[i, j] + w * t[i + 1, j]

        return KalmanSchedule(row(gain_table, k - 1)[None], row(cov_table, k)[None], dt)

    def ctrl_init(init: TrialInit, noise_std: Array | None = None) -> Any:
        dtype = init.robot0.dtype
        refs = jnp.stack([init.robot0[:, 2], jnp.zeros((n_robots,), dtype)], axis=-1)
        crowd = crowd_state0(init.crowd).astype(dtype)
        metrics, agents = _metrics0(dtype, scenario)
        carry = (jnp.zeros((n_robots, n_obs, 4), dtype), refs, metrics, crowd, agents)
        if not traced:
            if noise_std is not None:
                raise ValueError("noise_std needs a loop made with noise_levels")
        elif noise_std is None:
            raise ValueError("a loop made with noise_levels needs ctrl_init(init, noise_std)")
        else:
            carry = (*carry, noise_place(noise_std, dtype))
        if planned:
            carry = (*carry, planner_carry(planner, dtype))
        return carry

    def ctrl_step(
        init: TrialInit, k: Array, robot: Array, contact: Array, tilt: Array, carry: Any
    ) -> tuple[Any, Array, Array, Array, StepRecord]:
        """-> (carry, v_cmd (M,), omega (M,), next people positions (H, 2), StepRecord)."""
        z, refs, metrics, crowd, agents = carry[:5]
        rest = carry[5:]
        dtype = robot.dtype
        t = k.astype(dtype) * dt
        people, people_vel = people_at(init, crowd, t, dtype)
        truth, velocity = obstacle_truth(robot, people, people_vel)
        if not traced:
            y = measure(sense, init.sensor_key, k, truth)
            z_new, cov = filter_step(sense, k, y, z.astype(dtype), truth, velocity)
        else:
            noise = rest[0]
            y = measure(sense, init.sensor_key, k, truth, people_std=noise[0])
            sched = step_schedule(noise, k, dtype)
            z_new, cov = filter_step(sense, k, y, z.astype(dtype), truth, velocity, sched)
        outs = []
        if central:
            u, data = fleet(t, robot, z_new, cov)
            outs = [(u[i], {key: v[i] for key, v in data.items()}) for i in range(n_robots)]
        for i, controller in enumerate(controllers):
            x_i = jnp.concatenate([robot[i], z_new[i].reshape(-1)])
            if planned:
                plan_carry, u_nom = planned_nominal(
                    planner, rest[-1], k, t, x_i, planner_key(init.sensor_key, k)
                )
                rest = (*rest[:-1], plan_carry)
                outs.append(controller(t, x_i, cov[i], u_nom))
            else:
                outs.append(controller(t, x_i, cov[i]))
        u = jnp.stack([o[0] for o in outs])
        data = {key: jnp.stack([o[1][key] for o in outs]) for key in outs[0][1]}
        v_cmd = speed_command(
            refs[:, 0], robot[:, 2], u[:, 0], dt, jnp.asarray(v_max, dtype), toward=data["toward"]
        )
        w_cmd = turn_command(refs[:, 1], u[:, 1], dt, jnp.asarray(yaw_accel, dtype))
        metrics, agents, dist = _update_metrics(
            metrics, agents, scenario, t, robot, truth, contact, tilt, data
        )
        if social or stops:  # the other path-based people are read off their paths
            crowd = crowd_step(init.crowd, crowd, t, dt, base_centre(robot), C.BASE_RADIUS)
        p_next, _ = people_at(init, crowd, t + dt, dtype)
        rec = StepRecord(
            robot,
            people,
            z_new,
            y,
            u,
            data["u_nom"],
            data["h"],
            data["status"],
            data["slack"],
            dist,
            contact,
        )
        carry = (z_new, jnp.stack([v_cmd, w_cmd], axis=-1), metrics, crowd, agents, *rest)
        return carry, v_cmd, w_cmd, p_next, rec

    return ControllerSide(lambda key: trial_init(key, scenario), ctrl_init, ctrl_step, dt)


__all__ = [
    "ControllerSide",
    "Rollout",
    "StepRecord",
    "TrialInit",
    "controller_side",
    "people_at",
    "trial_init",
    "trial_keys",
]
