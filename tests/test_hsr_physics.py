"""HSR physics layer: the MJCF scene, the MJX and MuJoCo C backends, the unicycle abstraction.

One batch of trials runs 4 s on both backends (one MJX compilation for the whole file); the tests
read its recorded trajectories. Trials: steady (v, omega) commands with the human far away, one
over-limit wheel command, a resting robot with the human placed just inside / just outside
contact, a human walking past, and a human walking into the robot. The scene is single-agent
(``M = H = 1``): every plant array carries the agent axes ``(B, M, ...)`` / ``(B, H, ...)`` of
size 1 (multi-agent scenes: ``tests/test_hsr_physics_fleet.py``).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cbfkit_mj.hsr import constants as C
from cbfkit_mj.hsr import physics as P
from cbfkit_mj.hsr.physics_mujoco import state_slices
from cbfkit_mj.hsr.plants import make_plant

SECONDS = 4.0
FAR = np.array([5.5, 1.2])  # inside the corridor, away from every trial's robot
TOUCH = C.BASE_RADIUS + C.HUMAN_RADIUS

# steady commands (v [m/s], omega [rad/s]) from rest
DRIVES = [(0.222, 0.0), (0.2, 0.5), (0.1, -1.0), (0.05, 0.3), (0.15, -0.2), (0.0, 0.5), (-0.1, 0.3)]
# static contact placements: (distance of the human from the base centre [m], bearing [rad])
PLACEMENTS = [
    (TOUCH - 0.05, 0.0),
    (TOUCH - 0.005, 1.0),
    (TOUCH + 0.005, 2.0),
    (TOUCH + 0.05, -2.5),
    (TOUCH - 0.01, np.pi),
    (TOUCH + 0.01, -1.0),
]
HUMAN_SPEED = 0.5  # m/s, walking trials


def _trials(dt: float, steps: int):
    """robot0 (B, 4), human0 (B, 2), wheel targets (B, 2), human path (T, B, 2), labels."""
    robot0, wheels, paths, labels = [], [], [], []
    t = dt * (np.arange(steps) + 1.0)  # time at the end of each control step
    still = lambda xy: np.broadcast_to(np.asarray(xy, float), (steps, 2))
    for v, w in DRIVES:
        robot0.append([0.0, 0.0, 0.0, 0.0])
        wheels.append(np.asarray(P.unicycle_to_wheels(v, w)))
        paths.append(still(FAR))
        labels.append("drive")
    robot0.append([-0.5, 0.0, 0.0, 0.0])  # over-limit targets straight to the actuators
    wheels.append([40.0, 40.0])
    paths.append(still(FAR))
    labels.append("overlimit")
    centre = np.array([C.BASE_OFFSET, 0.0])  # robot at the origin, heading +x
    for dist, bearing in PLACEMENTS:
        robot0.append([0.0, 0.0, 0.0, 0.0])
        wheels.append([0.0, 0.0])
        paths.append(still(centre + dist * np.array([np.cos(bearing), np.sin(bearing)])))
        labels.append("placed")
    # walks past along y = 1.0 (never closer than 1.0 m to the base centre)
    robot0.append([0.0, 0.0, 0.0, 0.0])
    wheels.append([0.0, 0.0])
    paths.append(np.stack([-0.5 + HUMAN_SPEED * t, np.full(steps, 1.0)], axis=-1))
    labels.append("walk_past")
    # walks into the resting robot along the x axis from 1.2 m ahead of its centre, stopping
    # where the robot's centre was (it pushes the robot 0.465 m back)
    robot0.append([0.0, 0.0, 0.0, 0.0])
    wheels.append([0.0, 0.0])
    walk_x = np.maximum(centre[0] + 1.203 - HUMAN_SPEED * t, centre[0])
    paths.append(np.stack([walk_x, np.zeros(steps)], axis=-1))
    labels.append("walk_into")
    human0 = np.stack([p[0] for p in paths])  # start where the first step's target is
    return (
        np.asarray(robot0, float),
        human0,
        np.asarray(wheels, float),
        np.stack(paths, axis=1),
        labels,
    )


def _run(backend, steps, robot0, human0, wheels, paths, wheel_speeds):
    """Trajectories of robot 0 and human 0 (the agent axes of size 1 dropped)."""
    b = robot0.shape[0]
    state = backend.reset(robot0[:, None], human0[:, None])
    robot, contact, human, spin = [], [], [], []
    r0, c0 = backend.observe(state)
    assert r0.shape == (b, 1, 4) and c0.shape == (b, 1, 1)
    for k in range(steps):
        state = backend.step(state, wheels[:, None], paths[k][:, None])
        r, c = backend.observe(state)
        robot.append(np.asarray(r)[:, 0])
        contact.append(np.asarray(c)[:, 0, 0])
        human.append(np.asarray(backend.human(state))[:, 0])
        spin.append(np.asarray(wheel_speeds(state)))
    assert np.shape(backend.human(state)) == (b, 1, 2)
    return dict(
        robot0=np.asarray(r0)[:, 0],
        contact0=np.asarray(c0)[:, 0, 0],
        robot=np.stack(robot),
        contact=np.stack(contact),
        human=np.stack(human),
        wheel=np.stack(spin),
        state=state,
    )


@pytest.fixture(scope="module")
def model():
    return P.build_model()


@pytest.fixture(scope="module")
def runs(model):
    steps = int(round(SECONDS / model.control_dt))
    robot0, human0, wheels, paths, labels = _trials(model.control_dt, steps)
    mj = make_plant("mujoco", model=model, nthread=1)
    sl = state_slices(model.mj_model)
    out = {
        "mujoco": _run(
            mj, steps, robot0, human0, wheels, paths, lambda s: s.rows[:, sl["qvel"]][:, 6:8]
        )
    }
    mx = make_plant("mjx", model=model)
    out["mjx"] = _run(
        mx,
        steps,
        jnp.asarray(robot0),
        jnp.asarray(human0),
        jnp.asarray(wheels),
        jnp.asarray(paths),
        lambda s: s.data.qvel[:, 6:8],
    )
    labels = np.array(labels)
    return dict(
        out,
        labels=labels,
        paths=paths,
        wheels=wheels,
        robot0=robot0,
        steps=steps,
        dt=model.control_dt,
    )


# --- the model ---------------------------------------------------------------------------------


def test_model_loads_and_has_only_cheap_explicit_contacts(model):
    m = model.mj_model
    assert (m.nq, m.nv, m.nu, m.nmocap) == (9, 8, 2, 1)
    assert m.body_subtreemass[m.body(C.ROOT_BODY).id] == pytest.approx(C.BASE_MASS)
    # no implicit collisions: every contact comes from a <pair>
    assert not m.geom_contype.any() and not m.geom_conaffinity.any()
    assert m.npair == 9
    kinds = {mujoco.mjtGeom(int(m.geom_type[g])) for g in np.r_[m.pair_geom1, m.pair_geom2]}
    assert kinds == {
        mujoco.mjtGeom.mjGEOM_PLANE,
        mujoco.mjtGeom.mjGEOM_SPHERE,
        mujoco.mjtGeom.mjGEOM_CAPSULE,
    }
    for joint, act in zip(C.WHEEL_JOINTS, C.WHEEL_ACTUATORS, strict=True):
        a = m.actuator(act)
        assert m.jnt_qposadr[m.joint(joint).id] in (7, 8)
        np.testing.assert_allclose(a.ctrlrange, [-C.WHEEL_SPEED_LIMIT, C.WHEEL_SPEED_LIMIT])
        np.testing.assert_allclose(a.forcerange, [-C.WHEEL_TORQUE_LIMIT, C.WHEEL_TORQUE_LIMIT])
        assert m.dof_armature[m.joint(joint).dofadr[0]] > 0
    wheel = m.geom(C.WHEEL_GEOMS[0])
    assert wheel.size[0] == C.WHEEL_RADIUS
    np.testing.assert_allclose(m.body("wheel_l").pos, [0.0, C.WHEEL_Y, 0.0])  # axle frame
    np.testing.assert_allclose(m.geom(C.BASE_GEOM).pos[:2], [C.BASE_OFFSET, 0.0])
    assert m.geom(C.BASE_GEOM).size[0] == C.BASE_RADIUS
    # MJX takes the scene and computes a fixed slot per pair
    from mujoco import mjx

    d = mjx.make_data(mjx.put_model(model.mjx_source))
    assert d._impl.contact.dist.shape == (9,)


def test_default_physics_is_the_scenarios(model):
    # the tests of this file run the physics the default scenario runs: one 10 ms step per
    # control step
    from cbfkit_mj.hsr.scenario import Scenario

    s = Scenario()
    assert model.timestep == pytest.approx(s.simulation.dt / s.physics.n_substeps)
    assert model.control_dt == pytest.approx(s.simulation.dt)


def test_build_model_edits_the_scene_per_scenario():
    hm = P.build_model(
        corridor=(-2.0, 8.0, -0.75, 1.25), human_radii=(0.4,), timestep=0.002, n_substeps=5
    )
    assert hm.human_radii == (0.4,) and (hm.n_robots, hm.n_humans) == (1, 1)
    m = hm.mj_model
    assert m.opt.timestep == 0.002 and hm.control_dt == pytest.approx(0.01)
    assert m.geom(C.HUMAN_GEOM).size[0] == 0.4
    assert m.geom("wall_xmin").pos[0] == -2.0 and m.geom("wall_xmax").pos[0] == 8.0
    assert m.geom("wall_ymin").pos[1] == -0.75 and m.geom("wall_ymax").pos[1] == 1.25
    # wall normals point into the corridor
    np.testing.assert_allclose(
        m.geom("wall_ymax").quat, [np.cos(np.pi / 4), np.sin(np.pi / 4), 0, 0], atol=1e-12
    )
    lean = P.build_model(human_contact="distance", walls=False)
    assert lean.mj_model.npair == 4 and lean.mj_model.nsensor == 0


def test_walls_stop_the_robot():
    # a corridor ending 0.5 m ahead: driving at full speed, the base stops at the wall plane
    hm = P.build_model(corridor=(-1.0, 0.5, -1.0, 1.0))
    b = make_plant("mujoco", model=hm, nthread=1)
    s = b.reset(np.zeros((1, 1, 4)), np.array([[[-0.8, 0.9]]]))
    w = np.asarray(P.unicycle_to_wheels(np.array([[0.222]]), np.array([[0.0]])))
    for _ in range(int(4.0 / b.dt)):
        s = b.step(s, w, np.array([[[-0.8, 0.9]]]))
    robot, _ = b.observe(s)
    front = float(P.base_centre(robot)[0, 0, 0]) + C.BASE_RADIUS
    assert 0.49 < front < 0.505  # (a small forward tilt against the wall)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(corridor=(1.0, 0.0, -1.0, 1.0)), "corridor"),
        (dict(corridor=(0.0, 1.0, -1.0)), "corridor"),
        (dict(human_radii=(-0.1,)), r"human_radii\[0\]"),
        (dict(human_radii=(0.25, 0.0)), r"human_radii\[1\]"),
        (dict(human_radii=()), "human_radii"),
        (dict(human_radii=(0.25,) * (C.MAX_HUMANS + 1)), "human_radii"),
        (dict(human_radii=0.25), "human_radii"),
        (dict(n_robots=0), "n_robots"),
        (dict(n_robots=C.MAX_ROBOTS + 1), "n_robots"),
        (dict(timestep=0.0), "timestep"),
        (dict(n_substeps=0), "n_substeps"),
        (dict(human_contact="maybe"), "human_contact"),
        (dict(walls="yes"), "walls"),
    ],
)
def test_build_model_rejects_bad_options(kwargs, field):
    with pytest.raises(ValueError, match=field):
        P.build_model(**kwargs)


def test_make_plant_rejects_bad_arguments(model):
    with pytest.raises(ValueError, match="name"):
        make_plant("bullet", model=model)
    with pytest.raises(ValueError, match="nthread"):
        make_plant("mujoco", model=model, nthread=-1)
    b = make_plant("mujoco", model=model, nthread=1)
    with pytest.raises(ValueError, match="robot0"):
        b.reset(np.zeros((2, 1, 3)), np.zeros((2, 1, 2)))
    with pytest.raises(ValueError, match=r"robot0 must have shape \(B, 1, 4\), got shape \(2, 4\)"):
        b.reset(np.zeros((2, 4)), np.zeros((2, 1, 2)))
    with pytest.raises(ValueError, match="human0"):
        b.reset(np.zeros((2, 1, 4)), np.zeros((3, 1, 2)))
    s = b.reset(np.zeros((2, 1, 4)), np.ones((2, 1, 2)))
    with pytest.raises(ValueError, match="command"):
        b.step(s, np.zeros((2, 1, 3)), np.ones((2, 1, 2)))
    with pytest.raises(ValueError, match="human_xy"):
        b.step(s, np.zeros((2, 1, 2)), np.full((2, 1, 2), np.nan))


# --- the unicycle abstraction -------------------------------------------------------------------


speeds = st.floats(-2.0, 2.0, allow_nan=False)


@settings(max_examples=100, deadline=None)
@given(speeds, st.floats(-20.0, 20.0, allow_nan=False))
def test_unicycle_to_wheels_limits_and_keeps_curvature(v, omega):
    w = np.asarray(P.unicycle_to_wheels(np.float32(v), np.float32(omega)), float)
    assert np.all(np.abs(w) <= C.WHEEL_SPEED_LIMIT * (1 + 1e-6))
    ideal = np.array([v - omega * C.WHEEL_Y, v + omega * C.WHEEL_Y]) / C.WHEEL_RADIUS
    peak = np.max(np.abs(ideal))
    scale = C.WHEEL_SPEED_LIMIT / peak if peak > C.WHEEL_SPEED_LIMIT else 1.0
    np.testing.assert_allclose(w, ideal * scale, rtol=1e-5, atol=1e-4)
    v_back, w_back = (float(x) for x in P.wheels_to_unicycle(w))
    np.testing.assert_allclose([v_back, w_back], [v * scale, omega * scale], rtol=1e-5, atol=1e-5)


def test_unicycle_to_wheels_batches():
    v = jnp.array([[0.1, 0.2], [0.0, -0.1]])
    out = jax.jit(P.unicycle_to_wheels)(v, jnp.zeros_like(v))
    assert out.shape == (2, 2, 2)
    np.testing.assert_allclose(out[..., 0], v / C.WHEEL_RADIUS, rtol=1e-6)


def test_torque_limit_in_a_saturating_start(model):
    m = model.mj_model
    d = mujoco.MjData(m)
    d.qpos[2] = model.rest_z
    d.mocap_pos[0, :2] = FAR
    d.ctrl[:] = C.WHEEL_SPEED_LIMIT
    forces = []
    for _ in range(100):
        mujoco.mj_step(m, d)
        forces.append(d.actuator_force.copy())
    forces = np.array(forces)
    assert np.abs(forces).max() <= C.WHEEL_TORQUE_LIMIT + 1e-9
    np.testing.assert_allclose(forces[0], C.WHEEL_TORQUE_LIMIT)  # saturated at the start


# --- the two backends on one batch of trials ----------------------------------------------------


@pytest.mark.parametrize("name", ["mujoco", "mjx"])
def test_reset_places_the_robot(runs, name):
    r = runs[name]
    np.testing.assert_allclose(r["robot0"], runs["robot0"], atol=1e-6)
    assert r["robot0"].dtype == (np.float32 if name == "mjx" else np.float64)


def test_mjx_agrees_with_mujoco_over_a_4_s_drive(runs):
    free = np.isin(runs["labels"], ["drive", "overlimit", "walk_past"])
    a, b = runs["mujoco"]["robot"][:, free], runs["mjx"]["robot"][:, free]
    assert np.abs(a[..., :2] - b[..., :2]).max() < 1e-3  # x, y [m]
    assert np.abs(a[..., 3] - b[..., 3]).max() < 1e-3  # heading [rad]
    # they really drove: the straight full-speed trial covers ~0.88 m
    assert a[-1, 0, 0] > 0.85


@pytest.mark.parametrize("name", ["mujoco", "mjx"])
def test_steady_state_follows_the_unicycle_command(runs, name):
    robot, dt, steps = runs[name]["robot"], runs["dt"], runs["steps"]
    late = slice(steps // 2, steps)  # the last 2 s
    heading = np.unwrap(robot[:, :, 3], axis=0)
    for i, (v, omega) in enumerate(DRIVES):
        v_meas = robot[late, i, 2].mean()
        omega_meas = (heading[-1, i] - heading[steps // 2, i]) / ((steps - 1 - steps // 2) * dt)
        assert abs(v_meas - v) <= 0.03 * abs(v) + 1e-3, (i, v, v_meas)
        assert abs(omega_meas - omega) <= 0.03 * abs(omega) + 1e-3, (i, omega, omega_meas)
        # the axle midpoint is a unicycle point: no sideways velocity
        vel = np.diff(robot[late, i, :2], axis=0) / dt
        th = robot[late, i, 3][1:]
        sideways = -vel[:, 0] * np.sin(th) + vel[:, 1] * np.cos(th)
        assert np.abs(sideways).max() < 0.03 * max(abs(v), C.WHEEL_Y * abs(omega)) + 1e-3


@pytest.mark.parametrize("name", ["mujoco", "mjx"])
def test_wheel_speeds_stay_within_the_limit(runs, name):
    wheel = runs[name]["wheel"]
    assert np.abs(wheel).max() <= C.WHEEL_SPEED_LIMIT * 1.001
    over = runs["labels"] == "overlimit"
    # targets of 40 rad/s are clipped: the wheels settle at the limit, the base at 0.832 m/s
    np.testing.assert_allclose(wheel[-1, over], C.WHEEL_SPEED_LIMIT, rtol=2e-3)
    v_top = C.WHEEL_SPEED_LIMIT * C.WHEEL_RADIUS
    np.testing.assert_allclose(runs[name]["robot"][-1, over, 2], v_top, rtol=0.03)


@pytest.mark.parametrize("name", ["mujoco", "mjx"])
def test_mocap_human_moves_as_commanded(runs, name):
    human = runs[name]["human"]
    np.testing.assert_allclose(human, runs["paths"], atol=2e-6)
    walk = runs["labels"] == "walk_past"
    assert np.ptp(human[:, walk, 0]) > 1.5  # it walked 2 m


@pytest.mark.parametrize("name", ["mujoco", "mjx"])
def test_contact_detected_when_overlapping_and_not_otherwise(runs, name):
    r, labels = runs[name], runs["labels"]
    placed = np.nonzero(labels == "placed")[0]
    overlap = np.array([dist < TOUCH for dist, _ in PLACEMENTS])
    np.testing.assert_array_equal(r["contact0"][placed], overlap)  # at reset
    np.testing.assert_array_equal(r["contact"][0, placed], overlap)  # first step (engine pair)
    # trials that never come close never report contact
    apart = np.isin(labels, ["drive", "overlimit", "walk_past"])
    assert not r["contact"][:, apart].any() and not r["contact0"][apart].any()
    # walking into the resting robot: contact from the first step whose end is within reach
    into = int(np.nonzero(labels == "walk_into")[0][0])
    gap = np.linalg.norm(runs["paths"][:, into] - np.array([C.BASE_OFFSET, 0.0]), axis=-1)
    first = int(np.argmax(gap < TOUCH))
    assert not r["contact"][:first, into].any()
    assert r["contact"][first, into]
    # the pair is physical: the human pushes the robot back
    assert r["robot"][-1, into, 0] < -0.3


def test_distance_mode_uses_the_centre_test_and_the_human_is_a_ghost():
    hm = P.build_model(human_contact="distance")
    b = make_plant("mujoco", model=hm, nthread=1)
    dists = np.array([TOUCH - 0.01, TOUCH + 0.01, 0.1])
    human = np.stack([C.BASE_OFFSET + dists, np.zeros(3)], axis=-1)
    s = b.reset(np.zeros((3, 1, 4)), human[:, None])
    for _ in range(10):
        s = b.step(s, np.zeros((3, 1, 2)), human[:, None])
    robot, contact = b.observe(s)
    np.testing.assert_array_equal(contact, [[[True]], [[False]], [[True]]])
    assert np.abs(robot[..., :2]).max() < 1e-3  # not pushed
    np.testing.assert_allclose(P.centre_distance(robot[:, 0], human), dists, atol=1e-3)


def test_reset_with_speed_starts_rolling(model):
    # a robot reset at v keeps v when its wheels are commanded to v / r: no start-up jerk
    b = make_plant("mujoco", model=model, nthread=1)
    robot0 = np.array([[0.0, 0.0, 0.2, 0.7], [1.0, 0.5, -0.1, -2.0]])
    s = b.reset(robot0[:, None], np.full((2, 1, 2), 5.0))
    w = np.asarray(P.unicycle_to_wheels(robot0[:, None, 2], np.zeros((2, 1))))
    speeds = []
    for _ in range(int(0.5 / b.dt)):
        s = b.step(s, w, np.full((2, 1, 2), 5.0))
        speeds.append(b.observe(s)[0][:, 0, 2])
    np.testing.assert_allclose(
        np.array(speeds), np.broadcast_to(robot0[:, 2], (len(speeds), 2)), rtol=0.01
    )
    robot = b.observe(s)[0][:, 0]
    travelled = robot[:, :2] - robot0[:, :2]
    expected = 0.5 * robot0[:, 2:3] * np.stack([np.cos(robot0[:, 3]), np.sin(robot0[:, 3])], -1)
    np.testing.assert_allclose(travelled, expected, atol=1.5e-3)


def test_mujoco_state_is_a_value(model):
    b = make_plant("mujoco", model=model, nthread=1)
    robot0 = np.array([[[0.0, 0.0, 0.1, 0.3]], [[1.0, -0.5, 0.0, -1.0]]])
    s0 = b.reset(robot0, np.full((2, 1, 2), 3.0))
    rows = s0.rows.copy()
    w = np.array([[[4.0, 5.0]], [[-2.0, 2.0]]])
    s1 = b.step(s0, w, np.full((2, 1, 2), 3.0))
    s1_again = b.step(s0, w, np.full((2, 1, 2), 3.0))
    np.testing.assert_array_equal(s0.rows, rows)  # not mutated
    np.testing.assert_array_equal(s1.rows, s1_again.rows)  # same input, same result
    assert not np.array_equal(s1.rows, s0.rows)
    # the slices of the state row are those of the batch's own views
    batch = mujoco.batch.Batch(model.mj_model, nsim=2, nthread=1)
    batch.state[...] = s1.rows
    sl = state_slices(model.mj_model)
    for field in ("qpos", "qvel", "ctrl", "mocap_pos"):
        np.testing.assert_array_equal(batch.bind(field).reshape(2, -1), s1.rows[:, sl[field]])


def test_stepper_steps_in_place_as_the_backend(model, tmp_path, monkeypatch):
    from cbfkit_mj.hsr.physics_mujoco import MujocoStepper, PhysicsError

    monkeypatch.chdir(tmp_path)  # MuJoCo logs its warnings to ./MUJOCO_LOG.TXT

    b = make_plant("mujoco", model=model, nthread=1)
    robot0 = np.array([[0.0, 0.0, 0.1, 0.3], [1.0, -0.5, 0.0, -1.0], [2.0, 0.2, 0.0, 0.0]])
    human = np.array([[3.0, 3.0], [4.0, 0.0], [2.0 + C.BASE_OFFSET + TOUCH - 0.02, 0.2]])
    robot0, human = robot0[:, None], human[:, None]  # (B, M = 1, 4), (B, H = 1, 2)
    w = np.array([[[4.0, 5.0]], [[-2.0, 2.0]], [[0.0, 0.0]]])
    s = b.reset(robot0, human)
    stepper = MujocoStepper(model, 3, nthread=1)
    stepper.load(s)
    for _ in range(5):
        s = b.step(s, w, human)
        stepper.step(w.astype(np.float32), human)  # any float dtype goes into the rows
        robot, contact = stepper.observe()
        np.testing.assert_array_equal(robot, b.observe(s)[0])
        np.testing.assert_array_equal(contact, s.contact)
    np.testing.assert_array_equal(stepper.state().rows, s.rows)
    assert contact.shape == (3, 1, 1) and contact[:, 0, 0].tolist() == [False, False, True]
    # a diverging state is an error naming the simulation
    bad = stepper.state()
    bad.rows[1, state_slices(model.mj_model)["qvel"]] = 1e12
    stepper.load(bad)
    with pytest.raises(PhysicsError, match=r"1 of 3 simulations \(first: \[1\]\)"):
        stepper.step(w, human)


def test_mjx_single_env_traces_under_vmap_and_scan(model):
    from cbfkit_mj.hsr.physics_mjx import mjx_env

    env = mjx_env(model)

    def rollout(robot0, human0, wheels):
        def body(state, _):
            state = env.step(state, wheels, human0)
            return state, env.observe(state)

        return jax.lax.scan(body, env.reset(robot0, human0), None, length=3)[1]

    shapes = jax.eval_shape(
        jax.vmap(rollout), jnp.zeros((5, 1, 4)), jnp.zeros((5, 1, 2)), jnp.zeros((5, 1, 2))
    )
    robot, contact = shapes
    assert robot.shape == (5, 3, 1, 4) and robot.dtype == jnp.float32
    assert contact.shape == (5, 3, 1, 1) and contact.dtype == jnp.bool_


def test_mjx_import_does_not_print_the_missing_warp_notice():
    import subprocess
    import sys

    code = (
        "import cbfkit_mj.hsr.physics_mjx as p, cbfkit_mj.hsr.closed_loop; "
        "print('ok', p.mjx.__name__)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert "Failed to import" not in out.stdout + out.stderr
    assert out.stdout.strip() == "ok mujoco.mjx"


def test_mjx_import_keeps_other_output(monkeypatch, capsys):
    import builtins
    import importlib

    import cbfkit_mj.hsr.physics_mjx as pm

    real_import = builtins.__import__

    def noisy_import(name, *args, **kwargs):
        module = real_import(name, *args, **kwargs)
        if name == "mujoco" and args[2] and "mjx" in args[2]:
            print("Failed to import warp: No module named 'warp'")
            print("Failed to import mujoco_warp: No module named 'warp'")
            print("Failed to import warp: CUDA driver too old")
        return module

    monkeypatch.setattr(builtins, "__import__", noisy_import)
    assert pm._import_mjx() is importlib.import_module("mujoco.mjx")
    assert capsys.readouterr().out == "Failed to import warp: CUDA driver too old\n"


# --- the one plant interface ---------------------------------------------------------------------


def test_unicycle_plant_step_is_the_euler_step_of_its_command():
    """``make_plant("unicycle")``: one step of ``[v_cmd, omega]`` is the closed-form Euler step
    (position by the old speed, speed to ``v_cmd`` within ``v_max``, heading by ``omega dt``)."""
    from cbfkit_mj.hsr.plants import make_plant
    from cbfkit_mj.hsr.scenario import Scenario

    sc = Scenario()
    plant = make_plant("unicycle", sc)
    dt, v_max = sc.simulation.dt, sc.robot.v_max
    robot0 = np.array([[1.0, -0.5, 0.1, 0.3], [0.0, 0.0, 0.2, -1.0]], np.float32)
    human = np.array([[3.0, 1.0], [2.0, 2.0]], np.float32)
    cmd = plant.actuate(jnp.array([[0.15], [5.0]]), jnp.array([[0.5], [-0.2]]))
    assert cmd.shape == (2, 1, 2)
    s = plant.step(plant.reset(robot0[:, None], human[:, None]), cmd, human[:, None] + 0.1)
    robot, contact = (np.asarray(a) for a in plant.observe(s))
    assert robot.shape == (2, 1, 4) and contact.shape == (2, 1, 1)
    robot = robot[:, 0]
    want = np.stack(
        [
            robot0[:, 0] + dt * robot0[:, 2] * np.cos(robot0[:, 3]),
            robot0[:, 1] + dt * robot0[:, 2] * np.sin(robot0[:, 3]),
            [0.15, v_max],
            robot0[:, 3] + dt * np.array([0.5, -0.2]),
        ],
        axis=1,
    )
    np.testing.assert_allclose(robot, want, rtol=1e-6, atol=1e-6)
    assert not contact.any()
    np.testing.assert_allclose(np.asarray(plant.human(s))[:, 0], human + 0.1, rtol=1e-6)


def test_fused_plant_batched_functions_are_the_per_trial_ones_mapped():
    """``plant.trial`` (what the loop fuses into its scan) and the batched functions give the
    same states (MJX's batched functions are ``jit(vmap(...))`` of its per-trial ones by
    construction; its engine is compared with MuJoCo C above)."""
    from cbfkit_mj.hsr.plants import make_plant

    plant = make_plant("unicycle")
    assert plant.fused and plant.trial is not None
    robot0 = jnp.array([[[0.0, 0.0, 0.1, 0.3]], [[1.0, -0.5, 0.0, -1.0]]], jnp.float32)
    human = jnp.full((2, 1, 2), 3.0, jnp.float32)
    cmd = plant.actuate(jnp.array([[0.2], [0.1]]), jnp.array([[0.3], [-0.4]]))
    batched = plant.observe(plant.step(plant.reset(robot0, human), cmd, human))[0]
    for i in range(2):
        s = plant.trial.step(plant.trial.reset(robot0[i], human[i]), cmd[i], human[i])
        np.testing.assert_allclose(
            np.asarray(plant.trial.observe(s)[0]), np.asarray(batched[i]), rtol=1e-5, atol=1e-6
        )


def test_make_plant_names_the_bad_field():
    from cbfkit_mj.hsr.plants import make_plant

    with pytest.raises(ValueError, match="name"):
        make_plant("bullet")
    with pytest.raises(ValueError, match="nthread"):
        make_plant("mjx", nthread=2)
    with pytest.raises(ValueError, match="scenario"):
        make_plant("unicycle", scenario="hsr_corridor")
    plant = make_plant("unicycle")
    assert plant.name == "unicycle" and plant.model is None and plant.fused
    with pytest.raises(ValueError, match="command"):
        plant.step(
            plant.reset(np.zeros((2, 1, 4)), np.ones((2, 1, 2))),
            np.zeros((2, 1, 3)),
            np.ones((2, 1, 2)),
        )
    mj = make_plant("mujoco", nthread=1)
    assert mj.name == "mujoco" and not mj.fused and mj.dt == pytest.approx(_default_dt())


def _default_dt() -> float:
    from cbfkit_mj.hsr.scenario import Scenario

    return Scenario().simulation.dt


def test_tilt_is_zero_at_rest_and_the_angle_of_a_known_roll(model):
    """``robot_tilt`` on MuJoCo C and MJX states: 0 for a base reset at any heading, the roll
    angle itself for a base turned about its own x axis on top of its rest orientation, and
    the engines' own tilts after a drive (which rocks the base by a few degrees at most)."""
    rng = np.random.default_rng(3)
    b = 6
    robot0 = np.zeros((b, 1, 4))
    robot0[:, 0, :2] = rng.uniform(0.0, 2.0, (b, 2))
    robot0[:, 0, 3] = rng.uniform(-np.pi, np.pi, b)
    human0 = np.full((b, 1, 2), 5.0)
    mj = make_plant("mujoco", model=model, nthread=1)
    mx = make_plant("mjx", model=model)
    uni = make_plant("unicycle")
    s_mj = mj.reset(robot0, human0)
    s_mx = mx.reset(jnp.asarray(robot0, jnp.float32), jnp.asarray(human0, jnp.float32))
    np.testing.assert_allclose(mj.tilt(s_mj), 0.0, atol=1e-7)
    np.testing.assert_allclose(np.asarray(mx.tilt(s_mx)), 0.0, atol=2e-3)  # float32 arccos
    assert np.all(np.asarray(uni.tilt(uni.reset(robot0, human0))) == 0.0)
    # a roll of angle a about the world x axis, applied on top of the rest orientation
    sl = state_slices(model.mj_model)
    angles = np.array([0.1, 0.5, np.pi / 4, 2.0, 3.0, np.pi])
    roll = np.stack([np.cos(angles / 2), np.sin(angles / 2), 0 * angles, 0 * angles], -1)
    rows = s_mj.rows.copy()
    quat = rows[:, sl["qpos"]][:, 3:7]
    rows[:, sl["qpos"].start + 3 : sl["qpos"].start + 7] = P.quat_mul(np, roll, quat)
    np.testing.assert_allclose(mj.tilt(s_mj._replace(rows=rows))[:, 0], angles, atol=1e-7)
    # driving in a curve rocks the base, a little
    wheels = np.tile(np.array([[[12.0, 6.0]]]), (b, 1, 1))
    for _ in range(100):
        s_mj = mj.step(s_mj, wheels, human0)
        s_mx = mx.step(s_mx, jnp.asarray(wheels, jnp.float32), jnp.asarray(human0, jnp.float32))
    for tilt in (mj.tilt(s_mj), np.asarray(mx.tilt(s_mx))):
        assert np.all(tilt < np.deg2rad(5.0)), np.rad2deg(tilt).max()
