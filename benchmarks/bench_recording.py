"""Benchmark of Rerun recordings (issue 5): the time that logging adds to a Monte Carlo run.

Work: the default HSR scenario (the shipped ``hsr_corridor`` defaults, 40 s trials at
``dt = 0.02`` s, 2000 steps), ``--trials`` trials (default 1024) on ``--backend`` (default
``mujoco``, the CPU path). Measured in one process:

1. the Monte Carlo itself, twice (the first run includes compilation; the second is warm);
2. ``record_monte_carlo`` of its result (``--worst`` worst + ``--sample`` random trials, batch
   statistics), and of every kept trial (``--worst`` = all kept): the first call, then the
   median of ``--repeats`` more;
3. one trial logged with ``record_trial`` (``send_columns``, one call per entity) against the
   same per-step data logged with a per-step ``set_time`` + ``log`` loop (the baseline).

Writes ``benchmarks/results/recording.json``. Run: ``python benchmarks/bench_recording.py``
(``--quick``: 64 trials, 1 repeat, for a smoke run).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

OUT = Path(__file__).resolve().parent / "results" / "recording.json"


def _per_step_log_loop(traj, k: int, path: Path) -> None:
    """The baseline: the per-step data of ``record_trial`` logged row by row."""
    import rerun as rr

    rec = rr.RecordingStream("cbfkit-mj-bench", recording_id=f"loop-{time.time_ns()}")
    rec.set_sinks(rr.FileSink(str(path)))
    th = traj.robot[k, :, 0, 3]  # robot 0 (the single-agent scenario)
    centre = traj.robot[k, :, 0, :2] + 0.11 * np.stack([np.cos(th), np.sin(th)], -1)
    w, m = "world/trial", "metrics/trial"
    for i in range(traj.t.shape[0]):
        rec.set_time("step", sequence=i)
        rec.set_time("sim_time", duration=float(traj.t[i]))
        rec.log(
            f"{w}/robot",
            rr.Transform3D(
                translation=[centre[i, 0], centre[i, 1], 0.0],
                quaternion=[0.0, 0.0, np.sin(th[i] / 2), np.cos(th[i] / 2)],
            ),
        )
        rec.log(f"{w}/human", rr.Transform3D(translation=[*traj.human[k, i, 0], 0.0]))
        est = traj.human_est[k, i, 0, 0]
        rec.log(f"{w}/human_est", rr.Points3D([[est[0], est[1], 0.03]]))
        rec.log(
            f"{w}/human_est/velocity",
            rr.Arrows3D(origins=[[est[0], est[1], 0.03]], vectors=[[est[2], est[3], 0.0]]),
        )
        for j, name in enumerate(traj.h_names[0]):
            rec.log(f"{m}/h/{name}", rr.Scalars(traj.h[k, i, 0, j]))
        for j, name in enumerate(("accel", "omega")):
            rec.log(f"{m}/u/{name}", rr.Scalars([traj.u[k, i, 0, j], traj.u_nom[k, i, 0, j]]))
        rec.log(f"{m}/qp/status", rr.Scalars(float(traj.status[k, i, 0])))
        rec.log(f"{m}/qp/slack", rr.Scalars(traj.slack[k, i, 0]))
        rec.log(f"{m}/distance", rr.Scalars(traj.distance[k, i, 0, 0]))
    rec.disconnect()


def _timed(fn, repeats: int) -> tuple[float, list[float]]:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), times


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--trials", type=int, default=1024)
    ap.add_argument("--backend", default="mujoco")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--worst", type=int, default=5)
    ap.add_argument("--sample", type=int, default=5)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args(argv)
    if args.quick:
        args.trials, args.repeats = 64, 1

    import jax
    import rerun as rr

    from cbfkit_mj.hsr.montecarlo import run_monte_carlo
    from cbfkit_mj.hsr.recording import record_monte_carlo, record_trial
    from cbfkit_mj.hsr.scenario import Scenario

    scenario = Scenario()
    walls = []
    for _ in range(2):  # first: with compilation; second: warm
        t0 = time.perf_counter()
        result = run_monte_carlo(scenario, trials=args.trials, seed=args.seed, backend=args.backend)
        walls.append(time.perf_counter() - t0)
        print(f"monte carlo: {walls[-1]:.2f} s", flush=True)
    traj = result.trajectories
    kept, steps = len(traj.trial_index), traj.t.shape[0]

    tmp = Path(tempfile.mkdtemp(prefix="bench_recording_"))
    key = jax.random.key(args.seed)
    out: dict = {
        "command": "python benchmarks/bench_recording.py " + " ".join(argv or sys.argv[1:]),
        "machine": {
            "platform": platform.platform(),
            "python": platform.python_version(),
            "cpus": os.cpu_count(),
            "load_avg_1min_at_start": os.getloadavg()[0],
        },
        "rerun_sdk": rr.__version__,
        "monte_carlo": {
            "trials": args.trials,
            "steps_per_trial": steps,
            "backend": args.backend,
            "kept_trajectories": kept,
            "wall_s_with_compile": walls[0],
            "wall_s_warm": walls[1],
        },
    }

    def record(worst: int, sample: int, name: str) -> dict:
        path = tmp / f"{name}.rrd"
        t0 = time.perf_counter()  # the first call also compiles the key-based draw (once)
        rec = record_monte_carlo(result, path, worst_k=worst, sample=sample, key=key)
        first = time.perf_counter() - t0
        med, times = _timed(
            lambda: record_monte_carlo(result, path, worst_k=worst, sample=sample, key=key),
            args.repeats,
        )
        n = len(rec.worst) + len(rec.sample)
        entry = {
            "worst_k": worst,
            "sample": sample,
            "trials_recorded": n,
            "steps_recorded": n * steps,
            "first_call_s": first,
            "s_median": med,
            "s_all": times,
            "rrd_bytes": path.stat().st_size,
            "fraction_of_warm_monte_carlo": med / walls[1],
        }
        print(
            f"{name}: {n} trials in {med:.3f} s ({entry['fraction_of_warm_monte_carlo']:.2%} "
            f"of the warm Monte Carlo), {entry['rrd_bytes'] / 1e6:.1f} MB",
            flush=True,
        )
        return entry

    out["record_monte_carlo"] = record(args.worst, args.sample, "default")
    out["record_all_kept"] = record(kept, 0, "all_kept")

    cols, cols_all = _timed(lambda: record_trial(traj, 0, tmp / "columns.rrd"), args.repeats)
    loop, loop_all = _timed(
        lambda: _per_step_log_loop(traj, 0, tmp / "loop.rrd"), max(1, args.repeats)
    )
    out["one_trial"] = {
        "steps": steps,
        "send_columns_s": cols,
        "send_columns_s_all": cols_all,
        "per_step_log_loop_s": loop,
        "per_step_log_loop_s_all": loop_all,
        "speedup": loop / cols,
    }
    print(
        f"one trial of {steps} steps: send_columns {cols * 1e3:.1f} ms, per-step log loop "
        f"{loop * 1e3:.1f} ms ({loop / cols:.0f}x)",
        flush=True,
    )
    for f in tmp.iterdir():
        f.unlink()
    tmp.rmdir()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
