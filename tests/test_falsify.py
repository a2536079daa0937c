"""Requirement signals, batched robustness and falsification of the HSR closed loop.

Small budgets and short, coarse trials (dt 0.05 s) keep this file fast; the full-size comparison
is ``cbfkit-mj falsify --compare`` (see benchmarks/bench_falsify.py).
"""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cbfkit_mj import stl
from cbfkit_mj.cli import build_parser, main
from cbfkit_mj.hsr import closed_loop as CL
from cbfkit_mj.hsr import constants as C
from cbfkit_mj.hsr import falsification as F
from cbfkit_mj.hsr import requirements as R
from cbfkit_mj.hsr.closed_loop import simulate, trial_init
from cbfkit_mj.hsr.falsification.trial import _programs, _trial_function
from cbfkit_mj.hsr.scenario import (
    CONTROLLER_KINDS,
    Scenario,
    load_scenario,
    parse_scenario,
    replace,
)

COARSE = {"simulation": {"duration": 10.0, "dt": 0.05}, "physics": {"n_substeps": 5}}

# The careless walker over wide ranges: aimed anywhere within 3 m of the robot's nominal position,
# from any angle up to 1.2 rad off the normal: only part of the box collides with the nominal LQR.
WIDE = replace(
    Scenario(),
    **COARSE,
    human={
        "crossing_time": [2.0, 8.0],
        "aim_offset": [-3.0, 3.0],
        "approach_angle": [-1.2, 1.2],
        "speed": [0.2, 0.8],
    },
)

# Two seconds of the default dt: humans from slower than the robot (v_max = 0.222 m/s) to running,
# aimed from 1.5 m behind to 1.5 m ahead of the nominal robot, reaching its path within 2 s.
BRIEF = replace(
    Scenario(),
    simulation={"duration": 2.0},
    human={"crossing_time": [0.5, 2.0], "aim_offset": [-1.5, 1.5], "speed": [0.1, 1.6]},
)

# A human slower than the robot can back away (0.2 < v_max = 0.222 m/s), starting >= 1.4 m from
# where it crosses the robot's path.
SLOW = replace(
    Scenario(),
    simulation={"duration": 12.0, "dt": 0.05},
    physics={"n_substeps": 5},
    human={"crossing_time": [7.0, 10.0], "speed": [0.1, 0.2]},
)


# --- signals and robustness --------------------------------------------------------------------


def test_signals_closed_form():
    sc = Scenario()
    # base centre at (1, 0.5), (5, 0), (-0.7, -0.9): heading 0, axle midpoint d behind
    centres = np.array([[1.0, 0.5], [5.0, 0.0], [-0.7, -0.9]])
    robot = np.concatenate([centres - [C.BASE_OFFSET, 0.0], np.zeros((3, 2))], axis=1)
    human = np.array([[1.0, -0.5], [5.0, 3.0], [0.0, 0.0]])
    s = R.signals(sc, robot[None, :, None], human[None, :, None])  # one robot, one person
    np.testing.assert_allclose(s["distance"][0], [1.0, 3.0, np.hypot(0.7, 0.9)], atol=1e-6)
    r = C.BASE_RADIUS
    np.testing.assert_allclose(
        s["corridor_margin"][0], [1.0 - 0.5 - r, 1.0 - r, -0.9 - r + 1.0], atol=1e-6
    )
    np.testing.assert_allclose(
        s["goal_distance"][0], [np.hypot(4, 0.5), 0.0, np.hypot(5.7, 0.9)], atol=1e-6
    )


def test_robustness_batch_is_the_per_trace_robustness():
    rng = np.random.default_rng(3)
    sc = Scenario()
    B, T = 6, 40
    sigs = {n: jnp.asarray(rng.normal(size=(B, T)) + 1.0) for n in R.SIGNAL_NAMES}
    formulas = R.requirements(sc, goal_time=0.5)
    for name, phi in formulas.items():
        batch = np.asarray(R.robustness_batch(phi, sigs, sc.simulation.dt))
        each = [
            float(stl.robustness(phi, {k: v[b] for k, v in sigs.items()}, sc.simulation.dt)[0])
            for b in range(B)
        ]
        np.testing.assert_allclose(batch, each, atol=1e-6, err_msg=name)
    # safety closed form: the smallest distance minus the collision distance
    np.testing.assert_allclose(
        R.robustness_batch(formulas["safety"], sigs, sc.simulation.dt),
        np.asarray(sigs["distance"]).min(axis=1) - sc.collision_distance,
        atol=1e-6,
    )


