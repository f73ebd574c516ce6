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
