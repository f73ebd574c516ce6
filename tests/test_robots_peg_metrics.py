"""How a reproduction approaches the hole (robots.peg.task.approach_metrics): the angle from vertical at the rim
and the distance from the hole's axis APPROACH_HEIGHT above it, against straight-line geometry; and in evaluate."""

import json

import numpy as np
import pytest

import robots
import robots.peg.task
from robots.peg import task

SCENE = task.new_situation_scene(obstacle_xy=None)
RIM = task.rim(SCENE)


def _line_through_rim(angle_deg: float, azimuth: float = 0.3, n: int = 301, duration: float = 1.0):
    """A straight descent at ``angle_deg`` from vertical through the rim's centre, 10 cm above to 5 cm below."""
    a = np.radians(angle_deg)
    direction = np.array([np.sin(a) * np.cos(azimuth), np.sin(a) * np.sin(azimuth), -np.cos(a)])
    s = np.linspace(-0.10, 0.05, n) / np.cos(a)  # signed length along the line; 0 at the rim
    return np.linspace(0.0, duration, n), RIM + s[:, None] * direction


@pytest.mark.parametrize("angle", [0.0, 10.0, 30.0, 60.0])
def test_a_straight_descent_has_its_angle_and_its_offset_above_the_rim(angle):
    t, tip = _line_through_rim(angle)
    got_angle, distance = task.approach_metrics(SCENE, t, tip)
    assert got_angle == pytest.approx(angle, abs=1e-6)
    # the line crosses the plane APPROACH_HEIGHT above the rim at APPROACH_HEIGHT tan(angle) from the axis
    assert distance == pytest.approx(task.APPROACH_HEIGHT * np.tan(np.radians(angle)), abs=1e-9)


def test_the_metrics_ignore_speed_and_where_the_scene_stands():
    """Slower along the same path: the same angle; the scene and the path moved together: the same numbers."""
    t, tip = _line_through_rim(25.0)
    base = task.approach_metrics(SCENE, t, tip)
    assert task.approach_metrics(SCENE, 3.0 * t, tip) == pytest.approx(base)
    shift = np.array([-0.07, 0.04, 0.02])
    moved = task.moved_scene(SCENE, hole_by=shift)
    assert task.approach_metrics(moved, t, tip + shift) == pytest.approx(base)


def test_the_last_descent_counts():
    """A dip below the rim beside the hole, back up, then straight down on the axis: the last descent is measured."""
    t1, side = _line_through_rim(45.0, azimuth=0.0)
    side = side + [0.08, 0.0, 0.0]  # crosses the rim's plane 8 cm beside the axis, at 45 degrees, moving away from it
    up = np.linspace(side[-1], RIM + [0.0, 0.0, 0.10], 50)[1:]
    t2, down = _line_through_rim(0.0)
    tip = np.vstack([side, up, down[1:]])
    t = np.linspace(0.0, 3.0, len(tip))
    angle, distance = task.approach_metrics(SCENE, t, tip)
    assert angle == pytest.approx(0.0, abs=1e-6) and distance == pytest.approx(0.0, abs=1e-9)
    first = task.approach_metrics(SCENE, t1, side)  # the side dip alone
    assert first[0] == pytest.approx(45.0) and first[1] == pytest.approx(0.08 - task.APPROACH_HEIGHT, abs=1e-9)


def test_a_tip_that_never_gets_down_has_no_approach():
    t = np.linspace(0.0, 1.0, 50)
    high = np.tile(RIM + [0.0, 0.0, 0.2], (50, 1))
    assert task.approach_metrics(SCENE, t, high) == (None, None)
    between = np.tile(RIM + [0.0, 0.0, 0.02], (50, 1))  # below the 5 cm plane from the start, never below the rim
    assert task.approach_metrics(SCENE, t, between) == (None, None)
    t, tip = _line_through_rim(20.0)
    stops = tip[tip[:, 2] > RIM[2] + 0.01]  # stops 1 cm above the rim: no angle, but an offset above it
    angle, distance = task.approach_metrics(SCENE, t[: len(stops)], stops)
    assert angle is None and distance == pytest.approx(task.APPROACH_HEIGHT * np.tan(np.radians(20.0)))


def test_bad_paths_are_named():
    t, tip = _line_through_rim(0.0)
    with pytest.raises(ValueError, match="tip_path"):
        task.approach_metrics(SCENE, t, tip[:, :2])
    with pytest.raises(ValueError, match="t"):
        task.approach_metrics(SCENE, t[:-1], tip)


def test_evaluate_reports_the_approach_of_a_vertical_insertion():
    """A plan that aligns above the hole and descends straight: ~0 degrees and ~0 mm, in to_dict and summarise."""
    panda = robots.Panda()
    above, end = RIM + [0.0, 0.0, task.PRE_INSERT], RIM - [0.0, 0.0, task.INSERT_DEPTH]
    u = np.vstack([robots.CartesianPlan.minimum_jerk(robots.peg.task.START_POSITION, above, 2.0, 900.0).acceleration,
                   robots.CartesianPlan.minimum_jerk(above, end, 1.0, 900.0).acceleration])
    plan = robots.CartesianPlan.from_accelerations(robots.peg.task.START_POSITION, np.zeros(3), u, task.PLAN_DT, 900.0)
    demos = task.make_demos(3, random_state=0)
    t, mean = task.demo_times(), np.mean(demos, axis=0)
    via = task.via_point_rule(lambda x: np.stack([np.interp(np.ravel(x), t, mean[:, i]) for i in range(3)], 1),
                              robots.peg.task.START_POSITION, task.new_situation_scene())
    e = task.evaluate(panda, SCENE, plan, via, push=None)
    assert e.success
    assert e.approach_angle_deg < 5.0 and e.axis_distance_above_rim < 2e-3
    assert (e.approach_angle_deg, e.axis_distance_above_rim) == task.approach_metrics(SCENE, e.log.t,
                                                                                       e.log.tool_position)
    d = e.to_dict()
    assert json.loads(json.dumps(d)) == d and d["approach_angle_deg"] == e.approach_angle_deg
    s = task.summarise([e, e])
    assert s["approach_angle_deg"]["median"] == pytest.approx(e.approach_angle_deg)
