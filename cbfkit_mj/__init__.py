"""cbfkit-mj: control barrier functions in JAX, with a MuJoCo/MJX lab for the Toyota HSR.

The public API, re-exported here. The functional core (models, integrators, sensors,
estimators, simulator, certificates, controllers, QP) is imported eagerly; the parts that pull in
large optional dependencies (MuJoCo for the HSR lab, Rerun for recordings, ROS 2, Ray) are loaded
on first attribute access, so ``import cbfkit_mj`` stays fast and works without them.

The paper's listings run with ``cbfkit`` replaced by ``cbfkit_mj``::

    from cbfkit_mj import simulator
    from cbfkit_mj.sensors import perfect
    from cbfkit_mj.estimators import naive
    from cbfkit_mj.integration import forward_euler
    from cbfkit_mj.controllers import vanilla_cbf_clf_qp_controller
    from cbfkit_mj.certificates import rectify_relative_degree, concatenate_certificates
"""

from __future__ import annotations

import importlib
from typing import Any

from cbfkit_mj import (
    certificates,
    controllers,
    estimators,
    integration,
    perturbations,
    qp,
    sensors,
    simulation,
    simulator,
    stl,
    systems,
)
from cbfkit_mj.certificates import (
    certificate_package,
    concatenate_certificates,
    exponential_barrier,
    linear_class_k,
    rectify_relative_degree,
    zeroing_barrier,
)
from cbfkit_mj.controllers import (
    lqr,
    proportional_unicycle,
    risk_aware_cbf_qp_controller,
    robust_cbf_qp_controller,
    vanilla_cbf_clf_qp_controller,
)
from cbfkit_mj.estimators import (
    extended_kalman_filter,
    kalman_filter,
    naive,
    unscented_kalman_filter,
)
from cbfkit_mj.integration import euler_maruyama, forward_euler, runge_kutta_4
from cbfkit_mj.perturbations import bounded_disturbance, stochastic
from cbfkit_mj.qp import INFEASIBLE, SOLVED, QPStatus, solve_qp
from cbfkit_mj.sensors import gaussian, perfect
from cbfkit_mj.simulator import execute, monte_carlo
from cbfkit_mj.systems import (
    ODE,
    SDE,
    DisturbedODE,
    PartialObservation,
    disturbed_ode,
    dynamic_unicycle,
    kinematic_bicycle,
    kinematic_unicycle,
    partial_observation,
    sde,
)

__version__ = "0.1.0"

# name -> (module, attribute or None for the module itself): loaded on first access
_LAZY = {
    "hsr": ("cbfkit_mj.hsr", None),
    "codegen": ("cbfkit_mj.codegen", None),
    "recording": ("cbfkit_mj.recording", None),
    "requirements": ("cbfkit_mj.requirements", None),
    "ros": ("cbfkit_mj.ros", None),
    "scale": ("cbfkit_mj.scale", None),
    "sweep": ("cbfkit_mj.sweep", None),
    "falsify": ("cbfkit_mj.falsify", None),
    "generate_model": ("cbfkit_mj.codegen", "generate_model"),
    "load_model": ("cbfkit_mj.codegen", "load_model"),
    "Scenario": ("cbfkit_mj.hsr.scenario", "Scenario"),
    "load_scenario": ("cbfkit_mj.hsr.scenario", "load_scenario"),
    "simulate_hsr": ("cbfkit_mj.hsr.closed_loop", "simulate"),
    "run_monte_carlo": ("cbfkit_mj.hsr.montecarlo", "run_monte_carlo"),
    "record_trial": ("cbfkit_mj.recording", "record_trial"),
    "record_monte_carlo": ("cbfkit_mj.recording", "record_monte_carlo"),
}


def __getattr__(name: str) -> Any:
    try:
        module, attr = _LAZY[name]
    except KeyError:
        raise AttributeError(f"module 'cbfkit_mj' has no attribute {name!r}") from None
    value = importlib.import_module(module)
    if attr is not None:
        value = getattr(value, attr)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))


__all__ = [
    "DisturbedODE",
    "INFEASIBLE",
    "ODE",
    "PartialObservation",
    "QPStatus",
    "SDE",
    "SOLVED",
    "bounded_disturbance",
    "certificate_package",
    "certificates",
    "concatenate_certificates",
    "controllers",
    "disturbed_ode",
    "dynamic_unicycle",
    "estimators",
    "euler_maruyama",
    "execute",
    "exponential_barrier",
    "extended_kalman_filter",
    "forward_euler",
    "gaussian",
    "integration",
    "kalman_filter",
    "kinematic_bicycle",
    "kinematic_unicycle",
    "linear_class_k",
    "lqr",
    "monte_carlo",
    "naive",
    "partial_observation",
    "perfect",
    "perturbations",
    "proportional_unicycle",
    "qp",
    "rectify_relative_degree",
    "risk_aware_cbf_qp_controller",
    "robust_cbf_qp_controller",
    "runge_kutta_4",
    "sde",
    "sensors",
    "simulation",
    "simulator",
    "solve_qp",
    "stl",
    "stochastic",
    "systems",
    "unscented_kalman_filter",
    "vanilla_cbf_clf_qp_controller",
    "zeroing_barrier",
    *_LAZY,
]
