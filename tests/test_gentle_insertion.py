"""Gentle insertion: the teacher's timing, perception's covariance in the posterior, the force limit, the search."""

import warnings

import numpy as np
import pytest

import control
import robots
from gmrgp import pipeline
from robots.peg import compliance, judge, search, task
from robots.perception import PerceptionStub

GMM = {"max_iter": 500, "reg": 1e-8}
BOUNDS = {"lengthscale_bounds": (0.05, 5.0), "noise_bounds": (1e-8, 1e-4)}
SETTINGS = control.PlanSettings(R=0.1, scale=1.0, min_variance=1e-6, max_precision=1e6, terminal_weight="hold")


@pytest.fixture(scope="module")
def fitted():
    """Seed 0 of the teacher-timed task: demonstrations, the GMR prior's mean, the GMR-based GP."""
    draw = task.draw_seed(task.SeedSpec(0, timing="teacher"))
    dt = task.TEACHER_TIMING.dt
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        prior = pipeline.fit_gmr(draw.demos, dt, 4, gmm_options=GMM)
        gp = pipeline.fit_gmrgp(draw.demos, dt, 4, gmm_options=GMM, fit_options=BOUNDS, lengthscales=0.5,
                                noise_variance=1e-6)
    return draw, prior.predict_mean, gp


# ------------------------------------------------------------------ the teacher's timing
def test_teacher_timing_profile_matches_its_stated_speeds():
    tm = task.TEACHER_TIMING
    t = np.linspace(tm.approach, tm.duration, 400_001)
    h = tm.height(t)
    speed = -np.gradient(h, t)  # an independent differentiation of the profile
    assert np.all(np.diff(h) <= 1e-15)  # never goes back up
    assert h[0] == pytest.approx(task.PRE_INSERT) and h[-1] == pytest.approx(-task.INSERT_DEPTH, abs=1e-12)
    k = np.flatnonzero(h < 0)[0]
    assert t[k] == pytest.approx(tm.rim_time, abs=1e-4) and speed[k] == pytest.approx(tm.rim_speed, rel=1e-3)
    assert speed[t > tm.insertion_start + 1e-3].max() == pytest.approx(tm.bore_speed, rel=1e-3)
    assert abs(tm.height(tm.insertion_end) + task.INSERT_DEPTH) < 1e-12
    legacy = task.LEGACY_TIMING
    assert legacy.duration == task.DURATION and legacy.rim_speed == pytest.approx(0.1875)


def test_every_generated_seed_inserts_within_the_stated_speeds():
    """Rim speed <= 5 cm/s and the demonstrated speeds within the teacher's stated bounds (±2.5 σ of the pace)."""
    tm, var = task.TEACHER_TIMING, task.DemoVariability()
    t = task.demo_times("teacher")
    top = task.rim(task.demonstration_scene())[2]
    for seed in range(20):
        for demo in task.draw_seed(task.SeedSpec(seed, timing="teacher")).demos:
            v = np.linalg.norm(np.gradient(demo, t, axis=0), axis=1)
            k = np.flatnonzero(demo[:, 2] < top)[0]
            assert v[k] <= 0.05
            assert tm.rim_speed * (1 - 2.5 * var.insertion_speed) - 1e-9 <= v[k] <= tm.rim_speed * (
                1 + 2.5 * var.insertion_speed) + 1e-9
            inside = t > tm.approach + tm.slow_down * (1 + 2.5 * var.slow_down)
            assert v[inside].max() <= tm.bore_speed * (1 + 2.5 * var.insertion_speed) + 1e-9
            assert np.all(np.diff(demo[t > tm.approach, 2]) <= 1e-12)


