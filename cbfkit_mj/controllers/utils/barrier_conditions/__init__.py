"""Paper import path ``cbfkit.controllers.utils.barrier_conditions`` (Listing 3)."""

from cbfkit_mj.controllers.utils.barrier_conditions import zeroing_barriers

__all__ = ["zeroing_barriers"]
