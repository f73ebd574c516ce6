"""The house, read from the code (AST): which package and folder may import which (DEVELOPERS.md, "Layers"), and
the shape of the library's modules.

- ``gmrgp`` imports neither ``control`` nor ``robots``; ``control`` imports neither ``robots`` nor ``gmrgp``; ``robots``
  imports neither ``gmrgp`` nor ``control``, and the robot platform (``robots/*.py``) never imports the task
  (``robots.peg``); an example never imports another example (only the ``examples/_*.py`` helpers).
- No import circles between the project's modules, counting every import (at module level or in a function).
- No import of a project module inside a function (lazy imports are for optional third-party packages).
- No private reaches: no module uses another module's underscore name (``from m import _x``, ``m._x``, or a
  ``._x`` attribute that the module itself does not define).
- No library function is longer than 80 lines.
"""

import ast
from dataclasses import dataclass
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("gmrgp", "control", "robots")
#: underscore names that are public API by convention (namedtuple's)
PUBLIC_UNDERSCORE = {"_replace", "_asdict", "_fields", "_make", "_field_defaults"}


@dataclass(frozen=True)
class Import:
    source: str   # the importing module
    target: str   # the imported project module (or package)
    names: tuple  # the names taken from it (``from target import a, b``)
    line: int
    in_function: bool


def module_files() -> dict[str, Path]:
    """Every module of the three packages and of examples/, by dotted name (examples as ``examples.NAME``)."""
    files = {}
    for root in (*PACKAGES, "examples"):
        for path in sorted((REPO / root).rglob("*.py")):
            parts = path.relative_to(REPO).with_suffix("").parts
            name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            files[name] = path
    return files


FILES = module_files()


def is_package(name: str) -> bool:
    return FILES.get(name, Path()).name == "__init__.py"


def resolve(module: str, level: int, source: str) -> str:
    """The absolute name of ``from {'.' * level}{module} import ...`` in ``source``."""
    if source.startswith("examples."):
        return f"examples.{module}" if f"examples.{module}" in FILES else module
    if level == 0:
        return module
    base = source.split(".") if is_package(source) else source.split(".")[:-1]
    base = base[: len(base) - (level - 1)]
    return ".".join(base + ([module] if module else []))


def project_module(name: str) -> str | None:
    """The longest prefix of ``name`` that is a module of this project, or None for a third-party import."""
    parts = name.split(".")
    for k in range(len(parts), 0, -1):
        if ".".join(parts[:k]) in FILES:
            return ".".join(parts[:k])
    return None


TREES = {name: ast.parse(path.read_text(encoding="utf-8")) for name, path in FILES.items()}


def imports_of(source: str) -> list[Import]:
    tree = TREES[source]
    found = []

    def visit(node, in_function):  # imports are statements: walk the statement lists only
        children = [c for f in ("body", "orelse", "finalbody", "handlers", "cases") for c in getattr(node, f, ())]
        for child in children:
            inside = in_function or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
            if isinstance(child, ast.Import):
                for alias in child.names:
                    target = project_module(resolve(alias.name, 0, source) if source.startswith("examples.")
                                            else alias.name)
                    if target:
                        found.append(Import(source, target, (), child.lineno, in_function))
            elif isinstance(child, ast.ImportFrom):
                base = resolve(child.module or "", child.level, source)
                for alias in child.names:
                    sub = f"{base}.{alias.name}"
                    if sub in FILES:  # ``from package import module``
                        found.append(Import(source, sub, (), child.lineno, in_function))
                    elif project_module(base):
                        found.append(Import(source, project_module(base), (alias.name,), child.lineno,
                                            in_function))
            visit(child, inside)

    visit(tree, False)
    return found


ALL_IMPORTS = [imp for name in FILES for imp in imports_of(name)]


def top(name: str) -> str:
    return name.split(".")[0]


def where(imp: Import) -> str:
    return f"{FILES[imp.source].relative_to(REPO)}:{imp.line} imports {imp.target}"


FORBIDDEN = {  # importing layer -> what it must not import
    "gmrgp": ("control", "robots", "examples"),
    "control": ("robots", "gmrgp", "examples"),
    "robots": ("gmrgp", "control", "examples"),
}


@pytest.mark.parametrize("layer", sorted(FORBIDDEN))
def test_a_layer_imports_only_the_layers_below_it(layer):
    bad = [where(i) for i in ALL_IMPORTS if top(i.source) == layer and top(i.target) in FORBIDDEN[layer]]
    assert not bad, bad


