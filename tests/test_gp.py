import numpy as np
import pytest
from scipy.stats import multivariate_normal

import gmrgp
import gmrgp._engine.dense

KERNELS = [gmrgp.Matern52(0.7), gmrgp.Matern32(0.4), gmrgp.RBF(1.3),
           gmrgp.Matern52(0.5) + gmrgp.RBF(2.0), gmrgp.Matern32(0.6) * gmrgp.RBF(1.1)]


def fig3_gmr():
    """The paper's Fig. 3 two-component mixture on (t, y)."""
    gmm = gmrgp.GaussianMixture.from_params(
        [0.5, 0.5], [[0.3, 1.4], [1.7, 0.4]], [[[0.25, -0.07], [-0.07, 0.25]], 0.08 * np.eye(2)]
    )
    return gmrgp.GMR(gmm, 1)


def kernel_by_hand(gp, x1, x2):
    """The GMR-based GP kernel (eq. 10) block by block: an independent, looped implementation."""
    h1, h2 = gp.gmr.responsibilities(x1), gp.gmr.responsibilities(x2)
    d = gp.n_outputs
    out = np.zeros((len(x1) * d, len(x2) * d))
    for i, a in enumerate(x1):
        for j, b in enumerate(x2):
            for c, k in enumerate(gp.kernels_):
                kab = k(a[None], b[None])[0, 0]
                block = h1[i, c] * h2[j, c] * kab * gp.gmr.conditional_covariances_[c]
                out[i * d:(i + 1) * d, j * d:(j + 1) * d] += block
    return out


# ---------------------------------------------------------------- kernels
@pytest.mark.parametrize("kernel", KERNELS, ids=repr)
def test_kernel_gradient_matches_finite_differences(kernel):
    x = np.random.default_rng(0).uniform(-2, 2, (15, 2))
    g = kernel.gradient(x)
    assert g.shape == (15, 15, kernel.theta.size)
    eps = 1e-6
    for i in range(kernel.theta.size):
        e = np.zeros(kernel.theta.size)
        e[i] = eps
        fd = (kernel.with_theta(kernel.theta + e)(x) - kernel.with_theta(kernel.theta - e)(x)) / (2 * eps)
        np.testing.assert_allclose(g[:, :, i], fd, atol=1e-8)


@pytest.mark.parametrize("kernel", KERNELS, ids=repr)
def test_kernel_is_positive_semidefinite(kernel):
    x = np.linspace(0, 3, 40)[:, None]
    k = kernel(x)
    np.testing.assert_allclose(k, k.T, rtol=0, atol=0)
    assert np.linalg.eigvalsh(k).min() > -1e-10
    if isinstance(kernel, gmrgp.kernels.Stationary):
        np.testing.assert_allclose(np.diag(k), 1.0)


def test_kernels_of_several_inputs_use_the_euclidean_distance():
    rng = np.random.default_rng(1)
    a, b = rng.standard_normal((6, 3)), rng.standard_normal((4, 3))
    r = np.linalg.norm(a[:, None] - b[None], axis=-1)  # independent of the library's distance
    np.testing.assert_allclose(gmrgp.RBF(0.7)(a, b), np.exp(-0.5 * (r / 0.7) ** 2), rtol=1e-12, atol=1e-15)
    s = np.sqrt(5.0) * r / 1.3
    np.testing.assert_allclose(gmrgp.Matern52(1.3)(a, b), (1 + s + s * s / 3) * np.exp(-s), rtol=1e-12, atol=1e-15)


# ---------------------------------------------------------------- prior
def test_prior_mean_is_gmr_mean_and_single_component_variance_is_its_covariance(b_model):
    _, _, _, gmr = b_model
    gp = gmrgp.GMRGP(gmr, lengthscales=0.3)
    t = np.linspace(-1, 4, 120)[:, None]
    mean, cov = gp.predict(t)
    np.testing.assert_allclose(mean, gmr.predict(t)[0], rtol=1e-13, atol=1e-13)
    # paper §3.2: where one component takes all the responsibility, the prior variance is its Σ̂_ℓ
    g1 = fig3_gmr()
    gp1 = gmrgp.GMRGP(g1)
    t_far = np.array([[-6.0], [12.0]])
    h = g1.responsibilities(t_far)
    np.testing.assert_allclose(h[:, 0], 1.0, rtol=0, atol=1e-15)  # the wider component wins far away
    _, cov_far = gp1.predict(t_far)
    np.testing.assert_allclose(cov_far, np.broadcast_to(g1.conditional_covariances_[0], (2, 1, 1)), rtol=1e-12)
    # and between the components, where h_ℓ < 1, the prior variance Σ_ℓ h_ℓ² Σ̂_ℓ is smaller than either
    mid = np.array([[1.2]])
    h_mid = g1.responsibilities(mid)[0]
    assert 0.05 < h_mid[0] < 0.95
    np.testing.assert_allclose(gp1.predict(mid)[1][0, 0, 0], h_mid**2 @ g1.conditional_covariances_[:, 0, 0])


@pytest.mark.parametrize("kernel", ["matern52", "matern32", "rbf"])
def test_full_prior_covariance_equals_looped_kernel(b_model, kernel):
    _, _, _, gmr = b_model
    gp = gmrgp.GMRGP(gmr, lengthscales=np.linspace(0.1, 0.6, 6), kernels=kernel)
    t = np.linspace(0, 2.2, 13)[:, None]
    _, full = gp.predict(t, full_cov=True)
    np.testing.assert_allclose(full, kernel_by_hand(gp, t, t), rtol=1e-11, atol=1e-13)
    _, marg = gp.predict(t)
    np.testing.assert_allclose(marg, np.array([full[2 * i:2 * i + 2, 2 * i:2 * i + 2] for i in range(13)]), rtol=1e-12)


