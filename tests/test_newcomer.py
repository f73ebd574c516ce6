"""The newcomer's path (issue 18): docs/recordings.md runs as printed on a KUKA-like .mat file, and the pieces it
relies on hold their properties: MATLAB cell arrays, sequences, the knee rule, the warnings' conditions, the
posterior and plan transforms, the model and plan files."""

import json
import re
import warnings
from pathlib import Path

import numpy as np
import pytest
from scipy.io import savemat
from scipy.signal import lfilter

import gmrgp
from gmrgp import _scales
from gmrgp.data.readers import DemoFileError

REPO = Path(__file__).resolve().parents[1]


def page_code() -> str:
    """Every ```python block of docs/recordings.md, in order: the test runs what a reader sees."""
    text = (REPO / "docs" / "recordings.md").read_text(encoding="utf-8")
    return "\n".join(re.findall(r"```python\n(.*?)\n```", text, flags=re.S))


def set_object_paths(html: str) -> set[str]:
    """The scene-tree paths a static meshcat page draws (its base64 msgpack commands, decoded)."""
    import base64

    import umsgpack

    blobs = re.findall(r'fetch\("data:application/octet-binary;base64,([A-Za-z0-9+/=]+)"\)', html)
    commands = [umsgpack.unpackb(base64.b64decode(b)) for b in blobs]
    return {c.get("path", "") for c in commands if c["type"] == "set_object"}


def kuka_like(path, n_demos=15, random_state=0):
    """Reaching motions recorded on another robot, in metres and seconds, each at its own speed: an (N, 1) cell
    'data' of 6 x T arrays [position; velocity] and the sample time 'dt', as a KUKA LWR recording is saved."""
    rng = np.random.default_rng(random_state)
    dt = 0.01
    cells = np.empty((n_demos, 1), dtype=object)
    for k in range(n_demos):
        T = int(rng.integers(150, 220))
        s = np.linspace(0.0, 1.0, T) ** rng.uniform(0.8, 1.25)
        s = 3 * s**2 - 2 * s**3
        start = np.array([-0.25, 0.10, 0.15]) + 0.01 * rng.standard_normal(3)
        goal = np.array([0.05, -0.20, 0.0]) + 0.002 * rng.standard_normal(3)
        bump = np.array([0.0, 0.0, 0.12 + 0.02 * rng.standard_normal()]) * np.sin(np.pi * s)[:, None]
        p = start + (goal - start) * s[:, None] + bump + 0.0005 * rng.standard_normal((T, 3))
        cells[k, 0] = np.vstack([p.T, np.gradient(p, dt, axis=0).T])
    savemat(path, {"data": cells, "dt": dt})
    return cells, dt


# ---------------------------------------------------------------------------------------------- the whole path
@pytest.mark.slow
def test_the_recordings_page_runs_as_printed_and_every_step_holds(tmp_path, monkeypatch, capsys):
    import robots
    from robots.export import PlanFile, read_plan_file
    from robots.simulation import DAMPED_WARN_S, TRACKING_WARN_M

    cells, dt = kuka_like(tmp_path / "kuka_demos.mat")
    monkeypatch.chdir(tmp_path)
    ns = {}
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        exec(page_code(), ns)
    kinds = {type(w.message).__name__ for w in caught}
    assert not kinds & {"SimulationWarning", "ViaPointMissWarning", "BoundWarning", "DeprecationWarning"}, kinds
    out = capsys.readouterr().out
    assert out.startswith("Demonstrations(15 demonstrations, ") and len(out.splitlines()) < 20  # short reprs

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


