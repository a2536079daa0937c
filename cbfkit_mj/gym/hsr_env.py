"""``HSRCorridorEnv``: one trial of an HSR corridor scenario as a Gymnasium environment, on
the lab's plants (the imperative shell over :mod:`cbfkit_mj.gym.hsr_trial`).

- observation ``(8,)`` float32: the true robot ``[x, y, v, theta]`` (drive-axle midpoint,
  ``theta`` wrapped to ``(-pi, pi]``) and the human *estimate* ``[xh, yh, vxh, vyh]`` of the
  lab's sensor and Kalman filter: what the controller sees, never the true human;
- action ``(2,)`` float32 ``[a, omega]`` [m/s^2, rad/s] of the dynamic unicycle within
  ``[a_max, omega_max]`` (the QP's input; actions outside are clipped), turned into the base's
  commands as the closed loop does (``speed_command`` / ``turn_command``, then the plant's
  ``actuate``);
- reward: the base centre's progress to the goal over ``v_max dt`` (about 1 per step at top
  speed straight at it);
- ``terminated`` when the centre is within the goal's tolerance, ``truncated`` at the end of the
  scenario's duration (``scenario.simulation.num_steps`` steps);
- ``info`` on the *true* state: ``distance`` (centre distance robot-human [m]), ``unsafe``
  (``distance < R``, the safe set left), ``collision``, ``contact`` (the engine's flag),
  ``goal_distance`` [m], ``speed`` [m/s], ``step``.

Episode ``j`` after ``reset(seed=s)`` is trial ``j`` of a closed-loop run with seed ``s``
(:mod:`cbfkit_mj.gym.episodes`). Wrap it in :class:`~cbfkit_mj.gym.safety_filter.SafetyFilter`
for the lab's CBF-QP and supervisor between the agent and the base.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import jax
import numpy as np
from gymnasium import spaces

import cbfkit_mj.gym.hsr_trial as hsr_trial
from cbfkit_mj.gym.episodes import EpisodeBook, episode_key
from cbfkit_mj.gym.hsr_batch import HSRBatch, signals_info
from cbfkit_mj.hsr.controller import CONTROLLER_KINDS
from cbfkit_mj.hsr.scenario import Scenario, load_scenario

DEFAULT_SCENARIO = "hsr_corridor"


def scenario_of(scenario: Scenario | str | None) -> Scenario:
    """A :class:`~cbfkit_mj.hsr.scenario.Scenario`, a scenario file or shipped name (loaded), or
    ``None`` for the shipped ``hsr_corridor``."""
    if scenario is None:
        return load_scenario(DEFAULT_SCENARIO)
    if isinstance(scenario, str):
        return load_scenario(scenario)
    if not isinstance(scenario, Scenario):
        raise ValueError(
            f"scenario must be a Scenario or a scenario name, got {type(scenario).__name__}"
        )
    return scenario


def filter_kind(scenario: Scenario, kind: str | None) -> str:
    """The controller kind of the safety filter: ``kind`` or the scenario's."""
    kind = scenario.controller.kind if kind is None else kind
    if kind not in CONTROLLER_KINDS:
        raise ValueError(f"kind must be one of {CONTROLLER_KINDS}, got {kind!r}")
    return kind


def hsr_spaces(scenario: Scenario) -> tuple[spaces.Box, spaces.Box]:
    """``(observation_space, action_space)`` of one HSR environment (float32 boxes)."""
    low, high = hsr_trial.observation_bounds(scenario)
    lim = hsr_trial.action_bounds(scenario)
    return spaces.Box(low, high, dtype=np.float32), spaces.Box(-lim, lim, dtype=np.float32)


