"""The falsification searches: the cross-entropy method and projected Adam on gradients.

Both minimise the robustness of a requirement over the candidates of a
:class:`~cbfkit_mj.hsr.falsification.space.SearchSpace` (see
:mod:`cbfkit_mj.hsr.falsification` for the method); :func:`falsify` runs one and returns a
:class:`FalsificationResult`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import jax.numpy as jnp
import numpy as np

from cbfkit_mj import stl
from cbfkit_mj._validate import one_of, positive_int
from cbfkit_mj.hsr.falsification.space import SearchSpace, search_space, worst_case_scenario
from cbfkit_mj.hsr.falsification.trial import (
    CONTROLLERS,
    SEARCH_BACKENDS,
    _draw_seeds,
    _programs,
    candidate_keys,
)
from cbfkit_mj.hsr.requirements import REQUIREMENTS, requirements
from cbfkit_mj.hsr.scenario import Scenario

METHODS = ("cem", "gradient")
GRAD_MODES = ("reverse", "forward")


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
            "search_space": {
                "names": list(self.space.names),
                "low": list(self.space.low),
                "high": list(self.space.high),
                "sides": self.space.sides,
            },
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

    def add(
        self,
        u: np.ndarray,
        seeds: np.ndarray,
        sides: np.ndarray,
        target: str,
        rho: dict[str, Any],
        aux: dict[str, Any],
    ) -> np.ndarray:
        r = np.asarray(rho[target], dtype=np.float64)
        self.u.append(np.asarray(u))
        self.seeds.append(np.asarray(seeds))
        self.sides.append(np.asarray(sides))
        self.rho.append(r)
        self.all_rho.append({k: np.asarray(v) for k, v in rho.items()})
        self.aux.append({k: np.asarray(v) for k, v in aux.items()})
        best = float(np.min(np.concatenate(self.rho)))
        self.history.append(
            {
                "evaluations": int(sum(x.size for x in self.rho)),
                "best": best,
                "batch_min": float(r.min()),
                "batch_mean": float(r.mean()),
            }
        )
        return r


def _grad_mode(backend: str, grad_mode: str | None) -> str:
    """The gradient mode of ``backend``: ``grad_mode`` or its default (reverse on the unicycle,
    forward on MJX, whose solver's ``while_loop`` has no reverse-mode derivative)."""
    if grad_mode is None:
        return "forward" if backend == "mjx" else "reverse"
    one_of("grad_mode", grad_mode, GRAD_MODES)
    if backend == "mjx" and grad_mode == "reverse":
        raise ValueError(
            "grad_mode must be 'forward' on the mjx backend (MJX's constraint "
            "solver is a while_loop, which reverse-mode autodiff cannot "
            "transpose), got 'reverse'"
        )
    return grad_mode


def _check_common(
    scenario: Scenario, requirement: str, method: str, controller: str, backend: str, budget: int
) -> None:
    if not isinstance(scenario, Scenario):
        raise ValueError(f"scenario must be a Scenario, got {type(scenario).__name__}")
    one_of("requirement", requirement, REQUIREMENTS)
    one_of("method", method, METHODS)
    one_of("controller", controller, CONTROLLERS)
    one_of("backend", backend, SEARCH_BACKENDS)
    positive_int("budget", budget)


def _cem(
    log: _Log,
    space: SearchSpace,
    evaluate: Callable,
    scenario: Scenario,
    rng: np.random.Generator,
    target: str,
    budget: int,
    population: int,
    elite_frac: float,
    smoothing: float,
    min_std: float,
) -> None:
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
        want = (
            np.where(rng.uniform(size=population) < p_left, 1, -1)
            if space.sides
            else np.zeros(population, np.int64)
        )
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
            p_left = float(
                np.clip(smoothing * np.mean(es > 0) + (1 - smoothing) * p_left, 0.05, 0.95)
            )


def _gradient(
    log: _Log,
    space: SearchSpace,
    value_and_grad: Callable,
    scenario: Scenario,
    rng: np.random.Generator,
    target: str,
    budget: int,
    starts: int,
    lr: float,
) -> None:
    if space.dim == 0:
        raise ValueError(
            "method 'gradient' needs at least one continuous parameter to search, "
            "got an empty search space"
        )
    want = (
        np.where(np.arange(starts) % 2 == 0, 1, -1) if space.sides else np.zeros(starts, np.int64)
    )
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


def falsify(
    scenario: Scenario,
    requirement: str = "safety",
    budget: int = 300,
    controller: str | None = None,
    method: str = "cem",
    seed: int = 0,
    backend: str = "unicycle",
    space: SearchSpace | None = None,
    safety: str | float = "collision",
    goal_time: float | None = None,
    population: int | None = None,
    elite_frac: float = 0.2,
    smoothing: float = 0.7,
    min_std: float = 0.02,
    starts: int | None = None,
    lr: float = 0.25,
    grad_mode: str | None = None,
) -> FalsificationResult:
    """Search the behaviour space of ``scenario`` for the trial of lowest robustness.

    Args:
        scenario: the :class:`~cbfkit_mj.hsr.scenario.Scenario` (its ranges bound the search).
        requirement: one of :data:`~cbfkit_mj.hsr.requirements.REQUIREMENTS`.
        budget: the most closed-loop trials to simulate (>= 1).
        controller: one of :data:`~cbfkit_mj.hsr.falsification.trial.CONTROLLERS` (default
            ``scenario.controller.kind``).
        method: ``"cem"`` (cross-entropy, ``population`` per generation, default
            ``clip(budget // 6, 8, 128)``) or ``"gradient"`` (Adam with the gradient through the
            closed loop from ``starts`` points, default ``min(16, budget)``, learning rate ``lr``
            in logit space).
        seed: the search's seed (candidate seeds and samples are drawn from it).
        backend: ``"unicycle"`` (the paper's dynamic unicycle) or ``"mjx"`` (the MJX physics).
        grad_mode: ``"reverse"`` or ``"forward"`` autodiff for ``"gradient"`` (default: reverse
            on the unicycle, forward on MJX, the only mode MJX supports).
        space: the :class:`SearchSpace` (default :func:`search_space`).
        safety, goal_time: thresholds of :func:`cbfkit_mj.hsr.requirements.requirements`.

    Returns a :class:`FalsificationResult`; its ``evaluations`` is ``budget`` rounded down to a
    whole number of generations / iterations.
    """
    if controller is None and isinstance(scenario, Scenario):
        controller = scenario.controller.kind
    _check_common(scenario, requirement, method, controller, backend, budget)
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer):
        raise ValueError(f"seed must be an integer, got {seed!r}")
    space = search_space(scenario) if space is None else space
    formulas = requirements(scenario, safety, goal_time)
    items = tuple(formulas.items())
    mode = _grad_mode(backend, grad_mode)
    evaluate, reverse, forward = _programs(scenario, controller, backend, space, items, requirement)
    value_and_grad = forward if mode == "forward" else reverse
    rng = np.random.default_rng(int(seed))
    log = _Log()
    t0 = time.perf_counter()
    if method == "cem":
        pop = (
            int(np.clip(budget // 6, 8, 128))
            if population is None
            else positive_int("population", population)
        )
        pop = min(pop, budget)
        if not (0 < elite_frac <= 1 and 0 < smoothing <= 1 and min_std >= 0):
            raise ValueError(
                f"elite_frac and smoothing must lie in (0, 1] and min_std >= 0, got "
                f"{elite_frac!r}, {smoothing!r}, {min_std!r}"
            )
        _cem(
            log,
            space,
            evaluate,
            scenario,
            rng,
            requirement,
            budget,
            pop,
            elite_frac,
            smoothing,
            min_std,
        )
        settings = {
            "population": pop,
            "generations": budget // pop,
            "elite_frac": elite_frac,
            "smoothing": smoothing,
            "min_std": min_std,
        }
    else:
        n_starts = min(16, budget) if starts is None else positive_int("starts", starts)
        n_starts = min(n_starts, budget)
        _gradient(
            log, space, value_and_grad, scenario, rng, requirement, budget, n_starts, float(lr)
        )
        settings = {
            "starts": n_starts,
            "iterations": budget // n_starts,
            "lr": float(lr),
            "grad_mode": mode,
        }
    wall = time.perf_counter() - t0
    settings.update({"safety": safety, "goal_time": goal_time})

    rho = np.concatenate(log.rho)
    u_all = np.concatenate(log.u)
    i = int(np.argmin(rho))
    theta = np.asarray(space.to_physical(jnp.asarray(u_all[i : i + 1], jnp.result_type(float))))[0]
    params = {n: float(theta[j]) for j, n in enumerate(space.names)}
    seeds = np.concatenate(log.seeds)
    sides = np.concatenate(log.sides)
    all_rho = {k: float(np.concatenate([a[k] for a in log.all_rho])[i]) for k in formulas}
    aux = {k: np.concatenate([a[k] for a in log.aux])[i] for k in log.aux[0]}
    violated = np.nonzero(rho < 0)[0]
    best = float(rho[i])
    worst = worst_case_scenario(
        scenario,
        space,
        params,
        name=f"{scenario.name}_worst_{controller}_{requirement}",
        description=(
            f"Falsification worst case of '{requirement}' for the {controller} "
            f"controller: robustness {best:.6g} m with trial seed {int(seeds[i])} "
            f"(run trial 0 of that seed)"
        ),
    )
    return FalsificationResult(
        requirement=requirement,
        formula=stl.to_rtamt(formulas[requirement], scenario.simulation.dt),
        method=method,
        controller=controller,
        backend=backend,
        budget=int(budget),
        evaluations=int(rho.size),
        robustness=best,
        falsified=bool(best < 0),
        first_falsified=int(violated[0]) + 1 if violated.size else None,
        params=params,
        seed=int(seeds[i]),
        side=int(sides[i]),
        min_distance=float(aux["min_distance"]),
        qp_infeasible_steps=int(aux["qp_infeasible_steps"]),
        all_robustness=all_rho,
        history=log.history,
        trace_robustness=rho,
        space=space,
        scenario=scenario,
        worst_scenario=worst,
        search_seed=int(seed),
        wall_s=wall,
        settings=settings,
    )


__all__ = ["GRAD_MODES", "METHODS", "FalsificationResult", "falsify"]
