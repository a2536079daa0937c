"""The planned nominal input of the ``mpc_cbf`` controller kind: a linearised MPC with
discrete-time CBF constraints over the robot and the estimated human.

**Model.** The plan's state is the base centre's ``xc = [cx, cy, v, theta, xh, yh, vxh, vyh]``
(:func:`to_centre` of the loop's ``x8``; ``c = p + BASE_OFFSET e(theta)`` is a change of
coordinates, so the plan's cost and barriers read the centre directly): the dynamic unicycle of
the centre (:func:`centre_dynamics`, ``cdot = v e + d omega e_perp``, ``vdot = a``,
``thetadot = omega``) and the person walking on at the estimated constant velocity. One RK4
step of ``planner.mpc_step`` [s] per plan step (:func:`cbfkit_mj.planners.mpc.discrete_step`),
``planner.mpc_horizon`` steps.

**The QP** (:func:`cbfkit_mj.planners.mpc.mpc_qp`, dense over the ``2 N_p`` stacked inputs,
linearised with ``jax.jacfwd`` about the previous plan shifted by the replan period, or about
zero inputs at the first replan; ``c`` the centre, ``e_k`` and ``n_k`` the along- and
cross-track components of ``c_k - goal`` with respect to the start-goal direction ``theta_g``)::

    J = sum_{k=1}^{N_p} [w_g e_k^2 + w_c n_k^2 + w_s (v_k - v_max)^2 + w_h (theta_k - theta_g)^2]
      + w_N |c_N - goal|^2 + sum_k [r_a a_k^2 + r_w omega_k^2]
    s.t.  lin h_{k+1} >= (1 - gamma_h) lin h_k - s_h    (k = 0 .. N_p - 1, every barrier h)
          |a_k| <= a_max,  |omega_k| <= omega_max,  s_h >= 0  (cost rho s_h + s_h^2 / 2)

with the barriers (:func:`plan_barriers`): the person, ``|c - p_h| - (R + mpc_margin)`` on
the predicted positions of both (``R = scenario.safe_distance``), the corridor walls as
half-planes on the centre (moved in by the base radius and ``controller.corridor_margin``),
both at ``gamma_h = planner.mpc_gamma``, and the speed ``v_max - v``, ``v + v_max`` at
``gamma_h = 1`` (plain bounds on the predicted speed). Each is linearised about the
reference trajectory (:mod:`cbfkit_mj.planners.mpc`: conservative for the convex person
distance, exact for the affine walls and speed at the linearised state). The rows are soft
(one slack per barrier, ``rho = planner.mpc_slack_weight``, exact where the hard QP is
feasible with smaller multipliers), so every replan has a plan; qpax solves the QP in
:data:`QP_ITERATIONS` interior-point iterations, batched under ``vmap``.

**The loop** is that of ``mppi_cbf`` (:func:`~cbfkit_mj.hsr.planner.planned_nominal`): a
replan every ``planner.replan_every`` control steps, the plan's first input held in between,
and every control step the measurement-robust CBF-QP of ``robust_cbf`` filters it, so the
guarantee and the accounting are the QP's. The plan handed back is the solution shifted by
``replan_every dt / mpc_step`` plan steps (:func:`shift_plan`; the warm start).
The MPC is deterministic: the planner's key is unused.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from cbfkit_mj.hsr import constants as C
from cbfkit_mj.hsr.controller import STATE_DIM, control_limits
from cbfkit_mj.hsr.geometry import base_centre
from cbfkit_mj.hsr.planner import HSRPlanner
from cbfkit_mj.hsr.scenario import Scenario
from cbfkit_mj.planners.mpc import MPCConfig, mpc_planner

Array = jax.Array

#: qpax's interior-point iterations per plan (float32 runs all of them): in float32, 30 come
#: within about 1e-5 of quadprog's solution on typical plan QPs (the worst seen: 3e-4)
QP_ITERATIONS = 30
#: names of :func:`plan_barriers`, in order
PLAN_BARRIERS = ("person", "wall_xmin", "wall_xmax", "wall_ymin", "wall_ymax", "v_max", "v_min")


def to_centre(x8: Array) -> Array:
    """``x8 (8,)`` (axle midpoint ``[x, y, v, theta]`` and the person ``[xh, yh, vxh, vyh]``)
    -> ``xc (8,)`` with the base centre ``[cx, cy]`` in place of the axle midpoint [m]."""
    return x8.at[:2].set(base_centre(x8))


def centre_dynamics(offset: float = C.BASE_OFFSET) -> Callable[[Array], tuple[Array, Array]]:
    """``dynamics(xc (8,)) -> (f (8,), g (8, 2))`` of the centre state (module docstring):
    ``cdot = v e + offset omega (-sin, cos)``, ``vdot = a``, ``thetadot = omega``, the person
    at constant velocity; ``u = [a, omega]`` [m/s^2, rad/s]."""

    def dynamics(x: Array) -> tuple[Array, Array]:
        v, th = x[2], x[3]
        c, s = jnp.cos(th), jnp.sin(th)
        z = jnp.zeros_like(v)
        f = jnp.stack([v * c, v * s, z, z, x[6], x[7], z, z])
        one = jnp.ones_like(v)
        g_a = jnp.stack([z, z, one, z, z, z, z, z])
        g_w = jnp.stack([-offset * s, offset * c, z, one, z, z, z, z])
        return f, jnp.stack([g_a, g_w], axis=1)

    return dynamics


def plan_barriers(scenario: Scenario) -> tuple[Callable[[Array, Array], Array], ...]:
    """The plan's barriers ``h(t, xc (8,)) -> ()`` of :data:`PLAN_BARRIERS` (module docstring):
    the person distance [m] (safe distance ``R + planner.mpc_margin``), the four walls [m]
    and the speed limits [m/s]."""
    reach = scenario.safe_distance + scenario.planner.mpc_margin
    c = scenario.corridor
    m = C.BASE_RADIUS + scenario.controller.corridor_margin
    v_max = scenario.robot.v_max

    def person(t: Array, x: Array) -> Array:
        d = x[:2] - x[4:6]
        return jnp.sqrt(d @ d + 1e-9) - reach

    def wall(i: int, bound: float, sign: float) -> Callable[[Array, Array], Array]:
        return lambda t, x: sign * (x[i] - bound)

    return (
        person,
        wall(0, c.xmin + m, 1.0),
        wall(0, c.xmax - m, -1.0),
        wall(1, c.ymin + m, 1.0),
        wall(1, c.ymax - m, -1.0),
        lambda t, x: v_max - x[2],
        lambda t, x: v_max + x[2],
    )


def mpc_config(scenario: Scenario) -> MPCConfig:
    """The :class:`~cbfkit_mj.planners.mpc.MPCConfig` of the plan: ``planner.mpc_*``, the
    robot's input box and the goal (centre ``[gx, gy]``, speed ``v_max``, the start-goal
    direction ``theta_g``) as ``x_ref``; the position weight is ``mpc_goal_weight`` along and
    ``mpc_cross_weight`` across the start-goal line."""
    pl = scenario.planner
    lim = control_limits(scenario)
    gx, gy = scenario.goal.position
    sx, sy = scenario.robot.start[:2]
    heading = math.atan2(gy - sy, gx - sx) if (gx, gy) != (sx, sy) else scenario.robot.start[2]
    along = np.array([math.cos(heading), math.sin(heading)])
    across = np.array([-along[1], along[0]])
    Q = np.zeros((8, 8))
    Q[:2, :2] = pl.mpc_goal_weight * np.outer(along, along)
    Q[:2, :2] += pl.mpc_cross_weight * np.outer(across, across)
    Q[2, 2], Q[3, 3] = pl.mpc_speed_weight, pl.mpc_heading_weight
    QN = Q.copy()
    QN[:2, :2] += pl.mpc_terminal_weight * np.eye(2)
    return MPCConfig(
        horizon=pl.mpc_horizon,
        dt=pl.mpc_step,
        Q=Q,
        QN=QN,
        R=pl.mpc_input_weight,
        u_min=tuple(-lim),
        u_max=tuple(lim),
        gamma=(pl.mpc_gamma,) * 5 + (1.0, 1.0),  # the speed rows: plain bounds
        x_ref=(gx, gy, scenario.robot.v_max, heading, 0.0, 0.0, 0.0, 0.0),
        u_ref=(0.0, 0.0),
        iterations=pl.mpc_iterations,
        integrator="rk4",
        solver="qpax",
        max_iter=QP_ITERATIONS,
        slack_weight=pl.mpc_slack_weight,
    )


def plan_shift(scenario: Scenario) -> float:
    """Plan steps the warm start advances per replan: ``replan_every dt / mpc_step`` (may be
    fractional)."""
    pl = scenario.planner
    return pl.replan_every * scenario.simulation.dt / pl.mpc_step


def shift_plan(u_plan: Array, shift: float) -> Array:
    """The warm start ``(N_p, 2)``: the plan ``u_plan (N_p, 2)`` read ``shift`` plan steps later,
    linearly interpolated between neighbouring inputs, the last input held beyond the end."""
    n = u_plan.shape[0]
    i, w = int(np.floor(shift)), float(shift - np.floor(shift))
    lo = np.minimum(np.arange(n) + i, n - 1)
    hi = np.minimum(lo + 1, n - 1)
    return (1.0 - w) * u_plan[lo] + w * u_plan[hi]


def hsr_mpc_planner(scenario: Scenario) -> HSRPlanner:
    """The MPC planner of the ``mpc_cbf`` kind for ``scenario`` (see the module docstring), in
    the form of :class:`~cbfkit_mj.hsr.planner.HSRPlanner`: ``plan(plan (N_p, 2), t, x8 (8,),
    key) -> (u (2,), new_plan (N_p, 2), data)`` with ``data`` that of
    :func:`cbfkit_mj.planners.mpc.mpc_planner` (``u_plan``, ``x_pred`` in centre coordinates,
    ``h_pred (7, N_p + 1)``, ``objective``, ``status``, ``iterations``, ``residual``,
    ``slack (7,)``); the key is unused (the MPC is deterministic)."""
    config = mpc_config(scenario)
    solve = mpc_planner(config, centre_dynamics(), plan_barriers(scenario))
    n = config.horizon
    shift = plan_shift(scenario)
    heading = config.x_ref[3]

    def plan(
        u_plan: Array, t: Array, x8: Array, key: Array
    ) -> tuple[Array, Array, dict[str, Array]]:
        del key
        xc = to_centre(x8[:STATE_DIM])
        # theta within pi of the start-goal direction (the model and barriers are 2 pi periodic)
        xc = xc.at[3].set(heading + jnp.remainder(xc[3] - heading + jnp.pi, 2 * jnp.pi) - jnp.pi)
        u, data = solve(t, xc, u_plan)
        return u, shift_plan(data["u_plan"], shift), data

    initial = jnp.zeros((n, 2), jnp.float32)
    return HSRPlanner(plan, initial, scenario.planner.replan_every)


__all__ = [
    "PLAN_BARRIERS",
    "QP_ITERATIONS",
    "centre_dynamics",
    "hsr_mpc_planner",
    "mpc_config",
    "plan_barriers",
    "plan_shift",
    "shift_plan",
    "to_centre",
]
