"""Trajectory costs for MPPI (quadratic goal tracking, time to reach a goal, barrier penalties,
STL robustness), the CBF-QP safety filter of MPPI-CBF (:func:`cbf_qp_filter`) and its
closed-form approximation for the rollouts (:func:`cbf_projection_filter`).

A *trajectory cost* is a pure function ``cost(t0, xs, us) -> ()`` of one rollout:

- ``t0: ()`` [s] the time of ``xs[0]``,
- ``xs: (H + 1, n)`` the states, ``xs[0]`` the current state and ``xs[k]`` the state after ``k``
  planning steps of ``dt`` seconds,
- ``us: (H, m)`` the inputs, ``us[k]`` held over ``[t0 + k dt, t0 + (k + 1) dt)``.

Costs are sums over the steps of the horizon (discrete time, no factor ``dt``), so a cost in the
form of :func:`trajectory_cost` with quadratic terms is the finite-horizon LQR cost of the
discretised system. Terms are added with :func:`sum_costs`. Every factory checks its arguments
once (``ValueError`` naming the argument and the value) and returns a ``jit``/``vmap``-able
function.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from cbfkit_mj import _validate, stl
from cbfkit_mj.certificates.package import CertificateCollection
from cbfkit_mj.controllers.cbf_clf_qp import build_qp_controller, evaluate_certificates

Array = jax.Array
StageCost = Callable[[Array, Array], Array]
TerminalCost = Callable[[Array], Array]
TrajectoryCost = Callable[[Array, Array, Array], Array]


def _weight_matrix(name: str, w: Any, size: int) -> np.ndarray:
    """``(size,)`` diagonal or ``(size, size)`` symmetric positive semidefinite weight."""
    arr = _validate.as_array(name, w)
    if arr.shape == (size,):
        arr = np.diag(arr)
    if arr.shape != (size, size):
        raise ValueError(
            f"{name} must have shape ({size},) (a diagonal) or ({size}, {size}), "
            f"got shape {arr.shape}"
        )
    if not np.allclose(arr, arr.T, rtol=1e-6, atol=1e-9):
        raise ValueError(f"{name} must be symmetric, got {arr.tolist()}")
    eig = np.linalg.eigvalsh(arr)
    if eig[0] < -1e-9 * max(1.0, abs(eig[-1])):
        raise ValueError(f"{name} must be positive semidefinite, got eigenvalues {eig.tolist()}")
    return arr


def _input_weight(r: Any) -> np.ndarray:
    """``r``: an ``(m,)`` diagonal or ``(m, m)`` PSD input weight (``m >= 1``, read from ``r``)
    -> ``(m, m)``."""
    r_arr = _validate.as_array("r", r)
    m = r_arr.shape[0] if r_arr.ndim >= 1 else 0
    if m < 1:
        raise ValueError(f"r must have shape (m,) or (m, m) with m >= 1, got shape {r_arr.shape}")
    return _weight_matrix("r", r_arr, m)


def quadratic_stage_cost(q: Any, r: Any, x_goal: Any, u_ref: Any = None) -> StageCost:
    """``l(x (n,), u (m,)) = (x - x_goal)' Q (x - x_goal) + (u - u_ref)' R (u - u_ref)``.

    ``q``: ``(n,)`` diagonal or ``(n, n)`` PSD weight; ``r``: ``(m,)`` or ``(m, m)`` PSD weight;
    ``x_goal: (n,)``; ``u_ref: (m,)`` (default zeros). Units: those of ``Q`` times the squared
    state error.
    """
    xg = _validate.as_array("x_goal", x_goal, shape=("n",))
    qm = _weight_matrix("q", q, xg.size)
    rm = _input_weight(r)
    m = rm.shape[0]
    ur = np.zeros(m) if u_ref is None else _validate.as_array("u_ref", u_ref, shape=(m,))
    qj, rj, xgj, urj = (jnp.asarray(a) for a in (qm, rm, xg, ur))

    def stage(x: Array, u: Array) -> Array:
        dx = x - xgj.astype(x.dtype)
        du = u - urj.astype(u.dtype)
        return dx @ (qj.astype(x.dtype) @ dx) + du @ (rj.astype(u.dtype) @ du)

    return stage


def quadratic_terminal_cost(q_final: Any, x_goal: Any) -> TerminalCost:
    """``phi(x (n,)) = (x - x_goal)' Q_f (x - x_goal)``; ``q_final``: ``(n,)`` or ``(n, n)`` PSD."""
    xg = _validate.as_array("x_goal", x_goal, shape=("n",))
    qm = jnp.asarray(_weight_matrix("q_final", q_final, xg.size))
    xgj = jnp.asarray(xg)

    def terminal(x: Array) -> Array:
        dx = x - xgj.astype(x.dtype)
        return dx @ (qm.astype(x.dtype) @ dx)

    return terminal