def test_the_robot_platform_never_imports_the_task():
    bad = [where(i) for i in ALL_IMPORTS if top(i.source) == "robots" and not i.source.startswith("robots.peg")
           and i.target.startswith("robots.peg")]
    assert not bad, bad


def test_an_example_never_imports_another_example():
    bad = [where(i) for i in ALL_IMPORTS if i.source.startswith("examples.") and i.target.startswith("examples.")
           and not i.target.split(".")[1].startswith("_")]
    assert not bad, bad


def circles() -> list[list[str]]:
    """The strongly connected components (more than one module) of the import graph, Tarjan's algorithm."""
    graph = {name: sorted({i.target for i in ALL_IMPORTS if i.source == name and i.target != name}) for name in FILES}
    index, low, stack, on_stack, out, counter = {}, {}, [], set(), [], [0]

    def connect(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in graph[v]:
            if w not in index:
                connect(w)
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
                out.append(sorted(component))

    for v in graph:
        if v not in index:
            connect(v)
    return out


def function_imports() -> list[str]:
    return [where(i) for i in ALL_IMPORTS if i.in_function and not i.source.startswith("examples.")]


def private_reaches() -> list[str]:
    """Underscore names a module takes from another module: imported by name, or an attribute of an object other
    than ``self`` / ``cls`` that the module does not define itself (a private method of another module's class).
    A class's own hooks (``self._x``, defined by a subclass or a base) are its interface and not counted."""
    found = []
    for imp in ALL_IMPORTS:
        for name in imp.names:
            if name.startswith("_") and not name.startswith("__"):
                found.append(f"{where(imp)}.{name}")
    for source, tree in TREES.items():
        own, uses = set(), []
        for node in ast.walk(tree):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                own.add(node.name)
            elif isinstance(node, ast.Name):
                own.add(node.id)
            elif isinstance(node, ast.keyword) and node.arg:
                own.add(node.arg)  # dataclasses.replace(x, _field=...)
            elif isinstance(node, ast.Attribute):
                if isinstance(node.ctx, ast.Store):
                    own.add(node.attr)
                elif (node.attr.startswith("_") and not node.attr.startswith("__")
                      and not (isinstance(node.value, ast.Name) and node.value.id in ("self", "cls"))):
                    uses.append(node)
        found += [f"{FILES[source].relative_to(REPO)}:{n.lineno} uses .{n.attr}" for n in uses
                  if n.attr not in own and n.attr not in PUBLIC_UNDERSCORE]
    return sorted(set(found))


def test_no_import_circles():
    assert not circles(), circles()


def test_no_project_import_inside_a_function():
    """A project module imported inside a function hides a circle or a layer break from the reader; third-party
    optional packages (meshcat, mujoco, matplotlib) may be imported lazily."""
    assert not function_imports(), function_imports()


def test_no_private_reaches_across_modules():
    assert not private_reaches(), private_reaches()


MAX_LINES = 80  # a library function longer than this is split


def test_no_library_function_is_longer_than_80_lines():
    long = [f"{FILES[name].relative_to(REPO)}:{node.lineno} {node.name} ({node.end_lineno - node.lineno + 1} lines)"
            for name, tree in TREES.items() if top(name) in PACKAGES for node in ast.walk(tree)
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef))
            and node.end_lineno - node.lineno + 1 > MAX_LINES]
    assert not long, long


def test_the_walk_reads_every_module():
    """The rules above hold over a walk that sees the modules and their imports (else they would pass vacuously)."""
    assert {"gmrgp._engine.em", "gmrgp.models.gmm", "robots.simulation", "robots.peg.runs", "control.lqr"} <= set(FILES)
    targets = {imp.target for imp in ALL_IMPORTS if imp.source == "gmrgp.models.gmm"}
    assert "gmrgp._engine.em" in targets
    assert any(imp.source == "robots.peg.runs" and imp.target.startswith("robots.") for imp in ALL_IMPORTS)


def test_the_install_carries_every_subpackage():
    """pyproject's package list finds every folder of the three packages: a non-editable install (CI's, a user's
    ``pip install .``) would otherwise lack a wing, and only the example subprocesses would notice."""
    import tomllib
    from setuptools import find_packages

    config = tomllib.loads((REPO / "pyproject.toml").read_text(encoding="utf-8"))["tool"]["setuptools"]
    found = set(find_packages(str(REPO), **config["packages"]["find"]))
    on_disk = {".".join(p.parent.relative_to(REPO).parts)
               for root in PACKAGES for p in (REPO / root).rglob("__init__.py")}
    assert on_disk and on_disk <= found, sorted(on_disk - found)
