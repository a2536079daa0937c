"""The future-focused CBF of the CBFkit paper, and its measurement-robust tube version.

Both factories return certificate functions ``h(t, x) -> ()`` over the *joint* state

``x8 = [x, y, v, theta, xh, yh, vxh, vyh]``  [m, m, m/s, rad, m, m, m/s, m/s]

where ``(x, y, v, theta)`` is a dynamic unicycle (its point ``p = (x, y)`` is the axle midpoint)
and ``(xh, yh, vxh, vyh)`` a single-integrator agent with its (estimated) velocity. The robot's
body centre is ``c = p + d e(theta)`` with ``e = (cos theta, sin theta)`` and ``d = offset``.

Future-focused CBF (paper, after Black et al. 2023)
---------------------------------------------------
Under the zero-control prediction (``a = omega = 0`` for the robot, constant velocity for the
agent) the relative position of the agent as seen from the body centre is affine in the look-ahead
time ``tau``::

    r(tau) = r0 + tau w,    r0 = p + d e - p_h,    w = v e - v_h,
    D^2(tau) = |r0|^2 + 2 tau r0.w + tau^2 |w|^2.

``D^2`` is a convex quadratic in ``tau``, so its minimiser over ``[0, T]`` is
``tau* = clip(-r0.w / |w|^2, 0, T)`` and::

    h_ff = min_{tau in [0, T]} D^2(tau) - R^2
         = |r0|^2 - R^2                         if r0.w >= 0            (moving apart)
         = |r0|^2 - (r0.w)^2 / |w|^2 - R^2      if 0 < -r0.w < T |w|^2   (closest point inside)
         = |r0 + T w|^2 - R^2                   if -r0.w >= T |w|^2      (closest point beyond T)

The three pieces agree in value and in first derivative where they meet (the minimiser is unique
and ``dD^2/dtau = 0`` at an interior minimiser, so by Danskin's theorem the value is C^1), and each
piece is written in closed form, so automatic differentiation gives the exact gradient everywhere
(and the exact Hessian inside each piece). The paper writes the safe distance as ``(2R)^2`` for two
agents of radius ``R``; here ``R`` is the full centre-to-centre safe distance.
"""

from __future__ import annotations

from collections.abc import Callable

import jax.numpy as jnp

from cbfkit_mj._validate import nonnegative, positive

Array = jnp.ndarray
CertificateFn = Callable[[Array, Array], Array]

#: Index layout of the joint state ``x8``.
X, Y, V, THETA, XH, YH, VXH, VYH = range(8)


def relative_motion(x: Array, offset: float = 0.0) -> tuple[Array, Array]:
    """Relative position and velocity of the robot's centre w.r.t. the agent.

    ``x: (8,)`` joint state -> ``r0: (2,)`` [m] (centre minus agent position) and
    ``w: (2,)`` [m/s] (robot velocity ``v e`` minus agent velocity).
    """
    e = jnp.stack([jnp.cos(x[THETA]), jnp.sin(x[THETA])])
    r0 = x[X : Y + 1] + offset * e - x[XH : YH + 1]
    w = x[V] * e - x[VXH : VYH + 1]
    return r0, w


def tube_minimum(
    r0: Array, w: Array, horizon: float, radius: Array | float, growth: Array | float = 0.0
) -> tuple[Array, Array]:
    """Minimum over ``tau in [0, T]`` of ``|r0 + tau w|^2 - (radius + tau growth)^2``.

    ``r0, w (2,)`` relative position [m] and velocity [m/s]; ``radius`` [m] and ``growth``
    [m/s] >= 0 of the (growing) safe distance. The objective is the quadratic
    ``a tau^2 + b tau + c`` with ``a = |w|^2 - growth^2``, ``b = 2 r0.w - 2 radius growth``,
    ``c = |r0|^2 - radius^2``; its minimum over the interval is the smallest of the end values
    and, when ``a > 0`` and ``0 < -b / 2a < T``, the vertex value ``c - b^2 / 4a``. Returns the
    minimiser ``tau* ()`` [s] and the minimum ``()`` [m^2]; each candidate is a closed form, so
    autodiff gives the exact gradient of the active one (the value is C^1 where the minimiser
    moves continuously, by Danskin's theorem).
    """
    rw = jnp.dot(r0, w)
    a = jnp.dot(w, w) - growth * growth
    b = 2.0 * rw - 2.0 * radius * growth
    c = jnp.dot(r0, r0) - radius * radius
    a_safe = jnp.where(a > 0.0, a, 1.0)
    tau_v = -b / (2.0 * a_safe)
    vertex_ok = (a > 0.0) & (tau_v > 0.0) & (tau_v < horizon)
    end = c + horizon * (b + horizon * a)
    v_vertex = jnp.where(vertex_ok, c - b * b / (4.0 * a_safe), jnp.inf)
    value = jnp.minimum(jnp.minimum(c, end), v_vertex)
    tau = jnp.where(
        vertex_ok & (v_vertex <= jnp.minimum(c, end)), tau_v, jnp.where(end < c, horizon, 0.0)
    )
    return tau, value


