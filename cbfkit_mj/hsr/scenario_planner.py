"""The ``[planner]`` table of a scenario: the MPPI planner of the ``mppi_cbf`` controller kind.

``mppi_cbf`` plans the nominal input with MPPI (:mod:`cbfkit_mj.planners.mppi`) over the
robot-and-human model the CBF-QP uses, replanning every ``replan_every`` control steps with a
plan of ``horizon`` steps of ``replan_every`` control steps each (one plan step per replan);
the input is then filtered by the measurement-robust CBF-QP of ``robust_cbf`` (the guarantee
is the QP's). See :mod:`cbfkit_mj.hsr.planner`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from cbfkit_mj.hsr.scenario_fields import ScenarioError, _int, _nonneg, _positive, _vector


@dataclass(frozen=True)
class Planner:
    """MPPI settings: ``samples`` K rollouts per replan, ``horizon`` H plan steps,
    ``replan_every`` N control steps between replans and per plan step (a plan step of
    ``N simulation.dt`` seconds, a look-ahead of ``H N simulation.dt``), ``temperature``
    lambda (units of the cost), ``noise`` (2,) the std of the sampled ``[a, omega]``
    [m/s^2, rad/s]; the cost weights ``goal_weight`` (squared distance of the base centre to
    the goal [1/m^2]), ``terminal_weight`` (the same at the plan's end), ``speed_weight``
    (squared shortfall below ``v_max`` [s^2/m^2]) and ``barrier_weight`` (squared violation
    of the rollouts' barriers ``h_ff`` and corridor)."""

    samples: int = 128
    horizon: int = 20
    replan_every: int = 10
    temperature: float = 0.1
    noise: tuple[float, float] = (0.3, 0.6)
    goal_weight: float = 1.0
    terminal_weight: float = 10.0
    speed_weight: float = 2.0
    barrier_weight: float = 100.0

    @classmethod
    def parse(cls, d: Mapping[str, Any], p: str) -> Planner:
        noise = _vector(f"{p}.noise", d.get("noise", list(cls.noise)), 2)
        for i, s in enumerate(noise):
            if s <= 0:
                raise ScenarioError(f"{p}.noise[{i}]", s, "must be > 0")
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
        )


__all__ = ["Planner"]
