"""The HSR controller of the paper's experiment, built from a scenario.

Pieces (each a pure function or a curried factory of one):

- :func:`joint_dynamics`: the dynamic unicycle of the robot stacked with the human as a
  single integrator of constant (estimated) velocity, over ``x8 = [x, y, v, theta, xh, yh, vxh,
  vyh]``, ``u = [a, omega]``.
- :func:`lqr_nominal`: LQR goal-reaching law (the nominal ``u0``), see its docstring.
- :func:`barrier_collection`: ``h_ff`` (future-focused), ``h_r1..h_r4`` (corridor) and the speed
  limit ``v_max^2 - v^2``, each with its class-K condition (``alpha(h) = alpha * h``; the paper's
  ``alpha(h) = h`` is ``controller.alpha = 1``).
- :func:`human_sensor` and :func:`constant_velocity_kalman`: the human is *seen*, not read: its
  position is measured with Gaussian noise and a constant-velocity Kalman filter estimates its
  position and velocity, which fill ``x8[4:8]``.
- :func:`make_controller`: ``controller(t, x8) -> (u (2,), data)`` of kind ``"cbf"`` (the CBF-QP
  ``min 1/2 ||u - u0||^2`` s.t. ``Lf h_k + Lg h_k u >= -alpha(h_k)``, ``|u| <= limits``) or
  ``"nominal"`` (the LQR alone, saturated at the same input and speed limits). Both return the
  same ``data`` keys: ``u_nom (2,)``, ``h (nb,)``, ``status ()`` int32, ``slack ()``,
  ``iterations ()`` int32, ``residual ()``, ``violation (nb,)`` (the shortfall
  ``-(L_f h + L_g h u + alpha(h))`` of each barrier's condition at the returned ``u``: ``> 0``
  only where the condition is broken, i.e. on infeasible steps; zeros for ``"nominal"``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from cbfkit_mj.certificates import (
    CertificateCollection,
    certificate_package,
    concatenate_certificates,
    linear_class_k,
)
from cbfkit_mj.certificates.barriers import speed_limit
from cbfkit_mj.certificates.future_focused import corridor_hr, future_focused
from cbfkit_mj.controllers.cbf_clf_qp import build_qp_controller
from cbfkit_mj.controllers.nominal import lqr_gain as controllers_lqr_gain
from cbfkit_mj.hsr import constants as C
from cbfkit_mj.hsr.scenario import Scenario

Array = jax.Array

CONTROLLER_KINDS = ("cbf", "nominal")
BARRIER_NAMES = ("h_ff", "h_r1", "h_r2", "h_r3", "h_r4", "h_v")
STATE_DIM = 8


# --- models ------------------------------------------------------------------------------------


def joint_dynamics() -> Callable[[Array], tuple[Array, Array]]:
    """``dynamics(x8 (8,)) -> (f (8,), g (8, 2))`` of robot (dynamic unicycle, ``u = [a, omega]``)
    and human (single integrator holding its velocity ``x8[6:8]``)."""

    def dynamics(x: Array) -> tuple[Array, Array]:
        v, th = x[2], x[3]
        z = jnp.zeros_like(v)
        f = jnp.stack([v * jnp.cos(th), v * jnp.sin(th), z, z, x[6], x[7], z, z])
        g = jnp.zeros((STATE_DIM, 2), dtype=x.dtype).at[2, 0].set(1.0).at[3, 1].set(1.0)
        return f, g

    return dynamics


def unicycle_step(robot: Array, u: Array, dt: float, v_max: float) -> Array:
    """One Euler step of the dynamic unicycle ``robot (..., 4)`` under ``u (..., 2) = [a, omega]``,
    the speed saturated at ``|v| <= v_max`` (the speed target of :func:`speed_command` reached
    within the step)."""
    x, y, v, th = robot[..., 0], robot[..., 1], robot[..., 2], robot[..., 3]
    v_next = jnp.clip(v + u[..., 0] * dt, -v_max, v_max)
    return jnp.stack([x + dt * v * jnp.cos(th), y + dt * v * jnp.sin(th), v_next,
                      th + dt * u[..., 1]], axis=-1)


def speed_command(v_ref: Array, v: Array, a: Array, dt: float, v_max: float,
                  band: float = C.SPEED_COMMAND_BAND) -> Array:
    """Forward-speed target ``(...)`` [m/s] for the wheel servos that realises the acceleration
    ``a (...)`` [m/s^2] of the dynamic unicycle.

    The target integrates ``a`` from the previous target ``v_ref (...)`` [m/s] (the speed
    reference of a velocity-commanded base), held within ``band`` [m/s] of the measured speed
    ``v (...)`` (no wind-up when the base is blocked or pushed) and within ``+-v_max``::

        v_cmd = clip(clip(v_ref + a dt, v - band, v + band), -v_max, v_max)

    Anchoring the target to the measured speed instead (``v_cmd = v + a dt``) asks a servo of
    time constant ``tau`` for only ``a dt`` more speed per step, which it realises as an
    acceleration of about ``a (1 - exp(-dt / tau))``: measured 68-72 % of ``a`` for the MuJoCo
    HSR at ``dt = 0.01 s`` (``tau`` ~ 12 ms), a slower braking than the CBF assumes. With the
    integrated reference the base realises 99.8 % of ``a``, lagging by ``tau`` (a few
    millimetres at top speed). For
    an ideal plant (``v`` reaches ``v_cmd`` within the step, the ``"unicycle"`` backend) both
    are the same: ``v_ref = v``.
    """
    lo = v - band
    hi = v + band
    return jnp.clip(jnp.clip(v_ref + a * dt, lo, hi), -v_max, v_max)


# --- human sensing and estimation --------------------------------------------------------------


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


def constant_velocity_kalman(dt: float, position_std: float, accel_noise: float,
                             initial_velocity_std: float) -> HumanEstimator:
    """Kalman filter of a point moving at constant velocity, driven by white acceleration.

    Discrete model over one period ``dt`` [s], per axis ``[p, v]``::

        F = [[1, dt], [0, 1]],  Q = q [[dt^3/3, dt^2/2], [dt^2/2, dt]],  H = [1, 0],  R = s^2

    with ``q = accel_noise`` [m^2/s^3] and ``s = position_std`` [m] (floored at 1 mm so the gain
    stays finite for a perfect sensor). The first measurement initialises ``z = [y, 0]`` with
    covariance ``diag(s^2, s^2, sv^2, sv^2)``, ``sv = initial_velocity_std``.
    """
    s2 = max(float(position_std), 1e-3) ** 2
    q = float(accel_noise)
    sv2 = float(initial_velocity_std) ** 2
    f1 = np.array([[1.0, dt], [0.0, 1.0]])
    q1 = q * np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])
    # state order [x, y, vx, vy]
    F = jnp.asarray(np.kron(f1, np.eye(2)))
    Q = jnp.asarray(np.kron(q1, np.eye(2)))
    H = jnp.asarray(np.hstack([np.eye(2), np.zeros((2, 2))]))
    R = jnp.asarray(s2 * np.eye(2))
    P0 = jnp.asarray(np.diag([s2, s2, sv2, sv2]))

    def init(y: Array) -> tuple[Array, Array]:
        z = jnp.concatenate([y, jnp.zeros(2, dtype=y.dtype)])
        return z, P0.astype(y.dtype)

    def step(t: Array, y: Array, z: Array, u: Any, c: Array) -> tuple[Array, Array]:
        del t, u
        zp = F.astype(z.dtype) @ z
        cp = F @ c @ F.T + Q
        S = H @ cp @ H.T + R
        K = jnp.linalg.solve(S, H @ cp).T  # S symmetric: (cp H' S^-1)
        zn = zp + K @ (y - H @ zp)
        IKH = jnp.eye(4, dtype=c.dtype) - K @ H
        cn = IKH @ cp @ IKH.T + K @ R @ K.T  # Joseph form: stays symmetric PSD in float32
        return zn.astype(z.dtype), cn.astype(c.dtype)

    return HumanEstimator(init, step)


class KalmanSchedule(NamedTuple):
    """The gains of :func:`constant_velocity_kalman` precomputed for a fixed period.

    With a fixed ``dt`` and fixed noise levels the covariance recursion of the filter does not
    depend on the measurements, so every trial runs through the same gains; both axes share
    them (``F``, ``Q``, ``R`` and the prior are per-axis copies). ``gains (N, 2)`` holds the
    per-axis gain ``[k_p, k_v]`` of update ``k`` (``k = 1 .. N``, row ``k - 1``; the last row is
    used beyond ``N``, where the recursion has converged), ``dt`` [s] the period.
    """

    gains: np.ndarray
    dt: float


def kalman_schedule(dt: float, position_std: float, accel_noise: float,
                    initial_velocity_std: float, n_updates: int) -> KalmanSchedule:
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
    for k in range(n):
        pp = f1 @ p @ f1.T + q1
        gain = pp[:, 0] / (pp[0, 0] + s2)
        ikh = np.eye(2) - np.outer(gain, [1.0, 0.0])
        p = ikh @ pp @ ikh.T + s2 * np.outer(gain, gain)  # Joseph form, as the filter
        gains[k] = gain
    return KalmanSchedule(gains, float(dt))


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


# --- nominal -----------------------------------------------------------------------------------


def lqr_gain(scenario: Scenario) -> np.ndarray:
    """LQR gain ``K (2, 4)`` of the dynamic unicycle's base centre linearised along the
    start-goal line at speed ``v_ref = v_max``.

    Error state ``e = [s, l, v, psi]`` (along-track and cross-track position of the base centre
    relative to the goal [m], speed [m/s], heading relative to the line [rad])::

        s' = v,   l' = v_ref psi + d omega,   v' = a,   psi' = omega

    ``K = R^-1 B' S`` with ``S`` the stabilising solution of the continuous algebraic Riccati
    equation (:func:`cbfkit_mj.controllers.lqr_gain`).
    """
    d = C.BASE_OFFSET
    vr = scenario.robot.v_max
    A = np.array([[0, 0, 1, 0], [0, 0, 0, vr], [0, 0, 0, 0], [0, 0, 0, 0]], dtype=float)
    B = np.array([[0, 0], [0, d], [1, 0], [0, 1]], dtype=float)
    K, _ = controllers_lqr_gain(A, B, np.diag(scenario.controller.lqr_q),
                                np.diag(scenario.controller.lqr_r))
    return K


def lqr_nominal(scenario: Scenario) -> Callable[[Array, Array], tuple[Array, dict[str, Array]]]:
    """``nominal(t, x (>= 4,)) -> (u0 (2,), {})``: ``u0 = -K e`` (:func:`lqr_gain`).

    Far from the goal the along-track error is saturated at ``|s| <= K_av v_max / K_as`` (so the
    law cruises at exactly ``v_max`` instead of asking for huge accelerations) and the cross-track
    error at the value that asks for a 45 degree heading correction; near the goal and the line it
    is the plain LQR.
    """
    K = lqr_gain(scenario)
    k_s, k_v = K[0, 0], K[0, 2]
    k_l, k_psi = K[1, 1], K[1, 3]
    s_max = abs(k_v * scenario.robot.v_max / k_s) if k_s != 0 else np.inf
    l_max = abs(k_psi * (np.pi / 4) / k_l) if k_l != 0 else np.inf
    sx, sy, _ = scenario.robot.start
    gx, gy = scenario.goal.position
    heading = float(np.arctan2(gy - sy, gx - sx))
    t_hat = np.array([np.cos(heading), np.sin(heading)])
    n_hat = np.array([-t_hat[1], t_hat[0]])
    goal = np.array([gx, gy])
    Kj = jnp.asarray(K)

    def nominal(t: Array, x: Array) -> tuple[Array, dict[str, Array]]:
        del t
        th = x[3]
        centre = x[:2] + C.BASE_OFFSET * jnp.stack([jnp.cos(th), jnp.sin(th)])
        err = centre - goal
        s = jnp.clip(err @ t_hat, -s_max, s_max)
        lat = jnp.clip(err @ n_hat, -l_max, l_max)
        psi = jnp.arctan2(jnp.sin(th - heading), jnp.cos(th - heading))
        e = jnp.stack([s, lat, x[2], psi])
        return -(Kj.astype(x.dtype) @ e), {}

    return nominal


# --- barriers ----------------------------------------------------------------------------------


def barrier_functions(scenario: Scenario) -> tuple[Callable[[Array, Array], Array], ...]:
    """``(h_ff, h_r1, h_r2, h_r3, h_r4, h_v)`` over ``x8`` (names in :data:`BARRIER_NAMES`)."""
    c, k = scenario.corridor, scenario.controller
    h_ff = future_focused(k.horizon, scenario.safe_distance, offset=C.BASE_OFFSET)
    h_r = corridor_hr(c.xmin, c.xmax, c.ymin, c.ymax, margin=C.BASE_RADIUS + k.corridor_margin,
                      offset=C.BASE_OFFSET)
    h_v = speed_limit(scenario.robot.v_max, index=2)
    return (h_ff, *h_r, h_v)


def barrier_collection(scenario: Scenario) -> CertificateCollection:
    """:func:`barrier_functions` packaged with their conditions: ``alpha * h`` for ``h_ff`` and the
    corridor, ``speed_alpha * h`` for the speed limit."""
    k = scenario.controller
    funcs = barrier_functions(scenario)
    alphas = (k.alpha,) * 5 + (k.speed_alpha,)
    packages = [
        certificate_package(lambda f=f: f, n=STATE_DIM)(certificate_conditions=linear_class_k(a))
        for f, a in zip(funcs, alphas, strict=True)
    ]
    return concatenate_certificates(*packages)


# --- the controller ----------------------------------------------------------------------------


def control_limits(scenario: Scenario) -> np.ndarray:
    """``[a_max, omega_max]`` (2,): the symmetric input box ``|a| <= a_max``, ``|omega| <= ...``."""
    return np.array([scenario.robot.a_max, scenario.robot.omega_max])


def make_controller(scenario: Scenario, kind: str = "cbf"
                    ) -> Callable[[Array, Array], tuple[Array, dict[str, Array]]]:
    """``controller(t, x8 (8,)) -> (u (2,) [m/s^2, rad/s], data)`` for ``kind`` in
    :data:`CONTROLLER_KINDS` (see the module docstring for ``data``)."""
    if kind not in CONTROLLER_KINDS:
        raise ValueError(f"kind must be one of {CONTROLLER_KINDS}, got {kind!r}")
    nominal = lqr_nominal(scenario)
    funcs = barrier_functions(scenario)
    limits = control_limits(scenario)
    lim = jnp.asarray(limits)
    v_max = scenario.robot.v_max
    speed_alpha = scenario.controller.speed_alpha

    def h_values(t: Array, x: Array) -> Array:
        return jnp.stack([f(t, x) for f in funcs])

    if kind == "nominal":

        def nominal_only(t: Array, x: Array) -> tuple[Array, dict[str, Array]]:
            u0, _ = nominal(t, x)
            u = jnp.clip(u0, -lim.astype(x.dtype), lim.astype(x.dtype))
            # the speed row of the CBF-QP: -2 v a >= -speed_alpha (v_max^2 - v^2)
            v = x[2]
            bound = speed_alpha * (v_max**2 - v**2) / jnp.maximum(2 * jnp.abs(v), 1e-6)
            a = jnp.where(v > 0, jnp.minimum(u[0], bound), jnp.maximum(u[0], -bound))
            u = u.at[0].set(a)
            zero_i = jnp.zeros((), jnp.int32)
            zero_f = jnp.zeros((), x.dtype)
            h = h_values(t, x)
            return u, {"u_nom": u0, "h": h, "status": zero_i, "slack": zero_f,
                       "iterations": zero_i, "residual": zero_f, "violation": jnp.zeros_like(h)}

        return nominal_only

    def expose_rows(t: Array, x: Array, f: Array, g: Array, br: Any, lr: Any) -> Any:
        """The vanilla CBF-QP's rows, unchanged (zero shifts), handed out for diagnostics."""
        del t, x, f, g
        return (jnp.zeros_like(br.value), jnp.zeros_like(lr.value),
                {"row_rhs": br.lf + br.cond, "row_lg": br.lg})

    # the paper's CBF-QP (vanilla_cbf_clf_qp_controller is this builder without a hook)
    qp = build_qp_controller(
        control_limits=limits,
        nominal_input=nominal,
        dynamics_func=joint_dynamics(),
        barriers=barrier_collection(scenario),
        solver=scenario.controller.solver,
        tighten=expose_rows,
    )

    def cbf(t: Array, x: Array) -> tuple[Array, dict[str, Array]]:
        u, data = qp(t, x)
        keep = {k: data[k] for k in ("u_nom", "h", "status", "slack", "iterations", "residual")}
        # L_f h + L_g h u + alpha(h) >= 0 is barrier k's condition: its shortfall at u
        keep["violation"] = -(data["row_rhs"] + data["row_lg"] @ u)
        return u, keep

    return cbf


__all__ = [
    "BARRIER_NAMES",
    "CONTROLLER_KINDS",
    "HumanEstimator",
    "barrier_collection",
    "barrier_functions",
    "constant_velocity_kalman",
    "KalmanSchedule",
    "kalman_schedule",
    "scheduled_kalman_update",
    "speed_command",
    "control_limits",
    "human_sensor",
    "joint_dynamics",
    "lqr_gain",
    "lqr_nominal",
    "make_controller",
    "unicycle_step",
]
