"""HSR base figures, MJCF names and asset paths (one place for every number the lab uses).

Public figures (the HSR's public URDF, BSD-3-Clause-Clear, and its published specifications):
top speed 0.8 km/h = 0.222 m/s; drive wheels of radius 0.04 m at
x = -0.11 m, y = +-0.133 m from the base centre, limited to 20.8 rad/s and 11.07 N m; base
diameter 430 mm; mass about 37 kg. The real base is omnidirectional; the lab models it as a
differential drive (a conservative restriction).

Robot control state ``[x, y, v, theta]`` is that of the drive-axle midpoint (a true unicycle
point); the base centre is ``p + BASE_OFFSET * (cos theta, sin theta)``.
"""

from __future__ import annotations

from cbfkit_mj._paths import ASSETS, HSR_SCENE

# --- geometry and limits -----------------------------------------------------------------------
BASE_RADIUS = 0.215  # m (430 mm diameter)
BASE_MASS = 37.0  # kg, whole robot (35 kg body + 2 x 1 kg wheels)
BASE_OFFSET = 0.11  # m, base centre ahead of the drive-axle midpoint
WHEEL_RADIUS = 0.04  # m
WHEEL_X = -0.11  # m, drive wheels relative to the base centre
WHEEL_Y = 0.133  # m, +-: left wheel at +y, right wheel at -y
WHEEL_TRACK = 2.0 * WHEEL_Y  # m, distance between the drive wheels
WHEEL_SPEED_LIMIT = 20.8  # rad/s
WHEEL_TORQUE_LIMIT = 11.07  # N m
MAX_SPEED = 0.222  # m/s, the robot's top speed (0.8 km/h)
SPEED_COMMAND_BAND = 0.05  # m/s, how far the speed target may lead the measured speed
AXLE_HEIGHT = 0.04  # m, root-body origin height (= wheel radius)
BASE_COLLISION_HEIGHT = 0.30  # m, centre of the base's collision sphere above the floor
# rad (45 deg): a base tilted further from upright is knocked over. Pushed, it rocks on its
# wheels and casters by a few degrees; past 45 deg its centre of mass is far outside its
# footprint and it does not right itself
TIP_ANGLE = 0.7853981633974483

# --- human -------------------------------------------------------------------------------------
HUMAN_RADIUS = 0.25  # m, default radius of the human's capsule

# --- defaults of the scene -----------------------------------------------------------------------
DEFAULT_CORRIDOR = (-1.0, 6.0, -1.5, 1.5)  # (xmin, xmax, ymin, ymax) of the wall planes, m
DEFAULT_TIMESTEP = 0.01  # s, physics step
DEFAULT_SUBSTEPS = 1  # physics steps per control step (control period 0.01 s)

# --- agents of one scene ----------------------------------------------------------------------
MAX_ROBOTS = 4  # HSR bases in one scene (M)
MAX_HUMANS = 16  # mocap humans in one scene (H)
ROBOT_NQ = 9  # qpos of one robot: freejoint (7) + two wheels
ROBOT_NV = 8  # qvel of one robot: freejoint (6) + two wheels
ROBOT_NU = 2  # actuators of one robot: the two wheel servos

# --- MJCF names --------------------------------------------------------------------------------
# robot 0 and human 0 carry these names; robot i >= 1 the same with the prefix robot_prefix(i),
# human j >= 1 the names of human_body(j), human_geom(j), human_head(j)
ROOT_BODY = "hsr_base"
ROOT_JOINT = "hsr_root"
WHEEL_JOINTS = ("wheel_l", "wheel_r")
WHEEL_ACTUATORS = ("wheel_l_vel", "wheel_r_vel")
BASE_GEOM = "base_collision"
WHEEL_GEOMS = ("wheel_l_geom", "wheel_r_geom")
CASTER_GEOMS = ("caster_front", "caster_rear")
HUMAN_BODY = "human"
HUMAN_GEOM = "human_geom"
HUMAN_HEAD = "human_head"
FLOOR_GEOM = "floor"
WALL_GEOMS = ("wall_xmin", "wall_xmax", "wall_ymin", "wall_ymax")
FLOOR_PAIRS = ("floor_wheel_l", "floor_wheel_r", "floor_caster_front", "floor_caster_rear")
BASE_HUMAN_PAIR = "base_human"
BASE_WALL_PAIRS = ("base_wall_xmin", "base_wall_xmax", "base_wall_ymin", "base_wall_ymax")
BASE_HUMAN_SENSOR = "base_human_distance"


def robot_prefix(i: int) -> str:
    """Prefix of robot ``i``'s MJCF names: ``""`` for robot 0, ``"r{i}_"`` after it."""
    return "" if int(i) == 0 else f"r{int(i)}_"


def robot_name(i: int, name: str) -> str:
    """Robot ``i``'s element ``name`` (a body, joint, actuator, geom or its own pair)."""
    return robot_prefix(i) + name


def human_body(j: int) -> str:
    """Mocap body of human ``j``: ``"human"``, then ``"human_{j}"``."""
    return HUMAN_BODY if int(j) == 0 else f"{HUMAN_BODY}_{int(j)}"


def human_geom(j: int) -> str:
    """Collision capsule of human ``j``: ``"human_geom"``, then ``"human_{j}_geom"``."""
    return HUMAN_GEOM if int(j) == 0 else f"{human_body(j)}_geom"


def human_head(j: int) -> str:
    """Drawn head of human ``j``: ``"human_head"``, then ``"human_{j}_head"``."""
    return HUMAN_HEAD if int(j) == 0 else f"{human_body(j)}_head"


def base_human_pair(i: int, j: int) -> str:
    """Contact pair of robot ``i``'s base and human ``j``: ``"base_human"`` for (0, 0)."""
    return robot_name(i, BASE_HUMAN_PAIR) + ("" if int(j) == 0 else f"_{int(j)}")


def base_human_sensor(i: int, j: int) -> str:
    """GEOMDIST sensor of robot ``i``'s base and human ``j``: ``"base_human_distance"`` for
    (0, 0)."""
    return robot_name(i, BASE_HUMAN_SENSOR) + ("" if int(j) == 0 else f"_{int(j)}")


def base_base_pair(i: int, k: int) -> str:
    """Contact pair of the bases of robots ``i < k``: ``"base_base_{i}_{k}"``."""
    i, k = sorted((int(i), int(k)))
    return f"base_base_{i}_{k}"


def base_base_sensor(i: int, k: int) -> str:
    """GEOMDIST sensor of the bases of robots ``i < k``: ``"base_base_distance_{i}_{k}"``."""
    i, k = sorted((int(i), int(k)))
    return f"base_base_distance_{i}_{k}"


# --- paths -------------------------------------------------------------------------------------
HSR_ASSETS = ASSETS / "hsr"
SCENE_XML = HSR_SCENE
BASE_XML = HSR_ASSETS / "hsr_base.xml"
HUMAN_XML = HSR_ASSETS / "human.xml"
