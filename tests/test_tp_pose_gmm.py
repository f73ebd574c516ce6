"""gmrgp.frames.tp_pose_gmm / tp_pose_gp: the joint EM on poses with task frames and its GMR-based GP — one identity
frame is the pose GMM's EM and PoseGMRGP's fit, the product on S³ is the dense Euclidean product where the
orientations agree and the brute-force maximiser of the product density where they do not, and a rigid motion of
demonstrations and frames together moves the prediction."""

import warnings

import numpy as np
import pytest
from scipy.optimize import minimize

import gmrgp
from gmrgp.frames.tp_pose import PoseTaskFrames, gaussian_product_on_poses
from gmrgp.frames.tp_pose_gmm import TaskParameterizedPoseGMM, decoupled, product_with_inputs
from gmrgp.frames.tp_pose_gp import TaskParameterizedPoseGMRGP
from gmrgp.pose.manifolds import (
    exp_map,
    frechet_mean,
    geodesic_angle,
    log_map,
    matrix_from_quaternion,
    quaternion_product,
)

T, N_DEMOS = 30, 3
IDENTITY = PoseTaskFrames(np.eye(3)[None], np.zeros((1, 3)), np.array([[1.0, 0, 0, 0]]))


def random_quaternion(rng):
    q = rng.normal(size=4)
    return q / np.linalg.norm(q)


def demos(rng, n_demos=N_DEMOS):
    """Poses that move and rotate with time, each demonstration from its own two frames (its local path the same in
    frame 0 in the first half, in frame 1 in the second, plus noise)."""
    t = np.linspace(0.0, 1.0, T)[:, None]
    xs, ys, frames = [], [], []
    for _ in range(n_demos):
        qs = np.stack([random_quaternion(rng) for _ in range(2)])
        f = PoseTaskFrames(matrix_from_quaternion(qs), rng.normal(0, 0.3, (2, 3)), qs)
        local = np.hstack([np.sin(3 * t), np.cos(2 * t), t]) + rng.normal(0, 0.01, (T, 3))
        rot = exp_map(np.hstack([t, -0.5 * t, 0.3 * t]) + rng.normal(0, 0.02, (T, 3)), np.array([1.0, 0, 0, 0]))
        w = (t > 0.5).astype(float)  # which frame the path is in
        pos = (1 - w) * (local @ f.R[0].T + f.b[0]) + w * (local @ f.R[1].T + f.b[1])
        q = np.where(w > 0, quaternion_product(f.q[1], rot), quaternion_product(f.q[0], rot))
        xs.append(t)
        ys.append(np.hstack([pos, q]))
        frames.append(f)
    return np.vstack(xs), np.vstack(ys), frames


