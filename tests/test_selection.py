import warnings

import numpy as np
import pytest
from scipy.stats import chi2

import gmrgp


def _known_mixture(n_components, n_features, seed, n_per=200):
    """Samples of a mixture whose means are at least 6 apart with standard deviations at most 1."""
    rng = np.random.default_rng(seed)
    while True:
        means = rng.uniform(-10, 10, (n_components, n_features))
        gaps = np.linalg.norm(means[:, None] - means[None], axis=2)[np.triu_indices(n_components, 1)]
        if gaps.min() >= 6:
            break
    covs = np.stack([np.diag(rng.uniform(0.3, 1.0, n_features)) for _ in range(n_components)])
    truth = gmrgp.GaussianMixture.from_params(np.full(n_components, 1 / n_components), means, covs)
    return truth.sample(n_per * n_components, random_state=seed + 1)


@pytest.mark.parametrize("n_components, n_features", [(3, 2), (5, 3)])
def test_bic_finds_the_true_number_of_a_known_mixture(n_components, n_features):
    z = _known_mixture(n_components, n_features, seed=n_components)
    sel = gmrgp.select_n_components(z, range(1, 8), n_init=2, random_state=0)
    assert sel.n_components == n_components and not sel.on_boundary
    assert sel.model.n_components == n_components
    # the table: the chosen score is the lowest, and it is the BIC of the returned model
    assert sel.scores[sel.candidates == n_components][0] == sel.scores.min()
    np.testing.assert_allclose(sel.scores.min(), sel.model.bic(z), rtol=1e-12)
    np.testing.assert_allclose(sel.log_likelihood, (sel.scores - sel.n_parameters * np.log(len(z))) / -2, rtol=1e-9)
    rows = sel.rows()
    assert [r["n_components"] for r in rows] == list(range(1, 8)) and sum(r["chosen"] for r in rows) == 1


def test_cross_validation_over_demonstrations_finds_a_known_mixture():
    z = _known_mixture(3, 2, seed=7, n_per=160)
    z = z[np.random.default_rng(0).permutation(len(z))]  # folds hold every component
    sel = gmrgp.select_n_components(z, range(1, 6), n_demos=4, criterion="cv", init="kmeans", random_state=0)
    assert sel.n_components == 3
    # the score is the held-out deviance
    np.testing.assert_allclose(sel.scores, -2 * sel.log_likelihood)
    with warnings.catch_warnings():  # AIC may pick an over-large C whose EM stops at max_iter: not tested here
        warnings.simplefilter("ignore", UserWarning)
        aic = gmrgp.select_n_components(z, range(1, 6), criterion="aic", random_state=0)
    np.testing.assert_allclose(aic.scores, -2 * aic.log_likelihood + 2 * aic.n_parameters)


def test_bic_choice_on_the_letter_b_covers_the_demonstrations():
    demos = gmrgp.make_letter_b(5, 200, random_state=1)
    x, y = gmrgp.stack_demos(demos)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sel = gmrgp.select_n_components(np.hstack([x, y]), n_demos=5)
    if sel.on_boundary:  # the choice at the top of the range is reported
        assert any("largest candidate" in str(w.message) for w in caught)
    mean, cov = gmrgp.GMR(sel.model, 1).predict(x[:200])
    stack = np.stack(demos)
    dev = stack - mean
    d2 = np.einsum("kti,tij,ktj->kt", dev, np.linalg.inv(cov), dev)
    # most demonstration samples lie in the GMR's 95 % ellipse ...
    assert (d2 <= chi2.ppf(0.95, 2)).mean() >= 0.9
    # ... and the GMR mean follows the demonstrations' mean far closer than the demonstrations spread around it
    err = np.linalg.norm(stack.mean(0) - mean, axis=1).mean()
    spread = np.linalg.norm(stack - stack.mean(0), axis=2).mean()
    assert err < 0.5 * spread
    # which a single Gaussian does not do: the choice is informative, not a wide tube
    one = gmrgp.GMR(gmrgp.GaussianMixture(1).fit(np.hstack([x, y]), n_demos=5), 1).predict_mean(x[:200])
    assert np.linalg.norm(stack.mean(0) - one, axis=1).mean() > spread


