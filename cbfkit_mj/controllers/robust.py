"""Robust CBF-QP for bounded disturbances (the paper's "ODE with bounded disturbance" class).

Model: ``xdot = f(x) + g(x) u + M(x) w`` with ``M: (n, q)`` and an unknown, measurable
``w(t)`` in the hypercube ``|w_i| <= w_max_i``. Along solutions

    dh/dt = L_f h + dh/dt|_x + L_g h u + (dh/dx M) w
          >= L_f h + dh/dt|_x + L_g h u - |dh/dx M| w_max          (worst case, elementwise |.|)

since ``min_{|w_i| <= w_max_i} c'w = -sum_i |c_i| w_max_i``. The robust CBF row is therefore the
nominal one tightened by ``|L_M h| w_max``::

    L_f h + dh/dt + L_g h u - |L_M h| w_max >= -alpha(h),

and whenever the QP is feasible ``dh/dt >= -alpha(h)`` holds for *every* admissible ``w``, so
``{h >= 0}`` stays forward invariant (comparison lemma). CLF rows are tightened the same way
(``+ |L_M V| w_max``) when ``robust_clf=True``, so the CLF decrease holds for the worst ``w``.

Rectified barriers: the guarantee is for the rectified ``b`` the controller enforces. It carries
over to the original ``h`` when the disturbance does not enter the lower cascade levels
(``L_M nu_i = 0`` for ``i < r - 1``, e.g. a disturbance on the accelerations of a dynamic unicycle
with a position barrier, "matched" to the input), since the cascade argument only uses
``nu_{i-1}' = nu_i - alpha_i(nu_{i-1})`` for ``i < r``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from cbfkit_mj import _validate
from cbfkit_mj.certificates.package import CertificateCollection
from cbfkit_mj.controllers.cbf_clf_qp import CertificateRows, build_qp_controller

Array = jax.Array


def _disturbance_matrix(M: Any) -> tuple[Callable[[Array], Array], int]:
    if callable(M):
        return M, -1
    mm = _validate.as_array("M", M, shape=(None, None))
    mj = jnp.asarray(mm)
    return (lambda x: mj.astype(x.dtype)), mm.shape[1]


def worst_case_margin(grad: Array, m_mat: Array, w_max: Array) -> Array:
    """``|grad M| w_max`` for ``grad (k, n)``, ``M (n, q)``, ``w_max (q,)`` -> ``(k,)``."""
    return jnp.abs(grad @ m_mat) @ w_max


def robust_cbf_qp_controller(
    control_limits: Any,
    nominal_input: Callable,
    dynamics_func: Callable,
    barriers: CertificateCollection | None,
    M: Any,
    w_max: Any,
    lyapunovs: CertificateCollection | None = None,
    p_mat: Any = None,
    relaxable_clf: bool = True,
    slack_penalty: float = 1e3,
    solver: str = "auto",
    robust_clf: bool = True,
) -> Callable[[Array, Array], tuple[Array, dict[str, Array]]]:
    """CBF(-CLF)-QP robust to ``M w``, ``|w_i| <= w_max_i`` (see the module docstring).

    ``M``: ``(n, q)`` array or callable ``x -> (n, q)``; ``w_max``: ``(q,)`` or a scalar, ``>= 0``.
    Other arguments as :func:`~cbfkit_mj.controllers.vanilla_cbf_clf_qp_controller`. ``data``
    also holds ``margin (k,)``, the tightening ``|L_M h| w_max`` of each barrier row.
    """
    m_fn, q = _disturbance_matrix(M)
    w = _validate.as_array("w_max", w_max)
    if w.ndim == 0:
        if q < 0:
            raise ValueError("w_max must be a (q,) array when M is a callable, got a scalar")
        w = np.full((q,), float(w))
    if w.ndim != 1 or (q >= 0 and w.shape != (q,)):
        raise ValueError(f"w_max must have shape ({q if q >= 0 else 'q'},), got shape {w.shape}")
    if np.any(w < 0):
        raise ValueError(f"w_max must be >= 0, got {w.tolist()}")
    wj = jnp.asarray(w)
    rob_v = bool(robust_clf)

    def tighten(
        t: Array, x: Array, f: Array, g: Array, br: CertificateRows, lr: CertificateRows
    ) -> tuple[Array, Array, dict[str, Array]]:
        mm = jnp.asarray(m_fn(x), x.dtype)
        if mm.shape != (x.shape[0], w.shape[0]):
            raise ValueError(f"M must have shape ({x.shape[0]}, {w.shape[0]}), got {mm.shape}")
        ww = wj.astype(x.dtype)
        b_margin = worst_case_margin(br.grad, mm, ww)
        l_margin = worst_case_margin(lr.grad, mm, ww) if rob_v else jnp.zeros_like(lr.value)
        return -b_margin, -l_margin, {"margin": b_margin}

    return build_qp_controller(
        control_limits,
        nominal_input,
        dynamics_func,
        barriers,
        lyapunovs,
        p_mat,
        relaxable_clf,
        slack_penalty,
        solver,
        tighten=tighten,
    )


__all__ = ["robust_cbf_qp_controller", "worst_case_margin"]
