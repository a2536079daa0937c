"""Single integrator ``x' = u`` in ``dim`` dimensions: ``x = p (dim,)`` [m], ``u = v (dim,)``
[m/s] (the paper's human model for ``dim = 2``)."""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from cbfkit_mj import _validate

Array = jax.Array


def single_integrator(dim: int = 2) -> Callable[[Array], tuple[Array, Array]]:
    """``dynamics(x (dim,)) -> (f = 0 (dim,), g = I (dim, dim))``."""
    d = _validate.positive_int("dim", dim)

    def dynamics(x: Array) -> tuple[Array, Array]:
        return jnp.zeros(d, dtype=x.dtype), jnp.eye(d, dtype=x.dtype)

    return dynamics


def plant(dim: int = 2) -> Callable[[Array], tuple[Array, Array]]:
    """Paper-style alias of :func:`single_integrator`."""
    return single_integrator(dim)


def goal_controller(goal: object, k: float = 1.0, v_max: float | None = None) -> Callable:
    """Proportional law ``u = k (goal - x)`` [m/s], each component clipped to ``v_max`` if
    given. ``controller(t, x) -> (u (dim,), {"distance": ||goal - x||})``."""
    gl = _validate.as_array("goal", goal, (None,))
    k = _validate.positive("k", k)
    vmax = None if v_max is None else _validate.positive("v_max", v_max)

    def controller(t: Array, x: Array) -> tuple[Array, dict[str, Array]]:
        e = jnp.asarray(gl, x.dtype) - x
        u = k * e
        if vmax is not None:
            u = jnp.clip(u, -vmax, vmax)
        return u, {"distance": jnp.linalg.norm(e)}

    return controller


def matrices(dim: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """``(A, B)`` of the linear model ``x' = A x + B u``: ``(0, I)``."""
    return np.zeros((dim, dim)), np.eye(dim)


def flow(x: Array, u: Array, t: Array) -> Array:
    """Exact state after ``t`` [s] under constant ``u``: ``x + u t``."""
    return x + u * t


__all__ = ["single_integrator", "plant", "goal_controller", "matrices", "flow"]
