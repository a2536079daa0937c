"""Library of Lyapunov (CLF) functions ``V(t, x) -> ()``, with ``V >= 0`` and ``V = 0`` at the goal.

Package them with :func:`~cbfkit_mj.certificates.package.certificate_package` and a Lyapunov
condition (:func:`~cbfkit_mj.certificates.conditions.exponential_lyapunov`, ...); the CBF-CLF-QP
enforces ``dV/dt <= -gamma(V) + slack``. A CLF needs relative degree one: position distances are
CLFs for the kinematic unicycle and single integrator (``V`` depends on the position, the input
is a velocity), but not for the dynamic unicycle, where the input is an acceleration.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import jax.numpy as jnp
import numpy as np

from cbfkit_mj import _validate
from cbfkit_mj.certificates.barriers import _indices, _take

Array = jnp.ndarray
CertificateFn = Callable[[Array, Array], Array]


def goal_distance(
    goal: Sequence[float] | Array, radius: float = 0.0, indices: Sequence[int] = (0, 1)
) -> CertificateFn:
    """``V = |p - goal|^2 - radius^2`` [m^2] on the position entries ``indices``.

    With ``radius = 0`` this is the squared distance to the goal point. With ``radius > 0`` it is
    the goal-*set* function (negative inside the ball of that radius around the goal): with
    ``gamma(V) = c V`` the CLF condition then lets ``V`` rise only towards 0, so the ball is
    reached exponentially and never left.
    """
    g = _validate.as_array("goal", goal, shape=(None,))
    idx = _indices("indices", indices, g.size)
    try:
        rad = float(radius)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"radius must be a number >= 0, got {radius!r}") from exc
    if not np.isfinite(rad) or rad < 0:
        raise ValueError(f"radius must be a number >= 0, got {radius!r}")
    gj = jnp.asarray(g)

    def v(t: Array, x: Array) -> Array:
        d = _take(x, idx) - gj.astype(x.dtype)
        return jnp.dot(d, d) - rad * rad

    return v


def quadratic_lyapunov(
    p_mat: Sequence[Sequence[float]] | Array, x_ref: Sequence[float] | Array | None = None
) -> CertificateFn:
    """``V = (x - x_ref)' P (x - x_ref)`` with ``P: (n, n)`` symmetric positive semi-definite.

    Pair it with an LQR: the Riccati solution ``S`` of
    :func:`~cbfkit_mj.controllers.nominal.lqr_gain` makes ``x' S x`` a CLF of the linear model.
    ``x_ref: (n,)`` defaults to the origin.
    """
    p = _validate.as_array("p_mat", p_mat, shape=(None, None))
    if p.shape[0] != p.shape[1]:
        raise ValueError(f"p_mat must be square, got shape {p.shape}")
    if not np.allclose(p, p.T, rtol=1e-9, atol=1e-12):
        raise ValueError("p_mat must be symmetric")
    if np.min(np.linalg.eigvalsh(p)) < -1e-10 * max(1.0, np.max(np.abs(p))):
        raise ValueError(
            f"p_mat must be positive semi-definite, got eigenvalues "
            f"{np.linalg.eigvalsh(p).tolist()}"
        )
    n = p.shape[0]
    xr = np.zeros(n) if x_ref is None else _validate.as_array("x_ref", x_ref, shape=(n,))
    pj, xrj = jnp.asarray(p), jnp.asarray(xr)

    def v(t: Array, x: Array) -> Array:
        e = x - xrj.astype(x.dtype)
        return e @ (pj.astype(x.dtype) @ e)

    return v


__all__ = ["goal_distance", "quadratic_lyapunov"]
