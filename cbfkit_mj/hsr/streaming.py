"""Monte Carlo at scale: trials streamed in bounded memory, sharded over every local device.

**Streaming** (:func:`run_streaming`): ``trials`` trials run in chunks sized to a per-device
memory budget (:func:`cbfkit_mj.hsr.sharding.chunk_size_for_budget`, from XLA's own memory
analysis of the compiled program). Every trial is reduced on the device to its metrics while it
runs (the scan carry holds :class:`~cbfkit_mj.hsr.closed_loop.TrialMetrics`, never a
trajectory), every chunk is reduced on the device to per-device totals (counts, sums, extrema:
:func:`cbfkit_mj.hsr.totals.total_kind`), and only the minimum distances cross to the host to
pick the trials to keep (the ``keep_worst`` smallest and the first ``keep_sample``, as
:func:`~cbfkit_mj.hsr.montecarlo.run_monte_carlo` does). Their full trajectories are computed at
the end by running those trials again with recording on (same keys, so the same trials, to
float32 rounding: the re-run is another batch size). Host memory is then one chunk's metrics
plus the kept trajectories, whatever the number of trials; ``keep_metrics=True`` (the default)
also keeps the per-trial metrics (~60 bytes a trial, 60 MB for 1M trials).

The ``"mujoco"`` plant (MuJoCo C on the host's threads) streams the same way, without sharding.

Trial numbering and seeds are those of :func:`~cbfkit_mj.hsr.closed_loop.trial_keys`: for the
same ``seed`` and ``trials`` the metrics equal ``run_monte_carlo``'s (to float32 rounding where
the chunk sizes differ).
"""

import time
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh

from cbfkit_mj._validate import one_of, positive_int
from cbfkit_mj.hsr import closed_loop as cl
from cbfkit_mj.hsr import metrics as M
from cbfkit_mj.hsr import totals as T
from cbfkit_mj.hsr.agent_metrics import merge_agent_totals
from cbfkit_mj.hsr.controller import CONTROLLER_KINDS
from cbfkit_mj.hsr.metrics import METRIC_NAMES
from cbfkit_mj.hsr.results import StreamingResult, Trajectories, scenario_agent_totals
from cbfkit_mj.hsr.scenario import Scenario
from cbfkit_mj.hsr.sharding import (
    BACKENDS,
    FUSED_BACKENDS,
    _max_chunk,
    _run_programs,
    _seg_len,
    batch_sharding,
    chunk_size_for_budget,
    local_mesh,
    padded_size,
    sharded_programs,
    simulate_sharded,
)
from cbfkit_mj.hsr.totals import merge_totals, select_kept, total_kind

Array = jax.Array

# Totals of a run (reduced on the devices chunk by chunk; see `total_kind`): "trials"; for every
# per-trial metric `m` of the table cbfkit_mj.hsr.metrics.METRICS, by its kind: bool ->
# "m.count"; int -> "m.sum", "m.max"; float -> "m.min" (of all), "m.max", "m.sum" and
# "m.finite" (max, sum and count of its finite values: time_to_goal is inf where the goal was
# never reached); and the cross-metric totals of cbfkit_mj.hsr.metrics.DERIVED.
SPECIAL_TOTALS = tuple(d.name for d in M.DERIVED)

# --- streaming ---------------------------------------------------------------------------------


def _device_totals(tot: dict[str, Array]) -> dict[str, Any]:
    """Per-device ``(D,)`` totals -> Python numbers (int64 / float64 sums on the host)."""
    out: dict[str, Any] = {}
    for k, v in tot.items():
        v = np.asarray(v)
        integer = v.dtype.kind in "iub"
        kind = total_kind(k)
        if kind == "sum":
            out[k] = int(v.sum(dtype=np.int64)) if integer else float(v.sum(dtype=np.float64))
        else:
            r = v.min() if kind == "min" else v.max()
            out[k] = int(r) if integer else float(r)
    return out


def _peak_device_bytes(mesh: Mesh | None) -> int | None:
    devs = list(mesh.devices.flat) if mesh is not None else []
    peaks = []
    for d in devs:
        stats = d.memory_stats() if hasattr(d, "memory_stats") else None
        if stats and "peak_bytes_in_use" in stats:
            peaks.append(int(stats["peak_bytes_in_use"]))
    return max(peaks) if peaks else None


