"""Unicycle models: kinematic (velocity input) and dynamic (acceleration input, the HSR model).

Kinematic: ``x = [px, py, theta]`` [m, m, rad], ``u = [v, omega]`` [m/s, rad/s]::

    px' = v cos(theta),  py' = v sin(theta),  theta' = omega

Dynamic (paper eq. "unicycle_model"): ``x = [px, py, v, theta]`` [m, m, m/s, rad],
``u = [a, omega]`` [m/s^2, rad/s]::

    px' = v cos(theta),  py' = v sin(theta),  v' = a,  theta' = omega
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

from cbfkit_mj import _validate
from cbfkit_mj.systems._common import arc, wrap_angle

Array = jax.Array


def kinematic_unicycle() -> Callable[[Array], tuple[Array, Array]]:
    """Kinematic unicycle ``dynamics(x (3,)) -> (f (3,), g (3, 2))``, ``u = [v, omega]``."""

    def dynamics(x: Array) -> tuple[Array, Array]:
        th = x[2]
        f = jnp.zeros(3, dtype=x.dtype)
        g = jnp.array([[jnp.cos(th), 0.0], [jnp.sin(th), 0.0], [0.0, 1.0]], dtype=x.dtype)
        return f, g

    return dynamics


def dynamic_unicycle() -> Callable[[Array], tuple[Array, Array]]:
    """Dynamic (acceleration) unicycle ``dynamics(x (4,)) -> (f (4,), g (4, 2))``,
    ``x = [px, py, v, theta]``, ``u = [a, omega]``."""

    def dynamics(x: Array) -> tuple[Array, Array]:
        v, th = x[2], x[3]
        f = jnp.stack([v * jnp.cos(th), v * jnp.sin(th), jnp.zeros_like(v), jnp.zeros_like(v)])
        g = jnp.array([[0.0, 0.0], [0.0, 0.0], [1.0, 0.0], [0.0, 1.0]], dtype=x.dtype)
        return f, g

    return dynamics


def plant(**params: float) -> Callable[[Array], tuple[Array, Array]]:
    """Paper-style alias of :func:`dynamic_unicycle` (the ``accel_unicycle`` of Listing 2)."""
    if params:
        raise ValueError(f"dynamic unicycle takes no parameters, got {sorted(params)}")
    return dynamic_unicycle()


accel_unicycle = dynamic_unicycle


def kinematic_goal_controller(
    xg: float = 0.0, yg: float = 0.0, kv: float = 1.0, kw: float = 2.0, v_max: float | None = None
) -> Callable:
    """Goal-reaching law for the kinematic unicycle ``controller(t, x (3,)) -> (u (2,), data)``.

    ``v = kv * d * cos(e)``, ``omega = kw * e``, with ``d`` the distance to the goal [m] and
    ``e = wrap(atan2(yg - py, xg - px) - theta)`` the heading error [rad]; ``v`` clipped to
    ``|v| <= v_max`` [m/s] if given. ``data = {"distance": d}``.
    """
    kv = _validate.positive("kv", kv)
    kw = _validate.positive("kw", kw)
    vmax = None if v_max is None else _validate.positive("v_max", v_max)

    def controller(t: Array, x: Array) -> tuple[Array, dict[str, Array]]:
        ex, ey = xg - x[0], yg - x[1]
        d = jnp.sqrt(ex**2 + ey**2)
        e = wrap_angle(jnp.arctan2(ey, ex) - x[2])
        v = kv * d * jnp.cos(e)
        if vmax is not None:
            v = jnp.clip(v, -vmax, vmax)
        return jnp.stack([v, kw * e]), {"distance": d}

    return controller


def dynamic_goal_controller(kp: float = 1.0, xg: float = 0.0, yg: float = 0.0) -> Callable:
    """Nominal law of the paper (Listing 1) for the dynamic unicycle
    ``controller(t, x (4,)) -> (u (2,), data)``::

        a     = kp * (d - v)                      d = ||(px, py) - (xg, yg)|| [m]
        omega = kp * wrap(theta_d - theta)        theta_d = atan2(yg - py, xg - px)

    ``data = {"distance": d}``.
    """
    kp = _validate.positive("kp", kp)

    def controller(t: Array, x: Array) -> tuple[Array, dict[str, Array]]:
        ex, ey = xg - x[0], yg - x[1]
        d = jnp.sqrt(ex**2 + ey**2)
        e = wrap_angle(jnp.arctan2(ey, ex) - x[3])
        return kp * jnp.stack([d - x[2], e]), {"distance": d}

    return controller


controller_1 = dynamic_goal_controller  # name of the generated controller in the paper


def kinematic_flow(x: Array, u: Array, t: Array) -> Array:
    """Exact kinematic-unicycle state after ``t`` [s] under constant ``u = [v, omega]``."""
    px, py, th = arc(x[0], x[1], x[2], u[0], u[1], t)
    return jnp.stack([px, py, th])


def dynamic_flow(x: Array, omega: Array, t: Array) -> Array:
    """Exact dynamic-unicycle state after ``t`` [s] under ``u = [0, omega]`` (constant speed)."""
    px, py, th = arc(x[0], x[1], x[3], x[2], omega, t)
    return jnp.stack([px, py, jnp.broadcast_to(x[2], px.shape), th])


__all__ = [
    "kinematic_unicycle",
    "dynamic_unicycle",
    "plant",
    "accel_unicycle",
    "kinematic_goal_controller",
    "dynamic_goal_controller",
    "controller_1",
    "kinematic_flow",
    "dynamic_flow",
    "wrap_angle",
]
