"""The crowd and fleet must-shows: Monte Carlo runs of the shipped ``hsr_crowd`` (8 people) and
``hsr_fleet`` (3 robots, 1 person) scenarios with their safe-set accounting per pair.

Runs (seed 0, MuJoCo C unless said otherwise):

- ``hsr_crowd``, ``--trials`` trials, ``robust_cbf`` and ``nominal``;
- ``hsr_fleet``, ``--trials`` trials, ``robust_cbf`` with the decentralised QPs (the
  scenario's ``[fleet]`` table: reciprocal split, keep-right rule);
- ``hsr_fleet`` with ``fleet.coordination = "centralised"`` (one QP over the three robots'
  six inputs, solved by qpax) on ``--central-trials`` trials: the comparison;
- ``hsr_crowd`` with ``human.stops_for_robots = true`` (the path-based people wait short of a
  robot in their way instead of pushing it), ``robust_cbf`` and ``nominal``.

``--runs`` picks some of them (``crowd``, ``crowd_nominal``, ``fleet``, ``fleet_central``,
``crowd_stops``, ``crowd_stops_nominal``); ``--merge`` keeps the other runs of an existing
``--out`` file.

Writes ``benchmarks/results/crowd_fleet.json`` (or ``--out``): every run's summary numbers, its
``agents`` section (per robot: goal rate and interval, time to goal; per pair: collisions,
safe-set violations with a 95 % Wilson interval, minimum distance; the worst pair; the trials
in which some robot missed its goal, by reason), its wall time, and the load average.

Run: ``python benchmarks/bench_crowd_fleet.py`` (about 15 min on 2 cores).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

from cbfkit_mj.hsr.montecarlo import run_monte_carlo
from cbfkit_mj.hsr.scenario import load_scenario, replace

OUT = Path(__file__).resolve().parent / "results" / "crowd_fleet.json"
KEYS = (
    "trials",
    "collisions",
    "collisions_robot_moving",
    "collisions_robot_approaching",
    "safe_set_violations",
    "safe_set_violation_rate_ci95",
    "safe_set_violations_robot_approaching",
    "goal_reached_rate",
    "time_to_goal_mean",
    "min_distance",
    "qp_infeasible_steps",
    "fallback_brake_steps",
    "guard_steps",
    "corridor_violations",
    "tipped",
    "tipped_rate_ci95",
    "max_tilt",
)


#: the runs of ``--runs``, in the file's order
RUNS = ("crowd", "crowd_nominal", "fleet", "fleet_central", "crowd_stops", "crowd_stops_nominal")


def run(name: str, scenario, trials: int, backend: str, controller: str) -> dict:
    t0 = time.perf_counter()
    r = run_monte_carlo(scenario, trials, seed=0, backend=backend, controller=controller)
    wall = time.perf_counter() - t0
    s = r.summary()
    row = {"run": name, "backend": backend, "controller": controller, "wall_s": wall}
    row["loadavg_end"] = [round(v, 2) for v in os.getloadavg()]
    row.update({k: s[k] for k in KEYS})
    row["agents"] = s["agents"]
    brief = {
        k: row[k]
        for k in ("run", "collisions", "collisions_robot_moving", "collisions_robot_approaching")
    }
    print(json.dumps(brief), flush=True)
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--trials", type=int, default=1024)
    ap.add_argument("--central-trials", type=int, default=64)
    ap.add_argument("--central-backend", default="unicycle")
    ap.add_argument("--out", type=Path, default=OUT)
    ap.add_argument("--runs", default=",".join(RUNS), help="comma list of " + ", ".join(RUNS))
    ap.add_argument("--merge", action="store_true", help="keep the other runs of --out")
    args = ap.parse_args()
    wanted = [r for r in args.runs.split(",") if r]
    unknown = sorted(set(wanted) - set(RUNS))
    if unknown:
        raise SystemExit(f"--runs: unknown {unknown}; choose from {list(RUNS)}")
    load0 = os.getloadavg()
    crowd, fleet = load_scenario("hsr_crowd"), load_scenario("hsr_fleet")
    central = replace(fleet, fleet={"coordination": "centralised"})
    stops = replace(crowd, human={"stops_for_robots": True})
    n, nc, bc = args.trials, args.central_trials, args.central_backend
    table = {
        "crowd": ("crowd robust_cbf", crowd, n, "mujoco", "robust_cbf"),
        "crowd_nominal": ("crowd nominal", crowd, n, "mujoco", "nominal"),
        "fleet": ("fleet robust_cbf (decentralised)", fleet, n, "mujoco", "robust_cbf"),
        "fleet_central": ("fleet robust_cbf (centralised)", central, nc, bc, "robust_cbf"),
        "crowd_stops": (
            "crowd robust_cbf, people stop for robots",
            stops,
            n,
            "mujoco",
            "robust_cbf",
        ),
        "crowd_stops_nominal": (
            "crowd nominal, people stop for robots",
            stops,
            n,
            "mujoco",
            "nominal",
        ),
    }
    new = {table[k][0]: run(*table[k]) for k in RUNS if k in wanted}
    old = json.loads(args.out.read_text())["runs"] if args.merge and args.out.exists() else []
    order = [table[k][0] for k in RUNS]
    kept = {r["run"]: r for r in old if r["run"] not in new}
    merged = {**kept, **new}
    runs = sorted(merged.values(), key=lambda r: order.index(r["run"]) if r["run"] in order else 99)
    out = {
        "machine": {
            "platform": platform.platform(),
            "cpus": os.cpu_count(),
            "load_start": [round(v, 2) for v in load0],
            "load_end": [round(v, 2) for v in os.getloadavg()],
        },
        "seed": 0,
        "runs": runs,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
