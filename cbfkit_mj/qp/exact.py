"""Exact QP solver for ``m <= 3`` decision variables by branch-free active-set enumeration.

Problem: ``min 1/2 u'Pu + q'u  s.t.  G u <= h,  lb <= u <= ub`` with ``P`` positive definite.

Method. The box is appended to ``G`` as rows ``e_i' u <= ub_i`` and ``-e_i' u <= -lb_i``, giving
``N = k + 2m`` rows ``A u <= b``. Because ``P`` is positive definite the minimiser ``u*`` is unique
and satisfies the KKT conditions with multipliers supported on a *linearly independent* subset
``S`` of the active rows (a vertex of the set of multipliers), ``|S| <= m``; ``u*`` is then the
unique minimiser of the cost subject to ``A_S u = b_S``. Every subset of ``0..m`` rows (fixed at
trace time; sets holding both bounds of one coordinate are skipped) is solved in closed form:

- ``|S| = 0``: ``u = u0 = -P^{-1} q``;
- ``|S| = 1``: ``u = u0 - P^{-1}a (a'u0 - b) / (a'P^{-1}a)``, multiplier
  ``nu = (a'u0 - b) / (a'P^{-1}a)``, plus one step of iterative refinement;
- ``|S| = 2, m = 3``: the line ``A_S u = b_S`` has direction ``d = a1 x a2``; ``u`` is its
  point of least cost, multipliers by the dual basis ``(a2 x d, d x a1) / |d|^2``;
- ``|S| = m``: the vertex ``u = A_S^{-1} b_S`` (adjugate), ``nu = -A_S^{-T}(P u + q)``.

A subset whose system is singular (duplicate, parallel or zero rows, an infinite bound) is marked
invalid by a guard relative to the rows' scale (``|det| <= 4 eps`` times the product of the row
norms), never divided by zero. Each candidate is checked for primal feasibility
``a_i'u - b_i <= 32 eps (|a_i|(|u| + |u0|) + |b_i|)`` (``eps`` of the dtype) and dual feasibility
``nu_j |a_j| >= -64 eps (|P||u| + |q|)``; the answer is the cheapest candidate passing both (all
such candidates are the same point up to rounding; preferring them avoids comparing costs that
differ only by rounding), or, should rounding reject every one, the cheapest primal-feasible one.

Infeasibility and the fallback come from one LP solved the same way, before the QP:
``t* = min t  s.t.  G u - t <= h,  box,  t >= 0`` in ``x = (u, t)``. Its optimum lies on a
minimal face: a vertex, or, where the feasible set holds lines (missing bounds, rank-deficient
``G``), a flat whose least-norm point is feasible; all subsets of ``1..m+1`` rows holding a ``G``
row or ``t >= 0`` are solved. ``t* = 0`` (exactly, from the ``t >= 0`` row) iff the QP is feasible;
otherwise the QP above is solved with ``h + t* + 8 eps (scale)`` (a rounding margin), which
gives the least-cost point among the least-violating ones: the fallback. The result is clipped
to the box (so it is always box-feasible). No loops, no iteration cap: the work is fixed at trace
time (``m = 2`` with ``k = 5`` rows and a box: 44 QP and 149 LP candidates) and ``vmap`` costs
every problem the same.
"""

from __future__ import annotations

import functools
import itertools
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
from jax import Array

from cbfkit_mj.qp.status import INFEASIBLE, SOLVED, QPStatus, constraint_violation

MAX_VARIABLES = 3
TOL_PRIMAL = 32.0  # primal feasibility tolerance, in units of eps * row scale
TOL_DUAL = 64.0  # dual feasibility tolerance, in units of eps * gradient scale
MARGIN = 8.0  # fallback: h + t* + MARGIN * eps * scale
TOL_SINGULAR = 4.0  # a system is singular when |det| <= TOL_SINGULAR * eps * Hadamard bound


