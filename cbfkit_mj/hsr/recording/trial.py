"""One trial in a Rerun recording: its arrays, entities and timelines (:func:`record_trial`),
and the viewer layout (:func:`make_blueprint`).

See :mod:`cbfkit_mj.hsr.recording` for the entity layout and the timelines.
"""

from __future__ import annotations

import math
import os
import re
import uuid
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from cbfkit_mj import _validate
from cbfkit_mj.hsr.recording.scene import (
    _CIRCLE_SEGMENTS,
    _GROUP_COLORS,
    _HUMAN_HEIGHT,
    _ROBOT_HEIGHT,
    _WALL_HEIGHT,
    _WALL_THICKNESS,
    APPLICATION_ID,
    Scene,
    TrialRecording,
    scene_from_scenario,
)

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


__all__ = [
    "make_blueprint",
    "record_trial",
]
