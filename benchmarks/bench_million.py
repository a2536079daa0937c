"""One million full-length trials of the default scenario, streamed (issue 15's GPU must-show).

Work: the shipped ``hsr_corridor`` at its full length (40 s = 4000 control steps of 0.01 s),
the scenario's controller (``robust_cbf``: sensor, Kalman filter, future-focused tube CBF-QP,
supervisor, metrics) on the MJX plant, fused in one compiled scan per chunk and streamed
(:func:`cbfkit_mj.hsr.streaming.run_streaming`, per-trial metrics reduced on the device,
``keep_metrics=False``, 8 worst + 8 sample trajectories re-run and kept).

The trials run as ``--blocks`` consecutive streaming runs (trial numbers ``first_trial``
onward: the same trials as one run, the same compiled program for every block), so that a run
that would outlast ``--deadline-s`` stops after the block in progress and reports what it ran,
with the projection for all of them. The blocks' totals merge as a streamed run's chunks do
(:func:`cbfkit_mj.hsr.totals.merge_totals`), so the summary is that of one run of every trial
that ran.

Writes ``benchmarks/results/million_gpu.json`` (or ``--out``): per block its wall time,
env-steps/s and peak device memory; the run's wall time (compilation included), env-steps/s,
the largest ``peak_bytes_in_use`` of the device and the host's peak RSS, and the summary of
every trial run (:func:`cbfkit_mj.hsr.results.summary_from_totals`: the keys of a Monte Carlo
summary).

Run (one GPU): ``python benchmarks/bench_million.py`` (``--trials 65536 --blocks 1`` for a
check). On a CPU it runs too, slowly: ``--trials 256 --blocks 2 --backend unicycle``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time
from pathlib import Path

OUT = Path(__file__).resolve().parent / "results" / "million_gpu.json"
SEED = 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=1_000_000)
    ap.add_argument("--blocks", type=int, default=8, help="streaming runs the trials split into")
    ap.add_argument(
        "--chunk-size", type=int, default=None, help="trials per compiled chunk (default a block)"
    )
    ap.add_argument("--backend", default="mjx", choices=("mjx", "unicycle"))
    ap.add_argument("--deadline-s", type=float, default=540.0, help="start no block after this")
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args(argv)
    if args.trials < 1 or args.blocks < 1 or (args.chunk_size is not None and args.chunk_size < 1):
        raise SystemExit("--trials, --blocks and --chunk-size must be >= 1")

    import jax

    from cbfkit_mj._paths import DEFAULT_SCENARIO
    from cbfkit_mj.hsr import sharding
    from cbfkit_mj.hsr.results import summary_from_totals
    from cbfkit_mj.hsr.scenario import load_scenario
    from cbfkit_mj.hsr.streaming import run_streaming
    from cbfkit_mj.hsr.totals import merge_totals

    scenario = load_scenario(DEFAULT_SCENARIO)
    steps = scenario.simulation.num_steps
    per_block = math.ceil(args.trials / args.blocks)
    chunk = args.chunk_size or per_block
    t0 = time.perf_counter()
    blocks: list[dict] = []
    totals = None
    done = 0
    while done < args.trials:
        if blocks and time.perf_counter() - t0 > args.deadline_s:
            break
        n = min(per_block, args.trials - done)
        tb = time.perf_counter()
        res = run_streaming(
            scenario,
            n,
            seed=SEED,
            backend=args.backend,
            controller=None,
            chunk_size=chunk,
            keep_metrics=False,
            keep_worst=8,
            keep_sample=8,
            first_trial=done,
        )
        wall = time.perf_counter() - tb
        blocks.append(
            {
                "first_trial": done,
                "trials": n,
                "wall_s": wall,
                "chunks": len(res.chunk_wall_s),
                "chunk_wall_s": res.chunk_wall_s,
                "env_steps_per_s": n * steps / wall,
                "peak_device_bytes": res.peak_device_bytes,
            }
        )
        totals = merge_totals(totals, res.totals)
        done += n
        print(
            f"block {len(blocks)}: trials {done - n}..{done - 1}, {wall:.1f} s, "
            f"{n * steps / wall / 1e6:.2f}M env-steps/s",
            file=sys.stderr,
            flush=True,
        )
    wall = time.perf_counter() - t0
    peaks = [b["peak_device_bytes"] for b in blocks if b["peak_device_bytes"] is not None]
    rate = done * steps / wall
    out = {
        "benchmark": "million full-length trials, streamed",
        "command": " ".join(["bench_million.py", *(sys.argv[1:] if argv is None else argv)]),
        "scenario": scenario.name,
        "controller": scenario.controller.kind,
        "backend": args.backend,
        "steps_per_trial": steps,
        "trials_asked": args.trials,
        "trials_run": done,
        "complete": done == args.trials,
        "chunk_size": chunk,
        "wall_s": wall,
        "env_steps_per_s": rate,
        "projected_wall_s_for_all": args.trials * steps / rate,
        "peak_device_bytes": max(peaks) if peaks else None,
        "host_peak_rss_bytes": sharding.host_peak_rss_bytes(),
        "summary": summary_from_totals(
            totals, scenario, args.backend, scenario.controller.kind, SEED, 0
        ),
        "blocks": blocks,
        "machine": {
            "jax_backend": jax.default_backend(),
            "devices": [str(d) for d in jax.devices()],
            "device_kind": jax.devices()[0].device_kind,
            "cpu_count": os.cpu_count(),
            "platform": platform.platform(),
            "jax": jax.__version__,
            "loadavg_end": list(os.getloadavg()),
        },
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=1))
    print(json.dumps({k: out[k] for k in ("trials_run", "wall_s", "env_steps_per_s")}))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
