"""Rerun recordings of HSR runs and Monte Carlo batches.

Everything goes through an explicit :class:`rerun.RecordingStream` (never the global one) whose
sink is a file, so no viewer and no network are needed; open the file later with
``cbfkit-mj view FILE.rrd``. Every per-step quantity is sent in one ``send_columns`` call per
entity (a whole trajectory at once), not with a per-step ``log`` loop.

Input: the HSR Monte Carlo result contract (``docs/design.md``, "Monte Carlo result"), accessed
by attribute only (duck typing). ``Trajectories`` of ``K`` kept trials over ``T`` steps:
``t (T,) [s]``, ``robot (K, T, 4) [m, m, m/s, rad]`` (axle midpoint ``x, y, v, theta``),
``human (K, T, 2) [m]``, ``human_est (K, T, 4) [m, m, m/s, m/s]``, ``u, u_nom (K, T, 2)
[m/s^2, rad/s]``, ``h (K, T, nb)`` with ``h_names``, ``status (K, T)`` (QP status code),
``slack (K, T)``, ``distance (K, T) [m]``, ``trial_index (K,)``.

Entity layout (``G/`` is the optional group, ``worst/`` or ``sample/`` in Monte Carlo files;
``L`` is the trial label, ``trial_0042`` by default)::

    world                              view coordinates (right-handed, z up)
    world/scene/floor|walls|goal       static scene: floor, corridor walls, goal marker
    world/G/L/robot                    Transform3D per step: base centre + yaw
    world/G/L/robot/footprint|heading  static shapes in the robot frame
    world/G/L/human                    Transform3D per step: human position
    world/G/L/human/body|safety|contact  static shapes in the human frame: body, circle of
                                       radius R (safe distance), circle of contact
    world/G/L/human_est                Points3D per step: estimated human position
    world/G/L/human_est/velocity       Arrows3D per step: estimated human velocity
    world/G/L/path/robot|human         static LineStrips3D of the whole trajectories
    metrics/G/L/h/<h_name>             Scalars per step, one entity per barrier
    metrics/G/L/u/accel|omega          Scalars per step, two series: [u, u_nom]
    metrics/G/L/qp/status|slack        Scalars per step
    metrics/G/L/distance               Scalars per step: robot-human distance
    batch/stats/<name>                 static Scalars: batch statistics (Monte Carlo only):
                                       the run summary's numbers of the metric table
                                       (``cbfkit_mj.hsr.metrics``: collisions, safe-set,
                                       speed-limit violations, ...), with the lowest STL
                                       robustness and the violation count of every
                                       ``robustness_<requirement>`` metric
    batch/trials/<metric>              Scalars on the ``trial`` timeline, one row per trial (the
                                       contract's metrics and every numeric ``result.metrics``
                                       column, e.g. ``robustness_safety``)
    batch/summary                      static TextDocument (markdown table)

Timelines: ``step`` (sequence ``0..T-1``) and ``sim_time`` (duration, ``t`` in seconds) on every
per-step entity; ``trial`` (sequence, trial index) on ``batch/trials/*``.
"""

from __future__ import annotations

import functools
import math
import os
import re
import uuid
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from cbfkit_mj import _validate
from cbfkit_mj.hsr.constants import BASE_OFFSET, BASE_RADIUS

__all__ = [
    "APPLICATION_ID",
    "MonteCarloRecording",
    "Scene",
    "TrialRecording",
    "make_blueprint",
    "record_monte_carlo",
    "record_trial",
    "scene_from_scenario",
]

APPLICATION_ID = "cbfkit-mj"

_ROBOT_HEIGHT = 0.4  # drawn height of the base cylinder [m]
_HUMAN_HEIGHT = 1.7  # drawn height of the human cylinder [m]
_WALL_HEIGHT = 0.3
_WALL_THICKNESS = 0.03
_CIRCLE_SEGMENTS = 48

_GROUP_COLORS = {  # (robot, human) RGBA
    None: ((40, 110, 220, 255), (230, 120, 30, 255)),
    "worst": ((220, 40, 40, 255), (230, 150, 30, 255)),
    "sample": ((40, 110, 220, 255), (120, 170, 60, 255)),
}