class HSRCorridorEnv(gymnasium.Env):
    """One HSR corridor trial (see the module docstring).

    Args:
        scenario: a :class:`~cbfkit_mj.hsr.scenario.Scenario`, a scenario file or shipped name
            (default ``"hsr_corridor"``). Shorten it for quick episodes with
            ``cbfkit_mj.hsr.scenario.replace(s, simulation={"duration": 2.0})``.
        plant: ``"mujoco"`` (default: MuJoCo C), ``"unicycle"`` or ``"mjx"``.
        kind: the controller kind of the safety filter when wrapped in
            :class:`~cbfkit_mj.gym.safety_filter.SafetyFilter` (default the scenario's).
        nthread: MuJoCo C threads (``"mujoco"`` only; default 1: one trial needs no pool).
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        scenario: Scenario | str | None = None,
        plant: str = "mujoco",
        kind: str | None = None,
        nthread: int | None = None,
    ):
        self.scenario = scenario_of(scenario)
        self.kind = filter_kind(self.scenario, kind)
        if plant == "mujoco" and nthread is None:
            nthread = 1
        self._batch = HSRBatch(self.scenario, plant, 1, nthread)
        self.plant = plant
        self.observation_space, self.action_space = hsr_spaces(self.scenario)
        self._book = EpisodeBook(1)
        self._toward = np.zeros(1, np.float32)
        self._started = False

    # --- Gymnasium API ---------------------------------------------------------------------

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        if seed is not None:
            self._book.seed(0, seed)
        key = episode_key(*self._book.next(0, self.np_random))
        signals = self._batch.reset(key[None])
        self._toward[:] = 0.0
        self._started = True
        return np.array(signals.obs[0], np.float32), self._info(signals)

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if not self._started:
            raise RuntimeError("call reset() before step()")
        u = np.asarray(action, np.float32)
        if u.shape != self.action_space.shape:
            raise ValueError(f"action must have shape {self.action_space.shape}, got {u.shape}")
        signals, truncated = self._batch.step(u[None], self._toward)
        self._toward[:] = 0.0
        return (
            np.array(signals.obs[0], np.float32),
            float(signals.reward[0]),
            bool(signals.goal[0]),
            bool(truncated[0]),
            self._info(signals),
        )

    # --- the safety-filter protocol --------------------------------------------------------

    def filter_function(self) -> Any:
        """``fn((t, x8, cov), u_raw) -> FilterResult``: the lab's controller of ``self.kind`` with
        an external nominal input (:func:`~cbfkit_mj.gym.hsr_trial.filter_step`), jitted once per
        scenario and kind."""
        return hsr_trial.filter_function(self.scenario, self.kind, False)

    def filter_context(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(t () [s], x8 (8,), cov (4, 4))``: the robot with the human estimate and its
        covariance, as the controller sees them now."""
        if not self._started:
            raise RuntimeError("call reset() before filtering an action")
        t, x8, cov = jax.device_get(self._batch.contexts())
        return t[0], x8[0], cov[0]

    def hold_filter_hint(self, hint: Any) -> None:
        """The supervisor's ``toward`` (``()``) for the next step's speed target: ``+1`` caps it
        at ``max(v, 0)``, ``-1`` floors it at ``min(v, 0)`` (never toward a person seen inside the
        safe distance), as the closed loop applies it; it holds for one step."""
        self._toward[:] = np.float32(0.0 if hint is None else np.asarray(hint).reshape(()))

    # --- the true state -------------------------------------------------------------------

    @property
    def robot(self) -> np.ndarray:
        """The true robot state ``(4,)`` ``[x, y, v, theta]`` (``theta`` not wrapped)."""
        return self._batch.robot()[0]

    @property
    def human(self) -> np.ndarray:
        """The true human position ``(2,)`` [m] (never part of the observation)."""
        return self._batch.human()[0]

    def _info(self, signals: hsr_trial.Signals) -> dict[str, Any]:
        info = signals_info(signals, 0)
        info["step"] = int(self._batch.steps[0])
        return info


__all__ = ["DEFAULT_SCENARIO", "HSRCorridorEnv", "filter_kind", "hsr_spaces", "scenario_of"]
