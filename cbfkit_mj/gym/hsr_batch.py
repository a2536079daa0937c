"""A batch of ``B`` HSR corridor trials stepped together: one batched plant
(:func:`cbfkit_mj.hsr.plants.make_plant`) and the vmapped, jitted functions of
:mod:`cbfkit_mj.gym.hsr_trial`. The shell under both HSR environments: the single environment is
a batch of one, the vector environment a batch of ``N``.

Per step the host makes three calls: the jitted ``act`` (speed and yaw-rate targets, the plant's
command, the human's next position), the plant's ``step`` (MuJoCo C on its threads, or JAX) and
the jitted ``sense`` (the next measurement and estimate, the reward and the true-state signals).
Rows are reset individually (``reset(keys, mask)``): the new rows of the plant state and of the
controller side are merged into the batch, the others keep going. The environments are
single-agent: one robot and one person (the plant's agent axes are ``M = H = 1``).
"""

from __future__ import annotations

import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

import cbfkit_mj.gym.hsr_trial as hsr_trial
from cbfkit_mj import _validate
from cbfkit_mj.gym.hsr_trial import HSRTrial, Signals
from cbfkit_mj.hsr.physics import PLANTS
from cbfkit_mj.hsr.plants import scenario_plant
from cbfkit_mj.hsr.scenario import Scenario

Array = jax.Array


class BatchPrograms(NamedTuple):
    """The jitted, vmapped functions of a batch (:func:`batch_programs`)."""

    start: Any
    start_signals: Any
    context: Any
    act: Any
    sense: Any
    num_steps: int


@functools.lru_cache(maxsize=16)
def batch_programs(scenario: Scenario, plant: str) -> BatchPrograms:
    """``jit(vmap(...))`` of the trial functions of ``scenario`` on ``plant``, cached (every
    environment with the same scenario and plant shares them; one compiled program per batch
    size)."""
    fns = hsr_trial.trial_functions(scenario, plant)

    def signals0(trial: HSRTrial, robot: Array, contact: Array) -> Signals:
        return hsr_trial.start_signals(scenario, trial, robot, contact)

    return BatchPrograms(
        start=jax.jit(jax.vmap(fns.start)),
        start_signals=jax.jit(jax.vmap(signals0)),
        context=jax.jit(jax.vmap(fns.context)),
        act=jax.jit(jax.vmap(fns.act)),
        sense=jax.jit(jax.vmap(fns.sense)),
        num_steps=fns.num_steps,
    )


def merge_rows(mask: np.ndarray, new: Any, old: Any) -> Any:
    """The pytree with the rows of ``new`` where ``mask (B,)`` and those of ``old`` elsewhere
    (every leaf has the batch axis first; NumPy leaves stay NumPy, JAX leaves stay JAX)."""

    def pick(a: Any, b: Any) -> Any:
        if isinstance(a, np.ndarray) and isinstance(b, np.ndarray):
            m = mask.reshape(mask.shape + (1,) * (a.ndim - 1))
            return np.where(m, a, b)
        m = jnp.asarray(mask).reshape(mask.shape + (1,) * (jnp.ndim(a) - 1))
        return jnp.where(m, a, b)

    return jax.tree.map(pick, new, old)


