"""gmrgp.pipeline: demonstrations in, the fitted model out, and fit_summary (the learners the experiments are given)."""

import warnings

import numpy as np
import pytest

import gmrgp
from gmrgp import pipeline
from robots.peg import task

BOUNDS = {"lengthscale_bounds": (0.05, 5.0), "noise_bounds": (1e-8, 1e-4)}


@pytest.fixture(scope="module")
def demos():
    return task.make_demos(3, random_state=2)


def test_the_pipeline_fits_what_the_estimators_fit(demos):
    x, y = gmrgp.stack_demos(demos, dt=task.DEMO_DT)
    gmm = gmrgp.GaussianMixture(3, reg=1e-8).fit(np.hstack([x, y]), n_demos=3)
    by_hand = gmrgp.GMR(gmm, 1)
    gmr = pipeline.fit_gmr(demos, task.DEMO_DT, 3, gmm_options={"reg": 1e-8})
    t = np.linspace(0, 3, 50)[:, None]
    for a, b in zip(gmr.predict(t), by_hand.predict(t)):
        np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-14)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        gp = pipeline.fit_gmrgp(demos, task.DEMO_DT, 3, gmm_options={"reg": 1e-8}, fit_options={"max_iter": 5})
        gp_hand = gmrgp.GMRGP(by_hand).fit(x, y, max_iter=5)
    np.testing.assert_allclose(gp.lengthscales_, gp_hand.lengthscales_, rtol=1e-8)


def test_fit_summary_reports_the_fits_own_bound_hits(demos):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        mogp = pipeline.fit_mogp(demos, task.DEMO_DT, 2, mean="constant", lengthscales=0.5, noise_variance=1e-6,
                                 random_state=0, fit_options={**BOUNDS, "max_iter": 15})
    s = pipeline.fit_summary(mogp)
    assert s["noise_variance"] == pytest.approx(list(mogp.noise_variance_), rel=1e-12)
    assert [(h["name"], h["side"]) for h in s["at_bounds"]] == [(h.name, h.side) for h in mogp.fit_result_.at_bounds]
    for h in s["at_bounds"]:  # a hit is on its bound
        if h["name"].startswith("noise_variance_["):
            j = int(h["name"][len("noise_variance_["):-1])
            assert mogp.noise_variance_[j] == pytest.approx(h["bound"], rel=1e-5)

