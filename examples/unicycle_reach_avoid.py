"""The CBFkit paper's example (Listings 1-4), end to end, with ``cbfkit`` -> ``cbfkit_mj``.

A dynamic (acceleration-input) unicycle ``x = [px, py, v, theta]``, ``u = [a, omega]`` drives
from ``(2, 2)`` to the goal ``(-2, -2)`` past a circular obstacle (centre ``(0.9, 1.0)``,
radius 0.5 m) under a speed limit ``|v| <= 1`` m/s:

1. Listing 1: ``codegen`` writes the model package (plant, nominal controller, two barriers)
   into ``<models-dir>/models/accel_unicycle`` (a temporary folder unless ``--models-dir``).
2. Listing 2: the package is imported (``import models.accel_unicycle as unicycle``).
3. Listing 3: the obstacle barrier (relative degree 2) is rectified, the barriers are
   concatenated and the CBF-QP controller is built.
4. Listing 4: ``simulator.execute`` runs 10 s at ``dt = 0.01`` s.

Then it plots the path, the states, the inputs (QP vs nominal) and the barrier values into
``--out`` (PNG files, headless) and writes ``summary.json``. Exit status: 0 if the run stayed
safe (obstacle and speed barriers ``>= 0`` at every step, up to ``--tol``) with every QP solved;
1 otherwise; 2 for bad arguments.

Run: ``python examples/unicycle_reach_avoid.py --out out/unicycle_reach_avoid``.
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

OBSTACLE = (0.9, 1.0, 0.5)  # xo, yo, r [m] (Listing 3)
GOAL = (-2.0, -2.0)  # xg, yg [m] (Listing 2)
SPEED_LIMIT = 1.0  # l [m/s] (Listing 3)


def listing_1(directory: Path) -> Path:
    """Listing 1: generate the model package under ``directory`` (``.../models``)."""
    from cbfkit_mj.codegen.generate_model import generate_model

    def compute_theta_d(x, y, th):
        thd = f"arctan2(yg - {y}, xg - {x})"
        return f"{th} + arctan2(sin({thd} - {th}), cos({thd} - {th}))"

    params = {}
    x, y, v, th = "x[0]", "x[1]", "x[2]", "x[3]"
    drift = [f"{v} * cos({th})", f"{v} * sin({th})", "0", "0"]
    control_mat = ["[0, 0]", "[0, 0]", "[1, 0]", "[0, 1]"]
    barriers = [f"({x} - xo)**2 + ({y} - yo)**2 - r**2", f"l**2 - {v}**2"]
    params["cbf"] = [{"xo: float": 1.0, "yo: float": 1.0, "r: float": 1.0}, {"l: float": 1.0}]
    u_nom = f"kp * (norm([{x} - xg, {y} - yg]) - {v}), kp * ({compute_theta_d(x, y, th)} - {th})"
    params["controller"] = {"kp: float": 1.0, "xg: float": 1.0, "yg: float": 1.0}

    return generate_model(
        directory=directory,
        model_name="accel_unicycle",
        drift_dynamics=drift,
        control_matrix=control_mat,
        barrier_funcs=barriers,
        nominal_controller=u_nom,
        params=params,
    )


def _import_models(root: Path) -> None:
    """Make ``import models.accel_unicycle`` find the package generated under ``root/models``
    (what running the paper's script from its ``tutorials`` folder does)."""
    init = root / "models" / "__init__.py"
    if not init.exists():
        init.write_text('"""Generated model packages."""\n', encoding="utf-8")
    for name in [n for n in sys.modules if n == "models" or n.startswith("models.")]:
        del sys.modules[name]  # a stale `models` package from an earlier run in this process
    sys.path.insert(0, str(root))
    importlib.invalidate_caches()


def run(models_root: Path, num_steps: int = 1000, dt: float = 1e-2) -> dict:
    """Listings 1-4: returns the trajectories and timings (numpy arrays / floats)."""
    t0 = time.perf_counter()
    listing_1(models_root / "models")
    t_codegen = time.perf_counter() - t0
    _import_models(models_root)
    try:
        # ---- Listing 2: instantiate dynamics and nominal controller
        import jax.numpy as jnp
        import models.accel_unicycle as unicycle
        from models.accel_unicycle.certificate_functions.barrier_functions.barrier_1 import cbf
        from models.accel_unicycle.certificate_functions.barrier_functions.barrier_2 import (
            cbf2_package,
        )

        initial_state = jnp.array([2.0, 2.0, 0.0, -3 * jnp.pi / 4])
        actuation_limits = jnp.array([1.0, jnp.pi])
        dynamics = unicycle.plant()
        nominal_controller = unicycle.controllers.controller_1(kp=1.0, xg=GOAL[0], yg=GOAL[1])

        # ---- Listing 3: the CBF-based controller
        from cbfkit_mj.controllers.model_based.cbf_clf_controllers import (
            vanilla_cbf_clf_qp_controller,
        )
        from cbfkit_mj.controllers.model_based.cbf_clf_controllers.utils.rectify_relative_degree import (  # noqa: E501
            rectify_relative_degree,
        )
        from cbfkit_mj.controllers.utils.barrier_conditions.zeroing_barriers import (
            linear_class_k,
        )
        from cbfkit_mj.controllers.utils.certificate_packager import concatenate_certificates

        t0 = time.perf_counter()
        xo, yo, r = OBSTACLE
        cbf1_package = rectify_relative_degree(
            cbf(xo=xo, yo=yo, r=r), dynamics, len(initial_state), roots=-1.0 * jnp.ones((2,))
        )

        barriers = concatenate_certificates(
            cbf1_package(certificate_conditions=linear_class_k(10.0)),
            cbf2_package(certificate_conditions=linear_class_k(1.0), l=SPEED_LIMIT),
        )
        controller = vanilla_cbf_clf_qp_controller(
            actuation_limits,
            nominal_controller,
            dynamics,
            barriers,
            p_mat=jnp.diag(jnp.array([1.0, 0.1])),
        )
        t_setup = time.perf_counter() - t0

        # ---- Listing 4: execute the simulation
        from cbfkit_mj.estimators import naive
        from cbfkit_mj.integration import forward_euler
        from cbfkit_mj.sensors import perfect
        from cbfkit_mj.simulation import simulator

        t0 = time.perf_counter()
        x, u, z, p, dkeys, dvals = simulator.execute(
            x0=initial_state,
            dt=dt,
            num_steps=num_steps,
            dynamics=dynamics,
            integrator=forward_euler,
            controller=controller,
            sensor=perfect,
            estimator=naive,
        )
        t_sim = time.perf_counter() - t0

        # The original (unrectified) barriers along the path, for the safety check and plots.
        h_obstacle = np.asarray((x[:, 0] - xo) ** 2 + (x[:, 1] - yo) ** 2 - r**2)
        h_speed = np.asarray(SPEED_LIMIT**2 - x[:, 2] ** 2)
        data = {k: np.asarray(v) for k, v in zip(dkeys, dvals, strict=True)}
    finally:
        sys.path.remove(str(models_root))
    return {
        "x": np.asarray(x),
        "u": np.asarray(u),
        "z": np.asarray(z),
        "p": np.asarray(p),
        "data": data,
        "h_obstacle": h_obstacle,
        "h_speed": h_speed,
        "x0": np.asarray(initial_state),
        "limits": np.asarray(actuation_limits),
        "dt": dt,
        "t_codegen": t_codegen,
        "t_setup": t_setup,
        "t_sim": t_sim,
    }


def plot(result: dict, out: Path) -> list[Path]:
    """Save the path, state, input and barrier figures under ``out``; returns the paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x, u, data, dt = result["x"], result["u"], result["data"], result["dt"]
    t = dt * np.arange(1, x.shape[0] + 1)  # row k is the state after step k
    xo, yo, r = OBSTACLE
    paths = []

    fig, ax = plt.subplots(figsize=(5.5, 5.5))
    path = np.vstack([result["x0"][None, :], x])
    ax.plot(path[:, 0], path[:, 1], lw=2, label="CBF-QP path")
    ax.add_patch(plt.Circle((xo, yo), r, color="tab:red", alpha=0.35, label="obstacle"))
    ax.plot(*result["x0"][:2], "ko", label="start")
    ax.plot(*GOAL, "g*", ms=14, label="goal")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title("Unicycle reach-avoid (paper Listings 1-4)")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left")
    paths.append(_save(fig, out / "path.png"))

    fig, axes = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    axes[0].plot(t, x[:, 2], label="v")
    axes[0].axhline(SPEED_LIMIT, color="k", ls="--", lw=1, label="speed limit")
    axes[0].axhline(-SPEED_LIMIT, color="k", ls="--", lw=1)
    axes[0].set_ylabel("v [m/s]")
    axes[0].legend()
    axes[1].plot(t, x[:, 3])
    axes[1].set_ylabel("theta [rad]")
    axes[1].set_xlabel("t [s]")
    for a in axes:
        a.grid(alpha=0.3)
    paths.append(_save(fig, out / "states.png"))

    fig, axes = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    names = ["a [m/s^2]", "omega [rad/s]"]
    for i, a in enumerate(axes):
        a.plot(t, u[:, i], label="QP")
        if "u_nom" in data:
            a.plot(t, data["u_nom"][:, i], ls=":", label="nominal")
        lim = float(result["limits"][i])
        a.axhline(lim, color="k", ls="--", lw=1)
        a.axhline(-lim, color="k", ls="--", lw=1)
        a.set_ylabel(names[i])
        a.grid(alpha=0.3)
        a.legend()
    axes[1].set_xlabel("t [s]")
    paths.append(_save(fig, out / "inputs.png"))

    fig, ax = plt.subplots(figsize=(7, 3.5))
    ax.plot(t, result["h_obstacle"], label="obstacle h = |p - c|^2 - r^2")
    ax.plot(t, result["h_speed"], label="speed h = l^2 - v^2")
    if "h" in data:
        for k in range(data["h"].shape[1]):
            ax.plot(t, data["h"][:, k], ls=":", label=f"QP barrier {k + 1} (rectified)")
    ax.axhline(0.0, color="k", lw=1)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("h")
    ax.set_yscale("symlog", linthresh=0.1)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    paths.append(_save(fig, out / "barriers.png"))
    return paths


def _save(fig, path: Path) -> Path:
    import matplotlib.pyplot as plt

    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def summarize(result: dict, tol: float) -> dict:
    """Safety and goal metrics of a run (plain floats/ints, JSON-ready)."""
    x, data = result["x"], result["data"]
    status = data.get("status", np.zeros(x.shape[0], dtype=int))
    clearance = np.sqrt((x[:, 0] - OBSTACLE[0]) ** 2 + (x[:, 1] - OBSTACLE[1]) ** 2) - OBSTACLE[2]
    summary = {
        "steps": int(x.shape[0]),
        "dt": float(result["dt"]),
        "min_obstacle_clearance_m": float(clearance.min()),
        "min_h_obstacle": float(result["h_obstacle"].min()),
        "min_h_speed": float(result["h_speed"].min()),
        "max_speed_m_s": float(np.abs(x[:, 2]).max()),
        "final_goal_distance_m": float(np.hypot(x[-1, 0] - GOAL[0], x[-1, 1] - GOAL[1])),
        "qp_status_counts": {
            int(s): int(c) for s, c in zip(*np.unique(status, return_counts=True), strict=True)
        },
        "codegen_s": round(result["t_codegen"], 4),
        "controller_setup_s": round(result["t_setup"], 4),
        "simulate_s (incl. compile)": round(result["t_sim"], 4),
    }
    summary["safe"] = bool(summary["min_h_obstacle"] >= -tol and summary["min_h_speed"] >= -tol)
    summary["all_qp_solved"] = bool(np.all(status == 0))
    return summary


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--out",
        type=Path,
        default=Path("out/unicycle_reach_avoid"),
        help="folder for the PNG figures and summary.json",
    )
    parser.add_argument(
        "--models-dir",
        type=Path,
        default=None,
        help="where to write models/accel_unicycle (default: a temp folder)",
    )
    parser.add_argument("--steps", type=int, default=1000, help="number of steps (10 s)")
    parser.add_argument("--dt", type=float, default=1e-2, help="time step [s]")
    parser.add_argument(
        "--tol", type=float, default=1e-3, help="allowed barrier violation for the safety check"
    )
    parser.add_argument("--no-plots", action="store_true", help="skip the figures")
    args = parser.parse_args(argv)
    if args.steps < 1 or not args.dt > 0 or not args.tol >= 0:
        parser.error("--steps must be >= 1, --dt > 0 and --tol >= 0")

    with tempfile.TemporaryDirectory(prefix="cbfkit_mj_models_") as tmp:
        root = Path(tmp) if args.models_dir is None else args.models_dir
        root.mkdir(parents=True, exist_ok=True)
        result = run(root, num_steps=args.steps, dt=args.dt)
    args.out.mkdir(parents=True, exist_ok=True)
    figures = [] if args.no_plots else plot(result, args.out)
    summary = summarize(result, args.tol)
    summary["figures"] = [str(p) for p in figures]
    (args.out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(json.dumps(summary, indent=2))
    return 0 if summary["safe"] and summary["all_qp_solved"] else 1


if __name__ == "__main__":
    sys.exit(main())
