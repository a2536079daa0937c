"""Where the shipped assets and scenarios live (repository root for an editable install)."""

from __future__ import annotations

import os
from pathlib import Path

ROOT = Path(os.environ.get("CBFKIT_MJ_ROOT", Path(__file__).resolve().parents[1]))
ASSETS = ROOT / "assets"
SCENARIOS = ROOT / "scenarios"
HSR_SCENE = ASSETS / "hsr" / "scene.xml"
DEFAULT_SCENARIO = SCENARIOS / "hsr_corridor.toml"
