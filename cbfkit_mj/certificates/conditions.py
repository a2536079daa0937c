"""Certificate conditions: the class-K terms of barrier (CBF) and Lyapunov (CLF) inequalities.

Every condition is a function ``alpha(h: ()) -> ()`` returning a *class-K value*; the controllers
turn it into a QP row with one fixed sign convention:

- barrier ``h`` (safe set ``h >= 0``), zeroing CBF condition (Ames et al. 2017)::

      dh/dt = L_f h + dh/dt|_x + L_g h u >= -alpha(h)

  where ``alpha`` is an *extended* class-K function (strictly increasing, ``alpha(0) = 0``,
  defined for ``h < 0`` too, so that the set is also attractive from outside);
- Lyapunov ``V >= 0``, CLF condition::

      dV/dt = L_f V + dV/dt|_x + L_g V u <= -gamma(V)     (+ slack when relaxed)

All factories check their parameters at setup and raise ``ValueError`` naming the field.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import jax.numpy as jnp
import numpy as np

from cbfkit_mj import _validate

Array = jnp.ndarray
Condition = Callable[[Array], Array]


# --------------------------------------------------------------------------- barrier conditions


def linear_class_k(alpha: float) -> Condition:
    """``alpha(h) = alpha * h`` (``alpha > 0`` [1/s]): ``h`` decays at most like ``e^-at``."""
    a = _validate.positive("alpha", alpha)
    return lambda h: a * h


def cubic_class_k(alpha: float) -> Condition:
    """``alpha(h) = alpha * h^3`` (``alpha > 0``): gentle near the boundary, aggressive far away."""
    a = _validate.positive("alpha", alpha)
    return lambda h: a * h**3


def power_class_k(alpha: float, exponent: float) -> Condition:
    """``alpha(h) = alpha * sign(h) |h|^exponent`` (``alpha, exponent > 0``), odd extension.

    ``exponent < 1`` gives a finite-time approach of the boundary from outside the safe set.
    """
    a = _validate.positive("alpha", alpha)
    e = _validate.positive("exponent", exponent)
    return lambda h: a * jnp.sign(h) * jnp.abs(h) ** e


def tanh_class_k(alpha: float, width: float = 1.0) -> Condition:
    """``alpha(h) = alpha * tanh(h / width)`` (``alpha, width > 0``): a bounded class-K function,
    so the allowed rate of approach (and of recovery) saturates at ``alpha``."""
    a = _validate.positive("alpha", alpha)
    w = _validate.positive("width", width)
    return lambda h: a * jnp.tanh(h / w)


def generic_class_k(alpha: Callable[[Array], Array], check_range: float = 10.0) -> Condition:
    """Wrap a user function as a condition after checking it on a grid of ``[-r, r]``
    (``r = check_range``): ``alpha(0) = 0`` and non-decreasing, else ``ValueError``."""
    if not callable(alpha):
        raise ValueError(f"alpha must be callable, got {alpha!r}")
    r = _validate.positive("check_range", check_range)
    grid = np.linspace(-r, r, 201)
    try:
        vals = np.asarray([float(alpha(jnp.asarray(g, dtype=jnp.float32))) for g in grid])
        at0 = float(alpha(jnp.asarray(0.0, dtype=jnp.float32)))
    except Exception as exc:
        raise ValueError(f"alpha must map a scalar to a scalar; calling it failed: {exc}") from exc
    if not np.all(np.isfinite(vals)):
        raise ValueError(f"alpha must be finite on [-{r}, {r}], got non-finite values")
    if abs(at0) > 1e-6:
        raise ValueError(f"alpha must satisfy alpha(0) = 0, got alpha(0) = {at0!r}")
    if np.any(np.diff(vals) < -1e-6 * (1.0 + np.abs(vals[:-1]))):
        raise ValueError("alpha must be non-decreasing (class K), got a decreasing stretch")
    return alpha


def zeroing_barrier(alpha: float | Callable[[Array], Array] = 1.0) -> Condition:
    """Zeroing-CBF condition ``dh/dt >= -alpha(h)``: a float gives :func:`linear_class_k`, a
    callable is checked by :func:`generic_class_k`."""
    if callable(alpha):
        return generic_class_k(alpha)
    return linear_class_k(alpha)


def exponential_barrier(roots: Sequence[float] | Array) -> Condition:
    """Exponential-CBF condition (Nguyen & Sreenath 2016) for a rectified certificate.

    For ``h`` of relative degree ``r`` and real roots ``p_1..p_r < 0``,
    :func:`~cbfkit_mj.certificates.rectify.rectify_relative_degree` with ``roots[:-1]`` builds
    ``b = prod_{i<r} (d/dt - p_i) h``; enforcing ``db/dt >= p_r b`` (this condition,
    ``alpha(b) = -p_r b``) makes ``eta = (h, h', ..., h^{(r-1)})`` obey
    ``h^{(r)} + k_{r-1} h^{(r-1)} + ... + k_0 h >= 0`` with characteristic roots ``roots``.
    """
    r = _validate.as_array("roots", roots, shape=(None,))
    if r.size < 1:
        raise ValueError("roots must hold at least one root, got an empty array")
    if np.any(r >= 0):
        raise ValueError(f"roots must all be < 0 (open left half-plane), got {r.tolist()}")
    return linear_class_k(float(-r[-1]))


def reciprocal_barrier(gamma: float) -> Condition:
    """Reciprocal-CBF condition (Ames et al. 2017) written on ``h``.

    For ``B = 1/h`` the RCBF condition ``dB/dt <= gamma / B`` reads ``-h'/h^2 <= gamma h``, i.e.
    ``h' >= -gamma h^3`` on ``h > 0``: the cubic class-K condition with rate ``gamma > 0``.
    """
    return cubic_class_k(gamma)


# --------------------------------------------------------------------------- Lyapunov conditions


def exponential_lyapunov(c: float) -> Condition:
    """``gamma(V) = c V`` (``c > 0`` [1/s]): ``V(t) <= V(0) e^{-c t}``."""
    k = _validate.positive("c", c)
    return lambda v: k * v


def finite_time_lyapunov(c: float, e: float) -> Condition:
    """``gamma(V) = c max(V, 0)^e`` (``c > 0``, ``0 < e < 1``): ``V`` reaches 0 by
    ``T <= V(0)^{1-e} / (c (1 - e))`` (Bhat & Bernstein 2000)."""
    k = _validate.positive("c", c)
    p = _validate.positive("e", e)
    if p >= 1.0:
        raise ValueError(f"e must be < 1 for finite-time convergence, got {e!r}")
    return lambda v: k * jnp.maximum(v, 0.0) ** p


def fixed_time_lyapunov(c1: float, c2: float, e1: float, e2: float) -> Condition:
    """``gamma(V) = c1 V^e1 + c2 V^e2`` (``0 < e1 < 1 < e2``): ``V`` reaches 0 by
    ``T <= 1/(c1 (1 - e1)) + 1/(c2 (e2 - 1))`` from any ``V(0)`` (Polyakov 2012)."""
    k1 = _validate.positive("c1", c1)
    k2 = _validate.positive("c2", c2)
    p1 = _validate.positive("e1", e1)
    p2 = _validate.positive("e2", e2)
    if p1 >= 1.0:
        raise ValueError(f"e1 must be < 1, got {e1!r}")
    if p2 <= 1.0:
        raise ValueError(f"e2 must be > 1, got {e2!r}")

    def gamma(v: Array) -> Array:
        vp = jnp.maximum(v, 0.0)
        return k1 * vp**p1 + k2 * vp**p2

    return gamma


__all__ = [
    "linear_class_k",
    "cubic_class_k",
    "power_class_k",
    "tanh_class_k",
    "generic_class_k",
    "zeroing_barrier",
    "exponential_barrier",
    "reciprocal_barrier",
    "exponential_lyapunov",
    "finite_time_lyapunov",
    "fixed_time_lyapunov",
]