# ---------------------------------------------------------------------------------------------- reading and sequences
def test_kuka_cell_array_orientation_and_errors_name_the_file_and_the_variable(tmp_path):
    cells, dt = kuka_like(tmp_path / "k.mat", n_demos=3)
    rows = np.empty((3, 1), dtype=object)
    for k in range(3):
        rows[k, 0] = cells[k, 0].T
    other = np.empty((2, 1), dtype=object)
    other[0, 0], other[1, 0] = np.ones((2, 2)), np.zeros((2, 2))
    savemat(tmp_path / "rows.mat", {"data": rows, "period": np.array([[0.01]]), "other": other})
    by_rows = gmrgp.read_demos(tmp_path / "rows.mat", variable="data", orientation="rows", outputs=[3, 4, 5],
                               dt="period")
    by_cols = gmrgp.read_demos(tmp_path / "k.mat", outputs=["data3", "data4", "data5"], dt=0.01)  # the only cell
    for a, b, cell in zip(by_rows, by_cols, cells[:, 0]):
        np.testing.assert_array_equal(a, cell[3:].T)
        np.testing.assert_array_equal(b, a)
    np.testing.assert_allclose(by_rows.times[2], by_cols.times[2])
    # a time channel instead of dt
    t_cells = np.empty((2, 1), dtype=object)
    for k in range(2):
        t_cells[k, 0] = np.vstack([0.5 * np.arange(10), np.arange(10.0) ** 2])
    savemat(tmp_path / "t.mat", {"data": t_cells})
    got = gmrgp.read_demos(tmp_path / "t.mat", time=0)
    np.testing.assert_array_equal(got.times[1], 0.5 * np.arange(10))
    assert got.output_names == ("data1",)
    bad = {"num": np.ones((3, 4)), "cells": np.empty((1, 1), dtype=object), "dt": np.array([0.1, 0.2])}
    bad["cells"][0, 0] = np.array(["text"])
    savemat(tmp_path / "bad.mat", bad)
    f = str(tmp_path / "bad.mat")
    for kwargs, message in [
        ({"variable": "data"}, r"bad\.mat: no variable 'data'; the variables are \['cells', 'dt', 'num'\]"),
        ({"variable": "num"}, r"bad\.mat: variable 'num' must be a non-empty cell array.*3x4 float64"),
        ({"variable": "cells"}, r"bad\.mat\[cells\{1\}\]: expected a numeric matrix"),
        ({"variable": "cells", "dt": "dt"}, r"bad\.mat: variable 'dt' \(dt\) must hold one positive sample time"),
        ({"variable": "cells", "dt": "tau"}, r"bad\.mat: no variable 'tau' \(dt\)"),
    ]:
        with pytest.raises(DemoFileError, match=message):
            gmrgp.read_demos(f, **kwargs)
    with pytest.raises(DemoFileError, match=r"no variable 'demos' and 2 cell arrays.*variable="):
        gmrgp.read_demos(tmp_path / "rows.mat")
    with pytest.raises(DemoFileError, match=r"both a time column 'data0' and a sample time dt"):
        gmrgp.read_demos(tmp_path / "t.mat", time=0, dt=0.1)
    with pytest.raises(ValueError, match="orientation must be 'columns'"):
        gmrgp.read_demos(tmp_path / "k.mat", orientation="cols")
    np.savez(tmp_path / "a.npz", np.ones((5, 2)))
    with pytest.raises(ValueError, match=r"dt='dt' names a variable of a \.mat file"):
        gmrgp.read_demos(tmp_path / "a.npz", dt="dt")


def test_demonstrations_and_alignment_are_sequences_with_short_reprs(tmp_path):
    kuka_like(tmp_path / "k.mat", n_demos=4)
    demos = gmrgp.read_demos(tmp_path / "k.mat", outputs=[0, 1, 2], dt="dt")
    assert len(demos) == 4 and [d.shape for d in demos] == [d.shape for d in demos.demos]
    assert demos[-1] is demos.demos[3] and list(demos)[1] is demos.demos[1]
    part = demos[1:3]
    assert isinstance(part, gmrgp.Demonstrations) and part.sources == demos.sources[1:3]
    assert part.times[0] is demos.times[1] and demos[[0, 2]].demos[1] is demos.demos[2]
    assert "4 demonstrations" in repr(demos) and "time 't' 0.." in repr(demos) and len(repr(demos)) < 300
    aligned = gmrgp.align_demos(demos, "dtw")
    assert len(aligned) == 4 and all(a.shape == aligned[0].shape for a in aligned)
    sub = aligned[:2]
    assert isinstance(sub, gmrgp.Alignment) and len(sub.paths) == 2 and sub.distances.shape == (2,)
    np.testing.assert_array_equal(sub[1], aligned.demos[1])
    assert "method='dtw'" in repr(aligned) and len(repr(aligned)) < 300
    # what takes a sequence of arrays takes them
    np.testing.assert_array_equal(gmrgp.stack_demos(aligned)[1], gmrgp.stack_demos(aligned.demos)[1])
    with pytest.raises(TypeError, match="index must be"):
        demos["a"]


