"""The HSR closed loop: human motion -> sensor -> estimator -> CBF-QP -> wheels -> physics.

One interface, three plants (``BACKENDS``):

- ``"unicycle"``: the paper's dynamic unicycle in pure JAX (Euler; the speed target ``v_cmd``
  below is reached within the step). No contact physics: a collision is the centre-distance
  test.
- ``"mjx"``: the MJX model of the base (wheels, casters, walls, a mocap human), the controller
  fused with the physics in one ``jit(vmap(lax.scan(...)))``: the GPU path.
- ``"mujoco"``: MuJoCo C stepping the batch on its threads (in place, on
  :class:`~cbfkit_mj.hsr.physics_mujoco.MujocoStepper`), with the jitted, vmapped controller
  called on the whole batch between control steps: the fast path on a CPU.

The QP's ``[a, omega]`` becomes a speed target ``v_cmd = speed_command(v_ref, v, a, dt, v_max)``
(the last target plus ``a dt``, held within a band of the measured speed ``v`` and within
``+-v_max``; see :func:`~cbfkit_mj.hsr.controller.speed_command`), a yaw-rate target
``w_cmd = turn_command(w_ref, omega, dt, yaw_accel_max)`` (slew-limited: a yaw-rate step makes
the physical base overshoot its top speed) and, for the physics backends, wheel-speed targets
``physics.unicycle_to_wheels(v_cmd, w_cmd)``.

Per control step ``k`` (``t = k dt``), for every trial::

    robot, contact = observe(plant)              # ground-truth robot state (odometry)
    xh = human_position(path, t)                 # the human's true position
    y = xh + noise(key_k)                        # the sensor (only this reaches the controller)
    z = kalman(k, y, z)                          # estimated [xh, yh, vxh, vyh] (fixed gains)
    u, data = controller(t, [robot, z])          # CBF-QP (or the nominal alone)
    v_ref = speed_command(v_ref, v, a, dt)       # the speed target
    w_ref = turn_command(w_ref, omega, dt)       # the yaw-rate target
    plant = step(plant, wheels(v_ref, w_ref), human_position(path, t + dt))

Metrics are reduced on the fly in the scan carry (:class:`TrialMetrics`), so a run that keeps no
trajectories (``record=False``) needs memory independent of its length. Row ``k`` of a recorded
:class:`StepRecord` is the state at ``t = k dt`` *before* the control of step ``k`` is applied,
with that control.

Every trial is a pure function of its key (``trial_keys(seed, n)[i]``): a trial gives the same
result in any batch and any chunk (the MJX backend up to ~1e-5 float32 differences between batch
sizes: XLA may reorder float32 reductions with the batch size).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from cbfkit_mj.hsr import constants as C
from cbfkit_mj.hsr.controller import (
    BARRIER_NAMES,
    CONTROLLER_KINDS,
    KalmanSchedule,
    human_sensor,
    kalman_schedule,
    make_controller,
    scheduled_covariance,
    scheduled_kalman_update,
    speed_command,
    turn_command,
    unicycle_step,
)
from cbfkit_mj.hsr.humans import HumanPath, human_position, human_velocity, sample_human
from cbfkit_mj.hsr.metrics import TrialMetrics
from cbfkit_mj.hsr.metrics import metrics0 as _metrics0
from cbfkit_mj.hsr.metrics import update_metrics as _update_metrics
from cbfkit_mj.hsr.scenario import Scenario

Array = jax.Array

BACKENDS = ("mujoco", "mjx", "unicycle")
#: the MuJoCo loop overlaps two half batches from this batch size on (measured on 2 cores: at
#: 64 trials one lane is 1.3x faster, at 256 two lanes are 1.4-1.9x faster, at 128 a tie)
PIPELINE_MIN_BATCH = 256


class TrialInit(NamedTuple):
    """Initial conditions of a trial: ``robot0 (4,)`` ``[x, y, v, theta]`` of the axle midpoint,
    the human's ``path`` and the ``sensor_key`` of its measurement noise."""

    robot0: Array
    path: HumanPath
    sensor_key: Array


