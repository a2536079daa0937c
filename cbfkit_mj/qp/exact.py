"""Exact QP solver for ``m <= 3`` decision variables by branch-free active-set enumeration.

Problem: ``min 1/2 u'Pu + q'u  s.t.  G u <= h,  lb <= u <= ub`` with ``P`` positive definite.

**The QP.** The box is appended to ``G`` as rows ``e_j' u <= ub_j`` and ``-e_j' u <= -lb_j``,
giving ``N = k + 2m`` rows ``a_r' u <= b_r``. Since ``P`` is positive definite the minimiser
``u*`` is unique and satisfies the KKT conditions with multipliers on a *linearly independent*
set ``S`` of active rows, ``|S| <= m``; ``u*`` is then the point of least cost on the flat
``a_r' u = b_r (r in S)``. Every such set (fixed at trace time; sets holding both bounds of one
coordinate are skipped) is solved in closed form:

- ``|S| = 0``: ``u0 = -P^{-1} q``;
- ``|S| = 1 < m``: ``u = u0 - P^{-1}a nu``, ``nu = (a'u0 - b) / (a'P^{-1}a)``, plus one step
  of iterative refinement of the KKT system (residuals at the small ``u``, not at ``u0``);
- ``|S| = 2, m = 3``: the line ``A_S u = b_S`` has direction ``d = a1 x a2``; ``u`` is its point
  of least cost, multipliers by the dual basis ``(a2 x d, d x a1) / |d|^2``;
- ``|S| = m``: the vertex ``u = A_S^{-1} b_S`` (adjugate; ``b / a`` for ``m = 1``),
  ``nu = -A_S^{-T}(P u + q)``.

A set whose system is singular (duplicate, parallel or zero rows, an infinite bound) is marked
invalid by a guard relative to the rows' scale (``|det| <= 4 eps`` times the product of the row
norms), never divided by zero. Each candidate is checked for primal feasibility
``a_r'u - b_r <= 32 eps (max_j |a_rj| s + |b_r|)`` with ``s = sum_j |u_j|``, plus
``sum_j |u0_j|`` for candidates on flats of fewer than ``m`` rows (they are computed from
``u0``, so its size enters their rounding; vertices are not), ``eps`` of the dtype; and for
dual feasibility ``nu_j |a_j| >= -64 eps (|P||u| + |q|)``. The QP is feasible iff some
candidate is primal feasible. The candidates passing both checks are the optimum up to rounding,
unless one violates a row by less than the tolerance yet more than rounding (a flat or vertex
next to the optimum, cheaper than it): the answer is the cheapest of the least violating ones
(violation in distance units, ``(a_r'u - b_r) / max_j |a_rj|``), or, should rounding reject
every one, the cheapest primal-feasible candidate.

**The fallback** of an infeasible QP is the box-feasible point minimising
``f(u) = max_i (g_i'u - h_i)``, ties broken by the cost. ``f`` attains its least value
``t* > 0`` over the box on a face ``F`` of the LP ``min t s.t. G u - t <= h, box``. The affine
hull of ``F`` is cut out by box rows and by rows ``g_i'u - h_i = t`` for ``i`` in a set ``J``
of ``G`` rows, that is by the *difference rows* ``(g_i - g_l)'u = h_i - h_l`` (``i = min J``,
``l`` in ``J``); the point of ``F`` of least cost is the least-cost point of a flat cut out by
such rows (those active on all of ``F`` plus those active at the point). So the same closed
forms, applied to every set of at most ``m`` rows made of box rows and difference rows of one
base ``i`` (at least one), give candidates that hold both an LP optimum and the fallback
itself: ``t*`` is the least ``f`` over the box-feasible candidates (the QP candidates made of
box rows alone are among them), and the fallback is the cheapest candidate with
``f <= t* + 32 eps (scale)``. No second QP over ``G u <= h + t*`` and no safety margin: on
degenerate faces (antiparallel rows, a line of least violation) the fallback is exact to
rounding. The result is clipped to the box.

**Layout.** No loops and no iteration cap: the work is fixed at trace time (``m = 2`` with
``k = 6`` rows and a box: 54 QP and 95 fallback candidates) and ``vmap`` costs every problem the
same. Every formula is written out elementwise on ``(C, *batch)`` arrays, one per coordinate:
the candidate axis first, any batch axes *last*. Under ``jax.vmap`` a ``custom_vmap`` rule moves
the batch axis to the end, so XLA's loops run over contiguous batch elements (vectorised), and
candidate reductions are elementwise over the batch. Gradients (``jvp``/``grad``) go through the
plain implementation (a ``custom_jvp``), so the solver stays differentiable where the active
set does not change.

**Batches.** A batch pays for its candidates only where they can matter. The problems whose
``u0`` violates no row at all (most of a CBF-QP's steps: no barrier active) are answered by
``u0`` alone, and only the others are enumerated: gathered into a quarter batch when they fit,
else in the whole batch. Of the enumerated ones, the few infeasible ones are gathered again for
the fallback's candidates. Every problem gets the answer it gets alone, bit for bit (the
tests check every branch against single solves). The price is a second compiled enumeration
(the quarter batch) and, on batches where most problems have an active row, the first stage
on top of the enumeration (``benchmarks/bench_qp.py``, ``exact_active_share``).
"""