# ---------------------------------------------------------------------------------------------- choosing C
def test_knee_rule_and_warnings_fit_the_criterion_in_use():
    demos = gmrgp.make_letter_b(4, 60, random_state=1)
    x, y = gmrgp.stack_demos(demos)
    X = np.hstack([x, y])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        low = gmrgp.select_n_components(X, range(2, 8), n_demos=4)
        knee = gmrgp.select_n_components(X, range(2, 8), n_demos=4, rule="knee", fraction=0.5)
        cv = gmrgp.select_n_components(X, range(2, 8), n_demos=4, criterion="cv")
    s = knee.scores
    np.testing.assert_array_equal(s, low.scores)  # the same fits, another rule
    assert knee.n_components == knee.candidates[np.flatnonzero(s <= s[0] - 0.5 * (s[0] - s.min()))[0]]
    assert low.n_components == low.candidates[np.argmin(s)] >= knee.n_components
    messages = [str(w.message) for w in caught if issubclass(w.category, UserWarning)]
    for sel, crit in ((low, "bic"), (cv, "cv")):
        mine = [m for m in messages if f"{crit} " in m or f"({crit})" in m]
        assert bool(mine) == sel.on_boundary  # a warning exactly when the choice is the largest candidate
        for m in mine:
            assert "rule='knee'" in m and ("criterion='cv'" in m) == (crit != "cv")  # never advise what is in use
    assert "knee at 50%" in repr(knee) and len(repr(knee)) < 200
    # the convergence warning names the max_iter in use, and raising it (the default, 500) converges
    with pytest.warns(UserWarning, match=r"EM did not converge for the chosen C = \d+ in max_iter=2 iterations"):
        gmrgp.select_n_components(X, [knee.n_components], n_demos=4, max_iter=2)
    assert knee.converged.all() and low.converged.all()
    with pytest.raises(ValueError, match="rule must be one of"):
        gmrgp.select_n_components(X, range(2, 4), n_demos=4, rule="elbow")


# ---------------------------------------------------------------------------------------------- via-points
def test_a_missed_via_point_warns_with_a_variance_that_hits_it():
    demos = gmrgp.make_letter_b(5, 80, random_state=0)
    x, y = gmrgp.stack_demos(demos)
    gp = gmrgp.GMRGP(gmrgp.GMR(gmrgp.GaussianMixture(5).fit(np.hstack([x, y]), n_demos=5), 1))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        gp = gp.fit(x, y, max_iter=30)
    t = [[0.4]]
    m, c = gp.predict(t)
    s_p2 = np.diagonal(c[0])
    var = float(s_p2.mean())  # as uncertain as the prior, 20 prior stds away: missed by about half the distance
    far = m + 20 * np.sqrt(s_p2)
    with pytest.warns(gmrgp.ViaPointMissWarning, match=r"via-point 0 .* x its std") as rec:
        res = gp.condition(t, far, var).via_residuals()
    assert res.missed.tolist() == [0] and res.ratio[0] > 3
    # the rule of the miss, for one point: |y − m| s_v² / (s_p² + s_v²) per output (exact when the prior's
    # covariance there is diagonal; here within its correlation)
    rule = np.abs(far - m)[0] * var / (s_p2 + var)
    np.testing.assert_allclose(np.abs(res.residual[0]), rule, rtol=0.3)
    divisor = float(re.search(r"divided by ([0-9.e+]+)", str(rec[0].message)).group(1))
    with warnings.catch_warnings():
        warnings.simplefilter("error", gmrgp.ViaPointMissWarning)  # the advice is true: no miss with it
        hit = gp.condition(t, far, var / divisor).via_residuals()
    assert hit.ratio[0] <= 3
    # a point that is hit does not warn
    with warnings.catch_warnings():
        warnings.simplefilter("error", gmrgp.ViaPointMissWarning)
        assert gp.condition(t, m, var).via_residuals().missed.size == 0