def closest_approach(x: Array, horizon: float, offset: float = 0.0) -> tuple[Array, Array]:
    """Time and squared distance of closest approach within ``[0, horizon]``.

    ``x: (8,)`` -> ``tau*: ()`` [s] and ``min D^2: ()`` [m^2] under the zero-control prediction.
    """
    r0, w = relative_motion(x, offset)
    return tube_minimum(r0, w, horizon, 0.0)


def future_focused(horizon: float, safe_distance: float, offset: float = 0.0) -> CertificateFn:
    """The paper's future-focused CBF ``h_ff(t, x8) = min_{tau in [0, T]} D^2(tau) - R^2``.

    ``horizon``: look-ahead ``T`` > 0 [s]; ``safe_distance``: ``R`` > 0 [m] (centre to centre);
    ``offset``: ``d`` >= 0 [m], the body centre sits ``d`` ahead of the unicycle point.
    Returns ``h(t: (), x: (8,)) -> ()`` [m^2].
    """
    T = positive("horizon", horizon)
    R = positive("safe_distance", safe_distance)
    d = nonnegative("offset", offset)

    def h_ff(t: Array, x: Array) -> Array:
        del t
        r0, w = relative_motion(x, d)
        return tube_minimum(r0, w, T, R)[1]

    return h_ff


def future_focused_tube(
    horizon: float, safe_distance: float, offset: float = 0.0
) -> Callable[[Array, Array, Array, Array], Array]:
    """Measurement-robust future-focused CBF for an agent known only up to its estimate.

    If the agent's true position and velocity differ from the estimates in ``x8[4:8]`` by at
    most ``eps_p`` [m] and ``eps_v`` [m/s] (in norm; e.g. ``k``-sigma bounds of a Kalman
    filter's covariance, :func:`cbfkit_mj.certificates.uncertainty.error_radius`), the true
    relative position along the zero-control prediction is ``r(tau) + e_p + tau e_v`` and

        |r_true(tau)| >= |r(tau)| - eps_p - tau eps_v.

    So the predicted true distance stays above ``R`` on ``[0, T]`` whenever the *estimated* one
    stays above the growing tube ``R + eps_p + tau eps_v``::

        h_tube(t, x8, eps_p, eps_v) = min_{tau in [0, T]} |r(tau)|^2 - (R + eps_p + tau eps_v)^2

    (:func:`tube_minimum`, exact: no linearisation), and ``h_tube >= 0`` implies ``h_ff >= 0``
    at the true state. With ``eps_p = eps_v = 0`` it is :func:`future_focused`. The velocity
    error enters as it acts, growing with the look-ahead time; it also removes the degenerate
    point of ``h_ff`` at a standing robot and agent (where ``dh_ff/dv = 0`` from the side of
    backing away): with ``eps_v > 0`` the tube's minimiser is ``tau* > 0``, and the speed enters
    ``h_tube``. Returns ``h(t (), x8 (8,), eps_p (), eps_v ()) -> ()`` [m^2].
    """
    T = positive("horizon", horizon)
    R = positive("safe_distance", safe_distance)
    d = nonnegative("offset", offset)

    def h_tube(t: Array, x: Array, eps_p: Array, eps_v: Array) -> Array:
        del t
        r0, w = relative_motion(x, d)
        return tube_minimum(r0, w, T, R + eps_p, eps_v)[1]

    return h_tube


__all__ = [
    "closest_approach",
    "future_focused",
    "future_focused_tube",
    "relative_motion",
    "tube_minimum",
]
