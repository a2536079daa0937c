"""Falsification benchmark (issue 9): the nominal controller against the CBF-QP, same budget.

Runs the real command line, ``cbfkit-mj falsify SCENARIO --requirement safety --budget N
--compare`` (both controllers, the same budget and search seed), for every search method and two
scenarios:

- ``default``: the shipped ``hsr_corridor`` (a careless human at 0.3-0.6 m/s,
  faster than the HSR's top speed of 0.222 m/s, aimed at where the nominal robot will be);
- ``slow_human``: the same with the human slower than the robot's top speed
  (``human.speed = [0.1, 0.2]`` m/s);
- ``slow_human_aim_behind``: the slow human aimed anywhere from 1.5 m behind to 0.25 m ahead of
  the nominal robot (``human.aim_offset = [-1.5, 0.25]``), i.e. also where a robot that slowed
  down for it will be;
- ``fast_human_aim_behind``: the same aims with a running human (``human.speed = [0.8, 1.4]``).

Each scenario is written next to the results as ``<name>.toml``.

Methods: ``cem`` (cross-entropy) and ``gradient`` (Adam with reverse-mode gradients through the
unicycle closed loop) on the ``unicycle`` plant; with ``--mjx`` also both on the MJX physics
(forward-mode gradients; slow to compile on a CPU, meant for the GPU machine).

Every run writes its worst case (``worst_case.toml``, figures, ``worst_case.rrd``, report) under
``--out`` and replays it from the scenario file; the JSON keeps, per run, the lowest robustness,
whether a violation was found and after how many evaluations, the replayed robustness and its
difference, and the wall time. Writes ``benchmarks/results/falsify.json``.

Run: ``python benchmarks/bench_falsify.py`` (``--budget 300``; ``--quick``: budget 48 and 6 s
trials, a smoke run).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results" / "falsify.json"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--budget", type=int, default=300)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--methods", nargs="+", default=["cem", "gradient"], choices=["cem", "gradient"]
    )
    names = ["default", "slow_human", "slow_human_aim_behind", "fast_human_aim_behind"]
    ap.add_argument("--scenarios", nargs="+", default=names, choices=names)
    ap.add_argument("--mjx", action="store_true", help="also search on the MJX physics")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "bench_falsify")
    ap.add_argument("--results", type=Path, default=RESULTS)
    args = ap.parse_args(argv)

    import jax

    from cbfkit_mj._paths import DEFAULT_SCENARIO
    from cbfkit_mj.cli import main as cli
    from cbfkit_mj.hsr import falsification as F
    from cbfkit_mj.hsr.scenario import load_scenario, replace

    budget = 48 if args.quick else args.budget
    args.out.mkdir(parents=True, exist_ok=True)
    base = load_scenario(DEFAULT_SCENARIO)
    if args.quick:
        base = replace(base, simulation={"duration": 6.0}, human={"crossing_time": [3.0, 5.0]})
    scenarios = {
        "default": base,
        "slow_human": replace(
            base,
            name="hsr_corridor_slow_human",
            description="the HSR corridor with a careless human slower than "
            "the robot's top speed (0.1-0.2 < 0.222 m/s)",
            human={"speed": [0.1, 0.2]},
        ),
        "slow_human_aim_behind": replace(
            base,
            name="hsr_corridor_slow_human_aim_behind",
            description="the slow human (0.1-0.2 m/s) aimed from 1.5 m behind to 0.25 m ahead "
            "of the nominal robot",
            human={"speed": [0.1, 0.2], "aim_offset": [-1.5, 0.25]},
        ),
        "fast_human_aim_behind": replace(
            base,
            name="hsr_corridor_fast_human_aim_behind",
            description="a running human (0.8-1.4 m/s) aimed from 1.5 m behind to 0.25 m ahead "
            "of the nominal robot",
            human={"speed": [0.8, 1.4], "aim_offset": [-1.5, 0.25]},
        ),
    }
    backends = ["unicycle"] + (["mjx"] if args.mjx else [])
    out: dict = {
        "command": "python benchmarks/bench_falsify.py " + " ".join(argv or sys.argv[1:]),
        "machine": {
            "platform": platform.platform(),
            "python": platform.python_version(),
            "cpus": os.cpu_count(),
            "jax_backend": jax.default_backend(),
            "load_avg_1min_at_start": os.getloadavg()[0],
        },
        "budget": budget,
        "search_seed": args.seed,
        "runs": [],
    }
    for name in args.scenarios:
        sc = scenarios[name]
        path = args.out / f"{name}.toml"
        path.write_text(F.scenario_toml(sc))
        for backend in backends:
            for method in args.methods:
                target = args.out / f"{name}_{backend}_{method}"
                cmd = [
                    "falsify",
                    str(path),
                    "--requirement",
                    "safety",
                    "--budget",
                    str(budget),
                    "--method",
                    method,
                    "--backend",
                    backend,
                    "--seed",
                    str(args.seed),
                    "--compare",
                    "--out",
                    str(target),
                    "--quiet",
                ]
                t0 = time.perf_counter()
                rc = cli(cmd)
                wall = time.perf_counter() - t0
                if rc != 0:
                    raise SystemExit(f"cbfkit-mj {' '.join(cmd)} exited with {rc}")
                rows = json.loads((target / "comparison.json").read_text())
                for row in rows:
                    s = json.loads((target / row["controller"] / "falsification.json").read_text())
                    row.update(
                        {
                            "scenario": name,
                            "backend": backend,
                            "human_speed": list(sc.human.speed),
                            "robot_v_max": sc.robot.v_max,
                            "collision_distance": sc.collision_distance,
                            "replay_robustness": s["replay"]["robustness"],
                            "replay_abs_difference": s["replay"]["abs_difference"],
                            "replay_collision": s["replay"]["collision"],
                            "worst_params": s["params"],
                            "settings": s["settings"],
                            "scenario_file": s["scenario_file"],
                            "recording": s["recording"],
                            "figures": s["figures"],
                        }
                    )
                    out["runs"].append(row)
                    print(
                        f"{name:10s} {backend:8s} {method:8s} {row['controller']:7s} "
                        f"lowest robustness {row['lowest_robustness']:+.4f} m "
                        f"({'FALSIFIED' if row['falsified'] else 'not falsified'}, first "
                        f"after {row['first_falsified']}, {row['evaluations']} evaluations, "
                        f"replay diff {row['replay_abs_difference']:.1e}, "
                        f"{row['wall_s']:.1f} s)",
                        flush=True,
                    )
                out.setdefault("command_wall_s", {})[f"{name}_{backend}_{method}"] = wall
    table = [
        "| scenario | backend | method | controller | evaluations | lowest robustness [m] "
        "| falsified | first violation after | min distance [m] | replay diff [m] |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in out["runs"]:
        table.append(
            f"| {r['scenario']} | {r['backend']} | {r['method']} | {r['controller']} | "
            f"{r['evaluations']} | {r['lowest_robustness']:.4f} | {r['falsified']} | "
            f"{r['first_falsified'] if r['first_falsified'] is not None else '-'} | "
            f"{r['min_distance']:.4f} | {r['replay_abs_difference']:.1e} |"
        )
    out["table_markdown"] = "\n".join(table) + "\n"
    print(out["table_markdown"])
    args.results.parent.mkdir(parents=True, exist_ok=True)
    args.results.write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {args.results}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
