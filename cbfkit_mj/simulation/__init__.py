"""Paper-style import path: ``from cbfkit_mj.simulation import simulator`` (CBFkit Listing 4)."""

from cbfkit_mj import simulator

__all__ = ["simulator"]
