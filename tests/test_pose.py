"""Poses as outputs (gmrgp.manifolds, gmrgp.pose): geometry, invariances, agreement with brute force, bad inputs."""

from __future__ import annotations

import os
import warnings

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from scipy.stats import norm

import gmrgp
import gmrgp.pose.gmr
from gmrgp import PoseGMM, PoseGMR, PoseGMRGP
from gmrgp import manifolds as M


def _baxter_path() -> str:
    """The Baxter valve recordings beside the repository (../shared/data; a worktree may sit one folder deeper), or
    the file named by GMRGP_BAXTER_VALVE."""
    here = os.path.dirname(os.path.abspath(__file__))
    tail = os.path.join("shared", "data", "baxter_valve", "BaxterValveDemos2.mat")
    candidates = [os.environ.get("GMRGP_BAXTER_VALVE", ""), os.path.join(here, "..", "..", tail),
                  os.path.join(here, "..", "..", "..", tail)]
    return next((c for c in candidates if c and os.path.isfile(c)), "")


BAXTER = _baxter_path()


def _unit(q):
    q = np.asarray(q, dtype=float)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def _scipy(q):
    """scipy's Rotation of (w, x, y, z) quaternions (scipy stores x, y, z, w): an independent implementation."""
    return Rotation.from_quat(np.asarray(q)[..., [1, 2, 3, 0]])


def _wxyz(rot):
    return rot.as_quat()[..., [3, 0, 1, 2]]


