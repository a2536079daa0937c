"""One rule for the trials a Monte Carlo run shows: its kept trials (``select_kept``), the same
in the Rerun recording, ``distance.png`` and ``paths_grid.png``, each stating the true count."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from cbfkit_mj.hsr import figures, figures_common, figures_distance
from cbfkit_mj.hsr.recording import record_monte_carlo
from cbfkit_mj.hsr.totals import select_kept, worst_first

TRIALS, KEEP_WORST, KEEP_SAMPLE = 12, 3, 7  # 7 to 10 kept trials: more than the grid's panels


@pytest.fixture(scope="module")
def result():
    from cbfkit_mj.hsr.montecarlo import run_monte_carlo
    from cbfkit_mj.hsr.scenario import Scenario, replace

    scenario = replace(
        Scenario(),
        simulation={"duration": 2.0},
        montecarlo={"keep_worst": KEEP_WORST, "keep_sample": KEEP_SAMPLE},
    )
    return run_monte_carlo(
        scenario, trials=TRIALS, seed=0, backend="unicycle", controller="nominal"
    )


def _worst_first_kept(result) -> list[int]:
    kept = np.asarray(result.trajectories.trial_index)
    return [int(kept[i]) for i in worst_first(result.min_distance[kept], kept)]


def test_kept_trials_are_select_kept(result):
    index = np.arange(TRIALS)
    want = index[select_kept(result.min_distance, index, KEEP_WORST, KEEP_SAMPLE)]
    np.testing.assert_array_equal(result.trajectories.trial_index, want)
    assert len(result.trajectories) > figures_common.GRID_PANELS


def test_recording_holds_exactly_the_kept_trials(result, tmp_path):
    kept = [int(i) for i in result.trajectories.trial_index]
    out = record_monte_carlo(result, tmp_path / "mc.rrd")
    worst = [t.trial_index for t in out.worst]
    sample = [t.trial_index for t in out.sample]
    assert sorted(worst + sample) == kept
    assert worst == _worst_first_kept(result)[:KEEP_WORST]  # the scenario's keep_worst
    assert sample == sorted(set(kept) - set(worst))


def test_distance_figure_draws_and_counts_the_kept_trials(result):
    k, b = len(result.trajectories), result.trials
    fig = figures_distance.distance_figure(result)
    full, zoom = fig.axes[:2]
    assert f"{k} kept trials of {b}" in full.get_title()
    for ax in (full, zoom):
        curves = [ln for ln in ax.get_lines() if len(ln.get_xdata()) == result.num_steps]
        assert len(curves) == k
    labels = full.get_legend_handles_labels()[1]
    worst = _worst_first_kept(result)[0]
    assert f"trial {worst} (worst kept)" in labels
    assert f"the other {k - 1} kept" in labels


def test_paths_grid_says_how_many_of_the_kept_trials_it_shows(result):
    k, n = len(result.trajectories), figures_common.GRID_PANELS
    fig = figures.paths_grid_figure(result)
    assert len(fig.axes) == n
    assert f"{n} of {k} kept trials" in fig._suptitle.get_text()
    shown = [int(ax.get_title().split(":")[0].removeprefix("trial ")) for ax in fig.axes]
    assert shown == _worst_first_kept(result)[:n]
    everything = figures.paths_grid_figure(result, max_trials=k)
    assert f"{k} kept trials of {result.trials}" in everything._suptitle.get_text()


def test_write_figures_and_recording_agree(result, tmp_path):
    paths = figures.write_figures(result, tmp_path)
    assert {p.name for p in paths} >= {"distance.png", "paths_grid.png"}
    out = record_monte_carlo(result, tmp_path / "mc.rrd")
    assert len(out.worst) + len(out.sample) == len(result.trajectories)


def test_trial_numbers_from_a_later_first_trial(result, tmp_path):
    shift = 100
    tr = dataclasses.replace(
        result.trajectories, trial_index=result.trajectories.trial_index + shift
    )
    later = dataclasses.replace(result, trajectories=tr, first_trial=shift)
    out = record_monte_carlo(later, tmp_path / "later.rrd")
    got = sorted(t.trial_index for t in (*out.worst, *out.sample))
    assert got == [int(i) + shift for i in result.trajectories.trial_index]
    assert figures_common.worst_kept(later) == figures_common.worst_kept(result)
    assert (
        f"trial {_worst_first_kept(result)[0] + shift} (worst kept)"
        in (figures_distance.distance_figure(later).axes[0].get_legend_handles_labels()[1])
    )
