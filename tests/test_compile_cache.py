"""The command line's compilation cache: where it lives, ``--no-cache``, and the exported
programs a second process loads instead of tracing (same results as the traced program)."""

from __future__ import annotations

import numpy as np
import pytest

from cbfkit_mj.cli import build_parser
from cbfkit_mj.cli.cache import cache_directory
from cbfkit_mj.hsr import closed_loop as CL
from cbfkit_mj.hsr import programs
from cbfkit_mj.hsr.scenario import load_scenario, replace


def test_cache_directory_follows_the_environment(monkeypatch, tmp_path):
    monkeypatch.setenv("CBFKIT_MJ_CACHE_DIR", str(tmp_path / "here"))
    assert cache_directory() == tmp_path / "here"
    monkeypatch.delenv("CBFKIT_MJ_CACHE_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache_directory() == tmp_path / "xdg" / "cbfkit-mj" / "jax"


@pytest.mark.parametrize("command", ["run", "montecarlo", "sweep", "falsify"])
def test_every_command_takes_no_cache(command):
    parser = build_parser()
    extra = {"sweep": ["--grid", "g.toml"], "falsify": []}.get(command, [])
    args = parser.parse_args([command, *extra, "--no-cache"])
    assert args.no_cache is True
    assert parser.parse_args([command, *extra]).no_cache is False


def test_exported_programs_give_the_traced_programs_results(tmp_path):
    """First run traced (export off), second exports and writes, third loads from disk: the
    metrics of all three are bit-identical, and the files exist."""
    sc = replace(load_scenario("hsr_corridor"), simulation={"duration": 0.5})
    keys = CL.trial_keys(3, 4)

    def run():
        CL._fused_programs.cache_clear()
        return CL.simulate(sc, keys, "unicycle", "robust_cbf", record=False).metrics

    traced = run()
    try:
        programs.enable(tmp_path)
        exported = run()
        files = sorted(p.name for p in tmp_path.iterdir())
        assert any(f.startswith("fused_segment-") for f in files), files
        assert any(f.startswith("fused_start-") for f in files), files
        loaded = run()
    finally:
        programs.disable()
        CL._fused_programs.cache_clear()
    for name in traced._fields:
        np.testing.assert_array_equal(getattr(exported, name), getattr(traced, name), err_msg=name)
        np.testing.assert_array_equal(getattr(loaded, name), getattr(traced, name), err_msg=name)
