"""The baselines of the paper's comparison: MOGP (LMC kernel), GMR with via-points, ProMP and KMP.

Every test checks a defining property against an independent computation (naive dense Gaussian algebra).
"""

import warnings

import numpy as np
import pytest
from scipy.stats import multivariate_normal
from threadpoolctl import threadpool_limits

import gmrgp

threadpool_limits(1)


def fig3_gmr():
    gmm = gmrgp.GaussianMixture.from_params(
        [0.5, 0.5], [[0.3, 1.4], [1.7, 0.4]], [[[0.25, -0.07], [-0.07, 0.25]], 0.08 * np.eye(2)]
    )
    return gmrgp.GMR(gmm, 1)


def small_demos(n=14, m=3, seed=0):
    """M noisy copies of a smooth 2-D curve at shared times (stacked like stack_demos)."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 1.0, n)[:, None]
    base = np.column_stack([np.sin(3 * t[:, 0]), np.cos(2 * t[:, 0]) + t[:, 0]])
    y = np.vstack([base + 0.1 * rng.standard_normal(base.shape) for _ in range(m)])
    return np.tile(t, (m, 1)), y


def lmc_by_hand(model, x1, x2):
    """Σ_q k_q(x1, x2) ⊗ Υ_q, built block by block (time-major)."""
    coreg = model.coregionalisation_
    d = coreg.shape[1]
    out = np.zeros((len(x1) * d, len(x2) * d))
    for i, a in enumerate(x1):
        for j, b in enumerate(x2):
            for k, u in zip(model.kernels_, coreg):
                out[i * d:(i + 1) * d, j * d:(j + 1) * d] += k(a[None], b[None])[0, 0] * u
    return out


def naive_posterior(prior_mean, k_xx, k_sx, k_ss, y, mean_s):
    """Dense Gaussian conditioning: mean and covariance of f(s) given y = f(x) + ε, cov(y) = k_xx."""
    a = np.linalg.solve(k_xx, k_sx.T)
    return mean_s + a.T @ (y - prior_mean), k_ss - k_sx @ a


def make_mogp(mean="zero", rank=1, q=2, kernel="matern52", seed=1):
    rng = np.random.default_rng(seed)
    kw = {"mean_value": [0.3, -0.2]} if mean == "constant" else {}
    return gmrgp.MOGP(q, kernel=kernel, rank=rank, mean=mean, lengthscales=np.linspace(0.3, 0.8, q),
                      noise_variance=[0.02, 0.03], W=rng.standard_normal((q, 2, rank)),
                      kappa=rng.uniform(0.05, 0.3, (q, 2)), **kw)


# ---------------------------------------------------------------------------------------------- MOGP
@pytest.mark.parametrize("mean,rank,kernel", [("zero", 1, "matern52"), ("constant", 2, "rbf"),
                                               ("constant", 1, "matern32")])
def test_mogp_gradient_matches_finite_differences(mean, rank, kernel):
    x, y = small_demos()
    model = make_mogp(mean, rank, kernel=kernel)
    _value, grad = model.log_marginal_likelihood(x, y, eval_gradient=True)
    theta = model.theta
    assert grad.shape == theta.shape
    eps = 1e-6
    fd = np.array([(model._with_theta(theta + e).log_marginal_likelihood(x, y)
                    - model._with_theta(theta - e).log_marginal_likelihood(x, y)) / (2 * eps)
                   for e in eps * np.eye(theta.size)])
    np.testing.assert_allclose(grad, fd, rtol=1e-5, atol=1e-5 * np.abs(fd).max())


@pytest.mark.parametrize("repeated", [True, False])
def test_mogp_structured_likelihood_equals_naive(repeated):
    x, y = small_demos()
    if not repeated:
        x = x + np.random.default_rng(3).uniform(0, 0.01, x.shape)  # distinct inputs: no repeated structure
    model = make_mogp("constant")
    cov = lmc_by_hand(model, x, x) + np.diag(np.tile(model.noise_variance_, len(x)))
    naive = multivariate_normal(np.tile(model.mean_value_, len(x)), cov).logpdf(y.ravel())
    assert abs(model.log_marginal_likelihood(x, y) - naive) < 1e-8


def test_mogp_posterior_given_repeated_demos_equals_naive():
    x, y = small_demos()
    model = make_mogp("constant")
    model._condition_on_demos(x, y)  # what fit does after the MLE, here with fixed hyperparameters
    assert model.n_repeats_ == 3
    xs = np.linspace(-0.3, 1.4, 9)[:, None]
    cov = lmc_by_hand(model, x, x) + np.diag(np.tile(model.noise_variance_, len(x)))
    mean_s = np.tile(model.mean_value_, len(xs))
    exp_mean, exp_cov = naive_posterior(np.tile(model.mean_value_, len(x)), cov, lmc_by_hand(model, xs, x),
                                        lmc_by_hand(model, xs, xs), y.ravel(), mean_s)
    mean, full = model.predict(xs, full_cov=True)
    np.testing.assert_allclose(mean.ravel(), exp_mean, atol=1e-9)
    np.testing.assert_allclose(full, exp_cov, atol=1e-9)
    _, marg = model.predict(xs)
    blocks = np.stack([exp_cov[2 * i:2 * i + 2, 2 * i:2 * i + 2] for i in range(len(xs))])
    np.testing.assert_allclose(marg, blocks, atol=1e-9)
    _, noisy = model.predict(xs, include_noise=True)
    np.testing.assert_allclose(noisy - marg, np.broadcast_to(np.diag(model.noise_variance_), marg.shape))


def test_mogp_via_points_after_demos_equal_naive_and_noise_free_ones_are_exact():
    x, y = small_demos()
    model = make_mogp()
    model._condition_on_demos(x, y)
    xv, yv = np.array([[0.2], [0.75], [1.3]]), np.array([[1.0, 2.0], [-1.0, 0.5], [0.3, 0.3]])
    noise = np.stack([0.01 * np.eye(2), np.zeros((2, 2)), [[0.02, 0.005], [0.005, 0.01]]])
    post = model.condition(xv, yv, noise)
    x_all = np.vstack([x, xv])
    n_all = np.zeros((len(x_all) * 2, len(x_all) * 2))
    n_all[: len(x) * 2, : len(x) * 2] = np.diag(np.tile(model.noise_variance_, len(x)))
    for v in range(3):
        i = (len(x) + v) * 2
        n_all[i:i + 2, i:i + 2] = noise[v]
    xs = np.linspace(-0.3, 1.4, 7)[:, None]
    exp_mean, exp_cov = naive_posterior(np.zeros(len(x_all) * 2), lmc_by_hand(model, x_all, x_all) + n_all,
                                        lmc_by_hand(model, xs, x_all), lmc_by_hand(model, xs, xs),
                                        np.r_[y.ravel(), yv.ravel()], np.zeros(len(xs) * 2))
    mean, full = post.predict(xs, full_cov=True)
    np.testing.assert_allclose(mean.ravel(), exp_mean, atol=1e-8)
    np.testing.assert_allclose(full, exp_cov, atol=1e-8)
    exact = model.condition(xv[1:2], yv[1:2], 0.0)
    m_v, c_v = exact.predict(xv[1:2])
    np.testing.assert_allclose(m_v, yv[1:2], atol=1e-6)
    assert np.abs(c_v).max() < 1e-6
    # conditioning twice equals conditioning once on both sets; the original model is untouched
    twice = model.condition(xv[:1], yv[:1], noise[:1]).condition(xv[1:], yv[1:], noise[1:])
    np.testing.assert_allclose(twice.predict(xs)[0], mean, atol=1e-8)
    assert model.x_via_ is None and twice.x_via_.shape == (3, 1)


def test_mogp_fit_raises_likelihood_and_keeps_the_demonstrations():
    x, y = small_demos(n=20)
    model = gmrgp.MOGP(2, mean="constant", lengthscales=0.5, random_state=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # few iterations: may stop before convergence
        fitted = model.fit(x, y, max_iter=60)
    assert fitted is model and np.array_equal(model.x_train_, x) and model.n_repeats_ == 3
    start = gmrgp.MOGP(2, mean="constant", lengthscales=0.5)
    start._initialise(y, np.random.default_rng(0))
    assert model.log_marginal_likelihood(x, y) > start.log_marginal_likelihood(x, y)
    lo, hi = np.log([1e-3, 0.05])
    assert np.all((np.log(model.noise_variance_) >= lo - 1e-9) & (np.log(model.noise_variance_) <= hi + 1e-9))
    mean, _cov = model.predict(x[:20])
    assert np.abs(mean - y.reshape(3, 20, 2).mean(0)).max() < 0.2  # conditioned on the demonstrations
    samples = model.sample(x[:20], 4, random_state=0)
    assert samples.shape == (4, 20, 2)


# ---------------------------------------------------------------------------------------------- ProMP
def test_promp_weight_mean_reproduces_the_demonstrations_mean():
    t = np.linspace(0.0, 2.0, 60)[:, None]
    promp = gmrgp.ProMP(n_basis=12, reg=1e-10).fit(t, np.zeros((60, 2)))  # the basis of the time range [0, 2]
    phi = promp.basis(t)
    rng = np.random.default_rng(0)
    demos = [phi @ rng.standard_normal((12, 2)) for _ in range(4)]  # in the span of the basis
    promp.fit(np.tile(t, (4, 1)), np.vstack(demos))
    mean, _ = promp.predict(t)
    np.testing.assert_allclose(mean, np.mean(demos, axis=0), atol=1e-6)
    # on the B: the mean trajectory is reproduced up to the basis approximation
    demos_b = gmrgp.make_letter_b(5, 200, random_state=0)
    b = gmrgp.ProMP().fit(*gmrgp.stack_demos(demos_b))
    assert np.sqrt(((b.predict(gmrgp.time_input(200))[0] - np.mean(demos_b, axis=0)) ** 2).mean()) < 0.15


def test_promp_fit_demos_of_unequal_lengths_and_stacked_with_time_resets():
    demos = [np.column_stack([np.sin(np.linspace(0, 3, n)), np.linspace(0, 1, n)]) for n in (50, 60, 55)]
    a = gmrgp.ProMP(10).fit_demos(demos, dt=0.02)
    assert a.n_demos_ == 3 and a.weights_.shape == (3, 20)
    x = np.vstack([gmrgp.time_input(len(d), 0.02) for d in demos])
    b = gmrgp.ProMP(10).fit(x, np.vstack(demos))
    np.testing.assert_allclose(a.weight_mean_, b.weight_mean_)


def test_promp_conditioning_equals_direct_gaussian_conditioning():
    x, y = gmrgp.stack_demos(gmrgp.make_letter_b(5, 80, random_state=2))
    promp = gmrgp.ProMP(n_basis=15, reg=1e-3).fit(x, y)
    xv = np.array([[0.05], [0.4], [0.8]])
    yv = np.array([[-4.0, -10.0], [0.0, 1.0], [-3.0, -9.0]])
    noise = np.array([1e-3, 1e-2, 0.0])
    xs = np.linspace(0.0, 0.9, 11)[:, None]
    # independent: the joint Gaussian of the trajectory at [xs; xv] from the prior, conditioned by dense algebra
    mean, cov = promp.predict(np.vstack([xs, xv]), full_cov=True)
    n = len(xs) * 2
    k_vv = cov[n:, n:] + np.kron(np.diag(noise), np.eye(2))
    exp_mean, exp_cov = naive_posterior(mean.ravel()[n:], k_vv, cov[:n, n:], cov[:n, :n], yv.ravel(),
                                        mean.ravel()[:n])
    post = promp.condition(xv, yv, noise)
    m, c = post.predict(xs, full_cov=True)
    np.testing.assert_allclose(m.ravel(), exp_mean, atol=1e-7)
    np.testing.assert_allclose(c, exp_cov, atol=1e-7)
    m_v, c_v = post.predict(xv[2:])
    np.testing.assert_allclose(m_v, yv[2:], atol=1e-6)  # the noise-free via-point is passed exactly
    assert np.abs(c_v).max() < 1e-6
    _, marg = post.predict(xs)
    np.testing.assert_allclose(marg, np.stack([c[2 * i:2 * i + 2, 2 * i:2 * i + 2] for i in range(len(xs))]),
                               atol=1e-10)
    assert post.sample(xs, 3, random_state=0).shape == (3, len(xs), 2)


def test_promp_ledoit_wolf_intensity_and_the_shrunk_covariance():
    from gmrgp.baselines.promp import ledoit_wolf_shrinkage

    rng = np.random.default_rng(5)
    w = rng.standard_normal((6, 8)) @ rng.standard_normal((8, 8))
    # independent: the Ledoit-Wolf formula with the (n, p, p) outer products written out
    x = w - w.mean(0)
    s = x.T @ x / 6
    m = np.trace(s) / 8
    d2 = np.sum((s - m * np.eye(8)) ** 2)
    b2 = sum(np.sum((np.outer(xk, xk) - s) ** 2) for xk in x) / 36
    assert ledoit_wolf_shrinkage(w) == pytest.approx(min(b2, d2) / d2, rel=1e-12)
    t = np.linspace(0.0, 1.0, 40)[:, None]
    demos = gmrgp.make_letter_b(5, 40, random_state=1)
    x, y = np.tile(t, (5, 1)), np.vstack(demos)
    plain = gmrgp.ProMP(8, reg=1e-6, shrinkage=0.0).fit(x, y)
    np.testing.assert_allclose(plain.weight_cov_, np.cov(plain.weights_.T) + 1e-6 * np.eye(16), atol=1e-12)
    half = gmrgp.ProMP(8, reg=1e-6, shrinkage=0.5).fit(x, y)
    sample = np.cov(half.weights_.T)
    np.testing.assert_allclose(half.weight_cov_, 0.5 * sample + (0.5 * np.trace(sample) / 16 + 1e-6) * np.eye(16),
                               atol=1e-12)
    lw = gmrgp.ProMP(8, reg=1e-6).fit(x, y)  # the default: Ledoit-Wolf, full rank with 5 demonstrations
    assert lw.shrinkage_ == pytest.approx(ledoit_wolf_shrinkage(lw.weights_)) and 0.0 < lw.shrinkage_ < 1.0
    assert np.linalg.matrix_rank(plain.weight_cov_ - 1e-6 * np.eye(16)) == 4
    assert np.linalg.eigvalsh(lw.weight_cov_).min() > 0.1 * np.trace(lw.weight_cov_) / 16 * lw.shrinkage_
    np.testing.assert_allclose(lw.weight_mean_, plain.weight_mean_)  # the mean is untouched


@pytest.mark.parametrize("value, error", [(-0.1, ValueError), (1.5, ValueError), ("oas", ValueError),
                                          (True, TypeError)])
def test_promp_shrinkage_is_checked(value, error):
    with pytest.raises(error, match="shrinkage"):
        gmrgp.ProMP(shrinkage=value)


def test_promp_log_marginal_likelihood_is_the_sum_over_demonstrations():
    x, y = gmrgp.stack_demos(gmrgp.make_letter_b(3, 40, random_state=4))
    promp = gmrgp.ProMP(8).fit(x, y)
    expected = 0.0
    for k in range(3):
        mean, cov = promp.predict(x[k * 40:(k + 1) * 40], full_cov=True, include_noise=True)
        expected += multivariate_normal(mean.ravel(), cov).logpdf(y[k * 40:(k + 1) * 40].ravel())
    assert promp.log_marginal_likelihood(x, y) == pytest.approx(expected, rel=1e-9)


# ---------------------------------------------------------------------------------------------- KMP
def kmp_by_hand(kmp, xs):
    """KMP mean k*(K + λΣ)⁻¹μ and covariance N/λ_c (k** − k*(K + λ_cΣ)⁻¹k*ᵀ) with dense inverses."""
    n, d = kmp.mean_db_.shape
    k = np.kron(kmp.kernel_(kmp.x_db_), np.eye(d))
    sig = np.zeros_like(k)
    for i in range(n):
        sig[i * d:(i + 1) * d, i * d:(i + 1) * d] = kmp.cov_db_[i]
    means, covs = [], []
    for x in xs:
        ks = np.kron(kmp.kernel_(x[None], kmp.x_db_), np.eye(d))
        means.append(ks @ np.linalg.inv(k + kmp.lambda_mean * sig) @ kmp.mean_db_.ravel())
        covs.append(n / kmp.lambda_cov * (np.eye(d) - ks @ np.linalg.inv(k + kmp.lambda_cov * sig) @ ks.T))
    return np.array(means), np.array(covs)


def test_kmp_matches_the_formulas_of_huang_et_al():
    x, y = gmrgp.stack_demos(gmrgp.make_letter_b(5, 60, random_state=0))
    gmr = gmrgp.GMR(gmrgp.GaussianMixture(4).fit(np.hstack([x, y]), n_demos=5), 1)
    kmp = gmrgp.KMP(gmr, x[:60:2], lambda_mean=0.5, lambda_cov=10.0, kernel="rbf", lengthscale=0.1)
    kmp = kmp.condition([[0.33], [0.9]], [[0.0, 0.0], [1.0, -1.0]], [1e-3, 1e-2])
    xs = np.linspace(0.0, 0.7, 9)[:, None]
    exp_mean, exp_cov = kmp_by_hand(kmp, xs)
    mean, cov = kmp.predict(xs)
    np.testing.assert_allclose(mean, exp_mean, atol=1e-7)
    np.testing.assert_allclose(cov, exp_cov, atol=1e-7)


def test_kmp_without_via_points_reproduces_the_gmr_reference():
    gmr = fig3_gmr()
    x_ref = np.linspace(-0.8, 2.8, 100)[:, None]
    ref_mean, ref_cov = gmr.predict(x_ref)
    errors = [np.abs(gmrgp.KMP(gmr, x_ref, lam, 300.0, lengthscale=0.3).predict(x_ref)[0] - ref_mean).max()
              for lam in (1e-2, 1e-4)]
    assert errors[1] < 1e-3  # mean: within 1e-3 of the GMR mean for λ = 1e-4 (the y range is about 1.5)
    assert errors[1] < errors[0]  # and converging as λ → 0
    # covariance: with λ_c ≈ 3 N the KMP variance follows the reference only approximately: median ratio within
    # 30 %, within a factor 3 away from the ends of x_ref, larger near them (N/λ_c (k** − k*(K + λ_cΣ)⁻¹k*ᵀ) is a
    # kernel smoother's residual, which grows at the boundary and depends on λ_c)
    cov = gmrgp.KMP(gmr, x_ref, 1e-4, 300.0, lengthscale=0.3).predict(x_ref)[1]
    ratio = cov[:, 0, 0] / ref_cov[:, 0, 0]
    inner = (x_ref[:, 0] > -0.3) & (x_ref[:, 0] < 2.3)
    assert 0.77 < np.median(ratio) < 1.3
    assert np.all((ratio[inner] > 1 / 3) & (ratio[inner] < 3))
    assert np.all((ratio > 1 / 4) & (ratio < 4))


def test_kmp_noise_free_via_points_are_exact_and_replace_or_extend_the_database():
    gmr = fig3_gmr()
    x_ref = np.linspace(0.0, 2.0, 41)[:, None]  # spacing 0.05
    kmp = gmrgp.KMP(gmr, x_ref, lambda_mean=1.0, lambda_cov=60.0, kernel="rbf", lengthscale=0.3)
    xv, yv = np.array([[0.51], [1.0], [2.4]]), np.array([[0.5], [1.6], [1.0]])
    post = kmp.condition(xv, yv, 0.0)
    assert post.x_db_.shape[0] == 42  # 0.51 and 1.0 replace their nearest reference point, 2.4 is appended
    assert np.isin(0.51, post.x_db_) and not np.isin(0.5, post.x_db_) and np.isin(2.4, post.x_db_)
    mean, cov = post.predict(xv)
    np.testing.assert_allclose(mean, yv, atol=1e-6)
    assert np.abs(cov).max() < 1e-6
    assert kmp.x_db_.shape[0] == 41 and kmp.x_via_ is None  # the original is untouched


def _letter_gmr(out_scale: float = 1.0):
    """The generated B's GMR (C = 6), its outputs scaled (GMR variances × out_scale²)."""
    x, y = gmrgp.stack_demos(gmrgp.make_letter_b(5, 100, random_state=0), dt=0.02)
    gmm = gmrgp.GaussianMixture(6, max_iter=500).fit(np.hstack([x, y * out_scale]), n_demos=5)
    return gmrgp.GMR(gmm, 1), x[:100]


