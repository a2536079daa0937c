"""Tests of cbfkit_mj.qp against float64 references (quadprog for QPs, scipy HiGHS for the
minimax LP that decides feasibility and defines the fallback).

Accuracy metric: ``|u - u_ref|_inf / (1 + |u_ref|_inf)`` (relative to the solution's scale).
Tolerances: exact backend 1e-6 in float32 and 1e-10 in float64 on feasible problems. For
infeasible problems the fallback is checked against its definition: its largest violation
``max(G u - h)`` is the LP optimum ``t*`` (to 2e-5 in float32, 1e-12 in float64, relative to
``1 + max|h|``) and its cost is no more than the reference's least cost over
``{G u <= h + t*}`` (to 5e-5 resp. 1e-6 relative: the lexicographic problem is ill-conditioned,
the reference itself needs a slack of 1e-10 to be solvable by quadprog).

Random problems have every datum exactly representable in float32, so that a degenerate
construction (parallel, antiparallel or duplicate rows via power-of-two scalings, zero rows,
``lb == ub``, rows through one point) is degenerate in both precisions. Problems are solved in
batches of ``B = 256`` under ``jit(vmap)``, one compilation per (m, dtype).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import quadprog
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import linprog, nnls

from cbfkit_mj.qp import (
    INACCURATE,
    INFEASIBLE,
    SOLVED,
    QPStatus,
    exact,
    solve_qp,
    solve_qp_batched,
    validate_qp,
)
from cbfkit_mj.qp.exact import candidate_count, least_violation

B = 256
K = 5
KINDS = (
    "generic",
    "parallel",
    "antiparallel",
    "duplicate",
    "zero",
    "tight",
    "equal",
    "infbox",
    "through",
    "infeasible",
)


# --------------------------------------------------------------------------- references
def _rows(P, G, h, lb, ub):
    m = P.shape[0]
    A, b = [G], [h]
    if ub is not None:
        A.append(np.eye(m))
        b.append(ub)
    if lb is not None:
        A.append(-np.eye(m))
        b.append(-lb)
    A, b = np.concatenate(A), np.concatenate(b)
    keep = np.isfinite(b)
    return A[keep], b[keep]


def quadprog_solve(P, q, G, h, lb, ub):
    """float64 QP reference; None if quadprog finds it infeasible. Coordinates with
    ``lb == ub`` are substituted first (quadprog fails on some of those)."""
    m = P.shape[0]
    fixed = np.zeros(m, bool) if lb is None or ub is None else (lb == ub)
    u = np.where(fixed, 0.0 if lb is None else np.where(fixed, lb, 0.0), 0.0)
    free = ~fixed
    Ps = 0.5 * (P + P.T)
    A, b = _rows(
        P,
        G,
        h,
        None if lb is None else np.where(fixed, -np.inf, lb),
        None if ub is None else np.where(fixed, np.inf, ub),
    )
    b = b - A[:, fixed] @ u[fixed]
    A = A[:, free]
    zero = np.linalg.norm(A, axis=1) == 0
    if np.any(b[zero] < -1e-12 * (1 + np.abs(b[zero]))):
        return None
    A, b = A[~zero], b[~zero]
    if not free.any():
        return u
    Pf = Ps[np.ix_(free, free)]
    qf = q[free] + Ps[np.ix_(free, fixed)] @ u[fixed]
    if A.shape[0] == 0:
        u[free] = np.linalg.solve(Pf, -qf)
        return u
    try:
        u[free] = quadprog.solve_qp(Pf, -qf, -A.T, -b, 0)[0]
    except ValueError:
        return None
    return u


def minimax(G, h, lb, ub):
    """``min t s.t. G u - t <= h, box`` by HiGHS (``-inf`` if unbounded)."""
    k, m = G.shape
    bounds = [
        (
            None if lb is None or not np.isfinite(lb[i]) else lb[i],
            None if ub is None or not np.isfinite(ub[i]) else ub[i],
        )
        for i in range(m)
    ]
    res = linprog(
        np.r_[np.zeros(m), 1.0],
        A_ub=np.c_[G, -np.ones(k)],
        b_ub=h,
        bounds=bounds + [(None, None)],
        method="highs",
    )
    return res.x[-1] if res.status == 0 else -np.inf


def reference(P, q, G, h, lb, ub):
    """``(u_ref, feasible, t*)``: the QP solution if feasible, else the fallback's reference."""
    u = quadprog_solve(P, q, G, h, lb, ub)
    if u is not None:
        return u, True, -np.inf
    t = minimax(G, h, lb, ub)
    scale = 1.0 + np.max(np.abs(h))
    feasible = t <= 1e-9 * scale  # degenerate (e.g. a single point): quadprog needs some slack
    for slack in (1e-12, 1e-10, 1e-9, 1e-8):
        u = quadprog_solve(P, q, G, h + (0.0 if feasible else t) + slack * scale, lb, ub)
        if u is not None:
            break
    return u, feasible, t


