"""Per-agent views of the kept trajectories (:class:`~cbfkit_mj.hsr.trajectories.Trajectories`) for
the figures (:mod:`cbfkit_mj.hsr.figures`) and the Rerun recording
(:mod:`cbfkit_mj.hsr.recording`): their shapes checked, the base centres, the names of every
robot's obstacles.

Shapes: ``K`` kept trials, ``T`` steps, ``M`` robots, ``H`` people, ``O = H + M - 1`` obstacles
per robot (the people ``0 .. H - 1``, then the other robots in increasing index,
:func:`cbfkit_mj.hsr.obstacles.others`), ``nb`` barriers per robot. NumPy only (no JAX, no
plotting, no Rerun).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from cbfkit_mj.hsr import constants as C
from cbfkit_mj.hsr.obstacles import others


class TrajectoryShapes(NamedTuple):
    """The sizes of a checked :class:`~cbfkit_mj.hsr.trajectories.Trajectories`: ``trials`` K,
    ``steps`` T, ``robots`` M, ``people`` H, ``obstacles`` O = H + M - 1, ``barriers`` nb."""

    trials: int
    steps: int
    robots: int
    people: int
    obstacles: int
    barriers: int


def _shape(name: str, value: Any, want: tuple[tuple[str, int | None], ...]) -> tuple[int, ...]:
    """The shape of ``value``, checked against ``want`` (``(symbol, size)`` per axis, size
    ``None`` for any); the error names the field, the symbolic and the numeric shape."""
    if value is None:
        raise ValueError(f"{name} must be an array, got None")
    shape = np.shape(value)
    ok = len(shape) == len(want) and all(
        n is None or n == s for (_, n), s in zip(want, shape, strict=False)
    )
    if not ok:
        symbols = ", ".join(sym for sym, _ in want)
        sizes = ", ".join("any" if n is None else str(n) for _, n in want)
        raise ValueError(f"{name} must have shape ({symbols}) = ({sizes}), got shape {shape}")
    return shape


def check_trajectories(traj: Any, name: str = "trajectories") -> TrajectoryShapes:
    """Check the shapes of ``traj`` (read by attribute) and return its sizes.

    ``t (T,)`` [s]; ``robot (K, T, M, 4)`` ``[x, y, v, theta]`` [m, m, m/s, rad] of the axle
    midpoints; ``human (K, T, H, 2)`` [m]; ``human_est (K, T, M, O, 4)`` ``[x, y, vx, vy]`` [m,
    m/s]; ``u, u_nom (K, T, M, 2)`` ``[a, omega]`` [m/s^2, rad/s]; ``h (K, T, M, nb)``;
    ``h_names`` ``M`` lists of ``nb`` names; ``status, slack (K, T, M)``; ``distance (K, T, M,
    O)`` [m]; ``trial_index (K,)``; where present, ``measurement (K, T, M, O, 2)`` [m] and
    ``contact (K, T, M, O)``. Raises ``ValueError`` naming the first field whose shape is
    wrong (``name.field``), with the shape it must have and the shape it has.
    """
    (T,) = _shape(f"{name}.t", getattr(traj, "t", None), (("T", None),))
    K, _, M, _ = _shape(
        f"{name}.robot",
        getattr(traj, "robot", None),
        (("K", None), ("T", T), ("M", None), ("4", 4)),
    )
    head = (("K", K), ("T", T))
    _, _, H, _ = _shape(
        f"{name}.human", getattr(traj, "human", None), (*head, ("H", None), ("2", 2))
    )
    O = H + M - 1
    per_robot = (*head, ("M", M))
    fields: dict[str, tuple[tuple[str, int | None], ...]] = {
        "human_est": (*per_robot, ("O", O), ("4", 4)),
        "u": (*per_robot, ("2", 2)),
        "u_nom": (*per_robot, ("2", 2)),
        "status": per_robot,
        "slack": per_robot,
        "distance": (*per_robot, ("O", O)),
    }
    for field, want in fields.items():
        _shape(f"{name}.{field}", getattr(traj, field, None), want)
    for field, want in (
        ("measurement", (*per_robot, ("O", O), ("2", 2))),
        ("contact", (*per_robot, ("O", O))),
    ):
        if getattr(traj, field, None) is not None:
            _shape(f"{name}.{field}", getattr(traj, field), want)
    nb = _shape(f"{name}.h", getattr(traj, "h", None), (*per_robot, ("nb", None)))[3]
    names = getattr(traj, "h_names", None)
    if (
        not isinstance(names, list | tuple)
        or len(names) != M
        or any(isinstance(n, str) or not isinstance(n, list | tuple) or len(n) != nb for n in names)
    ):
        raise ValueError(
            f"{name}.h_names must be M = {M} lists of nb = {nb} names (one per barrier of h), "
            f"got {names!r}"
        )
    _shape(f"{name}.trial_index", getattr(traj, "trial_index", None), (("K", K),))
    return TrajectoryShapes(K, T, M, H, O, nb)


def base_centres(robot: np.ndarray, offset: float = C.BASE_OFFSET) -> np.ndarray:
    """Base centres ``(..., 2)`` [m] of robot states ``(..., 4)`` ``[x, y, v, theta]`` of the
    axle midpoint: ``p + offset (cos theta, sin theta)`` (NumPy twin of
    :func:`cbfkit_mj.hsr.geometry.base_centre`)."""
    robot = np.asarray(robot, np.float64)
    th = robot[..., 3]
    return robot[..., :2] + offset * np.stack([np.cos(th), np.sin(th)], axis=-1)


class Obstacle(NamedTuple):
    """Obstacle ``c`` of a robot: ``kind`` ``"person"`` or ``"robot"``, ``index`` the person's
    or robot's index, ``label`` (``"person 2"``, the labels of
    :func:`cbfkit_mj.hsr.agent_metrics.obstacle_labels`) and ``entity`` (``"person_2"``)."""

    kind: str
    index: int
    label: str
    entity: str


def obstacles_of(num_people: int, num_robots: int, agent: int) -> list[Obstacle]:
    """Robot ``agent``'s ``O = H + M - 1`` obstacles in their order: the people, then the other
    robots in increasing index."""
    people = [("person", j) for j in range(int(num_people))]
    robots = [("robot", int(j)) for j in others(int(num_robots))[int(agent)]]
    return [Obstacle(k, j, f"{k} {j}", f"{k}_{j}") for k, j in (*people, *robots)]


def pair_label(agent: int, obstacle: Obstacle) -> str:
    """``"robot 0 - person 2"``, the pair names of the run summary's ``agents`` section."""
    return f"robot {int(agent)} - {obstacle.label}"


