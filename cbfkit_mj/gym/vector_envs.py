"""Vector environments: ``N`` episodes stepped by one batched program each step.

- :class:`ReachAvoidUnicycleVectorEnv`: ``N`` reach-avoid unicycles, the model ``jax.vmap``-ped
  (:func:`cbfkit_mj.gym.reach_avoid.compiled_model`); step ``i`` equals a
  :class:`~cbfkit_mj.gym.reach_avoid_env.ReachAvoidUnicycleEnv` reset with ``seed + i`` and
  stepped with the same actions (to float32 rounding).
- :class:`HSRCorridorVectorEnv`: ``N`` HSR corridor trials through one batched plant
  (:class:`~cbfkit_mj.gym.hsr_batch.HSRBatch`: MuJoCo C steps the ``N`` simulations on its
  threads, or the pure-JAX plants in one call).

With ``safety_filter=True`` every step goes through one ``vmap``-ped CBF-QP (the same filter as
:class:`~cbfkit_mj.gym.safety_filter.SafetyFilter`, jitted once) and ``info`` carries the
filter's entries, ``(N, ...)`` (:data:`~cbfkit_mj.gym.safety_filter.FILTER_INFO_KEYS`). Both
autoreset on the next step (:mod:`cbfkit_mj.gym.vector_base`).
"""

from __future__ import annotations

from typing import Any

import jax
import numpy as np

import cbfkit_mj.gym.hsr_trial as hsr_trial
import cbfkit_mj.gym.reach_avoid as model
from cbfkit_mj.gym.hsr_batch import HSRBatch, signals_info
from cbfkit_mj.gym.hsr_env import filter_kind, hsr_spaces, scenario_of
from cbfkit_mj.gym.reach_avoid_env import config_of, spaces_of
from cbfkit_mj.gym.safety_filter import filter_info
from cbfkit_mj.gym.vector_base import BatchedVectorEnv
from cbfkit_mj.hsr.scenario import Scenario


class ReachAvoidUnicycleVectorEnv(BatchedVectorEnv):
    """``num_envs`` reach-avoid dynamic unicycles stepped as one ``vmap``-ped program.

    Args:
        num_envs: ``N >= 1``.
        config: the task (:class:`~cbfkit_mj.gym.reach_avoid.ReachAvoidConfig`; default the
            paper's), ``**overrides`` fields of it to replace.
        safety_filter: filter every action through the CBF-QP (one ``vmap``-ped call).

    Observations ``(N, 4)``, actions ``(N, 2)``; ``info`` holds ``barriers (N, 2)``, ``unsafe``,
    ``goal_distance``, ``step`` (and the filter's entries), each with its ``_key`` mask.
    """

    def __init__(
        self,
        num_envs: int,
        config: model.ReachAvoidConfig | None = None,
        safety_filter: bool = False,
        **overrides: Any,
    ):
        self.config = config_of(config, overrides)
        self._setup(num_envs, *spaces_of(self.config))
        self._start, self._advance_fn = model.compiled_model(self.config, True)
        self._filter = model.batched_filter_function(self.config) if safety_filter else None
        self._x = np.zeros((self.num_envs, 4), np.float32)
        self._steps = np.zeros(self.num_envs, np.int64)

    @property
    def states(self) -> np.ndarray:
        """The true states ``(N, 4)`` (``theta`` not wrapped); a copy."""
        return self._x.copy()

    def _start_rows(self, keys: Any, mask: np.ndarray) -> dict[str, np.ndarray]:
        x0, obs, h, unsafe, dist = jax.device_get(self._start(keys))
        self._x[mask] = x0[mask]
        self._obs[mask] = obs[mask]
        self._steps[mask] = 0
        return {
            "barriers": np.array(h, np.float32),
            "unsafe": np.array(unsafe, bool),
            "goal_distance": np.array(dist, np.float32),
            "step": self._steps.copy(),
        }

    def _advance(self, actions: np.ndarray) -> tuple[Any, Any, Any, dict[str, np.ndarray]]:
        info: dict[str, np.ndarray] = {}
        u = actions
        if self._filter is not None:
            t = (self._steps * self.config.dt).astype(np.float32)
            result = jax.device_get(self._filter((t, self._x), actions))
            u = np.asarray(result.action, np.float32)
            info.update(filter_info(actions, result))
        out, obs = jax.device_get(self._advance_fn(self._x, u))
        self._x = np.array(out.state, np.float32)
        self._obs = np.array(obs, np.float32)
        self._steps += 1
        info.update(
            barriers=np.array(out.barriers, np.float32),
            unsafe=np.array(out.unsafe, bool),
            goal_distance=np.array(out.goal_distance, np.float32),
            step=self._steps.copy(),
        )
        truncated = self._steps >= self.config.max_steps
        return out.reward, out.terminated, truncated, info