def _rtamt_value(phi, sigs, dt):
    """rtamt's discrete-time robustness of the whole trace (``rho[0]``), intervals in steps."""
    rtamt = pytest.importorskip("rtamt")
    spec = rtamt.StlDiscreteTimeSpecification()
    for n in stl.signal_names(phi):
        spec.declare_var(n, "float")
    spec.spec = stl.to_rtamt(phi, dt)
    spec.parse()
    T = len(next(iter(sigs.values())))
    data = {"time": list(range(T))}
    data.update({n: [float(v) for v in sigs[n]] for n in stl.signal_names(phi)})
    return spec.evaluate(data)[0][1]


def test_monte_carlo_robustness_metrics_match_the_metrics_and_rtamt():
    """The robustness columns of a batch of closed-loop trials: safety < 0 exactly for the
    collisions, corridor = -penetration, reach >= 0 iff the goal was reached; and every value
    equals rtamt's on the same traces to 1e-6 (a deadline of 6 s exercises the wide-window
    path)."""
    B = 6
    roll = simulate(WIDE, F.candidate_keys(np.arange(B)), "unicycle", "nominal")
    rec, met = roll.record, roll.metrics
    m = R.robustness_metrics(WIDE, rec.robot, rec.human)
    assert set(m) == {f"robustness_{n}" for n in R.REQUIREMENTS}
    assert all(v.shape == (B,) for v in m.values())
    np.testing.assert_allclose(
        m["robustness_safety"], met.min_distance - WIDE.collision_distance, atol=1e-6
    )
    np.testing.assert_array_equal(m["robustness_safety"] < 0, met.collision)
    assert 0 < met.collision.sum() < B  # both outcomes occur in this batch
    np.testing.assert_allclose(
        np.minimum(m["robustness_corridor"], 0.0), -met.corridor_penetration, atol=1e-6
    )
    np.testing.assert_array_equal(m["robustness_reach"] >= 0, met.goal_reached)
    np.testing.assert_allclose(
        m["robustness_mission"],
        np.minimum.reduce(
            [m["robustness_safety"], m["robustness_corridor"], m["robustness_reach"]]
        ),
    )
    summary = R.robustness_summary({**m, "collision": met.collision})
    assert summary["safety_violations"] == int(met.collision.sum())
    assert summary["robustness_safety_min"] == pytest.approx(float(m["robustness_safety"].min()))
    assert "collision_violations" not in summary
    # rtamt on the very same traces
    sigs = {k: np.asarray(v, np.float64) for k, v in R.signals(WIDE, rec.robot, rec.human).items()}
    dt = WIDE.simulation.dt
    formulas = {**R.requirements(WIDE), "reach_6s": R.requirements(WIDE, goal_time=6.0)["reach"]}
    six = R.record_robustness(WIDE, rec.robot, rec.human, {"reach_6s": formulas["reach_6s"]})
    ours = {**{k.removeprefix("robustness_"): v for k, v in m.items()}, **six}
    for name, phi in formulas.items():
        for b in range(B):
            ref = _rtamt_value(phi, {k: v[b] for k, v in sigs.items()}, dt)
            assert abs(float(ours[name][b]) - ref) < 1e-6, (name, b)


def test_requirement_thresholds_and_errors():
    sc = Scenario()
    assert R.safety_distance(sc) == pytest.approx(C.BASE_RADIUS + sc.human.radius)
    assert R.safety_distance(sc, "cbf") == pytest.approx(sc.safe_distance)
    assert R.requirements(sc, 0.7)["safety"] == stl.Always(stl.Predicate("distance", ">=", 0.7))
    with pytest.raises(ValueError, match="threshold"):
        R.safety_distance(sc, "nope")
    with pytest.raises(ValueError, match="goal_time"):
        R.requirements(sc, goal_time=-1.0)


# --- search space, sides, TOML -----------------------------------------------------------------


