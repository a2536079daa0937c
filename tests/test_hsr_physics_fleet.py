"""HSR physics with several agents: ``M = 3`` bases and ``H = 4`` mocap humans in one scene.

Each robot alone follows the single-robot trajectory; two robots driven into each other touch
(both report it in the other's column) and do not pass through; a human placed on one robot
touches that robot only; MJX agrees with MuJoCo C; wrong shapes are errors naming the argument.
"""

from __future__ import annotations

import types

import jax.numpy as jnp
import numpy as np
import pytest

from cbfkit_mj.hsr import constants as C
from cbfkit_mj.hsr import physics as P
from cbfkit_mj.hsr.plants import hsr_model, make_plant

RADII = (0.25, 0.3, 0.2, 0.35)
M, H = 3, len(RADII)
K = H + M - 1  # contact columns of a robot
# the humans away from every robot, inside the default corridor
FAR = np.array([[5.5, -1.2], [5.5, -0.4], [5.5, 0.4], [5.5, 1.2]])
# three lanes 1 m apart, every robot heading +x
LANES = np.array([[0.0, -1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]])
# robots 0 and 1 head-on along y = 0 (centres 1.28 m apart), robot 2 parked in its lane
HEAD_ON = np.array([[0.0, 0.0, 0.0, 0.0], [1.5, 0.0, 0.0, np.pi], [0.0, 1.0, 0.0, 0.0]])
FULL = np.asarray(P.unicycle_to_wheels(0.222, 0.0))  # full speed ahead [rad/s]


@pytest.fixture(scope="module")
def fleet():
    return P.build_model(n_robots=M, human_radii=RADII)


@pytest.fixture(scope="module")
def single():
    return P.build_model()


def _roll(plant, robot0, human0, wheels, human_xy, steps):
    """``robot (T + 1, B, M, 4)``, ``contact (T + 1, B, M, K)`` from reset on."""
    state = plant.reset(robot0, human0)
    robots, contacts = [], []
    for k in range(steps + 1):
        if k:
            state = plant.step(state, wheels, human_xy)
        r, c = plant.observe(state)
        robots.append(np.asarray(r, float))
        contacts.append(np.asarray(c))
    return np.stack(robots), np.stack(contacts)


def _centres(robot):
    return np.asarray(P.base_centre(robot), float)


# --- the scene ---------------------------------------------------------------------------------


def test_scene_names_layout_and_pairs(fleet):
    m = fleet.mj_model
    assert (fleet.n_robots, fleet.n_humans, fleet.human_radii) == (M, H, RADII)
    assert (m.nq, m.nv, m.nu, m.nmocap) == (9 * M, 8 * M, 2 * M, H)
    for i in range(M):
        root = m.joint(C.robot_name(i, C.ROOT_JOINT)).id
        assert m.jnt_qposadr[root] == 9 * i
        assert m.body_subtreemass[m.body(C.robot_name(i, C.ROOT_BODY)).id] == pytest.approx(
            C.BASE_MASS
        )
    assert m.body("r2_hsr_base").id > 0 and m.actuator("r1_wheel_r_vel").id == 3
    for j, radius in enumerate(RADII):
        assert m.geom(C.human_geom(j)).size[0] == radius
        assert m.body_mocapid[m.body(C.human_body(j)).id] == j
    assert m.geom("human_3_geom").size[0] == RADII[3] and m.body("human_3").mocapid[0] == 3
    # per robot: 2 floor-wheel, 2 floor-caster, 4 base-wall, H base-human; one per robot pair
    assert m.npair == M * (8 + H) + M * (M - 1) // 2
    assert m.nsensor == M * H + M * (M - 1) // 2
    assert not m.geom_contype.any() and not m.geom_conaffinity.any()
    names = {m.pair(p).name for p in range(m.npair)}
    assert {"base_human", "r2_base_human_3", "base_base_0_2", "r1_floor_wheel_l"} <= names
    from mujoco import mjx

    d = mjx.make_data(mjx.put_model(fleet.mjx_source))
    assert d._impl.contact.dist.shape == (m.npair,) and fleet.mjx_source.nsensor == 0
    lean = P.build_model(n_robots=M, human_radii=RADII, human_contact="distance", walls=False)
    assert lean.mj_model.npair == 4 * M + M * (M - 1) // 2
    assert lean.mj_model.nsensor == M * (M - 1) // 2  # robot-robot contact is always physical


def test_fleet_settles_as_one_robot(fleet, single):
    assert fleet.rest_z == pytest.approx(single.rest_z, abs=1e-9)
    np.testing.assert_allclose(fleet.rest_quat, single.rest_quat, atol=1e-9)


