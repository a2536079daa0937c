"""The plants of the HSR closed loop: :func:`make_plant` over :data:`~cbfkit_mj.hsr.physics.PLANTS`.

- ``"mujoco"``: MuJoCo C (:func:`~cbfkit_mj.hsr.physics_mujoco.mujoco_plant`), NumPy, batched on
  ``mujoco.batch.Batch`` threads; the closed loop steps it in place through :func:`steppers`
  (the same engine and numbers, without the copies of a functional step);
- ``"mjx"``: MJX (:func:`~cbfkit_mj.hsr.physics_mjx.mjx_plant`), pure JAX;
- ``"unicycle"``: the dynamic unicycle abstraction (:func:`unicycle_plant`), pure JAX, no
  contact physics.

:func:`scenario_plant` is the cached plant of a scenario and :func:`hsr_model` its compiled
MuJoCo scene. Every plant has the interface of :class:`~cbfkit_mj.hsr.physics.Plant`.
"""

from __future__ import annotations

import functools
from typing import Any

import jax
import jax.numpy as jnp

from cbfkit_mj import _validate
from cbfkit_mj.hsr.commands import unicycle_step
from cbfkit_mj.hsr.physics import (
    ENGINES,
    PLANTS,
    HSRModel,
    Plant,
    TrialPlant,
    build_model,
    fused_plant,
)
from cbfkit_mj.hsr.scenario import Scenario

Array = jax.Array


def unicycle_plant(dt: float, v_max: float) -> Plant:
    """The dynamic unicycle ``[x, y, v, theta]`` as a plant: the command is ``[v_cmd, omega]``
    (the speed target [m/s], reached within the step of ``dt`` [s] as the acceleration
    ``(v_cmd - v) / dt``, and the yaw rate [rad/s]), integrated by forward Euler with
    ``|v| <= v_max`` [m/s] (:func:`~cbfkit_mj.hsr.commands.unicycle_step`). Its state is the
    robot itself; ``contact`` is always False."""
    _validate.positive("dt", dt)
    _validate.positive("v_max", v_max)

    def reset(robot0: Array, human0: Array) -> tuple[Array, Array]:
        return robot0, jnp.asarray(human0, robot0.dtype)

    def step(state: tuple[Array, Array], command: Array, human_xy: Array) -> tuple[Array, Array]:
        robot = state[0]
        a = (command[0] - robot[2]) / dt
        robot = unicycle_step(robot, jnp.stack([a, command[1]]), dt, v_max)
        return robot, jnp.asarray(human_xy, robot.dtype)

    def observe(state: tuple[Array, Array]) -> tuple[Array, Array]:
        return state[0], jnp.zeros((), bool)

    def human(state: tuple[Array, Array]) -> Array:
        return state[1]

    return fused_plant(
        "unicycle",
        dt,
        None,
        TrialPlant(reset=reset, step=step, observe=observe, human=human),
        lambda v_cmd, omega: jnp.stack([v_cmd, omega], axis=-1),
    )


def hsr_model(scenario: Scenario) -> HSRModel:
    """The compiled MuJoCo scene of ``scenario`` (walls at its corridor, its human radius and
    timestep), cached by those fields alone: scenarios that differ elsewhere (a sweep's gains,
    the human's speeds) share one model."""
    c = scenario.corridor
    return _model(
        (c.xmin, c.xmax, c.ymin, c.ymax),
        scenario.human.radius,
        scenario.simulation.dt / scenario.physics.n_substeps,
        scenario.physics.n_substeps,
    )


@functools.lru_cache(maxsize=8)
def _model(
    corridor: tuple[float, float, float, float],
    human_radius: float,
    timestep: float,
    n_substeps: int,
) -> HSRModel:
    return build_model(
        corridor=corridor, human_radius=human_radius, timestep=timestep, n_substeps=n_substeps
    )


def make_plant(
    name: str,
    scenario: Scenario | None = None,
    model: HSRModel | None = None,
    nthread: int | None = None,
) -> Plant:
    """The ``name`` plant (one of :data:`~cbfkit_mj.hsr.physics.PLANTS`).

    Args:
        name: ``"mujoco"``, ``"mjx"`` or ``"unicycle"``.
        scenario: the scenario whose scene (:func:`hsr_model`) the engines build, and whose
            ``dt`` and ``v_max`` the unicycle takes (default: ``Scenario()``).
        model: an :class:`~cbfkit_mj.hsr.physics.HSRModel` (from ``build_model``) for the
            engines, instead of the scenario's scene.
        nthread: ``"mujoco"`` only: threads of each ``mujoco.batch.Batch``, the calling thread
            included (default: all CPUs; 1: the calling thread only).
    """
    _validate.one_of("name", name, PLANTS)
    if nthread is not None and name != "mujoco":
        raise ValueError(f"nthread applies to the mujoco plant only, got nthread={nthread!r}")
    if model is not None and not isinstance(model, HSRModel):
        raise ValueError(f"model must be an HSRModel (from build_model), got {type(model)!r}")
    if scenario is not None and not isinstance(scenario, Scenario):
        raise ValueError(f"scenario must be a Scenario, got {type(scenario).__name__}")
    if name == "unicycle":
        if model is not None:
            raise ValueError("model applies to the mujoco and mjx plants, not the unicycle")
        scenario = Scenario() if scenario is None else scenario
        return unicycle_plant(scenario.simulation.dt, scenario.robot.v_max)
    if model is None:
        model = hsr_model(Scenario() if scenario is None else scenario)
    assert name in ENGINES
    if name == "mjx":
        from cbfkit_mj.hsr.physics_mjx import mjx_plant

        return mjx_plant(model)
    from cbfkit_mj.hsr.physics_mujoco import mujoco_plant

    return mujoco_plant(model, nthread)


@functools.lru_cache(maxsize=16)
def scenario_plant(scenario: Scenario, name: str, nthread: int | None = None) -> Plant:
    """:func:`make_plant` of ``scenario``, cached (the closed loop's plants)."""
    return make_plant(name, scenario, nthread=nthread)


@functools.lru_cache(maxsize=8)
def steppers(model: HSRModel, nthread: int | None, size: int, lanes: int) -> tuple[Any, ...]:
    """``lanes`` in-place MuJoCo steppers of ``size`` simulations each on ``model``
    (:func:`hsr_model`): the closed loop's host path for the ``"mujoco"`` plant (cached: a
    Batch costs more to make than a short run)."""
    from cbfkit_mj.hsr.physics_mujoco import MujocoStepper

    return tuple(
        MujocoStepper(model, size, 0 if nthread is None else nthread) for _ in range(lanes)
    )


__all__ = [
    "Plant",
    "TrialPlant",
    "hsr_model",
    "make_plant",
    "scenario_plant",
    "steppers",
    "unicycle_plant",
]
