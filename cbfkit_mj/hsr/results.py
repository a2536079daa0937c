"""The results of HSR Monte Carlo runs and their summaries: one module, one set of keys.

- :class:`Trajectories`: the full trajectories of the kept trials;
- :class:`MonteCarloResult` (:func:`cbfkit_mj.hsr.montecarlo.run_monte_carlo`): per-trial
  metrics on the host; :class:`StreamingResult` (:func:`cbfkit_mj.hsr.streaming.run_streaming`):
  totals reduced on the devices, per-trial metrics optional;
- :func:`summarize`, :func:`summarize_streaming`: their JSON-ready summaries, both read off the
  metric table (:data:`cbfkit_mj.hsr.metrics.METRICS`) through the same totals
  (:mod:`cbfkit_mj.hsr.totals`), so their common keys agree; :func:`explain_infeasible` the
  paragraph on the infeasible QP steps; :func:`metrics_table` the rows of ``trials.csv``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cbfkit_mj.hsr import metrics as M
from cbfkit_mj.hsr.agent_metrics import agent_summary_from_totals, agent_totals
from cbfkit_mj.hsr.metrics import EARLY_S, METRIC_NAMES
from cbfkit_mj.hsr.obstacles import num_people, obstacle_set
from cbfkit_mj.hsr.requirements import METRIC_PREFIX, REQUIREMENTS, robustness_summary
from cbfkit_mj.hsr.scenario import CONTROLLER_KINDS, Scenario
from cbfkit_mj.hsr.totals import host_totals, summary_stats, wilson_interval
from cbfkit_mj.hsr.trajectories import Trajectories

#: per-trial STL robustness [m] of every requirement (cbfkit_mj.hsr.requirements), computed batched
#: on each chunk's trajectories; columns of ``MonteCarloResult.metrics`` next to METRIC_NAMES
ROBUSTNESS_NAMES = tuple(f"{METRIC_PREFIX}{name}" for name in REQUIREMENTS)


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
    agents: dict[str, np.ndarray] | None = None

    @property
    def trials(self) -> int:
        return int(self.collision.shape[0])

    @property
    def num_steps(self) -> int:
        return self.scenario.simulation.num_steps

    def summary(self) -> dict[str, Any]:
        """JSON-ready summary (see :func:`summarize`)."""
        return summarize(self)

    @classmethod
    def from_metrics(cls, metrics: dict[str, np.ndarray], **fields: Any) -> MonteCarloResult:
        """The result of per-trial ``metrics`` (``{name: (B,)}``), the named metric fields
        taken from them; ``fields`` the others (``trajectories``, ``scenario``, ``backend``,
        ``controller``, ``seed``, ``wall_s``, ``env_steps_per_s``, ...)."""
        named = (
            "collision",
            "goal_reached",
            "min_distance",
            "corridor_violation",
            "qp_infeasible_steps",
            "time_to_goal",
        )
        return cls(**{n: metrics[n] for n in named}, metrics=metrics, **fields)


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


def scenario_agent_totals(scenario: Scenario, agents: dict[str, Any]) -> dict[str, Any]:
    """The mergeable per-robot and per-pair totals of ``agents`` (the trials'
    :class:`~cbfkit_mj.hsr.agent_metrics.AgentMetrics` fields by name, NumPy ``(B, M)`` /
    ``(B, M, O)``) for ``scenario`` (:func:`~cbfkit_mj.hsr.agent_metrics.agent_totals` with the
    pairs' safe distances and the barrier's look-ahead ``horizon * v_max``)."""
    safe = list(obstacle_set(scenario, 0).safe)
    ahead = scenario.controller.horizon * max(a.robot.v_max for a in scenario.fleet)
    return agent_totals(agents, safe, num_people(scenario), lookahead=ahead)


def agents_section(scenario: Scenario, totals: dict[str, Any]) -> dict[str, Any]:
    """The summary's ``agents`` section from :func:`scenario_agent_totals` (merged over chunks)."""
    safe = list(obstacle_set(scenario, 0).safe)
    return agent_summary_from_totals(totals, safe, num_people(scenario), wilson_interval)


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
    if result.agents is not None:
        out["agents"] = agents_section(
            result.scenario, scenario_agent_totals(result.scenario, result.agents)
        )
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
    "mppi_cbf": "robust CBF-QP filtering the MPPI plan (h_ff on a tube of {sigma:g} standard "
    "deviations of the estimate)",
    "mpc_cbf": "robust CBF-QP filtering the MPC-CBF plan (h_ff on a tube of {sigma:g} standard "
    "deviations of the estimate)",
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


# summary keys computed from the totals alone (keep_metrics=False), equal to summarize's: all of
# them but the STL robustness statistics (they need the trajectories) and the timings
TOTALS_SUMMARY_KEYS = (
    "scenario",
    "backend",
    "controller",
    "seed",
    "trials",
    "first_trial",
    "steps_per_trial",
    "dt",
    "collision_distance",
    "safe_distance",
    *M.SUMMARY_KEYS,
    "qp_infeasible_explanation",
)


