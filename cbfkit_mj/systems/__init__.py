"""Model library: control-affine ``dynamics(x) -> (f (n,), g (n, m))`` factories, one module per
model, each with a simple nominal controller ``controller(t, x) -> (u, data)``; ``models`` holds
the model classes of the paper (disturbed ODE, SDE, partial observation)."""

from cbfkit_mj.systems import (
    bicycle,
    double_integrator,
    models,
    omnidirectional,
    single_integrator,
    unicycle,
    van_der_pol,
)
from cbfkit_mj.systems._common import arc, wrap_angle
from cbfkit_mj.systems.bicycle import kinematic_bicycle
from cbfkit_mj.systems.double_integrator import double_integrator as double_integrator_dynamics
from cbfkit_mj.systems.models import (
    ODE,
    SDE,
    DisturbedODE,
    PartialObservation,
    disturbed_ode,
    partial_observation,
    sde,
)
from cbfkit_mj.systems.omnidirectional import omnidirectional as omnidirectional_dynamics
from cbfkit_mj.systems.single_integrator import single_integrator as single_integrator_dynamics
from cbfkit_mj.systems.unicycle import dynamic_unicycle, kinematic_unicycle
from cbfkit_mj.systems.van_der_pol import van_der_pol as van_der_pol_dynamics

__all__ = [
    # modules (each has plant(...), a goal/stabilising controller and closed-form helpers)
    "bicycle",
    "double_integrator",
    "models",
    "omnidirectional",
    "single_integrator",
    "unicycle",
    "van_der_pol",
    # dynamics factories
    "dynamic_unicycle",
    "kinematic_unicycle",
    "kinematic_bicycle",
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
