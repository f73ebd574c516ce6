"""Bad inputs on the APIs of round 2, as a careful user would try them, table-driven from the docs' promises.

Pose models, task frames, the MATLAB readers, plan files, transforms, reach checks, the contact plant and the
re-planner's ``prior=``: every argument's wrong type, wrong shape, non-finite and out-of-range value, and truncated
and edited files of every format. Each case asserts the exception's type and that its message names the argument
or the file (and, for files, the element: the struct index, the frame, the line). Nothing may end in a raw
IndexError, KeyError, AttributeError or a numpy/scipy message (docs/errors.md).
"""

from __future__ import annotations

import functools
import json
import warnings
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from _round2 import euclidean, frames, pose, rotation_z

import control
import gmrgp
from gmrgp import DemoFileError, NotFittedError
from gmrgp import manifolds as M

T, V = TypeError, ValueError
ROBOTS = pytest.importorskip("robots")
import robots.peg.task  # noqa: E402
from robots.export import PlanFile, PlanFileError, plan_file, read_plan_file, write_plan_file  # noqa: E402

# raw library errors that must never reach the user (a ValueError subclass of ours is fine; these are not)
RAW = (IndexError, KeyError, AttributeError, ZeroDivisionError, np.linalg.LinAlgError)


def case(case_id, call, exc, *names, marks=()):
    return pytest.param(call, exc, names, id=case_id, marks=marks)


# ---------------------------------------------------------------------------------------------- files
def _struct(path: Path, fields: dict, n: int) -> None:
    """A (1, n) MATLAB struct array ``s`` with ``fields[name](i)`` for demonstration i."""
    from scipy.io import savemat

    s = np.zeros((1, n), dtype=[(k, object) for k in fields])
    for i in range(n):
        for k, make in fields.items():
            s[0, i][k] = make(i)
    savemat(path, {"s": s})


def _pose_matrix(n=20, shift=0.0):
    t = np.linspace(0.1, 2.0, n)
    q = M.exp_map(np.outer(t, [0.2, -0.1, 0.3]), np.array([1.0, 0.0, 0.0, 0.0]))
    return np.vstack([t, np.sin(t) + shift, np.cos(t), t, q.T])  # 8 rows: time, position, quaternion


def _frames_struct(n_frames=2, a=None, b=None):
    p = np.zeros((1, n_frames), dtype=[("A", object), ("b", object)])
    for j in range(n_frames):
        p[0, j]["A"] = np.eye(4) if a is None else a(j)
        p[0, j]["b"] = np.r_[0.0, 0.1 * j, 0.2, 0.3][:, None] if b is None else b(j)
    return p


def _task_data(i, n=20):
    t = np.linspace(0.1, 2.0, n)
    return np.vstack([t, np.sin(t) + i, np.cos(t), t])


def _truncate(src: Path, dst: Path, fraction=0.5) -> Path:
    raw = src.read_bytes()
    dst.write_bytes(raw[: int(len(raw) * fraction)])
    return dst


def _small_plan() -> PlanFile:
    n = 20
    t = 0.01 * np.arange(n)
    pose = np.column_stack([0.4 + 0.01 * t, np.zeros(n), 0.3 - 0.01 * t])
    K = np.diag([400.0, 400.0, 500.0]) * (1 + t)[:, None, None]
    D = 2 * np.sqrt(np.diag([400.0, 400.0, 500.0])) * np.ones((n, 1, 1))
    return PlanFile(t, pose, K, D, ("x", "y", "z"), "1/s^2", "1/s", {"rate": 100.0})


def _csv_lines(path: Path) -> list[str]:
    return path.read_text().splitlines()


def _write_lines(path: Path, lines: list[str]) -> Path:
    path.write_text("\n".join(lines) + "\n")
    return path


def _edit_meta(path: Path, dst: Path, change) -> Path:
    lines = _csv_lines(path)
    meta = json.loads(lines[1][1:])
    lines[1] = "# " + json.dumps(change(meta))
    return _write_lines(dst, lines)