# ---------------------------------------------------------------- posterior
def dense_posterior(gp, t, tv, yv, noise_blocks):
    """Textbook GP conditioning with np.linalg.solve on looped kernels."""
    m_t, m_v = gp.gmr.predict(t)[0].ravel(), gp.gmr.predict(tv)[0].ravel()
    kvv = kernel_by_hand(gp, tv, tv)
    for i, s in enumerate(noise_blocks):
        d = s.shape[0]
        kvv[i * d:(i + 1) * d, i * d:(i + 1) * d] += s
    ktv = kernel_by_hand(gp, t, tv)
    mean = m_t + ktv @ np.linalg.solve(kvv, yv.ravel() - m_v)
    cov = kernel_by_hand(gp, t, t) - ktv @ np.linalg.solve(kvv, ktv.T)
    return mean.reshape(len(t), -1), cov


@pytest.mark.parametrize("kernel", KERNELS[:3], ids=repr)
def test_posterior_equals_dense_conditioning(b_model, kernel):
    _, _, _, gmr = b_model
    gp = gmrgp.GMRGP(gmr, kernels=[kernel.with_theta(kernel.theta + 0.1 * c) for c in range(6)],
                     noise_variance=[1e-3, 4e-3])
    tv = np.array([[0.05], [0.9], [1.7]])
    yv = np.array([[-5.0, -10.0], [1.0, 1.5], [6.0, -4.0]])
    post = gp.condition(tv, yv)
    t = np.linspace(0, 2, 17)[:, None]
    mean, full = post.predict(t, full_cov=True)
    ref_mean, ref_cov = dense_posterior(gp, t, tv, yv, [np.diag([1e-3, 4e-3])] * 3)
    np.testing.assert_allclose(mean, ref_mean, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(full, ref_cov, rtol=1e-8, atol=1e-9)
    _, marg = post.predict(t)
    np.testing.assert_allclose(marg, np.array([full[2 * i:2 * i + 2, 2 * i:2 * i + 2] for i in range(17)]),
                               rtol=1e-9, atol=1e-12)


def test_posterior_passes_through_via_points_and_returns_to_prior_far_away():
    gmr = fig3_gmr()
    gp = gmrgp.GMRGP(gmr, lengthscales=0.3, noise_variance=1e-4)
    tv, yv = np.array([[0.3], [0.8], [2.4]]), np.array([[1.5], [0.2], [0.3]])
    post = gp.condition(tv, yv)
    mean, cov = post.predict(tv)
    np.testing.assert_allclose(mean, yv, atol=1e-3)
    assert (cov[:, 0, 0] <= 1.01 * 1e-4).all()
    t_far = np.array([[6.0], [-5.0]])
    prior_far, post_far = gp.predict(t_far), post.predict(t_far)
    np.testing.assert_allclose(post_far[0], prior_far[0], atol=1e-8)
    np.testing.assert_allclose(post_far[1], prior_far[1], atol=1e-8)
    assert gp.x_via_ is None  # conditioning returns a new model


def test_conditioning_twice_equals_conditioning_once_and_per_point_noise(b_model):
    _, _, _, gmr = b_model
    gp = gmrgp.GMRGP(gmr, lengthscales=0.2)
    tv = np.array([[0.1], [1.0], [1.9]])
    yv = np.array([[-5.0, -11.0], [0.5, 0.5], [-3.0, -10.0]])
    noise = np.stack([np.zeros((2, 2)), [[0.3, 0.1], [0.1, 0.2]], 1e-3 * np.eye(2)])
    once = gp.condition(tv, yv, noise)
    twice = gp.condition(tv[:1], yv[:1], noise[:1]).condition(tv[1:], yv[1:], noise[1:])
    t = np.linspace(0, 2, 31)[:, None]
    for a, b in zip(once.predict(t), twice.predict(t)):
        np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-12)
    mean, cov = once.predict(tv)
    np.testing.assert_allclose(mean[0], yv[0], atol=1e-9)  # an exact start-point
    np.testing.assert_allclose(cov[0], 0.0, atol=1e-9)
    assert np.all(np.abs(mean[1] - yv[1]) > 1e-3)  # a loose mid-point is not interpolated
    scalar = gp.condition(tv, yv, [0.0, 0.3, 1e-3])
    np.testing.assert_allclose(scalar.via_variance_[1], 0.3 * np.eye(2))


def test_samples_follow_the_posterior(b_model):
    _, _, _, gmr = b_model
    post = gmrgp.GMRGP(gmr, lengthscales=0.3).condition([[0.5], [1.5]], [[0.0, 5.0], [3.0, -8.0]], 0.0)
    t = np.linspace(0.2, 1.8, 9)[:, None]
    s = post.sample(t, 20000, random_state=0)
    assert s.shape == (20000, 9, 2)
    mean, full = post.predict(t, full_cov=True)
    np.testing.assert_allclose(s.mean(0), mean, atol=0.05)
    emp = np.cov(s.reshape(20000, -1).T)
    assert np.abs(emp - full).max() < 0.05 * np.abs(full).max()
    exact = post.sample([[0.5]], 3, random_state=1)
    np.testing.assert_allclose(exact[:, 0], np.broadcast_to([0.0, 5.0], (3, 2)), atol=1e-6)


