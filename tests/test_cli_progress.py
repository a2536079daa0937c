"""The command line's progress bar: labelled "compiling" until the first steps are done."""

from __future__ import annotations

import argparse
import io

import pytest
from rich.console import Console

from cbfkit_mj.hsr import cli


def test_bar_says_compiling_until_the_first_progress_callback():
    out = io.StringIO()
    console = Console(file=out, force_terminal=True, width=120, color_system=None)
    with cli._progress(200, True, console=console) as advance:
        progress = advance.__self__.progress
        (task,) = progress.tasks
        assert task.description == cli.COMPILING_LABEL and task.completed == 0
        progress.refresh()
        assert cli.COMPILING_LABEL in out.getvalue()
        assert cli.RUNNING_LABEL not in out.getvalue()
        advance(50)
        assert task.description == cli.RUNNING_LABEL and task.completed == 50
        advance(150)
    text = out.getvalue()
    assert text.rindex(cli.RUNNING_LABEL) > text.rindex(cli.COMPILING_LABEL)
    assert "200/200" in text.rsplit(cli.RUNNING_LABEL, 1)[1]


def test_no_bar_when_disabled():
    with cli._progress(200, False) as advance:
        assert advance is None


class _Stop(Exception):
    pass


@pytest.mark.parametrize(
    "command,flags,shown",
    [
        ("montecarlo", [], True),
        ("montecarlo", ["--no-progress"], False),
        ("montecarlo", ["--quiet"], False),
        ("run", [], True),
        ("run", ["--no-progress"], False),
        ("run", ["--quiet"], False),
    ],
)
def test_no_progress_and_quiet_turn_the_bar_off(monkeypatch, tmp_path, command, flags, shown):
    seen = []

    def fake_progress(total, enabled, console=None):
        seen.append(enabled)
        raise _Stop  # before anything is simulated

    monkeypatch.setattr(cli, "_progress", fake_progress)
    parser = argparse.ArgumentParser()
    cli.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args([command, "--out", str(tmp_path / "out"), *flags])
    with pytest.raises(_Stop):
        args.func(args)
    assert seen == [shown]
