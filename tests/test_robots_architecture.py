"""The robots package's shape, measured on its source (ast): no function over 80 lines, no import of a sibling module
inside a function, no import circle, no use of another module's private (underscore) names."""

import ast
from functools import cache
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1] / "robots"
MAX_LINES = 80


def _modules() -> dict[str, Path]:
    out = {}
    for path in sorted(ROOT.rglob("*.py")):
        parts = list(path.relative_to(ROOT.parent).with_suffix("").parts)
        out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return out


MODULES = _modules()


def _target(module: str, path: Path, node: ast.ImportFrom) -> str:
    if node.level == 0:
        return node.module or ""
    base = module.split(".") if path.name == "__init__.py" else module.split(".")[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


@cache
def _tree(path: Path) -> ast.Module:
    return ast.parse(path.read_text(encoding="utf-8"))


@cache
def _imports(module: str, path: Path) -> tuple:
    """(imported module, name or None, inside a function) of every import of ``module``."""
    return tuple(_walk_imports(module, path))


def _walk_imports(module: str, path: Path):
    tree = _tree(path)
    inside = {id(n) for f in ast.walk(tree) if isinstance(f, (ast.FunctionDef, ast.AsyncFunctionDef))
              for n in ast.walk(f) if n is not f}
    checking = {id(n) for i in ast.walk(tree) if isinstance(i, ast.If) and "TYPE_CHECKING" in ast.unparse(i.test)
                for n in ast.walk(i)}
    for node in ast.walk(tree):
        if id(node) in checking:
            continue
        if isinstance(node, ast.ImportFrom):
            target = _target(module, path, node)
            for alias in node.names:
                full = f"{target}.{alias.name}"
                yield (full if full in MODULES else target), alias.name, id(node) in inside
        elif isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name, None, id(node) in inside


def test_no_library_function_is_longer_than_80_lines():
    long = [f"{m}.{n.name}: {n.end_lineno - n.lineno + 1}" for m, p in MODULES.items()
            for n in ast.walk(_tree(p))
            if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef)) and n.end_lineno - n.lineno + 1 > MAX_LINES]
    assert not long


def test_no_sibling_is_imported_inside_a_function():
    lazy = [f"{m} -> {t}" for m, p in MODULES.items() for t, _, inside in _imports(m, p)
            if inside and t in MODULES and t != m]
    assert not lazy


def test_no_private_name_of_another_module_is_used():
    reaches = [f"{m} -> {t}.{name}" for m, p in MODULES.items() for t, name, _ in _imports(m, p)
               if name and name.startswith("_") and not name.startswith("__") and t.split(".")[0] == "robots"
               and f"{t}.{name}" not in MODULES and t != m]
    assert not reaches


@pytest.mark.parametrize("with_functions", [False, True])
def test_no_import_circle(with_functions):
    edges = {m: {t for t, _, inside in _imports(m, p) if t in MODULES and t != m and (with_functions or not inside)}
             for m, p in MODULES.items()}

    def reaches(start):
        seen, todo = set(), list(edges[start])
        while todo:
            t = todo.pop()
            if t not in seen:
                seen.add(t)
                todo.extend(edges.get(t, ()))
        return seen

    circles = sorted(m for m in MODULES if m in reaches(m))
    assert not circles
