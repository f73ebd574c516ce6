"""Unit-free defaults and the bound warning.

The same demonstrations in other units (time ×1000, outputs ×1000 or ×0.001) must give the same model, scaled:
the posterior mean and standard deviation scale with the outputs, the lengthscales with the time axis.
"""

import warnings

import numpy as np
import pytest

import gmrgp
from gmrgp import _scales

DEMOS = gmrgp.make_letter_b(5, 100, random_state=0)
VIA_T = np.array([[0.0], [1.0], [1.9]])
VIA_Y = np.array([[-12.5, -11.5], [-0.5, -1.5], [-14.0, -7.5]])  # the authors' via-points of the letter B
UNITS = [(1000.0, 1.0), (1.0, 1000.0), (1.0, 1e-3), (1e-3, 1e-3)]  # (time scale, output scale)


def _fit(time_scale: float, out_scale: float):
    x, y = gmrgp.stack_demos([d * out_scale for d in DEMOS], dt=0.02 * time_scale)
    gmm = gmrgp.GaussianMixture(6, max_iter=500).fit(np.hstack([x, y]), n_demos=5)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", gmrgp.BoundWarning)
        gp = gmrgp.GMRGP(gmrgp.GMR(gmm, 1)).fit(x, y)
    return gmm, gp


@pytest.fixture(scope="module")
def reference():
    return _fit(1.0, 1.0)


@pytest.mark.parametrize("time_scale, out_scale", UNITS)
def test_gmrgp_defaults_give_the_same_model_in_other_units(reference, time_scale, out_scale):
    gmm0, gp0 = reference
    gmm, gp = _fit(time_scale, out_scale)
    scale = np.array([time_scale, out_scale, out_scale])
    np.testing.assert_allclose(gmm.means_, gmm0.means_ * scale, rtol=1e-5, atol=1e-5 * np.abs(gmm.means_).max())
    np.testing.assert_allclose(gmm.covariances_, gmm0.covariances_ * np.outer(scale, scale), rtol=1e-5,
                               atol=1e-5 * np.abs(gmm.covariances_).max())
    np.testing.assert_allclose(gp.lengthscales_, gp0.lengthscales_ * time_scale, rtol=1e-5)
    np.testing.assert_allclose(gp.noise_variance_, gp0.noise_variance_ * out_scale**2, rtol=1e-5)
    t = np.linspace(0.0, 2.2, 60)[:, None]
    for a, b in ((gp0, gp), (gp0.condition(VIA_T, VIA_Y), gp.condition(VIA_T * time_scale, VIA_Y * out_scale))):
        mean0, cov0 = a.predict(t)
        mean, cov = b.predict(t * time_scale)
        sd0, sd = (np.sqrt(np.diagonal(c, axis1=1, axis2=2)) for c in (cov0, cov))
        np.testing.assert_allclose(mean / out_scale, mean0, rtol=1e-5, atol=1e-5 * np.abs(mean0).max())
        np.testing.assert_allclose(sd / out_scale, sd0, rtol=1e-5)


def test_the_default_box_is_the_documented_rule(reference):
    """Bounds from the data: [sampling step, 5 × extent] for lengthscales, [1e-6, 1] × var(y_d) for the noise; the
    fitted values lie in it. On the letter (0–1.98 s every 0.02 s) that is [0.02, 9.9] s."""
    _, gp = reference
    x, y = gmrgp.stack_demos(DEMOS, dt=0.02)
    lo, hi = _scales.lengthscale_bounds(x)
    assert np.isclose(lo, 0.02) and np.isclose(hi, 5 * 1.98)
    var = y.var(0)
    assert ((gp.lengthscales_ >= lo * (1 - 1e-9)) & (gp.lengthscales_ <= hi * (1 + 1e-9))).all()
    assert ((gp.noise_variance_ >= 1e-6 * var * (1 - 1e-9)) & (gp.noise_variance_ <= var * (1 + 1e-9))).all()


def test_gmm_default_regularisation_is_relative_to_each_feature():
    x, y = gmrgp.stack_demos(DEMOS, dt=0.02)
    z = np.hstack([x, y])
    gmm = gmrgp.GaussianMixture(4).fit(z, n_demos=5)
    np.testing.assert_allclose(gmm.reg_, 1e-6 * z.var(0), rtol=1e-12)
    old = gmrgp.GaussianMixture(4, reg=1e-8).fit(z, n_demos=5)  # an explicit float stays absolute
    np.testing.assert_array_equal(old.reg_, np.full(3, 1e-8))


