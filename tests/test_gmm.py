import warnings

import numpy as np
import pytest
from scipy.stats import multivariate_normal

import gmrgp
from gmrgp.models.gmm import kbins_labels, log_gaussian


def random_gmm(rng, n_components=3, d=3):
    a = rng.standard_normal((n_components, d, d))
    covs = a @ a.transpose(0, 2, 1) + 0.3 * np.eye(d)
    w = rng.uniform(0.2, 1.0, n_components)
    return gmrgp.GaussianMixture.from_params(w / w.sum(), rng.standard_normal((n_components, d)) * 3, covs)


@pytest.mark.parametrize("d", [1, 3])
def test_log_gaussian_matches_scipy(d):
    rng = np.random.default_rng(0)
    gmm = random_gmm(rng, 3, d)
    x = rng.standard_normal((50, d))
    expected = np.column_stack(
        [multivariate_normal(m, c).logpdf(x).reshape(-1) for m, c in zip(gmm.means_, gmm.covariances_)]
    )
    np.testing.assert_allclose(log_gaussian(x, gmm.means_, np.linalg.cholesky(gmm.covariances_)), expected, rtol=1e-12)
    mix = np.log(sum(w * np.exp(e) for w, e in zip(gmm.weights_, expected.T)))
    np.testing.assert_allclose(gmm.score_samples(x), mix, rtol=1e-10)


@pytest.mark.parametrize("init", ["kbins", "kmeans"])
def test_em_never_decreases_the_log_likelihood(b_model, init):
    x, y, _, _ = b_model
    gmm = gmrgp.GaussianMixture(6, init=init, random_state=3, max_iter=300).fit(np.hstack([x, y]), n_demos=5)
    hist = gmm.log_likelihood_history_
    assert hist.size == gmm.n_iter_ + 1
    assert np.all(np.diff(hist) >= -1e-10 * np.abs(hist[1:]))
    assert gmm.converged_
    # the recorded objective is the penalised log-likelihood (GaussianMixture Notes), computed here independently
    z = np.hstack([x, y])
    log_f = [-0.5 * np.trace(np.diag(gmm.reg_) @ np.linalg.inv(c)) for c in gmm.covariances_]
    dens = np.column_stack([multivariate_normal(m, c).logpdf(z) + lf
                            for m, c, lf in zip(gmm.means_, gmm.covariances_, log_f)])
    penalised = np.mean(np.log(np.exp(dens) @ gmm.weights_))
    np.testing.assert_allclose(penalised, hist[-1], rtol=1e-12)
    assert np.isclose(gmm.weights_.sum(), 1.0)


def test_em_recovers_well_separated_clusters():
    rng = np.random.default_rng(1)
    drawn = random_gmm(rng, 3, 2)
    true = gmrgp.GaussianMixture.from_params(drawn.weights_, [[-10.0, 0.0], [0.0, 10.0], [10.0, 0.0]],
                                             drawn.covariances_)
    x = true.sample(6000, random_state=2)
    gmm = gmrgp.GaussianMixture(3, init="kmeans", random_state=0).fit(x)
    order = np.argsort(gmm.means_[:, 0])
    np.testing.assert_allclose(gmm.means_[order], true.means_, atol=0.15)
    np.testing.assert_allclose(gmm.weights_[order], true.weights_, atol=0.03)
    np.testing.assert_allclose(gmm.covariances_[order], true.covariances_, atol=0.25)


def test_kbins_splits_each_demo_into_equal_time_bins():
    labels = kbins_labels(3 * 10, 3, 5)
    np.testing.assert_array_equal(labels[:10], [0, 0, 1, 1, 2, 2, 3, 3, 4, 4])
    np.testing.assert_array_equal(labels, np.tile(labels[:10], 3))


