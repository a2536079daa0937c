"""Rerun recordings: read them back and compare with the arrays that were logged.

Synthetic Monte Carlo results (closed-form unicycle arcs and straight-walking people, one robot
and one person or two robots and three people) follow the ``MonteCarloResult`` /
``Trajectories`` shapes of ``cbfkit_mj.hsr.results``, so these tests do not depend on the
simulator; one test records a real small run of ``cbfkit_mj.hsr.montecarlo``.
No network: file sinks only, and the one server test binds loopback.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, NamedTuple

import jax
import numpy as np
import pyarrow as pa
import pytest
import rerun as rr
from rerun.chunk import RrdReader

from cbfkit_mj.cli.args import UsageError
from cbfkit_mj.hsr import recording as rec_mod
from cbfkit_mj.hsr.recording import Scene, record_monte_carlo, record_trial, scene_from_scenario
from cbfkit_mj.hsr.recording import cli as recording_cli

# --------------------------------------------------------------------------------------------
# Fixtures: analytics off (config in a temp dir), synthetic results
# --------------------------------------------------------------------------------------------


@pytest.fixture(scope="module", autouse=True)
def _no_analytics(tmp_path_factory: pytest.TempPathFactory):
    """Keep Rerun's config in a temp dir with analytics disabled (the SDK and the CLI read it)."""
    home = tmp_path_factory.mktemp("rerun_home")
    saved = {k: os.environ.get(k) for k in ("XDG_CONFIG_HOME", "XDG_DATA_HOME")}
    os.environ["XDG_CONFIG_HOME"] = str(home / "config")
    os.environ["XDG_DATA_HOME"] = str(home / "data")
    subprocess.run(
        [recording_cli.rerun_executable(), "analytics", "disable"],
        check=True,
        capture_output=True,
        timeout=60,
    )
    yield
    for k, v in saved.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v


class Traj(NamedTuple):
    t: np.ndarray
    robot: np.ndarray
    human: np.ndarray
    human_est: np.ndarray
    measurement: np.ndarray | None
    u: np.ndarray
    u_nom: np.ndarray
    h: np.ndarray
    h_names: list[list[str]]
    status: np.ndarray
    slack: np.ndarray
    distance: np.ndarray
    contact: np.ndarray | None
    trial_index: np.ndarray


class Result(NamedTuple):
    collision: np.ndarray
    goal_reached: np.ndarray
    min_distance: np.ndarray
    corridor_violation: np.ndarray
    qp_infeasible_steps: np.ndarray
    time_to_goal: np.ndarray
    trajectories: Traj
    scenario: Any
    backend: str
    seed: int
    wall_s: float
    env_steps_per_s: float
    metrics: dict | None = None
    agents: dict | None = None


CORRIDOR = (-1.0, 6.0, -1.2, 1.3)
GOAL = (5.0, 0.2)
R_SAFE, R_HUMAN = 0.55, 0.25
R_ROBOT = 0.53  # safe distance of two robots' centres
SCENE = Scene(
    corridor=CORRIDOR,
    goals=(GOAL,),
    goal_tolerances=(0.15,),
    human_radii=(R_HUMAN,),
    safe_distances=(R_SAFE,),
)
WALLS = ["h_r1", "h_r2", "h_r3", "h_r4", "h_v"]
H_NAMES = ["h_ff", *WALLS]
#: two robots and three people, each with their own goal, radius and safe distance
FLEET_GOALS = ((5.0, 0.2), (5.0, -0.6))
FLEET_RADII = (0.25, 0.2, 0.3)
FLEET_SAFE = (0.55, 0.5, 0.6)
FLEET_SCENE = Scene(
    corridor=CORRIDOR,
    goals=FLEET_GOALS,
    goal_tolerances=(0.15,),
    human_radii=FLEET_RADII,
    safe_distances=FLEET_SAFE,
    robot_safe_distance=R_ROBOT,
)


def barrier_names(M: int, H: int, i: int) -> list[str]:
    """Robot ``i``'s barrier names, as ``cbfkit_mj.hsr.obstacles.barrier_names`` gives them."""
    if M == 1 and H == 1:
        return list(H_NAMES)
    others = [f"h_ff_r{j}" for j in range(M) if j != i]
    return [*(f"h_ff_p{j}" for j in range(H)), *others, *WALLS]


def others(M: int) -> np.ndarray:
    return np.array([[j for j in range(M) if j != i] for i in range(M)], int).reshape(M, M - 1)


def synthetic_trajectories(
    K: int,
    T: int,
    dt: float = 0.05,
    trial_index: np.ndarray | None = None,
    M: int = 1,
    H: int = 1,
    safe: tuple[float, ...] = (R_SAFE,),
) -> Traj:
    """Closed-form data: robot ``i`` of trial ``k`` drives a circular arc (speed 0.2, turn rate
    0.1 + 0.05 k + 0.02 i) from ``(0, 0.1 k + 0.6 i)``; person ``j`` walks a straight line from
    ``(4 + 0.1 k + 0.3 j, -1 + 0.2 j)`` at ``(-0.3, 0.1)`` m/s; each robot's estimates are the
    true obstacle positions plus a known offset; barriers by the paper's formulas (``safe``:
    the people's safe distances, one for all or one each)."""
    t = np.arange(T) * dt
    k = np.arange(K)[:, None, None]
    i = np.arange(M)[None, None, :]
    tt = t[None, :, None]
    v, w = 0.2, 0.1 + 0.05 * k + 0.02 * i
    th0 = 0.05 * k + 0 * i
    th = th0 + w * tt  # (K, T, M)
    x = v / w * (np.sin(th) - np.sin(th0))
    y = 0.1 * k + 0.6 * i - v / w * (np.cos(th) - np.cos(th0))
    robot = np.stack([x, y, np.full_like(x, v), th], axis=-1)
    j = np.arange(H)[None, None, :]
    human = np.stack([4.0 + 0.1 * k + 0.3 * j - 0.3 * tt, -1.0 + 0.2 * j + 0.1 * tt + 0 * k], -1)
    heading = np.stack([np.cos(th), np.sin(th)], -1)
    centre = robot[..., :2] + 0.11 * heading  # (K, T, M, 2)
    o = others(M)
    pos = np.concatenate(
        [np.broadcast_to(human[:, :, None], (K, T, M, H, 2)), centre[:, :, o]], axis=3
    )  # (K, T, M, O, 2): the people, then the other robots
    vel = np.concatenate(
        [np.broadcast_to([-0.3, 0.1], (K, T, M, H, 2)), (v * heading)[:, :, o]], axis=3
    )
    O = H + M - 1
    c = np.arange(O)[None, None, None, :, None]
    wobble = 0.01 * np.stack([np.sin(t), np.cos(t)], -1)[None, :, None, None, :]
    human_est = np.concatenate([pos + wobble * (1 + c + i[..., None, None]), vel], axis=-1)
    dist = np.linalg.norm(centre[:, :, :, None] - pos, axis=-1)  # (K, T, M, O)
    R = np.array([*np.broadcast_to(safe, (H,)), *[R_ROBOT] * (M - 1)])
    xmin, xmax, ymin, ymax = CORRIDOR
    walls = np.stack(
        [
            v * np.cos(th) + x - xmin,
            xmax - x - v * np.cos(th),
            v * np.sin(th) + y - ymin,
            ymax - y - v * np.sin(th),
            0.222 - np.full_like(x, v),
        ],
        axis=-1,
    )
    h = np.concatenate([dist**2 - R**2, walls], axis=-1)
    u = np.stack([np.zeros_like(x), np.broadcast_to(w, x.shape)], -1)
    u_nom = np.stack([0.1 * np.cos(tt) + 0 * k + 0 * i, w + 0.2 * np.sin(tt)], -1)
    closest = dist.min(axis=-1)
    return Traj(
        t=t,
        robot=robot,
        human=human,
        human_est=human_est,
        measurement=pos - wobble,
        u=u,
        u_nom=u_nom,
        h=h,
        h_names=[barrier_names(M, H, a) for a in range(M)],
        status=(closest < 1.5).astype(np.int32),
        slack=np.maximum(0.0, 1.5 - closest),
        distance=dist,
        contact=dist < 0.465,
        trial_index=np.arange(K) if trial_index is None else np.asarray(trial_index),
    )