# --------------------------------------------------------------------------- random problems
def _f32(x):
    return np.asarray(x, np.float32).astype(np.float64)


def random_qp(rng, m, kind, k=K):
    """One QP of shapes (m, k) with box arrays (entries may be inf); data float32-exact."""
    L = rng.normal(size=(m, m))
    P = _f32(L @ L.T + rng.uniform(0.05, 1.0) * np.eye(m))
    q = _f32(rng.normal(size=m) * rng.choice([0.3, 1.0, 3.0]))
    G = _f32(rng.normal(size=(k, m)))
    h = _f32(rng.normal(size=k) + rng.uniform(0.0, 1.5))
    half, centre = rng.uniform(0.2, 2.0, size=m), rng.normal(size=m) * 0.3
    lb, ub = _f32(centre - half), _f32(centre + half)
    i, j = rng.choice(k, 2, replace=False)
    pow2 = float(rng.choice([0.25, 0.5, 2.0, 4.0]))
    if kind == "parallel":
        G[j] = G[i] * pow2
    elif kind == "antiparallel":
        G[j] = -G[i] * pow2
    elif kind == "duplicate":
        G[j], h[j] = G[i], h[i]
    elif kind == "zero":
        G[i], h[i] = 0.0, abs(h[i])
    elif kind == "tight":
        lb[i % m] = _f32(ub[i % m] - 1e-3)
    elif kind == "equal":
        lb[i % m] = ub[i % m]
    elif kind == "infbox":
        lb = np.where(rng.random(m) < 0.5, -np.inf, lb)
        ub = np.where(rng.random(m) < 0.5, np.inf, ub)
    elif kind == "through":  # m + 1 rows through one point p: a degenerate vertex
        p = np.round(rng.normal(size=m) * 16) / 64
        v = rng.normal(size=m)
        rows = np.round(rng.normal(size=(m + 1, m)) * 16) / 16
        G[: m + 1] = np.where((rows @ v < 0)[:, None], -rows, rows)  # the cone holds -v
        h = _f32(G @ p + np.abs(rng.normal(size=k)))
        h[: m + 1] = G[: m + 1] @ p
    elif kind == "collinear":  # every row a multiple of one: without a box the LP holds lines
        G[:] = G[0] * np.array([1.0, -2.0, 0.5, 4.0, -0.25])[:k, None]
    elif kind == "infeasible":
        G[j] = -G[i] * pow2
        h[i], h[j] = _f32(-abs(h[i]) - 0.5), _f32(-abs(h[j]) - 0.5)
    return P, q, G, h, lb, ub


@functools.cache
def problem_set(m, n_batches, seed):
    """``n_batches * B`` problems cycling through KINDS, stacked, with float64 references."""
    rng = np.random.default_rng(seed)
    n = n_batches * B
    kinds = [KINDS[i % len(KINDS)] for i in range(n)]
    probs = [random_qp(rng, m, kind) for kind in kinds]
    data = tuple(np.stack([p[a] for p in probs]) for a in range(6))
    refs = [reference(*p) for p in probs]
    return kinds, data, refs


@functools.cache
def _batched(backend, **options):
    if options:
        from cbfkit_mj.qp import osqp_backend, qpax_backend

        fn = {"qpax": qpax_backend.solve_qpax, "osqp": osqp_backend.solve_osqp}[backend]
        one = functools.partial(fn, **options)
        return jax.jit(jax.vmap(lambda *a: one(*a)))
    return jax.jit(functools.partial(solve_qp_batched, backend=backend))


def run_batched(data, dtype, backend="exact", **options):
    fn = _batched(backend, **options)
    us, sts = [], []
    for s in range(0, data[0].shape[0], B):
        chunk = [None if a is None else jnp.asarray(a[s : s + B], dtype) for a in data]
        u, status = fn(*chunk)
        assert u.dtype == dtype
        us.append(np.asarray(u, np.float64))
        sts.append(jax.tree.map(np.asarray, status))
    return np.concatenate(us), QPStatus(*(np.concatenate(x) for x in zip(*sts, strict=True)))


