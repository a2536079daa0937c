"""Trials sharded over every local device, and the memory a compiled chunk needs.

Over the fused closed loop of :mod:`cbfkit_mj.hsr.closed_loop` (``"unicycle"`` and ``"mjx"``
plants); :mod:`cbfkit_mj.hsr.streaming` runs these programs chunk by chunk.

**Sharding** (:func:`simulate_sharded`, :func:`sharded_programs`): the batch of trials is split
over a 1-D :class:`jax.sharding.Mesh` of ``jax.devices()`` (axis ``"trials"``) with
:class:`~jax.sharding.NamedSharding`. One compiled program per batch size runs the whole batch:
a :func:`jax.shard_map` of the vmapped per-trial program, so every device runs it on its own
slice and no device ever waits for another (no communication at all; with XLA's automatic
partitioning instead, MJX's solver loop would all-reduce its exit test over the devices at
every iteration). The batch is padded to a multiple of the device count (the padding trials
are computed and dropped). Trial ``i`` is a pure function of its key, so the sharded result
*is* the single-device result of the same per-device batch: bit for bit on the unicycle plant
(tests check it on 4 forced host devices); on MJX over forced *CPU* devices to ~3e-8 (XLA's
CPU matrix kernels split their work by the threads a device gets). Against one device running
the whole batch at once the results agree to float32 rounding (~1e-7 m on the unicycle plant:
XLA vectorises a program differently for different batch sizes), and up to MJX's float32
batch effects (~1e-5 m, measured between batch sizes) on MJX.
**Memory** (:func:`chunk_size_for_budget`): how many trials a chunk may hold on each device,
from XLA's own memory analysis of the compiled program (:func:`program_bytes`).
"""

from __future__ import annotations

import functools
import os
import threading
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from cbfkit_mj._validate import one_of, positive_int
from cbfkit_mj.hsr import closed_loop as cl
from cbfkit_mj.hsr import totals as T
from cbfkit_mj.hsr.controller import CONTROLLER_KINDS
from cbfkit_mj.hsr.physics import FUSED_PLANTS
from cbfkit_mj.hsr.scenario import Scenario

Array = jax.Array

AXIS = "trials"
FUSED_BACKENDS = FUSED_PLANTS
BACKENDS = cl.BACKENDS
_INT32_MAX = 2**31 - 1


# --- devices and meshes ------------------------------------------------------------------------


def local_mesh(devices: Sequence[Any] | None = None) -> Mesh:
    """A 1-D mesh (axis ``"trials"``) over ``devices`` (default: every device of
    ``jax.devices()``, i.e. all local GPUs, or the host devices forced by
    ``XLA_FLAGS=--xla_force_host_platform_device_count=N``)."""
    devs = list(jax.devices() if devices is None else devices)
    if not devs:
        raise ValueError("devices must name at least one device, got []")
    return Mesh(np.asarray(devs, dtype=object), (AXIS,))


