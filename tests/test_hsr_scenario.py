"""Scenario schema (TOML -> frozen dataclasses) and the human motion models."""

from __future__ import annotations

import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cbfkit_mj._paths import DEFAULT_SCENARIO
from cbfkit_mj.hsr import constants as C
from cbfkit_mj.hsr import humans as H
from cbfkit_mj.hsr.scenario import (
    HUMAN_MODELS,
    Scenario,
    ScenarioError,
    load_scenario,
    parse_scenario,
    replace,
)

# --- the schema --------------------------------------------------------------------------------


def test_default_scenario_file_matches_schema_defaults():
    s = load_scenario(DEFAULT_SCENARIO)
    d = parse_scenario({})
    assert s.name == "hsr_corridor"
    assert s.description
    # the shipped file spells out the defaults of the schema
    assert s.to_dict() | {"description": ""} == d.to_dict()
    assert s.robot.v_max == pytest.approx(C.MAX_SPEED)
    assert s.simulation.num_steps == round(s.simulation.duration / s.simulation.dt)
    assert s.safe_distance == pytest.approx(
        C.BASE_RADIUS + s.human.radius + s.controller.safety_margin
    )


def test_scenario_is_hashable_and_round_trips():
    s = load_scenario(DEFAULT_SCENARIO)
    assert hash(s) == hash(parse_scenario(s.to_dict()))
    assert parse_scenario(s.to_dict()) == s
    with pytest.raises(AttributeError):
        s.robot.v_max = 1.0  # frozen


def test_replace_validates_again():
    s = load_scenario(DEFAULT_SCENARIO)
    t = replace(s, human={"speed": [0.8, 1.0]}, simulation={"duration": 10.0})
    assert t.human.speed == (0.8, 1.0) and t.simulation.duration == 10.0
    assert t.human.radius == s.human.radius
    with pytest.raises(ScenarioError) as e:
        replace(s, human={"speed": [1.0, 0.8]})
    assert e.value.field == "human.speed"


BAD_FIELDS = [
    ({"simulation": {"dt": -0.02}}, "simulation.dt", -0.02),
    ({"simulation": {"dt": "fast"}}, "simulation.dt", "fast"),
    ({"simulation": {"duration": 0.005}}, "simulation.duration", 0.005),  # < dt (0.01 s)
    ({"physics": {"n_substeps": 0}}, "physics.n_substeps", 0),
    ({"physics": {"n_substeps": 1.5}}, "physics.n_substeps", 1.5),
    # a 20 ms physics step: the wheel servo would be unstable under Euler
    ({"simulation": {"dt": 0.02}, "physics": {"n_substeps": 1}}, "physics.n_substeps", 1),
    ({"corridor": {"ymax": -0.9}}, "corridor.ymax", -0.9),
    ({"corridor": {"xmin": float("nan")}}, "corridor.xmin", None),
    ({"robot": {"v_max": 0.5}}, "robot.v_max", 0.5),
    ({"robot": {"start": [0.0, 0.0]}}, "robot.start", [0.0, 0.0]),
    ({"robot": {"start": [0.0, 0.9, 0.0]}}, "robot.start", [0.0, 0.9, 0.0]),
    ({"robot": {"start_jitter": [0.1, -0.1, 0.0]}}, "robot.start_jitter[1]", -0.1),
    ({"robot": {"omega_max": 10.0}}, "robot.omega_max", 10.0),
    ({"robot": {"a_max": True}}, "robot.a_max", True),
    ({"goal": {"position": [9.0, 0.0]}}, "goal.position", [9.0, 0.0]),
    ({"goal": {"tolerance": 0}}, "goal.tolerance", 0),
    ({"human": {"model": "zombie"}}, "human.model", "zombie"),
    ({"human": {"speed": [0.6, 0.3]}}, "human.speed", [0.6, 0.3]),
    ({"human": {"speed": [-0.1, 0.3]}}, "human.speed", [-0.1, 0.3]),
    ({"human": {"radius": 2.0}}, "human.radius", 2.0),
    ({"human": {"approach_angle": [-2.0, 0.0]}}, "human.approach_angle", [-2.0, 0.0]),
    ({"human": {"n_waypoints": 1}}, "human.n_waypoints", 1),
    ({"human": {"sped": [0.3, 0.6]}}, "human.sped", [0.3, 0.6]),
    ({"sensor": {"position_noise": -0.01}}, "sensor.position_noise", -0.01),
    ({"estimator": {"kind": "oracle"}}, "estimator.kind", "oracle"),
    ({"estimator": {"accel_noise": 0}}, "estimator.accel_noise", 0),
    ({"controller": {"horizon": 0}}, "controller.horizon", 0),
    ({"controller": {"lqr_r": [0.0, 1.0]}}, "controller.lqr_r[0]", 0.0),
    ({"controller": {"lqr_q": [1.0, 1.0, 1.0]}}, "controller.lqr_q", [1.0, 1.0, 1.0]),
    ({"controller": {"solver": "cvxpy"}}, "controller.solver", "cvxpy"),
    ({"controller": {"kind": "safe"}}, "controller.kind", "safe"),
    ({"controller": {"sigma_bound": -1.0}}, "controller.sigma_bound", -1.0),
    ({"controller": {"sigma_bound": 50.0}}, "controller.sigma_bound", 50.0),
    ({"controller": {"risk": 0.0}}, "controller.risk", 0.0),
    ({"controller": {"risk": 0.7}}, "controller.risk", 0.7),
    ({"robot": {"yaw_accel_max": 0.0}}, "robot.yaw_accel_max", 0.0),
    ({"montecarlo": {"chunk_size": 0}}, "montecarlo.chunk_size", 0),
    ({"montecarlo": {"keep_worst": -1}}, "montecarlo.keep_worst", -1),
    ({"robots": {}}, "robots", {}),
    ({"human": 3}, "human", 3),
    ({"name": 7}, "name", 7),
]


