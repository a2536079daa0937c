"""``ReachAvoidUnicycleEnv``: the paper's reach-avoid dynamic unicycle as a Gymnasium
environment (the imperative shell over :mod:`cbfkit_mj.gym.reach_avoid`).

- observation ``(4,)`` float32 ``[px, py, v, theta]`` (``theta`` wrapped to ``(-pi, pi]``);
- action ``(2,)`` float32 ``[a, omega]`` within the control limits (``[-1, 1] m/s^2 x
  [-pi, pi] rad/s`` by default; actions outside are clipped);
- reward: progress to the goal minus control effort (:mod:`cbfkit_mj.gym.reach_avoid`);
- ``terminated`` when the goal is reached, ``truncated`` after ``max_steps`` steps;
- ``info``: ``barriers (2,)`` ``[h_obstacle, h_speed]`` of the true state, ``unsafe`` (the
  state left the safe set: some barrier < 0), ``goal_distance`` [m], ``step`` (steps taken).

``reset(seed=s)`` starts episode 0 of seed ``s`` (:mod:`cbfkit_mj.gym.episodes`): the start
jitter is drawn from a ``jax.random`` key, so the same seed gives the same episode. Wrap it in
:class:`~cbfkit_mj.gym.safety_filter.SafetyFilter` to filter the agent's actions through the
CBF-QP (the filter protocol is implemented here).
"""

from __future__ import annotations

from typing import Any

import gymnasium
import jax
import numpy as np
from gymnasium import spaces

import cbfkit_mj.gym.reach_avoid as model
from cbfkit_mj.gym.episodes import EpisodeBook, episode_key


def config_of(config: model.ReachAvoidConfig | None, overrides: dict[str, Any]) -> Any:
    """A :class:`~cbfkit_mj.gym.reach_avoid.ReachAvoidConfig` from ``config`` (default: the
    paper's task) with the fields in ``overrides`` replaced (``ValueError`` for unknown ones)."""
    if config is not None and not isinstance(config, model.ReachAvoidConfig):
        raise ValueError(f"config must be a ReachAvoidConfig, got {type(config).__name__}")
    base = model.ReachAvoidConfig() if config is None else config
    if not overrides:
        return base
    fields = base.__dataclass_fields__
    unknown = sorted(set(overrides) - set(fields))
    if unknown:
        raise ValueError(f"unknown ReachAvoidConfig fields {unknown}; known: {sorted(fields)}")
    return model.ReachAvoidConfig(**{**{k: getattr(base, k) for k in fields}, **overrides})


def spaces_of(config: model.ReachAvoidConfig) -> tuple[spaces.Box, spaces.Box]:
    """``(observation_space, action_space)`` of one environment (float32 boxes)."""
    low, high = model.observation_bounds(config)
    lim = np.asarray(config.control_limits, np.float32)
    return spaces.Box(low, high, dtype=np.float32), spaces.Box(-lim, lim, dtype=np.float32)


class ReachAvoidUnicycleEnv(gymnasium.Env):
    """The reach-avoid dynamic unicycle (see the module docstring).

    Args:
        config: the task (:class:`~cbfkit_mj.gym.reach_avoid.ReachAvoidConfig`; default the
            paper's: start ``(2, 2)``, goal ``(-2, -2)``, obstacle ``(0.9, 1.0)`` radius 0.5,
            ``|v| <= 1``, ``dt = 0.01``, 1000 steps).
        **overrides: fields of the config to replace (``max_steps=200``, ``dt=0.02``, ...).
    """

    metadata = {"render_modes": []}

    def __init__(self, config: model.ReachAvoidConfig | None = None, **overrides: Any):
        self.config = config_of(config, overrides)
        self.observation_space, self.action_space = spaces_of(self.config)
        self._start, self._advance = model.compiled_model(self.config, False)
        self._book = EpisodeBook(1)
        self._x: jax.Array | None = None
        self._steps = 0

    # --- Gymnasium API ---------------------------------------------------------------------

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        if seed is not None:
            self._book.seed(0, seed)
        key = episode_key(*self._book.next(0, self.np_random))
        x0, obs, h, unsafe, dist = jax.device_get(self._start(key))
        self._x, self._steps = x0, 0
        return np.array(obs, np.float32), self._info(h, unsafe, dist)

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._x is None:
            raise RuntimeError("call reset() before step()")
        u = np.asarray(action, np.float32)
        if u.shape != self.action_space.shape:
            raise ValueError(f"action must have shape {self.action_space.shape}, got {u.shape}")
        out, obs = jax.device_get(self._advance(self._x, u))
        self._x = out.state
        self._steps += 1
        truncated = self._steps >= self.config.max_steps
        info = self._info(out.barriers, out.unsafe, out.goal_distance)
        return (
            np.array(obs, np.float32),
            float(out.reward),
            bool(out.terminated),
            bool(truncated),
            info,
        )

    # --- the safety-filter protocol --------------------------------------------------------

    def filter_function(self) -> Any:
        """``fn((t, x), u_raw) -> FilterResult``: the CBF-QP of
        :func:`~cbfkit_mj.gym.reach_avoid.filter_step`, jitted once per config."""
        return model.filter_function(self.config)

    def filter_context(self) -> tuple[np.float32, np.ndarray]:
        """``(t [s], x (4,))``: the time and the (unwrapped) state the filter acts on."""
        if self._x is None:
            raise RuntimeError("call reset() before filtering an action")
        return np.float32(self._steps * self.config.dt), np.array(self._x, np.float32)

    def hold_filter_hint(self, hint: Any) -> None:
        """The unicycle needs nothing from the filter but the input."""
        del hint

    # --- the true state -------------------------------------------------------------------

    @property
    def state(self) -> np.ndarray:
        """The true state ``(4,)`` (``theta`` not wrapped); a copy."""
        if self._x is None:
            raise RuntimeError("call reset() first")
        return np.array(self._x, np.float32)

    def _info(self, h: Any, unsafe: Any, dist: Any) -> dict[str, Any]:
        return {
            "barriers": np.array(h, np.float32),
            "unsafe": bool(unsafe),
            "goal_distance": float(dist),
            "step": self._steps,
        }


__all__ = ["ReachAvoidUnicycleEnv", "config_of", "spaces_of"]
