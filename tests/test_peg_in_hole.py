"""The peg-in-hole task (robots.peg_in_hole): demonstrations, situations, the via-point rule, the evaluation of a
plan, and the experiment's command line end to end (one seed)."""

import json
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

import gmrgp
import robots
import robots.peg.task
from gmrgp import pipeline
from robots.peg import task

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


@pytest.fixture(scope="module")
def panda():
    return robots.Panda()


def _demo_mean(demos):
    """An independent prior mean: the demonstrations' average, linearly interpolated in time (x (n, 1) -> (n, 3))."""
    t, mean = task.demo_times("legacy"), np.mean(demos, axis=0)
    return lambda x: np.stack([np.interp(np.ravel(x), t, mean[:, i]) for i in range(3)], axis=1)


def _two_segment_plan(start, scene, stiffness=900.0):
    """Minimum-jerk to PRE_INSERT above the rim in 2 s, then straight down to INSERT_DEPTH below it in 1 s."""
    above = task.rim(scene) + [0.0, 0.0, task.PRE_INSERT]
    end = task.rim(scene) - [0.0, 0.0, task.INSERT_DEPTH]
    u = np.vstack([robots.CartesianPlan.minimum_jerk(start, above, 2.0, stiffness).acceleration,
                   robots.CartesianPlan.minimum_jerk(above, end, 1.0, stiffness).acceleration])
    return robots.CartesianPlan.from_accelerations(start, np.zeros(3), u, task.PLAN_DT, stiffness)


def test_demonstrations_are_feasible_and_vary_where_the_task_is_free(panda):
    demos = task.make_demos(3, random_state=4, timing="legacy")
    t = task.demo_times("legacy")
    spread = np.linalg.norm(np.std(np.stack(demos), axis=0), axis=1)
    free, insertion = (t > 0.5) & (t < 1.5), t >= task.ALIGN_TIME
    assert spread[free].max() > 5 * spread[insertion].max()
    scene = task.demonstration_scene()
    for d in demos:
        q = task.check_feasible(panda, d)  # raises robots.IKError if the Panda cannot follow
        assert all(panda.within_limits(qi) for qi in q)
        tips = panda.tool_positions(q)
        np.testing.assert_allclose(tips, d[::5], atol=1e-4)
        result = scene.insertion_success(d)
        assert result.success, result.reasons
        assert scene.min_clearance(d) > 0
        speed = np.linalg.norm(np.diff(d, axis=0), axis=1) / task.DEMO_DT
        assert speed.max() < 1.0  # m/s, a calm human demonstration


def test_variability_scales_the_spread_of_the_demonstrations():
    base = task.DemoVariability()
    spreads = [np.std(np.stack(task.make_demos(20, random_state=0, variability=base.scaled(f))), axis=0).max()
               for f in (0.5, 1.0, 2.0)]
    np.testing.assert_allclose(np.array(spreads[1:]) / spreads[:-1], 2.0, rtol=0.05)  # the same draws, scaled
    assert base.scaled(0.0).lateral == 0.0
    with pytest.raises(ValueError, match="factor"):
        base.scaled(-1.0)


def test_the_default_situation_is_the_papers():
    scene = task.new_situation_scene()
    assert robots.peg.task.new_situation_scene is task.new_situation_scene  # one obstacle definition
    # 20 cm down, on the table
    np.testing.assert_allclose(scene.cylinder.base_center, [*robots.peg.task.CYLINDER_XY, 0.0])
    np.testing.assert_allclose(scene.obstacle.center, [*task.OBSTACLE_XY, 0.21])
    np.testing.assert_allclose(scene.obstacle.size, task.OBSTACLE_SIZE)
    assert scene.obstacle.lower[2] == pytest.approx(0.0) and scene.pedestal is None  # the box stands on the table
    # tall enough to block the demonstrated route: every demonstration runs into it
    assert all(scene.collides_with_obstacle(d) for d in task.make_demos(3, random_state=0, timing="legacy"))


