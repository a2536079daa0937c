"""Seeing the human: the position sensor and the constant-velocity Kalman filter of the HSR lab.

- :func:`human_sensor`: the true position plus isotropic Gaussian noise.
- :func:`cv_kalman_prior`, :func:`cv_kalman_update`: the filter's start from the first
  measurement and one predict/update over a period ``dt`` (an argument, so the ROS bridge can
  pass the time between stamps); :func:`constant_velocity_kalman` wraps them as a template
  estimator at a fixed period.
- :class:`KalmanSchedule`, :func:`kalman_schedule`, :func:`scheduled_kalman_update`,
  :func:`scheduled_covariance`: at a fixed period the covariance recursion does not depend on
  the measurements, so the batched loop runs the same filter on gains and covariances computed
  once on the host.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

Array = jax.Array


def human_sensor(position_std: float) -> Callable[..., Array]:
    """``sensor(t, xh (2,), sigma, key) -> y (2,)``: the true position plus isotropic Gaussian noise
    of std ``position_std`` [m] (``sigma``, the template's covariance argument, is unused: the
    noise level is bound here)."""
    std = float(position_std)

    def sensor(t: Array, x: Array, sigma: Any, key: Array) -> Array:
        del t, sigma
        return x[:2] + std * jax.random.normal(key, (2,), dtype=x.dtype)

    return sensor


class HumanEstimator(NamedTuple):
    """``init(y (2,)) -> (z (4,), c (4, 4))`` from the first measurement, and the template
    estimator ``step(t, y (2,), z (4,), u, c (4, 4)) -> (z, c)`` (predict one period, update);
    ``z = [xh, yh, vxh, vyh]``."""

    init: Callable[[Array], tuple[Array, Array]]
    step: Callable[..., tuple[Array, Array]]


def cv_kalman_update(
    z: Array, c: Array, y: Array, dt: Array | float, position_std: float, accel_noise: float
) -> tuple[Array, Array]:
    """One period of the constant-velocity Kalman filter: predict over ``dt`` [s], then update
    with the position measurement ``y (2,)`` [m].

    Per axis ``[p, v]``::

        F = [[1, dt], [0, 1]],  Q = q [[dt^3/3, dt^2/2], [dt^2/2, dt]],  H = [1, 0],  R = s^2

    with ``q = accel_noise`` [m^2/s^3] and ``s = position_std`` [m] (floored at 1 mm so the gain
    stays finite for a perfect sensor); ``z (4,) = [xh, yh, vxh, vyh]``, ``c (4, 4)`` its
    covariance. Returns ``(z, c)`` (Joseph-form covariance update: stays symmetric PSD in
    float32). Pure ``jax.numpy``: ``dt`` may be traced (the ROS bridge passes the time between
    measurement stamps), and NumPy inputs work on the host.
    """
    s2 = max(float(position_std), 1e-3) ** 2
    q = float(accel_noise)
    dtype = jnp.result_type(z, c)
    dt = jnp.asarray(dt, dtype)
    eye2 = jnp.eye(2, dtype=dtype)
    zero2 = jnp.zeros((2, 2), dtype)
    F = jnp.block([[eye2, dt * eye2], [zero2, eye2]])
    Q = q * jnp.block([[dt**3 / 3 * eye2, dt**2 / 2 * eye2], [dt**2 / 2 * eye2, dt * eye2]])
    H = jnp.concatenate([eye2, zero2], axis=1)
    R = s2 * eye2
    zp = F @ z
    cp = F @ c @ F.T + Q
    S = H @ cp @ H.T + R
    K = jnp.linalg.solve(S, H @ cp).T  # S symmetric: (cp H' S^-1)
    zn = zp + K @ (y - H @ zp)
    IKH = jnp.eye(4, dtype=dtype) - K @ H
    cn = IKH @ cp @ IKH.T + K @ R @ K.T
    return zn.astype(dtype), cn.astype(dtype)


def cv_kalman_prior(
    y: Array, position_std: float, initial_velocity_std: float
) -> tuple[Array, Array]:
    """The filter's start from the first measurement ``y (2,)``: ``z = [y, 0, 0]`` with
    covariance ``diag(s^2, s^2, sv^2, sv^2)``. The zero velocity is a guess, and the covariance
    says so: the robust controller kinds read the covariance, so the prior can neither hide a
    person walking at the robot nor invent one (see :mod:`cbfkit_mj.hsr.controller`)."""
    s2 = max(float(position_std), 1e-3) ** 2
    sv2 = float(initial_velocity_std) ** 2
    y = jnp.asarray(y)
    return (
        jnp.concatenate([y, jnp.zeros(2, dtype=y.dtype)]),
        jnp.diag(jnp.asarray([s2, s2, sv2, sv2], y.dtype)),
    )


def constant_velocity_kalman(
    dt: float, position_std: float, accel_noise: float, initial_velocity_std: float
) -> HumanEstimator:
    """The constant-velocity Kalman filter at a fixed period ``dt`` [s] as a template
    estimator: ``init`` is :func:`cv_kalman_prior`, ``step`` one :func:`cv_kalman_update`."""

    def init(y: Array) -> tuple[Array, Array]:
        return cv_kalman_prior(y, position_std, initial_velocity_std)

    def step(t: Array, y: Array, z: Array, u: Any, c: Array) -> tuple[Array, Array]:
        del t, u
        return cv_kalman_update(z, c, y, dt, position_std, accel_noise)

    return HumanEstimator(init, step)


class KalmanSchedule(NamedTuple):
    """The gains and covariances of :func:`constant_velocity_kalman` precomputed for a fixed
    period.

    With a fixed ``dt`` and fixed noise levels the covariance recursion of the filter does not
    depend on the measurements, so every trial runs through the same gains; both axes share
    them (``F``, ``Q``, ``R`` and the prior are per-axis copies). ``gains (N, 2)`` holds the
    per-axis gain ``[k_p, k_v]`` of update ``k`` (``k = 1 .. N``, row ``k - 1``; the last row is
    used beyond ``N``, where the recursion has converged); ``cov (N + 1, 3)`` the per-axis
    posterior covariance ``[P_pp, P_pv, P_vv]`` after update ``k`` (row 0: the prior of
    :func:`cv_kalman_prior`); ``dt`` [s] the period.
    """

    gains: np.ndarray
    cov: np.ndarray
    dt: float


def kalman_schedule(
    dt: float, position_std: float, accel_noise: float, initial_velocity_std: float, n_updates: int
) -> KalmanSchedule:
    """The :class:`KalmanSchedule` of :func:`constant_velocity_kalman` (same arguments) for
    updates ``1 .. n_updates``, computed in float64 on the host (the per-axis 2 x 2 Riccati
    recursion ``Pp = F P F' + Q``, ``k = Pp H' / (H Pp H' + s^2)``, ``P = (I - k H) Pp``)."""
    n = max(1, int(n_updates))
    s2 = max(float(position_std), 1e-3) ** 2
    q = float(accel_noise)
    f1 = np.array([[1.0, dt], [0.0, 1.0]])
    q1 = q * np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])
    p = np.diag([s2, float(initial_velocity_std) ** 2])
    gains = np.empty((n, 2))
    cov = np.empty((n + 1, 3))
    cov[0] = p[0, 0], p[0, 1], p[1, 1]
    for k in range(n):
        pp = f1 @ p @ f1.T + q1
        gain = pp[:, 0] / (pp[0, 0] + s2)
        ikh = np.eye(2) - np.outer(gain, [1.0, 0.0])
        p = ikh @ pp @ ikh.T + s2 * np.outer(gain, gain)  # Joseph form, as the filter
        gains[k] = gain
        cov[k + 1] = p[0, 0], p[0, 1], p[1, 1]
    return KalmanSchedule(gains, cov, float(dt))


