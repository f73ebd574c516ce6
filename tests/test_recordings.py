"""docs/recordings.md runs as printed, and every step of its path holds: read a KUKA-like .mat file,
align, choose C, fit, condition, place, plan, simulate, the page, the model file, the plan file."""

import re
import warnings
from pathlib import Path

import numpy as np
import pytest
from conftest import set_object_paths
from scipy.io import loadmat
from scipy.signal import lfilter

import gmrgp

REPO = Path(__file__).resolve().parents[1]


def page_code() -> str:
    """Every ```python block of docs/recordings.md, in order: the test runs what a reader sees."""
    text = (REPO / "docs" / "recordings.md").read_text(encoding="utf-8")
    return "\n".join(re.findall(r"```python\n(.*?)\n```", text, flags=re.S))


@pytest.mark.slow
def test_the_recordings_page_runs_as_printed_and_every_step_holds(tmp_path, monkeypatch, capsys):
    import robots
    from robots.export import PlanFile, read_plan_file
    from robots.simulation import DAMPED_WARN_S, TRACKING_WARN_M

    monkeypatch.chdir(tmp_path)
    ns = {}
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        exec(page_code(), ns)
    kinds = {type(w.message).__name__ for w in caught}
    assert not kinds & {"SimulationWarning", "ViaPointMissWarning", "BoundWarning", "DeprecationWarning"}, kinds
    out = capsys.readouterr().out
    assert out.startswith("Demonstrations(15 demonstrations, ") and len(out.splitlines()) < 20  # short reprs

    # 0. the file the page wrote, read independently (scipy)
    recorded = loadmat(tmp_path / "kuka_demos.mat")
    cells, dt = recorded["data"], float(recorded["dt"][0, 0])
    assert cells.shape == (15, 1) and all(c.shape[0] == 6 and 150 <= c.shape[1] < 220 for c in cells[:, 0])
    # 1. read: the positions of every cell, with times dt * (0, 1, ...)
    demos = ns["demos"]
    assert len(demos) == 15 and demos.output_names == ("data0", "data1", "data2")
    for d, t, cell in zip(demos, demos.times, cells[:, 0]):
        np.testing.assert_array_equal(d, cell[:3].T)
        np.testing.assert_allclose(t, dt * np.arange(cell.shape[1]))
    # the knee: the smallest C whose score reaches 80 % of the decrease, computed here from the scores
    choice = ns["choice"]
    s = choice.scores
    assert choice.rule == "knee" and choice.converged.all()
    assert choice.n_components == choice.candidates[np.flatnonzero(s <= s[0] - 0.8 * (s[0] - s.min()))[0]]
    assert choice.n_components < choice.candidates[np.argmin(s)]  # the lowest score is further out
    # the via-points are hit within 3 x their 0.1 mm std
    res = ns["residuals"]
    assert (res.ratio < 3).all() and res.miss.max() < 3e-4

    # 2. the placed plan is the transformed plan (equivariance), reached, and tracked without damping
    post, rotation, translation, plan = ns["post"], ns["rotation"], ns["translation"], ns["plan"]
    import control
    here = robots.CartesianPlan.from_lqr(control.plan_from_posterior(post, ns["times"], R=0.1,
                                                                     terminal_weight="hold"))
    moved = robots.transform_plan(here, rotation, translation)
    np.testing.assert_allclose(moved.position, plan.position, atol=1e-9)
    np.testing.assert_allclose(moved.stiffness, plan.stiffness, rtol=1e-6, atol=1e-6 * np.abs(plan.stiffness).max())
    log = ns["log"]
    summary = log.summary()
    assert summary["n_damped"] * log.control_dt <= DAMPED_WARN_S and summary["n_damped"] == log.n_damped
    assert summary["max_tracking_error_m"] < TRACKING_WARN_M
    np.testing.assert_allclose(summary["max_tracking_error_m"], log.tracking_error.max())
    box = robots.workspace.VERTICAL_BOX
    inside = (plan.position >= box[:, 0]) & (plan.position <= box[:, 1])
    assert inside.all()

    # 3. the page has the floor, the model file keeps fit_result_, the plan file reads back what was exported
    paths = set_object_paths((tmp_path / "recordings.html").read_text())
    assert any(p.endswith("/floor") for p in paths) and any("plan" in p for p in paths)
    loaded = gmrgp.load(tmp_path / "model.npz")
    assert loaded.fit_result_.at_bounds == post.fit_result_.at_bounds
    assert loaded.fit_result_.success == post.fit_result_.success
    np.testing.assert_allclose(loaded.fit_result_.x, post.fit_result_.x)
    np.testing.assert_allclose(loaded.predict(ns["times"][:, None])[0], post.predict(ns["times"][:, None])[0],
                               atol=1e-12)
    exported, stream = ns["exported"], ns["stream"]
    assert isinstance(stream, PlanFile) and stream.stiffness_unit == "N/m" and stream.rate == pytest.approx(1000.0)
    for name in ("t", "pose", "stiffness", "damping"):
        np.testing.assert_allclose(getattr(stream, name), getattr(exported, name), rtol=1e-15, atol=0)
    # the exported reference is the plan's, the stiffness has the spectrum of Λ K̄ (what the controller rendered)
    np.testing.assert_allclose(stream.pose[::10], plan.sample(stream.t[::10]).position, atol=1e-12)
    k_bar = plan.sample(stream.t).stiffness
    rendered = log.task_inertia @ (0.5 * (k_bar + np.swapaxes(k_bar, 1, 2)))
    np.testing.assert_allclose(np.sort(np.linalg.eigvals(rendered).real, axis=1),
                               np.linalg.eigvalsh(stream.stiffness), rtol=1e-8)
    K6 = ns["K6"]
    np.testing.assert_array_equal(K6[:, :3, :3], stream.stiffness)
    assert np.linalg.eigvalsh(K6).min() >= -1e-9 * np.abs(K6).max() and np.allclose(K6, np.swapaxes(K6, 1, 2))
    # the filtered profile: an independent first-order filter (scipy's lfilter, the same exact coefficients)
    dev = ns["filter_deviation"](stream, time_constant=0.1)
    a = 1.0 - np.exp(-1e-3 / 0.1)
    flat = stream.stiffness.reshape(len(stream.t), -1)
    filtered = lfilter([a], [1.0, a - 1.0], flat, axis=0, zi=(1 - a) * flat[:1])[0]
    assert dev["max_deviation"] == pytest.approx(np.abs(filtered - flat).max(), rel=1e-9)
    # the NPZ file reads back the same as the CSV
    ns["write_plan_file"](exported, tmp_path / "plan.npz")
    np.testing.assert_array_equal(read_plan_file(tmp_path / "plan.npz").stiffness, exported.stiffness)

