"""Tests of cbfkit_mj.hsr.sharding and cbfkit_mj.hsr.streaming: sharding over forced host
devices, streaming, kept trials, budgets.

The sharded runs need several JAX devices, which XLA makes only if
``XLA_FLAGS=--xla_force_host_platform_device_count=4`` is set before JAX starts: they run once
in a subprocess (module fixture) that saves every result, and the tests check its output.
The subprocess compiles three closed-loop programs (the test's cost; in parallel threads, XLA
compiles without the GIL): one device with 12 trials (48 streamed in chunks), 4 devices with 12
trials each (48 sharded in one run), and the recording program of the kept trials.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from cbfkit_mj._paths import DEFAULT_SCENARIO
from cbfkit_mj.hsr import results, sharding, streaming
from cbfkit_mj.hsr.results import METRIC_NAMES
from cbfkit_mj.hsr.scenario import load_scenario, replace

TRIALS, CHUNK, DEVICES, WORST, SAMPLE = 48, 12, 4, 3, 1

# A short trial in which the human crosses the robot's path at once: the CBF-QP's constraints
# are active (and at times infeasible) from the first steps, so its branches are exercised.
SCENARIO_CHANGES = {
    "simulation": {"duration": 0.6},
    "human": {"crossing_time": [1.0, 3.0], "aim_offset": [-0.5, 0.5]},
}

_WORKER = textwrap.dedent(f"""
    import json, os, sys
    from concurrent.futures import ThreadPoolExecutor
    import numpy as np
    import jax
    from cbfkit_mj.hsr import results, sharding, streaming
    from cbfkit_mj._paths import DEFAULT_SCENARIO
    from cbfkit_mj.hsr import closed_loop as cl
    from cbfkit_mj.hsr.results import METRIC_NAMES
    from cbfkit_mj.hsr.scenario import load_scenario, replace

    out = sys.argv[1]
    s = replace(load_scenario(DEFAULT_SCENARIO), **{SCENARIO_CHANGES!r})
    assert len(jax.devices()) == {DEVICES}, jax.devices()
    mesh1 = sharding.local_mesh(jax.devices()[:1])
    mesh4 = sharding.local_mesh()
    seg = cl.segment_length(s.simulation.num_steps)
    # compile the three closed-loop programs at once (runs below then find them compiled)
    for rec in (False, True):
        cl._fused_programs(s, "unicycle", "cbf", rec, seg)
    jobs = [(False, mesh1, {CHUNK}), (False, mesh4, {CHUNK}), (True, mesh1, {WORST + SAMPLE})]
    with ThreadPoolExecutor(len(jobs)) as ex:
        nbytes = list(ex.map(
            lambda a: sharding.program_bytes(s, "unicycle", "cbf", a[0], seg, a[1], a[2]), jobs))
    # one device, trials streamed in chunks of {CHUNK}, worst + sample trajectories kept
    s1 = streaming.run_streaming(s, {TRIALS}, seed=3, chunk_size={CHUNK}, mesh=mesh1,
                             keep_worst={WORST}, keep_sample={SAMPLE})
    # 4 devices, one sharded chunk of {TRIALS} ({CHUNK} a device)
    s4 = streaming.run_streaming(s, {TRIALS}, seed=3, chunk_size={TRIALS}, mesh=mesh4,
                             keep_worst=0, keep_sample=0, keep_metrics=False)
    sh = sharding.simulate_sharded(s, cl.trial_keys(3, {TRIALS}), "unicycle", record=False,
                                mesh=mesh4)
    arrays = {{}}
    for tag, m in (("s1", s1.metrics), ("sh", sh.metrics._asdict())):
        for k in METRIC_NAMES:
            arrays[f"{{tag}}.{{k}}"] = np.asarray(m[k])
    tr = s1.trajectories
    arrays["kept.index"] = tr.trial_index
    arrays["kept.distance"] = tr.distance[:, :, 0, 0]  # robot 0 to person 0
    arrays["kept.robot0"] = tr.robot[:, 0, 0]
    inits = jax.vmap(lambda k: cl.trial_init(k, s))(cl.trial_keys(3, {TRIALS}))
    arrays["robot0"] = np.asarray(inits.robot0)[:, 0]
    per_trial = sharding.trial_bytes(s, "unicycle", "cbf", False, seg, mesh4, {CHUNK})
    budgets = [int(per_trial * f) for f in (0.5, 1, 1.5, 3, 7.9, 12, 12.5, 40, 1e3, 1e6)]
    chunks = [sharding.chunk_size_for_budget(s, "unicycle", "cbf", b, mesh4, max_chunk=4000,
                                          probe_per_device={CHUNK}) for b in budgets]
    mc_sum = s1.to_monte_carlo().summary()
    st_sum = s4.summary()  # from the device totals: s4 kept no per-trial metrics
    s1_sum = s1.summary()  # s1 kept them: montecarlo.summarize itself
    skip = ("wall_s", "env_steps_per_s", "chunk_wall_s", "steady_env_steps_per_s")
    info = {{
        "totals_summary_vs_mc": {{k: [st_sum.get(k), v] for k, v in mc_sum.items()
                                 if k not in skip and k in st_sum}},
        "totals_summary_missing": sorted(set(results.TOTALS_SUMMARY_KEYS) - set(st_sum)),
        "kept_summary_vs_mc": {{k: [s1_sum.get(k), v] for k, v in mc_sum.items()
                               if k not in skip}},
        "devices": len(jax.devices()),
        "s1_totals": s1.totals, "s4_totals": s4.totals,
        "s1_chunk": s1.chunk_size, "s4_chunk": s4.chunk_size, "s4_devices": s4.n_devices,
        "s1_chunks_run": len(s1.chunk_wall_s),
        "per_trial": per_trial, "budgets": budgets, "chunks": chunks,
        "program_bytes_1": nbytes[0], "program_bytes_4": nbytes[1],
        "default_budget": sharding.default_memory_budget(mesh4),
        "host_available": sharding._host_available_bytes(),
        "max_chunk": sharding._max_chunk(s, 4),
    }}
    np.savez(os.path.join(out, "arrays.npz"), **arrays)
    with open(os.path.join(out, "info.json"), "w") as f:
        json.dump(info, f)