KMP_VIA_T = np.array([[0.0], [1.0], [1.9]])  # the authors' times for the letter B, and their positions
KMP_VIA_Y = np.array([[-12.5, -11.5], [-0.5, -1.5], [-14.0, -7.5]])


@pytest.mark.parametrize("settings", [(1e-2, 22.0, "matern52", 0.3), (1.0, 60.0, "rbf", 1 / np.sqrt(12.0))],
                         ids=["figures", "huang"])
def test_kmp_variance_at_a_via_point_is_bounded_by_n_times_its_covariance(settings):
    """Appendix claim "KMP's variance at via-points depends on GMR's variability": only for a via-point covariance
    comparable to GMR's. D = N/λ_c (k** − k*(K + λ_c Σ)⁻¹ k*ᵀ) is N/λ_c times the posterior covariance of a GP with
    noise λ_c Σ_n at the database points, and a GP's posterior at an observed point is below its noise: D(x_v) ⪯ N Σ_v
    whatever the GMR. With Σ_v small (1e-4, the figures' value) it is N Σ_v to 1 %, the same for a GMR 4× as
    variable; with Σ_v of the order of GMR's it does depend on the GMR."""
    lam, lam_c, kernel, ls = settings
    via_var = {}
    for scale in (1.0, 2.0):  # outputs × 2: GMR variances × 4
        gmr, x_ref = _letter_gmr(scale)
        kmp = gmrgp.KMP(gmr, x_ref, lam, lam_c, kernel, ls)
        for sv in (1e-6, 1e-4, 0.3):
            post = kmp.condition(KMP_VIA_T, KMP_VIA_Y * scale, sv)
            n = post.x_db_.shape[0]  # 101: t = 0 lies before the reference grid (appended), 1 and 1.9 replace
            cov = post.predict(KMP_VIA_T)[1]
            assert (np.linalg.eigvalsh(n * sv * np.eye(2) - cov) > -1e-9 * n * sv).all()  # D(x_v) ⪯ N Σ_v
            via_var[scale, sv] = np.diagonal(cov, axis1=1, axis2=2)
        for sv in (1e-6, 1e-4):  # small: N Σ_v, not GMR's variability
            np.testing.assert_allclose(via_var[scale, sv], n * sv, rtol=2e-2)
    for sv in (1e-6, 1e-4):
        np.testing.assert_allclose(via_var[2.0, sv], via_var[1.0, sv], rtol=2e-2)
    # comparable to GMR's (Σ_v = 0.3): the via-point variance differs between the via-points and grows with the
    # GMR's variability
    ratio = via_var[2.0, 0.3] / via_var[1.0, 0.3]
    assert (ratio > 1.03).all() and ratio.mean() > 1.1  # (with Σ_v ≤ 1e-4 the ratio is 1 to 2 %, above)
    v = via_var[1.0, 0.3]
    assert v.max() > 1.3 * v.min()


