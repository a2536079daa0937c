"""The plants of the HSR closed loop (:mod:`cbfkit_mj.hsr.closed_loop`).

- fused in the scan (per-trial pure functions ``reset``, ``step``, ``observe``): the unicycle
  abstraction (:func:`unicycle_plant`) and MJX (:func:`mjx_plant`);
- on the host: MuJoCo C steppers (:func:`steppers`) and backend (:func:`mujoco_backend`);
- :func:`hsr_model`: the compiled MuJoCo scene of a scenario, cached.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from cbfkit_mj.hsr.commands import unicycle_step
from cbfkit_mj.hsr.scenario import Scenario

Array = jax.Array


# --- the fused (scan) backends: per-trial pure functions -----------------------------


class Plant(NamedTuple):
    reset: Callable[[Array, Array], Any]
    step: Callable[[Any, Array, Array, Array], Any]  # (state, v_cmd, omega, human_xy)
    observe: Callable[[Any], tuple[Array, Array]]


def unicycle_plant(scenario: Scenario) -> Plant:
    dt, v_max = scenario.simulation.dt, scenario.robot.v_max

    def reset(robot0: Array, human0: Array) -> Array:
        return robot0

    def step(robot: Array, v_cmd: Array, omega: Array, human_xy: Array) -> Array:
        a = (v_cmd - robot[2]) / dt
        return unicycle_step(robot, jnp.stack([a, omega]), dt, v_max)

    def observe(robot: Array) -> tuple[Array, Array]:
        return robot, jnp.zeros((), bool)

    return Plant(reset, step, observe)


@functools.lru_cache(maxsize=8)
def hsr_model(scenario: Scenario) -> Any:
    """The compiled MuJoCo scene of ``scenario`` (walls at its corridor, its human radius and
    timestep), cached per scenario."""
    from cbfkit_mj.hsr.physics import build_model

    c = scenario.corridor
    return build_model(
        corridor=(c.xmin, c.xmax, c.ymin, c.ymax),
        human_radius=scenario.human.radius,
        timestep=scenario.simulation.dt / scenario.physics.n_substeps,
        n_substeps=scenario.physics.n_substeps,
    )


def mjx_plant(scenario: Scenario) -> Plant:
    from cbfkit_mj.hsr.physics import unicycle_to_wheels
    from cbfkit_mj.hsr.physics_mjx import mjx_env

    env = mjx_env(hsr_model(scenario))

    def step(state: Any, v_cmd: Array, omega: Array, human_xy: Array) -> Any:
        return env.step(state, unicycle_to_wheels(v_cmd, omega), human_xy)

    return Plant(env.reset, step, env.observe)


# --- the host backend (MuJoCo C) -------------------------------------------------------------


@functools.lru_cache(maxsize=8)
def steppers(scenario: Scenario, nthread: int | None, size: int, lanes: int) -> tuple[Any, ...]:
    """``lanes`` in-place MuJoCo steppers of ``size`` simulations each (cached: a Batch costs
    more to make than a short run)."""
    from cbfkit_mj.hsr.physics_mujoco import MujocoStepper

    return tuple(
        MujocoStepper(hsr_model(scenario), size, 0 if nthread is None else nthread)
        for _ in range(lanes)
    )


@functools.lru_cache(maxsize=4)
def mujoco_backend(scenario: Scenario, nthread: int | None) -> Any:
    from cbfkit_mj.hsr.backends import make_backend

    opts = {} if nthread is None else {"nthread": nthread}
    return make_backend("mujoco", hsr_model(scenario), **opts)


__all__ = ["Plant", "hsr_model", "mjx_plant", "mujoco_backend", "steppers", "unicycle_plant"]