# ---------------------------------------------------------------------------------------------- bounds
def test_a_bound_warning_is_issued_where_widening_changes_the_fit():
    demos = gmrgp.make_letter_b(5, 50, random_state=0)
    x, y = gmrgp.stack_demos(demos, 0.04)
    gmr = gmrgp.GMR(gmrgp.GaussianMixture(4).fit(np.hstack([x, y]), n_demos=5), 1)
    with pytest.warns(gmrgp.BoundWarning, match=r"noise_variance_\[0\] on its upper bound 0\.05 .*widening the box "
                                                r"gains [0-9.e+]+ in log-likelihood"):
        tight = gmrgp.GMRGP(gmr).fit(x, y, noise_bounds=(1e-3, 0.05))
    from gmrgp._engine.dense import WIDEN_GAIN
    acting = [h for h in tight.fit_result_.at_bounds if h.matters]
    assert acting and all(h.gain >= WIDEN_GAIN for h in acting)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        wide = gmrgp.GMRGP(gmr).fit(x, y, noise_bounds=(1e-3, 50.0))  # what the warning advises
    assert -wide.fit_result_.fun > -tight.fit_result_.fun + WIDEN_GAIN  # the fit changes: the advice is true


def test_bound_hits_without_effect_do_not_warn_and_widening_confirms_it(tmp_path):
    kuka_like(tmp_path / "k.mat", n_demos=6)
    demos = gmrgp.read_demos(tmp_path / "k.mat", outputs=[0, 1, 2], dt="dt")
    x, y = gmrgp.align_demos(demos, "resample", n_points=60).to_xy()
    gmr = gmrgp.GMR(gmrgp.GaussianMixture(6, max_iter=500).fit(np.hstack([x, y]), n_demos=6), 1)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        gp = gmrgp.GMRGP(gmr).fit(x, y)
    hits = gp.fit_result_.at_bounds
    quiet = [h for h in hits if not h.matters]
    bound_warnings = [w for w in caught if issubclass(w.category, gmrgp.BoundWarning)]
    assert bool(bound_warnings) == any(h.matters for h in hits)
    if not quiet:
        pytest.skip("no hit without effect on this data")
    # refitting with that box 100 times wider gains less than the threshold: the hit was harmless
    hi = max(h.bound for h in quiet) * 100
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        wide = gmrgp.GMRGP(gmr).fit(x, y, lengthscale_bounds=(_scales.lengthscale_bounds(x)[0], hi))
    from gmrgp._engine.dense import WIDEN_GAIN
    assert -wide.fit_result_.fun - (-gp.fit_result_.fun) < WIDEN_GAIN
    # fit_result_ survives save/load, gains included
    gmrgp.save(gp, tmp_path / "m.npz")
    assert gmrgp.load(tmp_path / "m.npz").fit_result_.at_bounds == hits


# ---------------------------------------------------------------------------------------------- frames
def test_transformed_posterior_is_equivariant_and_conditions_in_the_new_frame():
    demos = [np.column_stack([d, 0.1 * d[:, 0]]) for d in gmrgp.make_letter_b(4, 50, random_state=2)]
    x, y = gmrgp.stack_demos(demos)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        gp = gmrgp.GMRGP(gmrgp.GMR(gmrgp.GaussianMixture(4).fit(np.hstack([x, y]), n_demos=4), 1)).fit(
            x, y, max_iter=20)
    a = 0.7
    R = np.array([[np.cos(a), 0.0, np.sin(a)], [0.0, 1.0, 0.0], [-np.sin(a), 0.0, np.cos(a)]])
    p = np.array([0.3, -1.0, 2.0])
    moved = gmrgp.Transformed(gp, R, p)
    t = np.linspace(0.0, 0.5, 7)[:, None]
    (m0, c0), (m1, c1) = gp.predict(t), moved.predict(t)
    np.testing.assert_allclose(m1, m0 @ R.T + p, atol=1e-12)
    np.testing.assert_allclose(c1, R @ c0 @ R.T, atol=1e-12)
    y_new = m1[[1, 5]] + [0.5, 0.0, -0.5]
    noise = np.stack([np.diag([1e-3, 2e-3, 3e-3])] * 2)
    post = moved.condition(t[[1, 5]], y_new, noise)
    ref = gp.condition(t[[1, 5]], (y_new - p) @ R, R.T @ noise @ R)
    np.testing.assert_allclose(post.predict(t)[0], ref.predict(t)[0] @ R.T + p, atol=1e-10)
    joint = moved.predict(t, full_cov=True)[1]
    np.testing.assert_allclose(joint.reshape(7, 3, 7, 3)[2, :, 2], c1[2], atol=1e-12)
    with pytest.raises(ValueError, match="rotation must be a rotation matrix"):
        gmrgp.Transformed(gp, 2 * R, p).predict(t)