def _change_width(kmp) -> float:
    """Width (s) over which the mean moves by more than half its largest move near the middle via-point (t = 1)."""
    t = np.linspace(0.5, 1.5, 501)[:, None]
    move = np.linalg.norm(kmp.condition(KMP_VIA_T, KMP_VIA_Y, 1e-4).predict(t)[0] - kmp.predict(t)[0], axis=1)
    return float(np.ptp(t[move > 0.5 * move.max(), 0]))


def test_kmp_changes_the_global_shape_only_with_a_large_lambda():
    """Appendix claim "KMP changes the global shape": the mean k*(K + λΣ)⁻¹μ is a regression on the reference with
    noise λ Σ_n, so the smaller λ, the tighter it holds the reference around a via-point. With the figures' λ = 1e-2
    and its Matérn 5/2 kernel the change is local (0.18 s wide at half height on the B); with Huang et al.'s λ = 1
    (their letter-B demo, RBF kh = 6, i.e. ℓ = 1/√12 s) it spans more than a lengthscale, and with σ_l = 1 s most of
    the letter."""
    gmr, x_ref = _letter_gmr()
    local = _change_width(gmrgp.KMP(gmr, x_ref, 1e-2, 22.0, "matern52", 0.3))
    huang = _change_width(gmrgp.KMP(gmr, x_ref, 1.0, 60.0, "rbf", 1 / np.sqrt(12.0)))
    wide = _change_width(gmrgp.KMP(gmr, x_ref, 1.0, 60.0, "rbf", 1.0))
    assert local < 0.2 < 1 / np.sqrt(12.0) < huang < wide
    assert wide > 0.8
    widths = [_change_width(gmrgp.KMP(gmr, x_ref, lam, 60.0, "rbf", 0.3)) for lam in (1e-4, 1e-2, 1.0, 10.0)]
    assert all(a < b for a, b in zip(widths, widths[1:])) and widths[-1] > 2.5 * widths[0]  # grows with λ