def test_legacy_timing_keeps_the_earlier_demonstrations():
    """The legacy timing is the earlier formula, sample for sample (the earlier tables reproduce)."""
    demos = task.make_demos(3, random_state=7, timing="legacy")
    t = task.DEMO_DT * np.arange(1, 101)
    assert np.array_equal(task.demo_times("legacy"), t) and len(task.plan_times("legacy")) == 301
    rng = np.random.default_rng(7)
    top, v = task.rim(task.demonstration_scene()), task.DemoVariability()
    for demo in demos:  # the draws in the earlier order, the descent a minimum-jerk profile in the last second
        start = task.START_POSITION + v.start * rng.standard_normal(3)
        above = top + np.r_[v.alignment * rng.standard_normal(2), task.PRE_INSERT]
        end = np.r_[above[:2] + 0.3 * v.alignment * rng.standard_normal(2), top[2] - task.INSERT_DEPTH]
        rng.standard_normal(2)  # warp, arc
        assert np.allclose(demo[0], start, atol=0.2)
        s = np.clip(t[t > 2.0] - 2.0, 0, 1)
        np.testing.assert_allclose(demo[t > 2.0], above + np.outer(s**3 * (10 - 15 * s + 6 * s**2), end - above),
                                   atol=1e-15)
        rng.standard_normal()


def test_teacher_plans_end_after_the_insertion_and_the_search_plans_to_the_demonstrations_end():
    tm = task.TEACHER_TIMING
    assert task.DEFAULT_TIMING == "teacher" and task.SeedSpec().timing == "teacher"
    t = task.plan_times()
    assert t[-1] == pytest.approx(tm.insertion_end + tm.plan_hold, abs=task.PLAN_DT)
    assert tm.height(t[-1]) == pytest.approx(-task.INSERT_DEPTH, abs=1e-12)  # the plan ends in the hold
    assert task.plan_times(tm, tm.duration)[-1] == pytest.approx(tm.duration)
    np.testing.assert_array_equal(task.plan_times("legacy"), task.PLAN_DT * np.arange(301))


def _demonstrated_insertion(scene, t):
    """The teacher's demonstrated profile carried to ``scene``'s hole: on its axis, at the timing's height."""
    top = task.rim(scene)
    return np.c_[np.tile(top[:2], (len(t), 1)), top[2] + task.TEACHER_TIMING.height(t)]


def test_posterior_keeps_the_demonstrated_insertion_on_the_new_hole(fitted):
    """Within the plan's horizon the hole's via-points are passed within 0.05 mm (a quarter of the tightest
    clearance) and between them the mean stays within 0.5 mm of the demonstrated insertion carried to the hole, 0.2 m
    from the demonstrated one; with the earlier 0.1 mm via-points every 0.25 s it left the axis by millimetres (the
    shallow insertions)."""
    draw, mean, gp = fitted
    scene = task.new_situation_scene()
    via = task.via_point_rule(mean, draw.start, scene, jitter=draw.via_jitter, timing="teacher").without("above-hole")
    post = gp.condition(*via)
    tm = task.TEACHER_TIMING
    hole = via.is_hole() & (via.times <= tm.plan_duration)
    miss = np.abs(post.predict(via.times[hole, None])[0] - via.positions[hole])
    assert miss.max() < 5e-5
    t = np.arange(tm.insertion_start, tm.plan_duration, 0.005)
    deviation = np.abs(post.predict(t[:, None])[0] - _demonstrated_insertion(scene, t))
    assert deviation.max() < 5e-4
    coarse = via.subset(~hole | np.isclose((via.times - tm.approach) / 0.25, np.round((via.times - tm.approach) / 0.25))
                        | (np.array(via.labels) != "axis"))
    loose = gp.condition(coarse.times[:, None], coarse.positions,
                         np.where(coarse.is_hole()[:, None, None], task.VIA_VARIANCE * np.eye(3),
                                  coarse.via_variance))
    assert np.abs(loose.predict(t[:, None])[0] - _demonstrated_insertion(scene, t)).max() > 2e-3


# ------------------------------------------------------------------ perception's covariance in the posterior
def test_perception_reports_its_covariance():
    stub = PerceptionStub(lambda t: {"cylinder": np.zeros(3)}, noise_std=0.002, latency=0.0)
    report = stub.poll(0.0)
    np.testing.assert_array_equal(report.covariance["cylinder"], 4e-6 * np.eye(3))