def test_other_robots():
    np.testing.assert_array_equal(P.other_robots(3), [[1, 2], [0, 2], [0, 1]])
    assert P.other_robots(1).shape == (1, 0)
    np.testing.assert_array_equal(P.other_robots(4)[2], [0, 1, 3])


def test_hsr_model_reads_the_fleet_and_people_of_a_scenario():
    from cbfkit_mj.hsr.scenario import Scenario

    s = Scenario()
    people = tuple(types.SimpleNamespace(radius=r) for r in (0.2, 0.3))
    base = dict(corridor=s.corridor, simulation=s.simulation, physics=s.physics, human=s.human)
    two = hsr_model(types.SimpleNamespace(**base, people=people, fleet=(None, None)))
    assert (two.n_robots, two.human_radii) == (2, (0.2, 0.3))
    one = hsr_model(types.SimpleNamespace(**base))  # a scenario without people and fleet
    assert (one.n_robots, one.human_radii) == (1, (s.human.radius,))


# --- MuJoCo C ------------------------------------------------------------------------------------


def test_each_robot_alone_drives_as_the_single_robot(fleet, single):
    # trial i drives robot i straight at full speed in its lane, the others stay parked
    steps = 400
    wheels = np.zeros((M, M, 2))
    wheels[np.arange(M), np.arange(M)] = FULL
    robot0 = np.broadcast_to(LANES, (M, M, 4))
    human0 = np.broadcast_to(FAR, (M, H, 2))
    many, contact = _roll(
        make_plant("mujoco", model=fleet, nthread=1), robot0, human0, wheels, human0, steps
    )
    one, _ = _roll(
        make_plant("mujoco", model=single, nthread=1),
        LANES[:, None],
        np.broadcast_to(FAR[:1], (M, 1, 2)),
        wheels[np.arange(M), np.arange(M)][:, None],
        np.broadcast_to(FAR[:1], (M, 1, 2)),
        steps,
    )
    driven = many[:, np.arange(M), np.arange(M)]  # (T + 1, M, 4): robot i of trial i
    np.testing.assert_allclose(driven, one[:, :, 0], rtol=0, atol=1e-9)
    assert driven[-1, :, 0].min() > 0.85  # they drove ~0.88 m
    parked = ~np.eye(M, dtype=bool)
    assert np.abs(many[:, parked][..., :3] - robot0[parked][..., :3]).max() < 1e-3
    assert not contact.any()


def test_robots_driven_into_each_other_touch_and_do_not_pass_through(fleet):
    steps = 400
    wheels = np.zeros((1, M, 2))
    wheels[0, :2] = FULL
    robot, contact = _roll(
        make_plant("mujoco", model=fleet, nthread=1),
        HEAD_ON[None],
        FAR[None],
        wheels,
        FAR[None],
        steps,
    )
    centre = _centres(robot[:, 0])  # (T + 1, M, 2)
    gap = np.linalg.norm(centre[:, 0] - centre[:, 1], axis=-1)
    assert gap.min() >= 2 * C.BASE_RADIUS - 0.01  # soft contact: a few mm of penetration
    assert np.all(centre[:, 0, 0] < centre[:, 1, 0])  # still on their own sides
    # robot 0's column H is robot 1 (others[0] = [1, 2]); robot 1's column H is robot 0
    assert P.other_robots(M)[0, 0] == 1 and P.other_robots(M)[1, 0] == 0
    touching = contact[:, 0, 0, H]
    assert touching[-1] and not touching[0]
    np.testing.assert_array_equal(contact[:, 0, 1, H], touching)  # both robots see it
    first = int(np.argmax(touching))
    assert gap[first - 1] < 2 * C.BASE_RADIUS + 0.01  # the flag comes when they meet
    others = np.ones((M, K), bool)
    others[0, H] = others[1, H] = False
    assert not contact[:, 0][:, others].any()  # no human, no robot 2


@pytest.mark.parametrize("mode", ["pair", "distance"])
def test_a_human_on_robot_2_touches_robot_2_only(mode, fleet):
    if mode == "pair":
        model = fleet
    else:
        model = P.build_model(n_robots=M, human_radii=RADII, human_contact=mode)
    humans = FAR.copy()
    humans[3] = _centres(HEAD_ON[2]) + [C.BASE_RADIUS + RADII[3] - 0.1, 0.0]  # on robot 2
    # human 1 (r = 0.30) just within its reach of robot 0, human 2 (r = 0.20) just beyond
    # that of robot 1 (robots parked 1 m ahead of their start)
    parked = HEAD_ON.copy()
    parked[:2, 0] = [-0.5, 2.5]
    humans[1] = _centres(parked[0]) + [0.0, -(C.BASE_RADIUS + RADII[1] - 0.01)]
    humans[2] = _centres(parked[1]) + [0.0, -(C.BASE_RADIUS + RADII[2] + 0.01)]
    _, contact = _roll(
        make_plant("mujoco", model=model, nthread=1),
        parked[None],
        humans[None],
        np.zeros((1, M, 2)),
        humans[None],
        2,
    )
    want = np.zeros((M, K), bool)
    want[2, 3] = want[0, 1] = True
    for k in range(3):  # at reset (centre test), then the engine's pairs (pushed apart later)
        np.testing.assert_array_equal(contact[k, 0], want)