def path_demos(n_demos=4, n=60, seed=0, spread=0.05):
    """Demonstrations around a known rotation path q(t) = Exp(t ω) ⊗ q0 and a helix of positions, t in [0, 1]."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 1.0, n)
    omega = np.array([0.9, -0.4, 1.6])
    q0 = _unit([0.3, 0.8, -0.2, 0.4])
    demos = []
    for _ in range(n_demos):
        a, b = rng.normal(size=3) * spread, rng.normal(size=3) * spread
        delta = np.outer(np.sin(np.pi * t), a) + np.outer(t * t, b)
        q = M.exp_map(delta, M.exp_map(np.outer(t, omega), q0))
        p = np.column_stack([np.cos(2 * t), np.sin(2 * t), t]) + np.outer(np.sin(np.pi * t), rng.normal(size=3) * 0.02)
        demos.append(np.column_stack([t, p, q]))
    return demos


def fixed_model(demos, n_components=4, **gp):
    """EM to a fixed number of iterations (deterministic) and a GP with given hyperparameters."""
    gmm = PoseGMM(n_components, tol=1e-300, max_iter=15, min_iter=15)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", "EM did not converge", RuntimeWarning)  # on purpose: fixed iterations
        gmm.fit(np.vstack(demos), n_demos=len(demos))
    gp.setdefault("lengthscales", 0.3)
    gp.setdefault("noise_variance", [1e-4, 1e-3])
    gp.setdefault("isotropic_noise", True)  # equivariance needs one noise per block (not the default)
    return PoseGMRGP(PoseGMR(gmm), **gp)


def rotate_world(r, rows):
    """Rows [t, p, q] with p ↦ R p and q ↦ r ⊗ q."""
    out = rows.copy()
    out[:, 1:4] = rows[:, 1:4] @ M.matrix_from_quaternion(r).T
    out[:, 4:] = M.quaternion_product(r, rows[:, 4:])
    return out


# ---------------------------------------------------------------------------------------------- manifold functions
def test_exp_log_are_inverse_agree_with_scipy_and_ignore_signs():
    rng = np.random.default_rng(1)
    base = _unit(rng.normal(size=(200, 4)))
    u = rng.normal(size=(200, 3))
    u *= (rng.uniform(0, 3.0, 200) / np.linalg.norm(u, axis=1))[:, None]  # |u| < π
    q = M.exp_map(u, base)
    np.testing.assert_allclose(M.log_map(q, base), u, atol=1e-12)
    np.testing.assert_allclose(M.log_map(-q, base), u, atol=1e-12)
    np.testing.assert_allclose(M.log_map(q, -base), u, atol=1e-12)
    expected = (Rotation.from_rotvec(u) * _scipy(base)).as_matrix()  # rotation u applied after base (world frame)
    np.testing.assert_allclose(M.matrix_from_quaternion(q), expected, atol=1e-12)
    np.testing.assert_allclose(M.log_map(base, base), 0.0, atol=1e-15)
    np.testing.assert_allclose(M.geodesic_angle(q, base), np.linalg.norm(u, axis=1), atol=1e-12)
    np.testing.assert_allclose(np.abs(np.sum(M.quaternion_from_matrix(M.matrix_from_quaternion(q)) * q, -1)), 1.0,
                               atol=1e-12)


def test_transport_agrees_with_numerical_transport_along_the_geodesic():
    """Levi-Civita transport on S³ by brute force: project onto each tangent plane along 20000 steps of the great
    circle, keeping the length (converges to the parallel transport), then read the coordinates."""
    rng = np.random.default_rng(2)
    q0 = _unit(rng.normal(size=4))
    q1 = M.exp_map(np.array([1.1, -0.7, 0.9]), q0)  # a rotation of 1.6 rad away
    basis0 = M.tangent_basis(q0)
    u = np.array([0.3, -0.2, 0.5])
    v = 0.5 * basis0 @ u  # the S³ tangent vector of the rotation vector u
    steps = 20000
    path = M.exp_map(np.outer(np.linspace(0, 1, steps + 1), M.log_map(q1, q0)), q0)
    length = np.linalg.norm(v)
    for q in path[1:]:
        v = v - (v @ q) * q
        v *= length / np.linalg.norm(v)
    moved = 2.0 * M.tangent_basis(path[-1]).T @ v
    np.testing.assert_allclose(M.transport(u, q0, q1), moved, atol=2e-4)
    p = M.transport_matrix(q0, q1)
    np.testing.assert_allclose(p @ p.T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(M.transport_matrix(q1, q0), p.T, atol=1e-12)
    np.testing.assert_allclose(M.transport_matrix(q0, -q1), p, atol=1e-12)  # the double cover
    np.testing.assert_allclose(M.transport(M.log_map(q1, q0), q0, q1), -M.log_map(q0, q1), atol=1e-12)


def test_manifold_functions_are_equivariant():
    rng = np.random.default_rng(3)
    q0, q1 = _unit(rng.normal(size=(2, 10, 4)))
    r = _unit(rng.normal(size=4))
    rot = M.matrix_from_quaternion(r)
    rq0, rq1 = M.quaternion_product(r, q0), M.quaternion_product(r, q1)
    np.testing.assert_allclose(M.log_map(rq1, rq0), M.log_map(q1, q0) @ rot.T, atol=1e-12)
    np.testing.assert_allclose(M.transport_matrix(rq0, rq1), rot @ M.transport_matrix(q0, q1) @ rot.T, atol=1e-12)
    mean = M.frechet_mean(q0[:5])
    assert M.geodesic_angle(M.frechet_mean(rq0[:5]), M.quaternion_product(r, mean)) < 1e-10


def test_frechet_mean_solves_its_equation_and_ignores_signs():
    rng = np.random.default_rng(4)
    q = M.exp_map(rng.normal(size=(30, 3)) * 0.4, _unit([1, 2, 3, 4]))
    w = rng.uniform(size=30)
    mean = M.frechet_mean(q, w)
    np.testing.assert_allclose(w @ M.log_map(q, mean), 0.0, atol=1e-12)
    signs = np.where(rng.uniform(size=30) < 0.5, -1.0, 1.0)[:, None]
    np.testing.assert_array_equal(M.frechet_mean(q * signs, w), mean)


# ---------------------------------------------------------------------------------------------- models
def test_rotating_every_demonstration_and_via_pose_rotates_the_prediction():
    """Exact equivariance (1e-9) under a fixed world rotation, with isotropic settings: the default regularisation
    (isotropic within the position and the rotation blocks), one noise variance per block, isotropic via-pose
    noise, fixed EM iterations and hyperparameters; the maximum-likelihood fit then agrees to its tolerance."""
    demos = path_demos()
    r = _unit([0.2, -0.5, 0.7, 0.4])
    rot = M.matrix_from_quaternion(r)
    big = np.kron(np.eye(2), rot)
    via = demos[0][[0, 30, 59]]
    t = np.linspace(0, 1, 41)[:, None]
    results = []
    for rows, v in ((demos, via), ([rotate_world(r, d) for d in demos], rotate_world(r, via))):
        model = fixed_model(rows)
        post = model.condition(v[:, :1], v[:, 1:], 1e-4)
        results.append([model.gmr.predict(t), model.predict(t), post.predict(t)])
    for (m0, c0), (m1, c1) in zip(*results):
        np.testing.assert_allclose(m1[:, :3], m0[:, :3] @ rot.T, atol=1e-9)
        assert M.geodesic_angle(m1[:, 3:], M.quaternion_product(r, m0[:, 3:])).max() < 1e-9
        np.testing.assert_allclose(c1, big @ c0 @ big.T, atol=1e-9)


def test_maximum_likelihood_fit_is_rotation_invariant():
    demos = path_demos(n=30)
    r = _unit([0.2, -0.5, 0.7, 0.4])
    fits = []
    for rows in (demos, [rotate_world(r, d) for d in demos]):
        model = fixed_model(rows, n_components=3)
        x = np.vstack(rows)
        with warnings.catch_warnings():  # hits that matter warn; the same ones must be hit in both frames
            warnings.simplefilter("ignore", gmrgp.BoundWarning)
            fits.append(model.fit(x[:, :1], x[:, 1:]))
    hits = [[(h.name, h.side) for h in f.fit_result_.at_bounds] for f in fits]
    assert hits[0] == hits[1]
    np.testing.assert_allclose(fits[1].theta, fits[0].theta, rtol=0, atol=1e-4)
    v0, v1 = (f.log_marginal_likelihood(np.vstack(rows)[:, :1], np.vstack(rows)[:, 1:])
              for f, rows in zip(fits, (demos, [rotate_world(r, d) for d in demos])))
    assert abs(v1 - v0) <= 1e-8 * abs(v0)


def test_flipped_sign_mid_demonstration_changes_nothing():
    demos = path_demos()
    flipped = [d.copy() for d in demos]
    flipped[1][20:45, 4:] *= -1.0
    flipped[2][::3, 4:] *= -1.0
    t = np.linspace(0, 1, 25)[:, None]
    via = demos[3][[0, 40]]
    via_flipped = via.copy()
    via_flipped[1, 4:] *= -1
    out = []
    for rows, v in ((demos, via), (flipped, via_flipped)):
        model = fixed_model(rows)
        out.append((model.gmr.gmm.mixture_.means_, model.gmr.gmm.mixture_.covariances_, model.gmr.gmm.orientations_,
                    *model.condition(v[:, :1], v[:, 1:]).predict(t)))
    for a, b in zip(*out):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)


def _karcher(rotations, start):
    """Fréchet mean of scipy rotations by Gauss-Newton with scipy's own exp/log (independent of gmrgp.manifolds)."""
    m = start
    for _ in range(50):
        step = (rotations * m.inv()).as_rotvec().mean(0)
        m = Rotation.from_rotvec(step) * m
        if np.linalg.norm(step) < 1e-13:
            break
    return m


