"""BoundWarning (gmrgp._engine.dense): issued exactly where widening the box changes the fit."""

import warnings

import numpy as np
import pytest
from conftest import kuka_like

import gmrgp
from gmrgp import _scales


def test_a_bound_warning_is_issued_where_widening_changes_the_fit():
    demos = gmrgp.make_letter_b(5, 50, random_state=0)
    x, y = gmrgp.stack_demos(demos, 0.04)
    gmr = gmrgp.GMR(gmrgp.GaussianMixture(4).fit(np.hstack([x, y]), n_demos=5), 1)
    with pytest.warns(gmrgp.BoundWarning, match=r"noise_variance_\[0\] on its upper bound 0\.05 .*widening the box "
                                                r"gains [0-9.e+]+ in log-likelihood"):
        tight = gmrgp.GMRGP(gmr).fit(x, y, noise_bounds=(1e-3, 0.05))
    from gmrgp._engine.dense import WIDEN_GAIN
    acting = [h for h in tight.fit_result_.at_bounds if h.matters]
    assert acting and all(h.gain >= WIDEN_GAIN for h in acting)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        wide = gmrgp.GMRGP(gmr).fit(x, y, noise_bounds=(1e-3, 50.0))  # what the warning advises
    assert -wide.fit_result_.fun > -tight.fit_result_.fun + WIDEN_GAIN  # the fit changes: the advice is true


def test_bound_hits_without_effect_do_not_warn_and_widening_confirms_it(tmp_path):
    kuka_like(tmp_path / "k.mat", n_demos=6)
    demos = gmrgp.read_demos(tmp_path / "k.mat", outputs=[0, 1, 2], dt="dt")
    x, y = gmrgp.align_demos(demos, "resample", n_points=60).to_xy()
    gmr = gmrgp.GMR(gmrgp.GaussianMixture(6, max_iter=500).fit(np.hstack([x, y]), n_demos=6), 1)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        gp = gmrgp.GMRGP(gmr).fit(x, y)
    hits = gp.fit_result_.at_bounds
    quiet = [h for h in hits if not h.matters]
    bound_warnings = [w for w in caught if issubclass(w.category, gmrgp.BoundWarning)]
    assert bool(bound_warnings) == any(h.matters for h in hits)
    if not quiet:
        pytest.skip("no hit without effect on this data")
    # refitting with that box 100 times wider gains less than the threshold: the hit was harmless
    hi = max(h.bound for h in quiet) * 100
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        wide = gmrgp.GMRGP(gmr).fit(x, y, lengthscale_bounds=(_scales.lengthscale_bounds(x)[0], hi))
    from gmrgp._engine.dense import WIDEN_GAIN
    assert -wide.fit_result_.fun - (-gp.fit_result_.fun) < WIDEN_GAIN
    # fit_result_ survives save/load, gains included
    gmrgp.save(gp, tmp_path / "m.npz")
    assert gmrgp.load(tmp_path / "m.npz").fit_result_.at_bounds == hits

