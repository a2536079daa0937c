"""The CBF-QP safety filter as a Gymnasium wrapper: the agent proposes, the QP disposes.

:class:`SafetyFilter` wraps an environment of this package (or any environment whose
``unwrapped`` has the filter protocol below). At every step the agent's action ``u_raw`` is
handed to the CBF-QP as its *nominal input*, and the QP's solution ``u`` (the input closest to
``u_raw`` that keeps the barrier conditions) is what the environment receives::

    u = argmin_u 1/2 (u - u_raw)' P (u - u_raw)  s.t.  L_f h_k + L_g h_k u >= -alpha_k(h_k),
                                                       |u_i| <= limit_i

The filter protocol of an environment's ``unwrapped``:

- ``filter_function() -> fn``: ``fn(context, u_raw (m,)) -> FilterResult``, pure and jitted
  once per configuration (environments with the same configuration share the compiled
  function: no recompilation per step or per environment);
- ``filter_context() -> context``: the pytree the controller sees now (the state for the
  reach-avoid unicycle; time, the robot with the human *estimate*, and its covariance for the
  HSR);
- ``hold_filter_hint(hint)``: what the environment needs from the filter for its next step
  besides the input (the HSR supervisor's ``toward``, which caps the speed target exactly as
  the closed loop does; ``None`` for the unicycle).

The step's ``info`` gains (see :func:`filter_info`): ``raw_action (m,)``, ``filtered_action
(m,)``, ``filter_change ()`` the Euclidean norm ``|filtered - raw|`` (0 when the agent's action
was already safe), ``qp_status ()`` (:mod:`cbfkit_mj.qp` codes: ``SOLVED``, ``INFEASIBLE``,
``INACCURATE``, ``INVALID_INPUT``), ``qp_barriers (k,)`` the barrier values the QP enforced at the
state it saw, and the environment's extras (the HSR: ``fallback``, ``tube``).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import gymnasium
import jax
import numpy as np

Array = jax.Array


class FilterResult(NamedTuple):
    """One filter call: ``action (m,)`` the filtered input, ``status ()`` int32 the QP status,
    ``barriers (k,)`` the barrier values as enforced, ``hint`` the pytree for
    ``hold_filter_hint`` (``None`` if the environment needs none), ``extra`` a dict of more
    arrays for ``info``."""

    action: Array
    status: Array
    barriers: Array
    hint: Any
    extra: dict[str, Array]


#: the keys :func:`filter_info` adds to a step's ``info`` (besides the environment's extras)
FILTER_INFO_KEYS = ("raw_action", "filtered_action", "filter_change", "qp_status", "qp_barriers")


def filter_info(raw: np.ndarray, result: FilterResult) -> dict[str, Any]:
    """The ``info`` entries of one filtered step (NumPy, fresh arrays): ``raw (m,)`` the agent's
    action, ``result`` the :class:`FilterResult` (host or device arrays). Batched inputs
    ``(N, m)`` give batched entries."""
    raw = np.array(raw, np.float32)
    out = np.array(result.action, np.float32)
    info: dict[str, Any] = {
        "raw_action": raw,
        "filtered_action": out,
        "filter_change": np.linalg.norm(out - raw, axis=-1).astype(np.float32),
        "qp_status": np.array(result.status, np.int32),
        "qp_barriers": np.array(result.barriers, np.float32),
    }
    info.update({k: np.array(v) for k, v in result.extra.items()})
    if raw.ndim == 1:  # one environment: scalars as NumPy scalars
        info["filter_change"] = np.float32(info["filter_change"])
        info["qp_status"] = np.int32(info["qp_status"])
    return info


def _protocol(env: gymnasium.Env) -> Any:
    base = env.unwrapped
    missing = [
        name
        for name in ("filter_function", "filter_context", "hold_filter_hint")
        if not callable(getattr(base, name, None))
    ]
    if missing:
        raise ValueError(
            f"env must provide the safety-filter protocol ({', '.join(missing)} missing on "
            f"{type(base).__name__})"
        )
    return base


class SafetyFilter(gymnasium.Wrapper):
    """Replace the agent's action with the CBF-QP's solution for it as the nominal input.

    ``SafetyFilter(env)``: ``env`` is an environment of this package (or one with the filter
    protocol of the module docstring). The action and observation spaces are the
    environment's. ``step(action)`` returns the environment's step with the filter's entries
    (:data:`FILTER_INFO_KEYS` and the extras) added to ``info``.
    """

    def __init__(self, env: gymnasium.Env):
        super().__init__(env)
        self._base = _protocol(env)
        self._filter = self._base.filter_function()

    def step(self, action: Any) -> tuple[Any, Any, bool, bool, dict[str, Any]]:
        raw = np.asarray(action, np.float32)
        shape = self.action_space.shape
        if raw.shape != shape:
            raise ValueError(f"action must have shape {shape}, got shape {raw.shape}")
        result = self._filter(self._base.filter_context(), raw)
        result = jax.device_get(result)
        self._base.hold_filter_hint(result.hint)
        obs, reward, terminated, truncated, info = self.env.step(np.array(result.action))
        info = dict(info)
        info.update(filter_info(raw, result))
        return obs, reward, terminated, truncated, info


__all__ = ["FILTER_INFO_KEYS", "FilterResult", "SafetyFilter", "filter_info"]
