"""Monte Carlo runs of the HSR closed loop: chunked, metrics reduced on the fly.

:func:`run_monte_carlo` simulates ``trials`` trials in chunks of ``scenario.montecarlo.chunk_size``
(one compiled program per chunk size), reduces each chunk to per-trial metrics at once and keeps
full trajectories only for the ``keep_worst`` trials of smallest minimum distance and the first
``keep_sample`` trials, so memory is bounded by one chunk. Trial ``i`` is a pure function of
``trial_keys(seed, trials)[i]``: the same seed gives the same metrics whatever the chunk size (on
the MJX backend up to float32 batch effects of ~1e-5 m).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import jax
import numpy as np

from cbfkit_mj.hsr.closed_loop import BACKENDS, StepRecord, simulate, trial_keys
from cbfkit_mj.hsr.controller import CONTROLLER_KINDS
from cbfkit_mj.hsr.metrics import METRIC_NAMES
from cbfkit_mj.hsr.requirements import (
    robustness_metrics,
)
from cbfkit_mj.hsr.results import ROBUSTNESS_NAMES, MonteCarloResult, Trajectories
from cbfkit_mj.hsr.scenario import Scenario
from cbfkit_mj.hsr.totals import select_kept


def run_monte_carlo(
    scenario: Scenario,
    trials: int,
    seed: int = 0,
    backend: str = "mujoco",
    controller: str | None = "cbf",
    chunk_size: int | None = None,
    keep_worst: int | None = None,
    keep_sample: int | None = None,
    progress: Callable[[int], None] | None = None,
    nthread: int | None = None,
    first_trial: int = 0,
) -> MonteCarloResult:
    """Run ``trials`` closed-loop trials of ``scenario`` and reduce them.

    Args:
        scenario: the scenario.
        trials: number of trials (>= 1).
        seed: integer seed; trial ``i`` uses ``trial_keys(seed, trials)[i]``.
        backend: ``"mujoco"``, ``"mjx"`` or ``"unicycle"``.
        controller: one of :data:`~cbfkit_mj.hsr.scenario.CONTROLLER_KINDS` (the CBF-QP
            kinds, or ``"nominal"``: the LQR alone); ``None``: the scenario's
            ``controller.kind``.
        chunk_size, keep_worst, keep_sample: override ``scenario.montecarlo``.
        progress: host callback ``progress(env_steps)`` with the number of env steps just done.
        nthread: MuJoCo C threads.
        first_trial: number of the first trial (``trial_index`` of the result counts from it).

    Returns a :class:`MonteCarloResult`.
    """
    if isinstance(trials, bool) or not isinstance(trials, int | np.integer) or trials < 1:
        raise ValueError(f"trials must be an integer >= 1, got {trials!r}")
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer):
        raise ValueError(f"seed must be an integer, got {seed!r}")
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if controller is None:
        controller = scenario.controller.kind
    if controller not in CONTROLLER_KINDS:
        raise ValueError(f"controller must be one of {CONTROLLER_KINDS}, got {controller!r}")
    mc = scenario.montecarlo
    chunk = int(chunk_size if chunk_size is not None else mc.chunk_size)
    if chunk < 1:
        raise ValueError(f"chunk_size must be >= 1, got {chunk_size!r}")
    worst_k = int(mc.keep_worst if keep_worst is None else keep_worst)
    sample_k = int(mc.keep_sample if keep_sample is None else keep_sample)
    if worst_k < 0 or sample_k < 0:
        raise ValueError(
            f"keep_worst and keep_sample must be >= 0, got {keep_worst!r}, {keep_sample!r}"
        )
    chunk = min(chunk, int(trials))
    if isinstance(first_trial, bool) or not isinstance(first_trial, int) or first_trial < 0:
        raise ValueError(f"first_trial must be an integer >= 0, got {first_trial!r}")
    keys = trial_keys(int(seed), int(trials), first=first_trial)
    n_steps = scenario.simulation.num_steps

    metric_parts: list[dict[str, np.ndarray]] = []
    agent_parts: list[dict[str, np.ndarray]] = []
    kept_md = np.zeros(0)
    kept_idx = np.zeros(0, np.int64)
    kept_rec: StepRecord | None = None
    chunk_walls: list[float] = []

    current = {"trials": 0}  # real (unpadded) trials of the chunk being run

    def step_cb(steps: int) -> None:
        if progress is not None:
            progress(steps * current["trials"])

    t_start = time.perf_counter()
    n_chunks = math.ceil(trials / chunk)
    for c in range(n_chunks):
        lo = c * chunk
        hi = min(trials, lo + chunk)
        batch_keys = keys[lo:hi]
        n_real = hi - lo
        if n_real < chunk:  # pad the last chunk to the compiled size (padding is dropped)
            batch_keys = jax.numpy.concatenate(
                [batch_keys, jax.numpy.repeat(keys[:1], chunk - n_real, axis=0)]
            )
        current["trials"] = n_real
        t0 = time.perf_counter()
        roll = simulate(
            scenario,
            batch_keys,
            backend,
            controller,
            record=True,
            nthread=nthread,
            progress=step_cb if progress is not None else None,
        )
        chunk_walls.append(time.perf_counter() - t0)
        metrics = {name: np.asarray(getattr(roll.metrics, name))[:n_real] for name in METRIC_NAMES}
        # the STL robustness of every trial of the chunk: one batched JAX call
        metrics.update(
            {
                k: np.asarray(v)[:n_real]
                for k, v in robustness_metrics(
                    scenario, roll.record.robot, roll.record.human
                ).items()
            }
        )
        metric_parts.append(metrics)
        agent_parts.append({k: np.asarray(v)[:n_real] for k, v in roll.agents._asdict().items()})
        rec = jax.tree.map(lambda a, n=n_real: np.asarray(a)[:n], roll.record)
        index = np.arange(lo, hi) + first_trial
        # merge this chunk's trials with those kept so far, keep worst-k + sample
        cand_md = np.concatenate([kept_md, metrics["min_distance"]])
        cand_idx = np.concatenate([kept_idx, index])
        pick = select_kept(cand_md, cand_idx, worst_k, sample_k, first_trial)
        if kept_rec is None:
            merged = rec
        else:
            merged = jax.tree.map(lambda a, b: np.concatenate([a, b], axis=0), kept_rec, rec)
        kept_rec = jax.tree.map(lambda a, p=pick: a[p], merged)
        kept_md, kept_idx = cand_md[pick], cand_idx[pick]
    wall = time.perf_counter() - t_start

    all_metrics = {
        name: np.concatenate([p[name] for p in metric_parts])
        for name in (*METRIC_NAMES, *ROBUSTNESS_NAMES)
    }
    assert kept_rec is not None
    traj = Trajectories.from_record(
        np.arange(n_steps) * scenario.simulation.dt, kept_rec, kept_idx, scenario
    )
    return MonteCarloResult.from_metrics(
        all_metrics,
        trajectories=traj,
        scenario=scenario,
        backend=backend,
        controller=controller,
        seed=int(seed),
        wall_s=wall,
        env_steps_per_s=trials * n_steps / wall,
        chunk_wall_s=chunk_walls,
        first_trial=first_trial,
        agents={k: np.concatenate([p[k] for p in agent_parts]) for k in agent_parts[0]},
    )


__all__ = [
    "run_monte_carlo",
]
