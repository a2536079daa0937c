"""Tests of cbfkit_mj.hsr.sweep: grid files, cells == separate Monte Carlo runs, CLI outputs, Ray.

The simulating tests share one short scenario and a 2-cell grid over the human's speed, with
the nominal controller (its closed loop compiles in a few seconds; the sweep machinery does not
depend on the controller). Compiled programs are cached per scenario, so the CLI run reuses
those of the in-process sweep; the Ray workers are fresh processes and compile their cell.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from cbfkit_mj import cli
from cbfkit_mj._paths import DEFAULT_SCENARIO
from cbfkit_mj.hsr import constants as C
from cbfkit_mj.hsr import sweep, totals
from cbfkit_mj.hsr.montecarlo import run_monte_carlo
from cbfkit_mj.hsr.results import METRIC_NAMES
from cbfkit_mj.hsr.scenario import ScenarioError, load_scenario, replace

TRIALS, SEED = 16, 5
CONTROLLER = "nominal"
GRID = {"human": {"speed": [0.35, [0.6, 0.9]]}}


@pytest.fixture(scope="module")
def scenario():
    return replace(
        load_scenario(DEFAULT_SCENARIO),
        simulation={"duration": 0.8},
        human={"crossing_time": [1.0, 3.0], "aim_offset": [-0.5, 0.5]},
    )


@pytest.fixture(scope="module")
def local(scenario):
    grid = sweep.parse_grid(GRID)
    return sweep.run_sweep(
        scenario,
        grid,
        TRIALS,
        seed=SEED,
        backend="unicycle",
        controller=CONTROLLER,
        return_metrics=True,
    )


def _toml_value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return repr(v)


def _write_scenario(path, scenario):
    lines = []
    tables = []
    for k, v in scenario.to_dict().items():
        if isinstance(v, dict):
            tables.append((k, v))
        else:
            lines.append(f"{k} = {_toml_value(v)}")
    for name, table in tables:
        lines.append(f"\n[{name}]")
        lines += [f"{k} = {_toml_value(v)}" for k, v in table.items()]
    path.write_text("\n".join(lines) + "\n")
    assert load_scenario(path) == scenario


# --- the grid (no simulation) ---------------------------------------------------------------------


def test_grid_cells_are_the_product_in_file_order(tmp_path):
    f = tmp_path / "g.toml"
    f.write_text('"controller.alpha" = [0.5, 1.0, 2.0]\n[human]\nspeed = [0.4, [0.6, 0.9]]\n')
    grid = sweep.load_grid(f)
    assert grid.fields == ("controller.alpha", "human.speed")
    assert len(grid) == 6
    cells = grid.cells()
    assert [c["controller.alpha"] for c in cells] == [0.5, 0.5, 1.0, 1.0, 2.0, 2.0]
    assert [c["human.speed"] for c in cells] == [0.4, (0.6, 0.9)] * 3
    j = tmp_path / "g.json"
    j.write_text(
        json.dumps({"controller.alpha": [0.5, 1.0, 2.0], "human.speed": [0.4, [0.6, 0.9]]})
    )
    assert sweep.load_grid(j) == grid


def test_example_grid_is_valid():
    grid = sweep.load_grid(Path(DEFAULT_SCENARIO).parent / "sweep_grid.toml")
    base = load_scenario(DEFAULT_SCENARIO)
    scenarios = sweep.check_grid(base, grid)
    assert len(scenarios) == len(grid) == 24
    assert {
        "controller.alpha",
        "controller.horizon",
        "controller.safe_distance",
        "human.speed",
    } == set(grid.fields)


def test_safe_distance_sets_the_margin():
    base = load_scenario(DEFAULT_SCENARIO)
    s = sweep.cell_scenario(base, {"controller.safe_distance": 0.6, "human.radius": 0.3})
    assert s.safe_distance == pytest.approx(0.6)
    assert s.controller.safety_margin == pytest.approx(0.6 - C.BASE_RADIUS - 0.3)
    with pytest.raises(ScenarioError, match="controller.safe_distance"):
        sweep.cell_scenario(base, {"controller.safe_distance": 0.3})
    with pytest.raises(ScenarioError, match="together"):
        sweep.cell_scenario(
            base, {"controller.safe_distance": 0.6, "controller.safety_margin": 0.1}
        )


@pytest.mark.parametrize(
    "data, needle",
    [
        ({}, "at least one field"),
        ({"alpha": [1.0]}, "'alpha'"),
        ({"controller": {"alpha": 1.0}}, "grid.controller.alpha"),
        ({"controller": {"alpha": []}}, "grid.controller.alpha"),
        ({"controller": {"alpha": [1.0, 1.0]}}, "repeated"),
    ],
)
def test_parse_grid_errors_name_the_field(data, needle):
    with pytest.raises(sweep.SweepError, match=needle):
        sweep.parse_grid(data)


def test_wilson_interval_closed_form():
    lo, hi = totals.wilson_interval(5, 10)
    assert (lo, hi) == (pytest.approx(0.2366, abs=1e-4), pytest.approx(0.7634, abs=1e-4))
    lo, hi = totals.wilson_interval(0, 20)  # upper bound z^2 / (n + z^2)
    z2 = 1.959963984540054**2
    assert lo == 0.0 and hi == pytest.approx(z2 / (20 + z2))
    assert all(math.isnan(v) for v in totals.wilson_interval(0, 0))


@pytest.mark.parametrize(
    "grid_text, needles",
    [
        ('"controller.alpah" = [1.0]\n', ["controller.alpah"]),
        ('"controller.alpha" = [1.0, -2.0]\n', ["controller.alpha", "-2.0"]),
        ('"human.speed" = [[0.9, 0.3]]\n', ["human.speed", "0.9"]),
        ('"controller.safe_distance" = [0.2]\n', ["controller.safe_distance", "0.2"]),
        ('"controller.alpha" = 1.0\n', ["grid.controller.alpha", "1.0"]),
        ('"controller.alpha" = [1.0\n', ["not valid TOML"]),
        ('"controller.kind" = ["cbf", "fast"]\n', ["controller.kind", "fast"]),
    ],
)
def test_cli_bad_grid_exits_2_naming_the_field(tmp_path, capsys, grid_text, needles):
    f = tmp_path / "bad.toml"
    f.write_text(grid_text)
    out = tmp_path / "out"
    code = cli.main(
        [
            "sweep",
            str(DEFAULT_SCENARIO),
            "--grid",
            str(f),
            "--trials",
            "4",
            "--out",
            str(out),
            "--quiet",
        ]
    )
    err = capsys.readouterr().err
    assert code == 2
    assert err.startswith("cbfkit-mj: error:") and "Traceback" not in err
    for needle in needles:
        assert needle in err
    assert not out.exists()  # nothing ran


def test_controllers_and_a_kind_axis_conflict(tmp_path, capsys):
    grid = sweep.parse_grid({"controller": {"kind": ["cbf", "nominal"]}})
    with pytest.raises(sweep.SweepError, match="controller.kind"):
        sweep.with_controllers(grid, "cbf")
    with pytest.raises(sweep.SweepError, match="'fast'"):
        sweep.with_controllers(sweep.parse_grid(GRID), ["cbf", "fast"])
    with pytest.raises(sweep.SweepError, match="distinct"):
        sweep.with_controllers(sweep.parse_grid(GRID), ["cbf", "cbf"])
    plain = sweep.parse_grid(GRID)
    assert sweep.with_controllers(plain, None) == (plain, None)
    assert sweep.with_controllers(plain, "risk_cbf") == (plain, "risk_cbf")
    axis, kind = sweep.with_controllers(plain, ["risk_cbf", "nominal"])
    assert kind is None and axis.fields == ("controller.kind", "human.speed")
    assert [c["controller.kind"] for c in axis.cells()] == ["risk_cbf"] * 2 + ["nominal"] * 2
    # the command line: the same error, exit 2, nothing run
    f = tmp_path / "g.toml"
    f.write_text('"controller.kind" = ["cbf", "nominal"]\n')
    out = tmp_path / "out"
    code = cli.main(
        [
            "sweep",
            "--grid",
            str(f),
            "--controller",
            "cbf",
            "robust_cbf",
            "--out",
            str(out),
            "--quiet",
        ]
    )
    err = capsys.readouterr().err
    assert code == 2 and "controller.kind" in err and "robust_cbf" in err
    assert not out.exists()
    with pytest.raises(SystemExit):
        cli.main(["sweep", "--grid", str(f), "--controller", "fast"])


def test_cli_missing_grid_file_exits_2(tmp_path, capsys):
    code = cli.main(["sweep", "--grid", str(tmp_path / "nope.toml"), "--quiet"])
    assert code == 2 and "nope.toml" in capsys.readouterr().err


# --- simulating ---------------------------------------------------------------------------------


def test_cells_equal_separate_monte_carlo_runs(scenario, local):
    assert local.engine == "local" and len(local.rows) == 2
    assert local.metrics is not None
    for cell, row, metrics in zip(local.cells, local.rows, local.metrics, strict=True):
        cell_s = sweep.cell_scenario(scenario, cell)
        assert cell_s.human.speed == ((0.35, 0.35) if cell["human.speed"] == 0.35 else (0.6, 0.9))
        mc = run_monte_carlo(cell_s, TRIALS, seed=SEED, backend="unicycle", controller=CONTROLLER)
        for k in METRIC_NAMES:
            np.testing.assert_array_equal(metrics[k], mc.metrics[k], err_msg=k)
        s = mc.summary()
        assert row["trials"] == TRIALS
        assert row["collisions"] == s["collisions"]
        assert row["collision_rate"] == pytest.approx(s["collision_rate"])
        assert row["goal_reached_rate"] == pytest.approx(s["goal_reached_rate"])
        assert row["min_distance"] == pytest.approx(s["min_distance"], abs=1e-6)
        assert row["min_distance_mean"] == pytest.approx(s["min_distance_mean"], rel=1e-5)
        assert row["qp_infeasible_trials"] == s["qp_infeasible_trials"]
        assert row["collision_rate_lo"] <= row["collision_rate"] <= row["collision_rate_hi"]
    # the cells differ (the swept parameter matters), or the test would prove little
    assert not np.array_equal(local.metrics[0]["min_distance"], local.metrics[1]["min_distance"])


def test_cli_writes_table_and_plots(tmp_path, scenario, local, capsys):
    scen = tmp_path / "short.toml"
    _write_scenario(scen, scenario)
    grid = tmp_path / "grid.json"
    grid.write_text(json.dumps(GRID))
    out = tmp_path / "sweep"
    code = cli.main(
        [
            "sweep",
            str(scen),
            "--grid",
            str(grid),
            "--trials",
            str(TRIALS),
            "--seed",
            str(SEED),
            "--controller",
            CONTROLLER,
            "--backend",
            "unicycle",
            "--out",
            str(out),
        ]
    )
    printed = capsys.readouterr().out
    assert code == 0
    assert "| human.speed |" in printed
    csv_lines = (out / "sweep.csv").read_text().splitlines()
    assert csv_lines[0].split(",")[:4] == ["human.speed", "controller", "trials", "collisions"]
    assert csv_lines[1].split(",")[1] == CONTROLLER
    assert len(csv_lines) == 3
    md = (out / "sweep.md").read_text()
    assert md.count("\n| ") == 3  # header + 2 cells
    report = json.loads((out / "sweep.json").read_text())
    assert report["cells"] == 2 and report["grid"] == {"human.speed": [0.35, [0.6, 0.9]]}
    for got, want in zip(report["rows"], local.rows, strict=True):
        for k in sweep.RESULT_COLUMNS:
            if k not in ("wall_s", "env_steps_per_s"):
                assert got[k] == pytest.approx(want[k], nan_ok=True), k
    assert report["figures"] == ["rates_human_speed.png"]
    png = (out / "rates_human_speed.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 5000


def test_a_kind_axis_gives_a_row_per_kind(scenario):
    """One sweep over every kind given: each row is that kind's own streamed run (metrics and
    the safety summary keys; that a cell equals a separate Monte Carlo run is checked above),
    and ``controller=[...]`` is the same as the grid axis."""
    from cbfkit_mj.hsr.streaming import run_streaming

    short = replace(scenario, simulation={"duration": 2.0})
    kinds = ["robust_cbf", "nominal"]
    grid = sweep.parse_grid({"controller": {"kind": kinds}, "human": {"speed": [0.35]}})
    res = sweep.run_sweep(short, grid, 8, seed=SEED, backend="unicycle", return_metrics=True)
    assert [r["controller"] for r in res.rows] == kinds
    assert res.controller == "robust_cbf, nominal"
    for cell, row, metrics in zip(res.cells, res.rows, res.metrics, strict=True):
        mc = run_streaming(
            sweep.cell_scenario(short, cell),
            8,
            seed=SEED,
            backend="unicycle",
            controller=cell["controller.kind"],
            keep_worst=0,
            keep_sample=0,
        )
        for k in METRIC_NAMES:
            np.testing.assert_array_equal(metrics[k], mc.metrics[k], err_msg=k)
        s = mc.summary()
        assert s["controller"] == cell["controller.kind"]
        assert row["collisions"] == s["collisions"]
        assert row["goal_reached_rate"] == pytest.approx(s["goal_reached_rate"])
        for k in sweep.SAFETY_KEYS:
            assert row[k] == pytest.approx(s.get(k), nan_ok=True), k
        assert set(sweep.RESULT_COLUMNS) <= set(row)
    # the kinds behave differently on the same trials
    assert not np.array_equal(res.metrics[0]["min_distance"], res.metrics[1]["min_distance"])
    # the same sweep with the kinds given as controllers (an axis in front)
    res2 = sweep.run_sweep(
        short,
        sweep.parse_grid({"human": {"speed": [0.35]}}),
        8,
        seed=SEED,
        backend="unicycle",
        controller=kinds,
    )
    assert res2.grid == grid and res2.cells == res.cells
    for a, b in zip(res.rows, res2.rows, strict=True):
        for k in sweep.RESULT_COLUMNS:
            if k not in ("wall_s", "env_steps_per_s"):
                assert a[k] == pytest.approx(b[k], nan_ok=True), k


def test_plots_one_per_field(tmp_path, local):
    """Two swept fields -> two plots whose points are the means over the other field."""
    grid = sweep.Grid(("controller.alpha", "human.speed"), ((0.5, 1.0), (0.35, (0.6, 0.9))))
    cells = grid.cells()
    rows = [
        {**local.rows[i % 2], "collision_rate": 0.1 * i, "goal_reached_rate": 1 - 0.1 * i}
        for i in range(4)
    ]
    res = sweep.SweepResult(
        grid, cells, rows, None, "test", "unicycle", CONTROLLER, SEED, TRIALS, "local", 1.0
    )
    paths = sweep.plot_rates(res, tmp_path)
    assert [p.name for p in paths] == ["rates_controller_alpha.png", "rates_human_speed.png"]
    assert all(p.read_bytes()[:4] == b"\x89PNG" for p in paths)


def test_ray_on_loopback_equals_local(scenario, local):
    ray = pytest.importorskip("ray")
    import psutil

    sweep.start_local_ray(num_cpus=2)
    try:
        assert ray.nodes()[0]["NodeManagerAddress"] == "127.0.0.1"
        # every daemon of this private Ray listens on loopback only
        me = psutil.Process()
        ours = {p.pid for p in me.children(recursive=True)}
        listening = [
            c.laddr.ip
            for c in psutil.net_connections(kind="inet")
            if c.status == psutil.CONN_LISTEN and c.pid in ours
        ]
        assert listening
        assert all(ip in ("127.0.0.1", "::ffff:127.0.0.1", "::1") for ip in listening), listening
        res = sweep.run_sweep(
            scenario,
            local.grid,
            TRIALS,
            seed=SEED,
            backend="unicycle",
            controller=CONTROLLER,
            ray_address="local",
            return_metrics=True,
        )
        assert ray.is_initialized()  # an instance it did not start is left running
    finally:
        ray.shutdown()
    assert res.engine == "ray"
    assert res.cells == local.cells
    for a, b in zip(res.metrics, local.metrics, strict=True):
        for k in METRIC_NAMES:
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    for a, b in zip(res.rows, local.rows, strict=True):
        for k in sweep.RESULT_COLUMNS:
            if k not in ("wall_s", "env_steps_per_s"):
                assert a[k] == pytest.approx(b[k], nan_ok=True), k
