"""One-step integrators ``integrator(x, xdot, dt) -> x``.

``xdot`` is either the derivative ``(n,)`` at ``x`` or a callable ``x -> (n,)`` (the closed-loop
vector field with the input and any disturbance held over the step). The simulator passes the
callable to every integrator that accepts one; :func:`runge_kutta_4` needs it.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

Array = jax.Array
Field = Array | Callable[[Array], Array]


def _at(xdot: Field, x: Array) -> Array:
    return xdot(x) if callable(xdot) else jnp.asarray(xdot)


def forward_euler(x: Array, xdot: Field, dt: float) -> Array:
    """Explicit Euler ``x + dt * xdot(x)`` (global error O(dt)). ``x: (n,)``, ``dt`` [s]."""
    return x + dt * _at(xdot, x)


def runge_kutta_4(x: Array, xdot: Field, dt: float) -> Array:
    """Classical 4-stage Runge-Kutta step (global error O(dt^4)).

    ``xdot`` must be a callable ``x -> (n,)``: the stages evaluate it at intermediate states.
    """
    if not callable(xdot):
        raise TypeError(
            "runge_kutta_4 needs xdot as a callable x -> (n,), got an array; the simulator "
            "passes the callable automatically"
        )
    k1 = xdot(x)
    k2 = xdot(x + 0.5 * dt * k1)
    k3 = xdot(x + 0.5 * dt * k2)
    k4 = xdot(x + dt * k3)
    return x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def euler_maruyama(
    x: Array,
    xdot: Field,
    dt: float,
    diffusion: Array | Callable[[Array], Array] | None = None,
    dw: Array | None = None,
) -> Array:
    """Euler-Maruyama step of ``dx = xdot(x) dt + G(x) dW``: ``x + dt xdot(x) + G(x) dw``.

    ``diffusion``: ``G`` as an ``(n, q)`` array or a callable ``x -> (n, q)``; ``dw: (q,)`` the
    Brownian increment over the step (``~ N(0, dt I_q)``; the simulator draws it when called
    with ``diffusion=``). Without ``diffusion`` this is :func:`forward_euler` (strong order 1/2,
    weak order 1 with noise).
    """
    out = x + dt * _at(xdot, x)
    if diffusion is None:
        return out
    if dw is None:
        raise ValueError(
            "euler_maruyama: dw (the Brownian increment, (q,)) is required with diffusion"
        )
    g = diffusion(x) if callable(diffusion) else jnp.asarray(diffusion)
    return out + g @ dw


__all__ = ["forward_euler", "runge_kutta_4", "euler_maruyama"]
