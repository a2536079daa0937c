"""Monte Carlo at scale (issue 8): throughput against batch size, a bounded-memory streaming run
(up to 1M trials), a multiprocessing baseline and sweep throughput, all on the HSR scenario.

Work: the HSR corridor scenario (the shipped ``hsr_corridor``) with the CBF-QP controller,
its trials cut to ``--steps`` control steps (``dt = 0.01`` s) unless said otherwise. One *env
step* is one control step of one trial (sensor, Kalman filter, CBF-QP, plant, metrics).

1. ``throughput``: :func:`cbfkit_mj.hsr.sharding.simulate_sharded` (every local device) on the
   ``unicycle`` plant (the paper's dynamic unicycle, the "unicycle abstraction") and on ``mjx``,
   for each batch size: the first call (compile + run) and a second, timed call.
2. ``streaming``: :func:`cbfkit_mj.hsr.streaming.run_streaming` of the unicycle scenario,
   each size in a
   fresh process so that its peak resident set size (``getrusage`` ``ru_maxrss``: host RAM, the
   device on CPU) is its own; chunks sized to ``--stream-budget-mb`` per device; per-trial
   metrics reduced on the device (``keep_metrics=False``), 8 worst + 8 sample trajectories kept.
   Sizes 2k and 20k by default; ``--million`` runs 20k and 1M (minutes to hours on 2 cores:
   check the 20k figures first).
3. ``pool``: the same trials, one trial per task on a ``multiprocessing`` pool of spawned
   processes (fork deadlocks with JAX's threads), each with its own compiled single-trial
   program: CBFkit's way of running a Monte Carlo. Checked against the batched run.
4. ``sweep``: :func:`cbfkit_mj.hsr.sweep.run_sweep` over a 2 x 2 grid (alpha x human speed), locally
   and on a private Ray instance on 127.0.0.1; cells compile separately (their scenarios differ).

Writes ``benchmarks/results/scale.json`` (or ``--out``) and ``<out stem>_throughput.png``.

Run: ``python benchmarks/bench_scale.py`` (CPU, ~15-30 min on 2 busy cores), ``--quick`` for a
smoke run, ``--gpu --out benchmarks/results/scale_gpu.json`` on a GPU (larger batches, both
plants on the accelerator).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results"
OUT = RESULTS / "scale.json"
SEED = 0


def _scenario(steps: int | None, path: str | None = None):
    from cbfkit_mj._paths import DEFAULT_SCENARIO
    from cbfkit_mj.hsr.scenario import load_scenario, replace

    s = load_scenario(path or DEFAULT_SCENARIO)
    if steps is None:
        return s
    return replace(s, simulation={"duration": steps * s.simulation.dt})


def _machine() -> dict:
    import jax

    out = {
        "platform": platform.platform(),
        "python": platform.python_version(),
        "cpu_count": os.cpu_count(),
        "jax": jax.__version__,
        "devices": [str(d) for d in jax.devices()],
        "device_kind": jax.devices()[0].device_kind,
        "loadavg_start": list(os.getloadavg()),
    }
    try:
        import mujoco

        out["mujoco"] = mujoco.__version__
    except ImportError:  # pragma: no cover
        pass
    return out


# --- 1. throughput against batch size ------------------------------------------------------------


def throughput(backend: str, batches: list[int], steps: int) -> list[dict]:
    import jax

    from cbfkit_mj.hsr import sharding
    from cbfkit_mj.hsr.closed_loop import trial_keys

    s = _scenario(steps)
    mesh = sharding.local_mesh()
    rows = []
    for b in batches:
        keys = trial_keys(SEED, b)
        t = time.perf_counter()
        sharding.simulate_sharded(s, keys, backend, "cbf", record=False, mesh=mesh)
        first = time.perf_counter() - t
        runs: list[float] = []
        while len(runs) < 3 or (sum(runs) < 1.0 and len(runs) < 20):  # median of >= 3 runs
            t = time.perf_counter()
            roll = sharding.simulate_sharded(s, keys, backend, "cbf", record=False, mesh=mesh)
            jax.block_until_ready(roll.metrics.min_distance)
            runs.append(time.perf_counter() - t)
        run = float(np.median(runs))
        row = {
            "backend": backend,
            "batch": b,
            "steps": steps,
            "devices": mesh.size,
            "first_call_s": first,
            "compile_s": max(0.0, first - run),
            "run_s": run,
            "runs": len(runs),
            "env_steps_per_s": b * steps / run,
            "trials_per_s": b / run,
            "collision_rate": float(np.mean(roll.metrics.collision)),
            "loadavg": os.getloadavg()[0],
        }
        rows.append(row)
        print(
            f"[throughput] {backend:8s} batch {b:7d}: compile {row['compile_s']:6.1f} s, "
            f"run {run:7.2f} s, {row['env_steps_per_s']:12.0f} env-steps/s",
            flush=True,
        )
    return rows


def saturation(rows: list[dict], frac: float = 0.9) -> dict:
    """The smallest batch reaching ``frac`` of the best throughput of a backend."""
    best = max(r["env_steps_per_s"] for r in rows)
    sat = min(r["batch"] for r in rows if r["env_steps_per_s"] >= frac * best)
    return {
        "best_env_steps_per_s": best,
        "best_batch": max(rows, key=lambda r: r["env_steps_per_s"])["batch"],
        f"saturates_at_batch_{int(frac * 100)}pct": sat,
    }


# --- 2. streaming in a fresh process -------------------------------------------------------------


def _stream_worker(trials: int, steps: int, budget_mb: float, keep_metrics: bool) -> dict:
    """Runs in its own process: one streaming run, its peak RSS."""
    import jax

    from cbfkit_mj.hsr import sharding, streaming

    s = _scenario(steps)
    rss_import = sharding.host_peak_rss_bytes()
    samples: list[int] = []
    import threading

    import psutil

    proc = psutil.Process()
    stop = threading.Event()

    def sample() -> None:  # current RSS every 0.5 s, to show it flat over the run
        while not stop.wait(0.5):
            samples.append(proc.memory_info().rss)

    th = threading.Thread(target=sample, daemon=True)
    th.start()
    done = [0, time.perf_counter()]

    def progress(env_steps: int) -> None:  # a line on stderr every ~30 s
        done[0] += env_steps
        if time.perf_counter() - done[1] > 30:
            done[1] = time.perf_counter()
            print(
                f"  {done[0] // steps} / {trials} trials, RSS "
                f"{proc.memory_info().rss / 2**20:.0f} MiB",
                file=sys.stderr,
                flush=True,
            )

    res = streaming.run_streaming(
        s,
        trials,
        seed=SEED,
        backend="unicycle",
        controller="cbf",
        memory_budget=int(budget_mb * 2**20),
        keep_metrics=keep_metrics,
        keep_worst=8,
        keep_sample=8,
        progress=progress,
    )
    stop.set()
    th.join()
    summ = res.summary()
    n_chunks = len(res.chunk_wall_s)
    steady = res.chunk_wall_s[1:-1] if n_chunks > 2 else res.chunk_wall_s[1:]
    return {
        "trials": trials,
        "steps": steps,
        "devices": len(jax.devices()),
        "memory_budget_mb_per_device": budget_mb,
        "keep_metrics": keep_metrics,
        "chunk_size": res.chunk_size,
        "chunks": n_chunks,
        "wall_s": res.wall_s,
        "first_chunk_s": res.chunk_wall_s[0],
        "trajectory_wall_s": res.trajectory_wall_s,
        "env_steps_per_s": res.env_steps_per_s,
        "trials_per_s": trials / (res.wall_s - res.trajectory_wall_s),
        "steady_env_steps_per_s": (
            res.chunk_size * steps * len(steady) / sum(steady) if steady else None
        ),
        "peak_rss_bytes": sharding.host_peak_rss_bytes(),
        "rss_after_import_bytes": rss_import,
        "rss_samples_min_max_bytes": [min(samples), max(samples)] if samples else None,
        "rss_last_bytes": proc.memory_info().rss,
        "kept_trajectories": len(res.trajectories),
        "collision_rate": summ["collision_rate"],
        "goal_reached_rate": summ["goal_reached_rate"],
        "min_distance": summ["min_distance"],
        "qp_infeasible_trials": summ["qp_infeasible_trials"],
        "loadavg_end": os.getloadavg()[0],
    }


def streaming(sizes: list[int], steps: int, budget_mb: float, keep_metrics: bool) -> list[dict]:
    rows = []
    for n in sizes:
        cmd = [
            sys.executable,
            __file__,
            "--_stream-worker",
            str(n),
            str(steps),
            str(budget_mb),
            "1" if keep_metrics else "0",
        ]
        t = time.perf_counter()
        proc = subprocess.run(
            cmd,
            stdout=subprocess.PIPE,
            stderr=None,
            text=True,
            env={**os.environ, "JAX_PLATFORMS": "cpu"},
        )
        if proc.returncode != 0:
            raise RuntimeError(f"streaming worker failed (exit {proc.returncode})")
        row = json.loads(proc.stdout.strip().splitlines()[-1])
        row["process_wall_s"] = time.perf_counter() - t
        rows.append(row)
        print(
            f"[streaming] {n:8d} trials x {steps} steps: chunk {row['chunk_size']}, "
            f"{row['chunks']} chunks, {row['wall_s']:.1f} s, "
            f"{row['env_steps_per_s']:.0f} env-steps/s, peak RSS "
            f"{row['peak_rss_bytes'] / 2**20:.0f} MiB",
            flush=True,
        )
    return rows


# --- 3. multiprocessing baseline -----------------------------------------------------------------

_W: dict = {}


def _pool_init(steps: int) -> None:
    os.environ["JAX_PLATFORMS"] = "cpu"
    from cbfkit_mj.hsr import closed_loop as cl

    _W["cl"] = cl
    _W["s"] = _scenario(steps)
    cl.simulate(_W["s"], cl.trial_keys(SEED, 1), "unicycle", "cbf", record=False)  # compile


def _pool_run(i: int) -> tuple[int, float, bool]:
    cl = _W["cl"]
    roll = cl.simulate(_W["s"], cl.trial_keys(SEED, 1, first=i), "unicycle", "cbf", record=False)
    return i, float(roll.metrics.min_distance[0]), bool(roll.metrics.collision[0])


def pool_baseline(trials: int, steps: int, processes: int) -> dict:
    from cbfkit_mj.hsr import sharding
    from cbfkit_mj.hsr.closed_loop import trial_keys

    ctx = mp.get_context("spawn")
    t0 = time.perf_counter()
    with ctx.Pool(processes, initializer=_pool_init, initargs=(steps,)) as pool:
        pool.map(_pool_run, range(processes))  # every worker has compiled
        startup = time.perf_counter() - t0
        t = time.perf_counter()
        out = pool.map(_pool_run, range(trials), chunksize=max(1, trials // (4 * processes)))
        run = time.perf_counter() - t
    s = _scenario(steps)
    keys = trial_keys(SEED, trials)
    sharding.simulate_sharded(s, keys, "unicycle", "cbf", record=False)  # compile
    t = time.perf_counter()
    roll = sharding.simulate_sharded(s, keys, "unicycle", "cbf", record=False)
    batched = time.perf_counter() - t
    md = np.array([o[1] for o in sorted(out)])
    coll = np.array([o[2] for o in sorted(out)])
    row = {
        "trials": trials,
        "steps": steps,
        "processes": processes,
        "startup_and_compile_s": startup,
        "run_s": run,
        "trials_per_s": trials / run,
        "env_steps_per_s": trials * steps / run,
        "batched_run_s": batched,
        "batched_trials_per_s": trials / batched,
        "speedup_batched_over_pool": run / batched,
        "max_abs_min_distance_diff": float(np.max(np.abs(md - roll.metrics.min_distance))),
        "collisions_equal": bool(np.array_equal(coll, roll.metrics.collision)),
    }
    row["matches_batched"] = row["collisions_equal"] and row["max_abs_min_distance_diff"] < 1e-5
    print(
        f"[pool] {processes} spawned processes, {trials} trials: {row['trials_per_s']:.1f} "
        f"trials/s (startup {startup:.1f} s) vs batched {row['batched_trials_per_s']:.1f} "
        f"trials/s: x{row['speedup_batched_over_pool']:.1f}, matches {row['matches_batched']}",
        flush=True,
    )
    return row


# --- 4. sweep throughput -------------------------------------------------------------------------


def sweep_bench(trials: int, steps: int, use_ray: bool) -> dict:
    from cbfkit_mj.hsr import sweep

    s = _scenario(steps)
    grid = sweep.parse_grid(
        {"controller": {"alpha": [0.5, 2.0]}, "human": {"speed": [[0.3, 0.6], [0.6, 0.9]]}}
    )
    cells = len(grid)
    out: dict = {"trials_per_cell": trials, "cells": cells, "steps": steps, "grid": grid.to_dict()}
    t = time.perf_counter()
    local = sweep.run_sweep(
        s, grid, trials, seed=SEED, backend="unicycle", controller="cbf", return_metrics=True
    )
    wall = time.perf_counter() - t
    out["local"] = {
        "wall_s": wall,
        "trials_per_s": cells * trials / wall,
        "env_steps_per_s": cells * trials * steps / wall,
        "cell_wall_s": [r["wall_s"] for r in local.rows],
        "collision_rate": [r["collision_rate"] for r in local.rows],
        "goal_reached_rate": [r["goal_reached_rate"] for r in local.rows],
    }
    print(
        f"[sweep] local: {cells} cells x {trials} trials in {wall:.1f} s "
        f"({out['local']['trials_per_s']:.0f} trials/s, compilation included)",
        flush=True,
    )
    if use_ray:
        sweep.start_local_ray(num_cpus=os.cpu_count() or 1)
        import ray

        try:
            t = time.perf_counter()
            res = sweep.run_sweep(
                s,
                grid,
                trials,
                seed=SEED,
                backend="unicycle",
                controller="cbf",
                ray_address="local",
                return_metrics=True,
            )
            wall = time.perf_counter() - t
        finally:
            ray.shutdown()
        same = all(
            np.array_equal(a[k], b[k])
            for a, b in zip(res.metrics, local.metrics, strict=True)
            for k in a
        )
        out["ray_local"] = {
            "wall_s": wall,
            "trials_per_s": cells * trials / wall,
            "env_steps_per_s": cells * trials * steps / wall,
            "workers": os.cpu_count(),
            "equals_local": same,
        }
        print(
            f"[sweep] ray (127.0.0.1, {os.cpu_count()} CPUs): {wall:.1f} s "
            f"({out['ray_local']['trials_per_s']:.0f} trials/s), equals local: {same}",
            flush=True,
        )
    return out


# --- plot ----------------------------------------------------------------------------------------


def plot(rows: list[dict], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4), dpi=110)
    for backend in sorted({r["backend"] for r in rows}):
        rs = sorted((r for r in rows if r["backend"] == backend), key=lambda r: r["batch"])
        ax.plot(
            [r["batch"] for r in rs],
            [r["env_steps_per_s"] for r in rs],
            marker="o",
            label=f"{backend} ({rs[0]['devices']} device{'s' if rs[0]['devices'] > 1 else ''})",
        )
    ax.set_xscale("log", base=2)
    ax.set_yscale("log")
    ax.set_xlabel("batch size (trials)")
    ax.set_ylabel("env-steps / s (closed loop, CBF-QP)")
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


# --- main ----------------------------------------------------------------------------------------


def _ints(text: str) -> list[int]:
    return [int(x) for x in text.split(",") if x]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small sizes (smoke run)")
    ap.add_argument(
        "--gpu",
        action="store_true",
        help="GPU sizes: both plants on the default JAX device, batches to 131072",
    )
    ap.add_argument(
        "--million",
        action="store_true",
        help="streaming run of 1M trials (and 20k); takes minutes to hours",
    )
    ap.add_argument("--steps", type=int, default=100, help="control steps per trial")
    ap.add_argument(
        "--stream-steps",
        type=int,
        default=None,
        help="control steps per trial of the streaming runs (default --steps)",
    )
    ap.add_argument("--stream-sizes", type=_ints, default=None, help="e.g. 2000,20000")
    ap.add_argument(
        "--stream-budget-mb",
        type=float,
        default=64.0,
        help="device memory per chunk [MiB] of the streaming runs",
    )
    ap.add_argument("--batches-unicycle", type=_ints, default=None)
    ap.add_argument("--batches-mjx", type=_ints, default=None)
    ap.add_argument("--pool-trials", type=int, default=None)
    ap.add_argument("--sweep-trials", type=int, default=None)
    ap.add_argument("--no-ray", action="store_true", help="skip the Ray sweep")
    ap.add_argument(
        "--skip", default="", help="comma list of parts to skip: throughput,streaming,pool,sweep"
    )
    ap.add_argument("--out", type=Path, default=OUT)
    ap.add_argument(
        "--merge",
        action="store_true",
        help="keep the parts of an existing --out file that this run skips",
    )
    ap.add_argument("--_stream-worker", nargs=4, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)

    if args._stream_worker is not None:
        n, steps, budget, keep = args._stream_worker
        print(json.dumps(_stream_worker(int(n), int(steps), float(budget), keep == "1")))
        return 0
    if not args.gpu:
        os.environ.setdefault("JAX_PLATFORMS", "cpu")
    skip = set(args.skip.split(",")) - {""}
    q = args.quick
    if args.gpu:
        bu = args.batches_unicycle or ([1024, 16384] if q else [1024, 4096, 16384, 65536, 131072])
        bm = args.batches_mjx or ([1024, 16384] if q else [1024, 4096, 16384, 65536, 131072])
    else:
        bu = args.batches_unicycle or ([64, 256] if q else [64, 256, 1024, 4096])
        bm = args.batches_mjx or ([16] if q else [16, 64, 256])
    stream_steps = args.stream_steps or args.steps
    sizes = args.stream_sizes or (
        [1000] if q else [20_000, 1_000_000] if args.million else [2000, 20_000]
    )
    pool_trials = args.pool_trials or (16 if q else 64)
    sweep_trials = args.sweep_trials or (64 if q else 1024)

    result: dict = {
        "benchmark": "scale",
        "command": " ".join([Path(sys.argv[0]).name, *sys.argv[1:]]),
        "work": (
            "HSR corridor scenario, CBF-QP controller (h_ff + corridor + speed rows, exact "
            f"QP), Kalman filter, dt = 0.01 s; trials cut to {args.steps} control steps "
            "unless noted; env step = one control step of one trial"
        ),
        "machine": _machine(),
    }
    if "throughput" not in skip:
        rows = throughput("unicycle", bu, args.steps) + throughput("mjx", bm, args.steps)
        result["throughput"] = rows
        result["saturation"] = {
            b: saturation([r for r in rows if r["backend"] == b]) for b in ("unicycle", "mjx")
        }
        png = args.out.with_name(args.out.stem + "_throughput.png")
        plot(
            rows,
            png,
            f"HSR closed loop, {args.steps} steps/trial, {result['machine']['device_kind']}",
        )
        result["plot"] = png.name
    if "streaming" not in skip and not args.gpu:
        rows = streaming(sizes, stream_steps, args.stream_budget_mb, keep_metrics=False)
        key = "streaming_million" if args.million else "streaming"
        result[key] = rows
        if len(rows) >= 2:
            a, b = rows[0], rows[-1]
            result[f"{key}_peak_rss_ratio"] = {
                "trials_ratio": b["trials"] / a["trials"],
                "peak_rss_ratio": b["peak_rss_bytes"] / a["peak_rss_bytes"],
            }
            if args.million:
                full = _scenario(None).simulation.num_steps
                result["streaming_million"][-1]["projected_s_for_full_trials"] = (
                    b["trials"] * full / b["env_steps_per_s"]
                )
                result["streaming_million"][-1]["full_trial_steps"] = full
    if "pool" not in skip and not args.gpu:
        result["pool"] = pool_baseline(pool_trials, args.steps, min(2, os.cpu_count() or 1))
    if "sweep" not in skip:
        result["sweep"] = sweep_bench(sweep_trials, args.steps, not args.no_ray and not args.gpu)
    result["machine"]["loadavg_end"] = list(os.getloadavg())
    result["machine"]["peak_rss_bytes_main"] = (
        resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    )
    if args.merge and args.out.exists():  # this run's parts into the earlier file
        old = json.loads(args.out.read_text())
        parts = [k for k in result if k not in ("benchmark", "command", "work", "machine")]
        old.setdefault("merged_runs", []).append(
            {"command": result["command"], "machine": result["machine"], "parts": parts}
        )
        old.update({k: result[k] for k in parts})
        result = old
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