def test_one_identity_frame_is_the_pose_gmms_em():
    x, y, _ = demos(np.random.default_rng(0))
    tp = TaskParameterizedPoseGMM(3, block_diagonal=False).fit(x, y, [IDENTITY] * N_DEMOS)
    ref = gmrgp.PoseGMM(3).fit(np.hstack([x, y]), n_demos=N_DEMOS)
    assert tp.n_iter_ == ref.n_iter_ > 1
    np.testing.assert_allclose(tp.log_likelihood_history_, ref.log_likelihood_history_, rtol=1e-12)
    np.testing.assert_allclose(tp.weights_, ref.mixture_.weights_, rtol=1e-12)
    np.testing.assert_allclose(tp.means_[0], ref.mixture_.means_[:, :-3], rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(tp.orientations_[0], ref.orientations_, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(tp.covariances_[0], ref.mixture_.covariances_, rtol=1e-12, atol=1e-16)
    xt = np.linspace(0, 1, 17)[:, None]
    for a, b in zip(tp.gmr_at(IDENTITY).predict(xt), gmrgp.PoseGMR(ref).predict(xt)):
        np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-13)
    assert tp.objective(x, y, [IDENTITY] * N_DEMOS) == pytest.approx(tp.log_likelihood_history_[-1], rel=1e-12)


def test_the_e_step_is_the_product_of_the_frames_tangent_gaussians_with_time_once():
    """The objective against a computation from scipy's densities and the manifolds' log map, sample by sample."""
    from scipy.stats import multivariate_normal

    x, y, frames = demos(np.random.default_rng(1))
    tp = TaskParameterizedPoseGMM(3, reg=1e-4, max_iter=3, min_iter=1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # 3 iterations: not converged
        tp.fit(x, y, frames)
    total = 0.0
    for k in range(N_DEMOS):
        yk, xk, f = y[k * T:(k + 1) * T], x[k * T:(k + 1) * T], frames[k]
        per = np.zeros((T, 3))
        for c in range(3):
            logp = np.log(tp.weights_[c])
            for j in range(2):
                local_p = np.linalg.solve(f.R[j], (yk[:, :3] - f.b[j]).T).T
                local_q = quaternion_product(f.q[j] * [1, -1, -1, -1], yk[:, 3:])
                u = np.hstack([xk - tp.means_[j, c, :1], local_p - tp.means_[j, c, 1:],
                               log_map(local_q, tp.orientations_[j, c])])
                cov = tp.covariances_[j, c]
                logp = logp + multivariate_normal(np.zeros(7), cov).logpdf(u) - 0.5 * np.trace(
                    np.linalg.solve(cov, np.eye(7) * 1e-4))
            st = tp.covariances_[0, c, 0, 0]
            logp -= multivariate_normal(tp.means_[0, c, 0], st).logpdf(xk[:, 0]) - 0.5 * 1e-4 / st
            per[:, c] = logp
        total += np.logaddexp.reduce(per, axis=1).sum()
    assert tp.objective(x, y, frames) == pytest.approx(total / (N_DEMOS * T), rel=1e-10)


def test_the_product_with_agreeing_orientations_is_the_euclidean_task_parameterized_product():
    """Where every frame's component has the same orientation and its rotation is uncorrelated with the position
    given time, the product on R⁴ × S³ is TaskParameterizedGMM's Euclidean product of the conditionals in that one
    tangent space, with the input marginal counted once (an independent implementation)."""
    rng = np.random.default_rng(2)
    p, n = 3, 4  # frames, components; 1 input, 3 positions, a rotation
    base = np.stack([random_quaternion(rng) for _ in range(n)])
    means = np.concatenate([np.broadcast_to(rng.normal(size=(n, 1)), (p, n, 1)), rng.normal(size=(p, n, 3)),
                            np.broadcast_to(base, (p, n, 4))], axis=2)
    a = rng.normal(size=(p, n, 7, 7))
    covs = a @ np.swapaxes(a, -1, -2) + 0.5 * np.eye(7)
    covs[:, :, 0, 0] = covs[:, :, 0, 0].max(0) + 1.0  # the input marginal shared (a larger variance: still definite)
    covs = decoupled(covs, 1, 4)
    mean, cov = product_with_inputs(means, covs, 1, 3)
    tangent_means = np.concatenate([means[:, :, :4], np.zeros((p, n, 3))], axis=2)  # rotation vectors at the base
    ref = gmrgp.TaskParameterizedGMM.from_params(np.full(n, 1.0 / n), tangent_means, covs).mixture_at(
        gmrgp.TaskFrames(np.broadcast_to(np.eye(6), (p, 6, 6)), np.zeros((p, 6))))
    np.testing.assert_allclose(cov, ref.covariances_, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(mean[:, :4], ref.means_[:, :4], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(ref.means_[:, 4:], 0.0, atol=1e-12)
    assert geodesic_angle(mean[:, 4:], base).max() < 1e-9
    one, one_cov = product_with_inputs(means[:1], covs[:1], 1, 3)  # one Gaussian: itself
    np.testing.assert_allclose(one, means[0], atol=1e-14)
    np.testing.assert_allclose(one_cov, covs[0], rtol=1e-12, atol=1e-14)


def test_the_product_on_s3_is_the_brute_force_maximiser_of_the_product_density():
    """Isotropic rotation covariances, orientations up to ~100° apart: the Gauss-Newton product is the maximiser of
    Π_j N(Log_μj(q) | 0, s_j I), found by a generic optimiser, and the Fréchet mean with weights 1 / s_j."""
    rng = np.random.default_rng(3)
    p = 3
    q0 = random_quaternion(rng)
    qs = np.stack([exp_map(rng.normal(0, 0.8, 3), q0) for _ in range(p)])
    s = np.array([0.05, 0.2, 0.1])
    mean, cov = gaussian_product_on_poses(qs[:, None, :], s[:, None, None, None] * np.eye(3)[None, None], 0)

    def minus_log_density(v):
        q = exp_map(v, mean[0])
        return 0.5 * sum(np.sum(log_map(q, m) ** 2) / sj for m, sj in zip(qs, s))

    best = minimize(minus_log_density, np.zeros(3), method="Nelder-Mead",
                    options={"xatol": 1e-11, "fatol": 1e-16, "maxiter": 20000})
    assert np.linalg.norm(best.x) < 1e-7
    assert geodesic_angle(mean[0], frechet_mean(qs, 1.0 / s)) < 1e-9
    assert np.all(np.linalg.eigvalsh(cov[0]) > 0)


def test_the_block_diagonal_product_drops_only_the_conditional_coupling():
    rng = np.random.default_rng(4)
    a = rng.normal(size=(5, 7, 7))
    covs = a @ np.swapaxes(a, 1, 2) + 0.1 * np.eye(7)
    out = decoupled(covs, 1, 4)
    for c, o in zip(covs, out):
        np.testing.assert_allclose(o[:, 0], c[:, 0], rtol=1e-12)  # the input's covariances kept
        cond = o[1:, 1:] - np.outer(o[1:, 0], o[1:, 0]) / o[0, 0]
        np.testing.assert_allclose(cond[:3, 3:], 0.0, atol=1e-12 * np.abs(c).max())
        ref = c[1:, 1:] - np.outer(c[1:, 0], c[1:, 0]) / c[0, 0]
        np.testing.assert_allclose(cond[:3, :3], ref[:3, :3], rtol=1e-10)
        np.testing.assert_allclose(cond[3:, 3:], ref[3:, 3:], rtol=1e-10)
        assert np.linalg.eigvalsh(o).min() > 0


@pytest.mark.slow  # about 5 s: two fits of the GP
def test_one_identity_frame_is_the_pose_gmr_based_gp():
    x, y, _ = demos(np.random.default_rng(5))
    tp = TaskParameterizedPoseGMM(3).fit(x, y, [IDENTITY] * N_DEMOS)
    ref_gmm = gmrgp.PoseGMM(3).fit(np.hstack([x, y]), n_demos=N_DEMOS)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # bounds and convergence: the same for both
        gp = TaskParameterizedPoseGMRGP(tp).fit(x, y, [IDENTITY] * N_DEMOS, max_iter=15)
        ref = gmrgp.PoseGMRGP(gmrgp.PoseGMR(ref_gmm)).fit(x, y, max_iter=15)
    np.testing.assert_allclose(gp.lengthscales_, ref.lengthscales_, rtol=1e-8)
    np.testing.assert_allclose(gp.noise_variance_[0], ref.noise_variance_, rtol=1e-8)
    xt = np.linspace(0, 1, 11)[:, None]
    prior = gp.at_frames(IDENTITY)
    ref_prior = gmrgp.PoseGMRGP(gmrgp.PoseGMR(ref_gmm), kernels=ref.kernels_, noise_variance=ref.noise_variance_)
    for a, b in zip(prior.condition(xt[5:6], y[5:6]).predict(xt), ref_prior.condition(xt[5:6], y[5:6]).predict(xt)):
        np.testing.assert_allclose(a, b, rtol=1e-7, atol=1e-10)


def moved_world(seed):
    """Demonstrations and their frames, the same moved by a rigid motion (R, p, r), and a new situation."""
    rng = np.random.default_rng(seed)
    x, y, frames = demos(rng)
    r = random_quaternion(rng)
    rot, shift = matrix_from_quaternion(r), np.array([0.4, -0.2, 0.7])
    y_moved = np.hstack([y[:, :3] @ rot.T + shift, quaternion_product(r, y[:, 3:])])
    moved = [f.moved(rot, shift, r) for f in frames]
    new = PoseTaskFrames(frames[0].R, frames[0].b + 0.1, frames[1].q)
    return x, (y, frames), (y_moved, moved), (rot, shift, r), new


def assert_moved(m, c, m0, c0, rot, shift, r, tol):
    a = np.zeros((6, 6))
    a[:3, :3], a[3:, 3:] = rot, rot
    np.testing.assert_allclose(m[:, :3], m0[:, :3] @ rot.T + shift, atol=tol)
    assert geodesic_angle(m[:, 3:], quaternion_product(r, m0[:, 3:])).max() < tol
    np.testing.assert_allclose(c, a @ c0 @ a.T, atol=tol * np.abs(c0).max())


def test_moving_demonstrations_and_frames_together_moves_the_mixtures_prediction():
    x, (y, frames), (y_moved, moved), (rot, shift, r), new = moved_world(6)
    xt = np.linspace(0, 1, 13)[:, None]
    tp = TaskParameterizedPoseGMM(3).fit(x, y, frames)
    m0, c0 = tp.gmr_at(new).predict(xt)
    for model in (tp, TaskParameterizedPoseGMM(3).fit(x, y_moved, moved)):  # the same model, or refitted moved
        assert_moved(*model.gmr_at(new.moved(rot, shift, r)).predict(xt), m0, c0, rot, shift, r, 1e-8)


@pytest.mark.slow  # about 10 s: two fits of the GP
def test_moving_demonstrations_and_frames_together_moves_the_gps_posterior():
    x, (y, frames), (y_moved, moved), (rot, shift, r), new = moved_world(6)
    xt = np.linspace(0, 1, 13)[:, None]
    via_x, via_y = xt[3:4], y[4:5]
    via_moved = np.hstack([via_y[:, :3] @ rot.T + shift, quaternion_product(r, via_y[:, 3:])])
    via_var = np.diag([1e-4] * 3 + [1e-3] * 3)[None]  # isotropic per block (the fitted per-axis noise is not)
    gps = []
    for yy, ff in ((y, frames), (y_moved, moved)):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            gps.append(TaskParameterizedPoseGMRGP(TaskParameterizedPoseGMM(3).fit(x, yy, ff)).fit(x, yy, ff,
                                                                                                  max_iter=5))
    m0, c0 = gps[0].condition(via_x, via_y, via_var, frames=new).predict(xt)
    for gp in gps:
        assert_moved(*gp.condition(via_x, via_moved, via_var, frames=new.moved(rot, shift, r)).predict(xt), m0, c0,
                     rot, shift, r, 1e-7)


def test_a_frame_that_moves_carries_its_phase():
    """Demonstrations whose second half is fixed in frame 1: moving only frame 1 moves the second half with it."""
    rng = np.random.default_rng(7)
    x, y, frames = demos(rng, n_demos=5)
    tp = TaskParameterizedPoseGMM(4).fit(x, y, frames)
    t = np.linspace(0.0, 1.0, T)[:, None]
    f = frames[0]
    shifted = PoseTaskFrames(f.R, f.b + np.array([[0.0, 0, 0], [0.3, 0, 0]]), f.q)
    before, after = tp.gmr_at(f).predict(t)[0], tp.gmr_at(shifted).predict(t)[0]
    late = t[:, 0] > 0.7
    np.testing.assert_allclose(after[late, :3] - before[late, :3], np.broadcast_to([0.3, 0, 0], (late.sum(), 3)),
                               atol=0.03)


def test_arguments_are_checked_by_name():
    with pytest.raises(TypeError, match="block_diagonal"):
        TaskParameterizedPoseGMM(3, block_diagonal=1)
    with pytest.raises(TypeError, match="tpgmm"):
        TaskParameterizedPoseGMRGP(gmrgp.PoseGMM(3))
    x, y, frames = demos(np.random.default_rng(8))
    with pytest.raises(TypeError, match="frames"):
        TaskParameterizedPoseGMM(3).fit(x, y, frames[0])
    with pytest.raises(ValueError, match="y"):
        TaskParameterizedPoseGMM(3).fit(x, y[:, :6], frames)
    with pytest.raises(gmrgp.NotFittedError if hasattr(gmrgp, "NotFittedError") else Exception):
        TaskParameterizedPoseGMM(3).gmr_at(frames[0])