# ---------------------------------------------------------------- likelihood
def naive_lml(gp, x, y):
    k = kernel_by_hand(gp, x, x) + np.diag(np.tile(gp.noise_variance_, len(x)))
    return multivariate_normal(gp.gmr.predict(x)[0].ravel(), k).logpdf(y.ravel())


@pytest.mark.parametrize("kernel", KERNELS, ids=repr)
def test_structured_likelihood_equals_naive(b_model, kernel):
    x, y, _, gmr = b_model
    idx = np.concatenate([np.arange(0, 200, 10) + 200 * m for m in range(3)])  # 3 demos x 20 shared times
    xs, ys = x[idx], y[idx]
    gp = gmrgp.GMRGP(gmr, kernels=kernel, noise_variance=[0.02, 0.01])
    assert gmrgp._engine.dense.repeated_input_count(xs) == 3
    value = gp.log_marginal_likelihood(xs, ys)
    np.testing.assert_allclose(value, naive_lml(gp, xs, ys), rtol=1e-8)
    perm = np.random.default_rng(0).permutation(len(xs))  # no repeated blocks: the general path
    assert gmrgp._engine.dense.repeated_input_count(xs[perm]) == 1
    np.testing.assert_allclose(gp.log_marginal_likelihood(xs[perm], ys[perm]), value, rtol=1e-8)


@pytest.mark.parametrize("kernel", KERNELS, ids=repr)
@pytest.mark.parametrize("shuffle", [False, True])
def test_likelihood_gradient_matches_finite_differences(b_model, kernel, shuffle):
    x, y, _, gmr = b_model
    idx = np.concatenate([np.arange(0, 200, 8) + 200 * m for m in range(4)])
    if shuffle:
        idx = np.random.default_rng(1).permutation(idx)
    gp = gmrgp.GMRGP(gmr, kernels=[kernel.with_theta(kernel.theta - 0.2 * c) for c in range(6)],
                     noise_variance=[0.03, 0.01])
    value, grad = gp.log_marginal_likelihood(x[idx], y[idx], eval_gradient=True)
    theta, eps = gp.theta, 1e-6
    fd = []
    for i in range(theta.size):
        e = np.zeros_like(theta)
        e[i] = eps
        up = gp._with_theta(theta + e).log_marginal_likelihood(x[idx], y[idx])
        down = gp._with_theta(theta - e).log_marginal_likelihood(x[idx], y[idx])
        fd.append((up - down) / (2 * eps))
    np.testing.assert_allclose(grad, fd, rtol=1e-5, atol=1e-4 * (1 + np.abs(value)) * 1e-3)


def test_fit_maximises_the_likelihood_within_bounds(b_model):
    x, y, _, gmr = b_model
    gp = gmrgp.GMRGP(gmr, lengthscales=1.0, noise_variance=1e-4)  # the paper's bounds, as the figures pass them
    before = gp.log_marginal_likelihood(x, y)
    out = gp.fit(x, y, lengthscale_bounds=(0.01, 10.0), noise_bounds=(1e-3, 0.05))
    assert out is gp
    after = gp.log_marginal_likelihood(x, y)
    assert after > before
    assert ((gp.lengthscales_ >= 0.01 - 1e-12) & (gp.lengthscales_ <= 10 + 1e-9)).all()
    assert ((gp.noise_variance_ >= 1e-3 - 1e-15) & (gp.noise_variance_ <= 0.05 + 1e-12)).all()
    # a local maximum: no coordinate step inside the box improves the likelihood
    lo, hi = np.log([0.01] * 6 + [1e-3] * 2), np.log([10.0] * 6 + [0.05] * 2)
    for i in range(gp.theta.size):
        for step in (-0.05, 0.05):
            th = gp.theta.copy()
            th[i] = np.clip(th[i] + step, lo[i], hi[i])
            assert gp._with_theta(th).log_marginal_likelihood(x, y) <= after + 1e-6 * abs(after)


def test_real_letter_b_pipeline(real_b_demos):
    x, y = gmrgp.stack_demos(real_b_demos)
    gmm = gmrgp.GaussianMixture(6).fit(np.hstack([x, y]), n_demos=5)
    gp = gmrgp.GMRGP(gmrgp.GMR(gmm, 1)).fit(x, y)
    assert gp.fit_result_.success
    idx = np.concatenate([np.arange(0, 200, 10) + 200 * m for m in range(5)])
    np.testing.assert_allclose(gp.log_marginal_likelihood(x[idx], y[idx]), naive_lml(gp, x[idx], y[idx]), rtol=1e-8)
    tv = np.array([[0.01], [1.0], [2.0]])
    prior_mean, prior_cov = gp.predict(tv)
    yv = prior_mean + 1.5 * np.sqrt(np.diagonal(prior_cov, axis1=1, axis2=2)) * [[1, -1], [-1, 1], [1, 1]]
    post = gp.condition(tv, yv, 1e-4)
    mean, cov = post.predict(tv)
    np.testing.assert_allclose(mean, yv, atol=1e-3)
    assert (np.diagonal(cov, axis1=1, axis2=2) <= 1.01e-4).all()


