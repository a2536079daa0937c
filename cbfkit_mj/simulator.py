"""Closed-loop simulation: one compiled ``lax.scan`` per configuration, and batched Monte Carlo.

Each step ``k`` (time ``t = k dt``) runs, in this order (the CBFkit loop)::

    y        = sensor(t, x, sigma, key_s)             # measurement of the true state
    z, c     = estimator(t, y, z, u_prev, c)          # state estimate and covariance
    u, data  = controller(t, z)                       # feedback on the estimate
    f, g     = dynamics(x)
    w        = perturbation(x, u, f, g)(key_p)        # held over the step (zero if None)
    x        = integrator(x, xdot, dt)                # xdot(x') = f(x') + g(x') u + w
               (+ diffusion=G(x), dw=dW when ``diffusion`` is given: Euler-Maruyama)

Row ``k`` of the returned ``x`` is the state *after* step ``k``; ``u``, ``z``, ``p`` and the
``data`` values are those used during step ``k``. At step 0 the estimator starts from
``z = x0``, ``c = c0`` (zeros by default) and ``u_prev = 0``. The per-step keys are
``fold_in(fold_in(key, i), k)`` for the sensor (``i = 0``), the perturbation (``1``) and the
diffusion (``2``), so a run is a pure function of ``key``.

Compiled programs are cached on the identity (or hash) of the functions and on the static
arguments (``num_steps``, the state size and dtype, whether ``sigma`` is given, the key type, the
Monte Carlo chunk shape); ``x0``, ``dt``, ``sigma``, ``c0`` and the keys are traced, so calling
again with new values of those does not trace or compile again. Pass the *same* function objects
to benefit: building a fresh closure before every call defeats any cache.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from cbfkit_mj import _validate
from cbfkit_mj.simulator_setup import (
    _as_key,
    _check_callable,
    _data_spec,
    _float_dtype,
    _is_single_key,
    _normalise_data,
    _setup,
    _state_shape_error,
)

Array = jax.Array

_CACHE_SIZE = 64
_cache: OrderedDict[tuple, _Program] = OrderedDict()
_stats = {"hits": 0, "misses": 0}


class _Program(NamedTuple):
    """A compiled-on-first-call closed loop and what the setup learned about it."""

    run: Callable[..., Any]
    m: int
    dkeys: tuple[str, ...]


class _Ident:
    """Cache-key wrapper that hashes and compares by identity (holds a strong reference)."""

    __slots__ = ("obj",)

    def __init__(self, obj: Any) -> None:
        self.obj = obj

    def __hash__(self) -> int:
        return id(self.obj)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, _Ident) and other.obj is self.obj


def _fn_key(obj: Any) -> Any:
    """Hashable functions (plain functions, bound methods, partials) key by their own hash;
    unhashable callables (e.g. pytrees holding arrays) by identity."""
    if obj is None:
        return None
    try:
        hash(obj)
    except TypeError:
        return ("id", _Ident(obj))
    return ("h", obj)


def cache_info() -> dict[str, int]:
    """Counts of compiled-program cache hits, misses and the current number of entries."""
    return {"hits": _stats["hits"], "misses": _stats["misses"], "size": len(_cache)}


def clear_cache() -> None:
    """Drop every cached program (the next call traces and compiles again)."""
    _cache.clear()
    _stats["hits"] = 0
    _stats["misses"] = 0


# --------------------------------------------------------------------------- the loop


def _make_rollout(
    n: int,
    dtype: Any,
    num_steps: int,
    m: int,
    spec: tuple,
    takes_callable: bool,
    q: int,
    dynamics: Any,
    integrator: Any,
    controller: Any,
    sensor: Any,
    estimator: Any,
    perturbation: Any,
    diffusion: Any,
) -> Callable:
    """Pure ``rollout(x0, dt, key, sigma, c0) -> (x, u, z, p, data_values)`` (not jitted)."""
    dkeys = tuple(k for k, _, _ in spec)

    def rollout(x0: Array, dt: Array, key: Array, sigma: Array | None, c0: Array) -> tuple:
        # one key stream per consumer (sensor, perturbation, diffusion); unused ones cost nothing
        streams = tuple(jax.random.fold_in(key, i) for i in range(3))

        def body(carry: tuple, k: Array) -> tuple:
            x, z, c, u_prev = carry
            t = k.astype(dtype) * dt
            ks, kp, kd = (jax.random.fold_in(b, k) for b in streams)
            y = sensor(t, x, sigma, ks)
            z, c = estimator(t, y, z, u_prev, c)
            z = jnp.asarray(z, dtype)
            c = jnp.asarray(c, dtype)
            u, data = controller(t, z)
            data = _normalise_data(data)
            got = _data_spec(data)
            if got != spec:
                raise ValueError(
                    "controller data dict must have the same keys and leaf shapes at every "
                    f"call; first call gave {_fmt_spec(spec)}, a later call gave {_fmt_spec(got)}"
                )
            u = jnp.asarray(u, dtype)
            f, g = dynamics(x)
            if perturbation is not None:
                w = jnp.asarray(perturbation(x, u, f, g)(kp), dtype)
            else:
                w = jnp.zeros((n,), dtype)

            if takes_callable:

                def xdot(xx: Array) -> Array:
                    ff, gg = dynamics(xx)
                    return ff + gg @ u + w
            else:
                xdot = f + g @ u + w

            if diffusion is not None:
                dw = jax.random.normal(kd, (q,), dtype) * jnp.sqrt(dt)
                x_new = integrator(x, xdot, dt, diffusion=diffusion(x), dw=dw)
            else:
                x_new = integrator(x, xdot, dt)
            x_new = jnp.asarray(x_new, dtype)
            vals = tuple(jnp.asarray(data[k]) for k in dkeys)
            return (x_new, z, c, u), (x_new, u, z, c, vals)

        carry0 = (x0, x0, c0, jnp.zeros((m,), dtype))
        _, out = jax.lax.scan(body, carry0, jnp.arange(num_steps))
        return out

    return rollout


def _fmt_spec(spec: tuple) -> str:
    return "{" + ", ".join(f"{k!r}: {s}" for k, s, _ in spec) + "}"


def _program(
    batched: tuple | None,
    x0: Array,
    c0: Array,
    sigma: Array | None,
    key: Array,
    num_steps: int,
    fns: tuple,
    arg: tuple[str, tuple[int, ...]] | None = None,
) -> _Program:
    """Cached compiled program for these functions and static arguments (``arg``: the state
    argument's name and shape, for :func:`_setup`'s messages)."""
    dynamics, integrator, controller, sensor, estimator, perturbation, diffusion = fns
    cache_key = (
        tuple(_fn_key(f) for f in fns),
        num_steps,
        x0.shape[-1],
        np.dtype(x0.dtype),
        None if sigma is None else tuple(sigma.shape),
        tuple(key.shape[-1:])
        if not jnp.issubdtype(key.dtype, jax.dtypes.prng_key)
        else str(key.dtype),
        batched,
    )
    prog = _cache.get(cache_key)
    if prog is not None:
        _stats["hits"] += 1
        _cache.move_to_end(cache_key)
        return prog
    _stats["misses"] += 1
    x1 = x0[0] if batched else x0
    k1 = key[0] if batched else key
    m, spec, mode, q = _setup(x1, c0, sigma, k1, *fns, arg=arg)
    rollout = _make_rollout(x1.shape[0], x1.dtype, num_steps, m, spec, mode, q, *fns)
    if batched:
        rollout = jax.vmap(rollout, in_axes=(0, None, 0, None, None))
    prog = _Program(jax.jit(rollout), m, tuple(k for k, _, _ in spec))
    _cache[cache_key] = prog
    while len(_cache) > _CACHE_SIZE:
        _cache.popitem(last=False)
    return prog


def _common_args(dt: Any, num_steps: Any, sigma: Any, fns: tuple) -> tuple:
    names = (
        "dynamics",
        "integrator",
        "controller",
        "sensor",
        "estimator",
        "perturbation",
        "diffusion",
    )
    for name, fn in zip(names, fns, strict=True):
        _check_callable(name, fn, optional=name in ("perturbation", "diffusion"))
    dt = _validate.positive("dt", dt)
    num_steps = _validate.positive_int("num_steps", num_steps)
    if sigma is not None:
        s = _validate.as_array("sigma", sigma)
        if s.ndim != 2 or s.shape[0] != s.shape[1]:
            raise ValueError(f"sigma must be a square (p, p) covariance, got shape {s.shape}")
        sigma = jnp.asarray(s, _float_dtype())
    return dt, num_steps, sigma


def _c0(c0: Any, n: int) -> Array:
    if c0 is None:
        return jnp.zeros((n, n), _float_dtype())
    return jnp.asarray(_validate.as_array("c0", c0, (n, n)), _float_dtype())


def execute(
    x0: Any,
    dt: float,
    num_steps: int,
    dynamics: Callable,
    integrator: Callable,
    controller: Callable,
    sensor: Callable,
    estimator: Callable,
    perturbation: Callable | None = None,
    sigma: Any = None,
    key: Any = None,
    diffusion: Callable | None = None,
    c0: Any = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, list[str], list[np.ndarray]]:
    """Simulate one closed-loop trajectory.

    Args:
        x0: ``(n,)`` initial state (finite).
        dt: step [s], > 0.
        num_steps: number of steps ``T`` >= 1.
        dynamics: ``x -> (f (n,), g (n, m))``.
        integrator: ``(x, xdot, dt) -> x``; ``xdot`` is passed as a callable ``x -> (n,)`` if the
            integrator accepts one (RK4), else as the array ``f + g u + w`` at ``x``.
        controller: ``(t, x) -> (u (m,), data)``; ``data`` a dict of arrays with the same keys
            and shapes at every call.
        sensor: ``(t, x, sigma, key) -> y (p,)``.
        estimator: ``(t, y, z, u, c) -> (z (n,), c (n, n))``.
        perturbation: ``(x, u, f, g) -> (key -> (n,))`` added to the derivative, or None.
        sigma: ``(p, p)`` sensor noise covariance passed to ``sensor`` (or None).
        key: ``jax.random`` key (default ``PRNGKey(0)``).
        diffusion: ``x -> (n, q)`` SDE diffusion ``sigma(x)``; then each step samples
            ``dW ~ N(0, dt I_q)`` and calls ``integrator(x, xdot, dt, diffusion=G, dw=dW)``
            (use ``integration.euler_maruyama``).
        c0: ``(n, n)`` initial estimate covariance (default zeros: ``z0 = x0`` is exact).

    Returns:
        ``x (T, n), u (T, m), z (T, n), p (T, n, n), dkeys, dvals`` as NumPy arrays, with
        ``dvals[i]`` the controller's ``data[dkeys[i]]`` stacked over steps ``(T, ...)``.
    """
    fns = (dynamics, integrator, controller, sensor, estimator, perturbation, diffusion)
    dt, num_steps, sigma = _common_args(dt, num_steps, sigma, fns)
    x0a = _validate.as_array("x0", x0)
    if x0a.ndim != 1 or x0a.shape[0] < 1:
        raise _state_shape_error("x0", x0a.shape, dynamics, batched=False)
    x0j = jnp.asarray(x0a, _float_dtype())
    c0j = _c0(c0, x0j.shape[0])
    keyj = jax.random.PRNGKey(0) if key is None else _as_key("key", key, batched=False)
    prog = _program(None, x0j, c0j, sigma, keyj, num_steps, fns, arg=("x0", x0a.shape))
    dtj = jnp.asarray(dt, x0j.dtype)
    out = jax.device_get(prog.run(x0j, dtj, keyj, sigma, c0j))
    x, u, z, p, vals = out
    return (
        np.asarray(x),
        np.asarray(u),
        np.asarray(z),
        np.asarray(p),
        list(prog.dkeys),
        [np.asarray(v) for v in vals],
    )


def monte_carlo(
    x0s: Any,
    dt: float,
    num_steps: int,
    dynamics: Callable,
    integrator: Callable,
    controller: Callable,
    sensor: Callable,
    estimator: Callable,
    perturbation: Callable | None = None,
    sigma: Any = None,
    keys: Any = None,
    diffusion: Callable | None = None,
    c0: Any = None,
    chunk_size: int = 1024,
    progress: bool = False,
    key: Any = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, list[str], list[np.ndarray]]:
    """Simulate ``B`` trials at once: ``vmap`` of :func:`execute`'s loop, run in chunks.

    Trial ``i`` starts at ``x0s[i]`` with key ``keys[i]`` and equals
    ``execute(x0s[i], ..., key=keys[i])`` (up to float rounding of batched kernels).

    Args:
        x0s: ``(B, n)`` initial states.
        keys: ``(B,)`` typed keys or ``(B, 2)`` raw keys, or one key (split into ``B``); if
            None, ``key`` (or ``PRNGKey(0)``) is split into ``B`` keys.
        chunk_size: trials per compiled call (memory bound); the last chunk is padded so every
            chunk reuses one compiled program.
        progress: show a ``rich`` progress bar over chunks (for command-line use), labelled
            "compiling" until the first chunk (which compiles the program) is done.
        Other arguments as in :func:`execute` (shared by all trials).

    Returns:
        ``x (B, T, n), u (B, T, m), z (B, T, n), p (B, T, n, n), dkeys, dvals`` (NumPy), with
        ``dvals[i]`` of shape ``(B, T, ...)``.
    """
    fns = (dynamics, integrator, controller, sensor, estimator, perturbation, diffusion)
    dt, num_steps, sigma = _common_args(dt, num_steps, sigma, fns)
    chunk_size = _validate.positive_int("chunk_size", chunk_size)
    x0a = _validate.as_array("x0s", x0s)
    if x0a.ndim != 2 or x0a.shape[1] < 1:
        raise _state_shape_error("x0s", x0a.shape, dynamics, batched=True)
    b, n = x0a.shape
    if b < 1:
        raise ValueError(f"x0s must hold at least one trial (B >= 1), got shape {x0a.shape}")
    x0j = jnp.asarray(x0a, _float_dtype())
    c0j = _c0(c0, n)

    if keys is None:
        base = jax.random.PRNGKey(0) if key is None else _as_key("key", key, batched=False)
        keysj = jax.random.split(base, b)
    else:
        arr = jnp.asarray(keys)
        if _is_single_key(arr):
            keysj = jax.random.split(_as_key("keys", arr, batched=False), b)
        else:
            keysj = _as_key("keys", arr, batched=True)
            if keysj.shape[0] != b:
                raise ValueError(
                    f"keys must hold one key per trial ({b}), got {keysj.shape[0]} keys"
                )

    size = min(chunk_size, b)
    n_chunks = -(-b // size)
    prog = _program(
        ("mc", size), x0j[:size], c0j, sigma, keysj[:size], num_steps, fns, arg=("x0s", x0a.shape)
    )
    dtj = jnp.asarray(dt, x0j.dtype)

    bar = None
    if progress:
        from rich.progress import Progress

        bar = Progress(transient=False)
        bar.start()
        label = f"Monte Carlo ({b} trials)"
        task = bar.add_task(f"{label}: compiling", total=n_chunks)
    parts: list[Any] = []
    try:
        for i in range(n_chunks):
            lo, hi = i * size, min((i + 1) * size, b)
            xs, ks = x0j[lo:hi], keysj[lo:hi]
            if hi - lo < size:  # pad the last chunk to the compiled shape
                pad = size - (hi - lo)
                xs = jnp.concatenate([xs, jnp.repeat(xs[-1:], pad, axis=0)])
                ks = jnp.concatenate([ks, jnp.repeat(ks[-1:], pad, axis=0)])
            out = jax.device_get(prog.run(xs, dtj, ks, sigma, c0j))
            parts.append(jax.tree_util.tree_map(lambda a, k=hi - lo: np.asarray(a)[:k], out))
            if bar is not None:
                bar.update(task, advance=1, description=label)
    finally:
        if bar is not None:
            bar.stop()
    x, u, z, p, vals = (
        jax.tree_util.tree_map(lambda *a: np.concatenate(a, axis=0), *parts)
        if len(parts) > 1
        else parts[0]
    )
    return (
        np.asarray(x),
        np.asarray(u),
        np.asarray(z),
        np.asarray(p),
        list(prog.dkeys),
        [np.asarray(v) for v in vals],
    )


__all__ = ["execute", "monte_carlo", "cache_info", "clear_cache"]
