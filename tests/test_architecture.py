"""The shape of the gmrgp package, read from its source: short functions, no import circle, no import of a sibling
module inside a function, no private name imported from another module."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import gmrgp

ROOT = Path(gmrgp.__file__).resolve().parent
MAX_LINES = 80  # a library function longer than this is split


def _modules() -> dict[str, tuple[Path, ast.Module]]:
    out = {}
    for path in sorted(ROOT.rglob("*.py")):
        parts = list(path.relative_to(ROOT.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = (path, ast.parse(path.read_text(encoding="utf-8")))
    return out


MODULES = _modules()


def _imported(name: str, node: ast.ImportFrom | ast.Import) -> list[tuple[str, str]]:
    """(module, imported name) pairs of an import in module ``name``, resolved to gmrgp modules where they are."""
    if isinstance(node, ast.Import):
        return [(a.name, "") for a in node.names]
    package = name if MODULES[name][0].name == "__init__.py" else name.rpartition(".")[0]
    base = package.split(".")
    if node.level > 1:
        base = base[: len(base) - node.level + 1]
    source = ".".join(base + ([node.module] if node.module else [])) if node.level else node.module or ""
    return [(f"{source}.{a.name}" if f"{source}.{a.name}" in MODULES else source, a.name) for a in node.names]


def _edges() -> dict[str, set[str]]:
    graph = {m: set() for m in MODULES}
    for name, (_, tree) in MODULES.items():
        for node in ast.walk(tree):
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                graph[name] |= {target for target, _ in _imported(name, node) if target in MODULES}
    return graph


def test_the_walk_reads_every_module():
    assert {"gmrgp", "gmrgp._engine.em", "gmrgp.models.gmm", "gmrgp.frames.tp", "gmrgp.pose.gmm"} <= set(MODULES)
    assert "gmrgp._engine.em" in _edges()["gmrgp.models.gmm"]


def test_no_library_function_is_longer_than_80_lines():
    long = [f"{path.relative_to(ROOT.parent)}:{node.lineno} {node.name} ({node.end_lineno - node.lineno + 1})"
            for path, tree in MODULES.values() for node in ast.walk(tree)
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef))
            and node.end_lineno - node.lineno + 1 > MAX_LINES]
    assert not long, long


def test_no_import_circle():
    graph, index, low, stack, on, circles = _edges(), {}, {}, [], set(), []

    def visit(v):  # Tarjan's strongly connected components
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = set()
            while True:
                w = stack.pop()
                on.discard(w)
                component.add(w)
                if w == v:
                    break
            if len(component) > 1:
                circles.append(sorted(component))

    for v in graph:
        if v not in index:
            visit(v)
    assert not circles, circles


@pytest.mark.parametrize("name", sorted(MODULES))
def test_no_sibling_import_inside_a_function_nor_a_private_name_from_another_module(name):
    path, tree = MODULES[name]
    for func in ast.walk(tree):
        if isinstance(func, (ast.FunctionDef, ast.AsyncFunctionDef)):
            for node in ast.walk(func):
                if isinstance(node, (ast.Import, ast.ImportFrom)):
                    inside = [t for t, _ in _imported(name, node) if t.split(".")[0] == "gmrgp"]
                    assert not inside, f"{path.name}:{node.lineno} imports {inside} inside {func.name}"
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            for target, imported in _imported(name, node):
                private = imported.startswith("_") and not imported.startswith("__")
                a_module = target.endswith(f".{imported}")  # a private module (_checks, _engine.em) is fine
                assert not (private and target.split(".")[0] == "gmrgp" and not a_module), \
                    f"{path.name}:{node.lineno} imports the private {imported} of {target}"