@pytest.mark.slow
def test_gmr_mean_and_covariance_agree_with_monte_carlo_on_the_manifold():
    """The GMR's conditional distribution sampled by brute force: a component ℓ drawn with probability h_ℓ(t)
    (scipy's normal densities), its tangent Gaussian conditioned densely on t, pushed to the manifold with scipy's
    rotations; the samples' Fréchet mean and the covariance of their tangent vectors there agree with
    PoseGMR.predict up to Monte Carlo error and the curvature terms the tangent-space GMR neglects."""
    demos = path_demos(spread=0.08)
    gmm = PoseGMM(4).fit(np.vstack(demos), n_demos=len(demos))
    gmr = PoseGMR(gmm)
    rng = np.random.default_rng(5)
    mix = gmm.mixture_
    n = 200000
    for t in (0.2, 0.55, 0.9):
        dens = mix.weights_ * norm.pdf(t, mix.means_[:, 0], np.sqrt(mix.covariances_[:, 0, 0]))
        h = dens / dens.sum()
        labels = rng.choice(h.size, size=n, p=h)
        samples_p = np.empty((n, 3))
        rotations = []
        for c in range(h.size):
            idx = np.flatnonzero(labels == c)
            s = mix.covariances_[c]
            gain = s[1:, :1] / s[0, 0]
            mean = mix.means_[c, 1:] + gain[:, 0] * (t - mix.means_[c, 0])
            cond = s[1:, 1:] - gain @ s[:1, 1:]
            u = rng.multivariate_normal(mean, cond, size=idx.size)
            samples_p[idx] = u[:, :3]
            rotations.append((idx, Rotation.from_rotvec(u[:, 3:]) * _scipy(gmm.orientations_[c])))
        order = np.concatenate([i for i, _ in rotations])
        rot = Rotation.concatenate([r for _, r in rotations])[np.argsort(order)]
        mean_p, cov = gmr.predict([[t]])
        karcher = _karcher(rot, _scipy(mean_p[0, 3:]))
        assert np.degrees(M.geodesic_angle(_wxyz(karcher), mean_p[0, 3:])) < 0.15
        np.testing.assert_allclose(samples_p.mean(0), mean_p[0, :3], atol=2e-3)
        tangent = np.hstack([samples_p - samples_p.mean(0), (rot * karcher.inv()).as_rotvec()])
        mc = np.cov(tangent.T)
        assert np.linalg.norm(mc - cov[0]) <= 0.05 * np.linalg.norm(cov[0])


