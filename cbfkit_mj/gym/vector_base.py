"""Next-step autoreset for vector environments that step all their sub-environments in one
batched call (the shell shared by :mod:`cbfkit_mj.gym.vector_envs`).

Gymnasium 1.x's ``AutoresetMode.NEXT_STEP``: a sub-environment whose episode ended
(``terminated or truncated``) at one ``step`` is reset by the *next* ``step``, which ignores its
action and returns its first observation of the new episode with ``reward 0``,
``terminated False``, ``truncated False`` (and the new episode's reset ``info`` entries). The
batch is still stepped as a whole: the finished rows' step is discarded.

``info`` is a dict of ``(N, ...)`` arrays, each key with its boolean mask ``_key`` (which
sub-environments reported it), as Gymnasium's vector environments build it: entries that only
a step reports (the filter's) are masked out for the rows reset at that step.

Seeds: ``reset(seed=s)`` seeds sub-environment ``i`` with ``s + i`` (a list: one each); every
later episode of a sub-environment draws the next episode key of its seed
(:mod:`cbfkit_mj.gym.episodes`). ``reset(options={"reset_mask": mask})`` resets only the rows of
``mask`` (``(N,)`` bool).
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from cbfkit_mj import _validate
from cbfkit_mj.gym.episodes import EpisodeBook, episode_keys, vector_seeds


def merge_info(
    step_info: dict[str, np.ndarray],
    reset_info: dict[str, np.ndarray],
    reset: np.ndarray,
) -> dict[str, np.ndarray]:
    """One step's ``info``: the reset entries in the rows of ``reset (N,)``, the step's
    elsewhere, each key with its ``_key`` mask (a step-only key is masked out where reset)."""
    out: dict[str, np.ndarray] = {}
    for k, v in step_info.items():
        if k in reset_info:
            m = reset.reshape(reset.shape + (1,) * (np.ndim(v) - 1))
            out[k] = np.where(m, reset_info[k], v).astype(np.asarray(v).dtype)
            out[f"_{k}"] = np.ones(reset.shape, bool)
        else:
            out[k] = np.array(v)
            out[f"_{k}"] = ~reset
    for k, v in reset_info.items():
        if k not in step_info:
            out[k] = np.array(v)
            out[f"_{k}"] = reset.copy()
    return out


def masked_info(info: dict[str, np.ndarray], mask: np.ndarray) -> dict[str, np.ndarray]:
    """A reset's ``info``: every entry with the ``_key`` mask of the rows reset."""
    out: dict[str, np.ndarray] = {}
    for k, v in info.items():
        out[k] = np.array(v)
        out[f"_{k}"] = mask.copy()
    return out


class BatchedVectorEnv(VectorEnv):
    """A :class:`gymnasium.vector.VectorEnv` of ``num_envs`` sub-environments stepped as one
    batch, with next-step autoreset (module docstring).

    Subclasses call :meth:`_setup` and implement ``_start_rows(keys (N,), mask (N,)) -> info``
    (start the episodes of ``keys`` in the rows of ``mask``, write their first observations into
    ``self._obs`` and return the reset ``info`` entries, ``(N, ...)``, valid in those rows) and
    ``_advance(actions (N, m)) -> (reward (N,), terminated (N,), truncated (N,), info)`` (step
    every row, write the observations into ``self._obs``).
    """

    metadata: dict[str, Any] = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def _setup(
        self, num_envs: int, single_obs: gymnasium.spaces.Box, single_action: gymnasium.spaces.Box
    ) -> None:
        self.num_envs = _validate.positive_int("num_envs", num_envs)
        self.single_observation_space = single_obs
        self.single_action_space = single_action
        self.observation_space = batch_space(single_obs, self.num_envs)
        self.action_space = batch_space(single_action, self.num_envs)
        self._book = EpisodeBook(self.num_envs)
        self._autoreset = np.zeros(self.num_envs, bool)
        self._obs = np.zeros(self.observation_space.shape, np.float32)
        self._started = False

    def _keys(self, mask: np.ndarray, seeds: list[int | None]) -> Any:
        """Episode keys ``(N,)``: the next episode of each row of ``mask`` (re-seeded where
        ``seeds[i]`` is given); a placeholder elsewhere."""
        s = np.zeros(self.num_envs, np.int64)
        j = np.zeros(self.num_envs, np.int64)
        for i in np.nonzero(mask)[0]:
            if seeds[i] is not None:
                self._book.seed(i, seeds[i])
            s[i], j[i] = self._book.next(i, self.np_random)
        return episode_keys(s, j)

    def _reset_mask(self, options: dict[str, Any] | None) -> np.ndarray:
        if not options or "reset_mask" not in options:
            return np.ones(self.num_envs, bool)
        mask = options["reset_mask"]
        if (
            not isinstance(mask, np.ndarray)
            or mask.dtype != np.bool_
            or mask.shape != (self.num_envs,)
        ):
            raise ValueError(
                f"options['reset_mask'] must be a bool array of shape ({self.num_envs},), got "
                f"{mask!r}"
            )
        if not self._started and not mask.all():
            raise ValueError("the first reset must reset every sub-environment")
        return mask.copy()

    def reset(
        self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        if isinstance(seed, int | np.integer) and not isinstance(seed, bool):
            super().reset(seed=int(seed))
        seeds = vector_seeds(seed, self.num_envs)
        mask = self._reset_mask(options)
        info = self._start_rows(self._keys(mask, seeds), mask)
        self._autoreset[mask] = False
        self._started = True
        return self._obs.copy(), masked_info(info, mask)

    def step(
        self, actions: Any
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        if not self._started:
            raise RuntimeError("call reset() before step()")
        u = np.asarray(actions, np.float32)
        if u.shape != self.action_space.shape:
            raise ValueError(f"actions must have shape {self.action_space.shape}, got {u.shape}")
        reward, terminated, truncated, info = self._advance(u)
        reward = np.asarray(reward, np.float64).copy()
        terminated = np.asarray(terminated, bool).copy()
        truncated = np.asarray(truncated, bool).copy()
        reset = self._autoreset.copy()
        if reset.any():
            reset_info = self._start_rows(self._keys(reset, [None] * self.num_envs), reset)
            reward[reset] = 0.0
            terminated[reset] = False
            truncated[reset] = False
            info = merge_info(info, reset_info, reset)
        else:
            info = merge_info(info, {}, reset)
        self._autoreset = terminated | truncated
        return self._obs.copy(), reward, terminated, truncated, info

    def _start_rows(self, keys: Any, mask: np.ndarray) -> dict[str, np.ndarray]:
        raise NotImplementedError

    def _advance(self, actions: np.ndarray) -> tuple[Any, Any, Any, dict[str, np.ndarray]]:
        raise NotImplementedError


__all__ = ["BatchedVectorEnv", "masked_info", "merge_info"]