# ---------------------------------------------------------------- bad input
def test_bad_input_names_the_argument(b_model):
    _, _, _, gmr = b_model
    gp = gmrgp.GMRGP(gmr)
    with pytest.raises(ValueError, match=r"y_via has 3 columns, expected 2 \(output dimensions\)"):
        gp.condition([[0.5]], [[1.0, 2.0, 3.0]])
    with pytest.raises(ValueError, match=r"y_via has 2 rows but x_via has 1"):
        gp.condition([[0.5]], [[1.0, 2.0], [3.0, 4.0]])
    with pytest.raises(ValueError, match="x_via contains 1 non-finite"):
        gp.condition([[np.nan]], [[1.0, 2.0]])
    with pytest.raises(ValueError, match="lengthscales must be positive"):
        gmrgp.GMRGP(gmr, lengthscales=-1.0)
    with pytest.raises(ValueError, match=r"lengthscales must be a scalar or have shape \(6,\)"):
        gmrgp.GMRGP(gmr, lengthscales=[1.0, 2.0])
    with pytest.raises(ValueError, match="noise_variance must be positive"):
        gmrgp.GMRGP(gmr, noise_variance=0.0)
    with pytest.raises(ValueError, match="via_variance must be non-negative"):
        gp.condition([[0.5]], [[1.0, 2.0]], -1.0)
    with pytest.raises(ValueError, match="via_variance must be None, a scalar"):
        gp.condition([[0.5]], [[1.0, 2.0]], np.ones((2, 2)))
    with pytest.raises(ValueError, match=r"x has 2 columns, expected 1 \(input dimensions\)"):
        gp.predict(np.zeros((3, 2)))
    with pytest.raises(ValueError, match="lengthscale_bounds"):
        gp.fit(np.zeros((4, 1)), np.zeros((4, 2)), lengthscale_bounds=(0.0, 1.0))
    with pytest.raises(ValueError, match="x has 4 rows but y has 3"):
        gp.log_marginal_likelihood(np.zeros((4, 1)), np.zeros((3, 2)))
    with pytest.raises(ValueError, match="fit the prior"):
        gp.condition([[0.5]], [[1.0, 2.0]]).fit(np.zeros((4, 1)), np.zeros((4, 2)))
    with pytest.raises(ValueError, match="kernels of a conditioned model cannot change"):
        gp.condition([[0.5]], [[1.0, 2.0]]).kernels_ = gp.kernels_


def test_ill_conditioned_via_points_report_a_remedy(b_model):
    """Contradictory exact via-points are detected before any factorisation (the same answer on every CPU)."""
    _, _, _, gmr = b_model
    gp = gmrgp.GMRGP(gmr, lengthscales=5.0)
    with pytest.raises(gmrgp.IllConditionedError, match=r"via-point 0 and via-point 1 .*via_variance") as info:
        gp.condition([[1.0], [1.0]], [[0.0, 0.0], [1.0, 1.0]], 0.0)
    assert isinstance(info.value, ValueError)
    # within the relative input tolerance, and against a via-point the model already holds
    post = gp.condition([[0.2], [1.0]], [[0.0, 0.0], [0.5, 0.5]], 0.0)
    with pytest.raises(gmrgp.IllConditionedError, match=r"via-point 1 and via-point 2 \(counting the model's 2"):
        post.condition([[1.0 + 1e-12]], [[1.0, 1.0]], 0.0)
    # a singular matrix that no rounding makes definite: LAPACK's own failure (a zero noise on a zero-variance
    # output far from every component is an exact zero pivot) and a rounded zero pivot both raise with a remedy
    from gmrgp._engine.linalg import cholesky
    with pytest.raises(gmrgp.IllConditionedError, match="raise noise_variance"):
        cholesky(np.zeros((2, 2)), "a zero matrix")
    a = np.array([[1.0, 1.0], [1.0, 1.0 + 1e-15]])  # pivot² = 1e-15 <= PIVOT_RTOL · 1: a rounded zero
    with pytest.raises(gmrgp.IllConditionedError, match="pivot 2"):
        cholesky(a, "a rank-one matrix")


def test_duplicated_via_points_are_merged_as_a_product_of_gaussians(b_model):
    """Equal values merge (noises combined); noisy different values merge exactly as two observations do."""
    _, _, _, gmr = b_model
    gp = gmrgp.GMRGP(gmr, lengthscales=0.3)
    t = np.linspace(0, 2, 41)[:, None]
    merged = gp.condition([[0.5], [1.0], [0.5]], [[1.0, 2.0], [0.0, 0.0], [1.0, 2.0]], [0.0, 1e-3, 1e-3])
    assert merged.x_via_.shape == (2, 1)
    exact = gp.condition([[0.5], [1.0]], [[1.0, 2.0], [0.0, 0.0]], [0.0, 1e-3])
    for a, b in zip(merged.predict(t), exact.predict(t)):
        np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-12)
    # two noisy observations of one point: dense conditioning on both equals the merged model
    tv, yv = np.array([[0.7], [0.7], [1.5]]), np.array([[1.0, 2.0], [3.0, -1.0], [0.0, 1.0]])
    noise = np.stack([np.diag([1e-2, 2e-2]), [[3e-2, 1e-2], [1e-2, 2e-2]], 1e-3 * np.eye(2)])
    post = gp.condition(tv, yv, noise)
    assert post.x_via_.shape == (2, 1)
    ref_mean, ref_cov = dense_posterior(gp, t, tv, yv, noise)
    mean, full = post.predict(t, full_cov=True)
    np.testing.assert_allclose(mean, ref_mean, rtol=1e-8, atol=1e-9)
    np.testing.assert_allclose(full, ref_cov, rtol=1e-8, atol=1e-9)
    # the same merge when the duplicate comes later, against a held via-point
    later = gp.condition(tv[:1], yv[:1], noise[:1]).condition(tv[1:], yv[1:], noise[1:])
    for a, b in zip(later.predict(t), post.predict(t)):
        np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("kernel", ["matern52", "matern32", "rbf"])
