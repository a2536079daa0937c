"""The centralised fleet controller: one CBF-QP over every robot's input.

``fleet.coordination = "centralised"`` replaces the ``M`` decentralised QPs of
:func:`~cbfkit_mj.hsr.controller.make_controller` by one QP with ``2 M`` inputs
``u = [a_0, omega_0, ..., a_{M-1}, omega_{M-1}]``::

    min sum_i 1/2 ||u_i - u0_i||^2
    s.t. every robot's own rows (a tube ``h_ff`` per person on its own estimate, walls, speed)
         one row per robot pair i < j: L_f h_ij + L_g h_ij u >= -alpha h_ij
         |u_i| <= limits_i

The pair barrier ``h_ij`` is the future-focused barrier of the two base centres, each moving at
its own ``v e(theta)`` (the robots' states are known to the centre exactly: odometry), with both
robots' inputs in its row: the whole condition, no split of responsibility (the comparison for
the reciprocal split of :mod:`cbfkit_mj.hsr.obstacles`). With ``2 M > 3`` inputs the QP is
solved by the batched interior-point solver (qpax). Each robot's input then goes through its own
passive-safety supervisor (:func:`~cbfkit_mj.hsr.commands.passive_safety`), as in the
decentralised fleet.

The QP's state: ``[robots (4 M), people estimates (M, H, 4), tube radii (M, H, 2), u0 (2 M)]``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from cbfkit_mj.certificates import certificate_package, concatenate_certificates, linear_class_k
from cbfkit_mj.certificates.barriers import speed_limit
from cbfkit_mj.certificates.future_focused import future_focused_tube
from cbfkit_mj.controllers.cbf_clf_qp import build_qp_controller
from cbfkit_mj.hsr import constants as C
from cbfkit_mj.hsr.commands import passive_safety
from cbfkit_mj.hsr.controller import (
    control_limits,
    corridor_barriers,
    expose_rows,
    keep_right,
    lqr_nominal,
    sigma_multiplier,
    tube_radii,
)
from cbfkit_mj.hsr.geometry import base_centre
from cbfkit_mj.hsr.obstacles import agent_scenario, num_people, num_robots, obstacle_set, others
from cbfkit_mj.hsr.scenario import CONTROLLER_KINDS, Scenario
from cbfkit_mj.qp import INFEASIBLE

Array = jax.Array

#: the kinds the centralised QP serves (the nominal kind has no QP; the planner kinds plan one
#: robot)
FLEET_KINDS = ("cbf", "robust_cbf", "risk_cbf")


def make_fleet_controller(
    scenario: Scenario, kind: str | None = None
) -> Callable[[Array, Array, Array, Array], tuple[Array, dict[str, Array]]]:
    """``controller(t, robots (M, 4), z (M, O, 4), cov (M, O, 4, 4)) -> (u (M, 2), data)``.

    ``z`` / ``cov``: every robot's estimates of its obstacles (:mod:`cbfkit_mj.hsr.sensing`);
    the centre uses robot ``i``'s estimates of the people for robot ``i``'s rows and the
    robots' own states for the pair rows. ``data`` has the decentralised controllers' keys
    stacked per robot (``u_nom (M, 2)``, ``h (M, O + 5)`` in the decentralised order: people,
    the other robots, walls, speed; ``status (M,)`` the one QP's status, ``slack``,
    ``iterations``, ``residual``, ``violation (M, O + 5)``, ``tube (M, O, 2)``, ``toward (M,)``,
    ``fallback (M,)``).
    """
    kind = scenario.controller.kind if kind is None else kind
    if kind not in FLEET_KINDS:
        raise ValueError(
            f"the centralised fleet controller takes a kind of {FLEET_KINDS} "
            f"(of {CONTROLLER_KINDS}), got {kind!r}"
        )
    m, h = num_robots(scenario), num_people(scenario)
    if m < 2:
        raise ValueError(f"the centralised fleet controller needs >= 2 robots, got {m}")
    k = scenario.controller
    dt = float(scenario.simulation.dt)
    mine = [agent_scenario(scenario, i) for i in range(m)]
    lqrs = [lqr_nominal(s) for s in mine]
    rules = [keep_right(scenario, i) for i in range(m)]
    k_sigma = sigma_multiplier(scenario, kind)
    o_r, o_z = 0, 4 * m
    o_e = o_z + 4 * m * h
    o_u = o_e + 2 * m * h
    n = o_u + 2 * m
    pairs = [(i, j) for i in range(m) for j in range(i + 1, m)]
    obs0 = obstacle_set(scenario, 0)
    safe_people = obs0.safe[:h]
    # contact distances: the people's, then the other robots' (known exactly: no error radius)
    contact = np.asarray(obs0.collision)
    r_rr = scenario.robot_safe_distance

    def robot(x: Array, i: int) -> Array:
        return x[o_r + 4 * i : o_r + 4 * i + 4]

    def person(x: Array, i: int, p: int) -> tuple[Array, Array]:
        lo = o_z + 4 * (i * h + p)
        e = o_e + 2 * (i * h + p)
        return x[lo : lo + 4], x[e : e + 2]

    funcs: list[Callable[[Array, Array], Array]] = []
    alphas: list[Any] = []
    rows_of: list[dict[str, Any]] = []  # per robot: its people / wall / speed row indices
    for i, s in enumerate(mine):
        own: dict[str, Any] = {"people": [], "walls": []}
        for p in range(h):
            tube = future_focused_tube(k.horizon, safe_people[p], offset=C.BASE_OFFSET)

            def h_p(t: Array, x: Array, i: int = i, p: int = p, tube: Any = tube) -> Array:
                z, eps = person(x, i, p)
                return tube(t, jnp.concatenate([robot(x, i), z]), eps[0], eps[1])

            own["people"].append(len(funcs))
            funcs.append(h_p)
            alphas.append(k.alpha)
        for wall in corridor_barriers(s):
            own["walls"].append(len(funcs))
            funcs.append(lambda t, x, i=i, wall=wall: wall(t, robot(x, i)))
            alphas.append(k.alpha)
        v_lim = speed_limit(s.robot.v_max, index=2)
        own["speed"] = len(funcs)
        funcs.append(lambda t, x, i=i, v_lim=v_lim: v_lim(t, robot(x, i)))
        alphas.append(k.speed_alpha)
        rows_of.append(own)
    pair_row = {}
    pair_tube = future_focused_tube(k.horizon, r_rr, offset=C.BASE_OFFSET)
    for i, j in pairs:

        def h_ij(t: Array, x: Array, i: int = i, j: int = j) -> Array:
            rj = robot(x, j)
            vel = rj[2] * jnp.stack([jnp.cos(rj[3]), jnp.sin(rj[3])])
            x8 = jnp.concatenate([robot(x, i), base_centre(rj), vel])
            zero = jnp.zeros((), x.dtype)
            return pair_tube(t, x8, zero, zero)

        pair_row[i, j] = pair_row[j, i] = len(funcs)
        funcs.append(h_ij)
        alphas.append(k.alpha)
    order = []  # (M, O + 5) rows in the decentralised order
    for i in range(m):
        own = rows_of[i]
        order.append(
            own["people"]
            + [pair_row[i, int(j)] for j in others(m)[i]]
            + own["walls"]
            + [own["speed"]]
        )
    order_np = np.asarray(order)

    def dynamics(x: Array) -> tuple[Array, Array]:
        rob = x[o_r:o_z].reshape(m, 4)
        z = jnp.zeros_like(rob[:, 0])
        f_r = jnp.stack(
            [rob[:, 2] * jnp.cos(rob[:, 3]), rob[:, 2] * jnp.sin(rob[:, 3]), z, z], axis=1
        )
        est = x[o_z:o_e].reshape(m * h, 4)
        f_z = jnp.concatenate([est[:, 2:4], jnp.zeros_like(est[:, 2:4])], axis=1)
        f = jnp.concatenate([f_r.reshape(-1), f_z.reshape(-1), jnp.zeros(n - o_e, x.dtype)])
        g = jnp.zeros((n, 2 * m), x.dtype)
        for i in range(m):
            g = g.at[4 * i + 2, 2 * i].set(1.0).at[4 * i + 3, 2 * i + 1].set(1.0)
        return f, g

    def nominal(t: Array, x: Array) -> tuple[Array, dict[str, Array]]:
        return x[o_u:], {}

    packages = [
        certificate_package(lambda f=f: f, n=n)(certificate_conditions=linear_class_k(a))
        for f, a in zip(funcs, alphas, strict=True)
    ]

    limits = np.concatenate([control_limits(s) for s in mine])
    qp = build_qp_controller(
        control_limits=limits,
        nominal_input=nominal,
        dynamics_func=dynamics,
        barriers=concatenate_certificates(*packages),
        solver="qpax",
        tighten=expose_rows,
    )

    def controller(t: Array, robots: Array, z: Array, cov: Array) -> tuple[Array, dict[str, Array]]:
        dtype = robots.dtype
        tube = jax.vmap(jax.vmap(lambda c: tube_radii(c, k_sigma)))(cov).astype(dtype)
        u0 = jnp.stack([lq(t, robots[i])[0] for i, lq in enumerate(lqrs)])
        centres = base_centre(robots)
        for i, rule in enumerate(rules):
            if rule is not None:
                seen = jnp.concatenate([z[i, :h, :2], centres[others(m)[i]]])
                u0 = u0.at[i].add(rule(robots[i], seen))
        x = jnp.concatenate(
            [robots.reshape(-1), z[:, :h].reshape(-1), tube[:, :h].reshape(-1), u0.reshape(-1)]
        )
        u_qp, data = qp(t, x)
        u_qp = u_qp.reshape(m, 2)
        infeasible = data["status"] == INFEASIBLE
        outs = []
        for i in range(m):
            obstacles = jnp.concatenate([z[i, :h, :2], centres[others(m)[i]]])
            heading = jnp.stack([jnp.cos(robots[:, 3]), jnp.sin(robots[:, 3])], axis=-1)
            vel = jnp.concatenate([z[i, :h, 2:], (robots[:, 2:3] * heading)[others(m)[i]]])
            reach = jnp.concatenate(
                [
                    jnp.asarray(safe_people, dtype) + tube[i, :h, 0],
                    jnp.full((m - 1,), r_rr, dtype),
                ]
            )
            err = jnp.concatenate([tube[i, :h], jnp.zeros((m - 1, 2), dtype)])
            outs.append(
                passive_safety(
                    mine[i],
                    robots[i],
                    obstacles,
                    reach,
                    u_qp[i],
                    infeasible,
                    dt,
                    vel,
                    contact_reach=jnp.asarray(contact, dtype) + err[:, 0],
                    velocity_error=err[:, 1],
                )
            )
        u = jnp.stack([o[0] for o in outs])
        violation = -(data["row_rhs"] + data["row_lg"] @ u.reshape(-1))
        idx = jnp.asarray(order_np)
        return u, {
            "u_nom": u0,
            "h": data["h"][idx],
            "status": jnp.full((m,), data["status"], jnp.int32),
            "slack": jnp.full((m,), data["slack"], dtype),
            "iterations": jnp.full((m,), data["iterations"], jnp.int32),
            "residual": jnp.full((m,), data["residual"], dtype),
            "violation": violation[idx],
            "tube": tube,
            "toward": jnp.stack([o[1] for o in outs]),
            "fallback": jnp.stack([o[2] for o in outs]),
        }

    return controller


__all__ = ["FLEET_KINDS", "make_fleet_controller"]
