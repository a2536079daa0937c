"""HSR physics: the scene builder, the unicycle abstraction and the one plant interface.

``build_model(...)`` compiles the shipped ``hsr/scene.xml`` (package data) with a scenario's
corridor, human radius and timestep (``mujoco.MjSpec`` edits) into an :class:`HSRModel`.
:func:`cbfkit_mj.hsr.plants.make_plant` (one of :data:`PLANTS`: ``"mujoco"``, ``"mjx"``,
``"unicycle"``) returns a :class:`Plant` whose functions all work on a whole batch of ``B``
robots:

- ``reset(robot0 (B, 4), human0 (B, 2)) -> state``
- ``actuate(v_cmd (B,), omega (B,)) -> command (B, 2)``: what the plant is driven with, for the
  base's speed target [m/s] and yaw-rate target [rad/s] (pure JAX: wheel-speed targets [rad/s]
  for the two physics engines, ``[v_cmd, omega]`` for the unicycle);
- ``step(state, command (B, 2), human_xy (B, 2) [m]) -> state``: one control step (for the
  engines, ``model.n_substeps`` physics steps). The command and the mocap human's position are
  held over the step (zero-order hold: the human is at ``human_xy`` for every physics step of
  it; pass the human's position at the end of the control step).
- ``observe(state) -> (robot (B, 4), contact (B,) bool)``
- ``human(state) -> (B, 2)``: the human's position.

``plant.trial`` holds the same functions for one trial (no batch axis) where the plant is pure
JAX (``"mjx"``, ``"unicycle"``; ``None`` for MuJoCo C): the closed loop fuses them with the
controller in one ``lax.scan``, and the falsifier differentiates through them.

``robot = [x, y, v, theta]`` [m, m, m/s, rad] is the drive-axle midpoint (a true unicycle point):
``v`` is its forward speed, ``theta`` the heading; the base centre is
``p + BASE_OFFSET * (cos theta, sin theta)``.

``contact`` (base-human) depends on ``model.human_contact``:

- ``"pair"`` (default): the base sphere and the human capsule form a physical contact pair (the
  human pushes the robot); ``contact`` is True when the engine found them touching (signed
  distance < 0) in the collision pass of the step's last physics step, i.e. at the state one
  physics step before the end, with the human at ``human_xy`` (at ``reset``, before the engine
  has run, the centre-distance test below).
- ``"distance"``: no base-human pair (one contact slot fewer; the human passes through the robot);
  ``contact`` is the centre-distance test ``|c - h| < BASE_RADIUS + human_radius`` at the end of
  the step. For the vertical capsule and the base sphere both tests measure the same distance.

The unicycle plant has no contact physics: its ``contact`` is always False (the metrics count
its collisions by the centre-distance test).

The MJX and unicycle plants are pure JAX (``jit``/``vmap``/``lax.scan``-able, float32); the
MuJoCo plant's state is NumPy (float64), stepped on ``mujoco.batch.Batch`` threads. Every plant
is functional: ``step`` returns a new state and leaves the old one valid.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from cbfkit_mj import _validate
from cbfkit_mj.hsr import constants as C
from cbfkit_mj.hsr.geometry import base_centre

Array = Any  # jax.Array or np.ndarray

#: the plants of the closed loop (``--backend``)
PLANTS = ("mujoco", "mjx", "unicycle")
#: the plants that are pure JAX (fused with the controller in one compiled scan)
FUSED_PLANTS = ("unicycle", "mjx")
#: the plants with contact physics (an :class:`HSRModel`)
ENGINES = ("mujoco", "mjx")
HUMAN_CONTACT_MODES = ("pair", "distance")
DISTANCE_SENSOR = "base_human_distance"


@dataclass(frozen=True, eq=False)
class HSRModel:
    """A compiled HSR scene and the figures the backends need (static configuration, not a pytree).

    ``mj_model`` is the MuJoCo model (the C backend's; it also carries the base-human distance
    sensor in ``"pair"`` mode), ``mjx_source`` the same scene without sensors, for
    ``mjx.put_model``.
    ``rest_z`` [m] and ``rest_quat`` (4,) are the root body's height and tilt when settled on the
    floor (used by ``reset``). ``corridor = (xmin, xmax, ymin, ymax)`` [m] is where the walls are.
    """

    mj_model: mujoco.MjModel
    mjx_source: mujoco.MjModel
    corridor: tuple[float, float, float, float]
    human_radius: float
    timestep: float
    n_substeps: int
    human_contact: str
    walls: bool
    rest_z: float
    rest_quat: tuple[float, float, float, float]
    xml: str

    @property
    def control_dt(self) -> float:
        """Duration of one control step [s] (``n_substeps * timestep``)."""
        return self.n_substeps * self.timestep


def build_model(
    corridor: tuple[float, float, float, float] | None = None,
    human_radius: float = C.HUMAN_RADIUS,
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
        human_radius: radius of the human's capsule [m].
        timestep: physics step [s] (Euler).
        n_substeps: physics steps per control step.
        human_contact: ``"pair"`` (physical base-human contact pair, detected by the engine) or
            ``"distance"`` (no pair; centre-distance test). See the module docstring.
        walls: keep the four base-wall contact pairs (False drops them: the walls are then only
            drawn, and a CBF alone keeps the robot in the corridor).
        solver_iterations: Newton iterations (default: the scene's, 8).
        scene: the scene MJCF.

    Returns:
        The :class:`HSRModel`.
    """
    corridor = _check_corridor(corridor if corridor is not None else C.DEFAULT_CORRIDOR)
    human_radius = _validate.positive("human_radius", human_radius)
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
    spec.geom(C.HUMAN_GEOM).size[0] = human_radius
    if not walls:
        for name in C.BASE_WALL_PAIRS:
            spec.delete(spec.pair(name))
    if human_contact == "distance":
        spec.delete(spec.pair(C.BASE_HUMAN_PAIR))
    mjx_source = spec.compile()
    xml = spec.to_xml()
    if human_contact == "pair":
        spec.add_sensor(
            name=DISTANCE_SENSOR,
            type=mujoco.mjtSensor.mjSENS_GEOMDIST,
            objtype=mujoco.mjtObj.mjOBJ_GEOM,
            objname=C.BASE_GEOM,
            reftype=mujoco.mjtObj.mjOBJ_GEOM,
            refname=C.HUMAN_GEOM,
            cutoff=1e3,
        )
    mj_model = spec.compile()
    rest_z, rest_quat = _settle(mj_model)
    return HSRModel(
        mj_model=mj_model,
        mjx_source=mjx_source,
        corridor=corridor,
        human_radius=human_radius,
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


def _settle(m: mujoco.MjModel, seconds: float = 1.0) -> tuple[float, tuple[float, ...]]:
    """Height and tilt of the root body resting on the floor with its wheels held still."""
    d = mujoco.MjData(m)
    d.mocap_pos[:, :2] = 1e3  # the human far away
    for _ in range(max(1, int(round(seconds / m.opt.timestep)))):
        mujoco.mj_step(m, d)
    quat = np.asarray(d.qpos[3:7], dtype=float)
    # keep only the tilt: remove the (tiny) yaw the settling may have produced
    yaw = _yaw_np(quat)
    quat = _quat_mul_np(np.array([np.cos(-yaw / 2), 0.0, 0.0, np.sin(-yaw / 2)]), quat)
    quat /= np.linalg.norm(quat)
    return float(d.qpos[2]), tuple(float(q) for q in quat)


# ---------------------------------------------------------------------------------------------
# unicycle abstraction (pure functions, jnp; they also accept NumPy arrays)
# ---------------------------------------------------------------------------------------------


def unicycle_to_wheels(v_cmd: Array, omega_cmd: Array) -> jnp.ndarray:
    """Wheel-speed targets for a unicycle command, within the wheel speed limit.

    ``v_cmd: (...)`` forward speed of the axle midpoint [m/s], ``omega_cmd: (...)`` yaw rate
    [rad/s] -> ``(..., 2)`` ``[left, right]`` wheel speeds [rad/s]:
    ``w_l = (v - omega * W / 2) / r``, ``w_r = (v + omega * W / 2) / r`` (``W`` the track,
    ``r`` the wheel radius). Where a wheel would exceed ``WHEEL_SPEED_LIMIT`` both are scaled by
    the same factor, which keeps the path's curvature ``omega / v`` (the turn is slowed, not
    changed). The robot's top speed ``MAX_SPEED`` is the controller's limit, not applied here.
    """
    v = jnp.asarray(v_cmd)
    w = jnp.asarray(omega_cmd)
    half = 0.5 * C.WHEEL_TRACK
    wheels = jnp.stack([(v - w * half) / C.WHEEL_RADIUS, (v + w * half) / C.WHEEL_RADIUS], axis=-1)
    peak = jnp.max(jnp.abs(wheels), axis=-1, keepdims=True)
    scale = jnp.minimum(1.0, C.WHEEL_SPEED_LIMIT / jnp.maximum(peak, 1e-12))
    return wheels * scale


def wheels_to_unicycle(wheels: Array) -> tuple[jnp.ndarray, jnp.ndarray]:
    """Inverse of :func:`unicycle_to_wheels` (without the limit): ``(..., 2)`` [rad/s] ->
    ``(v (...) [m/s], omega (...) [rad/s])`` of ideal rolling."""
    wheels = jnp.asarray(wheels)
    wl, wr = wheels[..., 0], wheels[..., 1]
    return 0.5 * C.WHEEL_RADIUS * (wl + wr), C.WHEEL_RADIUS * (wr - wl) / C.WHEEL_TRACK


def centre_distance(robot: Array, human_xy: Array) -> jnp.ndarray:
    """Distance ``(...)`` [m] between the base centre of ``robot (..., 4)`` and
    ``human_xy (..., 2)``."""
    return jnp.linalg.norm(base_centre(robot) - jnp.asarray(human_xy), axis=-1)


# --- state <-> qpos/qvel, written once for NumPy and jnp (``xp`` the array namespace) ----------


def _yaw(xp: Any, quat: Array) -> Array:
    w, x, y, z = quat[..., 0], quat[..., 1], quat[..., 2], quat[..., 3]
    return xp.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def _yaw_np(quat: np.ndarray) -> float:
    return float(_yaw(np, np.asarray(quat)))


def _quat_mul(xp: Any, a: Array, b: Array) -> Array:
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


def _quat_mul_np(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.asarray(_quat_mul(np, a, b))


def robot_from_qpos_qvel(xp: Any, qpos: Array, qvel: Array) -> Array:
    """``[x, y, v, theta]`` ``(..., 4)`` of the axle midpoint from ``qpos (..., nq)`` and
    ``qvel (..., nv)`` (freejoint first: world-frame linear velocity of the root origin)."""
    th = _yaw(xp, qpos[..., 3:7])
    v = qvel[..., 0] * xp.cos(th) + qvel[..., 1] * xp.sin(th)
    return xp.stack([qpos[..., 0], qpos[..., 1], v, th], axis=-1)


def initial_qpos_qvel(
    xp: Any, model: HSRModel, robot0: Array, nq: int, nv: int
) -> tuple[Array, Array]:
    """``qpos (..., nq)``, ``qvel (..., nv)`` placing the robot at ``robot0 (..., 4)``, resting on
    the floor, its base and wheels moving forward at ``v`` (wheels at ``v / r``), yaw rate 0."""
    x, y, v, th = robot0[..., 0], robot0[..., 1], robot0[..., 2], robot0[..., 3]
    zeros = xp.zeros_like(x)
    q_yaw = xp.stack([xp.cos(th / 2), zeros, zeros, xp.sin(th / 2)], axis=-1)
    quat = _quat_mul(xp, q_yaw, xp.asarray(model.rest_quat, dtype=q_yaw.dtype))
    wheel = v / C.WHEEL_RADIUS
    qpos = [x, y, zeros + model.rest_z, quat[..., 0], quat[..., 1], quat[..., 2], quat[..., 3]]
    qpos += [zeros] * (nq - 7)
    qvel = [v * xp.cos(th), v * xp.sin(th)] + [zeros] * 4 + [wheel, wheel] + [zeros] * (nv - 8)
    return xp.stack(qpos, axis=-1), xp.stack(qvel, axis=-1)


def check_shapes(**arrays: Any) -> int:
    """Check batched inputs by shape only (works on tracers): ``robot0``/``robot`` ``(B, 4)``,
    any other name ``(B, 2)``, all with the same ``B``; returns ``B``."""
    size = None
    for name, value in arrays.items():
        shape = tuple(np.shape(value))
        width = 4 if name.startswith("robot") else 2
        if len(shape) != 2 or shape[1] != width or (size is not None and shape[0] != size):
            want = f"({'B' if size is None else size}, {width})"
            raise ValueError(f"{name} must have shape {want}, got shape {shape}")
        size = shape[0]
    return int(size or 0)


def check_batch(robot0: Any, human0: Any) -> tuple[np.ndarray, np.ndarray]:
    """Validate ``robot0 (B, 4)`` and ``human0 (B, 2)`` (host arrays, outside traced code)."""
    r = _validate.as_array("robot0", robot0, shape=(None, 4))
    h = _validate.as_array("human0", human0, shape=(r.shape[0], 2))
    return r, h


# ---------------------------------------------------------------------------------------------
# backends
# ---------------------------------------------------------------------------------------------


class TrialPlant(NamedTuple):
    """The functions of one trial of a pure-JAX plant (no batch axis): ``reset(robot0 (4,),
    human0 (2,))``, ``step(state, command (2,), human_xy (2,))``, ``observe(state) -> (robot
    (4,), contact ())``, ``human(state) -> (2,)``; the batched :class:`Plant` is their
    ``jit(vmap(...))``."""

    reset: Callable[[Array, Array], Any]
    step: Callable[[Any, Array, Array], Any]
    observe: Callable[[Any], tuple[Array, Array]]
    human: Callable[[Any], Array]


class Plant(NamedTuple):
    """One plant interface over :data:`PLANTS` (see module docstring): ``name``, ``dt`` the
    control step [s], ``model`` the :class:`HSRModel` (``None`` for the unicycle), the batched
    ``reset`` / ``actuate`` / ``step`` / ``observe`` / ``human``, and ``trial`` (a
    :class:`TrialPlant` for the pure-JAX plants, ``None`` for MuJoCo C)."""

    name: str
    dt: float
    model: HSRModel | None
    reset: Callable[[Array, Array], Any]
    actuate: Callable[[Array, Array], Array]
    step: Callable[[Any, Array, Array], Any]
    observe: Callable[[Any], tuple[Array, Array]]
    human: Callable[[Any], Array]
    trial: TrialPlant | None

    @property
    def fused(self) -> bool:
        """Pure JAX: the loop fuses this plant with the controller in one compiled scan."""
        return self.trial is not None


def fused_plant(
    name: str,
    dt: float,
    model: HSRModel | None,
    trial: TrialPlant,
    actuate: Callable[[Array, Array], Array],
) -> Plant:
    """The :class:`Plant` of a pure-JAX plant: its batched functions are ``jit(vmap(...))`` of
    the per-trial ``trial`` (each new batch size compiles once; inside a caller's ``jit`` they
    are inlined), with the batched inputs checked by shape (:func:`check_shapes`)."""
    batched_reset = jax.jit(jax.vmap(trial.reset))
    batched_step = jax.jit(jax.vmap(trial.step))

    def reset(robot0: Array, human0: Array) -> Any:
        check_shapes(robot0=robot0, human0=human0)
        return batched_reset(robot0, human0)

    def step(state: Any, command: Array, human_xy: Array) -> Any:
        check_shapes(command=command, human_xy=human_xy)
        return batched_step(state, command, human_xy)

    return Plant(
        name=name,
        dt=float(dt),
        model=model,
        reset=reset,
        actuate=actuate,
        step=step,
        observe=jax.jit(jax.vmap(trial.observe)),
        human=jax.jit(jax.vmap(trial.human)),
        trial=trial,
    )
