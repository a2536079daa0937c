"""The figures of crowds and fleets: hand-built trajectories of ``M`` robots and ``H`` people
(closed-form paths, so no simulator), every agent's curve read back from the figure and
compared with the input."""

from __future__ import annotations

import numpy as np
import pytest

from cbfkit_mj.hsr import figures, figures_distance
from cbfkit_mj.hsr.agent_metrics import agent_summary
from cbfkit_mj.hsr.figures_common import PAIR_LINES_MAX, worst_kept
from cbfkit_mj.hsr.obstacles import barrier_names, obstacle_set, others
from cbfkit_mj.hsr.results import MonteCarloResult
from cbfkit_mj.hsr.scenario import Scenario, replace
from cbfkit_mj.hsr.totals import wilson_interval
from cbfkit_mj.hsr.trajectories import Trajectories

DT = Scenario().simulation.dt
OFFSET = 0.11  # axle midpoint to base centre [m]


def crowd_scenario(M: int, H: int) -> Scenario:
    """``M`` robots side by side driving along x to their own goals, ``H`` people of radii
    0.2, 0.25, 0.3, ... (``M = H = 1``: the default scenario)."""
    s = replace(Scenario(), simulation={"duration": 1.0})
    if M == 1 and H == 1:
        return s
    humans = [{"radius": 0.2 + 0.05 * (j % 3)} for j in range(H)]
    robots = [
        {"start": [0.0, -0.7 + 0.7 * i, 0.0], "goal": [5.0 - 0.9 * i, -0.7 + 0.7 * i]}
        for i in range(M)
    ]
    return replace(s, humans=humans, robots=robots)


def crowd_result(M: int, H: int, K: int = 3, T: int = 60, agents: bool = False):
    """A Monte Carlo result of ``K`` kept trials (of ``B = K + 2``) of the scenario above:
    robot ``i`` of trial ``k`` drives from ``(0, -0.7 + 0.7 i)`` at ``0.2 + 0.05 k`` m/s, its
    heading ``0.1 i``; person ``j`` walks from ``(3 - 0.2 j, 1 - 0.3 j)`` at ``(-0.2, -0.1 j)``
    m/s; the distances and barriers follow from those."""
    sc = crowd_scenario(M, H)
    t = np.arange(T) * DT
    k = np.arange(K)[:, None, None]
    i = np.arange(M)[None, None, :]
    tt = t[None, :, None]
    th = np.broadcast_to(0.1 * i, (K, T, M)).astype(float)
    v = 0.2 + 0.05 * k + 0 * i + 0 * tt
    x = v * tt * np.cos(th)
    y = -0.7 + 0.7 * i + v * tt * np.sin(th)
    robot = np.stack([x, y, v, th], -1)
    centre = robot[..., :2] + OFFSET * np.stack([np.cos(th), np.sin(th)], -1)
    j = np.arange(H)[None, None, :]
    human = np.stack([3.0 - 0.2 * j - 0.2 * tt + 0 * k, 1.0 - 0.3 * j - 0.1 * j * tt + 0 * k], -1)
    o = others(M)
    pos = np.concatenate(
        [np.broadcast_to(human[:, :, None], (K, T, M, H, 2)), centre[:, :, o]], axis=3
    )
    dist = np.linalg.norm(centre[:, :, :, None] - pos, axis=-1)  # (K, T, M, O)
    O = H + M - 1
    safe = np.array([obstacle_set(sc, a).safe for a in range(M)])  # (M, O)
    h_ff = dist**2 - safe[None, None] ** 2
    walls = np.stack([1.0 + 0 * x, 2.0 + 0 * x, 1.5 - y, 1.5 + y, 0.3 - v], -1)
    u = np.stack([0.01 * k + 0 * tt + 0 * i, 0.02 * i + 0 * tt + 0 * k], -1)
    tr = Trajectories(
        t=t,
        robot=robot.astype(np.float32),
        human=human.astype(np.float32),
        human_est=np.concatenate([pos, np.zeros_like(pos)], -1).astype(np.float32),
        measurement=pos.astype(np.float32),
        u=u.astype(np.float32),
        u_nom=(u + 0.05).astype(np.float32),
        h=np.concatenate([h_ff, walls], -1).astype(np.float32),
        h_names=[list(barrier_names(sc, a)) for a in range(M)],
        status=(dist.min(-1) < 0.6).astype(np.int32),
        slack=np.zeros((K, T, M), np.float32),
        distance=dist.astype(np.float32),
        contact=dist < 0.4,
        trial_index=np.arange(K) + 1,
    )
    B = K + 2
    md = np.full(B, 5.0)
    md[1 : K + 1] = dist[..., :H].min(axis=(1, 2, 3))
    metrics = {
        "collision": md < 0.4,
        "goal_reached": np.zeros(B, bool),
        "min_distance": md,
        "corridor_violation": np.zeros(B, bool),
        "qp_infeasible_steps": np.zeros(B, np.int32),
        "time_to_goal": np.full(B, np.inf),
        "safe_set_violation": md < sc.safe_distance,
    }
    a = None
    if agents:
        pmd = np.full((B, M, O), 5.0)
        pmd[1 : K + 1] = dist.min(axis=1)
        a = {
            "goal_reached": np.zeros((B, M), bool),
            "time_to_goal": np.full((B, M), np.inf),
            "qp_infeasible_steps": np.zeros((B, M), np.int32),
            "final_speed": np.full((B, M), 0.2),
            "max_tilt": np.full((B, M), 0.01),
            "pair_min_distance": pmd,
            "pair_collision": pmd < 0.4,
            "pair_collision_moving": pmd < 0.4,
            "pair_collision_approaching": pmd < 0.3,
            "pair_safe_violation": pmd < safe[None],
            "pair_violation_steps": (pmd < safe[None]).astype(np.int32),
            "pair_final_distance": pmd + 0.5,
        }
    return MonteCarloResult.from_metrics(
        metrics,
        trajectories=tr,
        scenario=sc,
        backend="synthetic",
        controller="cbf",
        seed=0,
        wall_s=1.0,
        env_steps_per_s=1.0,
        agents=a,
    )


