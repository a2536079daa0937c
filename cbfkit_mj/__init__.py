"""cbfkit-mj: control barrier functions in JAX, with a MuJoCo/MJX lab for the Toyota HSR.

The public API, re-exported here. Every name is loaded on first attribute access
(``cbfkit_mj.execute`` imports :mod:`cbfkit_mj.simulator` then), so ``import cbfkit_mj`` is
instant and pulls in neither JAX nor the large optional parts (MuJoCo, Rerun, ROS 2, Ray): the
ROS bridge's pure core runs on a robot PC without them.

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

# the functional core
_CORE = {
    "certificates": ("cbfkit_mj.certificates", None),
    "controllers": ("cbfkit_mj.controllers", None),
    "estimators": ("cbfkit_mj.estimators", None),
    "integration": ("cbfkit_mj.integration", None),
    "perturbations": ("cbfkit_mj.perturbations", None),
    "qp": ("cbfkit_mj.qp", None),
    "sensors": ("cbfkit_mj.sensors", None),
    "simulation": ("cbfkit_mj.simulation", None),
    "simulator": ("cbfkit_mj.simulator", None),
    "stl": ("cbfkit_mj.stl", None),
    "systems": ("cbfkit_mj.systems", None),
    "planners": ("cbfkit_mj.planners", None),
    "certificate_package": ("cbfkit_mj.certificates", "certificate_package"),
    "concatenate_certificates": ("cbfkit_mj.certificates", "concatenate_certificates"),
    "exponential_barrier": ("cbfkit_mj.certificates", "exponential_barrier"),
    "linear_class_k": ("cbfkit_mj.certificates", "linear_class_k"),
    "rectify_relative_degree": ("cbfkit_mj.certificates", "rectify_relative_degree"),
    "zeroing_barrier": ("cbfkit_mj.certificates", "zeroing_barrier"),
    "lqr": ("cbfkit_mj.controllers", "lqr"),
    "proportional_unicycle": ("cbfkit_mj.controllers", "proportional_unicycle"),
    "risk_aware_cbf_qp_controller": ("cbfkit_mj.controllers", "risk_aware_cbf_qp_controller"),
    "robust_cbf_qp_controller": ("cbfkit_mj.controllers", "robust_cbf_qp_controller"),
    "vanilla_cbf_clf_qp_controller": ("cbfkit_mj.controllers", "vanilla_cbf_clf_qp_controller"),
    "extended_kalman_filter": ("cbfkit_mj.estimators", "extended_kalman_filter"),
    "kalman_filter": ("cbfkit_mj.estimators", "kalman_filter"),
    "naive": ("cbfkit_mj.estimators", "naive"),
    "unscented_kalman_filter": ("cbfkit_mj.estimators", "unscented_kalman_filter"),
    "euler_maruyama": ("cbfkit_mj.integration", "euler_maruyama"),
    "forward_euler": ("cbfkit_mj.integration", "forward_euler"),
    "runge_kutta_4": ("cbfkit_mj.integration", "runge_kutta_4"),
    "bounded_disturbance": ("cbfkit_mj.perturbations", "bounded_disturbance"),
    "stochastic": ("cbfkit_mj.perturbations", "stochastic"),
    "INFEASIBLE": ("cbfkit_mj.qp", "INFEASIBLE"),
    "SOLVED": ("cbfkit_mj.qp", "SOLVED"),
    "QPStatus": ("cbfkit_mj.qp", "QPStatus"),
    "solve_qp": ("cbfkit_mj.qp", "solve_qp"),
    "gaussian": ("cbfkit_mj.sensors", "gaussian"),
    "perfect": ("cbfkit_mj.sensors", "perfect"),
    "execute": ("cbfkit_mj.simulator", "execute"),
    "monte_carlo": ("cbfkit_mj.simulator", "monte_carlo"),
    "ODE": ("cbfkit_mj.systems", "ODE"),
    "SDE": ("cbfkit_mj.systems", "SDE"),
    "DisturbedODE": ("cbfkit_mj.systems", "DisturbedODE"),
    "PartialObservation": ("cbfkit_mj.systems", "PartialObservation"),
    "disturbed_ode": ("cbfkit_mj.systems", "disturbed_ode"),
    "dynamic_unicycle": ("cbfkit_mj.systems", "dynamic_unicycle"),
    "kinematic_bicycle": ("cbfkit_mj.systems", "kinematic_bicycle"),
    "kinematic_unicycle": ("cbfkit_mj.systems", "kinematic_unicycle"),
    "partial_observation": ("cbfkit_mj.systems", "partial_observation"),
    "sde": ("cbfkit_mj.systems", "sde"),
}

# name -> (module, attribute or None for the module itself): loaded on first access
_LAZY = {
    **_CORE,
    "hsr": ("cbfkit_mj.hsr", None),
    "gym": ("cbfkit_mj.gym", None),
    "codegen": ("cbfkit_mj.codegen", None),
    "recording": ("cbfkit_mj.hsr.recording", None),
    "requirements": ("cbfkit_mj.hsr.requirements", None),
    "ros": ("cbfkit_mj.ros", None),
    "streaming": ("cbfkit_mj.hsr.streaming", None),
    "sweep": ("cbfkit_mj.hsr.sweep", None),
    "falsify": ("cbfkit_mj.hsr.falsification", None),
    "generate_model": ("cbfkit_mj.codegen", "generate_model"),
    "load_model": ("cbfkit_mj.codegen", "load_model"),
    "Scenario": ("cbfkit_mj.hsr.scenario", "Scenario"),
    "load_scenario": ("cbfkit_mj.hsr.scenario", "load_scenario"),
    "simulate_hsr": ("cbfkit_mj.hsr.closed_loop", "simulate"),
    "run_monte_carlo": ("cbfkit_mj.hsr.montecarlo", "run_monte_carlo"),
    "MonteCarloResult": ("cbfkit_mj.hsr.results", "MonteCarloResult"),
    "summarize": ("cbfkit_mj.hsr.results", "summarize"),
    "record_trial": ("cbfkit_mj.hsr.recording", "record_trial"),
    "record_monte_carlo": ("cbfkit_mj.hsr.recording", "record_monte_carlo"),
}


def _version() -> str:
    """The installed distribution's version (defined once, in pyproject.toml)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("cbfkit-mj")
    except PackageNotFoundError:  # a source tree on sys.path, not installed
        return "0+unknown"


def __getattr__(name: str) -> Any:
    if name == "__version__":  # read on first access: importlib.metadata is not instant
        globals()[name] = value = _version()
        return value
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


__all__ = sorted(_LAZY)