def test_one_point_fast_path_equals_the_batched_path(b_model, kernel):
    """A single time goes through a float-arithmetic path; it must agree with the vectorised one."""
    _, _, _, gmr = b_model
    gp = gmrgp.GMRGP(gmr, lengthscales=np.linspace(0.1, 0.4, 6), kernels=kernel, noise_variance=[1e-3, 2e-3])
    post = gp.condition([[0.1], [0.9], [1.7]], [[-5.0, -10.0], [1.0, 1.5], [6.0, -4.0]])
    t = np.random.default_rng(0).uniform(-0.5, 2.5, 25)
    for model in (gp, post):
        batch_mean, batch_cov = model.predict(t[:, None])
        for include_noise in (False, True):
            _, noisy = model.predict(t[:, None], include_noise=include_noise)
            for i, ti in enumerate(t):
                for x in ([[ti]], ti, [ti]):
                    mean, cov = model.predict(x, include_noise=include_noise)
                    assert mean.shape == (1, 2) and cov.shape == (1, 2, 2)
                    np.testing.assert_allclose(mean[0], batch_mean[i], rtol=1e-12, atol=1e-12)
                    np.testing.assert_allclose(cov[0], noisy[i], rtol=1e-10, atol=1e-13)
    with pytest.raises(ValueError, match="x contains 1 non-finite"):
        post.predict([[np.nan]])


# ---------------------------------------------------------------- the marginal path (workspaces, triangular products)
TEXTBOOK = {"matern52": lambda s: (1 + np.sqrt(5) * s + 5 * s**2 / 3) * np.exp(-np.sqrt(5) * s),
            "matern32": lambda s: (1 + np.sqrt(3) * s) * np.exp(-np.sqrt(3) * s),
            "rbf": lambda s: np.exp(-0.5 * s**2)}


@pytest.mark.parametrize("kernel", [gmrgp.Matern52(0.3), gmrgp.Matern32(0.3), gmrgp.RBF(0.3)], ids=repr)
def test_accelerated_kernel_forms_equal_the_textbook_formula(kernel):
    """The in-place form (the formula of each built-in kernel) and the float form agree with the textbook."""
    s = np.random.default_rng(1).uniform(0.0, 6.0, (4, 3, 50))
    expected = TEXTBOOK[kernel.name](s)
    sigma, work = kernel.neg_scale * s, np.empty_like(s)
    np.testing.assert_allclose(kernel.profile_inplace(sigma, work), expected, rtol=1e-13, atol=1e-300)
    np.testing.assert_allclose(kernel.profile(s), expected, rtol=1e-13, atol=1e-300)
    r, inv_ls, h = [0.0, 0.4, 2.5], [1.0 / 0.3, 1.0 / 0.7], [0.25, 0.75]
    floats = np.array(kernel.weighted_values(r, inv_ls, h)).reshape(3, 2)
    np.testing.assert_allclose(floats, TEXTBOOK[kernel.name](np.multiply.outer(r, inv_ls)) * h, rtol=1e-13)

    class Custom(gmrgp.kernels.Stationary):  # a user kernel without the accelerated forms falls back to profile
        def profile(self, s):
            return 1.0 / (1.0 + s * s)

    np.testing.assert_allclose(Custom(1.0).profile_inplace(-s, work), 1.0 / (1.0 + s * s), rtol=1e-15)
    generic = np.array(Custom(1.0).weighted_values(r, inv_ls, h)).reshape(3, 2)
    np.testing.assert_allclose(generic, 1.0 / (1.0 + np.multiply.outer(r, inv_ls) ** 2) * h, rtol=1e-15)


class Matern72(gmrgp.kernels.PolynomialExponential):
    """A user's kernel stated once, by its coefficients: a = √7 s, (1 + a + 2a²/5 + a³/15) e^(−a)."""

    name = "matern72"
    scale, power, coefficients = np.sqrt(7.0), 1, (1.0, 1.0, 0.4, 1.0 / 15.0)


def test_a_polynomial_exponential_kernel_gets_every_form_from_its_coefficients(b_model):
    s = np.random.default_rng(2).uniform(0.0, 6.0, (3, 2, 40))
    a = np.sqrt(7.0) * s
    textbook = (1 + a + 2 * a**2 / 5 + a**3 / 15) * np.exp(-a)
    k = Matern72(0.4)
    np.testing.assert_allclose(k.profile(s), textbook, rtol=1e-13, atol=1e-300)
    np.testing.assert_allclose(k.profile_inplace(k.neg_scale * s, np.empty_like(s)), textbook, rtol=1e-13)
    r, inv_ls, h = [0.0, 0.4, 2.5], [1.0 / 0.3, 1.0 / 0.7], [0.25, 0.75]
    a = np.sqrt(7.0) * np.multiply.outer(r, inv_ls)
    np.testing.assert_allclose(np.array(k.weighted_values(r, inv_ls, h)).reshape(3, 2),
                               (1 + a + 2 * a**2 / 5 + a**3 / 15) * np.exp(-a) * h, rtol=1e-13)
    eps = 1e-6  # −s k'(s), against a central difference of the textbook formula in log ℓ
    x = np.linspace(0.0, 2.0, 9)[:, None]
    numeric = (Matern72(0.4 * np.exp(eps))(x) - Matern72(0.4 * np.exp(-eps))(x)) / (2 * eps)
    np.testing.assert_allclose(k.gradient(x)[..., 0], numeric, rtol=1e-7, atol=1e-9)
    post = gmrgp.GMRGP(b_model[3], kernels=k).condition([[0.5], [1.2]], [[0.0, 0.0], [1.0, -1.0]])
    one, batch = post.predict([[0.8]]), post.predict(np.array([[0.8], [1.0]]))  # float path = array path
    np.testing.assert_allclose(one[1], batch[1][:1], rtol=1e-10, atol=1e-12 * np.abs(batch[1]).max())


