import numpy as np
import pytest
from test_gmm import random_gmm

import gmrgp


def conditional_by_hand(gmm, in_dims, x):
    """Per-point GMR by the textbook formulas: an independent, looped implementation."""
    out = np.setdiff1d(np.arange(gmm.n_features), in_dims)
    means, covs = [], []
    for xi in x:
        dens, mus, sigmas = [], [], []
        for w, m, s in zip(gmm.weights_, gmm.means_, gmm.covariances_):
            sxx = s[np.ix_(in_dims, in_dims)]
            syx = s[np.ix_(out, in_dims)]
            diff = xi - m[in_dims]
            dens.append(w * np.exp(-0.5 * diff @ np.linalg.solve(sxx, diff)) / np.sqrt(np.linalg.det(2 * np.pi * sxx)))
            mus.append(m[out] + syx @ np.linalg.solve(sxx, diff))
            sigmas.append(s[np.ix_(out, out)] - syx @ np.linalg.solve(sxx, syx.T))
        h = np.array(dens) / np.sum(dens)
        mean = sum(hl * ml for hl, ml in zip(h, mus))
        cov = sum(hl * (sl + np.outer(ml, ml)) for hl, sl, ml in zip(h, sigmas, mus)) - np.outer(mean, mean)
        means.append(mean)
        covs.append(cov)
    return np.array(means), np.array(covs)


