"""The reach-avoid dynamic unicycle of the CBFkit paper as pure functions (the environments'
functional core).

State ``x = [px, py, v, theta]`` [m, m, m/s, rad], input ``u = [a, omega]`` [m/s^2, rad/s]
(:func:`cbfkit_mj.systems.dynamic_unicycle`), integrated over ``dt`` by
:mod:`cbfkit_mj.integration`. The robot starts near ``start`` (at rest, heading
``start_heading``, jittered uniformly within ``start_jitter``), must reach ``goal`` and keep
out of the disc ``obstacle`` (centre, radius) under the speed limit ``|v| <= v_max``. The safe
set is ``{h_obstacle >= 0} and {h_speed >= 0}`` with the paper's barriers::

    h_obstacle = |p - c|^2 - r^2   [m^2]        h_speed = v_max^2 - v^2   [m^2/s^2]

The safety filter (:func:`filter_function`) is the core's CBF-QP
(:func:`cbfkit_mj.controllers.vanilla_cbf_clf_qp_controller`) with the agent's action as the
nominal input, on the obstacle barrier rectified to relative degree one (exponential CBF,
``roots``) and the speed barrier, as in the paper's Listing 3.

Reward per step (dimensionless)::

    r = (d_k - d_{k+1}) / (v_max dt) - effort_weight * sum_i (u_i / limit_i)^2

``d`` the distance to the goal [m]: full speed straight at the goal earns about 1 per step.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from cbfkit_mj import _validate
from cbfkit_mj.certificates import (
    CertificateCollection,
    certificate_package,
    circle_obstacle,
    concatenate_certificates,
    linear_class_k,
    rectify_relative_degree,
    speed_limit,
)
from cbfkit_mj.controllers import vanilla_cbf_clf_qp_controller
from cbfkit_mj.gym.safety_filter import FilterResult
from cbfkit_mj.integration import forward_euler, runge_kutta_4
from cbfkit_mj.systems import dynamic_unicycle, wrap_angle

Array = jax.Array

INTEGRATORS = ("forward_euler", "runge_kutta_4")
BARRIER_NAMES = ("h_obstacle", "h_speed")
#: the fields the safety filter depends on (its compiled function is shared by configs that
#: agree on them) and those the model's step and start depend on
FILTER_FIELDS = (
    "obstacle_center",
    "obstacle_radius",
    "v_max",
    "control_limits",
    "obstacle_alpha",
    "speed_alpha",
    "roots",
    "cost_weights",
)
MODEL_FIELDS = (
    "start",
    "start_heading",
    "start_jitter",
    "goal",
    "goal_tolerance",
    "obstacle_center",
    "obstacle_radius",
    "v_max",
    "control_limits",
    "dt",
    "integrator",
    "effort_weight",
)
_COMPILED: dict[tuple[Any, ...], Any] = {}


def _cached(name: str, config: ReachAvoidConfig, fields: tuple[str, ...], build: Callable) -> Any:
    """``build()``, once per ``name`` and the values of ``fields`` of ``config`` (so configs
    that differ only in, e.g., ``max_steps`` share compiled functions)."""
    key = (name, *(getattr(config, f) for f in fields))
    if key not in _COMPILED:
        _COMPILED[key] = build()
    return _COMPILED[key]


def _pair(name: str, value: Any) -> tuple[float, float]:
    arr = _validate.as_array(name, value, shape=(2,))
    return float(arr[0]), float(arr[1])


@dataclass(frozen=True)
class ReachAvoidConfig:
    """The reach-avoid task (frozen, hashable; compiled functions are shared by configs that
    agree on the fields they depend on: :data:`FILTER_FIELDS`, :data:`MODEL_FIELDS`).

    Fields (SI units): ``start (2,)`` [m], ``start_heading`` [rad], ``start_jitter (3,)`` the
    half-widths of the uniform jitter of ``(px, py, theta)`` [m, m, rad], ``goal (2,)`` [m],
    ``goal_tolerance`` [m] (terminated inside it), ``obstacle_center (2,)`` [m],
    ``obstacle_radius`` [m], ``v_max`` [m/s], ``control_limits (2,)`` ``|a| <= [0]`` [m/s^2],
    ``|omega| <= [1]`` [rad/s], ``dt`` [s], ``max_steps`` (truncated after it), ``integrator``
    (one of :data:`INTEGRATORS`), ``obstacle_alpha`` and ``speed_alpha`` [1/s] the linear
    class-K gains of the filter's conditions, ``roots (2,)`` (< 0) of the obstacle barrier's
    rectification, ``cost_weights (2,)`` the diagonal of the QP's ``P``, ``effort_weight`` of
    the reward. Bad values raise ``ValueError`` naming the field and the value.
    """

    start: tuple[float, float] = (2.0, 2.0)
    start_heading: float = -3.0 * math.pi / 4.0
    start_jitter: tuple[float, float, float] = (0.1, 0.1, 0.1)
    goal: tuple[float, float] = (-2.0, -2.0)
    goal_tolerance: float = 0.1
    obstacle_center: tuple[float, float] = (0.9, 1.0)
    obstacle_radius: float = 0.5
    v_max: float = 1.0
    control_limits: tuple[float, float] = (1.0, math.pi)
    dt: float = 0.01
    max_steps: int = 1000
    integrator: str = "forward_euler"
    obstacle_alpha: float = 10.0
    speed_alpha: float = 1.0
    roots: tuple[float, float] = (-1.0, -1.0)
    cost_weights: tuple[float, float] = (1.0, 0.1)
    effort_weight: float = 0.01

    def __post_init__(self) -> None:
        s = object.__setattr__
        s(self, "start", _pair("start", self.start))
        s(self, "start_heading", _validate.finite("start_heading", self.start_heading))
        jitter = _validate.as_array("start_jitter", self.start_jitter, shape=(3,))
        if np.any(jitter < 0):
            raise ValueError(f"start_jitter must be >= 0, got {jitter.tolist()}")
        s(self, "start_jitter", tuple(float(v) for v in jitter))
        s(self, "goal", _pair("goal", self.goal))
        s(self, "goal_tolerance", _validate.positive("goal_tolerance", self.goal_tolerance))
        s(self, "obstacle_center", _pair("obstacle_center", self.obstacle_center))
        s(self, "obstacle_radius", _validate.positive("obstacle_radius", self.obstacle_radius))
        s(self, "v_max", _validate.positive("v_max", self.v_max))
        limits = _pair("control_limits", self.control_limits)
        if min(limits) <= 0:
            raise ValueError(f"control_limits must be > 0, got {list(limits)}")
        s(self, "control_limits", limits)
        s(self, "dt", _validate.positive("dt", self.dt))
        s(self, "max_steps", _validate.positive_int("max_steps", self.max_steps))
        s(self, "integrator", _validate.one_of("integrator", self.integrator, INTEGRATORS))
        s(self, "obstacle_alpha", _validate.positive("obstacle_alpha", self.obstacle_alpha))
        s(self, "speed_alpha", _validate.positive("speed_alpha", self.speed_alpha))
        roots = _pair("roots", self.roots)
        if max(roots) >= 0:
            raise ValueError(f"roots must be < 0, got {list(roots)}")
        s(self, "roots", roots)
        weights = _pair("cost_weights", self.cost_weights)
        if min(weights) <= 0:
            raise ValueError(f"cost_weights must be > 0, got {list(weights)}")
        s(self, "cost_weights", weights)
        s(self, "effort_weight", _validate.nonnegative("effort_weight", self.effort_weight))
        gap = math.dist(self.start, self.obstacle_center) - self.obstacle_radius
        if gap <= math.hypot(*self.start_jitter[:2]):
            raise ValueError(
                f"start must lie outside the obstacle by more than the jitter, got start "
                f"{list(self.start)} at {gap:.3f} m from its edge"
            )


class StepOutcome(NamedTuple):
    """One step of :func:`step`: ``state (4,)`` the next state, ``reward ()``, ``terminated ()``
    bool (goal reached), ``barriers (2,)`` ``[h_obstacle, h_speed]`` of the next *true* state,
    ``unsafe ()`` bool (some barrier < 0), ``goal_distance ()`` [m]."""

    state: Array
    reward: Array
    terminated: Array
    barriers: Array
    unsafe: Array
    goal_distance: Array


def initial_state(config: ReachAvoidConfig, key: Array) -> Array:
    """The start ``x0 (4,)`` float32 of an episode drawn from ``key``: ``start`` and
    ``start_heading`` jittered uniformly within ``start_jitter``, speed 0."""
    jitter = jax.random.uniform(key, (3,), minval=-1.0, maxval=1.0) * jnp.asarray(
        config.start_jitter, jnp.float32
    )
    px, py = jnp.asarray(config.start, jnp.float32) + jitter[:2]
    th = jnp.float32(config.start_heading) + jitter[2]
    return jnp.stack([px, py, jnp.zeros((), jnp.float32), th])


def true_barriers(config: ReachAvoidConfig, x: Array) -> Array:
    """``[h_obstacle, h_speed]`` ``(2,)`` of the state ``x (4,)`` (the core's
    :func:`~cbfkit_mj.certificates.circle_obstacle` and
    :func:`~cbfkit_mj.certificates.speed_limit`): the safe set is where both are ``>= 0``."""
    h_o = circle_obstacle(config.obstacle_center, config.obstacle_radius)
    h_v = speed_limit(config.v_max, index=2)
    t = jnp.zeros((), x.dtype)
    return jnp.stack([h_o(t, x), h_v(t, x)])


def goal_distance(config: ReachAvoidConfig, x: Array) -> Array:
    """Distance ``()`` [m] of ``x[:2]`` to the goal."""
    return jnp.linalg.norm(x[:2] - jnp.asarray(config.goal, x.dtype))


def observation(x: Array) -> Array:
    """The observation ``(4,)`` of the state: ``x`` with ``theta`` wrapped to ``(-pi, pi]``."""
    return x.at[3].set(wrap_angle(x[3]))


def clip_action(config: ReachAvoidConfig, u: Array) -> Array:
    """``u (2,)`` clipped to the control limits."""
    lim = jnp.asarray(config.control_limits, u.dtype)
    return jnp.clip(u, -lim, lim)


def step(config: ReachAvoidConfig, x: Array, u: Array) -> StepOutcome:
    """Advance ``x (4,)`` by one ``dt`` under ``u (2,)`` (clipped to the limits first): the
    :class:`StepOutcome` with the reward of the module docstring."""
    dynamics = dynamic_unicycle()
    u = clip_action(config, jnp.asarray(u, x.dtype))

    def xdot(z: Array) -> Array:
        f, g = dynamics(z)
        return f + g @ u

    integrate = forward_euler if config.integrator == "forward_euler" else runge_kutta_4
    x_next = integrate(x, xdot, config.dt)
    d0, d1 = goal_distance(config, x), goal_distance(config, x_next)
    lim = jnp.asarray(config.control_limits, x.dtype)
    effort = jnp.sum((u / lim) ** 2)
    reward = (d0 - d1) / (config.v_max * config.dt) - config.effort_weight * effort
    h = true_barriers(config, x_next)
    return StepOutcome(
        x_next, reward, d1 <= config.goal_tolerance, h, jnp.any(h < 0), d1.astype(x.dtype)
    )


def filter_barriers(config: ReachAvoidConfig) -> CertificateCollection:
    """The filter's barriers (cached per config): the obstacle barrier (relative degree 2)
    rectified to relative degree one, ``b = h' - p1 h`` with ``p1 = roots[0]`` (the exponential
    CBF; ``roots = (-1, -1)`` gives the paper's ``b = h' + h``), with the condition
    ``obstacle_alpha * b``, and the speed barrier with ``speed_alpha * h``."""

    def build() -> CertificateCollection:
        obstacle = rectify_relative_degree(
            circle_obstacle(config.obstacle_center, config.obstacle_radius),
            dynamic_unicycle(),
            4,
            roots=jnp.asarray(config.roots),
        )
        speed = certificate_package(lambda: speed_limit(config.v_max, index=2), n=4)
        return concatenate_certificates(
            obstacle(certificate_conditions=linear_class_k(config.obstacle_alpha)),
            speed(certificate_conditions=linear_class_k(config.speed_alpha)),
        )

    return _cached("barriers", config, FILTER_FIELDS, build)


def filter_step(config: ReachAvoidConfig) -> Callable[[Array, Array, Array], FilterResult]:
    """The CBF-QP safety filter ``step(t [s], x (4,), u_raw (2,)) -> FilterResult`` with the
    agent's ``u_raw`` as the nominal input:
    :func:`~cbfkit_mj.controllers.vanilla_cbf_clf_qp_controller` on :func:`filter_barriers`
    (built here, outside any trace). ``hint`` is ``None`` and ``extra`` empty. Pure;
    ``jit``/``vmap``-able."""
    barriers = filter_barriers(config)
    limits = np.asarray(config.control_limits)
    p_mat = np.diag(config.cost_weights)
    dynamics = dynamic_unicycle()

    def step(t: Array, x: Array, u_raw: Array) -> FilterResult:
        u_raw = jnp.asarray(u_raw, x.dtype)
        controller = vanilla_cbf_clf_qp_controller(
            limits, lambda t, x: u_raw, dynamics, barriers, p_mat=p_mat
        )
        u, data = controller(t, x)
        return FilterResult(u, data["status"], data["h"], None, {})

    return step


def filter_function(config: ReachAvoidConfig) -> Callable[[Any, Array], FilterResult]:
    """``fn(context, u_raw (2,)) -> FilterResult`` jitted once per filter (the
    :data:`FILTER_FIELDS` of ``config``), ``context = (t (), x (4,))``: :func:`filter_step`."""

    def build() -> Callable[[Any, Array], FilterResult]:
        step = filter_step(config)
        return jax.jit(lambda context, u_raw: step(context[0], context[1], u_raw))

    return _cached("filter", config, FILTER_FIELDS, build)


def batched_filter_function(config: ReachAvoidConfig) -> Callable[[Any, Array], FilterResult]:
    """:func:`filter_step` vmapped over ``N`` environments and jitted once per filter:
    ``fn((t (N,), x (N, 4)), u_raw (N, 2)) -> FilterResult`` of ``(N, ...)`` arrays."""

    def build() -> Callable[[Any, Array], FilterResult]:
        fn = jax.vmap(filter_step(config))
        return jax.jit(lambda context, u_raw: fn(context[0], context[1], u_raw))

    return _cached("batched_filter", config, FILTER_FIELDS, build)


def compiled_model(config: ReachAvoidConfig, batched: bool) -> tuple[Callable, Callable]:
    """``(start, advance)`` jitted once per model (the :data:`MODEL_FIELDS` of ``config``):
    ``start(key) -> (x0 (4,), obs (4,), barriers (2,), unsafe (), goal_distance ())`` and
    ``advance(x, u) -> (StepOutcome, obs)``; vmapped over a leading ``N`` axis when
    ``batched``."""
    return _cached(f"model_{batched}", config, MODEL_FIELDS, lambda: _model(config, batched))


def _model(config: ReachAvoidConfig, batched: bool) -> tuple[Callable, Callable]:

    def start(key: Array) -> tuple[Array, ...]:
        x0 = initial_state(config, key)
        h = true_barriers(config, x0)
        return x0, observation(x0), h, jnp.any(h < 0), goal_distance(config, x0)

    def advance(x: Array, u: Array) -> tuple[StepOutcome, Array]:
        out = step(config, x, u)
        return out, observation(out.state)

    if batched:
        return jax.jit(jax.vmap(start)), jax.jit(jax.vmap(advance))
    return jax.jit(start), jax.jit(advance)


def observation_bounds(config: ReachAvoidConfig) -> tuple[np.ndarray, np.ndarray]:
    """``(low, high)`` ``(4,)`` float32 of the observation: the positions within the farthest
    an episode can reach at full acceleration (``0.5 a_max T^2`` beyond the start and the goal,
    ``T = max_steps dt``), the speed within ``a_max T``, the heading within ``[-pi, pi]``."""
    horizon = config.max_steps * config.dt
    a_max = config.control_limits[0]
    reach = max(map(abs, (*config.start, *config.goal))) + sum(config.start_jitter[:2])
    p = reach + 0.5 * a_max * horizon**2 + 1.0
    v = a_max * horizon + 1.0
    high = np.array([p, p, v, np.pi], np.float32)
    return -high, high


__all__ = [
    "BARRIER_NAMES",
    "FILTER_FIELDS",
    "INTEGRATORS",
    "MODEL_FIELDS",
    "ReachAvoidConfig",
    "StepOutcome",
    "batched_filter_function",
    "clip_action",
    "compiled_model",
    "filter_barriers",
    "filter_function",
    "filter_step",
    "goal_distance",
    "initial_state",
    "observation",
    "observation_bounds",
    "step",
    "true_barriers",
]
