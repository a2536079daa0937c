"""Cells of a sweep as Ray tasks: a private Ray bound to loopback, or a running cluster."""

from __future__ import annotations

import os
import warnings
from collections.abc import Callable
from typing import Any

from cbfkit_mj.hsr.sweep.grid import SweepError


def _import_ray() -> Any:
    try:
        import ray
    except ModuleNotFoundError as exc:  # pragma: no cover - ray is the 'cluster' extra
        raise SweepError(
            "--ray needs the 'ray' package (pip install 'cbfkit-mj[cluster]')"
        ) from exc
    return ray


# Ray takes 127.0.0.1 for a mistake and swaps in the machine's external address, on which its
# daemons then listen, unless "clusters" are off (as Ray does on macOS and Windows): then every
# daemon binds loopback only.
_RAY_CLUSTER_ENV = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"


def start_local_ray(num_cpus: int | None = None, **init_kwargs: Any) -> Any:
    """Start a private single-node Ray on this machine, every daemon bound to 127.0.0.1 (no
    dashboard, nothing reachable from the network). Returns the ``ray.init`` context; stop it
    with ``ray.shutdown()``. ``init_kwargs`` go to ``ray.init``."""
    ray = _import_ray()
    from ray._private import ray_constants

    kwargs: dict[str, Any] = {
        "address": "local",
        "include_dashboard": False,
        "log_to_driver": False,
        "_node_ip_address": "127.0.0.1",
    }
    if num_cpus is not None:
        kwargs["num_cpus"] = int(num_cpus)
    kwargs.update(init_kwargs)
    saved_env = os.environ.get(_RAY_CLUSTER_ENV)
    saved_const = ray_constants.ENABLE_RAY_CLUSTER
    os.environ[_RAY_CLUSTER_ENV] = "0"  # read by the daemons Ray starts
    ray_constants.ENABLE_RAY_CLUSTER = False  # read by this process (Ray already imported)
    try:
        with warnings.catch_warnings():
            # Ray starts its daemons by fork + exec; JAX warns about any fork once it runs
            warnings.filterwarnings(
                "ignore", message=r"os\.fork\(\) was called", category=RuntimeWarning
            )
            return ray.init(**kwargs)
    finally:
        ray_constants.ENABLE_RAY_CLUSTER = saved_const
        if saved_env is None:
            os.environ.pop(_RAY_CLUSTER_ENV, None)
        else:
            os.environ[_RAY_CLUSTER_ENV] = saved_env


def _run_ray(
    run_cell: Callable[..., dict[str, Any]],
    base: dict[str, Any],
    cells: list[dict[str, Any]],
    args: tuple,
    address: str,
    init_kwargs: dict[str, Any],
    progress: Callable[[int, int], None] | None,
    gpus: float = 0.0,
) -> list[dict[str, Any]]:
    ray = _import_ray()
    started = False
    if not ray.is_initialized():
        if address == "local":
            start_local_ray(**init_kwargs)
        else:
            with warnings.catch_warnings():
                warnings.filterwarnings(
                    "ignore", message=r"os\.fork\(\) was called", category=RuntimeWarning
                )
                ray.init(**{"address": address, "log_to_driver": False, **init_kwargs})
        started = True
    try:
        remote = ray.remote(num_cpus=1, num_gpus=gpus)(run_cell)
        pending = {remote.remote(base, cell, *args): i for i, cell in enumerate(cells)}
        outs: list[dict[str, Any] | None] = [None] * len(cells)
        refs = list(pending)
        done = 0
        while refs:
            ready, refs = ray.wait(refs, num_returns=1)
            for ref in ready:
                outs[pending[ref]] = ray.get(ref)
                done += 1
                if progress is not None:
                    progress(done, len(cells))
        return [o for o in outs if o is not None]
    finally:
        if started:
            ray.shutdown()


__all__ = ["start_local_ray"]