# --------------------------------------------------------------------------- static structure
@functools.lru_cache(maxsize=256)
def _subsets(n_rows: int, size: int, pairs: tuple[tuple[int, int], ...],
             required: tuple[int, ...] | None) -> np.ndarray:
    """All ``size``-subsets of ``range(n_rows)`` holding no pair from ``pairs`` and (unless
    ``required`` is None) at least one index from ``required``; shape ``(C, size)`` int32."""
    out = []
    need = None if required is None else set(required)
    for comb in itertools.combinations(range(n_rows), size):
        s = set(comb)
        if any(i in s and j in s for i, j in pairs):
            continue
        if need is not None and not s & need:
            continue
        out.append(comb)
    return np.asarray(out, dtype=np.int32).reshape(len(out), size)


def candidate_count(m: int, k: int, has_lb: bool = True, has_ub: bool = True) -> int:
    """Number of candidate sets (QP active sets plus minimax-LP vertices and flats) the exact
    solver examines for ``m`` inputs and ``k`` rows: its ``iterations``, fixed at trace time."""
    n_rows, pairs = _layout(m, k, has_lb, has_ub)
    n_qp = sum(len(_subsets(n_rows, s, pairs, None)) for s in range(m + 1))
    if k == 0:
        return n_qp
    required = (*range(k), n_rows)
    return n_qp + sum(len(_subsets(n_rows + 1, s, pairs, required)) for s in range(1, m + 2))


def _layout(m: int, k: int, has_lb: bool, has_ub: bool):
    n_rows = k + m * (int(has_lb) + int(has_ub))
    pairs = tuple((k + i, k + m + i) for i in range(m)) if has_lb and has_ub else ()
    return n_rows, pairs


# --------------------------------------------------------------------------- small linear algebra
def _cross(a: Array, b: Array) -> Array:
    return jnp.stack([a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
                      a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
                      a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]], axis=-1)


def _adj_det(A: Array) -> tuple[Array, Array]:
    """Adjugate and determinant of ``A (..., n, n)`` for ``n <= 3`` (closed form)."""
    n = A.shape[-1]
    if n == 1:
        return jnp.ones_like(A), A[..., 0, 0]
    if n == 2:
        a, b, c, d = A[..., 0, 0], A[..., 0, 1], A[..., 1, 0], A[..., 1, 1]
        adj = jnp.stack([jnp.stack([d, -b], -1), jnp.stack([-c, a], -1)], -2)
        return adj, a * d - b * c
    r0, r1, r2 = A[..., 0, :], A[..., 1, :], A[..., 2, :]
    c0, c1, c2 = _cross(r1, r2), _cross(r2, r0), _cross(r0, r1)
    return jnp.stack([c0, c1, c2], axis=-1), jnp.sum(r0 * c0, axis=-1)


def _hadamard(A: Array) -> Array:
    """Product of the row norms of ``A (..., n, n)``: an upper bound of ``|det A|``."""
    return jnp.prod(jnp.sqrt(jnp.sum(A * A, axis=-1)), axis=-1)


