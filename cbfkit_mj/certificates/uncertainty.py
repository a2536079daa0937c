r"""Estimation-aware barriers: keep ``h >= 0`` for the *true* state when only an estimate is known.

A controller sees an estimate ``xhat`` with error ``e = x - xhat`` whose distribution the
estimator describes by a covariance ``P`` (a Kalman filter's posterior: ``e | y ~ N(0, P)`` for a
linear-Gaussian model). Enforcing a barrier on ``xhat`` as if it were ``x`` keeps ``h(xhat) >= 0``,
not ``h(x) >= 0``. The functions here tighten a barrier by what the error can do to it, so that
the tightened barrier ``htilde(xhat) >= 0`` implies ``h(x) >= 0`` for every error in a stated set
(measurement-robust) or with a stated probability (risk-bounded).

Linear tightening (any barrier)
-------------------------------
For the error set ``E_k = {e : e' P^+ e <= k^2}`` (the ``k``-sigma ellipsoid of ``P``, inside
its range) and an affine ``h``, ``min_{e in E_k} h(xhat + e) = h(xhat) - k sqrt(g' P g)`` with
``g = dh/dx (xhat)`` (the support function of the ellipsoid, attained at ``e = -k P g /
sqrt(g' P g)``). :func:`measurement_robust` returns this first-order tightening

    htilde(t, xhat, P) = h(t, xhat) - k sqrt(g' P g)                                      (MR)

exact for affine ``h`` and correct to first order in ``|e|`` for smooth ``h`` (the neglected term
is ``<= 1/2 k^2 lambda_max(P) max |d^2 h / dx^2|``). For a Gaussian error and affine ``h``,
``h(x) = h(xhat) + g'e ~ N(h(xhat), g' P g)``, so ``P(h(x) < 0 | xhat) <= p`` exactly when
``htilde >= 0`` with ``k = Phi^{-1}(1 - p)`` (:func:`gaussian_quantile`).

Norm bounds (distances)
-----------------------
Barriers built from distances need a bound on the *length* of a sub-vector of the error (the
position error of a tracked point). With the block ``P_b (d, d)`` of that sub-vector,
``|e_b| <= k sqrt(lambda_max(P_b))`` on ``E_k`` (:func:`error_radius`), and for a Gaussian
``P(|e_b| > r sqrt(lambda_max(P_b))) <= P(chi2_d > r^2)``, which for ``d = 2`` is
``exp(-r^2 / 2)`` (the Rayleigh tail, exact for isotropic ``P_b``). :func:`chi_radius` inverts it:
the radius ``r`` with tail probability ``p`` (:func:`chi_tail` is the tail itself).

These give the measurement-robust future-focused barrier of
:func:`cbfkit_mj.certificates.future_focused.future_focused_tube`, where a position error
``|e_p| <= eps_p`` and a velocity error ``|e_v| <= eps_v`` of the agent inflate the safe distance
along the prediction to ``R + eps_p + tau eps_v``: exact, not linearised.

The tightening is *quasi-static*: ``P`` is a parameter of the barrier at each step (a Kalman
filter's covariance settles within a second and only shrinks before that), so the CBF condition
``L_f htilde + L_g htilde u >= -alpha(htilde)`` is formed at fixed ``P``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from cbfkit_mj._validate import nonnegative, probability

Array = jax.Array


def gaussian_quantile(p: float) -> float:
    """``k = Phi^{-1}(1 - p)``: a standard normal exceeds ``k`` with probability ``p``."""
    from scipy import special  # imported on use: scipy costs a second to import

    return float(-special.ndtri(probability("p", p)))


def chi_tail(r: float, dim: int = 2) -> float:
    """``P(|z| > r)`` for ``z ~ N(0, I_dim)``: ``P(chi2_dim > r^2)`` (``exp(-r^2/2)`` at 2)."""
    if isinstance(dim, bool) or not isinstance(dim, int) or dim < 1:
        raise ValueError(f"dim must be an integer >= 1, got {dim!r}")
    from scipy import special

    # the chi-square survival function: Q(dim / 2, r^2 / 2)
    return float(special.gammaincc(dim / 2, nonnegative("r", r) ** 2 / 2))


def chi_radius(p: float, dim: int = 2) -> float:
    """The radius ``r`` with ``P(|z| > r) = p`` for ``z ~ N(0, I_dim)`` (inverse of
    :func:`chi_tail`; ``sqrt(2 ln(1/p))`` at ``dim = 2``)."""
    if isinstance(dim, bool) or not isinstance(dim, int) or dim < 1:
        raise ValueError(f"dim must be an integer >= 1, got {dim!r}")
    from scipy import special

    # the chi-square inverse survival function: 2 Q^-1(dim / 2, p)
    return float(math.sqrt(2 * special.gammainccinv(dim / 2, probability("p", p))))


def ellipsoid_margin(grad: Array, cov: Array, k: float | Array) -> Array:
    """``k sqrt(g' P g)``: the largest decrease of ``g' e`` over ``e' P^+ e <= k^2``.

    ``grad (..., n)``, ``cov (n, n)`` symmetric PSD (or ``(..., n, n)``) -> ``(...)``. The
    square root is floored at 0 (a PSD matrix rounded to a tiny negative form gives 0, not NaN).
    """
    g = jnp.asarray(grad)
    q = jnp.einsum("...i,...ij,...j->...", g, jnp.asarray(cov, g.dtype), g)
    return k * jnp.sqrt(jnp.maximum(q, 0.0))


def max_eigenvalue_2x2(block: Array) -> Array:
    """Largest eigenvalue of a symmetric ``(..., 2, 2)`` matrix, in closed form:
    ``(a + c)/2 + sqrt(((a - c)/2)^2 + b^2)``."""
    a, b, c = block[..., 0, 0], 0.5 * (block[..., 0, 1] + block[..., 1, 0]), block[..., 1, 1]
    return 0.5 * (a + c) + jnp.sqrt(jnp.maximum(0.25 * (a - c) ** 2 + b * b, 0.0))


def error_radius(cov: Array, indices: Sequence[int], k: float | Array) -> Array:
    """``k sqrt(lambda_max(P_b))``: a bound on ``|e_b|`` over the ``k``-sigma ellipsoid of
    ``cov (n, n)``, ``b = indices`` (2 entries use the closed form of
    :func:`max_eigenvalue_2x2`; others ``eigvalsh``)."""
    idx = np.asarray(indices, dtype=int)
    block = jnp.asarray(cov)[..., idx[:, None], idx[None, :]]
    if idx.size == 2:
        lam = max_eigenvalue_2x2(block)
    else:
        lam = jnp.linalg.eigvalsh(block)[..., -1]
    return k * jnp.sqrt(jnp.maximum(lam, 0.0))


def measurement_robust(
    h: Callable[[Array, Array], Array], k: float, indices: Sequence[int] | None = None
) -> Callable[[Array, Array, Array], Array]:
    """The tightened barrier (MR) of the module docstring.

    ``h(t, x (n,)) -> ()``; ``k >= 0`` the sigma bound; ``indices`` the estimated entries of
    ``x`` (default all) that ``cov`` describes. Returns ``htilde(t, xhat (n,), cov (m, m))``
    with ``m = len(indices)``: ``h(t, xhat) - k sqrt(g_b' cov g_b)``, ``g_b = dh/dx[indices]``.
    """
    kk = nonnegative("k", k)
    idx = None if indices is None else np.asarray(indices, dtype=int)
    grad = jax.grad(h, argnums=1)

    def h_robust(t: Array, x: Array, cov: Array) -> Array:
        g = grad(t, x)
        if idx is not None:
            g = g[idx]
        return h(t, x) - ellipsoid_margin(g, cov, kk)

    return h_robust


def risk_bounded(
    h: Callable[[Array, Array], Array], p: float, indices: Sequence[int] | None = None
) -> Callable[[Array, Array, Array], Array]:
    """:func:`measurement_robust` with ``k = Phi^{-1}(1 - p)``: for affine ``h`` and a Gaussian
    estimation error of covariance ``cov``, ``htilde(xhat) >= 0`` gives
    ``P(h(x) < 0 | xhat) <= p``."""
    return measurement_robust(h, gaussian_quantile(p), indices)


__all__ = [
    "chi_radius",
    "chi_tail",
    "ellipsoid_margin",
    "error_radius",
    "gaussian_quantile",
    "max_eigenvalue_2x2",
    "measurement_robust",
    "risk_bounded",
]
