"""Benchmark of the HSR physics layer alone (issue 4, part 2): env-steps/s of both backends.

Work: the default HSR scene (``build_model()``: timestep 0.01 s, one physics step per control
step, as the default scenario; ``--timestep`` / ``--substeps`` change them) in a corridor too
wide to reach, every robot driving a steady arc with constant wheel targets, the mocap human
walking a straight line (its pose set before every physics step). No controller.

- ``mujoco``: ``Plant.step`` in a Python loop, one ``mujoco.batch.Batch`` rollout per control
  step on ``--nthread`` threads (0: all CPUs).
- ``mjx``: the GPU path, one ``jit(lax.scan(vmap(step)))`` over ``--scan`` control steps per call
  (what a fused closed loop runs); its compile time is reported separately.

An *env-step* is one control step of one environment (``n_substeps`` physics steps); the JSON
also gives physics steps/s. Scenes (``--scenes``): ``pair`` (the default model: base-human contact
pair and four wall pairs), ``distance`` (no base-human pair: centre-distance test), ``lean``
(``distance`` without the wall pairs: floor contacts only). ``ratio_to_mujoco`` divides by the
MuJoCo figure of the same batch and scene measured in the same run.

Writes ``benchmarks/results/physics.json``. Run on CPU: ``JAX_PLATFORMS=cpu python
benchmarks/bench_physics.py``; on a GPU: ``python benchmarks/bench_physics.py --backends mjx
--batches 1024 8192 65536 --out benchmarks/results/physics_gpu.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np

OUT = Path(__file__).resolve().parent / "results" / "physics.json"
SCENES = {  # build_model options of each scene
    "pair": dict(human_contact="pair"),  # the default: physical base-human pair + 4 wall pairs
    "distance": dict(human_contact="distance"),  # centre-distance test, 4 wall pairs
    "lean": dict(human_contact="distance", walls=False),  # floor contacts only
}


def _inputs(b: int, steps: int, dt: float):
    """One robot and one human per environment: ``robot0 (b, 1, 4)``, ``human0 (b, 1, 2)``,
    ``v, omega (b, 1)``, the human's path ``(steps, b, 1, 2)``."""
    rng = np.random.default_rng(0)
    robot0 = np.zeros((b, 4))
    robot0[:, 1] = rng.uniform(-0.5, 0.5, b)
    robot0[:, 3] = rng.uniform(-0.3, 0.3, b)
    v = rng.uniform(0.05, 0.22, b)
    omega = rng.uniform(-0.5, 0.5, b)
    human0 = np.stack([np.full(b, 4.5), rng.uniform(-1.0, 1.0, b)], axis=-1)
    # the human walks towards -x at 0.4 m/s; positions at the end of each control step
    t = dt * (np.arange(steps) + 1.0)
    path = human0[None] + np.stack([-0.4 * t, np.zeros(steps)], axis=-1)[:, None, :]
    return robot0[:, None], human0[:, None], v[:, None], omega[:, None], path[:, :, None]


def bench_mujoco(model, b: int, steps: int, nthread: int) -> dict:
    from cbfkit_mj.hsr import physics as P
    from cbfkit_mj.hsr.plants import make_plant

    backend = make_plant("mujoco", model=model, nthread=nthread)
    robot0, human0, v, omega, path = _inputs(b, steps + 1, model.control_dt)
    wheels = np.asarray(P.unicycle_to_wheels(v, omega), dtype=np.float64)
    state = backend.reset(robot0, human0)
    state = backend.step(state, wheels, path[0])  # warm-up (makes the Batch)
    t0, c0 = time.perf_counter(), time.process_time()
    for k in range(steps):
        state = backend.step(state, wheels, path[k + 1])
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    robot, _ = backend.observe(state)
    assert np.isfinite(robot).all()
    return dict(wall_s=wall, cpu_s=cpu, compile_s=0.0, env_steps=b * steps)


