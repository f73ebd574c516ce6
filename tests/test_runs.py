"""robots.peg.runs: one robustness run from picklable learners and a planner, the composition of its pieces."""

import pickle
import warnings
from functools import partial

import numpy as np
import pytest

import control
import robots
import robots.peg.task
from gmrgp import pipeline
from robots.peg import runs as experiment
from robots.peg import task

BOUNDS = {"lengthscale_bounds": (0.05, 5.0), "noise_bounds": (1e-8, 1e-4)}

SETTINGS = control.PlanSettings(R=0.1, min_variance=1e-6, max_precision=1e6, terminal_weight="hold")


@pytest.fixture(scope="module")
def panda():
    return robots.Panda()


@pytest.fixture(scope="module")
def demos():
    return task.make_demos(3, random_state=2)


def _learners(max_iter=15):
    return {"prior": partial(pipeline.fit_gmr, n_components=3, gmm_options={"reg": 1e-8}),
            "gp": partial(pipeline.fit_gmrgp, n_components=3, gmm_options={"reg": 1e-8},
                          fit_options={**BOUNDS, "max_iter": max_iter}, lengthscales=0.5, noise_variance=1e-6),
            "mogp": partial(pipeline.fit_mogp, n_kernels=2, mean="constant", lengthscales=0.5, noise_variance=1e-6,
                            random_state=0, fit_options={**BOUNDS, "max_iter": max_iter})}


@pytest.mark.slow
def test_run_seed_is_the_composition_of_its_pieces(panda):
    """run_seed's evaluations equal fitting, conditioning, planning and evaluating by hand; the result pickles
    small, holds no functions, and the fit's warnings are recorded instead of shown."""
    spec, scene = task.SeedSpec(seed=1), task.situation_scene(0.5)
    learners, planner = _learners(), partial(control.plan_from_posterior, settings=SETTINGS)
    with warnings.catch_warnings(record=True) as shown:
        warnings.simplefilter("always")
        run = experiment.run_seed(spec, learners, planner, panda=panda, push=None, scene=scene,
                                  methods=["GMR-based GP", "MOGP + above-hole", "GMR"],
                                  describe={"mogp": pipeline.fit_summary})
    assert not [w for w in shown if not issubclass(w.category, DeprecationWarning)]
    assert any("BoundWarning" in w or "RuntimeWarning" in w for w in run.fit_warnings)
    draw = task.draw_seed(spec)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        dt = experiment.demo_dt(spec.timing)  # the default timing's sampling step
        gmr, gp = learners["prior"](draw.demos, dt), learners["gp"](draw.demos, dt)
        mogp = learners["mogp"](draw.demos, dt)
    via = task.via_point_rule(gmr.predict_mean, draw.start, scene, jitter=draw.via_jitter)
    np.testing.assert_allclose(run.via.positions, via.positions, atol=1e-12)
    base = via.without("above-hole")
    by_hand = {"GMR-based GP": gp.condition(base.times[:, None], base.positions, base.via_variance),
               "MOGP + above-hole": mogp.condition(via.times[:, None], via.positions, via.via_variance),
               "GMR": gmr}
    x0 = np.r_[draw.start, 0.0, 0.0, 0.0]
    for name, post in by_hand.items():
        plan = robots.CartesianPlan.from_lqr(control.plan_from_posterior(post, task.plan_times(), x0,
                                                                        settings=SETTINGS))
        e = task.evaluate(panda, scene, plan, via, push=None)
        got = run.evaluations[name]
        assert got.success == e.success and got.log is None
        assert got.via_point_error["end"] == pytest.approx(e.via_point_error["end"], rel=1e-9, abs=1e-12)
        assert got.obstacle_clearance == pytest.approx(e.obstacle_clearance, rel=1e-9, abs=1e-12)
    assert run.fit_summaries["mogp"]["noise_variance"] == pytest.approx(list(mogp.noise_variance_), rel=1e-9)
    blob = pickle.dumps(run)
    assert len(blob) < 200_000 and b"functools" not in blob and run.models is None
    assert run.wall_s > 0 and run.cpu_s > 0


def test_run_seed_names_its_bad_arguments():
    planner = partial(control.plan_from_posterior, settings=SETTINGS)
    with pytest.raises(TypeError, match="spec"):
        experiment.run_seed(3, _learners(), planner)
    with pytest.raises(TypeError, match="planner"):
        experiment.run_seed(task.SeedSpec(), _learners(), "plan")
    with pytest.raises(ValueError, match="methods"):
        experiment.run_seed(task.SeedSpec(), _learners(), planner, methods=["KMP"])
    with pytest.raises(TypeError, match="'prior'"):
        experiment.fit_learners(task.make_demos(2), {"gp": _learners()["gp"]})
    with pytest.raises(ValueError, match="Method.via"):
        experiment.Method("gp", via="some")