def test_search_space_and_worst_case_scenario():
    space = F.search_space(WIDE)
    assert space.names == (
        "human.speed",
        "human.crossing_time",
        "human.aim_offset",
        "human.approach_angle",
        "sensor.position_noise",
    )
    assert space.low[-1] == pytest.approx(0.015) and space.high[-1] == pytest.approx(0.06)
    assert F.search_space(WIDE, False).dim == 4
    fixed = replace(WIDE, human={"speed": [0.4, 0.4]})
    assert "human.speed" not in F.search_space(fixed).names
    with pytest.raises(ValueError, match="noise_range"):
        F.search_space(WIDE, (0.0, 0.1))
    with pytest.raises(ValueError, match="noise_levels"):
        F.search_space(WIDE, noise_levels=1)
    # the noise level is snapped to a grid of float32-representable levels over its range
    grid = space.noise_grid()
    assert grid.shape == (16,) and grid[0] == np.float32(0.015) and grid[-1] == np.float32(0.06)
    np.testing.assert_array_equal(grid.astype(np.float32).astype(np.float64), grid)
    u = np.full((3, space.dim), 0.5)
    u[:, -1] = [0.0, 0.49, 1.0]
    theta = np.asarray(space.to_physical(jnp.asarray(u, jnp.float32)))
    np.testing.assert_array_equal(theta[:, -1], grid[[0, 7, 15]].astype(np.float32))
    np.testing.assert_allclose(theta[:, 0], 0.5, atol=1e-7)  # speed: [0.2, 0.8], continuous
    params = {
        n: float(np.float32(lo + 0.3 * (hi - lo)))
        for n, lo, hi in zip(space.names, space.low, space.high, strict=True)
    }
    worst = F.worst_case_scenario(WIDE, space, params)
    assert worst.human.speed == (params["human.speed"],) * 2
    assert worst.sensor.position_noise == params["sensor.position_noise"]
    text = F.scenario_toml(worst, ["a header"])
    assert text.startswith("# a header\n")
    assert parse_scenario(tomllib.loads(text)) == worst


def test_candidate_sides_match_the_trial_paths():
    seeds = np.arange(40)
    sides = F.candidate_sides(WIDE, seeds)
    assert set(sides.tolist()) == {-1, 1}
    starts = jax.jit(jax.vmap(lambda k: trial_init(k, WIDE).crowd.paths.points[0, 0]))(
        F.candidate_keys(seeds)
    )
    # the start-goal line runs along +x: left is +y (the human starts >= 0.14 m off the line,
    # the robot's start jitter is 0.05 m)
    np.testing.assert_array_equal(np.sign(np.asarray(starts)[:, 1]), sides)


# --- falsification -----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def nominal_cem():
    return F.falsify(
        WIDE, "safety", budget=200, controller="nominal", method="cem", seed=0, population=40
    )


def test_cem_finds_a_collision_of_the_nominal_controller(nominal_cem):
    r = nominal_cem
    assert r.evaluations == 200 and len(r.history) == 5
    assert r.falsified and r.robustness < 0
    assert r.first_falsified is not None and r.first_falsified <= 200
    assert r.min_distance < WIDE.collision_distance
    assert r.robustness == pytest.approx(r.min_distance - WIDE.collision_distance, abs=1e-6)
    # the search concentrates on violations: the last generation is much worse than the uniform one
    first, last = r.trace_robustness[:40], r.trace_robustness[-40:]
    assert last.mean() < first.mean() - 0.2
    assert (last < 0).mean() > (first < 0).mean()
    # parameters lie in the box
    for n, lo, hi in zip(r.space.names, r.space.low, r.space.high, strict=True):
        assert lo - 1e-6 <= r.params[n] <= hi + 1e-6


def test_reproducing_scenario_file_reproduces_the_robustness(nominal_cem, tmp_path):
    r = nominal_cem
    summary = F.write_report(r, tmp_path, rerun=True)
    toml_path = tmp_path / "worst_case.toml"
    sc = load_scenario(toml_path)
    assert sc == r.worst_scenario
    # replay independently with the closed loop's own simulate
    roll = simulate(sc, F.candidate_keys([summary["seed"]]), "unicycle", "nominal")
    rho = R.record_robustness(sc, roll.record.robot, roll.record.human)
    assert abs(float(rho["safety"][0]) - r.robustness) < 1e-5
    assert bool(roll.metrics.collision[0])
    for k, v in r.all_robustness.items():
        assert abs(float(rho[k][0]) - v) < 1e-5, k
    assert summary["replay"]["abs_difference"] < 1e-5
    saved = json.loads((tmp_path / "falsification.json").read_text())
    assert saved["robustness"] == pytest.approx(r.robustness)
    assert f"--seed {r.seed}" in toml_path.read_text()
    for name in ("paths.png", "distance.png", "controls.png", "report.md"):
        assert (tmp_path / name).stat().st_size > 0
    assert (tmp_path / "worst_case.rrd").stat().st_size > 0