# ---------------------------------------------------------------------------------------------- plan files
def test_plan_files_are_dimension_generic_and_validated(tmp_path):
    from robots.export import PlanFile, PlanFileError, read_plan_file, write_plan_file

    n = 50
    t = 0.002 * np.arange(n)
    pose = np.column_stack([np.sin(t), np.cos(t), t, np.ones(n), np.zeros((n, 3))])  # position + quaternion
    base = np.diag([800.0, 800.0, 900.0, 30.0, 30.0, 30.0])
    K = base * (1 + t)[:, None, None]
    D = 2 * np.sqrt(base) * np.ones((n, 1, 1))
    six = PlanFile(t, pose, K, D, ("x", "y", "z", "qw", "qx", "qy", "qz"), "N/m", "N s/m", {"rate": 500.0})
    for ext in ("csv", "npz"):
        write_plan_file(six, tmp_path / f"six.{ext}")
        back = read_plan_file(tmp_path / f"six.{ext}")
        assert back.stiffness.shape == (n, 6, 6) and back.pose_names == six.pose_names
        np.testing.assert_array_equal(back.stiffness, K)
        np.testing.assert_array_equal(back.pose, pose)
    # a file that is not what the writer wrote is refused, naming the file and the field
    text = (tmp_path / "six.csv").read_text().splitlines()
    cases = {
        "version": (1, lambda m: {**m, "version": 3}, r"version 3 is not supported \(written by a newer"),
        "units": (1, lambda m: {**m, "stiffness_unit": "lbf/in"}, r"units must be"),
    }
    for name, (line, change, message) in cases.items():
        meta = json.loads(text[line][1:])
        bad = tmp_path / f"bad_{name}.csv"
        bad.write_text("\n".join(text[:line] + ["# " + json.dumps(change(meta))] + text[line + 1:]) + "\n")
        with pytest.raises(PlanFileError, match=rf"bad_{name}\.csv.*{message}"):
            read_plan_file(bad)
    rows = [r.split(",") for r in text[3:]]
    rows[10][0] = str(float(rows[10][0]) + 1e-3)  # a time off the grid
    (tmp_path / "bad_t.csv").write_text("\n".join(text[:3] + [",".join(r) for r in rows]) + "\n")
    with pytest.raises(PlanFileError, match=r"bad_t\.csv.*uniform step"):
        read_plan_file(tmp_path / "bad_t.csv")
    K_bad = K.copy()
    K_bad[3, 0, 1] += 5.0
    with pytest.raises(PlanFileError, match="stiffness is not symmetric"):
        write_plan_file(PlanFile(t, pose, K_bad, D, six.pose_names, "N/m", "N s/m", {}), tmp_path / "x.npz")
    assert not (tmp_path / "x.npz").exists()


