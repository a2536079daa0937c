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
from cbfkit_mj.hsr.commands import speed_command, turn_command
from cbfkit_mj.hsr.controller import make_controller
from cbfkit_mj.hsr.humans import HumanPath, human_position, human_velocity, sample_human
from cbfkit_mj.hsr.metrics import TrialMetrics
from cbfkit_mj.hsr.metrics import metrics0 as _metrics0
from cbfkit_mj.hsr.metrics import update_metrics as _update_metrics
from cbfkit_mj.hsr.planner import hsr_planner, planned_nominal, planner_carry, planner_key
from cbfkit_mj.hsr.scenario import PLANNER_KINDS, Scenario
from cbfkit_mj.hsr.tracking import (
    KalmanSchedule,
    human_sensor,
    kalman_schedule,
    scheduled_covariance,
    scheduled_kalman_update,
)

Array = jax.Array


class TrialInit(NamedTuple):
    """Initial conditions of a trial: ``robot0 (4,)`` ``[x, y, v, theta]`` of the axle midpoint,
    the human's ``path`` and the ``sensor_key`` of its measurement noise."""

    robot0: Array
    path: HumanPath
    sensor_key: Array


class StepRecord(NamedTuple):
    """One step of a recorded trajectory (``(B, T, ...)`` stacked): ``robot (4,)``,
    ``human (2,)`` true position, ``human_est (4,)`` estimate, ``measurement (2,)``, ``u (2,)``
    applied, ``u_nom (2,)``, ``h (nb,)``, ``status ()``, ``slack ()``, ``distance ()`` centre
    distance [m], ``contact ()``."""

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
    :class:`StepRecord` ``(B, T, ...)`` or ``None``), ``t (T,)`` [s]."""

    metrics: TrialMetrics
    record: StepRecord | None
    t: np.ndarray


def trial_keys(seed: int, n: int, first: int = 0) -> Array:
    """Keys of trials ``first .. first + n - 1`` of a run with ``seed``: trial ``i`` gets
    ``fold_in(key(seed), i)`` whatever the number of trials."""
    base = jax.random.key(int(seed))
    return jax.vmap(lambda i: jax.random.fold_in(base, i))(
        jnp.arange(int(first), int(first) + int(n), dtype=jnp.uint32)
    )


def trial_init(key: Array, scenario: Scenario) -> TrialInit:
    """Draw a trial's initial conditions: the start pose jittered uniformly within
    ``robot.start_jitter`` (base centre), speed 0, and the human path."""
    k_start, k_human, k_sensor = jax.random.split(key, 3)
    r = scenario.robot
    jitter = jax.random.uniform(k_start, (3,), minval=-1.0, maxval=1.0) * jnp.asarray(
        r.start_jitter
    )
    cx, cy, th = jnp.asarray(r.start) + jitter
    robot0 = jnp.stack(
        [cx - C.BASE_OFFSET * jnp.cos(th), cy - C.BASE_OFFSET * jnp.sin(th), jnp.zeros_like(cx), th]
    )
    path = sample_human(k_human, scenario, robot_start=jnp.stack([cx, cy]))
    return TrialInit(robot0, path, k_sensor)


def human_estimator(scenario: Scenario) -> Callable[[TrialInit, Array, Array], Any]:
    """``estimate(init, k, z) -> (z_k (4,), cov_k (4, 4), xh_k (2,), y_k (2,))``: the human's
    true position ``xh_k`` at ``t = k dt``, its measurement ``y_k`` (the scenario's sensor with
    the key ``fold_in(init.sensor_key, k)``) and the estimate ``z_k`` ``[xh, yh, vxh, vyh]``:
    the constant-velocity Kalman filter's update of the estimate ``z (4,)`` of step ``k - 1``
    on its precomputed schedule (``k = 0``: ``[y_0, 0, 0]``, the filter's prior), with its
    covariance; for the ``ground_truth`` estimator the true position and velocity with a zero
    covariance. The loop's estimator (:func:`controller_side`) and the Gymnasium environment's."""
    dt = scenario.simulation.dt
    est, noise = scenario.estimator, scenario.sensor.position_noise
    sensor = human_sensor(noise)
    schedule = kalman_schedule(
        dt, noise, est.accel_noise, est.initial_velocity_std, scenario.simulation.num_steps
    )
    truth = est.kind == "ground_truth"

    def estimate(init: TrialInit, k: Array, z: Array) -> tuple[Array, Array, Array, Array]:
        dtype = z.dtype
        t = k.astype(dtype) * dt
        xh = human_position(init.path, t).astype(dtype)
        y = sensor(t, xh, None, jax.random.fold_in(init.sensor_key, k))
        return (*_filter_step(init, k, t, xh, y, z, schedule, truth), xh, y)

    return estimate


def _filter_step(
    init: TrialInit,
    k: Array,
    t: Array,
    xh: Array,
    y: Array,
    z: Array,
    schedule: KalmanSchedule,
    truth: bool,
) -> tuple[Array, Array]:
    """``(z_k (4,), cov_k (4, 4))`` from measurement ``y (2,)`` of step ``k`` and the estimate
    ``z`` of step ``k - 1``: the scheduled Kalman update (``k = 0``: the prior ``[y, 0, 0]``),
    or, for ground truth, the true position ``xh`` and velocity with a zero covariance."""
    dtype = z.dtype
    if truth:
        vh = human_velocity(init.path, t).astype(dtype)
        return jnp.concatenate([xh, vh]), jnp.zeros((4, 4), dtype)
    z_new = jnp.where(
        k == 0,
        jnp.concatenate([y, jnp.zeros(2, dtype)]),
        scheduled_kalman_update(schedule, k, y, z),
    )
    return z_new, scheduled_covariance(schedule, k, dtype)


class ControllerSide(NamedTuple):
    """The per-trial controller side of the loop (unbatched pure functions): ``init(key) ->
    TrialInit``; ``ctrl_init(init[, noise_std]) -> carry``; ``ctrl_step(init, k, robot (4,),
    contact (), carry) -> (carry, v_cmd (), omega (), human_next (2,), StepRecord)``; ``dt``
    the control step [s]."""

    init: Callable[[Array], TrialInit]
    ctrl_init: Callable[[TrialInit], Any]
    ctrl_step: Callable[..., Any]
    dt: float


def controller_side(
    scenario: Scenario, kind: str, noise_levels: tuple[float, ...] | None = None
) -> ControllerSide:
    """Per-trial controller side of the loop: sensor, estimator, controller, metrics.

    The controller carry is ``(z (4,), refs (2,), metrics)``: the human estimate, the speed
    and yaw-rate targets of the last step (:func:`~cbfkit_mj.hsr.commands.speed_command`,
    :func:`~cbfkit_mj.hsr.commands.turn_command`) and the metrics (``carry[2]``); for the
    planner kinds (``mppi_cbf``) it ends with the planner's ``(plan, held input)``
    (:func:`~cbfkit_mj.hsr.planner.planned_nominal`: MPPI replans every
    ``planner.replan_every`` steps, the robust CBF-QP filters every step). The Kalman
    filter runs on gains precomputed for the scenario's period
    (:func:`~cbfkit_mj.hsr.tracking.kalman_schedule`): the covariance does not depend on the
    measurements, so it is not carried.

    With ``noise_levels`` (increasing stds [m]) the sensor noise std is a traced per-trial
    value instead of ``scenario.sensor.position_noise``: ``ctrl_init(init, noise_std ())``
    takes it, and the carry gains a fourth element (the std and its place among the levels).
    The sensor uses the std itself; the Kalman gains and covariances are those of
    :func:`~cbfkit_mj.hsr.tracking.kalman_schedule` at every level (computed on the host, as
    the untraced loop computes them), interpolated linearly between neighbouring levels in the
    form ``(1 - w) a + w b``. At a level (``noise_std`` equal to ``float32(level)``) the weight
    is exactly 0 or 1, so every step is the untraced loop's for ``sensor.position_noise =
    level``, bit for bit; between levels the filter is an interpolation of two Kalman filters.
    """
    dt = scenario.simulation.dt
    planned = kind in PLANNER_KINDS
    controller = make_controller(scenario, kind, external_nominal=planned)
    planner = hsr_planner(scenario) if planned else None
    est = scenario.estimator
    n_steps = scenario.simulation.num_steps
    truth = est.kind == "ground_truth"
    v_max = scenario.robot.v_max
    yaw_accel = scenario.robot.yaw_accel_max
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
        refs = jnp.stack([init.robot0[2], jnp.zeros((), dtype)])
        carry = (jnp.zeros(4, dtype), refs, _metrics0(dtype))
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

    estimate = None if traced else human_estimator(scenario)

    def ctrl_step(
        init: TrialInit, k: Array, robot: Array, contact: Array, carry: Any
    ) -> tuple[Any, Array, Array, Array, StepRecord]:
        """-> (carry, v_cmd (), omega (), next human position (2,), StepRecord)."""
        z, refs, metrics = carry[:3]
        dtype = robot.dtype
        t = k.astype(dtype) * dt
        if not traced:
            z_new, cov, xh, y = estimate(init, k, z.astype(dtype))
        else:
            xh = human_position(init.path, t).astype(dtype)
            noise = carry[3]
            key = jax.random.fold_in(init.sensor_key, k)
            y = xh[:2] + noise[0] * jax.random.normal(key, (2,), dtype=dtype)
            sched = step_schedule(noise, k, dtype)
            z_new, cov = _filter_step(init, k, t, xh, y, z.astype(dtype), sched, truth)
        x8 = jnp.concatenate([robot, z_new])
        rest = carry[3:]
        if planned:
            plan_carry, u_nom = planned_nominal(
                planner, rest[-1], k, t, x8, planner_key(init.sensor_key, k)
            )
            rest = (*rest[:-1], plan_carry)
            u, data = controller(t, x8, cov, u_nom)
        else:
            u, data = controller(t, x8, cov)
        v_cmd = speed_command(refs[0], robot[2], u[0], dt, v_max, toward=data["toward"])
        w_cmd = turn_command(refs[1], u[1], dt, yaw_accel)
        metrics, dist = _update_metrics(metrics, scenario, t, robot, xh, contact, data)
        h_next = human_position(init.path, t + dt).astype(dtype)
        rec = StepRecord(
            robot,
            xh,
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
        return ((z_new, jnp.stack([v_cmd, w_cmd]), metrics, *rest), v_cmd, w_cmd, h_next, rec)

    return ControllerSide(lambda key: trial_init(key, scenario), ctrl_init, ctrl_step, dt)


__all__ = [
    "ControllerSide",
    "Rollout",
    "StepRecord",
    "TrialInit",
    "controller_side",
    "human_estimator",
    "trial_init",
    "trial_keys",
]