@pytest.mark.slow
def test_posterior_agrees_with_dense_conditioning_and_its_samples():
    """The fast marginal posterior against dense conditioning of the prior's joint covariance (an independent path),
    and against the Fréchet mean and tangent covariance of 20000 joint samples (scipy's rotations)."""
    demos = path_demos()
    model = fixed_model(demos)
    via = demos[1][[0, 25, 59]]
    post = model.condition(via[:, :1], via[:, 1:], 1e-4)
    t = np.linspace(0, 1, 9)[:, None]
    mean, cov = post.predict(t)
    # dense: prior joint residual covariance over [t, t_v], conditioned by solve
    allx = np.vstack([t, via[:, :1]])
    prior_mean, prior_joint = model.predict(allx, full_cov=True)
    r_via = model.residuals(via[:, :1], via[:, 1:]).ravel()
    k = 9 * 6
    kxx, kxv, kvv = prior_joint[:k, :k], prior_joint[:k, k:], prior_joint[k:, k:] + 1e-4 * np.eye(18)
    r_mean = (kxv @ np.linalg.solve(kvv, r_via)).reshape(9, 6)
    r_cov = kxx - kxv @ np.linalg.solve(kvv, kxv.T)
    dense_mean = gmrgp.pose.pose_exp(r_mean, prior_mean[:9], 3)
    assert M.geodesic_angle(dense_mean[:, 3:], mean[:, 3:]).max() < 1e-10
    np.testing.assert_allclose(dense_mean[:, :3], mean[:, :3], atol=1e-10)
    blocks = np.stack([r_cov[6 * i:6 * i + 6, 6 * i:6 * i + 6] for i in range(9)])
    p = M.transport_matrix(prior_mean[:9, 3:], mean[:, 3:])
    np.testing.assert_allclose(gmrgp.pose.gmr.rotate_tangent_block(blocks, p, 3), cov, atol=1e-12)
    # samples
    draws = post.sample(t, 20000, random_state=0)
    for i in (2, 5, 8):
        rot = _scipy(draws[:, i, 3:])
        karcher = _karcher(rot, _scipy(mean[i, 3:]))
        spread = np.sqrt(np.trace(cov[i, 3:, 3:]))
        assert np.degrees(M.geodesic_angle(_wxyz(karcher), mean[i, 3:])) < np.degrees(0.05 * spread + 1e-6)
        tangent = np.hstack([draws[:, i, :3] - mean[i, :3], (rot * karcher.inv()).as_rotvec()])
        assert np.linalg.norm(np.cov(tangent.T) - cov[i]) <= 0.05 * np.linalg.norm(cov[i])


