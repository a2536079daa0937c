"""Closed forms of the exact QP solver (:mod:`cbfkit_mj.qp.exact`): the row table of a problem
and the least-cost point on the flat of every set of active rows, with its multipliers.

Arrays have the candidate axis first and any batch axes *last*; every formula is written out
elementwise, one array per coordinate (see :mod:`cbfkit_mj.qp.exact`'s "Layout").
"""

from __future__ import annotations

import functools
from typing import Any, NamedTuple

import jax.numpy as jnp
import numpy as np
from jax import Array

from cbfkit_mj.qp._tuple_algebra import _all, _cross, _dot, _inverse, _matvec, _sum

TOL_DUAL = 64.0  # dual feasibility tolerance, in units of eps * gradient scale
TOL_SINGULAR = 4.0  # a system is singular when |det| <= TOL_SINGULAR * eps * Hadamard bound


class _Problem(NamedTuple):
    P: tuple  # (m, m) symmetric part, nested tuples of (*batch) arrays
    q: tuple  # m arrays
    Pinv: tuple  # (m, m), symmetrised
    u0: tuple  # m arrays: the unconstrained minimiser
    a: tuple  # m arrays (R, *batch): column j of the row table
    b: Array  # (R, *batch) right-hand sides, +inf on missing bounds
    norm: Array  # (R, *batch) Euclidean norms of the rows


def _problem(P, q, G, h, lb, ub, lay: Any) -> _Problem:
    """Row table from ``P (m, m, *batch)``, ``q (m, *batch)``, ``G (k, m, *batch)``, ..."""
    m = P.shape[0]
    dtype = P.dtype
    bs = P.shape[2:]
    Ps = tuple(tuple(0.5 * (P[i, j] + P[j, i]) for j in range(m)) for i in range(m))
    Pi = _inverse(Ps)
    Pinv = tuple(tuple(0.5 * (Pi[i][j] + Pi[j][i]) for j in range(m)) for i in range(m))
    qv = tuple(q[j] for j in range(m))
    u0 = tuple(-x for x in _matvec(Pinv, qv))
    i, j = lay.pairs[:, 0], lay.pairs[:, 1]
    cols = []
    for c in range(m):
        box = np.array(
            [s if cc == c else 0.0 for cc, s in zip(lay.box_coord, lay.box_sign, strict=True)]
        )
        box = jnp.broadcast_to(
            jnp.asarray(box, dtype).reshape((-1,) + (1,) * len(bs)), (len(box), *bs)
        )
        cols.append(jnp.concatenate([G[:, c], box, G[i, c] - G[j, c]], axis=0))
    rhs = [h] + ([ub] if ub is not None else []) + ([-lb] if lb is not None else [])
    b = jnp.concatenate([*rhs, h[i] - h[j]], axis=0)
    norm = jnp.sqrt(_sum([x * x for x in cols]))
    return _Problem(Ps, qv, Pinv, u0, tuple(cols), b, norm)


