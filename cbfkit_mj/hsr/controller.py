"""The HSR controller of the paper's experiment, built from a scenario.

Pieces (each a pure function or a curried factory of one):

- :func:`joint_dynamics`: the dynamic unicycle of the robot stacked with the human as a
  single integrator of constant (estimated) velocity, over ``x8 = [x, y, v, theta, xh, yh, vxh,
  vyh]``, ``u = [a, omega]``.
- :func:`lqr_nominal`: LQR goal-reaching law (the nominal ``u0``), see its docstring.
- :func:`barrier_functions`: ``h_ff`` (future-focused, as a tube barrier whose safe distance
  grows with the estimate's uncertainty), ``h_r1..h_r4`` (corridor) and the speed limit
  ``v_max^2 - v^2``, each with its class-K condition (``alpha(h) = alpha * h``; the paper's
  ``alpha(h) = h`` is ``controller.alpha = 1``).
- :mod:`cbfkit_mj.hsr.tracking`: the human is *seen*, not read, through
  :func:`human_sensor` and the constant-velocity Kalman filter; the filter's estimate fills
  ``x8[4:8]`` and its covariance drives the robust kinds.
- :func:`make_controller`: ``controller(t, x8, cov) -> (u (2,), data)`` of a kind in
  :data:`CONTROLLER_KINDS`:

  ``cbf``
      the paper's CBF-QP on the estimate, as if it were the truth;
  ``robust_cbf``
      the same with ``h_ff`` replaced by the measurement-robust tube barrier
      (:func:`~cbfkit_mj.certificates.future_focused.future_focused_tube`): the human's
      position and velocity errors are bounded by ``k = controller.sigma_bound`` standard
      deviations of the filter's covariance, and the safe distance along the prediction
      grows to ``R + eps_p + tau eps_v``. Where ``h_tube >= 0`` the *true* ``h_ff >= 0`` for
      every error in that bound; the filter's prior (zero velocity, large covariance) gives a
      wide tube at the start, so the prior can neither hide nor invent a threat;
  ``risk_cbf``
      the tube with the radius of risk level ``p = controller.risk``
      (:func:`sigma_multiplier`): at each step ``P(true h_ff < 0 | measurements) <= p``
      wherever the QP keeps ``h_tube >= 0``;
  ``nominal``
      the LQR alone, saturated at the same input and speed limits.

  :func:`~cbfkit_mj.hsr.commands.passive_safety` follows the QP: an infeasible QP brakes
  toward a stop within the hardware's limits, and a person seen inside the safe distance is
  never approached.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from cbfkit_mj.certificates import (
    CertificateCollection,
    certificate_package,
    concatenate_certificates,
    linear_class_k,
)
from cbfkit_mj.certificates.barriers import speed_limit
from cbfkit_mj.certificates.future_focused import future_focused_tube
from cbfkit_mj.certificates.uncertainty import chi_radius, error_radius
from cbfkit_mj.controllers.cbf_clf_qp import build_qp_controller
from cbfkit_mj.hsr import constants as C
from cbfkit_mj.hsr import obstacles as OB
from cbfkit_mj.hsr.barriers import corridor_hr
from cbfkit_mj.hsr.commands import (  # noqa: F401  (the supervisor's codes, part of data)
    FALLBACK_BRAKE,
    FALLBACK_GUARD,
    FALLBACK_NONE,
    passive_safety,
)
from cbfkit_mj.hsr.nominal import keep_right, lqr_gain, lqr_nominal
from cbfkit_mj.hsr.obstacles import (
    EXACT_MAX_ROWS,
    ObstacleSet,
    agent_scenario,
    obstacle_set,
)
from cbfkit_mj.hsr.scenario import CONTROLLER_KINDS, PLANNER_KINDS, Scenario
from cbfkit_mj.qp import INFEASIBLE

Array = jax.Array

BARRIER_NAMES = ("h_ff", "h_r1", "h_r2", "h_r3", "h_r4", "h_v")
STATE_DIM = 8


# --- models ------------------------------------------------------------------------------------


def joint_dynamics(obstacles: ObstacleSet | None = None) -> Callable[[Array], tuple[Array, Array]]:
    """``dynamics(x (4 + 4 O,)) -> (f, g (4 + 4 O, 2))`` of the robot (dynamic unicycle, ``u = [a,
    omega]``) stacked with its ``O`` obstacles ``[xo, yo, vxo, vyo]``, each a single integrator
    holding its (estimated) velocity, whose position moves in the drift where
    ``obstacles.moving`` (people) and is held where not (other robots under the reciprocal
    split, see :mod:`cbfkit_mj.hsr.obstacles`). Default: one moving obstacle, the paper's
    ``x8 = [x, y, v, theta, xh, yh, vxh, vyh]``."""
    moving = (True,) if obstacles is None else obstacles.moving
    n = 4 + 4 * len(moving)
    mask = np.repeat(np.asarray(moving, float), 2)

    def dynamics(x: Array) -> tuple[Array, Array]:
        v, th = x[2], x[3]
        z = jnp.zeros_like(v)
        obs = x[4:n].reshape(-1, 4)
        drift = (obs[:, 2:4].reshape(-1) * jnp.asarray(mask, x.dtype)).reshape(-1, 2)
        f_obs = jnp.concatenate([drift, jnp.zeros_like(drift)], axis=1).reshape(-1)
        f = jnp.concatenate([jnp.stack([v * jnp.cos(th), v * jnp.sin(th), z, z]), f_obs])
        g = jnp.zeros((n, 2), dtype=x.dtype).at[2, 0].set(1.0).at[3, 1].set(1.0)
        return f, g

    return dynamics


# --- barriers ----------------------------------------------------------------------------------

#: the QP's state of one obstacle ``x12 = [x8, eps_p, eps_v, u0_a, u0_omega]``: the tube radii
#: and the nominal input ride behind ``x8`` as constant entries (zero drift) of the step
AUG_DIM = STATE_DIM + 4


def aug_dim(num_obstacles: int) -> int:
    """Length of the QP's state for ``O`` obstacles: ``[robot (4), obstacles (4 O), radii
    (2 O), u0 (2)]`` (``O = 1``: :data:`AUG_DIM`)."""
    return 4 + 6 * int(num_obstacles) + 2


def corridor_barriers(scenario: Scenario) -> tuple[Callable[[Array, Array], Array], ...]:
    """``h_r1..h_r4`` of the scenario's corridor over a robot state ``x (>= 4,)``: the walls
    moved in by the base radius plus ``controller.corridor_margin``, measured at the base
    centre (:func:`~cbfkit_mj.hsr.barriers.corridor_hr`)."""
    c = scenario.corridor
    return corridor_hr(
        c.xmin,
        c.xmax,
        c.ymin,
        c.ymax,
        margin=C.BASE_RADIUS + scenario.controller.corridor_margin,
        offset=C.BASE_OFFSET,
    )


def expose_rows(t: Array, x: Array, f: Array, g: Array, br: Any, lr: Any) -> Any:
    """The ``tighten`` hook of :func:`~cbfkit_mj.controllers.cbf_clf_qp.build_qp_controller`
    that leaves the CBF-QP's rows unchanged (zero shifts) and hands them out for diagnostics
    (``row_rhs``, ``row_lg``: the conditions' shortfall at the applied input)."""
    del t, x, f, g
    return (
        jnp.zeros_like(br.value),
        jnp.zeros_like(lr.value),
        {"row_rhs": br.lf + br.cond, "row_lg": br.lg},
    )


def barrier_functions(
    scenario: Scenario, agent: int = 0
) -> tuple[Callable[[Array, Array], Array], ...]:
    """Robot ``agent``'s barriers over its QP state ``[robot (4), obstacles (4 O), radii (2 O),
    u0 (2)]`` (:func:`aug_dim`): one ``h_ff`` per obstacle (:mod:`cbfkit_mj.hsr.obstacles`; the
    tube barrier :func:`~cbfkit_mj.certificates.future_focused.future_focused_tube` with that
    obstacle's position and velocity error radii ``eps_p`` [m], ``eps_v`` [m/s], both 0: the
    paper's ``h_ff``), then ``h_r1..h_r4`` and ``h_v``, which read the robot's ``[:4]``. Names
    in :func:`~cbfkit_mj.hsr.obstacles.barrier_names` (one person, one robot:
    :data:`BARRIER_NAMES`)."""
    me = agent_scenario(scenario, agent)
    obs = obstacle_set(scenario, agent)
    k = me.controller
    n_x = 4 + 4 * obs.size
    h_r = corridor_barriers(me)
    h_v = speed_limit(me.robot.v_max, index=2)

    def h_ff(o: int) -> Callable[[Array, Array], Array]:
        tube = future_focused_tube(k.horizon, obs.safe[o], offset=C.BASE_OFFSET)
        lo = 4 + 4 * o

        def h(t: Array, x: Array) -> Array:
            x8 = jnp.concatenate([x[:4], x[lo : lo + 4]])
            return tube(t, x8, x[n_x + 2 * o], x[n_x + 2 * o + 1])

        return h

    return (*(h_ff(o) for o in range(obs.size)), *h_r, h_v)


def barrier_collection(scenario: Scenario, agent: int = 0) -> CertificateCollection:
    """:func:`barrier_functions` packaged with their conditions: ``share_o * alpha * h`` for
    the obstacles (share 1 for people, ``fleet.responsibility`` for other robots under the
    reciprocal split), ``alpha * h`` for the corridor, ``speed_alpha * h`` for the speed limit."""
    k = scenario.controller
    obs = obstacle_set(scenario, agent)
    funcs = barrier_functions(scenario, agent)
    shared = tuple(k.alpha if s == 1.0 else s * k.alpha for s in obs.share)
    alphas = shared + (k.alpha,) * 4 + (k.speed_alpha,)
    n = aug_dim(obs.size)
    packages = [
        certificate_package(lambda f=f: f, n=n)(certificate_conditions=linear_class_k(a))
        for f, a in zip(funcs, alphas, strict=True)
    ]
    return concatenate_certificates(*packages)


def sigma_multiplier(scenario: Scenario, kind: str) -> float:
    """The ``k`` of the error radii ``eps = k sqrt(lambda_max(P_block))`` for ``kind``:

    - ``"cbf"``, ``"nominal"``: 0 (the estimate is taken for the truth);
    - ``"robust_cbf"``, ``"mppi_cbf"`` and ``"mpc_cbf"`` (the same QP on a planned nominal):
      ``controller.sigma_bound`` (a bounded-error design: every error within
      ``k`` standard deviations of the filter's covariance is covered);
    - ``"risk_cbf"``: ``chi_radius(p / 2, 2) = sqrt(2 ln(2 / p))`` with ``p = controller.risk``,
      so that ``P(|e_p| > eps_p) + P(|e_v| > eps_v) <= p`` for the filter's Gaussian posterior
      (each 2-D error's norm has a Rayleigh tail ``exp(-r^2/2)`` in units of its largest
      standard deviation). Where the QP keeps ``h_tube >= 0`` this bounds the probability that
      the *true* ``h_ff`` is negative at that step by ``p`` (given the measurements; the
      careless human walks at constant velocity, inside the filter's model).
    """
    if kind in ("robust_cbf", "mppi_cbf", "mpc_cbf"):
        return scenario.controller.sigma_bound  # a float, or traced (scenario_params)
    if kind == "risk_cbf":
        return chi_radius(scenario.controller.risk / 2.0, 2)
    return 0.0


def tube_radii(cov: Array, k: float) -> Array:
    """``[eps_p, eps_v]`` (2,): ``k`` times the largest standard deviation of the position and
    velocity blocks of the human's ``cov (4, 4)`` (:func:`~cbfkit_mj.certificates.uncertainty.
    error_radius`)."""
    return jnp.stack([error_radius(cov, (0, 1), k), error_radius(cov, (2, 3), k)])


# --- the controller ----------------------------------------------------------------------------


def control_limits(scenario: Scenario) -> np.ndarray:
    """``[a_max, omega_max]`` (2,): the symmetric input box ``|a| <= a_max``, ``|omega| <= ...``."""
    return np.array([scenario.robot.a_max, scenario.robot.omega_max])


ControllerFn = Callable[[Array, Array, Array], tuple[Array, dict[str, Array]]]


def qp_solver(scenario: Scenario, agent: int = 0) -> str:
    """The QP solver robot ``agent``'s controller uses: ``controller.solver``, with ``"auto"``
    resolved to ``"exact"`` up to :data:`~cbfkit_mj.hsr.obstacles.EXACT_MAX_ROWS` barrier rows
    (``O + 5``) and ``"qpax"`` beyond."""
    solver = scenario.controller.solver
    if solver != "auto":
        return solver
    rows = OB.num_obstacles(scenario) + 5
    return "exact" if rows <= EXACT_MAX_ROWS else "qpax"


def make_controller(
    scenario: Scenario,
    kind: str | None = None,
    dt: float | None = None,
    external_nominal: bool = False,
    agent: int = 0,
) -> ControllerFn:
    """``controller(t, x (4 + 4 O,), cov (O, 4, 4)) -> (u (2,) [m/s^2, rad/s], data)`` of robot
    ``agent`` (default 0, the only robot of a single-robot scenario).

    With ``external_nominal=True`` the nominal input is an argument instead of the LQR:
    ``controller(t, x, cov, u_nom (2,))`` (a safety filter for someone else's planner, as on
    the ROS bridge).

    ``x = [x, y, v, theta, obstacle_0 (4), ...]``: the robot, then the *estimates*
    ``[xo, yo, vxo, vyo]`` of its ``O`` obstacles (:func:`~cbfkit_mj.hsr.obstacles.
    obstacle_set`: the people, then the other robots); ``cov`` their covariances (zeros for
    ground truth). With one person and one robot this is the paper's ``x8 = [x, y, v, theta,
    xh, yh, vxh, vyh]`` and ``cov (4, 4)`` is accepted. ``kind`` (default
    ``scenario.controller.kind``) is one of :data:`CONTROLLER_KINDS`; ``dt`` [s] the control
    period (default ``scenario.simulation.dt``) used by the braking fallback. The LQR nominal,
    the limits and the goal are robot ``agent``'s (:func:`~cbfkit_mj.hsr.obstacles.
    agent_scenario`).

    The CBF kinds solve the paper's CBF-QP ``min 1/2 ||u - u0||^2`` s.t.
    ``Lf h_k + Lg h_k u >= -alpha(h_k)``, ``|u| <= limits``, with each ``h_ff`` replaced by its
    tube version of radii ``eps = k sigma`` (:func:`sigma_multiplier`, :func:`tube_radii`):
    ``k = 0`` for ``cbf``. The radii are held constant over the step (they ride in the QP's
    state with zero drift, as does the nominal input). :func:`passive_safety` then handles
    infeasible steps and an obstacle inside its safe distance. ``controller.solver = "auto"``
    takes the exact solver up to :data:`~cbfkit_mj.hsr.obstacles.EXACT_MAX_ROWS` rows and qpax
    beyond.

    ``data``: ``u_nom (2,)``, ``h (nb,)`` the barriers as enforced (``nb = O + 5``; each
    ``h_ff`` is the tube barrier), ``status ()`` int32, ``slack ()``, ``iterations ()`` int32,
    ``residual ()``, ``violation (nb,)`` (the shortfall ``-(L_f h + L_g h u + alpha(h))`` of
    each condition at the returned ``u``: ``> 0`` only where it is broken), ``tube (O, 2)``
    ``[eps_p, eps_v]`` per obstacle, ``toward ()`` (for :func:`speed_command`) and
    ``fallback ()`` int32 (``FALLBACK_*``). ``"nominal"`` returns the same keys with zero QP
    data.
    """
    kind = scenario.controller.kind if kind is None else kind
    if kind not in CONTROLLER_KINDS:
        raise ValueError(f"controller kind must be one of {CONTROLLER_KINDS}, got {kind!r}")
    if kind in PLANNER_KINDS and not external_nominal:
        raise ValueError(
            f"controller kind {kind!r} filters a planned nominal input: build it with "
            "make_controller(..., external_nominal=True) and the planner of cbfkit_mj.hsr.planner"
        )
    obs = obstacle_set(scenario, agent)
    me = agent_scenario(scenario, agent)
    n_obs = obs.size
    n_x = 4 + 4 * n_obs
    dt = float(scenario.simulation.dt if dt is None else dt)
    lqr = lqr_nominal(me)
    funcs = barrier_functions(scenario, agent)
    limits = control_limits(me)
    lim = jnp.asarray(limits)
    v_max = me.robot.v_max
    speed_alpha = scenario.controller.speed_alpha
    k_sigma = sigma_multiplier(scenario, kind)
    solver = qp_solver(scenario, agent)
    reach0 = jnp.asarray(obs.safe)
    contact0 = jnp.asarray(obs.collision)

    def augment(x: Array, cov: Array, u_nom: Array | None) -> tuple[Array, Array]:
        x = jnp.asarray(x)
        if x.shape != (n_x,):
            raise ValueError(
                f"x must have shape ({n_x},) (robot and {n_obs} obstacles), got shape {x.shape}"
            )
        cov = jnp.reshape(jnp.asarray(cov, x.dtype), (n_obs, 4, 4))
        tube = jax.vmap(lambda c: tube_radii(c, k_sigma))(cov).astype(x.dtype)
        u0 = jnp.zeros(2, x.dtype) if u_nom is None else jnp.asarray(u_nom, x.dtype)
        return jnp.concatenate([x, tube.reshape(-1), u0]), tube

    rule = keep_right(scenario, agent)

    def nominal_input(t: Array, xa: Array) -> tuple[Array, dict[str, Array]]:
        if external_nominal:
            return xa[n_x + 2 * n_obs :], {}
        u0, extra = lqr(t, xa)
        if rule is not None:
            u0 = u0 + rule(xa[:4], xa[4:n_x].reshape(n_obs, 4)[:, :2])
        return u0, extra

    def with_nominal(fn: Callable[..., Any]) -> ControllerFn:
        if external_nominal:
            return fn
        return lambda t, x, cov: fn(t, x, cov, None)

    if kind == "nominal":

        def nominal_only(
            t: Array, x: Array, cov: Array, u_nom: Array | None
        ) -> tuple[Array, dict[str, Array]]:
            xa, tube = augment(x, cov, u_nom)
            u0, _ = nominal_input(t, xa)
            u = jnp.clip(u0, -lim.astype(x.dtype), lim.astype(x.dtype))
            # the speed row of the CBF-QP: -2 v a >= -speed_alpha (v_max^2 - v^2)
            v = x[2]
            bound = speed_alpha * (v_max**2 - v**2) / jnp.maximum(2 * jnp.abs(v), 1e-6)
            a = jnp.where(v > 0, jnp.minimum(u[0], bound), jnp.maximum(u[0], -bound))
            u = u.at[0].set(a)
            zero_i = jnp.zeros((), jnp.int32)
            zero_f = jnp.zeros((), x.dtype)
            h = jnp.stack([f(t, xa) for f in funcs])
            return u, {
                "u_nom": u0,
                "h": h,
                "status": zero_i,
                "slack": zero_f,
                "iterations": zero_i,
                "residual": zero_f,
                "violation": jnp.zeros_like(h),
                "tube": tube,
                "toward": zero_f,
                "fallback": zero_i,
            }

        return with_nominal(nominal_only)

    dynamics = joint_dynamics(obs)
    n_rest = 2 * n_obs + 2

    def dynamics_aug(x: Array) -> tuple[Array, Array]:
        f, g = dynamics(x[:n_x])
        return (
            jnp.concatenate([f, jnp.zeros(n_rest, f.dtype)]),
            jnp.concatenate([g, jnp.zeros((n_rest, 2), g.dtype)], axis=0),
        )

    qp = build_qp_controller(
        control_limits=limits,
        nominal_input=nominal_input,
        dynamics_func=dynamics_aug,
        barriers=barrier_collection(scenario, agent),
        solver=solver,
        tighten=expose_rows,
    )

    def cbf(t: Array, x: Array, cov: Array, u_nom: Array | None) -> tuple[Array, dict[str, Array]]:
        xa, tube = augment(x, cov, u_nom)
        u_qp, data = qp(t, xa)
        infeasible = data["status"] == INFEASIBLE
        est = xa[4:n_x].reshape(n_obs, 4)
        reach = reach0.astype(x.dtype) + tube[:, 0]
        u, toward, fallback = passive_safety(
            me,
            xa[:4],
            est[:, :2],
            reach,
            u_qp,
            infeasible,
            dt,
            est[:, 2:],
            contact_reach=contact0.astype(x.dtype) + tube[:, 0],
            velocity_error=tube[:, 1],
        )
        keep = {k: data[k] for k in ("u_nom", "h", "status", "slack", "iterations", "residual")}
        # L_f h + L_g h u + alpha(h) >= 0 is barrier k's condition: its shortfall at u
        keep["violation"] = -(data["row_rhs"] + data["row_lg"] @ u)
        keep.update(tube=tube, toward=toward, fallback=fallback)
        return u, keep

    return with_nominal(cbf)


__all__ = [
    "BARRIER_NAMES",
    "FALLBACK_BRAKE",
    "FALLBACK_GUARD",
    "FALLBACK_NONE",
    "AUG_DIM",
    "aug_dim",
    "sigma_multiplier",
    "tube_radii",
    "CONTROLLER_KINDS",
    "barrier_collection",
    "barrier_functions",
    "control_limits",
    "corridor_barriers",
    "expose_rows",
    "joint_dynamics",
    "keep_right",
    "lqr_gain",
    "lqr_nominal",
    "make_controller",
    "qp_solver",
]