def _solve_small(A: Array, b: Array) -> tuple[Array, Array]:
    """Solve ``A x = b`` for ``A (..., n, n)``, ``n <= 4``; returns ``(x, ok)``.

    ``ok`` is False where ``|det A| <= TOL_SINGULAR * eps * prod(row norms)`` or the result is not
    finite; there ``x`` is 0. ``n <= 3`` by the adjugate, ``n = 4`` by Gaussian elimination with
    partial pivoting (unrolled, branch-free).
    """
    eps = jnp.finfo(A.dtype).eps
    n = A.shape[-1]
    bound = _hadamard(A)
    if n <= 3:
        adj, det = _adj_det(A)
        ok = jnp.abs(det) > TOL_SINGULAR * eps * bound
        x = jnp.einsum("...ij,...j->...i", adj, b) / jnp.where(ok, det, 1.0)[..., None]
    else:
        M = jnp.concatenate([A, b[..., None]], axis=-1)
        det = jnp.ones(A.shape[:-2], A.dtype)
        rows = jnp.arange(n)
        for c in range(n):
            col = jnp.where(rows >= c, jnp.abs(M[..., :, c]), -1.0)
            p = jnp.argmax(col, axis=-1)
            onehot_p = rows == p[..., None]
            row_c, row_p = M[..., c, :], jnp.take_along_axis(M, p[..., None, None], axis=-2)[
                ..., 0, :]
            M = jnp.where(onehot_p[..., None], row_c[..., None, :], M)
            M = M.at[..., c, :].set(row_p)
            piv = M[..., c, c]
            det = det * piv
            safe = jnp.where(piv == 0, 1.0, piv)
            factor = jnp.where(rows > c, M[..., :, c] / safe[..., None], 0.0)
            M = M - factor[..., None] * M[..., c, None, :]
        ok = jnp.abs(det) > TOL_SINGULAR * eps * bound
        x = jnp.zeros(b.shape, A.dtype)
        U = M[..., :, :n]
        y = M[..., :, n]
        for c in reversed(range(n)):
            piv = jnp.where(ok, U[..., c, c], 1.0)
            x = x.at[..., c].set((y[..., c] - jnp.sum(U[..., c, :] * x, axis=-1)) / piv)
    ok = ok & jnp.all(jnp.isfinite(x), axis=-1)
    return jnp.where(ok[..., None], x, 0.0), ok


def _sym_inverse(P: Array) -> Array:
    adj, det = _adj_det(P)
    return adj / det


# --------------------------------------------------------------------------- the enumeration
class _Problem(NamedTuple):
    P: Array  # (m, m) symmetric part
    q: Array  # (m,)
    Pinv: Array  # (m, m)
    u0: Array  # (m,) unconstrained minimiser
    A: Array  # (N, m) rows: G, then +I (ub), then -I (lb)
    b: Array  # (N,) may hold +inf for missing bounds


class _Candidates(NamedTuple):
    u: Array  # (C, m)
    primal_ok: Array  # (C,)
    kkt_ok: Array  # (C,)
    cost: Array  # (C,)


def _candidates_of_size(pr: _Problem, b: Array, idx: np.ndarray) -> tuple[Array, Array, Array]:
    """Solve the equality-constrained QP for every row subset in ``idx (C, s)``.

    Returns ``u (C, m)``, ``nu (C, s)`` multipliers (``P u + q + A_S' nu = 0``) and ``ok (C,)``.
    """
    m = pr.P.shape[0]
    dtype = pr.P.dtype
    eps = jnp.finfo(dtype).eps
    C, s = idx.shape
    if s == 0:
        return pr.u0[None, :], jnp.zeros((1, 0), dtype), jnp.ones((1,), bool)
    A_S = pr.A[idx]  # (C, s, m)
    b_raw = b[idx]  # (C, s)
    finite = jnp.all(jnp.isfinite(b_raw), axis=-1)
    b_S = jnp.where(jnp.isfinite(b_raw), b_raw, 0.0)
    if s == m:
        adj, det = _adj_det(A_S)
        ok = finite & (jnp.abs(det) > TOL_SINGULAR * eps * _hadamard(A_S))
        inv = adj / jnp.where(ok, det, 1.0)[:, None, None]
        u = jnp.einsum("cij,cj->ci", inv, b_S)
        g = u @ pr.P + pr.q  # P symmetric
        nu = -jnp.einsum("cij,ci->cj", inv, g)
    elif s == 1:
        a = A_S[:, 0, :]
        w = a @ pr.Pinv  # Pinv symmetric: rows P^{-1} a
        S = jnp.sum(a * w, axis=-1)
        ok = finite & (S > 0)
        S_safe = jnp.where(ok, S, 1.0)
        nu1 = (a @ pr.u0 - b_S[:, 0]) / S_safe
        u = pr.u0[None, :] - w * nu1[:, None]
        # one step of iterative refinement: the residual a'u - b is computed from the small u,
        # not from u0 (which may be large), so the active row holds to rounding of |a||u| + |b|
        r = jnp.sum(a * u, -1) - b_S[:, 0]
        u = u - w * (r / S_safe)[:, None]
        nu = (nu1 + r / S_safe)[:, None]
    else:  # s == 2, m == 3: a line
        a1, a2 = A_S[:, 0, :], A_S[:, 1, :]
        d = _cross(a1, a2)
        dd = jnp.sum(d * d, axis=-1)
        n1n2 = jnp.sum(a1 * a1, -1) * jnp.sum(a2 * a2, -1)
        ok = finite & (dd > (TOL_SINGULAR * eps) ** 2 * n1n2)
        dd_safe = jnp.where(ok, dd, 1.0)
        e1, e2 = _cross(a2, d), _cross(d, a1)  # dual basis times |d|^2
        p0 = (b_S[:, 0:1] * e1 + b_S[:, 1:2] * e2) / dd_safe[:, None]
        Pd = d @ pr.P
        dPd = jnp.sum(d * Pd, -1)
        step = -jnp.sum(d * (p0 @ pr.P + pr.q), -1) / jnp.where(ok, dPd, 1.0)
        u = p0 + step[:, None] * d
        g = u @ pr.P + pr.q
        nu = -jnp.stack([jnp.sum(g * e1, -1), jnp.sum(g * e2, -1)], -1) / dd_safe[:, None]
    ok = ok & jnp.all(jnp.isfinite(u), axis=-1) & jnp.all(jnp.isfinite(nu), axis=-1)
    return jnp.where(ok[:, None], u, 0.0), jnp.where(ok[:, None], nu, 0.0), ok


