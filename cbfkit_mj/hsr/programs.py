"""Compiled programs of the closed loop that a second process loads instead of tracing again.

JAX's persistent compilation cache (:mod:`cbfkit_mj.cli.cache`) saves the XLA compile, but a
fresh process still traces and lowers every program in Python first (seconds for the CBF-QP
loop). With :func:`enable` (the command line calls it with the cache on), :func:`persistent`
wraps a jitted program so that its first call with given argument shapes either loads the
program exported (``jax.export``) by an earlier process, or exports it and writes it; either way
it then runs the exported program through ``jax.jit`` (whose compile the persistent cache
holds). The results are those of the original program (the same StableHLO).

An artifact's name hashes the program's name and key (scenario, kind, flags), the arguments'
shapes and dtypes, the versions of JAX and jaxlib, the platform, and the source of
``cbfkit_mj`` itself, so a changed scenario, argument shape or code never loads a stale
program. Programs whose pytrees cannot be serialised (MJX's ``Data``) run as plain ``jit``.
Disabled (library use, the default), :func:`persistent` returns the program unchanged.
"""

from __future__ import annotations

import functools
import hashlib
import os
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax

_STATE: dict[str, Path | None] = {"dir": None}
_LOCK = threading.Lock()


def enable(directory: str | Path) -> Path:
    """Keep exported programs under ``directory`` (created); returns it."""
    path = Path(directory)
    path.mkdir(parents=True, exist_ok=True)
    _STATE["dir"] = path
    _register()
    return path


def disable() -> None:
    _STATE["dir"] = None


def enabled() -> bool:
    return _STATE["dir"] is not None


@functools.cache
def _register() -> None:
    """Register the loop's NamedTuples for ``jax.export`` serialisation (once per process)."""
    from jax import export

    from cbfkit_mj.hsr.agent_metrics import AgentMetrics
    from cbfkit_mj.hsr.humans import CrowdPlan, HumanPath
    from cbfkit_mj.hsr.metrics import TrialMetrics
    from cbfkit_mj.hsr.trial_loop import StepRecord, TrialInit

    for cls in (HumanPath, CrowdPlan, TrialInit, StepRecord, TrialMetrics, AgentMetrics):
        export.register_namedtuple_serialization(cls, serialized_name=f"cbfkit_mj.{cls.__name__}")


@functools.cache
def _source_digest() -> str:
    """sha256 of every ``.py`` file of the installed ``cbfkit_mj`` (names and contents)."""
    root = Path(__file__).resolve().parents[1]
    h = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        h.update(str(path.relative_to(root)).encode())
        h.update(path.read_bytes())
    return h.hexdigest()


def _avals(args: tuple[Any, ...]) -> str:
    leaves, tree = jax.tree.flatten(args)
    shapes = [(tuple(getattr(x, "shape", ())), str(getattr(x, "dtype", type(x)))) for x in leaves]
    return f"{tree}|{shapes}"


def persistent(fn: Callable, name: str, key: str) -> Callable:
    """``fn`` (a jitted program), loaded from / exported to the program directory on its first
    call per argument shapes when :func:`enable` was called; ``fn`` itself otherwise."""
    if not enabled():
        return fn
    loaded: dict[str, Callable] = {}

    def call(*args: Any) -> Any:
        sig = _avals(args)
        prog = loaded.get(sig)
        if prog is None:
            with _LOCK:
                prog = loaded.get(sig) or _load_or_export(fn, name, key, sig, args)
                loaded[sig] = prog
        return prog(*args)

    return call


def _load_or_export(fn: Callable, name: str, key: str, sig: str, args: tuple[Any, ...]) -> Callable:
    from jax import export

    directory = _STATE["dir"]
    assert directory is not None
    import jaxlib

    digest = hashlib.sha256(
        "\n".join(
            [
                name,
                key,
                sig,
                jax.__version__,
                jaxlib.__version__,
                jax.default_backend(),
                _source_digest(),
            ]
        ).encode()
    ).hexdigest()[:32]
    path = directory / f"{name}-{digest}.jaxexport"
    if path.exists():
        try:
            return jax.jit(export.deserialize(bytearray(path.read_bytes())).call)
        except Exception:  # a truncated or foreign file: export afresh below
            pass
    try:
        exported = export.export(fn)(*args)
        blob = exported.serialize()
    except (ValueError, TypeError, NotImplementedError, ImportError):  # cannot serialise it
        return fn
    tmp = path.with_suffix(f".tmp{os.getpid()}")
    tmp.write_bytes(blob)
    os.replace(tmp, path)  # atomic: a concurrent reader sees the whole file or none
    return jax.jit(exported.call)


__all__ = ["disable", "enable", "enabled", "persistent"]
