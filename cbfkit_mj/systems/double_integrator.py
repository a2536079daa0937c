"""Double integrator ``p'' = u`` in ``dim`` dimensions: ``x = [p (dim,), v (dim,)]``
[m, m/s], ``u = a (dim,)`` [m/s^2]."""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from cbfkit_mj import _validate

Array = jax.Array


def double_integrator(dim: int = 2) -> Callable[[Array], tuple[Array, Array]]:
    """``dynamics(x (2 dim,)) -> (f = [v, 0], g = [0; I] (2 dim, dim))``."""
    d = _validate.positive_int("dim", dim)

    def dynamics(x: Array) -> tuple[Array, Array]:
        f = jnp.concatenate([x[d:], jnp.zeros(d, dtype=x.dtype)])
        g = jnp.concatenate([jnp.zeros((d, d), x.dtype), jnp.eye(d, dtype=x.dtype)])
        return f, g

    return dynamics


def plant(dim: int = 2) -> Callable[[Array], tuple[Array, Array]]:
    """Paper-style alias of :func:`double_integrator`."""
    return double_integrator(dim)


def goal_controller(
    goal: object, kp: float = 1.0, kd: float = 2.0, a_max: float | None = None
) -> Callable:
    """PD law ``u = kp (goal - p) - kd v`` [m/s^2] (critically damped for ``kd = 2 sqrt(kp)``),
    clipped to ``a_max`` per component if given. ``data = {"distance": ||goal - p||}``."""
    gl = _validate.as_array("goal", goal, (None,))
    d = gl.shape[0]
    kp = _validate.positive("kp", kp)
    kd = _validate.positive("kd", kd)
    amax = None if a_max is None else _validate.positive("a_max", a_max)

    def controller(t: Array, x: Array) -> tuple[Array, dict[str, Array]]:
        e = jnp.asarray(gl, x.dtype) - x[:d]
        u = kp * e - kd * x[d:]
        if amax is not None:
            u = jnp.clip(u, -amax, amax)
        return u, {"distance": jnp.linalg.norm(e)}

    return controller


def matrices(dim: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """``(A, B)`` of ``x' = A x + B u``: ``A = [[0, I], [0, 0]]``, ``B = [[0], [I]]``."""
    a = np.zeros((2 * dim, 2 * dim))
    a[:dim, dim:] = np.eye(dim)
    b = np.vstack([np.zeros((dim, dim)), np.eye(dim)])
    return a, b


def flow(x: Array, u: Array, t: Array) -> Array:
    """Exact state after ``t`` [s] under constant ``u``: ``p + v t + u t^2 / 2``, ``v + u t``."""
    d = x.shape[0] // 2
    p, v = x[:d], x[d:]
    return jnp.concatenate([p + v * t + 0.5 * u * t**2, v + u * t])


__all__ = ["double_integrator", "plant", "goal_controller", "matrices", "flow"]