def test_boundary_choice_warns():
    z = _known_mixture(5, 2, seed=3)
    with pytest.warns(UserWarning, match="largest candidate, C = 3"):
        sel = gmrgp.select_n_components(z, [2, 3], random_state=0)
    assert sel.on_boundary


def test_selection_argument_errors():
    z = _known_mixture(2, 2, seed=1, n_per=20)
    with pytest.raises(TypeError, match="candidates"):
        gmrgp.select_n_components(z, 5)
    with pytest.raises(TypeError, match="candidates"):
        gmrgp.select_n_components(z, [2, 2.5])
    with pytest.raises(ValueError, match="candidates"):
        gmrgp.select_n_components(z, [])
    with pytest.raises(ValueError, match="candidates"):
        gmrgp.select_n_components(z, [0, 2])
    with pytest.raises(ValueError, match="repeated"):
        gmrgp.select_n_components(z, [2, 2])
    with pytest.raises(ValueError, match="criterion"):
        gmrgp.select_n_components(z, criterion="mdl")
    with pytest.raises(ValueError, match="n_demos >= 2"):
        gmrgp.select_n_components(z, criterion="cv")
    with pytest.raises(ValueError, match="n_demos=3"):
        gmrgp.select_n_components(z, n_demos=3)
    with pytest.raises(ValueError, match="samples per demonstration"):
        gmrgp.select_n_components(z, range(2, 30), n_demos=2)
    with pytest.raises(ValueError, match="init"):
        gmrgp.select_n_components(z, init="random")
    with pytest.raises(ValueError, match="non-finite"):
        gmrgp.select_n_components(np.full((10, 2), np.nan))


def test_knee_rule_and_warnings_fit_the_criterion_in_use():
    demos = gmrgp.make_letter_b(4, 60, random_state=1)
    x, y = gmrgp.stack_demos(demos)
    X = np.hstack([x, y])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        low = gmrgp.select_n_components(X, range(2, 8), n_demos=4)
        knee = gmrgp.select_n_components(X, range(2, 8), n_demos=4, rule="knee", fraction=0.5)
        cv = gmrgp.select_n_components(X, range(2, 8), n_demos=4, criterion="cv")
    s = knee.scores
    np.testing.assert_array_equal(s, low.scores)  # the same fits, another rule
    assert low.n_components == low.candidates[np.argmin(s)] >= knee.n_components
    # the knee's invariants: all of the decrease is the lowest score; a larger fraction never takes a smaller C;
    # the candidates are scored once, whatever the rule (the same scores)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        knees = [gmrgp.select_n_components(X, range(2, 8), n_demos=4, rule="knee", fraction=f)
                 for f in (0.2, 0.8, 1.0)]
    assert knees[-1].n_components == low.n_components
    assert knees[0].n_components <= knee.n_components <= knees[1].n_components <= knees[2].n_components
    assert all(np.array_equal(k.scores, s) for k in knees)
    messages = [str(w.message) for w in caught if issubclass(w.category, UserWarning)]
    for sel, crit in ((low, "bic"), (cv, "cv")):
        mine = [m for m in messages if f"{crit} " in m or f"({crit})" in m]
        assert bool(mine) == sel.on_boundary  # a warning exactly when the choice is the largest candidate
        for m in mine:
            assert "rule='knee'" in m and ("criterion='cv'" in m) == (crit != "cv")  # never advise what is in use
    assert "knee at 50%" in repr(knee) and len(repr(knee)) < 200
    # the convergence warning names the max_iter in use, and raising it (the default, 500) converges
    with pytest.warns(UserWarning, match=r"EM did not converge for the chosen C = \d+ in max_iter=2 iterations"):
        gmrgp.select_n_components(X, [knee.n_components], n_demos=4, max_iter=2)
    assert knee.converged.all() and low.converged.all()
    with pytest.raises(ValueError, match="rule must be one of"):
        gmrgp.select_n_components(X, range(2, 4), n_demos=4, rule="elbow")