class StepRecord(NamedTuple):
    """One step of a recorded trajectory (``(B, T, ...)`` stacked): ``robot (4,)``,
    ``human (2,)`` true position, ``human_est (4,)`` estimate, ``measurement (2,)``, ``u (2,)``
    applied, ``u_nom (2,)``, ``h (nb,)``, ``status ()``, ``slack ()``, ``distance ()`` centre
    distance [m], ``contact ()``."""

    robot: Array
    human: Array
    human_est: Array
    measurement: Array
    u: Array
    u_nom: Array
    h: Array
    status: Array
    slack: Array
    distance: Array
    contact: Array


class Rollout(NamedTuple):
    """Output of :func:`simulate`: ``metrics`` (NumPy, ``(B,)`` each), ``record`` (NumPy
    :class:`StepRecord` ``(B, T, ...)`` or ``None``), ``t (T,)`` [s]."""

    metrics: TrialMetrics
    record: StepRecord | None
    t: np.ndarray


def trial_keys(seed: int, n: int, first: int = 0) -> Array:
    """Keys of trials ``first .. first + n - 1`` of a run with ``seed``: trial ``i`` gets
    ``fold_in(key(seed), i)`` whatever the number of trials."""
    base = jax.random.key(int(seed))
    return jax.vmap(lambda i: jax.random.fold_in(base, i))(
        jnp.arange(int(first), int(first) + int(n), dtype=jnp.uint32))


def trial_init(key: Array, scenario: Scenario) -> TrialInit:
    """Draw a trial's initial conditions: the start pose jittered uniformly within
    ``robot.start_jitter`` (base centre), speed 0, and the human path."""
    k_start, k_human, k_sensor = jax.random.split(key, 3)
    r = scenario.robot
    jitter = jax.random.uniform(k_start, (3,), minval=-1.0, maxval=1.0) * jnp.asarray(
        r.start_jitter)
    cx, cy, th = jnp.asarray(r.start) + jitter
    robot0 = jnp.stack([cx - C.BASE_OFFSET * jnp.cos(th), cy - C.BASE_OFFSET * jnp.sin(th),
                        jnp.zeros_like(cx), th])
    path = sample_human(k_human, scenario, robot_start=jnp.stack([cx, cy]))
    return TrialInit(robot0, path, k_sensor)


class _Loop(NamedTuple):
    """The per-trial pieces of the loop (unbatched pure functions)."""

    init: Callable[[Array], TrialInit]
    ctrl_init: Callable[[TrialInit], Any]
    ctrl_step: Callable[..., Any]
    dt: float


