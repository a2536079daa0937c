"""Model library: control-affine ``dynamics(x) -> (f (n,), g (n, m))`` factories, each with a
simple nominal controller ``controller(t, x) -> (u, data)``; ``models`` holds the model classes of
the paper (disturbed ODE, SDE, partial observation).

Every model is a factory function here, called to get its ``dynamics``::

    single_integrator(dim=2)   double_integrator(dim=2)   omnidirectional()
    kinematic_unicycle()       dynamic_unicycle()         kinematic_bicycle(wheelbase, lr)
    van_der_pol(mu=1.0)

Each lives in a module of the same family (``unicycle`` and ``bicycle`` are modules here, with
their controllers, e.g. ``unicycle.dynamic_goal_controller``). Where the module and its factory
share a name (``single_integrator``, ``double_integrator``, ``omnidirectional``,
``van_der_pol``), the name here is the factory, and it carries the module's other public names as
attributes (``double_integrator.goal_controller``, ``van_der_pol.stabilizing_controller``); the
module itself stays importable by its path (``from cbfkit_mj.systems.double_integrator import
goal_controller``, ``importlib.import_module("cbfkit_mj.systems.double_integrator")``). The
``<model>_dynamics`` names are aliases of those factories.
"""

from __future__ import annotations

from types import ModuleType
from typing import Any

from cbfkit_mj.systems import (
    bicycle,
    models,
    unicycle,
)
from cbfkit_mj.systems import double_integrator as _double_integrator_module
from cbfkit_mj.systems import omnidirectional as _omnidirectional_module
from cbfkit_mj.systems import single_integrator as _single_integrator_module
from cbfkit_mj.systems import van_der_pol as _van_der_pol_module
from cbfkit_mj.systems._common import arc, wrap_angle
from cbfkit_mj.systems.bicycle import kinematic_bicycle
from cbfkit_mj.systems.models import (
    ODE,
    SDE,
    DisturbedODE,
    PartialObservation,
    disturbed_ode,
    partial_observation,
    sde,
)
from cbfkit_mj.systems.unicycle import dynamic_unicycle, kinematic_unicycle


def _factory(module: ModuleType) -> Any:
    """The factory of ``module`` named like it, carrying the module's public names."""
    name = module.__name__.rpartition(".")[2]
    factory = getattr(module, name)
    for attr in module.__all__:
        setattr(factory, attr, getattr(module, attr))
    return factory


double_integrator = _factory(_double_integrator_module)
omnidirectional = _factory(_omnidirectional_module)
single_integrator = _factory(_single_integrator_module)
van_der_pol = _factory(_van_der_pol_module)

double_integrator_dynamics = double_integrator
omnidirectional_dynamics = omnidirectional
single_integrator_dynamics = single_integrator
van_der_pol_dynamics = van_der_pol

del _double_integrator_module, _omnidirectional_module, _single_integrator_module
del _van_der_pol_module

__all__ = [
    # dynamics factories
    "single_integrator",
    "double_integrator",
    "omnidirectional",
    "kinematic_unicycle",
    "dynamic_unicycle",
    "kinematic_bicycle",
    "van_der_pol",
    # modules with the controllers and closed-form helpers of a model family
    "bicycle",
    "models",
    "unicycle",
    # aliases of the factories
    "double_integrator_dynamics",
    "single_integrator_dynamics",
    "omnidirectional_dynamics",
    "van_der_pol_dynamics",
    # model classes
    "ODE",
    "DisturbedODE",
    "SDE",
    "PartialObservation",
    "disturbed_ode",
    "sde",
    "partial_observation",
    # helpers
    "arc",
    "wrap_angle",
]