def test_gmrgp_initial_values_come_from_the_mixture(reference):
    """None: lengthscale = the inputs' standard deviation, noise = 1e-3 · var(y_d), from the GMR's mixture, whose
    overall covariance equals the data's plus R after EM."""
    gmm, _ = reference
    x, y = gmrgp.stack_demos(DEMOS, dt=0.02)
    gp = gmrgp.GMRGP(gmrgp.GMR(gmm, 1))
    np.testing.assert_allclose(gp.lengthscales_, np.full(6, x.std()), rtol=1e-5)
    np.testing.assert_allclose(gp.noise_variance_, 1e-3 * y.var(0), rtol=1e-5)


def test_explicit_values_reproduce_the_former_defaults():
    """The former absolute defaults given explicitly give the model they gave (the figures pass them)."""
    x, y = gmrgp.stack_demos(DEMOS, dt=0.02)
    gmm = gmrgp.GaussianMixture(6, reg=1e-8, max_iter=500).fit(np.hstack([x, y]), n_demos=5)
    gmr = gmrgp.GMR(gmm, 1)
    gp = gmrgp.GMRGP(gmr, lengthscales=1.0, noise_variance=1e-4)
    np.testing.assert_array_equal(gp.lengthscales_, np.ones(6))
    np.testing.assert_array_equal(gp.noise_variance_, np.full(2, 1e-4))
    with pytest.warns(gmrgp.BoundWarning):
        gp.fit(x, y, lengthscale_bounds=(0.01, 10.0), noise_bounds=(1e-3, 0.05))
    assert (gp.lengthscales_ >= 0.01 - 1e-12).all() and (gp.noise_variance_ <= 0.05 + 1e-12).all()


def test_scales_refuse_what_they_cannot_derive():
    with pytest.raises(ValueError, match="single distinct input.*lengthscale_bounds"):
        _scales.lengthscale_bounds(np.zeros((5, 1)))


def test_lengthscale_bounds_of_several_inputs_use_the_nearest_neighbour_and_the_box_diagonal():
    g = np.stack(np.meshgrid(np.arange(4.0), 0.5 * np.arange(3.0)), -1).reshape(-1, 2)
    lo, hi = _scales.lengthscale_bounds(np.vstack([g, g]))  # repeats do not count
    assert np.isclose(lo, 0.5) and np.isclose(hi, 5 * np.hypot(3.0, 1.0))


def _fit_mogp(time_scale: float, out_scale: float):
    x, y = gmrgp.stack_demos([d[::2] * out_scale for d in DEMOS], dt=0.04 * time_scale)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # κ on its lower bound; few iterations
        return gmrgp.MOGP(2, random_state=0).fit(x, y, max_iter=300)


@pytest.mark.parametrize("time_scale, out_scale", [(1000.0, 1.0), (1.0, 1000.0), (1e-3, 1e-3)])
def test_mogp_defaults_give_nearly_the_same_model_in_other_units(time_scale, out_scale):
    """W and the mean are optimised in units of σ_y, the objective is standardised: the same model up to the
    likelihood's flat directions (before: lengthscales off by 60 % with outputs ×1000)."""
    ref, m = _fit_mogp(1.0, 1.0), _fit_mogp(time_scale, out_scale)
    np.testing.assert_allclose(m.lengthscales_, ref.lengthscales_ * time_scale, rtol=2e-3)
    t = np.linspace(0.0, 2.0, 40)[:, None]
    (mean0, cov0), (mean, cov) = ref.predict(t), m.predict(t * time_scale)
    np.testing.assert_allclose(mean / out_scale, mean0, atol=1e-3 * np.abs(mean0).max())
    sd0, sd = (np.sqrt(np.diagonal(c, axis1=1, axis2=2)) for c in (cov0, cov))
    np.testing.assert_allclose(sd / out_scale, sd0, rtol=2e-3)


# ---------------------------------------------------------------------------------------------- bound warning
def _small_letter():
    x, y = gmrgp.stack_demos([d[::4] for d in DEMOS], dt=0.08)
    return x, y, gmrgp.GMR(gmrgp.GaussianMixture(4).fit(np.hstack([x, y]), n_demos=5), 1)