def _reference_mean_quaternion(h, bases, offset, tol=1e-15, max_iter=200):
    """The GMR's mean quaternion by its definition, Σ_ℓ h_ℓ (Log_ŷ(μ_ℓ) + P(μ_ℓ → ŷ) g_ℓ) = 0, with the tangent-space
    functions of gmrgp.manifolds, one point at a time from the most responsible base."""
    out = []
    for n in range(h.shape[1]):
        q = bases[np.argmax(h[:, n])]
        for _ in range(max_iter):
            step = h[:, n] @ (M.log_map(bases, q[None]) + M.transport(offset[:, n], bases, q[None]))
            q = M.exp_map(step, q)
            if np.abs(step).max() < tol:
                break
        out.append(M.canonical(q))
    return np.array(out)


def test_fast_pose_paths_equal_their_definitions():
    """The vectorised paths against per-point references built from the definitions (1e-12): the mean quaternion
    (products on S³'s embedding) against the tangent-space iteration, the GMR's covariance against
    Σ_ℓ h_ℓ (A_ℓ Σ̂_ℓ A_ℓᵀ + ξ_ℓ ξ_ℓᵀ) with batched transports, and the marginal posterior (gains folded in
    condition) against dense conditioning of the joint prior (the kernel built from A_ℓ(x) matrices)."""
    demos = path_demos(spread=0.3)
    model = fixed_model(demos, n_components=5)
    gmr = model.gmr
    t = np.linspace(-0.1, 1.1, 37)[:, None]
    h = gmr.gmr.responsibilities(t).T
    comp = gmr.gmr.component_means(t).transpose(1, 0, 2)
    reference = _reference_mean_quaternion(h, gmr.gmm.orientations_, comp[:, :, 3:])
    mean, cov = gmr.predict(t)
    assert M.geodesic_angle(mean[:, 3:], reference).max() < 1e-12
    h_, mean_, p, dev = gmr.terms(t)
    a = np.broadcast_to(np.eye(6), p.shape[:2] + (6, 6)).copy()
    a[..., 3:, 3:] = p
    sig = gmr.gmr.conditional_covariances_[:, None]
    dense = np.einsum("cn,cnij->nij", h, a @ sig @ np.swapaxes(a, -1, -2) + dev[..., :, None] * dev[..., None, :])
    np.testing.assert_allclose(cov, dense, rtol=0, atol=1e-12 * np.abs(dense).max())
    via = demos[2][[0, 17, 31, 59]]
    post = model.condition(via[:, :1], via[:, 1:], 1e-5)
    for noise in (False, True):
        mean, cov = post.predict(t, include_noise=noise)
        joint_mean, joint = post.predict(t, full_cov=True, include_noise=noise)
        assert M.geodesic_angle(joint_mean[:, 3:], mean[:, 3:]).max() < 1e-12
        np.testing.assert_allclose(joint_mean[:, :3], mean[:, :3], rtol=0, atol=1e-12)
        blocks = np.stack([joint[6 * i:6 * i + 6, 6 * i:6 * i + 6] for i in range(t.shape[0])])
        transport = M.transport_matrix(gmr.predict(t)[0][:, 3:], mean[:, 3:])
        moved = gmrgp.pose.gmr.rotate_tangent_block(blocks, transport, 3)
        np.testing.assert_allclose(cov, moved, rtol=0, atol=1e-12 * np.abs(moved).max())