""")


@pytest.fixture(scope="module")
def run4(tmp_path_factory):
    out = tmp_path_factory.mktemp("scale4")
    env = dict(os.environ)
    env["XLA_FLAGS"] = (
        env.get("XLA_FLAGS", "") + f" --xla_force_host_platform_device_count={DEVICES}"
    ).strip()
    env["JAX_PLATFORMS"] = "cpu"
    proc = subprocess.run(
        [
            sys.executable,
            "-W",
            "error",
            "-W",
            "ignore::DeprecationWarning",
            "-c",
            _WORKER,
            str(out),
        ],
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    arrays = dict(np.load(out / "arrays.npz"))
    info = json.loads((out / "info.json").read_text())
    return arrays, info


def _metrics(arrays, tag):
    return {k: arrays[f"{tag}.{k}"] for k in METRIC_NAMES}


def test_scenario_exercises_the_qp(run4):
    arrays, info = run4
    one = _metrics(arrays, "s1")
    assert info["devices"] == DEVICES
    # the test is only meaningful if trials differ and the QP's constraints bite
    assert np.unique(one["min_distance"]).size == TRIALS
    assert 0 < int((one["qp_infeasible_steps"] > 0).sum()) < TRIALS
    assert 0 < int(one["collision"].sum()) < TRIALS


def test_sharded_equals_single_device_bitwise(run4):
    """48 trials sharded over 4 devices (12 each) in one run == the same 48 trials on one
    device streamed in 4 chunks of 12: bit for bit (each device runs the per-trial program on
    its 12 trials, exactly as the single device does)."""
    arrays, info = run4
    s1, sh = (_metrics(arrays, t) for t in ("s1", "sh"))
    assert info["s4_devices"] == DEVICES and info["s4_chunk"] == TRIALS
    assert info["s1_chunk"] == CHUNK and info["s1_chunks_run"] == TRIALS // CHUNK
    for k in METRIC_NAMES:
        assert s1[k].shape == (TRIALS,), k
        np.testing.assert_array_equal(sh[k], s1[k], err_msg=k)
    # the streamed sharded run's on-device totals are those of the single-device run
    assert info["s4_totals"] == info["s1_totals"]


def test_device_totals_match_per_trial_metrics(run4):
    arrays, info = run4
    m = _metrics(arrays, "s1")
    inf = m["qp_infeasible_steps"] > 0
    r = replace(load_scenario(DEFAULT_SCENARIO), **SCENARIO_CHANGES).safe_distance
    for tag in ("s1_totals", "s4_totals"):
        t = info[tag]
        assert t["trials"] == TRIALS
        for k, x in m.items():
            if x.dtype == np.bool_:
                assert t[f"{k}.count"] == int(x.sum()), k
            elif np.issubdtype(x.dtype, np.integer):
                assert t[f"{k}.sum"] == int(x.sum()), k
                assert t[f"{k}.max"] == int(x.max()), k
            else:
                fin = np.isfinite(x)
                assert t[f"{k}.finite"] == int(fin.sum()), k
                assert t[f"{k}.min"] == pytest.approx(float(x.min()), abs=1e-6), k
                if fin.any():
                    assert t[f"{k}.max"] == pytest.approx(float(x[fin].max()), abs=1e-6), k
                    assert t[f"{k}.sum"] == pytest.approx(float(x[fin].sum()), rel=1e-5), k
        assert t["qp_infeasible_trials"] == int(inf.sum())
        assert t["collisions_in_infeasible_trials"] == int((m["collision"] & inf).sum())
        assert t["qp_infeasible_min_distance"] == pytest.approx(
            float(m["min_distance"][inf].min()), abs=1e-6
        )
        assert t["qp_infeasible_early_trials"] == int((m["qp_infeasible_first_t"] < 1.0).sum())
        assert t["safe_set_violation.count"] == int((m["min_distance"] < r).sum())


def test_streaming_summary_equals_monte_carlo_summary(run4):
    """With per-trial metrics kept the streaming summary is montecarlo.summarize's; from the
    on-device totals alone it has the keys of TOTALS_SUMMARY_KEYS (and every integer metric's
    sum), with summarize's values."""
    _, info = run4

    def same(got, want, key):
        if want is None or isinstance(want, str):
            assert got == want, key
        else:
            assert got == pytest.approx(want, rel=1e-5, abs=1e-6), key

    for key, (got, want) in info["kept_summary_vs_mc"].items():
        same(got, want, key)
    assert info["totals_summary_missing"] == []
    shared = info["totals_summary_vs_mc"]
    assert set(results.TOTALS_SUMMARY_KEYS) <= set(shared)
    for key, (got, want) in shared.items():
        same(got, want, key)