# ---------------------------------------------------------------------------------------------- simulation warnings
@pytest.mark.slow
def test_simulate_warns_when_damping_is_long_or_tracking_is_poor_and_says_true_things():
    import robots
    from robots.simulation import DAMPED_WARN_S, TRACKING_WARN_M, SimulationWarning

    panda = robots.Panda()
    # towards a stretched arm: 28 cm along x in 1 s, to x = 0.78 m with the tool vertical (out of the safe region)
    move = robots.CartesianPlan.minimum_jerk([0.5, 0.0, 0.35], [0.78, 0.0, 0.35], 1.0, 400.0)
    far = robots.CartesianPlan.from_accelerations(move.position[0], np.zeros(3), move.acceleration, 0.01, 400.0)
    check = robots.check_reach(panda, far.position[::10])
    with pytest.warns(SimulationWarning) as rec:
        log = robots.simulate(panda, far, duration=1.5)
    said = " ".join(str(w.message) for w in rec)
    summary = log.summary()
    assert summary["damped_s"] > DAMPED_WARN_S and not check.all_ok  # the check said so beforehand
    assert f"active for {log.n_damped} control steps" in said and "robots.check_reach" in said
    assert summary["max_tracking_error_m"] > TRACKING_WARN_M
    assert f"{1e3 * summary['max_tracking_error_m']:.1f} mm" in said
    # the same motion inside the region: reached with margin, no warning
    near = robots.transform_plan(far, translation=[-0.2, 0.0, 0.0])
    assert robots.check_reach(panda, near.position[::10]).all_ok
    with warnings.catch_warnings():
        warnings.simplefilter("error", SimulationWarning)
        assert robots.simulate(panda, near, duration=1.5).summary()["n_damped"] == 0
    # soft and fast: a 30 cm move in 0.4 s at a low stiffness lags by centimetres
    soft = robots.CartesianPlan.minimum_jerk([0.4, -0.15, 0.3], [0.4, 0.15, 0.3], 0.4, 2.0)
    soft = robots.CartesianPlan(soft.times, soft.position, soft.velocity, 0 * soft.acceleration, soft.stiffness,
                                soft.damping)  # no feedforward: only the springs pull
    with pytest.warns(SimulationWarning, match=r"mm from the plan's reference") as rec:
        log = robots.simulate(panda, soft)
    assert log.summary()["max_tracking_error_m"] > TRACKING_WARN_M
    assert "no damping, no saturation and no jump" in " ".join(str(w.message) for w in rec)
    # a run that starts off the plan says so (not a cause it did not have)
    hold = robots.CartesianPlan.hold([0.45, 0.0, 0.3], 0.2, 400.0)
    q0 = panda.inverse_kinematics([0.45, 0.02, 0.3], panda.vertical_rotation)
    with pytest.warns(SimulationWarning, match=r"started 20\.0 mm from the plan's first position"):
        robots.simulate(panda, hold, q0=q0)
    # a switch to a plan that starts 3 cm away: the jump is named
    controller = robots.OperationalSpaceController(panda)
    other = robots.CartesianPlan.hold([0.45, 0.03, 0.3], 0.2, 400.0)

    def switch(k, t, q, dq):
        if k == 100:
            controller.set_plan(other, from_step=k)

    with pytest.warns(SimulationWarning, match=r"the reference jumped by 30\.0 mm at t = 0\.10 s"):
        robots.simulate(panda, hold, controller, callback=switch)
    assert not any("damping of the task inertia was active" in str(w.message) for w in rec)
    assert log.summary()["damped_s"] <= DAMPED_WARN_S


@pytest.mark.slow
def test_meshcat_import_is_quiet_and_the_page_has_a_floor(tmp_path):
    import subprocess
    import sys

    code = "import robots.viz as v; v._import_meshcat()"
    run = subprocess.run([sys.executable, "-W", "error::DeprecationWarning", "-c", code], capture_output=True,
                         text=True)
    assert run.returncode == 0, run.stderr
    import robots
    from robots.viz import SceneViewer

    bare = set_object_paths(SceneViewer(robots.Panda(), meshes="collision").static_html())
    viewer = SceneViewer(robots.Panda(), robots.peg.task.demonstration_scene(), meshes="collision")
    scene = set_object_paths(viewer.static_html())
    assert any(p.endswith("/floor") for p in bare) and not any(p.endswith("/floor") for p in scene)
    assert any(p.endswith("/table") for p in scene)


def test_a_model_file_with_a_malformed_fit_result_is_refused(tmp_path):
    import io as _io

    demos = gmrgp.make_letter_b(3, 40, random_state=0)
    x, y = gmrgp.stack_demos(demos)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        gp = gmrgp.GMRGP(gmrgp.GMR(gmrgp.GaussianMixture(3).fit(np.hstack([x, y]), n_demos=3), 1)).fit(
            x, y, max_iter=5)
    gmrgp.save(gp, tmp_path / "m.npz")
    back = gmrgp.load(tmp_path / "m.npz")
    assert back.fit_result_.nit == gp.fit_result_.nit and back.fit_result_.message == str(gp.fit_result_.message)
    with np.load(tmp_path / "m.npz") as f:
        data = {k: f[k] for k in f.files}
    meta = json.loads(str(data["meta"]))
    for broken in ({**meta["fit_result"], "at_bounds": [{"name": "x", "side": "middle", "bound": 1.0}]},
                   {**meta["fit_result"], "fun": "low"}, "not an object"):
        buf = _io.BytesIO()
        np.savez(buf, **{**data, "meta": np.array(json.dumps({**meta, "fit_result": broken}))})
        (tmp_path / "bad.npz").write_bytes(buf.getvalue())
        with pytest.raises(gmrgp.ModelFileError, match="fit_result"):
            gmrgp.load(tmp_path / "bad.npz")


