"""Paper import path ``cbfkit.controllers.utils`` (Listing 3); thin aliases."""

from cbfkit_mj.controllers.utils import barrier_conditions, certificate_packager

__all__ = ["barrier_conditions", "certificate_packager"]
