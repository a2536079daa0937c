"""Paper import path ``cbfkit.controllers.model_based`` (Listing 3); thin aliases."""

from cbfkit_mj.controllers.model_based import cbf_clf_controllers

__all__ = ["cbf_clf_controllers"]