def test_hole_via_variance_is_lateral_perception_and_a_firm_axis():
    c = np.array([[4e-6, 1e-6, 2e-6], [1e-6, 9e-6, -1e-6], [2e-6, -1e-6, 1e-5]])
    v = task.hole_via_variance(c, axial_variance=1e-10)
    np.testing.assert_array_equal(v[:2, :2], c[:2, :2])
    np.testing.assert_array_equal(v[2], [0.0, 0.0, 1e-10])
    with pytest.raises(ValueError, match="symmetric"):
        task.hole_via_variance(-np.eye(3))


def test_perception_covariance_conditions_the_posterior_exactly_as_that_via_variance(fitted):
    draw, mean, gp = fitted
    stub = PerceptionStub(lambda t: {"cylinder": np.zeros(3)}, noise_std=0.003, latency=0.0)
    cov = stub.poll(0.0).covariance["cylinder"]
    scene = task.new_situation_scene()
    via = task.via_point_rule(mean, draw.start, scene, jitter=draw.via_jitter, timing="teacher",
                              hole_variance=task.hole_via_variance(cov)).without("above-hole")
    firm = task.via_point_rule(mean, draw.start, scene, jitter=draw.via_jitter, timing="teacher").without("above-hole")
    hole = np.isin(firm.labels, task.HOLE_LABELS)
    variance = np.where(hole[:, None, None], np.diag([9e-6, 9e-6, task.AXIAL_VIA_VARIANCE]),
                        task.VIA_VARIANCE * np.eye(3))  # built here, independently
    t = np.linspace(0.0, task.TEACHER_TIMING.duration, 951)[:, None]
    m1, c1 = gp.condition(*via).predict(t)
    m2, c2 = gp.condition(firm.times[:, None], firm.positions, variance).predict(t)
    np.testing.assert_allclose(m1, m2, rtol=0, atol=1e-12)
    np.testing.assert_allclose(c1, c2, rtol=0, atol=1e-15)
    assert np.abs(c1 - gp.condition(*firm).predict(t)[1]).max() > 1e-9  # and it is a different posterior


def test_hole_uncertainty_is_the_posterior_over_the_hole_position(fitted):
    """Σ + W C Wᵀ: W is exactly how the mean moves with the hole (linear), checked at random shifts."""
    draw, mean, gp = fitted
    via = task.via_point_rule(mean, draw.start, task.new_situation_scene(), jitter=draw.via_jitter, timing="teacher")
    via = via.without("above-hole")
    cov = 9e-6 * np.eye(3)
    post = task.HoleUncertainPosterior(gp, via, cov)
    t = np.linspace(0.0, 9.5, 300)[:, None]
    m0, c0 = gp.condition(*via).predict(t)
    m, c = post.predict(t)
    np.testing.assert_allclose(m, m0, rtol=0, atol=1e-12)
    w = post.sensitivity(t)
    np.testing.assert_allclose(c, c0 + 9e-6 * np.einsum("nij,nkj->nik", w, w), atol=1e-18)
    hole = np.isin(via.labels, task.HOLE_LABELS)
    for eps in np.random.default_rng(0).normal(0.0, 0.003, (3, 2)):
        y = via.positions.copy()
        y[hole, :2] += eps
        np.testing.assert_allclose(gp.condition(via.times[:, None], y, via.via_variance).predict(t)[0] - m0,
                                   w @ eps, atol=1e-9)
    k = np.argmin(np.abs(t[:, 0] - task.TEACHER_TIMING.rim_time))
    assert w[k, 0, 0] == pytest.approx(1.0, abs=0.02) and abs(w[0, 0, 0]) < 1e-4  # moves with the hole, not at start