def _enumerate(pr: _Problem, b: Array, subsets: tuple[np.ndarray, ...],
               b_scale: Array | None = None) -> _Candidates:
    """All candidates of all sizes with their feasibility flags and costs.

    ``b_scale (N,)``: magnitude of the right-hand sides for the rounding tolerance (default
    ``|b|``; for ``h + t*`` it is ``|h| + |t*|``, since that sum may cancel).
    """
    eps = jnp.finfo(pr.P.dtype).eps
    us, pok, kok = [], [], []
    absA = jnp.abs(pr.A)
    absb = jnp.abs(b) if b_scale is None else b_scale
    for idx in subsets:
        u, nu, ok = _candidates_of_size(pr, b, idx)
        viol = u @ pr.A.T - b  # (C, N); -inf on missing bounds
        # rounding scale of row i at candidate u: the candidates are computed from u0, whose
        # size enters their rounding error, so |u0| counts next to |u|
        scale = (jnp.abs(u) + jnp.abs(pr.u0)) @ absA.T + absb
        p_ok = ok & jnp.all(viol <= TOL_PRIMAL * eps * scale, axis=-1)
        if idx.shape[1]:
            g_scale = jnp.max(jnp.abs(u) @ jnp.abs(pr.P) + jnp.abs(pr.q), axis=-1)
            a_norm = jnp.sqrt(jnp.sum(pr.A[idx] ** 2, axis=-1))  # (C, s)
            d_ok = jnp.all(nu * a_norm >= -TOL_DUAL * eps * g_scale[:, None], axis=-1)
        else:
            d_ok = jnp.ones_like(ok)
        us.append(u)
        pok.append(p_ok)
        kok.append(p_ok & d_ok)
    u = jnp.concatenate(us, 0)
    du = u - pr.u0
    cost = 0.5 * jnp.sum(du * (du @ pr.P), axis=-1)
    return _Candidates(u, jnp.concatenate(pok), jnp.concatenate(kok), cost)


def _select(c: _Candidates) -> tuple[Array, Array]:
    """Cheapest KKT candidate, else cheapest primal-feasible one; returns ``(u, feasible)``."""
    inf = jnp.asarray(jnp.inf, c.cost.dtype)
    any_kkt = jnp.any(c.kkt_ok)
    key = jnp.where(any_kkt, jnp.where(c.kkt_ok, c.cost, inf), jnp.where(c.primal_ok, c.cost, inf))
    i = jnp.argmin(key)
    return c.u[i], jnp.any(c.primal_ok)


