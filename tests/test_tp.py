"""Task-parameterized GMM / GMR / GMR-based GP (gmrgp.tp): exact EM, reduction to one frame, equivariance, frames."""

from __future__ import annotations

import os
import warnings
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import multivariate_normal

import gmrgp
from gmrgp import TaskFrames, TaskParameterizedGMM, TaskParameterizedGMRGP

# the Baxter valve demonstrations: $GMRGP_BAXTER_VALVE (their folder), else the shared data beside the repository
VALVE = Path(os.environ.get("GMRGP_BAXTER_VALVE", Path(__file__).resolve().parents[2] / "shared" / "data" /
                            "baxter_valve")) / "BaxterValveDemos2.mat"
T = np.linspace(0.02, 1.0, 50)[:, None]


def _rot(a: float) -> np.ndarray:
    return np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])


def _step(t):
    s = np.clip((t - 0.3) / 0.4, 0.0, 1.0)
    return s**3 * (10 - 15 * s + 6 * s**2)


def _path(frames: TaskFrames, t=T[:, 0]) -> np.ndarray:
    """The known answer: leave frame 0's origin along its x axis, arrive at frame 1's origin along its y axis."""
    u0 = np.c_[0.3 * t, 0.1 * np.sin(np.pi * t)]  # in frame 0
    u1 = np.c_[0.05 * np.sin(np.pi * t), -0.3 * (1.0 - t)]  # in frame 1: ends at its origin
    w0 = u0 @ frames.A[0].T + frames.b[0]
    w1 = u1 @ frames.A[1].T + frames.b[1]
    s = _step(t)[:, None]
    return (1 - s) * w0 + s * w1


def _random_frames(rng) -> TaskFrames:
    return TaskFrames(np.stack([_rot(rng.uniform(-1.0, 1.0)), _rot(rng.uniform(-1.0, 1.0))]),
                      np.stack([rng.uniform(-1.0, 1.0, 2), rng.uniform(1.0, 2.0, 2)]))


def _demos(n_demos=6, seed=0, noise=0.003):
    rng = np.random.default_rng(seed)
    frames = [_random_frames(rng) for _ in range(n_demos)]
    demos = [_path(f) + noise * rng.standard_normal((T.shape[0], 2)) for f in frames]
    x, y = gmrgp.stack_demos(demos, dt=0.02)
    return x, y, frames


def _fit(x, y, frames, n_components=5):
    tp = TaskParameterizedGMM(n_components, max_iter=300).fit(x, y, frames)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", gmrgp.BoundWarning)
        gp = TaskParameterizedGMRGP(tp).fit(x, y, frames)
    return tp, gp


@pytest.fixture(scope="module")
def fitted():
    x, y, frames = _demos()
    tp, gp = _fit(x, y, frames)
    return x, y, frames, tp, gp


# ---------------------------------------------------------------------------------------------------- EM
def _structured_logpdf(tp: TaskParameterizedGMM, z: np.ndarray) -> np.ndarray:
    """log Σ_c π_c N(z | structured joint) built as one dense Gaussian over [x, X⁽¹⁾, …, X⁽ᴾ⁾] (independent form)."""
    p, n, d = z.shape
    k = 1  # one input
    stacked = np.concatenate([z[0]] + [zj[:, k:] for zj in z[1:]], axis=1)
    out = []
    for c in range(tp.n_components):
        mu = np.concatenate([tp.means_[0, c]] + [tp.means_[j, c, k:] for j in range(1, p)])
        s_xx = tp.covariances_[0, c, :k, :k]
        gains = [tp.covariances_[j, c, k:, :k] @ np.linalg.inv(s_xx) for j in range(p)]
        conds = [tp.covariances_[j, c, k:, k:] - g @ s_xx @ g.T for j, g in enumerate(gains)]
        big = np.zeros((k + p * (d - k),) * 2)
        blocks = [np.eye(k)] + gains  # each part = its block times x, plus independent noise
        lift = np.vstack(blocks)  # (k + P D, k)
        big += lift @ s_xx @ lift.T
        for j, cond in enumerate(conds):
            sl = slice(k + j * (d - k), k + (j + 1) * (d - k))
            big[sl, sl] += cond
        out.append(np.log(tp.weights_[c]) + multivariate_normal(mu, big).logpdf(stacked))
    return np.logaddexp.reduce(np.stack(out, axis=1), axis=1)