@pytest.mark.slow
def test_lateral_stiffness_at_the_rim_falls_with_the_perception_variance(fitted):
    draw, mean, gp = fitted
    scene = task.new_situation_scene()
    times = task.plan_times("teacher")
    k = int(np.argmin(np.abs(times - task.TEACHER_TIMING.rim_time)))
    firm = task.via_point_rule(mean, draw.start, scene, jitter=draw.via_jitter, timing="teacher").without("above-hole")
    x0 = np.r_[draw.start, 0.0, 0.0, 0.0]
    uncertain, loose = [], []
    for std in (0.0, 0.001, 0.002, 0.003, 0.005):
        cov = std**2 * np.eye(3)
        plan = control.plan_from_posterior(task.HoleUncertainPosterior(gp, firm, cov), times, x0, settings=SETTINGS)
        uncertain.append(robots.CartesianPlan.from_lqr(plan).stiffness[k, 0, 0])
        via = task.via_point_rule(mean, draw.start, scene, jitter=draw.via_jitter, timing="teacher",
                                  hole_variance=task.hole_via_variance(cov)).without("above-hole")
        plan = control.plan_from_posterior(gp.condition(*via), times, x0,
                                           settings=control.PlanSettings(R=0.1, min_variance=1e-12,
                                                                         max_precision=1e12, terminal_weight="hold"))
        loose.append(robots.CartesianPlan.from_lqr(plan).stiffness[k, 0, 0])
    assert np.all(np.diff(uncertain[1:]) < 0) and uncertain[-1] < 0.5 * uncertain[0]
    # conditioning with the perception variance: softer as it grows, but never softer than the prior
    assert np.all(np.diff(loose) < 0)
    prior = control.plan_from_posterior(gp, times, x0, settings=control.PlanSettings(
        R=0.1, min_variance=1e-12, max_precision=1e12, terminal_weight="hold"))
    assert loose[-1] > 0.95 * robots.CartesianPlan.from_lqr(prior).stiffness[k, 0, 0]


# ------------------------------------------------------------------ the force limit
def _press(panda, limit):
    """The peg tip held 5 cm into the table for 1 s; the logged contact force at the end (N)."""
    q = panda.inverse_kinematics(np.array([0.45, 0.0, 0.002]), panda.vertical_rotation, q0=panda.q_home)
    tip = panda.tool_positions(q[None])[0]
    plan = robots.CartesianPlan.hold(tip - [0, 0, 0.05], 1.0, 400.0)
    plant = robots.physics.MujocoPlant(panda, robots.PegInHoleScene())
    controller = robots.physics.plant_controller(panda, plant, force_limit=limit)
    log = robots.simulate(panda, plan, controller, q0=q, plant=plant, warn=False)
    return np.linalg.norm(log.contacts.force("peg")[-100:].mean(axis=0)), controller


def test_the_controller_bounds_its_press_along_the_axis():
    panda = robots.Panda()
    free, _ = _press(panda, None)
    limited, controller = _press(panda, 5.0)
    assert free > 40.0  # the stiffness times 5 cm
    assert limited == pytest.approx(5.0, rel=0.1) and controller.n_lead_limited > 500


@pytest.mark.slow
def test_force_limit_holds_at_1mm_and_a_crossing_run_is_flagged(fitted):
    draw, mean, gp = fitted
    panda = robots.Panda()
    scene = task.new_situation_scene()
    plant = robots.physics.MujocoPlant(panda, scene, robots.physics.Bore(clearance=0.0005))
    direction = compliance.error_direction(3)
    for error, options, over in ((0.001, robots.peg.runs.physical_controller("teacher"), False), (0.004, {}, True)):
        perceived = compliance.perceived_scene(scene, error, direction)
        via = task.via_point_rule(mean, draw.start, perceived, jitter=draw.via_jitter,
                                  timing="teacher").without("above-hole")
        post = task.HoleUncertainPosterior(gp, via, compliance.PERCEPTION_STD**2 * np.eye(3))
        plan = robots.CartesianPlan.from_lqr(control.plan_from_posterior(
            post, task.plan_times("teacher"), np.r_[draw.start, 0.0, 0.0, 0.0], settings=SETTINGS))
        ev = judge.evaluate_physical(panda, scene, plan, plant=plant, keep_log=True, **options)
        sensed = np.linalg.norm(robots.contact.sensor_force(ev.log.t, ev.log.contacts.force("peg")), axis=1)
        assert ev.over_limit is over and ev.over_limit == bool(sensed.max() > judge.FORCE_THRESHOLD_N)
        if not over:
            assert ev.inserted and ev.rim_speed <= 0.05 and ev.peak_force_N <= judge.FORCE_THRESHOLD_N


