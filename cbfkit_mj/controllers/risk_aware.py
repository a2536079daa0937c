r"""Risk-aware CBF-QP for stochastic systems, with a provable finite-horizon failure bound.

Model (the paper's SDE class): ``dx = (f(x) + g(x) u) dt + sigma(x) dW`` with ``W`` a standard
``q``-dimensional Brownian motion and ``sigma: (n, q)``. For a ``C^2`` barrier ``h`` (safe set
``h >= 0``) Ito's formula gives ``dh = Lh dt + dh/dx sigma dW`` with the generator

    Lh(x, u) = dh/dt + dh/dx (f + g u) + 1/2 tr(sigma' (d^2h/dx^2) sigma)      (Ito term)

Condition (risk-aware CBF, in the spirit of Black et al., ICRA 2023, "Safety under uncertainty:
tight bounds with risk-aware control barrier functions"): with a *risk margin* ``Delta > 0``
enforce at every step

    Lh(x, u) >= -alpha(h(x) - Delta),                                                    (RA)

``alpha`` the barrier's extended class-K condition. Above the band ``0 <= h < Delta`` the drift of
``h`` may be negative (the system may approach); inside the band it is ``>= 0``.

Theorem (bound). Let ``eta >= |dh/dx(x) sigma(x)|`` wherever ``0 <= h(x) <= Delta``, let
``h(x0) >= Delta`` and let (RA) hold on ``[0, T]``. Then

    P( h(x_t) < 0 for some t in [0, T] ) <= rho(Delta / (eta sqrt(T))),
    rho(c) = P( sup_{s <= 1} |B_s| >= c ) = 1 - sum_{k in Z} (-1)^k [Phi((2k+1)c) - Phi((2k-1)c)]
           <= 2 erfc(c / sqrt 2).

Proof. Let ``N_t = int_0^t 1{0 <= h < Delta} dh/dx sigma dW``, a continuous martingale with
``<N>_t <= eta^2 t``. If ``h`` reaches 0 at ``tau <= T``, let ``s < tau`` be the last time before
``tau`` with ``h_s = Delta`` (it exists since ``h_0 >= Delta`` and paths are continuous). On
``(s, tau]`` the state is in the band, where (RA) makes the drift ``>= alpha(Delta - h) >= 0``, so
``0 = h_tau >= h_s + N_tau - N_s`` and the *drawdown* ``sup_{s<=t<=T} (N_s - N_t)`` of ``N`` is at
least ``Delta``. By Dambis-Dubins-Schwarz ``N_t = B_{<N>_t}`` for a Brownian motion ``B``, so
this drawdown is at most that of ``B`` on ``[0, eta^2 T]``; by Levy's theorem the drawdown process
``S - B`` (``S`` the running maximum) has the law of ``|B|``, hence the probability is at most
``P(sup_{u <= eta^2 T} |B_u| >= Delta) = rho(Delta / (eta sqrt T))`` (Brownian scaling). The
series for ``rho`` is the classical exit law of Brownian motion from ``(-c, c)`` (Feller, vol. II).

Design. Given the risk budget ``p`` over the horizon ``T`` the controller sets
``Delta = eta sqrt(T) rho^{-1}(p)`` (:func:`risk_margin`); with ``k`` barriers each gets ``p/k``
(union bound) unless ``p_bound`` is given per barrier. Compared with requiring a non-negative
drift everywhere (whose bound is ``erfc(Delta / (eta sqrt(2T)))`` by the reflection principle),
the price of letting the system approach freely above the band is at most a factor 2 in the
bound. The bound assumes a feasible QP at every step and the continuous-time closed loop; a
sampled-data simulation (Euler-Maruyama, input held over ``dt``) approximates it as ``dt -> 0``.
CLF rows use the generator too (``LV <= -gamma(V) + delta``: decrease in expectation).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from cbfkit_mj import _validate
from cbfkit_mj.certificates.package import (
    CertificateCollection,
    empty_collection,
    num_certificates,
)
from cbfkit_mj.controllers.cbf_clf_qp import CertificateRows, build_qp_controller

Array = jax.Array


def sup_abs_brownian_tail(c: float, terms: int = 60) -> float:
    """``rho(c) = P(sup_{s <= 1} |B_s| >= c)`` for a standard Brownian motion, ``c > 0``.

    Uses the alternating image series ``1 - sum_k (-1)^k [Phi((2k+1)c) - Phi((2k-1)c)]``, which
    converges fast for every ``c`` of interest (``terms`` images on each side).
    """
    from scipy import special  # imported on use: scipy costs a second to import

    c = _validate.positive("c", c)
    k = np.arange(-terms, terms + 1)
    stay = np.sum((-1.0) ** k * (special.ndtr((2 * k + 1) * c) - special.ndtr((2 * k - 1) * c)))
    return float(min(1.0, max(0.0, 1.0 - stay)))


def _rho_inverse(p: float) -> float:
    """``c`` with ``rho(c) = p`` (``0 < p < 1``); ``rho`` decreases from 1 to 0."""
    from scipy import optimize

    lo, hi = 1e-3, 60.0
    if sup_abs_brownian_tail(lo) < p:  # p essentially 1: any tiny margin achieves it
        return lo
    return float(
        optimize.brentq(lambda c: sup_abs_brownian_tail(c) - p, lo, hi, xtol=1e-12, rtol=1e-12)
    )


def risk_margin(p_bound: float, horizon: float, eta: float) -> float:
    """Margin ``Delta = eta sqrt(T) rho^{-1}(p)`` [units of h] giving failure probability ``<= p``
    over ``T = horizon`` [s] (see the module docstring); ``eta`` [h / sqrt(s)]."""
    p = _validate.probability("p_bound", p_bound)
    T = _validate.positive("horizon", horizon)
    e = _validate.positive("eta", eta)
    return e * math.sqrt(T) * _rho_inverse(p)


def failure_bound(margin: float, horizon: float, eta: float) -> float:
    """The theorem's bound ``rho(Delta / (eta sqrt T))`` on ``P(h < 0 within T)``."""
    d = _validate.positive("margin", margin)
    T = _validate.positive("horizon", horizon)
    e = _validate.positive("eta", eta)
    return sup_abs_brownian_tail(d / (e * math.sqrt(T)))


