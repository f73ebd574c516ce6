"""The front door: README and docs/index.md list every example script and every docs page, mkdocs.yml's nav holds
every page, README's commands are the ones CI runs, and the package docstrings name every public module."""

import importlib
import pkgutil
import re
import sys
import warnings
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
README = (REPO / "README.md").read_text(encoding="utf-8")


def section(text: str, heading: str) -> str:
    """The lines of ``text`` under the Markdown heading ``heading``, to the next heading of the same or a higher
    level (lines in code fences are not headings)."""
    lines, level, out, fenced = text.splitlines(), None, [], False
    for line in lines:
        if line.startswith("```"):
            fenced = not fenced
        heading_level = len(line) - len(line.lstrip("#")) if not fenced and line.startswith("#") else 0
        if level is None:
            if heading_level and line.lstrip("#").strip() == heading:
                level = heading_level
            continue
        if heading_level and heading_level <= level:
            break
        out.append(line)
    assert level is not None, f"no heading {heading!r}"
    return "\n".join(out)


def example_scripts() -> list[str]:
    return sorted(p.name for p in (REPO / "examples").glob("*.py") if not p.name.startswith("_"))


def docs_pages() -> list[str]:
    """Every Markdown page under docs/, relative to docs/ (``api/gmrgp.md``), index.md included."""
    return sorted(p.relative_to(REPO / "docs").as_posix() for p in (REPO / "docs").rglob("*.md"))


def nav_pages() -> list[str]:
    """The pages of mkdocs.yml's ``nav`` (every ``title: page.md`` line after ``nav:``)."""
    text = (REPO / "mkdocs.yml").read_text(encoding="utf-8")
    nav = text[re.search(r"^nav:\s*$", text, flags=re.M).end():]
    return re.findall(r":\s*\"?([\w./-]+\.md)\"?\s*$", nav, flags=re.M)


def command_table() -> str:
    """README's table of command lines (the rows of the quick start that start with a command)."""
    rows = [line for line in section(README, "Quick start").splitlines() if line.startswith("| `python examples/")]
    assert rows, "README's quick start has no table of command lines"
    return "\n".join(rows)


def test_every_example_script_has_a_row_in_readmes_command_table():
    table = command_table()
    first_cells = " ".join(row.split("|")[1] for row in table.splitlines())
    named = set(re.findall(r"\b(\w+\.py)\b", first_cells))
    missing = [name for name in example_scripts() if name not in named]
    assert not missing, f"examples without a row in README's command table: {missing}"
    stale = sorted(named - set(example_scripts()))
    assert not stale, f"README's command table names scripts that do not exist: {stale}"


@pytest.mark.parametrize("where", ["mkdocs.yml nav", "docs/index.md", "README.md"])
def test_every_docs_page_is_listed(where):
    pages = [p for p in docs_pages() if p != "index.md"]
    if where == "mkdocs.yml nav":
        listed = set(nav_pages())
        pages.append("index.md")
    elif where == "docs/index.md":
        listed = set(re.findall(r"\]\(([\w./-]+\.md)(?:#[\w-]+)?\)", (REPO / "docs" / "index.md").read_text()))
    else:
        listed = set(re.findall(r"\]\(docs/([\w./-]+\.md)(?:#[\w-]+)?\)", README))
    missing = [p for p in pages if p not in listed]
    assert not missing, f"pages missing from {where}: {missing}"
    stale = sorted(set(listed) - set(docs_pages()))
    assert not stale, f"{where} links pages that do not exist: {stale}"


def test_readme_links_to_files_that_exist():
    targets = re.findall(r"\]\(((?!https?:)[^)#\s]+)(?:#[^)]*)?\)", README)
    missing = sorted({t for t in targets if not (REPO / t).exists()})
    assert not missing, f"README links files that do not exist: {missing}"


def test_readme_states_no_test_counts():
    """A count of tests goes stale with the next test; README says how to run them, not how many there are."""
    for name in ("README.md", "DEVELOPERS.md", "docs/index.md"):
        text = (REPO / name).read_text(encoding="utf-8")
        counts = re.findall(r"\b\d[\d,]* (?:tests|passed)\b", text)
        assert not counts, f"{name} states test counts: {counts}"


def test_readmes_commands_start_fresh_and_ci_runs_the_test_command_verbatim():
    blocks = re.findall(r"```bash\n(.*?)\n```", section(README, "Quick start"), flags=re.S)
    commands = [line for block in blocks for line in block.splitlines() if not line.startswith("#")]
    assert len(commands) == 2, commands
    example, tests = commands
    # the second environment does not inherit the first one's packages: the same folder, cleared
    assert "python3 -m venv --clear .venv" in tests and ".venv" in example
    ci = (REPO / ".ci" / "run").read_text(encoding="utf-8")
    readme_test = re.search(r"^README_TEST='(.*)'$", ci, flags=re.M).group(1)
    assert readme_test == tests


@pytest.mark.parametrize("package", ["gmrgp", "control", "robots", "robots.peg"])
def test_the_package_docstring_names_every_public_module(package):
    """The docstring is the map of the package: every public module and subpackage is named in it."""
    pkg = importlib.import_module(package)
    doc = pkg.__doc__ or ""
    modules = [m.name for m in pkgutil.iter_modules(pkg.__path__) if not m.name.startswith("_")]
    unnamed = [m for m in modules if f"{package}.{m}" not in doc and not re.search(rf":mod:`\.{m}`", doc)]
    assert not unnamed, f"{package}'s docstring does not name {unnamed}"


def dotted_names() -> dict[str, list[str]]:
    """Every ``package.name[.name...]`` of gmrgp, control or robots that README and the docs pages name in
    backticks, with the files that name it (DEVELOPERS.md names deprecated aliases on purpose)."""
    found: dict[str, list[str]] = {}
    files = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
    for path in files:
        for code in re.findall(r"`([^`\n]+)`", path.read_text(encoding="utf-8")):
            for name in re.findall(r"(?<![\w.])((?:gmrgp|control|robots)(?:\.[A-Za-z_]\w*)+)", code):
                found.setdefault(name, []).append(path.name)
    return found


def resolve_name(name: str):
    """The object a dotted name names: the longest importable module, then attributes."""
    parts = name.split(".")
    deprecated = {old for finder in sys.meta_path for old in getattr(finder, "aliases", {})}  # old module paths
    if any(".".join(parts[:k]) in deprecated for k in range(1, len(parts) + 1)):
        raise DeprecationWarning(f"{name} goes through a deprecated module path")
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)
        for k in range(len(parts), 0, -1):
            try:
                obj = importlib.import_module(".".join(parts[:k]))
            except ModuleNotFoundError:
                continue
            for attr in parts[k:]:
                obj = getattr(obj, attr)
            return obj
    raise ModuleNotFoundError(name)


def test_every_name_the_docs_give_exists_under_that_name():
    """A name in backticks (``robots.peg.task.via_point_rule``, ``gmrgp.data.selection.DEFAULT_MAX_ITER``) is
    importable as written, and not through a deprecated alias: the docs use today's names."""
    bad = {}
    for name, where in dotted_names().items():
        try:
            resolve_name(name)
        except (ImportError, AttributeError, DeprecationWarning) as exc:
            bad[name] = (sorted(set(where)), f"{type(exc).__name__}: {exc}")
    assert not bad, bad
