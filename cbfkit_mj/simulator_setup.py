"""The checks and the setup of :func:`cbfkit_mj.simulator.execute` / ``monte_carlo``'s inputs:
shapes, keys, the controller's data spec and the integrator's calling convention, each failure a
one-line error naming the argument."""

from __future__ import annotations

import inspect
from collections.abc import Callable, Mapping
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

Array = jax.Array


# --------------------------------------------------------------------------- validation


def _float_dtype() -> Any:
    return jnp.result_type(float)  # float32, or float64 under jax.experimental.enable_x64


def _check_callable(name: str, fn: Any, optional: bool = False) -> None:
    if fn is None and optional:
        return
    if not callable(fn):
        raise ValueError(f"{name} must be callable, got {fn!r}")


def _as_key(name: str, key: Any, batched: bool) -> Array:
    """Return a jax PRNG key (raw uint32 ``(2,)``/``(B, 2)`` or typed ``()``/``(B,)``)."""
    try:
        arr = jnp.asarray(key)
    except TypeError as exc:
        raise ValueError(f"{name} must be a jax.random key, got {key!r}") from exc
    typed = jnp.issubdtype(arr.dtype, jax.dtypes.prng_key)
    want_ndim = (1 if batched else 0) + (0 if typed else 1)
    if typed:
        ok = arr.ndim == want_ndim
    else:
        ok = arr.dtype == jnp.uint32 and arr.ndim == want_ndim and arr.shape[-1] >= 2
    if not ok:
        what = "a batch of keys (B,) (raw: (B, 2) uint32)" if batched else "one key"
        raise ValueError(f"{name} must be {what}, got shape {arr.shape} dtype {arr.dtype}")
    return arr


def _is_single_key(arr: Array) -> bool:
    typed = jnp.issubdtype(arr.dtype, jax.dtypes.prng_key)
    return arr.ndim == (0 if typed else 1)


def _sds(a: Any) -> jax.ShapeDtypeStruct:
    return jax.ShapeDtypeStruct(jnp.shape(a), jnp.result_type(a))


def _normalise_data(data: Any) -> Any:
    """Python numbers in ``data`` become arrays (so they can be stacked over steps)."""
    if isinstance(data, Mapping):
        return {
            k: jnp.asarray(v) if isinstance(v, int | float | bool) else v for k, v in data.items()
        }
    return data


def _data_spec(data: Any) -> tuple[tuple[str, tuple[int, ...], Any], ...]:
    """Keys, shapes and dtypes of a controller ``data`` dict, in its key order."""
    if not isinstance(data, Mapping):
        raise ValueError(
            f"controller must return (u, data) with data a dict of arrays, got data of type "
            f"{type(data).__name__}"
        )
    spec = []
    for k, v in data.items():
        if not isinstance(k, str):
            raise ValueError(f"controller data keys must be strings, got {k!r}")
        if not hasattr(v, "shape") or not hasattr(v, "dtype"):
            raise ValueError(f"controller data[{k!r}] must be an array, got {type(v).__name__}")
        spec.append((k, tuple(v.shape), np.dtype(v.dtype)))
    return tuple(spec)


def _dynamics_size(dynamics: Any, size: int, dtype: Any) -> tuple[int, int] | None:
    """``(n, m)`` of ``dynamics``, read off ``f (n,), g (n, m)`` evaluated (abstractly) on a state
    of ``size`` entries; None if that fails or ``f`` and ``g`` disagree."""
    try:
        f_s, g_s = jax.eval_shape(dynamics, jax.ShapeDtypeStruct((max(size, 1),), dtype))
        fs, gs = tuple(f_s.shape), tuple(g_s.shape)
    except Exception:  # noqa: BLE001 - any failure: the size stays unknown
        return None
    if len(fs) != 1 or len(gs) != 2 or gs[0] != fs[0]:
        return None
    return fs[0], gs[1]


def _fmt_shape(shape: tuple[int, ...]) -> str:
    return str(tuple(int(s) for s in shape))


def _state_shape_error(
    name: str,
    shape: tuple[int, ...],
    dynamics: Any,
    batched: bool,
    nm: tuple[int, int] | None = None,
) -> ValueError:
    """The error for a state argument ``name`` (``x0 (n,)`` or ``x0s (B, n)``) of the wrong shape:
    the shape the dynamics need (``nm = (n, m)``, else asked of ``dynamics`` when it tells) and
    the shape given."""
    if nm is None:
        size = int(shape[-1]) if len(shape) else 1
        nm = _dynamics_size(dynamics, size, _float_dtype())
    if nm is None:
        want = "(B, n) (one row per trial)" if batched else "(n,) (one state vector)"
    else:
        n, m = nm
        want = (
            f"({'B, ' if batched else ''}{n}{'' if batched else ','}) to match dynamics "
            f"(f ({n},), g ({n}, {m}))"
        )
    hint = ""
    if batched and len(shape) == 1:
        hint = "; for one initial state use execute, or pass x0s[None]"
    elif not batched and len(shape) == 2:
        hint = "; for a batch of initial states use monte_carlo"
    return ValueError(f"{name} must have shape {want}, got {_fmt_shape(shape)}{hint}")