def run_streaming(
    scenario: Scenario,
    trials: int,
    seed: int = 0,
    backend: str = "unicycle",
    controller: str | None = "cbf",
    chunk_size: int | None = None,
    memory_budget: int | None = None,
    keep_worst: int | None = None,
    keep_sample: int | None = None,
    keep_metrics: bool = True,
    mesh: Mesh | None = None,
    segment_steps: int | None = None,
    first_trial: int = 0,
    nthread: int | None = None,
    progress: Callable[[int], None] | None = None,
) -> StreamingResult:
    """Run trials ``first_trial .. first_trial + trials - 1`` of ``seed`` in bounded memory.

    Args:
        scenario: the scenario.
        trials: number of trials (>= 1), any size (1M is fine: memory does not grow with it
            unless ``keep_metrics``).
        seed: integer seed; trial ``i`` uses ``trial_keys(seed, ...)[i]``.
        backend: ``"unicycle"`` / ``"mjx"`` (sharded over ``mesh``) or ``"mujoco"`` (MuJoCo C
            threads, ``nthread``; no sharding).
        controller: one of ``CONTROLLER_KINDS``; ``None``: the scenario's ``controller.kind``.
        chunk_size: trials per chunk (rounded up to a multiple of the device count); default
            from ``memory_budget`` (:func:`chunk_size_for_budget`; the mujoco backend uses the
            scenario's ``montecarlo.chunk_size``).
        memory_budget: bytes a chunk may use on each device (default
            :func:`default_memory_budget`).
        keep_worst, keep_sample: trajectories kept (default the scenario's ``montecarlo``).
        keep_metrics: also return the per-trial metrics (host memory ~60 bytes a trial).
        mesh: devices (default :func:`local_mesh`, all of them).
        segment_steps: steps per compiled segment (default ``closed_loop.segment_length``).
        first_trial: number of the first trial.
        progress: host callback ``progress(env_steps)`` after each chunk.

    Returns a :class:`StreamingResult`.
    """
    trials = positive_int("trials", trials)
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer):
        raise ValueError(f"seed must be an integer, got {seed!r}")
    one_of("backend", backend, BACKENDS)
    if controller is None and isinstance(scenario, Scenario):
        controller = scenario.controller.kind
    one_of("controller", controller, CONTROLLER_KINDS)
    if not isinstance(scenario, Scenario):
        raise ValueError(f"scenario must be a Scenario, got {type(scenario).__name__}")
    if (
        isinstance(first_trial, bool)
        or not isinstance(first_trial, int | np.integer)
        or first_trial < 0
    ):
        raise ValueError(f"first_trial must be an integer >= 0, got {first_trial!r}")
    if first_trial + trials >= 2**32:
        raise ValueError(
            f"trials must keep trial numbers below 2**32 - 1, got first_trial "
            f"{first_trial} + trials {trials}"
        )
    mc = scenario.montecarlo
    worst_k = int(mc.keep_worst if keep_worst is None else keep_worst)
    sample_k = int(mc.keep_sample if keep_sample is None else keep_sample)
    if worst_k < 0 or sample_k < 0:
        raise ValueError(
            f"keep_worst and keep_sample must be >= 0, got {keep_worst!r}, {keep_sample!r}"
        )
    if chunk_size is not None:
        positive_int("chunk_size", chunk_size)
    if memory_budget is not None:
        positive_int("memory_budget", memory_budget)
    first = int(first_trial)
    n_steps = scenario.simulation.num_steps
    fused = backend in FUSED_BACKENDS
    t_start = time.perf_counter()  # wall_s includes sizing the chunk (it may compile)
    if fused:
        mesh = local_mesh() if mesh is None else mesh
        seg = _seg_len(scenario, segment_steps)
        if chunk_size is None:
            chunk = chunk_size_for_budget(
                scenario,
                backend,
                controller,
                memory_budget,
                mesh,
                segment_steps=seg,
                max_chunk=trials,
            )
        else:
            chunk = min(padded_size(int(chunk_size), mesh.size), _max_chunk(scenario, mesh.size))
        chunk = min(chunk, padded_size(trials, mesh.size))
        n_dev = mesh.size
    else:
        if mesh is not None or segment_steps is not None:
            raise ValueError(
                "mesh and segment_steps apply to the unicycle and mjx backends "
                f"only, got backend {backend!r}"
            )
        chunk = min(int(chunk_size if chunk_size is not None else mc.chunk_size), trials)
        n_dev = 1
    base_key = jax.random.key(int(seed))

    totals: dict[str, Any] | None = None
    agent_tot: dict[str, Any] | None = None
    parts: dict[str, list[np.ndarray]] = {k: [] for k in METRIC_NAMES}
    kept_md = np.zeros(0, np.float32)
    kept_idx = np.zeros(0, np.int64)
    walls: list[float] = []
    want_md = worst_k > 0
    end = first + trials
    for lo in range(first, end, chunk):
        n_real = min(chunk, end - lo)
        t0 = time.perf_counter()
        index = np.arange(lo, lo + chunk, dtype=np.int64)
        if fused:
            progs = sharded_programs(scenario, backend, controller, False, seg, mesh)
            # trial numbers (the padding past `end` is computed and masked out)
            idx = jax.device_put(
                np.minimum(index, 2**32 - 1).astype(np.uint32), batch_sharding(mesh)
            )
            metrics, agents, _ = _run_programs(progs, progs.keys(base_key, idx), n_steps, False)
            tot = _device_totals(progs.totals(metrics, idx, jnp.asarray(end, jnp.uint32)))
            host = {}
            if keep_metrics:
                host = {k: np.asarray(getattr(metrics, k))[:n_real] for k in METRIC_NAMES}
            elif want_md:
                host = {"min_distance": np.asarray(metrics.min_distance)[:n_real]}
        else:
            keys = cl.trial_keys(int(seed), n_real, first=lo)
            if n_real < chunk:
                keys = jnp.concatenate([keys, jnp.repeat(keys[:1], chunk - n_real, axis=0)])
            roll = cl.simulate(scenario, keys, "mujoco", controller, record=False, nthread=nthread)
            host = {k: np.asarray(getattr(roll.metrics, k))[:n_real] for k in METRIC_NAMES}
            tot = T.host_totals(host)
            agents = roll.agents
        totals = merge_totals(totals, tot)
        chunk_agents = {k: np.asarray(v)[:n_real] for k, v in agents._asdict().items()}
        agent_tot = merge_agent_totals(agent_tot, scenario_agent_totals(scenario, chunk_agents))
        if keep_metrics:
            for k in METRIC_NAMES:
                parts[k].append(host[k])
        if want_md or sample_k:
            md = host["min_distance"] if want_md else np.zeros(n_real, np.float32)
            cand_md = np.concatenate([kept_md, md])
            cand_idx = np.concatenate([kept_idx, index[:n_real]])
            pick = select_kept(cand_md, cand_idx, worst_k, sample_k, first)
            kept_md, kept_idx = cand_md[pick], cand_idx[pick]
        walls.append(time.perf_counter() - t0)
        if progress is not None:
            progress(n_real * n_steps)
    sim_wall = time.perf_counter() - t_start

    t0 = time.perf_counter()
    traj = _kept_trajectories(
        scenario,
        backend,
        controller,
        int(seed),
        kept_idx,
        mesh,
        segment_steps if fused else None,
        nthread,
    )
    traj_wall = time.perf_counter() - t0
    wall = time.perf_counter() - t_start
    assert totals is not None
    metrics_out = None
    if keep_metrics:
        metrics_out = {k: np.concatenate(parts[k]) for k in METRIC_NAMES}
    return StreamingResult(
        scenario=scenario,
        backend=backend,
        controller=controller,
        seed=int(seed),
        trials=trials,
        first_trial=first,
        totals=totals,
        metrics=metrics_out,
        trajectories=traj,
        chunk_size=int(chunk),
        n_devices=n_dev,
        wall_s=wall,
        env_steps_per_s=trials * n_steps / sim_wall,
        chunk_wall_s=walls,
        trajectory_wall_s=traj_wall,
        peak_device_bytes=_peak_device_bytes(mesh if fused else None),
        agent_totals=agent_tot,
    )


def _kept_trajectories(
    scenario: Scenario,
    backend: str,
    controller: str,
    seed: int,
    index: np.ndarray,
    mesh: Mesh | None,
    segment_steps: int | None,
    nthread: int | None,
) -> Trajectories:
    """Run the kept trials again with recording on and package them as ``Trajectories``."""
    n_steps = scenario.simulation.num_steps
    t = np.arange(n_steps) * scenario.simulation.dt
    if index.size == 0:
        return _empty_trajectories(scenario, t)
    base = jax.random.key(int(seed))
    keys = jax.vmap(lambda i: jax.random.fold_in(base, i))(jnp.asarray(index, jnp.uint32))
    if backend in FUSED_BACKENDS:
        roll = simulate_sharded(
            scenario, keys, backend, controller, record=True, mesh=mesh, segment_steps=segment_steps
        )
    else:
        roll = cl.simulate(scenario, keys, backend, controller, record=True, nthread=nthread)
    return Trajectories.from_record(t, roll.record, index, scenario)


def _empty_trajectories(scenario: Scenario, t: np.ndarray) -> Trajectories:
    return Trajectories.empty(scenario, t)


__all__ = [
    "SPECIAL_TOTALS",
    "run_streaming",
]
