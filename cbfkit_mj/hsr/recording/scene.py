"""The scene of a Rerun recording: the corridor, the robot and the human as drawn, and the
recording's result types.

See :mod:`cbfkit_mj.hsr.recording` for the entity layout and the timelines.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any, NamedTuple

from cbfkit_mj import _validate
from cbfkit_mj.hsr.constants import BASE_OFFSET, BASE_RADIUS

APPLICATION_ID = "cbfkit-mj"

_ROBOT_HEIGHT = 0.4  # drawn height of the base cylinder [m]
_HUMAN_HEIGHT = 1.7  # drawn height of the human cylinder [m]
_WALL_HEIGHT = 0.3
_WALL_THICKNESS = 0.03
_CIRCLE_SEGMENTS = 48

_GROUP_COLORS = {  # (robot, human) RGBA
    None: ((40, 110, 220, 255), (230, 120, 30, 255)),
    "worst": ((220, 40, 40, 255), (230, 150, 30, 255)),
    "sample": ((40, 110, 220, 255), (120, 170, 60, 255)),
}


class Scene(NamedTuple):
    """Static geometry of an HSR corridor scenario (all lengths in metres).

    ``corridor``: ``(xmin, xmax, ymin, ymax)`` of the wall planes (the inner wall faces);
    ``goal``: ``(x, y)``; ``goal_tolerance``: radius of the goal region;
    ``robot_radius``: base footprint radius; ``human_radius``: human body radius;
    ``safe_distance``: ``R`` of the future-focused CBF ``h_ff = min D^2 - R^2``, centre to
    centre, drawn as a circle of radius ``R`` around the human (the robot's centre must stay
    outside it; the circle of radius ``robot_radius + human_radius`` inside it is contact);
    ``center_offset``: distance from the axle midpoint (the controlled point) to the base centre.
    Any field may be ``None`` (not drawn), except ``center_offset`` and ``robot_radius``.
    """

    corridor: tuple[float, float, float, float] | None = None
    goal: tuple[float, float] | None = None
    goal_tolerance: float | None = None
    robot_radius: float = BASE_RADIUS
    human_radius: float | None = None
    safe_distance: float | None = None
    center_offset: float = BASE_OFFSET


class TrialRecording(NamedTuple):
    """Where one trial went: ``world`` and ``metrics`` entity roots, its label and trial index."""

    label: str
    trial_index: int
    world: str
    metrics: str
    steps: int


class MonteCarloRecording(NamedTuple):
    """What ``record_monte_carlo`` wrote: the file, the worst and sampled trials (as recorded)."""

    path: Path
    worst: tuple[TrialRecording, ...]
    sample: tuple[TrialRecording, ...]
    stats: dict[str, float]


# ----------------------------------------------------------------------------------------------
# Scene from a scenario (duck-typed)
# ----------------------------------------------------------------------------------------------


def _get(obj: Any, name: str) -> Any:
    """``obj.name`` or ``obj[name]``; ``None`` if absent."""
    if obj is None:
        return None
    if isinstance(obj, Mapping):
        return obj.get(name)
    return getattr(obj, name, None)


def scene_from_scenario(scenario: Any, **overrides: Any) -> Scene:
    """The :class:`Scene` of an HSR scenario (``cbfkit_mj.hsr.scenario.Scenario``, or its
    ``to_dict()``): ``corridor.{xmin,xmax,ymin,ymax}`` (the wall planes), ``goal.position``,
    ``goal.tolerance``, ``human.radius`` and ``safe_distance`` (``R`` of ``h_ff``; for a dict,
    ``BASE_RADIUS + human.radius + controller.safety_margin`` as in the scenario). Read by
    attribute or key (duck typing); a part that is absent is left ``None`` and not drawn.
    ``overrides`` (``Scene`` fields) win; ``scenario=None`` gives an empty scene.
    """
    if isinstance(scenario, Scene):
        return scenario._replace(**overrides)
    fields: dict[str, Any] = {}
    corridor = _get(scenario, "corridor")
    if corridor is not None:
        bounds = [_get(corridor, n) for n in ("xmin", "xmax", "ymin", "ymax")]
        if any(v is None for v in bounds):
            raise ValueError(
                f"scenario.corridor must have xmin, xmax, ymin, ymax, got {corridor!r}"
            )
        fields["corridor"] = tuple(float(v) for v in bounds)
    goal = _get(scenario, "goal")
    if goal is not None:
        pos = _get(goal, "position")
        if pos is not None:
            g = _validate.as_array("scenario.goal.position", pos, (2,))
            fields["goal"] = (float(g[0]), float(g[1]))
        tol = _get(goal, "tolerance")
        fields["goal_tolerance"] = None if tol is None else float(tol)
    human_radius = _get(_get(scenario, "human"), "radius")
    if human_radius is not None:
        fields["human_radius"] = float(human_radius)
    safe = _get(scenario, "safe_distance")
    margin = _get(_get(scenario, "controller"), "safety_margin")
    if safe is None and human_radius is not None and margin is not None:
        safe = BASE_RADIUS + float(human_radius) + float(margin)
    if safe is not None:
        fields["safe_distance"] = float(safe)
    fields.update(overrides)
    return Scene(**fields)


__all__ = [
    "APPLICATION_ID",
    "MonteCarloRecording",
    "Scene",
    "TrialRecording",
    "scene_from_scenario",
]
