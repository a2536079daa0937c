"""Gymnasium ids of this package's environments (:func:`register_envs`, run on import of
:mod:`cbfkit_mj.gym`).

- ``cbfkit_mj/ReachAvoidUnicycle-v0``:
  :class:`~cbfkit_mj.gym.reach_avoid_env.ReachAvoidUnicycleEnv`;
- ``cbfkit_mj/SafeReachAvoidUnicycle-v0``: the same in
  :class:`~cbfkit_mj.gym.safety_filter.SafetyFilter`;
- ``cbfkit_mj/HSRCorridor-v0``: :class:`~cbfkit_mj.gym.hsr_env.HSRCorridorEnv`;
- ``cbfkit_mj/SafeHSRCorridor-v0``: the same in
  :class:`~cbfkit_mj.gym.safety_filter.SafetyFilter`.

Each id has a vector entry point (``gymnasium.make_vec(id, num_envs=N)``): the batched
:mod:`cbfkit_mj.gym.vector_envs` classes (``safety_filter=True`` for the ``Safe`` ids).
Keyword arguments of ``make`` / ``make_vec`` go to the constructors (``max_steps=200``,
``scenario=...``, ``plant="unicycle"``, ...). Truncation is the environments' own (their step
limit), so no ``TimeLimit`` is added.
"""

from __future__ import annotations

from typing import Any

import gymnasium

NAMESPACE = "cbfkit_mj"
REACH_AVOID_ID = f"{NAMESPACE}/ReachAvoidUnicycle-v0"
SAFE_REACH_AVOID_ID = f"{NAMESPACE}/SafeReachAvoidUnicycle-v0"
HSR_CORRIDOR_ID = f"{NAMESPACE}/HSRCorridor-v0"
SAFE_HSR_CORRIDOR_ID = f"{NAMESPACE}/SafeHSRCorridor-v0"
ENV_IDS = (REACH_AVOID_ID, SAFE_REACH_AVOID_ID, HSR_CORRIDOR_ID, SAFE_HSR_CORRIDOR_ID)


def safe_reach_avoid(**kwargs: Any) -> gymnasium.Env:
    """``SafetyFilter(ReachAvoidUnicycleEnv(**kwargs))``."""
    from cbfkit_mj.gym.reach_avoid_env import ReachAvoidUnicycleEnv
    from cbfkit_mj.gym.safety_filter import SafetyFilter

    return SafetyFilter(ReachAvoidUnicycleEnv(**kwargs))


def safe_hsr_corridor(**kwargs: Any) -> gymnasium.Env:
    """``SafetyFilter(HSRCorridorEnv(**kwargs))``."""
    from cbfkit_mj.gym.hsr_env import HSRCorridorEnv
    from cbfkit_mj.gym.safety_filter import SafetyFilter

    return SafetyFilter(HSRCorridorEnv(**kwargs))


def _vector(cls_name: str, safety_filter: bool) -> Any:
    def make(num_envs: int, **kwargs: Any) -> Any:
        import cbfkit_mj.gym.vector_envs as vector_envs

        cls = getattr(vector_envs, cls_name)
        return cls(num_envs, safety_filter=safety_filter, **kwargs)

    make.__name__ = f"{cls_name}_{'filtered' if safety_filter else 'raw'}"
    return make


def register_envs() -> tuple[str, ...]:
    """Register :data:`ENV_IDS` with Gymnasium (idempotent); returns the ids."""
    entries = {
        REACH_AVOID_ID: (
            "cbfkit_mj.gym.reach_avoid_env:ReachAvoidUnicycleEnv",
            _vector("ReachAvoidUnicycleVectorEnv", False),
        ),
        SAFE_REACH_AVOID_ID: (safe_reach_avoid, _vector("ReachAvoidUnicycleVectorEnv", True)),
        HSR_CORRIDOR_ID: (
            "cbfkit_mj.gym.hsr_env:HSRCorridorEnv",
            _vector("HSRCorridorVectorEnv", False),
        ),
        SAFE_HSR_CORRIDOR_ID: (safe_hsr_corridor, _vector("HSRCorridorVectorEnv", True)),
    }
    for env_id, (entry, vector) in entries.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(
                id=env_id, entry_point=entry, vector_entry_point=vector, disable_env_checker=False
            )
    return ENV_IDS


__all__ = [
    "ENV_IDS",
    "HSR_CORRIDOR_ID",
    "NAMESPACE",
    "REACH_AVOID_ID",
    "SAFE_HSR_CORRIDOR_ID",
    "SAFE_REACH_AVOID_ID",
    "register_envs",
    "safe_hsr_corridor",
    "safe_reach_avoid",
]
