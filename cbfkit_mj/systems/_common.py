"""Helpers shared by the model library."""

from __future__ import annotations

import jax
import jax.numpy as jnp

Array = jax.Array


def wrap_angle(a: Array) -> Array:
    """Angle wrapped to ``(-pi, pi]`` [rad] (smooth away from the cut: ``atan2(sin, cos)``)."""
    return jnp.arctan2(jnp.sin(a), jnp.cos(a))


def arc(px: Array, py: Array, theta: Array, v: Array, omega: Array, t: Array) -> tuple:
    """Exact pose after ``t`` seconds at constant speed ``v`` [m/s] and turn rate ``omega``
    [rad/s] from pose ``(px, py, theta)``: returns ``(px, py, theta)`` (a circular arc, or a
    straight line when ``omega == 0``)."""
    th1 = theta + omega * t
    small = jnp.abs(omega) < 1e-9
    w = jnp.where(small, 1.0, omega)
    dx = jnp.where(small, v * t * jnp.cos(theta), v / w * (jnp.sin(th1) - jnp.sin(theta)))
    dy = jnp.where(small, v * t * jnp.sin(theta), -v / w * (jnp.cos(th1) - jnp.cos(theta)))
    return px + dx, py + dy, th1