def _make_loop(scenario: Scenario, kind: str,
               noise_levels: tuple[float, ...] | None = None) -> _Loop:
    """Per-trial controller side of the loop: sensor, estimator, controller, metrics.

    The controller carry is ``(z (4,), refs (2,), metrics)``: the human estimate, the speed
    and yaw-rate targets of the last step (:func:`~cbfkit_mj.hsr.controller.speed_command`,
    :func:`~cbfkit_mj.hsr.controller.turn_command`) and the metrics (``carry[2]``). The Kalman
    filter runs on gains precomputed for the scenario's period
    (:func:`~cbfkit_mj.hsr.controller.kalman_schedule`): the covariance does not depend on the
    measurements, so it is not carried.

    With ``noise_levels`` (increasing stds [m]) the sensor noise std is a traced per-trial
    value instead of ``scenario.sensor.position_noise``: ``ctrl_init(init, noise_std ())``
    takes it, and the carry gains a fourth element (the std and its place among the levels).
    The sensor uses the std itself; the Kalman gains and covariances are those of
    :func:`~cbfkit_mj.hsr.controller.kalman_schedule` at every level (computed on the host, as
    the untraced loop computes them), interpolated linearly between neighbouring levels in the
    form ``(1 - w) a + w b``. At a level (``noise_std`` equal to ``float32(level)``) the weight
    is exactly 0 or 1, so every step is the untraced loop's for ``sensor.position_noise =
    level``, bit for bit; between levels the filter is an interpolation of two Kalman filters.
    """
    dt = scenario.simulation.dt
    controller = make_controller(scenario, kind)
    est = scenario.estimator
    n_steps = scenario.simulation.num_steps
    truth = est.kind == "ground_truth"
    v_max = scenario.robot.v_max
    yaw_accel = scenario.robot.yaw_accel_max
    traced = noise_levels is not None
    if traced:
        levels = np.asarray([float(v) for v in noise_levels], np.float64)
        if levels.ndim != 1 or levels.size < 1 or not np.all(np.isfinite(levels)) \
                or np.any(levels < 0) or np.any(np.diff(levels) <= 0):
            raise ValueError("noise_levels must be a non-empty increasing sequence of stds "
                             f">= 0 [m], got {noise_levels!r}")
        tables = [kalman_schedule(dt, float(v), est.accel_noise, est.initial_velocity_std,
                                  n_steps) for v in levels]
        if levels.size == 1:  # one level: a degenerate interval [level, level]
            levels, tables = np.repeat(levels, 2), tables * 2
        gain_table = np.stack([s.gains for s in tables])  # (L, N, 2)
        cov_table = np.stack([s.cov for s in tables])  # (L, N + 1, 3)
        schedule = None
    else:
        sensor = human_sensor(scenario.sensor.position_noise)
        schedule = kalman_schedule(dt, scenario.sensor.position_noise, est.accel_noise,
                                   est.initial_velocity_std, n_steps)

    def noise_place(std: Array, dtype: Any) -> tuple[Array, Array, Array]:
        """``(std, i, w)``: the std as ``dtype``, and ``levels[i] <= std <= levels[i + 1]`` with
        the weight ``w`` of ``levels[i + 1]`` (clipped to [0, 1] outside the levels)."""
        std = jnp.asarray(std, dtype)
        lv = jnp.asarray(levels, dtype)
        i = jnp.clip(jnp.searchsorted(lv, std, side="right") - 1, 0, lv.shape[0] - 2)
        width = lv[i + 1] - lv[i]
        w = jnp.where(width > 0, (std - lv[i]) / jnp.where(width > 0, width, 1), 0)
        return std, i.astype(jnp.int32), jnp.clip(w, 0, 1).astype(dtype)

    def step_schedule(noise: tuple[Array, Array, Array], k: Array, dtype: Any) -> Any:
        """The schedule of update ``k`` alone (one row, so the shared helpers index row 0)."""
        _, i, w = noise

        def row(table: np.ndarray, j: Array) -> Array:
            t = jnp.asarray(table, dtype)
            j = jnp.clip(j, 0, t.shape[1] - 1)
            return (1 - w) * t[i, j] + w * t[i + 1, j]

        return KalmanSchedule(row(gain_table, k - 1)[None], row(cov_table, k)[None], dt)

    def ctrl_init(init: TrialInit, noise_std: Array | None = None) -> Any:
        dtype = init.robot0.dtype
        refs = jnp.stack([init.robot0[2], jnp.zeros((), dtype)])
        carry = (jnp.zeros(4, dtype), refs, _metrics0(dtype))
        if not traced:
            if noise_std is not None:
                raise ValueError("noise_std needs a loop made with noise_levels")
            return carry
        if noise_std is None:
            raise ValueError("a loop made with noise_levels needs ctrl_init(init, noise_std)")
        return (*carry, noise_place(noise_std, dtype))

    def ctrl_step(init: TrialInit, k: Array, robot: Array, contact: Array, carry: Any
                  ) -> tuple[Any, Array, Array, Array, StepRecord]:
        """-> (carry, v_cmd (), omega (), next human position (2,), StepRecord)."""
        z, refs, metrics = carry[:3]
        dtype = robot.dtype
        t = k.astype(dtype) * dt
        xh = human_position(init.path, t).astype(dtype)
        key = jax.random.fold_in(init.sensor_key, k)
        if traced:
            noise = carry[3]
            y = xh[:2] + noise[0] * jax.random.normal(key, (2,), dtype=dtype)
            sched = step_schedule(noise, k, dtype)
        else:
            y = sensor(t, xh, None, key)
            sched = schedule
        if truth:
            z_new = jnp.concatenate([xh, human_velocity(init.path, t).astype(dtype)])
            cov = jnp.zeros((4, 4), dtype)
        else:
            # first measurement: z = [y, 0] (the prior of constant_velocity_kalman)
            z_new = jnp.where(k == 0, jnp.concatenate([y, jnp.zeros(2, dtype)]),
                              scheduled_kalman_update(sched, k, y, z))
            cov = scheduled_covariance(sched, k, dtype)
        x8 = jnp.concatenate([robot, z_new])
        u, data = controller(t, x8, cov)
        v_cmd = speed_command(refs[0], robot[2], u[0], dt, v_max, toward=data["toward"])
        w_cmd = turn_command(refs[1], u[1], dt, yaw_accel)
        metrics, dist = _update_metrics(metrics, scenario, t, robot, xh, contact, data)
        h_next = human_position(init.path, t + dt).astype(dtype)
        rec = StepRecord(robot, xh, z_new, y, u, data["u_nom"], data["h"], data["status"],
                         data["slack"], dist, contact)
        return ((z_new, jnp.stack([v_cmd, w_cmd]), metrics, *carry[3:]), v_cmd, w_cmd, h_next,
                rec)

    return _Loop(lambda key: trial_init(key, scenario), ctrl_init, ctrl_step, dt)


