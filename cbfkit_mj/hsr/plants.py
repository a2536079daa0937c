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
    check_shapes,
    fused_plant,
)
from cbfkit_mj.hsr.scenario import Scenario

Array = jax.Array


def unicycle_plant(dt: float, v_max: float, n_robots: int = 1, n_humans: int = 1) -> Plant:
    """The dynamic unicycle ``[x, y, v, theta]`` of each of ``n_robots`` robots as a plant: the
    command ``(M, 2)`` is each robot's ``[v_cmd, omega]`` (the speed target [m/s], reached within
    the step of ``dt`` [s] as the acceleration ``(v_cmd - v) / dt``, and the yaw rate [rad/s]),
    integrated by forward Euler with ``|v| <= v_max`` [m/s]
    (:func:`~cbfkit_mj.hsr.commands.unicycle_step`). Its state is the robots ``(M, 4)`` and the
    ``n_humans`` humans' positions ``(H, 2)``; ``contact (M, H + M - 1)`` is always False."""
    _validate.positive("dt", dt)
    _validate.positive("v_max", v_max)
    n_robots = _validate.positive_int("n_robots", n_robots)
    n_humans = _validate.positive_int("n_humans", n_humans)
    width = n_humans + n_robots - 1

    def reset(robot0: Array, human0: Array) -> tuple[Array, Array]:
        check_shapes(n_robots, n_humans, batched=False, robot0=robot0, human0=human0)
        robot0 = jnp.asarray(robot0)
        return robot0, jnp.asarray(human0, robot0.dtype)

    def step(state: tuple[Array, Array], command: Array, human_xy: Array) -> tuple[Array, Array]:
        check_shapes(n_robots, n_humans, batched=False, command=command, human_xy=human_xy)
        robot = state[0]
        a = (command[..., 0] - robot[..., 2]) / dt
        robot = unicycle_step(robot, jnp.stack([a, command[..., 1]], axis=-1), dt, v_max)
        return robot, jnp.asarray(human_xy, robot.dtype)

    def observe(state: tuple[Array, Array]) -> tuple[Array, Array]:
        return state[0], jnp.zeros((n_robots, width), bool)

    def human(state: tuple[Array, Array]) -> Array:
        return state[1]

    def tilt(state: tuple[Array, Array]) -> Array:
        return jnp.zeros((n_robots,), state[0].dtype)  # a point on the plane: always upright

    return fused_plant(
        "unicycle",
        dt,
        None,
        TrialPlant(reset=reset, step=step, observe=observe, human=human, tilt=tilt),
        lambda v_cmd, omega: jnp.stack([v_cmd, omega], axis=-1),
        n_robots,
        n_humans,
    )


def _scenario_agents(scenario: Scenario) -> tuple[int, tuple[float, ...]]:
    """``(M, human_radii (H,) [m])`` of ``scenario``: its robots (``len(scenario.fleet)``) and
    its people's radii (``scenario.people``); a scenario without them has one robot and its one
    ``scenario.human``."""
    people = getattr(scenario, "people", None)
    if people is None:
        people = (scenario.human,)
    fleet = getattr(scenario, "fleet", None)
    return (1 if fleet is None else len(fleet)), tuple(float(h.radius) for h in people)


def hsr_model(scenario: Scenario) -> HSRModel:
    """The compiled MuJoCo scene of ``scenario`` (walls at its corridor, its robots, its
    people's radii and its timestep), cached by those fields alone: scenarios that differ
    elsewhere (a sweep's gains, the humans' speeds) share one model."""
    c = scenario.corridor
    n_robots, radii = _scenario_agents(scenario)
    return _model(
        (c.xmin, c.xmax, c.ymin, c.ymax),
        radii,
        n_robots,
        scenario.simulation.dt / scenario.physics.n_substeps,
        scenario.physics.n_substeps,
    )


@functools.lru_cache(maxsize=8)
def _model(
    corridor: tuple[float, float, float, float],
    human_radii: tuple[float, ...],
    n_robots: int,
    timestep: float,
    n_substeps: int,
) -> HSRModel:
    return build_model(
        corridor=corridor,
        human_radii=human_radii,
        n_robots=n_robots,
        timestep=timestep,
        n_substeps=n_substeps,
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
            ``dt``, ``v_max`` and robots and people the unicycle takes (default:
            ``Scenario()``).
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
        n_robots, radii = _scenario_agents(scenario)
        return unicycle_plant(scenario.simulation.dt, scenario.robot.v_max, n_robots, len(radii))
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