def lines(fig, prefix: str = "") -> dict[str, object]:
    """Every line of the figure with a gid starting with ``prefix``, by gid."""
    out = {}
    for ax in fig.axes:
        for ln in ax.get_lines():
            gid = ln.get_gid()
            if gid and gid.startswith(prefix):
                out.setdefault(gid, ln)
    return out


def centres(tr: Trajectories, k: int) -> np.ndarray:
    th = tr.robot[k, ..., 3].astype(float)
    return tr.robot[k, ..., :2] + OFFSET * np.stack([np.cos(th), np.sin(th)], -1)


def test_paths_draw_every_robot_and_person():
    M, H = 2, 3
    result = crowd_result(M, H)
    tr, sc = result.trajectories, result.scenario
    fig = figures.paths_figure(result, k=1)
    got = lines(fig)
    agents = {g for g in got if "/" not in g}
    assert agents == {"robot_0", "robot_1", "person_0", "person_1", "person_2"}
    c = centres(tr, 1)
    for i in range(M):
        np.testing.assert_allclose(got[f"robot_{i}"].get_xydata(), c[:, i], atol=1e-5)
        start = got[f"robot_{i}/start"].get_xydata()[0]
        np.testing.assert_allclose(start, c[0, i], atol=1e-5)
        goal = got[f"robot_{i}/goal"].get_xydata()[0]
        np.testing.assert_allclose(goal, sc.fleet[i].goal.position)
    colours = {got[f"robot_{i}"].get_color() for i in range(M)}
    assert len(colours) == M  # one colour per robot
    for j in range(H):
        np.testing.assert_allclose(got[f"person_{j}"].get_xydata(), tr.human[1, :, j], atol=1e-6)
    # footprint circles every 0.25 s: the base radius for robots, each person's own radius
    radii = {round(r, 6) for coll in fig.axes[0].collections for r in _radii(coll)}
    assert radii == {0.215, *(round(h.radius, 6) for h in sc.people)}
    labels = fig.axes[0].get_legend_handles_labels()[1]
    assert labels[: M + H] == ["robot 0", "robot 1", "person 0", "person 1", "person 2"]
    assert "(robot " in fig.axes[0].get_title()  # the closest pair is named


def _radii(collection) -> list[float]:
    """Radii [m] of the circles of a PatchCollection (half their paths' widths)."""
    return [path.get_extents().width / 2 for path in collection.get_paths()]


def test_single_agent_figures_keep_their_labels():
    result = crowd_result(1, 1)
    paths = figures.paths_figure(result)
    assert paths.axes[0].get_legend_handles_labels()[1] == ["HSR (base centre)", "human", "goal"]
    dist = figures_distance.distance_figure(result)
    full, zoom = dist.axes
    worst = int(result.trajectories.trial_index[worst_kept(result)])
    labels = full.get_legend_handles_labels()[1]
    assert labels[:2] == ["the other 2 kept", f"trial {worst} (worst kept)"]
    assert f"safe distance R = {result.scenario.safe_distance:.3f} m" in labels
    assert "distance between HSR and human" in full.get_title()
    controls = figures.controls_figure(result)
    assert len(controls.axes) == 3
    assert controls.axes[2].get_legend_handles_labels()[1] == list(result.trajectories.h_names[0])


