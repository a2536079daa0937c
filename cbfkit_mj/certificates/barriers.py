"""Library of barrier functions ``h(t, x) -> ()``; the safe set is ``{h >= 0}``.

Each factory checks its parameters at setup and returns a pure function of ``(t, x)``. Positions
are read from the state entries ``indices`` (default ``(0, 1)``: ``x = [x, y, ...]``). The squared
forms below are smooth everywhere, so autodiff gives exact gradients and Hessians.

Relative degree: for a position-only barrier on the dynamic unicycle ``[x, y, v, theta]`` with
``u = [a, omega]`` it is 2 (rectify it with
:func:`~cbfkit_mj.certificates.rectify.rectify_relative_degree`); on the kinematic unicycle or a
single integrator it is 1. The speed limit on the dynamic unicycle has relative degree 1.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import jax.numpy as jnp
import numpy as np

from cbfkit_mj import _validate

Array = jnp.ndarray
CertificateFn = Callable[[Array, Array], Array]


def _indices(name: str, indices: Sequence[int], size: int | None = None) -> tuple[int, ...]:
    try:
        idx = tuple(int(i) for i in indices)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a sequence of state indices, got {indices!r}") from exc
    if any(i < 0 for i in idx) or len(set(idx)) != len(idx) or not idx:
        raise ValueError(f"{name} must be distinct non-negative state indices, got {indices!r}")
    if size is not None and len(idx) != size:
        raise ValueError(f"{name} must hold {size} indices, got {indices!r}")
    return idx


def _take(x: Array, idx: tuple[int, ...]) -> Array:
    """``x[idx]`` by static slicing (no gather)."""
    return jnp.stack([x[i] for i in idx])


def _finite(name: str, value: float) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a finite number, got {value!r}") from exc
    if not math.isfinite(v):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    return v


def circle_obstacle(
    center: Sequence[float] | Array, radius: float, indices: Sequence[int] = (0, 1)
) -> CertificateFn:
    """Keep out of a disc (or ball): ``h = |p - c|^2 - r^2`` [m^2].

    ``center: (d,)`` [m], ``radius > 0`` [m], ``indices``: the ``d`` position entries of ``x``.
    """
    c = _validate.as_array("center", center, shape=(None,))
    idx = _indices("indices", indices, c.size)
    r = _validate.positive("radius", radius)
    cj = jnp.asarray(c)

    def h(t: Array, x: Array) -> Array:
        d = _take(x, idx) - cj.astype(x.dtype)
        return jnp.dot(d, d) - r * r

    return h


def ellipse_obstacle(
    center: Sequence[float] | Array,
    semi_axes: Sequence[float] | Array,
    angle: float = 0.0,
    indices: Sequence[int] = (0, 1),
) -> CertificateFn:
    """Keep out of an ellipse: ``h = (q_1/a)^2 + (q_2/b)^2 - 1`` with ``q = R(angle)^T (p - c)``.

    ``center: (2,)`` [m], ``semi_axes: (2,)`` ``(a, b) > 0`` [m], ``angle`` [rad] of the ``a`` axis
    from the x axis. ``h`` is dimensionless.
    """
    c = _validate.as_array("center", center, shape=(2,))
    ab = _validate.as_array("semi_axes", semi_axes, shape=(2,))
    if np.any(ab <= 0):
        raise ValueError(f"semi_axes must be > 0, got {ab.tolist()}")
    th = _finite("angle", angle)
    idx = _indices("indices", indices, 2)
    rot = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
    # h = q' W q - 1 with q = p - c and W = R diag(1/a^2, 1/b^2) R'
    w = jnp.asarray(rot @ np.diag(1.0 / ab**2) @ rot.T)
    cj = jnp.asarray(c)

    def h(t: Array, x: Array) -> Array:
        d = _take(x, idx) - cj.astype(x.dtype)
        return d @ (w.astype(x.dtype) @ d) - 1.0

    return h


def half_plane(
    normal: Sequence[float] | Array, offset: float, indices: Sequence[int] = (0, 1)
) -> CertificateFn:
    """Stay on one side of a hyperplane: ``h = n . p - offset`` (safe where ``n . p >= offset``).

    ``normal: (d,)`` (need not be unit; ``h`` is in units of ``|n|`` m), ``offset`` [m |n|].
    """
    nrm = _validate.as_array("normal", normal, shape=(None,))
    if not np.any(nrm != 0):
        raise ValueError(f"normal must be non-zero, got {nrm.tolist()}")
    idx = _indices("indices", indices, nrm.size)
    off = _finite("offset", offset)
    nj = jnp.asarray(nrm)

    def h(t: Array, x: Array) -> Array:
        return jnp.dot(nj.astype(x.dtype), _take(x, idx)) - off

    return h


def rectangle_corridor(
    xmin: float,
    xmax: float,
    ymin: float,
    ymax: float,
    sharpness: float = 20.0,
    indices: Sequence[int] = (0, 1),
) -> CertificateFn:
    """Stay inside the box ``[xmin, xmax] x [ymin, ymax]`` with one smooth barrier.

    With the four wall distances ``d_i`` [m] (``x - xmin``, ``xmax - x``, ``y - ymin``,
    ``ymax - y``) and ``k = sharpness`` [1/m], ``h = -(1/k) log sum_i exp(-k d_i)`` (a soft
    minimum). Since ``h <= min_i d_i``, ``{h >= 0}`` is an inner approximation of the box (it
    misses at most ``log(4)/k`` m near the walls); ``h`` is smooth everywhere. For the four separate
    half-planes use :func:`half_plane` four times.
    """
    lo_x, hi_x = _finite("xmin", xmin), _finite("xmax", xmax)
    lo_y, hi_y = _finite("ymin", ymin), _finite("ymax", ymax)
    if hi_x <= lo_x:
        raise ValueError(f"xmax must be > xmin, got xmin={xmin!r}, xmax={xmax!r}")
    if hi_y <= lo_y:
        raise ValueError(f"ymax must be > ymin, got ymin={ymin!r}, ymax={ymax!r}")
    k = _validate.positive("sharpness", sharpness)
    ix, iy = _indices("indices", indices, 2)

    def h(t: Array, x: Array) -> Array:
        d = jnp.stack([x[ix] - lo_x, hi_x - x[ix], x[iy] - lo_y, hi_y - x[iy]])
        dmin = jnp.min(d)  # shift for a stable log-sum-exp; the value is exact
        return dmin - jnp.log(jnp.sum(jnp.exp(-k * (d - dmin)))) / k

    return h


def speed_limit(v_max: float, index: int = 2) -> CertificateFn:
    """``h = v_max^2 - x[index]^2`` [m^2/s^2]: ``|v| <= v_max`` (the paper's ``l^2 - v^2``)."""
    vm = _validate.positive("v_max", v_max)
    (i,) = _indices("index", (index,), 1)

    def h(t: Array, x: Array) -> Array:
        return vm * vm - x[i] ** 2

    return h


def moving_obstacle(
    center: Sequence[float] | Array,
    velocity: Sequence[float] | Array,
    radius: float,
    t0: float = 0.0,
    indices: Sequence[int] = (0, 1),
) -> CertificateFn:
    """Keep out of a disc moving at constant velocity: ``h = |p - c(t)|^2 - r^2``,
    ``c(t) = center + velocity (t - t0)``.

    ``center: (d,)`` [m] at time ``t0`` [s], ``velocity: (d,)`` [m/s], ``radius > 0`` [m]. The time
    dependence enters the CBF condition through ``dh/dt = -2 (p - c(t)) . velocity``.
    """
    c = _validate.as_array("center", center, shape=(None,))
    vel = _validate.as_array("velocity", velocity, shape=(c.size,))
    idx = _indices("indices", indices, c.size)
    r = _validate.positive("radius", radius)
    tt0 = _finite("t0", t0)
    cj, vj = jnp.asarray(c), jnp.asarray(vel)

    def h(t: Array, x: Array) -> Array:
        ct = cj.astype(x.dtype) + vj.astype(x.dtype) * (t - tt0)
        d = _take(x, idx) - ct
        return jnp.dot(d, d) - r * r

    return h


__all__ = [
    "circle_obstacle",
    "ellipse_obstacle",
    "half_plane",
    "rectangle_corridor",
    "speed_limit",
    "moving_obstacle",
]
