"""Where the shipped data lives: the MJCF assets and the scenario and sweep-grid TOML files.

They are package data (``cbfkit_mj/data/assets``, ``cbfkit_mj/data/scenarios``), read through
:mod:`importlib.resources`, so a wheel install has them just as a checkout or an editable install
does. MuJoCo resolves an MJCF ``<include>`` relative to the including file, so the paths here are
real file-system paths: the package's own folder when it is installed on disk (any wheel or
editable install), else (a zipped package) a copy extracted for the life of the process.
"""

from __future__ import annotations

import atexit
import tomllib
from contextlib import ExitStack
from importlib.resources import as_file, files
from pathlib import Path

_EXTRACTED = ExitStack()
atexit.register(_EXTRACTED.close)


def data_path(*parts: str) -> Path:
    """The file-system path of ``cbfkit_mj/data/<parts...>`` (a file or a folder)."""
    resource = files("cbfkit_mj").joinpath("data", *parts)
    if isinstance(resource, Path):
        return resource
    return _EXTRACTED.enter_context(as_file(resource))


ASSETS = data_path("assets")
SCENARIOS = data_path("scenarios")
HSR_SCENE = ASSETS / "hsr" / "scene.xml"
DEFAULT_SCENARIO = SCENARIOS / "hsr_corridor.toml"


def shipped_scenarios() -> dict[str, Path]:
    """The shipped scenarios by name: ``{"hsr_corridor": .../hsr_corridor.toml, ...}``.

    A shipped scenario is a TOML file of :data:`SCENARIOS` with a top-level ``name``; the sweep
    grids next to them (tables of dotted fields only) are not scenarios.
    """
    found: dict[str, Path] = {}
    for path in sorted(SCENARIOS.glob("*.toml")):
        try:
            data = tomllib.loads(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
            continue
        if isinstance(data.get("name"), str):
            found[path.stem] = path
    return found


__all__ = ["ASSETS", "DEFAULT_SCENARIO", "HSR_SCENE", "SCENARIOS", "data_path", "shipped_scenarios"]
