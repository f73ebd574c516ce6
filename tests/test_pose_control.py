"""Full pose through control and robots: 6-D plans, the 6 × 6 impedance, the tilted-hole judge."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

import control
import gmrgp
import robots
import robots.peg.task
from robots.peg import tilted as th

P0 = np.array([0.45, 0.0, 0.30])
EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


@pytest.fixture(scope="module")
def panda():
    return robots.Panda()


def _hold_pose_plan(rotation, kp6, kd6, n=50, dt=0.01):
    """A pose plan holding P0 and ``rotation`` at rest with constant 6 × 6 gains."""
    return robots.CartesianPlan(dt * np.arange(n + 1), np.tile(P0, (n + 1, 1)), np.zeros((n + 1, 3)),
                                np.zeros((n, 3)), kp6, kd6, rotation=np.tile(rotation, (n + 1, 1, 1)))


def test_pose_plan_with_block_gains_gives_todays_torque(panda):
    """A pose plan holding one rotation with gains diag(K_p, k_o I), diag(K_d, d_o I) commands exactly the torque of
    today's controller (position plan, constant orientation gains k_o, d_o about that rotation)."""
    rot = th.tilt_rotation(0.3) @ panda.vertical_rotation
    kp, kd, ko, do = np.diag([300.0, 500.0, 400.0]), np.diag([35.0, 45.0, 40.0]), 250.0, 30.0
    position_plan = robots.CartesianPlan(0.01 * np.arange(51), np.tile(P0, (51, 1)), np.zeros((51, 3)),
                                         np.zeros((50, 3)), kp, kd)
    k6, d6 = np.zeros((6, 6)), np.zeros((6, 6))
    k6[:3, :3], k6[3:, 3:], d6[:3, :3], d6[3:, 3:] = kp, ko * np.eye(3), kd, do * np.eye(3)
    pose_plan = _hold_pose_plan(rot, k6, d6)
    old = robots.OperationalSpaceController(panda, orientation_stiffness=ko, orientation_damping=do, rotation=rot)
    new = robots.OperationalSpaceController(panda)
    t = 0.01 * np.arange(5)
    step_old, step_new = old.start(position_plan.sample(t)), new.start(pose_plan.sample(t))
    rng = np.random.default_rng(0)
    q0 = panda.inverse_kinematics(P0 + [0.01, -0.01, 0.02], th.tilt_rotation(0.35) @ panda.vertical_rotation)
    for k in range(5):
        q, dq = q0 + 0.02 * rng.standard_normal(7), 0.1 * rng.standard_normal(7)
        np.testing.assert_allclose(step_new(k, q, dq)[0], step_old(k, q, dq)[0], rtol=1e-12, atol=1e-9)


def test_coupled_pose_stiffness_holds_a_tilted_orientation(panda):
    """Started 3 cm and 8° away, the peg converges to the plan's tilted pose under a full (coupled) 6 × 6 gain."""
    rot = th.tilt_rotation() @ panda.vertical_rotation
    rng = np.random.default_rng(1)
    m = rng.standard_normal((6, 6)) * 3.0
    kp6 = 400.0 * np.eye(6) + m @ m.T  # symmetric positive definite, with position-rotation coupling
    kd6 = 2.0 * np.real(np.linalg.eigh(kp6)[1] @ np.diag(np.sqrt(np.linalg.eigh(kp6)[0])) @ np.linalg.eigh(kp6)[1].T)
    plan = _hold_pose_plan(rot, kp6, kd6, n=150)
    q0 = panda.inverse_kinematics(P0 + [0.02, 0.02, -0.01], pin.exp3(np.array([0.0, 0.1, 0.08])) @ rot)
    log = robots.simulate(panda, plan, q0=q0, dq0=np.zeros(7))
    err = np.degrees(np.linalg.norm(pin.log3(log.tool_rotation[-1] @ rot.T)))
    assert np.linalg.norm(log.tool_position[-1] - P0) < 2e-4 and err < 0.05
    assert log.stiffness.shape == (len(log.t), 6, 6)


