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

from cbfkit_mj.hsr import constants as C
from cbfkit_mj.hsr.physics import (
    HSRModel,
    Plant,
    TrialPlant,
    base_centre,
    fused_plant,
    initial_qpos_qvel,
    robot_from_qpos_qvel,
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
    ``()`` (or ``(B,)``) bool, the base-human contact flag of the last step (see physics.py)."""

    data: mjx.Data
    contact: jax.Array


def mjx_env(model: HSRModel) -> TrialPlant:
    """Pure-JAX functions of one HSR environment on ``model`` (float32, no batch axis):
    ``step(state, wheel_targets (2,) [rad/s], human_xy (2,) [m])``."""
    m = model.mjx_source
    mx = mjx.put_model(m, impl="jax")
    template = mjx.make_data(mx, impl="jax")
    nq, nv = m.nq, m.nv
    n_sub = model.n_substeps
    use_pair = model.human_contact == "pair"
    g_base = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, C.BASE_GEOM)
    g_human = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, C.HUMAN_GEOM)
    touch = C.BASE_RADIUS + model.human_radius
    dtype = template.qpos.dtype

    def pair_distance(d: mjx.Data) -> jax.Array:
        """Signed base-human distance of the engine's last collision pass [m]."""
        c = d._impl.contact
        g1, g2 = c.geom[:, 0], c.geom[:, 1]
        mine = ((g1 == g_base) & (g2 == g_human)) | ((g1 == g_human) & (g2 == g_base))
        return jnp.min(jnp.where(mine, c.dist, jnp.inf))

    def robot_of(d: mjx.Data) -> jax.Array:
        return robot_from_qpos_qvel(jnp, d.qpos, d.qvel)

    def centre_test(d: mjx.Data) -> jax.Array:
        gap = jnp.linalg.norm(base_centre(robot_of(d)) - d.mocap_pos[0, :2])
        return gap < touch

    def reset(robot0: jax.Array, human0: jax.Array) -> MJXState:
        robot0 = jnp.asarray(robot0, dtype)
        qpos, qvel = initial_qpos_qvel(jnp, model, robot0, nq, nv)
        mocap = template.mocap_pos.at[0, :2].set(jnp.asarray(human0, dtype))
        d = template.replace(qpos=qpos, qvel=qvel, mocap_pos=mocap)
        # the engine has not run yet: the flag at reset is the centre-distance test (both modes)
        return MJXState(d, centre_test(d))

    def step(state: MJXState, wheel_targets: jax.Array, human_xy: jax.Array) -> MJXState:
        d = state.data
        d = d.replace(
            ctrl=jnp.asarray(wheel_targets, dtype),
            mocap_pos=d.mocap_pos.at[0, :2].set(jnp.asarray(human_xy, dtype)),
        )
        d = jax.lax.fori_loop(0, n_sub, lambda _, d: mjx.step(mx, d), d)
        # pair: the engine's distance of the last physics step (its collision pass runs before
        # its integration, with the human already in place), as the C backend's sensor
        return MJXState(d, pair_distance(d) < 0 if use_pair else centre_test(d))

    def observe(state: MJXState) -> tuple[jax.Array, jax.Array]:
        return robot_of(state.data), state.contact

    def human(state: MJXState) -> jax.Array:
        return state.data.mocap_pos[0, :2]

    return TrialPlant(reset=reset, step=step, observe=observe, human=human)


def mjx_plant(model: HSRModel) -> Plant:
    """The MJX :class:`~cbfkit_mj.hsr.physics.Plant`: ``jit(vmap(...))`` of :func:`mjx_env`.

    Each new batch size compiles once (``reset`` and ``step`` separately); inside a caller's
    ``jit`` the functions are inlined (:func:`~cbfkit_mj.hsr.physics.fused_plant`).
    """
    return fused_plant("mjx", model.control_dt, model, mjx_env(model), unicycle_to_wheels)
