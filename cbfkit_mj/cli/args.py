"""What every ``cbfkit-mj`` subcommand shares: :class:`UsageError` and the argument types.

This module imports no subcommand module (they import it), so the command line has no import
cycle. The ``--backend`` and ``--controller`` choices are read, when a parser is built, from
the one tuple that defines them (:data:`cbfkit_mj.hsr.closed_loop.BACKENDS`,
:data:`cbfkit_mj.hsr.scenario.CONTROLLER_KINDS`).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from typing import Any

#: the scenario a subcommand runs when none is named (a shipped name, see ``load_scenario``)
DEFAULT_SCENARIO_NAME = "hsr_corridor"


class UsageError(Exception):
    """A user-facing error: printed as one line, exit code 2, no traceback."""


def int_at_least(minimum: int) -> Callable[[str], int]:
    """An argparse type: an integer ``>= minimum``."""

    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(
                f"must be an integer >= {minimum}, got {text!r}"
            ) from exc
        if v < minimum:
            raise argparse.ArgumentTypeError(f"must be an integer >= {minimum}, got {text!r}")
        return v

    return parse


positive_int = int_at_least(1)
nonneg_int = int_at_least(0)


def add_scenario_argument(p: argparse.ArgumentParser, **kwargs: Any) -> None:
    """The optional positional ``SCENARIO`` (a TOML file or a shipped name), default the
    shipped :data:`DEFAULT_SCENARIO_NAME`."""
    p.add_argument(
        "scenario",
        nargs="?",
        default=DEFAULT_SCENARIO_NAME,
        metavar="SCENARIO",
        help=kwargs.pop("help", "scenario TOML file or shipped name (default: %(default)s)"),
        **kwargs,
    )


def backend_choices() -> tuple[str, ...]:
    """The plants of the closed loop, :data:`cbfkit_mj.hsr.closed_loop.BACKENDS`."""
    from cbfkit_mj.hsr.closed_loop import BACKENDS

    return tuple(BACKENDS)


def controller_choices() -> tuple[str, ...]:
    """The controller kinds, :data:`cbfkit_mj.hsr.scenario.CONTROLLER_KINDS`."""
    from cbfkit_mj.hsr.scenario import CONTROLLER_KINDS

    return tuple(CONTROLLER_KINDS)


def add_backend_argument(
    p: argparse.ArgumentParser, flag: str = "--backend", **kwargs: Any
) -> None:
    """``--backend`` (or ``flag``) with choices :func:`backend_choices`."""
    p.add_argument(flag, choices=backend_choices(), **kwargs)


def add_controller_argument(
    p: argparse.ArgumentParser, flag: str = "--controller", **kwargs: Any
) -> None:
    """``--controller`` (or ``flag``) with choices :func:`controller_choices` (or ``choices``)."""
    p.add_argument(flag, choices=kwargs.pop("choices", controller_choices()), **kwargs)


def dispatch(args: argparse.Namespace) -> int:
    """Run a parsed subcommand (``args.func(args)``) as the command line does: its exit code; a
    :class:`UsageError` prints ``cbfkit-mj: error: ...`` and gives 2, an interrupt 130."""
    try:
        return int(args.func(args) or 0)
    except UsageError as exc:
        print(f"cbfkit-mj: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("cbfkit-mj: interrupted", file=sys.stderr)
        return 130


__all__ = [
    "dispatch",
    "DEFAULT_SCENARIO_NAME",
    "UsageError",
    "add_backend_argument",
    "add_controller_argument",
    "add_scenario_argument",
    "backend_choices",
    "controller_choices",
    "int_at_least",
    "nonneg_int",
    "positive_int",
]
