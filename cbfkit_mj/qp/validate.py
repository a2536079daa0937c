"""Eager checks of a QP's data (call at the edge, outside ``jit``)."""

from __future__ import annotations

from typing import Any

import numpy as np

from cbfkit_mj._validate import as_array


def validate_qp(P: Any, q: Any, G: Any, h: Any, lb: Any = None, ub: Any = None) -> None:
    """Raise ``ValueError`` naming the field and value if the QP data are malformed.

    Checks: ``P (m, m)``, ``q (m,)``, ``G (k, m)``, ``h (k,)``, ``lb, ub (m,)`` shapes; ``P, q, G,
    h`` finite (``lb`` may hold ``-inf`` and ``ub`` ``+inf``, no NaN); ``lb <= ub``; ``P``
    symmetric (to ``1e-6`` relative) and positive definite (its smallest eigenvalue
    ``> 1e-12 * max|eig|``). Returns ``None``; works on NumPy or concrete JAX arrays only.
    """
    P_ = as_array("P", P)
    if P_.ndim != 2 or P_.shape[0] != P_.shape[1] or P_.shape[0] < 1:
        raise ValueError(f"P must have shape (m, m) with m >= 1, got shape {P_.shape}")
    m = P_.shape[0]
    as_array("q", q, (m,))
    G_ = as_array("G", G)
    if G_.ndim != 2 or G_.shape[1] != m:
        raise ValueError(f"G must have shape (k, {m}), got shape {G_.shape}")
    as_array("h", h, (G_.shape[0],))
    lb_ = ub_ = None
    if lb is not None:
        lb_ = as_array("lb", lb, (m,), finite=False)
        if np.any(np.isnan(lb_)) or np.any(lb_ == np.inf):
            raise ValueError(f"lb must be finite or -inf, got {lb_}")
    if ub is not None:
        ub_ = as_array("ub", ub, (m,), finite=False)
        if np.any(np.isnan(ub_)) or np.any(ub_ == -np.inf):
            raise ValueError(f"ub must be finite or +inf, got {ub_}")
    if lb_ is not None and ub_ is not None and np.any(lb_ > ub_):
        i = int(np.argmax(lb_ > ub_))
        raise ValueError(f"lb must be <= ub, got lb[{i}]={lb_[i]} > ub[{i}]={ub_[i]}")
    scale = max(float(np.max(np.abs(P_))), np.finfo(float).tiny)
    if np.max(np.abs(P_ - P_.T)) > 1e-6 * scale:
        raise ValueError(f"P must be symmetric, got {P_}")
    eig = np.linalg.eigvalsh(0.5 * (P_ + P_.T))
    if eig[0] <= 1e-12 * max(abs(eig[-1]), np.finfo(float).tiny):
        raise ValueError(
            f"P must be positive definite, got smallest eigenvalue {eig[0]:.3g} of P={P_}"
        )
