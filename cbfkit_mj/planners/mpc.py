"""Linear(ised) model-predictive control with discrete-time CBF constraints (MPC-CBF).

**Model.** A discrete step ``x_{k+1} = F(x_k, u_k)``: one Runge-Kutta-4 (or Euler) step of
length ``dt`` [s] of a control-affine model ``xdot = f(x) + g(x) u`` of
:mod:`cbfkit_mj.systems` with the input held (:func:`discrete_step`), or a given discrete
linear model ``x_{k+1} = A x_k + B u_k (+ c)`` (:func:`linear_step`). ``F`` is linearised with
``jax.jacfwd`` about a reference trajectory ``(xbar_k, ubar_k)``: the rollout of ``F`` from the
current state under reference inputs (the warm start, or ``u_ref`` held), so the predicted
trajectory is ``x_k = xbar_k + Gamma_k (U - Ubar)`` (a time-varying linear model, affine in the
stacked inputs ``U = [u_0, ..., u_{N-1}]`` (N m,)).

**The QP** over ``U`` (``N m`` variables), dense ("condensed": the states are eliminated)::

    J(U) = sum_{k=1}^{N-1} e_k'Q e_k + e_N'QN e_N + sum_{k=0}^{N-1} (u_k - u_ref)'R(u_k - u_ref)
         = 1/2 U'PU + q'U + const,        e_k = x_k - x_ref
    s.t.  lin_{k+1}(U) >= (1 - gamma) lin_k(U)      k = 0..N-1, every barrier h
          u_min <= u_k <= u_max

with ``lin_k(U) = h(t_k, xbar_k) + dh/dx(t_k, xbar_k) (x_k(U) - xbar_k)`` the barrier
linearised about the reference trajectory (``lin_0 = h(t, x_0)``: the current state is fixed),
``t_k = t + k dt``. Rows: ``G U <= h`` with ``N`` rows per barrier (:func:`mpc_qp` builds
``(P, q, G, h, lb, ub)``). The QP is solved by :func:`cbfkit_mj.qp.solve_qp` (default
``"qpax"``, an interior point for any size; jit/vmap-able).

**What is exact and what is approximate.**

- Exact: for a linear model (given ``(A, B)``, or a system such as the double integrator whose
  RK4 step is its exact flow) the prediction is the model's; for a barrier affine in ``x``
  (:func:`~cbfkit_mj.certificates.half_plane`) the rows are the discrete CBF condition
  ``h(x_{k+1}) >= (1 - gamma) h(x_k)`` itself.
- Conservative: for a barrier convex in ``x`` (a circle ``|p - c|^2 - r^2``) the linearisation
  lies below ``h``, so the rows give ``h(x_k) >= lin_k >= (1 - gamma)^k h(x_0) >= 0`` along the
  predicted trajectory (the discrete CBF decay bound, not the one-step condition between
  consecutive true values); with an exact model the applied first input keeps the true next
  state's barrier at least ``(1 - gamma) h(x_0)``.
- Approximate: for a nonlinear model the prediction is first-order accurate about the reference
  trajectory (``iterations > 1`` re-linearises about the last solution: sequential QP); for a
  non-convex barrier the rows are first-order accurate.

**Infeasible QPs.** The backend's fallback (the box-feasible ``U`` of least worst row
violation, :mod:`cbfkit_mj.qp`) is applied and ``status = INFEASIBLE``; non-finite data gives
``u_ref`` clipped to the box and ``status = INVALID_INPUT``. The controller never returns NaN.

**Soft rows** (``slack_weight = rho``, qpax only): barrier ``i``'s ``N`` rows share one slack
``s_i >= 0``, ``G_i U - s_i <= h_i``, at the cost ``rho s_i + s_i^2 / 2``. The QP is always
feasible; where the hard one is feasible and each barrier's multipliers sum below ``rho`` (an
exact penalty) the solution is the hard one. One interior-point run and no fallback solve
(under ``vmap`` a fallback is computed in every lane); ``status = INFEASIBLE`` where ``U``
breaks a hard row beyond the tolerance (the least-penalty relaxation).

Shapes: ``n`` states, ``m`` inputs, ``N`` horizon, ``b`` barriers. Units SI.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import qpax
from jax.scipy.linalg import block_diag

from cbfkit_mj import _validate
from cbfkit_mj.certificates.package import CertificateCollection, check_certificate
from cbfkit_mj.planners.mpc_config import INTEGRATORS, MPCConfig
from cbfkit_mj.qp import INFEASIBLE, INVALID_INPUT, SOLVED, QPStatus, solve_qp
from cbfkit_mj.qp.iterative import feasibility_tolerance
from cbfkit_mj.qp.qpax_backend import solve_qpax
from cbfkit_mj.qp.status import constraint_violation

Array = jax.Array
Step = Callable[[Array, Array], Array]


def discrete_step(
    dynamics: Callable[[Array], tuple[Array, Array]], dt: float, integrator: str = "rk4"
) -> Step:
    """``step(x (n,), u (m,)) -> x_next (n,)``: one RK4 (or Euler) step of ``dt`` [s] of
    ``xdot = f(x) + g(x) u`` with ``u`` held."""
    dt = _validate.positive("dt", dt)
    _validate.one_of("integrator", integrator, INTEGRATORS)

    def field(x: Array, u: Array) -> Array:
        f, g = dynamics(x)
        return f + g @ u

    def step(x: Array, u: Array) -> Array:
        k1 = field(x, u)
        if integrator == "euler":
            return x + dt * k1
        k2 = field(x + 0.5 * dt * k1, u)
        k3 = field(x + 0.5 * dt * k2, u)
        k4 = field(x + dt * k3, u)
        return x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)

    return step


def linear_step(A: Any, B: Any, c: Any = None) -> Step:
    """``step(x, u) = A x + B u + c`` for a discrete linear model ``A (n, n)``, ``B (n, m)``,
    ``c (n,)`` (default 0)."""
    a = _validate.as_array("A", A, shape=("n", "n"))
    if a.shape[0] != a.shape[1]:
        raise ValueError(f"A must be square (n, n), got shape {a.shape}")
    b = _validate.as_array("B", B, shape=(a.shape[0], "m"))
    cc = np.zeros(a.shape[0]) if c is None else _validate.as_array("c", c, shape=(a.shape[0],))
    aj, bj, cj = jnp.asarray(a), jnp.asarray(b), jnp.asarray(cc)

    def step(x: Array, u: Array) -> Array:
        return aj.astype(x.dtype) @ x + bj.astype(x.dtype) @ u + cj.astype(x.dtype)

    return step


def shift_inputs(U: Array) -> Array:
    """Warm start for the next step: ``U (N, m)`` advanced by one step, the last input held."""
    return jnp.concatenate([U[1:], U[-1:]], axis=0)


class MPCQP(NamedTuple):
    """The condensed QP ``min 1/2 U'PU + q'U + const  s.t.  G U <= h, lb <= U <= ub`` and its
    linearisation: ``P (Nm, Nm)``, ``q (Nm,)``, ``G (bN, Nm)``, ``h (bN,)`` (rows of barrier
    ``i`` at ``i N .. i N + N - 1``), ``lb, ub (Nm,)``, ``const ()``, the reference trajectory
    ``x_bar (N+1, n)`` under ``u_bar (N, m)``, the sensitivities ``gamma_mat (N, n, Nm)``
    (``x_{k+1} = x_bar_{k+1} + gamma_mat[k] (U - u_bar.ravel())``)."""

    P: Array
    q: Array
    G: Array
    h: Array
    lb: Array
    ub: Array
    const: Array
    x_bar: Array
    u_bar: Array
    gamma_mat: Array


def _sensitivities(A: Array, B: Array) -> Array:
    """``Gamma (N, n, N m)``: ``dx_{k+1}/dU`` of ``dx_{k+1} = A_k dx_k + B_k du_k``, dx_0 = 0."""
    N, n, m = B.shape

    def body(M, k):
        M = A[k] @ M
        M = jax.lax.dynamic_update_slice(M, B[k], (0, k * m))
        return M, M

    _, gam = jax.lax.scan(body, jnp.zeros((n, N * m), B.dtype), jnp.arange(N))
    return gam


def predict(qp: MPCQP, U: Array) -> Array:
    """Predicted trajectory ``(N+1, n)`` of the linearised model under ``U (N m,)``."""
    du = U - qp.u_bar.reshape(-1)
    return jnp.concatenate([qp.x_bar[:1], qp.x_bar[1:] + qp.gamma_mat @ du], axis=0)


def mpc_qp(
    config: MPCConfig,
    step: Step,
    barriers: Sequence[Callable[[Array, Array], Array]],
    t: Any,
    x: Array,
    u_bar: Array | None = None,
) -> MPCQP:
    """Build the condensed QP of the module docstring at time ``t`` [s] and state ``x (n,)``,
    linearised about the rollout of ``step`` under ``u_bar (N, m)`` (default ``u_ref`` held).
    Pure and jit/vmap-able (``config``, ``step`` and ``barriers`` are static)."""
    N, m = config.horizon, config.m
    dtype = x.dtype
    if u_bar is None:
        u_bar = jnp.tile(jnp.asarray(config.u_ref, dtype), (N, 1))
    u_bar = jnp.asarray(u_bar, dtype).reshape(N, m)
    t = jnp.asarray(t, dtype)

    def roll(xk, uk):
        xn = step(xk, uk)
        return xn, xk

    x_last, xs = jax.lax.scan(roll, x, u_bar)
    x_bar = jnp.concatenate([xs, x_last[None]], axis=0)
    A, B = jax.vmap(jax.jacfwd(step, argnums=(0, 1)))(xs, u_bar)
    gmat = _sensitivities(A.astype(dtype), B.astype(dtype))  # (N, n, Nm)
    Q, R, QN = (jnp.asarray(a, dtype) for a in (config.Q, config.R, config.QN))
    W = jnp.concatenate([jnp.tile(Q, (N - 1, 1, 1)), QN[None]], axis=0)  # (N, n, n)
    xr = jnp.asarray(config.x_ref, dtype)
    ur = jnp.tile(jnp.asarray(config.u_ref, dtype), N)
    ub_flat = u_bar.reshape(-1)
    d = x_bar[1:] - gmat @ ub_flat - xr  # (N, n): e_k = d_k + Gamma_k U
    WG = jnp.einsum("kij,kjp->kip", W, gmat)
    Rb = jnp.kron(jnp.eye(N, dtype=dtype), R)
    P = 2.0 * (jnp.einsum("kip,kiq->pq", gmat, WG) + Rb)
    P = 0.5 * (P + P.T)
    q = 2.0 * (jnp.einsum("kip,ki->p", WG, d) - Rb @ ur)
    const = jnp.einsum("ki,kij,kj->", d, W, d) + ur @ Rb @ ur
    rows, rhs = [], []
    ts = t + config.dt * jnp.arange(N + 1, dtype=dtype)
    for i, h in enumerate(barriers):
        gam = config.gamma[i] if isinstance(config.gamma, tuple) else config.gamma
        hv = jax.vmap(h)(ts, x_bar).astype(dtype)  # (N+1,)
        dh = jax.vmap(jax.grad(h, argnums=1))(ts, x_bar).astype(dtype)  # (N+1, n)
        c = jnp.concatenate(
            [jnp.zeros((1, N * m), dtype), jnp.einsum("ki,kip->kp", dh[1:], gmat)], axis=0
        )
        row = (1.0 - gam) * c[:-1] - c[1:]
        rows.append(row)
        rhs.append(hv[1:] - (1.0 - gam) * hv[:-1] + row @ ub_flat)
    G = jnp.concatenate(rows, 0) if rows else jnp.zeros((0, N * m), dtype)
    hh = jnp.concatenate(rhs, 0) if rhs else jnp.zeros((0,), dtype)
    lb = jnp.tile(jnp.asarray(config.u_min, dtype), N)
    ub = jnp.tile(jnp.asarray(config.u_max, dtype), N)
    return MPCQP(P, q, G, hh, lb, ub, const, x_bar, u_bar, gmat)


def solve_mpc_qp(config: MPCConfig, qp: MPCQP, b: int) -> tuple[Array, Any, Array]:
    """Solve ``qp`` (``b`` barriers, ``N`` rows each) as ``config`` says: ``(U (N m,),
    QPStatus, slack (b,))``; hard rows (``slack`` zeros) by :func:`cbfkit_mj.qp.solve_qp`, or
    with ``config.max_iter`` by qpax at that cap; soft rows (``config.slack_weight``) by one
    qpax run over ``[U, s]`` (module docstring)."""
    dtype = qp.P.dtype
    if config.slack_weight is None:
        if config.max_iter is None:
            U, st = solve_qp(qp.P, qp.q, qp.G, qp.h, qp.lb, qp.ub, backend=config.solver)
        else:
            U, st = solve_qpax(qp.P, qp.q, qp.G, qp.h, qp.lb, qp.ub, max_iter=config.max_iter)
        return U, st, jnp.zeros((b,), dtype)
    nu, N = qp.P.shape[0], config.horizon
    rho = jnp.asarray(config.slack_weight, dtype)
    eye, zero, ones = jnp.eye(nu, dtype=dtype), jnp.zeros((nu, b), dtype), jnp.ones((N, 1), dtype)
    P = block_diag(qp.P, jnp.eye(b, dtype=dtype))
    q = jnp.concatenate([qp.q, jnp.full((b,), rho, dtype)])
    A = jnp.block(  # G U - s <= h (s shared by a barrier's N rows), the box, s >= 0
        [
            [qp.G, -jnp.kron(jnp.eye(b, dtype=dtype), ones)],
            [eye, zero],
            [-eye, zero],
            [zero.T, -jnp.eye(b, dtype=dtype)],
        ]
    )
    rhs = jnp.concatenate([qp.h, qp.ub, -qp.lb, jnp.zeros((b,), dtype)])
    tol = 1e-5 if dtype == jnp.float32 else 1e-9  # qpax's defaults (cbfkit_mj.qp.qpax_backend)
    x, *_, iters = qpax.solve_qp(
        P,
        q,
        jnp.zeros((0, nu + b), dtype),
        jnp.zeros((0,), dtype),
        A,
        rhs,
        solver_tol=tol,
        max_iter=100 if config.max_iter is None else config.max_iter,
    )
    x = jnp.where(jnp.isfinite(x), x, 0.0)
    U = jnp.clip(x[:nu], qp.lb, qp.ub)
    r = constraint_violation(U, qp.G, qp.h, qp.lb, qp.ub)
    ok = r <= feasibility_tolerance(qp.G, qp.h, qp.lb, qp.ub, 10 * tol)
    status = jnp.where(ok, SOLVED, INFEASIBLE).astype(jnp.int32)
    return U, QPStatus(status, jnp.asarray(iters, jnp.int32), r), jnp.maximum(x[nu:], 0.0)


def _barrier_functions(barriers: Any, n: int) -> tuple[Callable, ...]:
    if barriers is None:
        return ()
    if isinstance(barriers, CertificateCollection):
        fns = tuple(barriers.functions)
    elif callable(barriers):
        fns = (barriers,)
    else:
        fns = tuple(barriers)
    for i, h in enumerate(fns):
        check_certificate(f"barriers[{i}]", h, n)
    return fns


def _model(config: MPCConfig, dynamics: Any, matrices: Any) -> Step:
    n, m = config.n, config.m
    if (dynamics is None) == (matrices is None):
        raise ValueError("give exactly one of dynamics (x -> (f, g)) and matrices (A, B)")
    if matrices is not None:
        if not isinstance(matrices, tuple | list) or len(matrices) not in (2, 3):
            raise ValueError(f"matrices must be (A, B) or (A, B, c), got {matrices!r}")
        a = _validate.as_array("matrices[0] (A)", matrices[0], shape=(n, n))
        b = _validate.as_array("matrices[1] (B)", matrices[1], shape=(n, m))
        return linear_step(a, b, *matrices[2:])
    if not callable(dynamics):
        raise ValueError(f"dynamics must be callable x -> (f, g), got {dynamics!r}")
    try:
        f, g = jax.eval_shape(dynamics, jax.ShapeDtypeStruct((n,), jnp.float32))
    except Exception as exc:
        raise ValueError(
            f"dynamics must accept x ({n},) (n from Q); calling it failed: {exc}"
        ) from exc
    if f.shape != (n,) or g.shape != (n, m):
        raise ValueError(
            f"dynamics must return f ({n},) and g ({n}, {m}) (n from Q, m from R), got f "
            f"{f.shape} and g {g.shape}"
        )
    return discrete_step(dynamics, config.dt, config.integrator)


def mpc_planner(
    config: MPCConfig,
    dynamics: Callable | None = None,
    barriers: Any = None,
    matrices: Any = None,
) -> Callable[[Any, Array, Array], tuple[Array, dict[str, Array]]]:
    """The receding-horizon MPC with a warm start.

    Args:
        config: an :class:`MPCConfig`.
        dynamics: ``x -> (f (n,), g (n, m))`` (discretised by ``config.integrator``), or
        matrices: ``(A (n, n), B (n, m))`` or ``(A, B, c (n,))`` of a discrete linear model.
        barriers: ``h(t, x) -> ()`` callables (safe set ``h >= 0``), a sequence of them, a
            :class:`~cbfkit_mj.certificates.CertificateCollection` (its functions) or ``None``.

    Returns ``plan(t, x (n,), u_guess (N, m)) -> (u (m,), data)``, pure and jit/vmap-able;
    pass ``shift_inputs(data["u_plan"])`` as the next call's ``u_guess``. ``data`` (sorted
    keys, fixed shapes): ``u_plan (N, m)`` the solution, ``x_pred (N+1, n)`` its predicted
    trajectory (linearised model), ``h_pred (b, N+1)`` barriers on it, ``objective ()`` ``J``,
    ``status ()`` int32 (:mod:`cbfkit_mj.qp.status`), ``iterations ()`` int32 (QP solver
    iterations, last linearisation), ``residual ()`` (largest QP row violation), ``slack (b,)``
    (the soft rows' slacks; zeros for hard rows).
    """
    if not isinstance(config, MPCConfig):
        raise ValueError(f"config must be an MPCConfig, got {type(config).__name__}")
    step = _model(config, dynamics, matrices)
    fns = _barrier_functions(barriers, config.n)
    if isinstance(config.gamma, tuple) and len(config.gamma) != len(fns):
        raise ValueError(
            f"gamma must have one rate per barrier ({len(fns)}), got {len(config.gamma)}"
        )
    N, m = config.horizon, config.m

    def plan(t: Any, x: Array, u_guess: Array) -> tuple[Array, dict[str, Array]]:
        x = jnp.asarray(x)
        if not jnp.issubdtype(x.dtype, jnp.floating):
            x = x.astype(jnp.result_type(float))
        dtype = x.dtype
        t = jnp.asarray(t, dtype)
        ur = jnp.tile(jnp.asarray(config.u_ref, dtype), (N, 1))
        good_in = jnp.all(jnp.isfinite(x)) & jnp.all(jnp.isfinite(u_guess))
        u_bar = jnp.where(good_in, jnp.asarray(u_guess, dtype).reshape(N, m), ur)
        x_lin = jnp.where(jnp.isfinite(x), x, 0.0)
        for _ in range(config.iterations):
            qp = mpc_qp(config, step, fns, t, x_lin, u_bar)
            U, st, slack = solve_mpc_qp(config, qp, len(fns))
            u_bar = U.reshape(N, m)
        finite = (
            good_in
            & jnp.all(jnp.isfinite(qp.P))
            & jnp.all(jnp.isfinite(qp.q))
            & jnp.all(jnp.isfinite(qp.G))
            & jnp.all(jnp.isfinite(qp.h))
        )
        bad = ~finite | ~jnp.all(jnp.isfinite(U))
        U_safe = jnp.clip(ur.reshape(-1), qp.lb, qp.ub)
        U = jnp.where(bad, U_safe, U)
        status = jnp.where(
            ~finite, jnp.int32(INVALID_INPUT), jnp.where(bad, jnp.int32(INFEASIBLE), st.status)
        ).astype(jnp.int32)
        x_pred = predict(qp, U)
        ts = t + config.dt * jnp.arange(N + 1, dtype=dtype)
        h_pred = (
            jnp.stack([jax.vmap(h)(ts, x_pred).astype(dtype) for h in fns])
            if fns
            else jnp.zeros((0, N + 1), dtype)
        )
        data = {
            "u_plan": U.reshape(N, m),
            "x_pred": x_pred,
            "h_pred": h_pred,
            "objective": 0.5 * U @ (qp.P @ U) + qp.q @ U + qp.const,
            "status": status,
            "iterations": jnp.asarray(st.iterations, jnp.int32),
            "residual": jnp.asarray(st.residual, dtype),
            "slack": jnp.where(bad, 0.0, slack).astype(dtype),
        }
        return U[:m], dict(sorted(data.items()))

    return plan


def mpc_controller(
    config: MPCConfig,
    dynamics: Callable | None = None,
    barriers: Any = None,
    matrices: Any = None,
) -> Callable[[Any, Array], tuple[Array, dict[str, Array]]]:
    """The MPC as a core controller ``controller(t, x (n,)) -> (u (m,), data)``: the plan of
    :func:`mpc_planner` linearised first about ``u_ref`` held (stateless, no warm start; use
    ``config.iterations > 1`` to re-linearise a nonlinear model). Arguments and ``data`` as
    :func:`mpc_planner`."""
    plan = mpc_planner(config, dynamics, barriers, matrices)
    N, m = config.horizon, config.m

    def controller(t: Any, x: Array) -> tuple[Array, dict[str, Array]]:
        x = jnp.asarray(x)
        dtype = x.dtype if jnp.issubdtype(x.dtype, jnp.floating) else jnp.result_type(float)
        return plan(t, x, jnp.broadcast_to(jnp.asarray(config.u_ref, dtype), (N, m)))

    return controller


__all__ = [
    "MPCConfig",
    "MPCQP",
    "discrete_step",
    "linear_step",
    "mpc_qp",
    "mpc_planner",
    "mpc_controller",
    "predict",
    "shift_inputs",
    "solve_mpc_qp",
]
