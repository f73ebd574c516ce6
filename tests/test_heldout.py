"""examples/heldout.py: every method with one protocol; its JSON is recomputed from its predictions; the docs' table
is the JSON a run wrote (docs/data/heldout_lasa.json)."""

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import gmrgp

REPO = Path(__file__).resolve().parents[1]
SCRIPT = REPO / "examples" / "heldout.py"


def _run(*args):
    return subprocess.run([sys.executable, str(SCRIPT), *map(str, args)], capture_output=True, text=True,
                          timeout=900)


def _write_demos(folder: Path, n_demos: int = 4) -> list[np.ndarray]:
    folder.mkdir()
    demos = gmrgp.make_letter_b(n_demos, 40, random_state=2)
    for k, d in enumerate(demos):
        np.savetxt(folder / f"demo{k}.csv", np.column_stack([np.arange(40) * 0.05, d]), delimiter=",",
                   header="t,x,y", comments="")
    return demos


@pytest.mark.slow
def test_the_errors_are_recomputed_from_the_predictions(tmp_path):
    _write_demos(tmp_path / "demos")
    done = _run("--data", tmp_path / "demos", "--out", tmp_path / "out", "--n-points", 30, "--components", 2, 3,
                "--mogp-sets", 1, "--mogp-iter", 20, "--no-progress")
    assert done.returncode == 0, done.stderr[-3000:]
    result = json.loads((tmp_path / "out" / "heldout.json").read_text())
    arrays = np.load(tmp_path / "out" / "predictions.npz")
    (name,) = result["sets"]
    assert set(result["per_set"][name]) == {"gmr", "gmrgp", "gmrgp_c6", "promp", "promp_sample_cov", "kmp", "mogp"}
    for method, errors in result["per_set"][name].items():
        again = [np.sqrt(np.mean(np.sum((arrays[f"{name}/{method}/{k}"] - arrays[f"{name}/held_out/{k}"]) ** 2, 1)))
                 for k in range(4)]
        np.testing.assert_allclose(errors, again, rtol=1e-12)
        row = result["summary"][method]
        assert row["median"] == pytest.approx(np.median(again)) and row["mean"] == pytest.approx(np.mean(again))
    # the held-out demonstrations are the files' resampled, and the via-points pass the conditioned models
    demos = gmrgp.resample_demos(list(gmrgp.read_demos(tmp_path / "demos")), 30)
    via = arrays["via_indices"]
    for k in range(4):
        np.testing.assert_allclose(arrays[f"{name}/held_out/{k}"], demos[k])
        for method in ("gmrgp", "promp", "kmp"):
            assert np.abs(arrays[f"{name}/{method}/{k}"][via] - demos[k][via]).max() < 0.5
    assert result["summary"]["promp_sample_cov"]["median_ratio"] == 1.0
    # the diagnosis: the chosen candidate refitted on each fold is the selection's model; the swapped priors pass
    # the via-points too; the bound is each fold's best candidate, never above the choice
    diag = result["per_set_diagnosis"][name]
    assert set(diag) == {"gmrgp_refit", "gmr_mean_promp_cov", "promp_mean_gmrgp_cov"}
    for k in range(4):
        np.testing.assert_allclose(arrays[f"{name}/gmrgp_refit/{k}"], arrays[f"{name}/gmrgp/{k}"], atol=1e-8)
        for method in ("gmr_mean_promp_cov", "promp_mean_gmrgp_cov"):
            assert np.abs(arrays[f"{name}/{method}/{k}"][via] - demos[k][via]).max() < 0.5
    rows = result["selection"][name]["rows"]
    assert len(rows) == 2 * len(result["lengthscale_factors"]) + 1  # the grid and C = 6
    best = np.min([[r["rmse_mean"]] for r in rows])
    assert result["selection_bound"]["mean"] <= best + 1e-12 <= result["summary"]["gmrgp"]["mean"] + 2e-12
    profile = result["error_profile_tenths"]
    for method in ("gmrgp", "promp"):
        again = np.array([[np.sum((arrays[f"{name}/{method}/{k}"] - arrays[f"{name}/held_out/{k}"])[i * 3:(i + 1) * 3]
                                  ** 2, 1) for i in range(10)] for k in range(4)])  # (folds, tenths, 3)
        np.testing.assert_allclose(profile[method], np.sqrt(again.mean(axis=(0, 2))), rtol=1e-10)


@pytest.mark.slow
def test_bad_arguments_end_with_one_line(tmp_path):
    done = _run("--data", tmp_path / "missing", "--out", tmp_path / "out")
    assert done.returncode == 2 and "--data" in done.stderr.strip().splitlines()[-1]
    (tmp_path / "empty").mkdir()
    done = _run("--data", tmp_path / "empty", "--out", tmp_path / "out")
    assert done.returncode == 2 and "--data" in done.stderr.strip().splitlines()[-1]


def _table(text: str, heading: str) -> dict:
    """The rows | `method` | median | mean | of the section under ``heading`` (up to the next ## heading)."""
    section = text.split(f"## {heading}\n", 1)[1].split("\n## ", 1)[0]
    return {m.group(1): (float(m.group(2)), float(m.group(3)))
            for m in re.finditer(r"^\| `(\w+)` \| ([\d.]+) \| ([\d.]+) \|", section, re.M)}


@pytest.mark.parametrize("heading, name", [("LASA handwriting", "heldout_lasa.json"),
                                           ("Baxter valve, position", "heldout_baxter.json")])
def test_docs_tables_are_the_json_a_run_wrote(heading, name):
    result = json.loads((REPO / "docs" / "data" / name).read_text())
    rows = _table((REPO / "docs" / "heldout.md").read_text(encoding="utf-8"), heading)
    assert set(rows) == set(result["summary"])
    for method, (median, mean) in rows.items():
        assert median == pytest.approx(result["summary"][method]["median"], abs=0.0051)
        assert mean == pytest.approx(result["summary"][method]["mean"], abs=0.0051)


def _rows(section: str) -> dict:
    """Every row | `name` | number | number | ... of a Markdown section: {name: [numbers]}."""
    out = {}
    for m in re.finditer(r"^\| `(\w+)` \|(.*)\|$", section, re.M):
        out[m.group(1)] = [float(v) for v in re.findall(r"(?<![\w.])(\d+\.\d+)(?![\w.])", m.group(2))]
    return out


def test_the_limits_of_the_gmr_based_gp_are_the_json_a_run_wrote():
    result = json.loads((REPO / "docs" / "data" / "heldout_lasa.json").read_text())
    text = (REPO / "docs" / "heldout.md").read_text(encoding="utf-8")
    section = text.split("## What limits the GMR-based GP\n", 1)[1].split("\n## ", 1)[0]
    tables = section.split("\n\n| ")
    rows = _rows(tables[1])
    bound = result["selection_bound"]
    expected = {"gmrgp": result["summary"]["gmrgp"], "promp": result["summary"]["promp"],
                "blind": {"median": bound["blind_median"], "mean": bound["blind_mean"]}, "bound": bound,
                **result["diagnosis"]}
    assert set(rows) == set(expected) - {"gmrgp_refit"}
    for name, (median, mean) in rows.items():
        assert median == pytest.approx(expected[name]["median"], abs=0.0051)
        assert mean == pytest.approx(expected[name]["mean"], abs=0.0051)
    profile = _rows(tables[2])
    assert profile and set(profile) <= set(result["error_profile_tenths"])
    for name, values in profile.items():
        np.testing.assert_allclose(values, result["error_profile_tenths"][name], atol=0.051)