def cost(P, q, u):
    return 0.5 * u @ P @ u + q @ u


def check_against_reference(kinds, data, refs, u, status, tol_u, tol_t, tol_c):
    """Assert the accuracy contract; returns the number of (feasible, infeasible) problems."""
    assert np.all(np.isfinite(u))
    n_feas = n_inf = 0
    P, q, G, h, lb, ub = data
    for n, (ref, feasible, t) in enumerate(refs):
        assert ref is not None, (n, kinds[n])
        un = u[n]
        assert np.all(un >= lb[n]) and np.all(un <= ub[n]), (n, kinds[n], "box")
        if feasible:
            n_feas += 1
            err = np.max(np.abs(un - ref)) / (1 + np.max(np.abs(ref)))
            assert err <= tol_u, (n, kinds[n], err)
            assert status.status[n] == SOLVED, (n, kinds[n])
        else:
            n_inf += 1
            assert status.status[n] == INFEASIBLE, (n, kinds[n])
            dv = (np.max(G[n] @ un - h[n]) - t) / (1 + np.max(np.abs(h[n])))
            assert abs(dv) <= tol_t, (n, kinds[n], dv)
            c_ref = cost(P[n], q[n], ref)
            assert cost(P[n], q[n], un) - c_ref <= tol_c * (1 + abs(c_ref)), (n, kinds[n])
            assert np.isclose(
                status.residual[n], max(t, 0.0), rtol=1e-4, atol=tol_t * (1 + np.max(np.abs(h[n])))
            )
    return n_feas, n_inf


# --------------------------------------------------------------------------- exact backend
CASES = [(1, 1), (2, 4), (3, 2)]  # (m, batches of 256): 1792 problems per precision


@pytest.mark.parametrize(("m", "n_batches"), CASES)
def test_exact_matches_reference_float32(m, n_batches):
    kinds, data, refs = problem_set(m, n_batches, seed=m)
    u, status = run_batched(data, jnp.float32)
    n_feas, n_inf = check_against_reference(
        kinds, data, refs, u, status, tol_u=1e-6, tol_t=2e-5, tol_c=5e-5
    )
    assert n_feas > 0.3 * len(refs) and n_inf > 0.1 * len(refs)
    assert np.all(status.iterations == candidate_count(m, K))


@pytest.mark.parametrize(("m", "n_batches"), CASES)
def test_exact_matches_reference_float64(m, n_batches):
    kinds, data, refs = problem_set(m, n_batches, seed=m)
    with jax.enable_x64(True):
        u, status = run_batched(data, jnp.float64)
    check_against_reference(kinds, data, refs, u, status, tol_u=1e-10, tol_t=1e-12, tol_c=1e-6)


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_exact_without_box_rows(dtype):
    """lb = ub = None: the minimax LP may hold lines (antiparallel rows): flats are needed."""
    rng = np.random.default_rng(7)
    kinds = [
        ("generic", "parallel", "duplicate", "collinear", "infeasible")[i % 5] for i in range(B)
    ]
    probs = [random_qp(rng, 2, kind, k=3) for kind in kinds]
    data = [np.stack([p[a] for p in probs]) for a in range(4)]
    refs = [reference(*p[:4], None, None) for p in probs]
    with jax.enable_x64(dtype == "float64"):
        u, status = run_batched([*data, None, None], jnp.dtype(dtype))
    box = [np.full((B, 2), -np.inf), np.full((B, 2), np.inf)]
    tol = (1e-6, 2e-5, 5e-5) if dtype == "float32" else (1e-10, 1e-12, 1e-6)
    n_feas, n_inf = check_against_reference(kinds, [*data, *box], refs, u, status, *tol)
    assert n_feas > 50 and n_inf > 50


