"""Every documented snippet runs as printed: each ```python block of README.md and of every page in docs/, in the
page's order, with no DeprecationWarning (the docs use today's names). README's library example and
docs/own-data.md are also checked for what they claim; docs/recordings.md runs in tests/test_recordings.py and
pose.md's first block is checked in tests/test_pose.py as well."""

import re
import warnings
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]


def python_blocks(path: Path) -> list[str]:
    """Every ```python block of a Markdown file, in order: the tests run what a reader sees."""
    text = (REPO / path).read_text(encoding="utf-8")
    return [block.split("\n```", 1)[0] for block in text.split("```python\n")[1:]]


#: pages whose blocks a test of their own runs, and that test (it also checks what the page claims)
RUN_ELSEWHERE = {"docs/recordings.md": "tests/test_recordings.py", "docs/pose.md": "tests/test_pose.py",
                 "README.md": "tests/test_doc_snippets.py"}
#: pages whose blocks need files the reader has (the own-data test writes them first)
NEEDS_FILES = {"docs/own-data.md"}
#: pages whose blocks take more than a few seconds (a simulation, a fit on thousands of samples)
SLOW_PAGES = {"docs/cluster.md", "docs/cost.md"}


def pages_with_snippets() -> list[str]:
    pages = ["README.md"] + sorted(p.relative_to(REPO).as_posix() for p in (REPO / "docs").rglob("*.md"))
    return [p for p in pages if python_blocks(Path(p))]


def test_every_page_with_snippets_is_run_by_a_test():
    for page, test in RUN_ELSEWHERE.items():
        assert python_blocks(Path(page)), f"{page} has no python block any more: drop it from RUN_ELSEWHERE"
        assert page.split("/")[-1] in (REPO / test).read_text(encoding="utf-8"), f"{test} does not read {page}"
        assert page in pages_with_snippets()
    assert set(pages_with_snippets()) >= NEEDS_FILES | SLOW_PAGES


@pytest.mark.parametrize("page", [pytest.param(p, marks=pytest.mark.slow) if p in SLOW_PAGES else p
                                  for p in pages_with_snippets() if p not in set(RUN_ELSEWHERE) | NEEDS_FILES])
def test_the_pages_snippets_run_as_printed(page, tmp_path, monkeypatch, capsys):
    """All blocks of the page, in order, in one namespace (a later block continues an earlier one), in an empty
    folder; a DeprecationWarning (an old name in the docs) fails."""
    monkeypatch.chdir(tmp_path)
    ns = {}
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)
        for block in python_blocks(Path(page)):
            exec(compile(block, page, "exec"), ns)
    if page == "docs/task_frames.md":  # what its last line prints, as its comment says
        printed = capsys.readouterr().out.strip().splitlines()[-1]
        claimed = re.search(r"# (\[.*\])\s*$", python_blocks(Path(page))[-1]).group(1)
        assert printed.split() == claimed.split()


def snippet(path: str, heading: str) -> str:
    """The first ```python block under the heading ``heading`` (any level) of the Markdown file ``path``."""
    text = (REPO / path).read_text(encoding="utf-8")
    starts = [i for i, line in enumerate(text.splitlines()) if line.lstrip("#").strip() == heading
              and line.startswith("#")]
    assert starts, f"{path} has no heading {heading!r}"
    section = "\n".join(text.splitlines()[starts[0]:])
    return section[section.index("```python\n") + len("```python\n"):].split("\n```", 1)[0]


def _write_demos(folder, n_demos=4):
    """Reaching motions in metres, of different lengths (80..110 samples), durations and speed profiles."""
    rng = np.random.default_rng(0)
    folder.mkdir()
    for k in range(n_demos):
        n = 80 + 10 * k
        s = np.linspace(0.0, 1.0, n) ** (1 + 0.2 * k)
        t = np.linspace(0.0, 2.0 + 0.1 * k, n)
        path = np.column_stack([0.4 + 0.2 * s, -0.3 + 0.6 * s, 0.4 - 0.1 * s + 0.05 * np.sin(np.pi * s)])
        path += 0.005 * rng.standard_normal(3)
        np.savetxt(folder / f"demo{k}.csv", np.column_stack([t, path]), delimiter=",", header="t,x,y,z",
                   comments="")


