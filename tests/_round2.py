"""Small fitted models of every class of gmrgp.__all__ that fits, predicts or conditions, built once per session
(the shared inputs of tests/test_inherited_methods.py and tests/test_bad_inputs_round2.py)."""

from __future__ import annotations

import functools
import warnings
from types import SimpleNamespace

import numpy as np

import gmrgp
from gmrgp import manifolds as M


def quiet(fn):
    """Run ``fn`` with the fits' expected warnings (few iterations on purpose) silenced."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            warnings.simplefilter("ignore", gmrgp.BoundWarning)
            return fn(*args, **kwargs)

    return wrapper


@functools.cache
@quiet
def euclidean() -> SimpleNamespace:
    """Three letters B, 40 samples each: time input, 2 outputs."""
    demos = gmrgp.make_letter_b(3, 40, random_state=0)
    x, y = gmrgp.stack_demos(demos, dt=0.025)
    z = np.hstack([x, y])
    gmm = gmrgp.GaussianMixture(3).fit(z, n_demos=3)
    gmr = gmrgp.GMR(gmm, 1)
    xs = np.linspace(0.05, 0.95, 7)[:, None]
    x_via = np.array([[0.3], [0.7]])
    y_via = gmr.predict(x_via)[0] + 0.01
    return SimpleNamespace(demos=demos, x=x, y=y, z=z, gmm=gmm, gmr=gmr, xs=xs, x_via=x_via, y_via=y_via,
                           x_more=np.array([[0.5]]), y_more=gmr.predict(np.array([[0.5]]))[0] - 0.01)


def _pose_demos(n_demos=4, n=40, seed=0):
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 1.0, n)
    q0 = np.array([0.3, 0.8, -0.2, 0.4]) / np.linalg.norm([0.3, 0.8, -0.2, 0.4])
    rows = []
    for _ in range(n_demos):
        delta = np.outer(np.sin(np.pi * t), rng.normal(size=3) * 0.05)
        q = M.exp_map(delta, M.exp_map(np.outer(t, [0.9, -0.4, 1.6]), q0))
        p = np.column_stack([np.cos(2 * t), np.sin(2 * t), t]) + np.outer(np.sin(np.pi * t), rng.normal(size=3) * 0.02)
        rows.append(np.column_stack([t, p, q]))
    return np.vstack(rows)


@functools.cache
@quiet
def pose() -> SimpleNamespace:
    """Four pose demonstrations (time, position, quaternion) and the pose models on them."""
    rows = _pose_demos()
    gmm = gmrgp.PoseGMM(3, tol=1e-300, max_iter=10, min_iter=10).fit(rows, n_demos=4)
    gmr = gmrgp.PoseGMR(gmm)
    xs = np.linspace(0.05, 0.95, 6)[:, None]
    x_via = np.array([[0.3], [0.7]])
    mean = gmr.predict(x_via)[0]
    y_via = np.hstack([mean[:, :3] + 0.005, M.exp_map(np.full((2, 3), 0.01), mean[:, 3:])])
    x_more = np.array([[0.5]])
    return SimpleNamespace(rows=rows, x=rows[:, :1], y=rows[:, 1:], gmm=gmm, gmr=gmr, xs=xs, x_via=x_via,
                           y_via=y_via, x_more=x_more, y_more=gmr.predict(x_more)[0])


def _rot2(a: float) -> np.ndarray:
    return np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])


@functools.cache
@quiet
def frames() -> SimpleNamespace:
    """Four 2-D demonstrations of 30 samples, each with two task frames, and the task-parameterized models."""
    rng = np.random.default_rng(0)
    t = np.linspace(0.02, 1.0, 30)
    fr, demos = [], []
    for _ in range(4):
        f = gmrgp.TaskFrames(np.stack([_rot2(rng.uniform(-1, 1)), _rot2(rng.uniform(-1, 1))]),
                             np.stack([rng.uniform(-1, 1, 2), rng.uniform(1, 2, 2)]))
        s = np.clip((t - 0.3) / 0.4, 0, 1)[:, None]
        w0 = np.c_[0.3 * t, 0.1 * np.sin(np.pi * t)] @ f.A[0].T + f.b[0]
        w1 = np.c_[0.05 * np.sin(np.pi * t), -0.3 * (1 - t)] @ f.A[1].T + f.b[1]
        demos.append((1 - s) * w0 + s * w1 + 0.003 * rng.standard_normal((30, 2)))
        fr.append(f)
    x, y = gmrgp.stack_demos(demos, dt=1 / 30)
    tpgmm = gmrgp.TaskParameterizedGMM(3, max_iter=50).fit(x, y, fr)
    tpgp = gmrgp.TaskParameterizedGMRGP(tpgmm).fit(x, y, fr, max_iter=5)
    # pose frames
    rows = _pose_demos(n_demos=4, n=30, seed=1)
    pf = []
    for _ in range(4):
        qs = np.stack([M.exp_map(rng.normal(size=3) * 0.3, np.array([1.0, 0, 0, 0])) for _ in range(2)])
        pf.append(gmrgp.PoseTaskFrames(M.matrix_from_quaternion(qs), rng.normal(0, 0.3, (2, 3)), qs))
    tppose = gmrgp.TaskParameterizedPoseGMR(2, max_iter=20).fit(rows[:, :1], rows[:, 1:], pf)
    tppose_gmm = gmrgp.TaskParameterizedPoseGMM(2, max_iter=20).fit(rows[:, :1], rows[:, 1:], pf)
    tppose_gp = gmrgp.TaskParameterizedPoseGMRGP(tppose_gmm).fit(rows[:, :1], rows[:, 1:], pf, max_iter=3)
    xs = np.linspace(0.05, 0.95, 5)[:, None]
    gmr0 = tpgp.at_frames(fr[0])
    x_via = np.array([[0.4]])
    return SimpleNamespace(x=x, y=y, frames=fr, tpgmm=tpgmm, tpgp=tpgp, xs=xs, x_via=x_via,
                           y_via=gmr0.predict(x_via)[0] + 0.01, pose_rows=rows, pose_frames=pf, tppose=tppose,
                           tppose_gmm=tppose_gmm, tppose_gp=tppose_gp,
                           pose_y_via=tppose_gp.at_frames(pf[0]).predict(x_via)[0])


def rotation_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