def _minimax(pr: _Problem, k: int, subsets: tuple[np.ndarray, ...]) -> tuple[Array, Array, Array]:
    """Solve the LP ``min t  s.t.  G u - t <= h,  box,  t >= 0`` by enumeration.

    In ``x = (u, t)`` the rows are ``[G, -1]``, the box rows ``[+-I, 0]`` and ``[0, -1]``. The
    LP is bounded (``t >= 0``); its optimum lies on a minimal face, an affine flat fixed by at most
    ``m + 1`` independent active rows, one of them a ``G`` row or ``t >= 0``. Each subset in
    ``subsets`` gives the vertex (``m + 1`` rows) or the least-norm point of its flat; the least
    ``t`` over the feasible ones is the optimum. Returns ``u (m,)``, ``t ()`` (exactly 0 where the
    QP is feasible) and a rounding scale ``()`` of the ``G`` rows at that point; ``t = +inf``
    only if the box is empty.
    """
    m = pr.P.shape[0]
    dtype = pr.P.dtype
    eps = jnp.finfo(dtype).eps
    N = pr.A.shape[0]
    tcol = jnp.concatenate([-jnp.ones((k,), dtype), jnp.zeros((N - k,), dtype)])
    Ae = jnp.concatenate([pr.A, tcol[:, None]], axis=1)
    Ae = jnp.concatenate([Ae, jnp.zeros((1, m + 1), dtype).at[0, m].set(-1.0)], axis=0)
    b = jnp.concatenate([pr.b, jnp.zeros((1,), dtype)])
    absAe, absb = jnp.abs(Ae), jnp.abs(b)
    xs, feas = [], []
    for idx in subsets:
        A_S = Ae[idx]  # (C, s, m+1)
        b_raw = b[idx]
        finite = jnp.all(jnp.isfinite(b_raw), axis=-1)
        b_S = jnp.where(jnp.isfinite(b_raw), b_raw, 0.0)
        s = idx.shape[1]
        if s == m + 1:
            x, ok = _solve_small(A_S, b_S)
        else:  # least-norm point of the flat A_S x = b_S
            gram = jnp.einsum("cik,cjk->cij", A_S, A_S)
            y, ok = _solve_small(gram, b_S)
            x = jnp.einsum("cik,ci->ck", A_S, y)
        t_row = np.any(idx == N, axis=1)  # static: t = 0 exactly on these
        x = x.at[:, m].set(jnp.where(t_row, 0.0, x[:, m]))
        ok = ok & finite & jnp.all(jnp.isfinite(x), axis=-1)
        x = jnp.where(ok[:, None], x, 0.0)
        viol = x @ Ae.T - b
        scale = jnp.abs(x) @ absAe.T + absb
        xs.append(x)
        feas.append(ok & jnp.all(viol <= TOL_PRIMAL * eps * scale, axis=-1))
    x = jnp.concatenate(xs, 0)
    feas = jnp.concatenate(feas)
    i = jnp.argmin(jnp.where(feas, x[:, m], jnp.inf))
    u, t = x[i, :m], jnp.where(jnp.any(feas), x[i, m], jnp.inf)
    g_scale = jnp.max(jnp.abs(pr.A[:k]) @ jnp.abs(u) + jnp.abs(pr.b[:k]))
    return u, t, g_scale


def _clip(u: Array, lb: Array | None, ub: Array | None) -> Array:
    if lb is not None:
        u = jnp.maximum(u, lb)
    if ub is not None:
        u = jnp.minimum(u, ub)
    return u


