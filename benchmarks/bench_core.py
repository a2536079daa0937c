"""Benchmark of the functional core (issue 2): one compiled closed loop and batched Monte Carlo
against a ``multiprocessing`` pool of single runs on the same work.

Work: dynamic unicycle ``x = [px, py, v, theta]``, the paper's proportional goal-reaching law,
perfect sensor, naive estimator, forward Euler, ``dt = 0.01`` s, 1000 steps per trial, initial
states drawn around ``(2, 2, 0, -3 pi / 4)``.

Writes ``benchmarks/results/core.json``. Run: ``python benchmarks/bench_core.py`` (add
``--quick`` for a smoke run with fewer repeats).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import platform
import statistics
import time
from pathlib import Path

import numpy as np

DT = 0.01
STEPS = 1000
X0 = np.array([2.0, 2.0, 0.0, -3 * np.pi / 4])
OUT = Path(__file__).resolve().parent / "results" / "core.json"


def initial_states(b: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return X0 + rng.uniform(-0.5, 0.5, size=(b, 4)) * np.array([1.0, 1.0, 0.2, 0.5])


def _pieces():
    from cbfkit_mj import estimators, integration, sensors
    from cbfkit_mj.systems import unicycle

    return (
        unicycle.dynamic_unicycle(),
        integration.forward_euler,
        unicycle.dynamic_goal_controller(kp=1.0, xg=-2.0, yg=-2.0),
        sensors.perfect,
        estimators.naive,
    )


# ----------------------------------------------------------------------------- pool workers

_WORKER: dict = {}


def _worker_init() -> None:
    os.environ.setdefault("JAX_PLATFORMS", "cpu")
    from cbfkit_mj import simulator

    _WORKER["sim"] = simulator
    _WORKER["fns"] = _pieces()
    simulator.execute(X0, DT, STEPS, *_WORKER["fns"])  # compile once per process


def _worker_run(x0: np.ndarray) -> tuple:
    x, u, z, p, _, dvals = _WORKER["sim"].execute(x0, DT, STEPS, *_WORKER["fns"])
    return x, u, z, p, dvals


def _pool_bench(b: int, processes: int, repeats: int) -> dict:
    x0s = initial_states(b)
    ctx = mp.get_context("spawn")  # fork deadlocks with JAX's threads
    t0 = time.perf_counter()
    with ctx.Pool(processes, initializer=_worker_init) as pool:
        pool.map(_worker_run, [X0] * processes)  # wait until every worker has compiled
        startup = time.perf_counter() - t0
        runs = []
        for _ in range(repeats):
            t = time.perf_counter()
            out = pool.map(_worker_run, list(x0s), chunksize=max(1, b // (4 * processes)))
            runs.append(time.perf_counter() - t)
    run_s = statistics.median(runs)
    return {
        "trials": b,
        "processes": processes,
        "startup_and_compile_s": startup,
        "run_s": run_s,
        "trials_per_s": b / run_s,
        "steps": STEPS,
        "_final": np.stack([o[0][-1] for o in out]),
    }


# ----------------------------------------------------------------------------- main


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repeats (smoke run)")
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args()
    repeats = 2 if args.quick else 5
    os.environ.setdefault("JAX_PLATFORMS", "cpu")

    import jax

    from cbfkit_mj import simulator

    fns = _pieces()
    result: dict = {
        "benchmark": "core",
        "work": "dynamic unicycle, proportional goal law, perfect sensor, naive estimator, "
        f"forward Euler, dt={DT}, {STEPS} steps per trial",
        "machine": {
            "cpu_count": os.cpu_count(),
            "platform": platform.platform(),
            "python": platform.python_version(),
            "jax": jax.__version__,
            "device": str(jax.devices()[0]),
            "loadavg_start": list(os.getloadavg()),
        },
    }

    # one run: compile (first call) and run separately
    simulator.clear_cache()
    t = time.perf_counter()
    simulator.execute(X0, DT, STEPS, *fns)
    first = time.perf_counter() - t
    runs = []
    for i in range(max(10, 4 * repeats)):
        t = time.perf_counter()
        simulator.execute(X0 + 0.01 * i, DT, STEPS, *fns)
        runs.append(time.perf_counter() - t)
    run_s = statistics.median(runs)
    result["single_run"] = {
        "steps": STEPS,
        "dt": DT,
        "first_call_s": first,
        "compile_s": first - run_s,
        "run_s": run_s,
        "steps_per_s": STEPS / run_s,
    }
    print(f"single run: compile {first - run_s:.3f} s, run {run_s * 1e3:.2f} ms")

    mc_rows, finals = [], {}
    for b in (1, 100, 1000):
        x0s = initial_states(b)
        t = time.perf_counter()
        simulator.monte_carlo(x0s, DT, STEPS, *fns)
        first = time.perf_counter() - t
        runs = []
        for _ in range(repeats):
            t = time.perf_counter()
            x, *_ = simulator.monte_carlo(x0s, DT, STEPS, *fns)
            runs.append(time.perf_counter() - t)
        finals[b] = x[:, -1]
        r = statistics.median(runs)
        mc_rows.append(
            {
                "trials": b,
                "steps": STEPS,
                "first_call_s": first,
                "compile_s": first - r,
                "run_s": r,
                "trials_per_s": b / r,
                "env_steps_per_s": b * STEPS / r,
            }
        )
        print(f"monte carlo {b:5d}: compile {first - r:.3f} s, run {r:.3f} s, {b / r:.1f} trials/s")
    result["monte_carlo"] = mc_rows

    procs = max(1, min(2, os.cpu_count() or 1))
    pool_rows = []
    for b in (1, 100, 1000):
        row = _pool_bench(b, procs, 1 if b == 1000 and args.quick else min(repeats, 3))
        final = row.pop("_final")
        row["matches_monte_carlo"] = bool(np.allclose(final, finals[b], rtol=1e-4, atol=1e-4))
        pool_rows.append(row)
        print(
            f"pool({procs}) {b:5d}: startup {row['startup_and_compile_s']:.2f} s, run "
            f"{row['run_s']:.3f} s, {row['trials_per_s']:.1f} trials/s"
        )
    result["pool"] = pool_rows
    result["speedup_monte_carlo_over_pool"] = {
        str(m["trials"]): m["trials_per_s"] / p["trials_per_s"]
        for m, p in zip(mc_rows, pool_rows, strict=True)
    }
    big = mc_rows[-1]
    result["target"] = {
        "trials": 1000,
        "steps": STEPS,
        "limit_s": 5.0,
        "run_s_after_compile": big["run_s"],
        "met": big["run_s"] < 5.0,
    }
    result["machine"]["loadavg_end"] = list(os.getloadavg())
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
