"""The renamed names of robots and control (one vocabulary): the old names still work, with a DeprecationWarning,
and give exactly what the new ones give; giving both is a TypeError. And robots' type policy."""

import numpy as np
import pytest

import control
import robots
import robots.peg.task
from robots.peg import task
from robots.perception import PerceptionStub


def test_make_demos_rng_is_random_state():
    with pytest.warns(DeprecationWarning, match="'rng' is deprecated, use 'random_state'"):
        old = task.make_demos(2, rng=5)
    np.testing.assert_array_equal(np.stack(old), np.stack(task.make_demos(2, random_state=5)))
    with pytest.raises(TypeError, match="give only 'random_state'"):
        task.make_demos(2, random_state=1, rng=5)


def test_via_point_rule_noise_is_via_variance_and_via_points_noise_too():
    prior = lambda x: np.tile(robots.peg.task.START_POSITION, (x.shape[0], 1))  # noqa: E731
    scene = task.new_situation_scene()
    with pytest.warns(DeprecationWarning, match="'noise' is deprecated, use 'via_variance'"):
        old = task.via_point_rule(prior, robots.peg.task.START_POSITION, scene, noise=1e-6)
    new = task.via_point_rule(prior, robots.peg.task.START_POSITION, scene, via_variance=1e-6)
    np.testing.assert_array_equal(old.via_variance, new.via_variance)
    with pytest.warns(DeprecationWarning, match="via_variance"):
        np.testing.assert_array_equal(new.noise, new.via_variance)
    with pytest.raises(TypeError, match="give only 'via_variance'"):
        task.via_point_rule(prior, robots.peg.task.START_POSITION, scene, via_variance=1e-6, noise=1e-4)


def test_via_noise_is_via_variance():
    with pytest.warns(DeprecationWarning, match="VIA_VARIANCE"):
        old = task.VIA_NOISE
    assert old == task.VIA_VARIANCE == 1e-8


def test_pose_via_points_noise_is_via_variance():
    from robots.peg import tilted

    via = tilted.pose_via_points(robots.peg.task.START_POSITION, tilted.tilted_bore())
    with pytest.warns(DeprecationWarning, match="via_variance"):
        np.testing.assert_array_equal(via.noise, via.via_variance)
    assert via.via_variance.shape == (4, 6, 6)


def test_perception_noise_and_seed_are_noise_std_and_random_state():
    truth = lambda t: {"box": np.array([t, 0.0, 0.0])}  # noqa: E731
    with pytest.warns(DeprecationWarning) as caught:
        old = PerceptionStub(truth, noise=0.01, seed=3)
    assert {str(w.message).split("'")[1] for w in caught} == {"noise", "seed"}
    new = PerceptionStub(truth, noise_std=0.01, random_state=3)
    assert old.noise_std == 0.01 and old.random_state == 3
    np.testing.assert_array_equal(old.report(4).positions["box"], new.report(4).positions["box"])


def test_inverse_kinematics_seed_is_random_state():
    panda = robots.Panda()
    target = np.array([0.45, 0.1, 0.3])
    with pytest.warns(DeprecationWarning, match="'seed' is deprecated"):
        old = panda.inverse_kinematics(target, panda.vertical_rotation, seed=2)
    np.testing.assert_array_equal(old, panda.inverse_kinematics(target, panda.vertical_rotation, random_state=2))


def test_simulation_diverged_is_simulation_diverged_error():
    with pytest.warns(DeprecationWarning, match="SimulationDivergedError"):
        old = robots.SimulationDiverged
    assert old is robots.SimulationDivergedError and issubclass(old, RuntimeError)
    from robots import simulation

    with pytest.warns(DeprecationWarning):
        assert simulation.SimulationDiverged is robots.SimulationDivergedError
    with pytest.raises(AttributeError):
        robots.NoSuchName  # noqa: B018


def test_receding_planner_noise_variance_is_via_variance():
    class Model:
        def condition(self, x_via, y_via, via_variance=None):
            return self

        def predict(self, x):
            return np.zeros((len(x), 1)), np.tile(np.eye(1), (len(x), 1, 1))

    times = np.linspace(0, 1, 11)
    with pytest.warns(DeprecationWarning, match="'noise_variance' is deprecated, use 'via_variance'"):
        p = control.RecedingPlanner(Model(), times, noise_variance=1e-6)
    assert p.via_variance == 1e-6
    with pytest.warns(DeprecationWarning, match="via_variance"):
        assert p.noise_variance == 1e-6
    with pytest.raises(TypeError, match="give only 'via_variance'"):
        control.RecedingPlanner(Model(), times, noise_variance=1e-6, via_variance=1e-6)


@pytest.mark.parametrize("value, error", [("abc", TypeError), (["a", 1.0, 2.0], TypeError), (object(), TypeError),
                                          ([[1.0, 2.0], [3.0]], ValueError), ([1.0, np.nan, 0.0], ValueError),
                                          ([1.0, 2.0], ValueError)])
def test_robots_raise_type_error_for_a_wrong_type_and_value_error_for_a_wrong_value(value, error):
    with pytest.raises(error, match="^start"):
        task.via_point_rule(lambda x: np.zeros((len(x), 3)), value, task.new_situation_scene())