@pytest.mark.parametrize("kind", ["GMRGP", "GMRViaPoints", "KMP"])
def test_exact_via_points_are_hit_and_never_reported_missed(kind):
    demos = gmrgp.make_letter_b(5, 60, random_state=0)
    x, y = gmrgp.stack_demos(demos)
    gmr = gmrgp.GMR(gmrgp.GaussianMixture(5).fit(np.hstack([x, y]), n_demos=5), 1)
    model = {"GMRGP": lambda: gmrgp.GMRGP(gmr), "GMRViaPoints": lambda: gmrgp.GMRViaPoints(gmr, 0.1),
             "KMP": lambda: gmrgp.KMP(gmr, x[:60])}[kind]()
    t = np.array([[0.1], [0.4]])
    y_via = gmr.predict(t)[0] + 3.0  # far from the prior, but exact
    with warnings.catch_warnings():
        warnings.simplefilter("error", gmrgp.ViaPointMissWarning)
        res = model.condition(t, y_via, 0.0).via_residuals()
    assert res.missed.size == 0 and np.abs(res.residual).max() < 1e-6 * np.abs(y_via).max()


def test_the_stated_vertical_box_is_reached_with_margin_and_beyond_it_is_not():
    import robots
    from robots.workspace import VERTICAL_BOX, vertical_workspace

    panda = robots.Panda()
    (x0, x1), (y0, y1), (z0, z1) = VERTICAL_BOX
    ok = vertical_workspace(panda, [x0, 0.5 * (x0 + x1), x1], [y0, 0.0, y1], [z0, 0.5 * (z0 + z1), z1])
    assert ok.all()  # the corners, edges' middles and centre of the box (the map behind it used a 5 cm grid)
    beyond = robots.check_reach(panda, [[0.80, 0.0, 0.30], [x1 + 0.15, y1, z1]])
    assert not beyond.ok.any()


def test_a_pose_plan_is_transformed_and_exported_with_its_orientation(tmp_path):
    import pinocchio as pin

    import robots
    from robots.export import plan_file, read_plan_file, write_plan_file

    n = 20
    t = 0.01 * np.arange(n + 1)
    rot = np.array([pin.exp3(np.array([0.0, 0.3 * s, 0.1])) for s in np.linspace(0, 1, n + 1)])
    K = np.diag([400.0, 500.0, 600.0, 20.0, 30.0, 40.0]) + 5.0 * (np.eye(6, k=1) + np.eye(6, k=-1))
    plan = robots.CartesianPlan(t, np.column_stack([0.4 + t, 0 * t, 0.3 + 0 * t]), np.tile([1.0, 0, 0], (n + 1, 1)),
                                np.zeros((n, 3)), K, 2 * np.sqrt(np.diag(np.diag(K))), rotation=rot,
                                angular_velocity=np.tile([0.0, 0.3, 0.0], (n + 1, 1)))
    R, p = robots.rotation_about_z(0.4), np.array([0.1, -0.2, 0.0])
    moved = robots.transform_plan(plan, R, p)
    np.testing.assert_allclose(moved.rotation, R @ rot, atol=1e-12)
    np.testing.assert_allclose(moved.angular_velocity, plan.angular_velocity @ R.T, atol=1e-12)
    G = np.kron(np.eye(2), R)
    np.testing.assert_allclose(moved.stiffness, G @ plan.stiffness @ G.T, atol=1e-9)
    # moving back restores the plan
    back = robots.transform_plan(moved, R.T, -R.T @ p)
    np.testing.assert_allclose(back.position, plan.position, atol=1e-12)
    np.testing.assert_allclose(back.rotation, plan.rotation, atol=1e-12)
    exported = plan_file(moved, rate=200.0)
    assert exported.pose_names == ("x", "y", "z", "qw", "qx", "qy", "qz") and exported.stiffness.shape[1:] == (6, 6)
    q = exported.pose[:, 3:]
    expected = np.array([pin.Quaternion(r).coeffs() for r in moved.sample(exported.t).rotation])  # (x, y, z, w)
    expected = np.column_stack([expected[:, 3], expected[:, :3]]) * np.sign(expected[:, 3:])
    np.testing.assert_allclose(q, expected, atol=1e-12)
    write_plan_file(exported, tmp_path / "pose.csv")
    np.testing.assert_allclose(read_plan_file(tmp_path / "pose.csv").pose, exported.pose, rtol=1e-15)
