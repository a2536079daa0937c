"""MuJoCo C plant of the HSR physics: NumPy state, batched on ``mujoco.batch.Batch`` threads.

The state is a :class:`MujocoState` of plain arrays (the ``mjSTATE_INTEGRATION`` rows of the
batch, so a step continues exactly where it left off, warm start included); ``step`` copies the
rows into a :class:`MujocoStepper` (a thread-pool ``Batch``, one per batch size, made on first
use) with the wheel targets and the humans' positions written in, runs the control step as one
``Batch.step(nstep=n_substeps)`` and copies the rows back out, so old states stay valid.
:class:`MujocoStepper` itself steps in place (the closed loop's fast path). Float64. See
:mod:`cbfkit_mj.hsr.physics` for the semantics of ``reset`` / ``step`` / ``observe`` and the
``(M, H + M - 1)`` contact columns.
"""

from __future__ import annotations

from typing import NamedTuple

import mujoco
import mujoco.batch
import numpy as np

from cbfkit_mj import _validate
from cbfkit_mj.hsr import constants as C
from cbfkit_mj.hsr.physics import (
    HSRModel,
    Plant,
    centre_contact,
    check_batch,
    human_centre_contact,
    initial_qpos_qvel,
    other_robots,
    robot_from_qpos_qvel,
    robot_tilt,
    unicycle_to_wheels,
)

_SPEC = int(mujoco.mjtState.mjSTATE_INTEGRATION)


class MujocoState(NamedTuple):
    """``rows (B, nstate)`` float64 ``mjSTATE_INTEGRATION`` states; ``contact (B, M, H + M - 1)``
    bool, the contact flags of the last step (see physics.py)."""

    rows: np.ndarray
    contact: np.ndarray


class StateViews(NamedTuple):
    """Per-agent views of state rows ``(B, nstate)`` (writes go to the rows): ``qpos (B, M, 9)``,
    ``qvel (B, M, 8)``, ``ctrl (B, M, 2)`` (left, right wheel target [rad/s]), ``human (B, H, 2)``
    (the mocap bodies' x, y [m])."""

    qpos: np.ndarray
    qvel: np.ndarray
    ctrl: np.ndarray
    human: np.ndarray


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


def state_views(model: HSRModel, rows: np.ndarray) -> StateViews:
    """The :class:`StateViews` of ``rows (B, nstate)`` of ``model`` (robot ``i`` owns
    ``qpos[9 i : 9 i + 9]``, ``qvel[8 i : 8 i + 8]``, ``ctrl[2 i : 2 i + 2]``; human ``j`` is
    mocap body ``j``: the layout :func:`~cbfkit_mj.hsr.scene.build_model` checks)."""
    sl = state_slices(model.mj_model)
    size, m, h = rows.shape[0], model.n_robots, model.n_humans

    def view(field: str, shape: tuple[int, ...]) -> np.ndarray:
        # copy=False raises rather than copy: the result writes to the rows
        return np.reshape(rows[:, sl[field]], (size, *shape), copy=False)

    return StateViews(
        qpos=view("qpos", (m, C.ROBOT_NQ)),
        qvel=view("qvel", (m, C.ROBOT_NV)),
        ctrl=view("ctrl", (m, C.ROBOT_NU)),
        human=view("mocap_pos", (h, 3))[..., :2],
    )


def _sensor_columns(model: HSRModel) -> tuple[np.ndarray | None, np.ndarray]:
    """Columns of ``sensordata``: the base-human distances ``(M, H)`` (``None`` in
    ``"distance"`` mode) and the base-base distances ``(M, M - 1)`` of the contact columns."""
    m = model.mj_model
    n, h = model.n_robots, model.n_humans

    def adr(name: str) -> int:
        return int(m.sensor_adr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, name)])

    humans = None
    if model.human_contact == "pair":
        humans = np.array([[adr(C.base_human_sensor(i, j)) for j in range(h)] for i in range(n)])
    others = other_robots(n)
    robots = np.array(
        [[adr(C.base_base_sensor(i, int(k))) for k in others[i]] for i in range(n)], int
    ).reshape(n, n - 1)
    return humans, robots


