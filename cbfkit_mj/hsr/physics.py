"""HSR physics: the unicycle abstraction, the base's state in the engines and the one plant
interface.

A scene holds ``M >= 1`` HSR bases and ``H >= 1`` mocap humans (:func:`build_model`, from
:mod:`cbfkit_mj.hsr.scene`; a single-agent scene is ``M = H = 1``).
:func:`cbfkit_mj.hsr.plants.make_plant` (one of :data:`PLANTS`: ``"mujoco"``, ``"mjx"``,
``"unicycle"``) returns a :class:`Plant` whose functions all work on a whole batch of ``B``
trials, every array with the agent axes after the batch axis:

- ``reset(robot0 (B, M, 4), human0 (B, H, 2)) -> state``
- ``actuate(v_cmd (B, M), omega (B, M)) -> command (B, M, 2)``: what the plant is driven with,
  for each base's speed target [m/s] and yaw-rate target [rad/s] (pure JAX: wheel-speed targets
  ``[left, right]`` [rad/s] for the two physics engines, ``[v_cmd, omega]`` for the unicycle);
- ``step(state, command (B, M, 2), human_xy (B, H, 2) [m]) -> state``: one control step (for
  the engines, ``model.n_substeps`` physics steps). The commands and the mocap humans'
  positions are held over the step (zero-order hold: the humans are at ``human_xy`` for every
  physics step of it; pass their positions at the end of the control step).
- ``observe(state) -> (robot (B, M, 4), contact (B, M, H + M - 1) bool)``
- ``human(state) -> (B, H, 2)``: the humans' positions.
- ``tilt(state) -> (B, M)`` [rad]: each base's tilt from upright (the angle between the axis
  that is vertical when the base rests on its wheels and the world's z axis; 0 for the
  unicycle). A person walking into a standing base can tip it over: the metrics count a base
  tilted past ``TIP_ANGLE`` as knocked over.

``plant.trial`` holds the same functions for one trial (no batch axis: ``robot0 (M, 4)``,
``command (M, 2)``, ``contact (M, H + M - 1)``, ...) where the plant is pure JAX (``"mjx"``,
``"unicycle"``; ``None`` for MuJoCo C): the closed loop fuses them with the controller in one
``lax.scan``, and the falsifier differentiates through them.

``robot = [x, y, v, theta]`` [m, m, m/s, rad] is the drive-axle midpoint (a true unicycle point):
``v`` is its forward speed, ``theta`` the heading; the base centre is
``p + BASE_OFFSET * (cos theta, sin theta)``.

``contact[i]`` is robot ``i``'s row: columns ``0 .. H-1`` its contacts with humans ``0 .. H-1``,
then column ``H + c`` its contact with robot ``other_robots(M)[i, c]`` (the other robots in
increasing index). Base-human contact depends on ``model.human_contact``:

- ``"pair"`` (default): each base sphere and each human capsule form a physical contact pair
  (the human pushes the robot); the flag is True when the engine found them touching (signed
  distance < 0) in the collision pass of the step's last physics step, i.e. at the state one
  physics step before the end, with the humans at ``human_xy``.
- ``"distance"``: no base-human pairs (the humans pass through the robots); the flag is the
  centre-distance test ``|c_i - h_j| < BASE_RADIUS + human_radii[j]`` at the end of the step.
  For the vertical capsule and the base sphere both tests measure the same distance.

Base-base contact is always physical (a contact pair per two robots) and read as the pair's
signed distance < 0 as in ``"pair"`` mode. At ``reset``, before the engine has run, every flag
is the centre-distance test (``2 BASE_RADIUS`` between two robots).

The unicycle plant has no contact physics: its ``contact`` is always False (the metrics count
its collisions by the centre-distance test).

The MJX and unicycle plants are pure JAX (``jit``/``vmap``/``lax.scan``-able, float32); the
MuJoCo plant's state is NumPy (float64), stepped on ``mujoco.batch.Batch`` threads. Every plant
is functional: ``step`` returns a new state and leaves the old one valid.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from cbfkit_mj import _validate
from cbfkit_mj.hsr import constants as C
from cbfkit_mj.hsr.geometry import base_centre
from cbfkit_mj.hsr.obstacles import others as other_robots
from cbfkit_mj.hsr.scene import HUMAN_CONTACT_MODES, HSRModel, build_model, quat_mul, quat_yaw

Array = Any  # jax.Array or np.ndarray

#: the plants of the closed loop (``--backend``)
PLANTS = ("mujoco", "mjx", "unicycle")
#: the plants that are pure JAX (fused with the controller in one compiled scan)
FUSED_PLANTS = ("unicycle", "mjx")
#: the plants with contact physics (an :class:`HSRModel`)
ENGINES = ("mujoco", "mjx")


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


# --- state <-> qpos/qvel and the centre-distance tests, written once for NumPy and jnp ---------
# (``xp`` the array namespace)


def robot_from_qpos_qvel(xp: Any, qpos: Array, qvel: Array) -> Array:
    """``[x, y, v, theta]`` ``(..., M, 4)`` of every robot's axle midpoint from
    ``qpos (..., 9 M)`` and ``qvel (..., 8 M)`` (per robot: freejoint first, its world-frame
    linear velocity of the root origin, then the wheels)."""
    qpos = qpos.reshape(qpos.shape[:-1] + (-1, C.ROBOT_NQ))
    qvel = qvel.reshape(qvel.shape[:-1] + (-1, C.ROBOT_NV))
    th = quat_yaw(xp, qpos[..., 3:7])
    v = qvel[..., 0] * xp.cos(th) + qvel[..., 1] * xp.sin(th)
    return xp.stack([qpos[..., 0], qpos[..., 1], v, th], axis=-1)


def robot_tilt(xp: Any, rest_quat: Any, qpos: Array) -> Array:
    """Tilt [rad] ``(..., M)`` of every base from upright, from ``qpos (..., 9 M)``: the angle
    between the world z axis and the base axis that is vertical at rest (``rest_quat (4,)``, the
    settled base's orientation at yaw 0, :class:`HSRModel`). With ``q = q_yaw rest_quat`` at rest,
    ``q rest_quat^-1`` turns about z alone, so its z axis stays vertical: the tilt is
    ``arccos(1 - 2 (x^2 + y^2) / |q|^2)`` of that relative quaternion."""
    qpos = qpos.reshape(qpos.shape[:-1] + (-1, C.ROBOT_NQ))
    quat = qpos[..., 3:7]
    w, x, y, z = (xp.asarray(c, dtype=quat.dtype) for c in rest_quat)
    rel = quat_mul(xp, quat, xp.stack([w, -x, -y, -z]))
    norm2 = xp.sum(rel * rel, axis=-1)
    cos = 1.0 - 2.0 * (rel[..., 1] ** 2 + rel[..., 2] ** 2) / xp.maximum(norm2, 1e-30)
    return xp.arccos(xp.clip(cos, -1.0, 1.0))


def initial_qpos_qvel(xp: Any, model: HSRModel, robot0: Array) -> tuple[Array, Array]:
    """``qpos (..., 9 M)``, ``qvel (..., 8 M)`` placing the robots at ``robot0 (..., M, 4)``,
    resting on the floor, each base and its wheels moving forward at its ``v`` (wheels at
    ``v / r``), yaw rate 0."""
    x, y, v, th = robot0[..., 0], robot0[..., 1], robot0[..., 2], robot0[..., 3]
    zeros = xp.zeros_like(x)
    q_yaw = xp.stack([xp.cos(th / 2), zeros, zeros, xp.sin(th / 2)], axis=-1)
    quat = quat_mul(xp, q_yaw, xp.asarray(model.rest_quat, dtype=q_yaw.dtype))
    wheel = v / C.WHEEL_RADIUS
    qpos = [x, y, zeros + model.rest_z, quat[..., 0], quat[..., 1], quat[..., 2], quat[..., 3]]
    qpos += [zeros] * (C.ROBOT_NQ - 7)
    qvel = [v * xp.cos(th), v * xp.sin(th)] + [zeros] * 4 + [wheel, wheel]
    qvel += [zeros] * (C.ROBOT_NV - 8)
    lead = robot0.shape[:-2]
    return (
        xp.stack(qpos, axis=-1).reshape(lead + (-1,)),
        xp.stack(qvel, axis=-1).reshape(lead + (-1,)),
    )


def _centres(xp: Any, robot: Array) -> Array:
    th = robot[..., 3]
    return robot[..., :2] + C.BASE_OFFSET * xp.stack([xp.cos(th), xp.sin(th)], axis=-1)


def human_centre_contact(xp: Any, robot: Array, human: Array, radii: Array) -> Array:
    """``(..., M, H)`` bool: ``|c_i - h_j| < BASE_RADIUS + radii[j]`` for ``robot (..., M, 4)``,
    ``human (..., H, 2)`` [m] and ``radii (H,)`` [m]."""
    gap = _centres(xp, robot)[..., :, None, :] - human[..., None, :, :]
    touch = C.BASE_RADIUS + xp.asarray(radii, dtype=gap.dtype)
    return xp.sqrt(xp.sum(gap * gap, axis=-1)) < touch


def robot_centre_contact(xp: Any, robot: Array) -> Array:
    """``(..., M, M - 1)`` bool: base ``i`` within ``2 BASE_RADIUS`` of base
    ``other_robots(M)[i, c]`` (centre distance) for ``robot (..., M, 4)``."""
    centre = _centres(xp, robot)
    gap = centre[..., :, None, :] - centre[..., None, :, :]
    dist = xp.sqrt(xp.sum(gap * gap, axis=-1))  # (..., M, M)
    m = robot.shape[-2]
    rows = np.broadcast_to(np.arange(m)[:, None], (m, m - 1))
    return dist[..., rows, other_robots(m)] < 2.0 * C.BASE_RADIUS


def centre_contact(xp: Any, robot: Array, human: Array, radii: Array) -> Array:
    """``(..., M, H + M - 1)`` bool: every contact flag by the centre-distance test (the flags
    at ``reset``): :func:`human_centre_contact` then :func:`robot_centre_contact`."""
    return xp.concatenate(
        [human_centre_contact(xp, robot, human, radii), robot_centre_contact(xp, robot)], axis=-1
    )


# --- shape checks ------------------------------------------------------------------------------

#: the arrays the plants take: (agent axis, width, what the axes are)
_SHAPES = {
    "robot0": ("M", 4, "robots, [x, y, v, theta]"),
    "robot": ("M", 4, "robots, [x, y, v, theta]"),
    "command": ("M", 2, "robots, command"),
    "wheel_targets": ("M", 2, "robots, [left, right] wheel speed"),
    "human0": ("H", 2, "humans, [x, y]"),
    "human_xy": ("H", 2, "humans, [x, y]"),
}


def check_shapes(
    n_robots: int,
    n_humans: int,
    *,
    batched: bool = True,
    size: int | None = None,
    **arrays: Any,
) -> int:
    """Check plant inputs by shape only (works on tracers): ``robot0``/``robot``
    ``(B, M, 4)``, ``command``/``wheel_targets`` ``(B, M, 2)``, ``human0``/``human_xy``
    ``(B, H, 2)``, all with the same ``B`` (``size`` when given); without the ``B`` axis when
    not ``batched`` (one trial). Returns ``B`` (1 when not ``batched``). Raises ``ValueError``
    naming the argument, the shape it must have and the shape it has."""
    sizes = {"M": int(n_robots), "H": int(n_humans)}
    for name, value in arrays.items():
        agent, width, axes = _SHAPES[name]
        want = (sizes[agent], width)
        shape = tuple(np.shape(value))
        if batched:
            want = (shape[0] if shape and size is None else size,) + want
            axes = "trials, " + axes
        if shape != want:
            lead = ("B" if size is None else str(size)) + ", " if batched else ""
            text = f"({lead}{want[-2]}, {want[-1]})"
            raise ValueError(f"{name} must have shape {text} ({axes}), got shape {shape}")
        if batched:
            size = shape[0]
    return int(size or 0) if batched else 1


def check_batch(
    robot0: Any, human0: Any, n_robots: int, n_humans: int
) -> tuple[np.ndarray, np.ndarray]:
    """Validate ``robot0 (B, M, 4)`` and ``human0 (B, H, 2)`` (finite host arrays, outside
    traced code)."""
    r = _validate.as_array("robot0", robot0, shape=("B", int(n_robots), 4))
    h = _validate.as_array("human0", human0, shape=(r.shape[0], int(n_humans), 2))
    return r, h


# ---------------------------------------------------------------------------------------------
# backends
# ---------------------------------------------------------------------------------------------


class TrialPlant(NamedTuple):
    """The functions of one trial of a pure-JAX plant (no batch axis): ``reset(robot0 (M, 4),
    human0 (H, 2))``, ``step(state, command (M, 2), human_xy (H, 2))``, ``observe(state) ->
    (robot (M, 4), contact (M, H + M - 1))``, ``human(state) -> (H, 2)``, ``tilt(state) ->
    (M,)`` [rad]; the batched :class:`Plant` is their ``jit(vmap(...))``."""

    reset: Callable[[Array, Array], Any]
    step: Callable[[Any, Array, Array], Any]
    observe: Callable[[Any], tuple[Array, Array]]
    human: Callable[[Any], Array]
    tilt: Callable[[Any], Array]


class Plant(NamedTuple):
    """One plant interface over :data:`PLANTS` (see module docstring): ``name``, ``dt`` the
    control step [s], ``model`` the :class:`HSRModel` (``None`` for the unicycle), the batched
    ``reset`` / ``actuate`` / ``step`` / ``observe`` / ``human`` / ``tilt``, ``trial`` (a
    :class:`TrialPlant` for the pure-JAX plants, ``None`` for MuJoCo C), and the agents it
    simulates, ``n_robots`` (``M``) and ``n_humans`` (``H``)."""

    name: str
    dt: float
    model: HSRModel | None
    reset: Callable[[Array, Array], Any]
    actuate: Callable[[Array, Array], Array]
    step: Callable[[Any, Array, Array], Any]
    observe: Callable[[Any], tuple[Array, Array]]
    human: Callable[[Any], Array]
    tilt: Callable[[Any], Array]
    trial: TrialPlant | None
    n_robots: int
    n_humans: int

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
    n_robots: int,
    n_humans: int,
) -> Plant:
    """The :class:`Plant` of a pure-JAX plant of ``n_robots`` robots and ``n_humans`` humans:
    its batched functions are ``jit(vmap(...))`` of the per-trial ``trial`` (each new batch size
    compiles once; inside a caller's ``jit`` they are inlined), with the batched inputs checked
    by shape (:func:`check_shapes`)."""
    batched_reset = jax.jit(jax.vmap(trial.reset))
    batched_step = jax.jit(jax.vmap(trial.step))

    def reset(robot0: Array, human0: Array) -> Any:
        check_shapes(n_robots, n_humans, robot0=robot0, human0=human0)
        return batched_reset(robot0, human0)

    def step(state: Any, command: Array, human_xy: Array) -> Any:
        size = np.shape(jax.tree.leaves(state)[0])[0]
        check_shapes(n_robots, n_humans, size=size, command=command, human_xy=human_xy)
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
        tilt=jax.jit(jax.vmap(trial.tilt)),
        trial=trial,
        n_robots=int(n_robots),
        n_humans=int(n_humans),
    )


__all__ = [
    "ENGINES",
    "FUSED_PLANTS",
    "HUMAN_CONTACT_MODES",
    "PLANTS",
    "HSRModel",
    "Plant",
    "TrialPlant",
    "build_model",
    "centre_contact",
    "centre_distance",
    "check_batch",
    "check_shapes",
    "fused_plant",
    "human_centre_contact",
    "initial_qpos_qvel",
    "other_robots",
    "robot_centre_contact",
    "robot_from_qpos_qvel",
    "robot_tilt",
    "unicycle_to_wheels",
    "wheels_to_unicycle",
]