def fleet_trajectories(K: int = 2, T: int = 15, trial_index=None) -> Traj:
    """Two robots, three people (``FLEET_SCENE``)."""
    return synthetic_trajectories(K, T, trial_index=trial_index, M=2, H=3, safe=FLEET_SAFE)


def synthetic_result(B: int = 30, K: int = 6, T: int = 40, M: int = 1, H: int = 1) -> Result:
    kept = np.array([2, 5, 11, 17, 23, 29])[:K]
    safe = FLEET_SAFE if (M, H) == (2, 3) else (R_SAFE,)
    traj = synthetic_trajectories(K, T, trial_index=kept, M=M, H=H, safe=safe)
    rng = np.random.default_rng(0)
    md = rng.uniform(0.6, 2.0, B)
    md[kept] = traj.distance[..., :, :H].min(axis=(1, 2, 3))
    md[7] = 0.05  # the batch's worst trial was not kept
    ttg = np.where(rng.uniform(size=B) < 0.8, rng.uniform(10, 20, B), np.inf)
    return Result(
        collision=md < 0.46,
        goal_reached=np.isfinite(ttg),
        min_distance=md,
        corridor_violation=rng.uniform(size=B) < 0.1,
        qp_infeasible_steps=rng.integers(0, 3, B),
        time_to_goal=ttg,
        trajectories=traj,
        scenario=SCENE if M == H == 1 else FLEET_SCENE,
        backend="synthetic",
        seed=3,
        wall_s=1.5,
        env_steps_per_s=2.0e4,
    )


def synthetic_agents(B: int, M: int, O: int) -> dict[str, np.ndarray]:
    """Per-robot ``(B, M)`` and per-pair ``(B, M, O)`` metrics with known values: pair ``(i,
    c)`` of trial ``b`` came within ``0.45 + 0.05 c + 0.1 i + 0.01 b`` m."""
    rng = np.random.default_rng(1)
    b, i, c = np.meshgrid(np.arange(B), np.arange(M), np.arange(O), indexing="ij")
    md = 0.45 + 0.05 * c + 0.1 * i + 0.01 * b
    ttg = np.where(rng.uniform(size=(B, M)) < 0.7, rng.uniform(10, 20, (B, M)), np.inf)
    return {
        "goal_reached": np.isfinite(ttg),
        "time_to_goal": ttg,
        "max_speed": np.full((B, M), 0.2),
        "qp_infeasible_steps": rng.integers(0, 3, (B, M)),
        "final_speed": np.where(np.isfinite(ttg), 0.0, rng.choice([0.0, 0.1], (B, M))),
        "final_goal_distance": np.where(np.isfinite(ttg), 0.1, 1.0),
        "max_tilt": np.where(b[:, :, 0] == 1, 2.0, 0.03),  # trial 1: every robot knocked over
        "pair_min_distance": md,
        "pair_collision": md < 0.47,
        "pair_collision_moving": (md < 0.47) & (b % 2 == 0),
        "pair_collision_approaching": (md < 0.47) & (b % 4 == 0),
        "pair_safe_violation": md < 0.55,
        "pair_violation_steps": np.where(md < 0.55, 3 + c, 0),
        "pair_final_touch": np.zeros((B, M, O), bool),
        "pair_final_distance": md + 0.2,
    }


# --------------------------------------------------------------------------------------------
# Reading recordings back
# --------------------------------------------------------------------------------------------


class Readback(NamedTuple):
    static: dict[str, dict[str, Any]]  # entity -> component -> last value (python lists)
    temporal: dict[str, pa.Table]  # entity -> rows sorted by step
    timelines: dict[str, set[str]]  # entity -> timeline names
    chunks: int


def read(path: Path) -> Readback:
    static: dict[str, dict[str, Any]] = {}
    parts: dict[str, list[pa.Table]] = {}
    timelines: dict[str, set[str]] = {}
    chunks = RrdReader(path).stream().to_chunks()
    for c in chunks:
        rb = c.to_record_batch()
        names = [n for n in rb.schema.names if n != "rerun.controls.RowId"]
        if c.is_static:
            d = static.setdefault(c.entity_path, {})
            for n in names:
                d[n] = rb.column(n).to_pylist()[-1]
        else:
            parts.setdefault(c.entity_path, []).append(pa.Table.from_batches([rb]))
            timelines.setdefault(c.entity_path, set()).update(c.timeline_names)
    temporal = {}
    for ent, ts in parts.items():
        tab = pa.concat_tables(ts, promote_options="default")
        order = np.argsort(
            np.asarray(tab.column("step") if "step" in tab.column_names else tab.column("trial")),
            kind="stable",
        )
        temporal[ent] = tab.take(pa.array(order))
    return Readback(static, temporal, timelines, len(chunks))


def col(tab: pa.Table, name: str) -> np.ndarray:
    """A list-valued component column as a float array ``(rows, instances, ...)``."""
    return np.asarray(tab.column(name).to_pylist(), dtype=float)


