"""The compliance-vs-precision sweep runs headless and its outputs show the trade-off (a tiny sweep, ~10 s)."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.slow  # every test uses a run of the example script (a subprocess)

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
SCALES = (0.3, 10.0)  # both in the linear regime of the 10 N push (asserted below)
NOISES = (1e-8, 1e-6)  # m²: via-points reached up to the tracking error / up to the posterior's own miss
METHODS = ("GMR-based GP", "MOGP", "GMR")
SLACK = 1.05  # relative: stiffer must not be worse beyond 5 %


def _sweep(out, scales, noises, methods):
    argv = [sys.executable, str(EXAMPLES / "compliance_vs_precision.py"), "--out", str(out), "--scales",
            *map(str, scales), "--via-noise", *map(str, noises), "--methods", *methods, "--no-progress"]
    done = subprocess.run(argv, capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads((out / "compliance_vs_precision.json").read_text()), done.stdout


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    out = tmp_path_factory.mktemp("compliance")
    result, stdout = _sweep(out, SCALES, NOISES, METHODS)
    return out, result, stdout


def _rows(result, method, noise):
    rows = {r["scale"]: r for r in result["results"] if r["method"] == method and r["via_noise"] == noise}
    assert sorted(rows) == sorted(SCALES)
    return rows[min(SCALES)], rows[max(SCALES)]


def test_outputs_are_written(sweep):
    import matplotlib.image as mpimg

    out, result, stdout = sweep
    assert result["config"]["scales"] == list(SCALES) and result["config"]["methods"] == list(METHODS)
    assert len(result["results"]) == len(SCALES) * len(NOISES) * len(METHODS)
    assert all(m in stdout for m in METHODS) and "compliance vs precision" in stdout
    for r in result["results"]:
        assert "diverged" not in r
        values = [r["via_point_error_max"], r["model_error_max"], *r["push_displacement"].values()]
        assert all(np.isfinite(v) and v >= 0 for v in values)
    # the stiffness figure's traces: one per method and shown scale, over the whole 3 s
    shown = result["config"]["stiffness_figure"]["scales"]
    assert len(result["stiffness_traces"]) == len(METHODS) * len(shown)
    assert all(abs(tr["t"][-1] - 3.0) < 1e-9 and min(tr["stiffness_N_per_m"]) > 0 for tr in result["stiffness_traces"])
    for name in ("tradeoff.png", "stiffness_vs_time.png"):
        path = out / name
        assert str(path) in result["figures"]
        assert path.is_file() and path.stat().st_size > 20_000
        img = mpimg.imread(path)[..., :3]
        assert img.shape[0] > 300 and img.shape[1] > 500
        assert img.std() > 0.05  # drawn, not a uniform canvas
        packed = np.round(img * 255).astype(np.int64) @ np.array([65536, 256, 1])
        assert np.unique(packed).size > 50  # lines, markers, shaded phases


def test_pushes_stay_in_the_linear_regime(sweep):
    """Precondition of the monotonicity checks: no push drove the joint torques into saturation."""
    result = sweep[1]
    for r in result["results"]:
        assert all(v == 0 for v in r["push_saturated_steps"].values()), (r["method"], r["scale"], r["via_noise"])


@pytest.mark.parametrize("noise", NOISES)
@pytest.mark.parametrize("method", METHODS)
def test_stiffer_plans_are_displaced_less(sweep, method, noise):
    soft, stiff = _rows(sweep[1], method, noise)
    for push in soft["push_displacement"]:
        assert stiff["push_displacement"][push] <= SLACK * soft["push_displacement"][push], push
    for phase in soft["stiffness"]:
        assert stiff["stiffness"][phase]["N_per_m"] > soft["stiffness"][phase]["N_per_m"], phase


@pytest.mark.parametrize("noise", NOISES)
def test_gmr_gp_precision_does_not_get_worse_with_scale(sweep, noise):
    soft, stiff = _rows(sweep[1], "GMR-based GP", noise)
    assert stiff["via_point_error_max"] <= SLACK * soft["via_point_error_max"]


@pytest.mark.parametrize("method", ["GMR-based GP", "MOGP"])
def test_noisier_via_points_are_missed_by_more(sweep, method):
    """The posterior's own miss grows with the via-point noise, and the stiff tip cannot track what is not there."""
    result = sweep[1]
    (_, exact), (_, noisy) = (_rows(result, method, noise) for noise in sorted(NOISES))
    assert noisy["model_error_max"] > exact["model_error_max"]
    assert noisy["via_point_error_max"] > exact["via_point_error_max"]


@pytest.mark.parametrize("noise", NOISES)
def test_gmr_gp_is_compliant_where_demos_vary_and_stiff_at_the_via_point(sweep, noise):
    result = sweep[1]
    for r in _rows(result, "GMR-based GP", noise):
        assert r["push_displacement"]["free"] > r["push_displacement"]["via-point"]
        assert r["stiffness"]["free"]["N_per_m"] < r["stiffness"]["obstacle"]["N_per_m"]


def test_sweep_is_reproduced_by_a_fresh_run(sweep, tmp_path):
    """One cell run on its own (fresh models, one method, one scale) gives the sweep's numbers: determinism."""
    result = sweep[1]
    noise, scale = NOISES[-1], max(SCALES)
    alone, _ = _sweep(tmp_path, [scale], [noise], ["GMR-based GP"])
    assert alone["via_points"] == result["via_points"] and alone["push_times"] == result["push_times"]
    (reference,) = alone["results"]
    row = next(r for r in result["results"]
               if r["method"] == "GMR-based GP" and r["scale"] == scale and r["via_noise"] == noise)
    for push, value in reference["push_displacement"].items():
        assert row["push_displacement"][push] == pytest.approx(value, rel=1e-9)
    assert row["via_point_error"] == pytest.approx(reference["via_point_error"], rel=1e-9)
    used = {r["method"]: r["used_via_points"] for r in result["results"]}
    assert used["GMR"] == used["GMR-based GP"] == ["obstacle-in", "obstacle-out", "end"]
