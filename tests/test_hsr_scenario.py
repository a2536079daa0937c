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
    Fleet,
    FleetRobot,
    Goal,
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


# --- several people and robots -------------------------------------------------------------------


def test_single_agent_scenarios_have_one_person_and_one_robot():
    for s in (parse_scenario({}), load_scenario(DEFAULT_SCENARIO)):
        assert s.humans == () and s.robots == ()
        assert s.people == (s.human,)
        assert s.fleet == (FleetRobot(s.robot, s.goal),)
        assert s.safe_distances == (s.safe_distance,)
        assert s.collision_distances == (s.collision_distance,)
        assert "humans" not in s.to_dict() and "robots" not in s.to_dict()
    s = parse_scenario({})
    assert s.fleet_options == Fleet()
    assert s.robot_collision_distance == pytest.approx(2 * C.BASE_RADIUS)
    assert s.robot_safe_distance == pytest.approx(2 * C.BASE_RADIUS + 0.1)


CROWD = {
    "human": {"model": "waypoints", "speed": [0.4, 0.5]},
    "humans": [
        {},  # the template as it is
        {"model": "careless", "radius": 0.3},
        {"model": "social_force", "n_waypoints": 5, "repulsion": 4.0},
    ],
}
FLEET = {
    "corridor": {"xmin": -3.0, "xmax": 3.0, "ymin": -3.0, "ymax": 3.0},
    "robot": {"start": [-2.5, 0.0, 0.0]},
    "goal": {"position": [2.5, 0.0]},
    "robots": [
        {},
        {"start": [0.0, -2.5, 1.57], "goal": [0.0, 2.5], "tolerance": 0.2},
        {"start": [2.5, 1.0, 3.14], "goal": [-2.5, 1.0], "v_max": 0.2},
    ],
    "human": {"model": "crossing"},
}


def test_humans_entries_take_the_human_table_as_defaults():
    s = parse_scenario(CROWD)
    assert len(s.people) == 3 and s.people == s.humans
    assert s.humans[0] == s.human
    assert s.humans[1].model == "careless" and s.humans[1].radius == 0.3
    assert s.humans[1].speed == (0.4, 0.5)  # from [human]
    assert s.humans[2].repulsion == 4.0 and s.humans[2].n_waypoints == 5
    margin = s.controller.safety_margin
    assert s.safe_distances == pytest.approx(
        [C.BASE_RADIUS + r + margin for r in (C.HUMAN_RADIUS, 0.3, C.HUMAN_RADIUS)]
    )
    assert s.collision_distances == pytest.approx(
        [C.BASE_RADIUS + r for r in (C.HUMAN_RADIUS, 0.3, C.HUMAN_RADIUS)]
    )
    # safe_distance / collision_distance stay those of the [human] table
    t = replace(s, humans=[{"radius": 0.4}])
    assert t.safe_distance == pytest.approx(C.BASE_RADIUS + s.human.radius + margin)
    assert t.safe_distances == pytest.approx([C.BASE_RADIUS + 0.4 + margin])


def test_robots_entries_take_the_robot_and_goal_tables_as_defaults():
    s = parse_scenario(FLEET)
    assert len(s.fleet) == 3 and s.fleet == s.robots
    assert s.fleet[0] == FleetRobot(s.robot, s.goal)
    assert s.fleet[1].goal == Goal((0.0, 2.5), 0.2)
    assert s.fleet[1].robot.v_max == s.robot.v_max
    assert s.fleet[2].robot.v_max == 0.2 and s.fleet[2].goal.tolerance == s.goal.tolerance
    t = replace(s, fleet={"responsibility": 0.3, "robot_margin": 0.2})
    assert t.fleet_options.responsibility == 0.3 and t.fleet_options.coordination == (
        "decentralised"
    )
    assert t.robot_safe_distance == pytest.approx(2 * C.BASE_RADIUS + 0.2)


# a crowd among a fleet: the people drawn at the junction's centre, clear of every start
BOTH = {**CROWD, **FLEET, "human": {**CROWD["human"], "region": [-1.0, 1.0, -1.0, 1.0]}}


@pytest.mark.parametrize("data", [CROWD, FLEET, BOTH])
def test_lists_round_trip(data):
    s = parse_scenario(data)
    assert parse_scenario(s.to_dict()) == s
    assert hash(parse_scenario(s.to_dict())) == hash(s)
    # entries hold only what differs from their templates
    d = s.to_dict()
    if s.humans:
        assert d["humans"][0] == {} and d["humans"][1] == {"model": "careless", "radius": 0.3}
    if s.robots:
        assert d["robots"][0] == {} and d["robots"][2] == {
            "start": [2.5, 1.0, 3.14],
            "goal": [-2.5, 1.0],
            "v_max": 0.2,
        }


