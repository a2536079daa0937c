"""jaxopt OSQP backend (ADMM; the solver of the CBFkit paper). Needs the ``osqp`` extra.

``jaxopt.OSQP`` with its defaults (``tol=1e-3``, ``maxiter=4000``) unless given; the box is
stacked under ``G`` as rows. Under ``jit`` OSQP detects no infeasibility and its status is not
trusted: the status comes from the measured constraint violation
(:mod:`cbfkit_mj.qp.iterative`), ``SOLVED`` when it is at most ``tol * (1 + row scale)`` and
OSQP stopped before ``maxiter`` (it stops when its primal and dual residuals meet ``tol``; a
feasible iterate at the cap is ``INACCURATE``). ``SOLVED`` means accurate to OSQP's own
tolerance, about ``1e-3`` at the defaults, not to rounding.
"""

from __future__ import annotations

import functools
import importlib

import jax.numpy as jnp
from jax import Array

from cbfkit_mj.qp.iterative import finish
from cbfkit_mj.qp.status import QPStatus


def _jaxopt():
    try:
        return importlib.import_module("jaxopt")
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError("backend 'osqp' needs jaxopt: pip install 'cbfkit-mj[osqp]'") from exc


def _raw(P, q, G, h, lb, ub, *, tol: float, maxiter: int) -> tuple[Array, Array]:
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
    Ps = 0.5 * (P + P.T)
    if A_ineq.shape[0] == 0:
        return jnp.linalg.solve(Ps, -q), jnp.zeros((), jnp.int32)
    solver = _jaxopt().OSQP(tol=tol, maxiter=maxiter)
    sol = solver.run(params_obj=(Ps, q), params_ineq=(A_ineq, b_ineq))
    return sol.params.primal, sol.state.iter_num


def solve_osqp(
    P: Array,
    q: Array,
    G: Array,
    h: Array,
    lb: Array | None = None,
    ub: Array | None = None,
    *,
    tol: float = 1e-3,
    maxiter: int = 4000,
) -> tuple[Array, QPStatus]:
    """Solve the QP with jaxopt's OSQP (shapes as :func:`cbfkit_mj.qp.solve_qp`).

    ``tol``: OSQP's absolute stopping tolerance; ``maxiter``: ADMM iteration cap.
    Returns ``(u (m,), QPStatus)``.
    """
    _jaxopt()
    raw = functools.partial(_raw, tol=tol, maxiter=maxiter)
    u, iters = raw(P, q, G, h, lb, ub)
    # OSQP stops when its primal and dual residuals meet tol; at the cap they did not
    return finish(raw, u, iters, P, q, G, h, lb, ub, rel_tol=tol, optimal=iters < maxiter)