def trajectory_cost(
    stage_cost: StageCost, terminal_cost: TerminalCost | None = None
) -> TrajectoryCost:
    """``J(t0, xs, us) = sum_{k < H} l(xs[k], us[k]) + phi(xs[H])`` (``phi = 0`` if None).

    ``stage_cost(x (n,), u (m,)) -> ()``, ``terminal_cost(x (n,)) -> ()``.
    """
    if not callable(stage_cost):
        raise ValueError(f"stage_cost must be callable (x, u) -> (), got {stage_cost!r}")
    if terminal_cost is not None and not callable(terminal_cost):
        raise ValueError(f"terminal_cost must be callable x -> () or None, got {terminal_cost!r}")

    def cost(t0: Array, xs: Array, us: Array) -> Array:
        run = jnp.sum(jax.vmap(stage_cost)(xs[:-1], us))
        if terminal_cost is None:
            return run
        return run + terminal_cost(xs[-1])

    return cost


def goal_tracking_cost(
    x_goal: Any, q: Any, r: Any, q_final: Any = None, u_ref: Any = None
) -> TrajectoryCost:
    """Quadratic goal tracking: :func:`trajectory_cost` of :func:`quadratic_stage_cost`
    ``(q, r, x_goal, u_ref)`` and :func:`quadratic_terminal_cost` ``(q_final, x_goal)`` (no
    terminal term if ``q_final`` is None)."""
    stage = quadratic_stage_cost(q, r, x_goal, u_ref)
    terminal = None if q_final is None else quadratic_terminal_cost(q_final, x_goal)
    return trajectory_cost(stage, terminal)


def first_passage_cost(
    distance: Callable[[Array], Array],
    goal_radius: float,
    distance_weight: float = 1.0,
    time_weight: float = 0.0,
    terminal_weight: float = 0.0,
    r: Any = None,
    hold_weight: float = 0.0,
) -> TrajectoryCost:
    """Time-to-reach cost of a reach task: the rollout pays until it first enters the goal set
    ``distance(x) <= goal_radius`` and nothing after::

        J = sum_{k < H} [k < k*] (distance_weight d_k + time_weight)
          + sum_{k < H} [k >= k*] hold_weight d_k
          + [k* > H] terminal_weight d_H  +  sum_{k < H} u_k' R u_k

    ``d_k = distance(xs[k])`` [m], ``k*`` the first ``k`` with ``d_k <= goal_radius`` (``H + 1``
    if none). ``time_weight`` [cost per planning step] counts the steps before arrival (minimum
    time); ``distance_weight`` [cost per m per step] adds the distance still to go at each of them
    (at a bounded speed, a lower bound on the time to go), which ranks the rollouts that do not
    arrive within the horizon; ``terminal_weight`` [cost per m] charges the distance left at the
    horizon's end when the rollout has not arrived. Unlike a tracking cost, the goal need not be
    reached at rest: with ``hold_weight = 0`` a rollout that passes through the goal set at full
    speed is not charged for leaving it again, so the plan does not brake for the goal; a small
    ``hold_weight`` [cost per m per step after the arrival], well below ``distance_weight``,
    keeps the system near the goal afterwards at little cost in arrival time. ``r``: ``(m,)``
    diagonal or ``(m, m)`` PSD input weight (default none).

    ``distance(x (n,)) -> ()`` is any distance to the goal, e.g. the Euclidean distance of the
    position; ``goal_radius > 0`` [m]; weights ``>= 0``.
    """
    if not callable(distance):
        raise ValueError(f"distance must be callable x -> (), got {distance!r}")
    rg = _validate.positive("goal_radius", goal_radius)
    wd = _validate.nonnegative("distance_weight", distance_weight)
    wt = _validate.nonnegative("time_weight", time_weight)
    wf = _validate.nonnegative("terminal_weight", terminal_weight)
    wh = _validate.nonnegative("hold_weight", hold_weight)
    rm = None if r is None else jnp.asarray(_input_weight(r))

    def cost(t0: Array, xs: Array, us: Array) -> Array:
        d = jax.vmap(distance)(xs).astype(xs.dtype)
        if d.shape != (xs.shape[0],):
            raise ValueError(f"distance must return a scalar per state, got shape {d.shape[1:]}")
        arrived = jnp.cumsum((d <= rg).astype(jnp.int32)) > 0  # (H + 1,): at or after k*
        run = jnp.sum(jnp.where(arrived[:-1], wh * d[:-1], wd * d[:-1] + wt))
        total = run + jnp.where(arrived[-1], 0.0, wf * d[-1])
        if rm is not None:
            if us.shape[-1] != rm.shape[0]:
                raise ValueError(f"r is ({rm.shape[0]}, {rm.shape[0]}), the inputs are {us.shape}")
            total = total + jnp.einsum("hm,mn,hn->", us, rm.astype(us.dtype), us)
        return total

    return cost


