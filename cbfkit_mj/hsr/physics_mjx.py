"""MJX (JAX) plant of the HSR physics: pure functions, float32, the GPU path.

:func:`mjx_env` returns the functions of one environment (no batch axis, a
:class:`~cbfkit_mj.hsr.physics.TrialPlant`) for users who fuse their own
``jit(vmap(lax.scan(...)))`` with a controller; :func:`mjx_plant` returns the
:class:`~cbfkit_mj.hsr.physics.Plant`: their ``jit(vmap(...))`` over a leading batch axis, with
the per-trial functions as ``plant.trial``. See :mod:`cbfkit_mj.hsr.physics` for the semantics.
"""

from __future__ import annotations

import contextlib
import io
import re
import sys
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from cbfkit_mj.hsr import constants as C
from cbfkit_mj.hsr.physics import (
    HSRModel,
    Plant,
    TrialPlant,
    centre_contact,
    check_shapes,
    fused_plant,
    human_centre_contact,
    initial_qpos_qvel,
    other_robots,
    robot_from_qpos_qvel,
    robot_tilt,
    unicycle_to_wheels,
)

#: what ``mujoco.mjx`` prints on import when the optional NVIDIA Warp package is not installed
#: (it falls back to its JAX implementation, the one used here)
_NO_WARP = re.compile(r"^Failed to import (warp|mujoco_warp): No module named 'warp'\s*$")


def _import_mjx() -> Any:
    """``mujoco.mjx``, without its "Failed to import warp" lines when Warp is simply not
    installed; anything else it prints still goes to stdout."""
    out = io.StringIO()
    try:
        with contextlib.redirect_stdout(out):
            from mujoco import mjx as module
    finally:
        rest = [
            line for line in out.getvalue().splitlines(keepends=True) if not _NO_WARP.match(line)
        ]
        if rest:
            sys.stdout.write("".join(rest))
    return module


mjx = _import_mjx()


class MJXState(NamedTuple):
    """State of one (or, batched, B) MJX environment(s): ``data`` the ``mjx.Data``, ``contact``
    ``(M, H + M - 1)`` (or ``(B, M, H + M - 1)``) bool, the contact flags of the last step (see
    physics.py)."""

    data: mjx.Data
    contact: jax.Array


def mjx_env(model: HSRModel) -> TrialPlant:
    """Pure-JAX functions of one HSR environment on ``model`` (float32, no batch axis; ``M =
    model.n_robots``, ``H = model.n_humans``): ``reset(robot0 (M, 4), human0 (H, 2))``,
    ``step(state, wheel_targets (M, 2) [rad/s], human_xy (H, 2) [m])``, ``observe(state) ->
    (robot (M, 4), contact (M, H + M - 1))``, ``human(state) -> (H, 2)``."""
    m = model.mjx_source
    mx = mjx.put_model(m, impl="jax")
    template = mjx.make_data(mx, impl="jax")
    n_robots, n_humans = model.n_robots, model.n_humans
    n_sub = model.n_substeps
    use_pair = model.human_contact == "pair"
    dtype = template.qpos.dtype
    radii = jnp.asarray(model.human_radii, dtype)

    def geom(name: str) -> int:
        return mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, name)

    # the geoms of each engine-read contact column, (M, K): the base-human columns in "pair"
    # mode, then the base-base columns
    base = [geom(C.robot_name(i, C.BASE_GEOM)) for i in range(n_robots)]
    cols_a = [[base[i]] * (n_robots - 1) for i in range(n_robots)]
    cols_b = [[base[int(k)] for k in row] for row in other_robots(n_robots)]
    if use_pair:
        humans = [geom(C.human_geom(j)) for j in range(n_humans)]
        cols_a = [[base[i]] * n_humans + cols_a[i] for i in range(n_robots)]
        cols_b = [humans + cols_b[i] for i in range(n_robots)]
    width = len(cols_a[0])
    geom_a = np.array(cols_a, np.int32).reshape(n_robots, width, 1)
    geom_b = np.array(cols_b, np.int32).reshape(n_robots, width, 1)

    def pair_distance(d: mjx.Data) -> jax.Array:
        """Signed distances ``(M, K)`` [m] of the engine's last collision pass, per column."""
        c = d._impl.contact
        g1, g2 = c.geom[:, 0], c.geom[:, 1]
        mine = ((g1 == geom_a) & (g2 == geom_b)) | ((g1 == geom_b) & (g2 == geom_a))
        return jnp.min(jnp.where(mine, c.dist, jnp.inf), axis=-1, initial=jnp.inf)

    def robot_of(d: mjx.Data) -> jax.Array:
        return robot_from_qpos_qvel(jnp, d.qpos, d.qvel)

    def contact_of(d: mjx.Data) -> jax.Array:
        engine = pair_distance(d) < 0
        if use_pair:
            return engine
        humans = human_centre_contact(jnp, robot_of(d), d.mocap_pos[:, :2], radii)
        return jnp.concatenate([humans, engine], axis=-1)

    def reset(robot0: jax.Array, human0: jax.Array) -> MJXState:
        check_shapes(n_robots, n_humans, batched=False, robot0=robot0, human0=human0)
        robot0 = jnp.asarray(robot0, dtype)
        human0 = jnp.asarray(human0, dtype)
        qpos, qvel = initial_qpos_qvel(jnp, model, robot0)
        mocap = template.mocap_pos.at[:, :2].set(human0)
        d = template.replace(qpos=qpos, qvel=qvel, mocap_pos=mocap)
        # the engine has not run yet: the flags at reset are the centre-distance tests
        return MJXState(d, centre_contact(jnp, robot_of(d), human0, radii))

    def step(state: MJXState, wheel_targets: jax.Array, human_xy: jax.Array) -> MJXState:
        check_shapes(
            n_robots, n_humans, batched=False, wheel_targets=wheel_targets, human_xy=human_xy
        )
        d = state.data
        d = d.replace(
            ctrl=jnp.asarray(wheel_targets, dtype).reshape(-1),
            mocap_pos=d.mocap_pos.at[:, :2].set(jnp.asarray(human_xy, dtype)),
        )
        d = jax.lax.fori_loop(0, n_sub, lambda _, d: mjx.step(mx, d), d)
        # engine columns: the distances of the last physics step (its collision pass runs
        # before its integration, with the humans already in place), as the C backend's sensors
        return MJXState(d, contact_of(d))

    def observe(state: MJXState) -> tuple[jax.Array, jax.Array]:
        return robot_of(state.data), state.contact

    def human(state: MJXState) -> jax.Array:
        return state.data.mocap_pos[:, :2]

    def tilt(state: MJXState) -> jax.Array:
        return robot_tilt(jnp, model.rest_quat, state.data.qpos)

    return TrialPlant(reset=reset, step=step, observe=observe, human=human, tilt=tilt)


def mjx_plant(model: HSRModel) -> Plant:
    """The MJX :class:`~cbfkit_mj.hsr.physics.Plant`: ``jit(vmap(...))`` of :func:`mjx_env`.

    Each new batch size compiles once (``reset`` and ``step`` separately); inside a caller's
    ``jit`` the functions are inlined (:func:`~cbfkit_mj.hsr.physics.fused_plant`).
    """
    return fused_plant(
        "mjx",
        model.control_dt,
        model,
        mjx_env(model),
        unicycle_to_wheels,
        model.n_robots,
        model.n_humans,
    )
