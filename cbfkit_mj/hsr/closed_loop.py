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
``+-v_max``; see :func:`~cbfkit_mj.hsr.commands.speed_command`), a yaw-rate target
``w_cmd = turn_command(w_ref, omega, dt, yaw_accel_max)`` (slew-limited: a yaw-rate step makes
the physical base overshoot its top speed) and, for the physics backends, wheel-speed targets
``physics.unicycle_to_wheels(v_cmd, w_cmd)``.

Per control step ``k`` (``t = k dt``), for every trial::

    robot, contact = observe(plant)              # ground-truth robot state (odometry)
    tilt = tilt(plant)                           # each base's tilt from upright (metrics)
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
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from cbfkit_mj.hsr.controller import (
    BARRIER_NAMES,
    CONTROLLER_KINDS,
)
from cbfkit_mj.hsr.metrics import TrialMetrics
from cbfkit_mj.hsr.obstacles import num_robots
from cbfkit_mj.hsr.physics import PLANTS, Plant
from cbfkit_mj.hsr.plants import hsr_model, scenario_plant
from cbfkit_mj.hsr.plants import steppers as _steppers
from cbfkit_mj.hsr.programs import persistent
from cbfkit_mj.hsr.scenario import Scenario
from cbfkit_mj.hsr.scenario_params import join, split
from cbfkit_mj.hsr.trial_loop import (
    ControllerSide,
    Rollout,
    StepRecord,
    TrialInit,
    controller_side,
    people_at,
    trial_init,
    trial_keys,
)

Array = jax.Array

BACKENDS = PLANTS
#: the MuJoCo loop overlaps two half batches from this batch size on (measured on 2 cores: at
#: 64 trials one lane is 1.3x faster, at 256 two lanes are 1.4-1.9x faster, at 128 a tie)
PIPELINE_MIN_BATCH = 256


# --- compiled programs -------------------------------------------------------------------------


