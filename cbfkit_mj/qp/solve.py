"""The one QP entry point: ``solve_qp`` dispatches to a backend by name."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import Array

from cbfkit_mj._validate import one_of
from cbfkit_mj.qp.status import QPStatus

BACKENDS = ("exact", "qpax", "osqp")


def _check_shapes(P, q, G, h, lb, ub):
    if P.ndim != 2 or P.shape[0] != P.shape[1] or P.shape[0] < 1:
        raise ValueError(f"P must have shape (m, m) with m >= 1, got shape {P.shape}")
    m = P.shape[0]
    if q.shape != (m,):
        raise ValueError(f"q must have shape ({m},), got shape {q.shape}")
    if G.ndim != 2 or G.shape[1] != m:
        raise ValueError(f"G must have shape (k, {m}), got shape {G.shape}")
    if h.shape != (G.shape[0],):
        raise ValueError(f"h must have shape ({G.shape[0]},), got shape {h.shape}")
    for name, v in (("lb", lb), ("ub", ub)):
        if v is not None and v.shape != (m,):
            raise ValueError(f"{name} must have shape ({m},), got shape {v.shape}")


def _as_float(*arrays):
    present = [a for a in arrays if a is not None]
    dtype = jnp.result_type(*present, jnp.float32)
    if not jnp.issubdtype(dtype, jnp.floating):
        dtype = jnp.float32
    return tuple(None if a is None else jnp.asarray(a, dtype) for a in arrays)


def solve_qp(
    P: Array,
    q: Array,
    G: Array,
    h: Array,
    lb: Array | None = None,
    ub: Array | None = None,
    backend: str = "exact",
) -> tuple[Array, QPStatus]:
    """Solve ``min 1/2 u'Pu + q'u  s.t.  G u <= h,  lb <= u <= ub``.

    Args:
        P: (m, m) symmetric positive definite cost matrix (only its symmetric part is used).
        q: (m,) linear cost.
        G: (k, m) inequality rows (``k`` may be 0).
        h: (k,) right-hand sides.
        lb, ub: (m,) box bounds or ``None``; entries may be ``-inf`` / ``+inf``.
        backend: ``"exact"`` (``m <= 3``), ``"qpax"`` or ``"osqp"``; static.

    Returns:
        ``u (m,)`` in the dtype of the data (float32 unless float64 is passed) and a
        :class:`~cbfkit_mj.qp.QPStatus`. ``u`` always lies in the box and is never NaN for finite,
        valid data. If the problem is infeasible, ``u`` is the box-feasible point minimising
        ``max_i (G u - h)_i`` (ties broken by the cost) and ``status == INFEASIBLE``.

    Traceable under ``jit``/``vmap``; ``backend`` and the shapes are static. Values cannot be
    checked inside ``jit``: use :func:`~cbfkit_mj.qp.validate_qp` on concrete data.
    """
    one_of("backend", backend, BACKENDS)
    P, q, G, h, lb, ub = _as_float(P, q, G, h, lb, ub)
    _check_shapes(P, q, G, h, lb, ub)
    if backend == "exact":
        from cbfkit_mj.qp.exact import solve_exact

        return solve_exact(P, q, G, h, lb, ub)
    if backend == "qpax":
        from cbfkit_mj.qp.qpax_backend import solve_qpax

        return solve_qpax(P, q, G, h, lb, ub)
    from cbfkit_mj.qp.osqp_backend import solve_osqp

    return solve_osqp(P, q, G, h, lb, ub)


def solve_qp_batched(
    P: Array,
    q: Array,
    G: Array,
    h: Array,
    lb: Array | None = None,
    ub: Array | None = None,
    backend: str = "exact",
) -> tuple[Array, QPStatus]:
    """``jax.vmap`` of :func:`solve_qp` over a leading batch axis ``B`` of every array given.

    Shapes: ``P (B, m, m)``, ``q (B, m)``, ``G (B, k, m)``, ``h (B, k)``, ``lb, ub (B, m)``;
    returns ``u (B, m)`` and a ``QPStatus`` of ``(B,)`` leaves.
    """
    fn = lambda P_, q_, G_, h_, lb_, ub_: solve_qp(P_, q_, G_, h_, lb_, ub_, backend)
    return jax.vmap(fn)(P, q, G, h, lb, ub)
