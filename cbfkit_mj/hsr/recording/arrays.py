"""One kept trial as the arrays a Rerun recording logs (pure NumPy; shapes checked by
:func:`cbfkit_mj.hsr.agent_views.check_trajectories`).

See :mod:`cbfkit_mj.hsr.recording` for the entity layout and the timelines.
"""

from __future__ import annotations

import re
from typing import Any, NamedTuple

import numpy as np

from cbfkit_mj.hsr.agent_views import Obstacle, base_centres, check_trajectories, obstacles_of


class TrialArrays(NamedTuple):
    """Trial ``k`` of ``M`` robots and ``H`` people (``O = H + M - 1`` obstacles each) over
    ``T`` steps: ``t (T,)`` [s]; ``center (T, M, 3)`` base centres at ``z = 0`` [m]; ``quat (T,
    M, 4)`` ``xyzw``, yaw about +z; ``human (T, H, 3)`` [m]; ``est (T, M, O, 3)`` every robot's
    estimated obstacle positions [m] and ``est_vel (T, M, O, 3)`` velocities [m/s];
    ``measurement (T, M, O, 3)`` [m] or ``None``; ``u, u_nom (T, M, 2)`` ``[a, omega]``
    [m/s^2, rad/s]; ``h (T, M, nb)`` named ``h_names[i]``; ``status, slack (T, M)``;
    ``distance (T, M, O)`` [m]; ``obstacles[i]`` robot ``i``'s obstacles; ``trial_index``."""

    t: np.ndarray
    center: np.ndarray
    quat: np.ndarray
    human: np.ndarray
    est: np.ndarray
    est_vel: np.ndarray
    measurement: np.ndarray | None
    u: np.ndarray
    u_nom: np.ndarray
    h: np.ndarray
    h_names: tuple[tuple[str, ...], ...]
    status: np.ndarray
    slack: np.ndarray
    distance: np.ndarray
    obstacles: list[list[Obstacle]]
    trial_index: int

    @property
    def robots(self) -> int:
        return int(self.center.shape[1])

    @property
    def people(self) -> int:
        return int(self.human.shape[1])


def _zcat(xy: np.ndarray, z: float = 0.0) -> np.ndarray:
    return np.concatenate([xy, np.full(xy.shape[:-1] + (1,), z)], axis=-1)


def trial_arrays(traj: Any, k: int, center_offset: float) -> TrialArrays:
    """Check ``traj`` (a :class:`~cbfkit_mj.hsr.trajectories.Trajectories`, read by attribute) and
    turn its kept trial ``k`` into the arrays that get logged. Raises ``ValueError`` naming the
    field and its shape, or ``k`` when it is not a trial row."""
    s = check_trajectories(traj)
    K = s.trials
    if isinstance(k, bool) or not isinstance(k, int | np.integer) or not 0 <= k < K:
        raise ValueError(f"k must be an integer in [0, {K}), got {k!r}")

    def get(name: str) -> np.ndarray:
        return np.asarray(getattr(traj, name)[k], dtype=float)

    robot = get("robot")  # (T, M, 4)
    theta = robot[..., 3]
    zero = np.zeros_like(theta)
    quat = np.stack([zero, zero, np.sin(theta / 2), np.cos(theta / 2)], axis=-1)
    est = get("human_est")  # (T, M, O, 4)
    meas = getattr(traj, "measurement", None)
    names = tuple(tuple(str(n) for n in row) for row in traj.h_names)
    for i, row in enumerate(names):
        if len(set(_entity_name(n) for n in row)) != len(row):
            raise ValueError(
                f"trajectories.h_names[{i}] must be distinct as entity names, got {row!r}"
            )
    return TrialArrays(
        t=np.asarray(traj.t, dtype=float),
        center=_zcat(base_centres(robot, center_offset)),
        quat=quat,
        human=_zcat(get("human")),
        est=_zcat(est[..., :2]),
        est_vel=_zcat(est[..., 2:]),
        measurement=None if meas is None else _zcat(np.asarray(meas[k], dtype=float)),
        u=get("u"),
        u_nom=get("u_nom"),
        h=get("h"),
        h_names=names,
        status=get("status"),
        slack=get("slack"),
        distance=get("distance"),
        obstacles=[obstacles_of(s.people, s.robots, i) for i in range(s.robots)],
        trial_index=int(np.asarray(traj.trial_index).reshape(-1)[k]),
    )


_SAFE = re.compile(r"[^A-Za-z0-9_\-]+")


def _entity_name(name: str) -> str:
    """A name as one entity path part (``h_r1``, ``h_ff_p0``; other characters -> ``_``)."""
    out = _SAFE.sub("_", name).strip("_")
    return out or "unnamed"


__all__ = ["TrialArrays", "trial_arrays"]