class Scene(NamedTuple):
    """Static geometry of an HSR corridor scenario (all lengths in metres).

    ``corridor``: ``(xmin, xmax, ymin, ymax)`` of the wall planes (the inner wall faces);
    ``goal``: ``(x, y)``; ``goal_tolerance``: radius of the goal region;
    ``robot_radius``: base footprint radius; ``human_radius``: human body radius;
    ``safe_distance``: ``R`` of the future-focused CBF ``h_ff = min D^2 - R^2``, centre to
    centre, drawn as a circle of radius ``R`` around the human (the robot's centre must stay
    outside it; the circle of radius ``robot_radius + human_radius`` inside it is contact);
    ``center_offset``: distance from the axle midpoint (the controlled point) to the base centre.
    Any field may be ``None`` (not drawn), except ``center_offset`` and ``robot_radius``.
    """

    corridor: tuple[float, float, float, float] | None = None
    goal: tuple[float, float] | None = None
    goal_tolerance: float | None = None
    robot_radius: float = BASE_RADIUS
    human_radius: float | None = None
    safe_distance: float | None = None
    center_offset: float = BASE_OFFSET


class TrialRecording(NamedTuple):
    """Where one trial went: ``world`` and ``metrics`` entity roots, its label and trial index."""

    label: str
    trial_index: int
    world: str
    metrics: str
    steps: int


class MonteCarloRecording(NamedTuple):
    """What ``record_monte_carlo`` wrote: the file, the worst and sampled trials (as recorded)."""

    path: Path
    worst: tuple[TrialRecording, ...]
    sample: tuple[TrialRecording, ...]
    stats: dict[str, float]


# ----------------------------------------------------------------------------------------------
# Scene from a scenario (duck-typed)
# ----------------------------------------------------------------------------------------------


def _get(obj: Any, name: str) -> Any:
    """``obj.name`` or ``obj[name]``; ``None`` if absent."""
    if obj is None:
        return None
    if isinstance(obj, Mapping):
        return obj.get(name)
    return getattr(obj, name, None)


def scene_from_scenario(scenario: Any, **overrides: Any) -> Scene:
    """The :class:`Scene` of an HSR scenario (``cbfkit_mj.hsr.scenario.Scenario``, or its
    ``to_dict()``): ``corridor.{xmin,xmax,ymin,ymax}`` (the wall planes), ``goal.position``,
    ``goal.tolerance``, ``human.radius`` and ``safe_distance`` (``R`` of ``h_ff``; for a dict,
    ``BASE_RADIUS + human.radius + controller.safety_margin`` as in the scenario). Read by
    attribute or key (duck typing); a part that is absent is left ``None`` and not drawn.
    ``overrides`` (``Scene`` fields) win; ``scenario=None`` gives an empty scene.
    """
    if isinstance(scenario, Scene):
        return scenario._replace(**overrides)
    fields: dict[str, Any] = {}
    corridor = _get(scenario, "corridor")
    if corridor is not None:
        bounds = [_get(corridor, n) for n in ("xmin", "xmax", "ymin", "ymax")]
        if any(v is None for v in bounds):
            raise ValueError(
                f"scenario.corridor must have xmin, xmax, ymin, ymax, got {corridor!r}"
            )
        fields["corridor"] = tuple(float(v) for v in bounds)
    goal = _get(scenario, "goal")
    if goal is not None:
        pos = _get(goal, "position")
        if pos is not None:
            g = _validate.as_array("scenario.goal.position", pos, (2,))
            fields["goal"] = (float(g[0]), float(g[1]))
        tol = _get(goal, "tolerance")
        fields["goal_tolerance"] = None if tol is None else float(tol)
    human_radius = _get(_get(scenario, "human"), "radius")
    if human_radius is not None:
        fields["human_radius"] = float(human_radius)
    safe = _get(scenario, "safe_distance")
    margin = _get(_get(scenario, "controller"), "safety_margin")
    if safe is None and human_radius is not None and margin is not None:
        safe = BASE_RADIUS + float(human_radius) + float(margin)
    if safe is not None:
        fields["safe_distance"] = float(safe)
    fields.update(overrides)
    return Scene(**fields)


