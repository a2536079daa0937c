"""Paper import path ``...cbf_clf_controllers.utils`` (Listing 3)."""

from cbfkit_mj.controllers.model_based.cbf_clf_controllers.utils.rectify_relative_degree import (
    rectify_relative_degree,
)

__all__ = ["rectify_relative_degree"]
