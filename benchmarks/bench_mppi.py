"""MPPI-CBF on the paper's reach-avoid unicycle: steps to the goal against the CBF-CLF-QP, a
Monte Carlo as one compiled program, and the controller's time per step.

The scenario of ``examples/unicycle_reach_avoid.py`` (Listings 1-4): dynamic unicycle
``x = [px, py, v, theta]``, ``u = [a, omega]``, from ``(2, 2)`` heading ``-3 pi / 4`` to the goal
``(-2, -2)``, obstacle centre ``(0.9, 1.0)`` radius 0.5 m, ``|v| <= 1`` m/s, ``dt = 0.01`` s,
10 s; the same barriers (obstacle rectified with roots ``-1`` and ``alpha = 10``, speed with
``alpha = 1``), limits ``|a| <= 1``, ``|omega| <= pi`` and QP weight ``diag(1, 0.1)``.

- ``baseline``: the example's CBF-CLF-QP (proportional nominal) through ``simulator.execute``;
- ``mppi_cbf``: MPPI (planning step 0.05 s, horizon 1.5 s, replanned every 5 steps) on a
  time-to-reach cost (:func:`~cbfkit_mj.planners.mppi_costs.first_passage_cost`), its rollouts
  moved through closed-form projections onto the QP's CBF half-spaces
  (:func:`~cbfkit_mj.planners.mppi_costs.cbf_projection_filter`) and paying for the obstacle
  barrier (``h < 0`` and the discrete CBF condition), its input filtered by the same CBF-QP at
  every step (see :func:`planner`); steps to the goal (first step within ``--goal-tol`` m) over
  ``--keys`` keys, min barrier;
- ``monte_carlo``: ``--trials`` trials (initial position perturbed uniformly by +-0.1 m, heading
  by +-0.1 rad, one key each) as one ``jit(vmap(simulate_mppi))``, ``--mc-samples`` samples;
  compile and run time, goal rate, min barrier;
- ``controller_step``: one MPPI-CBF step (plan + QP filter) at 256/1024/4096 samples, single and
  ``vmap``-ed over 64 states.

The machine's load average is recorded around every timing (``loadavg_1min``). Runs on CPU and,
unchanged, on a GPU (the device is recorded).

Usage::

    python benchmarks/bench_mppi.py                       # writes benchmarks/results/mppi.json
    python benchmarks/bench_mppi.py --trials 100 --out /tmp/mppi.json
    python benchmarks/bench_mppi.py --only steps            # baseline and single runs, no file
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_hsr import _Clock, _machine  # noqa: E402

from cbfkit_mj import simulator  # noqa: E402
from cbfkit_mj.certificates import (  # noqa: E402
    certificate_package,
    circle_obstacle,
    concatenate_certificates,
    linear_class_k,
    rectify_relative_degree,
    speed_limit,
)
from cbfkit_mj.controllers import vanilla_cbf_clf_qp_controller  # noqa: E402
from cbfkit_mj.estimators import naive  # noqa: E402
from cbfkit_mj.integration import forward_euler  # noqa: E402
from cbfkit_mj.planners import MPPIConfig, mppi_cbf, simulate_mppi  # noqa: E402
from cbfkit_mj.planners.mppi_costs import first_passage_cost  # noqa: E402
from cbfkit_mj.sensors import perfect  # noqa: E402
from cbfkit_mj.systems import dynamic_unicycle  # noqa: E402
from cbfkit_mj.systems.unicycle import dynamic_goal_controller  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"
OBSTACLE = (0.9, 1.0, 0.5)
GOAL = (-2.0, -2.0)
X0 = (2.0, 2.0, 0.0, -3 * np.pi / 4)
LIMITS = (1.0, np.pi)
DT, STEPS = 0.01, 1000
P_MAT = np.diag([1.0, 0.1])


def scenario() -> dict:
    """Dynamics, the Listing 3 barriers (for the QP) and the plain obstacle barrier."""
    dyn = dynamic_unicycle()
    obstacle = rectify_relative_degree(
        circle_obstacle(OBSTACLE[:2], OBSTACLE[2]), dyn, 4, roots=-jnp.ones(2)
    )
    speed = certificate_package(speed_limit, n=4)
    barriers = concatenate_certificates(
        obstacle(certificate_conditions=linear_class_k(10.0)),
        speed(certificate_conditions=linear_class_k(1.0), v_max=1.0),
    )
    return {
        "dynamics": dyn,
        "qp_barriers": barriers,
        "h": circle_obstacle(OBSTACLE[:2], OBSTACLE[2]),
    }


def planner(sc: dict, samples: int, goal_radius: float = 0.08):
    """MPPI-CBF for the reach task: reach the goal as early as possible, the obstacle and the
    speed limit left to the barriers.

    - Cost (:func:`~cbfkit_mj.planners.mppi_costs.first_passage_cost`, ``d = |p - goal|`` [m]):
      until a rollout first comes within ``goal_radius`` (0.08 m, inside the 0.1 m tolerance)
      each planning step costs ``1 + 5 d``; a rollout that has not arrived pays ``25 d_H`` at
      the horizon's end; ``0.01 |u|^2`` per step; after the arrival only ``0.5 d`` per step
      (a tenth of the approach weight: it keeps the unicycle near the goal afterwards, too
      little to make the plan brake before it). Plus ``mppi_cbf``'s obstacle penalty on
      ``h = |p - c|^2 - r^2`` (``1e3`` per unit of ``h < 0``, ``1e2`` per unit of violation
      of ``h_{k+1} >= 0.5 h_k``).
    - Rollouts (``filter_rollouts``): each rollout input is projected onto the half-spaces of
      the QP's two CBF conditions (Listing 3's barriers, ``P = diag(1, 0.1)``), so the rollouts
      move as the filtered plant does: their speed tends to 1 m/s as ``a <= (1 - v^2) / (2 v)``
      allows instead of growing past it, and they turn away from the disc early, as the
      rectified barrier ``dh/dt + h >= 0`` requires. The applied input is the QP's.
    - Sampling: 1.5 s horizon (30 steps of 0.05 s), replanned every 5 simulation steps,
      temperature 0.5 (units of the cost), input noise std ``(0.5 m/s^2, 0.3 rad/s)``, first
      warm start full throttle straight ahead.
    """
    goal = jnp.asarray(GOAL)

    def dist(x):
        return jnp.sqrt(jnp.sum((x[:2] - goal) ** 2) + 1e-12)

    cost = first_passage_cost(
        dist,
        goal_radius,
        distance_weight=5.0,
        time_weight=1.0,
        terminal_weight=25.0,
        r=[0.01, 0.01],
        hold_weight=0.5,
    )
    cfg = MPPIConfig(
        num_samples=samples,
        horizon=30,
        temperature=0.5,
        control_limits=LIMITS,
        dt=0.05,
        noise_std=(0.5, 0.3),
        control_cost=0.0,
    )
    plan0 = jnp.tile(jnp.array([1.0, 0.0]), (cfg.horizon, 1))
    return mppi_cbf(
        cfg,
        sc["dynamics"],
        cost,
        sc["h"],
        qp_barriers=sc["qp_barriers"],
        gamma=0.5,
        p_mat=P_MAT,
        filter_rollouts=True,
        initial_plan=plan0,
    )


def h_obstacle(x: np.ndarray) -> np.ndarray:
    return (x[..., 0] - OBSTACLE[0]) ** 2 + (x[..., 1] - OBSTACLE[1]) ** 2 - OBSTACLE[2] ** 2


def steps_to_goal(x: np.ndarray, tol: float) -> np.ndarray:
    """First step (1-based: row ``k`` is the state after step ``k + 1``) within ``tol`` m, or -1."""
    d = np.hypot(x[..., 0] - GOAL[0], x[..., 1] - GOAL[1])
    hit = d <= tol
    return np.where(hit.any(-1), hit.argmax(-1) + 1, -1)


def baseline(sc: dict, tol: float) -> dict:
    ctrl = vanilla_cbf_clf_qp_controller(
        jnp.asarray(LIMITS),
        dynamic_goal_controller(kp=1.0, xg=GOAL[0], yg=GOAL[1]),
        sc["dynamics"],
        sc["qp_barriers"],
        p_mat=jnp.asarray(P_MAT),
    )
    args = (DT, STEPS, sc["dynamics"], forward_euler, ctrl, perfect, naive)
    x = simulator.execute(jnp.asarray(X0), *args)[0]
    with _Clock() as c:
        x = simulator.execute(jnp.asarray(X0), *args)[0]
    return {
        "steps_to_goal": int(steps_to_goal(x, tol)),
        "min_h_obstacle": float(h_obstacle(x).min()),
        "max_speed": float(np.abs(x[:, 2]).max()),
        "final_goal_distance": float(np.hypot(*(x[-1, :2] - np.asarray(GOAL)))),
        "run_s": c.wall,
        "loadavg_1min": list(c.load),
    }


def single_runs(sc: dict, samples: int, n_keys: int, tol: float) -> dict:
    pl = planner(sc, samples)
    run = jax.jit(jax.vmap(lambda k: simulate_mppi(pl, jnp.asarray(X0), k, STEPS, DT)))
    keys = jax.random.split(jax.random.PRNGKey(0), n_keys)
    with _Clock() as c:
        tr = jax.block_until_ready(run(keys))
    x = np.asarray(tr.x)
    steps = steps_to_goal(x, tol)
    return {
        "samples": samples,
        "keys": n_keys,
        "steps_to_goal": steps.tolist(),
        "steps_to_goal_median": float(np.median(steps[steps > 0])) if (steps > 0).any() else None,
        "goal_rate": float(np.mean(steps > 0)),
        "min_h_obstacle": float(h_obstacle(x).min()),
        "max_speed": float(np.abs(x[..., 2]).max()),
        "final_goal_distance_max": float(
            np.hypot(x[:, -1, 0] - GOAL[0], x[:, -1, 1] - GOAL[1]).max()
        ),
        "qp_status_nonzero_steps": int(np.sum(np.asarray(tr.filter_data["qp_status"]) != 0)),
        "mppi_status_nonzero": int(np.sum(np.asarray(tr.plan_data["status"]) != 0)),
        "compile_and_run_s": c.wall,
        "loadavg_1min": list(c.load),
    }


def monte_carlo(sc: dict, samples: int, trials: int, tol: float) -> dict:
    pl = planner(sc, samples)
    rng = np.random.default_rng(0)
    x0s = np.tile(np.asarray(X0), (trials, 1))
    x0s[:, :2] += rng.uniform(-0.1, 0.1, (trials, 2))
    x0s[:, 3] += rng.uniform(-0.1, 0.1, trials)
    keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.PRNGKey(1), i))(jnp.arange(trials))
    fn = jax.jit(jax.vmap(lambda x0, k: simulate_mppi(pl, x0, k, STEPS, DT).x))
    x0j = jnp.asarray(x0s, jnp.float32)
    with _Clock() as cc:
        compiled = fn.lower(x0j, keys).compile()
    with _Clock() as c:
        x = np.asarray(jax.block_until_ready(compiled(x0j, keys)))
    steps = steps_to_goal(x, tol)
    h = h_obstacle(x).min(axis=1)
    return {
        "trials": trials,
        "samples": samples,
        "perturbation": "position +-0.1 m, heading +-0.1 rad (uniform), one key per trial",
        "compile_s": cc.wall,
        "run_s": c.wall,
        "env_steps_per_s": trials * STEPS / c.wall,
        "goal_rate": float(np.mean(steps > 0)),
        "steps_to_goal_mean": float(steps[steps > 0].mean()) if (steps > 0).any() else None,
        "steps_to_goal_max": int(steps.max()),
        "min_h_obstacle": float(h.min()),
        "trials_below_zero": int(np.sum(h < 0)),
        "max_speed": float(np.abs(x[..., 2]).max()),
        "loadavg_1min": list(c.load),
    }


def controller_step(sc: dict, samples: int, batch: int, repeats: int) -> dict:
    pl = planner(sc, samples)
    rng = np.random.default_rng(1)
    xs = np.tile(np.asarray(X0), (batch, 1))
    xs[:, :2] += rng.uniform(-0.5, 0.5, (batch, 2))
    xs = jnp.asarray(xs, jnp.float32)
    plans = jnp.tile(pl.initial_plan[None], (batch, 1, 1))
    keys = jax.random.split(jax.random.PRNGKey(2), batch)
    if batch == 1:
        fn = jax.jit(lambda p, x, k: pl.step(p[0], 0.0, x[0], k[0])[0])
    else:
        fn = jax.jit(jax.vmap(lambda p, x, k: pl.step(p, 0.0, x, k)[0]))
    jax.block_until_ready(fn(plans, xs, keys))
    times = []
    with _Clock() as c:
        for _ in range(repeats):
            t0 = time.perf_counter()
            jax.block_until_ready(fn(plans, xs, keys))
            times.append(time.perf_counter() - t0)
    best = min(times)
    return {
        "samples": samples,
        "batch": batch,
        "ms_per_call_median": 1e3 * float(np.median(times)),
        "ms_per_call_min": 1e3 * best,
        "us_per_state_min": 1e6 * best / batch,
        "loadavg_1min": list(c.load),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument(
        "--out",
        default=None,
        help="result file (default benchmarks/results/mppi.json; none with --only)",
    )
    p.add_argument(
        "--only",
        choices=("steps", "monte_carlo"),
        default=None,
        help="run only the baseline and the single runs (steps) or only the Monte Carlo",
    )
    p.add_argument("--samples", type=int, default=1024, help="MPPI samples of the single runs")
    p.add_argument("--keys", type=int, default=8, help="keys of the single runs")
    p.add_argument("--trials", type=int, default=1000)
    p.add_argument("--mc-samples", type=int, default=128)
    p.add_argument("--goal-tol", type=float, default=0.1)
    p.add_argument("--step-samples", default="256,1024,4096")
    p.add_argument("--repeats", type=int, default=10)
    args = p.parse_args(argv)
    if min(args.samples, args.keys, args.trials, args.mc_samples, args.repeats) < 1:
        p.error("--samples, --keys, --trials, --mc-samples and --repeats must be >= 1")
    sc = scenario()
    machine = {**_machine(), "loadavg_start": list(os.getloadavg())}
    machine["device"] = str(jax.devices()[0])
    result: dict = {
        "benchmark": "MPPI-CBF on the reach-avoid unicycle (paper Listings 1-4)",
        "command": "python benchmarks/bench_mppi.py " + " ".join(argv or sys.argv[1:]),
        "machine": machine,
        "goal_tol_m": args.goal_tol,
    }
    if args.only in (None, "steps"):
        result["baseline_cbf_clf_qp"] = baseline(sc, args.goal_tol)
        print(json.dumps(result["baseline_cbf_clf_qp"]), flush=True)
        result["mppi_cbf"] = single_runs(sc, args.samples, args.keys, args.goal_tol)
        base = result["baseline_cbf_clf_qp"]["steps_to_goal"]
        steps = result["mppi_cbf"]["steps_to_goal"]
        result["mppi_cbf"]["fewer_steps_than_baseline_every_key"] = bool(
            base > 0 and all(0 < k < base for k in steps)
        )
        print(json.dumps(result["mppi_cbf"]), flush=True)
    if args.only is None:
        result["controller_step"] = []
        for s in (int(v) for v in args.step_samples.split(",") if v):
            for b in (1, 64):
                row = controller_step(sc, s, b, args.repeats)
                print(json.dumps(row), flush=True)
                result["controller_step"].append(row)
    if args.only in (None, "monte_carlo"):
        result["monte_carlo"] = monte_carlo(sc, args.mc_samples, args.trials, args.goal_tol)
        print(json.dumps(result["monte_carlo"]), flush=True)
    result["machine"]["loadavg_end"] = list(os.getloadavg())
    if args.out is None and args.only is not None:
        return 0
    out = Path(args.out or RESULTS / "mppi.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