# ----------------------------------------------------------------------------------------------
# Pure helpers: arrays for one trial
# ----------------------------------------------------------------------------------------------


class _TrialArrays(NamedTuple):
    t: np.ndarray  # (T,) [s]
    center: np.ndarray  # (T, 3) base centre, z = 0 [m]
    quat: np.ndarray  # (T, 4) xyzw, yaw about +z
    human: np.ndarray  # (T, 3)
    human_est: np.ndarray  # (T, 3)
    human_vel: np.ndarray  # (T, 3)
    u: np.ndarray  # (T, 2)
    u_nom: np.ndarray  # (T, 2)
    h: np.ndarray  # (T, nb)
    h_names: tuple[str, ...]
    status: np.ndarray  # (T,)
    slack: np.ndarray  # (T,)
    distance: np.ndarray  # (T,)
    trial_index: int


def _zcat(xy: np.ndarray, z: float = 0.0) -> np.ndarray:
    return np.concatenate([xy, np.full(xy.shape[:-1] + (1,), z)], axis=-1)


def _trial_arrays(traj: Any, k: int, center_offset: float) -> _TrialArrays:
    """Validate trial ``k`` of ``traj`` and turn it into the arrays that get logged."""
    t = _validate.as_array("trajectories.t", traj.t, (None,))
    T = t.shape[0]
    robot_all = _validate.as_array("trajectories.robot", traj.robot, (None, T, 4), finite=False)
    K = robot_all.shape[0]
    if isinstance(k, bool) or not isinstance(k, int | np.integer) or not 0 <= k < K:
        raise ValueError(f"k must be an integer in [0, {K}), got {k!r}")

    def get(name: str, shape: tuple[int | None, ...]) -> np.ndarray:
        arr = _validate.as_array(
            f"trajectories.{name}", getattr(traj, name), (K, T, *shape), finite=False
        )
        return arr[k]

    robot = robot_all[k]
    h = get("h", (None,))
    h_names = tuple(str(n) for n in traj.h_names)
    if len(h_names) != h.shape[1]:
        raise ValueError(
            f"trajectories.h_names must name every barrier (h has {h.shape[1]}), got {h_names!r}"
        )
    trial_index = np.asarray(traj.trial_index).reshape(-1)
    if trial_index.shape[0] != K:
        raise ValueError(
            f"trajectories.trial_index must have shape ({K},), got shape {trial_index.shape}"
        )
    theta = robot[:, 3]
    center = robot[:, :2] + center_offset * np.stack([np.cos(theta), np.sin(theta)], axis=-1)
    quat = np.stack([np.zeros(T), np.zeros(T), np.sin(theta / 2), np.cos(theta / 2)], axis=-1)
    human_est = get("human_est", (4,))
    return _TrialArrays(
        t=t,
        center=_zcat(center),
        quat=quat,
        human=_zcat(get("human", (2,))),
        human_est=_zcat(human_est[:, :2]),
        human_vel=_zcat(human_est[:, 2:]),
        u=get("u", (2,)),
        u_nom=get("u_nom", (2,)),
        h=h,
        h_names=h_names,
        status=get("status", ()),
        slack=get("slack", ()),
        distance=get("distance", ()),
        trial_index=int(trial_index[k]),
    )


_SAFE = re.compile(r"[^A-Za-z0-9_\-]+")


def _entity_name(name: str) -> str:
    """A barrier name as one entity path part (``h_r1``, ``h_ff``; other characters -> ``_``)."""
    out = _SAFE.sub("_", name).strip("_")
    return out or "unnamed"


def _circle(radius: float, z: float = 0.0, center: Sequence[float] = (0.0, 0.0)) -> np.ndarray:
    a = np.linspace(0.0, 2 * math.pi, _CIRCLE_SEGMENTS + 1)
    return np.stack(
        [center[0] + radius * np.cos(a), center[1] + radius * np.sin(a), np.full_like(a, z)], -1
    )


# ----------------------------------------------------------------------------------------------
# Logging (imperative shell)
# ----------------------------------------------------------------------------------------------


