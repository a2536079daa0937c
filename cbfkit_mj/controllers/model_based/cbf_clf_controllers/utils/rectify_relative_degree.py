"""Paper import path ``...cbf_clf_controllers.utils.rectify_relative_degree`` (Listing 3)."""

from cbfkit_mj.certificates.rectify import (
    RectifiedPackage,
    rectify_relative_degree,
    relative_degree,
)

__all__ = ["rectify_relative_degree", "relative_degree", "RectifiedPackage"]
