"""Panda model, forward/inverse kinematics and the default workspace."""


import numpy as np
import pinocchio as pin
import pytest

import robots
import robots.peg.task


@pytest.fixture(scope="module")
def panda():
    return robots.Panda()


def test_reduced_model_and_tool_frame(panda):
    assert panda.model.nq == 7 and panda.model.nv == 7
    assert panda.lower_limits.shape == panda.upper_limits.shape == (7,)
    np.testing.assert_allclose(panda.torque_limits, [87, 87, 87, 87, 12, 12, 12])
    # the tool frame is peg_length beyond the fingertip centre point, along its z axis
    q = panda.q_home
    pin.framesForwardKinematics(panda.model, panda.data, q)
    tcp = panda.data.oMf[panda.model.getFrameId("panda_hand_tcp")]
    tool = panda.forward_kinematics(q)
    np.testing.assert_allclose(tcp.actInv(tool).translation, [0, 0, panda.peg_length], atol=1e-12)
    np.testing.assert_allclose(tcp.rotation, tool.rotation, atol=1e-12)


def test_home_posture_holds_peg_vertical_and_is_well_conditioned(panda):
    oMf = panda.forward_kinematics(panda.q_home)
    np.testing.assert_allclose(oMf.rotation @ [0, 0, 1], [0, 0, -1], atol=1e-3)  # tool z points down
    np.testing.assert_allclose(oMf.translation, [0.45, 0.0, 0.30], atol=1e-3)
    s = np.linalg.svd(panda.tool_jacobian(panda.q_home), compute_uv=False)
    assert s[0] / s[-1] < 15
    margin = np.minimum(panda.q_home - panda.lower_limits, panda.upper_limits - panda.q_home)
    assert margin.min() > 0.5


def test_jacobian_matches_finite_differences(panda):
    rng = np.random.default_rng(3)
    q = panda.q_home + 0.2 * rng.standard_normal(7)
    J = panda.tool_jacobian(q)
    eps = 1e-6
    for i in range(7):
        dq = np.zeros(7)
        dq[i] = eps
        Tp, Tm = panda.forward_kinematics(q + dq), panda.forward_kinematics(q - dq)
        np.testing.assert_allclose((Tp.translation - Tm.translation) / (2 * eps), J[:3, i], atol=1e-6)
        w = pin.log3(Tp.rotation @ Tm.rotation.T) / (2 * eps)  # world-frame angular velocity
        np.testing.assert_allclose(w, J[3:, i], atol=1e-6)


def _random_reachable(panda, rng, n):
    span = panda.upper_limits - panda.lower_limits
    return [panda.lower_limits + span * (0.15 + 0.7 * rng.random(7)) for _ in range(n)]


def test_ik_round_trip_pose(panda):
    rng = np.random.default_rng(0)
    for q_true in _random_reachable(panda, rng, 6):
        target = panda.forward_kinematics(q_true)
        q = panda.inverse_kinematics(target.translation, target.rotation)
        assert panda.within_limits(q)
        reached = panda.forward_kinematics(q)
        assert np.linalg.norm(reached.translation - target.translation) < 1e-4
        assert np.linalg.norm(pin.log3(reached.rotation @ target.rotation.T)) < 1e-4


def test_ik_round_trip_position_only(panda):
    rng = np.random.default_rng(1)
    for q_true in _random_reachable(panda, rng, 6):
        target = panda.forward_kinematics(q_true).translation
        q = panda.inverse_kinematics(target, q0=panda.q_home)
        assert panda.within_limits(q)
        assert np.linalg.norm(panda.forward_kinematics(q).translation - target) < 1e-4


