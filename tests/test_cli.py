"""The ``cbfkit-mj run`` / ``montecarlo`` command line: outputs, determinism, user errors."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest

import cbfkit_mj.cli as cli
from cbfkit_mj.cli import build_parser, main

TIMING_KEYS = {"wall_s", "env_steps_per_s", "chunk_wall_s", "steady_env_steps_per_s"}

TINY = """
name = "tiny"
[simulation]
duration = 3.0
[goal]
position = [0.6, 0.0]
[human]
crossing_time = [1.0, 2.0]
speed = [0.3, 0.4]
[controller]
kind = "nominal"
[montecarlo]
chunk_size = 4
keep_worst = 2
keep_sample = 1
"""


@pytest.fixture(autouse=True)
def only_hsr_commands(monkeypatch):
    """Build the command line from this feature's module alone (the other subcommands have
    their own tests)."""
    monkeypatch.setattr(cli, "COMMAND_MODULES", ("cbfkit_mj.hsr.cli",))


@pytest.fixture
def tiny(tmp_path: Path) -> Path:
    p = tmp_path / "tiny.toml"
    p.write_text(TINY)
    return p


def _deterministic(summary: dict) -> dict:
    return {k: v for k, v in summary.items() if k not in TIMING_KEYS}


def test_subcommands_are_registered(capsys):
    parser = build_parser()
    for cmd in ("run", "montecarlo"):
        with pytest.raises(SystemExit) as e:
            parser.parse_args([cmd, "--help"])
        assert e.value.code == 0
    out = capsys.readouterr().out
    assert "--backend" in out and "--rerun" in out


def test_montecarlo_writes_summary_table_and_figures(
    tiny: Path, tmp_path: Path, capsys, monkeypatch
):
    # a narrow COLUMNS and a long path: not a TTY, so the summary keeps its fixed width
    monkeypatch.setenv("COLUMNS", "30")
    out = tmp_path / ("a_long_output_directory_name_" * 3) / "mc"
    rc = main(
        [
            "montecarlo",
            str(tiny),
            "--trials",
            "6",
            "--seed",
            "3",
            "--backend",
            "unicycle",
            "--controller",
            "nominal",
            "--out",
            str(out),
            "--no-progress",
        ]
    )
    assert rc == 0
    summary = json.loads((out / "summary.json").read_text())
    for key in (
        "trials",
        "collisions",
        "collision_rate",
        "goal_reached_rate",
        "min_distance",
        "corridor_violations",
        "qp_infeasible_steps",
        "env_steps_per_s",
        "wall_s",
        "backend",
        "seed",
    ):
        assert key in summary
    assert summary["trials"] == 6 and summary["seed"] == 3 and summary["backend"] == "unicycle"
    assert summary["controller"] == "nominal" and summary["qp_infeasible_steps"] == 0
    assert "no QP" in summary["qp_infeasible_explanation"]
    with open(out / "trials.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 6 and rows[0]["trial"] == "0"
    assert sum(int(r["collision"]) for r in rows) == summary["collisions"]
    assert min(float(r["min_distance"]) for r in rows) == pytest.approx(summary["min_distance"])
    # the safe-set metrics: per trial in trials.csv, counted and bounded in summary.json
    below = [float(r["min_distance"]) < summary["safe_distance"] for r in rows]
    assert [bool(int(r["safe_set_violation"])) for r in rows] == below
    assert summary["safe_set_violations"] == sum(below)
    assert summary["safe_set_violation_rate"] == pytest.approx(sum(below) / 6)
    lo, hi = summary["safe_set_violation_rate_ci95"]
    assert 0.0 <= lo <= summary["safe_set_violation_rate"] <= hi <= 1.0
    depth = max(float(r["safe_set_violation_depth"]) for r in rows)
    assert summary["safe_set_violation_depth_max"] == pytest.approx(depth)
    assert depth == pytest.approx(
        max(0.0, summary["safe_distance"] - summary["min_distance"]), abs=1e-6
    )
    for key, col in (
        ("speed_limit_violations", "speed_limit_violation"),
        ("collisions_robot_moving", "collision_robot_moving"),
        ("fallback_brake_steps", "fallback_brake_steps"),
        ("guard_steps", "guard_steps"),
    ):
        assert summary[key] == sum(int(r[col]) for r in rows), key
    assert summary["fallback_brake_steps"] == 0 and summary["guard_steps"] == 0  # no QP
    for png in (
        "paths.png",
        "distance.png",
        "min_distance_hist.png",
        "controls.png",
        "paths_grid.png",
    ):
        data = (out / png).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000
    scenario = json.loads((out / "scenario.json").read_text())
    assert scenario["name"] == "tiny" and scenario["simulation"]["duration"] == 3.0
    printed = capsys.readouterr().out
    lines = printed.splitlines()
    for label in (
        "collision rate",
        "goal reached rate",
        "trials with an infeasible QP",
        "env steps / s",
        "safe-set violations (d < R)",
        "safe-set violation rate [95 % CI]",
        "max safe-set violation depth [m]",
        "speed-limit violations",
        "collisions, robot moving",
        "bases knocked over (tilt > 45 deg)",
    ):
        assert any(label in line for line in lines), label  # each row on one line
    assert any(str(out / "summary.json") in line for line in lines)  # paths never wrapped
    assert "\x1b[" not in printed  # no colour codes in a pipe

    # same seed, same summary (timings aside); another seed, other trials
    again = tmp_path / "mc2"
    assert (
        main(
            [
                "montecarlo",
                str(tiny),
                "--trials",
                "6",
                "--seed",
                "3",
                "--backend",
                "unicycle",
                "--controller",
                "nominal",
                "--out",
                str(again),
                "--quiet",
            ]
        )
        == 0
    )
    second = json.loads((again / "summary.json").read_text())
    assert _deterministic(second) == _deterministic(summary)
    other = tmp_path / "mc3"
    assert (
        main(
            [
                "montecarlo",
                str(tiny),
                "--trials",
                "6",
                "--seed",
                "4",
                "--backend",
                "unicycle",
                "--controller",
                "nominal",
                "--out",
                str(other),
                "--quiet",
            ]
        )
        == 0
    )
    third = json.loads((other / "summary.json").read_text())
    assert third["min_distance_mean"] != summary["min_distance_mean"]


def test_run_is_one_trial_of_the_same_sequence(tiny: Path, tmp_path: Path):
    mc = tmp_path / "mc"  # chunks of one trial: the program `run` uses
    assert (
        main(
            [
                "montecarlo",
                str(tiny),
                "--trials",
                "3",
                "--seed",
                "1",
                "--backend",
                "unicycle",
                "--controller",
                "cbf",
                "--chunk-size",
                "1",
                "--out",
                str(mc),
                "--quiet",
            ]
        )
        == 0
    )
    run = tmp_path / "run"
    assert (
        main(
            [
                "run",
                str(tiny),
                "--seed",
                "1",
                "--trial",
                "2",
                "--backend",
                "unicycle",
                "--controller",
                "cbf",
                "--out",
                str(run),
                "--quiet",
            ]
        )
        == 0
    )
    one = json.loads((run / "summary.json").read_text())
    assert one["trials"] == 1 and one["controller"] == "cbf"
    with open(mc / "trials.csv") as f:
        rows = list(csv.DictReader(f))
    with open(run / "trials.csv") as f:
        (single,) = list(csv.DictReader(f))
    assert single["trial"] == "2"
    assert float(single["min_distance"]) == pytest.approx(float(rows[2]["min_distance"]), abs=1e-5)
    assert (run / "paths.png").is_file() and not (run / "paths_grid.png").exists()


def test_rerun_recording_is_written(tiny: Path, tmp_path: Path):
    pytest.importorskip("rerun")
    rrd = tmp_path / "rec" / "mc.rrd"
    # (6 trials: the program of the summary test, compiled once; no --controller: the
    # scenario's kind, nominal)
    assert (
        main(
            [
                "montecarlo",
                str(tiny),
                "--trials",
                "6",
                "--seed",
                "3",
                "--backend",
                "unicycle",
                "--out",
                str(tmp_path / "o"),
                "--rerun",
                str(rrd),
                "--quiet",
            ]
        )
        == 0
    )
    assert rrd.is_file() and rrd.stat().st_size > 1000
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert summary["controller"] == "nominal"


def test_controller_defaults_to_the_scenario_kind(tiny: Path):
    from cbfkit_mj.hsr.cli import controller_kind
    from cbfkit_mj.hsr.scenario import CONTROLLER_KINDS, load_scenario

    parser = build_parser()
    scenario = load_scenario(tiny)
    assert controller_kind(parser.parse_args(["run", str(tiny)]), scenario) == "nominal"
    for kind in CONTROLLER_KINDS:
        args = parser.parse_args(["montecarlo", str(tiny), "--controller", kind])
        assert controller_kind(args, scenario) == kind
    shipped = parser.parse_args(["montecarlo"])  # the shipped scenario's kind
    assert controller_kind(shipped, load_scenario(shipped.scenario)) == "robust_cbf"


def test_summary_title_breaks_between_phrases_only(monkeypatch):
    import io

    from rich.console import Console

    import cbfkit_mj.hsr.cli as hsr_cli

    summary = {
        "scenario": "hsr_corridor",
        "controller": "robust_cbf",
        "backend": "unicycle",
        "seed": 12345,
        "trials": 4096,
        "collisions": 1,
        "collisions_robot_moving": 0,
        "collision_rate": 1 / 4096,
        "goal_reached_rate": 1.0,
        "time_to_goal_mean": 20.5,
        "min_distance": 0.5,
        "collision_distance": 0.465,
        "safe_distance": 0.565,
        "safe_set_violations": 7,
        "safe_set_violation_rate": 7 / 4096,
        "safe_set_violation_rate_ci95": [0.00083, 0.0035],
        "safe_set_violation_depth_max": 0.065,
        "speed_limit_violations": 0,
        "corridor_violations": 0,
        "qp_infeasible_steps": 0,
        "qp_infeasible_trials": 0,
        "env_steps_per_s": 1.0e4,
        "wall_s": 3.0,
    }
    phrases = ["hsr_corridor: robust_cbf controller", "unicycle backend", "seed 12345"]
    for width in (80, 44):
        buf = io.StringIO()
        monkeypatch.setattr(
            hsr_cli, "_console", lambda w=width, b=buf: Console(file=b, width=w, color_system=None)
        )
        hsr_cli._print_summary(summary, Path("out"), [], None)
        lines = buf.getvalue().splitlines()
        assert max(len(line) for line in lines if not line.startswith("wrote")) <= width
        top = next(i for i, line in enumerate(lines) if "┏" in line)  # the table's top
        title = [line.strip().rstrip(",") for line in lines[:top]]
        assert [p for line in title for p in line.split(", ")] == phrases, (width, title)
        if width == 80:
            assert len(title) == 1  # one line on an 80-column terminal
            rate = next(line for line in lines if "safe-set violation rate" in line)
            assert "0.001709 [0.00083, 0.0035]" in rate


BAD = [
    ("[human]\nspeed = [0.6, 0.3]\n", "human.speed", "[0.6, 0.3]"),
    ("[robot]\nv_max = 1.0\n", "robot.v_max", "1.0"),
    ("[human]\nmodle = 'careless'\n", "human.modle", "careless"),
    ("[controller\n", "<file>", "not valid TOML"),
]


@pytest.mark.parametrize("text, field, value", BAD)
def test_bad_scenario_is_a_usage_error(tmp_path: Path, capsys, text: str, field: str, value: str):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    rc = main(["montecarlo", str(p), "--trials", "2", "--out", str(tmp_path / "o")])
    assert rc == 2
    err = capsys.readouterr().err
    assert field in err and value in err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_other_usage_errors(tiny: Path, tmp_path: Path, capsys):
    assert main(["run", str(tmp_path / "nope.toml"), "--out", str(tmp_path / "o")]) == 2
    assert "cannot be read" in capsys.readouterr().err
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert main(["run", str(tiny), "--out", str(blocker)]) == 2
    assert "--out must be a directory" in capsys.readouterr().err
    assert main(["run", str(tiny), "--out", str(tmp_path / "o"), "--rerun", "x.txt"]) == 2
    assert "--rerun must name a .rrd file" in capsys.readouterr().err
    for argv in (
        ["montecarlo", "--trials", "0"],
        ["montecarlo", "--backend", "gpu"],
        ["run", "--controller", "mpc"],
    ):
        with pytest.raises(SystemExit) as e:
            main(argv)
        assert e.value.code == 2


def test_entry_point_exit_code_and_no_traceback(tmp_path: Path):
    p = tmp_path / "bad.toml"
    p.write_text("[simulation]\ndt = -1\n")
    code = (
        "import sys, cbfkit_mj.cli as c; c.COMMAND_MODULES = ('cbfkit_mj.hsr.cli',); "
        "sys.exit(c.main())"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code, "montecarlo", str(p), "--out", str(tmp_path / "o")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2
    assert "simulation.dt" in proc.stderr and "-1" in proc.stderr
    assert "Traceback" not in proc.stderr
