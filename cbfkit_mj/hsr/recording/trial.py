"""One trial in a Rerun recording: its robots, people, estimates and time series
(:func:`record_trial`), and the viewer layout (:func:`make_blueprint`).

See :mod:`cbfkit_mj.hsr.recording` for the entity layout and the timelines.
"""

from __future__ import annotations

import math
import os
import uuid
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from cbfkit_mj.hsr.recording.arrays import TrialArrays, _entity_name, trial_arrays
from cbfkit_mj.hsr.recording.scene import (
    _CIRCLE_SEGMENTS,
    _HUMAN_HEIGHT,
    _ROBOT_HEIGHT,
    _WALL_HEIGHT,
    _WALL_THICKNESS,
    APPLICATION_ID,
    Scene,
    TrialRecording,
    human_rgba,
    robot_rgba,
    scene_from_scenario,
)

_GOAL_COLOR = (30, 170, 60, 255)
_LIFT = np.array([0.0, 0.0, 0.03])  # estimates drawn 3 cm above the floor [m]


def _circle(radius: float, z: float = 0.0, center: Sequence[float] = (0.0, 0.0)) -> np.ndarray:
    a = np.linspace(0.0, 2 * math.pi, _CIRCLE_SEGMENTS + 1)
    return np.stack(
        [center[0] + radius * np.cos(a), center[1] + radius * np.sin(a), np.full_like(a, z)], -1
    )


def _dark(color: tuple[int, ...], f: float = 0.55) -> tuple[int, int, int, int]:
    return (*(int(c * f) for c in color[:3]), 255)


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


def _check_scene(scene: Scene, robots: int, people: int) -> None:
    """Raise ``ValueError`` (before anything is written) unless every per-agent field of
    ``scene`` fits ``robots`` M and ``people`` H."""
    for name in ("goals", "goal_tolerances"):
        scene.per_agent(name, robots)
    for name in ("human_radii", "safe_distances"):
        scene.per_agent(name, people)


def _log_scene(rec: rr.RecordingStream, scene: Scene, robots: int = 1) -> None:
    """Static floor, corridor walls and every robot's goal (``goal_i``) under ``world/scene``."""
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
    goals = scene.per_agent("goals", robots)
    tolerances = scene.per_agent("goal_tolerances", robots)
    for i, (goal, tol) in enumerate(zip(goals, tolerances, strict=True)):
        if goal is None:
            continue
        gx, gy = goal
        rec.log(
            f"world/scene/goal_{i}",
            rr.Points3D(
                [[gx, gy, 0.01]],
                radii=[0.05],
                colors=[_GOAL_COLOR],
                labels=["goal" if robots == 1 else f"goal {i}"],
            ),
            static=True,
        )
        if tol is not None:
            rec.log(
                f"world/scene/goal_{i}/region",
                rr.LineStrips3D([_circle(tol, 0.01, (gx, gy))], colors=[_GOAL_COLOR], radii=[0.01]),
                static=True,
            )


def _time_columns(a: TrialArrays) -> list[rr.TimeColumn]:
    return [
        rr.TimeColumn("step", sequence=np.arange(a.t.shape[0], dtype=np.int64)),
        rr.TimeColumn("sim_time", duration=a.t),
    ]


def _series(
    rec: rr.RecordingStream,
    ent: str,
    idx: list[rr.TimeColumn],
    values: np.ndarray,
    names: list[str],
    colors: list[tuple[int, ...]] | None = None,
) -> None:
    """``values (T,)`` or ``(T, n)`` as scalar series ``names`` at ``ent``."""
    rec.send_columns(ent, indexes=idx, columns=rr.Scalars.columns(scalars=values))
    rec.log(ent, rr.SeriesLines(names=names, colors=colors), static=True)


def _points(positions: np.ndarray) -> Any:
    """Per-step point columns of ``positions (T, n, 3)``: ``n`` instances per step."""
    T, n = positions.shape[:2]
    return rr.Points3D.columns(positions=positions.reshape(-1, 3)).partition(np.full(T, n))


