"""Template function types of the toolbox (CBFkit paper, Table "Arguments/Return Types").

Every piece of a simulation is a pure function with one of these signatures. Factories
(``systems.dynamic_unicycle(...)``, ``controllers.vanilla_cbf_clf_qp_controller(...)``)
take their parameters once, at setup, and return a function of this shape (currying), so the
result can be traced by ``jax.jit`` and mapped by ``jax.vmap``.

Shapes: ``n`` states, ``m`` inputs, ``p`` measurements, ``q`` noise channels.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol

import jax

Array = jax.Array
Key = jax.Array


class Dynamics(Protocol):
    """Control-affine dynamics ``xdot = f(x) + g(x) u``.

    ``x: (n,)`` -> ``f: (n,)``, ``g: (n, m)``.
    """

    def __call__(self, x: Array) -> tuple[Array, Array]: ...


class Controller(Protocol):
    """Feedback law ``u(t, x)``.

    ``t: ()`` time [s], ``x: (n,)`` state (or its estimate) -> ``u: (m,)`` and a dict of
    diagnostics whose keys and leaf shapes are the same at every call (so a scan can stack them).
    """

    def __call__(self, t: Array, x: Array) -> tuple[Array, dict[str, Any]]: ...


class Estimator(Protocol):
    """State estimator ``(z, c) <- estimator(t, y, z, u, c)``.

    ``y: (p,)`` measurement, ``z: (n,)`` previous estimate, ``u: (m,)`` last input,
    ``c: (n, n)`` previous covariance -> new ``z: (n,)``, ``c: (n, n)``.
    """

    def __call__(self, t: Array, y: Array, z: Array, u: Array, c: Array) -> tuple[Array, Array]: ...


class Integrator(Protocol):
    """One step ``x_next = integrator(x, xdot, dt)``.

    ``x: (n,)``; ``xdot`` is either the derivative ``(n,)`` at ``x`` or a callable
    ``x -> (n,)`` (the closed-loop vector field with the input held, which multi-stage
    schemes such as RK4 need); ``dt: ()`` [s].
    """

    def __call__(self, x: Array, xdot: Array | Callable[[Array], Array], dt: float) -> Array: ...


class Perturbation(Protocol):
    """Disturbance generator: ``perturbation(x, u, f, g)`` returns ``key -> (n,)``.

    The returned vector is added to the state derivative (for an SDE: the diffusion increment
    ``sigma(x) dW / dt``, so that Euler integration gives ``sigma(x) dW``).
    """

    def __call__(self, x: Array, u: Array, f: Array, g: Array) -> Callable[[Key], Array]: ...


class Sensor(Protocol):
    """Measurement ``y = sensor(t, x, sigma, key)``: ``x: (n,)``, ``sigma: (p, p)`` noise
    covariance (or ``None``), ``key`` a ``jax.random`` key -> ``y: (p,)``."""

    def __call__(self, t: Array, x: Array, sigma: Array | None, key: Key) -> Array: ...


class Certificate(Protocol):
    """Barrier or Lyapunov function ``h(t, x) -> ()``; ``t: ()`` [s], ``x: (n,)``."""

    def __call__(self, t: Array, x: Array) -> Array: ...


__all__ = [
    "Array",
    "Key",
    "Dynamics",
    "Controller",
    "Estimator",
    "Integrator",
    "Perturbation",
    "Sensor",
    "Certificate",
]
