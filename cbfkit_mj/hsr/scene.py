"""The HSR lab's MJCF scene: ``M`` bases and ``H`` mocap humans in a walled corridor.

:func:`build_model` compiles the shipped ``hsr/scene.xml`` (package data: floor, four walls,
robot 0 and human 0) with a scenario's corridor, humans' radii, number of robots and timestep
(``mujoco.MjSpec`` edits) into an :class:`HSRModel`.

Robot 0 and human 0 keep the scene's names; robot ``i >= 1`` is a copy of robot 0 whose every
name carries the prefix ``constants.robot_prefix(i)`` (``"r{i}_"``), human ``j >= 1`` a copy of
human 0 named ``constants.human_body(j)`` (``"human_{j}"``, geom ``"human_{j}_geom"``). The
layout the plants rely on (checked here): robot ``i`` owns ``qpos[9 i : 9 i + 9]`` (freejoint,
then the left and right wheels), ``qvel[8 i : 8 i + 8]`` and ``ctrl[2 i : 2 i + 2]`` (left,
right wheel servo); human ``j`` is mocap body ``j``.

Collisions come only from explicit ``<pair>`` elements (MJX computes every pair's contact slot
at every step), per robot ``i``: floor-wheel x2, floor-caster x2, base-wall x4 (unless
``walls=False``), base-human ``j`` for every human (``human_contact="pair"``), and base ``i`` -
base ``k`` for every ``i < k``. The MuJoCo C model adds a GEOMDIST sensor per base-human pair
(``"pair"`` mode) and per base-base pair, read as the contact flags.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from cbfkit_mj import _validate
from cbfkit_mj.hsr import constants as C

HUMAN_CONTACT_MODES = ("pair", "distance")
#: [m] how far above one another the robots hang while robot 0 settles on the floor
_SETTLE_STACK = 10.0


@dataclass(frozen=True, eq=False)
class HSRModel:
    """A compiled HSR scene and the figures the backends need (static configuration, not a pytree).

    ``mj_model`` is the MuJoCo model (the C backend's; it also carries the GEOMDIST contact
    sensors), ``mjx_source`` the same scene without sensors, for ``mjx.put_model``.
    ``human_radii (H,)`` [m] are the humans' capsule radii, ``n_robots`` is ``M``.
    ``rest_z`` [m] and ``rest_quat`` (4,) are a root body's height and tilt when settled on the
    floor (used by ``reset``). ``corridor = (xmin, xmax, ymin, ymax)`` [m] is where the walls are.
    """

    mj_model: mujoco.MjModel
    mjx_source: mujoco.MjModel
    corridor: tuple[float, float, float, float]
    human_radii: tuple[float, ...]
    n_robots: int
    timestep: float
    n_substeps: int
    human_contact: str
    walls: bool
    rest_z: float
    rest_quat: tuple[float, float, float, float]
    xml: str

    @property
    def n_humans(self) -> int:
        """``H``, the mocap humans of the scene."""
        return len(self.human_radii)

    @property
    def control_dt(self) -> float:
        """Duration of one control step [s] (``n_substeps * timestep``)."""
        return self.n_substeps * self.timestep


def build_model(
    corridor: tuple[float, float, float, float] | None = None,
    human_radii: tuple[float, ...] = (C.HUMAN_RADIUS,),
    n_robots: int = 1,
    timestep: float = C.DEFAULT_TIMESTEP,
    n_substeps: int = C.DEFAULT_SUBSTEPS,
    human_contact: str = "pair",
    walls: bool = True,
    solver_iterations: int | None = None,
    scene: str | Path = C.SCENE_XML,
) -> HSRModel:
    """Compile the HSR scene for one scenario.

    Args:
        corridor: ``(xmin, xmax, ymin, ymax)`` [m] of the four wall planes (default
            ``constants.DEFAULT_CORRIDOR``).
        human_radii: radius [m] of each human's capsule, ``H = len(human_radii)`` humans
            (1 to ``constants.MAX_HUMANS``).
        n_robots: ``M``, the HSR bases (1 to ``constants.MAX_ROBOTS``).
        timestep: physics step [s] (Euler).
        n_substeps: physics steps per control step.
        human_contact: ``"pair"`` (physical base-human contact pairs, detected by the engine) or
            ``"distance"`` (no base-human pairs; centre-distance test). See
            :mod:`cbfkit_mj.hsr.physics`.
        walls: keep the four base-wall contact pairs of every robot (False drops them: the walls
            are then only drawn, and a CBF alone keeps the robots in the corridor).
        solver_iterations: Newton iterations (default: the scene's, 8).
        scene: the scene MJCF (with robot 0 and human 0).

    Returns:
        The :class:`HSRModel`.
    """
    corridor = _check_corridor(corridor if corridor is not None else C.DEFAULT_CORRIDOR)
    radii = _check_radii(human_radii)
    n_robots = _validate.positive_int("n_robots", n_robots)
    if n_robots > C.MAX_ROBOTS:
        raise ValueError(f"n_robots must be at most {C.MAX_ROBOTS}, got {n_robots!r}")
    timestep = _validate.positive("timestep", timestep)
    n_substeps = _validate.positive_int("n_substeps", n_substeps)
    human_contact = _validate.one_of("human_contact", human_contact, HUMAN_CONTACT_MODES)
    if not isinstance(walls, bool):
        raise ValueError(f"walls must be a bool, got {walls!r}")
    if solver_iterations is not None:
        solver_iterations = _validate.positive_int("solver_iterations", solver_iterations)
    if not Path(scene).is_file():
        raise ValueError(f"scene must be an existing MJCF file, got {str(scene)!r}")

    spec = mujoco.MjSpec.from_file(str(scene))
    spec.option.timestep = timestep
    if solver_iterations is not None:
        spec.option.iterations = solver_iterations
    _place_walls(spec, corridor)
    _add_agents(spec, n_robots, len(radii))
    for j, radius in enumerate(radii):
        spec.geom(C.human_geom(j)).size[0] = radius
    if not walls:
        for i in range(n_robots):
            for name in C.BASE_WALL_PAIRS:
                spec.delete(spec.pair(C.robot_name(i, name)))
    if human_contact == "distance":
        for i in range(n_robots):
            for j in range(len(radii)):
                spec.delete(spec.pair(C.base_human_pair(i, j)))
    mjx_source = spec.compile()
    xml = spec.to_xml()
    base = [C.robot_name(i, C.BASE_GEOM) for i in range(n_robots)]
    if human_contact == "pair":
        for i in range(n_robots):
            for j in range(len(radii)):
                _add_distance_sensor(spec, C.base_human_sensor(i, j), base[i], C.human_geom(j))
    for i in range(n_robots):
        for k in range(i + 1, n_robots):
            _add_distance_sensor(spec, C.base_base_sensor(i, k), base[i], base[k])
    mj_model = spec.compile()
    _check_layout(mj_model, n_robots, len(radii))
    rest_z, rest_quat = _settle(mj_model, n_robots)
    return HSRModel(
        mj_model=mj_model,
        mjx_source=mjx_source,
        corridor=corridor,
        human_radii=radii,
        n_robots=n_robots,
        timestep=timestep,
        n_substeps=n_substeps,
        human_contact=human_contact,
        walls=walls,
        rest_z=rest_z,
        rest_quat=rest_quat,
        xml=xml,
    )


def _check_corridor(corridor: Any) -> tuple[float, float, float, float]:
    arr = _validate.as_array("corridor", corridor, shape=(4,))
    xmin, xmax, ymin, ymax = (float(v) for v in arr)
    if not (xmin < xmax and ymin < ymax):
        raise ValueError(
            f"corridor must be (xmin, xmax, ymin, ymax) with xmin < xmax and ymin < ymax, "
            f"got {tuple(arr.tolist())}"
        )
    return xmin, xmax, ymin, ymax


def _check_radii(radii: Any) -> tuple[float, ...]:
    if isinstance(radii, str) or not isinstance(radii, tuple | list | np.ndarray):
        raise ValueError(
            f"human_radii must be a tuple of 1 to {C.MAX_HUMANS} radii [m], got {radii!r}"
        )
    if not 1 <= len(radii) <= C.MAX_HUMANS:
        raise ValueError(
            f"human_radii must hold 1 to {C.MAX_HUMANS} radii [m], got {len(radii)}: {radii!r}"
        )
    return tuple(_validate.positive(f"human_radii[{j}]", r) for j, r in enumerate(radii))


def _place_walls(spec: mujoco.MjSpec, corridor: tuple[float, float, float, float]) -> None:
    xmin, xmax, ymin, ymax = corridor
    cx, cy = 0.5 * (xmin + xmax), 0.5 * (ymin + ymax)
    hx, hy = 0.5 * (xmax - xmin), 0.5 * (ymax - ymin)
    height = 0.5
    placements = {
        # name: (position, half-extents of the drawn rectangle in the plane's own x, y)
        "wall_xmin": ((xmin, cy, height), (height, hy)),
        "wall_xmax": ((xmax, cy, height), (height, hy)),
        "wall_ymin": ((cx, ymin, height), (hx, height)),
        "wall_ymax": ((cx, ymax, height), (hx, height)),
    }
    for name, (pos, half) in placements.items():
        geom = spec.geom(name)
        geom.pos = np.asarray(pos, dtype=float)
        geom.size = np.asarray([half[0], half[1], 0.1])


def _add_agents(spec: mujoco.MjSpec, n_robots: int, n_humans: int) -> None:
    """Copy robot 0 and human 0 into robots ``1 .. M-1`` and humans ``1 .. H-1``, and add every
    robot's contact pairs (modelled on robot 0's pairs of the scene)."""
    source = spec.copy()
    for pair in list(source.pairs):  # copies of bodies bring no pairs: they are added below
        source.delete(pair)
    for i in range(1, n_robots):
        spec.worldbody.add_frame().attach_body(source.copy().body(C.ROOT_BODY), C.robot_prefix(i))
    for j in range(1, n_humans):
        prefix = f"{C.human_body(j)}_"
        spec.worldbody.add_frame().attach_body(source.copy().body(C.HUMAN_BODY), prefix)
        spec.body(prefix + C.HUMAN_BODY).name = C.human_body(j)
        spec.geom(prefix + C.HUMAN_GEOM).name = C.human_geom(j)
        spec.geom(prefix + C.HUMAN_HEAD).name = C.human_head(j)
    human_proto = spec.pair(C.BASE_HUMAN_PAIR)
    for j in range(1, n_humans):
        _copy_pair(spec, human_proto, C.base_human_pair(0, j), C.BASE_GEOM, C.human_geom(j))
    robot_geoms = {C.BASE_GEOM, *C.WHEEL_GEOMS, *C.CASTER_GEOMS}
    protos = [spec.pair(name) for name in (*C.FLOOR_PAIRS, *C.BASE_WALL_PAIRS)]
    for i in range(1, n_robots):
        for proto in protos:
            g1, g2 = (
                C.robot_name(i, g) if g in robot_geoms else g
                for g in (proto.geomname1, proto.geomname2)
            )
            _copy_pair(spec, proto, C.robot_name(i, proto.name), g1, g2)
        for j in range(n_humans):
            base = C.robot_name(i, C.BASE_GEOM)
            _copy_pair(spec, human_proto, C.base_human_pair(i, j), base, C.human_geom(j))
    for i in range(n_robots):
        for k in range(i + 1, n_robots):
            spec.add_pair(
                name=C.base_base_pair(i, k),
                geomname1=C.robot_name(i, C.BASE_GEOM),
                geomname2=C.robot_name(k, C.BASE_GEOM),
                condim=1,
            )


def _copy_pair(spec: mujoco.MjSpec, proto: Any, name: str, geom1: str, geom2: str) -> None:
    spec.add_pair(
        name=name,
        geomname1=geom1,
        geomname2=geom2,
        condim=proto.condim,
        friction=np.array(proto.friction),
        solref=np.array(proto.solref),
        solreffriction=np.array(proto.solreffriction),
        solimp=np.array(proto.solimp),
        margin=proto.margin,
        gap=proto.gap,
    )


def _add_distance_sensor(spec: mujoco.MjSpec, name: str, geom: str, ref: str) -> None:
    spec.add_sensor(
        name=name,
        type=mujoco.mjtSensor.mjSENS_GEOMDIST,
        objtype=mujoco.mjtObj.mjOBJ_GEOM,
        objname=geom,
        reftype=mujoco.mjtObj.mjOBJ_GEOM,
        refname=ref,
        cutoff=1e3,
    )


def _check_layout(m: mujoco.MjModel, n_robots: int, n_humans: int) -> None:
    """The per-agent blocks of ``qpos``, ``qvel``, ``ctrl`` and ``mocap_pos`` the plants use."""
    ok = (m.nq, m.nv, m.nu, m.nmocap) == (
        C.ROBOT_NQ * n_robots,
        C.ROBOT_NV * n_robots,
        C.ROBOT_NU * n_robots,
        n_humans,
    )
    for i in range(n_robots):
        root = m.joint(C.robot_name(i, C.ROOT_JOINT)).id
        ok &= m.jnt_qposadr[root] == C.ROBOT_NQ * i and m.jnt_dofadr[root] == C.ROBOT_NV * i
        for w, (joint, act) in enumerate(zip(C.WHEEL_JOINTS, C.WHEEL_ACTUATORS, strict=True)):
            jid = m.joint(C.robot_name(i, joint)).id
            ok &= m.jnt_qposadr[jid] == C.ROBOT_NQ * i + 7 + w
            ok &= m.actuator(C.robot_name(i, act)).id == C.ROBOT_NU * i + w
            ok &= m.actuator_trnid[C.ROBOT_NU * i + w, 0] == jid
    for j in range(n_humans):
        ok &= m.body_mocapid[m.body(C.human_body(j)).id] == j
    if not ok:
        raise RuntimeError("the compiled scene's per-robot qpos/qvel/ctrl or mocap layout changed")


def _settle(m: mujoco.MjModel, n_robots: int, seconds: float = 1.0) -> tuple[float, tuple]:
    """Height and tilt of robot 0's root body resting on the floor with its wheels held still
    (every human far away, the other robots hanging far above it, falling freely)."""
    d = mujoco.MjData(m)
    d.mocap_pos[:, :2] = 1e3
    for i in range(1, n_robots):
        d.qpos[C.ROBOT_NQ * i + 2] = _SETTLE_STACK * i
    for _ in range(max(1, int(round(seconds / m.opt.timestep)))):
        mujoco.mj_step(m, d)
    quat = np.asarray(d.qpos[3:7], dtype=float)
    # keep only the tilt: remove the (tiny) yaw the settling may have produced
    yaw = float(quat_yaw(np, quat))
    quat = np.asarray(quat_mul(np, np.array([np.cos(-yaw / 2), 0.0, 0.0, np.sin(-yaw / 2)]), quat))
    quat /= np.linalg.norm(quat)
    return float(d.qpos[2]), tuple(float(q) for q in quat)


# --- quaternions (w, x, y, z), written once for NumPy and jnp (``xp`` the array namespace) ------


def quat_yaw(xp: Any, quat: Any) -> Any:
    """Yaw [rad] ``(...)`` of unit quaternions ``quat (..., 4)``."""
    w, x, y, z = quat[..., 0], quat[..., 1], quat[..., 2], quat[..., 3]
    return xp.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def quat_mul(xp: Any, a: Any, b: Any) -> Any:
    """Hamilton product ``a b`` ``(..., 4)`` of quaternions ``a, b (..., 4)``."""
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return xp.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


__all__ = ["HUMAN_CONTACT_MODES", "HSRModel", "build_model", "quat_mul", "quat_yaw"]
