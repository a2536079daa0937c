"""How every robot sees its obstacles: their true states, the sensor and one Kalman filter each.

Robot ``i`` of ``M`` sees ``O = H + M - 1`` obstacles (:mod:`cbfkit_mj.hsr.obstacles`: the
``H`` people, then the other robots). At step ``k`` each robot measures each obstacle's centre
with isotropic Gaussian noise (std ``sensor.position_noise`` for people,
``fleet.sensor_noise`` for robots; key ``fold_in(fold_in(sensor_key, k), i O + o)``, or
``fold_in(sensor_key, k)`` itself when there is one pair) and runs the constant-velocity Kalman
filter on it (:func:`~cbfkit_mj.hsr.tracking.kalman_schedule`: the gains are precomputed, the
covariance does not depend on the measurements). The ``ground_truth`` estimator hands over the
true positions and velocities with zero covariances instead.

Shapes: ``z (M, O, 4)`` the estimates ``[x, y, vx, vy]``, ``cov (M, O, 4, 4)``, ``y (M, O, 2)``
measurements, ``truth (M, O, 2)`` and ``velocity (M, O, 2)`` the obstacles' true centres [m]
and velocities [m/s] as robot ``i`` would see them.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from cbfkit_mj.hsr import constants as C
from cbfkit_mj.hsr.geometry import base_centre
from cbfkit_mj.hsr.obstacles import fleet_table, num_people, num_robots, others
from cbfkit_mj.hsr.scenario import Scenario
from cbfkit_mj.hsr.tracking import (
    KalmanSchedule,
    kalman_schedule,
    scheduled_covariance,
    scheduled_kalman_update,
)

Array = jax.Array


def obstacle_truth(robots: Array, people: Array, people_velocity: Array) -> tuple[Array, Array]:
    """``(truth (M, O, 2), velocity (M, O, 2))`` of every robot's obstacles from ``robots (M,
    4)`` ``[x, y, v, theta]`` (axle midpoints), ``people (H, 2)`` [m] and ``people_velocity (H,
    2)`` [m/s]: the people, then the other robots' base centres moving at ``v e(theta)``."""
    m = robots.shape[0]
    centres = base_centre(robots)
    heading = jnp.stack([jnp.cos(robots[:, 3]), jnp.sin(robots[:, 3])], axis=-1)
    velocity = robots[:, 2:3] * heading
    truth = jnp.broadcast_to(people[None], (m, *people.shape))
    vel = jnp.broadcast_to(people_velocity[None], (m, *people_velocity.shape))
    if m > 1:
        idx = jnp.asarray(others(m))
        truth = jnp.concatenate([truth, centres[idx]], axis=1)
        vel = jnp.concatenate([vel, velocity[idx]], axis=1)
    return truth, vel


class Sensing(NamedTuple):
    """The sensing of a scenario: ``people_schedule`` / ``robot_schedule`` the Kalman
    schedules (``robot_schedule`` ``None`` with one robot), ``people_std`` / ``robot_std`` the
    sensor stds [m], ``truth`` (the ``ground_truth`` estimator), ``num_people``, ``num_robots``."""

    people_schedule: KalmanSchedule
    robot_schedule: KalmanSchedule | None
    people_std: float
    robot_std: float
    truth: bool
    num_people: int
    num_robots: int


def sensing(scenario: Scenario, people_std: float | None = None) -> Sensing:
    """The :class:`Sensing` of ``scenario`` (``people_std`` overrides the people's sensor std,
    for a schedule of one noise level)."""
    dt = scenario.simulation.dt
    est, n = scenario.estimator, scenario.simulation.num_steps
    std = scenario.sensor.position_noise if people_std is None else float(people_std)
    m = num_robots(scenario)
    robot_std = float(fleet_table(scenario).sensor_noise) if m > 1 else 0.0
    people = kalman_schedule(dt, std, est.accel_noise, est.initial_velocity_std, n)
    robots = (
        kalman_schedule(dt, robot_std, est.accel_noise, est.initial_velocity_std, n)
        if m > 1
        else None
    )
    return Sensing(
        people, robots, float(std), robot_std, est.kind == "ground_truth", num_people(scenario), m
    )


