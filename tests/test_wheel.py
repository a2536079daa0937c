"""The package as a wheel: it ships its data, installs and runs outside the repository.

``test_wheel_installs_and_runs`` builds the wheel from a copy of the sources, installs it
(without dependencies) into a fresh virtual environment that sees this environment's
site-packages through a ``.pth`` file (not the editable ``cbfkit_mj``: ``.pth`` files of an added
directory are not run), and runs ``cbfkit-mj run`` from an empty folder. Deselect it with
``-m "not wheel"``.
"""

from __future__ import annotations

import csv
import json
import os
import shutil
import site
import subprocess
import sys
import tomllib
import zipfile
from importlib.metadata import version
from pathlib import Path

import pytest

from cbfkit_mj import _paths
from cbfkit_mj.hsr.scenario import ScenarioError, load_scenario

REPO = Path(__file__).resolve().parents[1]
PACKAGE = REPO / "cbfkit_mj"
TIMEOUT = 300  # s, per command

SHORT = """
name = "short"
[simulation]
duration = 1.0
[controller]
kind = "cbf"
"""

FIGURES = ("paths.png", "distance.png", "min_distance_hist.png", "controls.png")

CHECK = """
import json
import mujoco
import cbfkit_mj
from cbfkit_mj import _paths
from cbfkit_mj.hsr.scenario import load_scenario

mujoco.MjModel.from_xml_path(str(_paths.HSR_SCENE))
print(json.dumps({
    "file": cbfkit_mj.__file__,
    "version": cbfkit_mj.__version__,
    "scene": str(_paths.HSR_SCENE),
    "shipped": sorted(_paths.shipped_scenarios()),
    "by_name": load_scenario("hsr_corridor").name,
}))
"""


# --- the shipped data, in this environment -----------------------------------------------------


def test_shipped_data_is_package_data():
    data = PACKAGE / "data"
    assert _paths.ASSETS == data / "assets" and _paths.SCENARIOS == data / "scenarios"
    assert _paths.HSR_SCENE.is_file() and _paths.DEFAULT_SCENARIO.is_file()
    assert (PACKAGE / "py.typed").is_file()


def test_shipped_scenarios_are_the_scenario_files():
    shipped = _paths.shipped_scenarios()
    assert shipped["hsr_corridor"] == _paths.DEFAULT_SCENARIO
    assert "sweep_grid" not in shipped  # a sweep grid, not a scenario
    for name, path in shipped.items():
        assert load_scenario(path).name == name


def test_load_scenario_by_name(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    monkeypatch.chdir(tmp_path)
    default = load_scenario(_paths.DEFAULT_SCENARIO)
    assert load_scenario("hsr_corridor") == default
    assert load_scenario("hsr_corridor.toml") == default
    (tmp_path / "hsr_corridor.toml").write_text('name = "local"\n[simulation]\nduration = 1.0\n')
    assert load_scenario("hsr_corridor.toml").name == "local"  # a file wins over a name
    assert load_scenario("hsr_corridor") == default  # no file named so: the shipped one
    for bad in ("hsr_coridor", "sweep_grid"):
        with pytest.raises(
            ScenarioError,
            match=r"neither a scenario file nor a shipped scenario "
            r"\(shipped: .*hsr_corridor",
        ):
            load_scenario(bad)
    with pytest.raises(ScenarioError, match=r"cannot be read .*shipped scenarios by name: "):
        load_scenario(tmp_path / "missing" / "hsr_corridor.toml")


def test_version_is_the_distributions():
    import cbfkit_mj

    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    assert "version" not in project.get("dynamic", [])
    assert cbfkit_mj.__version__ == project["version"]


# --- the wheel, in a fresh virtual environment -------------------------------------------------


def _run(cmd: list[str], cwd: Path, env: dict[str, str]) -> subprocess.CompletedProcess[str]:
    proc = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=TIMEOUT)
    assert proc.returncode == 0, f"{cmd}\nstdout:\n{proc.stdout}\nstderr:\n{proc.stderr}"
    return proc


