"""The sharded HSR Monte Carlo on every GPU of one host (issue 10): throughput against the number
of GPUs, scaling efficiency, and results equal to one GPU for the same seeds.

Work: the HSR corridor scenario (default: the shipped ``hsr_corridor``, 40 s trials, 4000
control steps) on the ``mjx`` plant with the CBF-QP, trials sharded over the first ``k`` GPUs by
:func:`cbfkit_mj.hsr.sharding.simulate_sharded` (one compiled program, the batch axis split over a
``jax.sharding`` mesh; no communication between GPUs).

For each batch size ``b`` per GPU (``--per-gpu``):

1. **Reference, one GPU** (``jax.devices()[:1]``): the ``b * G`` trials of the seed
   (``G`` = all local GPUs) streamed in ``G`` chunks of ``b`` by
   :func:`cbfkit_mj.hsr.streaming.run_streaming`: the same per-device batch as every sharded
   run, so a
   trial meets exactly the same program on one GPU as on ``k``. Its time per chunk is the
   one-GPU throughput at batch ``b``.
2. **k GPUs** for every ``k`` of ``--gpu-counts`` (default 1, 2, 4, ..., G): trials
   ``0 .. b k - 1`` sharded over ``devices[:k]`` (``b`` each), compiled ahead of time
   (``compile_s``; all configurations compile in parallel threads before any run) and run
   once (``run_s``). ``speedup = throughput(k) / throughput(1)`` and
   ``efficiency = speedup / k`` (weak scaling: the work per GPU is fixed).
3. **Equality**: every per-trial metric of each sharded run against the reference's same
   trials: ``bitwise`` (all metrics identical), the largest difference of each float metric,
   the trials whose collision / goal outcome differs, and ``equal`` = flags and counts identical
   and floats within ``--tol`` (MJX is float32; XLA may order a GPU reduction differently
   between runs unless ``--deterministic``).
4. Optionally (``--full-batch-one-gpu``) one GPU running all ``b * G`` trials in one batch: a
   different batch size, equal only to float32 batch effects (~1e-5 m: XLA may
   reorder float32 reductions with the batch size).

NVLink multicast stays off (``NCCL_NVLS_ENABLE=0`` and friends are forced before JAX starts:
the device notes say a program using it can take the host's GPUs out of service).

Usage (on a machine with several GPUs)::

    python benchmarks/bench_multigpu.py --out benchmarks/results/multigpu.json
    python benchmarks/bench_multigpu.py --per-gpu 4096 --duration 10 --out ...   # shorter

Also runs on CPU with forced host devices (a check of the script, not a GPU figure)::

    python benchmarks/bench_multigpu.py --cpu-devices 4 --duration 0.2 --per-gpu 4,8 \\
        --out /tmp/multigpu_cpu.json

The JSON is rewritten after every configuration, so a run stopped by ``--time-limit`` (no new
configuration starts after it) or by a timeout still leaves what was measured.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

# never let NCCL (or anything else) use NVLink multicast on the shared machines
for _k, _v in (
    ("NCCL_NVLS_ENABLE", "0"),
    ("TORCH_SYMM_MEM_DISABLE_MULTICAST", "1"),
    ("NVSHMEM_DISABLE_NVLS", "1"),
):
    os.environ[_k] = _v


def _parse(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default=None, help="scenario TOML (default: the HSR corridor)")
    ap.add_argument(
        "--duration",
        type=float,
        default=None,
        help="trial length [s] (default: the scenario's, 40 s)",
    )
    ap.add_argument("--backend", default="mjx", choices=("mjx", "unicycle"))
    ap.add_argument("--controller", default="cbf", choices=("cbf", "nominal"))
    ap.add_argument(
        "--per-gpu",
        default="1024,4096,16384",
        help="comma list of trials per GPU (default: %(default)s)",
    )
    ap.add_argument(
        "--gpu-counts",
        default=None,
        help="comma list of GPU counts (default: 1, 2, 4, ... and all)",
    )
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--tol",
        type=float,
        default=1e-3,
        help="largest float metric difference counted as equal [m, s, m/s]",
    )
    ap.add_argument(
        "--full-batch-one-gpu",
        action="store_true",
        help="also run all b*G trials in one batch on one GPU",
    )
    ap.add_argument(
        "--deterministic", action="store_true", help="XLA_FLAGS += --xla_gpu_deterministic_ops=true"
    )
    ap.add_argument(
        "--cpu-devices",
        type=int,
        default=None,
        help="run on N forced CPU host devices instead of GPUs (a check)",
    )
    ap.add_argument(
        "--time-limit",
        type=float,
        default=540.0,
        help="start no new configuration after this many seconds",
    )
    ap.add_argument(
        "--compile-threads",
        type=int,
        default=8,
        help="configurations compiled at once, ahead of the runs",
    )
    ap.add_argument("--out", type=Path, required=True)
    return ap.parse_args(argv)


def _metric_arrays(metrics) -> dict:
    import numpy as np

    d = metrics if isinstance(metrics, dict) else metrics._asdict()
    return {k: np.asarray(v) for k, v in d.items()}


def compare(got: dict, ref: dict, tol: float) -> dict:
    """Per-trial metrics of a run against the reference's same trials."""
    import numpy as np

    out: dict = {
        "bitwise": True,
        "max_abs_diff": {},
        "outcome_mismatches": 0,
        "count_mismatches": 0,
    }
    equal = True
    for k, x in got.items():
        y = ref[k][: x.shape[0]]
        same = bool(np.array_equal(x, y, equal_nan=True))
        out["bitwise"] &= same
        if x.dtype == np.bool_ or np.issubdtype(x.dtype, np.integer):
            n = int(np.sum(x != y))
            if k in ("collision", "goal_reached", "contact", "corridor_violation"):
                out["outcome_mismatches"] += n
            else:
                out["count_mismatches"] += n
            equal &= n == 0
        else:
            inf_same = np.array_equal(np.isinf(x), np.isinf(y))
            fin = np.isfinite(x) & np.isfinite(y)
            d = float(np.max(np.abs(x[fin] - y[fin]))) if fin.any() else 0.0
            out["max_abs_diff"][k] = d
            equal &= inf_same and d <= tol
    out["equal"] = bool(equal)
    return out


