"""Gymnasium environments with a CBF-QP safety filter, for safe reinforcement learning (needs
the ``gym`` extra: ``pip install -e ".[gym]"``; no other part of ``cbfkit_mj`` imports
Gymnasium).

- :class:`ReachAvoidUnicycleEnv`: the CBFkit paper's reach-avoid dynamic unicycle on the core
  (:mod:`cbfkit_mj.gym.reach_avoid` holds its pure functions);
- :class:`HSRCorridorEnv`: one trial of an HSR corridor scenario on the lab's plants (MuJoCo C,
  MJX or the unicycle), the agent in the controller's seat, seeing the human only through the
  lab's sensor and Kalman filter (:mod:`cbfkit_mj.gym.hsr_trial`);
- :class:`SafetyFilter`: a wrapper that hands the agent's action to the CBF-QP as its nominal
  input and applies the QP's solution, reporting the change in ``info``;
- :class:`ReachAvoidUnicycleVectorEnv`, :class:`HSRCorridorVectorEnv`: ``N`` episodes per
  batched step (``vmap``; one batched plant), optionally filtered, with Gymnasium's next-step
  autoreset.

Importing this package registers the ids of :mod:`cbfkit_mj.gym.registration`
(``gymnasium.make("cbfkit_mj/ReachAvoidUnicycle-v0")``, ``"cbfkit_mj/SafeReachAvoidUnicycle-v0"``,
``"cbfkit_mj/HSRCorridor-v0"``, ``"cbfkit_mj/SafeHSRCorridor-v0"``).
"""

from cbfkit_mj.gym.episodes import episode_key
from cbfkit_mj.gym.hsr_env import HSRCorridorEnv
from cbfkit_mj.gym.reach_avoid import ReachAvoidConfig
from cbfkit_mj.gym.reach_avoid_env import ReachAvoidUnicycleEnv
from cbfkit_mj.gym.registration import (
    ENV_IDS,
    HSR_CORRIDOR_ID,
    REACH_AVOID_ID,
    SAFE_HSR_CORRIDOR_ID,
    SAFE_REACH_AVOID_ID,
    register_envs,
)
from cbfkit_mj.gym.safety_filter import FILTER_INFO_KEYS, FilterResult, SafetyFilter
from cbfkit_mj.gym.vector_envs import HSRCorridorVectorEnv, ReachAvoidUnicycleVectorEnv

register_envs()

__all__ = [
    "ENV_IDS",
    "FILTER_INFO_KEYS",
    "HSR_CORRIDOR_ID",
    "REACH_AVOID_ID",
    "SAFE_HSR_CORRIDOR_ID",
    "SAFE_REACH_AVOID_ID",
    "FilterResult",
    "HSRCorridorEnv",
    "HSRCorridorVectorEnv",
    "ReachAvoidConfig",
    "ReachAvoidUnicycleEnv",
    "ReachAvoidUnicycleVectorEnv",
    "SafetyFilter",
    "episode_key",
    "register_envs",
]