class HSRCorridorVectorEnv(BatchedVectorEnv):
    """``num_envs`` HSR corridor trials through one batched plant.

    Args:
        num_envs: ``N >= 1``.
        scenario: a :class:`~cbfkit_mj.hsr.scenario.Scenario`, a scenario file or shipped name
            (default ``"hsr_corridor"``).
        plant: ``"mujoco"`` (default), ``"unicycle"`` or ``"mjx"``.
        safety_filter: filter every action through the lab's controller of ``kind`` with the
            actions as its nominal inputs (one ``vmap``-ped call per step; its ``toward`` caps
            the speed targets as in the closed loop).
        kind: the filter's controller kind (default the scenario's).
        nthread: MuJoCo C threads (``"mujoco"`` only; default all CPUs).

    Observations ``(N, 8)`` (robot and human estimate, as
    :class:`~cbfkit_mj.gym.hsr_env.HSRCorridorEnv`), actions ``(N, 2)`` ``[a, omega]``;
    ``info`` holds ``distance``, ``unsafe``, ``collision``, ``contact``, ``goal_distance``,
    ``speed``, ``step`` (and the filter's entries), each with its ``_key`` mask.
    """

    def __init__(
        self,
        num_envs: int,
        scenario: Scenario | str | None = None,
        plant: str = "mujoco",
        safety_filter: bool = False,
        kind: str | None = None,
        nthread: int | None = None,
    ):
        self.scenario = scenario_of(scenario)
        self.kind = filter_kind(self.scenario, kind)
        self._setup(num_envs, *hsr_spaces(self.scenario))
        self.plant = plant
        self._batch = HSRBatch(self.scenario, plant, self.num_envs, nthread)
        self._filter = (
            hsr_trial.filter_function(self.scenario, self.kind, True) if safety_filter else None
        )

    @property
    def robots(self) -> np.ndarray:
        """The true robot states ``(N, 4)`` (``theta`` not wrapped)."""
        return self._batch.robot()

    @property
    def humans(self) -> np.ndarray:
        """The true human positions ``(N, 2)`` [m] (never part of the observation)."""
        return self._batch.human()

    def _info(self, signals: hsr_trial.Signals) -> dict[str, np.ndarray]:
        info = signals_info(signals)
        info["step"] = self._batch.steps.copy()
        return info

    def _start_rows(self, keys: Any, mask: np.ndarray) -> dict[str, np.ndarray]:
        signals = self._batch.reset(keys, None if mask.all() else mask)
        self._obs[mask] = np.asarray(signals.obs, np.float32)[mask]
        return self._info(signals)

    def _advance(self, actions: np.ndarray) -> tuple[Any, Any, Any, dict[str, np.ndarray]]:
        info: dict[str, np.ndarray] = {}
        u, toward = actions, np.zeros(self.num_envs, np.float32)
        if self._filter is not None:
            result = jax.device_get(self._filter(self._batch.contexts(), actions))
            u = np.asarray(result.action, np.float32)
            toward = np.asarray(result.hint, np.float32)
            info.update(filter_info(actions, result))
        signals, truncated = self._batch.step(u, toward)
        self._obs = np.array(signals.obs, np.float32)
        info.update(self._info(signals))
        return signals.reward, signals.goal, truncated, info


__all__ = ["HSRCorridorVectorEnv", "ReachAvoidUnicycleVectorEnv"]