def test_replace_lists():
    s = parse_scenario(CROWD)
    t = replace(s, humans=[{"model": "static"}, s.humans[2]])
    assert [h.model for h in t.people] == ["static", "social_force"]
    assert t.humans[1] == s.humans[2]
    assert replace(s, humans=[]).people == (s.human,)
    # a change of the template reaches the entries that do not set the field
    u = replace(s, human={"speed": [0.2, 0.3]})
    assert [h.speed for h in u.humans] == [(0.2, 0.3)] * 3
    v = replace(s, human={"radius": 0.4})
    assert [h.radius for h in v.humans] == [0.4, 0.3, 0.4]
    f = parse_scenario(FLEET)
    g = replace(f, robots=[f.robots[1], {"start": [-2.5, 0.0, 0.0], "goal": [2.5, 0.5]}])
    assert g.fleet[0] == f.fleet[1] and g.fleet[1].goal.position == (2.5, 0.5)
    with pytest.raises(ScenarioError) as e:
        replace(f, robots={"start": [0, 0, 0]})
    assert e.value.field == "robots"


def _with(data, name, i, changes):
    entries = [dict(e) for e in data[name]]
    entries[i] = {**entries[i], **changes}
    return {**data, name: entries}


BAD_AGENTS = [
    (_with(CROWD, "humans", 1, {"radius": -0.2}), "humans[1].radius", -0.2),
    (_with(CROWD, "humans", 1, {"radius": 1.5}), "humans[1].radius", 1.5),
    (_with(CROWD, "humans", 2, {"speed": [0.5, 0.4]}), "humans[2].speed", [0.5, 0.4]),
    (_with(CROWD, "humans", 0, {"sped": 1.0}), "humans[0].sped", 1.0),
    (_with(CROWD, "humans", 2, {"model": "zombie"}), "humans[2].model", "zombie"),
    (_with(CROWD, "humans", 2, {"relaxation_time": 0.0}), "humans[2].relaxation_time", 0.0),
    (_with(CROWD, "humans", 2, {"relaxation_time": 0.005}), "humans[2].relaxation_time", 0.005),
    (_with(CROWD, "humans", 2, {"repulsion": -1.0}), "humans[2].repulsion", -1.0),
    (_with(CROWD, "humans", 2, {"repulsion_range": 0}), "humans[2].repulsion_range", 0),
    (_with(CROWD, "humans", 2, {"wall_repulsion": -1}), "humans[2].wall_repulsion", -1),
    (_with(CROWD, "humans", 2, {"wall_range": 0.0}), "humans[2].wall_range", 0.0),
    (_with(CROWD, "humans", 2, {"wall_range": 0.9}), "humans[2].wall_range", 0.9),  # no room
    (_with(CROWD, "humans", 2, {"max_speed_factor": 0.9}), "humans[2].max_speed_factor", 0.9),
    (_with(CROWD, "humans", 2, {"stops_for_robots": 1}), "humans[2].stops_for_robots", 1),
    (_with(CROWD, "humans", 2, {"stops_for_robots": "yes"}), "humans[2].stops_for_robots", "yes"),
    (_with(CROWD, "humans", 0, {"region": [1.0, 2.0]}), "humans[0].region", [1.0, 2.0]),
    (_with(CROWD, "humans", 0, {"region": [3, 2, 0, 1]}), "humans[0].region", [3, 2, 0, 1]),
    (_with(CROWD, "humans", 0, {"region": [3, 7, 0, 0.5]}), "humans[0].region", [3, 7, 0, 0.5]),
    # a standing person drawn next to the robot's start
    (_with(CROWD, "humans", 0, {"region": [0.2, 0.5, -0.2, 0.2]}), "humans[0].region", None),
    # a careless walker starting 0.3 * 1 * cos(0.4) = 0.28 m from the robot's path
    (_with(CROWD, "humans", 1, {"crossing_time": [1.0, 4.0]}), "humans[1].crossing_time", None),
    ({"humans": {"model": "static"}}, "humans", {"model": "static"}),
    ({"humans": [{"model": "static"}, 3]}, "humans[1]", 3),
    ({"humans": [{}] * 17}, "humans", 17),
    (_with(FLEET, "robots", 0, {"goal": [9.0, 0.0]}), "robots[0].goal", [9.0, 0.0]),
    (_with(FLEET, "robots", 0, {"goal": [1.0]}), "robots[0].goal", [1.0]),
    (_with(FLEET, "robots", 1, {"goal": [0.0, -2.5]}), "robots[1].goal", [0.0, -2.5]),  # = start
    (_with(FLEET, "robots", 1, {"start": [0.0, -2.9, 0.0]}), "robots[1].start", None),
    (_with(FLEET, "robots", 1, {"tolerance": 0}), "robots[1].tolerance", 0),
    (_with(FLEET, "robots", 2, {"v_max": 0.5}), "robots[2].v_max", 0.5),
    (_with(FLEET, "robots", 2, {"colour": "red"}), "robots[2].colour", "red"),
    # starts overlapping: 0.4 m apart, under 2 * 0.215 + 0.1 + the jitters' reach
    (_with(FLEET, "robots", 1, {"start": [-2.5, 0.4, 0.0]}), "robots[1].start", [-2.5, 0.4, 0.0]),
    # goals too close
    (_with(FLEET, "robots", 2, {"goal": [2.5, 0.5]}), "robots[2].goal", [2.5, 0.5]),
    ({**FLEET, "robots": FLEET["robots"] + [{}, {}]}, "robots", 5),
    ({"robots": [{"start": [0.0, 0.0, 0.0]}, 1]}, "robots[1]", 1),
    ({"fleet": {"coordination": "anarchic"}}, "fleet.coordination", "anarchic"),
    ({"fleet": {"responsibility": 0.0}}, "fleet.responsibility", 0.0),
    ({"fleet": {"responsibility": 1.5}}, "fleet.responsibility", 1.5),
    ({"fleet": {"robot_margin": -0.1}}, "fleet.robot_margin", -0.1),
    ({"fleet": {"sensor_noise": -0.1}}, "fleet.sensor_noise", -0.1),
    ({"fleet": {"noise": 0.1}}, "fleet.noise", 0.1),
    ({"fleet": 2}, "fleet", 2),
    # waypoint walkers drawn in the far half of robot 0 (x >= 0), where robot 2 starts
    ({**CROWD, **FLEET, "human": CROWD["human"]}, "humans[0].model", "waypoints"),
]


