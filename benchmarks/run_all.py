"""Run the whole benchmark suite and write one Markdown table of its figures.

Every benchmark runs as its own process (``python benchmarks/bench_<name>.py`` with its own
flags), writes ``benchmarks/results/<name>.json``, and then ``benchmarks/results/README.md`` is
rebuilt from **every** ``results/*.json`` (also those of earlier runs, e.g. GPU results brought
back from another machine): one table of headline figures (throughputs, speed-ups, ratios,
compile times, peak memory, equality checks), one row per figure, with each file's machine and
load.

Usage::

    python benchmarks/run_all.py               # the CPU suite (about an hour on 2 cores)
    python benchmarks/run_all.py --quick       # small sizes: a smoke run of every benchmark
    python benchmarks/run_all.py --gpu         # + GPU sizes (one H100/H200; all GPUs if several)
    python benchmarks/run_all.py --gpu-only    # the GPU benchmarks alone
    python benchmarks/run_all.py --only qp,scale --quick
    python benchmarks/run_all.py --table-only  # rebuild README.md from the JSON files

A benchmark that fails is reported (exit status and the tail of its output in
``results/run_all.log``) and the others still run; the exit status is 1 if any failed.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"


def suite(
    quick: bool, gpu: bool, cpu: bool, n_gpus: int, r: Path = RESULTS
) -> list[tuple[str, list[str]]]:
    """``(name, argv)`` of every benchmark to run, writing into ``r``; ``name`` is also the
    JSON's stem."""
    jobs: list[tuple[str, list[str]]] = []
    if cpu:
        jobs += [
            (
                "core",
                ["bench_core.py", *(["--quick"] if quick else []), "--out", str(r / "core.json")],
            ),
            (
                "qp",
                [
                    "bench_qp.py",
                    *(["--batch", "256", "--single", "50", "--repeats", "2"] if quick else []),
                    "--out",
                    str(r / "qp.json"),
                ],
            ),
            (
                "controller",
                [
                    "bench_controller.py",
                    *(["--quick"] if quick else []),
                    "--out",
                    str(r / "controller.json"),
                ],
            ),
            (
                "hsr",
                [
                    "bench_hsr.py",
                    "--batches",
                    "1,64" if quick else "1,64,1024",
                    "--steps",
                    "50" if quick else "200",
                    "--out",
                    str(r / "hsr.json"),
                ],
            ),
            (
                "physics",
                [
                    "bench_physics.py",
                    "--batches",
                    *(["1", "64"] if quick else ["1", "64", "1024"]),
                    *(["--env-steps", "20000"] if quick else []),
                    "--out",
                    str(r / "physics.json"),
                ],
            ),
            (
                "recording",
                [
                    "bench_recording.py",
                    *(["--quick"] if quick else []),
                    "--out",
                    str(r / "recording.json"),
                ],
            ),
            (
                "falsify",
                [
                    "bench_falsify.py",
                    *(["--quick"] if quick else []),
                    "--results",
                    str(r / "falsify.json"),
                ],
            ),
            (
                "scale",
                ["bench_scale.py", *(["--quick"] if quick else []), "--out", str(r / "scale.json")],
            ),
        ]
    if gpu:
        jobs += [
            (
                "hsr_gpu",
                [
                    "bench_hsr.py",
                    "--backends",
                    "mjx,unicycle",
                    "--batches",
                    "1024,16384" if quick else "1024,4096,16384,65536",
                    "--out",
                    str(r / "hsr_gpu.json"),
                ],
            ),
            (
                "physics_gpu",
                [
                    "bench_physics.py",
                    "--backends",
                    "mjx",
                    "--batches",
                    *(["1024", "16384"] if quick else ["1024", "8192", "65536"]),
                    "--out",
                    str(r / "physics_gpu.json"),
                ],
            ),
            (
                "scale_gpu",
                [
                    "bench_scale.py",
                    "--gpu",
                    *(["--quick"] if quick else []),
                    "--out",
                    str(r / "scale_gpu.json"),
                ],
            ),
            (
                "million_gpu",
                [
                    "bench_million.py",
                    *(["--trials", "65536", "--blocks", "1"] if quick else []),
                    "--out",
                    str(r / "million_gpu.json"),
                ],
            ),
        ]
        if n_gpus > 1:
            jobs.append(
                (
                    "multigpu",
                    [
                        "bench_multigpu.py",
                        *(["--per-gpu", "1024", "--duration", "5"] if quick else []),
                        "--out",
                        str(r / "multigpu.json"),
                    ],
                )
            )
    return jobs


