"""Paper import path ``cbfkit.controllers.model_based.cbf_clf_controllers`` (Listing 3)."""

from cbfkit_mj.controllers.cbf_clf_qp import vanilla_cbf_clf_qp_controller
from cbfkit_mj.controllers.risk_aware import risk_aware_cbf_qp_controller
from cbfkit_mj.controllers.robust import robust_cbf_qp_controller

__all__ = [
    "vanilla_cbf_clf_qp_controller",
    "robust_cbf_qp_controller",
    "risk_aware_cbf_qp_controller",
]