def _log_robot(
    rec: rr.RecordingStream,
    a: TrialArrays,
    i: int,
    scene: Scene,
    prefix: tuple[str, str, str],
    group: str | None,
    idx: list[rr.TimeColumn],
) -> None:
    """Robot ``i``: pose, base, estimates of its obstacles, path and time series."""
    world, metrics, label = prefix
    M = a.robots
    color = robot_rgba(i, group)
    name = label if M == 1 else f"{label} robot {i}"
    ent = f"{world}/robot_{i}"
    rec.send_columns(
        ent,
        indexes=idx,
        columns=rr.Transform3D.columns(translation=a.center[:, i], quaternion=a.quat[:, i]),
    )
    r = scene.robot_radius
    rec.log(
        f"{ent}/footprint",
        rr.Cylinders3D(
            lengths=[_ROBOT_HEIGHT],
            radii=[r],
            centers=[[0.0, 0.0, _ROBOT_HEIGHT / 2]],
            colors=[color],
            labels=[name],
        ),
        static=True,
    )
    rec.log(
        f"{ent}/heading",
        rr.Arrows3D(
            origins=[[0.0, 0.0, _ROBOT_HEIGHT + 0.01]],
            vectors=[[1.5 * r, 0.0, 0.0]],
            colors=[(20, 20, 20, 255)],
            radii=[0.015],
        ),
        static=True,
    )
    if M > 1 and scene.robot_safe_distance is not None:
        rec.log(
            f"{ent}/safety",
            rr.LineStrips3D(
                [_circle(scene.robot_safe_distance, 0.02)],
                colors=[color],
                radii=[0.006],
                labels=[f"R = {scene.robot_safe_distance:g} m"],
            ),
            static=True,
        )
    # What robot i believes about its obstacles: O points per step, labelled by obstacle.
    obstacles = a.obstacles[i]
    labels = [o.label for o in obstacles]
    colors = [
        _dark((human_rgba if o.kind == "person" else robot_rgba)(o.index, group), 0.7)
        for o in obstacles
    ]
    est = f"{world}/estimates/robot_{i}"
    rec.send_columns(est, indexes=idx, columns=_points(a.est[:, i] + _LIFT))
    rec.log(
        est,
        rr.Points3D.from_fields(radii=[0.03], colors=colors, labels=labels, show_labels=False),
        static=True,
    )
    T, _, O = a.est.shape[:3]
    rec.send_columns(
        f"{est}/velocity",
        indexes=idx,
        columns=rr.Arrows3D.columns(
            origins=(a.est[:, i] + _LIFT).reshape(-1, 3), vectors=a.est_vel[:, i].reshape(-1, 3)
        ).partition(np.full(T, O)),
    )
    rec.log(f"{est}/velocity", rr.Arrows3D.from_fields(colors=colors), static=True)
    if a.measurement is not None:
        meas = f"{world}/measurements/robot_{i}"
        rec.send_columns(meas, indexes=idx, columns=_points(a.measurement[:, i] + _LIFT))
        rec.log(
            meas,
            rr.Points3D.from_fields(radii=[0.015], colors=colors, labels=labels, show_labels=False),
            static=True,
        )
    rec.log(
        f"{world}/path/robot_{i}",
        rr.LineStrips3D(
            [a.center[:, i] + np.array([0.0, 0.0, 0.01])], colors=[color], radii=[0.01]
        ),
        static=True,
    )
    # Per-step scalars under metrics/.../robot_i.
    m = f"{metrics}/robot_{i}"
    for j, h_name in enumerate(a.h_names[i]):
        _series(rec, f"{m}/h/{_entity_name(h_name)}", idx, a.h[:, i, j], [f"{name} {h_name}"])
    dark = _dark(color)
    for j, (u_name, c) in enumerate((("accel", color), ("omega", dark))):
        both = np.stack([a.u[:, i, j], a.u_nom[:, i, j]], axis=-1)  # (T, 2): [u, u_nom]
        _series(
            rec,
            f"{m}/u/{u_name}",
            idx,
            both,
            [f"{name} u_{u_name}", f"{name} u_nom_{u_name}"],
            [c, (150, 150, 150, 255)],
        )
    _series(rec, f"{m}/qp/status", idx, a.status[:, i], [f"{name} status"], [color])
    _series(rec, f"{m}/qp/slack", idx, a.slack[:, i], [f"{name} slack"], [dark])
    safe = scene.per_agent("safe_distances", a.people)
    for c, o in enumerate(obstacles):
        r_safe = safe[o.index] if o.kind == "person" else scene.robot_safe_distance
        text = "" if r_safe is None else f" (R = {r_safe:g} m)"
        _series(
            rec,
            f"{m}/distance/{o.entity}",
            idx,
            a.distance[:, i, c],
            [f"{label} robot {i} - {o.label}{text}"],
            [colors[c]],
        )


def _log_person(
    rec: rr.RecordingStream,
    a: TrialArrays,
    j: int,
    scene: Scene,
    world: str,
    group: str | None,
    idx: list[rr.TimeColumn],
) -> None:
    """Person ``j``: position, body, safe and contact circles, path."""
    color = human_rgba(j, group)
    ent = f"{world}/human_{j}"
    rec.send_columns(ent, indexes=idx, columns=rr.Transform3D.columns(translation=a.human[:, j]))
    radius = scene.per_agent("human_radii", a.people)[j]
    safe = scene.per_agent("safe_distances", a.people)[j]
    if radius is not None:
        rec.log(
            f"{ent}/body",
            rr.Cylinders3D(
                lengths=[_HUMAN_HEIGHT],
                radii=[radius],
                centers=[[0.0, 0.0, _HUMAN_HEIGHT / 2]],
                colors=[color],
            ),
            static=True,
        )
    if safe is not None:
        rec.log(
            f"{ent}/safety",
            rr.LineStrips3D(
                [_circle(safe, 0.02)], colors=[color], radii=[0.008], labels=[f"R = {safe:g} m"]
            ),
            static=True,
        )
    if radius is not None:
        rec.log(
            f"{ent}/contact",
            rr.LineStrips3D(
                [_circle(scene.robot_radius + radius, 0.02)],
                colors=[(200, 30, 30, 255)],
                radii=[0.006],
            ),
            static=True,
        )
    rec.log(
        f"{world}/path/human_{j}",
        rr.LineStrips3D([a.human[:, j] + np.array([0.0, 0.0, 0.01])], colors=[color], radii=[0.01]),
        static=True,
    )


