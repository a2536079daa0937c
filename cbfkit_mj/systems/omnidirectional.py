"""Omnidirectional (holonomic) planar robot with body-frame velocity input.

``x = [px, py, theta]`` [m, m, rad], ``u = [vx_b, vy_b, omega]`` [m/s, m/s, rad/s] (velocity in
the body frame and turn rate)::

    [px', py'] = R(theta) [vx_b, vy_b],   theta' = omega
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

from cbfkit_mj import _validate
from cbfkit_mj.systems._common import wrap_angle

Array = jax.Array


def omnidirectional() -> Callable[[Array], tuple[Array, Array]]:
    """``dynamics(x (3,)) -> (f = 0 (3,), g (3, 3))`` with ``g = blockdiag(R(theta), 1)``."""

    def dynamics(x: Array) -> tuple[Array, Array]:
        c, s = jnp.cos(x[2]), jnp.sin(x[2])
        g = jnp.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]], dtype=x.dtype)
        return jnp.zeros(3, dtype=x.dtype), g

    return dynamics


def plant() -> Callable[[Array], tuple[Array, Array]]:
    """Paper-style alias of :func:`omnidirectional`."""
    return omnidirectional()


def goal_controller(
    xg: float = 0.0,
    yg: float = 0.0,
    thg: float = 0.0,
    k: float = 1.0,
    kw: float = 1.0,
    v_max: float | None = None,
) -> Callable:
    """World-frame proportional law rotated into the body frame::

        v_world = k [xg - px, yg - py]   (norm clipped to v_max if given)
        [vx_b, vy_b] = R(theta)^T v_world,   omega = kw wrap(thg - theta)

    ``data = {"distance": ||goal - p||}``.
    """
    k = _validate.positive("k", k)
    kw = _validate.positive("kw", kw)
    vmax = None if v_max is None else _validate.positive("v_max", v_max)

    def controller(t: Array, x: Array) -> tuple[Array, dict[str, Array]]:
        e = jnp.stack([xg - x[0], yg - x[1]])
        d = jnp.linalg.norm(e)
        vw = k * e
        if vmax is not None:
            vw = vw * jnp.minimum(1.0, vmax / jnp.maximum(k * d, 1e-12))
        c, s = jnp.cos(x[2]), jnp.sin(x[2])
        vb = jnp.stack([c * vw[0] + s * vw[1], -s * vw[0] + c * vw[1]])
        return jnp.concatenate([vb, (kw * wrap_angle(thg - x[2]))[None]]), {"distance": d}

    return controller


def flow(x: Array, u: Array, t: Array) -> Array:
    """Exact state after ``t`` [s] under constant body-frame ``u = [vx_b, vy_b, omega]``:
    ``p + (int_0^t R(theta + omega s) ds) v_b``."""
    th0, w = x[2], u[2]
    th1 = th0 + w * t
    small = jnp.abs(w) < 1e-9
    ws = jnp.where(small, 1.0, w)
    ic = jnp.where(small, t * jnp.cos(th0), (jnp.sin(th1) - jnp.sin(th0)) / ws)  # int cos
    is_ = jnp.where(small, t * jnp.sin(th0), -(jnp.cos(th1) - jnp.cos(th0)) / ws)  # int sin
    px = x[0] + ic * u[0] - is_ * u[1]
    py = x[1] + is_ * u[0] + ic * u[1]
    return jnp.stack([px, py, th1])


__all__ = ["omnidirectional", "plant", "goal_controller", "flow"]