# ---------------------------------------------------------------------------------------------- GMR with via-points
def test_gmr_via_points_are_exact_and_the_mean_jumps_at_the_window_edges():
    gmr = fig3_gmr()
    xv, yv = np.array([[0.3], [2.4]]), np.array([[1.0], [1.2]])
    model = gmrgp.condition_gmr(gmr, xv, yv, window=0.2)
    mean, cov = model.predict(xv)
    np.testing.assert_allclose(mean, yv, atol=1e-12)
    assert np.abs(cov).max() < 1e-12
    eps = 1e-6
    edges = np.array([[0.3 - 0.2 - eps], [0.3 - 0.2 + eps], [0.3 + 0.2 - eps], [0.3 + 0.2 + eps]])
    m = model.predict(edges)[0][:, 0]
    g = gmr.predict_mean(edges)[:, 0]
    jumps = np.abs(m[1] - m[0]), np.abs(m[3] - m[2])
    assert min(jumps) > 0.2  # the discontinuity: of the size of y_v − ŷ at the edge
    assert max(abs(g[1] - g[0]), abs(g[3] - g[2])) < 1e-5  # GMR itself is continuous there
    far = np.linspace(0.6, 2.1, 20)[:, None]  # outside every window: plain GMR
    np.testing.assert_allclose(model.predict(far)[0], gmr.predict(far)[0])