from __future__ import annotations

import functools
import itertools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from cbfkit_mj.qp._flats import _dual_ok, _points, _Problem, _problem
from cbfkit_mj.qp._tuple_algebra import _dot, _matvec, _sum
from cbfkit_mj.qp.status import INFEASIBLE, SOLVED, QPStatus

MAX_VARIABLES = 3
TOL_PRIMAL = 32.0  # primal feasibility tolerance, in units of eps * row scale
#: batches of at least this many problems solve their few infeasible ones (at most a
#: 1 / COMPACT_FRACTION share) in a gathered sub-batch instead of the whole batch
COMPACT_MIN_BATCH = 32
COMPACT_FRACTION = 8
#: batches of at least this many problems enumerate only those whose unconstrained minimiser
#: violates a row: up to 1 / SPLIT_FRACTION of the batch gathered in a sub-batch, more in the
#: whole batch (see ``_solve_t``). The work saved grows with the batch, the second compiled
#: enumeration does not: smaller batches enumerate every problem, as one compiled program.
SPLIT_MIN_BATCH = 512
SPLIT_FRACTION = 4


# --------------------------------------------------------------------------- static structure
class _Layout(NamedTuple):
    """Row table and candidate sets, fixed at trace time.

    Rows ``0..k-1`` are ``G``, then ``+e_j`` (ub) and ``-e_j`` (lb) box rows (``n_rows`` in all),
    then one difference row ``g_i - g_l`` per pair ``i < l`` of ``G`` rows (``pairs``).
    ``qp_sets`` and ``lp_sets`` are ``(C, s)`` int arrays of row-table indices, ``s = 1..m``.
    """

    n_rows: int
    box_coord: tuple[int, ...]  # coordinate of box row k + r
    box_sign: tuple[float, ...]  # +1 (ub) or -1 (lb)
    pairs: np.ndarray  # (n_pairs, 2)
    qp_sets: tuple[np.ndarray, ...]
    lp_sets: tuple[np.ndarray, ...]

    @property
    def n_qp(self) -> int:
        return 1 + sum(len(s) for s in self.qp_sets)

    @property
    def n_candidates(self) -> int:
        return self.n_qp + sum(len(s) for s in self.lp_sets)