class MujocoStepper:
    """``size`` simulations stepped in place on one ``mujoco.batch.Batch``: the closed loop's fast
    path (no copies of the state rows, no validation of the inputs; callers own the shapes).

    ``load(state)`` copies a :class:`MujocoState` in; ``step(wheel_targets (size, M, 2),
    human_xy (size, H, 2))`` writes the inputs into the rows and advances one control step
    (``model.n_substeps`` physics steps); ``observe() -> (robot (size, M, 4), contact (size, M,
    H + M - 1))`` as :class:`~cbfkit_mj.hsr.physics.Plant` ``observe``; ``tilt() -> (size, M)``
    [rad]; ``state()`` a copy of
    the current :class:`MujocoState`. Raises :class:`PhysicsError` from ``step`` when the engine
    warns. The :func:`mujoco_plant` functions are built on it, so both give the same numbers.
    """

    def __init__(self, model: HSRModel, size: int, nthread: int = 0):
        m = model.mj_model
        self.model = model
        self.size = int(size)
        self.n_substeps = model.n_substeps
        self.batch = mujoco.batch.Batch(m, nsim=self.size, nthread=int(nthread))
        self.rows = self.batch.state
        sl = state_slices(m)
        self._qpos, self._qvel = self.rows[:, sl["qpos"]], self.rows[:, sl["qvel"]]
        self._views = state_views(model, self.rows)
        self._radii = np.asarray(model.human_radii, float)
        self._human_cols, self._robot_cols = _sensor_columns(model)
        self._sensors = self.batch.bind("sensordata") if m.nsensor else None  # live, (size, n)
        self._warnings = self.batch.warning[..., 1]  # (size, mjNWARNING) counts, live
        self._warned = int(self._warnings.sum())
        self._per_sim = self._warnings.sum(axis=-1)
        k = model.n_humans + model.n_robots - 1
        self.contact = np.zeros((self.size, model.n_robots, k), bool)

    def robot(self) -> np.ndarray:
        """``[x, y, v, theta]`` ``(size, M, 4)`` float64 of the current rows."""
        return robot_from_qpos_qvel(np, self._qpos, self._qvel)

    def tilt(self) -> np.ndarray:
        """Tilt of every base from upright [rad] ``(size, M)`` float64 of the current rows."""
        return robot_tilt(np, self.model.rest_quat, self._qpos)

    def centre_test(self) -> np.ndarray:
        """``|c_i - h_j| < BASE_RADIUS + human_radii[j]`` ``(size, M, H)`` of the current rows."""
        return human_centre_contact(np, self.robot(), self._views.human, self._radii)

    def load(self, state: MujocoState) -> None:
        """Copy ``state`` (``size`` rows) into the batch."""
        self.rows[...] = state.rows
        self.contact = np.array(state.contact, bool)

    def step(self, wheel_targets: np.ndarray, human_xy: np.ndarray) -> None:
        """One control step with the wheel targets ``(size, M, 2)`` [rad/s] and the humans at
        ``human_xy (size, H, 2)`` [m] held over it (any float dtype; written into the float64
        rows)."""
        self._views.ctrl[...] = wheel_targets
        self._views.human[...] = human_xy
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
        # sensors of the last physics step (computed before its integration, with the humans
        # already in place), as MJX's contact distances
        if self._human_cols is not None:
            humans = self._sensors[:, self._human_cols] < 0.0
        else:
            humans = self.centre_test()
        if self._robot_cols.size:
            robots = self._sensors[:, self._robot_cols] < 0.0
            self.contact = np.concatenate([humans, robots], axis=-1)
        else:
            self.contact = humans

    def observe(self) -> tuple[np.ndarray, np.ndarray]:
        return self.robot(), self.contact

    def state(self) -> MujocoState:
        return MujocoState(self.rows.copy(), self.contact.copy())


def mujoco_plant(model: HSRModel, nthread: int | None = None) -> Plant:
    """The MuJoCo C :class:`~cbfkit_mj.hsr.physics.Plant` on ``model`` (``M = model.n_robots``
    robots, ``H = model.n_humans`` humans; command: wheel-speed targets ``(B, M, 2)`` [rad/s];
    ``plant.trial`` is ``None``: the engine steps whole batches on the host).

    ``nthread``: threads of each ``mujoco.batch.Batch``, the calling thread included (default 0:
    all CPUs; 1: the calling thread only). Raises :class:`PhysicsError` from ``step`` when the
    engine warns (a diverging state or a full constraint buffer) in any simulation.
    """
    if nthread is None:
        nthread = 0
    elif isinstance(nthread, bool) or not isinstance(nthread, int | np.integer) or nthread < 0:
        raise ValueError(f"nthread must be an integer >= 0, got {nthread!r}")
    m = model.mj_model
    n_robots, n_humans = model.n_robots, model.n_humans
    nstate = mujoco.mj_stateSize(m, _SPEC)
    radii = np.asarray(model.human_radii, float)
    sl = state_slices(m)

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

    def reset(robot0, human0) -> MujocoState:
        r, h = check_batch(robot0, human0, n_robots, n_humans)
        rows = np.tile(template, (r.shape[0], 1))
        rows[:, sl["qpos"]], rows[:, sl["qvel"]] = initial_qpos_qvel(np, model, r)
        state_views(model, rows).human[...] = h
        # the engine has not run yet: the flags at reset are the centre-distance tests
        return MujocoState(rows, centre_contact(np, robot_of(rows), h, radii))

    def step(state: MujocoState, command, human_xy) -> MujocoState:
        size = state.rows.shape[0]
        u = _validate.as_array("command", command, shape=(size, n_robots, 2))
        goal = _validate.as_array("human_xy", human_xy, shape=(size, n_humans, 2))
        stepper = get_stepper(size)
        stepper.load(state)
        stepper.step(u, goal)
        return stepper.state()

    def observe(state: MujocoState) -> tuple[np.ndarray, np.ndarray]:
        return robot_of(state.rows), state.contact

    def human(state: MujocoState) -> np.ndarray:
        return state_views(model, state.rows).human.copy()

    def tilt(state: MujocoState) -> np.ndarray:
        return robot_tilt(np, model.rest_quat, state.rows[:, sl["qpos"]])

    return Plant(
        name="mujoco",
        dt=model.control_dt,
        model=model,
        reset=reset,
        actuate=unicycle_to_wheels,
        step=step,
        observe=observe,
        human=human,
        tilt=tilt,
        trial=None,
        n_robots=n_robots,
        n_humans=n_humans,
    )