def _integrator_mode(integrator: Any, x: Any, field: Callable, dt: Any, extra: dict) -> bool:
    """True if ``integrator`` takes ``xdot`` as a callable (needed by RK4), else False (it is
    then given the array ``xdot`` at ``x``)."""
    n = x.shape[0]
    try:
        out = jax.eval_shape(lambda xx, d: integrator(xx, field, d, **extra), x, dt)
        mode = True
    except Exception:  # noqa: BLE001 - an integrator of arrays only; try that next
        out = jax.eval_shape(lambda xx, d: integrator(xx, field(xx), d, **extra), x, dt)
        mode = False
    if tuple(getattr(out, "shape", ())) != (n,):
        raise ValueError(f"integrator must return shape ({n},), got {out}")
    return mode


def _setup(
    x0: Array,
    c0: Array,
    sigma: Array | None,
    key: Array,
    dynamics: Any,
    integrator: Any,
    controller: Any,
    sensor: Any,
    estimator: Any,
    perturbation: Any,
    diffusion: Any,
    arg: tuple[str, tuple[int, ...]] | None = None,
) -> tuple[int, tuple, bool, int]:
    """Trace every function once on abstract values, checking shapes. ``arg`` is the name and
    shape of the user's state argument (``("x0s", (B, n))``; default ``x0``'s own), for the
    messages. Returns ``(m, data_spec, integrator_takes_callable, q)``."""
    n = x0.shape[0]
    dtype = x0.dtype
    t0 = jnp.zeros((), dtype)
    dt0 = jnp.ones((), dtype)
    name, shape = arg if arg is not None else ("x0", tuple(x0.shape))
    batched = len(shape) == 2

    try:
        f_s, g_s = jax.eval_shape(dynamics, x0)
    except (IndexError, TypeError, ValueError) as exc:
        raise ValueError(
            f"dynamics(x) failed on a state of shape ({n},) from {name} of shape "
            f"{_fmt_shape(shape)}; does {name} have the model's state size? "
            f"{type(exc).__name__}: {exc}"
        ) from exc
    fs, gs = tuple(f_s.shape), tuple(g_s.shape)
    if len(fs) == 1 and len(gs) == 2:
        if fs[0] == gs[0] != n:
            raise _state_shape_error(name, shape, dynamics, batched, nm=gs)
        if fs[0] != gs[0]:
            raise ValueError(
                f"dynamics(x) on a state of shape ({n},) from {name} of shape "
                f"{_fmt_shape(shape)} returned f of shape {fs} and g of shape {gs}, whose "
                f"sizes disagree; does {name} have the model's state size?"
            )
    if fs != (n,):
        raise ValueError(f"dynamics(x) must return f of shape ({n},), got shape {fs}")
    if len(gs) != 2 or gs[0] != n:
        raise ValueError(f"dynamics(x) must return g of shape ({n}, m), got shape {gs}")
    m = int(g_s.shape[1])
    u_s = jax.ShapeDtypeStruct((m,), dtype)

    y_s = jax.eval_shape(lambda x, s, k: sensor(t0, x, s, k), x0, sigma, key)
    if not hasattr(y_s, "shape") or len(y_s.shape) != 1:
        raise ValueError(f"sensor must return y of shape (p,), got {y_s}")

    z_s, cz_s = jax.eval_shape(lambda y, z, u, c: estimator(t0, y, z, u, c), y_s, x0, u_s, c0)
    if tuple(z_s.shape) != (n,):
        raise ValueError(f"estimator must return z of shape ({n},), got shape {z_s.shape}")
    if tuple(cz_s.shape) != (n, n):
        raise ValueError(f"estimator must return c of shape ({n}, {n}), got shape {cz_s.shape}")

    try:
        uc_s, data_s = jax.eval_shape(
            lambda z: (lambda u, d: (u, _normalise_data(d)))(*controller(t0, z)), x0
        )
    except TypeError as exc:
        raise ValueError(
            f"controller(t, x) must return (u, data) with data a dict of arrays: {exc}"
        ) from exc
    if tuple(uc_s.shape) != (m,):
        raise ValueError(f"controller must return u of shape ({m},), got shape {uc_s.shape}")
    spec = _data_spec(data_s)

    if perturbation is not None:

        def pert(x: Array, k: Array) -> Array:
            f, g = dynamics(x)
            return perturbation(x, jnp.zeros((m,), dtype), f, g)(k)

        w_s = jax.eval_shape(pert, x0, key)
        if tuple(w_s.shape) != (n,):
            raise ValueError(
                f"perturbation(x, u, f, g)(key) must return shape ({n},), got shape {w_s.shape}"
            )

    q = 0
    extra: dict = {}
    if diffusion is not None:
        s_s = jax.eval_shape(diffusion, x0)
        if len(s_s.shape) != 2 or s_s.shape[0] != n:
            raise ValueError(f"diffusion(x) must return shape ({n}, q), got shape {s_s.shape}")
        q = int(s_s.shape[1])
        try:
            params = inspect.signature(integrator).parameters
        except (TypeError, ValueError):
            params = {}
        takes = {"diffusion", "dw"} <= set(params) or any(
            p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values()
        )
        if not takes:
            raise ValueError(
                f"integrator {getattr(integrator, '__name__', integrator)!r} does not take "
                "diffusion= and dw= arguments; with diffusion use integration.euler_maruyama"
            )
        extra = {"diffusion": jnp.zeros((n, q), dtype), "dw": jnp.zeros((q,), dtype)}

    def field(x: Array) -> Array:
        f, g = dynamics(x)
        return f + g @ jnp.zeros((m,), dtype)

    mode = _integrator_mode(integrator, x0, field, dt0, extra)
    return m, spec, mode, q