def count_gpus() -> int:
    """Local GPUs as JAX sees them (in a child process, without preallocating their memory)."""
    env = {**os.environ, "XLA_PYTHON_CLIENT_PREALLOCATE": "false"}
    env.pop("JAX_PLATFORMS", None)
    code = "import jax; print(sum(d.platform == 'gpu' for d in jax.devices()))"
    try:
        out = subprocess.run(
            [sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300
        )
        return int(out.stdout.strip().splitlines()[-1])
    except (subprocess.SubprocessError, ValueError, IndexError):
        return 0


# --- the table ------------------------------------------------------------------------------

# a leaf is a headline figure if its key has one of these words (split at "_")...
_HEADLINE_WORDS = {
    "speedup",
    "ratio",
    "efficiency",
    "equal",
    "bitwise",
    "matches",
    "met",
    "saturates",
    "peak",
    "us",
    "projected",
}
# ... or ends so
_HEADLINE_ENDS = ("per_s", "compile_s", "wall_s", "rss_bytes")
# but not these (series, samples, per-metric details)
_SKIP_WORDS = {"loadavg", "all", "samples", "import", "last", "lo", "hi", "diff"}
_SKIP_KEYS = {
    "chunk_wall_s",
    "process_wall_s",
    "first_chunk_s",
    "trajectory_wall_s",
    "first_call_s",
    "cell_wall_s",
}
# fields that name a case within a list of results
_CASE_KEYS = (
    "kind",
    "backend",
    "solver",
    "scene",
    "controller",
    "n_gpus",
    "per_gpu_batch",
    "batch",
    "trials",
    "processes",
    "k",
    "steps",
    "method",
    "scenario",
    "name",
)


def _is_headline(key: str) -> bool:
    k = key.lower()
    words = set(k.split("_"))
    if k in _SKIP_KEYS or words & _SKIP_WORDS:
        return False
    return bool(words & _HEADLINE_WORDS) or k.endswith(_HEADLINE_ENDS)


def _fmt(v: object) -> str:
    if isinstance(v, bool):
        return "yes" if v else "**no**"
    if isinstance(v, int):
        return f"{v:,}"
    if isinstance(v, float):
        if math.isnan(v) or math.isinf(v):
            return str(v)
        a = abs(v)
        if a >= 1e5:
            return f"{v:,.0f}"
        if a >= 100:
            return f"{v:.1f}"
        return f"{v:.4g}"
    return str(v)


def _case(d: dict) -> str:
    parts = [
        f"{k}={_fmt(d[k])}"
        for k in _CASE_KEYS
        if k in d and isinstance(d[k], str | int | float) and not isinstance(d[k], bool)
    ]
    return ", ".join(parts)


def figures(data: object, path: str = "", case: str = "") -> list[tuple[str, str, object]]:
    """``(case, figure, value)`` of the headline figures of one results file."""
    out: list[tuple[str, str, object]] = []
    if isinstance(data, dict):
        for k, v in data.items():
            if k in ("machine", "command", "work", "grid", "max_abs_diff"):
                continue
            p = f"{path}.{k}" if path else str(k)
            if isinstance(v, dict | list):
                out += figures(v, p, case)
            elif isinstance(v, bool | int | float) and _is_headline(str(k)):
                out.append((case, p, v))
    elif isinstance(data, list) and data and all(isinstance(x, dict) for x in data):
        for i, x in enumerate(data):
            c = _case(x) or f"[{i}]"
            out += figures(x, path, f"{case}; {c}" if case else c)
    return out


def _machine_line(name: str, d: dict) -> str:
    m = d.get("machine", {}) if isinstance(d, dict) else {}
    if not isinstance(m, dict):
        return f"- `{name}.json`: {m}"
    devices = m.get("devices")
    dev = (
        m.get("device_kind")
        or m.get("device")
        or (devices[0] if isinstance(devices, list) and devices else devices or "?")
    )
    cpus = m.get("cpu_count") or m.get("cpus")
    load = m.get("loadavg_start") or m.get("load_avg_1min_at_start")
    if isinstance(load, list):
        load = load[0]
    bits = [f"`{name}.json`: {dev}"]
    if m.get("n_devices"):
        bits.append(f"{m['n_devices']} devices")
    if cpus:
        bits.append(f"{cpus} CPUs")
    if isinstance(load, int | float):
        bits.append(f"load {load:.1f} at start")
    if m.get("jax"):
        bits.append(f"jax {m['jax']}")
    if isinstance(d, dict) and d.get("command"):
        bits.append(f"command `{d['command']}`")
    return "- " + ", ".join(bits)


def build_table(results: Path = RESULTS) -> str:
    files = sorted(p for p in results.glob("*.json"))
    lines = [
        "# Benchmark results",
        "",
        "Built by `benchmarks/run_all.py` from every `benchmarks/results/*.json`; each "
        "benchmark's JSON holds the full figures, its script's docstring says what is "
        "measured. Timings depend on the machine and its load (below): compare figures "
        "of one file, measured in one run.",
        "",
        "## Machines",
        "",
    ]
    rows = []
    for p in files:
        try:
            d = json.loads(p.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            lines.append(f"- `{p.name}`: unreadable ({exc})")
            continue
        lines.append(_machine_line(p.stem, d))
        for case, fig, v in figures(d):
            rows.append((p.stem, case, fig, v))
    lines += ["", "## Figures", "", "| benchmark | case | figure | value |", "|---|---|---|---|"]
    for bench, case, fig, v in rows:
        text = _fmt(v)
        if fig.endswith("bytes") and isinstance(v, int | float) and not isinstance(v, bool):
            text = f"{v / 2**20:,.0f} MiB"
        lines.append(f"| {bench} | {case} | {fig} | {text} |")
    return "\n".join(lines) + "\n"


# --- main -----------------------------------------------------------------------------------


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small sizes (smoke run)")
    ap.add_argument("--gpu", action="store_true", help="also the GPU benchmarks")
    ap.add_argument("--gpu-only", action="store_true", help="only the GPU benchmarks")
    ap.add_argument("--only", default="", help="comma list of benchmark names to run")
    ap.add_argument("--skip", default="", help="comma list of benchmark names to skip")
    ap.add_argument(
        "--timeout",
        type=float,
        default=4 * 3600.0,
        help="seconds per benchmark (default: %(default)s)",
    )
    ap.add_argument("--table-only", action="store_true", help="only rebuild README.md")
    ap.add_argument("--dry-run", action="store_true", help="print the commands only")
    ap.add_argument(
        "--results",
        type=Path,
        default=RESULTS,
        help="directory the benchmarks write into and whose *.json make the table "
        "(default: %(default)s)",
    )
    args = ap.parse_args(argv)

    failed: list[str] = []
    if not args.table_only:
        gpu = args.gpu or args.gpu_only
        n_gpus = count_gpus() if gpu and not args.dry_run else (2 if gpu else 0)
        if gpu and n_gpus == 0 and not args.dry_run:
            print("run_all: --gpu given but JAX sees no GPU", file=sys.stderr)
            return 2
        jobs = suite(args.quick, gpu, not args.gpu_only, n_gpus, args.results.resolve())
        only = set(args.only.split(",")) - {""}
        skip = set(args.skip.split(",")) - {""}
        known = {n for n, _ in jobs}
        bad = (only | skip) - known
        if bad:
            print(
                f"run_all: unknown benchmark(s) {sorted(bad)}; known: {sorted(known)}",
                file=sys.stderr,
            )
            return 2
        jobs = [(n, a) for n, a in jobs if (not only or n in only) and n not in skip]
        args.results.mkdir(parents=True, exist_ok=True)
        log = args.results / "run_all.log"
        with open(log, "a") as logf:
            for name, argv_ in jobs:
                cmd = [sys.executable, str(HERE / argv_[0]), *argv_[1:]]
                print(f"run_all: {name}: {' '.join(cmd[1:])}", flush=True)
                if args.dry_run:
                    continue
                env = dict(os.environ)
                if name.endswith("_gpu") or name == "multigpu":
                    env.pop("JAX_PLATFORMS", None)
                else:
                    env.setdefault("JAX_PLATFORMS", "cpu")
                t = time.perf_counter()
                try:
                    proc = subprocess.run(
                        cmd,
                        capture_output=True,
                        text=True,
                        env=env,
                        timeout=args.timeout,
                        cwd=HERE.parent,
                    )
                    code, out = proc.returncode, proc.stdout + proc.stderr
                except subprocess.TimeoutExpired as exc:
                    code = -1
                    out = f"timed out after {args.timeout} s\n" + str(exc.stdout or "")
                wall = time.perf_counter() - t
                logf.write(
                    f"\n===== {name} ({time.strftime('%Y-%m-%d %H:%M:%S')}, "
                    f"{wall:.0f} s, exit {code}): {' '.join(cmd[1:])}\n{out}"
                )
                logf.flush()
                status = "ok" if code == 0 else f"FAILED (exit {code})"
                print(f"run_all: {name}: {status} in {wall:.0f} s", flush=True)
                if code != 0:
                    failed.append(name)
                    print("\n".join(out.splitlines()[-15:]), file=sys.stderr)
    if args.dry_run:
        return 0
    table = build_table(args.results)
    (args.results / "README.md").write_text(table)
    print(
        f"run_all: wrote {args.results / 'README.md'}"
        + (f"; failed: {', '.join(failed)}" if failed else "")
    )
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
