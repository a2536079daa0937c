"""MuJoCo C plant of the HSR physics: NumPy state, batched on ``mujoco.batch.Batch`` threads.

The state is a :class:`MujocoState` of plain arrays (the ``mjSTATE_INTEGRATION`` rows of the
batch, so a step continues exactly where it left off, warm start included); ``step`` copies the
rows into a :class:`MujocoStepper` (a thread-pool ``Batch``, one per batch size, made on first
use) with the wheel targets and the human's position written in, runs the control step as one
``Batch.step(nstep=n_substeps)`` and copies the rows back out, so old states stay valid.
:class:`MujocoStepper` itself steps in place (the closed loop's fast path). Float64. See
:mod:`cbfkit_mj.hsr.physics` for the semantics of ``reset`` / ``step`` / ``observe``.
"""

from __future__ import annotations

from typing import NamedTuple

import mujoco
import mujoco.batch
import numpy as np

from cbfkit_mj import _validate
from cbfkit_mj.hsr import constants as C
from cbfkit_mj.hsr.physics import (
    DISTANCE_SENSOR,
    HSRModel,
    Plant,
    check_batch,
    initial_qpos_qvel,
    robot_from_qpos_qvel,
    unicycle_to_wheels,
)

_SPEC = int(mujoco.mjtState.mjSTATE_INTEGRATION)


class MujocoState(NamedTuple):
    """``rows (B, nstate)`` float64 ``mjSTATE_INTEGRATION`` states; ``contact (B,)`` bool, the
    base-human contact flag of the last step (see physics.py)."""

    rows: np.ndarray
    contact: np.ndarray


class PhysicsError(RuntimeError):
    """The engine raised a warning (e.g. an unstable, diverging state) in some simulations."""


def state_slices(m: mujoco.MjModel) -> dict[str, slice]:
    """Column slices of ``qpos``, ``qvel``, ``ctrl``, ``mocap_pos`` in an
    ``mjSTATE_INTEGRATION`` row (components are stored in the order of their bits)."""
    out, offset = {}, 0
    names = {
        int(mujoco.mjtState.mjSTATE_QPOS): "qpos",
        int(mujoco.mjtState.mjSTATE_QVEL): "qvel",
        int(mujoco.mjtState.mjSTATE_CTRL): "ctrl",
        int(mujoco.mjtState.mjSTATE_MOCAP_POS): "mocap_pos",
    }
    bit = 1
    while bit <= _SPEC:
        if _SPEC & bit:
            size = mujoco.mj_stateSize(m, bit)
            if bit in names:
                out[names[bit]] = slice(offset, offset + size)
            offset += size
        bit <<= 1
    return out


class MujocoStepper:
    """``size`` simulations stepped in place on one ``mujoco.batch.Batch``: the closed loop's fast
    path (no copies of the state rows, no validation of the inputs; callers own the shapes).

    ``load(state)`` copies a :class:`MujocoState` in; ``step(wheel_targets (size, 2),
    human_xy (size, 2))`` writes the inputs into the rows and advances one control step
    (``model.n_substeps`` physics steps); ``observe() -> (robot (size, 4), contact (size,))``
    as :class:`~cbfkit_mj.hsr.physics.Plant` ``observe``; ``state()`` a copy of the current
    :class:`MujocoState`. Raises :class:`PhysicsError` from ``step`` when the engine warns.
    The :func:`mujoco_plant` functions are built on it, so both give the same numbers.
    """

    def __init__(self, model: HSRModel, size: int, nthread: int = 0):
        m = model.mj_model
        self.model = model
        self.size = int(size)
        self.n_substeps = model.n_substeps
        self.batch = mujoco.batch.Batch(m, nsim=self.size, nthread=int(nthread))
        sl = state_slices(m)
        rows = self.batch.state
        self.rows = rows
        self._qpos = rows[:, sl["qpos"]]
        self._qvel = rows[:, sl["qvel"]]
        self._ctrl = rows[:, sl["ctrl"]]
        self._human = rows[:, sl["mocap_pos"]][:, :2]  # mocap x, y (views of the rows)
        self._touch = C.BASE_RADIUS + model.human_radius
        self._sensor = None
        if model.human_contact == "pair":
            col = m.sensor_adr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, DISTANCE_SENSOR)]
            self._sensor = self.batch.bind("sensordata")[:, col]  # refreshed by every call
        self._warnings = self.batch.warning[..., 1]  # (size, mjNWARNING) counts, live
        self._warned = int(self._warnings.sum())
        self._per_sim = self._warnings.sum(axis=-1)
        self.contact = np.zeros(self.size, bool)

    def robot(self) -> np.ndarray:
        """``[x, y, v, theta]`` ``(size, 4)`` float64 of the current rows."""
        return robot_from_qpos_qvel(np, self._qpos, self._qvel)

    def centre_test(self) -> np.ndarray:
        """``|centre - human| < BASE_RADIUS + human_radius`` ``(size,)`` of the current rows."""
        robot = self.robot()
        th = robot[:, 3]
        gap = np.hypot(
            robot[:, 0] + C.BASE_OFFSET * np.cos(th) - self._human[:, 0],
            robot[:, 1] + C.BASE_OFFSET * np.sin(th) - self._human[:, 1],
        )
        return gap < self._touch

    def load(self, state: MujocoState) -> None:
        """Copy ``state`` (``size`` rows) into the batch."""
        self.rows[...] = state.rows
        self.contact = np.array(state.contact, bool)

    def step(self, wheel_targets: np.ndarray, human_xy: np.ndarray) -> None:
        """One control step with the wheel targets [rad/s] and the human at ``human_xy`` [m]
        held over it (any float dtype; written into the float64 rows)."""
        self._ctrl[...] = wheel_targets
        self._human[...] = human_xy
        self.batch.step(nstep=self.n_substeps)
        warned = int(self._warnings.sum())
        if warned != self._warned:  # counts only grow: those above the last snapshot warned now
            per_sim = self._warnings.sum(axis=-1)
            raised = np.nonzero(per_sim > self._per_sim)[0]
            self._warned, self._per_sim = warned, per_sim
            raise PhysicsError(
                f"MuJoCo warnings in {raised.size} of {self.size} simulations (first: "
                f"{raised[:5]}); the state diverged or overflowed: reduce the timestep"
            )
        if self._sensor is not None:
            # sensors of the last physics step (computed before its integration, with the
            # human already in place), as MJX's contact distances
            self.contact = self._sensor < 0.0
        else:
            self.contact = self.centre_test()

    def observe(self) -> tuple[np.ndarray, np.ndarray]:
        return self.robot(), self.contact

    def state(self) -> MujocoState:
        return MujocoState(self.rows.copy(), self.contact.copy())


