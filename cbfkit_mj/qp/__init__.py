"""Small dense QPs for CBF/CLF controllers: one interface, three backends.

``solve_qp(P, q, G, h, lb=None, ub=None, backend="exact") -> (u, QPStatus)`` solves::

    min_u  1/2 u' P u + q' u   s.t.   G u <= h,   lb <= u <= ub

with ``P (m, m)`` symmetric positive definite, ``q (m,)``, ``G (k, m)``, ``h (k,)``,
``lb, ub (m,)`` or ``None`` (no bound; entries may also be ``-inf`` / ``+inf``).
It never returns NaN for finite input: an infeasible problem gives the box-feasible point that
minimises the largest violation of ``G u <= h`` (then the cost) and status ``INFEASIBLE``.

Backends:

- ``"exact"`` (default, ``m <= 3``): branch-free enumeration of active sets, exact to rounding,
  no iterations, jit/vmap friendly (:mod:`cbfkit_mj.qp.exact`).
- ``"qpax"``: qpax primal-dual interior point, any ``m`` (:mod:`cbfkit_mj.qp.qpax_backend`).
- ``"osqp"``: jaxopt's OSQP (ADMM), the CBFkit paper's solver; needs the ``osqp`` extra
  (:mod:`cbfkit_mj.qp.osqp_backend`).

Inside ``jit`` nothing can be raised: call :func:`validate_qp` at the edge to check shapes,
finiteness, ``lb <= ub`` and that ``P`` is symmetric positive definite. ``solve_qp`` itself checks
only the static things (shapes, backend name, ``m <= 3`` for "exact").
"""

from cbfkit_mj.qp.solve import BACKENDS, solve_qp, solve_qp_batched
from cbfkit_mj.qp.status import (
    INACCURATE,
    INFEASIBLE,
    INVALID_INPUT,
    SOLVED,
    QPStatus,
    constraint_violation,
)
from cbfkit_mj.qp.validate import validate_qp

__all__ = [
    "BACKENDS",
    "INACCURATE",
    "INFEASIBLE",
    "INVALID_INPUT",
    "QPStatus",
    "SOLVED",
    "constraint_violation",
    "solve_qp",
    "solve_qp_batched",
    "validate_qp",
]
