"""Future-focused and corridor CBFs of the CBFkit paper's HSR experiment.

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

Corridor CBFs (paper, ``h_r1..h_r4``)
-------------------------------------
With the body centre ``c = (cx, cy)`` and its velocity ``v e`` (the ``d omega`` term of the centre's
velocity is left out, as in the paper, so that each function has relative degree one in ``a``)::

    h_r1 = v cos(theta) + cx - (xmin + margin)
    h_r2 = (xmax - margin) - cx - v cos(theta)
    h_r3 = v sin(theta) + cy - (ymin + margin)
    h_r4 = (ymax - margin) - cy - v sin(theta)

``h_r1 >= 0`` reads ``dcx/dt >= -(cx - xmin')``: with ``alpha(h) = h`` the wall distance can
shrink at most exponentially, so it never reaches zero.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import jax.numpy as jnp

from cbfkit_mj._validate import positive

Array = jnp.ndarray
CertificateFn = Callable[[Array, Array], Array]

#: Index layout of the joint state ``x8``.
X, Y, V, THETA, XH, YH, VXH, VYH = range(8)


def _finite(name: str, value: float) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a finite number, got {value!r}") from exc
    if not math.isfinite(v):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    return v


def _nonneg(name: str, value: float) -> float:
    v = _finite(name, value)
    if v < 0:
        raise ValueError(f"{name} must be >= 0, got {value!r}")
    return v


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
    d = _nonneg("offset", offset)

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
    d = _nonneg("offset", offset)

    def h_tube(t: Array, x: Array, eps_p: Array, eps_v: Array) -> Array:
        del t
        r0, w = relative_motion(x, d)
        return tube_minimum(r0, w, T, R + eps_p, eps_v)[1]

    return h_tube


def corridor_hr(
    xmin: float,
    xmax: float,
    ymin: float,
    ymax: float,
    margin: float = 0.0,
    offset: float = 0.0,
) -> tuple[CertificateFn, CertificateFn, CertificateFn, CertificateFn]:
    """The paper's corridor CBFs ``(h_r1, h_r2, h_r3, h_r4)`` of ``[xmin, xmax] x [ymin, ymax]``.

    ``margin`` >= 0 [m] shrinks the box on every side (the robot's radius, so the whole body stays
    inside); ``offset`` >= 0 [m] is the centre offset ``d``. Each returned function is
    ``h(t: (), x: (n >= 4,)) -> ()`` [m]; only ``x[:4]`` is read.
    """
    lo_x, hi_x = _finite("xmin", xmin), _finite("xmax", xmax)
    lo_y, hi_y = _finite("ymin", ymin), _finite("ymax", ymax)
    m = _nonneg("margin", margin)
    d = _nonneg("offset", offset)
    if hi_x - lo_x <= 2 * m:
        raise ValueError(
            f"xmax - xmin must exceed 2*margin, got xmin={xmin!r}, xmax={xmax!r}, margin={margin!r}"
        )
    if hi_y - lo_y <= 2 * m:
        raise ValueError(
            f"ymax - ymin must exceed 2*margin, got ymin={ymin!r}, ymax={ymax!r}, margin={margin!r}"
        )

    def _centre(x: Array) -> tuple[Array, Array, Array, Array]:
        c, s = jnp.cos(x[THETA]), jnp.sin(x[THETA])
        return x[X] + d * c, x[Y] + d * s, x[V] * c, x[V] * s

    def h_r1(t: Array, x: Array) -> Array:
        cx, _, vx, _ = _centre(x)
        return vx + cx - (lo_x + m)

    def h_r2(t: Array, x: Array) -> Array:
        cx, _, vx, _ = _centre(x)
        return (hi_x - m) - cx - vx

    def h_r3(t: Array, x: Array) -> Array:
        _, cy, _, vy = _centre(x)
        return vy + cy - (lo_y + m)

    def h_r4(t: Array, x: Array) -> Array:
        _, cy, _, vy = _centre(x)
        return (hi_y - m) - cy - vy

    return h_r1, h_r2, h_r3, h_r4


__all__ = [
    "closest_approach",
    "corridor_hr",
    "future_focused",
    "future_focused_tube",
    "relative_motion",
    "tube_minimum",
]
