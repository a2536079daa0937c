"""Closed-loop throughput of the HSR lab: env-steps/s of physics + sensor + Kalman filter + CBF-QP.

One *env step* is one control step of one trial (``scenario.physics.n_substeps`` physics steps,
the sensor, the estimator, the CBF-QP and the metric reduction). For every backend and batch size
the closed loop (``closed_loop.simulate``, no recording) runs ``--steps`` control steps: the
first call compiles (``compile_s``, which includes its own run), then ``--repeats`` calls are
timed (``wall_s``, and ``cpu_us_per_env_step``: process CPU time over env steps, all threads,
which a shared machine disturbs less than the wall clock), each followed by the physics-only
baseline; the row reports the pair of median ratio (``repeats_ratio`` lists them all).
Baselines measured in the same run, same batch:

- ``physics_only``: the physics alone with constant wheel targets and a static human: for
  ``mujoco`` the closed loop's own in-place stepper (``MujocoStepper``, one ``Batch.step`` per
  control step on all CPUs), for ``mjx`` one ``jit(vmap(lax.scan(mjx step)))`` over the steps;
- ``control_only``: the jitted, vmapped per-step program the MuJoCo loop calls between physics
  steps (sensor + Kalman filter + CBF-QP + metrics), on the default scenario's trial states;
- ``controller_only``: the bare CBF-QP controller ``(t, x8) -> u`` on a batch of states.

The machine's load average (1 min) is recorded before and after every measurement: on a shared
machine compare the ratios within one run, not the absolute figures across runs.

Usage::

    python benchmarks/bench_hsr.py                              # CPU: all backends, 1/64/1024
    python benchmarks/bench_hsr.py --backends mjx --batches 1024,4096,16384,65536 \\
        --out benchmarks/results/hsr_gpu.json                   # on a GPU
    python benchmarks/bench_hsr.py --montecarlo                 # + the 1024-trial must-show
    python benchmarks/bench_hsr.py --backends mujoco --batches 1024 --startup --sweep
                  # + first and second process to their first step, a 24-cell sweep's compiles

Writes ``benchmarks/results/hsr.json`` (or ``--out``); with ``--montecarlo`` also
``benchmarks/results/hsr_montecarlo.json``: the summaries of ``--mc-trials`` trials of the default
scenario with the CBF-QP and with the nominal controller, per ``--mc-backends``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from cbfkit_mj._paths import DEFAULT_SCENARIO
from cbfkit_mj.hsr.closed_loop import _host_programs, hsr_model, simulate, trial_keys
from cbfkit_mj.hsr.controller import make_controller
from cbfkit_mj.hsr.scenario import CONTROLLER_KINDS, load_scenario, replace

RESULTS = Path(__file__).resolve().parent / "results"


def _load() -> float:
    return float(os.getloadavg()[0])


class _Clock:
    """Wall and process-CPU time of a block, and the load average around it."""

    def __enter__(self) -> _Clock:
        self.load0 = _load()
        self.w0, self.c0 = time.perf_counter(), time.process_time()
        return self

    def __exit__(self, *exc: object) -> None:
        self.wall = time.perf_counter() - self.w0
        self.cpu = time.process_time() - self.c0
        self.load = (self.load0, _load())


def _rates(clock: _Clock, env_steps: int) -> dict:
    return {
        "env_steps_per_s": env_steps / clock.wall,
        "cpu_us_per_env_step": 1e6 * clock.cpu / env_steps,
        "wall_s": clock.wall,
        "loadavg_1min": list(clock.load),
    }


def _physics_only(backend: str, scenario, batch: int, steps: int) -> dict:
    """The physics backend alone (constant wheel targets, a static human)."""
    from cbfkit_mj.hsr.plants import make_plant

    robot0 = np.tile([0.0, 0.0, 0.0, 0.0], (batch, 1, 1))  # (batch, M = 1, 4)
    human0 = np.tile([3.0, 3.0], (batch, 1, 1))  # (batch, H = 1, 2)
    wheels = np.full((batch, 1, 2), 4.0)
    if backend == "mujoco":
        from cbfkit_mj.hsr.physics_mujoco import MujocoStepper

        stepper = MujocoStepper(hsr_model(scenario), batch)
        stepper.load(make_plant("mujoco", model=hsr_model(scenario)).reset(robot0, human0))
        stepper.step(wheels, human0)
        with _Clock() as clock:
            for _ in range(steps):
                stepper.step(wheels, human0)
                stepper.observe()
        return _rates(clock, batch * steps)
    from cbfkit_mj.hsr.physics_mjx import mjx_env

    env = mjx_env(hsr_model(scenario))

    def roll(r0, h0):
        s0 = env.reset(r0, h0)
        w = jnp.full((1, 2), 4.0, s0.data.qpos.dtype)
        s, _ = jax.lax.scan(lambda s, _: (env.step(s, w, h0), None), s0, None, length=steps)
        return env.observe(s)[0]

    f = jax.jit(jax.vmap(roll))
    r0, h0 = jnp.asarray(robot0, jnp.float32), jnp.asarray(human0, jnp.float32)
    jax.block_until_ready(f(r0, h0))
    with _Clock() as clock:
        jax.block_until_ready(f(r0, h0))
    return _rates(clock, batch * steps)


def control_only(scenario, batch: int, steps: int, controller: str) -> dict:
    """The per-step program of the MuJoCo loop (sensor, Kalman filter, controller of kind
    ``controller``, metrics) on the trials' initial states, ``steps`` calls in a row (each
    waits for the last)."""
    vstart, vcontrol = _host_programs(scenario, controller, False)
    init, carry, robot0, _ = vstart(trial_keys(0, batch))
    robot = np.asarray(robot0)
    contact = np.zeros(robot.shape[:2] + (1,), bool)
    tilt = np.zeros(robot.shape[:2], robot.dtype)
    jax.block_until_ready(vcontrol(init, np.int32(0), robot, contact, tilt, carry))
    with _Clock() as clock:
        for k in range(steps):
            carry, inputs, _ = vcontrol(init, np.int32(k), robot, contact, tilt, carry)
            np.asarray(inputs)
    return _rates(clock, batch * steps)


def _controller_only(scenario, batch: int, repeats: int = 20) -> dict:
    ctrl = jax.jit(jax.vmap(make_controller(scenario), in_axes=(None, 0, None)))
    rng = np.random.default_rng(0)
    x = np.zeros((batch, 8), np.float32)
    x[:, 0] = rng.uniform(0, 4, batch)
    x[:, 2] = rng.uniform(0, 0.2, batch)
    x[:, 4] = x[:, 0] + rng.uniform(0.5, 3, batch)
    x[:, 5] = rng.uniform(-2, 2, batch)
    x[:, 6:] = rng.normal(size=(batch, 2)) * 0.3
    xj = jnp.asarray(x)
    cov = jnp.zeros((4, 4), jnp.float32)
    jax.block_until_ready(ctrl(0.0, xj, cov))
    with _Clock() as clock:
        for _ in range(repeats):
            jax.block_until_ready(ctrl(0.0, xj, cov))
    return _rates(clock, batch * repeats)


def bench(
    backend: str, scenario, batch: int, steps: int, controller: str, repeats: int = 1
) -> dict:
    """One backend and batch size. With ``repeats > 1`` the timed closed loop and the
    physics-only baseline alternate ``repeats`` times; the headline figures are those of the
    pair with the median ratio, and every pair is kept (``repeats_ratio``)."""
    sc = replace(scenario, simulation={"duration": steps * scenario.simulation.dt})
    keys = trial_keys(0, batch)
    kw = {} if backend == "mujoco" else {"segment_steps": sc.simulation.num_steps}
    t0 = time.perf_counter()
    simulate(sc, keys, backend, controller, record=False, **kw)
    compile_s = time.perf_counter() - t0
    n = batch * sc.simulation.num_steps
    pairs = []
    for _ in range(max(1, int(repeats))):
        with _Clock() as clock:
            roll = simulate(sc, keys, backend, controller, record=False, **kw)
        loop = _rates(clock, n)
        phys = None if backend == "unicycle" else _physics_only(backend, sc, batch, steps)
        ratio = None if phys is None else loop["env_steps_per_s"] / phys["env_steps_per_s"]
        pairs.append((ratio, loop, phys))
    order = sorted(range(len(pairs)), key=lambda i: pairs[i][0] or pairs[i][1]["wall_s"])
    ratio, loop, phys = pairs[order[len(order) // 2]]
    out = {
        "backend": backend,
        "controller": controller,
        "batch": batch,
        "steps": sc.simulation.num_steps,
        "n_substeps": scenario.physics.n_substeps,
        "compile_s": compile_s,
        **loop,
        "qp_infeasible_steps": int(roll.metrics.qp_infeasible_steps.sum()),
    }
    if len(pairs) > 1:
        out["repeats_env_steps_per_s"] = [p[1]["env_steps_per_s"] for p in pairs]
    if phys is not None:
        out["physics_steps_per_s"] = out["env_steps_per_s"] * scenario.physics.n_substeps
        out["physics_only"] = phys
        out["physics_only_env_steps_per_s"] = phys["env_steps_per_s"]
        out["closed_loop_over_physics_only"] = ratio
        if len(pairs) > 1:
            out["repeats_ratio"] = [p[0] for p in pairs]
    if backend == "mujoco":
        out["control_only"] = control_only(sc, batch, min(sc.simulation.num_steps, 100), controller)
        out["control_only_env_steps_per_s"] = out["control_only"]["env_steps_per_s"]
    return out


def montecarlo(scenario, trials: int, backends: list[str], seed: int = 0) -> dict:
    """The must-show: ``trials`` trials with the CBF-QP and with the nominal LQR alone."""
    from cbfkit_mj.hsr.montecarlo import run_monte_carlo
    from cbfkit_mj.hsr.results import summarize

    out = {}
    for backend in backends:
        for controller in ("cbf", "nominal"):
            load0 = _load()
            s = summarize(
                run_monte_carlo(scenario, trials, seed=seed, backend=backend, controller=controller)
            )
            s["loadavg_1min"] = [load0, _load()]
            out[f"{backend}/{controller}"] = s
            print(
                f"{backend:8s} {controller:8s} collisions {s['collisions']:5d}  goal "
                f"{s['goal_reached_rate']:.3f}  min distance {s['min_distance']:.3f} m  "
                f"infeasible steps {s['qp_infeasible_steps']} in {s['qp_infeasible_trials']} "
                f"trials  {s['env_steps_per_s']:,.0f} env-steps/s",
                flush=True,
            )
    return out


def startup(trials: int, backend: str, runs: int = 2) -> dict:
    """Seconds from launching ``cbfkit-mj montecarlo --trials N`` to its first simulated step
    (``timing.json``'s ``first_step_unix``: everything has compiled), for ``runs`` fresh
    processes in a row sharing one new compilation cache: the first compiles and fills it, the
    later ones load from it. Also the same with ``--no-cache`` (every process compiles)."""
    import subprocess
    import sys
    import tempfile

    out: dict = {"trials": trials, "backend": backend}
    with tempfile.TemporaryDirectory() as tmp:
        env = dict(os.environ, CBFKIT_MJ_CACHE_DIR=str(Path(tmp) / "cache"))
        for label, extra in (("cached", []), ("no_cache", ["--no-cache"])):
            rows = []
            for i in range(runs if label == "cached" else 1):
                run_dir = Path(tmp) / f"{label}{i}"
                cmd = [sys.executable, "-m", "cbfkit_mj.cli", "montecarlo", "--trials",
                       str(trials), "--backend", backend, "--quiet", "--no-progress",
                       "--out", str(run_dir), *extra]  # fmt: skip
                load0 = _load()
                t0 = time.time()
                subprocess.run(cmd, check=True, env=env)
                timing = json.loads((run_dir / "timing.json").read_text())
                rows.append(
                    {
                        "first_step_s": timing["first_step_unix"] - t0,
                        "process_s": time.time() - t0,
                        "loadavg_1min": [load0, _load()],
                    }
                )
            out[label] = rows
    first, second = out["cached"][0]["first_step_s"], out["cached"][-1]["first_step_s"]
    out["first_over_second_process"] = first / second
    out["command"] = f"cbfkit-mj montecarlo --trials {trials} --backend {backend} (twice)"
    return out


def sweep_compile(trials: int, backend: str) -> dict:
    """A ``cbfkit-mj sweep`` of the shipped 24-cell grid (``--trials`` each, fresh process, no
    compilation cache): its wall time against one cell (compile + simulate, the first) plus the
    simulation of the others (the median cell after the first, times their number). Cells that
    differ only in traced numbers share one compiled program, so the ratio is near 1; a
    recompile per cell would add the first cell's compile time to every cell."""
    import subprocess
    import sys
    import tempfile

    from cbfkit_mj._paths import SCENARIOS

    grid = Path(SCENARIOS) / "sweep_grid.toml"
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [sys.executable, "-m", "cbfkit_mj.cli", "sweep", "hsr_corridor", "--grid",
               str(grid), "--trials", str(trials), "--backend", backend, "--no-cache",
               "--out", tmp]  # fmt: skip
        load0 = _load()
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
        total = time.perf_counter() - t0
        rows = json.loads((Path(tmp) / "sweep.json").read_text())["rows"]
    walls = [r["wall_s"] for r in rows]
    first, rest = walls[0], sorted(walls[1:])
    median = rest[len(rest) // 2] if rest else 0.0
    budget = first + median * len(rest)
    return {
        "cells": len(walls),
        "trials": trials,
        "backend": backend,
        "process_s": total,
        "cells_s": sum(walls),
        "first_cell_s": first,
        "other_cell_median_s": median,
        "one_cell_plus_simulation_s": budget,
        "ratio": sum(walls) / budget,
        "loadavg_1min": [load0, _load()],
        "command": f"cbfkit-mj sweep hsr_corridor --grid {grid.name} --trials {trials} "
        f"--backend {backend} --no-cache",
    }


def _machine() -> dict:
    import mujoco

    return {
        "jax_backend": jax.default_backend(),
        "devices": [str(d) for d in jax.devices()],
        "cpu_count": os.cpu_count(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "jax": jax.__version__,
        "mujoco": mujoco.__version__,
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--scenario", default=str(DEFAULT_SCENARIO))
    p.add_argument("--backends", default="mujoco,mjx,unicycle")
    p.add_argument("--batches", default="1,64,1024")
    p.add_argument("--steps", type=int, default=200, help="control steps per timed run")
    p.add_argument(
        "--repeats",
        type=int,
        default=3,
        help="timed closed-loop runs, each followed by its physics-only baseline (median kept)",
    )
    p.add_argument(
        "--controller", default=None, choices=CONTROLLER_KINDS, help="default: the scenario's"
    )
    p.add_argument(
        "--sweep",
        action="store_true",
        help="also time a 24-cell cbfkit-mj sweep of 16 trials against one cell plus the others",
    )
    p.add_argument(
        "--startup",
        action="store_true",
        help="also time a first and a second cbfkit-mj montecarlo process to their first step",
    )
    p.add_argument("--out", default=str(RESULTS / "hsr.json"))
    p.add_argument(
        "--montecarlo",
        action="store_true",
        help="also run the must-show Monte Carlo (writes hsr_montecarlo.json)",
    )
    p.add_argument("--mc-trials", type=int, default=1024)
    p.add_argument("--mc-backends", default="mujoco,unicycle")
    args = p.parse_args(argv)
    scenario = load_scenario(args.scenario)
    controller = scenario.controller.kind if args.controller is None else args.controller
    backends = [b for b in args.backends.split(",") if b]
    batches = [int(b) for b in args.batches.split(",") if b]
    rows = []
    for backend in backends:
        for batch in batches:
            row = bench(backend, scenario, batch, args.steps, controller, args.repeats)
            print(
                json.dumps(
                    {k: (round(v, 4) if isinstance(v, float) else v) for k, v in row.items()}
                ),
                flush=True,
            )
            rows.append(row)
    ctrl = {str(b): _controller_only(scenario, b) for b in batches}
    result = {
        "benchmark": "hsr closed loop (physics + sensor + Kalman filter + CBF-QP)",
        "scenario": scenario.name,
        "env_step": f"one control step of one trial = {scenario.physics.n_substeps} physics "
        f"step(s) of {scenario.simulation.dt / scenario.physics.n_substeps:g} s",
        "command": "python benchmarks/bench_hsr.py "
        + " ".join(sys.argv[1:] if argv is None else argv),
        **_machine(),
        "results": rows,
        "controller_only": ctrl,
        "controller_only_env_steps_per_s": {b: r["env_steps_per_s"] for b, r in ctrl.items()},
    }
    if args.startup:
        result["startup"] = startup(1024, backends[0] if backends else "mujoco")
        print(json.dumps(result["startup"]), flush=True)
    if args.sweep:
        result["sweep"] = sweep_compile(16, backends[0] if backends else "mujoco")
        print(json.dumps(result["sweep"]), flush=True)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {out}")
    if args.montecarlo:
        mc = {
            "benchmark": "hsr Monte Carlo must-show (default scenario, seed 0)",
            "trials": args.mc_trials,
            **_machine(),
            "runs": montecarlo(
                scenario, args.mc_trials, [b for b in args.mc_backends.split(",") if b]
            ),
        }
        mc_out = out.parent / "hsr_montecarlo.json"
        mc_out.write_text(json.dumps(mc, indent=2) + "\n")
        print(f"wrote {mc_out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