def _open(
    path: str | os.PathLike, blueprint: rrb.Blueprint, application_id: str, recording_id: str | None
) -> tuple[rr.RecordingStream, Path]:
    path = Path(path)
    if path.suffix != ".rrd":
        raise ValueError(f"path must end in .rrd, got {str(path)!r}")
    if not path.parent.is_dir():
        raise ValueError(f"path's folder must exist, got {str(path.parent)!r}")
    rec = rr.RecordingStream(
        application_id,
        recording_id=recording_id or uuid.uuid4().hex,
        make_default=False,
        make_thread_default=False,
    )
    if not rec.is_enabled():
        raise ValueError(
            f"Rerun logging must be enabled to write {str(path)!r}, got "
            f"RERUN={os.environ.get('RERUN')!r} in the environment"
        )
    rec.set_sinks(rr.FileSink(str(path)), default_blueprint=blueprint)
    return rec, path


def _log_scene(rec: rr.RecordingStream, scene: Scene) -> None:
    """Static floor, corridor walls and goal under ``world/scene``."""
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    if scene.corridor is not None:
        xmin, xmax, ymin, ymax = scene.corridor
        cx, cy = (xmin + xmax) / 2, (ymin + ymax) / 2
        hx, hy = (xmax - xmin) / 2, (ymax - ymin) / 2
        m = 0.5  # floor margin beyond the walls [m]
        rec.log(
            "world/scene/floor",
            rr.Boxes3D(
                centers=[[cx, cy, -0.005]],
                half_sizes=[[hx + m, hy + m, 0.005]],
                colors=[(200, 200, 200, 255)],
                fill_mode="solid",
            ),
            static=True,
        )
        w, hz = _WALL_THICKNESS / 2, _WALL_HEIGHT / 2
        rec.log(
            "world/scene/walls",
            rr.Boxes3D(
                centers=[
                    [cx, ymin - w, hz],
                    [cx, ymax + w, hz],
                    [xmin - w, cy, hz],
                    [xmax + w, cy, hz],
                ],
                half_sizes=[[hx + 2 * w, w, hz], [hx + 2 * w, w, hz], [w, hy, hz], [w, hy, hz]],
                colors=[(110, 110, 120, 255)],
                fill_mode="solid",
                labels=["y_min", "y_max", "x_min", "x_max"],
            ),
            static=True,
        )
    if scene.goal is not None:
        gx, gy = scene.goal
        rec.log(
            "world/scene/goal",
            rr.Points3D(
                [[gx, gy, 0.01]],
                radii=[0.05],
                colors=[(30, 170, 60, 255)],
                labels=["goal"],
            ),
            static=True,
        )
        if scene.goal_tolerance is not None:
            rec.log(
                "world/scene/goal/region",
                rr.LineStrips3D(
                    [_circle(scene.goal_tolerance, 0.01, (gx, gy))],
                    colors=[(30, 170, 60, 255)],
                    radii=[0.01],
                ),
                static=True,
            )


def _time_columns(a: _TrialArrays) -> list[rr.TimeColumn]:
    return [
        rr.TimeColumn("step", sequence=np.arange(a.t.shape[0], dtype=np.int64)),
        rr.TimeColumn("sim_time", duration=a.t),
    ]


