"""Controllers ``controller(t, x) -> (u, data)``: the CBF-CLF-QP (vanilla, robust to bounded
disturbances, risk-aware for SDEs) and nominal laws (proportional unicycle, LQR)."""

from cbfkit_mj.controllers.cbf_clf_qp import (
    CertificateRows,
    build_qp_controller,
    evaluate_certificates,
    vanilla_cbf_clf_qp_controller,
)
from cbfkit_mj.controllers.nominal import (
    linearize,
    lqr,
    lqr_gain,
    lqr_linearized,
    lqr_unicycle,
    proportional_unicycle,
)
from cbfkit_mj.controllers.risk_aware import (
    failure_bound,
    risk_aware_cbf_qp_controller,
    risk_margin,
    sup_abs_brownian_tail,
)
from cbfkit_mj.controllers.robust import robust_cbf_qp_controller

__all__ = [
    "vanilla_cbf_clf_qp_controller",
    "robust_cbf_qp_controller",
    "risk_aware_cbf_qp_controller",
    "build_qp_controller",
    "evaluate_certificates",
    "CertificateRows",
    "risk_margin",
    "failure_bound",
    "sup_abs_brownian_tail",
    "proportional_unicycle",
    "lqr_gain",
    "lqr",
    "linearize",
    "lqr_linearized",
    "lqr_unicycle",
]
