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
        CL._fused_core.cache_clear()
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
        CL._fused_core.cache_clear()
    for name in traced._fields:
        np.testing.assert_array_equal(getattr(exported, name), getattr(traced, name), err_msg=name)
        np.testing.assert_array_equal(getattr(loaded, name), getattr(traced, name), err_msg=name)


def test_split_and_join_round_trip_and_share_a_skeleton():
    from cbfkit_mj.hsr.scenario_params import TRACED_FIELDS, join, split

    sc = load_scenario("hsr_corridor")
    other = replace(sc, controller={"alpha": 2.5, "horizon": 1.5}, human={"speed": [0.2, 0.9]})
    (skel_a, pa), (skel_b, pb) = split(sc), split(other)
    assert skel_a == skel_b and hash(skel_a) == hash(skel_b)
    joined = join(skel_a, {k: v.tolist() for k, v in pa.items()})
    for table, name in TRACED_FIELDS:  # the numbers as the program sees them: float32
        want = np.float32(getattr(getattr(sc, table), name))
        np.testing.assert_array_equal(np.float32(getattr(getattr(joined, table), name)), want)
    assert replace(joined, controller={}, human={}).robot == sc.robot
    assert float(pb["controller.alpha"]) == 2.5 and pb["human.speed"].tolist() == [
        pytest.approx(0.2),
        pytest.approx(0.9),
    ]
    assert len(pa) == len(TRACED_FIELDS)
    # a field outside the table is part of the key
    assert split(replace(sc, robot={"v_max": 0.2}))[0] != skel_a


def test_scenarios_differing_in_traced_numbers_share_one_compiled_program():
    """Two scenarios that differ in the class-K gain, the horizon and the human's speed range:
    one compiled program (the second call traces nothing), and its results are those of each
    scenario (they differ, and equal a run of that scenario alone)."""
    base = replace(load_scenario("hsr_corridor"), simulation={"duration": 1.0})
    other = replace(base, controller={"alpha": 3.0, "horizon": 1.0}, human={"speed": [0.8, 0.9]})
    keys = CL.trial_keys(0, 4)
    CL._fused_core.cache_clear()
    a = CL.simulate(base, keys, "unicycle", "cbf", record=True)
    b = CL.simulate(other, keys, "unicycle", "cbf", record=True)
    info = CL._fused_core.cache_info()
    assert info.misses == 1 and info.hits == 1, info
    assert not np.array_equal(a.record.human, b.record.human)  # the speeds were applied
    CL._fused_core.cache_clear()
    alone = CL.simulate(other, keys, "unicycle", "cbf", record=True)
    np.testing.assert_array_equal(alone.record.robot, b.record.robot)
    np.testing.assert_array_equal(alone.metrics.min_distance, b.metrics.min_distance)
