"""Closed-loop throughput against the number of agents: crowds (1, 2, 4, 8 people, one robot)
and fleets (1, 2, 4 robots, one person).

Work: the shipped ``hsr_crowd`` scenario with its first ``H`` people, and ``hsr_fleet`` with its
first ``M`` robots (a fourth robot is added on the junction's remaining side for ``M = 4``), the
``robust_cbf`` controller (decentralised), trials cut to ``--steps`` control steps. One *env
step* is one control step of one trial: every robot's sensor, Kalman filters and CBF-QP, the
people's motion and the physics. For every row the physics alone (the same plant and agents,
constant wheel targets, people standing) is timed in the same run, and the ratio reported.

Each timing is the second call of a compiled program (the first compiles). MuJoCo C steps on
all cores; the unicycle and MJX plants run fused with the controller in one ``lax.scan``.
``--contact distance`` drops the base-person contact pairs (people pass through the robot; a
collision is then the centre-distance test), the cheaper scene for big crowds.

Writes ``benchmarks/results/agents.json`` (or ``--out``) with the machine's load average at the
start and the end.

Run: ``python benchmarks/bench_agents.py`` (CPU: MuJoCo C and unicycle, ~5 min on 2 cores);
on a GPU ``python benchmarks/bench_agents.py --backends mjx --batch 8192 --out
benchmarks/results/agents_gpu.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from cbfkit_mj.hsr.closed_loop import simulate, trial_keys
from cbfkit_mj.hsr.plants import hsr_model, make_plant
from cbfkit_mj.hsr.scenario import load_scenario, replace

OUT = Path(__file__).resolve().parent / "results" / "agents.json"
FOURTH_ROBOT = {"start": [-0.9, 2.5, -1.2257], "goal": [0.9, -2.5]}


def _load() -> list[float]:
    return [round(v, 2) for v in os.getloadavg()]


def crowd(h: int, steps: int):
    """``hsr_crowd`` with its first ``h`` people, ``steps`` control steps a trial."""
    sc = load_scenario("hsr_crowd")
    people = [p for p in sc.to_dict()["humans"][:h]]
    return replace(sc, humans=people, simulation={"duration": steps * sc.simulation.dt})


def fleet(m: int, steps: int):
    """``hsr_fleet`` with its first ``m`` robots (one robot: the first entry alone)."""
    sc = load_scenario("hsr_fleet")
    robots = sc.to_dict()["robots"]
    if m > len(robots):
        robots = robots + [{**robots[0], **FOURTH_ROBOT}] * (m - len(robots))
    return replace(sc, robots=robots[:m], simulation={"duration": steps * sc.simulation.dt})


def physics_only(sc, backend: str, batch: int, steps: int) -> float:
    """env-steps/s of the plant alone: the robots at their starts driving at constant wheel
    targets, the people standing where they start."""
    m, h = len(sc.fleet), len(sc.people)
    robot0 = np.zeros((batch, m, 4))
    for i, a in enumerate(sc.fleet):
        robot0[:, i, 0], robot0[:, i, 1], robot0[:, i, 3] = a.robot.start
    human0 = np.tile(np.linspace([2.0, -1.0], [2.0, 1.0], h)[None], (batch, 1, 1))
    human0[:, :, 0] += 10.0  # far from every robot: no contact
    wheels = np.full((batch, m, 2), 2.0)
    plant = make_plant(backend, sc)
    if backend == "mujoco":
        from cbfkit_mj.hsr.physics_mujoco import MujocoStepper

        stepper = MujocoStepper(hsr_model(sc), batch)
        stepper.load(plant.reset(robot0, human0))
        stepper.step(wheels, human0)
        t0 = time.perf_counter()
        for _ in range(steps):
            stepper.step(wheels, human0)
            stepper.observe()
        return batch * steps / (time.perf_counter() - t0)
    trial = plant.trial

    def roll(r0, h0, w):
        s0 = trial.reset(r0, h0)
        s, _ = jax.lax.scan(lambda s, _: (trial.step(s, w, h0), None), s0, None, length=steps)
        return trial.observe(s)[0]

    f = jax.jit(jax.vmap(roll))
    args = [jnp.asarray(a, jnp.float32) for a in (robot0, human0, wheels)]
    jax.block_until_ready(f(*args))
    t0 = time.perf_counter()
    jax.block_until_ready(f(*args))
    return batch * steps / (time.perf_counter() - t0)


def closed_loop(sc, backend: str, batch: int) -> tuple[float, float]:
    """(env-steps/s of the second call, wall of the first call [s])."""
    t0 = time.perf_counter()
    simulate(sc, trial_keys(0, batch), backend, "robust_cbf", record=False)
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    simulate(sc, trial_keys(1, batch), backend, "robust_cbf", record=False)
    return batch * sc.simulation.num_steps / (time.perf_counter() - t0), first


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--backends", default="mujoco,unicycle")
    ap.add_argument("--batch", type=int, default=512)
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--humans", default="1,2,4,8")
    ap.add_argument("--robots", default="1,2,4")
    ap.add_argument("--contact", default="pair", choices=("pair", "distance"))
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args()
    out = {
        "machine": {
            "platform": platform.platform(),
            "cpus": os.cpu_count(),
            "devices": [str(d) for d in jax.devices()],
            "load_start": _load(),
        },
        "batch": args.batch,
        "steps": args.steps,
        "controller": "robust_cbf",
        "contact": args.contact,
        "rows": [],
    }
    cases = [("humans", int(h), crowd(int(h), args.steps)) for h in args.humans.split(",")]
    cases += [("robots", int(m), fleet(int(m), args.steps)) for m in args.robots.split(",")]
    for backend in args.backends.split(","):
        for axis, n, sc in cases:
            if args.contact != "pair":
                sc = replace(sc, physics={"human_contact": args.contact})
            loop, first = closed_loop(sc, backend, args.batch)
            phys = physics_only(sc, backend, args.batch, args.steps)
            row = {
                "backend": backend,
                "agents": axis,
                "n": n,
                "robots": len(sc.fleet),
                "people": len(sc.people),
                "closed_loop_env_steps_per_s": loop,
                "physics_only_env_steps_per_s": phys,
                "closed_loop_over_physics_only": loop / phys,
                "first_call_s": first,
            }
            print(json.dumps(row), flush=True)
            out["rows"].append(row)
            out["machine"]["load_end"] = _load()
            args.out.parent.mkdir(parents=True, exist_ok=True)
            args.out.write_text(json.dumps(out, indent=2) + "\n")  # after every row
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