def _log_trial(
    rec: rr.RecordingStream, a: _TrialArrays, scene: Scene, label: str, group: str | None
) -> TrialRecording:
    prefix = f"{group}/{label}" if group else label
    world, metrics = f"world/{prefix}", f"metrics/{prefix}"
    robot_color, human_color = _GROUP_COLORS.get(group, _GROUP_COLORS[None])
    idx = _time_columns(a)
    T = a.t.shape[0]

    # Robot: per-step pose, static shapes in its frame.
    rec.send_columns(
        f"{world}/robot",
        indexes=idx,
        columns=rr.Transform3D.columns(translation=a.center, quaternion=a.quat),
    )
    r = scene.robot_radius
    rec.log(
        f"{world}/robot/footprint",
        rr.Cylinders3D(
            lengths=[_ROBOT_HEIGHT],
            radii=[r],
            centers=[[0.0, 0.0, _ROBOT_HEIGHT / 2]],
            colors=[robot_color],
            labels=[label],
        ),
        static=True,
    )
    rec.log(
        f"{world}/robot/heading",
        rr.Arrows3D(
            origins=[[0.0, 0.0, _ROBOT_HEIGHT + 0.01]],
            vectors=[[1.5 * r, 0.0, 0.0]],
            colors=[(20, 20, 20, 255)],
            radii=[0.015],
        ),
        static=True,
    )
    # Human: per-step position, static body in its frame.
    rec.send_columns(
        f"{world}/human", indexes=idx, columns=rr.Transform3D.columns(translation=a.human)
    )
    if scene.human_radius is not None:
        rec.log(
            f"{world}/human/body",
            rr.Cylinders3D(
                lengths=[_HUMAN_HEIGHT],
                radii=[scene.human_radius],
                centers=[[0.0, 0.0, _HUMAN_HEIGHT / 2]],
                colors=[human_color],
            ),
            static=True,
        )
    if scene.safe_distance is not None:
        rec.log(
            f"{world}/human/safety",
            rr.LineStrips3D(
                [_circle(scene.safe_distance, 0.02)],
                colors=[human_color],
                radii=[0.008],
                labels=[f"R = {scene.safe_distance:g} m"],
            ),
            static=True,
        )
    if scene.human_radius is not None:
        contact = scene.robot_radius + scene.human_radius
        rec.log(
            f"{world}/human/contact",
            rr.LineStrips3D(
                [_circle(contact, 0.02)],
                colors=[(200, 30, 30, 255)],
                radii=[0.006],
            ),
            static=True,
        )
    # What the controller believes about the human.
    rec.send_columns(
        f"{world}/human_est",
        indexes=idx,
        columns=rr.Points3D.columns(positions=a.human_est + np.array([0.0, 0.0, 0.03])),
    )
    rec.log(
        f"{world}/human_est",
        rr.Points3D.from_fields(radii=[0.03], colors=[(90, 90, 90, 255)]),
        static=True,
    )
    rec.send_columns(
        f"{world}/human_est/velocity",
        indexes=idx,
        columns=rr.Arrows3D.columns(
            origins=a.human_est + np.array([0.0, 0.0, 0.03]), vectors=a.human_vel
        ),
    )
    # Whole paths as line strips.
    rec.log(
        f"{world}/path/robot",
        rr.LineStrips3D(
            [a.center + np.array([0.0, 0.0, 0.01])],
            colors=[robot_color],
            radii=[0.01],
        ),
        static=True,
    )
    rec.log(
        f"{world}/path/human",
        rr.LineStrips3D(
            [a.human + np.array([0.0, 0.0, 0.01])],
            colors=[human_color],
            radii=[0.01],
        ),
        static=True,
    )

    # Per-step scalars.
    for j, name in enumerate(a.h_names):
        ent = f"{metrics}/h/{_entity_name(name)}"
        rec.send_columns(ent, indexes=idx, columns=rr.Scalars.columns(scalars=a.h[:, j]))
        rec.log(ent, rr.SeriesLines(names=[f"{label} {name}"]), static=True)
    dark = tuple(int(c * 0.55) for c in robot_color[:3]) + (255,)
    for j, (name, color) in enumerate((("accel", robot_color), ("omega", dark))):
        ent = f"{metrics}/u/{name}"
        both = np.stack([a.u[:, j], a.u_nom[:, j]], axis=-1)  # (T, 2): [u, u_nom]
        rec.send_columns(ent, indexes=idx, columns=rr.Scalars.columns(scalars=both))
        rec.log(
            ent,
            rr.SeriesLines(
                names=[f"{label} u_{name}", f"{label} u_nom_{name}"],
                colors=[color, (150, 150, 150, 255)],
            ),
            static=True,
        )
    for name, values, color in (
        ("qp/status", a.status, robot_color),
        ("qp/slack", a.slack, dark),
        ("distance", a.distance, robot_color),
    ):
        ent = f"{metrics}/{name}"
        rec.send_columns(ent, indexes=idx, columns=rr.Scalars.columns(scalars=values))
        rec.log(
            ent,
            rr.SeriesLines(names=[f"{label} {name.split('/')[-1]}"], colors=[color]),
            static=True,
        )
    return TrialRecording(
        label=label, trial_index=a.trial_index, world=world, metrics=metrics, steps=T
    )


