"""Reproduction and reports of a falsification run: the worst case as a scenario file, its
replay through :func:`cbfkit_mj.hsr.montecarlo.run_monte_carlo`, figures, JSON and Markdown."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from cbfkit_mj.hsr.falsification.search import FalsificationResult
from cbfkit_mj.hsr.requirements import requirements
from cbfkit_mj.hsr.scenario import Scenario


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise ValueError(f"value must be a TOML scalar or list, got {v!r}")


def scenario_toml(scenario: Scenario, header: list[str] | tuple[str, ...] = ()) -> str:
    """``scenario`` as TOML text (``load_scenario`` reads it back to an equal scenario), with
    ``header`` lines as leading comments."""
    d = scenario.to_dict()
    lines = [f"# {h}" if h else "#" for h in header]
    lines += [
        f"name = {_toml_value(d.pop('name'))}",
        f"description = {_toml_value(d.pop('description'))}",
    ]
    for table, values in d.items():
        lines.append("")
        lines.append(f"[{table}]")
        lines += [f"{k} = {_toml_value(v)}" for k, v in values.items()]
    return "\n".join(lines) + "\n"


def reproduce_command(
    result: FalsificationResult, path: str | Path, backend: str | None = None
) -> str:
    """The ``cbfkit-mj run`` command line that replays the worst case of ``result``."""
    return (
        f"cbfkit-mj run {path} --seed {result.seed} --backend {backend or result.backend} "
        f"--controller {result.controller}"
    )


def reproduce(
    scenario: Scenario | str | Path,
    seed: int,
    controller: str | None = None,
    backend: str = "unicycle",
    safety: str | float = "collision",
    goal_time: float | None = None,
) -> tuple[dict[str, float], Any]:
    """Replay trial 0 of ``seed`` of ``scenario`` (a :class:`Scenario` or a TOML path) with
    :func:`cbfkit_mj.hsr.montecarlo.run_monte_carlo` and return its robustness ``{requirement:
    float}`` (from the recorded trajectory) and the ``MonteCarloResult``; ``controller``
    defaults to the scenario's ``controller.kind``."""
    from cbfkit_mj.hsr.montecarlo import run_monte_carlo
    from cbfkit_mj.hsr.requirements import record_robustness
    from cbfkit_mj.hsr.scenario import load_scenario

    sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    controller = sc.controller.kind if controller is None else controller
    result = run_monte_carlo(
        sc, 1, seed=int(seed), backend=backend, controller=controller, keep_worst=1, keep_sample=1
    )
    tr = result.trajectories
    rho = record_robustness(sc, tr.robot, tr.human, requirements(sc, safety, goal_time))
    return {k: float(v[0]) for k, v in rho.items()}, result


