"""The ``cbfkit-mj`` command line: the imperative shell over the functional core.

Each feature module that owns a subcommand exposes ``register(subparsers)``, which adds its
parser and sets ``func=<callable(args) -> int>``; the registry :data:`COMMAND_MODULES` names
them. Modules are imported only when the command line is built, so ``import cbfkit_mj`` stays
light. Every subcommand takes ``--no-cache`` (:mod:`cbfkit_mj.cli.cache`: JAX's persistent
compilation cache is on by default, so a second process does not compile again). The
subcommands take :class:`UsageError` and the shared argument types from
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
    for command in sub.choices.values():
        command.add_argument(
            "--no-cache",
            action="store_true",
            help="do not use JAX's persistent compilation cache (default: on, in "
            "$CBFKIT_MJ_CACHE_DIR or ~/.cache/cbfkit-mj/jax): every program compiles afresh",
        )
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not args.no_cache:
        from cbfkit_mj.cli.cache import enable_compilation_cache

        try:
            enable_compilation_cache()
        except ValueError as exc:
            print(f"cbfkit-mj: warning: {exc}; compiling without the cache", file=sys.stderr)
    return dispatch(args)


__all__ = ["COMMAND_MODULES", "UsageError", "build_parser", "main"]


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
