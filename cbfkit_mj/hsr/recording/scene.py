"""The scene of a Rerun recording: the corridor, the robots and the people as drawn (their
goals, radii, safe distances and colours), and the recording's result types.

See :mod:`cbfkit_mj.hsr.recording` for the entity layout and the timelines.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any, NamedTuple

from cbfkit_mj import _validate
from cbfkit_mj.hsr.agent_views import person_color, robot_color
from cbfkit_mj.hsr.constants import BASE_OFFSET, BASE_RADIUS

APPLICATION_ID = "cbfkit-mj"

_ROBOT_HEIGHT = 0.4  # drawn height of the base cylinder [m]
_HUMAN_HEIGHT = 1.7  # drawn height of the human cylinder [m]
_WALL_HEIGHT = 0.3
_WALL_THICKNESS = 0.03
_CIRCLE_SEGMENTS = 48

_GROUP_COLORS = {  # (robot 0, person 0) RGBA
    None: ((40, 110, 220, 255), (230, 120, 30, 255)),
    "worst": ((220, 40, 40, 255), (230, 150, 30, 255)),
    "sample": ((40, 110, 220, 255), (120, 170, 60, 255)),
}


def _rgba(rgb: tuple[float, float, float]) -> tuple[int, int, int, int]:
    return (*(int(round(255 * c)) for c in rgb), 255)


def robot_rgba(i: int, group: str | None = None) -> tuple[int, int, int, int]:
    """Robot ``i``'s colour: robot 0 in its group's colour (``worst`` red), the others those of
    :func:`cbfkit_mj.hsr.agent_views.robot_color`."""
    if i == 0:
        return _GROUP_COLORS.get(group, _GROUP_COLORS[None])[0]
    return _rgba(robot_color(i))


def human_rgba(j: int, group: str | None = None) -> tuple[int, int, int, int]:
    """Person ``j``'s colour: person 0 in its group's colour (orange, ``sample`` green), the
    others those of :func:`cbfkit_mj.hsr.agent_views.person_color`."""
    if j == 0:
        return _GROUP_COLORS.get(group, _GROUP_COLORS[None])[1]
    return _rgba(person_color(j))


class Scene(NamedTuple):
    """Static geometry of an HSR corridor scenario of ``M`` robots and ``H`` people (lengths in
    metres).

    ``corridor``: ``(xmin, xmax, ymin, ymax)`` of the wall planes (the inner wall faces);
    per robot: ``goals`` ``((x, y), ...)`` and ``goal_tolerances`` (radius of each goal
    region); per person: ``human_radii`` (body radius) and ``safe_distances`` (``R_j`` of the
    future-focused CBF ``h_ff = min D^2 - R^2`` of a robot and person ``j``, centre to centre,
    drawn as a circle of radius ``R_j`` around the person; the circle of radius
    ``robot_radius + radius_j`` inside it is contact); ``robot_safe_distance``: ``R`` of two
    robots' centres (drawn around every robot when there are several); ``robot_radius``: base
    footprint radius; ``center_offset``: distance from the axle midpoint (the controlled point)
    to the base centre.

    A per-agent tuple holds one entry per agent, or one entry for all of them, or none (not
    drawn); ``robot_safe_distance`` may be ``None`` (not drawn).
    """

    corridor: tuple[float, float, float, float] | None = None
    goals: tuple[tuple[float, float], ...] = ()
    goal_tolerances: tuple[float, ...] = ()
    human_radii: tuple[float, ...] = ()
    safe_distances: tuple[float, ...] = ()
    robot_safe_distance: float | None = None
    robot_radius: float = BASE_RADIUS
    center_offset: float = BASE_OFFSET

    def per_agent(self, name: str, n: int) -> list[Any]:
        """Field ``name`` for each of ``n`` agents (``None`` each where the field is empty).
        Raises ``ValueError`` unless it has 0, 1 or ``n`` entries."""
        values = tuple(getattr(self, name))
        if len(values) == n:
            return list(values)
        if len(values) <= 1:
            return [values[0] if values else None] * n
        who = "robot" if name.startswith("goal") else "person"
        raise ValueError(
            f"scene.{name} must have 1 or {n} entries (one per {who}), got {len(values)}: "
            f"{values!r}"
        )


class TrialRecording(NamedTuple):
    """Where one trial went: ``world`` and ``metrics`` entity roots, its label and trial index."""

    label: str
    trial_index: int
    world: str
    metrics: str
    steps: int


class MonteCarloRecording(NamedTuple):
    """What ``record_monte_carlo`` wrote: the file, the worst and sampled trials (as recorded),
    the batch statistics and, for a result with per-robot metrics, the run summary's ``agents``
    section (:func:`cbfkit_mj.hsr.agent_metrics.agent_summary`)."""

    path: Path
    worst: tuple[TrialRecording, ...]
    sample: tuple[TrialRecording, ...]
    stats: dict[str, float]
    agents: dict[str, Any] | None = None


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


def _agents(scenario: Any) -> dict[str, Any]:
    """The per-agent :class:`Scene` fields of a scenario object or its ``to_dict()``: people
    from ``people`` (a dict: the ``humans`` entries over the ``human`` table), else
    ``(human,)``; goals from ``fleet`` (a dict: the ``robots`` entries' ``goal`` and
    ``tolerance`` over the ``goal`` table), else ``(goal,)``; ``safe_distances`` and
    ``robot_safe_distance`` where the scenario has them, else from the radii and margins."""
    goal = _get(scenario, "goal")
    template = (_get(goal, "position"), _get(goal, "tolerance"))
    if isinstance(scenario, Mapping):
        human = _get(scenario, "human") or {}
        people = [{**human, **e} for e in (scenario.get("humans") or [{}])]
        goals = [
            (e.get("goal", template[0]), e.get("tolerance", template[1]))
            for e in (scenario.get("robots") or [{}])
        ]
        robot_margin = _get(_get(scenario, "fleet"), "robot_margin")
    else:
        people = _get(scenario, "people") or (_get(scenario, "human"),)
        fleet = _get(scenario, "fleet") or ()
        if fleet and all(_get(f, "goal") is not None for f in fleet):
            goals = [(_get(f.goal, "position"), _get(f.goal, "tolerance")) for f in fleet]
        else:
            goals = [template]
        robot_margin = _get(_get(scenario, "fleet_options"), "robot_margin")
    fields: dict[str, Any] = {}
    radii = [_get(h, "radius") for h in people]
    if radii and all(r is not None for r in radii):
        fields["human_radii"] = tuple(float(r) for r in radii)
    if all(g is not None for g, _ in goals):
        fields["goals"] = tuple(
            tuple(float(v) for v in _validate.as_array(f"scenario.goal.position[{i}]", g, (2,)))
            for i, (g, _) in enumerate(goals)
        )
    if all(t is not None for _, t in goals):
        fields["goal_tolerances"] = tuple(float(t) for _, t in goals)
    safe = _get(scenario, "safe_distances")
    margin = _get(_get(scenario, "controller"), "safety_margin")
    if safe is None and "human_radii" in fields and margin is not None:
        safe = [BASE_RADIUS + r + float(margin) for r in fields["human_radii"]]
    if safe is not None:
        fields["safe_distances"] = tuple(float(v) for v in safe)
    robot_safe = _get(scenario, "robot_safe_distance")
    if robot_safe is None and robot_margin is not None:
        robot_safe = 2 * BASE_RADIUS + float(robot_margin)
    if robot_safe is not None:
        fields["robot_safe_distance"] = float(robot_safe)
    return fields


def scene_from_scenario(scenario: Any, **overrides: Any) -> Scene:
    """The :class:`Scene` of an HSR scenario (``cbfkit_mj.hsr.scenario.Scenario``, or its
    ``to_dict()``): ``corridor.{xmin,xmax,ymin,ymax}`` (the wall planes), every robot's goal
    position and tolerance, every person's radius, the safe distances ``safe_distances``
    (``BASE_RADIUS + radius + controller.safety_margin`` where absent) and
    ``robot_safe_distance`` (``2 BASE_RADIUS + fleet.robot_margin`` where absent). Read by
    attribute or key (duck typing); a part that is absent is left empty and not drawn.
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
    if scenario is not None:
        fields.update(_agents(scenario))
    fields.update(overrides)
    return Scene(**fields)


__all__ = [
    "APPLICATION_ID",
    "MonteCarloRecording",
    "Scene",
    "TrialRecording",
    "human_rgba",
    "robot_rgba",
    "scene_from_scenario",
]
