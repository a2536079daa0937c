"""Benchmark of the QP backends on CBF-QP-sized problems -> benchmarks/results/qp.json.

Problems: ``m = 2`` inputs (the unicycle), ``k = 5`` random rows plus a box (as a CBF-CLF-QP with
a few barriers and input limits), float32; about a quarter are infeasible. For each backend
("exact", "qpax", "osqp" = jaxopt OSQP at its defaults, the CBFkit paper's solver):

- ``single_us``: one problem per call under ``jit`` (median over ``--single`` problems);
- ``batched_us_per_qp``: ``jit(vmap)`` over a batch of ``--batch`` (default 1024) problems,
  best of ``--repeats`` runs, divided by the batch size;
- accuracy against quadprog in float64 on the feasible problems:
  ``|u - u_ref|_inf / (1 + |u_ref|_inf)`` (max, p99, median, share above 1e-3), and status counts
  (infeasible problems: how many each backend flags);
- ``compile_s``: first-call time of the batched function.

``ratio_osqp_over_exact_batched`` is the speed-up of the default solver over OSQP, batched
(target >= 20). Also times the exact solver with ``m = 3``. Run:
``JAX_PLATFORMS=cpu python benchmarks/bench_qp.py [--batch 1024] [--out PATH]``.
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
import quadprog

from cbfkit_mj.qp import INFEASIBLE, SOLVED, solve_qp, solve_qp_batched

RESULTS = Path(__file__).resolve().parent / "results" / "qp.json"


def make_problems(n: int, m: int, k: int, seed: int) -> tuple[np.ndarray, ...]:
    """``n`` random QPs: ``P (n,m,m) q (n,m) G (n,k,m) h (n,k) lb ub (n,m)``, float32-exact."""
    rng = np.random.default_rng(seed)
    L = rng.normal(size=(n, m, m))
    P = L @ np.swapaxes(L, 1, 2) + rng.uniform(0.05, 1.0, size=(n, 1, 1)) * np.eye(m)
    q = rng.normal(size=(n, m)) * rng.choice([0.3, 1.0, 3.0], size=(n, 1))
    G = rng.normal(size=(n, k, m))
    h = rng.normal(size=(n, k)) + rng.uniform(0.0, 1.5, size=(n, 1))
    half = rng.uniform(0.2, 2.0, size=(n, m))
    centre = rng.normal(size=(n, m)) * 0.3
    data = (P, q, G, h, centre - half, centre + half)
    return tuple(np.asarray(a, np.float32) for a in data)


def quadprog_reference(P, q, G, h, lb, ub) -> np.ndarray | None:
    m = P.shape[0]
    A = np.concatenate([G, np.eye(m), -np.eye(m)]).astype(float)
    b = np.concatenate([h, ub, -lb]).astype(float)
    try:
        return quadprog.solve_qp(P.astype(float), -q.astype(float), -A.T, -b, 0)[0]
    except ValueError:
        return None


def _block(x):
    return jax.tree.map(lambda a: a.block_until_ready(), x)


def bench_backend(backend: str, data, refs, n_single: int, repeats: int) -> dict:
    batch = data[0].shape[0]
    single = jax.jit(lambda *a: solve_qp(*a, backend=backend))
    batched = jax.jit(lambda *a: solve_qp_batched(*a, backend=backend))
    args = [jnp.asarray(a) for a in data]

    t0 = time.perf_counter()
    _block(batched(*args))
    compile_s = time.perf_counter() - t0
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        u, status = _block(batched(*args))
        best = min(best, time.perf_counter() - t0)

    one = [a[0] for a in args]
    _block(single(*one))
    times = []
    for i in range(n_single):
        x = [a[i % batch] for a in args]
        t0 = time.perf_counter()
        _block(single(*x))
        times.append(time.perf_counter() - t0)

    u = np.asarray(u, float)
    st = np.asarray(status.status)
    feasible = np.array([r is not None for r in refs])
    errs = np.array([np.max(np.abs(u[i] - r)) / (1 + np.max(np.abs(r)))
                     for i, r in enumerate(refs) if r is not None])
    return {
        "backend": backend,
        "compile_s": round(compile_s, 3),
        "single_us": round(1e6 * float(np.median(times)), 2),
        "single_us_mean": round(1e6 * float(np.mean(times)), 2),
        "batched_us_per_qp": round(1e6 * best / batch, 3),
        "batched_total_ms": round(1e3 * best, 3),
        "accuracy": {
            "n_feasible": int(feasible.sum()),
            "max_rel_err": float(errs.max()),
            "p99_rel_err": float(np.quantile(errs, 0.99)),
            "median_rel_err": float(np.median(errs)),
            "share_above_1e-3": float(np.mean(errs > 1e-3)),
            "any_nan": bool(np.any(~np.isfinite(u))),
        },
        "status_on_feasible": {"solved": int(np.sum(st[feasible] == SOLVED)),
                               "other": int(np.sum(st[feasible] != SOLVED))},
        "status_on_infeasible": {"infeasible": int(np.sum(st[~feasible] == INFEASIBLE)),
                                 "other": int(np.sum(st[~feasible] != INFEASIBLE))},
        "max_iterations": int(np.max(np.asarray(status.iterations))),
    }


def bench_exact_m3(batch: int, repeats: int) -> dict:
    data = make_problems(batch, 3, 5, seed=3)
    args = [jnp.asarray(a) for a in data]
    batched = jax.jit(lambda *a: solve_qp_batched(*a, backend="exact"))
    t0 = time.perf_counter()
    _block(batched(*args))
    compile_s = time.perf_counter() - t0
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        _block(batched(*args))
        best = min(best, time.perf_counter() - t0)
    return {"m": 3, "k": 5, "compile_s": round(compile_s, 3),
            "batched_us_per_qp": round(1e6 * best / batch, 3)}


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=1024)
    parser.add_argument("--single", type=int, default=200, help="problems timed one by one")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--backends", default="exact,qpax,osqp")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args(argv)

    data = make_problems(args.batch, 2, 5, seed=0)
    refs = [quadprog_reference(*(a[i] for a in data)) for i in range(args.batch)]
    results = {}
    for backend in args.backends.split(","):
        results[backend] = bench_backend(backend, data, refs, args.single, args.repeats)
        print(json.dumps(results[backend]))
    out = {
        "problem": {"m": 2, "k": 5, "box": True, "dtype": "float32", "batch": args.batch,
                    "n_infeasible": int(sum(r is None for r in refs))},
        "backends": results,
        "exact_m3": bench_exact_m3(args.batch, args.repeats),
        "machine": {"jax": jax.__version__, "device": str(jax.devices()[0]),
                    "platform": platform.platform(), "cpu_count": os.cpu_count(),
                    "load_avg_1min": os.getloadavg()[0]},
        "date": time.strftime("%Y-%m-%d %H:%M:%S"),
    }
    if "exact" in results and "osqp" in results:
        out["ratio_osqp_over_exact_batched"] = round(
            results["osqp"]["batched_us_per_qp"] / results["exact"]["batched_us_per_qp"], 2)
        out["ratio_osqp_over_exact_single"] = round(
            results["osqp"]["single_us"] / results["exact"]["single_us"], 2)
        out["target_ratio_batched"] = 20
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=2) + "\n")
    print(json.dumps({k: v for k, v in out.items() if k.startswith("ratio")}))
    return out


if __name__ == "__main__":
    main()