@pytest.mark.parametrize("data, field, value", BAD_FIELDS)
def test_bad_field_names_field_and_value(data, field, value):
    with pytest.raises(ScenarioError) as e:
        parse_scenario(data)
    assert e.value.field == field
    if value is not None:
        assert e.value.value == value
        assert repr(value) in str(e.value)
    assert str(e.value).startswith(f"{field}: ")
    assert isinstance(e.value, ValueError)


def test_physics_timestep_is_the_control_period_over_the_substeps():
    s = parse_scenario({})
    assert s.simulation.dt / s.physics.n_substeps <= 0.01  # the default: one 10 ms step
    coarse = parse_scenario({"simulation": {"dt": 0.02}, "physics": {"n_substeps": 2}})
    assert coarse.simulation.dt / coarse.physics.n_substeps == pytest.approx(0.01)
    one = parse_scenario({"simulation": {"duration": 0.01}})  # a single control step
    assert one.simulation.num_steps == 1


def test_load_errors(tmp_path: Path):
    with pytest.raises(ScenarioError) as e:
        load_scenario(tmp_path / "missing.toml")
    assert e.value.field == "<file>" and "cannot be read" in str(e.value)
    bad = tmp_path / "bad.toml"
    bad.write_text("[human\nspeed = 1")
    with pytest.raises(ScenarioError) as e:
        load_scenario(bad)
    assert "not valid TOML" in str(e.value)
    typo = tmp_path / "typo.toml"
    typo.write_text("[human]\nspeed = [0.5, 0.4]\n")
    with pytest.raises(ScenarioError, match=r"human\.speed: must be \[lo, hi\]"):
        load_scenario(typo)
    empty = tmp_path / "empty.toml"
    for text in ("", "# only a comment\n"):
        empty.write_text(text)
        with pytest.raises(ScenarioError, match=r"<file>: is empty") as e:
            load_scenario(empty)
        assert e.value.value == str(empty)


def test_single_number_range_and_partial_tables():
    s = parse_scenario({"human": {"speed": 0.5}, "goal": {"tolerance": 0.2}})
    assert s.human.speed == (0.5, 0.5)
    assert s.goal.tolerance == 0.2 and s.goal.position == Scenario().goal.position


# --- human motion ------------------------------------------------------------------------------


def _sample(scenario: Scenario, n: int, seed: int = 0) -> H.HumanPath:
    keys = jax.random.split(jax.random.key(seed), n)
    return jax.jit(jax.vmap(lambda k: H.sample_human(k, scenario)))(keys)


def _at(paths: H.HumanPath, i: int) -> H.HumanPath:
    return jax.tree.map(lambda a: a[i], paths)


def test_paths_are_pure_functions_of_the_key():
    s = Scenario()
    a, b = _sample(s, 4, seed=3), _sample(s, 4, seed=3)
    np.testing.assert_array_equal(a.points, b.points)
    c = _sample(s, 4, seed=4)
    assert not np.allclose(a.points, c.points)


