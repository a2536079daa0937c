"""A Monte Carlo batch in a Rerun recording: the kept trials, the per-trial metrics and the
batch statistics (:func:`record_monte_carlo`).

See :mod:`cbfkit_mj.hsr.recording` for the entity layout and the timelines.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import rerun as rr

from cbfkit_mj.hsr.agent_views import check_trajectories
from cbfkit_mj.hsr.recording.agents import agents_markdown, agents_scalars, agents_summary
from cbfkit_mj.hsr.recording.arrays import _entity_name, trial_arrays
from cbfkit_mj.hsr.recording.scene import (
    APPLICATION_ID,
    MonteCarloRecording,
    Scene,
    TrialRecording,
    scene_from_scenario,
)
from cbfkit_mj.hsr.recording.trial import (
    _check_scene,
    _log_scene,
    _log_trial,
    _open,
    make_blueprint,
)

# ----------------------------------------------------------------------------------------------
# Monte Carlo
# ----------------------------------------------------------------------------------------------

_METRICS = (
    "collision",
    "goal_reached",
    "min_distance",
    "corridor_violation",
    "qp_infeasible_steps",
    "time_to_goal",
)


def _batch_metrics(result: Any) -> dict[str, np.ndarray]:
    """Per-trial metrics ``{name: (B,)}``: the contract's attributes (:data:`_METRICS`), then any
    other numeric column of ``result.metrics`` (a dict, e.g. ``contact`` or the STL robustness
    ``robustness_<requirement>`` of :mod:`cbfkit_mj.hsr.requirements`)."""
    out: dict[str, np.ndarray] = {}
    B = None
    extra = getattr(result, "metrics", None)
    extra = extra if isinstance(extra, Mapping) else {}
    names = list(_METRICS) + [n for n in extra if n not in _METRICS]
    for name in names:
        v = getattr(result, name, None) if name in _METRICS else None
        if v is None:
            v = extra.get(name)
        if v is None or _entity_name(str(name)) != name:
            continue
        kind = np.asarray(v).dtype.kind
        if kind not in "biuf":  # numbers and flags only
            continue
        arr = np.asarray(v, dtype=float).reshape(-1)
        if B is None:
            B = arr.shape[0]
        elif arr.shape[0] != B:
            raise ValueError(
                f"result.{name} must have shape ({B},) like the other metrics, got {arr.shape}"
            )
        out[name] = arr
    if "min_distance" not in out:
        raise ValueError("result.min_distance (B,) is needed to pick the worst trials, got None")
    return out


def _batch_stats(m: dict[str, np.ndarray], result: Any) -> dict[str, float]:
    """Summary statistics of the per-trial metrics (NaN-free where the metric is): ``trials``,
    then every number the run summary derives from the metrics present
    (:func:`cbfkit_mj.hsr.totals.summary_stats` of the metric table: counts such as
    ``collisions``, ``safe_set_violations``, ``speed_limit_violations``,
    ``collisions_robot_moving``, rates, ``<rate>_ci95`` as ``<key>_lo`` / ``<key>_hi``, extrema
    [m], step counts; those without a value, e.g. the mean time to goal of a batch that never
    reached it, are left out), ``min_distance_p05`` [m], the lowest STL robustness and the
    violation count of every ``robustness_<requirement>`` column, and ``wall_s`` /
    ``env_steps_per_s`` where the result has them."""
    from cbfkit_mj.hsr.metrics import METRIC_NAMES
    from cbfkit_mj.hsr.totals import host_totals, summary_stats

    B = m["min_distance"].shape[0]
    s: dict[str, float] = {"trials": float(B)}
    t = getattr(getattr(result, "trajectories", None), "t", None)
    steps = int(np.shape(t)[0]) if t is not None and np.ndim(t) == 1 else None
    table = {k: v for k, v in m.items() if k in METRIC_NAMES}
    for key, value in summary_stats(host_totals(table), steps).items():
        if isinstance(value, list):
            s[f"{key}_lo"], s[f"{key}_hi"] = (float(v) for v in value)
        elif value is not None:
            s[key] = float(value)
    s["min_distance_p05"] = float(np.percentile(m["min_distance"], 5))
    for name, values in m.items():  # STL robustness columns: lowest value, violations
        if name.startswith("robustness_"):
            s[f"{name}_min"] = float(np.min(values))
            s[f"{name.removeprefix('robustness_')}_violations"] = float(np.sum(values < 0))
    for name in ("wall_s", "env_steps_per_s"):
        v = getattr(result, name, None)
        if v is not None:
            s[name] = float(v)
    return s


def _summary_markdown(
    stats: dict[str, float],
    result: Any,
    worst: Sequence[TrialRecording],
    sample: Sequence[TrialRecording],
    global_worst: int,
    drawn: bool = True,
    kept: int | None = None,
    agents: dict[str, Any] | None = None,
) -> str:
    lines = [
        "# Monte Carlo summary",
        "",
        f"backend `{getattr(result, 'backend', '?')}`, seed `{getattr(result, 'seed', '?')}`",
        "",
        "| statistic | value |",
        "|---|---|",
    ]
    lines += [f"| {k} | {v:.6g} |" for k, v in stats.items()]
    if kept is not None:
        n, b = len(worst) + len(sample), int(stats.get("trials", 0))
        lines += [
            "",
            f"Recorded {'all ' if n == kept else ''}{n} of the {kept} kept trials (of {b}).",
        ]
    lines += [
        "",
        "Worst trials (smallest minimum distance): "
        + (", ".join(f"{w.trial_index}" for w in worst) or "none"),
        "",
        ("Random sample of the other kept trials: " if drawn else "The other kept trials: ")
        + (", ".join(f"{w.trial_index}" for w in sample) or "none"),
    ]
    if worst and worst[0].trial_index != global_worst:
        lines += [
            "",
            f"Note: the batch's worst trial ({global_worst}) has no kept trajectory; "
            "the worst trials shown are the worst of the kept ones.",
        ]
    if agents is not None:
        lines += ["", *agents_markdown(agents)]
    return "\n".join(lines) + "\n"


def _pick(
    kept_pos: np.ndarray, min_distance: np.ndarray, worst_k: int, sample: int | None, key: Any
) -> tuple[np.ndarray, np.ndarray]:
    """Rows (of the kept axis; ``kept_pos`` their positions in ``min_distance (B,)``) of the
    ``worst_k`` smallest ``min_distance`` trials, then ``sample`` rows drawn uniformly without
    replacement from the rest with ``key`` (``None``: every other row, in trial order)."""
    from cbfkit_mj.hsr.totals import worst_first

    order = worst_first(min_distance[kept_pos], kept_pos)  # ties by trial index
    worst = order[: min(worst_k, order.size)]
    rest = np.setdiff1d(np.arange(kept_pos.size), worst)
    if sample is None:
        return worst, rest[np.argsort(kept_pos[rest], kind="stable")]
    n = min(sample, rest.size)
    if n == 0:
        return worst, np.zeros(0, dtype=int)
    chosen = np.asarray(_draw_without_replacement()(key, int(rest.size), int(n)))
    return worst, np.sort(rest[chosen])


@functools.cache
def _draw_without_replacement() -> Any:
    """``(key, n_from, n) -> (n,)`` distinct indices in ``[0, n_from)``, uniformly drawn; compiled
    once per ``(n_from, n)`` (an eager ``jax.random.choice`` re-dispatches every call)."""
    import jax

    return jax.jit(
        lambda key, n_from, n: jax.random.choice(key, n_from, shape=(n,), replace=False),
        static_argnums=(1, 2),
    )


#: worst trials of a Monte Carlo recording when neither ``worst_k`` nor the scenario's
#: ``montecarlo.keep_worst`` tells
DEFAULT_WORST_K = 5


def _default_worst_k(result: Any) -> int:
    """The scenario's ``montecarlo.keep_worst`` (the trials the run keeps as its worst), else
    :data:`DEFAULT_WORST_K`."""
    mc = getattr(getattr(result, "scenario", None), "montecarlo", None)
    k = getattr(mc, "keep_worst", None)
    if isinstance(k, int | np.integer) and not isinstance(k, bool) and k >= 0:
        return int(k)
    return DEFAULT_WORST_K


def record_monte_carlo(
    result: Any,
    path: str | os.PathLike,
    *,
    worst_k: int | None = None,
    sample: int | None = None,
    key: Any = None,
    scene: Scene | Any = None,
    application_id: str = APPLICATION_ID,
    recording_id: str | None = None,
) -> MonteCarloRecording:
    """Record a Monte Carlo batch: its kept trials (the worst, then the others), and batch stats.

    ``result``: a ``MonteCarloResult`` (per-trial metrics ``(B,)``, ``trajectories`` of ``K`` kept
    trials, ``scenario``, ``backend``, ``seed``, ``first_trial``: metric ``i`` is trial
    ``first_trial + i``). The ``worst_k`` kept trials with the smallest ``min_distance``
    (default: the scenario's ``montecarlo.keep_worst``, else 5) go under
    ``world/worst/trial_<i>``. With ``sample=None`` (the default) every other kept trial goes
    under ``world/sample/trial_<i>``, so the file holds exactly the kept trials, those the
    figures of :mod:`cbfkit_mj.hsr.figures` show; an integer ``sample`` records only that many
    of them instead, drawn uniformly without replacement with the ``jax.random`` ``key``
    (default: ``jax.random.key(result.seed)``). The same layout goes under ``metrics/``.
    Batch statistics are static scalars ``batch/stats/<name>``; every per-trial metric (the
    contract's, plus any numeric column of ``result.metrics``, such as the STL robustness
    ``robustness_<requirement>``) is a series ``batch/trials/<metric>`` on the ``trial``
    timeline; ``batch/summary`` is a markdown table. A result with per-robot metrics
    (``result.agents``: ``(B, M)`` and ``(B, M, O)`` arrays) adds the run summary's ``agents``
    section (:mod:`cbfkit_mj.hsr.recording.agents`): static scalars under ``batch/agents/``
    and tables of the robots and pairs in ``batch/summary``. Returns what was recorded;
    raises ``ValueError`` naming the field and its shape on bad input, before the file is
    created.
    """
    for name, value in (("worst_k", worst_k), ("sample", sample)):
        if value is not None and (
            isinstance(value, bool) or not isinstance(value, int) or value < 0
        ):
            raise ValueError(f"{name} must be an integer >= 0, got {value!r}")
    worst_k = _default_worst_k(result) if worst_k is None else worst_k
    traj = result.trajectories
    metrics = _batch_metrics(result)
    B = metrics["min_distance"].shape[0]
    first = int(getattr(result, "first_trial", 0) or 0)
    kept = np.asarray(traj.trial_index).reshape(-1).astype(np.int64)
    if kept.size and (kept.min() < first or kept.max() >= first + B):
        raise ValueError(f"trajectories.trial_index must lie in [{first}, {first + B}), got {kept}")
    if key is None and sample is not None and sample > 0:
        import jax

        seed = getattr(result, "seed", None)
        if seed is None:
            raise ValueError("key must be a jax.random key when result.seed is absent, got None")
        key = jax.random.key(int(seed))
    worst_rows, sample_rows = _pick(kept - first, metrics["min_distance"], worst_k, sample, key)
    sc = scene_from_scenario(scene if scene is not None else getattr(result, "scenario", None))
    stats = _batch_stats(metrics, result)

    # Validate every trial (and the per-robot metrics) before the file is created.
    shapes = check_trajectories(traj)
    agents = agents_summary(result, sc, shapes, B)
    chosen = [
        (group, f"trial_{kept[r]:04d}", trial_arrays(traj, int(r), sc.center_offset))
        for group, rows in (("worst", worst_rows), ("sample", sample_rows))
        for r in rows
    ]
    _check_scene(sc, shapes.robots, shapes.people)
    prefixes = [f"{group}/{label}" for group, label, _ in chosen]
    blueprint = make_blueprint(prefixes, monte_carlo=True, robots=shapes.robots)
    rec, path = _open(path, blueprint, application_id, recording_id)
    try:
        _log_scene(rec, sc, shapes.robots)
        logged = [(g, _log_trial(rec, arrays, sc, label, g)) for g, label, arrays in chosen]
        worst = tuple(t for g, t in logged if g == "worst")
        sampled = tuple(t for g, t in logged if g == "sample")
        for name, value in stats.items():
            rec.log(f"batch/stats/{name}", rr.Scalars(value), static=True)
        for name, value in agents_scalars(agents).items():
            rec.log(f"batch/agents/{name}", rr.Scalars(value), static=True)
        trial_axis = [rr.TimeColumn("trial", sequence=first + np.arange(B, dtype=np.int64))]
        for name, values in metrics.items():
            rec.send_columns(
                f"batch/trials/{name}",
                indexes=trial_axis,
                columns=rr.Scalars.columns(scalars=values),
            )
            rec.log(
                f"batch/trials/{name}",
                rr.SeriesPoints(names=[name], marker_sizes=[2.0]),
                static=True,
            )
        global_worst = first + int(np.argmin(metrics["min_distance"]))
        rec.log(
            "batch/summary",
            rr.TextDocument(
                _summary_markdown(
                    stats,
                    result,
                    worst,
                    sampled,
                    global_worst,
                    drawn=sample is not None,
                    kept=int(kept.size),
                    agents=agents,
                ),
                media_type=rr.MediaType.MARKDOWN,
            ),
            static=True,
        )
    finally:
        rec.disconnect()
    return MonteCarloRecording(path=path, worst=worst, sample=sampled, stats=stats, agents=agents)


__all__ = [
    "DEFAULT_WORST_K",
    "record_monte_carlo",
]
