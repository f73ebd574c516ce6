"""The figure, comparison and benchmark scripts run headless, take the user's data, and refuse bad arguments."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import letter_b_path

import gmrgp

pytestmark = pytest.mark.slow  # every test runs an example script as a subprocess

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"

EXPECTED = ["fig1.png", "fig2.png", "fig3a.png", "fig3b.png", "fig3c.png", "fig3d.png", "fig3e.png",
            "appendix_b.png", "appendix_kmp_1d.png", "appendix_gmr_via.png", "fig5a.png"]
# the authors' via-points on the real letter B (their script)
AUTHORS_T_VIA = [0.0, 1.0, 1.9]
AUTHORS_Y_VIA = [[-12.5, -11.5], [-0.5, -1.5], [-14.0, -7.5]]


def _run(name, *args):
    return subprocess.run([sys.executable, str(EXAMPLES / f"{name}.py"), *map(str, args)], capture_output=True,
                          text=True, timeout=900)


def _script(name, *args):
    done = _run(name, *args)
    assert done.returncode == 0, done.stderr[-3000:]
    return done.stdout


def _check_png(path):
    import matplotlib.image as mpimg

    assert path.is_file() and path.stat().st_size > 20_000
    img = mpimg.imread(path)[..., :3]
    assert img.shape[0] > 300 and img.shape[1] > 500
    assert img.std() > 0.05  # drawn, not a uniform canvas
    packed = np.round(img * 255).astype(np.int64) @ np.array([65536, 256, 1])
    assert np.unique(packed).size > 50  # many colours: bands, lines, markers


@pytest.fixture(scope="module")
def figure_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("figures")
    stdout = _script("figures", "all", "--out", out, "--quick")
    assert stdout.count("wrote ") == len(EXPECTED)
    return out


@pytest.mark.parametrize("name", EXPECTED)
def test_figure_is_written_and_not_blank(figure_dir, name):
    _check_png(figure_dir / name)


def test_one_subcommand_writes_only_its_figures(tmp_path):
    stdout = _script("figures", "fig3", "--out", tmp_path, "--quick")
    assert sorted(p.name for p in tmp_path.glob("*.png")) == [f"fig3{c}.png" for c in "abcde"]
    assert stdout.count("wrote ") == 5


# ---------------------------------------------------------------------------------------------- the user's data
def _write_letter_csvs(folder: Path, n_demos=3, n_points=60, one_file=False):
    """Generated letters as CSV files (t, x, y): one per demonstration, or one with a demonstration id."""
    demos = gmrgp.make_letter_b(n_demos, n_points, random_state=3)
    t = 0.01 * np.arange(1, n_points + 1)
    if one_file:
        rows = np.vstack([np.column_stack([np.full(n_points, k), t, d]) for k, d in enumerate(demos)])
        path = folder / "all.csv"
        np.savetxt(path, rows, delimiter=",", header="demo,t,x,y", comments="")
        return path, demos, t
    folder.mkdir(parents=True, exist_ok=True)
    for k, d in enumerate(demos):
        np.savetxt(folder / f"demo{k}.csv", np.column_stack([t, d]), delimiter=",", header="t,x,y", comments="")
    return folder, demos, t


def _mean_at(demos, t, tv):
    mean = np.mean(demos, axis=0)
    return np.array([np.interp(tv, t, mean[:, d]) for d in range(2)])


def test_figures_on_a_folder_of_csv_files(tmp_path):
    data, demos, t = _write_letter_csvs(tmp_path / "demos")
    out = tmp_path / "figs"
    _script("figures", "fig2", "--out", out, "--quick", "--data", data, "--components", "3")
    _check_png(out / "fig2.png")


def test_compare_methods_on_one_csv_with_ids_places_the_via_points_by_the_rule(tmp_path):
    data, demos, t = _write_letter_csvs(tmp_path, one_file=True)
    path = tmp_path / "cmp.json"
    _script("compare_methods", "--json", path, "--repeat", "1", "--quick", "--data", data, "--demo-id", "demo",
            "--components", "auto")
    setup = json.loads(path.read_text())["setup"]
    assert setup["n_demos"] == 3
    # auto: the chosen C is a candidate of the table, the smallest reaching 80 % of BIC's decrease
    rows = setup["components_auto"]
    scores = np.array([r["score"] for r in rows])
    chosen = [r["n_components"] for r in rows if r["chosen"]]
    assert chosen == [setup["n_components"]]
    target = scores[0] - 0.8 * (scores[0] - scores.min())
    assert setup["n_components"] == rows[int(np.flatnonzero(scores <= target)[0])]["n_components"]
    # the via-points: the authors' times scaled to the duration (0.6 s here, 2 s on the letter)
    np.testing.assert_allclose(setup["t_via"], np.array(AUTHORS_T_VIA) * t[-1] / 2.0)
    # each one the demonstrations' mean there plus a fixed offset scaled by the size of that mean
    y_via = np.array(setup["y_via"])
    offsets = (y_via - np.array([_mean_at(demos, t, tv) for tv in setup["t_via"]])) / np.ptp(np.mean(demos, 0), 0)
    assert np.all(np.isfinite(offsets)) and np.abs(offsets).max() < 1.0
    assert np.linalg.norm(y_via - np.array([_mean_at(demos, t, tv) for tv in setup["t_via"]]), axis=1).min() > 0


def test_generated_and_real_letter_share_the_via_point_rule(tmp_path, real_b_demos):
    """Same offsets (relative to the size of the demonstrations' mean) on the generated and the real letter."""
    results = {}
    for name, extra in (("gen", ()), ("real", ("--data", letter_b_path()))):
        path = tmp_path / f"{name}.json"
        _script("compare_methods", "--json", path, "--repeat", "1", "--quick", *extra)
        results[name] = json.loads(path.read_text())["setup"]
    t = 0.01 * np.arange(1, 201)
    demos = {"gen": gmrgp.make_letter_b(5, 200, random_state=0), "real": real_b_demos}
    rel = {}
    for name, setup in results.items():
        mean_at = np.array([_mean_at(demos[name], t, tv) for tv in setup["t_via"]])
        rel[name] = (np.array(setup["y_via"]) - mean_at) / np.ptp(np.mean(demos[name], 0), 0)
    np.testing.assert_allclose(rel["gen"], rel["real"], atol=1e-9)
    # on the real letter these are exactly the authors' points
    np.testing.assert_allclose(results["real"]["t_via"], AUTHORS_T_VIA)
    np.testing.assert_allclose(results["real"]["y_via"], AUTHORS_Y_VIA, atol=1e-9)


def test_real_letter_figures(tmp_path, real_b_demos):
    _script("figures", "fig1", "--out", tmp_path, "--quick", "--data", letter_b_path())
    _check_png(tmp_path / "fig1.png")


# ---------------------------------------------------------------------------------------------- bad arguments
@pytest.mark.parametrize("script", ["figures", "compare_methods"])
@pytest.mark.parametrize("args, argument", [
    (["--components", "0"], "--components"),
    (["--components", "many"], "--components"),
    (["--data", "no/such/file.csv"], "--data"),
    (["--demos", "1"], "--demos"),
    (["--demo-id", "demo"], "--demo-id"),
])
def test_bad_arguments_exit_2_with_one_line(tmp_path, script, args, argument):
    base = ["fig1", "--out", tmp_path] if script == "figures" else ["--json", tmp_path / "x.json"]
    done = _run(script, *base, *args)
    assert done.returncode == 2
    last = done.stderr.strip().splitlines()[-1]
    assert argument in last and "Traceback" not in done.stderr


@pytest.mark.parametrize("script", ["figures", "compare_methods"])
def test_help_explains_the_auto_choice(script):
    text = " ".join(_script(script, "--help").split())
    assert "--data" in text and "--components" in text and "80% of BIC's decrease" in text


@pytest.mark.parametrize("script", ["figures", "compare_methods"])
def test_unusable_data_files_exit_2(tmp_path, script):
    base = ["fig1", "--out", tmp_path] if script == "figures" else ["--json", tmp_path / "x.json"]
    three = tmp_path / "three.csv"
    np.savetxt(three, np.random.default_rng(0).normal(size=(20, 4)), delimiter=",", header="t,a,b,c", comments="")
    garbage = tmp_path / "bad.csv"
    garbage.write_text("t,x,y\n0.1,1,2\n0.2,nan,3\n")
    for path in (three, garbage):
        done = _run(script, *base, "--data", path)
        assert done.returncode == 2, done.stderr[-2000:]
        assert "--data" in done.stderr.strip().splitlines()[-1] and "Traceback" not in done.stderr


# ---------------------------------------------------------------------------------------------- comparison, Table 1
@pytest.fixture(scope="module")
def comparison(tmp_path_factory):
    path = tmp_path_factory.mktemp("compare") / "cmp.json"
    stdout = _script("compare_methods", "--json", path, "--repeat", "2", "--quick", "--table1")
    return json.loads(path.read_text()), stdout


def test_compare_methods_writes_the_table_as_json(comparison):
    result, table = comparison
    names = {"GMR-based GP", "GMR (via-points step by step)", "MOGP", "ProMP", "KMP"}
    assert set(result["methods"]) == names and all(n in table for n in names)
    for row in result["methods"].values():
        assert all(np.isfinite(v) for v in row.values())
    rows = result["methods"]
    assert rows["GMR-based GP"]["via_point_error"] < 0.05
    # the step-by-step GMR is discontinuous: its jerk is orders of magnitude above every smooth method's
    assert rows["GMR (via-points step by step)"]["integrated_squared_jerk"] > 1e3 * rows["GMR-based GP"][
        "integrated_squared_jerk"]


def test_table1_times_one_test_point_of_each_model(comparison):
    result, stdout = comparison
    times = result["table1_seconds_per_test_point"]
    assert set(times) == {"GMR", "MOGP", "GMR-based GP"}
    for t in times.values():
        assert t["mean_s"] > 0 and t["sd_s"] >= 0 and t["n_repeat"] == 2
    assert "Table 1" in stdout


def test_bench_reports_table1_on_both_data_sets_and_the_numpy_ratio(tmp_path):
    path = tmp_path / "bench.json"
    collected = tmp_path / "collected.json"  # not the default bench.json of the working folder (the repository)
    stdout = _script("bench_gmrgp", "--json", path, "--bench-json", collected, "--repeat", "1", "--table1-repeat", "2")
    result = json.loads(path.read_text())
    assert "gmrgp" in json.loads(collected.read_text())
    assert set(result["table1_seconds_per_test_point"]) == {"letter B", "peg-in-hole"}
    for times in result["table1_seconds_per_test_point"].values():
        assert set(times) == {"GMR", "MOGP", "GMR-based GP"} and all(t["mean_s"] > 0 for t in times.values())
    ref, pipe = result["numpy_reference"], result["pipeline"]
    # the reference repeats the pipeline's (median) counts: equal up to the rounding of a median to an integer
    assert ref["em_iterations"] == pytest.approx(pipe["em_iterations"], abs=1)
    assert ref["mle_evaluations"] == pytest.approx(pipe["mle_evaluations"], abs=1)
    ratio = result["pipeline_over_reference"]["total_s"]
    assert ratio == pytest.approx(pipe["total_s"] / ref["total_s"])
    assert set(result["machine"]["cpu_flags"]) == {"avx2", "avx512f"}
    assert "pipeline / numpy reference" in stdout and "peg-in-hole" in stdout


@pytest.mark.slow
def test_the_default_comparison_warns_only_what_its_page_explains(tmp_path):
    """compare_methods.py with its defaults (the generated B, the paper's boxes): every warning it prints is a
    BoundWarning whose hyperparameter, side and bound docs/figures.md names."""
    import re

    done = _run("compare_methods", "--json", tmp_path / "c.json", "--repeat", "1")
    assert done.returncode == 0, done.stderr[-3000:]
    page = " ".join((EXAMPLES.parent / "docs" / "figures.md").read_text(encoding="utf-8").split())
    warned = re.findall(r"(\w+Warning): (.*)", done.stderr)
    assert warned, "the page explains a warning that the run no longer prints: update docs/figures.md"
    for category, message in warned:
        assert category == "BoundWarning", message
        for name, side, bound in re.findall(r"(\S+) on its (upper|lower) bound (\S+?)[ ;(]", message):
            assert f"{name} on its {side} bound {bound}" in page, f"docs/figures.md does not explain {name}"
