"""The house rules, read off the source: the core imports no lab, ROS or command-line module, and
no module imports itself back through others (no import cycles, lazy imports included)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import cbfkit_mj

PACKAGE = Path(cbfkit_mj.__file__).resolve().parent
CORE = (
    "cbfkit_mj.types",
    "cbfkit_mj._validate",
    "cbfkit_mj.systems",
    "cbfkit_mj.integration",
    "cbfkit_mj.sensors",
    "cbfkit_mj.estimators",
    "cbfkit_mj.perturbations",
    "cbfkit_mj.simulator",
    "cbfkit_mj.simulator_setup",
    "cbfkit_mj.simulation",
    "cbfkit_mj.qp",
    "cbfkit_mj.certificates",
    "cbfkit_mj.controllers",
    "cbfkit_mj.stl",
    "cbfkit_mj.codegen",
    "cbfkit_mj.planners",
)
SHELL = ("cbfkit_mj.hsr", "cbfkit_mj.ros", "cbfkit_mj.cli", "cbfkit_mj.gym")
MAX_LINES = 500


def _modules() -> dict[str, Path]:
    out = {}
    for p in PACKAGE.rglob("*.py"):
        parts = p.relative_to(PACKAGE.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = p
    return out


MODULES = _modules()


def _imports(name: str, path: Path) -> set[str]:
    """Every ``cbfkit_mj`` module ``name`` imports, at module level or inside functions."""
    tree = ast.parse(path.read_text())
    is_pkg = path.name == "__init__.py"
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            mod = node.module or ""
            if node.level:
                base = name.split(".") if is_pkg else name.split(".")[:-1]
                base = base[: len(base) - (node.level - 1)]
                mod = ".".join([*base, mod] if mod else base)
            found.add(mod)
            found.update(f"{mod}.{a.name}" for a in node.names)
    deps = set()
    for d in found:
        while d and d not in MODULES:
            d = d.rpartition(".")[0]
        if d and d != name and d != "cbfkit_mj":
            deps.add(d)
    return deps


def _edges(name: str, path: Path) -> set[str]:
    """:func:`_imports` plus the modules ``name`` names in a string that is exactly a module's
    name (``importlib.import_module("cbfkit_mj.hsr.cli")``: the CLI's subcommand registry)."""
    deps = _imports(name, path)
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Constant) and isinstance(node.value, str):
            if node.value in MODULES and node.value not in (name, "cbfkit_mj"):
                deps.add(node.value)
    return deps


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            v, children = work[-1]
            for w in children:
                if w not in graph:
                    continue
                if w not in index:
                    index[w] = low[w] = len(index)
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                    break
                if w in on_stack:
                    low[v] = min(low[v], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    comp = []
                    while True:
                        w = stack.pop()
                        on_stack.discard(w)
                        comp.append(w)
                        if w == v:
                            break
                    if len(comp) > 1:
                        out.append(sorted(comp))
    return out


def _in(name: str, prefixes: tuple[str, ...]) -> bool:
    return any(name == p or name.startswith(p + ".") for p in prefixes)


@pytest.mark.parametrize("name", sorted(n for n in MODULES if _in(n, CORE)))
def test_core_imports_no_lab_ros_or_cli(name):
    bad = sorted(d for d in _imports(name, MODULES[name]) if _in(d, SHELL))
    assert not bad, f"{name} (core) imports {bad}"


def test_every_module_has_a_layer():
    """A new package is placed in a layer (core or shell) before it lands."""
    loose = sorted(
        n
        for n in MODULES
        if n not in ("cbfkit_mj", "cbfkit_mj._paths") and not _in(n, CORE + SHELL)
    )
    assert not loose, f"modules in no layer: {loose}"


def test_the_rules_see_real_imports():
    """The reader is not vacuous: it finds known edges, lazy ones included."""
    assert "cbfkit_mj.qp" in _imports(
        "cbfkit_mj.controllers.cbf_clf_qp", MODULES["cbfkit_mj.controllers.cbf_clf_qp"]
    )
    assert "cbfkit_mj.hsr.closed_loop" in _imports(
        "cbfkit_mj.hsr.montecarlo", MODULES["cbfkit_mj.hsr.montecarlo"]
    )
    assert len([n for n in MODULES if _in(n, CORE)]) > 40


def test_no_import_cycles():
    """No module imports itself back through others: module-level and lazy (in-function)
    imports, relative ones resolved, and the modules named by ``importlib`` strings (the CLI's
    subcommand registry) all count."""
    graph = {n: _edges(n, p) for n, p in MODULES.items()}
    assert _cycles(graph) == []


def test_the_cycle_finder_finds_cycles():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []
    assert "cbfkit_mj.hsr.cli" in _edges("cbfkit_mj.cli", MODULES["cbfkit_mj.cli"])


@pytest.mark.parametrize("name", sorted(MODULES))
def test_no_module_over_500_lines(name):
    n = len(MODULES[name].read_text().splitlines())
    assert n <= MAX_LINES, f"{name}: {n} lines (split it along a real seam)"
