"""The MPPI closed loop as one ``lax.scan``: :func:`simulate_mppi` replans with a planner of
:mod:`cbfkit_mj.planners.mppi_planner` every planning step, threading its plan, and runs its safety
filter at every simulation step. The core's ``simulator.execute`` cannot run MPPI: its
``controller(t, x)`` takes no key and carries no state between steps."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from cbfkit_mj import _validate
from cbfkit_mj.integration import forward_euler
from cbfkit_mj.planners.mppi_planner import Planner

Array = jax.Array


class MPPITrajectory(NamedTuple):
    """A closed-loop run of :func:`simulate_mppi`; ``T`` steps, ``J = ceil(T / r)`` replans.

    ``x (T, n)`` the state after each step, ``u (T, m)`` the applied (filtered) input,
    ``u_mppi (T, m)`` the planner's input held over the replanning period, ``plan_data`` the
    planner's data at each replan ``{key: (J, ...)}`` and ``filter_data`` the filter's at each
    step ``{key: (T, ...)}``.
    """

    x: Array
    u: Array
    u_mppi: Array
    plan_data: dict
    filter_data: dict


def simulate_mppi(
    planner: Planner,
    x0: Any,
    key: Array,
    num_steps: int,
    dt: float,
    dynamics: Callable | None = None,
    integrator: Callable = forward_euler,
    plan0: Any = None,
) -> MPPITrajectory:
    """The MPPI closed loop as one ``lax.scan`` (pure; ``jit``/``vmap`` it over ``x0`` and
    ``key`` for a Monte Carlo batch).

    The planner replans every ``r = config.dt / dt`` simulation steps (``config.dt`` must be a
    whole multiple of ``dt``) with key ``fold_in(key, j)`` at replan ``j``, threading the plan;
    between replans its input is held and the filter runs at every step on the current state.
    Step ``k`` (time ``k dt``) applies ``u = filter(t, x, u_mppi)`` and integrates
    ``x <- integrator(x, f(x) + g(x) u, dt)``.

    Args:
        planner: from :func:`mppi`, :func:`mppi_cbf` or :func:`mppi_stl`.
        x0: ``(n,)`` initial state (checked finite when not traced).
        key: ``jax.random`` key.
        num_steps: ``T >= 1`` simulation steps; ``dt``: simulation step [s] > 0.
        dynamics: the simulated plant (default the planner's model).
        integrator: the plant's integrator (taking a callable ``xdot``).
        plan0: ``(H, m)`` first warm start (default ``planner.initial_plan``).
    """
    if not isinstance(planner, Planner):
        raise ValueError(f"planner must be a Planner (from mppi), got {type(planner).__name__}")
    num_steps = _validate.positive_int("num_steps", num_steps)
    dt = _validate.positive("dt", dt)
    ratio = planner.config.dt / dt
    r = int(round(ratio))
    if r < 1 or abs(ratio - r) > 1e-6 * max(1.0, ratio):
        raise ValueError(
            f"config.dt ({planner.config.dt}) must be a whole multiple of dt ({dt}), "
            f"got ratio {ratio}"
        )
    plant = planner.dynamics if dynamics is None else dynamics
    if not isinstance(x0, jax.core.Tracer):
        _validate.as_array("x0", x0, shape=("n",))
    x0 = jnp.asarray(x0, jnp.result_type(float))
    plan = planner.initial_plan if plan0 is None else plan0
    plan = jnp.asarray(plan, x0.dtype)
    n_replans = -(-num_steps // r)

    def sim_step(carry: tuple, k: Array) -> tuple:
        x, u_nom = carry
        t = k.astype(x.dtype) * dt
        u, fdata = planner.filter(t, x, u_nom)
        u = jnp.asarray(u, x.dtype)

        def xdot(xx: Array) -> Array:
            f, g = plant(xx)
            return f + g @ u

        x_new = jnp.asarray(integrator(x, xdot, dt), x.dtype)
        return (x_new, u_nom), (x_new, u, u_nom, fdata)

    def replan(carry: tuple, j: Array) -> tuple:
        x, plan = carry
        t = (j * r).astype(x.dtype) * dt
        u_nom, plan, pdata = planner.plan(plan, t, x, jax.random.fold_in(key, j))
        ks = j * r + jnp.arange(r)
        (x, _), out = jax.lax.scan(sim_step, (x, u_nom), ks)
        return (x, plan), (out, pdata)

    _, (out, pdata) = jax.lax.scan(replan, (x0, plan), jnp.arange(n_replans))

    def flat(a: Array) -> Array:
        return a.reshape((n_replans * r,) + a.shape[2:])[:num_steps]

    xs, us, unoms, fdata = jax.tree_util.tree_map(flat, out)
    return MPPITrajectory(xs, us, unoms, pdata, fdata)


__all__ = ["MPPITrajectory", "simulate_mppi"]
