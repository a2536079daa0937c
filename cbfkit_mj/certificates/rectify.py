"""Relative-degree rectification: turn a constraint ``h(t, x)`` of relative degree ``r > 1`` into a
relative-degree-one barrier that a CBF-QP can enforce.

Relative degree
---------------
For ``xdot = f(x) + g(x) u`` write ``D psi = dpsi/dx f + dpsi/dt`` (the derivative along the drift).
``h`` has relative degree ``r`` if ``L_g D^k h = dD^k h/dx g = 0`` for ``k < r - 1`` and
``L_g D^{r-1} h != 0``: the input first appears in the ``r``-th time derivative. We detect it as
the paper does, by *sampling*: ``L_g D^k h`` is evaluated at ``num_samples`` random states
``x_s = center + scale * N(0, I)`` (and times ``t_s ~ U[0, sample_time]``) drawn with a
``jax.random`` key, and the input "appears" at level ``k`` when
``max_s |L_g D^k h(x_s)| > tol * max(1, max_s |dD^k h/dx| |g|)``. Derivatives are exact (autodiff:
nested forward-mode ``jvp``), so structural zeros are exactly zero. A function whose input
appears only on a measure-zero set of states is reported with the higher degree.

Rectified barrier (high-order / exponential CBF)
------------------------------------------------
With extended class-K functions ``alpha_1 .. alpha_{r-1}`` build the cascade::

    nu_0 = h,    nu_i = D nu_{i-1} + alpha_i(nu_{i-1}),   i = 1 .. r-1,

and return ``b = nu_{r-1}``, which has relative degree one (``L_g b = L_g D^{r-1} h``). This is the
high-order CBF of Xiao & Belta (2019). If the controller keeps ``b >= 0`` (``db/dt >= -alpha_r(b)``)
and the start satisfies ``nu_i(x0) >= 0`` for every ``i``, then ``nu_{i-1}' >= -alpha_i(nu_{i-1})``
along the solution, so by the comparison lemma every ``nu_i``, and in particular ``h``, stays
``>= 0``: ``{b >= 0} and ... and {h >= 0}`` is forward invariant, an inner approximation of
``{h >= 0}``. The cascade is returned (``RectifiedPackage.cascade``) to check a start.

``form="exponential"`` (Nguyen & Sreenath 2016) is the linear case ``alpha_i(s) = -p_i s`` with real
roots ``p_i < 0``: then ``b = prod_{i<r} (d/dt - p_i) h = sum_k c_k D^k h`` with ``c`` the
coefficients of ``prod (s - p_i)``. With ``roots`` of length ``r`` the last root fixes the default
condition ``alpha_r(b) = -p_r b`` (then ``eta = (h, ..., h^{(r-1)})`` has the characteristic roots
``roots``); with length ``r - 1`` a condition must be given when calling the package. The paper's
``roots=-1.0 * jnp.ones((2,))`` on the relative-degree-2 obstacle gives ``b = h' + h``.
``form="high-order"`` takes ``class_k=(alpha_1, ..., alpha_{r-1})`` (callables), or linear ones
from ``roots``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from cbfkit_mj import _validate
from cbfkit_mj.certificates.conditions import generic_class_k, linear_class_k
from cbfkit_mj.certificates.package import (
    CertificateCollection,
    check_certificate,
    collection_from_function,
)

Array = jax.Array
CertificateFn = Callable[[Array, Array], Array]
Condition = Callable[[Array], Array]


def _f_g(dynamics: Callable, x: Array) -> tuple[Array, Array]:
    out = dynamics(x)
    return out[0], out[1]


def drift_derivative(psi: CertificateFn, dynamics: Callable) -> CertificateFn:
    """``D psi(t, x) = dpsi/dx f(x) + dpsi/dt`` (one forward-mode ``jvp``)."""

    def d_psi(t: Array, x: Array) -> Array:
        f, _ = _f_g(dynamics, x)
        tt = jnp.asarray(t, dtype=x.dtype)
        _, tangent = jax.jvp(psi, (tt, x), (jnp.ones_like(tt), f.astype(x.dtype)))
        return tangent

    return d_psi


def _input_gain(psi: CertificateFn, dynamics: Callable) -> Callable[[Array, Array], Array]:
    """``(L_g psi (m,), |dpsi/dx| |g| ())`` at ``(t, x)``."""

    def gain(t: Array, x: Array) -> tuple[Array, Array]:
        _, g = _f_g(dynamics, x)
        grad = jax.grad(psi, argnums=1)(jnp.asarray(t, dtype=x.dtype), x)
        lg = grad @ g
        scale = jnp.max(jnp.abs(grad)) * jnp.max(jnp.abs(g))
        return lg, scale

    return gain


def _samples(
    key: Any, n: int, num_samples: int, center: np.ndarray, scale: np.ndarray, sample_time: float
) -> tuple[Array, Array]:
    kx, kt = jax.random.split(key)
    xs = jnp.asarray(center) + jnp.asarray(scale) * jax.random.normal(kx, (num_samples, n))
    ts = sample_time * jax.random.uniform(kt, (num_samples,))
    return ts, xs


def _appears(psi: CertificateFn, dynamics: Callable, ts: Array, xs: Array, tol: float) -> bool:
    lg, scale = jax.jit(jax.vmap(_input_gain(psi, dynamics)))(ts, xs)
    lg, scale = np.asarray(lg, dtype=float), np.asarray(scale, dtype=float)
    ok = np.all(np.isfinite(lg), axis=-1) & np.isfinite(scale)
    if not np.any(ok):
        raise ValueError(
            "the certificate or the dynamics is not finite at any sampled state; pass "
            "sample_center / sample_scale covering the states where it is defined"
        )
    mag = np.max(np.abs(lg[ok]))
    return bool(mag > tol * max(1.0, float(np.max(scale[ok]))))


def relative_degree(
    function: CertificateFn,
    system_dynamics: Callable,
    state_dim: int,
    num_samples: int = 64,
    key: Any = None,
    sample_center: Sequence[float] | Array | None = None,
    sample_scale: float | Sequence[float] | Array = 1.0,
    sample_time: float = 1.0,
    tol: float = 1e-6,
    max_degree: int | None = None,
) -> int:
    """Relative degree of ``function(t, x: (state_dim,))`` w.r.t. ``xdot = f + g u``, by sampling.

    ``key`` is a ``jax.random`` key (default ``jax.random.key(0)``). Raises ``ValueError`` if the
    input has not appeared after ``max_degree`` (default ``state_dim``) derivatives.
    """
    r, _ = _detect(
        function,
        system_dynamics,
        state_dim,
        num_samples,
        key,
        sample_center,
        sample_scale,
        sample_time,
        tol,
        max_degree,
    )
    return r


def _detect(
    function,
    system_dynamics,
    state_dim,
    num_samples,
    key,
    sample_center,
    sample_scale,
    sample_time,
    tol,
    max_degree,
) -> tuple[int, list[CertificateFn]]:
    n = _validate.positive_int("state_dim", state_dim)
    ns = _validate.positive_int("num_samples", num_samples)
    if not callable(system_dynamics):
        raise ValueError(f"system_dynamics must be callable x -> (f, g), got {system_dynamics!r}")
    check_certificate("function", function, n)
    center = (
        np.zeros(n)
        if sample_center is None
        else _validate.as_array("sample_center", sample_center, shape=(n,))
    )
    scale = _validate.as_array("sample_scale", sample_scale)
    if scale.ndim == 0:
        scale = np.full(n, float(scale))
    elif scale.shape != (n,):
        raise ValueError(f"sample_scale must be a number or have shape ({n},), got {scale.shape}")
    if np.any(scale < 0):
        raise ValueError(f"sample_scale must be >= 0, got {scale.tolist()}")
    st = float(sample_time)
    if not np.isfinite(st) or st < 0:
        raise ValueError(f"sample_time must be >= 0, got {sample_time!r}")
    tl = _validate.positive("tol", tol)
    kmax = n if max_degree is None else _validate.positive_int("max_degree", max_degree)
    key = jax.random.key(0) if key is None else key
    ts, xs = _samples(key, n, ns, center, scale, st)
    lie = [function]
    for k in range(kmax):
        if _appears(lie[-1], system_dynamics, ts, xs, tl):
            return k + 1, lie
        lie.append(drift_derivative(lie[-1], system_dynamics))
    raise ValueError(
        f"the input does not appear in the first {kmax} time derivatives of the function at "
        f"{ns} sampled states: its relative degree is undefined (or > max_degree={kmax})"
    )


@dataclasses.dataclass(frozen=True)
class RectifiedPackage:
    """A certificate package (callable) for the rectified, relative-degree-one barrier.

    Call it as ``package(certificate_conditions=...)`` -> :class:`CertificateCollection`;
    ``certificate_conditions`` may be left out when a default exists (``roots`` of length
    ``relative_degree``). Fields: ``function`` ``b(t, x)``; ``cascade``
    ``(nu_0 = h, ..., nu_{r-1} = b)``; ``relative_degree`` of the original function; ``form``;
    ``coefficients`` ``c_0..c_{r-1}`` of ``b = sum_k c_k D^k h`` (exponential form only, else
    ``()``); ``default_condition``.
    """

    function: CertificateFn
    cascade: tuple[CertificateFn, ...]
    relative_degree: int
    form: str
    state_dim: int
    coefficients: tuple[float, ...] = ()
    default_condition: Condition | None = None

    def __call__(
        self, certificate_conditions: Condition | None = None, **params: Any
    ) -> CertificateCollection:
        if params:
            raise ValueError(
                f"a rectified package takes no certificate parameters (bind them before "
                f"rectifying), got {sorted(params)}"
            )
        cond = (
            certificate_conditions if certificate_conditions is not None else self.default_condition
        )
        if cond is None:
            raise ValueError(
                "certificate_conditions must be given: roots of length relative_degree - 1 = "
                f"{self.relative_degree - 1} fix no default condition"
            )
        return collection_from_function(self.function, cond, self.state_dim)

    def in_safe_set(self, t: Any, x: Array) -> Array:
        """``True`` where every cascade function is ``>= 0`` (a valid start for the guarantee)."""
        vals = jnp.stack([nu(jnp.asarray(t, dtype=jnp.result_type(x)), x) for nu in self.cascade])
        return jnp.all(vals >= 0.0)


def _roots(roots: Any, r: int) -> np.ndarray:
    if roots is None:
        return -np.ones(max(r - 1, 0))
    arr = _validate.as_array("roots", roots, shape=(None,))
    if arr.size not in (r - 1, r):
        raise ValueError(
            f"roots must have length relative_degree - 1 = {r - 1} or relative_degree = {r}, got "
            f"{arr.size} roots {arr.tolist()}"
        )
    if np.any(arr >= 0):
        raise ValueError(f"roots must all be < 0 (open left half-plane), got {arr.tolist()}")
    return arr


def rectify_relative_degree(
    function: CertificateFn,
    system_dynamics: Callable,
    state_dim: int,
    roots: Sequence[float] | Array | None = None,
    form: str = "exponential",
    class_k: Sequence[Condition] | None = None,
    num_samples: int = 64,
    key: Any = None,
    sample_center: Sequence[float] | Array | None = None,
    sample_scale: float | Sequence[float] | Array = 1.0,
    sample_time: float = 1.0,
    tol: float = 1e-6,
) -> RectifiedPackage:
    """Rectify ``function(t, x: (state_dim,))`` to relative degree one (see the module docstring).

    ``roots``: ``r - 1`` or ``r`` real roots ``< 0`` (default ``-1`` each); ``form``:
    ``"exponential"`` or ``"high-order"``; ``class_k``: for ``"high-order"``, ``r - 1`` extended
    class-K callables (overrides ``roots`` for the cascade). ``num_samples``, ``key``,
    ``sample_center``, ``sample_scale`` [state units], ``sample_time`` [s] and ``tol`` set the
    relative-degree test (:func:`relative_degree`). Returns a :class:`RectifiedPackage`: call it
    with ``certificate_conditions=`` to get a :class:`CertificateCollection`. A function of
    relative degree one is returned unchanged (wrapped).
    """
    form = _validate.one_of("form", form, ("exponential", "high-order"))
    r, _ = _detect(
        function,
        system_dynamics,
        state_dim,
        num_samples,
        key,
        sample_center,
        sample_scale,
        sample_time,
        tol,
        None,
    )
    p = _roots(roots, r)
    default = linear_class_k(float(-p[-1])) if p.size == r and r >= 1 else None
    if form == "high-order" and class_k is not None:
        if len(class_k) != r - 1:
            raise ValueError(
                f"class_k must hold relative_degree - 1 = {r - 1} functions, got {len(class_k)}"
            )
        alphas = [generic_class_k(a) for a in class_k]
    else:
        if class_k is not None:
            raise ValueError("class_k is only used with form='high-order'")
        alphas = [linear_class_k(float(-pi)) for pi in p[: r - 1]]

    cascade: list[CertificateFn] = [function]
    for alpha in alphas:
        prev = cascade[-1]
        d_prev = drift_derivative(prev, system_dynamics)

        def nu(t: Array, x: Array, _prev=prev, _d=d_prev, _a=alpha) -> Array:
            return _d(t, x) + _a(_prev(t, x))

        cascade.append(nu)

    coeffs: tuple[float, ...] = ()
    if form == "exponential":
        # prod_{i<r} (s - p_i) = sum_k c_k s^k; np.poly lists the highest power first
        coeffs = tuple(float(c) for c in np.poly(p[: r - 1])[::-1]) if r > 1 else (1.0,)
    return RectifiedPackage(
        function=cascade[-1],
        cascade=tuple(cascade),
        relative_degree=r,
        form=form,
        state_dim=int(state_dim),
        coefficients=coeffs,
        default_condition=default,
    )


__all__ = ["rectify_relative_degree", "relative_degree", "drift_derivative", "RectifiedPackage"]
