"""Rerun recordings of HSR runs and Monte Carlo batches.

Everything goes through an explicit :class:`rerun.RecordingStream` (never the global one) whose
sink is a file, so no viewer and no network are needed; open the file later with
``cbfkit-mj view FILE.rrd``. Every per-step quantity is sent in one ``send_columns`` call per
entity (a whole trajectory at once), not with a per-step ``log`` loop.

Input: the HSR Monte Carlo result contract (``docs/design.md``, "Monte Carlo result"), accessed
by attribute only (duck typing). ``Trajectories`` of ``K`` kept trials over ``T`` steps:
``t (T,) [s]``, ``robot (K, T, 4) [m, m, m/s, rad]`` (axle midpoint ``x, y, v, theta``),
``human (K, T, 2) [m]``, ``human_est (K, T, 4) [m, m, m/s, m/s]``, ``u, u_nom (K, T, 2)
[m/s^2, rad/s]``, ``h (K, T, nb)`` with ``h_names``, ``status (K, T)`` (QP status code),
``slack (K, T)``, ``distance (K, T) [m]``, ``trial_index (K,)``.

Entity layout (``G/`` is the optional group, ``worst/`` or ``sample/`` in Monte Carlo files;
``L`` is the trial label, ``trial_0042`` by default)::

    world                              view coordinates (right-handed, z up)
    world/scene/floor|walls|goal       static scene: floor, corridor walls, goal marker
    world/G/L/robot                    Transform3D per step: base centre + yaw
    world/G/L/robot/footprint|heading  static shapes in the robot frame
    world/G/L/human                    Transform3D per step: human position
    world/G/L/human/body|safety|contact  static shapes in the human frame: body, circle of
                                       radius R (safe distance), circle of contact
    world/G/L/human_est                Points3D per step: estimated human position
    world/G/L/human_est/velocity       Arrows3D per step: estimated human velocity
    world/G/L/path/robot|human         static LineStrips3D of the whole trajectories
    metrics/G/L/h/<h_name>             Scalars per step, one entity per barrier
    metrics/G/L/u/accel|omega          Scalars per step, two series: [u, u_nom]
    metrics/G/L/qp/status|slack        Scalars per step
    metrics/G/L/distance               Scalars per step: robot-human distance
    batch/stats/<name>                 static Scalars: batch statistics (Monte Carlo only):
                                       the run summary's numbers of the metric table
                                       (``cbfkit_mj.hsr.metrics``: collisions, safe-set,
                                       speed-limit violations, ...), with the lowest STL
                                       robustness and the violation count of every
                                       ``robustness_<requirement>`` metric
    batch/trials/<metric>              Scalars on the ``trial`` timeline, one row per trial (the
                                       contract's metrics and every numeric ``result.metrics``
                                       column, e.g. ``robustness_safety``)
    batch/summary                      static TextDocument (markdown table)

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