def test_gmr_via_fusion_is_the_product_of_gaussians():
    x, y = gmrgp.stack_demos(gmrgp.make_letter_b(5, 60, random_state=0))
    gmr = gmrgp.GMR(gmrgp.GaussianMixture(4).fit(np.hstack([x, y]), n_demos=5), 1)
    xv, yv = np.array([[0.2], [0.25]]), np.array([[0.0, 1.0], [2.0, -1.0]])
    noise = np.stack([np.diag([0.5, 0.2]), [[0.3, 0.1], [0.1, 0.4]]])
    model = gmrgp.GMRViaPoints(gmr, window=0.1).condition(xv, yv, noise)
    xs = np.array([[0.22]])  # both via-points active
    mean, cov = model.predict(xs)
    m0, c0 = gmr.predict(xs)
    info = np.linalg.inv(c0[0]) + sum(np.linalg.inv(s) for s in noise)  # information form of the product
    exp_cov = np.linalg.inv(info)
    exp_mean = exp_cov @ (np.linalg.solve(c0[0], m0[0]) + sum(np.linalg.solve(s, v) for s, v in zip(noise, yv)))
    np.testing.assert_allclose(cov[0], exp_cov, atol=1e-10)
    np.testing.assert_allclose(mean[0], exp_mean, atol=1e-10)