def test_distance_figure_one_curve_per_pair_with_its_safe_distance():
    M, H = 2, 3
    result = crowd_result(M, H)
    tr, sc = result.trajectories, result.scenario
    fig = figures_distance.distance_figure(result)
    assert len(fig.axes) == 2 * M  # per robot: whole range and zoom
    k = worst_kept(result)
    got = lines(fig)
    for i in range(M):
        names = [f"person_{j}" for j in range(H)] + [f"robot_{j}" for j in range(M) if j != i]
        for c, name in enumerate(names):
            np.testing.assert_array_equal(
                got[f"robot_{i}/{name}"].get_ydata(), tr.distance[k, :, i, c]
            )
        full = fig.axes[2 * i]
        curves = {ln.get_gid() for ln in full.get_lines() if ln.get_gid()}
        assert {f"robot_{i}/{n}" for n in names} <= curves
        # each pair's safe distance as a horizontal line in its obstacle's colour
        for c, name in enumerate(names):
            r_line = got[f"robot_{i}/R/{name}"]
            assert r_line.get_ydata()[0] == pytest.approx(obstacle_set(sc, i).safe[c])
            assert r_line.get_color() == got[f"robot_{i}/{name}"].get_color()
        grey = [g for g in curves if "/trial_" in g]
        assert len(grey) == len(tr) - 1  # the other kept trials
    labels = fig.axes[0].get_legend_handles_labels()[1]
    r2 = obstacle_set(sc, 0).safe[2]
    assert f"person 2 (R = {r2:.3f} m)" in labels


def test_distance_and_barriers_of_many_obstacles_show_minima_and_the_worst_pair():
    M, H = 2, PAIR_LINES_MAX  # O = H + 1 > PAIR_LINES_MAX obstacles per robot
    result = crowd_result(M, H)
    tr = result.trajectories
    k = worst_kept(result)
    got = lines(figures_distance.distance_figure(result))
    for i in range(M):
        d = tr.distance[k, :, i].astype(float)
        np.testing.assert_allclose(got[f"robot_{i}/min_people"].get_ydata(), d[:, :H].min(1))
        np.testing.assert_allclose(got[f"robot_{i}/min_robots"].get_ydata(), d[:, H:].min(1))
        safe = np.asarray(obstacle_set(result.scenario, i).safe)
        c = int(np.argmin((d - safe).min(axis=0)))
        np.testing.assert_allclose(got[f"robot_{i}/worst"].get_ydata(), d[:, c])
        assert f"robot_{i}/person_0" not in got
    controls = figures.controls_figure(result)
    assert len(controls.axes) == 3 * M
    got = lines(controls)
    for i in range(M):
        h = tr.h[k, :, i]
        np.testing.assert_allclose(got[f"robot_{i}/h_ff_min"].get_ydata(), h[:, : H + 1].min(1))
        for name in ("h_r1", "h_v"):
            c = tr.h_names[i].index(name)
            np.testing.assert_array_equal(got[f"robot_{i}/{name}"].get_ydata(), h[:, c])
        assert "binding: " in got[f"robot_{i}/h_ff_min"].get_label()


def test_controls_figure_every_robots_barriers():
    M, H = 3, 2
    result = crowd_result(M, H)
    tr = result.trajectories
    k = worst_kept(result)
    fig = figures.controls_figure(result)
    assert len(fig.axes) == 3 * M
    got = lines(fig)
    for i in range(M):
        for c, name in enumerate(tr.h_names[i]):
            np.testing.assert_array_equal(got[f"robot_{i}/{name}"].get_ydata(), tr.h[k, :, i, c])
        for j in range(2):
            np.testing.assert_array_equal(got[f"robot_{i}/u_{j}"].get_ydata(), tr.u[k, :, i, j])
    assert tr.h_names[1][:4] == ["h_ff_p0", "h_ff_p1", "h_ff_r0", "h_ff_r2"]


def test_histogram_names_the_worst_pair_and_write_figures(tmp_path):
    result = crowd_result(2, 3, agents=True)
    s = agent_summary(
        result.agents, list(obstacle_set(result.scenario, 0).safe), 3, wilson_interval
    )
    fig = figures_distance.min_distance_hist_figure(result)
    assert f"worst pair {s['worst_pair']}" in fig._suptitle.get_text()
    paths = figures.write_figures(result, tmp_path)
    assert {p.name for p in paths} == {
        "paths.png",
        "distance.png",
        "min_distance_hist.png",
        "controls.png",
        "paths_grid.png",
    }
    for p in paths:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_bad_trajectories_name_the_field_and_shape():
    import dataclasses

    result = crowd_result(2, 3)
    tr = result.trajectories
    bad = dataclasses.replace(
        result, trajectories=dataclasses.replace(tr, distance=tr.distance[..., :3])
    )
    with pytest.raises(
        ValueError,
        match=r"result.trajectories.distance must have shape \(K, T, M, O\) = \(3, 60, 2, 4\)",
    ):
        figures_distance.distance_figure(bad)
    other = dataclasses.replace(result, scenario=crowd_scenario(2, 2))
    with pytest.raises(ValueError, match="the scenario's M = 2 robots and H = 2 people"):
        figures.paths_figure(other)