def test_situations_are_built_from_their_parameters():
    on_route = task.route_point(0.5)
    np.testing.assert_allclose(on_route, (robots.peg.task.START_POSITION[:2] + robots.peg.task.CYLINDER_XY) / 2)
    side = task.route_point(0.5, lateral=0.1)
    assert np.linalg.norm(side - on_route) == pytest.approx(0.1)
    route = robots.peg.task.CYLINDER_XY - robots.peg.task.START_POSITION[:2]
    assert np.dot(side - on_route, route) == pytest.approx(0.0, abs=1e-12)
    lateral = task.new_situation_scene(obstacle_xy=on_route, hole_offset=[0.0, 0.1, 0.0])
    np.testing.assert_allclose(lateral.cylinder.base_center,
                               [task.CYLINDER_XY[0], task.CYLINDER_XY[1] + 0.1, task.PEDESTAL_HEIGHT])
    assert lateral.pedestal is not None and lateral.pedestal.upper[2] == pytest.approx(task.PEDESTAL_HEIGHT)
    np.testing.assert_allclose(lateral.obstacle.center[:2], on_route)
    assert task.new_situation_scene(obstacle_xy=None).obstacle is None
    with pytest.raises(ValueError, match="hole_offset"):
        task.new_situation_scene(hole_offset=[0.0, 0.0, -0.3])


def test_via_point_rule_follows_the_scene():
    scene = task.new_situation_scene()
    prior = _demo_mean(task.make_demos(3, random_state=1, timing="legacy"))
    start = np.array([0.36, -0.34, 0.39])
    via = task.via_point_rule(prior, start, scene, timing="legacy")
    assert via.labels == ["start", "obstacle-in", "obstacle-out", "above-hole", "end"]
    np.testing.assert_array_equal(via.positions[0], start)
    assert np.all(np.diff(via.times) > 0) and via.times[-1] == task.DURATION
    over = via.positions[1:3]
    np.testing.assert_allclose(over[:, 2], scene.obstacle.upper[2] + task.CLEARANCE)
    # the prior (the demonstrations' route) runs into the obstacle there: that is why the points are needed
    between = np.linspace(via.times[1], via.times[2], 50)[:, None]
    assert scene.obstacle_clearance(prior(between)).min() < 0
    end = via.positions[-1]
    cyl = scene.cylinder
    assert np.linalg.norm(end[:2] - cyl.base_center[:2]) < 1e-12
    assert cyl.base_center[2] < end[2] < cyl.rim_height
    assert via.without("above-hole").labels == ["start", "obstacle-in", "obstacle-out", "end"]
    phases = task.phases(via)
    assert list(phases) == ["free", "obstacle", "approach", "insertion"]
    assert all(a < b for a, b in phases.values())


def test_via_point_rule_mid_motion_and_retimed():
    scene = task.new_situation_scene()
    prior = _demo_mean(task.make_demos(3, random_state=1, timing="legacy"))
    full = task.via_point_rule(prior, robots.peg.task.START_POSITION, scene, timing="legacy")
    t_in, t_out = full.time_of("obstacle-in"), full.time_of("obstacle-out")
    here = prior(np.array([[0.5 * (t_in + t_out)]]))[0]
    later = task.via_point_rule(prior, here, scene, start_time=0.5 * (t_in + t_out), timing="legacy")
    assert later.labels == ["start", "obstacle-out", "above-hole", "end"]  # the passed point is dropped
    assert later.times[0] == pytest.approx(0.5 * (t_in + t_out)) and later.time_of("obstacle-out") == t_out
    retimed = task.via_point_rule(prior, robots.peg.task.START_POSITION, scene, obstacle_out_time=t_out + 0.2,
        timing="legacy")
    assert retimed.time_of("obstacle-out") == pytest.approx(t_out + 0.2)
    np.testing.assert_allclose(retimed.positions[2, :2], prior(np.array([[t_out + 0.2]]))[0, :2])
    with pytest.raises(ValueError, match="start_time"):
        task.via_point_rule(prior, robots.peg.task.START_POSITION, scene, start_time=task.ALIGN_TIME, timing="legacy")
    with pytest.raises(ValueError, match="no via-point labelled"):
        task.via_point_rule(prior, robots.peg.task.START_POSITION, task.new_situation_scene(obstacle_xy=None),
            timing="legacy").time_of(
            "obstacle-in")