def test_exact_via_poses_are_passed_through():
    demos = path_demos()
    model = fixed_model(demos)
    target = demos[0][[10, 50]].copy()
    target[:, 4:] = M.exp_map(np.array([[0.3, 0.1, -0.2], [0.0, -0.4, 0.2]]), target[:, 4:])
    target[:, 1:4] += 0.05
    post = model.condition(target[:, :1], target[:, 1:], 0.0)
    mean, cov = post.predict(target[:, :1])
    np.testing.assert_allclose(mean[:, :3], target[:, 1:4], atol=1e-9)
    assert M.geodesic_angle(mean[:, 3:], target[:, 4:]).max() < 1e-9
    assert np.abs(cov).max() < 1e-9


def test_euclidean_outputs_reduce_to_todays_models():
    demos = gmrgp.make_letter_b(4, 80, random_state=0)
    x, y = gmrgp.stack_demos(demos)
    xy = np.hstack([x, y])
    gmm = gmrgp.GaussianMixture(5, reg=1e-6).fit(xy, n_demos=4)
    pose_gmm = PoseGMM(5, orientation=False, reg=1e-6).fit(xy, n_demos=4)
    np.testing.assert_array_equal(pose_gmm.mixture_.means_, gmm.means_)
    gmr, pose_gmr = gmrgp.GMR(gmm, 1), PoseGMR(pose_gmm)
    t = np.linspace(0.0, 0.85, 37)[:, None]
    for a, b in zip(gmr.predict(t), pose_gmr.predict(t)):
        np.testing.assert_array_equal(a, b)
    gp = gmrgp.GMRGP(gmr, lengthscales=0.1, noise_variance=[1e-4, 2e-4])
    pose_gp = PoseGMRGP(pose_gmr, lengthscales=0.1, noise_variance=[1e-4, 2e-4], isotropic_noise=False)
    v1, g1 = gp.log_marginal_likelihood(x, y, eval_gradient=True)
    v2, g2 = pose_gp.log_marginal_likelihood(x, y, eval_gradient=True)
    np.testing.assert_allclose(v2, v1, rtol=1e-12)
    np.testing.assert_allclose(g2, g1, rtol=1e-9, atol=1e-9 * np.abs(g1).max())
    tv, yv = x[[0, 40, 79]], y[[0, 40, 79]] + 0.1
    for a, b in zip(gp.condition(tv, yv).predict(t), pose_gp.condition(tv, yv).predict(t)):
        np.testing.assert_allclose(b, a, rtol=1e-10, atol=1e-12 * np.abs(a).max())
    with warnings.catch_warnings():  # hits that matter warn; both models must hit the same bounds
        warnings.simplefilter("ignore", gmrgp.BoundWarning)
        fitted = gp.fit(x, y)
        pose_fitted = pose_gp.fit(x, y)
    assert ([(h.name, h.side) for h in pose_fitted.fit_result_.at_bounds]
            == [(h.name, h.side) for h in fitted.fit_result_.at_bounds])
    # the same objective up to rounding, which L-BFGS-B's path amplifies: the optimum agrees to its tolerance
    np.testing.assert_allclose(pose_fitted.fit_result_.fun, fitted.fit_result_.fun, rtol=1e-9)
    np.testing.assert_allclose(pose_fitted.theta, fitted.theta, rtol=0, atol=1e-3)