@pytest.fixture(scope="module")
def slow_cbf():
    return F.falsify(
        SLOW, "safety", budget=60, controller="cbf", method="cem", seed=0, population=20
    )


def test_cbf_with_a_slow_human_is_not_falsified(slow_cbf):
    r = slow_cbf
    assert r.evaluations == 60
    assert not r.falsified and r.first_falsified is None
    assert r.robustness > 0 and r.min_distance > SLOW.collision_distance
    assert np.all(r.trace_robustness > 0)
    assert r.robustness == pytest.approx(r.trace_robustness.min())
    md = F.report_markdown(r)
    assert "not falsified" in md and f"lowest robustness found: {r.robustness:.6g} m" in md


def test_cbf_worst_case_replays_from_its_scenario_file(slow_cbf, tmp_path):
    """The CBF's worst case (noise level searched: the traced-noise controller side) replayed by
    ``cbfkit-mj run``'s path from the written scenario file gives the same robustness."""
    r = slow_cbf
    assert "sensor.position_noise" in r.space.names
    summary = F.write_report(r, tmp_path, rerun=False)
    assert summary["replay"]["abs_difference"] < 1e-5
    assert summary["replay"]["collision"] is False
    sc = load_scenario(tmp_path / "worst_case.toml")
    assert sc.sensor.position_noise == r.params["sensor.position_noise"]
    assert sc.sensor.position_noise in r.space.noise_grid()
    assert r.qp_infeasible_steps >= 0 and summary["recording"] is None


def test_comparison_nominal_against_cbf_at_the_same_budget(slow_cbf):
    nominal = F.falsify(
        SLOW, "safety", budget=60, controller="nominal", method="cem", seed=0, population=20
    )
    assert nominal.falsified and nominal.first_falsified <= 60
    table, rows = F.comparison({"nominal": nominal, "cbf": slow_cbf})
    assert [r["controller"] for r in rows] == ["nominal", "cbf"]
    assert {r["evaluations"] for r in rows} == {60} and {r["budget"] for r in rows} == {60}
    by = {r["controller"]: r for r in rows}
    assert by["nominal"]["falsified"] and not by["cbf"]["falsified"]
    assert by["cbf"]["lowest_robustness"] == slow_cbf.robustness > 0
    assert by["nominal"]["violations"] == int(np.sum(nominal.trace_robustness < 0)) > 0
    assert by["cbf"]["violations"] == 0
    lines = table.splitlines()
    assert lines[0].startswith("| controller | requirement | method | evaluations |")
    assert lines[2].startswith("| nominal | safety | cem | 60 |")
    assert lines[3].startswith("| cbf | safety | cem | 60 |")


def test_gradient_matches_finite_differences_and_descends():
    space = F.search_space(WIDE)
    items = tuple(R.requirements(WIDE).items())
    _, value_and_grad, forward = _programs(WIDE, "nominal", "unicycle", space, items, "safety")
    rng = np.random.default_rng(1)
    u0 = rng.uniform(0.2, 0.8, space.dim)
    d1 = rng.normal(size=space.dim)
    d1 /= np.linalg.norm(d1)
    h = 2e-3
    pts = np.stack([u0, u0 + h * d1, u0 - h * d1] + [u0] * 5)
    seed = np.full(8, 12345)
    (val, _), grad = value_and_grad(jnp.asarray(pts, jnp.float32), F.candidate_keys(seed))
    val, grad = np.asarray(val, np.float64), np.asarray(grad, np.float64)
    fd = (val[1] - val[2]) / (2 * h)
    assert np.isfinite(grad[0]).all() and np.abs(grad[0]).max() > 0
    assert grad[0] @ d1 == pytest.approx(fd, rel=0.1, abs=2e-3)
    # forward mode (the MJX path: jacfwd differentiates through while_loops) gives the same
    (val_f, (rho_f, _)), grad_f = forward(jnp.asarray(pts, jnp.float32), F.candidate_keys(seed))
    np.testing.assert_array_equal(np.asarray(val_f), val)
    np.testing.assert_allclose(np.asarray(grad_f), grad, rtol=1e-3, atol=1e-5)
    np.testing.assert_array_equal(np.asarray(rho_f["safety"]), val)
    # the gradient search from 8 starts lowers the robustness of (almost) every start
    r = F.falsify(
        WIDE, "safety", budget=48, controller="nominal", method="gradient", seed=2, starts=8
    )
    assert r.evaluations == 48 and r.settings["iterations"] == 6
    tr = r.trace_robustness.reshape(6, 8)
    assert (tr.min(axis=0) <= tr[0] + 1e-6).all()
    assert tr[-1].mean() < tr[0].mean()
    assert r.robustness == pytest.approx(tr.min())


