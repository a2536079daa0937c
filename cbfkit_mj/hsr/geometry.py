"""The HSR base's geometry in the control state: where its centre is.

The control state ``[x, y, v, theta]`` is that of the drive-axle midpoint (a true unicycle
point); the body centre sits ``constants.BASE_OFFSET`` ahead of it. Every JAX computation of
the centre (barriers aside, which take the offset as a parameter) goes through
:func:`base_centre`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from cbfkit_mj.hsr import constants as C

Array = jax.Array


def base_centre(robot: Array) -> Array:
    """Base centre ``(..., 2)`` [m] of robot states ``(..., >= 4)`` ``[x, y, v, theta, ...]`` of
    the axle midpoint: ``p + d (cos theta, sin theta)``, ``d = constants.BASE_OFFSET``."""
    robot = jnp.asarray(robot)
    th = robot[..., 3]
    return robot[..., :2] + C.BASE_OFFSET * jnp.stack([jnp.cos(th), jnp.sin(th)], axis=-1)


__all__ = ["base_centre"]
