"""Signal Temporal Logic: formulas as data, quantitative robustness in JAX.

A formula is a tree of frozen dataclasses (static structure, hashable, so it can key a compiled
program). ``robustness(phi, signals, dt)`` returns the robustness trace ``rho (T,)`` of ``phi`` over
discrete-time signals ``{name: (T,)}`` sampled every ``dt`` seconds; ``rho[0]`` is the robustness
of the whole trace. Everything is ``jit``/``vmap``-able, so a Monte Carlo batch of traces gets its
robustness in one call (``jax.vmap(lambda s: robustness(phi, s, dt)[0])``).

Semantics (discrete time, finite traces, the conventions of ``rtamt``'s discrete-time monitor):

- ``Predicate(s, ">=", c)``: ``rho(t) = s(t) - c``; ``"<="``: ``c - s(t)``.
- ``Not``: ``-rho``; ``And``/``Or``: ``min``/``max``.
- ``Always([a, b], phi)(t) = min_{k in [t+a, t+b], k < T} rho_phi(k)``; ``Eventually``: ``max``.
  Windows are cut at the end of the trace (``+inf``/``-inf`` where the window is empty).
- ``Until([a, b], phi, psi)(t) =
  max_{k in [t+a, t+b]} min(rho_psi(k), min_{t <= j < k} rho_phi(j))``
  (``phi`` must hold up to, not including, the step where ``psi`` holds).

Intervals are in seconds and converted to whole steps with ``round(a / dt)``; ``b = inf`` is
unbounded.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Union

import jax
import jax.numpy as jnp

Array = jax.Array

_NARROW = 32  # windows up to this many samples use reduce_window / an unrolled loop


@dataclass(frozen=True)
class Predicate:
    """Atomic proposition ``signal op threshold``, ``op`` in ``(">=", "<=")``."""

    signal: str
    op: str
    threshold: float

    def __post_init__(self) -> None:
        if self.op not in (">=", "<="):
            raise ValueError(f"Predicate.op must be '>=' or '<=', got {self.op!r}")


@dataclass(frozen=True)
class Not:
    phi: Formula


@dataclass(frozen=True)
class And:
    args: tuple[Formula, ...]


@dataclass(frozen=True)
class Or:
    args: tuple[Formula, ...]


@dataclass(frozen=True)
class Always:
    phi: Formula
    interval: tuple[float, float] = (0.0, math.inf)


@dataclass(frozen=True)
class Eventually:
    phi: Formula
    interval: tuple[float, float] = (0.0, math.inf)


@dataclass(frozen=True)
class Until:
    phi: Formula
    psi: Formula
    interval: tuple[float, float] = (0.0, math.inf)


Formula = Union[Predicate, Not, And, Or, Always, Eventually, Until]  # noqa: UP007


def _steps(interval: tuple[float, float], dt: float, where: str) -> tuple[int, int | None]:
    a, b = interval
    if not (a >= 0 and b >= a):
        raise ValueError(f"{where}.interval must satisfy 0 <= a <= b, got {interval!r}")
    lo = int(round(a / dt))
    hi = None if math.isinf(b) else int(round(b / dt))
    return lo, hi


def _shift(x: Array, a: int, fill: float) -> Array:
    """``y[t] = x[t + a]`` with ``fill`` past the end of the trace."""
    if a == 0:
        return x
    pad = jnp.full((min(a, x.shape[0]),), fill, x.dtype)
    return jnp.concatenate([x[a:], pad])[: x.shape[0]]


def _window(x: Array, a: int, b: int | None, op: str) -> Array:
    """``y[t] = op_{k in [t+a, t+b], k < T} x[k]``, ``op`` is ``"min"`` or ``"max"``.

    Cost ``O(T)`` whatever the window: an unbounded window (or one reaching past the end of the
    trace from every ``t``) is a suffix scan; a narrow one (``<= _NARROW`` samples) a
    ``reduce_window``; a wide one the van Herk / Gil-Werman block algorithm (prefix and suffix
    scans inside blocks of the window's width, one ``min``/``max`` per sample).
    """
    T = x.shape[0]
    fill = jnp.inf if op == "min" else -jnp.inf
    xs = _shift(x, a, fill)
    if b is None or b - a >= T - 1:  # the window runs to the end of the trace from every t
        acc = jax.lax.cummin if op == "min" else jax.lax.cummax
        return acc(xs, reverse=True)
    width = b - a + 1
    if width <= _NARROW:
        reducer = jax.lax.min if op == "min" else jax.lax.max
        return jax.lax.reduce_window(
            xs, jnp.asarray(fill, xs.dtype), reducer, (width,), (1,), ((0, width - 1),)
        )
    # van Herk / Gil-Werman: blocks of `width` samples; y[t] = op(suffix of t's block from t,
    # prefix of the next block up to t + width - 1).
    n_blocks = -(-T // width) + 1
    padded = jnp.concatenate([xs, jnp.full((n_blocks * width - T,), fill, xs.dtype)])
    blocks = padded.reshape(n_blocks, width)
    acc = jax.lax.cummin if op == "min" else jax.lax.cummax
    suffix = acc(blocks, axis=1, reverse=True).reshape(-1)
    prefix = acc(blocks, axis=1).reshape(-1)
    pick = jnp.minimum if op == "min" else jnp.maximum
    return pick(suffix[:T], prefix[width - 1 : width - 1 + T])


def _until(rphi: Array, rpsi: Array, a: int, b: int | None) -> Array:
    T = rphi.shape[0]
    if b is None:
        # rho(t) = max over k >= t+a of min(psi(k), min_{t<=j<k} phi(j)); for a = 0 this is the
        # backward recursion u(t) = max(psi(t), min(phi(t), u(t+1))).
        def body(u_next, pair):
            phi_t, psi_t = pair
            u = jnp.maximum(psi_t, jnp.minimum(phi_t, u_next))
            return u, u

        _, u0 = jax.lax.scan(body, jnp.asarray(-jnp.inf, rphi.dtype), (rphi, rpsi), reverse=True)
        if a == 0:
            return u0
        # phi must hold on [t, t+a) and the a=0 until from t+a on.
        return jnp.minimum(_window(rphi, 0, a - 1, "min"), _shift(u0, a, -jnp.inf))
    # Bounded: over the window offset k, a running min of phi on [t, t+k) (unrolled for short
    # windows, a fori_loop with a dynamic shift otherwise; O(T (b + 1)) either way). Offsets
    # past the end of the trace add nothing (psi is -inf there).
    b = min(b, T - 1)
    if a > b:
        return jnp.full((T,), -jnp.inf, rphi.dtype)
    if b + 1 <= _NARROW:
        prefix = jnp.full((T,), jnp.inf, rphi.dtype)
        best = jnp.full((T,), -jnp.inf, rphi.dtype)
        for k in range(b + 1):
            if k >= a:
                best = jnp.maximum(best, jnp.minimum(_shift(rpsi, k, -jnp.inf), prefix))
            prefix = jnp.minimum(prefix, _shift(rphi, k, jnp.inf))
        return best
    idx = jnp.arange(T)

    def shifted(x: Array, k: Array, fill: float) -> Array:
        j = idx + k
        return jnp.where(j < T, x[jnp.minimum(j, T - 1)], fill)

    def body(k: Array, carry: tuple[Array, Array]) -> tuple[Array, Array]:
        prefix, best = carry
        cand = jnp.maximum(best, jnp.minimum(shifted(rpsi, k, -jnp.inf), prefix))
        best = jnp.where(k >= a, cand, best)
        return jnp.minimum(prefix, shifted(rphi, k, jnp.inf)), best

    init = (jnp.full((T,), jnp.inf, rphi.dtype), jnp.full((T,), -jnp.inf, rphi.dtype))
    return jax.lax.fori_loop(0, b + 1, body, init)[1]


def robustness(phi: Formula, signals: dict[str, Array], dt: float = 1.0) -> Array:
    """Robustness trace of ``phi``.

    ``signals``: ``{name: (T,)}``, all the same length; ``dt`` [s] sample period.
    Returns ``rho: (T,)``; ``rho[0] >= 0`` iff the trace satisfies ``phi``.
    """
    if isinstance(phi, Predicate):
        if phi.signal not in signals:
            raise ValueError(
                f"Predicate.signal {phi.signal!r} is not among the signals {sorted(signals)}"
            )
        s = jnp.asarray(signals[phi.signal])
        return s - phi.threshold if phi.op == ">=" else phi.threshold - s
    if isinstance(phi, Not):
        return -robustness(phi.phi, signals, dt)
    if isinstance(phi, And | Or):
        if not phi.args:
            raise ValueError(f"{type(phi).__name__}.args must not be empty")
        parts = [robustness(p, signals, dt) for p in phi.args]
        op = jnp.minimum if isinstance(phi, And) else jnp.maximum
        out = parts[0]
        for p in parts[1:]:
            out = op(out, p)
        return out
    if isinstance(phi, Always | Eventually):
        a, b = _steps(phi.interval, dt, type(phi).__name__)
        inner = robustness(phi.phi, signals, dt)
        return _window(inner, a, b, "min" if isinstance(phi, Always) else "max")
    if isinstance(phi, Until):
        a, b = _steps(phi.interval, dt, "Until")
        return _until(robustness(phi.phi, signals, dt), robustness(phi.psi, signals, dt), a, b)
    raise ValueError(f"phi must be an STL formula, got {phi!r}")


def to_rtamt(phi: Formula, dt: float = 1.0) -> str:
    """The same formula in ``rtamt``'s discrete-time syntax (intervals in steps)."""
    if isinstance(phi, Predicate):
        return f"({phi.signal} {phi.op} {float(phi.threshold)!r})"
    if isinstance(phi, Not):
        return f"(not {to_rtamt(phi.phi, dt)})"
    if isinstance(phi, And | Or):
        joiner = " and " if isinstance(phi, And) else " or "
        return "(" + joiner.join(to_rtamt(p, dt) for p in phi.args) + ")"

    def temporal(op: str, iv: tuple[float, float], where: str, body: str) -> str:
        a, b = _steps(iv, dt, where)
        if b is not None:
            return f"({op}[{a}:{b}] {body})"
        if a == 0:
            return f"({op} {body})"
        # rtamt has no [a:inf): shift by a, then the unbounded operator.
        return f"({op}[{a}:{a}] ({op} {body}))"

    if isinstance(phi, Always):
        return temporal("always", phi.interval, "Always", to_rtamt(phi.phi, dt))
    if isinstance(phi, Eventually):
        return temporal("eventually", phi.interval, "Eventually", to_rtamt(phi.phi, dt))
    if isinstance(phi, Until):
        a, b = _steps(phi.interval, dt, "Until")
        left, right = to_rtamt(phi.phi, dt), to_rtamt(phi.psi, dt)
        if b is not None:
            return f"({left} until[{a}:{b}] {right})"
        if a == 0:
            return f"({left} until {right})"
        return f"((always[0:{a - 1}] {left}) and (eventually[{a}:{a}] ({left} until {right})))"
    raise ValueError(f"phi must be an STL formula, got {phi!r}")


def signal_names(phi: Formula) -> frozenset[str]:
    """The signal names a formula reads."""
    if isinstance(phi, Predicate):
        return frozenset({phi.signal})
    if isinstance(phi, Not | Always | Eventually):
        return signal_names(phi.phi)
    if isinstance(phi, And | Or):
        return frozenset().union(*(signal_names(p) for p in phi.args))
    if isinstance(phi, Until):
        return signal_names(phi.phi) | signal_names(phi.psi)
    raise ValueError(f"phi must be an STL formula, got {phi!r}")


__all__ = [
    "Predicate",
    "Not",
    "And",
    "Or",
    "Always",
    "Eventually",
    "Until",
    "Formula",
    "robustness",
    "to_rtamt",
    "signal_names",
]