def _diffusion(sigma: Any) -> Callable[[Array], Array]:
    if callable(sigma):
        return sigma
    s = _validate.as_array("sigma", sigma, shape=(None, None))
    sj = jnp.asarray(s)
    return lambda x: sj.astype(x.dtype)


def _per_barrier(name: str, value: Any, k: int, check: Callable[[str, Any], float]) -> np.ndarray:
    arr = np.asarray(value, dtype=float) if not np.isscalar(value) else None
    if arr is None or arr.ndim == 0:
        return np.full((k,), check(name, value))
    if arr.shape != (k,):
        raise ValueError(f"{name} must be a number or have shape ({k},), got shape {arr.shape}")
    return np.array([check(f"{name}[{i}]", v) for i, v in enumerate(arr)])


def ito_term(hessian: Array, sigma: Array) -> Array:
    """``1/2 tr(sigma' H sigma)`` for ``H (n, n)``, ``sigma (n, q)`` -> ``()``."""
    return 0.5 * jnp.sum(sigma * (hessian @ sigma))


def risk_aware_cbf_qp_controller(
    control_limits: Any,
    nominal_input: Callable,
    dynamics_func: Callable,
    barriers: CertificateCollection,
    sigma: Any,
    p_bound: float | Any,
    horizon: float,
    eta: float | Any,
    lyapunovs: CertificateCollection | None = None,
    p_mat: Any = None,
    relaxable_clf: bool = True,
    slack_penalty: float = 1e3,
    solver: str = "auto",
) -> Callable[[Array, Array], tuple[Array, dict[str, Array]]]:
    """Risk-aware CBF(-CLF)-QP: enforce (RA) so that ``P(any h_k < 0 within horizon) <= p_bound``.

    Args:
        sigma: diffusion ``(n, q)`` array or callable ``x -> (n, q)``.
        p_bound: total risk budget in ``(0, 1)`` (split evenly over the ``k`` barriers), or
            ``(k,)`` per-barrier budgets (total = their sum).
        horizon: ``T > 0`` [s].
        eta: bound on ``|dh_k/dx sigma|`` over each barrier's band ``0 <= h_k <= Delta_k``,
            a number or ``(k,)``. For ``h = x_i - c`` and constant ``sigma``, ``eta = |sigma_i|``.
        Others as :func:`~cbfkit_mj.controllers.vanilla_cbf_clf_qp_controller`.

    Returns ``controller(t, x) -> (u, data)``; ``data`` also holds ``margin (k,)`` (``Delta_k``)
    and ``ito (k,)`` (the Ito terms). The guarantee needs ``h_k(x0) >= Delta_k``;
    ``controller.margins`` and ``controller.bounds`` hold ``Delta_k`` and the per-barrier bounds.
    """
    bars = barriers if barriers is not None else empty_collection()
    if not isinstance(bars, CertificateCollection):
        raise ValueError(f"barriers must be a CertificateCollection, got {type(bars).__name__}")
    k = num_certificates(bars)
    if k == 0:
        raise ValueError("barriers must hold at least one certificate for a risk-aware controller")
    T = _validate.positive("horizon", horizon)
    if np.isscalar(p_bound) or np.ndim(p_bound) == 0:
        p_each = np.full((k,), _validate.probability("p_bound", p_bound) / k)
    else:
        p_each = _per_barrier("p_bound", p_bound, k, _validate.probability)
        if p_each.sum() >= 1.0:
            raise ValueError(f"p_bound must sum to < 1, got {p_each.tolist()}")
    etas = _per_barrier("eta", eta, k, _validate.positive)
    margins = np.array([risk_margin(p_each[i], T, etas[i]) for i in range(k)])
    bounds = np.array([failure_bound(margins[i], T, etas[i]) for i in range(k)])
    sig_fn = _diffusion(sigma)
    lyas = lyapunovs if lyapunovs is not None else empty_collection()
    delta_j = jnp.asarray(margins)

    def tighten(
        t: Array, x: Array, f: Array, g: Array, br: CertificateRows, lr: CertificateRows
    ) -> tuple[Array, Array, dict[str, Array]]:
        s = jnp.asarray(sig_fn(x), x.dtype)
        if s.ndim != 2 or s.shape[0] != x.shape[0]:
            raise ValueError(f"sigma must have shape ({x.shape[0]}, q), got {s.shape}")
        delta = delta_j.astype(x.dtype)
        ito_b = jnp.stack([ito_term(jnp.asarray(hs(t, x), x.dtype), s) for hs in bars.hessians])
        shifted = jnp.stack(
            [jnp.asarray(c(br.value[i] - delta[i]), x.dtype) for i, c in enumerate(bars.conditions)]
        )
        # row: -L_g h u <= L_f h + dh/dt + ito + alpha(h - Delta); base has alpha(h)
        b_shift = ito_b + shifted - br.cond
        if num_certificates(lyas):
            ito_v = jnp.stack([ito_term(jnp.asarray(hs(t, x), x.dtype), s) for hs in lyas.hessians])
        else:
            ito_v = jnp.zeros((0,), x.dtype)
        # CLF row: L_g V u - delta <= -L_f V - dV/dt - gamma(V) - ito
        return b_shift, -ito_v, {"margin": delta, "ito": ito_b}

    controller = build_qp_controller(
        control_limits,
        nominal_input,
        dynamics_func,
        bars,
        lyas,
        p_mat,
        relaxable_clf,
        slack_penalty,
        solver,
        tighten=tighten,
    )
    controller.margins = margins  # type: ignore[attr-defined]
    controller.bounds = bounds  # type: ignore[attr-defined]
    controller.p_bound = float(np.sum(p_each))  # type: ignore[attr-defined]
    return controller


__all__ = [
    "risk_aware_cbf_qp_controller",
    "risk_margin",
    "failure_bound",
    "sup_abs_brownian_tail",
    "ito_term",
]
