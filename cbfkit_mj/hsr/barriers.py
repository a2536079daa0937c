"""The corridor CBFs of the CBFkit paper's HSR experiment, over the joint state
``x8 = [x, y, v, theta, ...]`` of a dynamic unicycle whose body centre sits ``offset`` ahead of
its axle point.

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

from collections.abc import Callable

import jax.numpy as jnp

from cbfkit_mj._validate import finite, nonnegative
from cbfkit_mj.certificates.future_focused import THETA, V, X, Y

Array = jnp.ndarray
CertificateFn = Callable[[Array, Array], Array]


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
    lo_x, hi_x = finite("xmin", xmin), finite("xmax", xmax)
    lo_y, hi_y = finite("ymin", ymin), finite("ymax", ymax)
    m = nonnegative("margin", margin)
    d = nonnegative("offset", offset)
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


__all__ = ["corridor_hr"]