def scheduled_covariance(schedule: KalmanSchedule, k: Array, dtype: Any = jnp.float32) -> Array:
    """The ``(4, 4)`` covariance of ``[xh, yh, vxh, vyh]`` after update ``k >= 0`` (``k = 0``:
    the prior), from :class:`KalmanSchedule` (``kron([[pp, pv], [pv, vv]], I_2)``)."""
    cov = jnp.asarray(schedule.cov, dtype)
    pp, pv, vv = cov[jnp.clip(k, 0, cov.shape[0] - 1)]
    eye2 = jnp.eye(2, dtype=dtype)
    return jnp.block([[pp * eye2, pv * eye2], [pv * eye2, vv * eye2]])


def scheduled_kalman_update(schedule: KalmanSchedule, k: Array, y: Array, z: Array) -> Array:
    """Update ``k >= 1`` of the constant-velocity filter with the precomputed gains: predict one
    period and correct with ``y (2,)`` [m]; ``z (4,) = [xh, yh, vxh, vyh]`` -> the new ``z``.

    The same estimate as ``constant_velocity_kalman(...).step`` (which carries the covariance),
    at a fraction of the cost: ``p' = p + dt v``, ``e = y - p'``, ``p = p' + k_p e``,
    ``v = v + k_v e``.
    """
    gains = jnp.asarray(schedule.gains, z.dtype)
    g = gains[jnp.clip(k - 1, 0, gains.shape[0] - 1)]
    pos = z[:2] + schedule.dt * z[2:]
    err = y - pos
    return jnp.concatenate([pos + g[0] * err, z[2:] + g[1] * err])


__all__ = [
    "HumanEstimator",
    "KalmanSchedule",
    "constant_velocity_kalman",
    "cv_kalman_prior",
    "cv_kalman_update",
    "human_sensor",
    "kalman_schedule",
    "scheduled_covariance",
    "scheduled_kalman_update",
]