@dataclass(frozen=True)
class StreamingResult:
    """A streamed Monte Carlo run.

    ``totals``: the run's totals (see :func:`total_kind`; reduced on the devices; Python
    numbers).
    ``metrics``: per-trial NumPy arrays (``(trials,)`` each, :data:`METRIC_NAMES`) when kept,
    else ``None``. ``trajectories``: the kept trials (worst + sample). ``chunk_size`` trials per
    compiled chunk (a multiple of ``n_devices``), ``chunk_wall_s`` [s] per chunk (the first
    includes compilation), ``trajectory_wall_s`` [s] of re-running the kept trials, ``wall_s`` [s]
    of the whole run and ``env_steps_per_s`` = trials x steps / (``wall_s`` -
    ``trajectory_wall_s``), compilation included;
    ``peak_device_bytes`` the largest ``peak_bytes_in_use`` the devices report (``None`` where
    they report none, as on CPU); ``agent_totals`` the per-robot and per-pair totals
    (:func:`scenario_agent_totals`, merged over the chunks).
    """

    scenario: Scenario
    backend: str
    controller: str
    seed: int
    trials: int
    first_trial: int
    totals: dict[str, Any]
    metrics: dict[str, np.ndarray] | None
    trajectories: Trajectories
    chunk_size: int
    n_devices: int
    wall_s: float
    env_steps_per_s: float
    chunk_wall_s: list[float] = field(default_factory=list)
    trajectory_wall_s: float = 0.0
    peak_device_bytes: int | None = None
    agent_totals: dict[str, Any] | None = None

    @property
    def num_steps(self) -> int:
        return self.scenario.simulation.num_steps

    def summary(self) -> dict[str, Any]:
        """JSON-ready summary with the keys of :func:`cbfkit_mj.hsr.montecarlo.summarize`
        (computed from the on-device totals) plus the streaming figures."""
        return summarize_streaming(self)

    def to_monte_carlo(self) -> MonteCarloResult:
        """The same run as a :class:`~cbfkit_mj.hsr.montecarlo.MonteCarloResult` (needs
        ``keep_metrics=True``), e.g. for :func:`cbfkit_mj.hsr.figures.write_figures`."""
        if self.metrics is None:
            raise ValueError(
                "to_monte_carlo needs the per-trial metrics: run with keep_metrics=True"
            )
        return MonteCarloResult.from_metrics(
            self.metrics,
            trajectories=self.trajectories,
            scenario=self.scenario,
            backend=self.backend,
            controller=self.controller,
            seed=self.seed,
            wall_s=self.wall_s,
            env_steps_per_s=self.env_steps_per_s,
            chunk_wall_s=list(self.chunk_wall_s),
            first_trial=self.first_trial,
        )


def summarize_streaming(result: StreamingResult) -> dict[str, Any]:
    """A JSON-ready summary: the keys of :func:`cbfkit_mj.hsr.montecarlo.summarize` plus the
    streaming figures (``chunk_size``, ``n_devices``, ``trajectory_wall_s``,
    ``peak_device_bytes``).

    With the per-trial metrics kept it *is* ``summarize`` of :meth:`StreamingResult.
    to_monte_carlo` (timings replaced by the streaming run's). Without them it is
    :func:`~cbfkit_mj.hsr.montecarlo.summary_from_totals` of the on-device totals (the keys of
    :data:`TOTALS_SUMMARY_KEYS`: every key of ``summarize`` but the STL robustness statistics,
    which need the trajectories), with the same values: both derive from the metric table
    :data:`cbfkit_mj.hsr.metrics.METRICS`.
    """
    streaming = {
        "wall_s": float(result.wall_s),
        "env_steps_per_s": float(result.env_steps_per_s),
        "chunk_wall_s": [float(w) for w in result.chunk_wall_s],
        "chunk_size": result.chunk_size,
        "n_devices": result.n_devices,
        "trajectory_wall_s": float(result.trajectory_wall_s),
        "peak_device_bytes": result.peak_device_bytes,
    }
    steady = result.chunk_wall_s[1:]
    if steady:
        streaming["steady_env_steps_per_s"] = float(
            result.chunk_size * result.num_steps * len(steady) / sum(steady)
        )
    if result.metrics is not None:
        out = summarize(result.to_monte_carlo())
        out.pop("steady_env_steps_per_s", None)
    else:
        out = summary_from_totals(
            result.totals,
            result.scenario,
            result.backend,
            result.controller,
            result.seed,
            result.first_trial,
        )
    if result.agent_totals is not None:
        out["agents"] = agents_section(result.scenario, result.agent_totals)
    out.update(streaming)
    return out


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
    "TOTALS_SUMMARY_KEYS",
    "MonteCarloResult",
    "StreamingResult",
    "Trajectories",
    "explain_infeasible",
    "metrics_table",
    "summarize",
    "summarize_streaming",
    "summary_from_totals",
    "summary_head",
]
