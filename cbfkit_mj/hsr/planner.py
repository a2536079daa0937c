"""The planned nominal input of the ``mppi_cbf`` controller kind: MPPI over the robot and the
estimated human.

:func:`hsr_planner` builds an MPPI planner (:func:`cbfkit_mj.planners.mppi_planner.mppi`) over
the same model as the CBF-QP (:func:`~cbfkit_mj.hsr.controller.joint_dynamics`: the dynamic
unicycle and the human walking on at the estimated velocity), with the scenario's ``[planner]``
settings and the trajectory cost (over the ``H + 1`` states of a rollout, plan step ``dt =
replan_every * simulation.dt``)::

    J = goal_weight * dt * sum_j |c_j - goal|^2 + terminal_weight * |c_H - goal|^2
      + speed_weight * dt * sum_j max(0, v_max - v_j)^2
      + barrier_weight * sum_j sum_i max(0, -h_i(x_j))^2        (h_ff and the corridor)

with ``c`` the base centre. The loop (:func:`~cbfkit_mj.hsr.trial_loop.controller_side`)
replans every ``planner.replan_every`` control steps (the plan advances one plan step per
replan) and holds the planned input in between; every control step the input is filtered by the
measurement-robust CBF-QP of ``robust_cbf`` (:func:`~cbfkit_mj.hsr.controller.make_controller`
with an external nominal), so the guarantee and the accounting are those of ``robust_cbf``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from cbfkit_mj.hsr.controller import (
    STATE_DIM,
    barrier_functions,
    control_limits,
    joint_dynamics,
)
from cbfkit_mj.hsr.geometry import base_centre
from cbfkit_mj.hsr.scenario import Scenario
from cbfkit_mj.planners.mppi_planner import MPPIConfig, mppi

Array = jax.Array

#: the barriers the rollouts are scored on (of :data:`~cbfkit_mj.hsr.controller.BARRIER_NAMES`)
PLANNED_BARRIERS = ("h_ff", "h_r1", "h_r2", "h_r3", "h_r4")


class HSRPlanner(NamedTuple):
    """``plan(plan (H, 2), t, x8 (8,), key) -> (u (2,), new_plan (H, 2), data)`` (the MPPI
    update; ``data["status"]``, ``data["cost_min"]``), ``initial_plan (H, 2)`` and
    ``replan_every`` (control steps)."""

    plan: Callable[..., tuple[Array, Array, dict[str, Array]]]
    initial_plan: Array
    replan_every: int


def plan_step(scenario: Scenario) -> float:
    """The plan's step [s]: ``planner.replan_every`` control steps (one plan step per replan)."""
    return scenario.planner.replan_every * scenario.simulation.dt


def hsr_cost(scenario: Scenario) -> Callable[[Array, Array, Array], Array]:
    """The trajectory cost ``cost(t0, xs (H + 1, 8), us (H, 2)) -> ()`` of the module docstring."""
    pl = scenario.planner
    dt = plan_step(scenario)
    goal = jnp.asarray(scenario.goal.position)
    v_max = scenario.robot.v_max
    funcs = barrier_functions(scenario)[: len(PLANNED_BARRIERS)]
    pad = 4  # x12 = [x8, eps_p = 0, eps_v = 0, u0 = 0]: the paper's h_ff (no tube) in rollouts

    def cost(t0: Array, xs: Array, us: Array) -> Array:
        del us
        dtype = xs.dtype
        c = jax.vmap(base_centre)(xs)
        d2 = jnp.sum((c - goal.astype(dtype)) ** 2, axis=-1)
        slow = jnp.maximum(v_max - xs[:, 2], 0.0) ** 2
        x12 = jnp.concatenate([xs, jnp.zeros((xs.shape[0], pad), dtype)], axis=1)
        ts = t0 + dt * jnp.arange(xs.shape[0], dtype=dtype)
        h = jnp.stack([jax.vmap(f)(ts, x12) for f in funcs], axis=-1)
        return (
            pl.goal_weight * dt * jnp.sum(d2)
            + pl.terminal_weight * d2[-1]
            + pl.speed_weight * dt * jnp.sum(slow)
            + pl.barrier_weight * jnp.sum(jnp.maximum(-h, 0.0) ** 2)
        )

    return cost


def hsr_planner(scenario: Scenario) -> HSRPlanner:
    """The MPPI planner of the ``mppi_cbf`` kind for ``scenario`` (see the module docstring)."""
    pl = scenario.planner
    config = MPPIConfig(
        num_samples=pl.samples,
        horizon=pl.horizon,
        temperature=pl.temperature,
        control_limits=tuple(float(v) for v in control_limits(scenario)),
        dt=plan_step(scenario),
        noise_std=pl.noise,
        zero_noise_sample=True,
    )
    planner = mppi(config, joint_dynamics(), hsr_cost(scenario))
    return HSRPlanner(planner.plan, planner.initial_plan, pl.replan_every)


def planner_carry(planner: HSRPlanner, dtype: Any) -> tuple[Array, Array]:
    """The loop's planner carry at ``t = 0``: ``(plan (H, 2), held input (2,))``."""
    return jnp.asarray(planner.initial_plan, dtype), jnp.zeros(2, dtype)


def planned_nominal(
    planner: HSRPlanner, carry: tuple[Array, Array], k: Array, t: Array, x8: Array, key: Array
) -> tuple[tuple[Array, Array], Array]:
    """The nominal input of control step ``k``: replanned (from the shifted plan) when ``k`` is a
    multiple of ``replan_every``, else the held one. ``k`` must be the same for every trial of a
    batch (it is: the loop steps all trials together), so the replan is a real branch under
    ``vmap``, not both sides computed. Returns the new carry and ``u_nom (2,)``."""
    plan, held = carry

    def replan(_: Any) -> tuple[Array, Array]:
        u, new_plan, _data = planner.plan(plan, t, x8[:STATE_DIM], key)
        return new_plan.astype(plan.dtype), u.astype(held.dtype)

    def hold(_: Any) -> tuple[Array, Array]:
        return plan, held

    plan, held = jax.lax.cond(k % planner.replan_every == 0, replan, hold, None)
    return (plan, held), held


def planner_key(sensor_key: Array, k: Array) -> Array:
    """The MPPI draw of control step ``k``: a stream of the trial's own, apart from its sensor's
    (``fold_in(fold_in(sensor_key, 2**31 - 1), k)``)."""
    return jax.random.fold_in(jax.random.fold_in(sensor_key, np.uint32(2**31 - 1)), k)


__all__ = [
    "PLANNED_BARRIERS",
    "HSRPlanner",
    "hsr_cost",
    "hsr_planner",
    "plan_step",
    "planned_nominal",
    "planner_carry",
    "planner_key",
]
