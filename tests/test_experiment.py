"""The library pieces of the experiments: robots.experiment (one robustness run from picklable learners and a
planner), robots.replanning's scenario, the via-point triple, the Panda's reach and tool state, control's one
PlanSettings, gmrgp.pipeline. Each checked against an independent computation or an invariant."""

import pickle
import warnings
from dataclasses import replace
from functools import partial

import numpy as np
import pytest

import control
import gmrgp
import robots
import robots.peg.task
from gmrgp import pipeline
from robots.peg import online as replanning
from robots.peg import runs as experiment
from robots.peg import task

BOUNDS = {"lengthscale_bounds": (0.05, 5.0), "noise_bounds": (1e-8, 1e-4)}
SETTINGS = control.PlanSettings(R=0.1, min_variance=1e-6, max_precision=1e6, terminal_weight="hold")


@pytest.fixture(scope="module")
def panda():
    return robots.Panda()


@pytest.fixture(scope="module")
def demos():
    return task.make_demos(3, random_state=2, timing="legacy")


def _learners(max_iter=15):
    return {"prior": partial(pipeline.fit_gmr, n_components=3, gmm_options={"reg": 1e-8}),
            "gp": partial(pipeline.fit_gmrgp, n_components=3, gmm_options={"reg": 1e-8},
                          fit_options={**BOUNDS, "max_iter": max_iter}, lengthscales=0.5, noise_variance=1e-6),
            "mogp": partial(pipeline.fit_mogp, n_kernels=2, mean="constant", lengthscales=0.5, noise_variance=1e-6,
                            random_state=0, fit_options={**BOUNDS, "max_iter": max_iter})}


# ------------------------------------------------------------------ gmrgp.pipeline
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


# ------------------------------------------------------------------ the via-point triple
def test_via_points_unpack_into_any_models_condition(demos):
    prior = _demo_mean(demos)
    via = task.via_point_rule(prior, robots.peg.task.START_POSITION, task.new_situation_scene(), via_variance=1e-6,
        timing="legacy")
    x, y, variance = via
    assert x.shape == (len(via.labels), 1) and y.shape == (len(via.labels), 3)
    np.testing.assert_array_equal(x[:, 0], via.times)
    assert np.all(variance == 1e-6) and via.triple.via_variance is via.via_variance
    base = via.without("above-hole")
    assert "above-hole" not in base.labels and len(tuple(base)) == 3
    gmr = pipeline.fit_gmr(demos, task.DEMO_DT, 3, gmm_options={"reg": 1e-8})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        gp = gmrgp.GMRGP(gmr, lengthscales=0.5, noise_variance=1e-6)
    a = gp.condition(*base).predict(base.times[:, None])
    b = gp.condition(base.times[:, None], base.positions, base.via_variance).predict(base.times[:, None])
    for u, v in zip(a, b):
        np.testing.assert_allclose(u, v, rtol=1e-12, atol=1e-15)


def _demo_mean(demos):
    mean, t = np.mean(demos, axis=0), task.demo_times("legacy")
    return lambda x: np.stack([np.interp(x[:, 0], t, mean[:, i]) for i in range(3)], axis=1)


# ------------------------------------------------------------------ scenes and metrics
@pytest.mark.parametrize("fraction, lateral, drop", [(None, 0.0, 0.2), (0.3, 0.1, 0.2), (0.8, -0.05, 0.0)])
def test_situation_scene_places_the_box_on_the_route_and_moves_the_hole_across_it(fraction, lateral, drop):
    scene = task.situation_scene(fraction, lateral, drop)
    expected_box = task.OBSTACLE_XY if fraction is None else task.route_point(fraction)
    np.testing.assert_allclose(scene.obstacle.center[:2], expected_box, atol=1e-15)
    shift = scene.cylinder.base_center - task.demonstration_scene().cylinder.base_center
    assert shift[2] == pytest.approx(-drop, abs=1e-15)
    route = task.route_point(1.0) - task.route_point(0.0)
    assert abs(shift[:2] @ route) < 1e-12 and np.linalg.norm(shift[:2]) == pytest.approx(abs(lateral), abs=1e-12)
    assert (scene.pedestal is None) == (drop == task.PEDESTAL_HEIGHT)