@pytest.mark.parametrize("data, field, value", BAD_AGENTS)
def test_bad_agent_field_names_the_entry(data, field, value):
    with pytest.raises(ScenarioError) as e:
        parse_scenario(data)
    assert e.value.field == field, str(e.value)
    if value is not None:
        assert e.value.value == value
    assert str(e.value).startswith(f"{field}: ")


def test_fleet_starts_apart_counts_the_margin_and_the_jitter():
    need = 2 * C.BASE_RADIUS + 0.1 + 2 * math.hypot(0.05, 0.05)
    ok = _with(FLEET, "robots", 1, {"start": [-2.5, need + 1e-3, 0.0], "goal": [0.0, 2.5]})
    assert parse_scenario(ok).robots[1].robot.start[1] == pytest.approx(need + 1e-3)
    bad = _with(FLEET, "robots", 1, {"start": [-2.5, need - 1e-3, 0.0], "goal": [0.0, 2.5]})
    with pytest.raises(ScenarioError, match=r"robots\[1\]\.start: .*from robots\[0\]\.start"):
        parse_scenario(bad)
    # with no jitter the margin alone counts
    still = _with(bad, "robots", 1, {"start_jitter": [0.0, 0.0, 0.0]})
    still = _with(still, "robots", 0, {"start_jitter": [0.0, 0.0, 0.0]})
    parse_scenario(still)


def test_split_and_join_leave_the_lists_alone():
    from cbfkit_mj.hsr.scenario_params import join, split

    s = parse_scenario(BOTH)
    skeleton, params = split(s)
    assert skeleton.humans == s.humans and skeleton.robots == s.robots
    assert skeleton.human != s.human  # the template's traced fields are placeholders
    back = join(skeleton, params)
    assert back.humans == s.humans and back.robots == s.robots
    assert back.human.speed == pytest.approx(s.human.speed)


@pytest.mark.parametrize("name", ["hsr_crowd", "hsr_fleet"])
def test_shipped_multi_agent_scenarios_load_and_round_trip(name):
    s = load_scenario(name)
    assert s.name == name and s.description
    assert parse_scenario(s.to_dict()) == s
    assert s.controller.kind == "robust_cbf"
