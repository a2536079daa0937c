"""Kinematic bicycle with steering-rate input (control affine).

``x = [px, py, v, theta, delta]`` [m, m, m/s, rad, rad], ``u = [a, delta_rate]``
[m/s^2, rad/s]. The front axle is ``wheelbase`` [m] ahead of the rear axle; the tracked
reference point is ``lr`` [m] ahead of the rear axle (``lr = 0``: rear axle, ``beta = 0``;
``lr = wheelbase / 2``: mid-point). With the slip angle
``beta = atan(lr tan(delta) / wheelbase)``::

    px'    = v cos(theta + beta)
    py'    = v sin(theta + beta)
    v'     = a
    theta' = v cos(beta) tan(delta) / wheelbase
    delta' = delta_rate
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

from cbfkit_mj import _validate
from cbfkit_mj.systems._common import wrap_angle

Array = jax.Array


def kinematic_bicycle(
    wheelbase: float = 1.0, lr: float = 0.0
) -> Callable[[Array], tuple[Array, Array]]:
    """``dynamics(x (5,)) -> (f (5,), g (5, 2))``; ``wheelbase`` [m] > 0, ``0 <= lr <=
    wheelbase`` [m] (distance of the reference point ahead of the rear axle)."""
    L = _validate.positive("wheelbase", wheelbase)
    if not 0.0 <= float(lr) <= L:
        raise ValueError(f"lr must be in [0, wheelbase={L}], got {lr!r}")
    lr = float(lr)

    def dynamics(x: Array) -> tuple[Array, Array]:
        v, th, de = x[2], x[3], x[4]
        beta = jnp.arctan(lr * jnp.tan(de) / L)
        z = jnp.zeros_like(v)
        f = jnp.stack(
            [
                v * jnp.cos(th + beta),
                v * jnp.sin(th + beta),
                z,
                v * jnp.cos(beta) * jnp.tan(de) / L,
                z,
            ]
        )
        g = jnp.zeros((5, 2), x.dtype).at[2, 0].set(1.0).at[4, 1].set(1.0)
        return f, g

    return dynamics


def plant(wheelbase: float = 1.0, lr: float = 0.0) -> Callable[[Array], tuple[Array, Array]]:
    """Paper-style alias of :func:`kinematic_bicycle`."""
    return kinematic_bicycle(wheelbase, lr)


def goal_controller(
    xg: float = 0.0,
    yg: float = 0.0,
    kv: float = 1.0,
    kh: float = 1.5,
    ks: float = 5.0,
    delta_max: float = 0.6,
) -> Callable:
    """Goal-reaching law ``controller(t, x (5,)) -> (u (2,), data)``::

        e          = wrap(atan2(yg - py, xg - px) - theta)    heading error [rad]
        a          = kv (d cos(e) - v)                        d: distance to the goal [m]
        delta_ref  = clip(kh e, -delta_max, delta_max)
        delta_rate = ks (delta_ref - delta)

    The speed reference ``d cos(e)`` slows (and reverses) while the heading is off, so the
    car's bounded turning radius does not make it orbit the goal. ``data = {"distance": d}``.
    """
    kv = _validate.positive("kv", kv)
    kh = _validate.positive("kh", kh)
    ks = _validate.positive("ks", ks)
    dmax = _validate.positive("delta_max", delta_max)

    def controller(t: Array, x: Array) -> tuple[Array, dict[str, Array]]:
        ex, ey = xg - x[0], yg - x[1]
        d = jnp.sqrt(ex**2 + ey**2)
        e = wrap_angle(jnp.arctan2(ey, ex) - x[3])
        dref = jnp.clip(kh * e, -dmax, dmax)
        return jnp.stack([kv * (d * jnp.cos(e) - x[2]), ks * (dref - x[4])]), {"distance": d}

    return controller


__all__ = ["kinematic_bicycle", "plant", "goal_controller"]