# --- command line ------------------------------------------------------------------------------


def test_cli_errors_are_usage_errors(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("[human]\nspeed = [1.0, 0.5]\n")
    assert main(["falsify", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert "human.speed" in capsys.readouterr().err
    assert (
        main(
            [
                "falsify",
                "--method",
                "gradient",
                "--backend",
                "mjx",
                "--grad-mode",
                "reverse",
                "--out",
                str(tmp_path / "o"),
            ]
        )
        == 2
    )
    assert "forward" in capsys.readouterr().err
    afile = tmp_path / "file"
    afile.write_text("")
    assert main(["falsify", "--out", str(afile)]) == 2
    with pytest.raises(SystemExit):
        main(["falsify", "--budget", "0"])


def test_cli_writes_the_worst_case(tmp_path, nominal_cem):
    path = tmp_path / "wide.toml"
    path.write_text(F.scenario_toml(WIDE))
    out = tmp_path / "out"
    # the fixture's search from the command line: the same programs (already compiled) and the
    # same worst case
    rc = main(
        [
            "falsify",
            str(path),
            "--controller",
            "nominal",
            "--budget",
            "200",
            "--population",
            "40",
            "--seed",
            "0",
            "--out",
            str(out),
            "--no-rerun",
            "--quiet",
        ]
    )
    assert rc == 0
    saved = json.loads((out / "falsification.json").read_text())
    assert saved["evaluations"] == 200 and saved["controller"] == "nominal"
    assert saved["seed"] == nominal_cem.seed and saved["robustness"] == nominal_cem.robustness
    assert saved["replay"]["abs_difference"] < 1e-5
    assert load_scenario(out / "worst_case.toml").name == "hsr_corridor_worst_nominal_safety"
    assert not (out / "worst_case.rrd").exists()
    # the worst case's robustness is reported in robustness units of metres
    assert saved["robustness"] == pytest.approx(
        saved["min_distance"] - WIDE.collision_distance, abs=1e-6
    )


def test_evaluate_candidates_validates_input():
    with pytest.raises(ValueError, match="shape"):
        F.evaluate_candidates(WIDE, np.zeros((2, 3)), [0, 1])
    with pytest.raises(ValueError, match="unit cube"):
        F.evaluate_candidates(WIDE, np.full((2, 5), 2.0), [0, 1])
    with pytest.raises(ValueError, match="method"):
        F.falsify(WIDE, method="annealing")
    with pytest.raises(ValueError, match="grad_mode must be 'forward' on the mjx backend"):
        F.falsify(WIDE, method="gradient", backend="mjx", grad_mode="reverse")
    with pytest.raises(ValueError, match="grad_mode"):
        F.falsify(WIDE, method="gradient", grad_mode="sideways")
    with pytest.raises(ValueError, match="budget"):
        F.falsify(WIDE, budget=0)


def test_rollout_is_a_pure_function_of_the_candidate():
    # the same candidate twice in one batch gives the same robustness (a pure function of u, seed)
    space = F.search_space(WIDE)
    u = np.full((40, space.dim), 0.5)
    rho, aux = F.evaluate_candidates(WIDE, u, np.full(40, 7), controller="nominal")
    assert np.ptp(rho["safety"]) == 0.0
    assert jax.numpy.isfinite(rho["mission"]).all()
    assert aux["qp_infeasible_steps"].max() == 0


# --- the falsifier's trial is closed_loop.simulate's trial -------------------------------------


def test_falsifier_trial_equals_simulate_for_a_robust_kind_and_a_traced_noise_level():
    """Two candidates of ``robust_cbf`` (the kind whose barrier reads the Kalman covariance) at
    two searched noise levels (an inner one and the top one): the falsifier's traced trial and
    ``simulate`` on the candidate's scenario file give the same signals and metrics (float32
    rounding apart: the search's parameters are traced values where ``simulate`` has
    constants)."""
    space = F.search_space(BRIEF, (0.01, 0.25), noise_levels=4)
    assert space.names[-1] == F.NOISE
    levels = space.noise_grid()
    items = tuple(R.requirements(BRIEF).items())
    run = jax.jit(jax.vmap(_trial_function(BRIEF, "robust_cbf", "unicycle", space, items)))
    u = np.array([[0.05, 0.5, 0.35, 0.5, 1 / 3], [0.8, 0.3, 0.6, 0.4, 1.0]])
    seeds = np.array([11, 12])
    sigs, aux = run(jnp.asarray(u, jnp.float32), F.candidate_keys(seeds))
    theta = np.asarray(space.to_physical(jnp.asarray(u, jnp.float32)))
    assert theta[0, 0] < BRIEF.robot.v_max  # a human slower than the robot
    for b, level in enumerate((levels[1], levels[3])):
        params = {n: float(theta[b, j]) for j, n in enumerate(space.names)}
        sc = F.worst_case_scenario(BRIEF, space, params)
        assert sc.sensor.position_noise == level
        roll = simulate(sc, F.candidate_keys(seeds[b : b + 1]), "unicycle", "robust_cbf")
        want = R.signals(sc, roll.record.robot, roll.record.human)
        for k, v in want.items():
            np.testing.assert_allclose(
                np.asarray(sigs[k][b]), np.asarray(v[0]), atol=2e-6, err_msg=k
            )
        assert float(aux["min_distance"][b]) == pytest.approx(
            float(roll.metrics.min_distance[0]), abs=2e-6
        )
        assert int(aux["qp_infeasible_steps"][b]) == int(roll.metrics.qp_infeasible_steps[0])
        # the trajectories are not trivially equal: the noise level reaches the controller
        est, truth = roll.record.human_est[0, :, 0, 0, 0], roll.record.human[0, :, 0, 0]
        assert np.ptp(np.asarray(est - truth)) > 0


def test_traced_noise_loop_places_the_std_among_the_levels():
    loop = CL.controller_side(BRIEF, "nominal", noise_levels=(0.01, 0.03, 0.05))
    init = CL.trial_init(jax.random.key(0), BRIEF)
    for std, i, w in (
        (0.01, 0, 0.0),
        (0.02, 0, 0.5),
        (0.03, 1, 0.0),
        (0.05, 1, 1.0),
        (0.07, 1, 1.0),
        (0.0, 0, 0.0),
    ):
        carry = loop.ctrl_init(init, jnp.float32(std))
        assert len(carry) == 6  # (z, refs, metrics, crowd, agents, noise)
        got_std, got_i, got_w = carry[5]
        assert float(got_std) == np.float32(std) and int(got_i) == i
        assert float(got_w) == pytest.approx(w, abs=1e-6)
    with pytest.raises(ValueError, match="noise_std"):
        loop.ctrl_init(init)
    with pytest.raises(ValueError, match="noise_std"):
        CL.controller_side(BRIEF, "nominal").ctrl_init(init, jnp.float32(0.02))
    with pytest.raises(ValueError, match="noise_levels"):
        CL.controller_side(BRIEF, "nominal", noise_levels=(0.03, 0.01))


# --- behaviour ranges and the command line -----------------------------------------------------


def test_with_behaviour_reaches_slow_humans_and_wide_aims():
    sc = F.with_behaviour(Scenario(), speed=[0.05, 0.2], aim_offset=[-1.5, 1.5])
    assert sc.human.speed == (0.05, 0.2) and sc.human.aim_offset == (-1.5, 1.5)
    assert sc.human.speed[1] < sc.robot.v_max
    space = F.search_space(sc)
    i, j = space.names.index("human.speed"), space.names.index("human.aim_offset")
    assert (space.low[i], space.high[i]) == (0.05, 0.2)
    assert (space.low[j], space.high[j]) == (-1.5, 1.5)
    assert F.with_behaviour(sc) is sc
    with pytest.raises(ValueError, match=r"human\.speed must be \[lo, hi\] with lo <= hi"):
        F.with_behaviour(sc, speed=(0.5, 0.1))
    crossing = replace(Scenario(), human={"model": "crossing"})
    with pytest.raises(ValueError, match="careless"):
        F.with_behaviour(crossing, aim_offset=(-1.0, 1.0))
    static = replace(Scenario(), human={"model": "static"})
    with pytest.raises(ValueError, match="static"):
        F.with_behaviour(static, speed=(0.1, 0.2))


@pytest.mark.parametrize(
    "args, needles",
    [
        (["--speed", "1.0", "0.5"], ["--speed 1 0.5:", "human.speed", "lo <= hi", "[1.0, 0.5]"]),
        (["--speed", "-0.1", "0.5"], ["--speed -0.1 0.5:", "human.speed", "[0, 3] m/s"]),
        (["--speed", "0", "0"], ["--speed 0 0:", "human.speed", "hi > 0"]),
        (["--speed", "nan", "1"], ["--speed nan 1:", "human.speed", "finite"]),
        (["--aim", "-6", "1.5"], ["--aim -6 1.5:", "human.aim_offset", "[-5, 5] m", "-6.0"]),
        (["--aim", "1.5", "-1.5"], ["--aim 1.5 -1.5:", "human.aim_offset", "lo <= hi"]),
    ],
)
def test_cli_behaviour_options_are_validated(tmp_path, capsys, args, needles):
    out = tmp_path / "o"
    assert main(["falsify", *args, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("cbfkit-mj: error:") and "Traceback" not in err
    for needle in needles:
        assert needle in err
    assert not out.exists()


def test_cli_controller_choices_are_the_kinds(tmp_path, capsys):
    parser = build_parser()
    for kind in CONTROLLER_KINDS:
        assert parser.parse_args(["falsify", "--controller", kind]).controller == kind
    assert parser.parse_args(["falsify"]).controller is None  # the scenario's kind
    with pytest.raises(SystemExit):
        main(["falsify", "--controller", "fast"])
    assert "invalid choice" in capsys.readouterr().err
    path = tmp_path / "crossing.toml"
    path.write_text(F.scenario_toml(replace(Scenario(), human={"model": "crossing"})))
    assert main(["falsify", str(path), "--aim", "-1", "1", "--out", str(tmp_path / "o")]) == 2
    assert "careless" in capsys.readouterr().err


def test_cli_falsifies_a_robust_kind_over_slow_humans_and_wide_aims(tmp_path, capsys):
    """``--controller robust_cbf --speed --aim`` end to end: the search covers the given box, the
    worst case replays to the search's robustness, and no written file names a directory of
    this machine."""
    path = tmp_path / "brief.toml"
    path.write_text(F.scenario_toml(BRIEF))
    out = tmp_path / "out"
    rc = main(
        [
            "falsify",
            str(path),
            "--controller",
            "robust_cbf",
            "--speed",
            "0.05",
            "0.2",
            "--aim",
            "-1.5",
            "1.5",
            "--budget",
            "8",
            "--population",
            "8",
            "--noise-levels",
            "4",
            "--out",
            str(out),
            "--no-rerun",
        ]
    )
    assert rc == 0
    printed = capsys.readouterr().out
    assert "robust_cbf: safety" in printed and str(out / "worst_case.toml") in printed
    saved = json.loads((out / "falsification.json").read_text())
    assert saved["controller"] == "robust_cbf" and saved["evaluations"] == 8
    box = dict(
        zip(
            saved["search_space"]["names"],
            zip(saved["search_space"]["low"], saved["search_space"]["high"], strict=True),
            strict=True,
        )
    )
    assert box["human.speed"] == (0.05, 0.2) and box["human.aim_offset"] == (-1.5, 1.5)
    assert 0.05 <= saved["params"]["human.speed"] <= 0.2
    assert saved["scenario_file"] == "worst_case.toml" and saved["recording"] is None
    assert saved["figures"] and all("/" not in f for f in saved["figures"])
    assert saved["replay"]["command"].startswith("cbfkit-mj run worst_case.toml --seed ")
    assert saved["replay"]["abs_difference"] < 1e-5
    worst = load_scenario(out / "worst_case.toml")
    assert worst.human.speed[0] == worst.human.speed[1] == saved["params"]["human.speed"]
    for f in out.iterdir():
        if f.suffix in (".json", ".md", ".toml"):
            text = f.read_text()
            assert str(tmp_path) not in text and str(Path.cwd()) not in text, f.name
