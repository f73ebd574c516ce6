"""Via-points (gmrgp._engine.via): a missed via-point warns with a variance that hits it; exact ones are hit."""

import re
import warnings

import numpy as np
import pytest

import gmrgp


def test_a_missed_via_point_warns_with_a_variance_that_hits_it():
    demos = gmrgp.make_letter_b(5, 80, random_state=0)
    x, y = gmrgp.stack_demos(demos)
    gp = gmrgp.GMRGP(gmrgp.GMR(gmrgp.GaussianMixture(5).fit(np.hstack([x, y]), n_demos=5), 1))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        gp = gp.fit(x, y, max_iter=30)
    t = [[0.4]]
    m, c = gp.predict(t)
    s_p2 = np.diagonal(c[0])
    var = float(s_p2.mean())  # as uncertain as the prior, 20 prior stds away: missed by about half the distance
    far = m + 20 * np.sqrt(s_p2)
    with pytest.warns(gmrgp.ViaPointMissWarning, match=r"via-point 0 .* x its std") as rec:
        res = gp.condition(t, far, var).via_residuals()
    assert res.missed.tolist() == [0] and res.ratio[0] > 3
    # the miss against a dense reference: the Gaussian conditional of the prior's (D, D) covariance C at the point,
    # y − mean = s_v² (C + s_v² I)⁻¹ (y − m) (the documented rule |y − m| s_v² / (s_p² + s_v²) when C is diagonal)
    reference = var * np.linalg.solve(c[0] + var * np.eye(2), (far - m)[0])
    np.testing.assert_allclose(res.residual[0], reference, rtol=1e-8, atol=1e-12 * np.abs(far).max())
    divisor = float(re.search(r"divided by ([0-9.e+]+)", str(rec[0].message)).group(1))
    with warnings.catch_warnings():
        warnings.simplefilter("error", gmrgp.ViaPointMissWarning)  # the advice is true: no miss with it
        hit = gp.condition(t, far, var / divisor).via_residuals()
    assert hit.ratio[0] <= 3
    # a point that is hit does not warn
    with warnings.catch_warnings():
        warnings.simplefilter("error", gmrgp.ViaPointMissWarning)
        assert gp.condition(t, m, var).via_residuals().missed.size == 0


@pytest.mark.parametrize("kind", ["GMRGP", "GMRViaPoints", "KMP"])
def test_exact_via_points_are_hit_and_never_reported_missed(kind):
    demos = gmrgp.make_letter_b(5, 60, random_state=0)
    x, y = gmrgp.stack_demos(demos)
    gmr = gmrgp.GMR(gmrgp.GaussianMixture(5).fit(np.hstack([x, y]), n_demos=5), 1)
    model = {"GMRGP": lambda: gmrgp.GMRGP(gmr), "GMRViaPoints": lambda: gmrgp.GMRViaPoints(gmr, 0.1),
             "KMP": lambda: gmrgp.KMP(gmr, x[:60])}[kind]()
    t = np.array([[0.1], [0.4]])
    y_via = gmr.predict(t)[0] + 3.0  # far from the prior, but exact
    with warnings.catch_warnings():
        warnings.simplefilter("error", gmrgp.ViaPointMissWarning)
        res = model.condition(t, y_via, 0.0).via_residuals()
    assert res.missed.size == 0 and np.abs(res.residual).max() < 1e-6 * np.abs(y_via).max()

