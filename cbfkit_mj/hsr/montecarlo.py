"""Monte Carlo runs of the HSR closed loop: chunked, metrics reduced on the fly.

:func:`run_monte_carlo` simulates ``trials`` trials in chunks of ``scenario.montecarlo.chunk_size``
(one compiled program per chunk size), reduces each chunk to per-trial metrics at once and keeps
full trajectories only for the ``keep_worst`` trials of smallest minimum distance and the first
``keep_sample`` trials, so memory is bounded by one chunk. Trial ``i`` is a pure function of
``trial_keys(seed, trials)[i]``: the same seed gives the same metrics whatever the chunk size (on
the MJX backend up to float32 batch effects of ~1e-5 m).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import jax
import numpy as np

from cbfkit_mj.hsr.closed_loop import BACKENDS, StepRecord, simulate, trial_keys
from cbfkit_mj.hsr.controller import BARRIER_NAMES, CONTROLLER_KINDS
from cbfkit_mj.hsr.metrics import EARLY_S, METRIC_NAMES
from cbfkit_mj.hsr.requirements import (
    METRIC_PREFIX,
    REQUIREMENTS,
    robustness_metrics,
    robustness_summary,
)
from cbfkit_mj.hsr.scenario import Scenario
from cbfkit_mj.hsr.totals import host_totals, select_kept, summary_stats

#: per-trial STL robustness [m] of every requirement (cbfkit_mj.hsr.requirements), computed batched
#: on each chunk's trajectories; columns of ``MonteCarloResult.metrics`` next to METRIC_NAMES
ROBUSTNESS_NAMES = tuple(f"{METRIC_PREFIX}{name}" for name in REQUIREMENTS)


@dataclass(frozen=True)
class Trajectories:
    """Full trajectories of ``K`` kept trials over ``T`` steps (row ``k`` at ``t[k] = k dt``).

    ``t (T,)`` [s]; ``robot (K, T, 4)`` ``[x, y, v, theta]`` of the axle midpoint; ``human
    (K, T, 2)`` true position; ``human_est (K, T, 4)`` the estimate ``[xh, yh, vxh, vyh]``;
    ``measurement (K, T, 2)``; ``u, u_nom (K, T, 2)`` ``[a, omega]``; ``h (K, T, nb)`` barrier
    values named ``h_names``; ``status (K, T)`` QP status; ``slack (K, T)``; ``distance (K, T)``
    centre distance [m]; ``contact (K, T)``; ``trial_index (K,)`` which trials these are.
    """

    t: np.ndarray
    robot: np.ndarray
    human: np.ndarray
    human_est: np.ndarray
    measurement: np.ndarray
    u: np.ndarray
    u_nom: np.ndarray
    h: np.ndarray
    h_names: list[str]
    status: np.ndarray
    slack: np.ndarray
    distance: np.ndarray
    contact: np.ndarray
    trial_index: np.ndarray

    def __len__(self) -> int:
        return int(self.trial_index.shape[0])


@dataclass(frozen=True)
class MonteCarloResult:
    """A Monte Carlo run: per-trial metrics (NumPy ``(B,)``), kept trajectories, provenance.

    ``collision`` bool, ``goal_reached`` bool, ``min_distance`` [m], ``corridor_violation`` bool,
    ``qp_infeasible_steps`` int, ``time_to_goal`` [s] (``inf`` if never); ``metrics`` holds these
    and the rest of :data:`METRIC_NAMES`. ``trajectories`` the kept trials; ``scenario``,
    ``backend``, ``controller`` (the kind run, one of ``CONTROLLER_KINDS``), ``seed``;
    ``wall_s`` [s] of the whole simulation (compilation included), ``env_steps_per_s`` =
    trials x control steps / ``wall_s`` and ``chunk_wall_s`` the wall time of every chunk (the
    first one includes compilation); metric ``i`` belongs to trial ``first_trial + i`` of the
    seed's sequence.
    """

    collision: np.ndarray
    goal_reached: np.ndarray
    min_distance: np.ndarray
    corridor_violation: np.ndarray
    qp_infeasible_steps: np.ndarray
    time_to_goal: np.ndarray
    metrics: dict[str, np.ndarray]
    trajectories: Trajectories
    scenario: Scenario
    backend: str
    controller: str
    seed: int
    wall_s: float
    env_steps_per_s: float
    chunk_wall_s: list[float] = field(default_factory=list)
    first_trial: int = 0

    @property
    def trials(self) -> int:
        return int(self.collision.shape[0])

    @property
    def num_steps(self) -> int:
        return self.scenario.simulation.num_steps

    def summary(self) -> dict[str, Any]:
        """JSON-ready summary (see :func:`summarize`)."""
        return summarize(self)


def summary_head(
    scenario: Scenario, backend: str, controller: str, seed: int, trials: int, first_trial: int
) -> dict[str, Any]:
    """The leading fields of a summary: what was run (``scenario`` name, ``backend``,
    ``controller`` kind, ``seed``, ``trials``, ``first_trial``, ``steps_per_trial``, ``dt`` [s])
    and the distances it is measured against (``collision_distance``, ``safe_distance`` R
    [m])."""
    return {
        "scenario": scenario.name,
        "backend": backend,
        "controller": controller,
        "seed": int(seed),
        "trials": int(trials),
        "first_trial": int(first_trial),
        "steps_per_trial": scenario.simulation.num_steps,
        "dt": scenario.simulation.dt,
        "collision_distance": scenario.collision_distance,
        "safe_distance": scenario.safe_distance,
    }


def summary_from_totals(
    totals: dict[str, Any],
    scenario: Scenario,
    backend: str,
    controller: str,
    seed: int,
    first_trial: int,
) -> dict[str, Any]:
    """A summary without timings from a run's totals (:func:`cbfkit_mj.hsr.totals.host_totals`
    or the streamed device totals): :func:`summary_head`, the numbers of
    :func:`cbfkit_mj.hsr.totals.summary_stats` and ``qp_infeasible_explanation``."""
    out = summary_head(scenario, backend, controller, seed, int(totals["trials"]), first_trial)
    out.update(summary_stats(totals, scenario.simulation.num_steps))
    out["qp_infeasible_explanation"] = explain_infeasible(out, scenario)
    return out


def summarize(result: MonteCarloResult) -> dict[str, Any]:
    """Aggregate a result into plain numbers: counts, rates, worst cases and throughput.

    The metric keys are those of :data:`cbfkit_mj.hsr.metrics.SUMMARY_KEYS` (from the table
    :data:`cbfkit_mj.hsr.metrics.METRICS`: e.g. ``collisions``, ``safe_set_violations``,
    ``safe_set_violation_rate`` and its 95 % Wilson interval ``safe_set_violation_rate_ci95``
    ``[lo, hi]``, ``safe_set_violation_depth_max`` [m], ``speed_limit_violations``,
    ``collisions_robot_moving``, ``fallback_brake_steps``, ``guard_steps``), after
    :func:`summary_head`; then the STL robustness statistics, ``qp_infeasible_explanation`` and
    the timings. Every field except the timings (``wall_s``, ``env_steps_per_s``,
    ``chunk_wall_s``, ``steady_env_steps_per_s``) depends only on the scenario, backend,
    controller, seed and the number of trials.
    """
    m = result.metrics
    out = summary_from_totals(
        host_totals(m),
        result.scenario,
        result.backend,
        result.controller,
        result.seed,
        result.first_trial,
    )
    explanation = out.pop("qp_infeasible_explanation")
    out.update(robustness_summary(m))
    out["wall_s"] = float(result.wall_s)
    out["env_steps_per_s"] = float(result.env_steps_per_s)
    out["chunk_wall_s"] = [float(w) for w in result.chunk_wall_s]
    out["qp_infeasible_explanation"] = explanation
    steady = result.chunk_wall_s[1:]
    if steady:
        chunk = result.scenario.montecarlo.chunk_size
        out["steady_env_steps_per_s"] = float(chunk * result.num_steps * len(steady) / sum(steady))
    return out


#: what each QP controller kind solves, for :func:`explain_infeasible`
_QP_NAMES = {
    "cbf": "CBF-QP",
    "robust_cbf": "robust CBF-QP (h_ff on a tube of {sigma:g} standard deviations of the estimate)",
    "risk_cbf": "risk-bounded CBF-QP (h_ff on a tube of risk level p = {risk:g})",
}


def explain_infeasible(summary: dict[str, Any], scenario: Scenario) -> str:
    """One paragraph on the infeasible QP steps of a run, from the counts of a summary
    (``controller``, ``trials``, ``steps_per_trial``, ``qp_infeasible_steps``,
    ``qp_infeasible_trials``, ``qp_infeasible_ff_steps``, ``qp_infeasible_wall_steps``,
    ``qp_infeasible_speed_steps``, ``qp_infeasible_early_trials``,
    ``collisions_in_infeasible_trials``, ``qp_infeasible_min_distance``,
    ``qp_infeasible_first_t_min``; ``fallback_brake_steps``, ``guard_steps`` and
    ``safe_set_violations`` where present): how many, why, what the controller did and how
    those trials ended. ``controller`` is any of :data:`CONTROLLER_KINDS`; ``nominal`` has no
    QP."""
    kind = summary["controller"]
    if kind == "nominal":
        return "no QP: the nominal controller alone (saturated LQR) was run"
    if kind not in _QP_NAMES:
        raise ValueError(f"controller must be one of {CONTROLLER_KINDS}, got {kind!r}")
    k = scenario.controller
    qp = _QP_NAMES[kind].format(sigma=k.sigma_bound, risk=k.risk)
    steps, trials = summary["qp_infeasible_steps"], summary["qp_infeasible_trials"]
    total = summary["trials"] * summary["steps_per_trial"]
    guard = summary.get("guard_steps")
    guard_text = (
        ""
        if guard is None
        else f" At {guard} steps a person seen inside the safe distance limited the input "
        "so that the base did not approach."
    )
    unsafe = summary.get("safe_set_violations")
    unsafe_text = (
        ""
        if unsafe is None
        else f" {unsafe} of the {summary['trials']} trials came closer than R = "
        f"{scenario.safe_distance:.3f} m (true state)."
    )
    if steps == 0:
        return (
            f"the {qp} was feasible at every one of the {total} control steps."
            + guard_text
            + unsafe_text
        )
    r, h = scenario.robot, scenario.human
    lo, hi = h.speed
    speed = f"{lo:g}-{hi:g} m/s (the robot's top speed is {r.v_max:g} m/s)"
    human = {
        "careless": f"The human walks at {speed} straight at where the robot will be",
        "crossing": f"The human crosses the corridor at {speed}",
        "waypoints": f"The human walks between random waypoints at {speed}",
        "static": "The human stands still",
    }[h.model]
    return (
        f"{steps} of {total} control steps ({trials} of {summary['trials']} trials) had an "
        f"infeasible {qp}: no input with |a| <= {r.a_max:g} m/s^2, |omega| <= "
        f"{r.omega_max:g} rad/s met every barrier condition. {human}; at "
        f"{summary['qp_infeasible_ff_steps']} of these steps h_ff < 0 (contact "
        f"predicted within T = {k.horizon:g} s at the estimated human velocity). There the "
        "base braked toward a stop (passive safety: a = clip(-v / dt, -a_max, a_max), the "
        "turn rate of the QP's fallback kept) rather than apply an input that breaks the "
        "conditions least; the braking input broke a corridor condition (h_r1..h_r4) at "
        f"{summary['qp_infeasible_wall_steps']} steps and the speed limit at "
        f"{summary['qp_infeasible_speed_steps']}. "
        f"In {summary['qp_infeasible_early_trials']} of the {trials} trials the first "
        f"came within {EARLY_S:g} s of the start, while the Kalman filter's velocity estimate "
        "was still settling from its prior (and can overstate the human's speed). "
        f"{summary['collisions_in_infeasible_trials']} of these {trials} trials collided; their "
        f"smallest centre distance was {summary['qp_infeasible_min_distance']:.3f} m (contact "
        f"at {scenario.collision_distance:.3f} m); the first infeasible step came at t = "
        f"{summary['qp_infeasible_first_t_min']:.2f} s." + guard_text + unsafe_text
    )


def run_monte_carlo(
    scenario: Scenario,
    trials: int,
    seed: int = 0,
    backend: str = "mujoco",
    controller: str | None = "cbf",
    chunk_size: int | None = None,
    keep_worst: int | None = None,
    keep_sample: int | None = None,
    progress: Callable[[int], None] | None = None,
    nthread: int | None = None,
    first_trial: int = 0,
) -> MonteCarloResult:
    """Run ``trials`` closed-loop trials of ``scenario`` and reduce them.

    Args:
        scenario: the scenario.
        trials: number of trials (>= 1).
        seed: integer seed; trial ``i`` uses ``trial_keys(seed, trials)[i]``.
        backend: ``"mujoco"``, ``"mjx"`` or ``"unicycle"``.
        controller: one of :data:`~cbfkit_mj.hsr.scenario.CONTROLLER_KINDS` (the CBF-QP
            kinds, or ``"nominal"``: the LQR alone); ``None``: the scenario's
            ``controller.kind``.
        chunk_size, keep_worst, keep_sample: override ``scenario.montecarlo``.
        progress: host callback ``progress(env_steps)`` with the number of env steps just done.
        nthread: MuJoCo C threads.
        first_trial: number of the first trial (``trial_index`` of the result counts from it).

    Returns a :class:`MonteCarloResult`.
    """
    if isinstance(trials, bool) or not isinstance(trials, int | np.integer) or trials < 1:
        raise ValueError(f"trials must be an integer >= 1, got {trials!r}")
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer):
        raise ValueError(f"seed must be an integer, got {seed!r}")
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if controller is None:
        controller = scenario.controller.kind
    if controller not in CONTROLLER_KINDS:
        raise ValueError(f"controller must be one of {CONTROLLER_KINDS}, got {controller!r}")
    mc = scenario.montecarlo
    chunk = int(chunk_size if chunk_size is not None else mc.chunk_size)
    if chunk < 1:
        raise ValueError(f"chunk_size must be >= 1, got {chunk_size!r}")
    worst_k = int(mc.keep_worst if keep_worst is None else keep_worst)
    sample_k = int(mc.keep_sample if keep_sample is None else keep_sample)
    if worst_k < 0 or sample_k < 0:
        raise ValueError(
            f"keep_worst and keep_sample must be >= 0, got {keep_worst!r}, {keep_sample!r}"
        )
    chunk = min(chunk, int(trials))
    if isinstance(first_trial, bool) or not isinstance(first_trial, int) or first_trial < 0:
        raise ValueError(f"first_trial must be an integer >= 0, got {first_trial!r}")
    keys = trial_keys(int(seed), int(trials), first=first_trial)
    n_steps = scenario.simulation.num_steps

    metric_parts: list[dict[str, np.ndarray]] = []
    kept_md = np.zeros(0)
    kept_idx = np.zeros(0, np.int64)
    kept_rec: StepRecord | None = None
    chunk_walls: list[float] = []

    current = {"trials": 0}  # real (unpadded) trials of the chunk being run

    def step_cb(steps: int) -> None:
        if progress is not None:
            progress(steps * current["trials"])

    t_start = time.perf_counter()
    n_chunks = math.ceil(trials / chunk)
    for c in range(n_chunks):
        lo = c * chunk
        hi = min(trials, lo + chunk)
        batch_keys = keys[lo:hi]
        n_real = hi - lo
        if n_real < chunk:  # pad the last chunk to the compiled size (padding is dropped)
            batch_keys = jax.numpy.concatenate(
                [batch_keys, jax.numpy.repeat(keys[:1], chunk - n_real, axis=0)]
            )
        current["trials"] = n_real
        t0 = time.perf_counter()
        roll = simulate(
            scenario,
            batch_keys,
            backend,
            controller,
            record=True,
            nthread=nthread,
            progress=step_cb if progress is not None else None,
        )
        chunk_walls.append(time.perf_counter() - t0)
        metrics = {name: np.asarray(getattr(roll.metrics, name))[:n_real] for name in METRIC_NAMES}
        # the STL robustness of every trial of the chunk: one batched JAX call
        metrics.update(
            {
                k: np.asarray(v)[:n_real]
                for k, v in robustness_metrics(
                    scenario, roll.record.robot, roll.record.human
                ).items()
            }
        )
        metric_parts.append(metrics)
        rec = jax.tree.map(lambda a, n=n_real: np.asarray(a)[:n], roll.record)
        index = np.arange(lo, hi) + first_trial
        # merge this chunk's trials with those kept so far, keep worst-k + sample
        cand_md = np.concatenate([kept_md, metrics["min_distance"]])
        cand_idx = np.concatenate([kept_idx, index])
        pick = select_kept(cand_md, cand_idx, worst_k, sample_k, first_trial)
        if kept_rec is None:
            merged = rec
        else:
            merged = jax.tree.map(lambda a, b: np.concatenate([a, b], axis=0), kept_rec, rec)
        kept_rec = jax.tree.map(lambda a, p=pick: a[p], merged)
        kept_md, kept_idx = cand_md[pick], cand_idx[pick]
    wall = time.perf_counter() - t_start

    all_metrics = {
        name: np.concatenate([p[name] for p in metric_parts])
        for name in (*METRIC_NAMES, *ROBUSTNESS_NAMES)
    }
    assert kept_rec is not None
    traj = Trajectories(
        t=np.arange(n_steps) * scenario.simulation.dt,
        robot=kept_rec.robot,
        human=kept_rec.human,
        human_est=kept_rec.human_est,
        measurement=kept_rec.measurement,
        u=kept_rec.u,
        u_nom=kept_rec.u_nom,
        h=kept_rec.h,
        h_names=list(BARRIER_NAMES),
        status=kept_rec.status,
        slack=kept_rec.slack,
        distance=kept_rec.distance,
        contact=kept_rec.contact,
        trial_index=kept_idx,
    )
    return MonteCarloResult(
        collision=all_metrics["collision"],
        goal_reached=all_metrics["goal_reached"],
        min_distance=all_metrics["min_distance"],
        corridor_violation=all_metrics["corridor_violation"],
        qp_infeasible_steps=all_metrics["qp_infeasible_steps"],
        time_to_goal=all_metrics["time_to_goal"],
        metrics=all_metrics,
        trajectories=traj,
        scenario=scenario,
        backend=backend,
        controller=controller,
        seed=int(seed),
        wall_s=wall,
        env_steps_per_s=trials * n_steps / wall,
        chunk_wall_s=chunk_walls,
        first_trial=first_trial,
    )


def metrics_table(result: MonteCarloResult) -> tuple[list[str], list[list[Any]]]:
    """Per-trial metrics as ``(header, rows)`` (one row per trial, ``trial`` first)."""
    names = [n for n in (*METRIC_NAMES, *ROBUSTNESS_NAMES) if n in result.metrics]
    header = ["trial", *names]
    cols = [np.arange(result.trials) + result.first_trial] + [result.metrics[n] for n in names]
    rows = []
    for i in range(result.trials):
        row: list[Any] = []
        for c in cols:
            v = c[i]
            if isinstance(v, np.bool_ | bool):
                row.append(int(v))
            elif isinstance(v, np.integer):
                row.append(int(v))
            else:
                row.append(float(v))
        rows.append(row)
    return header, rows


__all__ = [
    "METRIC_NAMES",
    "ROBUSTNESS_NAMES",
    "explain_infeasible",
    "MonteCarloResult",
    "Trajectories",
    "metrics_table",
    "run_monte_carlo",
    "summarize",
    "summary_from_totals",
    "summary_head",
]