def test_alignment_metrics_of_a_path_through_a_known_point():
    scene = task.new_situation_scene()
    top = task.rim(scene)
    t = np.linspace(0, task.DURATION, 301)
    target = top + [0.03, -0.04, 0.12]
    path = target + np.outer(t - task.ALIGN_TIME, [0.1, 0.2, -0.3])  # a line through target at ALIGN_TIME
    height, distance = task.alignment_metrics(scene, t, path)
    assert height == pytest.approx(0.12, abs=1e-12) and distance == pytest.approx(0.05, abs=1e-12)


# ------------------------------------------------------------------ the Panda's reach and state
def test_reachable_is_the_sphere_of_the_panda_reach_above_its_base(panda):
    rng = np.random.default_rng(0)
    directions = rng.standard_normal((50, 3))
    directions[:, 2] = np.abs(directions[:, 2])
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    inside = robots.panda.SHOULDER + directions * robots.panda.REACH * (1 - 1e-9)
    outside = robots.panda.SHOULDER + directions * robots.panda.REACH * (1 + 1e-9)
    assert panda.reachable(inside).all() and not panda.reachable(outside).any()
    assert not panda.reachable([[0.3, 0.0, -0.01]]).any()
    with pytest.raises(ValueError, match="points"):
        panda.reachable([1.0, 2.0])


def test_tool_state_is_the_tip_position_and_its_velocity(panda):
    q, dq = panda.q_home + 0.1, np.linspace(-0.3, 0.3, 7)
    state = panda.tool_state(q, dq)
    h = 1e-6
    velocity = (panda.tool_positions((q + h * dq)[None])[0] - panda.tool_positions((q - h * dq)[None])[0]) / (2 * h)
    np.testing.assert_allclose(state[:3], panda.tool_positions(q[None])[0], atol=1e-15)
    np.testing.assert_allclose(state[3:], velocity, atol=1e-8)


# ------------------------------------------------------------------ control: one settings object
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


# ------------------------------------------------------------------ robots.experiment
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
        gmr, gp = learners["prior"](draw.demos, task.DEMO_DT), learners["gp"](draw.demos, task.DEMO_DT)
        mogp = learners["mogp"](draw.demos, task.DEMO_DT)
    via = task.via_point_rule(gmr.predict_mean, draw.start, scene, jitter=draw.via_jitter, timing="legacy")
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
        experiment.fit_learners(task.make_demos(2, timing="legacy"), {"gp": _learners()["gp"]})
    with pytest.raises(ValueError, match="Method.via"):
        experiment.Method("gp", via="some")


# ------------------------------------------------------------------ robots.replanning
def test_the_scenario_moves_the_box_and_the_hole_as_stated():
    s = replanning.Scenario()
    start, end = s.truth(0.0), s.truth(task.DURATION)
    np.testing.assert_allclose(start["obstacle"], s.initial_scene.obstacle.center, atol=1e-15)
    np.testing.assert_allclose(end["obstacle"][:2], task.route_point(s.box_fraction), atol=1e-12)
    np.testing.assert_allclose(end["cylinder"] - start["cylinder"], s.hole_move[2], atol=1e-12)
    mid = s.box_slide[0] + s.box_slide[1] / 2
    assert 0 < np.linalg.norm(s.truth(mid)["obstacle"] - start["obstacle"]) < np.linalg.norm(
        end["obstacle"] - start["obstacle"])
    # the perception of the scenario: its noise is the scenario's, its reports reproducible per random_state
    p, q = s.perception(4), s.perception(4)
    a, b = p.report(7), q.report(7)
    np.testing.assert_array_equal(a.positions["obstacle"], b.positions["obstacle"])
    assert p.noise_std == s.noise_std and s.to_dict()["reach_m"] == robots.panda.REACH
