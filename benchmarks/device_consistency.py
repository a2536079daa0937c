"""Same seed, same result on every device: per-trial HSR metrics on this machine's default device.

Runs the default HSR scenario (shortened) with the unicycle and MJX backends for a fixed seed and
writes the per-trial metrics to an ``.npz``. Run it on the CPU and on a GPU, then compare::

    python benchmarks/device_consistency.py --out cpu.npz
    python benchmarks/device_consistency.py --out gpu.npz            # on the GPU machine
    python benchmarks/device_consistency.py --compare cpu.npz gpu.npz \\
        --json benchmarks/results/device_consistency.json

Discrete outcomes (collision, goal reached, corridor violation) must be equal; continuous ones
(minimum distance, time to goal) agree to float32 rounding amplified by the closed loop, which the
comparison reports as its largest difference.
"""

from __future__ import annotations

import argparse
import json
import platform
from pathlib import Path

import jax
import numpy as np

from cbfkit_mj._paths import DEFAULT_SCENARIO
from cbfkit_mj.hsr.montecarlo import run_monte_carlo
from cbfkit_mj.hsr.results import METRIC_NAMES
from cbfkit_mj.hsr.scenario import load_scenario, replace

DISCRETE = ("collision", "goal_reached", "corridor_violation")


def run(out: Path, trials: int, seed: int, duration: float, backends: list[str]) -> None:
    scenario = replace(load_scenario(DEFAULT_SCENARIO), simulation={"duration": duration})
    arrays = {"device": np.asarray(str(jax.devices()[0]))}
    for backend in backends:
        for controller in ("cbf", "nominal"):
            res = run_monte_carlo(
                scenario,
                trials,
                seed=seed,
                backend=backend,
                controller=controller,
                chunk_size=trials,
            )
            for name in METRIC_NAMES:
                arrays[f"{backend}/{controller}/{name}"] = np.asarray(res.metrics[name])
    np.savez(out, **arrays)
    print(f"wrote {out} on {arrays['device']}")


def compare(a_path: Path, b_path: Path, json_out: Path | None) -> int:
    a, b = np.load(a_path), np.load(b_path)
    rows, ok = [], True
    for key in sorted(k for k in a.files if k != "device"):
        x, y = a[key], b[key]
        name = key.rsplit("/", 1)[1]
        if name in DISCRETE or x.dtype == bool:
            diff = int(np.sum(x != y))
            ok &= diff == 0
        else:
            both = np.isfinite(x) & np.isfinite(y)
            ok &= bool(np.array_equal(np.isfinite(x), np.isfinite(y)))
            diff = float(np.max(np.abs(x[both] - y[both]))) if both.any() else 0.0
        rows.append({"metric": key, "max_abs_diff": diff})
    report = {
        "a": str(a["device"]),
        "b": str(b["device"]),
        "equal_discrete_outcomes": bool(ok),
        "rows": rows,
        "machine": platform.platform(),
    }
    for r in rows:
        print(f"{r['metric']:45s} {r['max_abs_diff']}")
    print("discrete outcomes equal:", ok)
    if json_out is not None:
        json_out.write_text(json.dumps(report, indent=2))
    return 0 if ok else 1


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path)
    p.add_argument("--compare", nargs=2, type=Path)
    p.add_argument("--json", type=Path)
    p.add_argument("--trials", type=int, default=256)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--duration", type=float, default=20.0)
    p.add_argument("--backends", default="unicycle,mjx")
    args = p.parse_args()
    if args.compare:
        return compare(*args.compare, args.json)
    if args.out is None:
        p.error("give --out FILE.npz or --compare A B")
    run(args.out, args.trials, args.seed, args.duration, args.backends.split(","))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