def bench_mjx(model, b: int, steps: int, scan: int) -> dict:
    import jax
    import jax.numpy as jnp

    from cbfkit_mj.hsr import physics as P
    from cbfkit_mj.hsr.physics_mjx import mjx_env

    env = mjx_env(model)
    calls = max(1, steps // scan)
    robot0, human0, v, omega, path = _inputs(b, scan * (calls + 1), model.control_dt)
    wheels = P.unicycle_to_wheels(jnp.asarray(v, jnp.float32), jnp.asarray(omega, jnp.float32))
    path = jnp.asarray(path, jnp.float32).reshape(calls + 1, scan, b, 1, 2)
    step = jax.vmap(env.step)

    @jax.jit
    def run(state, targets, humans):  # humans (scan, B, 1, 2)
        def body(s, h):
            s = step(s, targets, h)
            return s, None

        return jax.lax.scan(body, state, humans)[0]

    state = jax.jit(jax.vmap(env.reset))(
        jnp.asarray(robot0, jnp.float32), jnp.asarray(human0, jnp.float32)
    )
    jax.block_until_ready(state)
    t0 = time.perf_counter()
    compiled = run.lower(state, wheels, path[0]).compile()
    compile_s = time.perf_counter() - t0
    state = jax.block_until_ready(compiled(state, wheels, path[0]))  # warm-up
    t0, c0 = time.perf_counter(), time.process_time()
    for k in range(calls):
        state = compiled(state, wheels, path[k + 1])
    jax.block_until_ready(state)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    assert bool(jnp.isfinite(state.data.qpos).all())
    return dict(
        wall_s=wall,
        cpu_s=cpu,
        compile_s=compile_s,
        env_steps=b * calls * scan,
        scan_length=scan,
        device=str(jax.devices()[0]),
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--backends", nargs="+", default=["mujoco", "mjx"])
    parser.add_argument("--batches", nargs="+", type=int, default=[1, 64, 1024])
    parser.add_argument("--scenes", nargs="+", default=["pair", "distance"], choices=list(SCENES))
    parser.add_argument(
        "--env-steps",
        type=int,
        default=100_000,
        help="target env-steps per measurement (50 to 2000 control steps)",
    )
    parser.add_argument("--scan", type=int, default=50, help="MJX control steps per call")
    parser.add_argument("--nthread", type=int, default=0)
    parser.add_argument("--timestep", type=float, default=0.01)
    parser.add_argument("--substeps", type=int, default=1)
    parser.add_argument("--out", type=Path, default=OUT)
    args = parser.parse_args(argv)

    import jax
    import mujoco

    from cbfkit_mj.hsr import physics as P

    machine = dict(
        cpu_count=os.cpu_count(),
        platform=platform.platform(),
        python=platform.python_version(),
        jax=jax.__version__,
        mujoco=mujoco.__version__,
        device=str(jax.devices()[0]),
        loadavg_start=list(os.getloadavg()),
    )
    rows = []
    for scene in args.scenes:
        # a corridor wide enough that no robot reaches a wall during the run
        model = P.build_model(
            corridor=(-100.0, 100.0, -100.0, 100.0),
            timestep=args.timestep,
            n_substeps=args.substeps,
            **SCENES[scene],
        )
        for b in args.batches:
            for name in args.backends:
                steps = int(np.clip(args.env_steps // b, 50, 2000))
                if name == "mujoco":
                    r = bench_mujoco(model, b, steps, args.nthread)
                else:
                    steps = max(steps, args.scan)
                    r = bench_mjx(model, b, steps, args.scan)
                r.update(
                    backend=name,
                    scene=scene,
                    batch=b,
                    n_substeps=model.n_substeps,
                    timestep=model.timestep,
                )
                r["env_steps_per_s"] = r["env_steps"] / r["wall_s"]
                # process CPU time (all threads) per env-step: less disturbed by a shared machine
                r["cpu_us_per_env_step"] = 1e6 * r["cpu_s"] / r["env_steps"]
                r["loadavg_1min"] = os.getloadavg()[0]
                r["physics_steps_per_s"] = r["env_steps_per_s"] * model.n_substeps
                rows.append(r)
                print(
                    f"{scene:9s} {name:7s} B={b:6d}  {r['env_steps_per_s']:12,.0f} env-steps/s"
                    f"  ({r['physics_steps_per_s']:12,.0f} physics steps/s)"
                    f"  {r['cpu_us_per_env_step']:7.2f} us cpu/env-step"
                    f"  compile {r['compile_s']:.1f} s",
                    flush=True,
                )
    for r in rows:
        base = [
            q
            for q in rows
            if q["backend"] == "mujoco" and q["scene"] == r["scene"] and q["batch"] == r["batch"]
        ]
        r["ratio_to_mujoco"] = r["env_steps_per_s"] / base[0]["env_steps_per_s"] if base else None
    machine["loadavg_end"] = list(os.getloadavg())
    result = dict(
        benchmark="physics",
        work=f"HSR scene (timestep {args.timestep} s, {args.substeps} physics steps per control "
        "step), steady arcs, mocap human walking; physics only, no controller",
        env_step="one control step of one environment",
        nthread_mujoco=args.nthread,
        machine=machine,
        results=rows,
    )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
