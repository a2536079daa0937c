"""Certificates: barrier and Lyapunov functions ``h(t, x)`` packaged with their autodiff
derivatives and class-K conditions, a library of barriers and Lyapunov functions, relative-degree
rectification, the paper's future-focused CBF, and
estimation-aware barriers (:mod:`cbfkit_mj.certificates.uncertainty`) that hold for the true
state when only an estimate and its covariance are known."""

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
from cbfkit_mj.certificates.future_focused import (
    future_focused,
    future_focused_tube,
    tube_minimum,
)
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
from cbfkit_mj.certificates.uncertainty import (
    chi_radius,
    chi_tail,
    ellipsoid_margin,
    error_radius,
    gaussian_quantile,
    measurement_robust,
    risk_bounded,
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
    "future_focused_tube",
    "tube_minimum",
    "measurement_robust",
    "risk_bounded",
    "ellipsoid_margin",
    "error_radius",
    "gaussian_quantile",
    "chi_radius",
    "chi_tail",
    "goal_distance",
    "quadratic_lyapunov",
    "rectify_relative_degree",
    "relative_degree",
    "drift_derivative",
    "RectifiedPackage",
]