def test_save_and_load_round_trip(tmp_path):
    demos = path_demos()
    model = fixed_model(demos)
    via = demos[2][[0, 30]]
    post = model.condition(via[:, :1], via[:, 1:], np.stack([np.diag([1e-4] * 3 + [1e-3, 2e-3, 3e-3])] * 2))
    t = np.linspace(0, 1, 13)[:, None]
    for obj in (model.gmr.gmm, model.gmr, model, post):
        path = tmp_path / "m.npz"
        gmrgp.save(obj, path)
        back = gmrgp.load(path)
        assert type(back) is type(obj)
        if isinstance(obj, PoseGMM):
            np.testing.assert_array_equal(back.orientations_, obj.orientations_)
            continue
        for a, b in zip(obj.predict(t), back.predict(t)):
            np.testing.assert_allclose(b, a, rtol=0, atol=1e-12)


def test_bad_inputs_raise_named_errors():
    demos = path_demos(n_demos=2, n=20)
    x = np.vstack(demos)
    bad = x.copy()
    bad[3, 4:] *= 1.1
    with pytest.raises(ValueError, match=r"X\[:, -4:\].*non-unit"):
        PoseGMM(2).fit(bad, n_demos=2)
    with pytest.raises(gmrgp.NotFittedError):
        PoseGMR(PoseGMM(2))
    with pytest.raises(TypeError, match="gmm must be a PoseGMM"):
        PoseGMR(gmrgp.GaussianMixture(2))
    with pytest.raises(TypeError, match="gmr must be a PoseGMR"):
        PoseGMRGP(object())
    model = fixed_model(demos, n_components=2)
    with pytest.raises(ValueError, match=r"y_via\[:, -4:\].*non-unit"):
        model.condition([[0.5]], [[0, 0, 0, 1.0, 0.5, 0, 0]])
    with pytest.raises(ValueError, match="y_via has 6 columns"):
        model.condition([[0.5]], [[0, 0, 0, 1.0, 0, 0]])
    with pytest.raises(ValueError, match="x has 2 columns"):
        model.predict(np.zeros((3, 2)))
    with pytest.raises(ValueError, match="quaternions"):
        M.check_unit_quaternions(np.zeros(3), "q")
    with pytest.raises(ValueError, match="isotropic_noise=True"):
        PoseGMRGP(model.gmr, noise_variance=[1, 2, 3, 4, 5, 6], isotropic_noise=True)
    with pytest.raises(TypeError, match="orientation must be a bool"):
        PoseGMM(2, orientation="yes")


@pytest.mark.skipif(not BAXTER, reason="../shared/data/baxter_valve is absent")
def test_baxter_demonstrations_read_and_condition():
    demos = gmrgp.read_struct_demos(BAXTER)
    assert demos.n_demos == 8 and demos.output_names == ("x", "y", "z", "qw", "qx", "qy", "qz")
    x, y = demos.to_xy()
    assert x.shape == (1600, 1) and np.allclose(x[:3, 0], [0.1, 0.2, 0.3])
    gmm = PoseGMM(5).fit(np.hstack([x, y])[200:], n_demos=7)
    model = PoseGMRGP(PoseGMR(gmm), lengthscales=2.0)
    idx = [0, 100, 199]
    post = model.condition(x[idx], y[idx], 1e-8)
    mean, _ = post.predict(x[idx])
    np.testing.assert_allclose(mean[:, :3], y[idx, :3], atol=1e-3)
    assert np.degrees(M.geodesic_angle(mean[:, 3:], y[idx, 3:])).max() < 0.1


