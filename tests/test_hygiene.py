"""The tests' own rules, read from their code (AST): every subprocess a test or an example starts has a timeout, so
a hang fails instead of blocking CI."""

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
BLOCKING = {"run", "check_output", "check_call", "call"}


def test_every_subprocess_call_has_a_timeout():
    missing = []
    for folder in ("tests", "examples"):
        for path in sorted((REPO / folder).rglob("*.py")):
            for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
                if (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
                        and node.func.attr in BLOCKING and ast.unparse(node.func.value) == "subprocess"
                        and not any(k.arg == "timeout" for k in node.keywords)):
                    missing.append(f"{path.relative_to(REPO)}:{node.lineno}")
    assert not missing, f"subprocess calls without a timeout: {missing}"