def sum_costs(*costs: TrajectoryCost) -> TrajectoryCost:
    """The sum of trajectory costs ``(t0, xs, us) -> ()`` (at least one)."""
    if not costs:
        raise ValueError("sum_costs needs at least one trajectory cost, got none")
    for i, c in enumerate(costs):
        if not callable(c):
            raise ValueError(f"costs[{i}] must be callable (t0, xs, us) -> (), got {c!r}")

    def cost(t0: Array, xs: Array, us: Array) -> Array:
        total = costs[0](t0, xs, us)
        for c in costs[1:]:
            total = total + c(t0, xs, us)
        return total

    return cost


def barrier_functions(barriers: Any) -> tuple[Callable[[Array, Array], Array], ...]:
    """The barrier functions ``h(t, x) -> ()`` of a
    :class:`~cbfkit_mj.certificates.CertificateCollection`, one callable, or a sequence of them."""
    if isinstance(barriers, CertificateCollection):
        fns = tuple(barriers.functions)
    elif callable(barriers):
        fns = (barriers,)
    elif isinstance(barriers, Sequence):
        fns = tuple(barriers)
    else:
        raise ValueError(
            "barriers must be a CertificateCollection, a callable h(t, x) or a sequence of them, "
            f"got {type(barriers).__name__}"
        )
    if not fns:
        raise ValueError("barriers must hold at least one barrier h(t, x), got none")
    for i, h in enumerate(fns):
        if not callable(h):
            raise ValueError(f"barriers[{i}] must be callable h(t, x) -> (), got {h!r}")
    return fns


def barrier_values(barriers: Any, dt: float) -> Callable[[Array, Array], Array]:
    """``values(t0, xs (H + 1, n)) -> (H + 1, k)``: every barrier at ``(t0 + j dt, xs[j])``."""
    fns = barrier_functions(barriers)
    dt = _validate.positive("dt", dt)

    def values(t0: Array, xs: Array) -> Array:
        ts = t0 + dt * jnp.arange(xs.shape[0], dtype=xs.dtype)
        return jnp.stack([jax.vmap(h)(ts, xs) for h in fns], axis=-1).astype(xs.dtype)

    return values


