"""One falsification candidate's closed-loop trial, compiled and batched.

A candidate is a unit-cube point ``u`` of a :class:`~cbfkit_mj.hsr.falsification.space.SearchSpace`
and a trial seed. Its trial is the closed loop of :func:`cbfkit_mj.hsr.closed_loop.simulate`
itself: the trial init of the scenario with the searched human ranges collapsed to the
candidate's values, the controller side ``closed_loop.controller_side`` (the noise std a traced
value when it is searched) and the plant, stepped in one ``lax.scan``. :func:`_programs`
compiles its robustness (and gradients) batched over candidates.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from cbfkit_mj import stl
from cbfkit_mj._validate import one_of
from cbfkit_mj.hsr.falsification.space import NOISE, SearchSpace, _scenario_at, search_space
from cbfkit_mj.hsr.geometry import base_centre
from cbfkit_mj.hsr.physics import FUSED_PLANTS
from cbfkit_mj.hsr.requirements import requirements, signals
from cbfkit_mj.hsr.scenario import CONTROLLER_KINDS, Scenario

Array = jax.Array

SEARCH_BACKENDS = FUSED_PLANTS
#: the controllers a search can test (``scenario.controller.kind`` by default)
CONTROLLERS = CONTROLLER_KINDS
#: ``--compare``: every controller kind, the nominal baseline first
COMPARE_ORDER = ("nominal", *(k for k in CONTROLLERS if k != "nominal"))
_MAX_SEED = 2**31 - 1


def _trial_function(
    scenario: Scenario,
    kind: str,
    backend: str,
    space: SearchSpace,
    formulas: tuple[tuple[str, stl.Formula], ...],
) -> Callable:
    """``run(u (dim,), key) -> (signals {name: (T,)}, aux)`` of one candidate (unit-cube point
    ``u`` of ``space``, trial key ``key``); aux ``min_distance ()`` [m], ``qp_infeasible_steps ()``,
    ``contact ()`` (engine contact, MJX only).

    The trial is the closed loop of :func:`cbfkit_mj.hsr.closed_loop.simulate` itself: its
    trial init (with the searched human ranges collapsed to the candidate's values), its
    controller side (``closed_loop.controller_side``, with the noise std a traced value on the
    levels of :meth:`SearchSpace.noise_grid` when the noise is searched) and its plant, stepped
    as the fused backends step them."""
    from cbfkit_mj.hsr import closed_loop as CL
    from cbfkit_mj.hsr.plants import scenario_plant

    n_steps = scenario.simulation.num_steps
    plant = scenario_plant(scenario, backend)
    i_noise = space.names.index(NOISE) if NOISE in space.names else None
    levels = None if i_noise is None else tuple(float(v) for v in space.noise_grid())
    loop = CL.controller_side(scenario, kind, noise_levels=levels)

    def run(u: Array, key: Array) -> tuple[dict[str, Array], dict[str, Array]]:
        theta = space.to_physical(u)
        init = CL.trial_init(key, _scenario_at(scenario, space, theta))
        ctrl0 = loop.ctrl_init(init) if i_noise is None else loop.ctrl_init(init, theta[i_noise])
        carry0 = CL.fused_start(plant, loop, init, ctrl0)

        def body(carry: Any, k: Array) -> tuple[Any, tuple[Array, Array]]:
            carry, rec = CL.fused_step(plant, loop, init, k, carry)
            return carry, (rec.robot, rec.human)

        (_, ctrl), (robots, humans) = jax.lax.scan(
            body, carry0, jnp.arange(n_steps, dtype=jnp.int32)
        )
        metrics = ctrl[2]
        sigs = signals(scenario, robots, humans)
        aux = {
            "min_distance": metrics.min_distance,
            "qp_infeasible_steps": metrics.qp_infeasible_steps,
            "contact": metrics.contact,
        }
        return sigs, aux

    return run


@functools.lru_cache(maxsize=16)
def _programs(
    scenario: Scenario,
    kind: str,
    backend: str,
    space: SearchSpace,
    formulas: tuple[tuple[str, stl.Formula], ...],
    target: str,
) -> tuple[Callable, Callable, Callable]:
    """Compiled ``evaluate(u (B, dim), keys (B,)) -> (rho {name: (B,)}, aux)`` and two versions
    of ``value_and_grad(u, keys) -> ((rho_target (B,), (rho, aux)), grad (B, dim))``: reverse
    mode (``jax.value_and_grad``) and forward mode (``jax.jacfwd``, which also differentiates
    through a ``while_loop``); each compiles on first use, once per batch size."""
    run = _trial_function(scenario, kind, backend, space, formulas)
    dt = scenario.simulation.dt
    phi_target = dict(formulas)[target]

    def evaluate_one(u: Array, key: Array) -> tuple[dict[str, Array], dict[str, Array]]:
        sigs, aux = run(u, key)
        return {name: stl.robustness(phi, sigs, dt)[0] for name, phi in formulas}, aux

    def target_value(u: Array, key: Array) -> tuple[Array, Any]:
        sigs, aux = run(u, key)
        value = stl.robustness(phi_target, sigs, dt)[0]
        # the other requirements are reported, not differentiated
        frozen = jax.lax.stop_gradient(sigs)
        rho = {
            name: value if name == target else stl.robustness(phi, frozen, dt)[0]
            for name, phi in formulas
        }
        return value, (rho, aux)

    def forward_one(u: Array, key: Array) -> tuple[tuple[Array, Any], Array]:
        def f(v: Array) -> tuple[Array, Any]:
            value, rest = target_value(v, key)
            return value, (value, rest)

        g, (value, rest) = jax.jacfwd(f, has_aux=True)(u)
        return (value, rest), g

    evaluate = jax.jit(jax.vmap(evaluate_one))
    reverse = jax.jit(jax.vmap(jax.value_and_grad(target_value, has_aux=True)))
    forward = jax.jit(jax.vmap(forward_one))
    return evaluate, reverse, forward


def candidate_keys(seeds: Any) -> Array:
    """Trial keys ``(B,)`` of candidate seeds ``(B,)``: ``closed_loop.trial_keys(seed, 1)[0]``."""
    seeds = jnp.asarray(np.asarray(seeds, dtype=np.int64).astype(np.int32))
    return jax.vmap(lambda s: jax.random.fold_in(jax.random.key(s), 0))(seeds)


@functools.lru_cache(maxsize=8)
def _side_program(scenario: Scenario) -> Callable:
    """``sides(keys (B,)) -> (B,)`` in ``{+1, -1}``: the side of the start-goal line the human of
    each trial key starts on (read off the trial's path, model ``careless`` or ``crossing``)."""
    from cbfkit_mj.hsr.closed_loop import trial_init

    probe = dataclasses.replace(
        scenario,
        human=dataclasses.replace(
            scenario.human,
            speed=(1.0, 1.0),
            crossing_time=(1.0, 1.0),
            approach_angle=(0.0, 0.0),
            start_delay=(0.0, 0.0),
        ),
    )
    sx, sy, _ = scenario.robot.start
    gx, gy = scenario.goal.position
    t_hat = np.array([gx - sx, gy - sy]) / math.hypot(gx - sx, gy - sy)
    n_hat = jnp.asarray([-t_hat[1], t_hat[0]])

    def side(key: Array) -> Array:
        init = trial_init(key, probe)
        centre = base_centre(init.robot0[0])
        start = init.crowd.paths.points[0, 0]  # person 0's first point
        return jnp.where((start - centre) @ n_hat.astype(centre.dtype) >= 0, 1, -1)

    return jax.jit(jax.vmap(side))


def candidate_sides(scenario: Scenario, seeds: Any) -> np.ndarray:
    """The human's side ``(B,)`` (``+1`` left, ``-1`` right of the start-goal line; ``0`` for
    models without a side) of the trials of candidate ``seeds (B,)``."""
    seeds = np.asarray(seeds)
    if scenario.human.model not in ("careless", "crossing"):
        return np.zeros(seeds.shape, np.int64)
    return np.asarray(_side_program(scenario)(candidate_keys(seeds))).astype(np.int64)


def _draw_seeds(
    rng: np.random.Generator, scenario: Scenario, want: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Fresh candidate seeds ``(n,)`` whose humans come from the sides ``want (n,)`` (``+1`` /
    ``-1``; ignored for models without a side); returns ``(seeds, sides)``. Seeds are drawn from
    a pool of ``4 n``; if a side runs short (probability < 2^-n) the remaining seeds are used as
    they come."""
    n = int(want.shape[0])
    pool = rng.integers(0, _MAX_SEED, size=4 * n)
    sides = candidate_sides(scenario, pool)
    if scenario.human.model not in ("careless", "crossing"):
        return pool[:n], sides[:n]
    used = np.zeros(pool.shape, bool)
    pick = np.empty(n, np.int64)
    for i, s in enumerate(want):
        free = np.nonzero(~used & (sides == s))[0]
        if free.size == 0:
            free = np.nonzero(~used)[0]
        pick[i] = free[0]
        used[free[0]] = True
    return pool[pick], sides[pick]


def evaluate_candidates(
    scenario: Scenario,
    u: Any,
    seeds: Any,
    controller: str | None = None,
    backend: str = "unicycle",
    space: SearchSpace | None = None,
    safety: str | float = "collision",
    goal_time: float | None = None,
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Robustness ``{requirement: (B,)}`` and aux (``min_distance``, ``qp_infeasible_steps``,
    ``contact``, each ``(B,)``) of candidates ``u (B, dim)`` (unit cube of ``space``) with trial
    ``seeds (B,)``, in one batched simulation; ``controller`` one of :data:`CONTROLLERS`
    (default ``scenario.controller.kind``)."""
    controller = scenario.controller.kind if controller is None else controller
    one_of("controller", controller, CONTROLLERS)
    one_of("backend", backend, SEARCH_BACKENDS)
    space = search_space(scenario) if space is None else space
    u = np.asarray(u, dtype=float)
    if u.ndim != 2 or u.shape[1] != space.dim:
        raise ValueError(f"u must have shape (B, {space.dim}), got {u.shape}")
    if np.any((u < 0) | (u > 1)):
        raise ValueError("u must lie in the unit cube [0, 1]^dim")
    items = tuple(requirements(scenario, safety, goal_time).items())
    evaluate = _programs(scenario, controller, backend, space, items, items[0][0])[0]
    rho, aux = evaluate(jnp.asarray(u, jnp.result_type(float)), candidate_keys(seeds))
    return ({k: np.asarray(v) for k, v in rho.items()}, {k: np.asarray(v) for k, v in aux.items()})


__all__ = [
    "COMPARE_ORDER",
    "CONTROLLERS",
    "SEARCH_BACKENDS",
    "candidate_keys",
    "candidate_sides",
    "evaluate_candidates",
]