def test_draw_seed_is_reproducible_and_within_its_ranges():
    spec = task.SeedSpec(seed=3)
    a, b = task.draw_seed(spec), task.draw_seed(spec)
    np.testing.assert_array_equal(a.start, b.start)
    np.testing.assert_array_equal(np.stack(a.demos), np.stack(b.demos))
    assert np.all(np.abs(a.start - robots.peg.task.START_POSITION) <= spec.start_jitter)
    assert a.via_jitter.shape == (2, 3) and np.all(np.abs(a.via_jitter) <= spec.via_jitter)


def test_evaluate_measures_a_plan_with_the_scenes_checks(panda):
    """A straight plan inserts (no obstacle); with the box in the way it still inserts but the task fails."""
    free = task.new_situation_scene(obstacle_xy=None)
    plan = _two_segment_plan(robots.peg.task.START_POSITION, free)
    via = task.via_point_rule(_demo_mean(task.make_demos(3, random_state=0,
        timing="legacy")), robots.peg.task.START_POSITION,
                              task.new_situation_scene(), timing="legacy")
    clear = task.evaluate(panda, free, plan, via, push=None)
    assert clear.success and clear.task_success and clear.entered_from_top and not clear.wall_contact
    assert clear.via_point_error["end"] < 1e-3 and clear.push_displacement is None
    assert clear.log is not None and clear.plan is plan
    blocked = task.evaluate(panda, task.new_situation_scene(), plan, via, push=None)
    assert blocked.success and blocked.obstacle_collision and not blocked.task_success
    assert blocked.obstacle_clearance < 0
    metrics = blocked.to_dict()
    assert "log" not in metrics and json.loads(json.dumps(metrics)) == metrics
    summary = task.summarise([clear, blocked])
    assert summary["success_rate"] == 1.0 and summary["task_success_rate"] == 0.5
    assert summary["obstacle_collision_rate"] == 0.5


def test_stiffer_plans_are_pushed_less(panda):
    scene = task.new_situation_scene(obstacle_xy=None)
    via = task.via_point_rule(_demo_mean(task.make_demos(3, random_state=0,
        timing="legacy")), robots.peg.task.START_POSITION,
                              task.new_situation_scene(), timing="legacy")
    at = {"free": 0.8}
    soft, stiff = (task.evaluate(panda, scene, _two_segment_plan(robots.peg.task.START_POSITION, scene, k), via,
                                 task.PushSpec(), at) for k in (400.0, 1600.0))
    assert soft.push_saturation == stiff.push_saturation == {"free": 0}  # linear regime
    # a spring-like response: four times the stiffness, between a half and a sixth of the displacement
    assert 1 / 6 < stiff.push_displacement["free"] / soft.push_displacement["free"] < 1 / 2
    assert stiff.stiffness["free"]["N_per_m"] == pytest.approx(4 * soft.stiffness["free"]["N_per_m"], rel=0.05)