class HSRBatch:
    """``size`` HSR trials of ``scenario`` on the ``plant`` backend.

    ``reset(keys (B,), mask (B,) | None) -> Signals`` starts the trials of ``keys`` (in the rows
    of ``mask``; all rows when ``None``); ``step(u (B, 2), toward (B,)) -> (Signals, truncated
    (B,))`` advances every row by one control step; ``contexts() -> (t (B,), x8 (B, 8), cov
    (B, 4, 4))`` is what the controller sees. Returned arrays are NumPy. ``nthread`` sets the
    MuJoCo C threads (``"mujoco"`` only; default all CPUs).
    """

    def __init__(self, scenario: Scenario, plant: str, size: int, nthread: int | None = None):
        if not isinstance(scenario, Scenario):
            raise ValueError(f"scenario must be a Scenario, got {type(scenario).__name__}")
        _validate.one_of("plant", plant, PLANTS)
        self.size = _validate.positive_int("num_envs", size)
        if nthread is not None and plant != "mujoco":
            raise ValueError(f"nthread applies to the mujoco plant only, got nthread={nthread!r}")
        self.scenario = scenario
        self.plant_name = plant
        self.plant = scenario_plant(scenario, plant, nthread)
        self.programs = batch_programs(scenario, plant)
        self.steps = np.zeros(self.size, np.int64)
        self._trial: HSRTrial | None = None
        self._state: Any = None
        self._robot: Array | None = None

    @property
    def num_steps(self) -> int:
        """Steps per episode (``scenario.simulation.num_steps``): truncated after them."""
        return self.programs.num_steps

    def _observe(self, state: Any) -> tuple[Array, Array]:
        """``robot (B, 4)``, ``contact (B,)`` of the plant's robot 0 (with its person 0)."""
        robot, contact = self.plant.observe(state)
        return jnp.asarray(robot[:, 0], jnp.float32), jnp.asarray(contact[:, 0, 0], bool)

    def reset(self, keys: Array, mask: np.ndarray | None = None) -> Signals:
        trial, robot0, human0 = self.programs.start(keys)
        if self.plant.fused:
            state = self.plant.reset(robot0[:, None], human0[:, None])
        else:
            state = self.plant.reset(
                np.asarray(robot0, np.float64)[:, None], np.asarray(human0, np.float64)[:, None]
            )
        if mask is None or self._trial is None:
            self._trial, self._state = trial, state
            self.steps[:] = 0
        else:
            mask = np.asarray(mask, bool)
            self._trial = merge_rows(mask, trial, self._trial)
            self._state = merge_rows(mask, state, self._state)
            self.steps[mask] = 0
        self._robot, contact = self._observe(self._state)
        return jax.device_get(self.programs.start_signals(self._trial, self._robot, contact))

    def step(self, u: np.ndarray, toward: np.ndarray) -> tuple[Signals, np.ndarray]:
        if self._trial is None:
            raise RuntimeError("call reset() before step()")
        u = jnp.asarray(np.asarray(u, np.float32).reshape(self.size, 2))
        toward = jnp.asarray(np.asarray(toward, np.float32).reshape(self.size))
        trial, command, human_next = self.programs.act(self._trial, self._robot, u, toward)
        state = self.plant.step(self._state, command[:, None], human_next[:, None])
        robot, contact = self._observe(state)
        trial, signals = self.programs.sense(trial, self._robot, robot, contact)
        self._trial, self._state, self._robot = trial, state, robot
        self.steps += 1
        return jax.device_get(signals), self.steps >= self.num_steps

    def contexts(self) -> tuple[Array, Array, Array]:
        if self._trial is None:
            raise RuntimeError("call reset() first")
        return self.programs.context(self._trial, self._robot)

    def human(self) -> np.ndarray:
        """The true human positions ``(B, 2)`` [m] (the plant's mocap body)."""
        return np.asarray(self.plant.human(self._state)[:, 0], np.float32)

    def robot(self) -> np.ndarray:
        """The true robot states ``(B, 4)`` ``[x, y, v, theta]`` (``theta`` not wrapped)."""
        return np.asarray(self._robot, np.float32)


def signals_info(signals: Signals, row: int | None = None) -> dict[str, Any]:
    """The ``info`` entries of :class:`Signals` (fresh NumPy arrays): ``distance`` [m],
    ``unsafe``, ``collision``, ``contact``, ``goal_distance`` [m], ``speed`` [m/s]; of one row
    (Python scalars) or of all rows (``(B,)`` arrays) when ``row`` is ``None``."""
    keys = ("distance", "unsafe", "collision", "contact", "goal_distance", "speed")
    out = {}
    for k in keys:
        v = np.asarray(getattr(signals, k))
        out[k] = np.array(v) if row is None else v[row].item()
    return out


__all__ = ["BatchPrograms", "HSRBatch", "batch_programs", "merge_rows", "signals_info"]