# ------------------------------------------------------------------ the search
def test_search_pattern_and_retimed_via_points(fitted):
    draw, mean, gp = fitted
    pattern = search.SearchPattern()
    offsets = pattern.offsets()
    assert len(offsets) == sum(pattern.points)
    np.testing.assert_allclose(np.sort(np.unique(np.round(np.linalg.norm(offsets, axis=1), 12))), pattern.radii)
    via = task.via_point_rule(mean, draw.start, task.new_situation_scene(), jitter=draw.via_jitter, timing="teacher")
    moved = search.search_via_points(via, np.array([0.003, 0.0]), 3.6, task.TEACHER_TIMING, 9.5, pattern)
    assert moved.times[0] == pytest.approx(3.6 + pattern.move_time) and np.all(np.diff(moved.times) > 0)
    end = via.positions[via.labels.index("end")]
    np.testing.assert_allclose(moved.positions[:, :2] - end[:2], np.tile([0.003, 0.0], (len(moved.times), 1)),
                               atol=1e-15)
    assert moved.positions[0, 2] == pytest.approx(end[2] + task.INSERT_DEPTH + pattern.lift)
    assert moved.positions[-1, 2] == pytest.approx(end[2]) and 9.5 - task.AXIS_SPACING / 2 <= moved.times[-1] <= 9.5
    assert search.search_via_points(via, np.zeros(2), 8.0, task.TEACHER_TIMING, 9.5, pattern) is None  # too late


def test_search_pattern_from_the_chamfer_covers_its_reach_within_the_capture_range():
    """Every hole between the capture range ρ = chamfer + clearance and the reach (plus ρ / 5) is closer than ρ to a
    search point, checked on a dense polar grid; the default pattern is the nominal bore's."""
    bore = robots.physics.Bore()
    assert search.SearchPattern() == search.SearchPattern.for_chamfer(bore.chamfer, bore.clearance)
    for clearance in (0.0002, 0.0005, 0.001):
        pattern = search.SearchPattern.for_chamfer(bore.chamfer, clearance, reach=0.006)
        rho = bore.chamfer + clearance
        r, a = np.meshgrid(np.linspace(rho, pattern.reach + 0.2 * rho, 60), np.linspace(0, 2 * np.pi, 721))
        holes = np.c_[(r * np.cos(a)).ravel(), (r * np.sin(a)).ravel()]
        nearest = np.linalg.norm(holes[:, None] - pattern.offsets()[None], axis=2).min(axis=1)
        assert nearest.max() < 0.8 * rho
        assert len(pattern.offsets()) == sum(pattern.points) and np.diff(pattern.radii).min() == pytest.approx(rho)


@pytest.mark.slow
def test_search_finds_a_hole_4mm_off_and_fails_clearly_without_one(fitted):
    draw, mean, gp = fitted
    panda = robots.Panda()
    scene = task.new_situation_scene()
    plant = robots.physics.MujocoPlant(panda, scene, robots.physics.Bore(clearance=0.0005))
    make = control.RecedingPlanner
    direction = np.array([-1.0, 0.0, 0.0])  # the true hole 4 mm along +x from the perceived one: near the first point
    outcomes = {}
    for error in (0.004, 0.012):
        perceived = compliance.perceived_scene(scene, error, direction)
        via = task.via_point_rule(mean, draw.start, perceived, jitter=draw.via_jitter,
                                  timing="teacher").without("above-hole")
        outcomes[error] = search.search_run(
            panda, plant, gp, via, draw.start, lambda m, t, **kw: make(m, t, settings=SETTINGS, **kw),
            compliance.PERCEPTION_STD**2 * np.eye(3))
    found, none = outcomes[0.004], outcomes[0.012]
    assert found.inserted and found.search["status"] == "found" and found.search["points_tried"] >= 1
    assert not found.over_limit
    assert not none.inserted and none.search["status"] in ("exhausted", "out of time")
    assert none.search["points_tried"] >= 3 and not none.over_limit