def verify(path: Path) -> None:
    out = subprocess.run(
        [recording_cli.rerun_executable(), "rrd", "verify", str(path)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stdout + out.stderr


def obstacle_entities(M: int, H: int, i: int) -> list[str]:
    """Robot ``i``'s obstacles as entity names: the people, then the other robots."""
    return [f"person_{j}" for j in range(H)] + [f"robot_{j}" for j in range(M) if j != i]


def trial_entities(
    world: str, metrics: str, M: int = 1, H: int = 1, measured: bool = True
) -> tuple[set[str], set[str]]:
    """The per-step and the static entities of one recorded trial of ``M`` robots, ``H``
    people."""
    temporal, static = set(), set()
    for i in range(M):
        temporal |= {
            f"/{world}/robot_{i}",
            f"/{world}/estimates/robot_{i}",
            f"/{world}/estimates/robot_{i}/velocity",
            f"/{metrics}/robot_{i}/u/accel",
            f"/{metrics}/robot_{i}/u/omega",
            f"/{metrics}/robot_{i}/qp/status",
            f"/{metrics}/robot_{i}/qp/slack",
        }
        if measured:
            temporal.add(f"/{world}/measurements/robot_{i}")
        temporal |= {f"/{metrics}/robot_{i}/h/{n}" for n in barrier_names(M, H, i)}
        temporal |= {f"/{metrics}/robot_{i}/distance/{o}" for o in obstacle_entities(M, H, i)}
        static |= {
            f"/{world}/robot_{i}/footprint",
            f"/{world}/robot_{i}/heading",
            f"/{world}/path/robot_{i}",
        }
        if M > 1:
            static.add(f"/{world}/robot_{i}/safety")
    for j in range(H):
        temporal.add(f"/{world}/human_{j}")
        static |= {
            f"/{world}/human_{j}/body",
            f"/{world}/human_{j}/safety",
            f"/{world}/human_{j}/contact",
            f"/{world}/path/human_{j}",
        }
    return temporal, static


def centres(traj: Traj, k: int) -> np.ndarray:
    """``(T, M, 2)`` base centres of trial ``k``."""
    th = traj.robot[k, ..., 3]
    return traj.robot[k, ..., :2] + 0.11 * np.stack([np.cos(th), np.sin(th)], -1)


def check_trial_values(rb: Readback, traj: Traj, k: int, world: str, metrics: str) -> None:
    """Every per-step entity of trial ``k`` holds exactly the arrays of the trajectories."""
    T, M, H = traj.t.shape[0], traj.robot.shape[2], traj.human.shape[2]
    temporal, _ = trial_entities(world, metrics, M, H, traj.measurement is not None)
    for ent in temporal:
        tab = rb.temporal[ent]
        assert tab.num_rows == T, ent
        assert rb.timelines[ent] == {"step", "sim_time"}, ent  # no log_tick: no per-step log
        np.testing.assert_array_equal(np.asarray(tab.column("step")), np.arange(T))
        ns = np.asarray(tab.column("sim_time").cast(pa.int64()))
        np.testing.assert_allclose(ns * 1e-9, traj.t, atol=1e-9)
    centre = centres(traj, k)
    for i in range(M):
        th = traj.robot[k, :, i, 3]
        robot = rb.temporal[f"/{world}/robot_{i}"]
        trans = col(robot, "Transform3D:translation")[:, 0]
        np.testing.assert_allclose(trans[:, :2], centre[:, i], atol=1e-6)
        np.testing.assert_array_equal(trans[:, 2], 0.0)
        q = col(robot, "Transform3D:quaternion")[:, 0]  # xyzw, rotation about +z by theta
        np.testing.assert_allclose(q[:, :2], 0.0, atol=1e-7)
        np.testing.assert_allclose(q[:, 2], np.sin(th / 2), atol=1e-6)
        np.testing.assert_allclose(q[:, 3], np.cos(th / 2), atol=1e-6)
        est = col(rb.temporal[f"/{world}/estimates/robot_{i}"], "Points3D:positions")
        np.testing.assert_allclose(est[..., :2], traj.human_est[k, :, i, :, :2], atol=1e-6)
        vel = col(rb.temporal[f"/{world}/estimates/robot_{i}/velocity"], "Arrows3D:vectors")
        np.testing.assert_allclose(vel[..., :2], traj.human_est[k, :, i, :, 2:], atol=1e-6)
        if traj.measurement is not None:
            meas = col(rb.temporal[f"/{world}/measurements/robot_{i}"], "Points3D:positions")
            np.testing.assert_allclose(meas[..., :2], traj.measurement[k, :, i], atol=1e-6)
        m = f"/{metrics}/robot_{i}"
        for j, name in enumerate(traj.h_names[i]):
            got = col(rb.temporal[f"{m}/h/{name}"], "Scalars:scalars")
            np.testing.assert_array_equal(got[:, 0], traj.h[k, :, i, j])
        for j, name in enumerate(("accel", "omega")):
            got = col(rb.temporal[f"{m}/u/{name}"], "Scalars:scalars")
            np.testing.assert_array_equal(got[:, 0], traj.u[k, :, i, j])
            np.testing.assert_array_equal(got[:, 1], traj.u_nom[k, :, i, j])
        for name, arr in (("qp/status", traj.status), ("qp/slack", traj.slack)):
            got = col(rb.temporal[f"{m}/{name}"], "Scalars:scalars")
            np.testing.assert_array_equal(got[:, 0], arr[k, :, i])
        for c, o in enumerate(obstacle_entities(M, H, i)):
            got = col(rb.temporal[f"{m}/distance/{o}"], "Scalars:scalars")
            np.testing.assert_array_equal(got[:, 0], traj.distance[k, :, i, c])
    for j in range(H):
        human = col(rb.temporal[f"/{world}/human_{j}"], "Transform3D:translation")[:, 0]
        np.testing.assert_allclose(human[:, :2], traj.human[k, :, j], atol=1e-6)


# --------------------------------------------------------------------------------------------
# One trial
# --------------------------------------------------------------------------------------------


def test_record_trial_round_trip(tmp_path: Path):
    traj = synthetic_trajectories(K=3, T=57, trial_index=np.array([4, 9, 12]))
    path = tmp_path / "trial.rrd"
    out = record_trial(traj, 1, path, scene=SCENE)
    assert out == rec_mod.TrialRecording(
        "trial_0009", 9, "world/trial_0009", "metrics/trial_0009", 57
    )
    verify(path)
    rb = read(path)
    temporal, static = trial_entities(out.world, out.metrics)
    scene = {
        "/world",
        "/world/scene/floor",
        "/world/scene/walls",
        "/world/scene/goal_0",
        "/world/scene/goal_0/region",
    }
    assert set(rb.temporal) == temporal
    assert static | scene <= set(rb.static)
    assert set(rb.static) - {"/__properties"} <= static | scene | temporal
    check_trial_values(rb, traj, 1, out.world, out.metrics)
    # Trajectories as line strips: the whole paths (z lifted by 1 cm).
    path_robot = np.asarray(rb.static[f"/{out.world}/path/robot_0"]["LineStrips3D:strips"][0])
    np.testing.assert_allclose(path_robot[:, :2], centres(traj, 1)[:, 0], atol=1e-6)
    path_human = np.asarray(rb.static[f"/{out.world}/path/human_0"]["LineStrips3D:strips"][0])
    np.testing.assert_allclose(path_human[:, :2], traj.human[1, :, 0], atol=1e-6)


def test_static_scene_geometry(tmp_path: Path):
    traj = synthetic_trajectories(K=1, T=5)
    path = tmp_path / "scene.rrd"
    out = record_trial(traj, 0, path, scene=SCENE)
    s = read(path).static
    xmin, xmax, ymin, ymax = CORRIDOR
    walls = s["/world/scene/walls"]
    c = np.asarray(walls["Boxes3D:centers"])
    hs = np.asarray(walls["Boxes3D:half_sizes"])
    inner = {
        "y_min": c[0, 1] + hs[0, 1],
        "y_max": c[1, 1] - hs[1, 1],
        "x_min": c[2, 0] + hs[2, 0],
        "x_max": c[3, 0] - hs[3, 0],
    }
    assert walls["Boxes3D:labels"] == ["y_min", "y_max", "x_min", "x_max"]
    np.testing.assert_allclose(
        [inner["x_min"], inner["x_max"], inner["y_min"], inner["y_max"]], CORRIDOR, atol=1e-6
    )  # inner faces on the corridor bounds
    floor = s["/world/scene/floor"]
    fc, fh = np.asarray(floor["Boxes3D:centers"])[0], np.asarray(floor["Boxes3D:half_sizes"])[0]
    assert fc[0] - fh[0] < xmin and fc[0] + fh[0] > xmax
    assert fc[1] - fh[1] < ymin and fc[1] + fh[1] > ymax
    assert fc[2] + fh[2] <= 1e-9  # floor top at z = 0
    goal = s["/world/scene/goal_0"]
    np.testing.assert_allclose(goal["Points3D:positions"][0][:2], GOAL, atol=1e-6)
    assert goal["Points3D:labels"] == ["goal"]
    region = np.asarray(s["/world/scene/goal_0/region"]["LineStrips3D:strips"][0])
    np.testing.assert_allclose(np.linalg.norm(region[:, :2] - GOAL, axis=1), 0.15, atol=1e-6)
    # Circles around the human: the safe distance R and the contact distance.
    for name, radius in (("safety", R_SAFE), ("contact", 0.215 + R_HUMAN)):
        ring = np.asarray(s[f"/{out.world}/human_0/{name}"]["LineStrips3D:strips"][0])
        np.testing.assert_allclose(np.linalg.norm(ring[:, :2], axis=1), radius, atol=1e-6)
    foot = s[f"/{out.world}/robot_0/footprint"]
    np.testing.assert_allclose(foot["Cylinders3D:radii"], [0.215], atol=1e-7)
    body = s[f"/{out.world}/human_0/body"]
    np.testing.assert_allclose(body["Cylinders3D:radii"], [R_HUMAN], atol=1e-7)
    heading = np.asarray(s[f"/{out.world}/robot_0/heading"]["Arrows3D:vectors"][0])
    assert heading[0] > 0 and heading[1] == 0  # along the robot's +x (its heading)
    assert f"/{out.world}/robot_0/safety" not in s  # one robot: no robot-robot circle


def _view_rules(path: Path) -> dict[str, tuple[str, list[str]]]:
    """The blueprint's views: id -> (class, content rules)."""
    reader = RrdReader(path)
    (bp,) = reader.blueprints()
    classes, rules = {}, {}
    for c in reader.stream(store=bp).to_chunks():
        rb = c.to_record_batch()
        if "ViewBlueprint:class_identifier" in rb.schema.names:
            classes[c.entity_path] = rb.column("ViewBlueprint:class_identifier").to_pylist()[-1][0]
        if "ViewContents:query" in rb.schema.names:
            rules[c.entity_path.removesuffix("/ViewContents")] = rb.column(
                "ViewContents:query"
            ).to_pylist()[-1]
    return {v: (classes[v], rules.get(v, [])) for v in classes}


def _matches(rule: str, entity: str) -> bool:
    rule = rule.removeprefix("+ ").strip()
    if rule.endswith("/**"):
        return entity == rule[:-3] or entity.startswith(rule[:-2])
    return entity == rule


@pytest.mark.parametrize("agents", [(1, 1), (2, 3)], ids=["one_robot", "fleet"])
def test_blueprint_world_beside_every_time_series(tmp_path: Path, agents):
    result = synthetic_result(M=agents[0], H=agents[1])
    path = tmp_path / "mc.rrd"
    record_monte_carlo(result, path, worst_k=2, sample=2, key=jax.random.key(0))
    views = _view_rules(path)
    kinds = sorted(k for k, _ in views.values())
    assert kinds.count("3D") == 1 and kinds.count("TimeSeries") == 5
    assert "TextDocument" in kinds
    scalars = [e for e in read(path).temporal if e.startswith("/metrics/")]
    covered = set()
    for kind, rules in views.values():
        if kind == "TimeSeries" and all(r.startswith("+ /metrics/") for r in rules):
            hits = {e for e in scalars if any(_matches(r, e) for r in rules)}
            assert hits, rules  # every plot shows data (a rule syntax mistake shows nothing)
            covered |= hits
    assert covered == set(scalars)


def test_record_into_open_stream_no_global_state(tmp_path: Path):
    traj = synthetic_trajectories(K=2, T=12)
    path = tmp_path / "two.rrd"
    stream = rr.RecordingStream("cbfkit-mj-test", recording_id="two-trials")
    stream.set_sinks(rr.FileSink(str(path)))
    a = record_trial(traj, 0, stream, scene=SCENE, label="first")
    b = record_trial(traj, 1, stream, scene=SCENE, label="second", group="mine")
    assert rr.get_global_data_recording() is None
    assert rr.get_thread_local_data_recording() is None
    stream.disconnect()
    verify(path)
    rb = read(path)
    assert (a.world, b.world) == ("world/first", "world/mine/second")
    check_trial_values(rb, traj, 0, a.world, a.metrics)
    check_trial_values(rb, traj, 1, b.world, b.metrics)


def test_bad_inputs_name_the_field(tmp_path: Path):
    traj = synthetic_trajectories(K=2, T=10)
    f = tmp_path / "x.rrd"
    with pytest.raises(ValueError, match=r"k must be an integer in \[0, 2\), got 2"):
        record_trial(traj, 2, f)
    with pytest.raises(ValueError, match="trajectories.u must have shape"):
        record_trial(traj._replace(u=traj.u[..., :1]), 0, f)
    with pytest.raises(ValueError, match=r"trajectories.h_names must be M = 1 lists of nb = 6"):
        record_trial(traj._replace(h_names=H_NAMES), 0, f)  # one list per robot
    with pytest.raises(ValueError, match="trajectories.robot must have shape"):
        record_trial(traj._replace(robot=traj.robot[:, :-1]), 0, f)
    with pytest.raises(ValueError, match=r"path must end in \.rrd"):
        record_trial(traj, 0, tmp_path / "x.txt")
    with pytest.raises(ValueError, match="label must be"):
        record_trial(traj, 0, f, label="a/b")
    result = synthetic_result()
    with pytest.raises(ValueError, match="worst_k must be an integer >= 0, got -1"):
        record_monte_carlo(result, f, worst_k=-1)
    bad = result._replace(
        trajectories=result.trajectories._replace(slack=result.trajectories.slack[:, :3])
    )
    with pytest.raises(ValueError, match="trajectories.slack must have shape"):
        record_monte_carlo(bad, f, key=jax.random.key(0))
    with pytest.raises(ValueError, match="trajectories.trial_index must lie in"):
        record_monte_carlo(
            result._replace(
                trajectories=result.trajectories._replace(
                    trial_index=result.trajectories.trial_index + 100
                )
            ),
            f,
        )
    assert not f.exists()


def test_scene_from_real_scenario():
    from cbfkit_mj.hsr.scenario import Scenario

    s = Scenario()
    for src in (s, s.to_dict()):
        sc = scene_from_scenario(src)
        c = s.corridor
        assert sc.corridor == (c.xmin, c.xmax, c.ymin, c.ymax)
        assert sc.goals == (tuple(s.goal.position),)
        assert sc.goal_tolerances == (s.goal.tolerance,)
        assert sc.human_radii == (s.human.radius,)
        assert sc.safe_distances == pytest.approx((s.safe_distance,))
        assert sc.robot_safe_distance == pytest.approx(s.robot_safe_distance)
    assert scene_from_scenario(None) == Scene()
    assert scene_from_scenario(SCENE, goals=((1.0, 2.0),)).goals == ((1.0, 2.0),)


def test_scene_of_a_crowd_and_a_fleet():
    from cbfkit_mj.hsr.scenario import Scenario, replace

    s = replace(
        Scenario(),
        humans=[{"radius": 0.2}, {"radius": 0.3}, {}],
        robots=[
            {"start": [0.0, 0.5, 0.0], "goal": [5.0, 0.5]},
            {"start": [0.0, -0.5, 0.0], "goal": [5.0, -0.5], "tolerance": 0.2},
        ],
        fleet={"robot_margin": 0.2},
    )
    for src in (s, s.to_dict()):
        sc = scene_from_scenario(src)
        assert sc.goals == ((5.0, 0.5), (5.0, -0.5))
        assert sc.goal_tolerances == (s.goal.tolerance, 0.2)
        assert sc.human_radii == (0.2, 0.3, s.human.radius)
        assert sc.safe_distances == pytest.approx(s.safe_distances)
        assert sc.robot_safe_distance == pytest.approx(2 * 0.215 + 0.2)
    one = Scene(goals=((1.0, 2.0),), human_radii=(0.2,))
    assert one.per_agent("goals", 3) == [(1.0, 2.0)] * 3  # one entry: every agent's
    assert one.per_agent("safe_distances", 2) == [None, None]  # none: not drawn
    with pytest.raises(ValueError, match=r"scene.human_radii must have 1 or 2 entries"):
        Scene(human_radii=(0.2, 0.3, 0.4)).per_agent("human_radii", 2)


# --------------------------------------------------------------------------------------------
# Several robots and people
# --------------------------------------------------------------------------------------------


def test_fleet_and_crowd_round_trip(tmp_path: Path):
    """Two robots and three people: every robot, person, estimate, pair distance and barrier
    series holds the input values."""
    traj = fleet_trajectories(K=2, T=15, trial_index=np.array([3, 8]))
    path = tmp_path / "fleet.rrd"
    out = record_trial(traj, 1, path, scene=FLEET_SCENE)
    assert out == rec_mod.TrialRecording(
        "trial_0008", 8, "world/trial_0008", "metrics/trial_0008", 15
    )
    verify(path)
    rb = read(path)
    temporal, static = trial_entities(out.world, out.metrics, M=2, H=3)
    scene = {"/world", "/world/scene/floor", "/world/scene/walls"}
    scene |= {f"/world/scene/goal_{i}{r}" for i in range(2) for r in ("", "/region")}
    assert set(rb.temporal) == temporal
    assert static | scene <= set(rb.static)
    assert set(rb.static) - {"/__properties"} <= static | scene | temporal
    check_trial_values(rb, traj, 1, out.world, out.metrics)
    w, m = f"/{out.world}", f"/{out.metrics}"
    # robot 1 at step 4: the base centre of the input state, by hand
    x, y, _, th = traj.robot[1, 4, 1]
    trans = col(rb.temporal[f"{w}/robot_1"], "Transform3D:translation")[4, 0]
    np.testing.assert_allclose(
        trans, [x + 0.11 * np.cos(th), y + 0.11 * np.sin(th), 0.0], atol=1e-6
    )
    # the distance series of the pair (robot 0, person 2), and of the robots both ways
    np.testing.assert_array_equal(
        col(rb.temporal[f"{m}/robot_0/distance/person_2"], "Scalars:scalars")[:, 0],
        traj.distance[1, :, 0, 2],
    )
    for a, b in ((0, 1), (1, 0)):
        got = col(rb.temporal[f"{m}/robot_{a}/distance/robot_{b}"], "Scalars:scalars")[:, 0]
        np.testing.assert_array_equal(got, traj.distance[1, :, a, 3])
    np.testing.assert_allclose(traj.distance[1, :, 0, 3], traj.distance[1, :, 1, 3])
    # robot 1's barrier of robot 0 and its estimate of robot 0 (its obstacle 3)
    np.testing.assert_array_equal(
        col(rb.temporal[f"{m}/robot_1/h/h_ff_r0"], "Scalars:scalars")[:, 0], traj.h[1, :, 1, 3]
    )
    est = col(rb.temporal[f"{w}/estimates/robot_1"], "Points3D:positions")
    assert est.shape == (15, 4, 3)  # O = H + M - 1 = 4 estimates per step
    np.testing.assert_allclose(est[:, 3, :2], traj.human_est[1, :, 1, 3, :2], atol=1e-6)
    labels = rb.static[f"{w}/estimates/robot_1"]["Points3D:labels"]
    assert labels == ["person 0", "person 1", "person 2", "robot 0"]
    assert rb.static[f"{w}/estimates/robot_0"]["Points3D:labels"][3] == "robot 1"
    names = rb.static[f"{m}/robot_0/distance/person_2"]["SeriesLines:names"]
    assert names == ["trial_0008 robot 0 - person 2 (R = 0.6 m)"]
    # one base per robot; each person's body, safe and contact circles of their own radius
    for i in range(2):
        foot = rb.static[f"{w}/robot_{i}/footprint"]
        np.testing.assert_allclose(foot["Cylinders3D:radii"], [0.215], atol=1e-7)
        ring = np.asarray(rb.static[f"{w}/robot_{i}/safety"]["LineStrips3D:strips"][0])
        np.testing.assert_allclose(np.linalg.norm(ring[:, :2], axis=1), R_ROBOT, atol=1e-6)
        goal = rb.static[f"/world/scene/goal_{i}"]["Points3D:positions"][0]
        np.testing.assert_allclose(goal[:2], FLEET_GOALS[i], atol=1e-6)
    colours = {rb.static[f"{w}/robot_{i}/footprint"]["Cylinders3D:colors"][0] for i in range(2)}
    assert len(colours) == 2  # one colour per robot
    for j in range(3):
        body = rb.static[f"{w}/human_{j}/body"]
        np.testing.assert_allclose(body["Cylinders3D:radii"], [FLEET_RADII[j]], atol=1e-7)
        for name, radius in (("safety", FLEET_SAFE[j]), ("contact", 0.215 + FLEET_RADII[j])):
            ring = np.asarray(rb.static[f"{w}/human_{j}/{name}"]["LineStrips3D:strips"][0])
            np.testing.assert_allclose(np.linalg.norm(ring[:, :2], axis=1), radius, atol=1e-6)
        path_j = np.asarray(rb.static[f"{w}/path/human_{j}"]["LineStrips3D:strips"][0])
        np.testing.assert_allclose(path_j[:, :2], traj.human[1, :, j], atol=1e-6)


def test_fleet_monte_carlo_records_the_agents_section(tmp_path: Path):
    from cbfkit_mj.hsr.agent_metrics import agent_summary
    from cbfkit_mj.hsr.totals import wilson_interval

    result = synthetic_result(M=2, H=3)
    B = result.min_distance.shape[0]
    agents = synthetic_agents(B, 2, 4)
    path = tmp_path / "fleet_mc.rrd"
    out = record_monte_carlo(result._replace(agents=agents), path, worst_k=2, sample=1)
    verify(path)
    rb = read(path)
    kept = result.trajectories.trial_index
    for tr in out.worst + out.sample:
        k = int(np.flatnonzero(kept == tr.trial_index)[0])
        check_trial_values(rb, result.trajectories, k, tr.world, tr.metrics)
    want = agent_summary(agents, [*FLEET_SAFE, R_ROBOT], 3, wilson_interval)
    assert out.agents == want
    got = {
        e.removeprefix("/batch/agents/"): v["Scalars:scalars"][0]
        for e, v in rb.static.items()
        if e.startswith("/batch/agents/")
    }
    # pair (robot 0, person 2) came within 0.55 + 0.01 b m in trial b; the robot pair once
    pair = got["pairs/robot_0-person_2/min_distance"]
    assert pair == pytest.approx(0.55)
    assert got["pairs/robot_0-person_2/safe_distance"] == pytest.approx(0.6)
    assert got["pairs/robot_0-person_0/safe_set_violations"] == int(
        np.sum(agents["pair_safe_violation"][:, 0, 0])
    )
    assert "pairs/robot_0-robot_1/min_distance" in got
    assert "pairs/robot_1-robot_0/min_distance" not in got
    assert got["pairs/robot_0-robot_1/safe_distance"] == pytest.approx(R_ROBOT)
    for i in range(2):
        assert got[f"robot_{i}/goal_reached"] == agents["goal_reached"][:, i].sum()
        assert got[f"robot_{i}/tipped"] == 1  # trial 1
    assert got["goal_missed/trials"] == want["goal_missed"]["trials"]
    summary = rb.static["/batch/summary"]["TextDocument:text"][0]
    assert f"## Pairs (worst: {want['worst_pair']})" in summary
    assert f"**{want['worst_pair']}**" in summary and want["worst_pair"] == "robot 0 - person 0"
    with pytest.raises(ValueError, match=r"result.agents\['pair_min_distance'\] must have shape"):
        bad = {**agents, "pair_min_distance": agents["pair_min_distance"][:, :, :3]}
        record_monte_carlo(result._replace(agents=bad), tmp_path / "bad.rrd")
    assert not (tmp_path / "bad.rrd").exists()


def test_fleet_bad_inputs_name_the_field_and_shape(tmp_path: Path):
    traj = fleet_trajectories(K=2, T=6)
    f = tmp_path / "x.rrd"
    with pytest.raises(
        ValueError,
        match=r"trajectories.human_est must have shape \(K, T, M, O, 4\) = \(2, 6, 2, 4, 4\), "
        r"got shape \(2, 6, 2, 3, 4\)",
    ):
        record_trial(traj._replace(human_est=traj.human_est[:, :, :, :3]), 0, f)
    with pytest.raises(ValueError, match=r"trajectories.distance must have shape \(K, T, M, O\)"):
        record_trial(traj._replace(distance=traj.distance[..., 0]), 0, f)
    with pytest.raises(ValueError, match=r"trajectories.h_names must be M = 2 lists of nb = 9"):
        record_trial(traj._replace(h_names=traj.h_names[:1]), 0, f)
    with pytest.raises(ValueError, match=r"trajectories.measurement must have shape"):
        record_trial(traj._replace(measurement=traj.measurement[..., :1]), 0, f)
    with pytest.raises(ValueError, match=r"scene.goals must have 1 or 2 entries"):
        record_trial(traj, 0, f, scene=FLEET_SCENE._replace(goals=((0.0, 0.0),) * 3))
    assert not f.exists()
    record_trial(traj._replace(measurement=None, contact=None), 0, f, scene=FLEET_SCENE)
    assert "/world/trial_0000/measurements/robot_0" not in read(f).temporal


# --------------------------------------------------------------------------------------------
# Monte Carlo
# --------------------------------------------------------------------------------------------


def test_record_monte_carlo_worst_sample_and_stats(tmp_path: Path):
    result = synthetic_result()
    traj = result.trajectories
    path = tmp_path / "mc.rrd"
    out = record_monte_carlo(result, path, worst_k=2, sample=3, key=jax.random.key(7))
    verify(path)
    kept = traj.trial_index
    worst_expected = kept[np.argsort(result.min_distance[kept])[:2]]
    assert [w.trial_index for w in out.worst] == list(worst_expected)
    sample = [s.trial_index for s in out.sample]
    assert len(set(sample)) == 3 and set(sample) <= set(kept) - set(worst_expected)
    rb = read(path)
    expected_temporal = set()
    for tr in out.worst + out.sample:
        group = "worst" if tr in out.worst else "sample"
        assert tr.world == f"world/{group}/trial_{tr.trial_index:04d}"
        k = int(np.flatnonzero(kept == tr.trial_index)[0])
        check_trial_values(rb, traj, k, tr.world, tr.metrics)
        expected_temporal |= trial_entities(tr.world, tr.metrics)[0]
    B = result.min_distance.shape[0]
    metrics = (
        "collision",
        "goal_reached",
        "min_distance",
        "corridor_violation",
        "qp_infeasible_steps",
        "time_to_goal",
    )
    expected_temporal |= {f"/batch/trials/{m}" for m in metrics}
    assert set(rb.temporal) == expected_temporal  # no other trial recorded
    for m in metrics:
        tab = rb.temporal[f"/batch/trials/{m}"]
        assert tab.num_rows == B and rb.timelines[f"/batch/trials/{m}"] == {"trial"}
        np.testing.assert_array_equal(np.asarray(tab.column("trial")), np.arange(B))
        np.testing.assert_array_equal(
            col(tab, "Scalars:scalars")[:, 0], np.asarray(getattr(result, m), dtype=float)
        )
    stats = {
        e.removeprefix("/batch/stats/"): v["Scalars:scalars"][0]
        for e, v in rb.static.items()
        if e.startswith("/batch/stats/")
    }
    md, ttg = result.min_distance, result.time_to_goal
    q = result.qp_infeasible_steps
    T = traj.t.shape[0]
    # the summary's numbers of the contract's metrics (cbfkit_mj.hsr.metrics), by hand
    expected = {
        "trials": B,
        "collisions": result.collision.sum(),
        "collision_rate": result.collision.mean(),
        "goal_reached": result.goal_reached.sum(),
        "goal_reached_rate": result.goal_reached.mean(),
        "time_to_goal_mean": ttg[np.isfinite(ttg)].mean(),
        "time_to_goal_max": ttg[np.isfinite(ttg)].max(),
        "min_distance": md.min(),
        "min_distance_mean": md.mean(),
        "corridor_violations": result.corridor_violation.sum(),
        "qp_infeasible_steps": q.sum(),
        "qp_infeasible_steps_max": q.max(),
        "qp_infeasible_fraction": q.sum() / (B * T),
        "qp_infeasible_trials": (q > 0).sum(),
        "collisions_in_infeasible_trials": (result.collision & (q > 0)).sum(),
        "qp_infeasible_min_distance": md[q > 0].min(),
        "min_distance_p05": np.percentile(md, 5),
        "wall_s": 1.5,
        "env_steps_per_s": 2.0e4,
    }
    assert stats.keys() == expected.keys()
    for name, value in expected.items():
        assert stats[name] == pytest.approx(float(value), rel=1e-12), name
    assert out.stats == pytest.approx(stats)
    summary = rb.static["/batch/summary"]["TextDocument:text"][0]
    assert "trial (7) has no kept trajectory" in summary  # its worst trial was not kept


def test_monte_carlo_records_extra_metrics_and_robustness(tmp_path: Path):
    """Numeric columns of ``result.metrics`` beyond the contract (the STL robustness a Monte Carlo
    adds) become per-trial series, with the lowest robustness and the violations as stats."""
    result = synthetic_result()
    B = result.min_distance.shape[0]
    rho = result.min_distance - 0.46  # the safety robustness of these trials
    extra = {
        "robustness_safety": rho,
        "contact": result.collision.copy(),
        "label": np.array(["x"] * B),
        "min_distance": result.min_distance + 99.0,
    }
    out = record_monte_carlo(
        result._replace(metrics=extra), tmp_path / "rho.rrd", worst_k=1, sample=0
    )
    verify(tmp_path / "rho.rrd")
    rb = read(tmp_path / "rho.rrd")
    got = col(rb.temporal["/batch/trials/robustness_safety"], "Scalars:scalars")[:, 0]
    np.testing.assert_array_equal(got, rho)
    assert "/batch/trials/contact" in rb.temporal and "/batch/trials/label" not in rb.temporal
    # the contract's attribute wins over a same-named column
    np.testing.assert_array_equal(
        col(rb.temporal["/batch/trials/min_distance"], "Scalars:scalars")[:, 0], result.min_distance
    )
    assert out.stats["robustness_safety_min"] == pytest.approx(rho.min())
    assert out.stats["safety_violations"] == np.sum(rho < 0) > 0
    stats = rb.static["/batch/stats/safety_violations"]["Scalars:scalars"][0]
    assert stats == np.sum(rho < 0)


def test_monte_carlo_sample_is_a_function_of_the_key(tmp_path: Path):
    result = synthetic_result()

    def sample(key, name):
        out = record_monte_carlo(result, tmp_path / f"{name}.rrd", worst_k=1, sample=3, key=key)
        return tuple(s.trial_index for s in out.sample)

    a = sample(jax.random.key(1), "a")
    assert sample(jax.random.key(1), "b") == a
    others = {sample(jax.random.key(s), f"c{s}") for s in range(2, 6)}
    assert others - {a}  # other keys draw other samples
    default = record_monte_carlo(result, tmp_path / "d.rrd", worst_k=1, sample=3)
    assert tuple(s.trial_index for s in default.sample) == sample(jax.random.key(3), "e")
    everything = record_monte_carlo(result, tmp_path / "all.rrd", worst_k=10, sample=10)
    assert len(everything.worst) == 6 and everything.sample == ()  # capped at the kept trials


def test_monte_carlo_real_small_run(tmp_path: Path):
    from cbfkit_mj.hsr.montecarlo import run_monte_carlo
    from cbfkit_mj.hsr.results import summarize
    from cbfkit_mj.hsr.scenario import Scenario, replace

    scenario = replace(Scenario(), simulation={"duration": 2.0})
    # the nominal controller compiles in half the time of the CBF-QP; the synthetic tests above
    # cover non-trivial QP status and slack
    result = run_monte_carlo(
        scenario,
        trials=8,
        seed=0,
        backend="unicycle",
        keep_worst=3,
        keep_sample=1,
        controller="nominal",
    )
    path = tmp_path / "real.rrd"
    out = record_monte_carlo(result, path, worst_k=2, sample=1, key=jax.random.key(0))
    verify(path)
    rb = read(path)
    traj = result.trajectories
    kept = np.asarray(traj.trial_index)
    worst_expected = kept[np.lexsort((kept, result.min_distance[kept]))[:2]]
    assert [w.trial_index for w in out.worst] == list(worst_expected)
    assert len(out.sample) == 1 and out.sample[0].trial_index not in worst_expected
    assert out.worst[0].trial_index == int(np.argmin(result.min_distance))  # it was kept
    for tr in out.worst + out.sample:
        k = int(np.flatnonzero(kept == tr.trial_index)[0])
        assert tr.steps == scenario.simulation.num_steps
        check_trial_values(rb, traj, k, tr.world, tr.metrics)
    assert out.stats["trials"] == 8
    assert out.stats["collision_rate"] == pytest.approx(float(np.mean(result.collision)))
    # the new counts of the metric table, as in summary.json
    m = result.metrics
    for stat, metric in (
        ("safe_set_violations", "safe_set_violation"),
        ("speed_limit_violations", "speed_limit_violation"),
        ("collisions_robot_moving", "collision_robot_moving"),
        ("fallback_brake_steps", "fallback_brake_steps"),
        ("guard_steps", "guard_steps"),
    ):
        assert out.stats[stat] == int(np.sum(m[metric])), stat
    assert out.stats["safe_set_violation_depth_max"] == pytest.approx(
        float(np.max(m["safe_set_violation_depth"]))
    )
    lo, hi = summarize(result)["safe_set_violation_rate_ci95"]
    assert (
        out.stats["safe_set_violation_rate_ci95_lo"],
        out.stats["safe_set_violation_rate_ci95_hi"],
    ) == pytest.approx((lo, hi))
    # The scene comes from the run's scenario.
    walls = rb.static["/world/scene/walls"]
    assert walls["Boxes3D:labels"] == ["y_min", "y_max", "x_min", "x_max"]
    world = out.worst[0].world
    safety = np.asarray(rb.static[f"/{world}/human_0/safety"]["LineStrips3D:strips"][0])
    np.testing.assert_allclose(
        np.linalg.norm(safety[:, :2], axis=1), scenario.safe_distance, atol=1e-6
    )
    # One trial of the result on its own, through record_trial(result, ...).
    single = record_trial(result, 0, tmp_path / "one.rrd")
    check_trial_values(read(tmp_path / "one.rrd"), traj, 0, single.world, single.metrics)


# --------------------------------------------------------------------------------------------
# The `view` command
# --------------------------------------------------------------------------------------------


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="cbfkit-mj")
    recording_cli.register(p.add_subparsers(dest="command"))
    return p


def test_viewer_command_binds_loopback_only():
    for web in (False, True):
        cmd = recording_cli.viewer_command("f.rrd", web=web, executable="rerun")
        assert cmd[:3] == ["rerun", "--bind", "127.0.0.1"] and cmd[-1] == "f.rrd"
        assert "0.0.0.0" not in cmd and "::" not in cmd
        assert ("--web-viewer" in cmd) == web
    assert recording_cli.display_available({"DISPLAY": ":0"}, "linux")
    assert recording_cli.display_available({"WAYLAND_DISPLAY": "wayland-0"}, "linux")
    assert not recording_cli.display_available({}, "linux")
    assert recording_cli.display_available({}, "darwin")


def test_view_picks_native_or_web_and_checks_the_file(tmp_path: Path, monkeypatch, capsys):
    path = tmp_path / "v.rrd"
    record_trial(synthetic_trajectories(K=1, T=3), 0, path)
    args = _parser().parse_args(["view", str(path), "--print-command"])
    monkeypatch.setenv("DISPLAY", ":0")
    assert args.func(args) == 0
    native = capsys.readouterr().out.split()
    assert "--web-viewer" not in native and native[1:3] == ["--bind", "127.0.0.1"]
    monkeypatch.delenv("DISPLAY")
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert args.func(args) == 0
    web = capsys.readouterr().out.split()
    assert "--web-viewer" in web and web[1:3] == ["--bind", "127.0.0.1"]
    with pytest.raises(UsageError, match="not found"):
        args.func(_parser().parse_args(["view", str(tmp_path / "missing.rrd")]))
    junk = tmp_path / "junk.rrd"
    junk.write_bytes(b"not a recording")
    with pytest.raises(UsageError, match="not a Rerun recording"):
        args.func(_parser().parse_args(["view", str(junk)]))
    with pytest.raises(SystemExit):
        _parser().parse_args(["view", str(path), "--web-port", "70000"])


def _listening(pid: int) -> set[tuple[str, int]]:
    """(address, port) of the TCP sockets in LISTEN state owned by process ``pid``."""
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            target = os.readlink(fd)
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    out = set()
    for table, v6 in (("/proc/net/tcp", False), ("/proc/net/tcp6", True)):
        if not Path(table).exists():
            continue
        for line in Path(table).read_text().splitlines()[1:]:
            f = line.split()
            if f[3] != "0A" or f[9] not in inodes:  # 0A = LISTEN
                continue
            addr, port = f[1].split(":")
            raw = bytes.fromhex(addr)
            if v6:
                ip = ":".join(raw[i : i + 4][::-1].hex() for i in range(0, 16, 4))
            else:
                ip = ".".join(str(b) for b in raw[::-1])
            out.add((ip, int(port, 16)))
    return out


def _children(pid: int) -> list[int]:
    kids = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        text = (task / "children").read_text().split()
        kids += [int(k) for k in text]
    return kids


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_view_web_serves_on_loopback_only(tmp_path: Path):
    path = tmp_path / "served.rrd"
    record_trial(synthetic_trajectories(K=1, T=20), 0, path, scene=SCENE)
    code = (
        "import argparse, sys; from cbfkit_mj.hsr.recording import cli as rc; "
        "p = argparse.ArgumentParser(); rc.register(p.add_subparsers()); "
        "a = p.parse_args(sys.argv[1:]); sys.exit(a.func(a))"
    )
    env = {**os.environ, "DISPLAY": "", "WAYLAND_DISPLAY": ""}
    proc = subprocess.Popen(
        [
            sys.executable,
            "-c",
            code,
            "view",
            str(path),
            "--web",
            "--web-port",
            "0",
            "--grpc-port",
            "0",
        ],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )
    try:
        sockets: set[tuple[str, int]] = set()
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and len(sockets) < 2:
            assert proc.poll() is None, proc.stdout.read().decode() if proc.stdout else ""
            sockets = set().union(*[_listening(c) for c in _children(proc.pid)] or [set()])
            time.sleep(0.2)
        assert len(sockets) >= 2, sockets  # the web viewer (HTTP) and the gRPC data server
        assert {ip for ip, _ in sockets} == {"127.0.0.1"}, sockets
    finally:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(timeout=30)
        if proc.stdout:
            proc.stdout.close()