def barrier_cost(
    barriers: Any,
    dt: float,
    gamma: float = 0.2,
    violation_weight: float = 1e3,
    condition_weight: float = 1e2,
    crash_cost: float = 0.0,
) -> TrajectoryCost:
    """Penalty on the rollout's barrier values ``h_i(t_j, x_j)`` (safe set ``h >= 0``)::

        J = violation_weight * sum_{i, j} max(0, -h_i(x_j))
          + condition_weight * sum_{i, j < H} max(0, (1 - gamma) h_i(x_j) - h_i(x_{j+1}))
          + crash_cost * [any h_i(x_j) < 0]

    the second term is the violation of the discrete-time CBF condition
    ``h(x_{j+1}) >= (1 - gamma) h(x_j)``, ``gamma`` in ``(0, 1]`` per planning step of ``dt``
    seconds (one value, or one per barrier ``(k,)``). The current state ``xs[0]`` is included
    (the same for every sample).

    ``barriers``: see :func:`barrier_functions`; weights ``>= 0``, units of the cost per unit of
    ``h``.
    """
    values = barrier_values(barriers, dt)
    k = len(barrier_functions(barriers))
    g_arr = (
        np.broadcast_to(_validate.as_array("gamma", gamma), (k,))
        if np.ndim(gamma) == 0
        else (_validate.as_array("gamma", gamma, shape=(k,)))
    )
    if not np.all((g_arr > 0.0) & (g_arr <= 1.0)):
        raise ValueError(f"gamma must be in (0, 1], got {gamma!r}")
    g = jnp.asarray(g_arr)
    wv = _validate.nonnegative("violation_weight", violation_weight)
    wc = _validate.nonnegative("condition_weight", condition_weight)
    wk = _validate.nonnegative("crash_cost", crash_cost)

    def cost(t0: Array, xs: Array, us: Array) -> Array:
        h = values(t0, xs)
        violation = jnp.sum(jnp.maximum(-h, 0.0))
        condition = jnp.sum(jnp.maximum((1.0 - g.astype(h.dtype)) * h[:-1] - h[1:], 0.0))
        crash = jnp.any(h < 0).astype(xs.dtype)
        return wv * violation + wc * condition + wk * crash

    return cost


Signals = Callable[[Array, Array], dict[str, Array]]


def stl_cost(
    formula: stl.Formula, signals: Signals, dt: float, weight: float = 1.0
) -> TrajectoryCost:
    """``J = -weight * rho_phi(signals(xs, us))[0]``: the negated STL robustness of the rollout.

    ``formula``: a :mod:`cbfkit_mj.stl` formula (intervals in seconds); ``signals(xs (H + 1, n),
    us (H, m)) -> {name: (H + 1,)}`` the signals the formula reads, sampled every ``dt`` [s] (the
    planning step); ``weight > 0``. A rollout that satisfies ``phi`` has ``J <= 0``.
    """
    if not callable(signals):
        raise ValueError(
            f"signals must be callable (xs, us) -> {{name: (H + 1,)}}, got {signals!r}"
        )
    dt = _validate.positive("dt", dt)
    w = _validate.positive("weight", weight)
    names = stl.signal_names(formula)  # also checks that formula is a formula

    def cost(t0: Array, xs: Array, us: Array) -> Array:
        sig = signals(xs, us)
        missing = sorted(names - set(sig))
        if missing:
            raise ValueError(
                f"signals must return the formula's signals {missing}, got {sorted(sig)}"
            )
        for name in names:
            if jnp.shape(sig[name]) != (xs.shape[0],):
                raise ValueError(
                    f"signal {name!r} must have shape ({xs.shape[0]},) (H + 1), got "
                    f"{jnp.shape(sig[name])}"
                )
        return -w * stl.robustness(formula, sig, dt)[0].astype(xs.dtype)

    return cost


