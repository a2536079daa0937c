"""Model Predictive Path Integral control (MPPI): plain, with barrier costs and a CBF-QP filter,
and with an STL robustness cost.

At each call, from the state ``x (n,)`` at time ``t`` [s] and the warm-start plan
``U (H, m)`` (the previous plan shifted by one step), MPPI draws ``K`` input sequences::

    V_i = clip(U + E_i, -u_max, u_max),      E_i[k] ~ N(0, Sigma)   (i < K, k < H)

rolls each out through the control-affine model ``x' = f(x) + g(x) u`` (one ``integrator``
step of ``dt`` per input, inputs held over the step; with a ``rollout_filter`` each input is
first mapped by it, so the rollouts anticipate the safety filter), scores it with a trajectory cost
``S_i = cost(t, xs_i, V_i)`` (:mod:`cbfkit_mj.planners.mppi_costs`) plus the
information-theoretic input term ``c lambda sum_k U[k]' Sigma^+ (V_i[k] - U[k])`` (``c`` the
configuration's ``control_cost`` in ``[0, 1]``), and averages::

    w_i = exp(-(S_i - min S) / lambda) / sum_j exp(-(S_j - min S) / lambda)
    U  <- sum_i w_i V_i                     (a convex combination: within the limits)

``iterations`` such updates run per call (new noise each). The input applied is ``U[0]``; the
plan handed back is ``U`` shifted by one step (its last input repeated). Samples whose cost is
not finite get weight 0.

Forms (all pure, ``jit``/``vmap``-able; every random draw comes from the ``key`` argument):

- ``planner.step(plan, t, x, key) -> (u, new_plan, data)``: the stateful form that threads the
  plan; ``planner.plan(...)`` the same without the safety filter, ``planner.filter(t, x, u)``
  the filter alone (identity for plain MPPI, the CBF-QP for :func:`mppi_cbf`);
- ``planner.controller(t, x, key) -> (u, data)``: one call from ``planner.initial_plan``
  (no warm start across calls);
- :func:`cbfkit_mj.planners.mppi_loop.simulate_mppi`: the closed loop as one ``lax.scan`` that
  threads the plan. The core's
  ``simulator.execute`` cannot run MPPI: its ``controller(t, x)`` takes no key and carries no
  state between steps.

Run-time status (``data["status"]``, int32): :data:`OK`, :data:`INVALID_STATE` (``t``, ``x`` or
the plan not finite: the input is the clipped warm-start input, zero where not finite) and
:data:`NO_FINITE_SAMPLE` (every rollout's cost is NaN or infinite: the warm-start input). The
returned input and plan are always finite.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from cbfkit_mj import _validate
from cbfkit_mj.integration import forward_euler
from cbfkit_mj.planners import mppi_costs as costs

Array = jax.Array

OK, INVALID_STATE, NO_FINITE_SAMPLE = 0, 1, 2  # data['status']


def _tuple(name: str, value: Any, ndim: int) -> tuple:
    arr = _validate.as_array(name, value, finite=False)
    if arr.ndim != ndim:
        shape = "(m,)" if ndim == 1 else "(m, m)"
        raise ValueError(f"{name} must have shape {shape}, got shape {arr.shape}")
    return tuple(arr.tolist()) if ndim == 1 else tuple(tuple(r) for r in arr.tolist())


@dataclass(frozen=True)
class MPPIConfig:
    """MPPI settings (hashable, immutable).

    Attributes:
        num_samples: ``K >= 1`` sampled input sequences per update.
        horizon: ``H >= 1`` planning steps.
        temperature: ``lambda > 0`` (units of the cost).
        control_limits: ``(m,)`` box ``|u_i| <= u_max_i`` (> 0, ``inf`` for none).
        dt: planning step [s] > 0 (each input is held for ``dt``).
        noise_std: ``(m,)`` standard deviation of the input noise per input (>= 0, units of
            ``u``); or
        noise_cov: ``(m, m)`` symmetric PSD noise covariance ``Sigma`` (give exactly one).
        control_cost: ``c`` in ``[0, 1]``, weight of the input term (1: the
            information-theoretic MPPI; 0: none).
        iterations: updates per call >= 1.
        zero_noise_sample: if True, sample 0 is the warm-start plan itself (noise zero).
    """

    num_samples: int
    horizon: int
    temperature: float
    control_limits: tuple[float, ...]
    dt: float
    noise_std: tuple[float, ...] | None = None
    noise_cov: tuple[tuple[float, ...], ...] | None = None
    control_cost: float = 1.0
    iterations: int = 1
    zero_noise_sample: bool = False

    def __post_init__(self) -> None:
        put = object.__setattr__
        put(self, "num_samples", _validate.positive_int("num_samples", self.num_samples))
        put(self, "horizon", _validate.positive_int("horizon", self.horizon))
        put(self, "iterations", _validate.positive_int("iterations", self.iterations))
        put(self, "temperature", _validate.positive("temperature", self.temperature))
        put(self, "dt", _validate.positive("dt", self.dt))
        lim = _tuple("control_limits", self.control_limits, 1)
        if not lim or any(not (v > 0) for v in lim):  # also rejects NaN
            raise ValueError(
                f"control_limits must be > 0 (|u_i| <= limit_i; inf for none), got {list(lim)}"
            )
        put(self, "control_limits", lim)
        m = len(lim)
        if (self.noise_std is None) == (self.noise_cov is None):
            raise ValueError(
                "give exactly one of noise_std (m,) and noise_cov (m, m), got "
                f"noise_std={self.noise_std!r}, noise_cov={self.noise_cov!r}"
            )
        if self.noise_std is not None:
            std = _tuple("noise_std", self.noise_std, 1)
            if len(std) != m or not all(np.isfinite(s) and s >= 0 for s in std):
                raise ValueError(
                    f"noise_std must hold {m} finite values >= 0 (one per input), got {list(std)}"
                )
            put(self, "noise_std", std)
        else:
            cov = _tuple("noise_cov", self.noise_cov, 2)
            costs._weight_matrix("noise_cov", np.asarray(cov, float), m)  # (m, m) symmetric PSD
            put(self, "noise_cov", cov)
        cc = _validate.finite("control_cost", self.control_cost)
        if not 0.0 <= cc <= 1.0:
            raise ValueError(f"control_cost must be in [0, 1], got {self.control_cost!r}")
        put(self, "control_cost", cc)
        put(self, "zero_noise_sample", bool(self.zero_noise_sample))

    @property
    def num_inputs(self) -> int:
        """``m``."""
        return len(self.control_limits)

    def covariance(self) -> np.ndarray:
        """``Sigma (m, m)``."""
        if self.noise_std is not None:
            return np.diag(np.square(self.noise_std))
        return np.asarray(self.noise_cov, float)


class Planner(NamedTuple):
    """An MPPI controller in its forms (see the module docstring); built by :func:`mppi`,
    :func:`mppi_cbf` or :func:`mppi_stl`.

    ``initial_plan (H, m)``; ``plan(plan, t, x, key) -> (u_mppi (m,), new_plan (H, m), data)``;
    ``filter(t, x, u) -> (u (m,), filter_data)``; ``step`` = ``plan`` then ``filter``;
    ``controller(t, x, key) -> (u, data)`` = ``step`` from ``initial_plan``.
    """

    config: MPPIConfig
    dynamics: Callable
    initial_plan: Array
    plan: Callable
    filter: Callable
    step: Callable
    controller: Callable


def rollout(
    dynamics: Callable,
    x0: Array,
    us: Array,
    dt: float,
    integrator: Callable = forward_euler,
    input_filter: Callable | None = None,
    t0: Any = 0.0,
) -> Array:
    """States ``xs (H + 1, n)`` from ``x0 (n,)`` under inputs ``us (H, m)`` held ``dt`` [s] each:
    ``xs[k + 1] = integrator(xs[k], x -> f(x) + g(x) w_k, dt)``, ``xs[0] = x0``, with
    ``w_k = us[k]``, or ``w_k = input_filter(t0 + k dt, xs[k], us[k])`` if given (e.g.
    :func:`~cbfkit_mj.planners.mppi_costs.cbf_projection_filter`: the input the plant's safety
    filter would apply, evaluated once per planning step)."""
    t0 = jnp.asarray(t0, x0.dtype)

    def body(x: Array, ku: tuple[Array, Array]) -> tuple[Array, Array]:
        k, u = ku
        if input_filter is not None:
            u = jnp.asarray(input_filter(t0 + k.astype(x.dtype) * dt, x, u), u.dtype)

        def xdot(xx: Array) -> Array:
            f, g = dynamics(xx)
            return f + g @ u

        x_new = jnp.asarray(integrator(x, xdot, dt), x.dtype)
        return x_new, x_new

    _, xs = jax.lax.scan(body, x0, (jnp.arange(us.shape[0]), us))
    return jnp.concatenate([x0[None], xs], axis=0)


def mppi_weights(costs: Array, temperature: float) -> Array:
    """``w (K,)``: softmax of ``-costs / temperature`` over the finite costs (0 elsewhere;
    uniform if none is finite)."""
    finite = jnp.isfinite(costs)
    low = jnp.min(jnp.where(finite, costs, jnp.inf))
    z = jnp.where(finite, -(costs - low) / temperature, -jnp.inf)
    z = jnp.where(jnp.any(finite), z, 0.0)
    return jax.nn.softmax(z)


def _check_state(x: Any, plan: Any, h: int, m: int) -> tuple[Array, Array]:
    x = jnp.asarray(x)
    if not jnp.issubdtype(x.dtype, jnp.floating):
        x = x.astype(jnp.result_type(float))
    if x.ndim != 1 or x.shape[0] < 1:
        raise ValueError(f"x must be a state vector of shape (n,), got shape {x.shape}")
    plan = jnp.asarray(plan, x.dtype)
    if plan.shape != (h, m):
        raise ValueError(f"plan must have shape (horizon, m) = ({h}, {m}), got {plan.shape}")
    return x, plan


def _check_dynamics(dynamics: Callable, x: Array, m: int) -> None:
    f, g = jax.eval_shape(dynamics, x)
    n = x.shape[0]
    if f.shape != (n,) or g.shape != (n, m):
        raise ValueError(
            f"dynamics must return f ({n},) and g ({n}, {m}) for x ({n},) and {m} control "
            f"limits, got f {f.shape} and g {g.shape}"
        )


def _identity_filter(lim: np.ndarray) -> Callable:
    def filt(t: Any, x: Array, u: Array) -> tuple[Array, dict[str, Array]]:
        return jnp.clip(u, -lim.astype(u.dtype), lim.astype(u.dtype)), {}

    return filt


def mppi(
    config: MPPIConfig,
    dynamics: Callable,
    cost: Callable,
    integrator: Callable = forward_euler,
    initial_plan: Any = None,
    safety_filter: Callable | None = None,
    return_samples: bool = False,
    rollout_filter: Callable | None = None,
) -> Planner:
    """Plain MPPI (the module docstring) over ``dynamics(x (n,)) -> (f (n,), g (n, m))``.

    Args:
        config: :class:`MPPIConfig`.
        dynamics: control-affine model (any of :mod:`cbfkit_mj.systems`).
        cost: trajectory cost ``(t0, xs (H + 1, n), us (H, m)) -> ()``.
        integrator: core integrator ``(x, xdot, dt) -> x`` taking ``xdot`` as a callable
            (``forward_euler``, ``runge_kutta_4``).
        initial_plan: ``(H, m)`` first warm start (default zeros), within the limits.
        safety_filter: ``(t, x, u) -> (u, data)`` applied to the first input by ``step``
            (default: clip to the limits, no data).
        return_samples: add ``samples (K, H, m)``, ``rollouts (K, H + 1, n)``, ``costs (K,)``
            and ``weights (K,)`` of the last update to ``data``.
        rollout_filter: ``(t, x, u) -> u`` applied to every input of every rollout before it is
            integrated (:func:`rollout`'s ``input_filter``; default none): a model of the
            safety filter the plant applies, so that the plan is scored on the motion the filter
            lets through. The samples, the cost's ``us`` and the weighted average stay the
            unfiltered inputs; the applied input still goes through ``safety_filter``.

    ``data`` keys: ``status ()`` int32, ``u_mppi (m,)`` the MPPI input before the filter,
    ``cost_min ()`` and ``cost_mean ()`` (the weighted mean) of the last update's samples,
    ``ess ()`` its effective sample size ``1 / sum w^2``, and the filter's keys.
    """
    if not isinstance(config, MPPIConfig):
        raise ValueError(f"config must be an MPPIConfig, got {type(config).__name__}")
    for name, fn in (("dynamics", dynamics), ("cost", cost), ("integrator", integrator)):
        if not callable(fn):
            raise ValueError(f"{name} must be callable, got {fn!r}")
    k, h, m = config.num_samples, config.horizon, config.num_inputs
    lim = np.asarray(config.control_limits, float)
    cov = config.covariance()
    eig, vec = np.linalg.eigh(cov)
    chol = vec * np.sqrt(np.clip(eig, 0.0, None))  # Sigma = chol chol'
    sigma_pinv = np.linalg.pinv(cov, hermitian=True)
    lam, dt, cc = config.temperature, config.dt, config.control_cost
    if initial_plan is None:
        plan0 = np.zeros((h, m))
    else:
        plan0 = _validate.as_array("initial_plan", initial_plan, shape=(h, m))
        if np.any(np.abs(plan0) > lim):
            raise ValueError(f"initial_plan must be within control_limits {lim.tolist()}")
    plan0 = jnp.asarray(plan0, jnp.result_type(float))
    filt = _identity_filter(lim) if safety_filter is None else safety_filter
    if not callable(filt):
        raise ValueError(f"safety_filter must be callable (t, x, u) -> (u, data), got {filt!r}")
    if rollout_filter is not None and not callable(rollout_filter):
        raise ValueError(
            f"rollout_filter must be callable (t, x, u) -> u or None, got {rollout_filter!r}"
        )

    def scores(t: Array, x: Array, u_mean: Array, v: Array) -> tuple[Array, Array]:
        xs = jax.vmap(lambda vi: rollout(dynamics, x, vi, dt, integrator, rollout_filter, t))(v)
        s = jax.vmap(cost, in_axes=(None, 0, 0))(t, xs, v).astype(x.dtype)
        if s.shape != (k,):
            raise ValueError(f"cost must return a scalar per rollout, got shape {s.shape[1:]}")
        if cc > 0.0:
            pinv = jnp.asarray(sigma_pinv, x.dtype)
            s = s + cc * lam * jnp.einsum("hm,mn,khn->k", u_mean, pinv, v - u_mean)
        return s, xs

    def update(t: Array, x: Array, u_mean: Array, key: Array) -> tuple:
        eps = jax.random.normal(key, (k, h, m), x.dtype) @ jnp.asarray(chol.T, x.dtype)
        if config.zero_noise_sample:
            eps = eps.at[0].set(0.0)
        lo, hi = jnp.asarray(-lim, x.dtype), jnp.asarray(lim, x.dtype)
        v = jnp.clip(u_mean + eps, lo, hi)
        s, xs = scores(t, x, u_mean, v)
        w = mppi_weights(s, lam)
        any_ok = jnp.any(jnp.isfinite(s))
        new = jnp.where(any_ok, jnp.einsum("k,khm->hm", w, v), u_mean)
        return new, (v, xs, s, w, any_ok)

    def plan_fn(plan: Any, t: Any, x: Any, key: Array) -> tuple[Array, Array, dict]:
        x, plan = _check_state(x, plan, h, m)
        _check_dynamics(dynamics, x, m)
        dtype = x.dtype
        t = jnp.asarray(t, dtype)
        valid = jnp.all(jnp.isfinite(x)) & jnp.isfinite(t) & jnp.all(jnp.isfinite(plan))
        lo, hi = jnp.asarray(-lim, dtype), jnp.asarray(lim, dtype)
        warm = jnp.clip(jnp.where(jnp.isfinite(plan), plan, 0.0), lo, hi)
        xv = jnp.where(valid, x, 0.0)
        tv = jnp.where(valid, t, 0.0)
        keys = jax.random.split(key, config.iterations)
        u_mean = warm
        if config.iterations > 1:
            u_mean, _ = jax.lax.scan(
                lambda u_, k_: (update(tv, xv, u_, k_)[0], None), warm, keys[:-1]
            )
        u_mean, (v, xs, s, w, any_ok) = update(tv, xv, u_mean, keys[-1])
        new = jnp.where(valid, u_mean, warm)
        status = jnp.where(~valid, INVALID_STATE, jnp.where(any_ok, OK, NO_FINITE_SAMPLE)).astype(
            jnp.int32
        )
        finite = jnp.isfinite(s)
        data = {
            "status": status,
            "u_mppi": new[0],
            "cost_min": jnp.min(jnp.where(finite, s, jnp.inf)),
            "cost_mean": jnp.sum(jnp.where(finite, w * s, 0.0)),
            "ess": 1.0 / jnp.sum(w**2),
        }
        if return_samples:
            data.update(samples=v, rollouts=xs, costs=s, weights=w)
        shifted = jnp.concatenate([new[1:], new[-1:]], axis=0)
        return new[0], shifted, data

    def step(plan: Any, t: Any, x: Any, key: Array) -> tuple[Array, Array, dict]:
        u_nom, new_plan, data = plan_fn(plan, t, x, key)
        u, fdata = filt(t, x, u_nom)
        u = jnp.where(jnp.isfinite(u), u, jnp.clip(u_nom, -lim, lim)).astype(u_nom.dtype)
        data = {**data, **fdata}
        return u, new_plan, dict(sorted(data.items()))

    def controller(t: Any, x: Any, key: Array) -> tuple[Array, dict]:
        u, _, data = step(plan0, t, x, key)
        return u, data

    return Planner(config, dynamics, plan0, plan_fn, filt, step, controller)


def mppi_cbf(
    config: MPPIConfig,
    dynamics: Callable,
    cost: Callable,
    barriers: Any,
    qp_barriers: Any = None,
    gamma: float = 0.2,
    violation_weight: float = 1e3,
    condition_weight: float = 1e2,
    crash_cost: float = 0.0,
    p_mat: Any = None,
    solver: str = "auto",
    filter_rollouts: bool = False,
    **kwargs: Any,
) -> Planner:
    """MPPI-CBF: the rollouts' barrier values enter the cost and the first input passes through
    the CBF-QP safety filter, so the closed loop's guarantee is the QP's.

    ``cost`` is extended by :func:`~cbfkit_mj.planners.mppi_costs.barrier_cost` ``(barriers,
    config.dt, gamma, violation_weight, condition_weight, crash_cost)`` (``barriers``: a
    collection, a callable ``h(t, x)`` or a sequence of them, e.g. the obstacle's
    ``|p - c|^2 - r^2``). The filter is
    :func:`~cbfkit_mj.planners.mppi_costs.cbf_qp_filter` over ``qp_barriers`` (a
    ``CertificateCollection`` of relative-degree-one barriers, e.g. rectified; default
    ``barriers`` if that is a collection), ``config.control_limits``, ``p_mat``, ``solver``.

    ``filter_rollouts``: if True, every rollout input passes through
    :func:`~cbfkit_mj.planners.mppi_costs.cbf_projection_filter` over the same ``qp_barriers``,
    limits and ``p_mat`` (closed-form projections onto the QP's CBF half-spaces, once per planning
    step): the rollouts then move as the filtered plant does (e.g. they cannot speed up past a
    speed barrier, and they turn away from an obstacle as the QP would make them), instead of
    following inputs the QP will cut. The applied input is still the QP's.
    Other keyword arguments go to :func:`mppi`.
    """
    qp_bars = barriers if qp_barriers is None else qp_barriers
    filt = costs.cbf_qp_filter(config.control_limits, dynamics, qp_bars, p_mat=p_mat, solver=solver)
    if filter_rollouts:
        if "rollout_filter" in kwargs:
            raise ValueError("give either filter_rollouts=True or a rollout_filter, not both")
        kwargs["rollout_filter"] = costs.cbf_projection_filter(
            config.control_limits, dynamics, qp_bars, p_mat=p_mat
        )
    penalty = costs.barrier_cost(
        barriers, config.dt, gamma, violation_weight, condition_weight, crash_cost
    )
    if not callable(cost):
        raise ValueError(f"cost must be callable (t0, xs, us) -> (), got {cost!r}")
    return mppi(config, dynamics, costs.sum_costs(cost, penalty), safety_filter=filt, **kwargs)


def mppi_stl(
    config: MPPIConfig,
    dynamics: Callable,
    cost: Callable | None,
    formula: Any,
    signals: Callable,
    weight: float = 1.0,
    **kwargs: Any,
) -> Planner:
    """MPPI with an STL robustness cost: ``cost + stl_cost(formula, signals, config.dt, weight)``
    (:func:`~cbfkit_mj.planners.mppi_costs.stl_cost`; ``cost`` may be None). Other keyword
    arguments go to :func:`mppi`."""
    term = costs.stl_cost(formula, signals, config.dt, weight)
    total = term if cost is None else costs.sum_costs(cost, term)
    return mppi(config, dynamics, total, **kwargs)


__all__ = [
    "MPPIConfig",
    "Planner",
    "mppi",
    "mppi_cbf",
    "mppi_stl",
    "rollout",
    "mppi_weights",
    "OK",
    "INVALID_STATE",
    "NO_FINITE_SAMPLE",
]