def _md_number(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def report_markdown(result: FalsificationResult, replay: dict[str, Any] | None = None) -> str:
    """A short markdown report of ``result`` (and of its replay, if given)."""
    verdict = (
        "**falsified**: the requirement is violated"
        if result.falsified
        else "**not falsified** within the budget"
    )
    lines = [
        f"# Falsification of `{result.requirement}` ({result.controller} controller)",
        "",
        f"- formula (rtamt, intervals in steps of {result.scenario.simulation.dt} s): "
        f"`{result.formula}`",
        f"- method: {result.method} ({', '.join(f'{k} {v}' for k, v in result.settings.items())})"
        f", backend {result.backend}, search seed {result.search_seed}",
        f"- evaluations: {result.evaluations} of a budget of {result.budget} "
        f"({result.wall_s:.1f} s)",
        f"- {verdict}; lowest robustness found: {result.robustness:.6g} m",
        f"- first violation after: {_md_number(result.first_falsified)} evaluations",
        f"- worst case: minimum distance {result.min_distance:.4f} m (collision below "
        f"{result.scenario.collision_distance:.3f} m), {result.qp_infeasible_steps} infeasible "
        f"QP steps, trial seed {result.seed}, human side {result.side:+d}",
        "",
        "| parameter | value | range |",
        "|---|---|---|",
    ]
    for j, n in enumerate(result.space.names):
        lines.append(
            f"| {n} | {result.params[n]:.6g} | [{result.space.low[j]:.4g}, "
            f"{result.space.high[j]:.4g}] |"
        )
    lines += ["", "| requirement | robustness of the worst case [m] |", "|---|---|"]
    lines += [f"| {k} | {v:.6g} |" for k, v in result.all_robustness.items()]
    if replay:
        lines += ["", "## Replay", ""]
        lines += [f"- {k}: {_md_number(v)}" for k, v in replay.items()]
    return "\n".join(lines) + "\n"


def write_report(
    result: FalsificationResult,
    out_dir: str | Path,
    rerun: bool = True,
    confirm_backend: str | None = None,
) -> dict[str, Any]:
    """Write the worst case of ``result`` into ``out_dir``: ``worst_case.toml`` (the reproducing
    scenario), its replay through the closed loop (``reproduce``) with the PNG figures of
    :mod:`cbfkit_mj.hsr.figures` and (if ``rerun`` and ``rerun-sdk`` is installed)
    ``worst_case.rrd``, ``falsification.json`` and ``report.md``. ``confirm_backend`` also
    replays the worst case on that backend (e.g. ``"mujoco"`` physics). Returns the JSON dict.

    Every path in the JSON and the report is relative to ``out_dir`` (``paths_relative_to``):
    the reports name no directory of the machine that wrote them, and the replay command runs
    from ``out_dir``."""
    from cbfkit_mj.hsr.figures import write_figures

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    toml_path = out / "worst_case.toml"
    header = [
        f"Worst case of falsifying '{result.requirement}' for the {result.controller} "
        f"controller ({result.method}, {result.evaluations} evaluations).",
        f"Robustness {result.robustness!r} m at trial seed {result.seed}. Replay with:",
        f"  {reproduce_command(result, toml_path.name)}",
    ]
    toml_path.write_text(scenario_toml(result.worst_scenario, header))
    safety, goal_time = result.settings.get("safety", "collision"), result.settings.get("goal_time")
    rho, mc = reproduce(
        toml_path, result.seed, result.controller, result.backend, safety, goal_time
    )
    replay: dict[str, Any] = {
        "backend": result.backend,
        "robustness": rho[result.requirement],
        "abs_difference": abs(rho[result.requirement] - result.robustness),
        "collision": bool(mc.collision[0]),
        "min_distance": float(mc.min_distance[0]),
        "command": reproduce_command(result, toml_path.name),
    }
    figures = [_relative(p, out) for p in write_figures(mc, out)]
    rrd = None
    if rerun:
        try:
            from cbfkit_mj.hsr.recording import record_monte_carlo
        except ModuleNotFoundError:  # rerun-sdk not installed
            rrd = None
        else:
            rrd = out / "worst_case.rrd"
            record_monte_carlo(mc, rrd, worst_k=1, sample=0)
    if confirm_backend is not None and confirm_backend != result.backend:
        rho_c, mc_c = reproduce(
            toml_path, result.seed, result.controller, confirm_backend, safety, goal_time
        )
        replay["confirm"] = {
            "backend": confirm_backend,
            "robustness": rho_c[result.requirement],
            "collision": bool(mc_c.collision[0]),
            "min_distance": float(mc_c.min_distance[0]),
        }
    summary = result.summary()
    summary.update(
        {
            "scenario_file": _relative(toml_path, out),
            "replay": replay,
            "figures": figures,
            "recording": None if rrd is None else _relative(rrd, out),
            "paths_relative_to": "the directory of this file",
        }
    )
    (out / "falsification.json").write_text(json.dumps(summary, indent=2) + "\n")
    flat = {k: v for k, v in replay.items() if k != "confirm"}
    if "confirm" in replay:
        flat.update({f"confirm_{k}": v for k, v in replay["confirm"].items()})
    (out / "report.md").write_text(report_markdown(result, flat))
    return summary


def _relative(path: str | Path, base: Path) -> str:
    """``path`` relative to the directory ``base`` (POSIX separators)."""
    p = Path(path)
    try:
        return p.relative_to(base).as_posix()
    except ValueError:
        return Path(os.path.relpath(p.resolve(), base.resolve())).as_posix()


def comparison(results: dict[str, FalsificationResult]) -> tuple[str, list[dict[str, Any]]]:
    """Markdown table and JSON rows comparing falsification runs (one per controller)."""
    rows = []
    for name, r in results.items():
        rows.append(
            {
                "controller": name,
                "requirement": r.requirement,
                "method": r.method,
                "budget": r.budget,
                "evaluations": r.evaluations,
                "lowest_robustness": r.robustness,
                "falsified": r.falsified,
                "first_falsified": r.first_falsified,
                "min_distance": r.min_distance,
                "qp_infeasible_steps": r.qp_infeasible_steps,
                "violations": int(np.sum(r.trace_robustness < 0)),
                "violation_fraction": float(np.mean(r.trace_robustness < 0)),
                "worst_seed": r.seed,
                "wall_s": r.wall_s,
            }
        )
    cols = [
        "controller",
        "requirement",
        "method",
        "evaluations",
        "lowest_robustness",
        "falsified",
        "first_falsified",
        "violations",
        "min_distance",
        "qp_infeasible_steps",
        "wall_s",
    ]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(_md_number(row[c]) for c in cols) + " |" for row in rows]
    return "\n".join(lines) + "\n", rows


__all__ = [
    "comparison",
    "report_markdown",
    "reproduce",
    "reproduce_command",
    "scenario_toml",
    "write_report",
]