def test_exact_box_only_and_one_sided():
    P = jnp.array([[2.0, 0.5], [0.5, 1.0]])
    q = jnp.array([-4.0, 3.0])
    G, h = jnp.zeros((0, 2)), jnp.zeros((0,))
    lb, ub = jnp.array([-1.0, -1.0]), jnp.array([1.0, 1.0])
    u, status = jax.jit(solve_qp)(P, q, G, h, lb, ub)
    ref = quadprog_solve(*(np.asarray(x, float) for x in (P, q, G, h, lb, ub)))
    np.testing.assert_allclose(u, ref, atol=1e-6)
    assert status.status == SOLVED and status.residual == 0
    u, status = solve_qp(P, q, jnp.array([[1.0, 1.0]]), jnp.array([0.5]), lb=None, ub=ub)
    ref = quadprog_solve(
        np.asarray(P, float),
        np.asarray(q, float),
        np.array([[1.0, 1.0]]),
        np.array([0.5]),
        None,
        np.asarray(ub, float),
    )
    np.testing.assert_allclose(u, ref, atol=1e-6)


def test_exact_fallback_closed_form():
    """Two contradictory half-planes u1 <= -1, u1 >= 1: t* = 1 on the line u1 = 0; the cost
    (u2 - 0.3)^2 + ... picks u2 = 0.3 on it; a box cuts u2 to 0.2. A third row u2 <= -1
    (violation u2 + 1 <= t* = 1 on the face) leaves the face {u1 = 0, u2 <= 0}, whose cheapest
    point (0, 0) is a vertex of two difference rows. (One batch: the two-row cases get a zero
    third row 0 u <= 1 and an infinite box.)"""
    P, q = jnp.eye(2), jnp.array([-5.0, -0.3])
    G = jnp.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 0.0]])
    G3 = G.at[2, 1].set(1.0)
    h, h3 = jnp.array([-1.0, -1.0, 1.0]), jnp.array([-1.0, -1.0, -1.0])
    inf = jnp.full(2, jnp.inf)
    cases = [
        (G, h, -inf, inf),
        (G, h, jnp.array([-2.0, -2.0]), jnp.array([2.0, 0.2])),
        (G3, h3, -inf, inf),
    ]
    stack = lambda xs: jnp.stack(xs)
    u, status = jax.jit(jax.vmap(solve_qp, in_axes=(None, None, 0, 0, 0, 0)))(
        P, q, *map(stack, zip(*cases, strict=True))
    )
    np.testing.assert_allclose(u, [[0.0, 0.3], [0.0, 0.2], [0.0, 0.0]], atol=1e-6)
    assert np.all(status.status == INFEASIBLE)
    np.testing.assert_allclose(status.residual, 1.0, rtol=1e-6)
    np.testing.assert_allclose(jax.jit(least_violation)(P, q, G, h), [0.0, 0.3], atol=1e-6)


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_exact_rounding_scale_regressions(dtype):
    """Two degenerate cases found by random testing. (a) m = 1, two rows through the origin and
    u0 = 0.7: u = 0 exactly (the vertex b / a, not u0 minus a step). (b) u0 = (100, 0) far away:
    the vertex of u1 - u2 <= 1, u1 + u2 <= 1 + 1e-4 is cheaper but violates u1 <= 1 by 5e-5,
    far above the rounding of a vertex (which must not be measured against |u0|); the answer is
    (1, 0)."""
    with jax.enable_x64(dtype == "float64"):
        dt = jnp.dtype(dtype)
        fn = jax.jit(solve_qp)
        u, status = fn(
            jnp.ones((1, 1), dt),
            jnp.array([-0.7], dt),
            jnp.array([[0.25], [1.1875]], dt),
            jnp.zeros(2, dt),
            jnp.array([-0.5], dt),
            jnp.array([0.6], dt),
        )
        assert float(u[0]) == 0.0 and status.status == SOLVED
        if dtype == "float64":  # (b) is a float32 case: in float64 the margin is 1e8 eps
            return
        P, q = jnp.eye(2, dtype=dt), jnp.array([-100.0, 0.0], dt)
        G = jnp.array([[1.0, 0.0], [1.0, -1.0], [1.0, 1.0]], dt)
        h = jnp.array([1.0, 1.0, 1.0 + 1e-4], dt)
        u, status = fn(P, q, G, h, -10 * jnp.ones(2, dt), 10 * jnp.ones(2, dt))
        np.testing.assert_allclose(u, [1.0, 0.0], atol=1e-6)
        assert status.status == SOLVED and float(status.residual) <= 1e-6