def test_mujoco_stepper_is_the_plant_with_agents(fleet):
    from cbfkit_mj.hsr.physics_mujoco import MujocoStepper, state_views

    plant = make_plant("mujoco", model=fleet, nthread=1)
    robot0 = np.stack([LANES, HEAD_ON])
    human0 = np.stack([FAR, FAR[::-1]])
    wheels = np.stack([np.tile(FULL, (M, 1)), -np.tile(FULL, (M, 1))])
    s = plant.reset(robot0, human0)
    stepper = MujocoStepper(fleet, 2, nthread=1)
    stepper.load(s)
    for _ in range(3):
        s = plant.step(s, wheels, human0 + 0.1)
        stepper.step(wheels.astype(np.float32), human0 + 0.1)
    robot, contact = stepper.observe()
    assert robot.shape == (2, M, 4) and contact.shape == (2, M, K)
    np.testing.assert_array_equal(robot, plant.observe(s)[0])
    np.testing.assert_array_equal(stepper.state().rows, s.rows)
    np.testing.assert_allclose(plant.human(s), human0 + 0.1)
    views = state_views(fleet, s.rows)
    np.testing.assert_array_equal(views.ctrl, wheels)
    assert np.shares_memory(views.qpos, s.rows) and views.human.shape == (2, H, 2)


# --- MJX against MuJoCo C ----------------------------------------------------------------------


def test_mjx_agrees_with_mujoco_with_agents(fleet):
    steps = 400
    humans = FAR.copy()
    humans[3] = _centres(HEAD_ON[2]) + [C.BASE_RADIUS + RADII[3] - 0.05, 0.0]
    # trial 0: every robot on an arc in its lane; trial 1: head-on, human 3 on robot 2
    robot0 = np.stack([LANES, HEAD_ON])
    human0 = np.stack([FAR, humans])
    arcs = np.asarray(P.unicycle_to_wheels(np.array([0.1, 0.2, 0.15]), np.array([1.0, 0.15, -0.4])))
    head_on = np.zeros((M, 2))
    head_on[:2] = FULL
    wheels = np.stack([arcs, head_on])
    mj_robot, mj_contact = _roll(
        make_plant("mujoco", model=fleet, nthread=1), robot0, human0, wheels, human0, steps
    )
    f32 = lambda a: jnp.asarray(a, jnp.float32)  # noqa: E731
    mx_robot, mx_contact = _roll(
        make_plant("mjx", model=fleet), f32(robot0), f32(human0), f32(wheels), f32(human0), steps
    )
    a, b = mj_robot[:, 0], mx_robot[:, 0]  # the free trial
    assert np.abs(a[..., :2] - b[..., :2]).max() < 1e-3  # x, y [m]
    assert np.abs(a[..., 3] - b[..., 3]).max() < 1e-3  # heading [rad]
    assert not mj_contact[:, 0].any() and not mx_contact[:, 0].any()
    # the contact trial: the same flags (human 3 on robot 2 until it pushes it off; the robots'
    # meeting step within one step of each other)
    np.testing.assert_array_equal(mx_contact[:2, 1], mj_contact[:2, 1])
    assert mj_contact[1, 1, 2, 3] and mj_contact[1, 1, 2].sum() == 1
    np.testing.assert_array_equal(mx_contact[-1, 1], mj_contact[-1, 1])
    meet = [int(np.argmax(c[:, 1, 0, H])) for c in (mj_contact, mx_contact)]
    assert abs(meet[0] - meet[1]) <= 1
    gap = np.linalg.norm(_centres(mx_robot[:, 1, 0]) - _centres(mx_robot[:, 1, 1]), axis=-1)
    assert gap.min() >= 2 * C.BASE_RADIUS - 0.01


# --- the unicycle and the shape checks ----------------------------------------------------------