def cbf_qp_filter(
    control_limits: Any,
    dynamics: Callable,
    barriers: Any,
    p_mat: Any = None,
    solver: str = "auto",
) -> Callable:
    """The core's CBF-QP (:func:`cbfkit_mj.controllers.build_qp_controller`) as a filter
    ``(t, x (n,), u_nom (m,)) -> (u (m,), data)``: the safe input closest to ``u_nom`` in the
    ``p_mat`` norm. ``barriers``: a ``CertificateCollection`` of relative-degree-one barriers.

    ``data``: ``qp_status ()`` int32 (the QP's status: ``SOLVED``, ``INFEASIBLE``,
    ``INVALID_INPUT``) and ``h (k,)`` the barrier values at ``x``.
    """
    # built once with a placeholder nominal to check every argument at setup
    build_qp_controller(
        control_limits, lambda t, x: x, dynamics, barriers, p_mat=p_mat, solver=solver
    )

    def filt(t: Any, x: Array, u_nom: Array) -> tuple[Array, dict[str, Array]]:
        qp = build_qp_controller(
            control_limits, lambda tt, xx: u_nom, dynamics, barriers, p_mat=p_mat, solver=solver
        )
        u, data = qp(t, x)
        return u, {"qp_status": data["status"], "h": data["h"]}

    return filt


def cbf_projection_filter(
    control_limits: Any,
    dynamics: Callable,
    barriers: Any,
    p_mat: Any = None,
) -> Callable:
    """A closed-form approximation of :func:`cbf_qp_filter` for use inside MPPI rollouts:
    ``(t, x (n,), u (m,)) -> u (m,)``.

    Each barrier row ``i`` of the CBF-QP (``L_g h_i u + b_i >= 0``, ``b_i = L_f h_i + dh_i/dt +
    alpha_i(h_i)``, the rows of :func:`cbf_qp_filter`) is enforced in turn by the projection in
    the ``p_mat`` norm onto its half-space::

        u <- u + max(0, -(L_g h_i u + b_i)) / (a_i' P^-1 a_i) P^-1 a_i,     a_i = L_g h_i'

    (rows with ``L_g h_i = 0`` left out), then ``u`` is clipped to ``|u_j| <= control_limits_j``.
    This is the QP's solution when at most one row is active and the clip does not bind (e.g. a
    speed limit ``v_max^2 - v^2`` on an acceleration input: ``a <= alpha (v_max^2 - v^2) / (2
    v)``); with several active rows it is one pass of sequential projections, an approximation.
    It costs one evaluation of the barriers and no solve, which is what lets every rollout step
    use it; the input applied to the plant still goes through the QP.

    ``barriers``: a ``CertificateCollection`` of relative-degree-one barriers; ``p_mat``:
    ``(m, m)`` positive definite (default identity); ``dynamics(x) -> (f, g)``.
    """
    if not isinstance(barriers, CertificateCollection):
        raise ValueError(
            "barriers must be a CertificateCollection of relative-degree-one barriers, got "
            f"{type(barriers).__name__}"
        )
    # built once with a placeholder nominal to check every argument at setup
    build_qp_controller(control_limits, lambda t, x: x, dynamics, barriers, p_mat=p_mat)
    lim = _validate.as_array("control_limits", control_limits, shape=(None,), finite=False)
    m = lim.size
    pm = np.eye(m) if p_mat is None else _validate.as_array("p_mat", p_mat, shape=(m, m))
    pinv = jnp.asarray(np.linalg.inv(pm))
    lim_j = jnp.asarray(lim)
    k = len(barriers.functions)

    def filt(t: Any, x: Array, u: Array) -> Array:
        dtype = x.dtype
        f, g = dynamics(x)
        rows = evaluate_certificates(barriers, jnp.asarray(t, dtype), x, f, g)
        b = rows.lf + rows.cond
        pi = pinv.astype(dtype)
        u = jnp.asarray(u, dtype)
        for i in range(k):
            a = rows.lg[i]
            pa = pi @ a
            den = a @ pa
            ok = den > 1e-12
            step = jnp.maximum(-(a @ u + b[i]), 0.0) / jnp.where(ok, den, 1.0)
            u = u + jnp.where(ok, step, 0.0) * pa
        return jnp.clip(u, -lim_j.astype(dtype), lim_j.astype(dtype))

    return filt


__all__ = [
    "quadratic_stage_cost",
    "quadratic_terminal_cost",
    "trajectory_cost",
    "goal_tracking_cost",
    "first_passage_cost",
    "sum_costs",
    "barrier_functions",
    "barrier_values",
    "barrier_cost",
    "stl_cost",
    "cbf_qp_filter",
    "cbf_projection_filter",
]