def segment_length(num_steps: int, target: int = 250) -> int:
    """Steps per compiled segment of a fused run: the largest divisor of ``num_steps`` that is
    ``<= target`` if it is at least ``target // 4`` (so progress can be reported between
    segments without a second compiled shape), else ``num_steps`` (one segment)."""
    for d in range(min(target, num_steps), 0, -1):
        if num_steps % d == 0:
            return d if d >= max(1, target // 4) else num_steps
    return num_steps


def fused_start(plant: Plant, loop: ControllerSide, init: TrialInit, ctrl: Any) -> Any:
    """The scan carry ``(plant state, controller carry)`` of one trial at ``t = 0`` on a fused
    plant (``plant.trial``)."""
    people0, _ = people_at(init, ctrl[3], jnp.zeros((), init.robot0.dtype), init.robot0.dtype)
    return plant.trial.reset(init.robot0, people0), ctrl


def fused_step(
    plant: Plant, loop: ControllerSide, init: TrialInit, k: Array, carry: Any
) -> tuple[Any, StepRecord]:
    """Control step ``k`` of one trial on a fused plant: observe the true robot, run the
    controller side, step the plant with the command. Returns the new carry and the step's
    :class:`StepRecord`. The MuJoCo C loop (:func:`_run_mujoco`) runs the same controller side
    between host steps."""
    state, ctrl = carry
    robot, contact = plant.trial.observe(state)
    robot = robot.astype(init.robot0.dtype)
    tilt = plant.trial.tilt(state).astype(robot.dtype)
    ctrl, v_cmd, omega, h_next, rec = loop.ctrl_step(init, k, robot, contact, tilt, ctrl)
    state = plant.trial.step(state, plant.actuate(v_cmd, omega), h_next)
    return (state, ctrl), rec


@functools.lru_cache(maxsize=32)
def _fused_core(
    skeleton: Scenario, backend: str, kind: str, record: bool, seg_len: int
) -> tuple[Callable, Callable]:
    """The compiled programs of the ``unicycle`` and ``mjx`` plants for every scenario of one
    skeleton (:func:`~cbfkit_mj.hsr.scenario_params.split`): ``start(keys (B,), params) ->
    (inits, carry)`` and ``segment(inits, carry, k0, params) -> (carry, records | None)``, which
    advances every trial by ``seg_len`` steps in one ``lax.scan``; ``params`` the scenario's
    traced numbers. One compiled program per batch size."""
    plant = scenario_plant(skeleton, backend)

    def start(key: Array, params: Any) -> tuple[TrialInit, Any]:
        loop = controller_side(join(skeleton, params), kind)
        init = loop.init(key)
        return init, fused_start(plant, loop, init, loop.ctrl_init(init))

    def segment(
        init: TrialInit, carry: Any, k0: Array, params: Any
    ) -> tuple[Any, StepRecord | None]:
        loop = controller_side(join(skeleton, params), kind)

        def body(carry: Any, k: Array) -> tuple[Any, StepRecord | None]:
            carry, rec = fused_step(plant, loop, init, k, carry)
            return carry, (rec if record else None)

        return jax.lax.scan(body, carry, k0 + jnp.arange(seg_len, dtype=jnp.int32))

    key = f"{skeleton!r}|{backend}|{kind}|{record}|{seg_len}"
    return (
        persistent(jax.jit(jax.vmap(start, in_axes=(0, None))), "fused_start", key),
        persistent(jax.jit(jax.vmap(segment, in_axes=(0, 0, None, None))), "fused_segment", key),
    )


def _fused_programs(
    scenario: Scenario, backend: str, kind: str, record: bool, seg_len: int
) -> tuple[Callable, Callable]:
    """``start(keys (B,)) -> (inits, carry)`` and ``segment(inits, carry, k0) -> (carry,
    records | None)`` of ``scenario``: :func:`_fused_core` of its skeleton with its numbers
    bound (scenarios that differ only in traced numbers share the compiled programs)."""
    skeleton, params = split(scenario)
    start, segment = _fused_core(skeleton, backend, kind, record, seg_len)
    params = {k: jnp.asarray(v) for k, v in params.items()}
    return (
        lambda keys: start(keys, params),
        lambda inits, carry, k0: segment(inits, carry, k0, params),
    )


def _run_fused(
    scenario: Scenario,
    backend: str,
    kind: str,
    keys: Array,
    record: bool,
    seg_len: int | None,
    progress: Callable[[int], None] | None,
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
    metrics = (carry[1][2], carry[1][4])
    if not record:
        return metrics, None
    return metrics, jax.tree.map(lambda *xs: np.concatenate(xs, axis=1), *recs)


@functools.lru_cache(maxsize=32)
def _host_core(skeleton: Scenario, kind: str, record: bool) -> tuple[Callable, Callable]:
    """Jitted, vmapped pieces of the MuJoCo C loop for every scenario of one skeleton:
    ``start(keys, params) -> (inits, carry, robot0, human0)`` and ``control(inits, k, robot,
    contact, tilt, carry, params) -> (carry, inputs, record)`` with ``inputs (B, 4)`` float32 the
    wheel targets [rad/s] and the human's next position [m] side by side (one output array: one
    transfer), ``record`` a :class:`StepRecord` (``None`` unless ``record``)."""
    plant = scenario_plant(skeleton, "mujoco")

    def start(key: Array, params: Any) -> tuple[TrialInit, Any, Array, Array]:
        loop = controller_side(join(skeleton, params), kind)
        init = loop.init(key)
        ctrl = loop.ctrl_init(init)
        dtype = init.robot0.dtype
        people0, _ = people_at(init, ctrl[3], jnp.zeros((), dtype), dtype)
        return init, ctrl, init.robot0, people0

    def control(
        init: TrialInit,
        k: Array,
        robot: Array,
        contact: Array,
        tilt: Array,
        carry: Any,
        params: Any,
    ) -> Any:
        loop = controller_side(join(skeleton, params), kind)
        carry, v_cmd, omega, h_next, rec = loop.ctrl_step(init, k, robot, contact, tilt, carry)
        inputs = jnp.concatenate([plant.actuate(v_cmd, omega).reshape(-1), h_next.reshape(-1)])
        return carry, inputs, (rec if record else None)

    key = f"{skeleton!r}|{kind}|{record}"
    return (
        persistent(jax.jit(jax.vmap(start, in_axes=(0, None))), "host_start", key),
        persistent(
            jax.jit(jax.vmap(control, in_axes=(0, None, 0, 0, 0, 0, None))), "host_control", key
        ),
    )


def _host_programs(scenario: Scenario, kind: str, record: bool = True) -> tuple[Callable, Callable]:
    """``start(keys)`` and ``control(inits, k, robot, contact, tilt, carry)`` of ``scenario``:
    :func:`_host_core` of its skeleton with its numbers bound."""
    skeleton, params = split(scenario)
    start, control = _host_core(skeleton, kind, bool(record))
    params = {k: jnp.asarray(v) for k, v in params.items()}
    return (
        lambda keys: start(keys, params),
        lambda init, k, robot, contact, tilt, carry: control(
            init, k, robot, contact, tilt, carry, params
        ),
    )


def _run_mujoco(
    scenario: Scenario,
    kind: str,
    keys: Array,
    record: bool,
    nthread: int | None,
    progress: Callable[[int], None] | None,
    lanes: int,
) -> tuple[TrialMetrics, StepRecord | None]:
    """The MuJoCo C loop. With ``lanes = 2`` the batch is split in two halves stepped in
    alternation, so that MuJoCo steps one half on its threads while XLA runs the (asynchronously
    dispatched) controller of the other: the two engines overlap instead of taking turns. Every
    trial sees exactly the same sequence of operations either way.

    Per lane and step the host does: read ``[x, y, v, theta]``, the contact flags and the
    bases' tilts off the batch's rows (NumPy views), dispatch the jitted controller, and
    write its ``(B, 4)`` output (wheel targets, next human position) into the rows before
    ``Batch.step``."""
    vstart, vcontrol = _host_programs(scenario, kind, bool(record))
    plant = scenario_plant(scenario, "mujoco", nthread)
    n_steps = scenario.simulation.num_steps
    every = segment_length(n_steps)
    size = keys.shape[0] // lanes
    n_robots = num_robots(scenario)
    wheel_cols = 2 * n_robots
    steppers = _steppers(hsr_model(scenario), nthread, size, lanes)
    inits, carries = [], []
    dtype = None
    for i, stepper in enumerate(steppers):
        init, carry, robot0, human0 = vstart(keys[i * size : (i + 1) * size])
        dtype = robot0.dtype
        inits.append(init)
        carries.append(carry)
        stepper.load(plant.reset(np.asarray(robot0, np.float64), np.asarray(human0, np.float64)))
    recs: list[list[StepRecord]] = [[] for _ in range(lanes)]

    def dispatch(i: int, k: int) -> Any:
        robot, contact = steppers[i].observe()
        tilt = steppers[i].tilt().astype(dtype)
        carries[i], inputs, rec = vcontrol(
            inits[i], np.int32(k), robot.astype(dtype), contact, tilt, carries[i]
        )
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
            steppers[i].step(
                inputs[:, :wheel_cols].reshape(size, n_robots, 2),
                inputs[:, wheel_cols:].reshape(size, -1, 2),
            )
            if not overlap and nxt_k < n_steps:
                pending = dispatch(nxt_i, nxt_k)
            if progress is not None and k == 0 and i == 0:
                progress(0)  # the first step is done: everything has compiled
        if progress is not None and (k + 1) % every == 0:
            progress(every)
    metrics = jax.tree.map(lambda *xs: jnp.concatenate(xs), *[(c[2], c[4]) for c in carries])
    if not record:
        return metrics, None
    fields = [
        np.concatenate(
            [np.stack([np.asarray(getattr(r, f)) for r in lane], axis=1) for lane in recs], axis=0
        )
        for f in StepRecord._fields
    ]
    return metrics, StepRecord(*fields)


def simulate(
    scenario: Scenario,
    keys: Array,
    backend: str = "unicycle",
    kind: str = "cbf",
    record: bool = True,
    nthread: int | None = None,
    segment_steps: int | None = None,
    progress: Callable[[int], None] | None = None,
    pipeline: bool | None = None,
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
        progress: called on the host with the number of steps every trial just advanced by
            (on ``"mujoco"`` also with 0 once the first step is done, when everything has
            compiled).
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
            raise ValueError(
                "segment_steps applies to the unicycle and mjx backends only, "
                f"got {segment_steps!r}"
            )
        b = int(keys.shape[0])
        wanted = pipeline if pipeline is not None else b >= PIPELINE_MIN_BATCH
        lanes = 2 if wanted and b % 2 == 0 else 1
        metrics, recs = _run_mujoco(scenario, kind, keys, record, nthread, progress, lanes)
    else:
        if nthread is not None or pipeline is not None:
            raise ValueError(
                "nthread and pipeline apply to the mujoco backend only, got "
                f"nthread={nthread!r}, pipeline={pipeline!r}"
            )
        metrics, recs = _run_fused(scenario, backend, kind, keys, record, segment_steps, progress)
    metrics, agents = jax.tree.map(np.asarray, metrics)
    recs = None if recs is None else jax.tree.map(np.asarray, recs)
    t = np.arange(scenario.simulation.num_steps) * scenario.simulation.dt
    return Rollout(metrics, recs, t, agents)


__all__ = [
    "BACKENDS",
    "BARRIER_NAMES",
    "Rollout",
    "StepRecord",
    "TrialInit",
    "TrialMetrics",
    "fused_start",
    "fused_step",
    "hsr_model",
    "segment_length",
    "simulate",
    "trial_init",
    "trial_keys",
]