def test_gmrgp_fit_names_every_hyperparameter_on_a_bound():
    """The letter's noise wants to be a few square units: a bound of 0.05 stops it, and the warning says so."""
    x, y, gmr = _small_letter()
    with pytest.warns(gmrgp.BoundWarning, match=r"noise_variance_\[0\] on its upper bound 0\.05") as rec:
        gp = gmrgp.GMRGP(gmr).fit(x, y, noise_bounds=(1e-3, 0.05))
    hits = gp.fit_result_.at_bounds
    assert {h.name for h in hits} >= {"noise_variance_[0]", "noise_variance_[1]"}
    for h in hits:  # every recorded hit is true and is named in the one warning
        assert h.name in str(rec[0].message) and h.side in ("lower", "upper")
        value = gp.noise_variance_[int(h.name[-2])] if h.name.startswith("noise") else gp.lengthscales_[
            int(h.name.split("[")[1][:-1])]
        assert np.isclose(value, h.bound, rtol=1e-5)
    # nothing on a bound: no warning, and an empty record
    free = gmrgp.GMRGP(gmr, lengthscales=gp.lengthscales_, noise_variance=gp.noise_variance_)
    with warnings.catch_warnings():
        warnings.simplefilter("error", gmrgp.BoundWarning)
        free.fit(x, y, lengthscale_bounds=(1e-3, 1e3), noise_bounds=(1e-4, 1e3))
    assert free.fit_result_.at_bounds == ()


def test_mogp_fit_names_its_noise_on_a_bound():
    x, y, _ = _small_letter()
    with pytest.warns(gmrgp.BoundWarning, match=r"noise_variance_\[\d\] on its upper bound 0\.05"):
        mogp = gmrgp.MOGP(1, random_state=0).fit(x, y, noise_bounds=(1e-3, 0.05), max_iter=200)
    assert any(h.name.startswith("noise_variance_") and h.side == "upper" for h in mogp.fit_result_.at_bounds)
    assert all(np.isclose(mogp.noise_variance_[int(h.name[-2])], 0.05, rtol=1e-5)
               for h in mogp.fit_result_.at_bounds if h.name.startswith("noise"))


def test_a_fixed_hyperparameter_is_not_reported():
    x, y, gmr = _small_letter()
    with warnings.catch_warnings():
        warnings.simplefilter("error", gmrgp.BoundWarning)
        gp = gmrgp.GMRGP(gmr, noise_variance=2.0).fit(x, y, lengthscale_bounds=(1e-3, 1e3), noise_bounds=(2.0, 2.0))
    np.testing.assert_allclose(gp.noise_variance_, 2.0)
    assert all(not h.name.startswith("noise") for h in gp.fit_result_.at_bounds)


# ---------------------------------------------------------------------------------------------- constant features
# The default regularisation and noise box are relative to each column's variance, floored relative to the data's
# overall variance: a constant column (planar demonstrations recorded in 3-D, a constant input, every sample
# identical) fits with the defaults and is predicted as the constant it is.
Z_CONSTANT = 0.75


def _planar_in_3d():
    demos = [np.column_stack([d, np.full(len(d), Z_CONSTANT)]) for d in DEMOS[:3]]
    return gmrgp.stack_demos(demos, dt=0.02)


def test_the_variance_floor_is_relative_to_the_overall_variance_and_leaves_other_columns_exact():
    rng = np.random.default_rng(0)
    a = np.column_stack([rng.standard_normal(50), 3.0 * rng.standard_normal(50), np.full(50, 7.0)])
    var = np.var(a, axis=0)
    floored = _scales.floored_variances(a)
    np.testing.assert_array_equal(floored[:2], var[:2])  # non-constant columns: their variance, unchanged
    tiny = a * [1.0, 1e-6, 1.0]  # however small (unit-free)
    np.testing.assert_array_equal(_scales.floored_variances(tiny)[1], np.var(tiny[:, 1]))
    np.testing.assert_allclose(floored[2], _scales.VARIANCE_FLOOR * var[:2].mean(), rtol=1e-12)
    for scale in (1e-3, 1e3):  # relative to the data's scale
        np.testing.assert_allclose(_scales.floored_variances(scale * a), scale ** 2 * floored, rtol=1e-12)
    same = np.tile([[2.0, -4.0]], (10, 1))  # every sample identical: the mean square
    np.testing.assert_allclose(_scales.floored_variances(same), _scales.VARIANCE_FLOOR * 10.0, rtol=1e-12)
    np.testing.assert_array_equal(_scales.floored_variances(np.zeros((4, 2))), _scales.VARIANCE_FLOOR)


