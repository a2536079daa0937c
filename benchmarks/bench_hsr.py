"""Closed-loop throughput of the HSR lab: env-steps/s of physics + sensor + Kalman filter + CBF-QP.

One *env step* is one control step of one trial (``scenario.physics.n_substeps`` physics steps,
the sensor, the estimator, the CBF-QP and the metric reduction). For every backend and batch size
the closed loop runs ``--steps`` control steps twice: the first call compiles (``compile_s``,
which includes its own run), the second is timed (``wall_s``). Baselines measured in the same run:

- ``physics_only_env_steps_per_s``: the physics backend alone, constant wheel targets (mujoco,
  mjx), the same batch and steps;
- ``controller_only_env_steps_per_s``: the jitted, vmapped controller alone on a batch of states.

Usage::

    python benchmarks/bench_hsr.py                              # CPU: all backends, 1/64/1024
    python benchmarks/bench_hsr.py --backends mjx --batches 1024,4096,16384,65536 \\
        --out benchmarks/results/hsr_gpu.json                   # on a GPU

Writes ``benchmarks/results/hsr.json`` (or ``--out``).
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

from cbfkit_mj._paths import DEFAULT_SCENARIO
from cbfkit_mj.hsr.closed_loop import hsr_model, simulate, trial_keys
from cbfkit_mj.hsr.controller import make_controller
from cbfkit_mj.hsr.scenario import load_scenario, replace

RESULTS = Path(__file__).resolve().parent / "results"


def _physics_only(backend: str, scenario, batch: int, steps: int) -> float:
    """env-steps/s of the physics backend alone (constant wheel targets, a static human)."""
    from cbfkit_mj.hsr.physics import make_backend

    be = make_backend(backend, hsr_model(scenario))
    robot0 = np.tile([0.0, 0.0, 0.0, 0.0], (batch, 1))
    human0 = np.tile([3.0, 3.0], (batch, 1))
    wheels = np.full((batch, 2), 4.0)
    if backend == "mujoco":
        state = be.reset(robot0, human0)
        be.step(state, wheels, human0)  # allocate the batch
        t0 = time.perf_counter()
        for _ in range(steps):
            state = be.step(state, wheels, human0)
        return batch * steps / (time.perf_counter() - t0)
    from cbfkit_mj.hsr.physics_mjx import mjx_env

    env = mjx_env(hsr_model(scenario))

    def roll(r0, h0):
        s0 = env.reset(r0, h0)
        w = jnp.full((2,), 4.0, s0.data.qpos.dtype)
        s, _ = jax.lax.scan(lambda s, _: (env.step(s, w, h0), None), s0, None, length=steps)
        return env.observe(s)[0]

    f = jax.jit(jax.vmap(roll))
    r0, h0 = jnp.asarray(robot0, jnp.float32), jnp.asarray(human0, jnp.float32)
    jax.block_until_ready(f(r0, h0))
    t0 = time.perf_counter()
    jax.block_until_ready(f(r0, h0))
    return batch * steps / (time.perf_counter() - t0)


def _controller_only(scenario, batch: int, repeats: int = 20) -> float:
    ctrl = jax.jit(jax.vmap(make_controller(scenario, "cbf"), in_axes=(None, 0)))
    rng = np.random.default_rng(0)
    x = np.zeros((batch, 8), np.float32)
    x[:, 0] = rng.uniform(0, 4, batch)
    x[:, 2] = rng.uniform(0, 0.2, batch)
    x[:, 4] = x[:, 0] + rng.uniform(0.5, 3, batch)
    x[:, 5] = rng.uniform(-2, 2, batch)
    x[:, 6:] = rng.normal(size=(batch, 2)) * 0.3
    xj = jnp.asarray(x)
    jax.block_until_ready(ctrl(0.0, xj))
    t0 = time.perf_counter()
    for _ in range(repeats):
        jax.block_until_ready(ctrl(0.0, xj))
    return batch * repeats / (time.perf_counter() - t0)


def bench(backend: str, scenario, batch: int, steps: int, controller: str) -> dict:
    sc = replace(scenario, simulation={"duration": steps * scenario.simulation.dt})
    keys = trial_keys(0, batch)
    kw = {} if backend == "mujoco" else {"segment_steps": sc.simulation.num_steps}
    t0 = time.perf_counter()
    simulate(sc, keys, backend, controller, record=False, **kw)
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    roll = simulate(sc, keys, backend, controller, record=False, **kw)
    wall = time.perf_counter() - t0
    n = batch * sc.simulation.num_steps
    out = {
        "backend": backend,
        "controller": controller,
        "batch": batch,
        "steps": sc.simulation.num_steps,
        "n_substeps": scenario.physics.n_substeps,
        "compile_s": compile_s,
        "wall_s": wall,
        "env_steps_per_s": n / wall,
        "physics_steps_per_s": n * scenario.physics.n_substeps / wall
        if backend != "unicycle" else None,
        "qp_infeasible_steps": int(roll.metrics.qp_infeasible_steps.sum()),
    }
    if backend != "unicycle":
        phys = _physics_only(backend, sc, batch, sc.simulation.num_steps)
        out["physics_only_env_steps_per_s"] = phys
        out["closed_loop_over_physics_only"] = out["env_steps_per_s"] / phys
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--scenario", default=str(DEFAULT_SCENARIO))
    p.add_argument("--backends", default="mujoco,mjx,unicycle")
    p.add_argument("--batches", default="1,64,1024")
    p.add_argument("--steps", type=int, default=200, help="control steps per timed run")
    p.add_argument("--controller", default="cbf", choices=("cbf", "nominal"))
    p.add_argument("--out", default=str(RESULTS / "hsr.json"))
    args = p.parse_args(argv)
    scenario = load_scenario(args.scenario)
    backends = [b for b in args.backends.split(",") if b]
    batches = [int(b) for b in args.batches.split(",") if b]
    rows = []
    for backend in backends:
        for batch in batches:
            row = bench(backend, scenario, batch, args.steps, args.controller)
            print(json.dumps({k: (round(v, 4) if isinstance(v, float) else v)
                              for k, v in row.items()}), flush=True)
            rows.append(row)
    ctrl = {str(b): _controller_only(scenario, b) for b in batches}
    result = {
        "benchmark": "hsr closed loop (physics + sensor + Kalman filter + CBF-QP)",
        "scenario": scenario.name,
        "env_step": f"one control step of one trial = {scenario.physics.n_substeps} physics "
                    f"steps of {scenario.simulation.dt / scenario.physics.n_substeps:g} s",
        "jax_backend": jax.default_backend(),
        "devices": [str(d) for d in jax.devices()],
        "cpu_count": os.cpu_count(),
        "platform": platform.platform(),
        "python": platform.python_version(),
        "jax": jax.__version__,
        "results": rows,
        "controller_only_env_steps_per_s": ctrl,
    }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
