"""Certificates: barrier and Lyapunov functions ``h(t, x)`` packaged with their autodiff
derivatives and class-K conditions, a library of barriers and Lyapunov functions, relative-degree
rectification, and the paper's future-focused and corridor CBFs of the HSR experiment."""

from cbfkit_mj.certificates.barriers import (
    circle_obstacle,
    ellipse_obstacle,
    half_plane,
    moving_obstacle,
    rectangle_corridor,
    speed_limit,
)
from cbfkit_mj.certificates.conditions import (
    cubic_class_k,
    exponential_barrier,
    exponential_lyapunov,
    finite_time_lyapunov,
    fixed_time_lyapunov,
    generic_class_k,
    linear_class_k,
    power_class_k,
    reciprocal_barrier,
    tanh_class_k,
    zeroing_barrier,
)
from cbfkit_mj.certificates.future_focused import corridor_hr, future_focused
from cbfkit_mj.certificates.lyapunov import goal_distance, quadratic_lyapunov
from cbfkit_mj.certificates.package import (
    CertificateCollection,
    certificate_package,
    concatenate_certificates,
    empty_collection,
    num_certificates,
)
from cbfkit_mj.certificates.rectify import (
    RectifiedPackage,
    drift_derivative,
    rectify_relative_degree,
    relative_degree,
)

__all__ = [
    "CertificateCollection",
    "certificate_package",
    "concatenate_certificates",
    "empty_collection",
    "num_certificates",
    "linear_class_k",
    "cubic_class_k",
    "power_class_k",
    "tanh_class_k",
    "generic_class_k",
    "zeroing_barrier",
    "exponential_barrier",
    "reciprocal_barrier",
    "exponential_lyapunov",
    "finite_time_lyapunov",
    "fixed_time_lyapunov",
    "circle_obstacle",
    "ellipse_obstacle",
    "half_plane",
    "rectangle_corridor",
    "speed_limit",
    "moving_obstacle",
    "future_focused",
    "corridor_hr",
    "goal_distance",
    "quadratic_lyapunov",
    "rectify_relative_degree",
    "relative_degree",
    "drift_derivative",
    "RectifiedPackage",
]
