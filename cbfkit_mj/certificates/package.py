"""Certificate packages: a barrier or Lyapunov function and its derivatives, by autodiff.

A *certificate function* is ``h(t, x) -> ()`` (``t: ()`` [s], ``x: (n,)``). Packaging it
computes, with JAX's automatic differentiation,

- ``jacobian(t, x) = dh/dx (t, x)``: ``(n,)``
- ``hessian(t, x) = d^2h/dx^2 (t, x)``: ``(n, n)`` (forward-over-reverse)
- ``partial(t, x) = dh/dt (t, x)``: ``()``

and attaches the *condition* ``alpha`` (a class-K value ``alpha(h)``, see
:mod:`cbfkit_mj.certificates.conditions`). A :class:`CertificateCollection` stacks any number of
packaged certificates as parallel tuples, which the CBF/CLF controllers turn into QP rows::

    barrier k:  L_f h_k + dh_k/dt + L_g h_k u >= -alpha_k(h_k)
    Lyapunov j: L_f V_j + dV_j/dt + L_g V_j u <= -gamma_j(V_j) (+ slack)

Usage (the paper's listing)::

    package = certificate_package(lambda l: (lambda t, x: l**2 - x[2]**2), n=4)
    barriers = concatenate_certificates(package(certificate_conditions=linear_class_k(1.0), l=1.0))
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from cbfkit_mj import _validate

Array = jax.Array
CertificateFn = Callable[[Array, Array], Array]


class CertificateCollection(NamedTuple):
    """Parallel tuples, one entry per certificate (all callables are pure and traceable).

    ``functions[k](t, x) -> ()``, ``jacobians[k](t, x) -> (n,)``, ``hessians[k](t, x) -> (n, n)``,
    ``partials[k](t, x) -> ()`` (``dh/dt``), ``conditions[k](h) -> ()`` (class-K value).
    """

    functions: tuple[CertificateFn, ...] = ()
    jacobians: tuple[Callable[[Array, Array], Array], ...] = ()
    hessians: tuple[Callable[[Array, Array], Array], ...] = ()
    partials: tuple[Callable[[Array, Array], Array], ...] = ()
    conditions: tuple[Callable[[Array], Array], ...] = ()


def empty_collection() -> CertificateCollection:
    """A collection with no certificates (``num_certificates(...) == 0``)."""
    return CertificateCollection((), (), (), (), ())


def num_certificates(collection: CertificateCollection | None) -> int:
    """Number of certificates in ``collection`` (0 for ``None``)."""
    return 0 if collection is None else len(collection.functions)


def _time_like(t: Any, x: Array) -> Array:
    dtype = jnp.result_type(x) if jnp.issubdtype(jnp.result_type(x), jnp.floating) else float
    return jnp.asarray(t, dtype=dtype)


def derivatives(h: CertificateFn) -> tuple[Callable, Callable, Callable]:
    """``(jacobian, hessian, partial)`` of ``h(t, x)`` by autodiff (see the module docstring)."""

    def jacobian(t: Array, x: Array) -> Array:
        return jax.grad(h, argnums=1)(_time_like(t, x), x)

    def hessian(t: Array, x: Array) -> Array:
        return jax.jacfwd(jax.grad(h, argnums=1), argnums=1)(_time_like(t, x), x)

    def partial(t: Array, x: Array) -> Array:
        return jax.grad(h, argnums=0)(_time_like(t, x), x)

    return jacobian, hessian, partial


def check_certificate(name: str, h: Any, n: int) -> None:
    """Raise ``ValueError`` unless ``h(t, x: (n,))`` traces to a real scalar."""
    if not callable(h):
        raise ValueError(f"{name} must be a callable h(t, x), got {h!r}")
    try:
        out = jax.eval_shape(
            h, jax.ShapeDtypeStruct((), jnp.float32), jax.ShapeDtypeStruct((n,), jnp.float32)
        )
    except Exception as exc:
        raise ValueError(
            f"{name} must accept (t: (), x: ({n},)) and return a scalar; calling it failed: "
            f"{type(exc).__name__}: {exc}"
        ) from exc
    if not hasattr(out, "shape") or tuple(out.shape) != ():
        shape = getattr(out, "shape", type(out).__name__)
        raise ValueError(f"{name} must return a scalar (shape ()), got {shape}")
    if not jnp.issubdtype(out.dtype, jnp.floating):
        raise ValueError(f"{name} must return a float, got dtype {out.dtype}")


def check_condition(name: str, alpha: Any) -> None:
    """Raise ``ValueError`` unless ``alpha(h: ())`` traces to a scalar."""
    if not callable(alpha):
        raise ValueError(f"{name} must be a callable alpha(h), got {alpha!r}")
    try:
        out = jax.eval_shape(alpha, jax.ShapeDtypeStruct((), jnp.float32))
    except Exception as exc:
        raise ValueError(
            f"{name} must accept a scalar h; calling it failed: {type(exc).__name__}: {exc}"
        ) from exc
    if tuple(getattr(out, "shape", (None,))) != ():
        raise ValueError(f"{name} must return a scalar, got shape {getattr(out, 'shape', None)}")


def collection_from_function(
    h: CertificateFn, condition: Callable[[Array], Array], n: int
) -> CertificateCollection:
    """Package one certificate function ``h(t, x: (n,))`` with its ``condition``."""
    check_certificate("certificate function", h, n)
    check_condition("certificate_conditions", condition)
    jac, hess, part = derivatives(h)
    return CertificateCollection((h,), (jac,), (hess,), (part,), (condition,))


def certificate_package(
    func_factory: Callable[..., CertificateFn], n: int
) -> Callable[..., CertificateCollection]:
    """Turn a factory of certificate functions into a *package*.

    ``func_factory(**params)`` must return ``h(t, x: (n,)) -> ()``; ``n`` is the state size.
    Returns ``package(certificate_conditions, **params) -> CertificateCollection`` with one entry,
    whose jacobian, hessian and time partial are computed by autodiff. The parameters are bound at
    setup (currying): the returned functions are pure and ``jit``/``vmap``-able.
    """
    if not callable(func_factory):
        raise ValueError(f"func_factory must be callable, got {func_factory!r}")
    n = _validate.positive_int("n", n)

    def package(
        certificate_conditions: Callable[[Array], Array], **params: Any
    ) -> CertificateCollection:
        try:
            h = func_factory(**params)
        except TypeError as exc:
            raise ValueError(
                f"certificate parameters {sorted(params)} do not match the factory "
                f"{getattr(func_factory, '__name__', func_factory)!r}: {exc}"
            ) from exc
        return collection_from_function(h, certificate_conditions, n)

    package.state_dim = n  # type: ignore[attr-defined]
    return package


def concatenate_certificates(*collections: CertificateCollection | None) -> CertificateCollection:
    """Stack collections in order (``None`` entries are skipped)."""
    fields: list[list[Any]] = [[], [], [], [], []]
    for i, c in enumerate(collections):
        if c is None:
            continue
        if not isinstance(c, CertificateCollection):
            raise ValueError(
                f"collections[{i}] must be a CertificateCollection, got {type(c).__name__}"
            )
        lengths = {len(f) for f in c}
        if len(lengths) != 1:
            raise ValueError(
                f"collections[{i}] has fields of different lengths {[len(f) for f in c]}"
            )
        for acc, f in zip(fields, c, strict=True):
            acc.extend(f)
    return CertificateCollection(*(tuple(f) for f in fields))


__all__ = [
    "CertificateCollection",
    "certificate_package",
    "concatenate_certificates",
    "collection_from_function",
    "derivatives",
    "empty_collection",
    "num_certificates",
    "check_certificate",
    "check_condition",
]
