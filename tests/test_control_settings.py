"""control.PlanSettings: the one settings object of plan_from_posterior and RecedingPlanner."""

from dataclasses import replace

import numpy as np
import pytest

import control

# jit=False: the C compiler is for the slow tests (the same plans, in CasADi's virtual machine)
SETTINGS = control.PlanSettings(R=0.1, min_variance=1e-6, max_precision=1e6, terminal_weight="hold", jit=False)


def _letter_posterior():
    t = np.linspace(0.0, 1.0, 51)
    mean = np.c_[np.sin(3 * t), np.cos(2 * t)]
    cov = np.einsum("t,ij->tij", 1e-4 * (1 + t), np.eye(2))

    class Posterior:
        def predict(self, x):
            return (np.stack([np.interp(x[:, 0], t, mean[:, i]) for i in range(2)], 1),
                    np.einsum("t,ij->tij", np.interp(x[:, 0], t, cov[:, 0, 0]), np.eye(2)))

        def condition(self, x_via, y_via, via_variance=None):
            return self

    return Posterior(), t


@pytest.mark.slow  # 2-3 s: kept out of the fast loop (under a minute)
def test_plan_settings_give_the_plan_of_the_same_keywords_and_of_the_receding_planner():
    post, t = _letter_posterior()
    x0 = np.r_[post.predict(t[:1, None])[0][0], 0.0, 0.0]
    by_settings = control.plan_from_posterior(post, t, x0, settings=SETTINGS)
    by_keywords = control.plan_from_posterior(post, t, x0, R=0.1, min_variance=1e-6, max_precision=1e6,
                                              terminal_weight="hold")
    np.testing.assert_allclose(by_settings.gains, by_keywords.gains, rtol=1e-12, atol=1e-12)
    planner = control.RecedingPlanner(post, t, settings=SETTINGS)
    first = planner.update(0.0, x0, np.array([[0.5]]), np.array([[0.0, 0.0]]))
    assert first.replanned and planner.settings is SETTINGS
    np.testing.assert_allclose(first.plan.gains, by_settings.gains, rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(first.plan.controls, by_settings.controls, rtol=1e-8, atol=1e-10)
    with pytest.raises(TypeError, match="settings or the keywords R"):
        control.plan_from_posterior(post, t, x0, settings=SETTINGS, R=0.2)
    with pytest.raises(TypeError, match="settings or the keywords scale"):
        control.RecedingPlanner(post, t, settings=SETTINGS, scale=2.0)
    with pytest.raises(TypeError, match="settings is a dict"):
        control.plan_from_posterior(post, t, x0, settings={"R": 0.1})
    assert replace(SETTINGS, scale=2.0).scale == 2.0 and SETTINGS.to_dict()["terminal_weight"] == "hold"

