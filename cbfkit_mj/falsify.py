"""Falsification of the HSR mission requirements: search for the human behaviour that breaks them.

A *candidate* is a point of the scenario's behaviour space (:class:`SearchSpace`): the human's
parameters that the scenario draws from ranges (for the ``careless`` walker: ``speed``,
``crossing_time``, ``aim_offset`` and ``approach_angle``, i.e. speed, timing, start point and
heading), the sensor noise level ``sensor.position_noise`` (its realisation and the robot's start
jitter come from the trial seed), and the side of the corridor the human comes from. Its cost is
the STL robustness (:mod:`cbfkit_mj.requirements`) of the closed-loop trial, computed in JAX in
the same compiled program as the simulation, batched over candidates.

Two searches minimise it:

- :func:`falsify` with ``method="cem"``: the cross-entropy method. Generation 0 is uniform over
  the box; each later one samples a diagonal Gaussian (clipped to the box) and a Bernoulli side
  fitted to the elite (the lowest ``elite_frac`` of the generation plus the best so far), smoothed
  by ``smoothing``. One generation is one batched simulation.
- ``method="gradient"``: projected Adam on the box (through a logistic map) with the exact
  gradient of the robustness through the whole closed loop (sensor, Kalman filter, CBF-QP,
  plant), from ``starts`` random starting points at once; every iterate is one evaluation. On
  the ``"unicycle"`` plant the gradient is reverse-mode (``jax.value_and_grad``); on ``"mjx"`` it
  is forward-mode (``jax.jacfwd``, one tangent per searched parameter), because MJX's constraint
  solver is a ``lax.while_loop``, which reverse-mode autodiff cannot transpose (MuJoCo issue
  #2259); ``grad_mode`` picks either where both work.

Every candidate is reproducible from a scenario file: :func:`worst_case_scenario` collapses the
searched ranges to the candidate's values, and trial 0 of the candidate's seed
(``closed_loop.trial_keys(seed, 1)[0]``) is exactly the evaluated trial, so
``cbfkit-mj run worst_case.toml --seed S --backend unicycle --controller KIND`` replays it (the
scenario schema has no seed field: the seed is written in the file's header comment and the JSON
report). :func:`write_report` replays it that way and records the difference. The search runs
the same closed loop with the same Kalman gains (see :class:`SearchSpace` for the noise level),
but its behaviour parameters are traced values where ``run`` has constants, so the two compiled
programs may round differently in the last bit: on the unicycle the replay gave the search's
robustness to <= 3e-7 m, except on trials at the edge of safety (many infeasible QP steps),
where such differences grew to ~3e-4 m. On MJX a trial agrees with ``run``'s until base and
human touch; after that, contact amplifies the differences (a few millimetres). The verdict
(violated or not) reproduced in every case we ran.

A candidate's trial is the closed loop of :func:`cbfkit_mj.hsr.closed_loop.simulate` itself (its
trial init, controller side and plant, driven by one ``lax.scan`` with the behaviour parameters
as traced values), so the search evaluates exactly what ``cbfkit-mj run`` replays. Only a
searched noise level needs its own controller side (:func:`_noisy_loop`: the sensor and the
scheduled Kalman filter with a traced std, step for step the same); the test suite checks both
against :func:`~cbfkit_mj.hsr.closed_loop.simulate`.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from cbfkit_mj import stl
from cbfkit_mj._validate import one_of, positive_int
from cbfkit_mj.hsr import constants as C
from cbfkit_mj.hsr.scenario import Scenario
from cbfkit_mj.requirements import REQUIREMENTS, requirements, signals

Array = jax.Array

METHODS = ("cem", "gradient")
SEARCH_BACKENDS = ("unicycle", "mjx")
GRAD_MODES = ("reverse", "forward")
CONTROLLERS = ("cbf", "nominal")

# the human ranges each model reads (scenario.human fields)
MODEL_PARAMETERS = {
    "careless": ("speed", "crossing_time", "aim_offset", "approach_angle"),
    "crossing": ("speed", "approach_angle", "start_delay"),
    "waypoints": ("speed",),
    "static": (),
}
NOISE = "sensor.position_noise"
_MAX_SEED = 2**31 - 1


# --- the search space --------------------------------------------------------------------------


@dataclass(frozen=True)
class SearchSpace:
    """Box of behaviour parameters: ``names`` (dotted scenario fields, ``"human.speed"``,
    ``"sensor.position_noise"``), ``low`` / ``high`` (same order, SI units), and ``sides``
    whether the side the human comes from (``+1`` left of the start-goal line, ``-1`` right) is
    searched too.

    The noise level takes one of ``noise_levels`` values evenly spaced over its range
    (:meth:`noise_grid`): the Kalman gains of each level are computed on the host exactly as
    ``cbfkit-mj run`` computes them, so a candidate replays bit for bit (a gain that differs in
    its last bit can change the outcome of a trial on the edge of safety). The human's
    parameters are continuous.
    """

    names: tuple[str, ...]
    low: tuple[float, ...]
    high: tuple[float, ...]
    sides: bool
    noise_levels: int = 16

    @property
    def dim(self) -> int:
        return len(self.names)

    def noise_grid(self) -> np.ndarray:
        """The noise levels ``(noise_levels,)`` [m] (float32-representable, as float64)."""
        if NOISE not in self.names:
            return np.zeros(0)
        i = self.names.index(NOISE)
        grid = np.linspace(self.low[i], self.high[i], self.noise_levels)
        return grid.astype(np.float32).astype(np.float64)

    def noise_index(self, u: Array) -> Array:
        """Index ``(...)`` int32 into :meth:`noise_grid` of unit-cube point(s) ``u (..., dim)``."""
        i = self.names.index(NOISE)
        x = jnp.clip(u[..., i], 0.0, 1.0) * (self.noise_levels - 1)
        return jnp.round(x).astype(jnp.int32)

    def to_physical(self, u: Array) -> Array:
        """Unit-cube point(s) ``u (..., dim)`` -> parameters ``(..., dim)`` (the noise level
        snapped to its grid)."""
        lo = jnp.asarray(self.low, u.dtype)
        hi = jnp.asarray(self.high, u.dtype)
        theta = lo + u * (hi - lo)
        if NOISE in self.names:
            level = jnp.asarray(self.noise_grid(), u.dtype)[self.noise_index(u)]
            theta = theta.at[..., self.names.index(NOISE)].set(level)
        return theta


def search_space(scenario: Scenario, noise_range: tuple[float, float] | None | bool = None,
                 noise_levels: int = 16) -> SearchSpace:
    """The behaviour space of ``scenario``: the ranges of ``scenario.human`` that its model reads
    and that are not a single value, the human's side (``careless`` and ``crossing`` models), and
    the sensor noise std [m] over ``noise_range`` (``None``: ``[0.5, 2] x`` the scenario's, if
    that is > 0; ``False``: not searched) on a grid of ``noise_levels >= 2`` values. The noise
    range must lie in ``[1e-3, inf)`` (the filter floors the noise at 1 mm)."""
    positive_int("noise_levels", noise_levels)
    if noise_levels < 2:
        raise ValueError(f"noise_levels must be an integer >= 2, got {noise_levels!r}")
    h = scenario.human
    names, low, high = [], [], []
    for f in MODEL_PARAMETERS[h.model]:
        lo, hi = getattr(h, f)
        if hi > lo:
            names.append(f"human.{f}")
            low.append(float(lo))
            high.append(float(hi))
    sigma = scenario.sensor.position_noise
    if noise_range is None and sigma > 0:
        noise_range = (max(0.5 * sigma, 1e-3), 2.0 * sigma)
    if noise_range is not None and noise_range is not False:
        lo, hi = (float(v) for v in noise_range)
        if not (math.isfinite(lo) and math.isfinite(hi) and 1e-3 <= lo <= hi):
            raise ValueError(f"noise_range must be [lo, hi] with 1e-3 <= lo <= hi, "
                             f"got {noise_range!r}")
        if hi > lo:
            names.append(NOISE)
            low.append(lo)
            high.append(hi)
    return SearchSpace(tuple(names), tuple(low), tuple(high), h.model in ("careless", "crossing"),
                       int(noise_levels))


def _scenario_at(scenario: Scenario, space: SearchSpace, theta: Array) -> Scenario:
    """``scenario`` with the searched human ranges collapsed to ``theta (dim,)`` (possibly traced
    values: only for :func:`cbfkit_mj.hsr.closed_loop.trial_init`, which draws ``uniform(lo, hi)``
    and so returns exactly ``theta`` for ``lo == hi``)."""
    changes = {n.split(".", 1)[1]: (theta[i], theta[i]) for i, n in enumerate(space.names)
               if n.startswith("human.")}
    return dataclasses.replace(scenario, human=dataclasses.replace(scenario.human, **changes))


def worst_case_scenario(scenario: Scenario, space: SearchSpace, params: dict[str, float],
                        name: str | None = None, description: str | None = None) -> Scenario:
    """The validated scenario that reproduces a candidate: the searched ranges collapsed to
    ``params`` (``{name: value}``, values as evaluated, float32 round-trips exactly)."""
    from cbfkit_mj.hsr.scenario import replace

    human = {n.split(".", 1)[1]: [float(params[n])] * 2 for n in space.names
             if n.startswith("human.")}
    tables: dict[str, Any] = {"human": human}
    if NOISE in space.names:
        tables["sensor"] = {"position_noise": float(params[NOISE])}
    if name is not None:
        tables["name"] = name
    if description is not None:
        tables["description"] = description
    return replace(scenario, **tables)


# --- the closed loop of one candidate (traced parameters) --------------------------------------


def _noisy_loop(scenario: Scenario, kind: str, levels: np.ndarray) -> Callable:
    """``make(i) -> (ctrl_init, ctrl_step)``: the controller side of
    ``closed_loop._make_loop(scenario, kind)`` with the position noise std ``levels[i]`` [m] (the
    sensor's and the Kalman filter's) picked by a traced index ``i ()``, step for step the same
    operations. The Kalman gains of every level are :func:`~cbfkit_mj.hsr.controller.
    kalman_schedule`'s, computed on the host as ``_make_loop`` computes them, so the trial is the
    one ``cbfkit-mj run`` gives for ``sensor.position_noise = levels[i]``; the test suite checks
    it against :func:`cbfkit_mj.hsr.closed_loop.simulate`."""
    from cbfkit_mj.hsr import closed_loop as CL
    from cbfkit_mj.hsr.controller import (
        KalmanSchedule,
        kalman_schedule,
        make_controller,
        scheduled_kalman_update,
        speed_command,
    )
    from cbfkit_mj.hsr.humans import human_position, human_velocity

    dt = scenario.simulation.dt
    controller = make_controller(scenario, kind)
    truth = scenario.estimator.kind == "ground_truth"
    v_max = scenario.robot.v_max
    est = scenario.estimator
    table = np.stack([kalman_schedule(dt, float(v), est.accel_noise, est.initial_velocity_std,
                                      scenario.simulation.num_steps).gains for v in levels])
    stds = np.asarray(levels, np.float64)

    def make(i: Array) -> tuple[Callable, Callable]:
        # gains as _make_loop's (float64 on the host, cast to the state's dtype when used)
        schedule = KalmanSchedule(jnp.asarray(table)[i], dt)
        std = jnp.asarray(stds)[i]

        def ctrl_init(init: Any) -> Any:
            dtype = init.robot0.dtype
            return (jnp.zeros(4, dtype), init.robot0[2], CL._metrics0(dtype))

        def ctrl_step(init: Any, k: Array, robot: Array, contact: Array, carry: Any) -> Any:
            z, v_ref, metrics = carry
            dtype = robot.dtype
            t = k.astype(dtype) * dt
            xh = human_position(init.path, t).astype(dtype)
            noise = jax.random.normal(jax.random.fold_in(init.sensor_key, k), (2,), dtype=dtype)
            y = xh[:2] + std.astype(dtype) * noise
            if truth:
                z_new = jnp.concatenate([xh, human_velocity(init.path, t).astype(dtype)])
            else:
                z_new = jnp.where(k == 0, jnp.concatenate([y, jnp.zeros(2, dtype)]),
                                  scheduled_kalman_update(schedule, k, y, z))
            u, data = controller(t, jnp.concatenate([robot, z_new]))
            v_cmd = speed_command(v_ref, robot[2], u[0], dt, v_max)
            metrics, dist = CL._update_metrics(metrics, scenario, t, robot, xh, contact,
                                               data["status"], data["h"], data["violation"])
            h_next = human_position(init.path, t + dt).astype(dtype)
            rec = CL.StepRecord(robot, xh, z_new, y, u, data["u_nom"], data["h"],
                                data["status"], data["slack"], dist, contact)
            return (z_new, v_cmd, metrics), v_cmd, u[1], h_next, rec

        return ctrl_init, ctrl_step

    return make


def _trial_function(scenario: Scenario, kind: str, backend: str, space: SearchSpace,
                    formulas: tuple[tuple[str, stl.Formula], ...]) -> Callable:
    """``run(u (dim,), key) -> (signals {name: (T,)}, aux)`` of one candidate (unit-cube point
    ``u`` of ``space``, trial key ``key``); aux ``min_distance ()`` [m], ``qp_infeasible_steps ()``,
    ``contact ()`` (engine contact, MJX only).

    The trial is the closed loop of :func:`cbfkit_mj.hsr.closed_loop.simulate` itself: its
    trial init (with the searched human ranges collapsed to the candidate's values), its
    controller side (``closed_loop._make_loop``) and its plant. Only when the noise level is
    searched does the controller side come from :func:`_noisy_loop` (the same steps with a
    traced std)."""
    from cbfkit_mj.hsr import closed_loop as CL
    from cbfkit_mj.hsr.humans import human_position

    n_steps = scenario.simulation.num_steps
    plant = CL._unicycle_plant(scenario) if backend == "unicycle" else CL._mjx_plant(scenario)
    i_noise = space.names.index(NOISE) if NOISE in space.names else None
    if i_noise is None:
        loop = CL._make_loop(scenario, kind)
        fixed = (loop.ctrl_init, loop.ctrl_step)
    else:
        make_noisy = _noisy_loop(scenario, kind, space.noise_grid())

    def run(u: Array, key: Array) -> tuple[dict[str, Array], dict[str, Array]]:
        theta = space.to_physical(u)
        init = CL.trial_init(key, _scenario_at(scenario, space, theta))
        ctrl_init, ctrl_step = fixed if i_noise is None else make_noisy(space.noise_index(u))
        human0 = human_position(init.path, jnp.zeros(()))
        carry0 = (plant.reset(init.robot0, human0), ctrl_init(init))

        def body(carry: Any, k: Array) -> tuple[Any, tuple[Array, Array]]:
            state, ctrl = carry
            robot, contact = plant.observe(state)
            robot = robot.astype(init.robot0.dtype)
            ctrl, v_cmd, omega, h_next, rec = ctrl_step(init, k, robot, contact, ctrl)
            state = plant.step(state, v_cmd, omega, h_next)
            return (state, ctrl), (rec.robot, rec.human)

        (_, ctrl), (robots, humans) = jax.lax.scan(
            body, carry0, jnp.arange(n_steps, dtype=jnp.int32))
        metrics = ctrl[-1]
        sigs = signals(scenario, robots, humans)
        aux = {"min_distance": metrics.min_distance,
               "qp_infeasible_steps": metrics.qp_infeasible_steps,
               "contact": metrics.contact}
        return sigs, aux

    return run


@functools.lru_cache(maxsize=16)
def _programs(scenario: Scenario, kind: str, backend: str, space: SearchSpace,
              formulas: tuple[tuple[str, stl.Formula], ...], target: str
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
        rho = {name: value if name == target else stl.robustness(phi, frozen, dt)[0]
               for name, phi in formulas}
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

    probe = dataclasses.replace(scenario, human=dataclasses.replace(
        scenario.human, speed=(1.0, 1.0), crossing_time=(1.0, 1.0), approach_angle=(0.0, 0.0),
        start_delay=(0.0, 0.0)))
    sx, sy, _ = scenario.robot.start
    gx, gy = scenario.goal.position
    t_hat = np.array([gx - sx, gy - sy]) / math.hypot(gx - sx, gy - sy)
    n_hat = jnp.asarray([-t_hat[1], t_hat[0]])

    def side(key: Array) -> Array:
        init = trial_init(key, probe)
        th = init.robot0[3]
        centre = init.robot0[:2] + C.BASE_OFFSET * jnp.stack([jnp.cos(th), jnp.sin(th)])
        return jnp.where((init.path.points[0] - centre) @ n_hat.astype(centre.dtype) >= 0,
                         1, -1)

    return jax.jit(jax.vmap(side))


def candidate_sides(scenario: Scenario, seeds: Any) -> np.ndarray:
    """The human's side ``(B,)`` (``+1`` left, ``-1`` right of the start-goal line; ``0`` for
    models without a side) of the trials of candidate ``seeds (B,)``."""
    seeds = np.asarray(seeds)
    if scenario.human.model not in ("careless", "crossing"):
        return np.zeros(seeds.shape, np.int64)
    return np.asarray(_side_program(scenario)(candidate_keys(seeds))).astype(np.int64)


def _draw_seeds(rng: np.random.Generator, scenario: Scenario, want: np.ndarray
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


# --- searches ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class FalsificationResult:
    """Outcome of one falsification run.

    ``robustness`` [m]: the lowest robustness of ``requirement`` found (``< 0``: falsified);
    ``params`` the worst candidate's behaviour parameters (``{name: value}``, SI), ``seed`` its
    trial seed, ``side`` its human's side; ``evaluations`` closed-loop trials simulated;
    ``first_falsified`` the number of evaluations after which a violation was first seen
    (``None``: never); ``min_distance`` [m], ``qp_infeasible_steps`` and ``all_robustness`` (the
    worst candidate's value of every requirement) of the worst candidate; ``history`` one entry
    per generation / iteration (``evaluations``, ``best``, ``batch_min``, ``batch_mean``);
    ``trace_robustness (E,)`` every candidate's robustness in evaluation order; ``scenario`` the
    searched scenario, ``worst_scenario`` the one that reproduces the worst case.
    """

    requirement: str
    formula: str
    method: str
    controller: str
    backend: str
    budget: int
    evaluations: int
    robustness: float
    falsified: bool
    first_falsified: int | None
    params: dict[str, float]
    seed: int
    side: int
    min_distance: float
    qp_infeasible_steps: int
    all_robustness: dict[str, float]
    history: list[dict[str, float]]
    trace_robustness: np.ndarray
    space: SearchSpace
    scenario: Scenario
    worst_scenario: Scenario
    search_seed: int
    wall_s: float
    settings: dict[str, Any] = field(default_factory=dict)

    def summary(self) -> dict[str, Any]:
        """JSON-ready summary (no arrays but the short history)."""
        return {
            "requirement": self.requirement,
            "formula": self.formula,
            "method": self.method,
            "controller": self.controller,
            "backend": self.backend,
            "budget": self.budget,
            "evaluations": self.evaluations,
            "robustness": self.robustness,
            "falsified": self.falsified,
            "first_falsified": self.first_falsified,
            "params": self.params,
            "seed": self.seed,
            "side": self.side,
            "min_distance": self.min_distance,
            "collision_distance": self.scenario.collision_distance,
            "qp_infeasible_steps": self.qp_infeasible_steps,
            "all_robustness": self.all_robustness,
            "search_space": {"names": list(self.space.names), "low": list(self.space.low),
                             "high": list(self.space.high), "sides": self.space.sides},
            "search_seed": self.search_seed,
            "settings": self.settings,
            "history": self.history,
            "wall_s": self.wall_s,
        }


class _Log:
    """Host-side record of all evaluated candidates."""

    def __init__(self) -> None:
        self.u: list[np.ndarray] = []
        self.seeds: list[np.ndarray] = []
        self.sides: list[np.ndarray] = []
        self.rho: list[np.ndarray] = []
        self.all_rho: list[dict[str, np.ndarray]] = []
        self.aux: list[dict[str, np.ndarray]] = []
        self.history: list[dict[str, float]] = []

    def add(self, u: np.ndarray, seeds: np.ndarray, sides: np.ndarray, target: str,
            rho: dict[str, Any], aux: dict[str, Any]) -> np.ndarray:
        r = np.asarray(rho[target], dtype=np.float64)
        self.u.append(np.asarray(u))
        self.seeds.append(np.asarray(seeds))
        self.sides.append(np.asarray(sides))
        self.rho.append(r)
        self.all_rho.append({k: np.asarray(v) for k, v in rho.items()})
        self.aux.append({k: np.asarray(v) for k, v in aux.items()})
        best = float(np.min(np.concatenate(self.rho)))
        self.history.append({"evaluations": int(sum(x.size for x in self.rho)), "best": best,
                             "batch_min": float(r.min()), "batch_mean": float(r.mean())})
        return r


def _grad_mode(backend: str, grad_mode: str | None) -> str:
    """The gradient mode of ``backend``: ``grad_mode`` or its default (reverse on the unicycle,
    forward on MJX, whose solver's ``while_loop`` has no reverse-mode derivative)."""
    if grad_mode is None:
        return "forward" if backend == "mjx" else "reverse"
    one_of("grad_mode", grad_mode, GRAD_MODES)
    if backend == "mjx" and grad_mode == "reverse":
        raise ValueError("grad_mode must be 'forward' on the mjx backend (MJX's constraint "
                         "solver is a while_loop, which reverse-mode autodiff cannot "
                         "transpose), got 'reverse'")
    return grad_mode


def _check_common(scenario: Scenario, requirement: str, method: str, controller: str,
                  backend: str, budget: int) -> None:
    if not isinstance(scenario, Scenario):
        raise ValueError(f"scenario must be a Scenario, got {type(scenario).__name__}")
    one_of("requirement", requirement, REQUIREMENTS)
    one_of("method", method, METHODS)
    one_of("controller", controller, CONTROLLERS)
    one_of("backend", backend, SEARCH_BACKENDS)
    positive_int("budget", budget)


def _cem(log: _Log, space: SearchSpace, evaluate: Callable, scenario: Scenario,
         rng: np.random.Generator, target: str, budget: int, population: int, elite_frac: float,
         smoothing: float, min_std: float) -> None:
    d = space.dim
    mean, std = np.full(d, 0.5), np.full(d, 0.5)
    p_left = 0.5
    best_u, best_side, best_rho = None, 0, np.inf
    n_elite = max(2, int(math.ceil(elite_frac * population)))
    for g in range(budget // population):
        if g == 0:
            u = rng.uniform(size=(population, d))
        else:
            u = np.clip(mean + std * rng.standard_normal((population, d)), 0.0, 1.0)
        want = (np.where(rng.uniform(size=population) < p_left, 1, -1) if space.sides
                else np.zeros(population, np.int64))
        seeds, sides = _draw_seeds(rng, scenario, want)
        rho, aux = evaluate(jnp.asarray(u, jnp.result_type(float)), candidate_keys(seeds))
        r = log.add(u, seeds, sides, target, rho, aux)
        order = np.argsort(r, kind="stable")[:n_elite]
        eu, es = u[order], sides[order]
        if best_u is not None:
            eu = np.concatenate([eu, best_u[None]])
            es = np.concatenate([es, [best_side]])
        if r[order[0]] < best_rho:
            best_rho, best_u, best_side = float(r[order[0]]), u[order[0]], int(sides[order[0]])
        mean = smoothing * eu.mean(axis=0) + (1 - smoothing) * mean
        std = np.maximum(smoothing * eu.std(axis=0) + (1 - smoothing) * std, min_std)
        if space.sides:
            p_left = float(np.clip(smoothing * np.mean(es > 0) + (1 - smoothing) * p_left,
                                   0.05, 0.95))


def _gradient(log: _Log, space: SearchSpace, value_and_grad: Callable, scenario: Scenario,
              rng: np.random.Generator, target: str, budget: int, starts: int, lr: float) -> None:
    if space.dim == 0:
        raise ValueError("method 'gradient' needs at least one continuous parameter to search, "
                         "got an empty search space")
    want = np.where(np.arange(starts) % 2 == 0, 1, -1) if space.sides else np.zeros(
        starts, np.int64)
    seeds, sides = _draw_seeds(rng, scenario, want)
    keys = candidate_keys(seeds)
    u = rng.uniform(0.05, 0.95, size=(starts, space.dim))
    z = np.log(u) - np.log1p(-u)
    m1, m2 = np.zeros_like(z), np.zeros_like(z)
    b1, b2, eps = 0.9, 0.999, 1e-8
    for it in range(budget // starts):
        u = 1.0 / (1.0 + np.exp(-z))
        (_, (rho, aux)), g_u = value_and_grad(jnp.asarray(u, jnp.result_type(float)), keys)
        log.add(u, seeds, sides, target, rho, aux)
        g = np.nan_to_num(np.asarray(g_u, np.float64)) * u * (1.0 - u)  # chain rule to z
        m1 = b1 * m1 + (1 - b1) * g
        m2 = b2 * m2 + (1 - b2) * g**2
        mh = m1 / (1 - b1 ** (it + 1))
        vh = m2 / (1 - b2 ** (it + 1))
        z = np.clip(z - lr * mh / (np.sqrt(vh) + eps), -8.0, 8.0)


def falsify(scenario: Scenario, requirement: str = "safety", budget: int = 300,
            controller: str = "cbf", method: str = "cem", seed: int = 0,
            backend: str = "unicycle", space: SearchSpace | None = None,
            safety: str | float = "collision", goal_time: float | None = None,
            population: int | None = None, elite_frac: float = 0.2, smoothing: float = 0.7,
            min_std: float = 0.02, starts: int | None = None, lr: float = 0.25,
            grad_mode: str | None = None) -> FalsificationResult:
    """Search the behaviour space of ``scenario`` for the trial of lowest robustness.

    Args:
        scenario: the :class:`~cbfkit_mj.hsr.scenario.Scenario` (its ranges bound the search).
        requirement: one of :data:`~cbfkit_mj.requirements.REQUIREMENTS`.
        budget: the most closed-loop trials to simulate (>= 1).
        controller: ``"cbf"`` or ``"nominal"``.
        method: ``"cem"`` (cross-entropy, ``population`` per generation, default
            ``clip(budget // 6, 8, 128)``) or ``"gradient"`` (Adam with the gradient through the
            closed loop from ``starts`` points, default ``min(16, budget)``, learning rate ``lr``
            in logit space).
        seed: the search's seed (candidate seeds and samples are drawn from it).
        backend: ``"unicycle"`` (the paper's dynamic unicycle) or ``"mjx"`` (the MJX physics).
        grad_mode: ``"reverse"`` or ``"forward"`` autodiff for ``"gradient"`` (default: reverse
            on the unicycle, forward on MJX, the only mode MJX supports).
        space: the :class:`SearchSpace` (default :func:`search_space`).
        safety, goal_time: thresholds of :func:`cbfkit_mj.requirements.requirements`.

    Returns a :class:`FalsificationResult`; its ``evaluations`` is ``budget`` rounded down to a
    whole number of generations / iterations.
    """
    _check_common(scenario, requirement, method, controller, backend, budget)
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer):
        raise ValueError(f"seed must be an integer, got {seed!r}")
    space = search_space(scenario) if space is None else space
    formulas = requirements(scenario, safety, goal_time)
    items = tuple(formulas.items())
    mode = _grad_mode(backend, grad_mode)
    evaluate, reverse, forward = _programs(scenario, controller, backend, space, items,
                                           requirement)
    value_and_grad = forward if mode == "forward" else reverse
    rng = np.random.default_rng(int(seed))
    log = _Log()
    t0 = time.perf_counter()
    if method == "cem":
        pop = int(np.clip(budget // 6, 8, 128)) if population is None else positive_int(
            "population", population)
        pop = min(pop, budget)
        if not (0 < elite_frac <= 1 and 0 < smoothing <= 1 and min_std >= 0):
            raise ValueError(f"elite_frac and smoothing must lie in (0, 1] and min_std >= 0, got "
                             f"{elite_frac!r}, {smoothing!r}, {min_std!r}")
        _cem(log, space, evaluate, scenario, rng, requirement, budget, pop, elite_frac,
             smoothing, min_std)
        settings = {"population": pop, "generations": budget // pop, "elite_frac": elite_frac,
                    "smoothing": smoothing, "min_std": min_std}
    else:
        n_starts = min(16, budget) if starts is None else positive_int("starts", starts)
        n_starts = min(n_starts, budget)
        _gradient(log, space, value_and_grad, scenario, rng, requirement, budget, n_starts,
                  float(lr))
        settings = {"starts": n_starts, "iterations": budget // n_starts, "lr": float(lr),
                    "grad_mode": mode}
    wall = time.perf_counter() - t0
    settings.update({"safety": safety, "goal_time": goal_time})

    rho = np.concatenate(log.rho)
    u_all = np.concatenate(log.u)
    i = int(np.argmin(rho))
    theta = np.asarray(space.to_physical(jnp.asarray(u_all[i:i + 1], jnp.result_type(float))))[0]
    params = {n: float(theta[j]) for j, n in enumerate(space.names)}
    seeds = np.concatenate(log.seeds)
    sides = np.concatenate(log.sides)
    all_rho = {k: float(np.concatenate([a[k] for a in log.all_rho])[i]) for k in formulas}
    aux = {k: np.concatenate([a[k] for a in log.aux])[i] for k in log.aux[0]}
    violated = np.nonzero(rho < 0)[0]
    best = float(rho[i])
    worst = worst_case_scenario(
        scenario, space, params, name=f"{scenario.name}_worst_{controller}_{requirement}",
        description=(f"Falsification worst case of '{requirement}' for the {controller} "
                     f"controller: robustness {best:.6g} m with trial seed {int(seeds[i])} "
                     f"(run trial 0 of that seed)"))
    return FalsificationResult(
        requirement=requirement, formula=stl.to_rtamt(formulas[requirement],
                                                       scenario.simulation.dt),
        method=method, controller=controller, backend=backend, budget=int(budget),
        evaluations=int(rho.size), robustness=best, falsified=bool(best < 0),
        first_falsified=int(violated[0]) + 1 if violated.size else None, params=params,
        seed=int(seeds[i]), side=int(sides[i]), min_distance=float(aux["min_distance"]),
        qp_infeasible_steps=int(aux["qp_infeasible_steps"]), all_robustness=all_rho,
        history=log.history, trace_robustness=rho, space=space, scenario=scenario,
        worst_scenario=worst, search_seed=int(seed), wall_s=wall, settings=settings)


def evaluate_candidates(scenario: Scenario, u: Any, seeds: Any, controller: str = "cbf",
                        backend: str = "unicycle", space: SearchSpace | None = None,
                        safety: str | float = "collision", goal_time: float | None = None
                        ) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Robustness ``{requirement: (B,)}`` and aux (``min_distance``, ``qp_infeasible_steps``,
    ``contact``, each ``(B,)``) of candidates ``u (B, dim)`` (unit cube of ``space``) with trial
    ``seeds (B,)``, in one batched simulation."""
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


# --- reproduction, reports ---------------------------------------------------------------------


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise ValueError(f"value must be a TOML scalar or list, got {v!r}")


def scenario_toml(scenario: Scenario, header: list[str] | tuple[str, ...] = ()) -> str:
    """``scenario`` as TOML text (``load_scenario`` reads it back to an equal scenario), with
    ``header`` lines as leading comments."""
    d = scenario.to_dict()
    lines = [f"# {h}" if h else "#" for h in header]
    lines += [f"name = {_toml_value(d.pop('name'))}",
              f"description = {_toml_value(d.pop('description'))}"]
    for table, values in d.items():
        lines.append("")
        lines.append(f"[{table}]")
        lines += [f"{k} = {_toml_value(v)}" for k, v in values.items()]
    return "\n".join(lines) + "\n"


def reproduce_command(result: FalsificationResult, path: str | Path, backend: str | None = None
                      ) -> str:
    """The ``cbfkit-mj run`` command line that replays the worst case of ``result``."""
    return (f"cbfkit-mj run {path} --seed {result.seed} --backend {backend or result.backend} "
            f"--controller {result.controller}")


def reproduce(scenario: Scenario | str | Path, seed: int, controller: str = "cbf",
              backend: str = "unicycle", safety: str | float = "collision",
              goal_time: float | None = None) -> tuple[dict[str, float], Any]:
    """Replay trial 0 of ``seed`` of ``scenario`` (a :class:`Scenario` or a TOML path) with
    :func:`cbfkit_mj.hsr.montecarlo.run_monte_carlo` and return its robustness ``{requirement:
    float}`` (from the recorded trajectory) and the ``MonteCarloResult``."""
    from cbfkit_mj.hsr.montecarlo import run_monte_carlo
    from cbfkit_mj.hsr.scenario import load_scenario
    from cbfkit_mj.requirements import record_robustness

    sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    result = run_monte_carlo(sc, 1, seed=int(seed), backend=backend, controller=controller,
                             keep_worst=1, keep_sample=1)
    tr = result.trajectories
    rho = record_robustness(sc, tr.robot, tr.human, requirements(sc, safety, goal_time))
    return {k: float(v[0]) for k, v in rho.items()}, result


def _md_number(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def report_markdown(result: FalsificationResult, replay: dict[str, Any] | None = None) -> str:
    """A short markdown report of ``result`` (and of its replay, if given)."""
    verdict = ("**falsified**: the requirement is violated" if result.falsified else
               "**not falsified** within the budget")
    lines = [
        f"# Falsification of `{result.requirement}` ({result.controller} controller)",
        "",
        f"- formula (rtamt, intervals in steps of {result.scenario.simulation.dt} s): "
        f"`{result.formula}`",
        f"- method: {result.method} ({', '.join(f'{k} {v}' for k, v in result.settings.items())})"
        f", backend {result.backend}, search seed {result.search_seed}",
        f"- evaluations: {result.evaluations} of a budget of {result.budget} "
        f"({result.wall_s:.1f} s)",
        f"- {verdict}; lowest robustness found: {result.robustness:.6g} m",
        f"- first violation after: {_md_number(result.first_falsified)} evaluations",
        f"- worst case: minimum distance {result.min_distance:.4f} m (collision below "
        f"{result.scenario.collision_distance:.3f} m), {result.qp_infeasible_steps} infeasible "
        f"QP steps, trial seed {result.seed}, human side {result.side:+d}",
        "",
        "| parameter | value | range |",
        "|---|---|---|",
    ]
    for j, n in enumerate(result.space.names):
        lines.append(f"| {n} | {result.params[n]:.6g} | [{result.space.low[j]:.4g}, "
                     f"{result.space.high[j]:.4g}] |")
    lines += ["", "| requirement | robustness of the worst case [m] |", "|---|---|"]
    lines += [f"| {k} | {v:.6g} |" for k, v in result.all_robustness.items()]
    if replay:
        lines += ["", "## Replay", ""]
        lines += [f"- {k}: {_md_number(v)}" for k, v in replay.items()]
    return "\n".join(lines) + "\n"


def write_report(result: FalsificationResult, out_dir: str | Path, rerun: bool = True,
                 confirm_backend: str | None = None) -> dict[str, Any]:
    """Write the worst case of ``result`` into ``out_dir``: ``worst_case.toml`` (the reproducing
    scenario), its replay through the closed loop (``reproduce``) with the PNG figures of
    :mod:`cbfkit_mj.hsr.figures` and (if ``rerun`` and ``rerun-sdk`` is installed)
    ``worst_case.rrd``, ``falsification.json`` and ``report.md``. ``confirm_backend`` also
    replays the worst case on that backend (e.g. ``"mujoco"`` physics). Returns the JSON dict."""
    from cbfkit_mj.hsr.figures import write_figures

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    toml_path = out / "worst_case.toml"
    header = [
        f"Worst case of falsifying '{result.requirement}' for the {result.controller} "
        f"controller ({result.method}, {result.evaluations} evaluations).",
        f"Robustness {result.robustness!r} m at trial seed {result.seed}. Replay with:",
        f"  {reproduce_command(result, toml_path.name)}",
    ]
    toml_path.write_text(scenario_toml(result.worst_scenario, header))
    safety, goal_time = result.settings.get("safety", "collision"), result.settings.get(
        "goal_time")
    rho, mc = reproduce(toml_path, result.seed, result.controller, result.backend, safety,
                        goal_time)
    replay: dict[str, Any] = {
        "backend": result.backend,
        "robustness": rho[result.requirement],
        "abs_difference": abs(rho[result.requirement] - result.robustness),
        "collision": bool(mc.collision[0]),
        "min_distance": float(mc.min_distance[0]),
        "command": reproduce_command(result, toml_path),
    }
    figures = [str(p) for p in write_figures(mc, out)]
    rrd = None
    if rerun:
        try:
            from cbfkit_mj.recording import record_monte_carlo
        except ModuleNotFoundError:  # rerun-sdk not installed
            rrd = None
        else:
            rrd = out / "worst_case.rrd"
            record_monte_carlo(mc, rrd, worst_k=1, sample=0)
    if confirm_backend is not None and confirm_backend != result.backend:
        rho_c, mc_c = reproduce(toml_path, result.seed, result.controller, confirm_backend,
                                safety, goal_time)
        replay["confirm"] = {"backend": confirm_backend,
                             "robustness": rho_c[result.requirement],
                             "collision": bool(mc_c.collision[0]),
                             "min_distance": float(mc_c.min_distance[0])}
    summary = result.summary()
    summary.update({"scenario_file": str(toml_path), "replay": replay, "figures": figures,
                    "recording": None if rrd is None else str(rrd)})
    (out / "falsification.json").write_text(json.dumps(summary, indent=2) + "\n")
    flat = {k: v for k, v in replay.items() if k != "confirm"}
    if "confirm" in replay:
        flat.update({f"confirm_{k}": v for k, v in replay["confirm"].items()})
    (out / "report.md").write_text(report_markdown(result, flat))
    return summary


def comparison(results: dict[str, FalsificationResult]) -> tuple[str, list[dict[str, Any]]]:
    """Markdown table and JSON rows comparing falsification runs (one per controller)."""
    rows = []
    for name, r in results.items():
        rows.append({"controller": name, "requirement": r.requirement, "method": r.method,
                     "budget": r.budget, "evaluations": r.evaluations,
                     "lowest_robustness": r.robustness, "falsified": r.falsified,
                     "first_falsified": r.first_falsified, "min_distance": r.min_distance,
                     "qp_infeasible_steps": r.qp_infeasible_steps,
                     "violations": int(np.sum(r.trace_robustness < 0)),
                     "violation_fraction": float(np.mean(r.trace_robustness < 0)),
                     "worst_seed": r.seed, "wall_s": r.wall_s})
    cols = ["controller", "requirement", "method", "evaluations", "lowest_robustness",
            "falsified", "first_falsified", "violations", "min_distance", "qp_infeasible_steps",
            "wall_s"]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(_md_number(row[c]) for c in cols) + " |" for row in rows]
    return "\n".join(lines) + "\n", rows


# --- command line ------------------------------------------------------------------------------


def register(subparsers: Any) -> None:
    """Add the ``falsify`` subcommand to ``cbfkit-mj``."""
    from cbfkit_mj._paths import DEFAULT_SCENARIO

    p = subparsers.add_parser(
        "falsify", help="search for the human behaviour that violates a requirement",
        description="Minimise the STL robustness of an HSR requirement over the human's "
                    "behaviour parameters (the scenario's ranges) and the sensor noise, with the "
                    "cross-entropy method or gradients through the differentiable closed loop "
                    "(unicycle or MJX physics); write the worst case (scenario TOML, figures, "
                    "Rerun file) and a report.")
    p.add_argument("scenario", nargs="?", default=str(DEFAULT_SCENARIO), metavar="SCENARIO",
                   help="scenario TOML (default: %(default)s)")
    p.add_argument("--requirement", choices=REQUIREMENTS, default="safety",
                   help="requirement to falsify (default: %(default)s)")
    p.add_argument("--budget", type=_positive_int, default=300,
                   help="closed-loop trials to simulate (default: %(default)s)")
    p.add_argument("--controller", choices=CONTROLLERS, default="cbf",
                   help="controller under test (default: %(default)s)")
    p.add_argument("--method", choices=METHODS, default="cem",
                   help="cross-entropy method or gradient descent (default: %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="search seed (default: %(default)s)")
    p.add_argument("--out", default="out/falsify", metavar="DIR",
                   help="output directory (default: %(default)s)")
    p.add_argument("--backend", choices=SEARCH_BACKENDS, default="unicycle",
                   help="plant of the search (default: %(default)s)")
    p.add_argument("--grad-mode", choices=GRAD_MODES, default=None,
                   help="gradient: reverse- or forward-mode autodiff (default: reverse on the "
                        "unicycle, forward on mjx)")
    p.add_argument("--population", type=_positive_int, default=None,
                   help="CEM candidates per generation (default: clip(budget // 6, 8, 128))")
    p.add_argument("--starts", type=_positive_int, default=None,
                   help="gradient: parallel starting points (default: min(16, budget))")
    p.add_argument("--noise-range", type=float, nargs=2, default=None, metavar=("LO", "HI"),
                   help="sensor noise std range [m] (default: 0.5x..2x the scenario's)")
    p.add_argument("--noise-levels", type=_positive_int, default=16,
                   help="noise levels searched over the range (default: %(default)s)")
    p.add_argument("--no-noise-search", action="store_true",
                   help="keep the scenario's sensor noise level")
    p.add_argument("--safety", choices=("collision", "cbf"), default="collision",
                   help="safety threshold: sum of radii or the CBF's R (default: %(default)s)")
    p.add_argument("--goal-time", type=float, default=None,
                   help="deadline of 'reach' [s] (default: the trial's duration)")
    p.add_argument("--duration", type=float, default=None,
                   help="override the scenario's trial duration [s]")
    p.add_argument("--compare", action="store_true",
                   help="falsify both controllers with the same budget and write "
                        "comparison.md / comparison.json (subdirectories nominal/, cbf/)")
    p.add_argument("--confirm-backend", choices=("mujoco", "mjx", "unicycle"), default=None,
                   help="also replay the worst case on this backend")
    p.add_argument("--no-rerun", action="store_true", help="do not write worst_case.rrd")
    p.add_argument("--quiet", action="store_true", help="print nothing but errors")
    p.set_defaults(func=_main)


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {text!r}") from exc
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {text!r}")
    return v


def _main(args: argparse.Namespace) -> int:
    from cbfkit_mj.cli import UsageError
    from cbfkit_mj.hsr.scenario import ScenarioError, load_scenario, replace

    try:
        scenario = load_scenario(args.scenario)
        if args.duration is not None:
            scenario = replace(scenario, simulation={"duration": args.duration})
    except ScenarioError as exc:
        raise UsageError(f"scenario {args.scenario}: {exc}") from exc
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out must be a directory, got the file {str(out)!r}")
    try:
        noise: Any = False if args.no_noise_search else (
            None if args.noise_range is None else tuple(args.noise_range))
        space = search_space(scenario, noise, args.noise_levels)
        kinds = CONTROLLERS[::-1] if args.compare else (args.controller,)
        results: dict[str, FalsificationResult] = {}
        summaries: dict[str, Any] = {}
        for kind in kinds:
            res = falsify(scenario, args.requirement, args.budget, kind, args.method, args.seed,
                          args.backend, space, args.safety, args.goal_time, args.population,
                          starts=args.starts, grad_mode=args.grad_mode)
            target = out / kind if args.compare else out
            summaries[kind] = write_report(res, target, rerun=not args.no_rerun,
                                           confirm_backend=args.confirm_backend)
            results[kind] = res
    except ValueError as exc:
        raise UsageError(str(exc)) from exc
    except OSError as exc:
        raise UsageError(f"--out {str(out)!r}: {exc.strerror}") from exc
    if args.compare:
        md, rows = comparison(results)
        (out / "comparison.md").write_text(md)
        (out / "comparison.json").write_text(json.dumps(rows, indent=2) + "\n")
    if not args.quiet:
        for kind, s in summaries.items():
            state = "FALSIFIED" if s["falsified"] else "not falsified"
            print(f"{kind}: {args.requirement} {state}, lowest robustness {s['robustness']:.6g} m "
                  f"after {s['evaluations']} evaluations (replay {s['replay']['robustness']:.6g}"
                  f"); worst case {s['scenario_file']} --seed {s['seed']}")
        if args.compare:
            print(comparison(results)[0], end="")
    return 0


__all__ = [
    "CONTROLLERS",
    "GRAD_MODES",
    "METHODS",
    "MODEL_PARAMETERS",
    "SEARCH_BACKENDS",
    "FalsificationResult",
    "SearchSpace",
    "candidate_keys",
    "candidate_sides",
    "comparison",
    "evaluate_candidates",
    "falsify",
    "register",
    "report_markdown",
    "reproduce",
    "reproduce_command",
    "scenario_toml",
    "search_space",
    "worst_case_scenario",
    "write_report",
]
