"""The examples are command lines, not libraries: no file in examples/ imports another example script (anywhere in
it, a function-level import included); the ``_``-prefixed helpers are the only shared modules."""

import ast
from pathlib import Path

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def _imported_modules(path: Path) -> list[str]:
    out = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            out += [a.name.split(".")[0] for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.append(node.module.split(".")[0])
    return out


def test_no_example_imports_another_example_script():
    scripts = {p.stem for p in EXAMPLES.glob("*.py") if not p.stem.startswith("_")}
    assert {"peg_in_hole", "situations", "online"} <= scripts  # the check sees the scripts
    found = {p.name: sorted(set(_imported_modules(p)) & scripts) for p in EXAMPLES.glob("*.py")}
    assert {name: mods for name, mods in found.items() if mods} == {}