def test_exact_under_transformations():
    """The vmap rule (batch axis moved last) agrees with one-by-one solves, also nested, in a
    cond branch under vmap, and with P and the box shared (unbatched, as in a controller); jvp
    and grad go through the plain implementation: with one active row a'u <= b and P = I,
    du/dq = -(I - a a' / |a|^2)."""
    rng = np.random.default_rng(3)
    probs = [random_qp(rng, 2, ("generic", "infeasible", "parallel")[i % 3], k=2) for i in range(8)]
    sub = [jnp.asarray(np.stack([p[a] for p in probs]), jnp.float32) for a in range(6)]
    one = jax.jit(solve_qp)
    u_one = np.stack([np.asarray(one(*(a[i] for a in sub))[0]) for i in range(8)])
    u_vmap, st_vmap = jax.jit(jax.vmap(solve_qp))(*sub)
    np.testing.assert_allclose(u_vmap, u_one, atol=1e-6)
    assert 0 < int(np.sum(st_vmap.status == INFEASIBLE)) < 8
    # nested vmap of a cond branch, with P and the box shared (closed over, unbatched)
    P0, lb0, ub0 = sub[0][0], sub[4][0], sub[5][0]

    def branch(q, G, h):
        return jax.lax.cond(
            q[0] > 0, lambda: jnp.zeros(2), lambda: solve_qp(P0, q, G, h, lb0, ub0)[0]
        )

    pairs = [a.reshape(2, 4, *a.shape[1:]) for a in sub[1:4]]
    u_nested = np.asarray(jax.jit(jax.vmap(jax.vmap(branch)))(*pairs)).reshape(8, 2)
    u_shared = np.stack(
        [np.asarray(one(P0, sub[1][i], sub[2][i], sub[3][i], lb0, ub0)[0]) for i in range(8)]
    )
    np.testing.assert_allclose(
        u_nested, np.where(np.asarray(sub[1][:, :1]) > 0, 0.0, u_shared), atol=1e-6
    )

    a = jnp.array([1.0, 2.0])
    P, G, h = jnp.eye(2), a[None], jnp.array([0.5])
    lb, ub = -5 * jnp.ones(2), 5 * jnp.ones(2)
    jac_ref = -(np.eye(2) - np.outer(a, a) / 5.0)
    qs = jnp.array([[-1.0, -1.0], [-2.0, 0.5], [-0.5, -3.0]])  # a'(-q) > 0.5: the row is active
    u_of_q = lambda q: solve_qp(P, q, G, h, lb, ub)[0]
    for jac in (jax.jacfwd(u_of_q), jax.jacrev(u_of_q)):
        np.testing.assert_allclose(jax.jit(jax.vmap(jac))(qs), np.stack([jac_ref] * 3), atol=1e-5)


# --------------------------------------------------------------------------- hypothesis
finite = st.floats(-3.0, 3.0, allow_nan=False, allow_subnormal=False, width=32)


@st.composite
def qp_problem(draw, m):
    """A QP (m, K) with optional zero / duplicate / antiparallel rows and degenerate boxes."""
    L = np.array(draw(st.lists(finite, min_size=m * m, max_size=m * m))).reshape(m, m)
    P = _f32(L @ L.T + draw(st.floats(0.05, 1.0)) * np.eye(m))
    q = _f32(draw(st.lists(finite, min_size=m, max_size=m)))
    G = _f32(np.array(draw(st.lists(finite, min_size=K * m, max_size=K * m))).reshape(K, m))
    h = _f32(draw(st.lists(finite, min_size=K, max_size=K)))
    for r in range(1, K):
        op = draw(st.sampled_from(["keep", "keep", "zero", "duplicate", "antiparallel"]))
        if op == "zero":
            G[r] = 0.0
        elif op == "duplicate":
            G[r], h[r] = G[r - 1], h[r - 1]
        elif op == "antiparallel":
            G[r] = -2.0 * G[r - 1]
    centre = np.array(draw(st.lists(finite, min_size=m, max_size=m)))
    half = np.array(
        draw(st.lists(st.sampled_from([0.0, 1e-3, 0.5, 2.0, np.inf]), min_size=m, max_size=m))
    )
    return P, q, G, h, _f32(centre - half), _f32(centre + half)


def _solve_one(problem, dtype):
    """Solve one problem through the compiled batch of B (padded with copies)."""
    data = [np.repeat(np.asarray(a)[None], B, axis=0) for a in problem]
    u, status = run_batched(data, dtype)
    return u[0], jax.tree.map(lambda x: x[0], status)