# ---------------------------------------------------------------------------------------------- bad inputs
def _fitted():
    x, y = small_demos()
    mogp = make_mogp()
    mogp._condition_on_demos(x, y)
    promp = gmrgp.ProMP(6).fit(x, y)
    gmr = fig3_gmr()
    return mogp, promp, gmrgp.KMP(gmr, np.linspace(0, 2, 20)), gmrgp.GMRViaPoints(gmr)


BAD = [
    (lambda: gmrgp.MOGP(0), "n_kernels"),
    (lambda: gmrgp.MOGP(rank=0), "rank"),
    (lambda: gmrgp.MOGP(mean="linear"), "mean"),
    (lambda: gmrgp.MOGP(kernel="cubic"), "kernel"),
    (lambda: gmrgp.MOGP(2, lengthscales=[1.0, -1.0]), "lengthscales"),
    (lambda: gmrgp.MOGP(noise_variance=-1.0), "noise_variance"),
    (lambda: gmrgp.MOGP(2, W=np.ones((3, 2, 1))), "W"),
    (lambda: gmrgp.MOGP(1, W=np.ones((1, 2, 1)), kappa=[[1.0, -1.0]]), "kappa"),
    (lambda: gmrgp.MOGP().fit([[0.0], [1.0]], [[0.0, 1.0]]), "rows"),
    (lambda: gmrgp.MOGP().fit(*small_demos(), noise_bounds=(0.1, 0.01)), "noise_bounds"),
    (lambda: _fitted()[0].condition([[0.1]], [[1.0, 2.0, 3.0]]), "y_via"),
    (lambda: _fitted()[0].condition([[0.1], [0.2]], [[1.0, 2.0]]), "y_via"),
    (lambda: _fitted()[0].condition([[0.1]], [[1.0, 2.0]], -1.0), "via_variance"),
    (lambda: _fitted()[0].predict([[0.1, 0.2]]), "x"),
    (lambda: _fitted()[0].predict([[np.nan]]), "x"),
    (lambda: gmrgp.ProMP(n_basis=1), "n_basis"),
    (lambda: gmrgp.ProMP(basis_std=0.0), "basis_std"),
    (lambda: gmrgp.ProMP(reg=-1.0), "reg"),
    (lambda: gmrgp.ProMP().fit([[0.0, 1.0], [1.0, 2.0]], [[0.0], [1.0]]), "x"),
    (lambda: gmrgp.ProMP().fit([[1.0], [1.0]], [[0.0], [1.0]]), "x"),
    (lambda: _fitted()[1].condition([[0.1]], [[1.0]]), "y_via"),
    (lambda: _fitted()[1].condition([[0.1]], [[1.0, 2.0]], np.ones((2, 2, 2))), "via_variance"),
    (lambda: gmrgp.KMP(fig3_gmr(), [[0.0], [0.0]]), "x_ref"),
    (lambda: gmrgp.KMP(fig3_gmr(), [[0.0], [1.0]], lambda_mean=0.0), "lambda_mean"),
    (lambda: gmrgp.KMP(fig3_gmr(), [[0.0], [1.0]], lambda_cov=-1.0), "lambda_cov"),
    (lambda: gmrgp.KMP(fig3_gmr(), [[0.0], [1.0]], kernel="cubic"), "kernel"),
    (lambda: _fitted()[2].condition([[0.1]], [[1.0, 2.0]]), "y_via"),
    (lambda: _fitted()[2].condition([[0.1]], [[1.0]], replace_radius=-1.0), "replace_radius"),
    (lambda: gmrgp.GMRViaPoints(fig3_gmr(), window=-0.1), "window"),
    (lambda: _fitted()[3].condition([[0.1], [0.2]], [[1.0]]), "y_via"),
    (lambda: _fitted()[3].condition([[0.1], [0.2]], [[1.0], [0.5]], 0.0), "via_variance"),
]


