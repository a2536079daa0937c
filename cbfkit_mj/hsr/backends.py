"""``make_backend``: the one entry point to the HSR physics engines (``"mjx"``, ``"mujoco"``).

It imports :mod:`cbfkit_mj.hsr.physics` (the scene and the :class:`Backend` interface) and the two
engine modules, which import only :mod:`~cbfkit_mj.hsr.physics`: no import cycle.
"""

from __future__ import annotations

from typing import Any

from cbfkit_mj import _validate
from cbfkit_mj.hsr.physics import BACKENDS, Backend, HSRModel, build_model


def make_backend(name: str, model: HSRModel | None = None, **options: Any) -> Backend:
    """Build the ``name`` (``"mjx"`` or ``"mujoco"``) backend on ``model``.

    ``model`` defaults to ``build_model(**model_options)``, where the keyword ``options`` that
    :func:`build_model` takes are used for it; ``"mujoco"`` also takes ``nthread`` (threads of
    its ``mujoco.batch.Batch``, default: all CPUs).
    """
    _validate.one_of("name", name, BACKENDS)
    model_keys = {
        "corridor",
        "human_radius",
        "timestep",
        "n_substeps",
        "human_contact",
        "walls",
        "solver_iterations",
        "scene",
    }
    model_options = {k: v for k, v in options.items() if k in model_keys}
    backend_options = {k: v for k, v in options.items() if k not in model_keys}
    if model is None:
        model = build_model(**model_options)
    elif model_options:
        raise ValueError(
            f"model options {sorted(model_options)} given together with a model; "
            "pass them to build_model instead"
        )
    if not isinstance(model, HSRModel):
        raise ValueError(f"model must be an HSRModel (from build_model), got {type(model)!r}")
    if name == "mjx":
        if backend_options:
            raise ValueError(f"unknown options for the mjx backend: {sorted(backend_options)}")
        from cbfkit_mj.hsr.physics_mjx import make_mjx_backend

        return make_mjx_backend(model)
    from cbfkit_mj.hsr.physics_mujoco import make_mujoco_backend

    unknown = set(backend_options) - {"nthread"}
    if unknown:
        raise ValueError(f"unknown options for the mujoco backend: {sorted(unknown)}")
    return make_mujoco_backend(model, **backend_options)