@pytest.mark.parametrize("in_dims", [[0], [0, 2], [3, 1]])
def test_gmr_batched_equals_looped(in_dims):
    rng = np.random.default_rng(2)
    gmm = random_gmm(rng, 4, 4)
    gmr = gmrgp.GMR(gmm, in_dims)
    x = rng.standard_normal((25, len(in_dims))) * 2
    mean, cov = gmr.predict(x)
    ref_mean, ref_cov = conditional_by_hand(gmm, in_dims, x)
    np.testing.assert_allclose(mean, ref_mean, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(cov, ref_cov, rtol=1e-8, atol=1e-11)
    assert mean.shape == (25, 4 - len(in_dims)) and cov.shape == (25, 4 - len(in_dims), 4 - len(in_dims))
    np.testing.assert_allclose(gmr.predict_mean(x), mean, rtol=1e-13, atol=1e-14)


def test_single_gaussian_gmr_is_gaussian_conditioning():
    rng = np.random.default_rng(5)
    gmm = random_gmm(rng, 1, 3)
    gmr = gmrgp.GMR(gmm, [0])
    s = gmm.covariances_[0]
    expected = s[1:, 1:] - np.outer(s[1:, 0], s[0, 1:]) / s[0, 0]
    np.testing.assert_allclose(gmr.conditional_covariances_[0], expected, rtol=1e-12)
    _, cov = gmr.predict(rng.standard_normal((7, 1)))
    np.testing.assert_allclose(cov, np.broadcast_to(expected, cov.shape), rtol=1e-10)


def test_responsibilities_far_from_data_are_well_defined():
    gmm = random_gmm(np.random.default_rng(3), 3, 2)
    gmr = gmrgp.GMR(gmm, 1)
    x = np.array([[-1e4], [1e4], [1e150], [0.0]])
    h = gmr.responsibilities(x)
    assert np.isfinite(h).all() and np.isfinite(gmr.log_responsibilities(x)).all()
    np.testing.assert_allclose(h.sum(1), 1.0, rtol=1e-12)
    assert np.isfinite(gmr.predict(x[:2])[0]).all()


def test_gmr_bad_input():
    gmm = random_gmm(np.random.default_rng(3), 2, 3)
    with pytest.raises(ValueError, match="in_dims"):
        gmrgp.GMR(gmm, [0, 1, 2])
    with pytest.raises(ValueError, match="in_dims"):
        gmrgp.GMR(gmm, [5])
    gmr = gmrgp.GMR(gmm, [0, 1])
    with pytest.raises(ValueError, match=r"x has 3 columns, expected 2 \(input dimensions\)"):
        gmr.predict(np.zeros((4, 3)))
    with pytest.raises(ValueError, match="x contains 1 non-finite"):
        gmr.predict([[0.0, np.inf]])


def test_one_point_fast_path_equals_the_batched_path():
    gmm = random_gmm(np.random.default_rng(7), 5, 3)
    gmr = gmrgp.GMR(gmm, 1)
    t = np.random.default_rng(1).uniform(-6, 6, 30)
    mean, cov = gmr.predict(t[:, None])
    for i, ti in enumerate(t):
        m1, c1 = gmr.predict([[ti]])
        assert m1.shape == (1, 2) and c1.shape == (1, 2, 2)
        np.testing.assert_allclose(m1[0], mean[i], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(c1[0], cov[i], rtol=1e-10, atol=1e-12)
    with pytest.raises(ValueError, match="x contains 1 non-finite"):
        gmr.predict([[np.inf]])


def test_gmr_arguments_of_the_wrong_type_raise_type_errors():
    NotFittedError = gmrgp.NotFittedError

    gmm = random_gmm(np.random.default_rng(3), 2, 3)
    for bad in ([0.5], 0.5, "0", [0, "1"], [True]):
        with pytest.raises(TypeError, match="in_dims"):
            gmrgp.GMR(gmm, bad)
    with pytest.raises(TypeError, match="gmm"):
        gmrgp.GMR("gmm", 1)
    with pytest.raises(NotFittedError):
        gmrgp.GMR(gmrgp.GaussianMixture(2), 1)
    np.testing.assert_array_equal(gmrgp.GMR(gmm, [2.0]).in_dims, [2])  # an integral float is an integer


def test_public_fast_path_terms_equal_the_checked_api():
    gmm = random_gmm(np.random.default_rng(7), 5, 3)
    gmr = gmrgp.GMR(gmm, 1)
    t = np.linspace(-3, 3, 11)[:, None]
    h, mean = gmr.mean_terms(t)
    np.testing.assert_allclose(h.T, gmr.responsibilities(t), rtol=1e-13)
    np.testing.assert_allclose(mean.T, gmr.predict(t)[0], rtol=1e-12, atol=1e-12)
    h1, dev = gmr.point_terms(0.3)
    np.testing.assert_allclose(h1, gmr.responsibilities([[0.3]])[0], rtol=1e-12)
    np.testing.assert_allclose(dev, 0.3 - gmm.means_[:, 0], rtol=1e-15)
    c = gmr.n_components
    np.testing.assert_allclose(gmr.mean_coefficients_ @ np.r_[h[:, 4], h[:, 4] * (t[4, 0] - gmm.means_[:, 0])],
                               mean[:, 4], rtol=1e-12)
    assert gmr.mean_coefficients_.shape == (2, 2 * c)


# ---------------------------------------------------------------------------------------------- scikit-learn rule
def _constructed():
    """The Euclidean estimators, built with non-default arguments, and the arguments they were given (the
    ``__init__`` rule itself is tested on every estimator in test_estimators.py)."""
    x, y = gmrgp.stack_demos(gmrgp.make_letter_b(3, 40, random_state=0))
    gmm = gmrgp.GaussianMixture(2, max_iter=300).fit(np.hstack([x, y]), n_demos=3)
    gmr = gmrgp.GMR(gmm, [0])
    args = {
        gmrgp.GaussianMixture: dict(n_components=3, init="kmeans", reg=1e-7, tol=1e-4, max_iter=50, min_iter=2,
                                    random_state=5),
        gmrgp.GMR: dict(gmm=gmm, in_dims=1),
        gmrgp.GMRGP: dict(gmr=gmr, lengthscales=[0.2, 0.3], noise_variance=1e-3, kernels="matern32"),
        gmrgp.MOGP: dict(n_kernels=2, kernel="rbf", rank=1, mean="constant", lengthscales=0.4, noise_variance=0.1,
                         W=np.ones((2, 2, 1)), kappa=None, mean_value=[0.1, 0.2], random_state=3),
        gmrgp.ProMP: dict(n_basis=7, basis_std=0.2, reg=1e-5),
        gmrgp.KMP: dict(gmr=gmr, x_ref=np.linspace(0, 0.4, 9)[:, None], lambda_mean=0.5, lambda_cov=30.0,
                        kernel="rbf", lengthscale=0.2),
        gmrgp.GMRViaPoints: dict(gmr=gmr, window=0.05),
    }
    return [(cls, kw, cls(**kw)) for cls, kw in args.items()], x


def test_the_values_derived_on_first_use_equal_the_eager_ones():
    (models, x) = _constructed()
    by_class = {cls: model for cls, _, model in models}
    gmr = by_class[gmrgp.GMR]
    mean, cov = gmr.predict(x[:5])
    assert gmr.in_dims == 1 and gmr.in_dims_.tolist() == [0] and gmr.out_dims_.tolist() == [1, 2]
    with pytest.warns(DeprecationWarning, match="out_dims_"):
        assert gmr.out_dims is gmr.out_dims_
    gp = by_class[gmrgp.GMRGP]
    np.testing.assert_allclose(gp.lengthscales_, [0.2, 0.3], rtol=0)
    assert all(isinstance(k, gmrgp.Matern32) for k in gp.kernels_)
    kmp = by_class[gmrgp.KMP]
    assert kmp.kernel == "rbf" and isinstance(kmp.kernel_, gmrgp.RBF) and kmp.kernel_.lengthscale == 0.2
    ref_mean, ref_cov = kmp.gmr.predict(kmp.x_ref)
    np.testing.assert_allclose(kmp.mean_db_, ref_mean, rtol=0)
    mogp = by_class[gmrgp.MOGP]
    np.testing.assert_array_equal(mogp.W_, np.ones((2, 2, 1)))
    assert mogp.predict(x[:3])[0].shape == (3, 2)
    # a value set before first use is kept (e.g. kernels set by hand), the rest derived around it
    fresh = gmrgp.GMRGP(gp.gmr)
    fresh.kernels_ = [gmrgp.RBF(0.7), gmrgp.RBF(0.9)]
    np.testing.assert_allclose(fresh.lengthscales_, [0.7, 0.9], rtol=0)
    assert fresh.noise_variance_.shape == (2,) and fresh.predict(x[:2])[0].shape == (2, 2)