def make_blueprint(trials: Sequence[str], *, monte_carlo: bool = False) -> rrb.Blueprint:
    """The default layout: the 3D world beside time series of ``h_k``, ``u`` vs ``u_nom``, QP
    status/slack and distance of the given trials; Monte Carlo files add a tab of batch
    statistics per trial. ``trials``: entity prefixes below ``world/`` and ``metrics/`` (the
    ``group/label`` or ``label`` of each recorded trial, e.g. ``"worst/trial_0042"``)."""

    def series(name: str, sub: str) -> rrb.TimeSeriesView:
        # Entity path filters take `**` only at the end, so list each trial's subtree.
        contents = [f"+ /metrics/{p}/{sub}" for p in trials] or ["- /**"]
        return rrb.TimeSeriesView(name=name, origin="/metrics", contents=contents)

    plots = rrb.Vertical(
        series("Barrier values h_k", "h/**"),
        series("u vs u_nom", "u/**"),
        series("QP status and slack", "qp/**"),
        series("Distance to human [m]", "distance"),
    )
    world = rrb.Spatial3DView(name="World", origin="/world")
    main = rrb.Horizontal(world, plots, column_shares=[3, 2], name="Trials")
    if not monte_carlo:
        return rrb.Blueprint(main, rrb.TimePanel(timeline="sim_time"))
    batch = rrb.Horizontal(
        rrb.TextDocumentView(name="Summary", origin="/batch/summary"),
        rrb.TimeSeriesView(name="Per-trial metrics (timeline: trial)", origin="/batch/trials"),
        column_shares=[1, 2],
        name="Batch",
    )
    return rrb.Blueprint(rrb.Tabs(main, batch, active_tab=0), rrb.TimePanel(timeline="sim_time"))


def record_trial(
    trajectories: Any,
    k: int,
    path_or_stream: str | os.PathLike | rr.RecordingStream,
    *,
    scene: Scene | Any = None,
    label: str | None = None,
    group: str | None = None,
    application_id: str = APPLICATION_ID,
    recording_id: str | None = None,
) -> TrialRecording:
    """Record kept trial ``k`` (row of the ``K`` axis) of ``trajectories``.

    ``trajectories``: a ``Trajectories`` (see the module docstring) or a ``MonteCarloResult``
    (its ``trajectories`` are used and its ``scenario`` gives the scene unless ``scene`` is
    passed). ``path_or_stream``: a ``.rrd`` path (a new recording with the default blueprint is
    written and closed) or an open ``rr.RecordingStream`` (logged into, left open; the scene is
    logged too). ``scene``: a :class:`Scene` or a scenario object (see ``scene_from_scenario``).
    ``label`` defaults to ``trial_<trial_index:04d>``; ``group`` adds a path level.

    Returns the entity roots written.
    """
    if hasattr(trajectories, "trajectories"):  # a MonteCarloResult
        if scene is None:
            scene = getattr(trajectories, "scenario", None)
        trajectories = trajectories.trajectories
    sc = scene_from_scenario(scene)
    arrays = _trial_arrays(trajectories, k, sc.center_offset)
    label = label if label is not None else f"trial_{arrays.trial_index:04d}"
    if _entity_name(label) != label:
        raise ValueError(f"label must be letters, digits, '_' or '-', got {label!r}")
    if group is not None and _entity_name(group) != group:
        raise ValueError(f"group must be letters, digits, '_' or '-', got {group!r}")
    if isinstance(path_or_stream, rr.RecordingStream):
        _log_scene(path_or_stream, sc)
        return _log_trial(path_or_stream, arrays, sc, label, group)
    prefix = f"{group}/{label}" if group else label
    rec, _ = _open(path_or_stream, make_blueprint([prefix]), application_id, recording_id)
    try:
        _log_scene(rec, sc)
        return _log_trial(rec, arrays, sc, label, group)
    finally:
        rec.disconnect()  # flushes and writes the footer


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
    ``robustness_<requirement>`` of :mod:`cbfkit_mj.requirements`)."""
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
    (:func:`cbfkit_mj.hsr.metrics.summary_stats` of the metric table: counts such as
    ``collisions``, ``safe_set_violations``, ``speed_limit_violations``,
    ``collisions_robot_moving``, rates, ``<rate>_ci95`` as ``<key>_lo`` / ``<key>_hi``, extrema
    [m], step counts; those without a value, e.g. the mean time to goal of a batch that never
    reached it, are left out), ``min_distance_p05`` [m], the lowest STL robustness and the
    violation count of every ``robustness_<requirement>`` column, and ``wall_s`` /
    ``env_steps_per_s`` where the result has them."""
    from cbfkit_mj.hsr.metrics import METRIC_NAMES, host_totals, summary_stats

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
        lines += ["", f"Recorded {'all ' if n == kept else ''}{n} of the {kept} kept trials "
                      f"(of {b})."]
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
    return "\n".join(lines) + "\n"