def _setup(P, q, G, h, lb, ub):
    m, k = P.shape[0], G.shape[0]
    if m > MAX_VARIABLES:
        raise ValueError(
            f"backend 'exact' handles m <= {MAX_VARIABLES} decision variables, got m={m}; "
            "use backend='qpax' or 'osqp'")
    dtype = P.dtype
    Ps = 0.5 * (P + P.T)
    Pinv = _sym_inverse(Ps)
    Pinv = 0.5 * (Pinv + Pinv.T)
    u0 = -(Pinv @ q)
    rows, rhs = [G], [h]
    if ub is not None:
        rows.append(jnp.eye(m, dtype=dtype))
        rhs.append(ub)
    if lb is not None:
        rows.append(-jnp.eye(m, dtype=dtype))
        rhs.append(-lb)
    pr = _Problem(Ps, q, Pinv, u0, jnp.concatenate(rows, 0), jnp.concatenate(rhs, 0))
    n_rows, pairs = _layout(m, k, lb is not None, ub is not None)
    qp_subsets = tuple(s for s in (_subsets(n_rows, size, pairs, None) for size in range(m + 1))
                       if len(s))
    required = (*range(k), n_rows)  # a G row or the row t >= 0
    lp_subsets = () if k == 0 else tuple(
        s for s in (_subsets(n_rows + 1, size, pairs, required) for size in range(1, m + 2))
        if len(s))
    return pr, qp_subsets, lp_subsets


def _solve(P, q, G, h, lb, ub) -> tuple[Array, Array, int]:
    """``(u, infeasible, n_candidates)``; ``u`` is the QP solution or the fallback, clipped."""
    k = G.shape[0]
    pr, qp_subsets, lp_subsets = _setup(P, q, G, h, lb, ub)
    n = sum(len(s) for s in qp_subsets) + sum(len(s) for s in lp_subsets)
    if k == 0:  # box only: always feasible (for lb <= ub)
        u, found = _select(_enumerate(pr, pr.b, qp_subsets))
        u = jnp.where(found, u, jnp.zeros_like(u))
        return _clip(u, lb, ub), jnp.logical_not(found), n
    eps = jnp.finfo(P.dtype).eps
    u_lp, t, g_scale = _minimax(pr, k, lp_subsets)
    infeasible = t > TOL_PRIMAL * eps * g_scale
    # shift by t* plus a margin of the LP's rounding, so that {G u <= h + shift} is not empty
    # by rounding (where it is a single line or point); the fallback may exceed t* by the margin
    shift = jnp.where(infeasible & jnp.isfinite(t), t + MARGIN * eps * (g_scale + t), 0.0)
    b_scale = jnp.abs(pr.b).at[:k].add(jnp.abs(shift))
    u, found = _select(_enumerate(pr, pr.b.at[:k].add(shift), qp_subsets, b_scale))
    u = jnp.where(found, u, u_lp)  # only if rounding rejected every candidate
    u = jnp.where(jnp.isfinite(t), u, jnp.zeros_like(u))  # empty box: no valid point at all
    return _clip(u, lb, ub), infeasible | jnp.logical_not(jnp.isfinite(t)), n


def least_violation(P: Array, q: Array, G: Array, h: Array, lb: Array | None = None,
                    ub: Array | None = None) -> Array:
    """The fallback: the box-feasible ``u (m,)`` minimising ``max_i (G u - h)_i``, ties broken by
    the cost ``1/2 u'Pu + q'u``; ``m <= 3``. Equals the QP solution where the QP is feasible."""
    return _solve(P, q, G, h, lb, ub)[0]


def solve_exact(P: Array, q: Array, G: Array, h: Array, lb: Array | None = None,
                ub: Array | None = None) -> tuple[Array, QPStatus]:
    """Exact QP solve by active-set enumeration; see the module docstring.

    Args: ``P (m, m)`` positive definite (symmetrised), ``q (m,)``, ``G (k, m)``, ``h (k,)``,
    ``lb, ub (m,)`` or None, all of one float dtype; ``m <= 3``.
    Returns ``u (m,)`` and ``QPStatus`` with status ``SOLVED`` or ``INFEASIBLE`` (this backend
    never reports ``INACCURATE``) and ``iterations`` = number of candidate sets examined
    (:func:`candidate_count`).
    """
    u, infeasible, n = _solve(P, q, G, h, lb, ub)
    status = jnp.where(infeasible, INFEASIBLE, SOLVED).astype(jnp.int32)
    return u, QPStatus(status, jnp.asarray(n, jnp.int32), constraint_violation(u, G, h, lb, ub))
