"""Rerun recordings of HSR runs and Monte Carlo batches.

Everything goes through an explicit :class:`rerun.RecordingStream` (never the global one) whose
sink is a file, so no viewer and no network are needed; open the file later with
``cbfkit-mj view FILE.rrd``. Every per-step quantity is sent in one ``send_columns`` call per
entity (a whole trajectory at once), not with a per-step ``log`` loop.

Input: the HSR Monte Carlo result (:class:`~cbfkit_mj.hsr.results.MonteCarloResult`),
accessed by attribute only (duck typing). ``Trajectories`` of ``K`` kept trials over ``T``
steps of ``M`` robots and ``H`` people, robot ``i``'s ``O = H + M - 1`` obstacles being the
people, then the other robots in increasing index: ``t (T,) [s]``, ``robot (K, T, M, 4) [m, m,
m/s, rad]`` (axle midpoints ``x, y, v, theta``), ``human (K, T, H, 2) [m]``, ``human_est (K, T,
M, O, 4) [m, m, m/s, m/s]``, ``measurement (K, T, M, O, 2) [m]`` (optional), ``u, u_nom (K,
T, M, 2) [m/s^2, rad/s]``, ``h (K, T, M, nb)`` with ``h_names`` (``M`` lists of ``nb``),
``status, slack (K, T, M)`` (QP status code, slack), ``distance (K, T, M, O) [m]``,
``trial_index (K,)``; shapes checked by :func:`cbfkit_mj.hsr.agent_views.check_trajectories`.

Entity layout (``G/`` is the optional group, ``worst/`` or ``sample/`` in Monte Carlo files;
``L`` is the trial label, ``trial_0042`` by default; ``i`` a robot, ``j`` a person, ``<o>``
one of robot ``i``'s obstacles, ``person_j`` or ``robot_j``)::

    world                              view coordinates (right-handed, z up)
    world/scene/floor|walls            static scene: floor, corridor walls
    world/scene/goal_i[/region]        static: robot i's goal marker and goal region
    world/G/L/robot_i                  Transform3D per step: robot i's base centre + yaw
    world/G/L/robot_i/footprint|heading  static shapes in the robot frame (one base per robot)
    world/G/L/robot_i/safety           static circle of the robot-robot safe distance (M > 1)
    world/G/L/human_j                  Transform3D per step: person j's position
    world/G/L/human_j/body|safety|contact  static shapes in the person's frame: body, circle
                                       of radius R_j (safe distance), circle of contact
    world/G/L/estimates/robot_i        Points3D per step: robot i's estimates of its O
                                       obstacles (O instances, labelled by obstacle)
    world/G/L/estimates/robot_i/velocity  Arrows3D per step: their estimated velocities
    world/G/L/measurements/robot_i     Points3D per step: robot i's measurements (if given)
    world/G/L/path/robot_i|human_j     static LineStrips3D of the whole trajectories
    metrics/G/L/robot_i/h/<h_name>     Scalars per step, one entity per barrier of robot i
    metrics/G/L/robot_i/u/accel|omega  Scalars per step, two series: [u, u_nom]
    metrics/G/L/robot_i/qp/status|slack  Scalars per step
    metrics/G/L/robot_i/distance/<o>   Scalars per step: true centre distance of the pair
    batch/stats/<name>                 static Scalars: batch statistics (Monte Carlo only):
                                       the run summary's numbers of the metric table
                                       (``cbfkit_mj.hsr.metrics``: collisions, safe-set,
                                       speed-limit violations, ...), with the lowest STL
                                       robustness and the violation count of every
                                       ``robustness_<requirement>`` metric
    batch/agents/robot_i/<key>         static Scalars: the summary's ``agents`` section
    batch/agents/pairs/robot_i-<o>/<key>  (per robot, per pair, ``goal_missed/<reason>``;
    batch/agents/goal_missed/<key>     results with per-robot metrics only)
    batch/trials/<metric>              Scalars on the ``trial`` timeline, one row per trial (the
                                       contract's metrics and every numeric ``result.metrics``
                                       column, e.g. ``robustness_safety``)
    batch/summary                      static TextDocument (markdown tables; the robots and
                                       the pairs, worst pair in bold, where given)

Timelines: ``step`` (sequence ``0..T-1``) and ``sim_time`` (duration, ``t`` in seconds) on every
per-step entity; ``trial`` (sequence, trial index) on ``batch/trials/*``.
"""

from __future__ import annotations

import importlib
from typing import Any

# name -> submodule; loaded on first access, so that ``cbfkit-mj`` building its parser (which
# imports ``cbfkit_mj.hsr.recording.cli``) does not import Rerun
_NAMES = {
    "record_monte_carlo": "batch",
    "APPLICATION_ID": "scene",
    "MonteCarloRecording": "scene",
    "Scene": "scene",
    "TrialRecording": "scene",
    "scene_from_scenario": "scene",
    "make_blueprint": "trial",
    "record_trial": "trial",
}


def __getattr__(name: str) -> Any:
    module = _NAMES.get(name)
    if module is None:
        raise AttributeError(f"module 'cbfkit_mj.hsr.recording' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"cbfkit_mj.hsr.recording.{module}"), name)
    globals()[name] = value
    return value


__all__ = sorted(_NAMES)
