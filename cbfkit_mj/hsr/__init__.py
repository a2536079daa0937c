"""The HSR lab: MJCF scene, physics backends (MJX, MuJoCo C) and the unicycle abstraction.

Keep this a plain list of re-exports, one block per module.
"""

from cbfkit_mj.hsr import constants
from cbfkit_mj.hsr.physics import (
    BACKENDS,
    HUMAN_CONTACT_MODES,
    Backend,
    HSRModel,
    base_centre,
    build_model,
    centre_distance,
    make_backend,
    unicycle_to_wheels,
    wheels_to_unicycle,
)

__all__ = [
    # constants
    "constants",
    # physics
    "BACKENDS",
    "HUMAN_CONTACT_MODES",
    "Backend",
    "HSRModel",
    "base_centre",
    "build_model",
    "centre_distance",
    "make_backend",
    "unicycle_to_wheels",
    "wheels_to_unicycle",
]