def main(argv: list[str] | None = None) -> int:
    args = _parse(argv)
    if args.cpu_devices is not None:
        os.environ["JAX_PLATFORMS"] = "cpu"
        os.environ["XLA_FLAGS"] = (
            os.environ.get("XLA_FLAGS", "") + f" --xla_force_host_platform_device_count="
            f"{args.cpu_devices}"
        ).strip()
    if args.deterministic:
        os.environ["XLA_FLAGS"] = (
            os.environ.get("XLA_FLAGS", "") + " --xla_gpu_deterministic_ops=true"
        ).strip()

    import jax
    import numpy as np

    from cbfkit_mj._paths import DEFAULT_SCENARIO
    from cbfkit_mj.hsr import closed_loop as cl
    from cbfkit_mj.hsr import sharding, streaming
    from cbfkit_mj.hsr.scenario import load_scenario, replace

    t_start = time.perf_counter()
    s = load_scenario(args.scenario or DEFAULT_SCENARIO)
    if args.duration is not None:
        s = replace(s, simulation={"duration": args.duration})
    steps = s.simulation.num_steps
    seg = cl.segment_length(steps)
    devs = jax.devices()
    n_gpu = len(devs)
    per_gpu = [int(x) for x in args.per_gpu.split(",") if x]
    if args.gpu_counts:
        counts = sorted({int(x) for x in args.gpu_counts.split(",") if x})
    else:
        counts = sorted({1 << i for i in range(n_gpu.bit_length()) if 1 << i <= n_gpu} | {n_gpu})
    if not counts or counts[0] < 1 or counts[-1] > n_gpu:
        raise SystemExit(f"--gpu-counts must lie in 1..{n_gpu}, got {args.gpu_counts!r}")

    report: dict = {
        "benchmark": "multigpu",
        "command": " ".join(
            [Path(sys.argv[0]).name, *(argv if argv is not None else sys.argv[1:])]
        ),
        "work": (
            f"{s.name}, {args.backend} plant, {args.controller} controller, "
            f"{s.simulation.duration:g} s trials = {steps} control steps (dt "
            f"{s.simulation.dt:g} s), trials sharded over the first k devices"
        ),
        "machine": {
            "platform": platform.platform(),
            "python": platform.python_version(),
            "cpu_count": os.cpu_count(),
            "jax": jax.__version__,
            "devices": [str(d) for d in devs],
            "device_kind": devs[0].device_kind,
            "n_devices": n_gpu,
            "forced_cpu_devices": args.cpu_devices,
            "xla_flags": os.environ.get("XLA_FLAGS", ""),
            "nccl_nvls_enable": os.environ["NCCL_NVLS_ENABLE"],
            "loadavg_start": list(os.getloadavg()),
        },
        "seed": args.seed,
        "steps": steps,
        "tolerance": args.tol,
        "gpu_counts": counts,
        "per_gpu_batches": per_gpu,
        "results": [],
        "scaling": [],
        "stopped_early": False,
    }

    def write() -> None:
        report["machine"]["loadavg_end"] = list(os.getloadavg())
        report["wall_s"] = time.perf_counter() - t_start
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(report, indent=2) + "\n")

    def aot_compile(mesh, b_total: int) -> float:
        """Compile the start and segment programs for ``b_total`` trials on ``mesh``."""
        t = time.perf_counter()
        sharding.program_bytes(
            s, args.backend, args.controller, False, seg, mesh, b_total // mesh.size
        )
        progs = sharding.sharded_programs(s, args.backend, args.controller, False, seg, mesh)
        spec = jax.ShapeDtypeStruct(
            (b_total,), jax.random.key(0).dtype, sharding=sharding.batch_sharding(mesh)
        )
        progs.start.lower(spec).compile()
        return time.perf_counter() - t

    def too_late() -> bool:
        if time.perf_counter() - t_start > args.time_limit:
            report["stopped_early"] = True
            return True
        return False

    # compile every configuration up front, in parallel threads (XLA compiles without the GIL)
    mesh1 = sharding.local_mesh(devs[:1])
    meshes = {k: sharding.local_mesh(devs[:k]) for k in counts}
    configs = sorted(
        {(1, b) for b in per_gpu}
        | {(k, b * k) for b in per_gpu for k in counts}
        | ({(1, b * n_gpu) for b in per_gpu} if args.full_batch_one_gpu else set())
    )
    cl._fused_programs(s, args.backend, args.controller, False, seg)
    t = time.perf_counter()
    with ThreadPoolExecutor(max(1, min(len(configs), args.compile_threads))) as ex:
        compile_s = dict(
            zip(
                configs,
                ex.map(lambda c: aot_compile(meshes.get(c[0], mesh1), c[1]), configs),
                strict=True,
            )
        )
    report["precompile"] = {
        "configs": len(configs),
        "wall_s": time.perf_counter() - t,
        "threads": min(len(configs), args.compile_threads),
    }
    print(
        f"compiled {len(configs)} configurations in {report['precompile']['wall_s']:.1f} s",
        flush=True,
    )
    write()

    for b in per_gpu:
        if too_late():
            break
        total = b * n_gpu
        c1 = compile_s[(1, b)]
        t = time.perf_counter()
        ref = streaming.run_streaming(
            s,
            total,
            seed=args.seed,
            backend=args.backend,
            controller=args.controller,
            chunk_size=b,
            mesh=mesh1,
            keep_worst=0,
            keep_sample=0,
        )
        ref_wall = time.perf_counter() - t
        ref_m = ref.metrics
        chunk_s = float(np.median(ref.chunk_wall_s))
        thr1 = b * steps / chunk_s
        row_ref = {
            "kind": "reference_one_device_chunks",
            "per_gpu_batch": b,
            "n_gpus": 1,
            "trials": total,
            "chunk_size": b,
            "chunks": len(ref.chunk_wall_s),
            "compile_s": c1,
            "wall_s": ref_wall,
            "chunk_wall_s": ref.chunk_wall_s,
            "env_steps_per_s": thr1,
            "trials_per_s": b / chunk_s,
            "collision_rate": float(np.mean(ref_m["collision"])),
            "goal_reached_rate": float(np.mean(ref_m["goal_reached"])),
            "min_distance": float(np.min(ref_m["min_distance"])),
        }
        report["results"].append(row_ref)
        print(
            f"[b={b}] 1 device, {total} trials in {len(ref.chunk_wall_s)} chunks: "
            f"{thr1:.3e} env-steps/s per chunk (compile {c1:.1f} s)",
            flush=True,
        )
        write()
        for k in counts:
            if too_late():
                break
            mesh = meshes[k]
            n = b * k
            ck = compile_s[(k, n)]
            keys = cl.trial_keys(args.seed, n)
            t = time.perf_counter()
            roll = sharding.simulate_sharded(
                s, keys, args.backend, args.controller, record=False, mesh=mesh
            )
            run = time.perf_counter() - t
            got = _metric_arrays(roll.metrics)
            cmp = compare(got, ref_m, args.tol)
            thr = n * steps / run
            row = {
                "kind": "sharded",
                "per_gpu_batch": b,
                "n_gpus": k,
                "trials": n,
                "compile_s": ck,
                "run_s": run,
                "env_steps_per_s": thr,
                "trials_per_s": n / run,
                "speedup_vs_one_gpu": thr / thr1,
                "efficiency": thr / thr1 / k,
                **cmp,
            }
            report["results"].append(row)
            print(
                f"[b={b}] {k} device(s), {n} trials: {thr:.3e} env-steps/s, speedup "
                f"{thr / thr1:.2f}, efficiency {thr / thr1 / k:.2f}, bitwise "
                f"{cmp['bitwise']}, equal {cmp['equal']}, max diff "
                f"{max(cmp['max_abs_diff'].values(), default=0.0):.2e}",
                flush=True,
            )
            write()
        if args.full_batch_one_gpu and not too_late():
            c = compile_s[(1, total)]
            t = time.perf_counter()
            roll = sharding.simulate_sharded(
                s,
                cl.trial_keys(args.seed, total),
                args.backend,
                args.controller,
                record=False,
                mesh=mesh1,
            )
            run = time.perf_counter() - t
            cmp = compare(_metric_arrays(roll.metrics), ref_m, args.tol)
            report["results"].append(
                {
                    "kind": "one_device_full_batch",
                    "per_gpu_batch": b,
                    "n_gpus": 1,
                    "trials": total,
                    "compile_s": c,
                    "run_s": run,
                    "env_steps_per_s": total * steps / run,
                    **cmp,
                }
            )
            print(
                f"[b={b}] 1 device, all {total} trials in one batch: "
                f"{total * steps / run:.3e} env-steps/s, bitwise {cmp['bitwise']}, equal "
                f"{cmp['equal']}",
                flush=True,
            )
            write()

    for b in per_gpu:
        rows = [r for r in report["results"] if r["kind"] == "sharded" and r["per_gpu_batch"] == b]
        if rows:
            report["scaling"].append(
                {
                    "per_gpu_batch": b,
                    "n_gpus": [r["n_gpus"] for r in rows],
                    "env_steps_per_s": [r["env_steps_per_s"] for r in rows],
                    "efficiency": [r["efficiency"] for r in rows],
                    "all_equal": all(r["equal"] for r in rows),
                    "all_bitwise": all(r["bitwise"] for r in rows),
                }
            )
    report["all_equal"] = all(r.get("equal", True) for r in report["results"])
    write()
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
