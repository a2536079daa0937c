"""The full trajectories of the trials a run keeps (:class:`Trajectories`), with agent axes."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from cbfkit_mj.hsr.obstacles import barrier_names, num_obstacles, num_people, num_robots
from cbfkit_mj.hsr.scenario import Scenario


@dataclass(frozen=True)
class Trajectories:
    """Full trajectories of ``K`` kept trials over ``T`` steps (row ``k`` at ``t[k] = k dt``),
    of ``M`` robots and ``H`` people; robot ``i``'s ``O = H + M - 1`` obstacles are the people,
    then the other robots ``others(M)[i]`` (:mod:`cbfkit_mj.hsr.obstacles`).

    ``t (T,)`` [s]; ``robot (K, T, M, 4)`` ``[x, y, v, theta]`` of the axle midpoints;
    ``human (K, T, H, 2)`` true positions; ``human_est (K, T, M, O, 4)`` every robot's
    estimates ``[x, y, vx, vy]`` of its obstacles; ``measurement (K, T, M, O, 2)``; ``u, u_nom
    (K, T, M, 2)`` ``[a, omega]``; ``h (K, T, M, nb)`` barrier values, robot ``i``'s named
    ``h_names[i]``; ``status (K, T, M)`` QP status; ``slack (K, T, M)``; ``distance (K, T, M,
    O)`` true centre distances [m]; ``contact (K, T, M, O)``; ``trial_index (K,)`` which trials
    these are.
    """

    t: np.ndarray
    robot: np.ndarray
    human: np.ndarray
    human_est: np.ndarray
    measurement: np.ndarray
    u: np.ndarray
    u_nom: np.ndarray
    h: np.ndarray
    h_names: list[list[str]]
    status: np.ndarray
    slack: np.ndarray
    distance: np.ndarray
    contact: np.ndarray
    trial_index: np.ndarray

    def __len__(self) -> int:
        return int(self.trial_index.shape[0])

    @property
    def num_robots(self) -> int:
        return int(self.robot.shape[2])

    @property
    def num_people(self) -> int:
        return int(self.human.shape[2])

    @classmethod
    def from_record(
        cls, t: np.ndarray, record: Any, trial_index: Any, scenario: Scenario
    ) -> Trajectories:
        """The kept trials of a recorded rollout of ``scenario``: ``record`` a NumPy
        :class:`~cbfkit_mj.hsr.trial_loop.StepRecord` ``(K, T, ...)``, ``trial_index (K,)``."""
        return cls(
            t=t,
            robot=record.robot,
            human=record.human,
            human_est=record.human_est,
            measurement=record.measurement,
            u=record.u,
            u_nom=record.u_nom,
            h=record.h,
            h_names=all_barrier_names(scenario),
            status=record.status,
            slack=record.slack,
            distance=record.distance,
            contact=record.contact,
            trial_index=np.asarray(trial_index, np.int64),
        )

    @classmethod
    def empty(cls, scenario: Scenario, t: np.ndarray) -> Trajectories:
        """No kept trials (``K = 0``) of ``scenario`` over the steps ``t (T,)``."""
        n, m, h = t.shape[0], num_robots(scenario), num_people(scenario)
        o = num_obstacles(scenario)
        names = all_barrier_names(scenario)

        def z(*shape: int, dtype: Any = np.float32) -> np.ndarray:
            return np.zeros((0, n, *shape), dtype)

        return cls(
            t=t,
            robot=z(m, 4),
            human=z(h, 2),
            human_est=z(m, o, 4),
            measurement=z(m, o, 2),
            u=z(m, 2),
            u_nom=z(m, 2),
            h=z(m, len(names[0])),
            h_names=names,
            status=z(m, dtype=np.int32),
            slack=z(m),
            distance=z(m, o),
            contact=z(m, o, dtype=bool),
            trial_index=np.zeros(0, np.int64),
        )


def all_barrier_names(scenario: Scenario) -> list[list[str]]:
    """Every robot's barrier names (:func:`~cbfkit_mj.hsr.obstacles.barrier_names`)."""
    return [list(barrier_names(scenario, i)) for i in range(num_robots(scenario))]


__all__ = ["Trajectories", "all_barrier_names"]