def _npz_with(path: Path, dst: Path, **changes) -> Path:
    with np.load(path) as f:
        data = {k: f[k] for k in f.files}
    for k, v in changes.items():
        if v is None:
            data.pop(k)
        else:
            data[k] = v(data) if callable(v) else v
    with open(dst, "wb") as f:
        np.savez(f, **data)
    return dst


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> SimpleNamespace:
    d = tmp_path_factory.mktemp("round2_files")
    f = SimpleNamespace(dir=d)
    # --- struct demonstrations (read_struct_demos)
    f.struct_ok = d / "struct_ok.mat"
    _struct(f.struct_ok, {"Data0": lambda i: _pose_matrix(shift=i)}, 2)
    f.struct_text = d / "struct_text.mat"
    _struct(f.struct_text, {"Data0": lambda i: _pose_matrix() if i == 0 else "not numbers"}, 2)
    f.struct_nan = d / "struct_nan.mat"

    def nan_matrix(i):
        m = _pose_matrix()
        if i == 1:
            m[3, 5] = np.nan
        return m

    _struct(f.struct_nan, {"Data0": nan_matrix}, 2)
    f.struct_rows = d / "struct_rows.mat"
    _struct(f.struct_rows, {"Data0": lambda i: _pose_matrix()[:6]}, 2)
    f.struct_time = d / "struct_time.mat"
    _struct(f.struct_time, {"Data0": lambda i: _pose_matrix()[:, ::-1]}, 2)
    f.struct_trunc = _truncate(f.struct_ok, d / "struct_trunc.mat")
    f.not_mat = d / "not_mat.mat"
    f.not_mat.write_text("this is not a MATLAB file\n")
    f.empty_mat = d / "empty.mat"
    f.empty_mat.write_bytes(b"")
    # --- task demonstrations (read_task_demos): data rows t, x, y, z; frames A 4x4, b 4
    f.task_ok = d / "task_ok.mat"
    _struct(f.task_ok, {"Data0": _task_data, "p": lambda i: _frames_struct()}, 3)
    f.task_trunc = _truncate(f.task_ok, d / "task_trunc.mat", 0.6)
    f.task_text = d / "task_text.mat"
    _struct(f.task_text, {"Data0": lambda i: "text" if i == 2 else _task_data(i), "p": lambda i: _frames_struct()}, 3)
    f.task_nan = d / "task_nan.mat"

    def nan_a(j):
        a = np.eye(4)
        a[2, 2] = np.nan if j == 1 else 1.0
        return a

    _struct(f.task_nan, {"Data0": _task_data, "p": lambda i: _frames_struct(a=nan_a if i == 1 else None)}, 3)
    f.task_data_nan = d / "task_data_nan.mat"
    _struct(f.task_data_nan, {"Data0": lambda i: np.where(np.arange(20) == 4, np.nan, _task_data(i)),
                              "p": lambda i: _frames_struct()}, 3)
    f.task_no_p = d / "task_no_p.mat"
    _struct(f.task_no_p, {"Data0": _task_data}, 3)
    f.task_small_a = d / "task_small_a.mat"
    _struct(f.task_small_a, {"Data0": _task_data, "p": lambda i: _frames_struct(a=lambda j: np.eye(3))}, 3)
    f.task_b_size = d / "task_b_size.mat"
    _struct(f.task_b_size, {"Data0": _task_data, "p": lambda i: _frames_struct(b=lambda j: np.zeros((3, 1)))}, 3)
    f.task_mix = d / "task_mix.mat"

    def mixing(j):
        a = np.eye(4)
        a[1, 0] = 0.5  # the time leaks into x
        return a

    _struct(f.task_mix, {"Data0": _task_data, "p": lambda i: _frames_struct(a=mixing)}, 3)
    f.task_time = d / "task_time.mat"
    _struct(f.task_time, {"Data0": _task_data, "p": lambda i: _frames_struct(b=lambda j: np.ones((4, 1)))}, 3)
    f.task_singular = d / "task_singular.mat"
    _struct(f.task_singular, {"Data0": _task_data,
                              "p": lambda i: _frames_struct(a=lambda j: np.diag([1.0, 1.0, 0.0, 1.0]))}, 3)
    f.task_count = d / "task_count.mat"
    _struct(f.task_count, {"Data0": _task_data, "p": lambda i: _frames_struct(n_frames=1 if i == 2 else 2)}, 3)
    f.task_rows = d / "task_rows.mat"
    _struct(f.task_rows, {"Data0": lambda i: _task_data(i)[:2], "p": lambda i: _frames_struct()}, 3)
    f.task_p_plain = d / "task_p_plain.mat"
    _struct(f.task_p_plain, {"Data0": _task_data, "p": lambda i: np.eye(4)}, 3)
    # --- plan files
    plan = _small_plan()
    f.plan = plan
    f.csv, f.npz = d / "plan.csv", d / "plan.npz"
    write_plan_file(plan, f.csv)
    write_plan_file(plan, f.npz)
    lines = _csv_lines(f.csv)
    f.csv_cut_rows = _write_lines(d / "cut_rows.csv", lines[:-3])
    f.csv_cut_mid = d / "cut_mid.csv"
    f.csv_cut_mid.write_text(f.csv.read_text()[: -len(lines[-1]) // 2 - 1])
    edited = list(lines)
    cells = edited[10].split(",")
    cells[1] = repr(float(cells[1]) + 1e-4)  # a reference position moved by 0.1 mm: valid, but not what was written
    edited[10] = ",".join(cells)
    f.csv_edited = _write_lines(d / "edited.csv", edited)
    f.csv_versions = _write_lines(d / "versions.csv", ["# gmrgp-plan version 1"] + lines[1:])
    f.csv_future = _edit_meta(f.csv, d / "future.csv", lambda m: {**m, "version": 3})
    f.csv_json = _write_lines(d / "json.csv", [lines[0], "# {not json"] + lines[2:])
    text = list(lines)
    text[5] = text[5].replace(text[5].split(",")[2], "abc", 1)
    f.csv_text = _write_lines(d / "text.csv", text)
    f.csv_magic = _write_lines(d / "magic.csv", ["# some-other-format"] + lines[1:])
    f.csv_no_seal = _edit_meta(f.csv, d / "no_seal.csv", lambda m: {k: v for k, v in m.items() if k != "sha256"})
    last = lines[-1].split(",")
    f.csv_rows_added = _write_lines(d / "rows_added.csv", lines + [",".join([repr(float(last[0]) + 0.01)] + last[1:])])
    f.csv_blank = _write_lines(d / "blank.csv", lines[:8] + [""] + lines[8:])
    f.npz_trunc = _truncate(f.npz, d / "trunc.npz")
    f.npz_edited = _npz_with(f.npz, d / "edited.npz", pose=lambda a: a["pose"] + 1e-4)
    f.npz_rows = _npz_with(f.npz, d / "rows.npz", **{k: (lambda a, k=k: a[k][:-2]) for k in
                                                    ("t", "pose", "stiffness", "damping")})
    f.npz_missing = _npz_with(f.npz, d / "missing.npz", damping=None)
    f.npz_future = _npz_with(f.npz, d / "future.npz", meta=lambda a: np.array(json.dumps(
        {**json.loads(str(a["meta"])), "version": 3})))
    f.npz_meta_array = _npz_with(f.npz, d / "meta_array.npz", meta=np.zeros(3))
    f.npz_text_t = _npz_with(f.npz, d / "text_t.npz", t=np.array(["a"] * 20))
    # --- model files of the round-2 kinds (gmrgp.save / load)
    f.pose_model = d / "pose_gp.npz"
    gmrgp.save(_pose_post(), f.pose_model)
    f.pose_model_cut = _truncate(f.pose_model, d / "pose_gp_cut.npz")
    f.pose_model_nan = _npz_with(f.pose_model, d / "pose_gp_nan.npz", orientations=lambda a: a["orientations"] * np.nan)
    f.pose_model_unit = _npz_with(f.pose_model, d / "pose_gp_unit.npz", orientations=lambda a: 2 * a["orientations"])
    f.pose_model_via = _npz_with(f.pose_model, d / "pose_gp_via.npz", y_via=lambda a: a["y_via"][:, :-1])
    f.tp_model = d / "tp_gp.npz"
    gmrgp.save(frames().tpgp, f.tp_model)
    f.tp_model_noise = _npz_with(f.tp_model, d / "tp_gp_noise.npz", noise_variance=lambda a: a["noise_variance"][:1])
    f.tp_model_cov = _npz_with(f.tp_model, d / "tp_gp_cov.npz", covariances=lambda a: -a["covariances"])
    f.npz_not_zip = d / "not_zip.npz"
    f.npz_not_zip.write_text("plain text")
    f.npz_pickled = d / "pickled.npz"
    with open(f.npz_pickled, "wb") as fh:
        np.savez(fh, meta=np.array(json.dumps({"format": "gmrgp-plan"})), t=np.array([{"a": 1}], dtype=object))
    return f


# ---------------------------------------------------------------------------------------------- models
@functools.cache
def _pose_gp():
    p = pose()
    return gmrgp.PoseGMRGP(p.gmr, lengthscales=0.3, noise_variance=[1e-4, 1e-3], isotropic_noise=True)


@functools.cache
def _pose_post():
    p = pose()
    return _pose_gp().condition(p.x_via, p.y_via)


def _unit_q():
    return np.array([1.0, 0.0, 0.0, 0.0])


def _pose_frames(**changes):
    args = {"R": np.eye(3)[None].repeat(2, 0), "b": np.zeros((2, 3)), "q": np.tile(_unit_q(), (2, 1))}
    args.update(changes)
    return gmrgp.PoseTaskFrames(**args)


@functools.cache
def _transformed():
    e = euclidean()
    return gmrgp.Transformed(gmrgp.GMRGP(e.gmr, lengthscales=0.1, noise_variance=1e-3), rotation_z(0.3)[:2, :2],
                             [0.1, -0.2])


@functools.cache
def _panda():
    return ROBOTS.Panda()


def _hold(position=(0.45, 0.0, 0.3), duration=0.2):
    return ROBOTS.CartesianPlan.hold(list(position), duration, stiffness=200.0)


@functools.cache
def _planner():
    e = euclidean()
    model = gmrgp.GMRGP(e.gmr, lengthscales=0.1, noise_variance=1e-3)
    return control.RecedingPlanner(model, np.linspace(0.0, 1.0, 51), via_variance=1e-6, jit=False)


def _state():
    e = euclidean()
    return np.r_[e.gmr.predict([[0.0]])[0][0], 0.0, 0.0]


def _mujoco():
    return pytest.importorskip("mujoco")


def _plant(**kwargs):
    _mujoco()
    from robots.physics import MujocoPlant

    return MujocoPlant(**kwargs)


def _physics(name, **kwargs):
    _mujoco()
    import robots.physics

    return getattr(robots.physics, name)(**kwargs)


# ---------------------------------------------------------------------------------------------- the table
POSE = [
    case("PoseGMM-n_components-str", lambda f: gmrgp.PoseGMM("3"), T, "n_components"),
    case("PoseGMM-n_components-0", lambda f: gmrgp.PoseGMM(0), V, "n_components"),
    case("PoseGMM-fit-X-nan", lambda f: gmrgp.PoseGMM(2).fit(np.where(pose().rows == pose().rows[3, 2], np.nan,
                                                                       pose().rows), n_demos=4), V, "X"),
    case("PoseGMM-fit-X-text", lambda f: gmrgp.PoseGMM(2).fit("rows"), T, "X"),
    case("PoseGMM-fit-X-columns", lambda f: gmrgp.PoseGMM(2).fit(pose().rows[:, :5]), V, "X"),
    case("PoseGMM-fit-X-non-unit-quaternion", lambda f: gmrgp.PoseGMM(2).fit(
        np.hstack([pose().rows[:, :4], 2 * pose().rows[:, 4:]]), n_demos=4), V, "X"),
    case("PoseGMM-fit-n_demos-mismatch", lambda f: gmrgp.PoseGMM(2).fit(pose().rows, n_demos=7), V, "n_demos"),
    case("PoseGMM-from_params-mixture-type", lambda f: gmrgp.PoseGMM.from_params("mixture", None), T, "mixture"),
    case("PoseGMR-gmm-type", lambda f: gmrgp.PoseGMR(euclidean().gmm), T, "gmm"),
    case("PoseGMR-unfitted", lambda f: gmrgp.PoseGMR(gmrgp.PoseGMM(2)).predict([[0.5]]), NotFittedError, "fit"),
    case("PoseGMR-predict-x-text", lambda f: pose().gmr.predict("x"), T, "x"),
    case("PoseGMR-predict-x-nan", lambda f: pose().gmr.predict([[np.nan]]), V, "x"),
    case("PoseGMR-predict-x-columns", lambda f: pose().gmr.predict(np.zeros((3, 2))), V, "x"),
    case("PoseGMRGP-gmr-type", lambda f: gmrgp.PoseGMRGP(euclidean().gmr), T, "gmr"),
    case("PoseGMRGP-isotropic_noise-str", lambda f: gmrgp.PoseGMRGP(pose().gmr, isotropic_noise="yes"), T,
         "isotropic_noise"),
    case("PoseGMRGP-noise_variance-negative", lambda f: gmrgp.PoseGMRGP(pose().gmr, noise_variance=[-1.0, 1.0]), V,
         "noise_variance"),
    case("PoseGMRGP-noise_variance-size", lambda f: gmrgp.PoseGMRGP(pose().gmr, noise_variance=[1.0, 1.0, 1.0]), V,
         "noise_variance"),
    case("PoseGMRGP-noise_variance-nan", lambda f: gmrgp.PoseGMRGP(pose().gmr, noise_variance=[np.nan, 1.0]), V,
         "noise_variance"),
    case("PoseGMRGP-lengthscales-negative", lambda f: gmrgp.PoseGMRGP(pose().gmr, lengthscales=-0.3), V,
         "lengthscale"),
    case("PoseGMRGP-predict-x-text", lambda f: _pose_gp().predict("x"), T, "x"),
    case("PoseGMRGP-predict-x-inf", lambda f: _pose_gp().predict([[np.inf]]), V, "x"),
    case("PoseGMRGP-predict-full_cov-array", lambda f: _pose_gp().predict(pose().xs, full_cov=np.ones(3)), T,
         "full_cov"),
    case("PoseGMRGP-predict-include_noise-str", lambda f: _pose_gp().predict(pose().xs, include_noise="yes"), T,
         "include_noise"),
    case("PoseGMRGP-lml-eval_gradient-array", lambda f: _pose_gp().log_marginal_likelihood(
        pose().x, pose().y, eval_gradient=np.ones(2)), T, "eval_gradient"),
    case("PoseGMRGP-condition-rows-differ", lambda f: _pose_gp().condition(0.5, pose().y_via), V, "y_via",
         "x_via"),
    case("PoseGMRGP-condition-x_via-nan", lambda f: _pose_gp().condition([[np.nan]], pose().y_via[:1]), V,
         "x_via"),
    case("PoseGMRGP-condition-y_via-columns", lambda f: _pose_gp().condition(pose().x_via, pose().y_via[:, :6]), V,
         "y_via"),
    case("PoseGMRGP-condition-y_via-non-unit", lambda f: _pose_gp().condition(
        pose().x_via, np.hstack([pose().y_via[:, :3], 3 * pose().y_via[:, 3:]])), V, "y_via"),
    case("PoseGMRGP-condition-y_via-rows", lambda f: _pose_gp().condition(pose().x_via, pose().y_via[:1]), V,
         "y_via"),
    case("PoseGMRGP-condition-y_via-text", lambda f: _pose_gp().condition(pose().x_via, "poses"), T, "y_via"),
    case("PoseGMRGP-condition-via_variance-negative", lambda f: _pose_gp().condition(pose().x_via, pose().y_via,
                                                                                     -1.0), V, "via_variance"),
    case("PoseGMRGP-condition-via_variance-shape", lambda f: _pose_gp().condition(pose().x_via, pose().y_via,
                                                                                  np.ones((2, 7, 7))), V,
         "via_variance"),
    case("PoseGMRGP-condition-via_variance-nan", lambda f: _pose_gp().condition(pose().x_via, pose().y_via,
                                                                                [np.nan, 1.0]), V, "via_variance"),
    case("PoseGMRGP-condition_residuals-r_via-shape", lambda f: _pose_gp().condition_residuals(
        pose().x_via, np.zeros((2, 7)), 1e-4 * np.eye(6)[None].repeat(2, 0)), V, "r_via"),
    case("PoseGMRGP-sample-n_samples-0", lambda f: _pose_post().sample(pose().xs, 0), V, "n_samples"),
    case("PoseGMRGP-sample-random_state-str", lambda f: _pose_post().sample(pose().xs, 1, random_state="a"), T,
         "random_state"),
    case("PoseGMRGP-via_residuals-factor-negative", lambda f: _pose_post().via_residuals(factor=-1.0), V,
         "factor"),
    case("PoseGMRGP-via_residuals-factor-str", lambda f: _pose_post().via_residuals(factor="3"), T, "factor"),
    case("PoseGMRGP-via_residuals-factor-nan", lambda f: _pose_post().via_residuals(factor=np.nan), V, "factor"),
    case("PoseGMRGP-via_residuals-warn-str", lambda f: _pose_post().via_residuals(warn="no"), T, "warn"),
    case("PoseGMRGP-via_residuals-prior", lambda f: _pose_gp().via_residuals(), V, "via-points"),
    case("PoseGMRGP-replace_via_point-index-range", lambda f: _pose_post().replace_via_point(
        5, pose().x_more, pose().y_more), V, "index"),
    case("PoseGMRGP-replace_via_point-index-float", lambda f: _pose_post().replace_via_point(
        0.5, pose().x_more, pose().y_more), T, "index"),
    case("PoseGMRGP-fit-max_iter-0", lambda f: gmrgp.PoseGMRGP(pose().gmr).fit(pose().x, pose().y, max_iter=0), V,
         "max_iter"),
    case("PoseGMRGP-fit-y-non-unit", lambda f: gmrgp.PoseGMRGP(pose().gmr).fit(
        pose().x, np.hstack([pose().y[:, :3], 2 * pose().y[:, 3:]])), V, "y"),
    case("PoseGMRGP-fit-posterior", lambda f: _pose_post().fit(pose().x, pose().y), V, "fit"),
    case("PoseGMRGP-residuals-y-rows", lambda f: _pose_gp().residuals(pose().xs, pose().y[:2]), V, "y"),
    case("PoseChart-base-non-unit", lambda f: gmrgp.PoseChart(pose().gmr, [2.0, 0.0, 0.0, 0.0]), V, "base"),
    case("PoseChart-base-shape", lambda f: gmrgp.PoseChart(pose().gmr, [1.0, 0.0, 0.0]), V, "base"),
    case("PoseChart-model-type", lambda f: gmrgp.PoseChart("model", _unit_q()), T, "model"),
    case("PoseChart-around-model-type", lambda f: gmrgp.PoseChart.around("model", pose().xs), T, "model"),
    case("PoseChart-around-model-class", lambda f: gmrgp.PoseChart.around(gmrgp.PoseGMR, pose().xs), T, "model"),
    case("PoseChart-around-n_euclidean-str", lambda f: gmrgp.PoseChart.around(pose().gmr, pose().xs, "3"), T,
         "n_euclidean"),
    case("PoseChart-around-n_euclidean-wrong", lambda f: gmrgp.PoseChart.around(pose().gmr, pose().xs, 2), V,
         "n_euclidean"),
    case("PoseChart-around-x-nan", lambda f: gmrgp.PoseChart.around(pose().gmr, [[np.nan]]), V, "x"),
    case("PoseChart-to_pose-shape", lambda f: gmrgp.PoseChart(pose().gmr, _unit_q()).to_pose(np.zeros((2, 5))), V,
         "chart"),
    case("PoseChart-to_pose-text", lambda f: gmrgp.PoseChart(pose().gmr, _unit_q()).to_pose("chart"), T, "chart"),
]

TASK_FRAMES = [
    case("TaskFrames-A-text", lambda f: gmrgp.TaskFrames("A", np.zeros(2)), T, "A"),
    case("TaskFrames-A-singular", lambda f: gmrgp.TaskFrames(np.zeros((1, 2, 2)), np.zeros((1, 2))), V, "A[0]"),
    case("TaskFrames-A-nan", lambda f: gmrgp.TaskFrames(np.full((1, 2, 2), np.nan), np.zeros((1, 2))), V, "A"),
    case("TaskFrames-b-shape", lambda f: gmrgp.TaskFrames(np.eye(2)[None], np.zeros((1, 3))), V, "b"),
    case("TaskFrames-moved-rotation-shape", lambda f: frames().frames[0].moved(np.eye(3), np.zeros(2)), V,
         "rotation"),
    case("TaskFrames-moved-rotation-nan", lambda f: frames().frames[0].moved(np.full((2, 2), np.nan), np.zeros(2)),
         V, "rotation"),
    case("TaskFrames-moved-translation-text", lambda f: frames().frames[0].moved(np.eye(2), "t"), T, "translation"),
    case("TaskFrames-to_local-y-columns", lambda f: frames().frames[0].to_local(np.zeros((3, 3))), V, "y"),
    case("PoseTaskFrames-q-non-unit", lambda f: _pose_frames(q=np.tile([2.0, 0, 0, 0], (2, 1))), V, "q"),
    case("PoseTaskFrames-q-count", lambda f: _pose_frames(q=np.tile(_unit_q(), (3, 1))), V, "q"),
    case("PoseTaskFrames-q-nan", lambda f: _pose_frames(q=np.full((2, 4), np.nan)), V, "q"),
    case("PoseTaskFrames-R-singular", lambda f: _pose_frames(R=np.zeros((2, 3, 3))), V, "R[0]"),
    case("PoseTaskFrames-R-text", lambda f: _pose_frames(R="rotations"), T, "R"),
    case("PoseTaskFrames-R-nan", lambda f: _pose_frames(R=np.full((2, 3, 3), np.nan)), V, "R"),
    case("PoseTaskFrames-b-shape", lambda f: _pose_frames(b=np.zeros((2, 2))), V, "b"),
    case("PoseTaskFrames-moved-rotation-shape", lambda f: _pose_frames().moved(np.eye(2), np.zeros(3), _unit_q()),
         V, "rotation"),
    case("PoseTaskFrames-moved-translation-shape", lambda f: _pose_frames().moved(np.eye(3), np.zeros(2),
                                                                                  _unit_q()), V, "translation"),
    case("PoseTaskFrames-moved-quaternion-shape", lambda f: _pose_frames().moved(np.eye(3), np.zeros(3),
                                                                                 [1.0, 0.0, 0.0]), V, "quaternion"),
    case("PoseTaskFrames-moved-quaternion-stack", lambda f: _pose_frames().moved(np.eye(3), np.zeros(3),
                                                                                 np.tile(_unit_q(), (2, 1))), V,
         "quaternion"),
    case("PoseTaskFrames-moved-quaternion-non-unit", lambda f: _pose_frames().moved(np.eye(3), np.zeros(3),
                                                                                    [2.0, 0.0, 0.0, 0.0]), V,
         "quaternion"),
    case("PoseTaskFrames-moved-rotation-text", lambda f: _pose_frames().moved("R", np.zeros(3), _unit_q()), T,
         "rotation"),
    case("PoseTaskFrames-moved-translation-nan", lambda f: _pose_frames().moved(np.eye(3), [np.nan, 0, 0],
                                                                                _unit_q()), V, "translation"),
    case("PoseTaskFrames-to_local-y-columns", lambda f: _pose_frames().to_local(np.zeros((2, 6))), V, "y"),
    case("pose_frames_from_affine-frames-type", lambda f: gmrgp.pose_frames_from_affine("frames"), T, "frames"),
    case("pose_frames_from_affine-frames-size", lambda f: gmrgp.pose_frames_from_affine(frames().frames[0]), V,
         "frames"),
    case("pose_frames_from_affine-atol-str", lambda f: gmrgp.pose_frames_from_affine(
        gmrgp.TaskFrames(np.eye(7)[None], np.zeros((1, 7))), atol="1e-9"), T, "atol"),
    case("pose_frames_from_affine-atol-negative", lambda f: gmrgp.pose_frames_from_affine(
        gmrgp.TaskFrames(np.eye(7)[None], np.zeros((1, 7))), atol=-1.0), V, "atol"),
    case("TaskParameterizedGMRGP-predict-full_cov-array", lambda f: frames().tpgp.predict(
        frames().xs, frames().frames[0], full_cov=np.ones(2)), T, "full_cov"),
    case("TaskParameterizedGMM-fit-frames-count", lambda f: gmrgp.TaskParameterizedGMM(3).fit(
        frames().x, frames().y, frames().frames[:2]), V, "frames"),
    case("TaskParameterizedGMM-fit-frames-count-divides", lambda f: gmrgp.TaskParameterizedGMM(3).fit(
        frames().x[:90], frames().y[:90], frames().frames[:1]), V, "frames", "restarts"),
    case("TaskParameterizedGMM-fit-frames-type", lambda f: gmrgp.TaskParameterizedGMM(3).fit(
        frames().x, frames().y, frames().frames[0]), T, "frames"),
    case("TaskParameterizedGMM-fit-frames-entry", lambda f: gmrgp.TaskParameterizedGMM(3).fit(
        frames().x, frames().y, ["frame"] * 4), T, "frames[0]"),
    case("TaskParameterizedGMM-fit-y-nan", lambda f: gmrgp.TaskParameterizedGMM(3).fit(
        frames().x, np.where(frames().y > 1.5, np.nan, frames().y), frames().frames), V, "y"),
    case("TaskParameterizedGMM-frame_mixture-j-range", lambda f: frames().tpgmm.frame_mixture(5), V, "j"),
    case("TaskParameterizedGMM-gmr_at-frames-outputs", lambda f: frames().tpgmm.gmr_at(
        gmrgp.TaskFrames(np.eye(3)[None].repeat(2, 0), np.zeros((2, 3)))), V, "frames"),
    case("TaskParameterizedGMRGP-fit-frames-count", lambda f: gmrgp.TaskParameterizedGMRGP(frames().tpgmm).fit(
        frames().x, frames().y, frames().frames[:2]), V, "frames"),
    case("TaskParameterizedGMRGP-predict-frames-type", lambda f: frames().tpgp.predict(frames().xs, "frames"), T,
         "frames"),
    case("TaskParameterizedGMRGP-predict-frames-count", lambda f: frames().tpgp.predict(
        frames().xs, gmrgp.TaskFrames(np.eye(2)[None], np.zeros((1, 2)))), V, "frames"),
    case("TaskParameterizedGMRGP-condition-y_via-columns", lambda f: frames().tpgp.condition(
        frames().x_via, np.zeros((1, 3)), frames=frames().frames[0]), V, "y_via"),
    case("TaskParameterizedGMRGP-frame_gp-j-str", lambda f: frames().tpgp.frame_gp("0"), T, "j"),
    case("TaskParameterizedGMRGP-unfitted", lambda f: gmrgp.TaskParameterizedGMRGP(frames().tpgmm).predict(
        frames().xs, frames().frames[0]), NotFittedError, "fit"),
    case("TaskParameterizedPoseGMR-fit-frames-count", lambda f: gmrgp.TaskParameterizedPoseGMR(2).fit(
        frames().pose_rows[:, :1], frames().pose_rows[:, 1:], frames().pose_frames[:2]), V, "frames"),
    case("TaskParameterizedPoseGMR-fit-frames-type", lambda f: gmrgp.TaskParameterizedPoseGMR(2).fit(
        frames().pose_rows[:, :1], frames().pose_rows[:, 1:], frames().frames), T, "frames"),
    case("TaskParameterizedPoseGMR-fit-x-nan", lambda f: gmrgp.TaskParameterizedPoseGMR(2).fit(
        np.full((120, 1), np.nan), frames().pose_rows[:, 1:], frames().pose_frames), V, "x"),
    case("TaskParameterizedPoseGMR-predict-frames-type", lambda f: frames().tppose.predict(
        frames().xs, frames().frames[0]), T, "frames"),
    case("TaskParameterizedPoseGMR-predict-frames-count", lambda f: frames().tppose.predict(
        frames().xs, _pose_frames(R=np.eye(3)[None], b=np.zeros((1, 3)), q=_unit_q()[None])), V, "frames"),
    case("TaskParameterizedPoseGMR-unfitted", lambda f: gmrgp.TaskParameterizedPoseGMR(2).predict(
        frames().xs, frames().pose_frames[0]), NotFittedError, "fit"),
]

READERS = [
    case("read_struct_demos-path-type", lambda f: gmrgp.read_struct_demos(3), T, "path"),
    case("read_struct_demos-missing", lambda f: gmrgp.read_struct_demos(f.dir / "nope.mat"), DemoFileError,
         "nope.mat"),
    case("read_struct_demos-directory", lambda f: gmrgp.read_struct_demos(f.dir), DemoFileError, "directory"),
    case("read_struct_demos-truncated", lambda f: gmrgp.read_struct_demos(f.struct_trunc), DemoFileError,
         "struct_trunc.mat"),
    case("read_struct_demos-not-mat", lambda f: gmrgp.read_struct_demos(f.not_mat), DemoFileError, "not_mat.mat"),
    case("read_struct_demos-empty-file", lambda f: gmrgp.read_struct_demos(f.empty_mat), DemoFileError,
         "empty.mat"),
    case("read_struct_demos-text-field", lambda f: gmrgp.read_struct_demos(f.struct_text), DemoFileError,
         "struct_text.mat[s(2).Data0]", "text"),
    case("read_struct_demos-nan", lambda f: gmrgp.read_struct_demos(f.struct_nan), DemoFileError,
         "struct_nan.mat[s(2).Data0]", "row 4, column 6"),
    case("read_struct_demos-rows", lambda f: gmrgp.read_struct_demos(f.struct_rows), DemoFileError,
         "struct_rows.mat[s(1).Data0]", "8 rows"),
    case("read_struct_demos-time-decreasing", lambda f: gmrgp.read_struct_demos(f.struct_time), DemoFileError,
         "struct_time.mat[s(1).Data0]", "does not increase"),
    case("read_struct_demos-variable", lambda f: gmrgp.read_struct_demos(f.struct_ok, variable="demos"),
         DemoFileError, "struct_ok.mat", "'demos'"),
    case("read_struct_demos-field", lambda f: gmrgp.read_struct_demos(f.struct_ok, field="Data1"), DemoFileError,
         "struct_ok.mat", "'Data1'"),
    case("read_struct_demos-variable-type", lambda f: gmrgp.read_struct_demos(f.struct_ok, variable=1), T,
         "variable"),
    case("read_struct_demos-field-type", lambda f: gmrgp.read_struct_demos(f.struct_ok, field=None), T, "field"),
    case("read_struct_demos-time_row-range", lambda f: gmrgp.read_struct_demos(f.struct_ok, time_row=8), V,
         "time_row"),
    case("read_struct_demos-time_row-negative-range", lambda f: gmrgp.read_struct_demos(f.struct_ok, time_row=-9),
         V, "time_row"),
    case("read_struct_demos-time_row-float", lambda f: gmrgp.read_struct_demos(f.struct_ok, time_row=0.5), T,
         "time_row"),
    case("read_struct_demos-time_row-bool", lambda f: gmrgp.read_struct_demos(f.struct_ok, time_row=True), T,
         "time_row"),
    case("read_struct_demos-output_names-str", lambda f: gmrgp.read_struct_demos(f.struct_ok, output_names="xyz"),
         T, "output_names"),
    case("read_struct_demos-output_names-ints", lambda f: gmrgp.read_struct_demos(f.struct_ok,
                                                                                 output_names=list(range(7))), T,
         "output_names"),
    case("read_struct_demos-output_names-repeated", lambda f: gmrgp.read_struct_demos(
        f.struct_ok, output_names=["x"] * 7), V, "output_names"),
    case("read_task_demos-path-type", lambda f: gmrgp.read_task_demos(None), T, "path"),
    case("read_task_demos-missing", lambda f: gmrgp.read_task_demos(f.dir / "nope.mat"), DemoFileError,
         "nope.mat"),
    case("read_task_demos-truncated", lambda f: gmrgp.read_task_demos(f.task_trunc), DemoFileError,
         "task_trunc.mat"),
    case("read_task_demos-not-mat", lambda f: gmrgp.read_task_demos(f.not_mat), DemoFileError, "not_mat.mat"),
    case("read_task_demos-struct-missing", lambda f: gmrgp.read_task_demos(f.task_ok, struct="demos"),
         DemoFileError, "task_ok.mat", "'demos'"),
    case("read_task_demos-data-missing", lambda f: gmrgp.read_task_demos(f.task_ok, data="Data1"), DemoFileError,
         "task_ok.mat[s(1)]", "'Data1'"),
    case("read_task_demos-text", lambda f: gmrgp.read_task_demos(f.task_text), DemoFileError,
         "task_text.mat[s(3).Data0]", "text"),
    case("read_task_demos-frame-nan", lambda f: gmrgp.read_task_demos(f.task_nan), DemoFileError,
         "task_nan.mat[s(2).p(2).A]", "row 3, column 3"),
    case("read_task_demos-data-nan", lambda f: gmrgp.read_task_demos(f.task_data_nan), DemoFileError,
         "task_data_nan.mat[s(1).Data0]", "non-finite"),
    case("read_task_demos-no-p", lambda f: gmrgp.read_task_demos(f.task_no_p), DemoFileError,
         "task_no_p.mat[s(1)]", "'p'"),
    case("read_task_demos-p-not-struct", lambda f: gmrgp.read_task_demos(f.task_p_plain), DemoFileError,
         "task_p_plain.mat[s(1).p]", "'A' and 'b'"),
    case("read_task_demos-A-small", lambda f: gmrgp.read_task_demos(f.task_small_a), DemoFileError,
         "task_small_a.mat[s(1).p(1).A]", "4 rows"),
    case("read_task_demos-b-size", lambda f: gmrgp.read_task_demos(f.task_b_size), DemoFileError,
         "task_b_size.mat[s(1).p(1).b]", "4 values"),
    case("read_task_demos-mixes-time", lambda f: gmrgp.read_task_demos(f.task_mix), DemoFileError,
         "task_mix.mat[s(1).p(1).A]", "mixes"),
    case("read_task_demos-moves-time", lambda f: gmrgp.read_task_demos(f.task_time), DemoFileError,
         "task_time.mat[s(1).p(1)]", "input rows"),
    case("read_task_demos-singular", lambda f: gmrgp.read_task_demos(f.task_singular), DemoFileError,
         "task_singular.mat[s(1).p]", "singular"),
    case("read_task_demos-frame-count", lambda f: gmrgp.read_task_demos(f.task_count), DemoFileError,
         "task_count.mat[s(3).p]", "same frames"),
    case("read_task_demos-data-rows", lambda f: gmrgp.read_task_demos(f.task_rows), DemoFileError,
         "task_rows.mat[s(1).Data0]", "need 4"),
    case("read_task_demos-output_rows-out-of-data", lambda f: gmrgp.read_task_demos(f.task_ok,
                                                                                   output_rows=(1, 2, 9)),
         DemoFileError, "task_ok.mat[s(1).Data0]", "output_rows"),
    case("read_task_demos-output_rows-str", lambda f: gmrgp.read_task_demos(f.task_ok, output_rows="123"), T,
         "output_rows"),
    case("read_task_demos-output_rows-float", lambda f: gmrgp.read_task_demos(f.task_ok, output_rows=(1.0, 2)), T,
         "output_rows"),
    case("read_task_demos-input_rows-negative", lambda f: gmrgp.read_task_demos(f.task_ok, input_rows=(-1,)), V,
         "input_rows"),
    case("read_task_demos-rows-shared", lambda f: gmrgp.read_task_demos(f.task_ok, input_rows=(1,)), V,
         "input_rows", "output_rows"),
    case("read_task_demos-output_rows-empty", lambda f: gmrgp.read_task_demos(f.task_ok, output_rows=()), V,
         "output_rows"),
    case("read_task_demos-struct-type", lambda f: gmrgp.read_task_demos(f.task_ok, struct=["s"]), T, "struct"),
]

PLAN_FILES = [
    case("read_plan_file-path-type", lambda f: read_plan_file(3), T, "path"),
    case("read_plan_file-extension", lambda f: read_plan_file(f.dir / "plan.txt"), V, "plan.txt"),
    case("read_plan_file-missing", lambda f: read_plan_file(f.dir / "nope.csv"), FileNotFoundError, "nope.csv"),
    case("csv-cut-at-a-row", lambda f: read_plan_file(f.csv_cut_rows), PlanFileError, "cut_rows.csv", "n_samples"),
    case("csv-cut-mid-row", lambda f: read_plan_file(f.csv_cut_mid), PlanFileError, "cut_mid.csv", "line"),
    case("csv-edited-value", lambda f: read_plan_file(f.csv_edited), PlanFileError, "edited.csv", "checksum"),
    case("csv-rows-added", lambda f: read_plan_file(f.csv_rows_added), PlanFileError, "rows_added.csv",
         "n_samples"),
    case("csv-version-fields-disagree", lambda f: read_plan_file(f.csv_versions), PlanFileError, "versions.csv",
         "disagree"),
    case("csv-future-version", lambda f: read_plan_file(f.csv_future), PlanFileError, "future.csv", "version 3"),
    case("csv-meta-not-json", lambda f: read_plan_file(f.csv_json), PlanFileError, "json.csv", "JSON"),
    case("csv-text-cell", lambda f: read_plan_file(f.csv_text), PlanFileError, "text.csv", "line 6",
         "not a number"),
    case("csv-other-format", lambda f: read_plan_file(f.csv_magic), PlanFileError, "magic.csv", "not a gmrgp plan"),
    case("csv-seal-removed", lambda f: read_plan_file(f.csv_no_seal), PlanFileError, "no_seal.csv", "sha256"),
    case("csv-blank-line-inside", lambda f: read_plan_file(f.csv_blank), PlanFileError, "blank.csv", "line 9"),
    case("csv-not-utf8", lambda f: read_plan_file(_binary_csv(f)), PlanFileError, "binary.csv"),
    case("npz-truncated", lambda f: read_plan_file(f.npz_trunc), PlanFileError, "trunc.npz", "truncated"),
    case("npz-edited-array", lambda f: read_plan_file(f.npz_edited), PlanFileError, "edited.npz", "checksum"),
    case("npz-rows-removed", lambda f: read_plan_file(f.npz_rows), PlanFileError, "rows.npz", "n_samples"),
    case("npz-array-missing", lambda f: read_plan_file(f.npz_missing), PlanFileError, "missing.npz", "damping"),
    case("npz-future-version", lambda f: read_plan_file(f.npz_future), PlanFileError, "future.npz", "version 3"),
    case("npz-meta-not-a-string", lambda f: read_plan_file(f.npz_meta_array), PlanFileError, "meta_array.npz",
         "meta"),
    case("npz-text-array", lambda f: read_plan_file(f.npz_text_t), PlanFileError, "text_t.npz", "'t'"),
    case("npz-not-a-zip", lambda f: read_plan_file(f.npz_not_zip), PlanFileError, "not_zip.npz"),
    case("npz-pickled", lambda f: read_plan_file(f.npz_pickled), PlanFileError, "pickled.npz", "pickled"),
    case("write_plan_file-plan-type", lambda f: write_plan_file("plan", f.dir / "w.csv"), T, "plan"),
    case("write_plan_file-path-type", lambda f: write_plan_file(f.plan, 3), T, "path"),
    case("write_plan_file-extension", lambda f: write_plan_file(f.plan, f.dir / "w.txt"), V, "w.txt"),
    case("write_plan_file-meta-not-json", lambda f: write_plan_file(
        PlanFile(*_fields(f.plan, meta={"rate": object()})), f.dir / "w.csv"), V, "meta"),
    case("write_plan_file-stiffness-nan", lambda f: write_plan_file(
        PlanFile(*_fields(f.plan, stiffness=np.full((20, 3, 3), np.nan))), f.dir / "w.npz"), PlanFileError,
        "stiffness"),
    case("write_plan_file-pose-shape", lambda f: write_plan_file(PlanFile(*_fields(f.plan, pose=np.zeros((20, 2)))),
                                                                 f.dir / "w.npz"), PlanFileError, "pose"),
    case("write_plan_file-unwritable", lambda f: write_plan_file(f.plan, "/proc/gmrgp-no-such-dir/w.csv"), OSError,
         "/proc/gmrgp-no-such-dir/w.csv"),
    case("plan_file-plan-type", lambda f: plan_file("plan"), T, "plan"),
    case("plan_file-rate-negative", lambda f: plan_file(_hold(), rate=-1.0), V, "rate"),
    case("plan_file-rate-nan", lambda f: plan_file(_hold(), rate=np.nan), V, "rate"),
    case("plan_file-rate-str", lambda f: plan_file(_hold(), rate="1000"), T, "rate"),
    case("plan_file-inertia-shape", lambda f: plan_file(_hold(), inertia=np.eye(2)), V, "inertia"),
    case("plan_file-inertia-str", lambda f: plan_file(_hold(), inertia="3 kg"), T, "inertia"),
    case("plan_file-inertia-object", lambda f: plan_file(_hold(), inertia=object()), T, "inertia"),
    case("plan_file-rate-huge", lambda f: plan_file(_hold(), rate=1e300), V, "rate", "duration"),
    case("write_plan_file-meta-type", lambda f: write_plan_file(PlanFile(*_fields(f.plan, meta=[1])), f.dir / "w.csv"),
         T, "plan.meta"),
    case("write_plan_file-pose_names-type", lambda f: write_plan_file(PlanFile(*_fields(f.plan, pose_names=3)),
                                                                      f.dir / "w.csv"), T, "plan.pose_names"),
    case("write_plan_file-unit-type", lambda f: write_plan_file(PlanFile(*_fields(f.plan, stiffness_unit=np.ones(2))),
                                                                f.dir / "w.csv"), T, "plan.stiffness_unit"),
    case("write_plan_file-t-text", lambda f: write_plan_file(PlanFile(*_fields(f.plan, t="0..1 s")), f.dir / "w.csv"),
         T, "plan.t"),
    case("plan_file-inertia-negative", lambda f: plan_file(_hold(), inertia=-2.0), V, "inertia"),
    case("plan_file-inertia-indefinite", lambda f: plan_file(_hold(), inertia=-np.eye(3)), V, "inertia"),
    case("plan_file-duration-zero", lambda f: plan_file(_hold(), duration=0.0), V, "duration"),
    case("plan_file-frame-type", lambda f: plan_file(_hold(), frame=3), T, "frame"),
]


def _fields(plan: PlanFile, **changes):
    d = {"t": plan.t, "pose": plan.pose, "stiffness": plan.stiffness, "damping": plan.damping,
         "pose_names": plan.pose_names, "stiffness_unit": plan.stiffness_unit, "damping_unit": plan.damping_unit,
         "meta": plan.meta}
    d.update(changes)
    return list(d.values())


def _binary_csv(f) -> Path:
    path = f.dir / "binary.csv"
    path.write_bytes(b"# gmrgp-plan\n# \xff\xfe\x00{}\n")
    return path


MODEL_FILES = [
    case("load-pose-model-truncated", lambda f: gmrgp.load(f.pose_model_cut), gmrgp.ModelFileError, "pose_gp_cut.npz",
         "truncated"),
    case("load-pose-model-nan", lambda f: gmrgp.load(f.pose_model_nan), gmrgp.ModelFileError, "pose_gp_nan.npz"),
    case("load-pose-model-non-unit", lambda f: gmrgp.load(f.pose_model_unit), gmrgp.ModelFileError,
         "pose_gp_unit.npz"),
    case("load-pose-model-via-shape", lambda f: gmrgp.load(f.pose_model_via), gmrgp.ModelFileError,
         "pose_gp_via.npz"),
    case("load-tp-model-noise-shape", lambda f: gmrgp.load(f.tp_model_noise), gmrgp.ModelFileError,
         "tp_gp_noise.npz"),
    case("load-tp-model-covariances", lambda f: gmrgp.load(f.tp_model_cov), gmrgp.ModelFileError, "tp_gp_cov.npz"),
]

TRANSFORMS = [
    case("Transformed-model-without-predict", lambda f: gmrgp.Transformed(object(), np.eye(2)).predict([[0.5]]), T,
         "model"),
    case("Transformed-rotation-shape", lambda f: gmrgp.Transformed(_transformed().model, np.eye(3)).predict([[0.5]]),
         V, "rotation"),
    case("Transformed-rotation-reflection", lambda f: gmrgp.Transformed(_transformed().model,
                                                                        np.diag([1.0, -1.0])).predict([[0.5]]), V,
         "rotation"),
    case("Transformed-rotation-nan", lambda f: gmrgp.Transformed(_transformed().model,
                                                                 np.full((2, 2), np.nan)).predict([[0.5]]), V,
         "rotation"),
    case("Transformed-rotation-text", lambda f: gmrgp.Transformed(_transformed().model, "R").predict([[0.5]]), T,
         "rotation"),
    case("Transformed-translation-size", lambda f: gmrgp.Transformed(_transformed().model, None,
                                                                     [0.0, 0.0, 0.0]).predict([[0.5]]), V,
         "translation"),
    case("Transformed-translation-nan", lambda f: gmrgp.Transformed(_transformed().model, None,
                                                                    [np.nan, 0.0]).predict([[0.5]]), V,
         "translation"),
    case("Transformed-condition-via_variance-blocks", lambda f: _transformed().condition(
        euclidean().x_via, euclidean().y_via, np.ones((2, 3, 3))), V, "via_variance"),
    case("Transformed-condition-via_variance-count", lambda f: _transformed().condition(
        euclidean().x_via, euclidean().y_via, np.ones((3, 2, 2))), V, "via_variance"),
    case("Transformed-condition-via_variance-4d", lambda f: _transformed().condition(
        euclidean().x_via, euclidean().y_via, np.ones((2, 2, 2, 1))), V, "via_variance"),
    case("Transformed-condition-via_variance-per-point", lambda f: _transformed().condition(
        euclidean().x_via, euclidean().y_via, [1e-3, 1e-3, 1e-3]), V, "via_variance"),
    case("Transformed-condition-via_variance-text", lambda f: _transformed().condition(
        euclidean().x_via, euclidean().y_via, "small"), T, "via_variance"),
    case("Transformed-condition-y_via-columns", lambda f: _transformed().condition(
        euclidean().x_via, np.zeros((2, 3))), V, "y_via"),
    case("Transformed-condition-y_via-text", lambda f: _transformed().condition(euclidean().x_via, "y"), T,
         "y_via"),
    case("Transformed-condition-x_via-nan", lambda f: _transformed().condition([[np.nan], [0.5]],
                                                                               euclidean().y_via), V, "x_via"),
    case("transform_plan-plan-type", lambda f: ROBOTS.transform_plan("plan"), T, "plan"),
    case("transform_plan-rotation-reflection", lambda f: ROBOTS.transform_plan(_hold(), np.diag([1.0, 1.0, -1.0])),
         V, "rotation"),
    case("transform_plan-rotation-shape", lambda f: ROBOTS.transform_plan(_hold(), np.eye(2)), V, "rotation"),
    case("transform_plan-translation-shape", lambda f: ROBOTS.transform_plan(_hold(), None, [0.1, 0.2]), V,
         "translation"),
    case("transform_plan-translation-nan", lambda f: ROBOTS.transform_plan(_hold(), None, [np.nan, 0, 0]), V,
         "translation"),
]

REACH = [
    case("check_reach-empty", lambda f: ROBOTS.check_reach(_panda(), np.zeros((0, 3))), V, "positions"),
    case("check_reach-empty-list", lambda f: ROBOTS.check_reach(_panda(), []), V, "positions"),
    case("check_reach-panda-type", lambda f: ROBOTS.check_reach("panda", [[0.4, 0, 0.3]]), T, "panda"),
    case("check_reach-positions-shape", lambda f: ROBOTS.check_reach(_panda(), [[0.4, 0.0]]), V, "positions"),
    case("check_reach-positions-nan", lambda f: ROBOTS.check_reach(_panda(), [[np.nan, 0.0, 0.3]]), V,
         "positions"),
    case("check_reach-positions-text", lambda f: ROBOTS.check_reach(_panda(), "path"), T, "positions"),
    case("check_reach-rotation-reflection", lambda f: ROBOTS.check_reach(_panda(), [[0.4, 0, 0.3]],
                                                                         -np.eye(3)), V, "rotation"),
    case("check_reach-singularity_threshold-negative", lambda f: ROBOTS.check_reach(
        _panda(), [[0.4, 0, 0.3]], singularity_threshold=-1.0), V, "singularity_threshold"),
    case("check_reach-margin-nan", lambda f: ROBOTS.check_reach(_panda(), [[0.4, 0, 0.3]], margin=np.nan), V,
         "margin"),
    case("check_reach-q0-size", lambda f: ROBOTS.check_reach(_panda(), [[0.4, 0, 0.3]], q0=np.zeros(6)), V, "q0"),
    case("check_reach-restarts-negative", lambda f: ROBOTS.check_reach(_panda(), [[0.4, 0, 0.3]], restarts=-1), V,
         "restarts"),
    case("check_reach-restarts-float", lambda f: ROBOTS.check_reach(_panda(), [[0.4, 0, 0.3]], restarts=1.5), T,
         "restarts"),
    case("vertical_workspace-empty", lambda f: __import__("robots.workspace").workspace.vertical_workspace(
        _panda(), [], [0.0], [0.3]), V, "x"),
    case("vertical_workspace-text", lambda f: __import__("robots.workspace").workspace.vertical_workspace(
        _panda(), [0.4], "y", [0.3]), T, "y"),
    case("vertical_workspace-nan", lambda f: __import__("robots.workspace").workspace.vertical_workspace(
        _panda(), [0.4], [0.0], [np.nan]), V, "z"),
    case("vertical_workspace-panda-type", lambda f: __import__("robots.workspace").workspace.vertical_workspace(
        "panda", [0.4], [0.0], [0.3]), T, "panda"),
]

PLANT = [
    case("MujocoPlant-panda-type", lambda f: _plant(panda="panda"), T, "panda"),
    case("MujocoPlant-scene-type", lambda f: _plant(panda=_panda(), scene="scene"), T, "scene"),
    case("MujocoPlant-bore-type", lambda f: _plant(panda=_panda(), bore=5e-4), T, "bore"),
    case("MujocoPlant-contact-type", lambda f: _plant(panda=_panda(), contact="soft"), T, "contact"),
    case("MujocoPlant-extras-type", lambda f: _plant(panda=_panda(), extras=None), T, "extras"),
    case("MujocoPlant-free_peg-type", lambda f: _plant(panda=None, free_peg="peg"), T, "free_peg"),
    case("MujocoPlant-neither", lambda f: _plant(panda=None), V, "panda", "free_peg"),
    case("Bore-clearance-negative", lambda f: _physics("Bore", clearance=-1e-3), V, "clearance"),
    case("Bore-clearance-nan", lambda f: _physics("Bore", clearance=np.nan), V, "clearance"),
    case("Bore-chamfer_angle_deg-90", lambda f: _physics("Bore", chamfer_angle_deg=90.0), V, "chamfer_angle_deg"),
    case("Bore-clearance-str", lambda f: _physics("Bore", clearance="0.5 mm"), T, "clearance"),
    case("ContactModel-timestep-0", lambda f: _physics("ContactModel", timestep=0.0), V, "timestep"),
    case("ContactModel-friction-negative", lambda f: _physics("ContactModel", friction=-0.1), V, "friction"),
    case("ContactModel-integrator", lambda f: _physics("ContactModel", integrator="leapfrog"), V, "integrator"),
    case("PlantExtras-joint_damping-size", lambda f: _physics("PlantExtras", joint_damping=np.ones(3)), V,
         "joint_damping"),
    case("PlantExtras-joint_damping-str", lambda f: _physics("PlantExtras", joint_damping="0.5"), T,
         "joint_damping"),
    case("PlantExtras-frictionloss-object", lambda f: _physics("PlantExtras", frictionloss=object()), T,
         "frictionloss"),
    case("PlantExtras-armature-negative", lambda f: _physics("PlantExtras", armature=-1.0), V, "armature"),
    case("FreePeg-tip-shape", lambda f: _physics("FreePeg", tip=[0.0, 0.0]), V, "tip"),
    case("FreePeg-mass-zero", lambda f: _physics("FreePeg", tip=[0.5, 0.0, 0.1], mass=0.0), V, "mass"),
    case("simulate-plant-unknown", lambda f: ROBOTS.simulate(_panda(), _hold(), plant="bullet"), V, "plant"),
    case("simulate-plant-type", lambda f: ROBOTS.simulate(_panda(), _hold(), plant=3), T, "plant"),
    case("simulate-plant-free-peg", lambda f: ROBOTS.simulate(_panda(), _hold(), plant=_plant(
        panda=None, free_peg=_physics("FreePeg", tip=[0.5, 0.0, 0.1]))), V, "plant"),
    case("simulate-plant-control_dt", lambda f: ROBOTS.simulate(_panda(), _hold(), plant="mujoco",
                                                                control_dt=7.5e-4), V, "control_dt"),
    case("simulate-start-in-the-table", lambda f: ROBOTS.simulate(_panda(), _hold((0.45, 0.0, -0.05)),
                                                                  plant=_plant(panda=_panda())),
         ROBOTS.PenetrationError, "peg", "table", "50.0 mm"),
    case("simulate-start-in-the-box", lambda f: ROBOTS.simulate(
        _panda(), _hold(robots.peg.task.new_situation_scene().obstacle.center),
        plant=_plant(panda=_panda(), scene=robots.peg.task.new_situation_scene())), ROBOTS.PenetrationError, "box"),
]

REPLANNER = [
    case("RecedingPlanner-model-class", lambda f: control.RecedingPlanner(gmrgp.GMRGP, np.linspace(0, 1, 11)), T,
         "model", "class"),
    case("RecedingPlanner-update-prior-class", lambda f: _planner().update(
        0.2, _state(), euclidean().x_via, euclidean().y_via, prior=gmrgp.GMRGP), T, "prior", "GMRGP"),
    case("RecedingPlanner-update-prior-str", lambda f: _planner().update(
        0.2, _state(), euclidean().x_via, euclidean().y_via, prior="gp"), T, "prior"),
    case("RecedingPlanner-update-prior-object", lambda f: _planner().update(
        0.2, _state(), euclidean().x_via, euclidean().y_via, prior=object()), T, "prior"),
    case("RecedingPlanner-update-prior-class-at-the-end", lambda f: _planner().update(
        1.0, _state(), prior=gmrgp.PoseGMRGP), T, "prior"),
    case("RecedingPlanner-update-prior-unfitted", lambda f: _planner().update(
        0.2, _state(), euclidean().x_via, euclidean().y_via, prior=gmrgp.TaskParameterizedGMRGP(frames().tpgmm)),
        T, "prior", "frames", "at_frames"),
]

CASES = POSE + TASK_FRAMES + READERS + PLAN_FILES + MODEL_FILES + TRANSFORMS + REACH + PLANT + REPLANNER


@pytest.mark.parametrize("call, exc, names", CASES)
def test_bad_input_raises_the_named_error_naming_the_argument_or_file(files, call, exc, names):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # EM with few iterations in some cases: not the point
        warnings.simplefilter("ignore", gmrgp.BoundWarning)
        with pytest.raises(Exception) as info:
            call(files)
    err = info.value
    assert not isinstance(err, RAW) or isinstance(err, exc), f"a raw {type(err).__name__}: {err}"
    assert isinstance(err, exc), f"expected {exc.__name__}, got {type(err).__name__}: {err}"
    if exc is ValueError or issubclass(exc, ValueError):  # a wrong value is never reported as a wrong type
        assert not isinstance(err, TypeError)
    for name in names:
        assert name in str(err), f"the message does not name {name!r}: {err}"


# ---------------------------------------------------------------------------------------------- what still works
def test_plan_files_read_back_exactly_and_version_1_files_still_read(files, tmp_path):
    """A written plan reads back bit for bit in both formats; a version 1 file (two version fields, no row count,
    no checksum), as 0.1 wrote it, still reads; a plan that was read writes again with a fresh seal."""
    for path in (files.csv, files.npz):
        back = read_plan_file(path)
        for a, b in zip((back.t, back.pose, back.stiffness, back.damping),
                        (files.plan.t, files.plan.pose, files.plan.stiffness, files.plan.damping)):
            np.testing.assert_array_equal(a, b)
        assert back.meta["version"] == 2 and back.meta["n_samples"] == 20
    lines = _csv_lines(files.csv)
    meta = {k: v for k, v in json.loads(lines[1][1:]).items() if k not in ("n_samples", "sha256")}
    old = _write_lines(tmp_path / "old.csv", ["# gmrgp-plan version 1", "# " + json.dumps({**meta, "version": 1})]
                       + lines[2:])
    np.testing.assert_array_equal(read_plan_file(old).stiffness, files.plan.stiffness)
    old_npz = _npz_with(files.npz, tmp_path / "old.npz", meta=np.array(json.dumps({**meta, "version": 1})))
    np.testing.assert_array_equal(read_plan_file(old_npz).pose, files.plan.pose)
    again = tmp_path / "again.csv"
    write_plan_file(read_plan_file(old), again)  # a version-1 plan rewritten: version 2, sealed
    assert read_plan_file(again).meta["version"] == 2
    cut = _write_lines(tmp_path / "old_cut.csv", _csv_lines(old)[:-2])  # version 1 cannot tell: it has no seal
    assert read_plan_file(cut).t.size == 18


def test_read_struct_demos_negative_time_row_counts_from_the_end(files, tmp_path):
    """time_row=-1 is the last row, as in Python, and it is never kept as an output."""
    from scipy.io import savemat

    m = _pose_matrix()
    s = np.zeros((1, 2), dtype=[("Data0", object)])
    for i in range(2):
        s[0, i]["Data0"] = np.vstack([m[1:], m[:1]])  # time last
    path = tmp_path / "time_last.mat"
    savemat(path, {"s": s})
    last = gmrgp.read_struct_demos(path, time_row=-1)
    first = gmrgp.read_struct_demos(files.struct_ok, time_row=0)
    np.testing.assert_array_equal(last.times[0], m[0])
    np.testing.assert_array_equal(last.demos[0], first.demos[0])
    assert last.demos[0].shape == (20, 7)


def test_read_task_demos_reads_the_frames_it_is_given(files):
    demos = gmrgp.read_task_demos(files.task_ok)
    assert len(demos) == 3 and demos.frames[1].n_frames == 2
    np.testing.assert_array_equal(demos.y[1], _task_data(1)[1:].T)
    np.testing.assert_array_equal(demos.frames[0].b[1], [0.1, 0.2, 0.3])


def test_frames_matching_the_time_restarts_still_fit():
    """The count check reads the time: the right frames fit as before, a time without restarts is split evenly."""
    f = frames()
    tp = gmrgp.TaskParameterizedGMM(3, max_iter=30)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        tp.fit(f.x, f.y, f.frames)
        assert tp.is_fitted
        increasing = np.linspace(0.0, 1.0, f.x.shape[0])[:, None]  # one clock for all: nothing to check against
        gmrgp.TaskParameterizedGMM(3, max_iter=5).fit(increasing, f.y, f.frames)


def test_a_run_thrown_by_the_contact_solver_warns_with_the_time_and_the_bodies(monkeypatch):
    """The issue's run: a plan starting 5 cm inside the table. Before the check it returned a finite log without a
    word (146 kN, 30 rad/s); now it is refused before running, and when started anyway (the start check off) the
    SimulationWarning names the time and the bodies, and log.summary() holds the numbers."""
    _mujoco()
    import robots.sanity as sanity
    import robots.simulation as simulation

    plan = _hold((0.45, 0.0, -0.05), 0.2)
    with pytest.raises(ROBOTS.PenetrationError, match="50.0 mm inside 'table'"):
        ROBOTS.simulate(_panda(), plan, plant="mujoco")
    monkeypatch.setattr(simulation, "check_start", lambda plant, data: None)  # started anyway
    with pytest.warns(ROBOTS.SimulationWarning) as record:
        log = ROBOTS.simulate(_panda(), plan, plant="mujoco")
    messages = [str(w.message) for w in record]
    assert any("kN between peg / table at t = " in m for m in messages)
    assert any("rad/s at t = " in m and "joint" in m for m in messages)
    s = log.summary()
    assert s["max_contact_force_N"] > max(1e5, sanity.CONTACT_FORCE_WARN_N) and s["max_contact_pair"] == "peg / table"
    assert s["max_joint_speed_rad_s"] > max(20.0, sanity.JOINT_SPEED_WARN_RAD_S)
    assert s["physical_warnings"] == sanity.physical_warnings(log) and len(s["physical_warnings"]) == 2
    # the log's own numbers: the largest force of the contact log, the largest joint speed of log.dq
    forces = np.linalg.norm(log.contacts.force("peg", "table"), axis=1)
    assert s["max_contact_force_N"] == pytest.approx(forces.max())
    assert s["max_joint_speed_rad_s"] == pytest.approx(np.abs(log.dq).max())


def test_a_sane_physical_run_passes_the_checks_silently():
    """Pressing the peg 5 mm into the table from above (tests/test_physics.py's balance run, shorter): a contact
    of a few newtons, no warning, the checks' numbers in the summary and below their thresholds."""
    _mujoco()
    import robots.sanity as sanity

    panda = _panda()
    scene = robots.peg.task.new_situation_scene(obstacle_xy=None, hole_offset=[0.0, 0.4, -0.2])
    q0 = panda.inverse_kinematics([0.45, 0.0, 0.002], panda.vertical_rotation, panda.q_home)
    with warnings.catch_warnings():
        warnings.simplefilter("error", ROBOTS.SimulationWarning)
        log = ROBOTS.simulate(panda, ROBOTS.CartesianPlan.hold([0.45, 0.0, -0.005], 0.3, stiffness=200.0), q0=q0,
                              dq0=np.zeros(7), plant=_plant(panda=panda, scene=scene))
    s = log.summary()
    assert 0.0 < s["max_contact_force_N"] < 1e-2 * sanity.CONTACT_FORCE_WARN_N
    assert s["max_contact_pair"] == "peg / table" and s["physical_warnings"] == []
    assert s["max_joint_speed_rad_s"] < 0.1 * sanity.JOINT_SPEED_WARN_RAD_S
    assert "max_contact_force_N" not in ROBOTS.simulate(panda, _hold(), duration=0.05).summary()  # kinematic plant