@settings(deadline=None, max_examples=40, derandomize=True)
@given(st.sampled_from([1, 2, 3]).flatmap(lambda m: qp_problem(m)))
def test_property_kkt_and_box(problem):
    """Feasible: the KKT conditions hold at u (float64). Always: u in the box, never NaN,
    residual = max violation; float32 agrees with float64 on feasible problems."""
    P, q, G, h, lb, ub = problem
    with jax.enable_x64(True):
        u, status = _solve_one(problem, jnp.float64)
    assert np.all(np.isfinite(u)) and np.all(u >= lb) and np.all(u <= ub)
    A, b = _rows(P, G, h, lb, ub)
    viol = A @ u - b
    np.testing.assert_allclose(status.residual, max(0.0, viol.max(initial=0.0)), atol=1e-12)
    scale = 1 + np.max(np.abs(b)) + np.max(np.abs(A)) * np.max(np.abs(u))
    if status.status == SOLVED:
        assert viol.max(initial=0.0) <= 1e-12 * scale  # primal feasible
        active = viol >= -1e-9 * scale
        grad = P @ u + q
        if active.any():  # dual feasible + stationary: nu >= 0 with grad + A_act' nu = 0
            _, res = nnls(A[active].T, -grad)
        else:
            res = np.linalg.norm(grad)
        assert res <= 1e-8 * (1 + np.abs(P).max() * np.abs(u).max() + np.abs(q).max())
    else:
        assert status.status == INFEASIBLE
        t = minimax(G, h, lb, ub)
        assert t > 0 and np.isclose(status.residual, t, rtol=1e-9, atol=1e-9 * scale)
    u32, status32 = _solve_one(problem, jnp.float32)
    assert np.all(np.isfinite(u32)) and np.all(u32 >= _f32(lb)) and np.all(u32 <= _f32(ub))
    if status.status == SOLVED and status32.status == SOLVED:
        assert np.max(np.abs(u32 - u)) <= 1e-3 * (1 + np.max(np.abs(u)))


# --------------------------------------------------------------------------- iterative backends
def _well_conditioned(seed):
    rng = np.random.default_rng(seed)
    probs = [random_qp(rng, 2, "generic" if i % 4 else "infeasible") for i in range(B)]
    data = tuple(np.stack([p[a] for p in probs]) for a in range(6))
    return data, [reference(*p) for p in probs]


@pytest.mark.parametrize(("backend", "options", "tol"), [("qpax", {}, 1e-5), ("osqp", {}, 5e-2)])
def test_iterative_backends_agree_with_reference(backend, options, tol):
    """qpax (solver_tol 1e-5) to 1e-5; jaxopt OSQP at its defaults (tol 1e-3 on the
    residuals) to 5e-2 in u. Clearly infeasible problems (t* > 1e-2) give the exact fallback."""
    data, refs = _well_conditioned(11)
    u, status = run_batched(data, jnp.float32, backend, **options)
    assert np.all(np.isfinite(u))
    u_exact, _ = run_batched(data, jnp.float32, "exact")
    n_inf = 0
    for n, (ref, feasible, t) in enumerate(refs):
        assert np.all(u[n] >= data[4][n]) and np.all(u[n] <= data[5][n])
        if feasible:
            assert status.status[n] in (SOLVED, INACCURATE)
            assert np.max(np.abs(u[n] - ref)) <= tol * (1 + np.max(np.abs(ref))), n
        elif t > 1e-2:
            n_inf += 1
            assert status.status[n] == INFEASIBLE, n
            np.testing.assert_allclose(u[n], u_exact[n], atol=1e-6)
    assert n_inf > 20
    assert np.mean(status.status[[f for _, f, _ in refs]] == SOLVED) > 0.95