def test_collapsing_component_never_gives_nan():
    rng = np.random.default_rng(0)
    x = np.vstack([rng.standard_normal((200, 2)), np.full((3, 2), 50.0)])  # 3 identical far-away points
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        gmm = gmrgp.GaussianMixture(4, init="kmeans", random_state=0, reg=1e-8).fit(x)
    for a in (gmm.weights_, gmm.means_, gmm.covariances_, gmm.log_likelihood_history_):
        assert np.isfinite(a).all()
    assert np.isfinite(gmm.score_samples(x)).all()


def test_not_converged_warns_and_does_not_print(capsys):
    rng = np.random.default_rng(0)
    x = rng.standard_normal((300, 2))
    with pytest.warns(RuntimeWarning, match="did not converge"):
        gmm = gmrgp.GaussianMixture(5, init="kmeans", random_state=0, max_iter=2, min_iter=1).fit(x)
    assert not gmm.converged_
    assert capsys.readouterr().out == ""


def test_sample_moments_and_bic():
    rng = np.random.default_rng(4)
    gmm = random_gmm(rng, 2, 2)
    s = gmm.sample(200000, random_state=0)
    mean = gmm.weights_ @ gmm.means_
    np.testing.assert_allclose(s.mean(0), mean, atol=0.03)
    fitted1 = gmrgp.GaussianMixture(1, init="kmeans", random_state=0).fit(s[:3000])
    fitted2 = gmrgp.GaussianMixture(2, init="kmeans", random_state=0).fit(s[:3000])
    assert fitted1.n_parameters() == 5 and fitted2.n_parameters() == 11
    assert fitted2.bic(s[:3000]) < fitted1.bic(s[:3000])


@pytest.mark.parametrize(
    "kwargs, X, match",
    [
        ({}, np.full((10, 2), np.nan), "X contains"),
        ({}, np.zeros((3, 2, 2)), "X must be 2-D"),
        ({"init": "kbins"}, np.random.default_rng(0).standard_normal((11, 2)), "n_demos=2"),
    ],
)
def test_bad_fit_input(kwargs, X, match):
    with pytest.raises(ValueError, match=match):
        gmrgp.GaussianMixture(2, **kwargs).fit(X, n_demos=2)


def test_bad_parameters():
    x = np.random.default_rng(0).standard_normal((5, 2))
    with pytest.raises(ValueError, match="n_components=6 is larger than the number of samples in X"):
        gmrgp.GaussianMixture(6, init="kmeans").fit(x)
    with pytest.raises(ValueError, match="n_components"):
        gmrgp.GaussianMixture(0)
    with pytest.raises(ValueError, match="init"):
        gmrgp.GaussianMixture(2, init="random")
    with pytest.raises(ValueError, match="weights"):
        gmrgp.GaussianMixture.from_params([0.5, 0.6], np.zeros((2, 1)), np.ones((2, 1, 1)))
    with pytest.raises(ValueError, match="covariances must be positive definite"):
        gmrgp.GaussianMixture.from_params([0.5, 0.5], np.zeros((2, 1)), -np.ones((2, 1, 1)))
    with pytest.raises(ValueError, match=r"X has 3 columns, expected 2"):
        random_gmm(np.random.default_rng(0), 2, 2).score_samples(np.zeros((4, 3)))


# ---------------------------------------------------------------------------------------------- k-means, fitted state
def test_kmeans_labels_find_separated_clusters_and_are_reproducible():
    from gmrgp.models.gmm import kmeans_labels

    rng = np.random.default_rng(5)
    centres = np.array([[-20.0, 0.0], [0.0, 20.0], [20.0, 0.0], [0.0, -20.0]])
    truth = np.repeat(np.arange(4), 150)
    x = centres[truth] + rng.standard_normal((600, 2))
    labels = kmeans_labels(x, 4, np.random.default_rng(0))
    # one label per true cluster (a permutation): every true cluster maps to a single label, all labels used
    assert all(np.unique(labels[truth == c]).size == 1 for c in range(4))
    assert np.unique(labels).size == 4
    np.testing.assert_array_equal(labels, kmeans_labels(x, 4, np.random.default_rng(0)))