def mujoco_plant(model: HSRModel, nthread: int | None = None) -> Plant:
    """The MuJoCo C :class:`~cbfkit_mj.hsr.physics.Plant` on ``model`` (command: wheel-speed
    targets [rad/s]; ``plant.trial`` is ``None``: the engine steps whole batches on the host).

    ``nthread``: threads of each ``mujoco.batch.Batch``, the calling thread included (default 0:
    all CPUs; 1: the calling thread only). Raises :class:`PhysicsError` from ``step`` when the
    engine warns (a diverging state or a full constraint buffer) in any simulation.
    """
    if nthread is None:
        nthread = 0
    elif isinstance(nthread, bool) or not isinstance(nthread, int | np.integer) or nthread < 0:
        raise ValueError(f"nthread must be an integer >= 0, got {nthread!r}")
    m = model.mj_model
    nq, nv, nstate = m.nq, m.nv, mujoco.mj_stateSize(m, _SPEC)
    sl = state_slices(m)
    touch = C.BASE_RADIUS + model.human_radius

    template = np.empty(nstate)
    data = mujoco.MjData(m)
    mujoco.mj_getState(m, data, template, _SPEC)
    steppers: dict[int, MujocoStepper] = {}

    def get_stepper(size: int) -> MujocoStepper:
        if size not in steppers:
            steppers[size] = MujocoStepper(model, size, int(nthread))
        return steppers[size]

    def robot_of(rows: np.ndarray) -> np.ndarray:
        return robot_from_qpos_qvel(np, rows[:, sl["qpos"]], rows[:, sl["qvel"]])

    def human_of(rows: np.ndarray) -> np.ndarray:
        return rows[:, sl["mocap_pos"]][:, :2]

    def reset(robot0, human0) -> MujocoState:
        r, h = check_batch(robot0, human0)
        rows = np.tile(template, (r.shape[0], 1))
        qpos, qvel = initial_qpos_qvel(np, model, r, nq, nv)
        rows[:, sl["qpos"]] = qpos
        rows[:, sl["qvel"]] = qvel
        rows[:, sl["mocap_pos"]][:, :2] = h  # a view of rows
        # the engine has not run yet: the flag at reset is the centre-distance test (both modes)
        robot = robot_of(rows)
        th = robot[:, 3]
        centre = robot[:, :2] + C.BASE_OFFSET * np.stack([np.cos(th), np.sin(th)], axis=-1)
        return MujocoState(rows, np.linalg.norm(centre - h, axis=-1) < touch)

    def step(state: MujocoState, command, human_xy) -> MujocoState:
        size = state.rows.shape[0]
        u = _validate.as_array("command", command, shape=(size, 2))
        goal = _validate.as_array("human_xy", human_xy, shape=(size, 2))
        stepper = get_stepper(size)
        stepper.load(state)
        stepper.step(u, goal)
        return stepper.state()

    def observe(state: MujocoState) -> tuple[np.ndarray, np.ndarray]:
        return robot_of(state.rows), state.contact

    def human(state: MujocoState) -> np.ndarray:
        return human_of(state.rows).copy()

    return Plant(
        name="mujoco",
        dt=model.control_dt,
        model=model,
        reset=reset,
        actuate=unicycle_to_wheels,
        step=step,
        observe=observe,
        human=human,
        trial=None,
    )
