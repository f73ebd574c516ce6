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
