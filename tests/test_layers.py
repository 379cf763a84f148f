"""The layers import one way and no module imports itself back, read from the source with ``ast``.

``models`` (the vehicle) imports no other layer; ``scenarios`` (what a run drives through)
imports only ``models``; ``mpc`` (controllers, simulation, export, SUMO, sweeps, CLI) never
imports ``benchmarks``. Every import counts, those inside functions included.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
LAYERS = ("models", "scenarios", "mpc", "benchmarks")
"""Top-level folders, installed as ``speedmpc.<folder>``."""
FORBIDDEN = {
    "models": {"scenarios", "mpc", "benchmarks"},
    "scenarios": {"mpc", "benchmarks"},
    "mpc": {"benchmarks"},
    "benchmarks": set(),
}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return "speedmpc." + ".".join(parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for layer in LAYERS for p in sorted((ROOT / layer).rglob("*.py"))}


MODULES = _modules()


def _imports(name: str, path: Path) -> set[str]:
    """The project modules ``name`` imports (deepest module each import names)."""
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.rsplit(".", node.level - 1)[0] if node.level > 1 else package
                base = f"{anchor}.{base}" if base else anchor
            targets = [f"{base}.{alias.name}" if f"{base}.{alias.name}" in MODULES else base for alias in node.names]
        else:
            continue
        for target in targets:
            while target and target not in MODULES:
                target = target.rpartition(".")[0]
            if target and target != name:
                found.add(target)
    return found


GRAPH = {name: _imports(name, path) for name, path in MODULES.items()}


def _layer(module: str) -> str:
    return module.split(".")[1]


def test_the_layers_are_found():
    assert {_layer(m) for m in MODULES} == set(LAYERS)
    assert "speedmpc.mpc.simulation.closed_loop" in GRAPH
    assert "speedmpc.models.dynamics" in GRAPH["speedmpc.mpc.simulation.closed_loop"]


@pytest.mark.parametrize("layer", LAYERS)
def test_layers_import_one_way(layer):
    wrong = sorted(
        f"{module} imports {target}"
        for module, targets in GRAPH.items()
        if _layer(module) == layer
        for target in targets
        if _layer(target) in FORBIDDEN[layer]
    )
    assert not wrong, "\n".join(wrong)


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on_stack, result, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                result.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return result


def test_imports_inside_functions_and_relative_imports_are_read(tmp_path):
    source = tmp_path / "probe.py"
    source.write_text(
        "import numpy\n"
        "from .progress import ProgressBar\n"
        "from .. import errors\n"
        "def later():\n"
        "    from speedmpc.mpc.cli import run, sweep\n"
        "    import speedmpc.models.dynamics\n"
        "    from speedmpc.benchmarks.harness import run_all\n",
        encoding="utf-8",
    )
    assert _imports("speedmpc.mpc.cli.probe", source) == {
        "speedmpc.mpc.cli.progress",
        "speedmpc.mpc.errors",
        "speedmpc.mpc.cli.run",
        "speedmpc.mpc.cli.sweep",
        "speedmpc.models.dynamics",
        "speedmpc.benchmarks.harness",
    }


def test_cycle_finder_finds_a_cycle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_no_import_cycle():
    assert not _cycles(GRAPH)


def test_mpc_root_holds_at_most_three_modules():
    modules = sorted(p.name for p in (ROOT / "mpc").glob("*.py") if p.name != "__init__.py")
    assert len(modules) <= 3, modules