@functools.lru_cache(maxsize=256)
def _layout(m: int, k: int, has_lb: bool, has_ub: bool) -> _Layout:
    coord = tuple(range(m)) * (int(has_ub) + int(has_lb))
    sign = (1.0,) * (m if has_ub else 0) + (-1.0,) * (m if has_lb else 0)
    n_rows = k + len(coord)
    box = list(range(k, n_rows))

    def box_ok(rows) -> bool:  # no two bounds of one coordinate
        cs = [coord[r - k] for r in rows if r >= k]
        return len(set(cs)) == len(cs)

    def as_sets(sets, s):
        return np.asarray(sets, np.int32).reshape(len(sets), s)

    qp = tuple(
        as_sets([c for c in itertools.combinations(range(n_rows), s) if box_ok(c)], s)
        for s in range(1, m + 1)
    )
    pairs = as_sets(list(itertools.combinations(range(k), 2)), 2)
    pair_row = {(int(i), int(j)): n_rows + n for n, (i, j) in enumerate(pairs)}
    lp: dict[int, list] = {s: [] for s in range(1, m + 1)}
    for base in range(k):
        for n_diff in range(1, m + 1):
            for others in itertools.combinations(range(base + 1, k), n_diff):
                diff = tuple(pair_row[(base, o)] for o in others)
                for n_box in range(m - n_diff + 1):
                    for fixes in itertools.combinations(box, n_box):
                        if box_ok(fixes):
                            lp[n_diff + n_box].append(diff + fixes)
    return _Layout(
        n_rows, coord, sign, pairs, qp, tuple(as_sets(lp[s], s) for s in range(1, m + 1))
    )


def candidate_count(m: int, k: int, has_lb: bool = True, has_ub: bool = True) -> int:
    """Number of candidate points (QP active sets plus fallback flats) the exact solver
    examines for ``m`` inputs and ``k`` rows: its ``iterations``, fixed at trace time."""
    return _layout(m, k, has_lb, has_ub).n_candidates


def _solve_t(P, q, G, h, lb, ub):
    """The solve on arrays with trailing batch axes ``(*batch)`` (none for one problem):
    ``P (m, m, *batch)``, ``q (m, *batch)``, ``G (k, m, *batch)``, ``h (k, *batch)``,
    ``lb, ub (m, *batch)`` or None. Returns ``u (m, *batch)`` (clipped to the box),
    ``infeasible (*batch)`` bool and ``residual (*batch)``.

    A batch of at least :data:`SPLIT_MIN_BATCH` problems is solved in two stages: the problems
    whose unconstrained minimiser ``u0`` satisfies every row (no violation at all, not even
    one within the tolerance) take it, which is the answer the full enumeration gives them;
    the others are enumerated, gathered in a sub-batch of ``1 / SPLIT_FRACTION`` of the size if
    they fit, else in the whole batch.
    The work then follows the number of problems with an active row (in the HSR corridor
    about one in six) instead of the batch size, for the same answers bit for bit."""
    bs = P.shape[2:]
    if len(bs) == 1 and bs[0] >= SPLIT_MIN_BATCH and G.shape[0]:
        u, infeasible = _solve_split(P, q, G, h, lb, ub)
    else:
        u, infeasible = _solve_all(P, q, G, h, lb, ub)
    return u, infeasible, _residual(G, h, lb, ub, u)


def _gather(mask: Array, size: int, tree):
    """``(idx (size,), tree at idx)``: the indices of the first ``size`` entries of ``mask
    (B,)`` that hold (padded with the first of them, so a scatter back writes that problem's
    answer again, unchanged) and every array of ``tree`` taken at them along its last axis."""
    idx = jnp.nonzero(mask, size=size, fill_value=0)[0]
    idx = jnp.where(jnp.arange(size) < jnp.sum(mask), idx, idx[0])
    return idx, jax.tree.map(lambda a: jnp.take(a, idx, axis=-1), tree)


