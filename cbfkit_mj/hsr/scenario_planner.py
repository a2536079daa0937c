"""The ``[planner]`` table of a scenario: the planners of the ``mppi_cbf`` and ``mpc_cbf``
controller kinds.

``mppi_cbf`` plans the nominal input with MPPI (:mod:`cbfkit_mj.planners.mppi_planner`) over the
robot-and-human model the CBF-QP uses, replanning every ``replan_every`` control steps with a
plan of ``horizon`` steps of ``replan_every`` control steps each (one plan step per replan).
``mpc_cbf`` plans it with a linearised MPC with discrete-time CBF constraints
(:mod:`cbfkit_mj.planners.mpc`, the ``mpc_*`` fields), replanning every ``replan_every``
control steps too. Either input is then filtered by the measurement-robust CBF-QP of
``robust_cbf`` (the guarantee is the QP's). See :mod:`cbfkit_mj.hsr.planner` and
:mod:`cbfkit_mj.hsr.mpc_planner`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from cbfkit_mj.hsr.scenario_fields import ScenarioError, _int, _nonneg, _positive, _vector


@dataclass(frozen=True)
class Planner:
    """Planner settings.

    MPPI (``mppi_cbf``): ``samples`` K rollouts per replan, ``horizon`` H plan steps,
    ``replan_every`` N control steps between replans and per plan step (a plan step of
    ``N simulation.dt`` seconds, a look-ahead of ``H N simulation.dt``), ``temperature``
    lambda (units of the cost), ``noise`` (2,) the std of the sampled ``[a, omega]``
    [m/s^2, rad/s]; the cost weights ``goal_weight`` (squared distance of the base centre to
    the goal [1/m^2]), ``terminal_weight`` (the same at the plan's end), ``speed_weight``
    (squared shortfall below ``v_max`` [s^2/m^2]) and ``barrier_weight`` (squared violation
    of the rollouts' barriers ``h_ff`` and corridor).

    MPC (``mpc_cbf``, replanned every ``replan_every`` control steps as well):
    ``mpc_horizon`` N_p plan steps of ``mpc_step`` [s] (a look-ahead of ``N_p mpc_step``),
    ``mpc_gamma`` in (0, 1] the discrete CBF rate per plan step (``h_{k+1} >= (1 - gamma)
    h_k``), ``mpc_iterations`` linearisations per replan (> 1: a sequential QP),
    ``mpc_margin`` [m] added to the safe distance ``R`` in the plan's person constraints;
    the weights ``mpc_goal_weight`` and ``mpc_cross_weight`` (the squared along-track and
    cross-track errors of the base centre to the goal, along and across the start-goal line,
    per plan step [1/m^2]), ``mpc_terminal_weight`` (added on the squared distance to the goal
    at the plan's end), ``mpc_speed_weight`` (squared deviation of ``v`` from ``v_max`` per
    plan step [s^2/m^2]),
    ``mpc_heading_weight`` (squared deviation of ``theta`` from the start-goal direction per
    plan step [1/rad^2]),
    ``mpc_input_weight`` (2,) (squared ``[a, omega]`` per plan step [s^4/m^2, s^2]) and
    ``mpc_slack_weight`` ``rho`` of the soft constraint rows (one slack per barrier at the cost
    ``rho s + s^2 / 2``: exact where the multipliers of its rows sum below ``rho``)."""

    samples: int = 128
    horizon: int = 20
    replan_every: int = 10
    temperature: float = 0.1
    noise: tuple[float, float] = (0.3, 0.6)
    goal_weight: float = 1.0
    terminal_weight: float = 10.0
    speed_weight: float = 2.0
    barrier_weight: float = 100.0
    mpc_horizon: int = 10
    mpc_step: float = 0.2
    mpc_gamma: float = 0.3
    mpc_iterations: int = 1
    mpc_margin: float = 0.05
    mpc_goal_weight: float = 1.0
    mpc_cross_weight: float = 10.0
    mpc_terminal_weight: float = 10.0
    mpc_speed_weight: float = 0.0
    mpc_heading_weight: float = 5.0
    mpc_input_weight: tuple[float, float] = (0.1, 0.1)
    mpc_slack_weight: float = 1e4

    @classmethod
    def parse(cls, d: Mapping[str, Any], p: str) -> Planner:
        noise = _vector(f"{p}.noise", d.get("noise", list(cls.noise)), 2)
        for i, s in enumerate(noise):
            if s <= 0:
                raise ScenarioError(f"{p}.noise[{i}]", s, "must be > 0")
        gamma = _positive(f"{p}.mpc_gamma", d.get("mpc_gamma", cls.mpc_gamma))
        if gamma > 1.0:
            raise ScenarioError(f"{p}.mpc_gamma", d["mpc_gamma"], "must be in (0, 1]")
        r = _vector(
            f"{p}.mpc_input_weight", d.get("mpc_input_weight", list(cls.mpc_input_weight)), 2
        )
        for i, w in enumerate(r):
            if w <= 0:
                raise ScenarioError(f"{p}.mpc_input_weight[{i}]", w, "must be > 0")
        return cls(
            _int(f"{p}.samples", d.get("samples", cls.samples)),
            _int(f"{p}.horizon", d.get("horizon", cls.horizon)),
            _int(f"{p}.replan_every", d.get("replan_every", cls.replan_every)),
            _positive(f"{p}.temperature", d.get("temperature", cls.temperature)),
            noise,
            _nonneg(f"{p}.goal_weight", d.get("goal_weight", cls.goal_weight)),
            _nonneg(f"{p}.terminal_weight", d.get("terminal_weight", cls.terminal_weight)),
            _nonneg(f"{p}.speed_weight", d.get("speed_weight", cls.speed_weight)),
            _nonneg(f"{p}.barrier_weight", d.get("barrier_weight", cls.barrier_weight)),
            _int(f"{p}.mpc_horizon", d.get("mpc_horizon", cls.mpc_horizon)),
            _positive(f"{p}.mpc_step", d.get("mpc_step", cls.mpc_step)),
            gamma,
            _int(f"{p}.mpc_iterations", d.get("mpc_iterations", cls.mpc_iterations)),
            _nonneg(f"{p}.mpc_margin", d.get("mpc_margin", cls.mpc_margin)),
            _nonneg(f"{p}.mpc_goal_weight", d.get("mpc_goal_weight", cls.mpc_goal_weight)),
            _nonneg(f"{p}.mpc_cross_weight", d.get("mpc_cross_weight", cls.mpc_cross_weight)),
            _nonneg(
                f"{p}.mpc_terminal_weight", d.get("mpc_terminal_weight", cls.mpc_terminal_weight)
            ),
            _nonneg(f"{p}.mpc_speed_weight", d.get("mpc_speed_weight", cls.mpc_speed_weight)),
            _nonneg(f"{p}.mpc_heading_weight", d.get("mpc_heading_weight", cls.mpc_heading_weight)),
            r,
            _positive(f"{p}.mpc_slack_weight", d.get("mpc_slack_weight", cls.mpc_slack_weight)),
        )


__all__ = ["Planner"]