def test_unicycle_plant_steps_every_robot():
    from cbfkit_mj.hsr.plants import unicycle_plant

    plant = unicycle_plant(0.01, 0.222, n_robots=M, n_humans=H)
    one = unicycle_plant(0.01, 0.222)
    v, w = jnp.array([[0.1, 0.2, -0.1]]), jnp.array([[0.3, 0.0, -0.5]])
    lanes = jnp.asarray(LANES[None], jnp.float32).at[..., 2].set(0.05)
    s = plant.step(plant.reset(lanes, FAR[None]), plant.actuate(v, w), FAR[None] + 1.0)
    robot, contact = plant.observe(s)
    assert robot.shape == (1, M, 4) and contact.shape == (1, M, K) and not contact.any()
    np.testing.assert_allclose(plant.human(s), FAR[None] + 1.0)
    for i in range(M):
        lane = slice(i, i + 1)
        s1 = one.reset(lanes[:, lane], FAR[None, :1])
        s1 = one.step(s1, one.actuate(v[:, lane], w[:, lane]), FAR[None, :1])
        np.testing.assert_allclose(one.observe(s1)[0][:, 0], robot[:, i], rtol=1e-6)


@pytest.mark.parametrize("name", ["mujoco", "mjx", "unicycle"])
def test_shape_errors_name_the_argument(name, fleet):
    from cbfkit_mj.hsr.plants import unicycle_plant

    if name == "unicycle":
        plant = unicycle_plant(0.01, 0.222, n_robots=M, n_humans=H)
    else:
        plant = make_plant(name, model=fleet, **({"nthread": 1} if name == "mujoco" else {}))
    assert (plant.n_robots, plant.n_humans) == (M, H)
    robot0, human0 = np.broadcast_to(LANES, (2, M, 4)), np.broadcast_to(FAR, (2, H, 2))
    with pytest.raises(ValueError, match=r"robot0 must have shape \(B, 3, 4\).*got shape \(2, 4\)"):
        plant.reset(robot0[:, 0], human0)
    with pytest.raises(ValueError, match=r"human0 must have shape \(2, 4, 2\).*\(2, 1, 2\)"):
        plant.reset(robot0, human0[:, :1])
    state = plant.reset(robot0, human0)
    with pytest.raises(ValueError, match=r"command must have shape \(2, 3, 2\).*\(2, 2, 2\)"):
        plant.step(state, np.zeros((2, 2, 2)), human0)
    with pytest.raises(ValueError, match=r"human_xy must have shape \(2, 4, 2\).*\(2, 2\)"):
        plant.step(state, np.zeros((2, M, 2)), human0[:, 0])
    if plant.trial is not None:  # one trial: no batch axis
        with pytest.raises(ValueError, match=r"robot0 must have shape \(3, 4\).*\(1, 3, 4\)"):
            plant.trial.reset(jnp.asarray(robot0[:1]), jnp.asarray(human0[0]))
        s = plant.trial.reset(jnp.asarray(robot0[0]), jnp.asarray(human0[0]))
        with pytest.raises(ValueError, match=r"human_xy must have shape \(4, 2\)"):
            plant.trial.step(s, jnp.zeros((M, 2)), jnp.zeros((3, 2)))


def test_check_shapes_and_check_batch():
    assert P.check_shapes(3, 2, robot0=np.zeros((5, 3, 4)), human0=np.zeros((5, 2, 2))) == 5
    assert P.check_shapes(3, 2, batched=False, command=np.zeros((3, 2))) == 1
    with pytest.raises(ValueError, match=r"human0 must have shape \(5, 2, 2\)"):
        P.check_shapes(3, 2, robot0=np.zeros((5, 3, 4)), human0=np.zeros((4, 2, 2)))
    r, h = P.check_batch(np.zeros((2, 3, 4)), np.zeros((2, 1, 2)), 3, 1)
    assert r.shape == (2, 3, 4) and h.shape == (2, 1, 2)
    with pytest.raises(ValueError, match="robot0 must be finite"):
        P.check_batch(np.full((2, 3, 4), np.nan), np.zeros((2, 1, 2)), 3, 1)
    with pytest.raises(ValueError, match=r"human0 must have shape \(2, 1, 2\)"):
        P.check_batch(np.zeros((2, 3, 4)), np.zeros((2, 2)), 3, 1)


def test_centre_contact_columns():
    # robot 1 touches robot 2 and human 0 only; the columns follow other_robots
    robot = np.array([[0.0, 0.0, 0.0, 0.0], [3.0, 0.0, 0.0, 0.0], [3.3, 0.0, 0.0, 0.0]])
    human = np.array([[3.11, 0.4]])  # 0.40 m from robot 1's centre, 0.50 m from robot 2's
    got = P.centre_contact(np, robot, human, np.array([0.25]))
    np.testing.assert_array_equal(
        got, [[False, False, False], [True, False, True], [False, False, True]]
    )
    one = P.centre_contact(jnp, jnp.asarray(robot[:1]), jnp.asarray(human), (0.25,))
    assert one.shape == (1, 1) and one.dtype == jnp.bool_
