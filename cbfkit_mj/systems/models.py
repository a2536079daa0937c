"""The model classes of the CBFkit paper, as immutable containers around ``dynamics``.

* :class:`ODE` — ``x' = f(x) + g(x) u``.
* :class:`DisturbedODE` — ``x' = f(x) + g(x) u + M w``, ``w`` in the hypercube
  ``|w_i| <= w_max_i`` (robust CBFs).
* :class:`SDE` — ``dx = (f(x) + g(x) u) dt + sigma(x) dW`` (risk-aware / stochastic CBFs).
* :class:`PartialObservation` — ``y = C x + v``, ``v ~ N(0, R)`` (estimation in the loop).

Each class builds the simulator pieces (perturbation, diffusion, sensor) it implies, so a model
is plugged into :func:`cbfkit_mj.simulator.execute` without hand-wiring noise.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from cbfkit_mj import _validate, perturbations, sensors

Array = jax.Array
Dynamics = Callable[[Array], tuple[Array, Array]]


def _callable(name: str, fn: object) -> None:
    if not callable(fn):
        raise ValueError(f"{name} must be callable, got {fn!r}")


class ODE(NamedTuple):
    """Deterministic control-affine model ``x' = f(x) + g(x) u``."""

    dynamics: Dynamics

    def vector_field(self, x: Array, u: Array) -> Array:
        """``f(x) + g(x) u`` ``(n,)``."""
        f, g = self.dynamics(x)
        return f + g @ u


class DisturbedODE(NamedTuple):
    """``x' = f(x) + g(x) u + M w`` with ``|w_i| <= w_max_i``; ``M: (n, q)``, ``w_max: (q,)``."""

    dynamics: Dynamics
    M: np.ndarray
    w_max: np.ndarray

    def vector_field(self, x: Array, u: Array, w: Array) -> Array:
        """``f(x) + g(x) u + M w`` ``(n,)`` for a given disturbance ``w: (q,)``."""
        f, g = self.dynamics(x)
        return f + g @ u + jnp.asarray(self.M, x.dtype) @ w

    def perturbation(self) -> Callable:
        """Simulator perturbation: ``M w`` with ``w`` uniform in the hypercube, per step."""
        return perturbations.bounded_disturbance(self.M, self.w_max)

    def disturbance_bound(self) -> np.ndarray:
        """Per-state bound ``|M w|_i <= sum_j |M_ij| w_max_j`` ``(n,)``."""
        return np.abs(self.M) @ self.w_max


def disturbed_ode(dynamics: Dynamics, M: object, w_max: object) -> DisturbedODE:
    """Validated :class:`DisturbedODE` (``w_max`` may be a scalar, broadcast to ``(q,)``)."""
    _callable("dynamics", dynamics)
    m = _validate.as_array("M", M, (None, None))
    w = _validate.as_array("w_max", w_max)
    if w.ndim == 0:
        w = np.full((m.shape[1],), float(w))
    if w.shape != (m.shape[1],):
        raise ValueError(f"w_max must have shape ({m.shape[1]},) to match M, got {w.shape}")
    if np.any(w < 0):
        raise ValueError(f"w_max must be >= 0, got {w}")
    return DisturbedODE(dynamics, m, w)


class SDE(NamedTuple):
    """``dx = (f(x) + g(x) u) dt + sigma(x) dW``; ``diffusion: x -> sigma(x) (n, q)``."""

    dynamics: Dynamics
    diffusion: Callable[[Array], Array]

    def drift(self, x: Array, u: Array) -> Array:
        """``f(x) + g(x) u`` ``(n,)``."""
        f, g = self.dynamics(x)
        return f + g @ u

    def perturbation(self, dt: float) -> Callable:
        """The diffusion as a per-step perturbation (``sigma(x) xi / sqrt(dt)``) for use with
        forward Euler; equivalent to passing ``diffusion=`` with ``euler_maruyama``."""
        return perturbations.stochastic(self.diffusion, dt)

    def generator(self, h: Callable[[Array], Array], x: Array, u: Array) -> Array:
        """Infinitesimal generator ``L h = grad h . (f + g u) + 1/2 tr(sigma^T Hess h sigma)``
        of a scalar function ``h: (n,) -> ()`` (Ito's lemma), ``()``."""
        s = self.diffusion(x)
        return jax.grad(h)(x) @ self.drift(x, u) + 0.5 * jnp.trace(s.T @ jax.hessian(h)(x) @ s)


def sde(dynamics: Dynamics, diffusion: Callable[[Array], Array] | object) -> SDE:
    """Validated :class:`SDE`; ``diffusion`` may be a constant ``(n, q)`` matrix."""
    _callable("dynamics", dynamics)
    if not callable(diffusion):
        s = _validate.as_array("diffusion", diffusion, (None, None))
        return SDE(dynamics, lambda x: jnp.asarray(s, x.dtype))
    return SDE(dynamics, diffusion)


class PartialObservation(NamedTuple):
    """``y = C x + v``, ``v ~ N(0, R)``; ``C: (p, n)``, ``R: (p, p)``."""

    dynamics: Dynamics
    C: np.ndarray
    R: np.ndarray

    def sensor(self) -> Callable:
        """Simulator sensor ``(t, x, sigma, key) -> y (p,)`` with noise ``R`` (``sigma``, if
        passed to the simulator, overrides ``R``)."""
        return sensors.linear(self.C, self.R)

    def observe(self, x: Array, key: Array) -> Array:
        """One noisy measurement ``C x + v`` ``(p,)``."""
        return self.sensor()(jnp.zeros((), x.dtype), x, None, key)


def partial_observation(dynamics: Dynamics, C: object, R: object) -> PartialObservation:
    """Validated :class:`PartialObservation`."""
    _callable("dynamics", dynamics)
    c = _validate.as_array("C", C, (None, None))
    r = _validate.as_array("R", R, (c.shape[0], c.shape[0]))
    if not np.allclose(r, r.T) or np.linalg.eigvalsh(r).min() < 0:
        raise ValueError(f"R must be symmetric positive semi-definite, got {r}")
    return PartialObservation(dynamics, c, r)


__all__ = [
    "ODE",
    "DisturbedODE",
    "SDE",
    "PartialObservation",
    "disturbed_ode",
    "sde",
    "partial_observation",
]