def test_unfitted_mixture_raises_not_fitted_and_reports_it():
    gmm = gmrgp.GaussianMixture(2)
    assert not gmm.is_fitted
    for call in (gmm.check_fitted, lambda: gmm.score(np.zeros((3, 2))), lambda: gmm.sample(3),
                 lambda: gmm.n_features, lambda: gmrgp.save(gmm, "never-written.npz")):
        with pytest.raises(gmrgp.NotFittedError, match="not fitted"):
            call()
    assert issubclass(gmrgp.NotFittedError, RuntimeError)
    fitted = gmm.fit(np.random.default_rng(0).standard_normal((40, 2)))
    assert fitted is gmm and gmm.is_fitted
    gmm.check_fitted()


def test_sample_sizes():
    gmm = random_gmm(np.random.default_rng(0), 2, 3)
    assert gmm.sample(0).shape == (0, 3)
    assert gmm.sample(np.int64(4), random_state=1).shape == (4, 3)


# ---------------------------------------------------------------------------------------------- degenerate data
def _degenerate_data(kind):
    rng = np.random.default_rng(0)
    t = np.linspace(0.0, 1.0, 120)
    y = np.sin(4 * t) + 0.05 * rng.standard_normal(120)
    third = {"constant": np.full(120, 2.5), "dependent": 3.0 * y - 2.0 * t}[kind]
    return np.column_stack([t, y, third])


