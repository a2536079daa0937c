"""Paper import path ``cbfkit.controllers.utils.barrier_conditions.zeroing_barriers``."""

from cbfkit_mj.certificates.conditions import (
    cubic_class_k,
    generic_class_k,
    linear_class_k,
    power_class_k,
    tanh_class_k,
)

__all__ = ["linear_class_k", "cubic_class_k", "generic_class_k", "power_class_k", "tanh_class_k"]
