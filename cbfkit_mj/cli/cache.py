"""JAX's persistent compilation cache for the command line.

Every ``cbfkit-mj`` command compiles its closed loop with XLA (seconds to a minute per program).
With the cache on (the default), a compiled program is written to the user's cache directory
and a later process with the same program (same scenario structure, controller kind, backend,
batch size, JAX version and machine) loads it instead of compiling again. ``--no-cache`` turns
it off for one command. The closed loop's programs are also kept exported
(:mod:`cbfkit_mj.hsr.programs`), so the later process skips tracing them too.

Directory: ``$CBFKIT_MJ_CACHE_DIR`` if set, else ``$XDG_CACHE_HOME/cbfkit-mj/jax`` (with
``XDG_CACHE_HOME`` defaulting to ``~/.cache``).
"""

from __future__ import annotations

import os
from pathlib import Path

#: programs that compile faster than this [s] are not written (JAX's own default is 1 s; 0: all, so
#: a second process compiles nothing)
MIN_COMPILE_TIME_S = 0.0


def cache_directory() -> Path:
    """Where the compiled programs go (see the module docstring)."""
    explicit = os.environ.get("CBFKIT_MJ_CACHE_DIR")
    if explicit:
        return Path(explicit).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base).expanduser() / "cbfkit-mj" / "jax"


def enable_compilation_cache(directory: str | Path | None = None) -> Path:
    """Turn JAX's persistent compilation cache on in ``directory`` (default
    :func:`cache_directory`), creating it; returns the directory. Call before anything compiles.
    """
    import jax

    path = Path(directory) if directory is not None else cache_directory()
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ValueError(
            f"compilation cache directory {str(path)!r} is not writable: {exc}"
        ) from None
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_TIME_S)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    from cbfkit_mj.hsr import programs

    programs.enable(path / "exported")
    return path


__all__ = ["MIN_COMPILE_TIME_S", "cache_directory", "enable_compilation_cache"]
