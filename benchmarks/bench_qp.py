"""Benchmark of the QP backends on CBF-QP-sized problems -> ``benchmarks/results/qp.json``.

Problems: ``m = 2`` inputs (the unicycle), ``k = 6`` random rows plus a box, float32, as the HSR
CBF-QP (four corridor rows, the future-focused CBF and the speed limit, with input limits);
about 40 % are infeasible. For each backend ("exact", the default; "qpax"; "osqp" = jaxopt OSQP
at its defaults, the CBFkit paper's solver):

- ``single_us``: one problem per call of ``jit(solve_qp)`` (median over ``--single`` problems,
  each call waited for: this includes the dispatch cost of one call);
- ``batched_us_per_qp``: ``jit(vmap(solve_qp))`` over ``--batch`` (default 1024) problems, best
  of ``--repeats`` calls, divided by the batch size; ``compile_s``: its first call;
- accuracy on the feasible problems against quadprog in float64,
  ``|u - u_ref|_inf / (1 + |u_ref|_inf)`` (max, p99, median, share above 1e-6 and 1e-3), and
  status counts;
- on the infeasible problems: the share flagged ``INFEASIBLE`` and the fallback's excess
  violation ``(max(G u - h) - t*) / (1 + max|h|)`` against the least violation ``t*`` of the LP
  ``min t s.t. G u - t <= h, box`` (scipy HiGHS);
- ``any_nan``.

``ratio_osqp_over_exact_batched`` is the speed-up of the default solver over OSQP, batched
(target >= 20); ratios are taken within one run, so a busy machine scales both sides. Also
times the exact solver with ``m = 3`` (a CBF-CLF-QP with its slack) and ``k = 5``, and
(``exact_active_share``) its two stages against enumerating every problem on batches where a
given share of the problems has an active row (:func:`bench_active_share`). Run::

    JAX_PLATFORMS=cpu python benchmarks/bench_qp.py [--batch 1024] [--single 200] [--out PATH]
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
from scipy.optimize import linprog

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
    """float64 solution, or None where quadprog finds the QP infeasible."""
    m = P.shape[0]
    A = np.concatenate([G, np.eye(m), -np.eye(m)]).astype(float)
    b = np.concatenate([h, ub, -lb]).astype(float)
    try:
        return quadprog.solve_qp(P.astype(float), -q.astype(float), -A.T, -b, 0)[0]
    except ValueError:
        return None


def least_violation(G, h, lb, ub) -> float:
    """``t* = min t s.t. G u - t <= h, lb <= u <= ub`` by HiGHS."""
    k, m = G.shape
    res = linprog(
        np.r_[np.zeros(m), 1.0],
        A_ub=np.c_[G, -np.ones(k)].astype(float),
        b_ub=h.astype(float),
        bounds=[(float(lb[i]), float(ub[i])) for i in range(m)] + [(None, None)],
        method="highs",
    )
    return float(res.x[-1])


def _block(x):
    return jax.tree.map(lambda a: a.block_until_ready(), x)


def _time_batched(fn, args, repeats: int) -> tuple[float, float, tuple]:
    t0 = time.perf_counter()
    out = _block(fn(*args))
    compile_s = time.perf_counter() - t0
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = _block(fn(*args))
        best = min(best, time.perf_counter() - t0)
    return compile_s, best, out


def accuracy(data, refs, t_star, u, status) -> dict:
    """Accuracy on feasible problems, flags and fallback excess on infeasible ones."""
    u = np.asarray(u, float)
    st = np.asarray(status.status)
    feasible = np.array([r is not None for r in refs])
    errs = np.array(
        [
            np.max(np.abs(u[i] - r)) / (1 + np.max(np.abs(r)))
            for i, r in enumerate(refs)
            if r is not None
        ]
    )
    G, h = data[2].astype(float), data[3].astype(float)
    excess = np.array(
        [
            (np.max(G[i] @ u[i] - h[i]) - t_star[i]) / (1 + np.max(np.abs(h[i])))
            for i in np.flatnonzero(~feasible)
        ]
    )
    return {
        "n_feasible": int(feasible.sum()),
        "max_rel_err": float(errs.max()),
        "p99_rel_err": float(np.quantile(errs, 0.99)),
        "median_rel_err": float(np.median(errs)),
        "share_above_1e-6": float(np.mean(errs > 1e-6)),
        "share_above_1e-3": float(np.mean(errs > 1e-3)),
        "status_on_feasible": {
            "solved": int(np.sum(st[feasible] == SOLVED)),
            "other": int(np.sum(st[feasible] != SOLVED)),
        },
        "n_infeasible": int((~feasible).sum()),
        "share_infeasible_flagged": float(np.mean(st[~feasible] == INFEASIBLE))
        if excess.size
        else None,
        "fallback_excess_violation_max": float(excess.max()) if excess.size else None,
        "fallback_excess_violation_median": float(np.median(excess)) if excess.size else None,
        "any_nan": bool(np.any(~np.isfinite(u))),
    }


def bench_backend(backend: str, data, refs, t_star, n_single: int, repeats: int) -> dict:
    batch = data[0].shape[0]
    single = jax.jit(lambda *a: solve_qp(*a, backend=backend))
    batched = jax.jit(lambda *a: solve_qp_batched(*a, backend=backend))
    args = [jnp.asarray(a) for a in data]
    compile_s, best, (u, status) = _time_batched(batched, args, repeats)

    _block(single(*[a[0] for a in args]))
    singles = [[a[i % batch] for a in args] for i in range(n_single)]
    times = []
    for x in singles:
        t0 = time.perf_counter()
        _block(single(*x))
        times.append(time.perf_counter() - t0)
    return {
        "backend": backend,
        "compile_s": round(compile_s, 3),
        "single_us": round(1e6 * float(np.median(times)), 2),
        "single_us_mean": round(1e6 * float(np.mean(times)), 2),
        "batched_us_per_qp": round(1e6 * best / batch, 3),
        "batched_total_ms": round(1e3 * best, 3),
        "max_iterations": int(np.max(np.asarray(status.iterations))),
        "accuracy": accuracy(data, refs, t_star, u, status),
    }


def bench_exact_m3(batch: int, repeats: int) -> dict:
    """The exact solver with three variables (``m = 3``, ``k = 5``): time and accuracy."""
    data = make_problems(batch, 3, 5, seed=3)
    refs = [quadprog_reference(*(a[i] for a in data)) for i in range(batch)]
    t_star = [
        np.nan if r is not None else least_violation(data[2][i], data[3][i], data[4][i], data[5][i])
        for i, r in enumerate(refs)
    ]
    args = [jnp.asarray(a) for a in data]
    batched = jax.jit(lambda *a: solve_qp_batched(*a, backend="exact"))
    compile_s, best, (u, status) = _time_batched(batched, args, repeats)
    return {
        "m": 3,
        "k": 5,
        "compile_s": round(compile_s, 3),
        "batched_us_per_qp": round(1e6 * best / batch, 3),
        "accuracy": accuracy(data, refs, t_star, u, status),
    }


def bench_active_share(batch: int, repeats: int, shares=(0.0, 0.15, 0.25, 0.5, 1.0)) -> list:
    """The exact solver's two stages against enumerating every problem, same run, same batch:
    batches in which a share of the problems have an unconstrained minimiser outside the box
    (an active row, as a CBF-QP near an obstacle) and the others strictly inside every row (no
    barrier active). ``two_stage_us_per_qp`` / ``enumerate_all_us_per_qp``: best of ``repeats``
    calls over the batch size; ``same_answers``: the two agree bit for bit."""
    from cbfkit_mj.qp import exact

    rng = np.random.default_rng(5)
    lim = np.array([1.0, 2.0], np.float32)
    rows = []
    for share in shares:
        G = rng.normal(size=(batch, 6, 2)).astype(np.float32)
        h = rng.uniform(3.0, 4.0, size=(batch, 6)).astype(np.float32)
        q = rng.uniform(-0.2, 0.2, size=(batch, 2)).astype(np.float32)
        hard = rng.choice(batch, size=int(round(share * batch)), replace=False)
        sign = rng.choice([-1.0, 1.0], hard.size)
        q[hard, 0] = (sign * rng.uniform(1.5, 3.0, hard.size)).astype(np.float32)
        h[hard, 0] = rng.uniform(-0.5, 0.5, hard.size).astype(np.float32)
        P = np.tile(np.eye(2, dtype=np.float32), (batch, 1, 1))
        lb, ub = np.tile(-lim, (batch, 1)), np.tile(lim, (batch, 1))
        args = [jnp.asarray(a) for a in (P, q, G, h, lb, ub)]
        row = {"share_active": share}
        outs = {}
        for name, split_min in (("two_stage", exact.SPLIT_MIN_BATCH), ("enumerate_all", 1 << 62)):
            saved, exact.SPLIT_MIN_BATCH = exact.SPLIT_MIN_BATCH, split_min
            try:
                fn = jax.jit(lambda *a: solve_qp_batched(*a, backend="exact"))
                compile_s, best, (u, _) = _time_batched(fn, args, repeats)
            finally:
                exact.SPLIT_MIN_BATCH = saved
            row[f"{name}_us_per_qp"] = round(1e6 * best / batch, 3)
            row[f"{name}_compile_s"] = round(compile_s, 2)
            outs[name] = np.asarray(u)
        row["same_answers"] = bool(np.array_equal(outs["two_stage"], outs["enumerate_all"]))
        row["speedup"] = round(row["enumerate_all_us_per_qp"] / row["two_stage_us_per_qp"], 2)
        print(json.dumps(row), flush=True)
        rows.append(row)
    return rows


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=1024)
    parser.add_argument("--k", type=int, default=6, help="rows besides the box")
    parser.add_argument("--single", type=int, default=200, help="problems timed one by one")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--backends", default="exact,qpax,osqp")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args(argv)

    load0 = os.getloadavg()
    data = make_problems(args.batch, 2, args.k, seed=0)
    refs = [quadprog_reference(*(a[i] for a in data)) for i in range(args.batch)]
    t_star = [
        np.nan if r is not None else least_violation(data[2][i], data[3][i], data[4][i], data[5][i])
        for i, r in enumerate(refs)
    ]
    results = {}
    for backend in args.backends.split(","):
        results[backend] = bench_backend(backend, data, refs, t_star, args.single, args.repeats)
        print(json.dumps(results[backend]), flush=True)
    out = {
        "benchmark": "qp",
        "problem": {
            "m": 2,
            "k": args.k,
            "box": True,
            "dtype": "float32",
            "batch": args.batch,
            "n_infeasible": int(sum(r is None for r in refs)),
            "seed": 0,
        },
        "backends": results,
        "exact_m3": bench_exact_m3(args.batch, args.repeats) if "exact" in results else None,
        "exact_active_share": (
            bench_active_share(args.batch, args.repeats) if "exact" in results else None
        ),
        "machine": {
            "jax": jax.__version__,
            "device": str(jax.devices()[0]),
            "platform": platform.platform(),
            "cpu_count": os.cpu_count(),
            "loadavg_start": load0,
            "loadavg_end": os.getloadavg(),
        },
        "date": time.strftime("%Y-%m-%d %H:%M:%S"),
    }
    if "exact" in results:
        ex = results["exact"]
        for other in ("osqp", "qpax"):
            if other in results:
                out[f"ratio_{other}_over_exact_batched"] = round(
                    results[other]["batched_us_per_qp"] / ex["batched_us_per_qp"], 2
                )
                out[f"ratio_{other}_over_exact_single"] = round(
                    results[other]["single_us"] / ex["single_us"], 2
                )
        out["target_ratio_osqp_over_exact_batched"] = 20
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=2) + "\n")
    print(json.dumps({k: v for k, v in out.items() if k.startswith("ratio")}))
    return out


if __name__ == "__main__":
    main()