BAD_TYPE = [
    (lambda: gmrgp.KMP("gmr", np.zeros((3, 1))), "gmr"),
    (lambda: gmrgp.GMRViaPoints("gmr"), "gmr"),
    (lambda: gmrgp.MOGP(1.5), "n_kernels"),
    (lambda: gmrgp.MOGP(mean=0), "mean"),
    (lambda: gmrgp.ProMP(n_basis="5"), "n_basis"),
    (lambda: _fitted()[1].sample([[0.1]], 1.5), "n_samples"),
    (lambda: _fitted()[2].sample([[0.1]]), "marginal"),
    (lambda: _fitted()[0].condition([["a"]], [[1.0, 2.0]]), "x_via"),
]


@pytest.mark.parametrize("call,word", BAD)
def test_bad_inputs_raise_value_errors_naming_the_argument(call, word):
    with pytest.raises(ValueError, match=word):
        call()


@pytest.mark.parametrize("call,word", BAD_TYPE)
def test_wrong_types_raise_type_errors_naming_the_argument(call, word):
    with pytest.raises(TypeError, match=word):
        call()


def test_unfitted_promp_and_numerical_failures_say_what_to_do():
    NotFittedError = gmrgp.NotFittedError

    for unfitted in (gmrgp.ProMP(), gmrgp.MOGP()):
        with pytest.raises(NotFittedError, match="fit"):
            unfitted.predict([[0.0]])
    # two exact via-points at the same input: a singular kernel matrix (exactly, with these round numbers)
    mogp = gmrgp.MOGP(1, W=[[[1.0]]], kappa=[[3.0]])  # Υ = 4
    with pytest.raises(gmrgp.IllConditionedError, match="via_variance"):
        mogp.condition([[0.5], [0.5]], [[0.0], [1.0]], 0.0)
    kmp = gmrgp.KMP(fig3_gmr(), np.linspace(0, 2, 20), kernel="rbf", lengthscale=0.01)
    with pytest.raises(gmrgp.IllConditionedError, match="via-point"):
        kmp.condition([[100.0], [100.0]], [[0.0], [1.0]], 0.0, replace_radius=0.0)


# ---------------------------------------------------------------------------------------------- incremental MOGP
def test_mogp_adding_and_moving_via_points_equal_conditioning_from_scratch():
    x, y = small_demos()
    model = make_mogp("constant")
    model._condition_on_demos(x, y)
    xv, yv = np.array([[0.2], [0.5], [0.9]]), np.array([[1.0, 2.0], [-1.0, 0.5], [0.3, 0.3]])
    noise = np.stack([0.01 * np.eye(2), 2e-3 * np.eye(2), [[0.02, 0.005], [0.005, 0.01]]])
    xs = np.linspace(-0.3, 1.4, 13)[:, None]

    def same(a, b):
        (ma, ca), (mb, cb) = a.predict(xs, full_cov=True), b.predict(xs, full_cov=True)
        np.testing.assert_allclose(ma, mb, rtol=0, atol=1e-10 * np.abs(mb).max())
        np.testing.assert_allclose(ca, cb, rtol=0, atol=1e-10 * np.abs(cb).max())

    scratch = model.condition(xv, yv, noise)
    same(model.condition(xv[:1], yv[:1], noise[:1]).condition(xv[1:], yv[1:], noise[1:]), scratch)
    for index in (0, 1, 2):
        moved = scratch.replace_via_point(index, [[0.7]], [[0.0, 1.0]], 3e-3)
        keep = np.delete(np.arange(3), index)
        ref = model.condition(np.vstack([xv[keep], [[0.7]]]), np.vstack([yv[keep], [[0.0, 1.0]]]),
                              np.concatenate([noise[keep], 3e-3 * np.eye(2)[None]]))
        same(moved, ref)
        _, marg = moved.predict(xs)
        full = ref.predict(xs, full_cov=True)[1]
        np.testing.assert_allclose(marg, np.stack([full[2 * i:2 * i + 2, 2 * i:2 * i + 2] for i in range(13)]),
                                   atol=1e-10)