def _log_trial(
    rec: rr.RecordingStream, a: TrialArrays, scene: Scene, label: str, group: str | None
) -> TrialRecording:
    prefix = f"{group}/{label}" if group else label
    world, metrics = f"world/{prefix}", f"metrics/{prefix}"
    idx = _time_columns(a)
    for i in range(a.robots):
        _log_robot(rec, a, i, scene, (world, metrics, label), group, idx)
    for j in range(a.people):
        _log_person(rec, a, j, scene, world, group, idx)
    return TrialRecording(
        label=label, trial_index=a.trial_index, world=world, metrics=metrics, steps=a.t.shape[0]
    )


def make_blueprint(
    trials: Sequence[str], *, monte_carlo: bool = False, robots: int = 1
) -> rrb.Blueprint:
    """The default layout: the 3D world beside time series of every robot's barriers ``h_k``,
    ``u`` vs ``u_nom``, QP status/slack and distances to its obstacles, for the given trials;
    Monte Carlo files add a tab of batch statistics per trial. ``trials``: entity prefixes
    below ``world/`` and ``metrics/`` (the ``group/label`` or ``label`` of each recorded trial,
    e.g. ``"worst/trial_0042"``); ``robots``: ``M``, the robots of each trial."""

    def series(name: str, sub: str) -> rrb.TimeSeriesView:
        # Entity path filters take `**` only at the end, so list each trial's and robot's subtree.
        contents = [
            f"+ /metrics/{p}/robot_{i}/{sub}" for p in trials for i in range(int(robots))
        ] or ["- /**"]
        return rrb.TimeSeriesView(name=name, origin="/metrics", contents=contents)

    plots = rrb.Vertical(
        series("Barrier values h_k", "h/**"),
        series("u vs u_nom", "u/**"),
        series("QP status and slack", "qp/**"),
        series("Distance to every obstacle [m]", "distance/**"),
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
    """Record kept trial ``k`` (row of the ``K`` axis) of ``trajectories``: every robot, person,
    estimate and time series of it.

    ``trajectories``: a ``Trajectories`` of ``M`` robots and ``H`` people (shapes in
    :func:`cbfkit_mj.hsr.agent_views.check_trajectories`) or a ``MonteCarloResult`` (its
    ``trajectories`` are used and its ``scenario`` gives the scene unless ``scene`` is
    passed). ``path_or_stream``: a ``.rrd`` path (a new recording with the default blueprint is
    written and closed) or an open ``rr.RecordingStream`` (logged into, left open; the scene is
    logged too). ``scene``: a :class:`Scene` or a scenario object (see ``scene_from_scenario``).
    ``label`` defaults to ``trial_<trial_index:04d>``; ``group`` adds a path level.

    Returns the entity roots written. Raises ``ValueError`` naming the field and its shape on
    bad trajectories, before any file is written.
    """
    if hasattr(trajectories, "trajectories"):  # a MonteCarloResult
        if scene is None:
            scene = getattr(trajectories, "scenario", None)
        trajectories = trajectories.trajectories
    sc = scene_from_scenario(scene)
    arrays = trial_arrays(trajectories, k, sc.center_offset)
    label = label if label is not None else f"trial_{arrays.trial_index:04d}"
    if _entity_name(label) != label:
        raise ValueError(f"label must be letters, digits, '_' or '-', got {label!r}")
    if group is not None and _entity_name(group) != group:
        raise ValueError(f"group must be letters, digits, '_' or '-', got {group!r}")
    _check_scene(sc, arrays.robots, arrays.people)
    if isinstance(path_or_stream, rr.RecordingStream):
        _log_scene(path_or_stream, sc, arrays.robots)
        return _log_trial(path_or_stream, arrays, sc, label, group)
    prefix = f"{group}/{label}" if group else label
    blueprint = make_blueprint([prefix], robots=arrays.robots)
    rec, _ = _open(path_or_stream, blueprint, application_id, recording_id)
    try:
        _log_scene(rec, sc, arrays.robots)
        return _log_trial(rec, arrays, sc, label, group)
    finally:
        rec.disconnect()  # flushes and writes the footer


__all__ = [
    "make_blueprint",
    "record_trial",
]
