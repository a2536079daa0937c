"""Falsification of the HSR mission requirements: search for the human behaviour that breaks them.

A *candidate* is a point of the scenario's behaviour space (:class:`SearchSpace`, in
:mod:`cbfkit_mj.hsr.falsification.space`; ``--speed`` and ``--aim`` replace the scenario's speed and
aim ranges, :func:`with_behaviour`): the human's
parameters that the scenario draws from ranges (for the ``careless`` walker: ``speed``,
``crossing_time``, ``aim_offset`` and ``approach_angle``, i.e. speed, timing, start point and
heading), the sensor noise level ``sensor.position_noise`` (its realisation and the robot's start
jitter come from the trial seed), and the side of the corridor the human comes from. Its cost is
the STL robustness (:mod:`cbfkit_mj.hsr.requirements`) of the closed-loop trial, computed in JAX in
the same compiled program as the simulation, batched over candidates.

Two searches minimise it:

- :func:`falsify` with ``method="cem"``: the cross-entropy method. Generation 0 is uniform over
  the box; each later one samples a diagonal Gaussian (clipped to the box) and a Bernoulli side
  fitted to the elite (the lowest ``elite_frac`` of the generation plus the best so far), smoothed
  by ``smoothing``. One generation is one batched simulation.
- ``method="gradient"``: projected Adam on the box (through a logistic map) with the exact
  gradient of the robustness through the whole closed loop (sensor, Kalman filter, CBF-QP,
  plant), from ``starts`` random starting points at once; every iterate is one evaluation. On
  the ``"unicycle"`` plant the gradient is reverse-mode (``jax.value_and_grad``); on ``"mjx"`` it
  is forward-mode (``jax.jacfwd``, one tangent per searched parameter), because MJX's constraint
  solver is a ``lax.while_loop``, which reverse-mode autodiff cannot transpose (MuJoCo issue
  #2259); ``grad_mode`` picks either where both work.

Every candidate is reproducible from a scenario file: :func:`worst_case_scenario` collapses the
searched ranges to the candidate's values, and trial 0 of the candidate's seed
(``closed_loop.trial_keys(seed, 1)[0]``) is exactly the evaluated trial, so
``cbfkit-mj run worst_case.toml --seed S --backend unicycle --controller KIND`` replays it (the
scenario schema has no seed field: the seed is written in the file's header comment and the JSON
report). :func:`write_report` replays it that way and records the difference. The search runs
the same closed loop with the same Kalman gains (see :class:`SearchSpace` for the noise level),
but its behaviour parameters are traced values where ``run`` has constants, so the two compiled
programs may round differently in the last bit: on the unicycle the replay gave the search's
robustness to <= 3e-7 m, except on trials at the edge of safety (many infeasible QP steps),
where such differences grew to ~3e-4 m. On MJX a trial agrees with ``run``'s until base and
human touch; after that, contact amplifies the differences (a few millimetres). The verdict
(violated or not) reproduced in every case we ran.

A candidate's trial is the closed loop of :func:`cbfkit_mj.hsr.closed_loop.simulate` itself (its
trial init, its controller side ``closed_loop.controller_side`` and its plant, driven by one
``lax.scan`` with the behaviour parameters as traced values), so the search evaluates what
``cbfkit-mj run`` replays, for every controller kind. A searched noise level is a traced value of
the same loop (``controller_side(..., noise_levels=...)``: the sensor's std, and the Kalman
gains and covariances of ``run``'s schedule at that level); the test suite checks such trials
against :func:`~cbfkit_mj.hsr.closed_loop.simulate` (equal to float32 rounding).

The package: :mod:`~cbfkit_mj.hsr.falsification.space` (the behaviour space),
:mod:`~cbfkit_mj.hsr.falsification.trial` (one candidate's trial),
:mod:`~cbfkit_mj.hsr.falsification.search` (the two searches),
:mod:`~cbfkit_mj.hsr.falsification.report` (the worst case and its replay) and
:mod:`~cbfkit_mj.hsr.falsification.cli` (``cbfkit-mj falsify``); this ``__init__`` re-exports
the public API.
"""

from __future__ import annotations

from cbfkit_mj.hsr.falsification.report import (
    comparison,
    report_markdown,
    reproduce,
    reproduce_command,
    scenario_toml,
    write_report,
)
from cbfkit_mj.hsr.falsification.search import GRAD_MODES, METHODS, FalsificationResult, falsify
from cbfkit_mj.hsr.falsification.space import (
    MODEL_PARAMETERS,
    NOISE,
    SearchSpace,
    search_space,
    with_behaviour,
    worst_case_scenario,
)
from cbfkit_mj.hsr.falsification.trial import (
    COMPARE_ORDER,
    CONTROLLERS,
    SEARCH_BACKENDS,
    candidate_keys,
    candidate_sides,
    evaluate_candidates,
)

__all__ = [
    "COMPARE_ORDER",
    "CONTROLLERS",
    "GRAD_MODES",
    "METHODS",
    "MODEL_PARAMETERS",
    "NOISE",
    "SEARCH_BACKENDS",
    "FalsificationResult",
    "SearchSpace",
    "candidate_keys",
    "candidate_sides",
    "comparison",
    "evaluate_candidates",
    "falsify",
    "report_markdown",
    "reproduce",
    "reproduce_command",
    "scenario_toml",
    "search_space",
    "with_behaviour",
    "worst_case_scenario",
    "write_report",
]
