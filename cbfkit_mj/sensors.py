"""Sensors ``sensor(t, x, sigma, key) -> y (p,)``.

``sigma`` is the measurement-noise covariance ``(p, p)`` handed over by the simulator (its
``sigma=`` argument) or None; factories can also fix a covariance at setup, which is used when
``sigma`` is None.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from cbfkit_mj import _validate

Array = jax.Array


def psd_sqrt(cov: Array) -> Array:
    """A square root ``S`` with ``S S^T = cov`` of a symmetric positive semi-definite matrix
    (eigendecomposition; works for singular ``cov``, unlike Cholesky)."""
    cov = 0.5 * (cov + cov.T)
    w, v = jnp.linalg.eigh(cov)
    return v * jnp.sqrt(jnp.clip(w, 0.0, None))[None, :]


def _noise(cov: Array | None, root: np.ndarray | None, key: Array, dtype: jnp.dtype) -> Array:
    """``S xi`` with ``S S^T = cov``; ``root`` is ``S`` precomputed at setup (used when the
    call-time ``cov`` is None)."""
    s = jnp.asarray(root, dtype) if cov is None else psd_sqrt(jnp.asarray(cov, dtype))
    return s @ jax.random.normal(key, (s.shape[0],), dtype)


def _np_root(c: np.ndarray) -> np.ndarray:
    w, v = np.linalg.eigh(0.5 * (c + c.T))
    return v * np.sqrt(np.clip(w, 0.0, None))[None, :]


def perfect(t: Array, x: Array, sigma: Array | None = None, key: Array | None = None) -> Array:
    """Full, noise-free state measurement ``y = x``."""
    return x


def _check_cov(name: str, cov: object, p: int | None = None) -> np.ndarray:
    c = _validate.as_array(name, cov, (p, p))
    if c.shape[0] != c.shape[1]:
        raise ValueError(f"{name} must be square (p, p), got shape {c.shape}")
    if not np.allclose(c, c.T, atol=1e-9 * max(1.0, float(np.abs(c).max()))):
        raise ValueError(f"{name} must be symmetric, got {c}")
    if np.linalg.eigvalsh(c).min() < -1e-9 * max(1.0, float(np.abs(c).max())):
        raise ValueError(f"{name} must be positive semi-definite, got {c}")
    return c


def gaussian(cov: object = None) -> Callable[..., Array]:
    """Full-state sensor with additive Gaussian noise ``y = x + v``, ``v ~ N(0, Sigma)``.

    ``Sigma`` is the ``sigma`` passed at call time, or ``cov`` ``(n, n)`` fixed here when that is
    None (one of the two must be given).
    """
    root = None if cov is None else _np_root(_check_cov("cov", cov))

    def sensor(t: Array, x: Array, sigma: Array | None = None, key: Array | None = None) -> Array:
        if sigma is None and root is None:
            raise ValueError(
                "gaussian sensor needs a covariance: pass sigma= to the simulator "
                "or cov= to gaussian()"
            )
        if key is None:
            raise ValueError("gaussian sensor needs a jax.random key")
        return x + _noise(sigma, root, key, x.dtype)

    return sensor


unbiased_gaussian_noise = gaussian()  # CBFkit's name: covariance from ``sigma``


def linear(C: object, cov: object = None) -> Callable[..., Array]:
    """Partial linear observation ``y = C x + v``, ``C: (p, n)``, ``v ~ N(0, Sigma)``.

    ``Sigma`` is the ``sigma`` passed at call time, else ``cov`` ``(p, p)``, else no noise.
    """
    c_mat = _validate.as_array("C", C, (None, None))
    p = c_mat.shape[0]
    root = None if cov is None else _np_root(_check_cov("cov", cov, p))

    def sensor(t: Array, x: Array, sigma: Array | None = None, key: Array | None = None) -> Array:
        y = jnp.asarray(c_mat, x.dtype) @ x
        if sigma is None and root is None:
            return y
        if key is None:
            raise ValueError("linear sensor with noise needs a jax.random key")
        return y + _noise(sigma, root, key, x.dtype)

    return sensor


__all__ = ["perfect", "gaussian", "unbiased_gaussian_noise", "linear", "psd_sqrt"]