def marginal_blocks(full, d):
    return np.array([full[d * i:d * i + d, d * i:d * i + d] for i in range(full.shape[0] // d)])


@pytest.mark.parametrize("kernel", KERNELS[3:], ids=repr)
def test_posterior_marginals_with_composite_kernels(b_model, kernel):
    """Composite kernels take the general weight path; the marginals equal the joint covariance's blocks."""
    _, _, _, gmr = b_model
    post = gmrgp.GMRGP(gmr, kernels=kernel).condition([[1.2], [0.1], [1.9], [0.6]],
                                                      [[1.0, 1.5], [-5.0, -10.0], [-3.0, -9.0], [0.0, 4.0]])
    t = np.linspace(0, 2, 23)[:, None]
    mean, full = post.predict(t, full_cov=True)
    ref_mean, ref_cov = dense_posterior(post, t, post.x_via_, post.y_via_, post.via_variance_)
    np.testing.assert_allclose(mean, ref_mean, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(full, ref_cov, rtol=1e-8, atol=1e-9)
    m, marg = post.predict(t)
    np.testing.assert_allclose(m, mean, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(marg, marginal_blocks(full, 2), rtol=1e-9, atol=1e-12)


def test_posterior_does_not_depend_on_the_order_of_via_points(b_model):
    """The triangular products follow the order of the via-points; any order gives the same posterior."""
    _, _, _, gmr = b_model
    gp = gmrgp.GMRGP(gmr, lengthscales=np.linspace(0.15, 0.4, 6))
    tv = np.array([[0.1], [0.5], [0.9], [1.3], [1.9]])
    yv = np.array([[-5.0, -10.0], [2.0, 3.0], [1.0, 1.5], [4.0, 0.0], [-3.0, -9.0]])
    t = np.linspace(-0.2, 2.2, 101)[:, None]
    ref = gp.condition(tv, yv).predict(t)
    for seed in range(3):
        perm = np.random.default_rng(seed).permutation(5)
        for a, b in zip(gp.condition(tv[perm], yv[perm]).predict(t), ref):
            np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12)


def test_marginals_in_blocks_equal_point_by_point(b_model):
    """More points than one block (and an uneven tail), unsorted: each equals its own one-point prediction."""
    _, _, _, gmr = b_model
    post = gmrgp.GMRGP(gmr, lengthscales=0.25).condition([[0.2], [1.0], [1.8]], [[-4.0, -9.0], [0.5, 1.0], [-3, -9]])
    t = np.random.default_rng(2).uniform(-0.5, 2.5, 2 * gmrgp._engine.dense.BLOCK + 37)
    mean, cov = post.predict(t[:, None])
    assert mean.shape == (t.size, 2) and cov.shape == (t.size, 2, 2)
    for i in np.linspace(0, t.size - 1, 40).astype(int):
        m1, c1 = post.predict([[t[i]]])
        np.testing.assert_allclose(mean[i], m1[0], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(cov[i], c1[0], rtol=1e-10, atol=1e-13)
    first = post.predict(t[:100, None])  # a different size reuses nothing stale
    np.testing.assert_allclose(first[1], cov[:100], rtol=1e-13, atol=1e-15)


def test_multi_input_posterior_marginals():
    """Two inputs: distances are Euclidean; the marginal path equals dense conditioning."""
    rng = np.random.default_rng(3)
    x = rng.uniform(-1, 1, (400, 2))
    y = np.column_stack([np.sin(2 * x[:, 0]) + x[:, 1], np.cos(x[:, 1]) * x[:, 0]])
    y += 0.05 * rng.standard_normal((400, 2))
    gmr = gmrgp.GMR(gmrgp.GaussianMixture(3, init="kmeans", random_state=0).fit(np.hstack([x, y])), 2)
    gp = gmrgp.GMRGP(gmr, lengthscales=[0.5, 0.7, 0.9])
    xv, yv = rng.uniform(-1, 1, (4, 2)), rng.standard_normal((4, 2))
    post = gp.condition(xv, yv)
    xq = rng.uniform(-1.2, 1.2, (30, 2))
    mean, cov = post.predict(xq)
    ref_mean, ref_cov = dense_posterior(gp, xq, xv, yv, post.via_variance_)
    np.testing.assert_allclose(mean, ref_mean, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(cov, marginal_blocks(ref_cov, 2), rtol=1e-8, atol=1e-10)


def test_predictions_are_thread_safe_and_models_pickle(b_model):
    """Each thread has its own scratch arrays; a pickled posterior predicts identically."""
    import pickle
    from concurrent.futures import ThreadPoolExecutor

    _, _, _, gmr = b_model
    post = gmrgp.GMRGP(gmr, lengthscales=0.3).condition([[0.2], [1.0], [1.8]], [[-4.0, -9.0], [0.5, 1.0], [-3, -9]])
    grids = [np.linspace(0, 2, 300 + 50 * i)[:, None] for i in range(8)]
    serial = [post.predict(g) for g in grids]
    with ThreadPoolExecutor(4) as pool:
        for _ in range(5):
            for (m, c), (ms, cs) in zip(pool.map(post.predict, grids), serial):
                np.testing.assert_array_equal(m, ms)
                np.testing.assert_array_equal(c, cs)
    clone = pickle.loads(pickle.dumps(post))
    for a, b in zip(clone.predict(grids[3]), serial[3]):
        np.testing.assert_array_equal(a, b)


# ---------------------------------------------------------------- incremental conditioning (block updates)
def assert_same_posterior(a, b, t, rtol=1e-10):
    """Mean and joint covariance equal to ``rtol`` relative to their largest entry."""
    (ma, ca), (mb, cb) = a.predict(t, full_cov=True), b.predict(t, full_cov=True)
    np.testing.assert_allclose(ma, mb, rtol=0, atol=rtol * np.abs(mb).max())
    np.testing.assert_allclose(ca, cb, rtol=0, atol=rtol * np.abs(cb).max())


def test_adding_via_points_extends_the_factor_and_equals_conditioning_from_scratch(b_model):
    _, _, _, gmr = b_model
    gp = gmrgp.GMRGP(gmr, lengthscales=np.linspace(0.2, 0.5, 6), noise_variance=[1e-3, 2e-3])
    tv = np.array([[0.1], [0.6], [1.1], [1.6], [1.9]])
    yv = np.array([[-5.0, -10.0], [2.0, 3.0], [1.0, 1.5], [4.0, 0.0], [-3.0, -9.0]])
    t = np.linspace(-0.2, 2.2, 37)[:, None]
    scratch = gp.condition(tv, yv)
    step = gp.condition(tv[:2], yv[:2])
    factor_before, gains_before = step._factor.chol, step._tri_blocks
    step = step.condition(tv[2:3], yv[2:3]).condition(tv[3:], yv[3:])
    np.testing.assert_array_equal(step._factor.chol[:4, :4], factor_before)  # the old block is reused, not redone
    assert all(a is b for a, b in zip(step._tri_blocks[:2], gains_before))  # and so are the gains of its rows
    assert_same_posterior(step, scratch, t)
    np.testing.assert_array_equal(step.x_via_, scratch.x_via_)
    # the fast paths of the incrementally conditioned model agree with dense conditioning
    ref_mean, ref_cov = dense_posterior(gp, t, tv, yv, [np.diag([1e-3, 2e-3])] * 5)
    mean, marg = step.predict(t)
    np.testing.assert_allclose(mean, ref_mean, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(marg, marginal_blocks(ref_cov, 2), rtol=1e-8, atol=1e-10)
    for i in (0, 17, 36):
        m1, c1 = step.predict(t[i, 0])
        np.testing.assert_allclose(m1[0], mean[i], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(c1[0], marg[i], rtol=1e-10, atol=1e-13)


@pytest.mark.parametrize("index", [0, 2, -1])
def test_moving_a_via_point_equals_conditioning_from_scratch(b_model, index):
    _, _, _, gmr = b_model
    gp = gmrgp.GMRGP(gmr, lengthscales=np.linspace(0.2, 0.5, 6), noise_variance=[1e-3, 2e-3])
    tv = np.array([[0.1], [0.6], [1.1], [1.6]])
    yv = np.array([[-5.0, -10.0], [2.0, 3.0], [1.0, 1.5], [4.0, 0.0]])
    noise = np.stack([np.zeros((2, 2)), 1e-2 * np.eye(2), [[3e-3, 1e-3], [1e-3, 2e-3]], 1e-3 * np.eye(2)])
    post = gp.condition(tv, yv, noise)
    moved = post.replace_via_point(index, [[0.85]], [[0.5, -1.0]], 5e-3)
    keep = np.delete(np.arange(4), index)
    scratch = gp.condition(np.vstack([tv[keep], [[0.85]]]), np.vstack([yv[keep], [[0.5, -1.0]]]),
                           np.concatenate([noise[keep], 5e-3 * np.eye(2)[None]]))
    t = np.linspace(-0.2, 2.2, 41)[:, None]
    assert_same_posterior(moved, scratch, t)
    assert moved.x_via_.shape == (4, 1) and post.x_via_[index % 4, 0] == tv[index % 4, 0]  # a new model
    ref_mean, ref_cov = dense_posterior(gp, t, scratch.x_via_, scratch.y_via_, scratch.via_variance_)
    mean, marg = moved.predict(t)
    np.testing.assert_allclose(mean, ref_mean, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(marg, marginal_blocks(ref_cov, 2), rtol=1e-8, atol=1e-10)
    m1, c1 = moved.predict(0.85)  # the one-point path at the moved point
    m2, c2 = moved.predict([[0.85], [0.9]])
    np.testing.assert_allclose(m1, m2[:1], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(c1, c2[:1], rtol=1e-10, atol=1e-13)
    # the default noise is the model's Σ_ε; a move onto another via-point's input merges with it
    onto = post.replace_via_point(0, [[1.1]], [[1.0, 1.5]])
    assert onto.x_via_.shape == (3, 1)
    with pytest.raises(ValueError, match="index must lie in"):
        post.replace_via_point(4, [[0.5]], [[0.0, 0.0]])
    with pytest.raises(TypeError, match="index"):
        post.replace_via_point(1.5, [[0.5]], [[0.0, 0.0]])
    with pytest.raises(ValueError, match="one via-point"):
        post.replace_via_point(0, [[0.5], [0.7]], [[0.0, 0.0], [1.0, 1.0]])


# ---------------------------------------------------------------- a user's kernel on every path
class Cauchy(gmrgp.kernels.Stationary):
    """A user's kernel: only the formula and its log-lengthscale derivative."""

    name = "cauchy"

    def profile(self, s):
        return 1.0 / (1.0 + s * s)

    def profile_dlog(self, s):
        return 2.0 * s * s / (1.0 + s * s) ** 2


def test_a_user_kernel_with_only_its_formula_works_on_every_path(b_model):
    x, y, _, gmr = b_model
    gp = gmrgp.GMRGP(gmr, kernels=[Cauchy(0.2 + 0.05 * c) for c in range(6)], noise_variance=[1e-3, 2e-3])
    tv, yv = np.array([[0.1], [0.9], [1.7]]), np.array([[-5.0, -10.0], [1.0, 1.5], [6.0, -4.0]])
    post = gp.condition(tv, yv)
    t = np.linspace(0, 2, 15)[:, None]
    ref_mean, ref_cov = dense_posterior(gp, t, tv, yv, [np.diag([1e-3, 2e-3])] * 3)
    mean, full = post.predict(t, full_cov=True)
    np.testing.assert_allclose(mean, ref_mean, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(full, ref_cov, rtol=1e-8, atol=1e-9)
    m, marg = post.predict(t)  # the in-place weight path
    np.testing.assert_allclose(marg, marginal_blocks(full, 2), rtol=1e-9, atol=1e-12)
    for i in (0, 7, 14):  # the one-point float path
        m1, c1 = post.predict(t[i, 0])
        np.testing.assert_allclose(m1[0], m[i], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(c1[0], marg[i], rtol=1e-10, atol=1e-13)
    idx = np.concatenate([np.arange(0, 200, 10) + 200 * k for k in range(3)])
    np.testing.assert_allclose(gp.log_marginal_likelihood(x[idx], y[idx]), naive_lml(gp, x[idx], y[idx]), rtol=1e-8)
    _, grad = gp.log_marginal_likelihood(x[idx], y[idx], eval_gradient=True)
    e = 1e-6 * np.eye(gp.theta.size)[0]
    fd = (gp._with_theta(gp.theta + e).log_marginal_likelihood(x[idx], y[idx])
          - gp._with_theta(gp.theta - e).log_marginal_likelihood(x[idx], y[idx])) / 2e-6
    np.testing.assert_allclose(grad[0], fd, rtol=1e-4)

    class NoFormula(gmrgp.kernels.Stationary):
        pass

    with pytest.raises(NotImplementedError, match="must define profile"):
        NoFormula(1.0)(np.zeros((2, 1)))


def test_fit_keeps_the_constructor_arguments_and_sets_the_fitted_attributes(b_model):
    """scikit-learn style: the constructor's arguments stay as given; fitted values end in ``_``."""
    x, y, _, gmr = b_model
    gp = gmrgp.GMRGP(gmr, lengthscales=0.7, noise_variance=2e-3)
    np.testing.assert_array_equal(gp.lengthscales_, np.full(gmr.n_components, 0.7))
    np.testing.assert_array_equal(gp.noise_variance_, np.full(gmr.n_outputs, 2e-3))
    gp.fit(x[::4], y[::4], lengthscale_bounds=(0.01, 10.0), noise_bounds=(1e-3, 0.05), max_iter=20)
    assert gp.lengthscales == 0.7 and gp.noise_variance == 2e-3 and gp.kernels is None
    assert not np.allclose(gp.lengthscales_, 0.7)  # the likelihood moved them
    np.testing.assert_allclose(gp.lengthscales_, [k.lengthscale for k in gp.kernels_])
    np.testing.assert_allclose(gp.theta, np.log(np.concatenate([gp.lengthscales_, gp.noise_variance_])))


@pytest.mark.parametrize("value", ["0.5", ["a"], [[0.1, 0.2], [0.3]], object(), None, np.nan])
def test_a_bad_single_time_gets_the_checked_paths_error(b_model, value):
    """The one-point fast path takes only one finite number: anything else goes through the checked path, whose
    error names the argument."""
    gp = gmrgp.GMRGP(b_model[3], lengthscales=0.3)
    post = gp.condition([[0.5]], [[0.0, 0.0]])
    with pytest.raises((TypeError, ValueError), match="^x"):
        post.predict(value)


@pytest.mark.parametrize("value", [0.5, 2, np.float32(0.25), [0.5], [[0.5]], np.array([[3]])])
def test_one_number_takes_the_fast_path_with_the_checked_paths_result(b_model, value):
    gp = gmrgp.GMRGP(b_model[3], lengthscales=0.3)
    post = gp.condition([[0.5], [1.5]], [[0.0, 0.0], [1.0, -1.0]])
    t = float(np.asarray(value).item())
    mean, cov = post.predict(value)
    ref_mean, ref_cov = post.predict(np.array([[t], [t + 1.0]]))  # two points: the checked, vectorised path
    np.testing.assert_allclose(mean, ref_mean[:1], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(cov, ref_cov[:1], rtol=1e-10, atol=1e-12 * np.abs(ref_cov).max())


def test_single_thread_blas_limits_and_restores_every_blas_library():
    threadpoolctl = pytest.importorskip("threadpoolctl")
    from gmrgp._engine.linalg import single_thread_blas

    def blas_threads():
        return [i["num_threads"] for i in threadpoolctl.threadpool_info() if i["user_api"] == "blas"]

    with threadpoolctl.threadpool_limits(2, user_api="blas"):  # conftest pins one thread: start from two
        before = blas_threads()
        assert before and all(n == 2 for n in before)
        for _ in range(2):  # the controller is made once and reused
            with single_thread_blas():
                assert all(n == 1 for n in blas_threads())
            assert blas_threads() == before