def _build_wheel(tmp: Path, env: dict[str, str]) -> Path:
    """The wheel of a copy of the sources (an in-tree build would leave build/ behind)."""
    found = version("setuptools")
    if int(found.split(".")[0]) < 77:
        pytest.fail(f"building the wheel needs setuptools>=77 (the dev extra), found {found}")
    src = tmp / "src"
    src.mkdir()
    shutil.copy2(REPO / "pyproject.toml", src)
    shutil.copy2(REPO / "README.md", src)
    shutil.copytree(
        PACKAGE,
        src / "cbfkit_mj",
        ignore=shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info"),
    )
    dist = tmp / "dist"
    _run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "-q",
            "--no-deps",
            "--no-build-isolation",
            "--no-index",
            "-w",
            str(dist),
            str(src),
        ],
        tmp,
        env,
    )
    (wheel,) = dist.glob("cbfkit_mj-*.whl")
    return wheel


def _fresh_venv(venv: Path, env: dict[str, str]) -> Path:
    """A virtual environment without pip whose site-packages also holds this environment's."""
    _run([sys.executable, "-m", "venv", "--without-pip", str(venv)], venv.parent, env)
    python = venv / "bin" / "python"
    purelib = _run(
        [str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
        venv.parent,
        env,
    ).stdout.strip()
    parents = [p for p in site.getsitepackages() if Path(p).is_dir()]
    (Path(purelib) / "_cbfkit_mj_test_parent_env.pth").write_text("\n".join(parents) + "\n")
    return python


@pytest.mark.wheel
def test_wheel_installs_and_runs(tmp_path: Path):
    env = {
        k: v
        for k, v in os.environ.items()
        if k not in ("PYTHONPATH", "PYTHONHOME", "PYTHONSTARTUP", "VIRTUAL_ENV")
    }
    env.update(
        PYTHONNOUSERSITE="1",
        PIP_DISABLE_PIP_VERSION_CHECK="1",
        JAX_PLATFORMS="cpu",
        MPLBACKEND="Agg",
        RERUN_ANALYTICS="0",
    )

    wheel = _build_wheel(tmp_path, env)
    names = set(zipfile.ZipFile(wheel).namelist())
    data = {
        f"cbfkit_mj/{p.relative_to(PACKAGE).as_posix()}"
        for p in (PACKAGE / "data").rglob("*")
        if p.is_file() and "__pycache__" not in p.parts
    }
    assert data <= names, sorted(data - names)
    assert {
        "cbfkit_mj/py.typed",
        "cbfkit_mj/data/assets/hsr/scene.xml",
        "cbfkit_mj/data/scenarios/hsr_corridor.toml",
    } <= names
    assert not any(n.startswith(("assets/", "scenarios/", "examples/", "tests/")) for n in names)

    venv = tmp_path / "venv"
    python = _fresh_venv(venv, env)
    _run(
        [
            sys.executable,
            "-m",
            "pip",
            "--python",
            str(python),
            "install",
            "-q",
            "--no-deps",
            "--no-index",
            str(wheel),
        ],
        tmp_path,
        env,
    )

    work = tmp_path / "work"
    work.mkdir()
    info = json.loads(_run([str(python), "-c", CHECK], work, env).stdout.splitlines()[-1])
    for key in ("file", "scene"):
        assert Path(info[key]).resolve().is_relative_to(venv.resolve()), info
        assert not Path(info[key]).resolve().is_relative_to(REPO), info
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    assert info["version"] == project["version"]
    assert "hsr_corridor" in info["shipped"] and info["by_name"] == "hsr_corridor"

    cli = str(venv / "bin" / "cbfkit-mj")
    bad = subprocess.run(
        [cli, "run", "no_such_scenario", "--backend", "unicycle"],
        cwd=work,
        env=env,
        capture_output=True,
        text=True,
        timeout=TIMEOUT,
    )
    assert bad.returncode == 2 and "shipped: hsr_corridor" in bad.stderr, bad.stderr

    (work / "short.toml").write_text(SHORT)
    assert sorted(p.name for p in work.iterdir()) == ["short.toml"]
    _run([cli, "run", "short.toml", "--backend", "unicycle", "--out", "out", "--quiet"], work, env)
    out = work / "out"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["scenario"] == "short" and summary["backend"] == "unicycle"
    assert summary["controller"] == "cbf" and summary["scenario_file"] == "short.toml"
    assert summary["trials"] == 1 and summary["steps_per_trial"] == 100
    with open(out / "trials.csv", newline="") as f:
        assert len(list(csv.reader(f))) == 1 + 1
    assert json.loads((out / "scenario.json").read_text())["simulation"]["duration"] == 1.0
    for name in FIGURES:
        assert (out / name).stat().st_size > 1000, name