def _residual(G, h, lb, ub, u_all) -> Array:
    """``max(0, G u - h, lb - u, u - ub)`` ``(*batch)``, as
    :func:`cbfkit_mj.qp.status.constraint_violation`."""
    m, k = G.shape[1], G.shape[0]
    u = list(u_all)
    res = jnp.zeros(u[0].shape, u[0].dtype)
    for r in range(k):
        res = jnp.maximum(res, _dot([G[r, j] for j in range(m)], u) - h[r])
    for j in range(m):
        if lb is not None:
            res = jnp.maximum(res, lb[j] - u[j])
        if ub is not None:
            res = jnp.maximum(res, u[j] - ub[j])
    return res


def _solve_split(P, q, G, h, lb, ub) -> tuple[Array, Array]:
    """The two-stage solve of :func:`_solve_t` for one trailing batch axis ``(B,)``: ``u (m, B)``
    and ``infeasible (B,)``."""
    n = P.shape[-1]
    m, k = P.shape[0], G.shape[0]
    dtype = P.dtype
    eps = float(jnp.finfo(dtype).eps)
    lay = _layout(m, k, lb is not None, ub is not None)
    pr = _problem(P, q, G, h, lb, ub, lay)
    first = _block(pr, lay, [_u0_candidate(pr, (n,))], True, (n,), TOL_PRIMAL * eps)
    # u0 is the optimum when it violates no row; the full enumeration then picks it too (it is
    # a KKT candidate of violation 0 and cost exactly 0, and the first candidate)
    easy = first["box_ok"][0] & first["g_ok"][0] & (first["viol"][0] <= 0)
    key = jnp.where(easy, first["cost"][0], jnp.inf)[None]
    u = _pick_first(first["U"], key, lb, ub, (n,))
    size = max(1, n // SPLIT_FRACTION)
    n_hard = jnp.sum(~easy)

    def few(_: None) -> tuple[Array, Array]:
        idx, sub = _gather(~easy, size, (P, q, G, h, lb, ub))
        u_sub, inf_sub = _solve_all(*sub)
        return u.at[:, idx].set(u_sub), jnp.zeros((n,), bool).at[idx].set(inf_sub)

    def every(_: None) -> tuple[Array, Array]:
        # the row table is built again inside the branch: built outside (``pr`` above) XLA
        # fuses it differently and an answer may differ from the single solve's by an ulp
        return _solve_all(P, q, G, h, lb, ub)

    branch = jnp.where(n_hard == 0, 0, jnp.where(n_hard <= size, 1, 2))
    return jax.lax.switch(branch, [lambda _: (u, jnp.zeros((n,), bool)), few, every], None)


def _u0_candidate(pr: _Problem, bs: tuple[int, ...]):
    """The unconstrained minimiser as a candidate ``(u, from_u0, ok, dual_ok)`` of
    :func:`_block` (always valid; no multipliers)."""
    return (tuple(x[None] for x in pr.u0), True, jnp.ones((1, *bs), bool), None)


def _block(pr: _Problem, lay: _Layout, cands, is_qp: bool, bs: tuple[int, ...], tol: float):
    """Rows at every candidate of a block: ``U``, ``valid``, ``box_ok``, ``f = max_i (g_i'u
    - h_i)`` and ``f_scale``; for the QP block also ``g_ok``, ``viol`` and ``dual_ok``.

    Each row is checked against the rounding scale 32 eps (max_j |a_rj| s + |b_r|),
    s = sum_j |u_j| (+ sum_j |u0_j| where computed from u0): an upper bound of
    32 eps (|a_r|'|u| + |b_r|) that costs one multiply-add per row. ``viol`` is the largest
    violation in distance units, v_r / max_j |a_rj| (0 if none)."""
    m, k = len(pr.a), lay.n_rows - len(lay.box_coord)
    dtype = pr.b.dtype
    u0_abs = _sum([jnp.abs(x) for x in pr.u0])
    U = tuple(jnp.concatenate([c[0][j] for c in cands], axis=0) for j in range(m))
    valid = jnp.concatenate([c[2] for c in cands], axis=0)
    u_abs = jnp.concatenate(
        [_sum([jnp.abs(x) for x in c[0]]) + (u0_abs if c[1] else 0.0) for c in cands], axis=0
    )
    out = {"U": U, "valid": valid}
    g_ok, box_ok, f, viol = valid, valid, None, jnp.zeros((), dtype)
    for r in range(k):
        v = _dot([col[r] for col in pr.a], U) - pr.b[r]
        f = v if f is None else jnp.maximum(f, v)
        if is_qp:
            a_max = functools.reduce(jnp.maximum, [jnp.abs(col[r]) for col in pr.a])
            g_ok = g_ok & (v <= (tol * a_max) * u_abs + tol * jnp.abs(pr.b[r]))
            viol = jnp.maximum(viol, v * jnp.where(a_max > 0, 1.0 / a_max, 0.0))
    for r, (c, sgn) in enumerate(zip(lay.box_coord, lay.box_sign, strict=True)):
        b = pr.b[k + r]  # may be +inf
        v = sgn * U[c] - b
        box_ok = box_ok & (v <= tol * u_abs + tol * jnp.abs(b))
        if is_qp:
            viol = jnp.maximum(viol, v)
    out["box_ok"] = box_ok
    if k:
        a_max = jnp.max(jnp.stack([jnp.abs(col[:k]) for col in pr.a]), axis=(0, 1))
        out["f"] = f
        out["f_scale"] = a_max * u_abs + jnp.max(jnp.abs(pr.b[:k]), axis=0)
    if is_qp:
        out["g_ok"], out["viol"] = g_ok, viol
        out["dual_ok"] = jnp.concatenate(
            [jnp.ones((1, *bs), bool)] + [c[3] for c in cands[1:]], axis=0
        )
    du = tuple(x - y for x, y in zip(U, pr.u0, strict=True))
    out["cost"] = 0.5 * _dot(du, _matvec(pr.P, du))
    return out


def _pick_first(U, key, lb, ub, bs: tuple[int, ...]) -> Array:
    """``(m, *batch)``: the candidate of least key (the first of them), by two plain
    reductions (faster than argmin), clipped to the box."""
    n = key.shape[0]
    kmin = jnp.min(key, axis=0)
    iota = jnp.arange(n).reshape((n,) + (1,) * len(bs))
    pick = iota == jnp.min(jnp.where(key == kmin, iota, n), axis=0)
    found = jnp.isfinite(kmin)  # False only for an empty box
    u = [jnp.where(found, jnp.sum(jnp.where(pick, x, 0.0), axis=0), 0.0) for x in U]
    if lb is not None:
        u = [jnp.maximum(x, lb[j]) for j, x in enumerate(u)]
    if ub is not None:
        u = [jnp.minimum(x, ub[j]) for j, x in enumerate(u)]
    return jnp.stack(u)


def _solve_all(P, q, G, h, lb, ub) -> tuple[Array, Array]:
    """Every candidate of every problem: ``(u (m, *batch), infeasible (*batch))``."""
    m, k = P.shape[0], G.shape[0]
    dtype = P.dtype
    bs = P.shape[2:]
    eps = float(jnp.finfo(dtype).eps)
    lay = _layout(m, k, lb is not None, ub is not None)
    pr = _problem(P, q, G, h, lb, ub, lay)

    # candidates: u0 and the QP active sets (block "qp"), then the fallback flats (block "lp"),
    # each family as (u, from_u0, ok, dual_ok). Candidates on flats of fewer than m rows are
    # computed from u0, so the size of u0 enters their rounding; vertices are not (a large u0
    # must not loosen their checks). The sets of one size are solved together (fewer, larger
    # loops), then split by block.
    tol = TOL_PRIMAL * eps
    inf = jnp.asarray(jnp.inf, dtype)
    qp = [_u0_candidate(pr, bs)]
    for s in range(1, m + 1):
        if len(lay.qp_sets[s - 1]):
            u, nus, ok, norms = _points(pr, lay.qp_sets[s - 1], eps)
            qp.append((u, s < m, ok, _dual_ok(pr, u, nus, norms, eps)))

    def lp_candidates(pr: _Problem):
        lp = []
        for s in range(1, m + 1):
            if len(lay.lp_sets[s - 1]):
                u, _, ok, _ = _points(pr, lay.lp_sets[s - 1], eps)
                lp.append((u, s < m, ok, None))
        return lp

    def with_fallback(ctx) -> Array:
        """``(m, *batch)`` from every candidate: the QP's where feasible, the fallback's face
        where not (the right answer for every problem, feasible or not)."""
        pr, qpb, key_qp, feasible, lb, ub = ctx
        bs = feasible.shape
        lp = lp_candidates(pr)
        if lp:
            lpb = _block(pr, lay, lp, False, bs, tol)
            U = tuple(
                jnp.concatenate([x, y], axis=0) for x, y in zip(qpb["U"], lpb["U"], strict=True)
            )
            cat = {
                n: jnp.concatenate([qpb[n], lpb[n]], axis=0)
                for n in ("box_ok", "f", "f_scale", "cost")
            }
            kq = jnp.concatenate([key_qp, jnp.full(lpb["cost"].shape, inf)], axis=0)
        else:
            U, cat, kq = qpb["U"], qpb, key_qp
        t_star = jnp.min(jnp.where(cat["box_ok"], cat["f"], inf), axis=0)
        face = cat["box_ok"] & (cat["f"] - t_star <= tol * cat["f_scale"])
        key = jnp.where(feasible, kq, jnp.where(face, cat["cost"], inf))
        return _pick_first(U, key, lb, ub, bs)

    qpb = _block(pr, lay, qp, True, bs, tol)
    primal = qpb["box_ok"] & qpb["g_ok"]
    feasible = jnp.any(primal, axis=0)
    kkt = primal & qpb["dual_ok"]
    # all KKT candidates are the optimum up to rounding, except ones that violate a row by less
    # than the tolerance yet more than rounding: keep the least violating, then the cheapest
    least = kkt & (qpb["viol"] <= jnp.min(jnp.where(kkt, qpb["viol"], inf), axis=0))
    key_qp = jnp.where(jnp.where(jnp.any(kkt, axis=0), least, primal), qpb["cost"], inf)
    # where every problem is feasible the fallback candidates all have an infinite key
    u_qp = _pick_first(qpb["U"], key_qp, lb, ub, bs)
    ctx = (pr, qpb, key_qp, feasible, lb, ub)
    if not k:
        u_all = u_qp
    elif len(bs) == 1 and bs[0] >= COMPACT_MIN_BATCH:
        # the fallback's candidates (most of the work) only for the infeasible problems: none
        # (the QP's answer), a few (gathered into a batch of COMPACT_FRACTION of the size,
        # solved, scattered back) or many (the whole batch). Same answers in every branch.
        size = max(1, bs[0] // COMPACT_FRACTION)
        n_bad = jnp.sum(~feasible)

        def few(_):
            idx, sub = _gather(~feasible, size, ctx)
            return u_qp.at[:, idx].set(with_fallback(sub))

        branch = jnp.where(n_bad == 0, 0, jnp.where(n_bad <= size, 1, 2))
        u_all = jax.lax.switch(branch, [lambda _: u_qp, few, lambda _: with_fallback(ctx)], None)
    else:
        # one scalar predicate (the batch axes are trailing here): a feasible batch skips them
        u_all = jax.lax.cond(jnp.all(feasible), lambda _: u_qp, lambda _: with_fallback(ctx), None)
    return u_all, jnp.logical_not(feasible)


# --------------------------------------------------------------------------- vmap and autodiff
def _plain(has_lb: bool, has_ub: bool):
    """``(P, q, G, h, *box) -> (u, infeasible, residual)`` for one problem."""

    def fn(P, q, G, h, *box):
        lb = box[0] if has_lb else None
        ub = box[-1] if has_ub else None
        return _solve_t(P, q, G, h, lb, ub)

    return fn


@functools.lru_cache(maxsize=8)
def _kernel(has_lb: bool, has_ub: bool):
    """The solve for one problem, with a vmap rule that puts the batch axis last and a jvp
    through the plain implementation (``custom_vmap`` alone has no autodiff)."""
    plain = _plain(has_lb, has_ub)
    # custom_vmap of a jitted function: its constants stay inside the jit, so a cond branch
    # under vmap (which batches every constant it closes over) can call it
    fast = jax.custom_batching.custom_vmap(jax.jit(plain))

    @fast.def_vmap
    def _rule(axis_size, in_batched, *args):
        # one (F, B) array holding every input, batch last: a real copy, so that XLA does not
        # turn the transposes into layouts that every later loop would read with strides
        flat = [
            jnp.moveaxis(a, 0, -1).reshape(-1, axis_size)
            if bat
            else jnp.broadcast_to(a.reshape(-1, 1), (a.size, axis_size))
            for a, bat in zip(args, in_batched, strict=True)
        ]
        packed = jax.lax.optimization_barrier(jnp.concatenate(flat, axis=0))
        moved, start = [], 0
        for a, bat in zip(args, in_batched, strict=True):
            shape = a.shape[1:] if bat else a.shape
            size = int(np.prod(shape))
            moved.append(packed[start : start + size].reshape(*shape, axis_size))
            start += size
        u, infeasible, res = plain(*moved)
        return (jnp.moveaxis(u, -1, 0), infeasible, res), (True, True, True)

    kernel = jax.custom_jvp(fast)

    @kernel.defjvp
    def _jvp(primals, tangents):
        return jax.jvp(plain, primals, tangents)

    return kernel


def _solve(P, q, G, h, lb, ub) -> tuple[Array, Array, Array, int]:
    """``(u, infeasible, residual, n_candidates)`` for one problem (vmap-able)."""
    m, k = P.shape[0], G.shape[0]
    if m > MAX_VARIABLES:
        raise ValueError(
            f"backend 'exact' handles m <= {MAX_VARIABLES} decision variables, got m={m}; "
            "use backend='qpax' or 'osqp'"
        )
    box = [b for b in (lb, ub) if b is not None]
    u, infeasible, res = _kernel(lb is not None, ub is not None)(P, q, G, h, *box)
    return u, infeasible, res, candidate_count(m, k, lb is not None, ub is not None)


def least_violation(
    P: Array, q: Array, G: Array, h: Array, lb: Array | None = None, ub: Array | None = None
) -> Array:
    """The fallback: the box-feasible ``u (m,)`` minimising ``max_i (G u - h)_i``, ties broken by
    the cost ``1/2 u'Pu + q'u``; ``m <= 3``. Equals the QP solution where the QP is feasible."""
    return _solve(P, q, G, h, lb, ub)[0]


def solve_exact(
    P: Array, q: Array, G: Array, h: Array, lb: Array | None = None, ub: Array | None = None
) -> tuple[Array, QPStatus]:
    """Exact QP solve by active-set enumeration; see the module docstring.

    Args: ``P (m, m)`` positive definite (symmetrised), ``q (m,)``, ``G (k, m)``, ``h (k,)``,
    ``lb, ub (m,)`` or None, all of one float dtype; ``m <= 3``.
    Returns ``u (m,)`` and ``QPStatus`` with status ``SOLVED`` or ``INFEASIBLE`` (this backend
    never reports ``INACCURATE``), ``iterations`` = number of candidate points examined
    (:func:`candidate_count`) and ``residual`` = the largest constraint violation of ``u``.
    """
    u, infeasible, res, n = _solve(P, q, G, h, lb, ub)
    status = jnp.where(infeasible, INFEASIBLE, SOLVED).astype(jnp.int32)
    return u, QPStatus(status, jnp.asarray(n, jnp.int32), res)
