"""The ``cbfkit-mj`` command line: the imperative shell over the functional core.

Each feature module that owns a subcommand exposes ``register(subparsers)``, which adds its
parser and sets ``func=<callable(args) -> int>``; the registry :data:`COMMAND_MODULES` names
them. Modules are imported only when the command line is built, so ``import cbfkit_mj`` stays
light. The subcommands take :class:`UsageError` and the shared argument types from
:mod:`cbfkit_mj.cli.args`, which imports none of them (no import cycle).
"""

from __future__ import annotations

import argparse
import importlib
import sys

from cbfkit_mj.cli.args import UsageError, dispatch

# (module, feature) in the order the subcommands are listed in --help.
COMMAND_MODULES = (
    "cbfkit_mj.hsr.cli",  # run, montecarlo
    "cbfkit_mj.hsr.recording.cli",  # view
    "cbfkit_mj.ros.cli",  # bridge, simrobot
    "cbfkit_mj.hsr.sweep.cli",  # sweep
    "cbfkit_mj.hsr.falsification.cli",  # falsify
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="cbfkit-mj",
        description="Control barrier functions with a MuJoCo lab for the Toyota HSR.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            # A missing optional third-party package may hide a command; our own modules may not.
            if exc.name and exc.name.startswith("cbfkit_mj"):
                raise
            continue
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    return dispatch(args)


__all__ = ["COMMAND_MODULES", "UsageError", "build_parser", "main"]


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
