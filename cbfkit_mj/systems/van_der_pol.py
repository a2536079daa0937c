"""Controlled Van der Pol oscillator ``x1' = x2``, ``x2' = mu (1 - x1^2) x2 - x1 + u``.

``x = [x1, x2]`` (dimensionless), ``u (1,)``; ``mu >= 0`` the damping parameter (for
``mu > 0`` the uncontrolled origin is unstable and trajectories approach a limit cycle).
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from cbfkit_mj import _validate

Array = jax.Array


def _mu(mu: float) -> float:
    try:
        m = float(mu)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"mu must be a number >= 0, got {mu!r}") from exc
    if not np.isfinite(m) or m < 0:
        raise ValueError(f"mu must be a finite number >= 0, got {mu!r}")
    return m


def van_der_pol(mu: float = 1.0) -> Callable[[Array], tuple[Array, Array]]:
    """``dynamics(x (2,)) -> (f (2,), g (2, 1))``."""
    m = _mu(mu)

    def dynamics(x: Array) -> tuple[Array, Array]:
        f = jnp.stack([x[1], m * (1.0 - x[0] ** 2) * x[1] - x[0]])
        g = jnp.array([[0.0], [1.0]], dtype=x.dtype)
        return f, g

    return dynamics


def plant(mu: float = 1.0) -> Callable[[Array], tuple[Array, Array]]:
    """Paper-style alias of :func:`van_der_pol`."""
    return van_der_pol(mu)


def stabilizing_controller(mu: float = 1.0, k1: float = 1.0, k2: float = 2.0) -> Callable:
    """Feedback linearisation ``u = -mu (1 - x1^2) x2 + x1 - k1 x1 - k2 x2``: the closed loop is
    ``x1'' = -k1 x1 - k2 x1'`` (see :func:`closed_loop_matrix`), globally exponentially stable
    for ``k1, k2 > 0``. ``data = {"norm": ||x||}``."""
    m = _mu(mu)
    k1 = _validate.positive("k1", k1)
    k2 = _validate.positive("k2", k2)

    def controller(t: Array, x: Array) -> tuple[Array, dict[str, Array]]:
        u = -m * (1.0 - x[0] ** 2) * x[1] + x[0] - k1 * x[0] - k2 * x[1]
        return u[None], {"norm": jnp.linalg.norm(x)}

    return controller


def linearization(mu: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """``(A, B)`` of the linearisation at the origin: ``A = [[0, 1], [-1, mu]]``,
    ``B = [[0], [1]]``."""
    return np.array([[0.0, 1.0], [-1.0, _mu(mu)]]), np.array([[0.0], [1.0]])


def closed_loop_matrix(k1: float = 1.0, k2: float = 2.0) -> np.ndarray:
    """``A_cl = [[0, 1], [-k1, -k2]]`` of the system under :func:`stabilizing_controller`."""
    return np.array([[0.0, 1.0], [-float(k1), -float(k2)]])


__all__ = ["van_der_pol", "plant", "stabilizing_controller", "linearization", "closed_loop_matrix"]
