"""State estimators ``estimator(t, y, z, u, c) -> (z (n,), c (n, n))``.

``y: (p,)`` the new measurement, ``z: (n,)`` / ``c: (n, n)`` the previous estimate and its
covariance, ``u: (m,)`` the input applied since then. The filters are curried: their model
(dynamics, step ``dt``, noise covariances, measurement model) is fixed at setup. Each call
predicts over one step with the Euler discretisation ``x+ = x + dt (f(x) + g(x) u)`` (the
simulator's :func:`~cbfkit_mj.integration.forward_euler` plant) and then updates with ``y``.

Noise conventions: ``Q: (n, n)`` process-noise intensity [state^2 / s] (the per-step covariance
is ``Q dt``; for ``dx = ... + G dW`` use ``Q = G G^T``); ``R: (p, p)`` covariance of one
measurement.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from cbfkit_mj import _validate
from cbfkit_mj.sensors import psd_sqrt

Array = jax.Array


def naive(t: Array, y: Array, z: Array, u: Array, c: Array) -> tuple[Array, Array]:
    """Take the measurement as the estimate: ``(y, c)`` (needs a full-state sensor)."""
    return y, c


def _square(name: str, a: object, n: int | None = None) -> np.ndarray:
    arr = _validate.as_array(name, a, (n, n))
    if arr.shape[0] != arr.shape[1]:
        raise ValueError(f"{name} must be square, got shape {arr.shape}")
    return arr


def _measurement(measurement: object, n: int | None) -> Callable[[Array], Array]:
    if measurement is None:
        return lambda x: x
    if callable(measurement):
        return measurement
    c_mat = _validate.as_array("measurement", measurement, (None, n))
    return lambda x: jnp.asarray(c_mat, x.dtype) @ x


def _update(x_pred: Array, p_pred: Array, y: Array, h: Callable, r: Array) -> tuple:
    """Kalman update linearised at ``x_pred`` (exact for linear ``h``), Joseph form."""
    y_hat = h(x_pred)
    hm = jax.jacfwd(h)(x_pred)
    s = hm @ p_pred @ hm.T + r
    k = jnp.linalg.solve(s, hm @ p_pred).T  # P H^T S^-1 (S, P symmetric)
    z = x_pred + k @ (y - y_hat)
    i_kh = jnp.eye(x_pred.shape[0], dtype=x_pred.dtype) - k @ hm
    p = i_kh @ p_pred @ i_kh.T + k @ r @ k.T
    return z, 0.5 * (p + p.T)


def kalman_filter(
    A: object, B: object, C: object, Q: object, R: object, dt: float, discrete: bool = False
) -> Callable:
    """Linear Kalman filter for ``x' = A x + B u + w``, ``y = C x + v``.

    ``A: (n, n)``, ``B: (n, m)``, ``C: (p, n)``, ``Q: (n, n)``, ``R: (p, p)``, ``dt`` [s]. By
    default ``A, B`` are continuous-time and discretised by Euler (``F = I + A dt``,
    ``G = B dt``, per-step noise ``Q dt``); with ``discrete=True`` they are the one-step
    matrices (``x+ = A x + B u``) and ``Q`` is the per-step covariance.
    """
    a = _square("A", A)
    n = a.shape[0]
    b = _validate.as_array("B", B, (n, None))
    c = _validate.as_array("C", C, (None, n))
    q = _square("Q", Q, n)
    r = _square("R", R, c.shape[0])
    dt = _validate.positive("dt", dt)
    if discrete:
        f_mat, g_mat, qd = a, b, q
    else:
        f_mat, g_mat, qd = np.eye(n) + a * dt, b * dt, q * dt

    def estimator(t: Array, y: Array, z: Array, u: Array, cov: Array) -> tuple[Array, Array]:
        dtype = z.dtype
        fm = jnp.asarray(f_mat, dtype)
        x_pred = fm @ z + jnp.asarray(g_mat, dtype) @ u
        p_pred = fm @ cov @ fm.T + jnp.asarray(qd, dtype)
        cm = jnp.asarray(c, dtype)
        return _update(x_pred, p_pred, y, lambda x: cm @ x, jnp.asarray(r, dtype))

    return estimator


def _euler_step(dynamics: Callable, dt: float) -> Callable:
    def step(x: Array, u: Array) -> Array:
        f, g = dynamics(x)
        return x + dt * (f + g @ u)

    return step


def extended_kalman_filter(
    dynamics: Callable, dt: float, Q: object, R: object, measurement: object = None
) -> Callable:
    """Extended Kalman filter for ``x' = f(x) + g(x) u + w``, ``y = h(x) + v``.

    ``dynamics: x -> (f, g)``; ``measurement``: ``h`` as a callable ``x -> (p,)``, a ``(p, n)``
    matrix, or None (``h(x) = x``). Jacobians of the Euler step and of ``h`` by ``jax.jacfwd``.
    ``Q: (n, n)`` intensity (per-step ``Q dt``), ``R: (p, p)``, ``dt`` [s].
    """
    if not callable(dynamics):
        raise ValueError(f"dynamics must be callable, got {dynamics!r}")
    dt = _validate.positive("dt", dt)
    q = _square("Q", Q)
    r = _square("R", R)
    h = _measurement(measurement, q.shape[0])
    step = _euler_step(dynamics, dt)

    def estimator(t: Array, y: Array, z: Array, u: Array, cov: Array) -> tuple[Array, Array]:
        dtype = z.dtype
        x_pred = step(z, u)
        fm = jax.jacfwd(step)(z, u)
        p_pred = fm @ cov @ fm.T + jnp.asarray(q * dt, dtype)
        return _update(x_pred, p_pred, y, h, jnp.asarray(r, dtype))

    return estimator


def unscented_kalman_filter(
    dynamics: Callable,
    dt: float,
    Q: object,
    R: object,
    measurement: object = None,
    alpha: float = 1.0,
    beta: float = 2.0,
    kappa: float = 0.0,
) -> Callable:
    """Unscented Kalman filter (scaled symmetric sigma points, ``2n + 1`` of them).

    Same model arguments as :func:`extended_kalman_filter`. ``lambda = alpha^2 (n + kappa) - n``;
    weights ``Wm_0 = lambda / (n + lambda)``, ``Wc_0 = Wm_0 + 1 - alpha^2 + beta``,
    ``W_i = 1 / (2 (n + lambda))``. The defaults (``alpha = 1``) keep the weights O(1), which
    float32 needs; the matrix square root is symmetric (eigendecomposition), so a singular
    covariance (e.g. the exact initial ``c0 = 0``) is fine. Exact for linear models: there it
    equals :func:`kalman_filter`.
    """
    if not callable(dynamics):
        raise ValueError(f"dynamics must be callable, got {dynamics!r}")
    dt = _validate.positive("dt", dt)
    alpha = _validate.positive("alpha", alpha)
    q = _square("Q", Q)
    r = _square("R", R)
    n = q.shape[0]
    if n + kappa <= 0:
        raise ValueError(f"kappa must be > -n = {-n}, got {kappa!r}")
    h = _measurement(measurement, n)
    step = _euler_step(dynamics, dt)
    lam = alpha**2 * (n + kappa) - n
    wm = np.full(2 * n + 1, 1.0 / (2.0 * (n + lam)))
    wc = wm.copy()
    wm[0] = lam / (n + lam)
    wc[0] = wm[0] + 1.0 - alpha**2 + beta

    def points(mean: Array, cov: Array) -> Array:
        s = psd_sqrt((n + lam) * cov)
        return jnp.concatenate([mean[None], mean[None] + s.T, mean[None] - s.T])

    def estimator(t: Array, y: Array, z: Array, u: Array, cov: Array) -> tuple[Array, Array]:
        dtype = z.dtype
        wmj, wcj = jnp.asarray(wm, dtype), jnp.asarray(wc, dtype)
        xs = jax.vmap(step, in_axes=(0, None))(points(z, cov), u)
        x_pred = wmj @ xs
        dx = xs - x_pred
        p_pred = (dx.T * wcj) @ dx + jnp.asarray(q * dt, dtype)
        p_pred = 0.5 * (p_pred + p_pred.T)
        sp = points(x_pred, p_pred)
        ys = jax.vmap(h)(sp)
        y_hat = wmj @ ys
        dy = ys - y_hat
        dxs = sp - x_pred
        p_yy = (dy.T * wcj) @ dy + jnp.asarray(r, dtype)
        p_xy = (dxs.T * wcj) @ dy
        k = jnp.linalg.solve(p_yy, p_xy.T).T
        z_new = x_pred + k @ (y - y_hat)
        p = p_pred - k @ p_yy @ k.T
        return z_new, 0.5 * (p + p.T)

    return estimator


__all__ = ["naive", "kalman_filter", "extended_kalman_filter", "unscented_kalman_filter"]
