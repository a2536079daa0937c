"""Safety under uncertainty: every controller kind on the same trials, measured on the true state.

Runs the default HSR scenario (noisy human sensor + constant-velocity Kalman filter) with each
controller kind on the same ``--trials`` trials (``--seed``), MuJoCo backend by default, and
reports side by side: collisions, collisions with the robot moving, safe-set violations (the true
centre distance below the safe distance ``R``) with their 95 % Wilson interval and worst depth,
trials below ``R - 1 mm``, speed-limit violations (``|v| > 1.01 v_max``), goal rate, mean time
to goal, QP fallback steps and throughput. The machine's load average is recorded around each
run.

Usage::

    python benchmarks/bench_safety.py                       # 4096 trials, seed 0, MuJoCo
    python benchmarks/bench_safety.py --trials 256 --backend unicycle --out /tmp/s.json

Writes ``benchmarks/results/safety.json`` (or ``--out``) and prints the Markdown table (also in
the JSON as ``table_markdown``).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np
from bench_hsr import control_only

from cbfkit_mj._paths import DEFAULT_SCENARIO
from cbfkit_mj.hsr.montecarlo import run_monte_carlo
from cbfkit_mj.hsr.results import summarize
from cbfkit_mj.hsr.scenario import CONTROLLER_KINDS, load_scenario

RESULTS = Path(__file__).resolve().parent / "results"
KINDS = ("nominal", "cbf", "robust_cbf", "risk_cbf", "mppi_cbf")


def _row(kind: str, result, summary: dict) -> dict:
    m = result.metrics
    sc = result.scenario
    R = sc.safe_distance
    n = result.trials
    below = int(summary["safe_set_violations"])
    below_1mm = int(np.sum(m["min_distance"] < R - 1e-3))
    lo, hi = summary["safe_set_violation_rate_ci95"]
    return {
        "controller": kind,
        "trials": n,
        "collisions": int(summary["collisions"]),
        "collisions_robot_moving": int(summary["collisions_robot_moving"]),
        "safe_set_violations": below,
        "safe_set_violation_rate": below / n,
        "safe_set_violation_rate_ci95": [lo, hi],
        "safe_set_violation_depth_max": float(summary["safe_set_violation_depth_max"]),
        "trials_below_R_minus_1mm": below_1mm,
        "min_distance": float(summary["min_distance"]),
        "speed_limit_violations": int(summary["speed_limit_violations"]),
        "max_speed": float(summary["max_speed"]),
        "goal_reached_rate": float(summary["goal_reached_rate"]),
        "time_to_goal_mean": summary["time_to_goal_mean"],
        "qp_infeasible_steps": int(summary["qp_infeasible_steps"]),
        "qp_infeasible_trials": int(summary["qp_infeasible_trials"]),
        "qp_infeasible_first_t_min": summary.get("qp_infeasible_first_t_min"),
        "guard_steps": summary.get("guard_steps"),
        "safe_set_violations_robot_approaching": int(
            summary["safe_set_violations_robot_approaching"]
        ),
        "tipped": int(summary["tipped"]),
        "max_tilt": float(summary["max_tilt"]),
        "wall_s": float(result.wall_s),
        "env_steps_per_s": float(result.env_steps_per_s),
    }


def _fmt(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def table(rows: list[dict], safe_distance: float) -> str:
    head = [
        "controller",
        "collisions",
        "collisions (robot moving)",
        f"trials below R = {safe_distance:.3f} m",
        "rate (95 % CI)",
        "worst depth [mm]",
        "below R - 1 mm",
        "speed > 1.01 v_max",
        "goal rate",
        "time to goal [s]",
        "infeasible QP steps (trials)",
        "controller side [us CPU / env step]",
    ]
    lines = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    for r in rows:
        lo, hi = r["safe_set_violation_rate_ci95"]
        cells = [
            r["controller"],
            r["collisions"],
            r["collisions_robot_moving"],
            r["safe_set_violations"],
            f"{r['safe_set_violation_rate']:.4f} [{lo:.4f}, {hi:.4f}]",
            f"{1e3 * r['safe_set_violation_depth_max']:.1f}",
            r["trials_below_R_minus_1mm"],
            r["speed_limit_violations"],
            f"{r['goal_reached_rate']:.4f}",
            r["time_to_goal_mean"],
            f"{r['qp_infeasible_steps']} ({r['qp_infeasible_trials']})",
            r.get("control_cpu_us_per_env_step", "-"),
        ]
        lines.append("| " + " | ".join(_fmt(c) for c in cells) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--trials", type=int, default=4096)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--backend", default="mujoco", choices=("mujoco", "mjx", "unicycle"))
    p.add_argument(
        "--kinds",
        default=",".join(KINDS),
        help=f"comma-separated kinds out of {', '.join(CONTROLLER_KINDS)}",
    )
    p.add_argument("--out", default=str(RESULTS / "safety.json"))
    p.add_argument(
        "--merge",
        action="store_true",
        help="keep the rows of the other kinds already in --out (same trials, seed, backend)",
    )
    args = p.parse_args(argv)
    kinds = [k for k in args.kinds.split(",") if k]
    for k in kinds:
        if k not in CONTROLLER_KINDS:
            p.error(f"--kinds: {k!r} is not one of {', '.join(CONTROLLER_KINDS)}")
    scenario = load_scenario(DEFAULT_SCENARIO)
    rows, summaries = [], {}
    for kind in kinds:
        load0 = os.getloadavg()[0]
        t0 = time.perf_counter()
        result = run_monte_carlo(
            scenario, args.trials, seed=args.seed, backend=args.backend, controller=kind
        )
        summary = summarize(result)
        row = _row(kind, result, summary)
        row["loadavg_1min"] = [load0, os.getloadavg()[0]]
        row["wall_s_total"] = time.perf_counter() - t0
        # the controller side alone (sensor, filter, controller, metrics), batch 1024
        ctl = control_only(scenario, 1024, 100, kind)
        row["control_cpu_us_per_env_step"] = ctl["cpu_us_per_env_step"]
        rows.append(row)
        summaries[kind] = {k: v for k, v in summary.items() if not isinstance(v, list | dict)}
        print(json.dumps(row), flush=True)
    if args.merge and Path(args.out).is_file():
        old = json.loads(Path(args.out).read_text())
        same = (old["trials"], old["seed"], old["backend"]) == (
            args.trials,
            args.seed,
            args.backend,
        )
        if not same:
            p.error(
                f"--merge: {args.out} holds another run ({old['trials']} trials, seed "
                f"{old['seed']}, {old['backend']})"
            )
        mine = {r["controller"] for r in rows}
        rows += [r for r in old["rows"] if r["controller"] not in mine]
        summaries = {**{k: v for k, v in old["summaries"].items() if k not in mine}, **summaries}
        order = {k: i for i, k in enumerate(CONTROLLER_KINDS)}
        rows.sort(key=lambda r: (r["controller"] != "nominal", order[r["controller"]]))
    md = table(rows, scenario.safe_distance)
    out = {
        "what": "default HSR scenario, every controller kind on the same trials",
        "scenario": scenario.name,
        "backend": args.backend,
        "trials": args.trials,
        "seed": args.seed,
        "safe_distance": scenario.safe_distance,
        "collision_distance": scenario.collision_distance,
        "v_max": scenario.robot.v_max,
        "sigma_bound": scenario.controller.sigma_bound,
        "risk": scenario.controller.risk,
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count()},
        "rows": rows,
        "summaries": summaries,
        "table_markdown": md,
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=2) + "\n")
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
