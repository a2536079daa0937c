"""Episode keys: which ``jax.random`` key an episode draws its randomness from.

Episode ``j`` after ``reset(seed=s)`` uses ``fold_in(key(s), j)``: the first episode of seed
``s`` is ``j = 0`` and every later ``reset()`` without a seed moves to the next ``j``. For the
HSR environments this is exactly trial ``j`` of a closed-loop run with seed ``s``
(:func:`cbfkit_mj.hsr.trial_loop.trial_keys`). An environment reset without a seed before it
was ever seeded draws ``s`` from its ``np_random`` generator (random, as Gymnasium's own).

A vector environment of ``N`` sub-environments follows Gymnasium's convention for a seed:
``reset(seed=s)`` seeds sub-environment ``i`` with ``s + i`` (a list gives one seed each), so
sub-environment ``i`` replays the episodes of a single environment reset with ``seed=s + i``.
"""

from __future__ import annotations

from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np

Array = jax.Array

#: seeds are drawn (and must lie) in ``[0, SEED_LIMIT)``
SEED_LIMIT = 2**31 - 1


def check_seed(name: str, seed: object) -> int:
    """``seed`` as a Python ``int`` in ``[0, SEED_LIMIT)``; a ``ValueError`` naming ``name``
    otherwise."""
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer):
        raise ValueError(f"{name} must be an integer, got {seed!r}")
    if not 0 <= int(seed) < SEED_LIMIT:
        raise ValueError(f"{name} must be in [0, {SEED_LIMIT}), got {seed!r}")
    return int(seed)


def episode_key(seed: int, episode: int) -> Array:
    """The key of episode ``episode`` (``>= 0``) of ``seed``: ``fold_in(key(seed), episode)``."""
    return jax.random.fold_in(jax.random.key(int(seed)), jnp.uint32(int(episode)))


def episode_keys(seeds: Sequence[int] | np.ndarray, episodes: Sequence[int] | np.ndarray) -> Array:
    """``(N,)`` keys, :func:`episode_key` of each ``(seeds[i], episodes[i])``."""
    return jax.vmap(lambda s, j: jax.random.fold_in(jax.random.key(s), j))(
        jnp.asarray(np.asarray(seeds, np.uint32)), jnp.asarray(np.asarray(episodes, np.uint32))
    )


class EpisodeBook:
    """Seeds and episode counters of ``n`` (sub-)environments (host bookkeeping).

    ``seed(i, s)`` restarts sub-environment ``i`` at episode 0 of seed ``s``; ``next(i, rng)``
    returns the ``(seed, episode)`` of its next episode (drawing a seed from ``rng`` if it was
    never seeded) and advances the counter.
    """

    def __init__(self, n: int):
        self.seeds: list[int | None] = [None] * int(n)
        self.episodes = np.zeros(int(n), np.int64)

    def seed(self, i: int, seed: object) -> None:
        self.seeds[i] = check_seed("seed", seed)
        self.episodes[i] = 0

    def next(self, i: int, rng: np.random.Generator) -> tuple[int, int]:
        if self.seeds[i] is None:
            self.seeds[i] = int(rng.integers(0, SEED_LIMIT))
            self.episodes[i] = 0
        episode = int(self.episodes[i])
        self.episodes[i] += 1
        return int(self.seeds[i]), episode


def vector_seeds(seed: int | Sequence[int | None] | None, n: int) -> list[int | None]:
    """Per-sub-environment seeds of a vector ``reset(seed=...)``: ``None`` -> no new seeds,
    ``int s`` -> ``[s, s + 1, ..., s + n - 1]``, a list of ``n`` entries -> itself."""
    if seed is None:
        return [None] * n
    if isinstance(seed, int | np.integer) and not isinstance(seed, bool):
        base = check_seed("seed", seed)
        return [check_seed("seed", base + i) for i in range(n)]
    seeds = list(seed)  # type: ignore[arg-type]
    if len(seeds) != n:
        raise ValueError(f"seed must hold num_envs = {n} seeds, got {len(seeds)}: {seed!r}")
    return [None if s is None else check_seed("seed", s) for s in seeds]


__all__ = [
    "SEED_LIMIT",
    "EpisodeBook",
    "check_seed",
    "episode_key",
    "episode_keys",
    "vector_seeds",
]