def test_qpax_never_reports_a_short_iterate_as_solved():
    """CBF-QPs of the paper's unicycle example (rows scaled ~100 times the box): 30 interior-point
    iterations leave feasible iterates far from the optimum, and qpax stalls on two of them at
    any cap (duality gap ~5): the gap flags those INACCURATE; SOLVED only with the optimum
    (quadprog)."""
    P, lb, ub = np.diag([1.0, 0.1]), np.array([-1.0, -np.pi]), np.array([1.0, np.pi])
    q = np.array([[-1.96091938, 0.05975951], [-4.43119669, 0.01204944], [-1.15322423, 0.03633937]])
    G = np.array(
        [
            [[-1.04290581, -5.30038929], [-1.62633061, 0.0]],
            [[0.31362092, 5.41701698], [-1.84290576, 0.0]],
            [[-3.45831275, -4.66277981], [-1.37139773, 0.0]],
        ]
    )
    h = np.array([[98.43094635, 0.33876219], [89.02298737, 0.15092459], [117.85659027, 0.52981704]])
    refs = np.stack([quadprog_solve(P, q[i], G[i], h[i], lb, ub) for i in range(3)])
    from cbfkit_mj.qp.qpax_backend import solve_qpax

    for max_iter in (30, 100):
        fn = jax.jit(
            jax.vmap(
                functools.partial(solve_qpax, max_iter=max_iter),
                in_axes=(None, 0, 0, 0, None, None),
            )
        )
        u, status = fn(*(jnp.asarray(a, jnp.float32) for a in (P, q, G, h, lb, ub)))
        err = np.max(np.abs(np.asarray(u) - refs), axis=1)
        assert np.all((status.status == SOLVED) == (err <= 1e-4)), (max_iter, err, status)
        assert np.all((status.status == INACCURATE) == (err > 1e-2)), (max_iter, err, status)
        assert np.sum(status.status == SOLVED) == (0 if max_iter == 30 else 1)


def test_qpax_more_than_three_inputs():
    rng = np.random.default_rng(5)
    m = 4
    L = rng.normal(size=(m, m))
    P, q = L @ L.T + np.eye(m), rng.normal(size=m)
    G, h = rng.normal(size=(3, m)), rng.uniform(0.1, 1.0, size=3)
    lb, ub = -np.ones(m), np.ones(m)
    qpax_solve = jax.jit(functools.partial(solve_qp, backend="qpax"))
    u, status = qpax_solve(P, q, G, h, lb, ub)
    np.testing.assert_allclose(u, quadprog_solve(P, q, G, h, lb, ub), atol=1e-4)
    assert status.status == SOLVED
    # g u <= -1 and -g u <= -1 (t* = 1) and a zero row 0 u <= 1, so that the shapes stay
    G2 = np.concatenate([G[:1], -G[:1], np.zeros((1, m))])
    u, status = qpax_solve(P, q, G2, np.array([-1.0, -1.0, 1.0]), lb, ub)
    assert status.status == INFEASIBLE and np.all(np.isfinite(u))
    assert np.all(np.abs(u) <= 1) and abs(float(status.residual) - 1.0) <= 1e-2
    with pytest.raises(ValueError, match="m <= 3"):
        solve_qp(P, q, G, h, lb, ub, backend="exact")


# --------------------------------------------------------------------------- edges
def test_validate_qp_names_field_and_value():
    P, q, G, h = np.eye(2), np.zeros(2), np.ones((1, 2)), np.ones(1)
    validate_qp(P, q, G, h, -np.ones(2), np.array([1.0, np.inf]))
    with pytest.raises(ValueError, match="P must be positive definite.*-1"):
        validate_qp(np.diag([1.0, -1.0]), q, G, h)
    with pytest.raises(ValueError, match="P must be symmetric"):
        validate_qp(np.array([[1.0, 2.0], [0.0, 1.0]]), q, G, h)
    with pytest.raises(ValueError, match="q must be finite.*nan"):
        validate_qp(P, np.array([0.0, np.nan]), G, h)
    with pytest.raises(ValueError, match=r"G must have shape \(k, 2\), got shape \(1, 3\)"):
        validate_qp(P, q, np.ones((1, 3)), h)
    with pytest.raises(ValueError, match=r"h must have shape \(1\)"):
        validate_qp(P, q, G, np.ones(2))
    with pytest.raises(ValueError, match=r"lb must be <= ub, got lb\[1\]=2.0 > ub\[1\]=1.0"):
        validate_qp(P, q, G, h, np.array([0.0, 2.0]), np.ones(2))


def test_solve_qp_static_checks_and_dtypes():
    P, q, G, h = jnp.eye(2), jnp.ones(2), jnp.ones((1, 2)), jnp.ones(1)
    with pytest.raises(ValueError, match="backend must be one of"):
        solve_qp(P, q, G, h, backend="cvxpy")
    with pytest.raises(ValueError, match=r"q must have shape \(2,\), got shape \(3,\)"):
        solve_qp(P, jnp.ones(3), G, h)
    u, status = solve_qp(P, q, G, h)
    assert u.dtype == jnp.float32 and status.status.dtype == jnp.int32
    assert status.iterations.dtype == jnp.int32 and status.residual.dtype == jnp.float32
    with jax.enable_x64(True):
        u64, _ = solve_qp(np.eye(2), np.ones(2), np.ones((1, 2)), np.ones(1))
        assert u64.dtype == jnp.float64