def test_a_constant_output_fits_with_the_defaults_and_is_predicted_exactly():
    x, y = _planar_in_3d()
    gmm = gmrgp.GaussianMixture(5).fit(np.hstack([x, y]), n_demos=3)
    var = np.var(np.hstack([x, y[:, :2]]), axis=0)  # z: 1e-6 of the floor, 1e-6 of the others' mean variance
    np.testing.assert_allclose(gmm.reg_, 1e-6 * np.r_[var, 1e-6 * var.mean()], rtol=1e-12)
    gmr = gmrgp.GMR(gmm, 1)
    t = np.linspace(-0.5, 2.5, 61)[:, None]  # inside and outside the demonstrations
    mean, cov = gmr.predict(t)
    np.testing.assert_allclose(mean[:, 2], Z_CONSTANT, rtol=1e-13)
    assert np.isfinite(cov).all() and (cov[:, 2, 2] > 0).all() and (cov[:, 2, 2] < 1e-9).all()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", gmrgp.BoundWarning)  # the noise of z ends on its (floored) lower bound
        gp = gmrgp.GMRGP(gmr).fit(x, y)
    xv, yv = np.array([[0.3], [1.2]]), np.array([[-10.0, -9.0, Z_CONSTANT], [0.0, -1.0, Z_CONSTANT]])
    for model in (gp, gp.condition(xv, yv), gp.condition(xv, yv, via_variance=0.0)):
        mean, cov = model.predict(t)
        np.testing.assert_allclose(mean[:, 2], Z_CONSTANT, rtol=1e-12)
        assert np.isfinite(cov).all()
        assert (cov[:, 2, 2] >= -1e-12 * np.abs(cov).max()).all() and (cov[:, 2, 2] < 1e-9).all()
        joint_mean, joint_cov = model.predict(t[:20], full_cov=True)
        np.testing.assert_allclose(joint_mean[:, 2], Z_CONSTANT, rtol=1e-12)
        assert np.isfinite(joint_cov).all()


def test_a_constant_input_column_fits_and_regresses_as_without_it():
    x, y = gmrgp.stack_demos(DEMOS[:3], dt=0.02)
    with_column = gmrgp.GaussianMixture(4).fit(np.hstack([x, np.full_like(x, 3.0), y]), n_demos=3)
    without = gmrgp.GaussianMixture(4).fit(np.hstack([x, y]), n_demos=3)
    t = np.linspace(0.0, 2.0, 41)[:, None]
    mean, cov = gmrgp.GMR(with_column, [0, 1]).predict(np.hstack([t, np.full_like(t, 3.0)]))
    ref_mean, ref_cov = gmrgp.GMR(without, 1).predict(t)
    scale = np.abs(ref_mean).max()
    np.testing.assert_allclose(mean, ref_mean, rtol=0, atol=1e-10 * scale)
    np.testing.assert_allclose(cov, ref_cov, rtol=0, atol=1e-10 * np.abs(ref_cov).max())


@pytest.mark.parametrize("init", ["kbins", "kmeans"])
def test_every_sample_identical_fits_and_predicts_the_sample(init):
    z = np.tile([[0.5, 1.0, -2.0]], (40, 1))
    gmm = gmrgp.GaussianMixture(2, init=init, random_state=0).fit(z)
    assert (gmm.reg_ > 0).all()
    mean, cov = gmrgp.GMR(gmm, 1).predict([[0.5], [0.7]])
    np.testing.assert_allclose(mean, [[1.0, -2.0]] * 2, rtol=1e-13)
    assert np.isfinite(cov).all() and (np.linalg.eigvalsh(cov) > 0).all()


def test_reg_zero_still_refuses_a_constant_column_with_its_remedy():
    x, y = _planar_in_3d()
    with pytest.raises(gmrgp.IllConditionedError, match="constant column.*raise reg"):
        gmrgp.GaussianMixture(5, reg=0.0).fit(np.hstack([x, y]), n_demos=3)