# --- plants for the fused (scan) backends: per-trial pure functions -----------------------------


class _Plant(NamedTuple):
    reset: Callable[[Array, Array], Any]
    step: Callable[[Any, Array, Array, Array], Any]  # (state, v_cmd, omega, human_xy)
    observe: Callable[[Any], tuple[Array, Array]]


def _unicycle_plant(scenario: Scenario) -> _Plant:
    dt, v_max = scenario.simulation.dt, scenario.robot.v_max

    def reset(robot0: Array, human0: Array) -> Array:
        return robot0

    def step(robot: Array, v_cmd: Array, omega: Array, human_xy: Array) -> Array:
        a = (v_cmd - robot[2]) / dt
        return unicycle_step(robot, jnp.stack([a, omega]), dt, v_max)

    def observe(robot: Array) -> tuple[Array, Array]:
        return robot, jnp.zeros((), bool)

    return _Plant(reset, step, observe)


@functools.lru_cache(maxsize=8)
def hsr_model(scenario: Scenario) -> Any:
    """The compiled MuJoCo scene of ``scenario`` (walls at its corridor, its human radius and
    timestep), cached per scenario."""
    from cbfkit_mj.hsr.physics import build_model

    c = scenario.corridor
    return build_model(corridor=(c.xmin, c.xmax, c.ymin, c.ymax),
                       human_radius=scenario.human.radius,
                       timestep=scenario.simulation.dt / scenario.physics.n_substeps,
                       n_substeps=scenario.physics.n_substeps)


def _mjx_plant(scenario: Scenario) -> _Plant:
    from cbfkit_mj.hsr.physics import unicycle_to_wheels
    from cbfkit_mj.hsr.physics_mjx import mjx_env

    env = mjx_env(hsr_model(scenario))

    def step(state: Any, v_cmd: Array, omega: Array, human_xy: Array) -> Any:
        return env.step(state, unicycle_to_wheels(v_cmd, omega), human_xy)

    return _Plant(env.reset, step, env.observe)


# --- compiled programs -------------------------------------------------------------------------