def test_mogp_marginals_with_via_points_reuse_the_demonstrations_part():
    """With via-points, the marginals split K(x, X) L⁻ᵀ into the demonstrations' part (kept for the last x and
    taken for its end, as a receding planner asks) and the via-points' part: both equal dense conditioning on the
    demonstrations' mean and the via-points, and a refit or new hyperparameters never reuse a kept part."""
    x, y = small_demos(n=30)
    model = make_mogp("constant")
    model._condition_on_demos(x, y)
    xv, yv = np.array([[0.25], [0.6]]), np.array([[1.0, 2.0], [-1.0, 0.5]])
    noise = np.stack([1e-3 * np.eye(2), [[2e-3, 5e-4], [5e-4, 1e-3]]])
    xs = np.linspace(-0.1, 1.2, 40)[:, None]
    x0, m = x[:30], 3
    obs = np.vstack([x0, xv])
    k_obs = lmc_by_hand(model, obs, obs)
    k_obs[: 60, : 60] += np.kron(np.eye(30), np.diag(model.noise_variance_ / m))
    k_obs[60:, 60:] += np.kron(np.eye(2), np.ones((2, 2))) * np.vstack([np.hstack([noise[0], noise[0]]),
                                                                      np.hstack([noise[1], noise[1]])])
    ybar = y.reshape(m, 30, 2).mean(0)
    target = np.concatenate([ybar.ravel(), yv.ravel()])
    prior = np.tile(model.mean_value_, obs.shape[0])
    mean_ref, cov_ref = naive_posterior(prior, k_obs, lmc_by_hand(model, xs, obs), lmc_by_hand(model, xs, xs),
                                        target, np.tile(model.mean_value_, xs.shape[0]))
    blocks = np.stack([cov_ref[2 * i:2 * i + 2, 2 * i:2 * i + 2] for i in range(xs.shape[0])])
    posterior = model.condition(xv, yv, noise)
    for first in (0, 0, 13):  # the first call keeps the demonstrations' part, the next ones take it (or its end)
        mean, cov = posterior.predict(xs[first:])
        np.testing.assert_allclose(mean, mean_ref.reshape(-1, 2)[first:], rtol=0, atol=1e-10)
        np.testing.assert_allclose(cov, blocks[first:], rtol=0, atol=1e-10 * np.abs(blocks).max())
    moved = posterior.condition([[0.9]], [[0.0, 0.0]], 1e-3)  # shares the kept part: the demonstrations are the same
    np.testing.assert_allclose(moved.predict(xs)[1], moved.predict(xs, full_cov=True)[1].reshape(40, 2, 40, 2)[
        np.arange(40), :, np.arange(40), :], rtol=0, atol=1e-12)
    other = make_mogp("constant", seed=2)  # other hyperparameters, the same demonstrations
    other._condition_on_demos(x, y)
    cond = other.condition(xv, yv, noise)
    np.testing.assert_allclose(cond.predict(xs)[1], cond.predict(xs, full_cov=True)[1].reshape(40, 2, 40, 2)[
        np.arange(40), :, np.arange(40), :], rtol=0, atol=1e-12)


def test_mogp_contradictory_exact_via_points_raise_and_pivots_are_checked():
    """Two exact via-points at one time with different values: detected, never a mean of −1e6."""
    x, y = small_demos()
    model = make_mogp()
    model._condition_on_demos(x, y)
    with pytest.raises(gmrgp.IllConditionedError, match=r"via-point 0 and via-point 1.*via_variance"):
        model.condition([[0.5], [0.5]], [[1, 2], [3, 4]], 0.0)
    same = model.condition([[0.5], [0.5]], [[1, 2], [1, 2]], 0.0)  # equal values: one exact via-point
    assert same.x_via_.shape == (1, 1)
    mean, cov = same.predict([[0.5]])
    np.testing.assert_allclose(mean, [[1, 2]], atol=1e-6)
    assert np.linalg.eigvalsh(cov[0]).min() > -1e-9
    # inputs 1e-8 apart (not duplicates): the rounded-zero pivot is rejected relative to the diagonal
    with pytest.raises(gmrgp.IllConditionedError, match="pivot"):
        model.condition([[0.5], [0.5 + 1e-8]], [[1, 2], [3, 4]], 0.0)


def test_mogp_marginal_predictions_go_in_blocks():
    """Many times: the marginals equal the joint covariance's blocks, and memory stays bounded by a block."""
    import tracemalloc

    x, y = small_demos(n=100)
    model = make_mogp()
    model._condition_on_demos(x, y)
    xs = np.linspace(-0.2, 1.2, 30000)[:, None]
    tracemalloc.start()
    mean, cov = model.predict(xs)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    cross = xs.shape[0] * 2 * model._factor.size * 8  # bytes of K(x, X) for all times at once
    assert peak < 0.25 * cross
    idx = np.linspace(0, xs.shape[0] - 1, 7).astype(int)
    m_ref, full = model.predict(xs[idx], full_cov=True)
    np.testing.assert_allclose(mean[idx], m_ref, atol=1e-10)
    np.testing.assert_allclose(cov[idx], np.stack([full[2 * i:2 * i + 2, 2 * i:2 * i + 2] for i in range(7)]),
                               atol=1e-10)


def test_every_model_merges_duplicated_via_points_the_same_way():
    """Equal values at one input merge into one via-point in the five models (noises combined)."""
    x, y = small_demos()
    mogp, promp, kmp, gmr_via = _fitted()
    gp = gmrgp.GMRGP(fig3_gmr())
    for model, yv in ((mogp, [[1.0, 2.0]] * 2), (promp, [[1.0, 2.0]] * 2), (kmp, [[1.0]] * 2),
                      (gmr_via, [[1.0]] * 2), (gp, [[1.0]] * 2)):
        post = model.condition([[0.55], [0.55]], yv, [0.02, 0.02])
        assert post.x_via_.shape == (1, 1), type(model).__name__
        np.testing.assert_allclose(post.via_variance_[0], 0.01 * np.eye(len(yv[0])))  # (1/0.02 + 1/0.02)⁻¹
        with pytest.raises(gmrgp.IllConditionedError, match="via-point 0 and via-point 1"):
            model.condition([[0.55], [0.55]], [yv[0], [v + 1.0 for v in yv[0]]], 0.0)