#: colours ``(r, g, b)`` in [0, 1] of the robots and of the people, cycled by index (robot 0
#: blue and person 0 orange, as in the single-agent figures)
ROBOT_COLORS = (
    (0.1, 0.3, 0.9),
    (0.0, 0.55, 0.45),
    (0.55, 0.2, 0.75),
    (0.35, 0.6, 0.1),
    (0.0, 0.6, 0.85),
    (0.45, 0.3, 0.15),
)
PERSON_COLORS = (
    (0.9, 0.4, 0.1),
    (0.85, 0.1, 0.35),
    (0.75, 0.6, 0.0),
    (0.6, 0.3, 0.2),
    (0.95, 0.5, 0.6),
    (0.5, 0.5, 0.0),
)


def robot_color(i: int) -> tuple[float, float, float]:
    """Robot ``i``'s colour ``(r, g, b)`` in [0, 1]."""
    return ROBOT_COLORS[int(i) % len(ROBOT_COLORS)]


def person_color(j: int) -> tuple[float, float, float]:
    """Person ``j``'s colour ``(r, g, b)`` in [0, 1]."""
    return PERSON_COLORS[int(j) % len(PERSON_COLORS)]


def obstacle_color(obstacle: Obstacle) -> tuple[float, float, float]:
    """The colour of the person or robot an obstacle is."""
    return (person_color if obstacle.kind == "person" else robot_color)(obstacle.index)


__all__ = [
    "PERSON_COLORS",
    "ROBOT_COLORS",
    "Obstacle",
    "TrajectoryShapes",
    "base_centres",
    "check_trajectories",
    "obstacle_color",
    "obstacles_of",
    "pair_label",
    "person_color",
    "robot_color",
]