def _points(pr: _Problem, idx: np.ndarray, eps: float):
    """Least-cost point on the flat ``a_r'u = b_r (r in S)`` for every set ``S`` in
    ``idx (C, s)``: ``u`` (m arrays (C, *batch)), ``nu`` (s arrays, ``P u + q + A_S' nu = 0``),
    ``ok`` (the system is regular, its right-hand sides finite) and the row norms."""
    m = len(pr.q)
    s = idx.shape[1]
    rows = [tuple(col[idx[:, p]] for col in pr.a) for p in range(s)]
    b_raw = [pr.b[idx[:, p]] for p in range(s)]
    norms = [pr.norm[idx[:, p]] for p in range(s)]
    ok = _all([jnp.isfinite(x) for x in b_raw])
    bs = [jnp.where(jnp.isfinite(x), x, 0.0) for x in b_raw]
    if s == m == 1:  # a vertex u = b / a: exact to one rounding (b = 0 gives u = 0)
        a, b = rows[0][0], bs[0]
        ok = ok & (jnp.abs(a) > 0)
        a = jnp.where(ok, a, 1.0)
        u = (b / a,)
        nus = (-(pr.P[0][0] * u[0] + pr.q[0]) / a,)
    elif s == 1:
        a, b = rows[0], bs[0]
        w = _matvec(pr.Pinv, a)
        S = _dot(a, w)
        ok = ok & (S > 0)
        S = jnp.where(ok, S, 1.0)
        nu = (_dot(a, pr.u0) - b) / S
        u = tuple(pr.u0[j] - w[j] * nu for j in range(m))
        # one step of iterative refinement of the KKT system [P a; a' 0] (u, nu) = (-q, b):
        # u0 - w nu cancels where u0 is large, leaving an error of eps |u0| along the row; the
        # residuals, computed at the small u, bring it down to the conditioning of the problem
        rs = tuple(x + y + aj * nu for x, y, aj in zip(_matvec(pr.P, u), pr.q, a, strict=True))
        y = _matvec(pr.Pinv, rs)
        dnu = (_dot(a, u) - b - _dot(a, y)) / S
        u = tuple(u[j] - y[j] - w[j] * dnu for j in range(m))
        nus = (nu + dnu,)
    elif s == m == 2:
        (a1x, a1y), (a2x, a2y) = rows
        b1, b2 = bs
        det = a1x * a2y - a1y * a2x
        ok = ok & (jnp.abs(det) > TOL_SINGULAR * eps * norms[0] * norms[1])
        det = jnp.where(ok, det, 1.0)
        u = ((a2y * b1 - a1y * b2) / det, (a1x * b2 - a2x * b1) / det)
        g = tuple(x + y for x, y in zip(_matvec(pr.P, u), pr.q, strict=True))
        nus = (-(a2y * g[0] - a2x * g[1]) / det, -(a1x * g[1] - a1y * g[0]) / det)
    elif s == m == 3:
        c = (_cross(rows[1], rows[2]), _cross(rows[2], rows[0]), _cross(rows[0], rows[1]))
        det = _dot(rows[0], c[0])
        ok = ok & (jnp.abs(det) > TOL_SINGULAR * eps * norms[0] * norms[1] * norms[2])
        det = jnp.where(ok, det, 1.0)
        u = tuple((c[0][j] * bs[0] + c[1][j] * bs[1] + c[2][j] * bs[2]) / det for j in range(3))
        g = tuple(x + y for x, y in zip(_matvec(pr.P, u), pr.q, strict=True))
        nus = tuple(-_dot(ci, g) / det for ci in c)
    else:  # s == 2, m == 3: a line
        a1, a2 = rows
        b1, b2 = bs
        d = _cross(a1, a2)
        dd = _dot(d, d)
        ok = ok & (dd > (TOL_SINGULAR * eps * norms[0] * norms[1]) ** 2)
        dd = jnp.where(ok, dd, 1.0)
        e1, e2 = _cross(a2, d), _cross(d, a1)  # dual basis times |d|^2
        p0 = tuple((b1 * e1[j] + b2 * e2[j]) / dd for j in range(3))
        g0 = tuple(x + y for x, y in zip(_matvec(pr.P, p0), pr.q, strict=True))
        dPd = _dot(d, _matvec(pr.P, d))
        step = -_dot(d, g0) / jnp.where(ok, dPd, 1.0)
        u = tuple(p0[j] + step * d[j] for j in range(3))
        g = tuple(x + y for x, y in zip(_matvec(pr.P, u), pr.q, strict=True))
        nus = (-_dot(g, e1) / dd, -_dot(g, e2) / dd)
    ok = ok & _all([jnp.isfinite(x) for x in (*u, *nus)])
    u = tuple(jnp.where(ok, x, 0.0) for x in u)
    nus = tuple(jnp.where(ok, x, 0.0) for x in nus)
    return u, nus, ok, norms


def _dual_ok(pr: _Problem, u, nus, norms, eps: float) -> Array:
    au = [jnp.abs(x) for x in u]
    g_scale = functools.reduce(
        jnp.maximum,
        [
            _dot([jnp.abs(p) for p in row], au) + jnp.abs(qi)
            for row, qi in zip(pr.P, pr.q, strict=True)
        ],
    )
    tol = -TOL_DUAL * eps * g_scale
    return _all([nu * n >= tol for nu, n in zip(nus, norms, strict=True)])


# --------------------------------------------------------------------------- the solve
