"""MuJoCo C backend of the HSR physics: NumPy state, batched on ``mujoco.batch.Batch`` threads.

The state is a :class:`MujocoState` of plain arrays (the ``mjSTATE_INTEGRATION`` rows of the
batch, so a step continues exactly where it left off, warm start included); ``step`` copies the
rows into a thread-pool ``Batch`` (one per batch size, made on first use) with the wheel targets
and the human's position written in, runs the control step as one ``Batch.step(nstep=n_substeps)``
and copies the rows back out, so old states stay valid. Float64. See :mod:`cbfkit_mj.hsr.physics`
for the semantics of ``reset`` / ``step`` / ``observe``.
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
    Backend,
    HSRModel,
    check_batch,
    initial_qpos_qvel,
    robot_from_qpos_qvel,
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


def make_mujoco_backend(model: HSRModel, nthread: int | None = None) -> Backend:
    """The MuJoCo C :class:`~cbfkit_mj.hsr.physics.Backend` on ``model``.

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
    n_sub = model.n_substeps
    sl = state_slices(m)
    use_pair = model.human_contact == "pair"
    sensor_col = m.sensor_adr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, DISTANCE_SENSOR)] \
        if use_pair else -1
    touch = C.BASE_RADIUS + model.human_radius
    ctrl_cols = sl["ctrl"]
    human_cols = slice(sl["mocap_pos"].start, sl["mocap_pos"].start + 2)  # mocap x, y

    template = np.empty(nstate)
    data = mujoco.MjData(m)
    mujoco.mj_getState(m, data, template, _SPEC)
    batches: dict[int, mujoco.batch.Batch] = {}

    def get_batch(size: int) -> mujoco.batch.Batch:
        if size not in batches:
            batch = mujoco.batch.Batch(m, nsim=size, nthread=int(nthread))
            if use_pair:
                batch.bind("sensordata")  # register the output before the first call fills it
            batches[size] = batch
        return batches[size]

    def robot_of(rows: np.ndarray) -> np.ndarray:
        return robot_from_qpos_qvel(np, rows[:, sl["qpos"]], rows[:, sl["qvel"]])

    def human_of(rows: np.ndarray) -> np.ndarray:
        return rows[:, sl["mocap_pos"]][:, :2]

    def centre_test(rows: np.ndarray) -> np.ndarray:
        robot = robot_of(rows)
        th = robot[:, 3]
        centre = robot[:, :2] + C.BASE_OFFSET * np.stack([np.cos(th), np.sin(th)], axis=-1)
        return np.linalg.norm(centre - human_of(rows), axis=-1) < touch

    def reset(robot0, human0) -> MujocoState:
        r, h = check_batch(robot0, human0)
        rows = np.tile(template, (r.shape[0], 1))
        qpos, qvel = initial_qpos_qvel(np, model, r, nq, nv)
        rows[:, sl["qpos"]] = qpos
        rows[:, sl["qvel"]] = qvel
        rows[:, sl["mocap_pos"]][:, :2] = h  # a view of rows
        # the engine has not run yet: the flag at reset is the centre-distance test (both modes)
        return MujocoState(rows, centre_test(rows))

    def step(state: MujocoState, wheel_targets, human_xy) -> MujocoState:
        rows = state.rows
        size = rows.shape[0]
        u = _validate.as_array("wheel_targets", wheel_targets, shape=(size, 2))
        goal = _validate.as_array("human_xy", human_xy, shape=(size, 2))
        batch = get_batch(size)
        batch.state[...] = rows
        batch.state[:, ctrl_cols] = u
        batch.state[:, human_cols] = goal
        warnings_before = batch.warning[..., 1].sum(axis=-1)
        batch.step(nstep=n_sub)
        raised = np.nonzero(batch.warning[..., 1].sum(axis=-1) > warnings_before)[0]
        if raised.size:
            raise PhysicsError(
                f"MuJoCo warnings in {raised.size} of {size} simulations (first: {raised[:5]}); "
                "the state diverged or overflowed: reduce the timestep"
            )
        new_rows = batch.state.copy()
        if use_pair:
            # sensors of the last physics step (computed before its integration, with the human
            # already in place), as MJX's contact distances
            contact = batch.sensordata[:, sensor_col] < 0.0
        else:
            contact = centre_test(new_rows)
        return MujocoState(new_rows, contact)

    def observe(state: MujocoState) -> tuple[np.ndarray, np.ndarray]:
        return robot_of(state.rows), state.contact

    def human(state: MujocoState) -> np.ndarray:
        return human_of(state.rows).copy()

    return Backend(
        name="mujoco",
        model=model,
        dt=model.control_dt,
        reset=reset,
        step=step,
        observe=observe,
        human=human,
    )
