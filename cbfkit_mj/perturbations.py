"""Perturbations ``perturbation(x, u, f, g) -> (key -> (n,))``, added to the state derivative.

One sample is drawn per simulation step (the simulator passes a fresh key each step) and held
over the step, so a bounded disturbance is piecewise constant in time.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from cbfkit_mj import _validate

Array = jax.Array


def none(x: Array, u: Array, f: Array, g: Array) -> Callable[[Array], Array]:
    """No perturbation: ``key -> 0 (n,)``."""
    return lambda key: jnp.zeros_like(x)


def bounded_disturbance(M: object, w_max: object) -> Callable:
    """Matched/unmatched bounded disturbance ``M w`` with ``w`` uniform in the hypercube
    ``|w_i| <= w_max_i``.

    ``M: (n, q)``, ``w_max: (q,)`` (or a scalar, broadcast) >= 0. The disturbed model is
    ``x' = f + g u + M w`` (paper: ODE with bounded disturbance).
    """
    m_mat = _validate.as_array("M", M, (None, None))
    q = m_mat.shape[1]
    w = _validate.as_array("w_max", w_max)
    if w.ndim == 0:
        w = np.full((q,), float(w))
    if w.shape != (q,):
        raise ValueError(f"w_max must have shape ({q},) to match M, got shape {w.shape}")
    if np.any(w < 0):
        raise ValueError(f"w_max must be >= 0, got {w}")

    def perturbation(x: Array, u: Array, f: Array, g: Array) -> Callable[[Array], Array]:
        if m_mat.shape[0] != x.shape[0]:
            raise ValueError(f"M must have {x.shape[0]} rows (one per state), got {m_mat.shape}")

        def sample(key: Array) -> Array:
            wmax = jnp.asarray(w, x.dtype)
            ww = jax.random.uniform(key, (q,), x.dtype, minval=-1.0, maxval=1.0) * wmax
            return jnp.asarray(m_mat, x.dtype) @ ww

        return sample

    return perturbation


def stochastic(sigma_fn: Callable[[Array], Array], dt: float) -> Callable:
    """Diffusion ``sigma(x) dW`` expressed as a perturbation of the derivative.

    ``sigma_fn: x -> (n, q)``; each step returns ``sigma(x) xi / sqrt(dt)``, ``xi ~ N(0, I_q)``,
    so forward Euler with the same ``dt`` gives ``x + (f + g u) dt + sigma(x) dW`` with
    ``dW ~ N(0, dt I)``: the Euler-Maruyama scheme. ``dt`` [s] must equal the simulation step.
    """
    if not callable(sigma_fn):
        raise ValueError(f"sigma_fn must be callable x -> (n, q), got {sigma_fn!r}")
    dt = _validate.positive("dt", dt)
    scale = 1.0 / np.sqrt(dt)

    def perturbation(x: Array, u: Array, f: Array, g: Array) -> Callable[[Array], Array]:
        s = jnp.asarray(sigma_fn(x), x.dtype)

        def sample(key: Array) -> Array:
            return (s @ jax.random.normal(key, (s.shape[1],), x.dtype)) * scale

        return sample

    return perturbation


__all__ = ["none", "bounded_disturbance", "stochastic"]
