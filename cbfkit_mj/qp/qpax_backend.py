"""qpax backend: primal-dual interior point (any number of variables).

The box is passed as inequality rows (infinite bounds are dropped by qpax). qpax's ``converged``
flag is ignored: in float32 it floors the slacks and multipliers at ``sqrt(eps)``, so its KKT
residual never reaches the tolerance once a row is active and every solve runs ``max_iter``
iterations. The status comes from the measured constraint violation
(:mod:`cbfkit_mj.qp.iterative`), ``SOLVED`` when it is at most ``10 * solver_tol * (1 + row
scale)`` *and* the duality gap ``s'z`` of the returned iterate is at most
``GAP_TOL * (1 + |cost|)`` (the gap bounds the iterate's excess cost; a feasible iterate short
of the optimum, e.g. on rows scaled 100 times the box, is ``INACCURATE``).
"""

from __future__ import annotations

import functools

import jax.numpy as jnp
import qpax
from jax import Array

from cbfkit_mj.qp.iterative import finish
from cbfkit_mj.qp.status import QPStatus

GAP_TOL = 1e-3  # relative duality gap below which a feasible iterate counts as the optimum


def _default_tol(dtype) -> float:
    return 1e-5 if dtype == jnp.float32 else 1e-9


def _rows(P, G, h, lb, ub):
    m = P.shape[0]
    dtype = P.dtype
    rows, rhs = [G], [h]
    if ub is not None:
        rows.append(jnp.eye(m, dtype=dtype))
        rhs.append(ub)
    if lb is not None:
        rows.append(-jnp.eye(m, dtype=dtype))
        rhs.append(-lb)
    return jnp.concatenate(rows, 0), jnp.concatenate(rhs, 0)


def _run(P, q, G, h, lb, ub, *, solver_tol: float, max_iter: int):
    """``(x, iterations, optimal)``; ``optimal``: relative duality gap at most ``GAP_TOL``."""
    m = P.shape[0]
    dtype = P.dtype
    A_ineq, b_ineq = _rows(P, G, h, lb, ub)
    if A_ineq.shape[0] == 0:
        return jnp.linalg.solve(0.5 * (P + P.T), -q), jnp.zeros((), jnp.int32), jnp.bool_(True)
    A_eq = jnp.zeros((0, m), dtype)
    b_eq = jnp.zeros((0,), dtype)
    x, s, z, _y, _converged, iters = qpax.solve_qp(
        P, q, A_eq, b_eq, A_ineq, b_ineq, solver_tol=solver_tol, max_iter=max_iter
    )
    # qpax drops rows with infinite bounds; their slacks are infinite and multipliers 0
    gap = jnp.sum(jnp.where(jnp.isfinite(s), s * z, 0.0))
    cost = 0.5 * x @ (P @ x) + q @ x
    return x, iters, gap <= GAP_TOL * (1.0 + jnp.abs(cost))


def _raw(P, q, G, h, lb, ub, *, solver_tol: float, max_iter: int) -> tuple[Array, Array]:
    x, iters, _ = _run(P, q, G, h, lb, ub, solver_tol=solver_tol, max_iter=max_iter)
    return x, iters


def solve_qpax(
    P: Array,
    q: Array,
    G: Array,
    h: Array,
    lb: Array | None = None,
    ub: Array | None = None,
    *,
    solver_tol: float | None = None,
    max_iter: int = 100,
) -> tuple[Array, QPStatus]:
    """Solve the QP with qpax (shapes as :func:`cbfkit_mj.qp.solve_qp`).

    ``solver_tol``: KKT residual tolerance (default ``1e-5`` float32, ``1e-9`` float64);
    ``max_iter``: interior-point iteration cap (in float32 every solve runs to it, see the module
    docstring). Returns ``(u (m,), QPStatus)``.
    """
    tol = _default_tol(P.dtype) if solver_tol is None else float(solver_tol)
    raw = functools.partial(_raw, solver_tol=tol, max_iter=max_iter)
    u, iters, optimal = _run(P, q, G, h, lb, ub, solver_tol=tol, max_iter=max_iter)
    return finish(raw, u, iters, P, q, G, h, lb, ub, rel_tol=10 * tol, optimal=optimal)
