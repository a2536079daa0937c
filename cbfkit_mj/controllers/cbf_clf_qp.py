"""CBF-CLF quadratic-program controllers (the paper's "vanilla" CBF-CLF-QP).

For control-affine dynamics ``xdot = f(x) + g(x) u`` (``x: (n,)``, ``u: (m,)``), barriers
``h_k(t, x)`` (safe set ``h_k >= 0``) and Lyapunov functions ``V_j(t, x)``, the controller solves
at each call::

    min_{u, delta}  1/2 (u - u0)' P (u - u0) + 1/2 p_delta delta^2
    s.t.  L_f h_k + dh_k/dt + L_g h_k u >= -alpha_k(h_k)           every barrier k
          L_f V_j + dV_j/dt + L_g V_j u <= -gamma_j(V_j) + delta   every Lyapunov function j
          |u_i| <= limit_i,   delta >= 0

where ``u0 = nominal_input(t, x)``, ``L_f h = dh/dx f``, ``L_g h = dh/dx g`` (autodiff, from the
:class:`~cbfkit_mj.certificates.CertificateCollection`) and ``alpha_k``, ``gamma_j`` are the
collections' conditions. The slack ``delta`` exists only when Lyapunov functions are given and
``relaxable_clf=True`` (one slack shared by all CLFs): the decision vector is then ``[u, delta]``.
Without CLFs it is the paper's CBF-QP ``min 1/2 (u-u0)'P(u-u0)`` s.t. the barrier rows and the box.

The QP goes to :func:`cbfkit_mj.qp.solve_qp` as ``min 1/2 z'Hz + c'z, A z <= b, lb <= z <= ub``
with ``H = blkdiag(P, p_delta)``, ``c = -[P u0, 0]``, barrier rows ``[-L_g h, 0] z <= L_f h +
dh/dt + alpha(h)`` and CLF rows ``[L_g V, -1] z <= -L_f V - dV/dt - gamma(V)``. ``solver="auto"``
uses the exact active-set enumeration when ``z`` has at most 3 entries and qpax otherwise. An
infeasible QP returns the solver's fallback (the box-feasible ``z`` with the least worst
violation) and ``status = INFEASIBLE``; a non-finite state or nominal input returns the clipped
nominal (zero where not finite) and ``status = INVALID_INPUT``: the controller never returns NaN.

``controller(t, x) -> (u (m,), data)`` with ``data`` keys (same shapes at every call):
``u_nom (m,)``, ``h (k,)`` barrier values, ``v (l,)`` Lyapunov values (``(0,)`` if none),
``status ()`` int32, ``slack ()`` (0 without CLFs), ``iterations ()`` int32, ``residual ()``
(largest violation of the QP's constraints by the returned ``z``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from cbfkit_mj import _validate
from cbfkit_mj.certificates.package import (
    CertificateCollection,
    empty_collection,
    num_certificates,
)
from cbfkit_mj.qp import INFEASIBLE, INVALID_INPUT, solve_qp

Array = jax.Array
SOLVERS = ("auto", "exact", "qpax", "osqp")
EXACT_MAX_VARIABLES = 3


class CertificateRows(NamedTuple):
    """Certificate values and Lie derivatives at one ``(t, x)``; ``k`` certificates.

    ``value (k,)``, ``grad (k, n)`` ``dh/dx``, ``lf (k,)`` ``L_f h + dh/dt``, ``lg (k, m)``
    ``L_g h``, ``cond (k,)`` the condition value ``alpha(h)``.
    """

    value: Array
    grad: Array
    lf: Array
    lg: Array
    cond: Array


def evaluate_certificates(
    collection: CertificateCollection, t: Array, x: Array, f: Array, g: Array
) -> CertificateRows:
    """Evaluate every certificate of ``collection`` at ``(t, x)`` with drift ``f (n,)`` and input
    matrix ``g (n, m)``; returns :class:`CertificateRows` (empty ``(0, ...)`` arrays if none)."""
    n, m = g.shape
    k = num_certificates(collection)
    if k == 0:
        z = jnp.zeros((0,), x.dtype)
        return CertificateRows(z, jnp.zeros((0, n), x.dtype), z, jnp.zeros((0, m), x.dtype), z)
    vals, grads, parts, conds = [], [], [], []
    for fn, jac, part, cond in zip(
        collection.functions,
        collection.jacobians,
        collection.partials,
        collection.conditions,
        strict=True,
    ):
        v = jnp.asarray(fn(t, x), x.dtype)
        vals.append(v)
        grads.append(jnp.asarray(jac(t, x), x.dtype).reshape(n))
        parts.append(jnp.asarray(part(t, x), x.dtype))
        conds.append(jnp.asarray(cond(v), x.dtype))
    value = jnp.stack(vals)
    grad = jnp.stack(grads)
    return CertificateRows(value, grad, grad @ f + jnp.stack(parts), grad @ g, jnp.stack(conds))


def _check_limits(control_limits: Any) -> np.ndarray:
    lim = _validate.as_array("control_limits", control_limits, shape=(None,), finite=False)
    if lim.size < 1:
        raise ValueError("control_limits must hold one limit per input, got an empty array")
    if np.any(np.isnan(lim)) or np.any(lim <= 0):
        raise ValueError(
            f"control_limits must be > 0 (|u_i| <= limit_i; inf for none), got {lim.tolist()}"
        )
    return lim


def _check_p_mat(p_mat: Any, m: int) -> np.ndarray:
    if p_mat is None:
        return np.eye(m)
    p = _validate.as_array("p_mat", p_mat, shape=(m, m))
    if not np.allclose(p, p.T, rtol=1e-6, atol=1e-9):
        raise ValueError(f"p_mat must be symmetric, got {p.tolist()}")
    eig = np.linalg.eigvalsh(p)
    if eig[0] <= 1e-12 * max(1.0, abs(eig[-1])):
        raise ValueError(f"p_mat must be positive definite, got eigenvalues {eig.tolist()}")
    return p


def _check_collection(name: str, c: Any) -> CertificateCollection:
    if c is None:
        return empty_collection()
    if not isinstance(c, CertificateCollection):
        raise ValueError(
            f"{name} must be a CertificateCollection (use concatenate_certificates), got "
            f"{type(c).__name__}"
        )
    return c


def _pick_solver(solver: str, dim: int) -> str:
    solver = _validate.one_of("solver", solver, SOLVERS)
    if solver == "auto":
        return "exact" if dim <= EXACT_MAX_VARIABLES else "qpax"
    if solver == "exact" and dim > EXACT_MAX_VARIABLES:
        raise ValueError(
            f"solver 'exact' handles at most {EXACT_MAX_VARIABLES} decision variables, the QP has "
            f"{dim} (inputs plus the CLF slack); use solver='auto' or 'qpax'"
        )
    return solver


def _nominal(nominal_input: Callable, t: Array, x: Array, m: int) -> Array:
    out = nominal_input(t, x)
    u0 = out[0] if isinstance(out, tuple) else out
    u0 = jnp.asarray(u0, x.dtype)
    if u0.shape != (m,):
        raise ValueError(f"nominal_input must return u of shape ({m},), got shape {u0.shape}")
    return u0


def _dynamics(dynamics_func: Callable, x: Array, m: int) -> tuple[Array, Array]:
    out = dynamics_func(x)
    f, g = jnp.asarray(out[0], x.dtype), jnp.asarray(out[1], x.dtype)
    n = x.shape[0]
    if f.shape != (n,) or g.shape != (n, m):
        raise ValueError(
            f"dynamics_func must return f ({n},) and g ({n}, {m}) for x ({n},) and "
            f"{m} control limits, got f {f.shape} and g {g.shape}"
        )
    return f, g


# A tightening hook maps (t, x, f, g, barrier_rows, lyapunov_rows) to
# (barrier_rhs_shift (k,), lyapunov_rhs_shift (l,), extra_data dict): the barrier rows become
# -L_g h u <= L_f h + dh/dt + alpha(h) + barrier_rhs_shift, the CLF rows
# L_g V u - delta <= -L_f V - dV/dt - gamma(V) + lyapunov_rhs_shift.
Tighten = Callable[..., tuple[Array, Array, dict[str, Array]]]


def build_qp_controller(
    control_limits: Any,
    nominal_input: Callable,
    dynamics_func: Callable,
    barriers: CertificateCollection | None,
    lyapunovs: CertificateCollection | None = None,
    p_mat: Any = None,
    relaxable_clf: bool = True,
    slack_penalty: float = 1e3,
    solver: str = "auto",
    tighten: Tighten | None = None,
) -> Callable[[Array, Array], tuple[Array, dict[str, Array]]]:
    """The CBF-CLF-QP of the module docstring with an optional row-tightening hook (used by the
    robust and risk-aware variants). Arguments are those of :func:`vanilla_cbf_clf_qp_controller`.
    """
    lim = _check_limits(control_limits)
    m = lim.size
    p = _check_p_mat(p_mat, m)
    if not callable(nominal_input):
        raise ValueError(
            f"nominal_input must be callable (t, x) -> (u, data), got {nominal_input!r}"
        )
    if not callable(dynamics_func):
        raise ValueError(f"dynamics_func must be callable x -> (f, g), got {dynamics_func!r}")
    bars = _check_collection("barriers", barriers)
    lyas = _check_collection("lyapunovs", lyapunovs)
    n_l = num_certificates(lyas)
    use_slack = bool(relaxable_clf) and n_l > 0
    pen = _validate.positive("slack_penalty", slack_penalty)
    dim = m + int(use_slack)
    backend = _pick_solver(solver, dim)

    h_cost_np = np.zeros((dim, dim))
    h_cost_np[:m, :m] = p
    if use_slack:
        h_cost_np[m, m] = pen
    lb_np = np.concatenate([-lim, [0.0] if use_slack else []])
    ub_np = np.concatenate([lim, [np.inf] if use_slack else []])

    def controller(t: Any, x: Array) -> tuple[Array, dict[str, Array]]:
        x = jnp.asarray(x)
        if not jnp.issubdtype(x.dtype, jnp.floating):
            x = x.astype(jnp.result_type(float))
        dtype = x.dtype
        t = jnp.asarray(t, dtype)
        u0 = _nominal(nominal_input, t, x, m)
        f, g = _dynamics(dynamics_func, x, m)
        br = evaluate_certificates(bars, t, x, f, g)
        lr = evaluate_certificates(lyas, t, x, f, g)
        if tighten is not None:
            b_shift, l_shift, extra = tighten(t, x, f, g, br, lr)
        else:
            b_shift, l_shift, extra = jnp.zeros_like(br.value), jnp.zeros_like(lr.value), {}

        pm = jnp.asarray(p, dtype)
        hc = jnp.asarray(h_cost_np, dtype)
        qc = jnp.concatenate([-(pm @ u0), jnp.zeros((dim - m,), dtype)])
        g_bar = -br.lg
        h_bar = br.lf + br.cond + b_shift
        g_lya = lr.lg
        h_lya = -lr.lf - lr.cond + l_shift
        if use_slack:
            g_bar = jnp.concatenate([g_bar, jnp.zeros((g_bar.shape[0], 1), dtype)], axis=1)
            g_lya = jnp.concatenate([g_lya, -jnp.ones((g_lya.shape[0], 1), dtype)], axis=1)
        a_mat = jnp.concatenate([g_bar, g_lya], axis=0)
        b_vec = jnp.concatenate([h_bar, h_lya], axis=0)
        lb = jnp.asarray(lb_np, dtype)
        ub = jnp.asarray(ub_np, dtype)
        z, st = solve_qp(hc, qc, a_mat, b_vec, lb, ub, backend=backend)
        # never return NaN: non-finite data (state, nominal, rows) or an unusable solve falls
        # back to the clipped nominal (zero where that is not finite), flagged INVALID_INPUT
        invalid = ~(
            jnp.all(jnp.isfinite(x))
            & jnp.all(jnp.isfinite(u0))
            & jnp.all(jnp.isfinite(a_mat))
            & jnp.all(jnp.isfinite(b_vec))
        )
        bad = invalid | ~jnp.all(jnp.isfinite(z))
        u_safe = jnp.where(jnp.isfinite(u0), jnp.clip(u0, lb[:m], ub[:m]), 0.0)
        u = jnp.where(bad, u_safe, z[:m])
        slack = z[m] if use_slack else jnp.zeros((), dtype)
        slack = jnp.where(bad, jnp.zeros((), dtype), slack)
        status = jnp.where(
            invalid, jnp.int32(INVALID_INPUT), jnp.where(bad, jnp.int32(INFEASIBLE), st.status)
        ).astype(jnp.int32)
        data = {
            "u_nom": u0,
            "h": br.value,
            "v": lr.value,
            "status": status,
            "slack": slack,
            "iterations": jnp.asarray(st.iterations, jnp.int32),
            "residual": jnp.asarray(st.residual, dtype),
        }
        data.update(extra)
        return u, dict(sorted(data.items()))  # a fixed, sorted key order (pytree order)

    return controller


def vanilla_cbf_clf_qp_controller(
    control_limits: Any,
    nominal_input: Callable,
    dynamics_func: Callable,
    barriers: CertificateCollection | None = None,
    lyapunovs: CertificateCollection | None = None,
    p_mat: Any = None,
    relaxable_clf: bool = True,
    slack_penalty: float = 1e3,
    solver: str = "auto",
) -> Callable[[Array, Array], tuple[Array, dict[str, Array]]]:
    """The paper's CBF-CLF-QP controller (see the module docstring for the QP).

    Args:
        control_limits: ``(m,)`` symmetric box ``|u_i| <= limit_i`` (> 0, ``inf`` allowed).
        nominal_input: ``(t, x) -> (u0 (m,), data)`` (or just ``u0``).
        dynamics_func: ``x -> (f (n,), g (n, m))``.
        barriers: a :class:`~cbfkit_mj.certificates.CertificateCollection` of relative-degree-one
            barriers (rectify higher degrees first) or ``None``.
        lyapunovs: a collection of CLFs (conditions give ``gamma(V)``) or ``None``.
        p_mat: ``(m, m)`` symmetric positive definite cost weight (default identity).
        relaxable_clf: relax the CLF rows with one slack ``delta >= 0``, cost ``p_delta delta^2/2``.
        slack_penalty: ``p_delta > 0``.
        solver: ``"auto"`` (exact for <= 3 decision variables, else qpax), ``"exact"``, ``"qpax"``,
            ``"osqp"`` (jaxopt extra).

    Returns ``controller(t, x) -> (u (m,), data)``; pure, ``jit``/``vmap``-able.
    """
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
    )


__all__ = [
    "vanilla_cbf_clf_qp_controller",
    "build_qp_controller",
    "evaluate_certificates",
    "CertificateRows",
    "SOLVERS",
]