def test_lqr_on_the_tangent_error_uses_the_tangent_precision():
    """PoseChart → plan_from_posterior: Q_t is the clipped inverse of the 6 × 6 tangent covariance (transported to
    the chart's base), the stiffness is (T, 6, 6), and the plan's rotation at a via-pose is the via-pose's."""
    demos = th.make_pose_demos(5, 0)
    t = robots.peg.task.demo_times("legacy")[:, None]  # the tilted hole keeps the legacy timing
    x, y = np.tile(t, (5, 1)), np.vstack(demos)
    gmm = gmrgp.PoseGMM(4, reg=1e-5, max_iter=500).fit(np.hstack([x, y]), n_demos=5)
    model = gmrgp.PoseGMRGP(gmrgp.PoseGMR(gmm), lengthscales=0.5, noise_variance=[1e-6, 1e-6],
                                 isotropic_noise=True, block_diagonal=False)
    via = th.pose_via_points(demos[0][0, :3], th.tilted_bore())
    post = model.condition(via.times[:, None], via.poses, via.via_variance)
    times = robots.peg.task.plan_times("legacy")
    chart = gmrgp.PoseChart.around(post, times[:, None])
    mean, cov = chart.predict(times[:, None])
    plan = control.plan_from_posterior(chart, times, np.r_[mean[0], np.zeros(6)], R=0.1, min_variance=1e-6,
                                       max_precision=1e6, jit=False)
    assert plan.stiffness.shape == (300, 6, 6)
    np.testing.assert_allclose(plan.Q, control.precision_from_covariance(cov[1:], min_variance=1e-6,
                                                                         max_precision=1e6), rtol=1e-12)
    cplan = robots.CartesianPlan.from_lqr(plan, base_rotation=th.rotation_from_quaternion(chart.base))
    k = int(np.argmin(np.abs(times - via.times[-1])))
    target = th.rotation_from_quaternion(via.poses[-1, 3:])
    pose_mean = chart.to_pose(mean)
    assert gmrgp.manifolds.geodesic_angle(pose_mean[k, 3:], via.poses[-1, 3:]) < 1e-3
    assert np.degrees(np.linalg.norm(pin.log3(cplan.rotation[k] @ target.T))) < 0.5


def test_tilted_bore_judge_against_geometry():
    bore = th.tilted_bore()
    depth = np.linspace(-0.05, 0.05, 41)  # the tip from 5 cm above the rim to 5 cm inside, along the axis
    tip = bore.rim - depth[:, None] * bore.axis
    aligned = np.tile(bore.rotation, (41, 1, 1))
    ok = th.measure_pose(bore, tip, aligned)
    assert ok["inserted"] and ok["rim_angle_deg"] < 1e-6 and abs(ok["final_depth"] - 0.05) < 1e-12
    assert abs(ok["min_wall_clearance"] - (0.02 - 0.008)) < 1e-12
    vertical = np.tile(robots.VERTICAL_ROTATION, (41, 1, 1))
    bad = th.measure_pose(bore, tip, vertical)
    assert abs(bad["rim_angle_deg"] - 25.0) < 1e-9 and not bad["inserted"]
    # the vertical peg's axis leaves the bore's axis by s sin 25° at height s·cos 25° above the tip (inside)
    s_rim = 0.05 / np.cos(th.TILT)  # where the vertical peg through the final tip crosses the rim plane
    assert abs(bad["min_wall_clearance"] - (0.012 - s_rim * np.sin(th.TILT))) < 1e-3
    np.testing.assert_allclose(th.peg_axes(bore.rotation), bore.axis, atol=1e-12)
    q = th.quaternion_from_rotation(bore.rotation)
    np.testing.assert_allclose(th.rotation_from_quaternion(q), bore.rotation, atol=1e-12)
    np.testing.assert_allclose(gmrgp.manifolds.matrix_from_quaternion(q), bore.rotation, atol=1e-12)


def test_pose_plan_validation():
    with pytest.raises(ValueError, match="not a rotation"):
        _hold_pose_plan(2.0 * np.eye(3), 100.0, 20.0)
    with pytest.raises(ValueError, match=r"stiffness has shape \(3, 3\)"):
        _hold_pose_plan(np.eye(3), np.eye(3), 20.0)
    with pytest.raises(ValueError, match="need a rotation"):
        robots.CartesianPlan([0, 1], np.zeros((2, 3)), np.zeros((2, 3)), np.zeros((1, 3)), 1.0, 1.0,
                             angular_velocity=np.zeros((2, 3)))


@pytest.mark.slow
def test_tilted_hole_example_full_pose_inserts_position_only_cannot(tmp_path):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(EXAMPLES.parent), os.environ.get("PYTHONPATH", "")]))
    subprocess.run([sys.executable, str(EXAMPLES / "tilted_hole.py"), "--out", str(tmp_path), "--seeds", "1",
                    "--no-progress"], check=True, env=env, cwd=tmp_path, timeout=900, stdout=subprocess.DEVNULL)
    result = json.loads((tmp_path / "tilted_hole.json").read_text())
    run = result["runs"][0]["methods"]
    assert run["full pose"]["inserted"] and run["full pose"]["rim_angle_deg"] < 1.0
    assert run["full pose"]["stiffness_shape"] == [300, 6, 6]
    assert not run["position only"]["inserted"] and abs(run["position only"]["rim_angle_deg"] - 25.0) < 0.5
    assert run["position only"]["min_wall_clearance"] < 0
