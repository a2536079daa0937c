"""MPC-CBF controller benchmark -> ``benchmarks/results/mpc.json``.

The problem: a planar double integrator (``n = 4``, ``m = 2``) driving past a disc obstacle,
``cbfkit_mj.planners.mpc.mpc_controller`` with one disc barrier, an input box, the qpax backend,
float32. For each horizon ``N`` (default 10, 20, 40; the QP has ``2 N`` variables, ``N`` CBF
rows and ``4 N`` box rows):

- ``single_ms``: one ``jit(controller)(t, x)`` call per step (median over ``--single`` states,
  each call waited for: dispatch included); ``compile_s``: its first call;
- ``batched_ms`` and ``batched_us_per_state``: ``jit(vmap(controller))`` over ``--batch``
  (default 256) states, best of ``--repeats`` calls;
- ``loadavg_1min`` before and after each measurement (the machine's load; compare figures of
  one run).

Accuracy: on ``--instances`` (default 100) random instances (random stable discrete linear
models, weights, a half-plane and a disc barrier, states; ``N = 10``) the condensed QP of
``mpc_qp`` is solved by the controller's backend and by quadprog, both in float64; reported:
``max |U - U_ref|_inf`` over the instances quadprog finds feasible, and the same for the float32
solve (``max_rel_dev_float32``) relative to ``1 + |U_ref|_inf``.

Usage (the recorded run disabled Eigen's multi-threading: with it, the batched qpax program
stalled intermittently on a loaded 2-core machine)::

    XLA_FLAGS=--xla_cpu_multi_thread_eigen=false JAX_PLATFORMS=cpu \\
        python benchmarks/bench_mpc.py [--horizons 10,20,40] [--batch 256]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import quadprog  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_hsr import _Clock  # noqa: E402
from bench_hsr import _machine as hsr_machine  # noqa: E402

from cbfkit_mj.certificates import circle_obstacle  # noqa: E402
from cbfkit_mj.planners.mpc import MPCConfig, mpc_controller, mpc_qp  # noqa: E402
from cbfkit_mj.qp import solve_qp  # noqa: E402
from cbfkit_mj.systems import double_integrator  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results" / "mpc.json"


def _config(horizon: int) -> MPCConfig:
    return MPCConfig(
        horizon=horizon,
        dt=0.1,
        Q=[1, 1, 0.2, 0.2],
        R=[0.1, 0.1],
        QN=[10, 10, 2, 2],
        u_min=-1.5,
        u_max=1.5,
        gamma=0.3,
        x_ref=[4.0, 0.0, 0.0, 0.0],
    )


def _states(batch: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    x = np.zeros((batch, 4), np.float32)
    x[:, 0] = rng.uniform(-1.0, 1.0, batch)
    x[:, 1] = rng.uniform(-1.0, 1.0, batch)
    x[:, 2:] = rng.uniform(-0.5, 0.5, (batch, 2))
    return x


def _block(x):
    return jax.tree.map(lambda a: a.block_until_ready(), x)


def bench_horizon(horizon: int, batch: int, n_single: int, repeats: int) -> dict:
    ctrl = mpc_controller(
        _config(horizon), double_integrator(2), [circle_obstacle([2.0, 0.15], 0.6)]
    )
    single = jax.jit(ctrl)
    xs = jnp.asarray(_states(max(batch, n_single), 0))
    t0 = time.perf_counter()
    _block(single(0.0, xs[0]))
    compile_s = time.perf_counter() - t0
    times = []
    with _Clock() as c_single:
        for i in range(n_single):
            t0 = time.perf_counter()
            _block(single(0.0, xs[i]))
            times.append(time.perf_counter() - t0)
    batched = jax.jit(jax.vmap(ctrl, in_axes=(None, 0)))
    xb = xs[:batch]
    t0 = time.perf_counter()
    _, data = _block(batched(0.0, xb))
    compile_b = time.perf_counter() - t0
    best = np.inf
    with _Clock() as c_batch:
        for _ in range(repeats):
            t0 = time.perf_counter()
            _block(batched(0.0, xb))
            best = min(best, time.perf_counter() - t0)
    status = np.asarray(data["status"])
    return {
        "horizon": horizon,
        "qp_variables": 2 * horizon,
        "qp_rows": horizon + 4 * horizon,
        "single_ms": 1e3 * statistics.median(times),
        "compile_s": compile_s,
        "batch": batch,
        "batched_ms": 1e3 * best,
        "batched_us_per_state": 1e6 * best / batch,
        "batched_compile_s": compile_b,
        "batched_status_counts": {
            str(k): int(v) for k, v in zip(*np.unique(status, return_counts=True), strict=True)
        },
        "loadavg_1min": {"single": list(c_single.load), "batched": list(c_batch.load)},
    }


def _quadprog(P, q, G, h, lb, ub):
    P, q, G, h, lb, ub = (np.array(a, float) for a in (P, q, G, h, lb, ub))
    eye = np.eye(len(q))
    A = np.concatenate([G, eye, -eye])
    b = np.concatenate([h, ub, -lb])
    try:
        return quadprog.solve_qp(P, -q, -A.T, -b, 0)[0]
    except ValueError:
        return None


def accuracy(instances: int, horizon: int = 10, seed: int = 1) -> dict:
    """float64 (and float32) deviation of the controller's QP backend from quadprog."""
    rng = np.random.default_rng(seed)
    cfg = MPCConfig(
        horizon=horizon, dt=0.1, Q=[1, 1, 0.5, 0.5], R=[0.3, 0.3], QN=[5, 5, 1, 1],
        u_min=-1.0, u_max=1.0, gamma=0.4, x_ref=[1.0, -1.0, 0.0, 0.0],
    )  # fmt: skip

    def build_and_solve(A, B, nrm, off, c, r, x):
        wall = lambda t, x: nrm @ x[:2] - off  # noqa: E731
        disc = lambda t, x: jnp.sum((x[:2] - c) ** 2) - r**2  # noqa: E731
        step = lambda x, u: A @ x + B @ u  # noqa: E731
        qp = mpc_qp(cfg, step, [wall, disc], 0.0, x)
        return qp, solve_qp(*qp[:6], backend=cfg.solver)

    args = []
    for _ in range(instances):
        A = np.eye(4) + 0.1 * rng.normal(size=(4, 4))
        A /= max(1.0, np.abs(np.linalg.eigvals(A)).max() / 1.02)
        nrm = rng.normal(size=2)
        args.append(
            (A, 0.2 * rng.normal(size=(4, 2)), nrm,
             float(rng.uniform(-1.5, -0.5)) * np.linalg.norm(nrm), rng.normal(size=2),
             rng.uniform(0.2, 0.6), rng.normal(size=4))
        )  # fmt: skip
    out = {"instances": instances, "horizon": horizon}
    with jax.enable_x64(True):
        f64 = jax.jit(build_and_solve)
        devs, refs, active = [], [], 0
        for a in args:
            qp, (U, _) = f64(*(jnp.asarray(v, jnp.float64) for v in a))
            ref = _quadprog(*qp[:6])
            refs.append(ref)
            if ref is not None:
                devs.append(float(np.abs(np.asarray(U) - ref).max()))
                active += int(np.any(np.asarray(qp.G) @ ref > np.asarray(qp.h) - 1e-7))
    out["feasible"] = len(devs)
    out["with_active_cbf_row"] = active
    out["max_abs_dev_float64"] = max(devs)
    f32 = jax.jit(build_and_solve)
    rel = []
    for a, ref in zip(args, refs, strict=True):
        if ref is None:
            continue
        _, (U, _) = f32(*(jnp.asarray(v, jnp.float32) for v in a))
        rel.append(float(np.abs(np.asarray(U, float) - ref).max() / (1 + np.abs(ref).max())))
    out["max_rel_dev_float32"] = max(rel)
    return out


def _machine() -> dict:
    """:func:`bench_hsr._machine` with the XLA flags and the load at the start."""
    return {
        **hsr_machine(),
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "loadavg_start": os.getloadavg()[0],
    }


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--horizons", default="10,20,40")
    p.add_argument("--batch", type=int, default=256)
    p.add_argument("--single", type=int, default=50)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--instances", type=int, default=100)
    p.add_argument("--out", default=str(RESULTS))
    args = p.parse_args(argv)
    machine = _machine()
    rows = []
    for hz in [int(h) for h in args.horizons.split(",") if h]:
        rows.append(bench_horizon(hz, args.batch, args.single, args.repeats))
        print(
            json.dumps({k: v for k, v in rows[-1].items() if not isinstance(v, dict)}), flush=True
        )
    acc = accuracy(args.instances)
    print(json.dumps(acc), flush=True)
    result = {
        "benchmark": "MPC-CBF controller (double integrator, one disc barrier, qpax, float32)",
        "command": "python benchmarks/bench_mpc.py " + " ".join(argv or sys.argv[1:]),
        "machine": machine,
        "results": rows,
        "accuracy_vs_quadprog": acc,
    }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    return result


if __name__ == "__main__":
    main()
