"""qpax backend: primal-dual interior point (any number of variables).

The box is passed as inequality rows (infinite bounds are dropped by qpax). qpax's ``converged``
flag is ignored: the status comes from the measured constraint violation
(:mod:`cbfkit_mj.qp.iterative`), ``SOLVED`` when it is at most
``10 * solver_tol * (1 + row scale)``.
"""

from __future__ import annotations

import functools

import jax.numpy as jnp
import qpax
from jax import Array

from cbfkit_mj.qp.iterative import finish
from cbfkit_mj.qp.status import QPStatus


def _default_tol(dtype) -> float:
    return 1e-5 if dtype == jnp.float32 else 1e-9


def _raw(P, q, G, h, lb, ub, *, solver_tol: float, max_iter: int) -> tuple[Array, Array]:
    m = P.shape[0]
    dtype = P.dtype
    rows, rhs = [G], [h]
    if ub is not None:
        rows.append(jnp.eye(m, dtype=dtype))
        rhs.append(ub)
    if lb is not None:
        rows.append(-jnp.eye(m, dtype=dtype))
        rhs.append(-lb)
    A_ineq = jnp.concatenate(rows, 0)
    b_ineq = jnp.concatenate(rhs, 0)
    if A_ineq.shape[0] == 0:
        return jnp.linalg.solve(0.5 * (P + P.T), -q), jnp.zeros((), jnp.int32)
    A_eq = jnp.zeros((0, m), dtype)
    b_eq = jnp.zeros((0,), dtype)
    x, _s, _z, _y, _converged, iters = qpax.solve_qp(
        P, q, A_eq, b_eq, A_ineq, b_ineq, solver_tol=solver_tol, max_iter=max_iter)
    return x, iters


def solve_qpax(P: Array, q: Array, G: Array, h: Array, lb: Array | None = None,
               ub: Array | None = None, *, solver_tol: float | None = None,
               max_iter: int = 50) -> tuple[Array, QPStatus]:
    """Solve the QP with qpax (shapes as :func:`cbfkit_mj.qp.solve_qp`).

    ``solver_tol``: KKT residual tolerance (default ``1e-5`` float32, ``1e-9`` float64);
    ``max_iter``: interior-point iteration cap. Returns ``(u (m,), QPStatus)``.
    """
    tol = _default_tol(P.dtype) if solver_tol is None else float(solver_tol)
    raw = functools.partial(_raw, solver_tol=tol, max_iter=max_iter)
    u, iters = raw(P, q, G, h, lb, ub)
    return finish(raw, u, iters, P, q, G, h, lb, ub, rel_tol=10 * tol)