def measure(
    s: Sensing, key: Array, k: Array, truth: Array, people_std: Array | float | None = None
) -> Array:
    """Measurements ``y (M, O, 2)`` [m] of ``truth (M, O, 2)`` at step ``k`` from the trial's
    sensor key (see the module docstring); ``people_std`` a traced std of the people's sensor
    (default ``s.people_std``)."""
    m, o = truth.shape[0], truth.shape[1]
    dtype = truth.dtype
    key_k = jax.random.fold_in(key, k)
    std_p = s.people_std if people_std is None else people_std
    if m * o == 1:
        return truth + std_p * jax.random.normal(key_k, (2,), dtype=dtype)
    keys = jax.vmap(lambda j: jax.random.fold_in(key_k, j))(jnp.arange(m * o, dtype=jnp.uint32))
    noise = jax.vmap(lambda kk: jax.random.normal(kk, (2,), dtype=dtype))(keys).reshape(m, o, 2)
    stds = jnp.concatenate(
        [
            jnp.full((s.num_people,), 1.0, dtype) * std_p,
            jnp.full((o - s.num_people,), s.robot_std, dtype),
        ]
    )
    return truth + stds[None, :, None] * noise


def filter_step(
    s: Sensing,
    k: Array,
    y: Array,
    z: Array,
    truth: Array,
    velocity: Array,
    people_schedule: KalmanSchedule | None = None,
) -> tuple[Array, Array]:
    """``(z_k (M, O, 4), cov_k (M, O, 4, 4))`` from the measurements ``y (M, O, 2)`` of step
    ``k`` and the estimates ``z`` of step ``k - 1``: the scheduled Kalman update of every
    obstacle (``k = 0``: the prior ``[y, 0, 0]``), people on the people's schedule
    (``people_schedule`` overrides it: an interpolated schedule of a traced noise level), robots
    on the robots'; for ground truth the true positions and velocities with zero covariances."""
    dtype = z.dtype
    if s.truth:
        return jnp.concatenate([truth, velocity], axis=-1), jnp.zeros((*z.shape, 4), dtype)
    h = s.num_people
    sched_p = s.people_schedule if people_schedule is None else people_schedule

    def update(sched: KalmanSchedule, y_b: Array, z_b: Array) -> tuple[Array, Array]:
        flat_y, flat_z = y_b.reshape(-1, 2), z_b.reshape(-1, 4)
        upd = jax.vmap(lambda yy, zz: scheduled_kalman_update(sched, k, yy, zz))(flat_y, flat_z)
        prior = jnp.concatenate([flat_y, jnp.zeros_like(flat_y)], axis=-1)
        z_new = jnp.where(k == 0, prior, upd).reshape(z_b.shape)
        cov = scheduled_covariance(sched, k, dtype)
        return z_new, jnp.broadcast_to(cov, (*z_b.shape[:-1], 4, 4))

    z_p, c_p = update(sched_p, y[:, :h], z[:, :h])
    if z.shape[1] == h:
        return z_p, c_p
    z_r, c_r = update(s.robot_schedule, y[:, h:], z[:, h:])
    return jnp.concatenate([z_p, z_r], axis=1), jnp.concatenate([c_p, c_r], axis=1)


def contact_distances(scenario: Scenario) -> np.ndarray:
    """``(O,)`` contact distances [m] (sums of radii) of robot 0's obstacles: every robot's are
    the same (people, then ``M - 1`` robots)."""
    people = [C.BASE_RADIUS + h.radius for h in scenario.people]
    return np.asarray(people + [2 * C.BASE_RADIUS] * (num_robots(scenario) - 1))


def people_estimator(
    scenario: Scenario,
) -> Callable[[Array, Array, Array, Array, Array, Array], tuple[Array, Array, Array]]:
    """``estimate(key, k, robots (M, 4), people (H, 2), people_velocity (H, 2), z (M, O, 4)) ->
    (z_k, cov_k, y_k)``: the obstacles' truth, their measurements and the filter's update (the
    loop's estimator and the Gymnasium environment's)."""
    s = sensing(scenario)

    def estimate(
        key: Array, k: Array, robots: Array, people: Array, vel: Array, z: Array
    ) -> tuple[Array, Array, Array]:
        truth, velocity = obstacle_truth(robots, people, vel)
        y = measure(s, key, k, truth.astype(z.dtype))
        z_new, cov = filter_step(s, k, y, z, truth.astype(z.dtype), velocity.astype(z.dtype))
        return z_new, cov, y

    return estimate


__all__ = [
    "Sensing",
    "contact_distances",
    "filter_step",
    "measure",
    "obstacle_truth",
    "people_estimator",
    "sensing",
]
