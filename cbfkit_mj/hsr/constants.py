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

# --- human -------------------------------------------------------------------------------------
HUMAN_RADIUS = 0.25  # m, default radius of the human's capsule

# --- defaults of the scene -----------------------------------------------------------------------
DEFAULT_CORRIDOR = (-1.0, 6.0, -1.5, 1.5)  # (xmin, xmax, ymin, ymax) of the wall planes, m
DEFAULT_TIMESTEP = 0.01  # s, physics step
DEFAULT_SUBSTEPS = 1  # physics steps per control step (control period 0.01 s)

# --- MJCF names --------------------------------------------------------------------------------
ROOT_BODY = "hsr_base"
ROOT_JOINT = "hsr_root"
WHEEL_JOINTS = ("wheel_l", "wheel_r")
WHEEL_ACTUATORS = ("wheel_l_vel", "wheel_r_vel")
BASE_GEOM = "base_collision"
WHEEL_GEOMS = ("wheel_l_geom", "wheel_r_geom")
CASTER_GEOMS = ("caster_front", "caster_rear")
HUMAN_BODY = "human"
HUMAN_GEOM = "human_geom"
FLOOR_GEOM = "floor"
WALL_GEOMS = ("wall_xmin", "wall_xmax", "wall_ymin", "wall_ymax")
BASE_HUMAN_PAIR = "base_human"
BASE_WALL_PAIRS = ("base_wall_xmin", "base_wall_xmax", "base_wall_ymin", "base_wall_ymax")

# --- paths -------------------------------------------------------------------------------------
HSR_ASSETS = ASSETS / "hsr"
SCENE_XML = HSR_SCENE
BASE_XML = HSR_ASSETS / "hsr_base.xml"
HUMAN_XML = HSR_ASSETS / "human.xml"
