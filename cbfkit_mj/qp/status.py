"""QP result status: codes and the ``QPStatus`` record every backend returns.

Status codes (module constants, ``int32``):

- ``SOLVED = 0``: the returned ``u`` solves the QP (to the backend's tolerance).
- ``INFEASIBLE = 1``: no point satisfies ``G u <= h`` inside the box; the *fallback* is returned:
  the box-feasible point minimising the largest violation ``max_i (G u - h)_i``, ties broken by
  the QP cost.
- ``INACCURATE = 2``: an iterative backend stopped (iteration cap or tolerance) with a constraint
  violation larger than its tolerance although the problem is feasible; its iterate is returned.
- ``INVALID_INPUT = 3``: the controller was handed a non-finite state or problem data (a NaN
  from a sensor, an estimator that diverged): no QP was solved and the controller returned its
  clipped nominal input (or zero where that is not finite) so the caller can tell a broken
  input from a solved or infeasible QP.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax import Array

SOLVED = 0
INFEASIBLE = 1
INACCURATE = 2
INVALID_INPUT = 3


class QPStatus(NamedTuple):
    """Outcome of one QP solve (a pytree; batched solves give leading batch axes).

    status: () int32, one of ``SOLVED``, ``INFEASIBLE``, ``INACCURATE`` (controllers add
        ``INVALID_INPUT`` for non-finite inputs).
    iterations: () int32, solver iterations ("exact": the number of candidate active sets it
        examined, fixed at trace time).
    residual: () float, the largest constraint violation of the returned ``u``:
        ``max(0, max(G u - h), max(lb - u), max(u - ub))`` in the units of the rows.
    """

    status: Array
    iterations: Array
    residual: Array


def constraint_violation(u: Array, G: Array, h: Array, lb: Array | None, ub: Array | None) -> Array:
    """Largest violation ``max(0, G u - h, lb - u, u - ub)`` of ``u (m,)``; returns ``()``."""
    parts = [jnp.zeros((), u.dtype)]
    if G.shape[0]:
        parts.append(jnp.max(G @ u - h))
    if lb is not None:
        parts.append(jnp.max(lb - u))
    if ub is not None:
        parts.append(jnp.max(u - ub))
    return jnp.max(jnp.stack(parts))
