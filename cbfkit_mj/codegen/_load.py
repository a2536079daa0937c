"""Import a generated model package from its folder (a convenience for notebooks and tests)."""

from __future__ import annotations

import importlib
import importlib.util
import os
import sys
from pathlib import Path
from types import ModuleType

from ._templates import MARKER


def load_model(directory: str | os.PathLike[str], model_name: str) -> ModuleType:
    """Import ``directory/model_name`` (written by ``generate_model``) and return the package.

    The package is registered in ``sys.modules`` under ``model_name`` (a previously loaded
    version of it, with all its submodules, is dropped first, so regenerating and loading
    again gives the new code). ``sys.path`` is left unchanged. A module of that name that was
    not generated is never replaced: ``ValueError``.
    """
    folder = Path(directory) / model_name
    init = folder / "__init__.py"
    if not init.is_file() or MARKER not in init.read_text(encoding="utf-8")[:400]:
        raise ValueError(
            f"directory/model_name must be a package written by generate_model, got {str(folder)!r}"
        )
    existing = sys.modules.get(model_name)
    if existing is not None and MARKER not in (existing.__doc__ or ""):
        raise ValueError(
            f"model_name {model_name!r} is already imported as a different module "
            f"({getattr(existing, '__file__', None)!r})"
        )
    for name in [n for n in sys.modules if n == model_name or n.startswith(model_name + ".")]:
        del sys.modules[name]
    importlib.invalidate_caches()
    spec = importlib.util.spec_from_file_location(
        model_name, init, submodule_search_locations=[str(folder)]
    )
    if spec is None or spec.loader is None:  # pragma: no cover - spec_from_file_location on .py
        raise ValueError(f"cannot import {str(folder)!r}")
    module = importlib.util.module_from_spec(spec)
    sys.modules[model_name] = module
    try:
        spec.loader.exec_module(module)
    except BaseException:
        del sys.modules[model_name]
        raise
    return module