@pytest.mark.parametrize("kind", ["constant", "dependent"])
@pytest.mark.parametrize("init", ["kbins", "kmeans"])
def test_reg_zero_on_degenerate_data_raises_at_fit_with_the_remedy(kind, init):
    """Exactly degenerate data (a constant column, or one column a linear combination of others) with reg=0:
    every component covariance is singular, whatever the rounding; fit says so, naming reg."""
    x = _degenerate_data(kind)
    gmm = gmrgp.GaussianMixture(3, reg=0.0, init=init, random_state=0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no stray numpy warnings on the way
        with pytest.raises(gmrgp.IllConditionedError, match="raise reg") as info:
            gmm.fit(x)
    assert ("constant column" in str(info.value)) == (kind == "constant")
    assert not gmm.is_fitted


@pytest.mark.parametrize("kind", ["constant", "dependent"])
def test_degenerate_data_with_reg_fits_and_regresses(kind):
    x = _degenerate_data(kind)
    gmm = gmrgp.GaussianMixture(3, reg=1e-6).fit(x)
    mean, cov = gmrgp.GMR(gmm, 1).predict(x[:, :1])
    assert np.isfinite(mean).all() and np.isfinite(cov).all()
    if kind == "constant":
        np.testing.assert_allclose(mean[:, 1], 2.5, atol=1e-9)


def test_singular_covariances_are_refused_whatever_the_units_and_far_from_rounding():
    """from_params refuses rank-deficient and constant-variable covariances, whatever the variables' units, and never
    a matrix of moderate condition number, however its variables are scaled (judged relative to each matrix's
    scale, not by whether a factorisation happens to succeed)."""
    rng = np.random.default_rng(3)
    d = 4
    q, _ = np.linalg.qr(rng.standard_normal((d, d)))
    good = q @ np.diag([1.0, 0.3, 1e-2, 1e-4]) @ q.T  # condition number 1e4
    a = rng.standard_normal((d, d - 1))
    rank_deficient = a @ a.T
    constant = good.copy()
    constant[2, :] = constant[:, 2] = 0.0
    for scales in (np.ones(d), np.array([1e-6, 1.0, 1e3, 1e6])):
        def scaled(m, scales=scales):
            return (m * scales[:, None] * scales[None, :])[None]

        gmm = gmrgp.GaussianMixture.from_params([1.0], np.zeros((1, d)), scaled(good))
        assert np.isfinite(gmm.score_samples(np.zeros((1, d)))).all()
        for bad in (rank_deficient, constant):
            with pytest.raises(ValueError, match=r"covariances must be positive definite: covariances\[0\]"):
                gmrgp.GaussianMixture.from_params([1.0], np.zeros((1, d)), scaled(bad))


# ---------------------------------------------------------------------------------------------- argument checks
@pytest.mark.parametrize(
    "kwargs, exc, name",
    [
        ({"reg": "a"}, TypeError, "reg"), ({"reg": -1e-3}, ValueError, "reg"), ({"reg": np.nan}, ValueError, "reg"),
        ({"n_components": 2.5}, TypeError, "n_components"), ({"n_components": True}, TypeError, "n_components"),
        ({"tol": -1.0}, ValueError, "tol"), ({"max_iter": 0}, ValueError, "max_iter"),
        ({"min_iter": 1.5}, TypeError, "min_iter"), ({"init": None}, TypeError, "init"),
        ({"random_state": "seed"}, TypeError, "random_state"), ({"random_state": -2}, ValueError, "random_state"),
    ],
)
def test_constructor_arguments_named(kwargs, exc, name):
    kwargs = {"n_components": 3, **kwargs}
    with pytest.raises(exc, match=name):
        gmrgp.GaussianMixture(**kwargs)


@pytest.mark.parametrize("n, exc", [(-1, ValueError), (2.5, TypeError), ("3", TypeError), (np.nan, TypeError)])
def test_sample_count_named(n, exc):
    with pytest.raises(exc, match="n_samples"):
        random_gmm(np.random.default_rng(0), 2, 2).sample(n)


def test_fit_arguments_named():
    x = np.random.default_rng(0).standard_normal((12, 2))
    with pytest.raises(TypeError, match="n_demos"):
        gmrgp.GaussianMixture(2).fit(x, n_demos=1.5)
    with pytest.raises(TypeError, match="X"):
        gmrgp.GaussianMixture(2).fit([["a", "b"]] * 6)
    with pytest.raises(ValueError, match="X is ragged"):
        gmrgp.GaussianMixture(2).fit([[0.0, 1.0], [2.0]])


def test_em_steps_are_the_weighted_moments_and_the_densities():
    """One M-step (vectorised over the components) gives the responsibility-weighted sample moments + R, and the
    E-step's responsibilities are the normalised π_c N(x | μ_c, Σ_c) f_c, computed here with scipy."""
    from gmrgp._engine.em import gaussian_e_step as _estep
    from gmrgp._engine.em import gaussian_m_step as m_step

    rng = np.random.default_rng(5)
    x = rng.standard_normal((300, 4)) @ rng.standard_normal((4, 4))
    log_resp = np.log(rng.dirichlet(np.ones(3), 300))
    reg = np.array([1e-3, 0.0, 2e-3, 1e-4])
    weights, means, covs = m_step(x, log_resp, reg, np.zeros((3, 4)), np.tile(np.eye(4), (3, 1, 1)))
    resp = np.exp(log_resp)
    for c in range(3):
        np.testing.assert_allclose(means[c], np.average(x, axis=0, weights=resp[:, c]), rtol=1e-12, atol=1e-12)
        expected = np.cov(x.T, aweights=resp[:, c], bias=True) + np.diag(reg)
        np.testing.assert_allclose(covs[c], expected, rtol=1e-11, atol=1e-12)
    np.testing.assert_allclose(weights, resp.mean(0), rtol=1e-12)
    log_r, value = _estep(x, np.log(weights), means, np.linalg.cholesky(covs), reg=reg)
    dens = np.column_stack([multivariate_normal(m, s).logpdf(x) - 0.5 * np.trace(np.diag(reg) @ np.linalg.inv(s))
                            for m, s in zip(means, covs)]) + np.log(weights)
    norm = np.log(np.exp(dens).sum(1))
    np.testing.assert_allclose(log_r, dens - norm[:, None], rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(value, norm.mean(), rtol=1e-12)