def test_default_workspace_reachable_with_vertical_peg(panda):
    for situation in (robots.peg.task.demonstration_scene(), robots.peg.task.new_situation_scene()):
        targets = [robots.peg.task.START_POSITION, situation.approach_point(0.05), situation.insertion_target(0.04)]
        if situation.obstacle is not None:
            targets.append(situation.obstacle.center + [0, 0, 0.5 * situation.obstacle.size[2] + 0.05])
        for target in targets:
            q = panda.inverse_kinematics(target, panda.vertical_rotation)
            oMf = panda.forward_kinematics(q)
            assert np.linalg.norm(oMf.translation - target) < 1e-4
            np.testing.assert_allclose(oMf.rotation, panda.vertical_rotation, atol=1e-4)


def test_ik_unreachable_raises_with_residual(panda):
    with pytest.raises(robots.IKError) as info:
        panda.inverse_kinematics([2.0, 0.0, 0.5], restarts=2)
    err = info.value
    assert isinstance(err, ValueError)
    assert err.residual > 0.5  # the target is ~1.1 m beyond the reach
    assert "not reached" in str(err) and "residual" in str(err)
    assert err.q_best.shape == (7,) and panda.within_limits(err.q_best)


@pytest.mark.parametrize(
    "call, match",
    [
        (lambda p: p.forward_kinematics(np.zeros(6)), r"q has shape \(6,\), expected \(7,\)"),
        (lambda p: p.tool_jacobian(np.full(7, np.nan)), "q contains a non-finite value"),
        (lambda p: p.inverse_kinematics([0.4, 0.0]), r"position has shape \(2,\), expected \(3,\)"),
        (lambda p: p.inverse_kinematics([0.4, 0.0, 0.3], rotation=2 * np.eye(3)), "not a rotation matrix"),
        (lambda p: p.inverse_kinematics([0.4, 0.0, 0.3], q0=np.zeros(8)), r"q0 has shape \(8,\)"),
        (lambda p: p.tool_positions(np.zeros((4, 6))), r"q has shape \(4, 6\), expected \(N, 7\)"),
    ],
)
def test_bad_input_is_named(panda, call, match):
    with pytest.raises(ValueError, match=match):
        call(panda)


def test_bad_peg_radius():
    with pytest.raises(ValueError, match="finger opening"):
        robots.Panda(peg_radius=0.05)
    with pytest.raises(ValueError, match="peg_length"):
        robots.Panda(peg_length=-0.1)


def test_translational_inertia_batch_matches_single(panda):
    qs = np.array([panda.q_home, panda.q_home + 0.1])
    batch = panda.translational_inertias(qs)
    for q, lam in zip(qs, batch):
        np.testing.assert_allclose(lam, panda.translational_inertia(q), rtol=1e-10)
    assert np.all(np.linalg.eigvalsh(batch) > 0)


@pytest.mark.slow  # about 6 s for both radii (loading the visual and collision meshes)
@pytest.mark.parametrize("peg_radius", [0.008, 0.02])
def test_geometry_model_follows_the_reduced_model_with_the_fingers_on_the_peg(peg_radius):
    """The URDF's meshes on the 7-joint tree: the visual fingers sit at ±peg_radius around the tool axis."""
    p = robots.Panda(peg_radius=peg_radius)
    data = p.model.createData()
    pin.forwardKinematics(p.model, data, p.q_home)
    for kind in ("visual", "collision"):
        geom = p.geometry_model(kind)
        assert geom.ngeoms > 0 and all(o.parentJoint < p.model.njoints for o in geom.geometryObjects)
    geom = p.geometry_model("visual")
    geom_data = pin.GeometryData(geom)
    pin.updateGeometryPlacements(p.model, data, geom, geom_data)
    fingers = [geom_data.oMg[i].translation for i, o in enumerate(geom.geometryObjects) if "finger" in o.name]
    assert len(fingers) == 2
    assert np.linalg.norm(fingers[0] - fingers[1]) == pytest.approx(2 * peg_radius, abs=1e-9)
    tip = p.forward_kinematics(p.q_home).translation  # the peg hangs vertically from between the fingers
    np.testing.assert_allclose((fingers[0] + fingers[1])[:2] / 2, tip[:2], atol=1e-6)
    with pytest.raises(ValueError, match="kind"):
        p.geometry_model("mesh")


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