@pytest.mark.slow  # runs examples/peg_in_hole.py as a subprocess
def test_end_to_end_one_seed(tmp_path):
    out = subprocess.run([sys.executable, str(EXAMPLES / "peg_in_hole.py"), "--out", str(tmp_path), "--seeds", "1",
                          "--workers", "1"], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "GMR-based GP" in out.stdout
    for name in ("metrics.json", "trajectories_3d.png", "outputs_vs_time.png", "stiffness.png", "peg_in_hole.html"):
        assert (tmp_path / name).stat().st_size > 10_000, name
    saved = json.loads((tmp_path / "metrics.json").read_text())
    assert set(saved["summary"]) == {"GMR-based GP", "MOGP", "MOGP + above-hole", "GMR"}
    run = saved["runs"][0]["methods"]
    gp, gmr, mogp = run["GMR-based GP"], run["GMR"], run["MOGP"]
    # the scene's own checks on the simulated tip path
    assert gp["success"] and gp["task_success"] and gp["entered_from_top"] and not gp["wall_contact"]
    assert not gp["obstacle_collision"] and gp["obstacle_clearance"] > 0
    assert not gmr["success"]  # GMR alone goes back to the demonstrated (now empty) place of the hole
    # precise at the end: inside the hole's radial tolerance with margin
    scene = task.new_situation_scene()
    assert gp["via_point_error"]["end"] < 0.5 * (scene.cylinder.inner_radius - scene.peg_radius)
    # compliant where the demonstrations varied, stiff near a via-point; MOGP has no such variation
    assert gp["push_displacement"]["free"] > 1.5 * gp["push_displacement"]["via-point"]
    assert gp["stiffness"]["free"]["N_per_m"] < 0.7 * mogp["stiffness"]["free"]["N_per_m"]
    assert saved["summary"]["GMR-based GP"]["success_rate"] == 1.0


def test_measure_of_a_log_agrees_with_evaluate(panda):
    """``measure`` on the log alone (the gains it applied) gives evaluate's numbers; the gain from either source."""
    scene = task.new_situation_scene(obstacle_xy=None)
    via = task.via_point_rule(_demo_mean(task.make_demos(3, random_state=0,
        timing="legacy")), robots.peg.task.START_POSITION,
                              task.new_situation_scene(), timing="legacy")
    full = task.evaluate(panda, scene, _two_segment_plan(robots.peg.task.START_POSITION, scene), via, push=None)
    alone = task.measure(scene, full.log, via)
    a, b = full.to_dict(), alone.to_dict()
    assert {k: v for k, v in a.items() if k != "stiffness"} == {k: v for k, v in b.items() if k != "stiffness"}
    for phase, values in a["stiffness"].items():
        assert b["stiffness"][phase]["N_per_m"] == values["N_per_m"]
        assert b["stiffness"][phase]["acceleration_gain"] == pytest.approx(values["acceleration_gain"], rel=1e-9)
    with pytest.raises(TypeError, match="SimulationLog"):
        task.measure(scene, full.log.tool_position, via)


def test_a_moved_scene_moves_only_what_was_asked():
    scene = task.new_situation_scene()
    moved = task.moved_scene(scene, obstacle_by=[0.0, 0.12, 0.0], hole_by=[0.03, 0.0, 0.0])
    np.testing.assert_allclose(moved.obstacle.center - scene.obstacle.center, [0.0, 0.12, 0.0])
    np.testing.assert_allclose(moved.cylinder.base_center - scene.cylinder.base_center, [0.03, 0.0, 0.0])
    np.testing.assert_allclose(moved.obstacle.size, scene.obstacle.size)
    np.testing.assert_allclose(task.rim(moved) - task.rim(scene), [0.03, 0.0, 0.0])
    demo = task.demonstration_scene()
    lifted = task.moved_scene(demo, hole_by=[0.0, -0.05, 0.0])
    np.testing.assert_allclose(lifted.pedestal.center - demo.pedestal.center, [0.0, -0.05, 0.0])  # with its support
    with pytest.raises(ValueError, match="obstacle_by"):
        task.moved_scene(demo, obstacle_by=[0.1, 0.0, 0.0])


@pytest.fixture(scope="module")
def demos():
    return task.make_demos(3, random_state=2, timing="legacy")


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