@pytest.mark.slow  # 2-3 s: kept out of the fast loop (under a minute)
def test_readme_snippet_from_csv_files_to_a_plan_with_stiffness(tmp_path, monkeypatch, capsys):
    _write_demos(tmp_path / "my_demos")
    monkeypatch.chdir(tmp_path)
    ns = {}
    exec(snippet("docs/own-data.md", "Your own demonstrations"), ns)
    assert "stiffness (200, 3, 3)" in capsys.readouterr().out
    post, gp, y, t_end, plan = ns["post"], ns["gp"], ns["y"], ns["t_end"], ns["plan"]
    target = np.array([y[0] + [0.0, 0.05, 0.0], y[-1]])
    ends = np.array([[0.0], [t_end]])
    # the posterior moved to the new start: far closer to it than the prior (5 cm away)
    miss_post = np.linalg.norm(post.predict(ends)[0] - target, axis=1)
    miss_prior = np.linalg.norm(gp.predict(ends)[0] - target, axis=1)
    assert miss_post[0] < 0.2 * miss_prior[0]
    # the plan is stiffer at the via-points (1 mm there) than in the middle of the motion
    k = np.trace(plan.stiffness, axis1=1, axis2=2)
    assert k[0] > k[100] and k[-1] > k[100] and (k > 0).all()


@pytest.fixture(scope="module")
def library_snippet():
    """README's first snippet, run once as printed with every warning turned into an error (a BoundWarning, a
    RuntimeWarning or a DeprecationWarning would fail every test that uses it, with its message)."""
    code = python_blocks(Path("README.md"))[0]
    ns = {}
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        exec(code, ns)
    return code, ns


@pytest.mark.slow  # 2-3 s: kept out of the fast loop (under a minute)
def test_readme_first_snippet_runs_with_warnings_as_errors(library_snippet):
    """The first thing a new user runs is README's first block, and it warns about nothing."""
    code, ns = library_snippet
    assert code == snippet("README.md", "The library in a few lines")
    assert {"gmm", "gp", "post", "mean", "cov", "plan"} <= set(ns)


def test_readme_library_snippet_runs_and_meets_its_via_points(library_snippet):
    _, ns = library_snippet
    post, plan = ns["post"], ns["plan"]
    assert ns["mean"].shape == (250, 2) and ns["cov"].shape == (250, 2, 2)
    assert plan.gains.shape == (200, 2, 4) and plan.stiffness.shape == (200, 2, 2)
    # every maximum-likelihood hyperparameter ended inside its box
    assert ns["gp"].fit_result_.at_bounds == ()
    x_via, y_via = post.x_via_, post.y_via_
    mean, cov = post.predict(x_via)
    prior_sd = np.sqrt(np.diagonal(ns["gp"].predict(x_via)[1], axis1=1, axis2=2))
    # with noise 1e-4 the posterior passes within a few noise standard deviations of every via-point
    assert np.all(np.abs(mean - y_via) < 0.05 + 0.05 * prior_sd)


def test_readmes_figures_about_the_library_snippet_are_the_fits(library_snippet):
    """README's paragraph after the snippet quotes the fitted lengthscales' range and the box's upper bound: they
    are read from README and compared with the fit."""
    _, ns = library_snippet
    text = " ".join(section_text("README.md", "The library in a few lines").split())
    low, high = map(float, re.search(r"all five lengthscales end inside their box \(([0-9.]+)–([0-9.]+) s[;)]",
                                     text).groups())
    lengthscales = np.array([k.lengthscale for k in ns["gp"].kernels_])
    assert (round(lengthscales.min(), 2), round(lengthscales.max(), 2)) == (low, high)
    bound = float(re.search(r"5 × the time range, ([0-9.]+) s\)", text).group(1))
    x = ns["x"]
    assert bound == pytest.approx(5 * np.ptp(x), abs=0.005)


def section_text(path: str, heading: str) -> str:
    """The text under the heading ``heading`` of the Markdown file ``path``, to the next heading."""
    text = (REPO / path).read_text(encoding="utf-8")
    start = text.index(f"## {heading}")
    end = text.find("\n## ", start + 1)
    return text[start:end if end > 0 else None]


def test_own_data_select_model_snippet_runs_and_chooses_the_lowest_error(capsys):
    ns = {}
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        exec(snippet("docs/own-data.md", "Choosing the model for via-points"), ns)
    choice = ns["choice"]
    assert "<- chosen" in capsys.readouterr().out
    assert choice.best_index == int(np.argmin(choice.rmse.mean(axis=1)))
    mean, _ = ns["post"].predict([[0.05], [2.0]])
    np.testing.assert_allclose(mean, [ns["demos"][0][0], ns["demos"][0][-1]], atol=0.5)
