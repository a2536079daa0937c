"""Status and fallback shared by the iterative backends (qpax, osqp).

An iterative solver's own convergence flag is not trusted (qpax's is unreliable in float32,
jaxopt's OSQP checks no infeasibility under ``jit``). Instead the returned iterate is clipped to
the box and its constraint violation ``r`` measured:

- ``r <= feas_tol``: ``SOLVED``, or ``INACCURATE`` where the backend passes an ``optimal`` flag
  that is False (qpax: a duality gap too large for the iterate to be the optimum);
- otherwise the least-violating point is computed; if even it violates by more than
  ``feas_tol`` the problem is infeasible: that point is returned with ``INFEASIBLE``;
- else the problem is feasible and the solver fell short: its iterate, ``INACCURATE``.

For ``m <= 3`` the least-violating point is the exact one of :mod:`cbfkit_mj.qp.exact`. For
``m > 3`` it is the elastic QP ``min 1/2 u'Pu + q'u + rho t + 1/2 t^2  s.t.  G u - t <= h,
t >= 0, box`` solved by the same backend, with ``rho = 1e4 (1 + max|P| + max|q|)``: it minimises
the largest violation only approximately (exactly as ``rho -> inf``).
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
from jax import Array

from cbfkit_mj.qp.status import INACCURATE, INFEASIBLE, SOLVED, QPStatus, constraint_violation

RawSolver = Callable[..., tuple[Array, Array]]  # (P, q, G, h, lb, ub) -> (u, iterations)


def feasibility_tolerance(
    G: Array, h: Array, lb: Array | None, ub: Array | None, rel_tol: float
) -> Array:
    """``rel_tol * (1 + largest finite |h|, |lb|, |ub|, and |G| row sum)``: scale of the rows."""
    parts = [jnp.zeros((), G.dtype)]
    if G.shape[0]:
        parts += [jnp.max(jnp.abs(h)), jnp.max(jnp.sum(jnp.abs(G), axis=1))]
    for v in (lb, ub):
        if v is not None:
            parts.append(jnp.max(jnp.where(jnp.isfinite(v), jnp.abs(v), 0.0)))
    return rel_tol * (1.0 + jnp.max(jnp.stack(parts)))


def _clip(u, lb, ub):
    if lb is not None:
        u = jnp.maximum(u, lb)
    if ub is not None:
        u = jnp.minimum(u, ub)
    return u


def _elastic(raw: RawSolver, P, q, G, h, lb, ub) -> Array:
    m, k = P.shape[0], G.shape[0]
    dtype = P.dtype
    rho = 1e4 * (1.0 + jnp.max(jnp.abs(P)) + jnp.max(jnp.abs(q)))
    Pa = jnp.zeros((m + 1, m + 1), dtype).at[:m, :m].set(P).at[m, m].set(1.0)
    qa = jnp.concatenate([q, rho[None]])
    Ga = jnp.concatenate(
        [
            jnp.concatenate([G, -jnp.ones((k, 1), dtype)], 1),
            jnp.zeros((1, m + 1), dtype).at[0, m].set(-1.0),
        ],
        0,
    )
    ha = jnp.concatenate([h, jnp.zeros((1,), dtype)])
    inf = jnp.full((1,), jnp.inf, dtype)
    lba = None if lb is None else jnp.concatenate([lb, -inf])
    uba = None if ub is None else jnp.concatenate([ub, inf])
    ua, _ = raw(Pa, qa, Ga, ha, lba, uba)
    return ua[:m]


def least_violation_point(raw: RawSolver, P, q, G, h, lb, ub) -> Array:
    """Box-feasible point minimising ``max(G u - h)`` (then cost): exact for ``m <= 3``."""
    if P.shape[0] <= 3:
        from cbfkit_mj.qp.exact import least_violation

        return least_violation(P, q, G, h, lb, ub)
    u = _elastic(raw, P, q, G, h, lb, ub)
    return _clip(jnp.where(jnp.isfinite(u), u, 0.0), lb, ub)


def finish(
    raw: RawSolver,
    u: Array,
    iterations: Array,
    P,
    q,
    G,
    h,
    lb,
    ub,
    rel_tol: float,
    optimal: Array | None = None,
) -> tuple[Array, QPStatus]:
    """Turn a raw iterate ``u (m,)`` into ``(u, QPStatus)`` by the rules of the module docstring;
    ``optimal ()`` bool (or None: not checked) is the backend's own optimality certificate."""
    u = _clip(jnp.where(jnp.isfinite(u), u, 0.0), lb, ub)
    tol = feasibility_tolerance(G, h, lb, ub, rel_tol)
    r = constraint_violation(u, G, h, lb, ub)
    ok = r <= tol

    def fallback():
        uf = least_violation_point(raw, P, q, G, h, lb, ub)
        rf = constraint_violation(uf, G, h, lb, ub)
        infeasible = rf > tol
        return jnp.where(infeasible, uf, u), infeasible

    u_out, infeasible = jax.lax.cond(ok, lambda: (u, jnp.bool_(False)), fallback)
    solved = SOLVED if optimal is None else jnp.where(optimal, SOLVED, INACCURATE)
    status = jnp.where(ok, solved, jnp.where(infeasible, INFEASIBLE, INACCURATE))
    return u_out, QPStatus(
        status.astype(jnp.int32),
        jnp.asarray(iterations, jnp.int32),
        constraint_violation(u_out, G, h, lb, ub),
    )
