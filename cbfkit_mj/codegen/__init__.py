"""Code generation: model packages (plant, controllers, certificates) from expression strings.

``generate_model`` is the paper's Listing 1 (``from cbfkit_mj.codegen.generate_model import
generate_model``); ``load_model`` imports a generated package without touching ``sys.path``.
"""

from ._expressions import CONSTANTS, FUNCTIONS, CodegenError
from ._load import load_model
from .generate_model import build_sources, generate_model

__all__ = [
    "CONSTANTS",
    "FUNCTIONS",
    "CodegenError",
    "build_sources",
    "generate_model",
    "load_model",
]