@pytest.mark.parametrize("n_bad", [0, 5, 200])
def test_exact_batched_fallback_branches_give_the_per_problem_answers(n_bad):
    """A batch of 256 CBF-sized QPs (m = 2, 6 rows, box) of which ``n_bad`` are infeasible: the
    batched solve (none / a gathered few / the whole batch through the fallback) equals each
    problem solved alone, bit for bit, with the infeasible ones flagged."""
    rng = np.random.default_rng(7)
    n, k = 256, 6
    G = rng.normal(size=(n, k, 2)).astype(np.float32)
    h = rng.uniform(0.1, 1.0, size=(n, k)).astype(np.float32)
    bad = rng.choice(n, size=n_bad, replace=False)
    # infeasible: two opposite rows that cannot both hold (g'u <= -1 and -g'u <= -1)
    G[bad, 1] = -G[bad, 0]
    h[bad, 0] = h[bad, 1] = -1.0
    P = np.tile(np.eye(2, dtype=np.float32), (n, 1, 1))
    q = rng.normal(size=(n, 2)).astype(np.float32)
    lim = np.array([1.0, 2.0], np.float32)

    def solve(P, q, G, h):
        return solve_qp(P, q, G, h, -lim, lim, backend="exact")

    u, st = jax.jit(jax.vmap(solve))(P, q, G, h)
    one = jax.jit(solve)
    for i in range(n):
        ui, si = one(P[i], q[i], G[i], h[i])
        np.testing.assert_array_equal(np.asarray(u[i]), np.asarray(ui), err_msg=str(i))
        assert int(st.status[i]) == int(si.status)
    assert int(np.sum(np.asarray(st.status) == INFEASIBLE)) == n_bad


@pytest.mark.parametrize("n_hard", [0, 1, 128, 129, 512])
def test_exact_two_stage_batches_give_the_per_problem_answers(n_hard):
    """A batch of 512 CBF-sized QPs of which ``n_hard`` have an unconstrained minimiser outside
    some row or bound (a few of them infeasible), the others strictly inside: the two-stage
    batched solve (u0 alone / the hard ones gathered into a quarter batch / the whole batch)
    returns each problem's own answer, status and residual bit for bit, and u0 where it is
    strictly feasible."""
    assert exact.SPLIT_MIN_BATCH <= 512 and 512 // exact.SPLIT_FRACTION == 128
    rng = np.random.default_rng(11)
    n, k = 512, 6
    G = rng.normal(size=(n, k, 2)).astype(np.float32)
    h = rng.uniform(3.0, 4.0, size=(n, k)).astype(np.float32)
    q = rng.uniform(-0.2, 0.2, size=(n, 2)).astype(np.float32)  # |u0| < 0.3: inside
    hard = rng.choice(n, size=n_hard, replace=False)
    # |u0_0| > 1 = lim[0]: outside the box
    q[hard, 0] = (rng.choice([-1.0, 1.0], n_hard) * rng.uniform(1.5, 3.0, n_hard)).astype(
        np.float32
    )
    h[hard, 0] = rng.uniform(-0.5, 0.5, size=n_hard).astype(np.float32)
    bad = hard[: n_hard // 8]
    G[bad, 1] = -G[bad, 0]
    h[bad, 0] = h[bad, 1] = -1.0
    P = np.tile(np.eye(2, dtype=np.float32), (n, 1, 1))
    lim = np.array([1.0, 2.0], np.float32)

    def solve(P, q, G, h):
        return solve_qp(P, q, G, h, -lim, lim, backend="exact")

    u, st = jax.jit(jax.vmap(solve))(P, q, G, h)
    one = jax.jit(solve)
    easy = np.setdiff1d(np.arange(n), hard)
    for i in np.concatenate([hard, easy[:16]]):
        ui, si = one(P[i], q[i], G[i], h[i])
        np.testing.assert_array_equal(np.asarray(u[i]), np.asarray(ui), err_msg=str(i))
        assert int(st.status[i]) == int(si.status), i
        assert float(st.residual[i]) == float(si.residual), i
    np.testing.assert_array_equal(np.asarray(u)[easy], -q[easy])
    status = np.asarray(st.status)
    assert np.all(status[bad] == INFEASIBLE) and np.all(status[easy] == SOLVED)