def test_careless_walker_meets_the_nominal_robot():
    s = Scenario()
    keys = jax.random.split(jax.random.key(1), 64)
    paths = _sample(s, 64, seed=1)
    lo, hi = s.human.speed
    for i in range(64):
        p = _at(paths, i)
        k_speed, k_time, k_aim, *_ = jax.random.split(keys[i], 7)
        t_c = float(
            jax.random.uniform(
                k_time, (), minval=s.human.crossing_time[0], maxval=s.human.crossing_time[1]
            )
        )
        aim = float(
            jax.random.uniform(
                k_aim, (), minval=s.human.aim_offset[0], maxval=s.human.aim_offset[1]
            )
        )
        # at t_c the human stands on the start-goal line, where the nominal robot will be
        pos = np.asarray(H.human_position(p, jnp.asarray(t_c)))
        expect_x = s.robot.start[0] + float(H.nominal_progress(s, jnp.asarray(t_c))) + aim
        np.testing.assert_allclose(pos, [expect_x, 0.0], atol=2e-4)
        v = np.asarray(H.human_velocity(p, jnp.asarray(t_c)))
        speed = np.linalg.norm(v)
        assert lo - 1e-5 <= speed <= hi + 1e-5
        # crossing the corridor (mostly across the start-goal line), at constant velocity
        assert abs(v[1]) >= speed * math.cos(s.human.approach_angle[1]) - 1e-5
        np.testing.assert_allclose(H.human_velocity(p, jnp.asarray(1.0)), v, atol=1e-5)


def test_nominal_progress_is_trapezoidal():
    s = Scenario()
    r = s.robot
    t_acc = r.v_max / r.a_max
    assert float(H.nominal_progress(s, jnp.asarray(t_acc))) == pytest.approx(
        0.5 * r.a_max * t_acc**2, rel=1e-5
    )
    assert float(H.nominal_progress(s, jnp.asarray(10.0))) == pytest.approx(
        r.v_max * (10.0 - t_acc / 2), rel=1e-5
    )
    assert float(H.nominal_progress(s, jnp.asarray(1e3))) == pytest.approx(5.0)


def test_crossing_walker_crosses_the_corridor():
    s = replace(Scenario(), human={"model": "crossing", "start_delay": [1.0, 3.0]})
    paths = _sample(s, 32)
    c = s.corridor
    for i in range(32):
        p = _at(paths, i)
        start = np.asarray(H.human_position(p, jnp.asarray(0.0)))
        assert start[1] < c.ymin or start[1] > c.ymax  # waits beyond a wall
        np.testing.assert_allclose(H.human_position(p, jnp.asarray(0.9)), start, atol=1e-6)
        later = np.asarray(H.human_position(p, jnp.asarray(s.simulation.duration)))
        assert np.sign(later[1]) == -np.sign(start[1])  # ends on the other side
        assert float(p.times[1]) >= 1.0 - 1e-6 and float(p.times[1]) <= 3.0 + 1e-6


def test_waypoint_walker_visits_its_points_at_constant_speed():
    s = replace(Scenario(), human={"model": "waypoints", "n_waypoints": 5, "speed": [0.5, 0.5]})
    paths = _sample(s, 8)
    c = s.corridor
    assert paths.points.shape == (8, 5, 2)
    for i in range(8):
        p = _at(paths, i)
        pts = np.asarray(p.points)
        assert np.all((pts[:, 0] >= c.xmin) & (pts[:, 0] <= c.xmax))
        assert np.all((pts[:, 1] >= c.ymin) & (pts[:, 1] <= c.ymax))
        assert pts[0, 0] >= (c.xmin + c.xmax) / 2  # starts in the far half
        for j in range(5):
            np.testing.assert_allclose(H.human_position(p, p.times[j]), pts[j], atol=1e-4)
        mid = 0.5 * (p.times[1] + p.times[2])
        assert float(jnp.linalg.norm(H.human_velocity(p, mid))) == pytest.approx(0.5, rel=1e-3)
        # held at the last waypoint
        np.testing.assert_allclose(H.human_position(p, p.times[-1] + 5.0), pts[-1], atol=1e-5)
        np.testing.assert_allclose(H.human_velocity(p, p.times[-1] + 5.0), 0.0)


@pytest.mark.parametrize("model", HUMAN_MODELS)
def test_every_model_velocity_is_the_derivative_of_position(model):
    s = replace(Scenario(), human={"model": model})
    p = _at(_sample(s, 2, seed=7), 0)
    ts = jnp.linspace(0.5, 30.0, 23)
    eps = 1e-3
    for t in ts:
        fd = (H.human_position(p, t + eps) - H.human_position(p, t - eps)) / (2 * eps)
        v = H.human_velocity(p, t)
        # away from a waypoint the central difference is the segment's velocity
        near = jnp.min(jnp.abs(p.times - t)) < 2 * eps
        if not bool(near):
            np.testing.assert_allclose(v, fd, atol=2e-2)
