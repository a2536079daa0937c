"""Benchmark of a full CBF-QP controller call (issue 3): nominal law + certificates (autodiff
Lie derivatives of the rectified obstacle barrier and the speed limit) + QP, the paper's
reach-avoid controller of Listing 3.

Measured on CPU, per call:

- ``batched``: ``jit(vmap(controller))`` over ``B = 1024`` states, wall time / ``B``;
- ``single``: ``jit(controller)`` on one state, wall time per call (dispatch included);
- the parts: nominal + certificate rows alone, and the QP alone on the same data;
- baseline in the same run: the same controller with ``solver="osqp"`` (jaxopt OSQP, the paper's
  solver) and ``solver="qpax"``; ``speedup_vs_*`` are ratios of batched times.

Target (issue 3): full batched call < 50 us on CPU. Writes ``benchmarks/results/controller.json``.
Run: ``JAX_PLATFORMS=cpu python benchmarks/bench_controller.py`` (``--quick`` for fewer repeats).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from pathlib import Path

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

OUT = Path(__file__).resolve().parent / "results" / "controller.json"
BATCH = 1024
TARGET_US = 50.0


def build(solver: str):
    """The paper's Listing 3 controller (obstacle (0.9, 1) r 0.5, speed limit 1)."""
    from cbfkit_mj.certificates import (
        certificate_package,
        circle_obstacle,
        concatenate_certificates,
        linear_class_k,
        rectify_relative_degree,
        speed_limit,
    )
    from cbfkit_mj.controllers import proportional_unicycle, vanilla_cbf_clf_qp_controller
    from cbfkit_mj.systems import dynamic_unicycle

    dynamics = dynamic_unicycle()
    nominal = proportional_unicycle((-2.0, -2.0), kp=1.0)
    obst = rectify_relative_degree(
        circle_obstacle((0.9, 1.0), 0.5), dynamics, 4, roots=-1.0 * jnp.ones((2,))
    )
    speed = certificate_package(lambda: speed_limit(1.0), 4)
    barriers = concatenate_certificates(
        obst(certificate_conditions=linear_class_k(10.0)),
        speed(certificate_conditions=linear_class_k(1.0)),
    )
    ctrl = vanilla_cbf_clf_qp_controller(
        jnp.array([1.0, jnp.pi]),
        nominal,
        dynamics,
        barriers,
        p_mat=jnp.diag(jnp.array([1.0, 0.1])),
        solver=solver,
    )
    return ctrl, nominal, dynamics, barriers


def states(b: int, seed: int = 0) -> jax.Array:
    key = jax.random.key(seed)
    lo = jnp.array([-3.0, -3.0, -1.0, -jnp.pi])
    hi = jnp.array([3.0, 3.0, 1.0, jnp.pi])
    return jax.random.uniform(key, (b, 4), minval=lo, maxval=hi)


def _time(fn, args, repeats: int, inner: int) -> tuple[float, float]:
    """(compile seconds, median seconds per call of fn(*args))."""
    t0 = time.perf_counter()
    jax.block_until_ready(fn(*args))
    compile_s = time.perf_counter() - t0
    runs = []
    for _ in range(repeats):
        t = time.perf_counter()
        for _ in range(inner):
            out = fn(*args)
        jax.block_until_ready(out)
        runs.append((time.perf_counter() - t) / inner)
    return compile_s, statistics.median(runs)


def bench_solver(solver: str, repeats: int) -> dict:
    from cbfkit_mj.controllers import evaluate_certificates
    from cbfkit_mj.qp import solve_qp

    ctrl, nominal, dynamics, barriers = build(solver)
    xs = states(BATCH)
    batched = jax.jit(jax.vmap(lambda x: ctrl(0.0, x)))
    c_b, t_b = _time(batched, (xs,), repeats, 5)
    single = jax.jit(ctrl)
    c_s, t_s = _time(single, (0.0, xs[0]), repeats, 200)
    out = {
        "solver": solver,
        "batched_us_per_call": t_b / BATCH * 1e6,
        "batched_compile_s": c_b,
        "single_us_per_call": t_s * 1e6,
        "single_compile_s": c_s,
    }
    if solver == "exact":

        def rows(x):
            u0 = nominal(0.0, x)[0]
            f, g = dynamics(x)
            r = evaluate_certificates(barriers, jnp.zeros(()), x, f, g)
            return u0, -r.lg, r.lf + r.cond

        rows_b = jax.jit(jax.vmap(rows))
        _, t_rows = _time(rows_b, (xs,), repeats, 5)
        u0, gm, hv = rows_b(xs)
        pm = jnp.diag(jnp.array([1.0, 0.1]))
        lim = jnp.array([1.0, jnp.pi])
        qp_b = jax.jit(jax.vmap(lambda u, G, h: solve_qp(pm, -(pm @ u), G, h, -lim, lim)))
        _, t_qp = _time(qp_b, (u0, gm, hv), repeats, 5)
        _, data = batched(xs)
        out.update(
            {
                "nominal_and_certificates_us_per_call": t_rows / BATCH * 1e6,
                "qp_only_us_per_call": t_qp / BATCH * 1e6,
                "infeasible_fraction": float(np.mean(np.asarray(data["status"]) == 1)),
            }
        )
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repeats (smoke run)")
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args()
    repeats = 3 if args.quick else 11
    results = {s: bench_solver(s, repeats) for s in ("exact", "qpax", "osqp")}
    ex = results["exact"]
    summary = {
        "batched_us_per_call": ex["batched_us_per_call"],
        "single_us_per_call": ex["single_us_per_call"],
        "target_batched_us": TARGET_US,
        "meets_target": ex["batched_us_per_call"] < TARGET_US,
        "speedup_vs_osqp_batched": results["osqp"]["batched_us_per_call"]
        / ex["batched_us_per_call"],
        "speedup_vs_qpax_batched": results["qpax"]["batched_us_per_call"]
        / ex["batched_us_per_call"],
    }
    report = {
        "benchmark": "controller",
        "work": "paper Listing 3 CBF-QP (rectified obstacle + speed limit, 2 inputs), float32",
        "batch": BATCH,
        "summary": summary,
        "solvers": results,
        "machine": {
            "platform": platform.platform(),
            "cpu_count": os.cpu_count(),
            "jax": jax.__version__,
            "backend": jax.default_backend(),
        },
        "repeats": repeats,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2))
    print(json.dumps(summary, indent=2))


if __name__ == "__main__":
    main()