def test_kept_trials_are_the_worst_and_the_sample(run4):
    arrays, _ = run4
    md = arrays["s1.min_distance"]
    index = arrays["kept.index"]
    worst = np.argsort(md, kind="stable")[:WORST]
    # brute force: the WORST smallest minimum distances, plus trials 0..SAMPLE-1
    assert md[worst].max() < np.delete(md, worst).min()
    assert sorted(index.tolist()) == sorted(set(worst.tolist()) | set(range(SAMPLE)))
    assert index.tolist() == sorted(index.tolist())
    # the recorded trajectories are those trials: same start, same closest approach (to float32
    # rounding: the re-run is another batch size, which XLA vectorises differently)
    np.testing.assert_allclose(arrays["kept.robot0"], arrays["robot0"][index], rtol=0, atol=1e-6)
    np.testing.assert_allclose(arrays["kept.distance"].min(axis=1), md[index], rtol=0, atol=1e-6)


def test_chunk_sizing_is_monotone_and_bounded(run4):
    _, info = run4
    per_trial, budgets, chunks = info["per_trial"], info["budgets"], info["chunks"]
    assert per_trial > 0
    assert chunks == sorted(chunks)  # non-decreasing in the budget
    for b, c in zip(budgets, chunks, strict=True):
        assert c % DEVICES == 0 and DEVICES <= c <= 4000
        if b >= per_trial:  # fits: each device's share times the per-trial bytes
            assert (c // DEVICES) * per_trial <= b
        if c < 4000:  # and it is the largest multiple that fits
            assert (c // DEVICES + 1) * per_trial > b
    assert chunks[0] == DEVICES  # less than a trial's worth: one trial a device
    assert chunks[-1] == 4000  # capped by max_chunk
    # the analysis is per device: the same per-device batch needs the same bytes
    assert info["program_bytes_4"] == pytest.approx(info["program_bytes_1"], rel=0.1)
    assert per_trial * CHUNK >= info["program_bytes_4"]
    assert 1 <= info["default_budget"] <= info["host_available"] // 4 // DEVICES
    assert info["max_chunk"] % DEVICES == 0


# --- cheap checks in this process (one device, nothing compiled) --------------------------------


def test_select_kept_against_brute_force():
    rng = np.random.default_rng(0)
    for _ in range(50):
        n = int(rng.integers(1, 40))
        md = rng.choice([0.1, 0.2, 0.3, 0.5], n) if rng.random() < 0.5 else rng.random(n)
        index = rng.permutation(1000)[:n] + 5
        k, sample = int(rng.integers(0, 6)), int(rng.integers(0, 4))
        pick = streaming.select_kept(md, index, k, sample, first=5)
        order = sorted(range(n), key=lambda i: (md[i], index[i]))  # ties by trial number
        want = set(order[:k]) | {i for i in range(n) if index[i] < 5 + sample}
        assert set(pick.tolist()) == want
        assert list(index[pick]) == sorted(index[pick])


def test_totals_come_from_the_metric_table():
    from cbfkit_mj.hsr import metrics as M
    from cbfkit_mj.hsr import totals as T

    assert streaming.SPECIAL_TOTALS == tuple(d.name for d in M.DERIVED)
    assert [streaming.total_kind(n) for n in streaming.SPECIAL_TOTALS] == [
        "min" if d.reduce == "min" else "sum" for d in M.DERIVED
    ]
    assert [
        streaming.total_kind(n)
        for n in ("guard_steps.sum", "guard_steps.max", "min_distance.min", "collision.count")
    ] == ["sum", "max", "min", "sum"]
    for key in (
        "safe_set_violations",
        "safe_set_violation_rate_ci95",
        "safe_set_violation_depth_max",
        "speed_limit_violations",
        "collisions_robot_moving",
        "fallback_brake_steps",
        "guard_steps",
    ):
        assert key in results.TOTALS_SUMMARY_KEYS
    assert streaming.select_kept is T.select_kept


def test_padded_size_and_bad_inputs():
    assert [sharding.padded_size(n, 4) for n in (1, 4, 5, 8, 9)] == [4, 4, 8, 8, 12]
    s = replace(load_scenario(DEFAULT_SCENARIO), simulation={"duration": 0.1})
    with pytest.raises(ValueError, match="n_devices"):
        sharding.padded_size(3, 0)
    with pytest.raises(ValueError, match="trials"):
        streaming.run_streaming(s, 0)
    with pytest.raises(ValueError, match="backend"):
        streaming.run_streaming(s, 4, backend="bullet")
    with pytest.raises(ValueError, match="memory_budget"):
        streaming.run_streaming(s, 4, memory_budget=0)
    with pytest.raises(ValueError, match="chunk_size"):
        streaming.run_streaming(s, 4, chunk_size=-2)
    with pytest.raises(ValueError, match="first_trial"):
        streaming.run_streaming(s, 4, first_trial=-1)
    with pytest.raises(ValueError, match="segment_steps"):
        sharding.simulate_sharded(s, np.zeros(0), segment_steps=7)
    with pytest.raises(ValueError, match="backend"):
        sharding.simulate_sharded(s, np.zeros(0), backend="mujoco")
    with pytest.raises(ValueError, match="devices"):
        sharding.local_mesh([])
