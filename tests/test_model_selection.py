"""select_model: the model chosen by leave-one-demonstration-out conditioning, against a brute-force computation."""

import warnings

import numpy as np
import pytest
from scipy.stats import multivariate_normal

import gmrgp
from gmrgp.pipeline import fit_gmrgp

DT = 0.05


@pytest.fixture(scope="module")
def demos():
    return gmrgp.make_letter_b(3, 30, random_state=3)


@pytest.fixture(scope="module")
def selection(demos):
    cands = [gmrgp.ModelCandidate(2, "matern52"), gmrgp.ModelCandidate(3, "rbf", "shared")]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return gmrgp.select_model(demos, DT, candidates=cands, via_variance=1e-3)


def _brute_force(demos, cand, k, via_variance):
    """Refit everything on the demonstrations but k (no shared mixtures), condition, score by scipy's density."""
    train = [d for i, d in enumerate(demos) if i != k]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        gp = fit_gmrgp(train, DT, cand.n_components, kernels=cand.kernel)
        if cand.noise == "shared":  # the documented rule: the geometric mean, lengthscales refitted at it
            v = float(np.exp(np.log(gp.noise_variance_).mean()))
            gp = fit_gmrgp(train, DT, cand.n_components, kernels=cand.kernel, lengthscales=gp.lengthscales_,
                           noise_variance=v, fit_options={"noise_bounds": (v, v)})
    n = demos[k].shape[0]
    t = DT * np.arange(1, n + 1)[:, None]
    via = [0, n // 2, n - 1]  # start, middle, end
    post = gp.condition(t[via], demos[k][via], via_variance)
    mean, cov = post.predict(t, include_noise=True)
    rmse = np.sqrt(np.mean(np.sum((mean - demos[k]) ** 2, axis=1)))
    logd = np.mean([multivariate_normal(mean[i], cov[i]).logpdf(demos[k][i]) for i in range(n)])
    return rmse, logd


def test_scores_agree_with_a_refit_per_fold(demos, selection):
    for i, cand in enumerate(selection.candidates):
        for k in range(len(demos)):
            rmse, logd = _brute_force(demos, cand, k, 1e-3)
            assert selection.rmse[i, k] == pytest.approx(rmse, rel=1e-6)
            assert selection.log_density[i, k] == pytest.approx(logd, rel=1e-6, abs=1e-9)
    # the stored predictions reproduce the errors
    err = selection.predictions - np.array(demos)[None]
    np.testing.assert_allclose(np.sqrt((err ** 2).sum(-1).mean(-1)), selection.rmse, rtol=1e-12)


def test_the_choice_is_the_argmin_and_its_model_is_fitted_to_all_demos(demos, selection):
    means = selection.rmse.mean(axis=1)
    assert selection.best_index == int(np.argmin(means))
    assert selection.best is selection.candidates[selection.best_index]
    np.testing.assert_allclose(selection.scores, means)
    rows = selection.rows()
    assert [r["chosen"] for r in rows].count(True) == 1 and rows[selection.best_index]["chosen"]
    assert selection.model.n_components == selection.best.n_components
    x, y = gmrgp.stack_demos(demos, dt=DT)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ref = fit_gmrgp(demos, DT, selection.best.n_components, kernels=selection.best.kernel)
    if selection.best.noise == "per-output":
        np.testing.assert_allclose(selection.model.theta, ref.theta, rtol=1e-8)
    assert selection.n_fits == len(selection.candidates) * len(demos) + 1


def test_a_custom_fitter_scores_other_families(demos):
    seen = []

    def fitter(train, dt, cand):  # the hook: any model with condition and predict (here a ProMP)
        seen.append(cand)
        return gmrgp.ProMP(n_basis=cand.n_components).fit(*gmrgp.stack_demos(train, dt=dt))

    cands = [gmrgp.ModelCandidate(6, options=(("basis", "gauss"),)), gmrgp.ModelCandidate(12, noise="isotropic")]
    sel = gmrgp.select_model(demos, DT, candidates=cands, via_variance=1e-3, fitter=fitter)
    assert len(seen) == 2 * len(demos) + 1 and isinstance(sel.model, gmrgp.ProMP)
    k = 1
    train = [d for i, d in enumerate(demos) if i != k]
    p = gmrgp.ProMP(n_basis=12).fit(*gmrgp.stack_demos(train, dt=DT))
    t = DT * np.arange(1, 31)[:, None]
    post = p.condition(t[[0, 15, 29]], demos[k][[0, 15, 29]], 1e-3)
    np.testing.assert_allclose(sel.predictions[1, k], post.predict(t)[0], rtol=1e-10)


@pytest.mark.parametrize("call, error, name", [
    (lambda d: gmrgp.select_model(d[:2], DT), ValueError, "demos"),
    (lambda d: gmrgp.select_model(d, DT, criterion="bic"), ValueError, "criterion"),
    (lambda d: gmrgp.select_model(d, DT, candidates=[3]), TypeError, "candidates"),
    (lambda d: gmrgp.select_model(d, DT, kernels=["cubic"]), ValueError, "kernels"),
    (lambda d: gmrgp.select_model(d, DT, via_fractions=[1.5]), ValueError, "via_fractions"),
    (lambda d: gmrgp.ModelCandidate(0), ValueError, "n_components"),
    (lambda d: gmrgp.ModelCandidate(3, noise="diagonal"), ValueError, "noise"),
])
def test_bad_arguments_are_named(demos, call, error, name):
    with pytest.raises(error, match=name):
        call(demos)


def test_a_custom_scorer_and_a_model_without_observation_noise(demos):
    def fitter(train, dt, cand):  # KMP: its predict has no include_noise
        x, y = gmrgp.stack_demos(train, dt=dt)
        gmr = gmrgp.GMR(gmrgp.GaussianMixture(cand.n_components).fit(np.hstack([x, y]), n_demos=len(train)), 1)
        return gmrgp.KMP(gmr, x[:30], lengthscale=0.3)

    def largest_miss(post, x, y):
        mean, cov = post.predict(x)
        return float(np.abs(mean - y).max()), 0.0, mean

    cands = [gmrgp.ModelCandidate(2), gmrgp.ModelCandidate(3)]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sel = gmrgp.select_model(demos, DT, candidates=cands, via_variance=1e-3, fitter=fitter, scorer=largest_miss)
        default = gmrgp.select_model(demos, DT, candidates=cands[:1], via_variance=1e-3, fitter=fitter)
    np.testing.assert_allclose(sel.rmse, np.abs(sel.predictions - np.array(demos)[None]).max(axis=(2, 3)))
    np.testing.assert_allclose(default.predictions[0], sel.predictions[0])
    assert np.isfinite(default.log_density).all()


def _matern52(r, lengthscale):
    a = np.sqrt(5.0) * np.abs(r) / lengthscale
    return (1.0 + a + a * a / 3.0) * np.exp(-a)


def _dense_posterior_mean(gp, factor, t, t_via, y_via, via_variance):
    """The GMR-based GP's posterior mean written out densely: m + K(t, V) (K(V, V) + σ² I)⁻¹ (y_V − m_V), with
    K(t, t') = Σ_ℓ h_ℓ(t) h_ℓ(t') Σ̂_ℓ k_ℓ(t, t') at the lengthscales × factor (eq. 10 of the paper)."""
    gmr = gp.gmr
    ls = gp.lengthscales_ * factor

    def kernel(a, b):
        ha, hb = gmr.responsibilities(a), gmr.responsibilities(b)
        blocks = sum(np.kron(ha[:, l:l + 1] * hb[:, l] * _matern52(a - b.T, ls[l]), gmr.conditional_covariances_[l])
                     for l in range(gmr.n_components))
        return blocks
    d = y_via.shape[1]
    k_vv = kernel(t_via, t_via) + via_variance * np.eye(t_via.shape[0] * d)
    resid = (y_via - gmr.predict_mean(t_via)).ravel()
    return gmr.predict_mean(t) + (kernel(t, t_via) @ np.linalg.solve(k_vv, resid)).reshape(-1, d)


@pytest.fixture(scope="module")
def scaled_selection(demos):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return gmrgp.select_model(demos, DT, n_components=(2, 3), lengthscale_factors=(0.5, 1.0, 4.0),
                                  via_variance=1e-3)


def test_scaled_lengthscales_score_as_a_dense_conditioning_of_the_refit(demos, scaled_selection):
    sel = scaled_selection
    assert len(sel.candidates) == 6 and {c.lengthscale_factor for c in sel.candidates} == {0.5, 1.0, 4.0}
    n = demos[0].shape[0]
    t = DT * np.arange(1, n + 1)[:, None]
    via = [0, n // 2, n - 1]
    for k in range(len(demos)):
        train = [d for i, d in enumerate(demos) if i != k]
        for c in (2, 3):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                gp = fit_gmrgp(train, DT, c)  # the maximum-likelihood fit, independently of the selection
            for i, cand in enumerate(sel.candidates):
                if cand.n_components != c:
                    continue
                mean = _dense_posterior_mean(gp, cand.lengthscale_factor, t, t[via], demos[k][via], 1e-3)
                np.testing.assert_allclose(sel.predictions[i, k], mean, rtol=1e-6, atol=1e-8)
                assert sel.rmse[i, k] == pytest.approx(np.sqrt(np.mean(np.sum((mean - demos[k]) ** 2, 1))), rel=1e-6)
    # the chosen model is the fit on all demonstrations with its lengthscales scaled, the noise as fitted
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        full = fit_gmrgp(demos, DT, sel.best.n_components)
    np.testing.assert_allclose(sel.model.lengthscales_, full.lengthscales_ * sel.best.lengthscale_factor, rtol=1e-8)
    np.testing.assert_allclose(sel.model.noise_variance_, full.noise_variance_, rtol=1e-8)


def test_one_fit_per_fold_serves_every_lengthscale_factor(demos, monkeypatch):
    calls = []
    fit = gmrgp.GMRGP.fit

    def counted(self, *args, **kwargs):
        calls.append(self.n_components)
        return fit(self, *args, **kwargs)

    monkeypatch.setattr(gmrgp.GMRGP, "fit", counted)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sel = gmrgp.select_model(demos, DT, n_components=(2, 3), lengthscale_factors=(1.0, 2.0, 8.0),
                                 via_variance=1e-3)
    assert len(calls) == sel.n_fits == 2 * len(demos) + 1


def test_the_choice_does_not_depend_on_the_order_of_the_candidates(demos, scaled_selection):
    order = [5, 2, 0, 4, 1, 3]
    cands = [scaled_selection.candidates[i] for i in order]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        again = gmrgp.select_model(demos, DT, candidates=cands, via_variance=1e-3)
    assert again.best == scaled_selection.best
    np.testing.assert_allclose(again.rmse, scaled_selection.rmse[order], rtol=1e-10)
    # a tie goes to the same candidate in any order: candidates scored equal by a scorer blind to them
    def blind(post, x, y):
        return 1.0, 0.0, post.predict(x)[0]

    def promp(train, dt, cand):
        return gmrgp.ProMP(6).fit(*gmrgp.stack_demos(train, dt=dt))

    picks = {gmrgp.select_model(demos, DT, candidates=c, via_variance=1e-3, scorer=blind, fitter=promp).best
             for c in (cands, cands[::-1], cands[2:] + cands[:2])}
    assert len(picks) == 1


@pytest.mark.parametrize("call, error, name", [
    (lambda d: gmrgp.ModelCandidate(3, lengthscale_factor=0.0), ValueError, "lengthscale_factor"),
    (lambda d: gmrgp.ModelCandidate(3, lengthscale_factor="2"), TypeError, "lengthscale_factor"),
    (lambda d: gmrgp.select_model(d, DT, lengthscale_factors=[1.0, -2.0]), ValueError, "lengthscale_factors"),
    (lambda d: gmrgp.select_model(d, DT, candidates=[gmrgp.ModelCandidate(2)] * 2), ValueError, "distinct"),
])
def test_bad_factors_are_named(demos, call, error, name):
    with pytest.raises(error, match=name):
        call(demos)
