"""robots.workspace: where the Panda reaches with the tool vertical, reach checks, rigid moves of a plan."""

import numpy as np
from conftest import pose_plan


def test_the_stated_vertical_box_is_reached_with_margin_and_beyond_it_is_not():
    import robots
    from robots.workspace import VERTICAL_BOX, vertical_workspace

    panda = robots.Panda()
    (x0, x1), (y0, y1), (z0, z1) = VERTICAL_BOX
    ok = vertical_workspace(panda, [x0, 0.5 * (x0 + x1), x1], [y0, 0.0, y1], [z0, 0.5 * (z0 + z1), z1])
    assert ok.all()  # the corners, edges' middles and centre of the box (the map behind it used a 5 cm grid)
    beyond = robots.check_reach(panda, [[0.80, 0.0, 0.30], [x1 + 0.15, y1, z1]])
    assert not beyond.ok.any()



def test_a_pose_plan_is_moved_rigidly_and_back():
    import robots

    plan = pose_plan()
    rot = plan.rotation
    R, p = robots.rotation_about_z(0.4), np.array([0.1, -0.2, 0.0])
    moved = robots.transform_plan(plan, R, p)
    np.testing.assert_allclose(moved.rotation, R @ rot, atol=1e-12)
    np.testing.assert_allclose(moved.angular_velocity, plan.angular_velocity @ R.T, atol=1e-12)
    G = np.kron(np.eye(2), R)
    np.testing.assert_allclose(moved.stiffness, G @ plan.stiffness @ G.T, atol=1e-9)
    # moving back restores the plan
    back = robots.transform_plan(moved, R.T, -R.T @ p)
    np.testing.assert_allclose(back.position, plan.position, atol=1e-12)
    np.testing.assert_allclose(back.rotation, plan.rotation, atol=1e-12)