def padded_size(n: int, n_devices: int) -> int:
    """``n`` rounded up to a multiple of ``n_devices`` (both >= 1)."""
    n = positive_int("n", n)
    d = positive_int("n_devices", n_devices)
    return -(-n // d) * d


def batch_sharding(mesh: Mesh) -> NamedSharding:
    """Leading (trial) axis split over the mesh; every other axis whole."""
    return NamedSharding(mesh, P(AXIS))


def replicated(mesh: Mesh) -> NamedSharding:
    """Every device holds the whole array."""
    return NamedSharding(mesh, P())


# --- compiled programs -------------------------------------------------------------------------


class ShardedPrograms(NamedTuple):
    """Compiled (lazily, once per batch size) programs of one scenario / plant / controller.

    ``keys(base_key, index (B,) uint32) -> keys (B,)``: ``fold_in(base_key, index)``, as
    :func:`~cbfkit_mj.hsr.closed_loop.trial_keys`. ``start(keys (B,)) -> (inits, carry)`` and
    ``segment(inits, carry, k0) -> (carry, record | None)`` (``seg_len`` steps from step ``k0``;
    the carry is donated). ``totals(metrics, index (B,), end) -> {name: (D,)}``: per-device
    totals of the trials with ``index < end`` (the others are padding). All batch arguments and
    results are sharded on their leading axis over ``mesh``; every program is a
    :func:`jax.shard_map` of the per-device program, so no device waits for another.
    """

    keys: Callable[[Array, Array], Array]
    start: Callable[[Array], tuple[Any, Any]]
    segment: Callable[[Any, Any, Array], tuple[Any, Any]]
    totals: Callable[[Any, Array, Array], dict[str, Array]]
    mesh: Mesh
    seg_len: int


def _local_totals(m: cl.TrialMetrics, index: Array, end: Array) -> dict[str, Array]:
    """Totals (each ``(1,)``, :func:`cbfkit_mj.hsr.totals.trial_totals`) of one device's
    trials with ``index < end``."""
    return T.trial_totals(m._asdict(), index < end, jnp, keepdims=True)


_PROGRAMS_LOCK = threading.Lock()


def sharded_programs(
    scenario: Scenario, backend: str, kind: str, record: bool, seg_len: int, mesh: Mesh
) -> ShardedPrograms:
    """The :class:`ShardedPrograms` of ``scenario`` on a fused ``backend`` over ``mesh``
    (cached; thread-safe, so programs compiled ahead of time in several threads, e.g. by
    :func:`program_bytes`, are the ones later calls find). See :func:`_sharded_programs`."""
    with _PROGRAMS_LOCK:
        return _sharded_programs(scenario, backend, kind, bool(record), int(seg_len), mesh)


@functools.lru_cache(maxsize=32)
def _sharded_programs(
    scenario: Scenario, backend: str, kind: str, record: bool, seg_len: int, mesh: Mesh
) -> ShardedPrograms:
    """The :class:`ShardedPrograms` of ``scenario`` on a fused ``backend`` (cached).

    The per-trial programs of :mod:`cbfkit_mj.hsr.closed_loop` (its vmapped ``start`` and
    ``segment``) wrapped in :func:`jax.shard_map` over ``mesh``: each device runs the vmapped
    program on its own slice of the batch, as one device would on a batch of that size. This
    matters for MJX, whose constraint solver loops until every trial of *its* batch has
    converged: partitioned by XLA alone, that loop's exit test would be an all-reduce over every
    device at every solver iteration (a sync per physics step, and results that depend on the
    other devices' trials).
    """
    one_of("backend", backend, FUSED_BACKENDS)
    one_of("kind", kind, CONTROLLER_KINDS)
    start_v, segment_v = cl._fused_programs(scenario, backend, kind, bool(record), int(seg_len))
    batch, rep = P(AXIS), P()

    def keys(base: Array, index: Array) -> Array:
        return jax.vmap(lambda i: jax.random.fold_in(base, i))(index)

    def per_device(f: Callable, in_specs: Any, out_specs: Any = batch) -> Callable:
        return jax.shard_map(f, mesh=mesh, in_specs=in_specs, out_specs=out_specs, check_vma=False)

    # explicit shardings: a program compiled ahead of time from shape structs (program_bytes)
    # is then the very one the calls find
    sb, sr = NamedSharding(mesh, batch), NamedSharding(mesh, rep)
    return ShardedPrograms(
        keys=jax.jit(per_device(keys, (rep, batch)), in_shardings=(sr, sb), out_shardings=sb),
        start=jax.jit(per_device(start_v, batch), in_shardings=sb, out_shardings=sb),
        segment=jax.jit(
            per_device(segment_v, (batch, batch, rep)),
            in_shardings=(sb, sb, sr),
            out_shardings=sb,
            donate_argnums=(1,),
        ),
        totals=jax.jit(
            per_device(_local_totals, (batch, batch, rep)),
            in_shardings=(sb, sb, sr),
            out_shardings=sb,
        ),
        mesh=mesh,
        seg_len=int(seg_len),
    )


def _seg_len(scenario: Scenario, segment_steps: int | None) -> int:
    n_steps = scenario.simulation.num_steps
    seg = cl.segment_length(n_steps) if segment_steps is None else int(segment_steps)
    if seg < 1 or n_steps % seg:
        raise ValueError(
            f"segment_steps must divide the {n_steps} steps of a trial, got {segment_steps!r}"
        )
    return seg


def _run_programs(
    progs: ShardedPrograms, keys: Array, n_steps: int, record: bool
) -> tuple[cl.TrialMetrics, Any, list[Any]]:
    """Run every segment on sharded ``keys``; returns the device metrics, the device
    :class:`~cbfkit_mj.hsr.agent_metrics.AgentMetrics` and the host records."""
    inits, carry = progs.start(keys)
    recs = []
    for k0 in range(0, n_steps, progs.seg_len):
        carry, rec = progs.segment(inits, carry, jnp.asarray(k0, jnp.int32))
        if record:
            recs.append(jax.tree.map(np.asarray, rec))
    return carry[1][2], carry[1][4], recs


def simulate_sharded(
    scenario: Scenario,
    keys: Array,
    backend: str = "unicycle",
    kind: str = "cbf",
    record: bool = True,
    mesh: Mesh | None = None,
    segment_steps: int | None = None,
) -> cl.Rollout:
    """:func:`cbfkit_mj.hsr.closed_loop.simulate` with the batch sharded over ``mesh``.

    Args:
        scenario, backend (``"unicycle"`` or ``"mjx"``), kind, record, segment_steps: as for
            ``closed_loop.simulate``.
        keys: ``(B,)`` trial keys; padded (with copies of ``keys[0]``) to a multiple of the
            device count, the padding dropped from the result.
        mesh: default :func:`local_mesh` (all devices).

    Returns a :class:`~cbfkit_mj.hsr.closed_loop.Rollout` of NumPy arrays, ``(B, ...)``.
    """
    one_of("backend", backend, FUSED_BACKENDS)
    one_of("kind", kind, CONTROLLER_KINDS)
    seg = _seg_len(scenario, segment_steps)
    mesh = local_mesh() if mesh is None else mesh
    keys = jnp.asarray(keys) if not isinstance(keys, jax.Array) else keys
    if keys.ndim != 1 or keys.shape[0] < 1:
        raise ValueError(
            f"keys must be a (B,) array of trial keys with B >= 1, got shape {tuple(keys.shape)}"
        )
    b = int(keys.shape[0])
    b_pad = padded_size(b, mesh.size)
    if b_pad > b:
        keys = jnp.concatenate([keys, jnp.repeat(keys[:1], b_pad - b, axis=0)])
    progs = sharded_programs(scenario, backend, kind, bool(record), seg, mesh)
    keys = jax.device_put(keys, batch_sharding(mesh))
    n_steps = scenario.simulation.num_steps
    metrics, agents, recs = _run_programs(progs, keys, n_steps, record)
    metrics = jax.tree.map(lambda a: np.asarray(a)[:b], metrics)
    agents = jax.tree.map(lambda a: np.asarray(a)[:b], agents)
    rec = None
    if record:
        rec = jax.tree.map(lambda *xs: np.concatenate(xs, axis=1)[:b], *recs)
    return cl.Rollout(metrics, rec, np.arange(n_steps) * scenario.simulation.dt, agents)


# --- memory budget -----------------------------------------------------------------------------


def default_memory_budget(mesh: Mesh | None = None) -> int:
    """Bytes a chunk may use **on each device** of ``mesh``: half the free memory of the
    smallest device where JAX reports it (GPUs: ``bytes_limit - bytes_in_use``), else a quarter
    of the host's available memory shared by the mesh's devices (forced host devices share the
    host RAM), capped at 8 GiB a device."""
    mesh = local_mesh() if mesh is None else mesh
    per_dev = []
    for d in mesh.devices.flat:
        stats = d.memory_stats() if hasattr(d, "memory_stats") else None
        if stats and "bytes_limit" in stats:
            per_dev.append(stats["bytes_limit"] - stats.get("bytes_in_use", 0))
    if per_dev:
        return int(max(1, min(per_dev) // 2))
    return int(max(1, min(_host_available_bytes() // 4 // mesh.size, 8 * 2**30)))


def _proc_kib_field(path: str, field: str) -> int | None:
    """``field`` (a ``"<name>: <n> kB"`` line) of a ``/proc`` file in bytes, None if absent."""
    try:
        with open(path) as f:
            for line in f:
                if line.startswith(field + ":"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return None


def _host_available_bytes() -> int:
    avail = _proc_kib_field("/proc/meminfo", "MemAvailable")
    if avail is not None:
        return avail
    return int(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_AVPHYS_PAGES"))


def program_bytes(
    scenario: Scenario,
    backend: str,
    kind: str,
    record: bool,
    seg_len: int,
    mesh: Mesh,
    per_device: int,
) -> int:
    """Bytes one device needs to run a segment of ``per_device`` trials (the chunk
    ``per_device * mesh.size``), from XLA's memory analysis of the compiled sharded segment
    program: arguments (the trials' initial conditions and carry) + outputs + temporaries -
    aliased (donated) buffers. Compiles the program for that chunk size if it is not compiled
    yet: the same program a run at that chunk size uses, so the run does not compile again."""
    progs = sharded_programs(scenario, backend, kind, record, seg_len, mesh)
    b = int(per_device) * mesh.size
    key_shape = jax.ShapeDtypeStruct((b,), jax.random.key(0).dtype, sharding=batch_sharding(mesh))
    inits, carry = jax.eval_shape(progs.start, key_shape)
    k0 = jax.ShapeDtypeStruct((), jnp.int32)
    mem = progs.segment.lower(inits, carry, k0).compile().memory_analysis()
    if mem is None:  # a backend without memory analysis: count the live state only, x4
        live = sum(
            int(np.prod(x.shape)) * x.dtype.itemsize for x in jax.tree.leaves((inits, carry))
        )
        return int(4 * live // mesh.size)
    return int(
        mem.argument_size_in_bytes
        + mem.output_size_in_bytes
        + mem.temp_size_in_bytes
        - mem.alias_size_in_bytes
    )


@functools.lru_cache(maxsize=32)
def trial_bytes(
    scenario: Scenario,
    backend: str,
    kind: str,
    record: bool,
    seg_len: int,
    mesh: Mesh,
    probe_per_device: int = 1024,
) -> int:
    """Device bytes one trial needs while a chunk runs, on its device: :func:`program_bytes` of
    a probe chunk of ``probe_per_device`` trials a device, divided by ``probe_per_device`` and
    rounded up (the probe's fixed overheads are charged to its trials, so for chunks of at least
    the probe's size this over-estimates: device memory is affine in the batch size). Cached."""
    p = positive_int("probe_per_device", probe_per_device)
    used = program_bytes(scenario, backend, kind, record, seg_len, mesh, p)
    return max(1, -(-used // p))


def chunk_size_for_budget(
    scenario: Scenario,
    backend: str = "unicycle",
    kind: str = "cbf",
    memory_budget: int | None = None,
    mesh: Mesh | None = None,
    record: bool = False,
    segment_steps: int | None = None,
    max_chunk: int | None = None,
    probe_per_device: int | None = None,
) -> int:
    """Trials per chunk so that every device stays within ``memory_budget`` bytes (default
    :func:`default_memory_budget`): ``mesh.size * (budget // trial_bytes)``, at least one trial
    a device, at most ``max_chunk`` (rounded up to a multiple of the device count) and at most
    what keeps the per-device int32 sums of per-step counts exact.

    The probe (:func:`trial_bytes`) compiles the segment for ``probe_per_device`` trials a
    device, by default ``ceil(max_chunk / mesh.size)`` capped at 1024: when the budget admits
    ``max_chunk`` trials (the usual case for a sweep cell), the probe is the very program the run
    uses. The result is non-decreasing in ``memory_budget``, and the chunk's program fits the
    budget whenever the chunk is at least the probe's size (memory is affine in the batch size).
    """
    one_of("backend", backend, FUSED_BACKENDS)
    mesh = local_mesh() if mesh is None else mesh
    budget = (
        default_memory_budget(mesh)
        if memory_budget is None
        else positive_int("memory_budget", memory_budget)
    )
    seg = _seg_len(scenario, segment_steps)
    d = mesh.size
    if max_chunk is not None:
        positive_int("max_chunk", max_chunk)
    if probe_per_device is None:
        probe_per_device = 1024 if max_chunk is None else min(1024, -(-int(max_chunk) // d))
    per_trial = trial_bytes(
        scenario,
        backend,
        kind,
        bool(record),
        seg,
        mesh,
        positive_int("probe_per_device", probe_per_device),
    )
    chunk = d * max(1, budget // per_trial)
    chunk = min(chunk, _max_chunk(scenario, d))
    if max_chunk is not None:
        chunk = min(chunk, padded_size(int(max_chunk), d))
    return int(chunk)


def _max_chunk(scenario: Scenario, n_dev: int) -> int:
    """Largest chunk whose per-device sums of per-step counts fit int32."""
    per_dev = _INT32_MAX // max(1, scenario.simulation.num_steps)
    return max(1, per_dev) * n_dev


def host_peak_rss_bytes() -> int:
    """Peak resident set size of this process [bytes]: ``VmHWM`` of ``/proc/self/status`` on
    Linux (the high-water mark of this process image; ``getrusage``'s ``ru_maxrss`` is not used
    there because Linux carries it over from the parent across ``fork`` + ``exec``), else
    ``ru_maxrss``."""
    hwm = _proc_kib_field("/proc/self/status", "VmHWM")
    if hwm is not None:
        return hwm
    import resource
    import sys

    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return int(peak if sys.platform == "darwin" else peak * 1024)


__all__ = [
    "AXIS",
    "BACKENDS",
    "FUSED_BACKENDS",
    "ShardedPrograms",
    "batch_sharding",
    "chunk_size_for_budget",
    "default_memory_budget",
    "host_peak_rss_bytes",
    "local_mesh",
    "padded_size",
    "program_bytes",
    "replicated",
    "sharded_programs",
    "simulate_sharded",
    "trial_bytes",
]