def test_em_never_decreases_its_objective_and_records_the_structured_likelihood(fitted):
    x, y, frames, tp, _ = fitted
    hist = tp.log_likelihood_history_
    assert hist.size > 3
    assert np.all(np.diff(hist) >= -1e-12 * np.abs(hist[1:]).max())
    # unpenalised (reg = 0) the recorded objective is the mixture's log-likelihood of the stacked frame-local vectors
    with pytest.warns(RuntimeWarning, match="EM did not converge"):
        tp0 = TaskParameterizedGMM(5, reg=0.0, max_iter=40, tol=1e-12).fit(x, y, frames)
    assert np.all(np.diff(tp0.log_likelihood_history_) >= -1e-12 * np.abs(tp0.log_likelihood_history_).max())
    z = np.stack([np.concatenate([x, loc], axis=1) for loc in
                  np.concatenate([f.to_local(y[m * 50:(m + 1) * 50]) for m, f in enumerate(frames)], axis=1)])
    assert tp0.objective(x, y, frames) == pytest.approx(_structured_logpdf(tp0, z).mean(), rel=1e-10)
    assert tp0.objective(x, y, frames) == pytest.approx(tp0.log_likelihood_history_[-1], rel=1e-12)


# ---------------------------------------------------------------------------------------------------- one frame
def test_one_identity_frame_is_todays_gmm_gmr_and_gmr_based_gp():
    demos = gmrgp.make_letter_b(4, 80, random_state=1)
    x, y = gmrgp.stack_demos(demos)
    ident = [TaskFrames(np.eye(2), np.zeros(2))] * 4
    gmm = gmrgp.GaussianMixture(5).fit(np.hstack([x, y]), n_demos=4)
    tp = TaskParameterizedGMM(5).fit(x, y, ident)
    np.testing.assert_allclose(tp.log_likelihood_history_, gmm.log_likelihood_history_, rtol=1e-13, atol=0)
    np.testing.assert_allclose(tp.means_[0], gmm.means_, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(tp.covariances_[0], gmm.covariances_, rtol=1e-12, atol=1e-14)
    t = x[:80]
    gmr = gmrgp.GMR(gmm, 1)
    for a, b in zip(tp.gmr_at(ident[0]).predict(t), gmr.predict(t)):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", gmrgp.BoundWarning)
        gp = gmrgp.GMRGP(gmr).fit(x, y)
        tgp = TaskParameterizedGMRGP(tp).fit(x, y, ident)
    np.testing.assert_allclose(tgp.lengthscales_, gp.lengthscales_, rtol=1e-8)
    np.testing.assert_allclose(tgp.noise_variance_[0], gp.noise_variance_, rtol=1e-8)
    assert tgp.fit_result_.fun == pytest.approx(gp.fit_result_.fun, rel=1e-10)
    via_x, via_y = [[0.3], [1.2]], [[1.0, 2.0], [-1.0, 0.5]]
    for a, b in zip(tgp.condition(via_x, via_y, frames=ident[0]).predict(t), gp.condition(via_x, via_y).predict(t)):
        np.testing.assert_allclose(a, b, rtol=1e-7, atol=1e-9)


# ---------------------------------------------------------------------------------------------------- equivariance
def test_moving_demonstrations_and_frames_together_moves_the_prediction(fitted):
    x, y, frames, tp, gp = fitted
    r, p = _rot(0.7), np.array([3.0, -2.0])
    moved = [f.moved(r, p) for f in frames]
    tp2, gp2 = _fit(x, y @ r.T + p, moved)
    np.testing.assert_allclose(tp2.means_, tp.means_, rtol=1e-7, atol=1e-9)  # the frames see the same data
    new = _random_frames(np.random.default_rng(7))
    new2 = new.moved(r, p)
    m1, c1 = tp.gmr_at(new).predict(T)
    m2, c2 = tp2.gmr_at(new2).predict(T)
    np.testing.assert_allclose(m2, m1 @ r.T + p, atol=1e-8)
    np.testing.assert_allclose(c2, r @ c1 @ r.T, atol=1e-10)
    np.testing.assert_allclose(gp2.lengthscales_, gp.lengthscales_, rtol=1e-5)
    via_t, via_y = [[0.4]], _path(new, np.array([0.4])) + 0.02
    m1, c1 = gp.condition(via_t, via_y, 1e-6, frames=new).predict(T)
    m2, c2 = gp2.condition(via_t, via_y @ r.T + p, 1e-6, frames=new2).predict(T)
    np.testing.assert_allclose(m2, m1 @ r.T + p, atol=1e-6)
    np.testing.assert_allclose(c2, r @ c1 @ r.T, atol=1e-8 * np.abs(c1).max())
    np.testing.assert_allclose(gp2.noise_at(new2), r @ gp.noise_at(new) @ r.T, rtol=1e-4, atol=1e-12)


# ---------------------------------------------------------------------------------------------------- frames
def test_a_phase_follows_its_frame_and_not_the_other(fitted):
    _, _, _, tp, gp = fitted
    rng = np.random.default_rng(11)
    base = _random_frames(rng)
    goal_moved = TaskFrames(np.stack([base.A[0], _rot(0.5) @ base.A[1]]),
                            np.stack([base.b[0], base.b[1] + [0.4, -0.3]]))
    early, late = T[:, 0] < 0.2, T[:, 0] > 0.85
    m_base = gp.predict(T, frames=base)[0]
    m_moved = gp.predict(T, frames=goal_moved)[0]
    truth = _path(goal_moved)
    assert np.abs(m_moved[late] - truth[late]).max() < 0.02  # the arrival follows the goal frame (moved 0.5)
    assert np.abs(m_moved[early] - m_base[early]).max() < 0.01  # the departure stays with the start frame
    np.testing.assert_allclose(m_moved[-1], goal_moved.b[1], atol=0.01)
    # TP-GMR gives the same means as the GP prior (its mean), and the GP's Σ̂_ℓ change with the frames
    np.testing.assert_allclose(tp.gmr_at(goal_moved).predict_mean(T), m_moved, atol=1e-12)
    assert not np.allclose(gp.at_frames(base).gmr.conditional_covariances_,
                           gp.at_frames(goal_moved).gmr.conditional_covariances_)


def test_product_conditionals_equal_those_of_the_full_joint_product(fitted):
    _, _, _, tp, _ = fitted
    frames = _random_frames(np.random.default_rng(3))
    world = tp.mixture_at(frames)
    for c in range(tp.n_components):
        prec, lin = np.zeros((3, 3)), np.zeros(3)
        for j in range(2):  # the frames' joint Gaussians in world coordinates, multiplied (precisions add)
            lift = np.eye(3)
            lift[1:, 1:] = frames.A[j]
            mu = lift @ tp.means_[j, c] + np.r_[0.0, frames.b[j]]
            q = np.linalg.inv(lift @ tp.covariances_[j, c] @ lift.T)
            prec += q
            lin += q @ mu
        cov = np.linalg.inv(prec)
        mu = cov @ lin
        gain = cov[1:, :1] / cov[0, 0]
        np.testing.assert_allclose(world.covariances_[c, 1:, :1] / world.covariances_[c, 0, 0], gain, rtol=1e-7)
        cond = cov[1:, 1:] - gain @ cov[:1, 1:]
        w = world.covariances_[c]
        np.testing.assert_allclose(w[1:, 1:] - w[1:, :1] @ w[:1, 1:] / w[0, 0], cond, rtol=1e-7)
        at = 0.5  # conditional means at one input
        np.testing.assert_allclose(world.means_[c, 1:] + (at - world.means_[c, 0]) * w[1:, 0] / w[0, 0],
                                   mu[1:] + (at - mu[0]) * gain[:, 0], rtol=1e-7, atol=1e-10)


def test_new_frames_never_change_the_fitted_model(fitted, tmp_path):
    _, _, _, tp, gp = fitted
    a, b = (_random_frames(np.random.default_rng(s)) for s in (1, 2))
    before = gp.predict(T, frames=a)
    gp.predict(T, frames=b)
    gp.at_frames(b).condition([[0.5]], [[0.0, 0.0]])
    after = gp.predict(T, frames=a)
    for u, v in zip(before, after):
        np.testing.assert_array_equal(u, v)
    gmrgp.save(gp, tmp_path / "tp.npz")
    loaded = gmrgp.load(tmp_path / "tp.npz")
    assert isinstance(loaded, TaskParameterizedGMRGP)
    for u, v in zip(loaded.predict(T, frames=a), before):
        np.testing.assert_allclose(u, v, rtol=1e-12, atol=1e-14)
    gmrgp.save(tp, tmp_path / "tpgmm.npz")
    np.testing.assert_allclose(gmrgp.load(tmp_path / "tpgmm.npz").gmr_at(a).predict_mean(T),
                               tp.gmr_at(a).predict_mean(T), rtol=1e-12, atol=1e-14)


def test_bad_arguments_are_named(fitted):
    x, y, frames, tp, gp = fitted
    with pytest.raises(ValueError, match="A\\[1\\] is singular"):
        TaskFrames(np.stack([np.eye(2), np.zeros((2, 2))]), np.zeros((2, 2)))
    with pytest.raises(ValueError, match="b must have shape"):
        TaskFrames(np.eye(2)[None], np.zeros(3))
    with pytest.raises(TypeError, match="frames must be a sequence"):
        TaskParameterizedGMM(3).fit(x, y, frames[0])
    with pytest.raises(ValueError, match="frames\\[1\\] has 1 frames"):
        TaskParameterizedGMM(3).fit(x[:100], y[:100], [frames[0], TaskFrames(np.eye(2), np.zeros(2))])
    with pytest.raises(ValueError, match="does not split"):
        TaskParameterizedGMM(3).fit(x[:99], y[:99], frames[:2])
    with pytest.raises(ValueError, match="fitted with 2"):
        tp.mixture_at(TaskFrames(np.eye(2), np.zeros(2)))
    with pytest.raises(TypeError, match="tpgmm must be"):
        TaskParameterizedGMRGP(gmrgp.GaussianMixture(2))
    with pytest.raises(gmrgp.NotFittedError):
        TaskParameterizedGMRGP(tp).at_frames(frames[0])
    with pytest.raises(gmrgp.NotFittedError):
        TaskParameterizedGMM(3).gmr_at(frames[0])


# ---------------------------------------------------------------------------------------------------- real frames
@pytest.mark.skipif(not VALVE.exists(), reason="the Baxter valve data (../shared/data/baxter_valve) is absent")
def test_baxter_valve_frames_read_and_explain_the_stored_frame_views():
    from scipy.io import loadmat

    demos = gmrgp.read_task_demos(VALVE)
    assert len(demos) == 8 and demos.frames[0].n_frames == 2
    stored = loadmat(VALVE)["s"][0, 3]["Data"]  # (15, 2, 200): the demonstration seen from each frame
    local = demos.frames[3].to_local(demos.y[3])
    np.testing.assert_allclose(local.transpose(2, 0, 1), stored[1:4], atol=1e-9)
    # the end effector passes within about 5 mm of frame 1's origin (samples 60-80), frame 2's (115-145)
    for j, window in ((0, slice(60, 80)), (1, slice(115, 145))):
        assert np.linalg.norm(local[j, window], axis=1).min() < 0.01


@pytest.mark.slow
@pytest.mark.skipif(not VALVE.exists(), reason="the Baxter valve data (../shared/data/baxter_valve) is absent")
def test_task_frames_example_writes_its_outputs_and_tp_gmr_reaches_the_moved_valve(tmp_path):
    import json
    import subprocess
    import sys

    repo = Path(__file__).resolve().parents[1]
    cmd = [sys.executable, str(repo / "examples" / "task_frames.py"), "--data", str(VALVE.parent), "--out",
           str(tmp_path), "--folds", "2", "--components", "8", "--no-figures", "--no-progress"]
    subprocess.run(cmd, check=True, capture_output=True, timeout=1500)
    data = json.loads((tmp_path / "task_frames.json").read_text())
    with np.load(tmp_path / "predictions.npz") as npz:
        assert npz["held_out"].shape == (8, 200, 3)
        assert npz["held_out_poses"].shape == (8, 200, 7) and str(npz["convention"]) == "wxyz"
        assert all(npz[f"{name}/2"].shape == ((200, 7) if "(pose" in name else (200, 3)) for name in data["summary"])
    pose = data["folds"][0]["methods"]["TP-GMR (pose)"]  # its orientation error recomputes from the file
    with np.load(tmp_path / "predictions.npz") as npz:
        q, truth = npz["TP-GMR (pose)/2"][:, 3:], npz["held_out_poses"][2, :, 3:]
    angle = np.degrees(2 * np.arccos(np.clip(np.abs(np.sum(q * truth, axis=1)), 0, 1)))  # independent formula
    assert pose["angle_median_deg"] == pytest.approx(np.median(angle), rel=1e-6)
    fold = data["folds"][0]["methods"]
    # the held-out valve (frame 1) is somewhere the training demonstrations never put it: TP-GMR passes within
    # 2 cm of it from the frames alone, the plain GMR (no frame) does not
    assert fold["TP-GMR"]["closest_to_frame_origin_m"][0] < 0.02
    assert fold["GMR"]["closest_to_frame_origin_m"][0] > 0.02
    bad = subprocess.run([sys.executable, str(repo / "examples" / "task_frames.py"), "--data", str(tmp_path),
                          "--out", str(tmp_path)], capture_output=True, text=True, timeout=300)
    assert bad.returncode == 2 and "error: argument --data" in bad.stderr.strip().splitlines()[-1]