def segment_length(num_steps: int, target: int = 250) -> int:
    """Steps per compiled segment of a fused run: the largest divisor of ``num_steps`` that is
    ``<= target`` if it is at least ``target // 4`` (so progress can be reported between
    segments without a second compiled shape), else ``num_steps`` (one segment)."""
    for d in range(min(target, num_steps), 0, -1):
        if num_steps % d == 0:
            return d if d >= max(1, target // 4) else num_steps
    return num_steps


@functools.lru_cache(maxsize=32)
def _fused_programs(scenario: Scenario, backend: str, kind: str, record: bool,
                    seg_len: int) -> tuple[Callable, Callable]:
    """``jit(vmap(...))`` programs of the ``unicycle`` and ``mjx`` plants: ``start(keys (B,)) ->
    (inits, carry)`` and ``segment(inits, carry, k0) -> (carry, records | None)``, which advances
    every trial by ``seg_len`` steps in one ``lax.scan``; one compiled program per batch size."""
    loop = _make_loop(scenario, kind)
    plant = _unicycle_plant(scenario) if backend == "unicycle" else _mjx_plant(scenario)

    def start(key: Array) -> tuple[TrialInit, Any]:
        init = loop.init(key)
        human0 = human_position(init.path, jnp.zeros(()))
        return init, (plant.reset(init.robot0, human0), loop.ctrl_init(init))

    def segment(init: TrialInit, carry: Any, k0: Array) -> tuple[Any, StepRecord | None]:
        def body(carry: Any, k: Array) -> tuple[Any, StepRecord | None]:
            state, ctrl = carry
            robot, contact = plant.observe(state)
            robot = robot.astype(init.robot0.dtype)
            ctrl, v_cmd, omega, h_next, rec = loop.ctrl_step(init, k, robot, contact, ctrl)
            state = plant.step(state, v_cmd, omega, h_next)
            return (state, ctrl), (rec if record else None)

        return jax.lax.scan(body, carry, k0 + jnp.arange(seg_len, dtype=jnp.int32))

    return (jax.jit(jax.vmap(start)),
            jax.jit(jax.vmap(segment, in_axes=(0, 0, None))))


def _run_fused(scenario: Scenario, backend: str, kind: str, keys: Array, record: bool,
               seg_len: int | None, progress: Callable[[int], None] | None
               ) -> tuple[TrialMetrics, StepRecord | None]:
    n_steps = scenario.simulation.num_steps
    seg = segment_length(n_steps) if seg_len is None else int(seg_len)
    if seg < 1 or n_steps % seg:
        raise ValueError(f"segment_steps must divide the {n_steps} steps of a trial, got {seg!r}")
    start, segment = _fused_programs(scenario, backend, kind, bool(record), seg)
    inits, carry = start(keys)
    recs = []
    for k0 in range(0, n_steps, seg):
        carry, rec = segment(inits, carry, jnp.asarray(k0, jnp.int32))
        if record:
            recs.append(jax.tree.map(np.asarray, rec))
        if progress is not None:
            jax.block_until_ready(carry)
            progress(seg)
    metrics = carry[1][2]
    if not record:
        return metrics, None
    return metrics, jax.tree.map(lambda *xs: np.concatenate(xs, axis=1), *recs)


@functools.lru_cache(maxsize=32)
def _host_programs(scenario: Scenario, kind: str, record: bool = True
                   ) -> tuple[Callable, Callable]:
    """Jitted, vmapped pieces of the MuJoCo C loop: ``start(keys) -> (inits, carry, robot0,
    human0)`` and ``control(inits, k, robot, contact, carry) -> (carry, inputs, record)`` with
    ``inputs (B, 4)`` float32 the wheel targets [rad/s] and the human's next position [m] side
    by side (one output array: one transfer), ``record`` a :class:`StepRecord` (``None`` unless
    ``record``)."""
    from cbfkit_mj.hsr.physics import unicycle_to_wheels

    loop = _make_loop(scenario, kind)

    def start(key: Array) -> tuple[TrialInit, Any, Array, Array]:
        init = loop.init(key)
        return init, loop.ctrl_init(init), init.robot0, human_position(init.path, jnp.zeros(()))

    def control(init: TrialInit, k: Array, robot: Array, contact: Array, carry: Any) -> Any:
        carry, v_cmd, omega, h_next, rec = loop.ctrl_step(init, k, robot, contact, carry)
        inputs = jnp.concatenate([unicycle_to_wheels(v_cmd, omega), h_next])
        return carry, inputs, (rec if record else None)

    return jax.jit(jax.vmap(start)), jax.jit(jax.vmap(control, in_axes=(0, None, 0, 0, 0)))


@functools.lru_cache(maxsize=8)
def _steppers(scenario: Scenario, nthread: int | None, size: int, lanes: int) -> tuple[Any, ...]:
    """``lanes`` in-place MuJoCo steppers of ``size`` simulations each (cached: a Batch costs
    more to make than a short run)."""
    from cbfkit_mj.hsr.physics_mujoco import MujocoStepper

    return tuple(MujocoStepper(hsr_model(scenario), size, 0 if nthread is None else nthread)
                 for _ in range(lanes))


@functools.lru_cache(maxsize=4)
def _mujoco_backend(scenario: Scenario, nthread: int | None) -> Any:
    from cbfkit_mj.hsr.physics import make_backend

    opts = {} if nthread is None else {"nthread": nthread}
    return make_backend("mujoco", hsr_model(scenario), **opts)


def _run_mujoco(scenario: Scenario, kind: str, keys: Array, record: bool,
                nthread: int | None, progress: Callable[[int], None] | None,
                lanes: int) -> tuple[TrialMetrics, StepRecord | None]:
    """The MuJoCo C loop. With ``lanes = 2`` the batch is split in two halves stepped in
    alternation, so that MuJoCo steps one half on its threads while XLA runs the (asynchronously
    dispatched) controller of the other: the two engines overlap instead of taking turns. Every
    trial sees exactly the same sequence of operations either way.

    Per lane and step the host does: read ``[x, y, v, theta]`` and the contact flag off the
    batch's rows (NumPy views), dispatch the jitted controller, and write its ``(B, 4)`` output
    (wheel targets, next human position) into the rows before ``Batch.step``."""
    vstart, vcontrol = _host_programs(scenario, kind, bool(record))
    backend = _mujoco_backend(scenario, nthread)
    n_steps = scenario.simulation.num_steps
    every = segment_length(n_steps)
    size = keys.shape[0] // lanes
    steppers = _steppers(scenario, nthread, size, lanes)
    inits, carries = [], []
    dtype = None
    for i, stepper in enumerate(steppers):
        init, carry, robot0, human0 = vstart(keys[i * size:(i + 1) * size])
        dtype = robot0.dtype
        inits.append(init)
        carries.append(carry)
        stepper.load(backend.reset(np.asarray(robot0, np.float64),
                                   np.asarray(human0, np.float64)))
    recs: list[list[StepRecord]] = [[] for _ in range(lanes)]

    def dispatch(i: int, k: int) -> Any:
        robot, contact = steppers[i].observe()
        carries[i], inputs, rec = vcontrol(inits[i], np.int32(k), robot.astype(dtype), contact,
                                           carries[i])
        if record:
            recs[i].append(rec)
        return inputs

    pending = dispatch(0, 0)
    for k in range(n_steps):
        for i in range(lanes):
            inputs = pending
            # dispatch the next lane's controller before stepping this lane's physics
            nxt_i, nxt_k = (i + 1, k) if i + 1 < lanes else (0, k + 1)
            overlap = nxt_i != i and nxt_k < n_steps
            if overlap:  # the other lane's state is ready: queue its controller first
                pending = dispatch(nxt_i, nxt_k)
            inputs = np.asarray(inputs)  # waits for this lane's controller
            steppers[i].step(inputs[:, :2], inputs[:, 2:])
            if not overlap and nxt_k < n_steps:
                pending = dispatch(nxt_i, nxt_k)
        if progress is not None and (k + 1) % every == 0:
            progress(every)
    metrics = jax.tree.map(lambda *xs: jnp.concatenate(xs), *[c[2] for c in carries])
    if not record:
        return metrics, None
    fields = [np.concatenate([np.stack([np.asarray(getattr(r, f)) for r in lane], axis=1)
                              for lane in recs], axis=0) for f in StepRecord._fields]
    return metrics, StepRecord(*fields)


def simulate(scenario: Scenario, keys: Array, backend: str = "unicycle", kind: str = "cbf",
             record: bool = True, nthread: int | None = None, segment_steps: int | None = None,
             progress: Callable[[int], None] | None = None, pipeline: bool | None = None
             ) -> Rollout:
    """Run one batch of trials (one per key) to the end of ``scenario.simulation.duration``.

    Args:
        scenario: the :class:`~cbfkit_mj.hsr.scenario.Scenario`.
        keys: ``(B,)`` trial keys (:func:`trial_keys`).
        backend: one of :data:`BACKENDS`.
        kind: ``"cbf"`` or ``"nominal"``.
        record: also return the full :class:`StepRecord` of every trial (``(B, T, ...)``).
        nthread: MuJoCo C threads (``"mujoco"`` only; default all CPUs).
        segment_steps: steps per compiled segment of the fused backends (must divide the number
            of steps; default :func:`segment_length`; the number of steps gives one program for
            the whole trial).
        progress: called on the host with the number of steps every trial just advanced by.
        pipeline: ``"mujoco"`` only: step two halves of the batch in alternation so MuJoCo and
            the controller overlap (default: for even batches of at least
            :data:`PIPELINE_MIN_BATCH` trials; below, the per-call cost of the controller
            program outweighs the overlap).

    Returns a :class:`Rollout` of NumPy arrays. Compiled programs are cached per scenario,
    backend, kind, ``record`` and batch size: a second call with the same ones does not compile
    again; so are the MuJoCo batches (per scenario, ``nthread`` and batch size), which makes
    concurrent calls from several Python threads with the same ones unsafe.
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if kind not in CONTROLLER_KINDS:
        raise ValueError(f"kind must be one of {CONTROLLER_KINDS}, got {kind!r}")
    if not isinstance(scenario, Scenario):
        raise ValueError(f"scenario must be a Scenario, got {type(scenario).__name__}")
    if backend == "mujoco":
        if segment_steps is not None:
            raise ValueError("segment_steps applies to the unicycle and mjx backends only, "
                             f"got {segment_steps!r}")
        b = int(keys.shape[0])
        wanted = pipeline if pipeline is not None else b >= PIPELINE_MIN_BATCH
        lanes = 2 if wanted and b % 2 == 0 else 1
        metrics, recs = _run_mujoco(scenario, kind, keys, record, nthread, progress, lanes)
    else:
        if nthread is not None or pipeline is not None:
            raise ValueError("nthread and pipeline apply to the mujoco backend only, got "
                             f"nthread={nthread!r}, pipeline={pipeline!r}")
        metrics, recs = _run_fused(scenario, backend, kind, keys, record, segment_steps,
                                   progress)
    metrics = jax.tree.map(np.asarray, metrics)
    recs = None if recs is None else jax.tree.map(np.asarray, recs)
    t = np.arange(scenario.simulation.num_steps) * scenario.simulation.dt
    return Rollout(metrics, recs, t)


__all__ = [
    "BACKENDS",
    "BARRIER_NAMES",
    "Rollout",
    "StepRecord",
    "TrialInit",
    "TrialMetrics",
    "hsr_model",
    "segment_length",
    "simulate",
    "trial_init",
    "trial_keys",
]