def _pick(
    kept_pos: np.ndarray, min_distance: np.ndarray, worst_k: int, sample: int | None, key: Any
) -> tuple[np.ndarray, np.ndarray]:
    """Rows (of the kept axis; ``kept_pos`` their positions in ``min_distance (B,)``) of the
    ``worst_k`` smallest ``min_distance`` trials, then ``sample`` rows drawn uniformly without
    replacement from the rest with ``key`` (``None``: every other row, in trial order)."""
    from cbfkit_mj.hsr.metrics import worst_first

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
    timeline; ``batch/summary`` is a markdown table. Returns what was recorded.
    """
    for name, value in (("worst_k", worst_k), ("sample", sample)):
        if value is not None and (isinstance(value, bool) or not isinstance(value, int)
                                  or value < 0):
            raise ValueError(f"{name} must be an integer >= 0, got {value!r}")
    worst_k = _default_worst_k(result) if worst_k is None else worst_k
    traj = result.trajectories
    metrics = _batch_metrics(result)
    B = metrics["min_distance"].shape[0]
    first = int(getattr(result, "first_trial", 0) or 0)
    kept = np.asarray(traj.trial_index).reshape(-1).astype(np.int64)
    if kept.size and (kept.min() < first or kept.max() >= first + B):
        raise ValueError(
            f"trajectories.trial_index must lie in [{first}, {first + B}), got {kept}"
        )
    if key is None and sample is not None and sample > 0:
        import jax

        seed = getattr(result, "seed", None)
        if seed is None:
            raise ValueError("key must be a jax.random key when result.seed is absent, got None")
        key = jax.random.key(int(seed))
    worst_rows, sample_rows = _pick(kept - first, metrics["min_distance"], worst_k, sample, key)
    sc = scene_from_scenario(scene if scene is not None else getattr(result, "scenario", None))
    stats = _batch_stats(metrics, result)

    # Validate every trial before the file is created.
    chosen = [
        (group, f"trial_{kept[r]:04d}", _trial_arrays(traj, int(r), sc.center_offset))
        for group, rows in (("worst", worst_rows), ("sample", sample_rows))
        for r in rows
    ]
    prefixes = [f"{group}/{label}" for group, label, _ in chosen]
    rec, path = _open(
        path, make_blueprint(prefixes, monte_carlo=True), application_id, recording_id
    )
    try:
        _log_scene(rec, sc)
        logged = [(g, _log_trial(rec, arrays, sc, label, g)) for g, label, arrays in chosen]
        worst = tuple(t for g, t in logged if g == "worst")
        sampled = tuple(t for g, t in logged if g == "sample")
        for name, value in stats.items():
            rec.log(f"batch/stats/{name}", rr.Scalars(value), static=True)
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
                _summary_markdown(stats, result, worst, sampled, global_worst,
                                  drawn=sample is not None, kept=int(kept.size)),
                media_type=rr.MediaType.MARKDOWN,
            ),
            static=True,
        )
    finally:
        rec.disconnect()
    return MonteCarloRecording(path=path, worst=worst, sample=sampled, stats=stats)