@pytest.mark.slow
@pytest.mark.skipif(not BAXTER, reason="../shared/data/baxter_valve is absent")
def test_pose_example_writes_a_table_the_raw_predictions_reproduce(tmp_path):
    """examples/pose.py on one fold: the errors in pose.json recompute from predictions.npz and the raw file."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    from scipy.io import loadmat

    examples = Path(__file__).resolve().parent.parent / "examples"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(examples.parent), os.environ.get("PYTHONPATH", "")]))
    subprocess.run([sys.executable, str(examples / "pose.py"), "--data", os.path.dirname(BAXTER), "--out",
                    str(tmp_path), "--folds", "3", "--no-progress"], check=True, env=env, cwd=tmp_path, timeout=900,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    table = json.loads((tmp_path / "pose.json").read_text())
    raw = np.load(tmp_path / "predictions.npz")
    assert str(raw["convention"]) == "wxyz" and raw["held_out"].tolist() == [3]
    truth = loadmat(BAXTER)["s"][0, 3]["Data0"][1:].T  # (200, 7): x, y, z, qw, qx, qy, qz
    for method, row in table["methods"].items():
        pred = raw[f"{method}/3"]
        assert pred.shape == (200, 7)
        rmse = 1000 * np.sqrt(np.mean(np.sum((pred[:, :3] - truth[:, :3]) ** 2, axis=1)))
        angle = np.degrees((_scipy(pred[:, 3:]).inv() * _scipy(truth[:, 3:])).magnitude())  # scipy's geodesic
        np.testing.assert_allclose(row["position_rmse_mm"], rmse, rtol=1e-9)
        np.testing.assert_allclose(row["angle_median_deg"], np.median(angle), rtol=1e-6)
        np.testing.assert_allclose(row["angle_mean_deg"], np.mean(angle), rtol=1e-6)
    rows = table["methods"]
    assert rows["pose_gmrgp"]["angle_median_deg"] < rows["gmr_prior"]["angle_median_deg"]
    assert (tmp_path / "pose_orientation.png").stat().st_size > 10000


def test_a_pose_model_file_without_its_orientations_is_refused(tmp_path):
    model = fixed_model(path_demos(n_demos=2, n=20), n_components=2)
    path = tmp_path / "m.npz"
    gmrgp.save(model, path)
    with np.load(path) as archive:
        arrays = {k: archive[k] for k in archive.files if k != "orientations"}
    np.savez(tmp_path / "bad.npz", **arrays)
    with pytest.raises(gmrgp.ModelFileError, match="orientations"):
        gmrgp.load(tmp_path / "bad.npz")


@pytest.mark.slow
def test_docs_pose_models_snippet_runs_as_printed(tmp_path, monkeypatch):
    """docs/pose.md's snippets ("The models", "A 6-D plan and a 6-D impedance"), read from the page and run as
    printed: shapes as its comments say, the via-poses met, the saved model predicts what it predicted, and the
    6-D plan is tracked by the simulated Panda."""
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "docs" / "pose.md").read_text(encoding="utf-8")
    code = "\n".join(block.split("\n```", 1)[0] for block in text.split("```python\n")[1:])  # every block, in order
    monkeypatch.chdir(tmp_path)
    ns = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", gmrgp.BoundWarning)  # the MLE's box is the data's default: not the point here
        exec(code, ns)
    mean, cov, samples, post, t = ns["mean"], ns["cov"], ns["samples"], ns["post"], ns["t"]
    assert mean.shape == (100, 7) and cov.shape == (100, 6, 6) and samples.shape == (10, 100, 7)
    assert (tmp_path / "pose_model.npz").is_file()
    reloaded_mean, reloaded_cov = post.predict(t)
    np.testing.assert_allclose(reloaded_mean, mean, atol=1e-12)
    np.testing.assert_allclose(reloaded_cov, cov, atol=1e-12)
    via = ns["pose_via"]
    assert np.abs(mean[[0, 99], :3] - via[:, :3]).max() < 1e-2  # 1 mm via-pose noise
    assert np.degrees(M.geodesic_angle(mean[[0, 99], 3:], via[:, 3:])).max() < 1.0
    plan, log = ns["plan"], ns["log"]
    assert plan.stiffness.shape == (99, 6, 6)
    # the controller follows the 6-D plan: the tool within 10 mm of its reference, no damping, no saturation
    summary = log.summary()
    assert summary["max_tracking_error_m"] < summary["tracking_warn_m"] and summary["n_damped"] == 0
    assert summary["n_saturated"] == 0
