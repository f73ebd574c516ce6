"""The situation map (examples/situations.py), run as a command: the quick grid end to end (layout of
situations.json, figures, resuming), a bad argument, and the same grid on a Dask cluster giving the same numbers."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.slow  # every test runs examples/situations.py as a subprocess

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
METHODS = ("GMR-based GP", "MOGP", "MOGP + above-hole", "GMR")


def _run(*args, cwd=None):
    env = dict(os.environ, MPLBACKEND="Agg")
    return subprocess.run([sys.executable, str(EXAMPLES / "situations.py"), *args], capture_output=True, text=True,
                          env=env, timeout=600, cwd=cwd)


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("situations")
    first = _run("--out", str(out), "--quick", "--no-progress")
    assert first.returncode == 0, first.stderr
    with open(out / "situations.json") as f:
        return out, first, json.load(f)


def test_quick_grid_writes_every_cell_and_method(quick):
    out, _, data = quick
    expected = data["runs"][-1]["grid"]  # the situations the run was asked for: a 2 x 2 map and one sweep cell
    assert [c["situation"] for c in data["cells"]] == expected
    cells = [c for c in expected if c["part"] == "map"]
    assert len(cells) == 4 and len(expected) == 5 and expected[-1]["part"] == "sweep"
    assert len({(c["obstacle_fraction"], c["hole_lateral_m"]) for c in cells}) == 4  # every pair once
    assert all(len({c[k] for c in cells}) == 2 for k in ("obstacle_fraction", "hole_lateral_m"))
    for cell in data["cells"]:
        assert cell["n_seeds"] == 2 and sorted(r["seed"] for r in cell["seeds"]) == [0, 1]
        assert set(cell["methods"]) == set(METHODS)
        for name, m in cell["methods"].items():
            per_seed = [r["methods"][name] for r in cell["seeds"]]
            assert m["insertion"] == sum(r["insertion"] for r in per_seed) / 2  # the rate of its seeds
            assert m["task"] <= m["insertion"]  # the task needs the insertion
            assert 0 <= m["n_crossed_rim"] <= 2
            if m["approach_angle_deg"] is not None:
                assert 0.0 <= m["approach_angle_deg"] < 90.0  # a downward crossing of the rim's plane
            if m["insertion"] == 1.0:  # inserted from the top: the tip crossed the rim, inside it
                assert m["n_crossed_rim"] == 2 and m["axis_distance_above_rim_m"] is not None
        mogp = cell["methods"]["MOGP"]
        assert len(mogp["lengthscales_s_median"]) == 4 and len(mogp["noise_variance_m2_median"]) == 3
        assert all(0.05 - 1e-9 <= v <= 5.0 + 1e-9 for v in mogp["lengthscales_s_median"])  # fit_models' bounds
        assert mogp["lengthscales_s_median"] == cell["methods"]["MOGP + above-hole"]["lengthscales_s_median"]
    # GMR has no via-points: it cannot reach a hole that moved 20 cm down
    assert all(c["methods"]["GMR"]["insertion"] == 0.0 for c in data["cells"])
    for name in ("situations_success.png", "situations_approach.png", "situations_sweeps.png"):
        assert (out / name).stat().st_size > 10_000


def test_a_second_run_skips_the_finished_cells(quick):
    out, _, data = quick
    again = _run("--out", str(out), "--quick", "--no-progress", "--no-figures")
    assert again.returncode == 0, again.stderr
    with open(out / "situations.json") as f:
        resumed = json.load(f)
    assert resumed["runs"][-1]["cells_run"] == 0 and resumed["runs"][-1]["seeds_run"] == 0
    assert resumed["cells"] == data["cells"]
    assert len(resumed["runs"]) == len(data["runs"]) + 1


def test_bad_arguments_are_one_line_and_exit_2(tmp_path):
    for args in (["--workers", "0"], ["--scheduler", "tcp://127.0.0.1:1"], ["--backend", "ray"]):
        r = _run("--out", str(tmp_path / "x"), "--quick", *args)
        assert r.returncode == 2, (args, r.stderr)
        assert "Traceback" not in r.stderr
        assert len([line for line in r.stderr.splitlines() if "error:" in line]) == 1
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "situations.json").write_text("not json")
    r = _run("--out", str(tmp_path / "bad"), "--quick")
    assert r.returncode == 2 and "not a situation map" in r.stderr and "Traceback" not in r.stderr


def test_the_dask_backend_gives_the_same_numbers(quick, tmp_path):
    """Two quick cells on a local Dask cluster of one worker: the same per-seed numbers as the joblib processes.

    The other cells are given as finished (copied from the joblib run), so the run computes only the first two."""
    pytest.importorskip("dask.distributed")
    _, _, data = quick
    with open(tmp_path / "situations.json", "w") as f:
        json.dump({"cells": data["cells"][2:], "runs": []}, f)
    r = _run("--out", str(tmp_path), "--quick", "--no-progress", "--no-figures", "--backend", "dask", "--workers", "1")
    assert r.returncode == 0, r.stderr
    with open(tmp_path / "situations.json") as f:
        got = json.load(f)
    assert got["runs"][-1]["backend"] == "dask" and got["runs"][-1]["seeds_run"] == 4
    assert [c["situation"] for c in got["cells"]] == [c["situation"] for c in data["cells"]]
    for mine, theirs in zip(got["cells"][:2], data["cells"][:2]):
        assert mine["situation"] == theirs["situation"]
        for a, b in zip(mine["seeds"], theirs["seeds"]):
            assert a["seed"] == b["seed"] and a["via_points"]["labels"] == b["via_points"]["labels"]
            np.testing.assert_allclose(a["via_points"]["positions"], b["via_points"]["positions"], atol=1e-12)
            for name in METHODS:
                assert a["methods"][name]["insertion"] == b["methods"][name]["insertion"]
                assert a["methods"][name]["end_error_m"] == pytest.approx(b["methods"][name]["end_error_m"],
                                                                          rel=1e-6, abs=1e-9)


def test_mechanism_reports_the_prior_and_the_posteriors_near_the_hole(tmp_path):
    r = _run("--out", str(tmp_path), "--mechanism", "--seeds", "1", "--workers", "1", "--no-progress")
    assert r.returncode == 0, r.stderr
    with open(tmp_path / "mechanism.json") as f:
        data = json.load(f)
    assert (tmp_path / "situations_shift.png").stat().st_size > 10_000
    for case, lateral in (("hole_lateral_0cm", 0.0), ("hole_lateral_20cm", 0.20)):
        m = data[case]["median"]
        assert m["hole_lateral_m"] == lateral
        # the prior is the demonstrations' mean: it ends where they end, 20 cm above the new rim minus the depth
        end = m["prior"]["height_above_rim_at"]["3.00"]
        assert abs(end - (0.20 - 0.05)) < 0.02
        assert m["prior"]["axis_distance_at"]["3.00"] == pytest.approx(lateral, abs=0.01)
        # every method conditioned on the end via-point ends near its height (5 cm below the new rim)
        for name in ("GMR-based GP", "MOGP", "MOGP + above-hole"):
            assert m[name]["height_above_rim_at"]["3.00"] == pytest.approx(-0.05, abs=0.01)
        assert m["MOGP + above-hole"]["height_above_rim_at"]["2.00"] == pytest.approx(0.05, abs=0.01)
