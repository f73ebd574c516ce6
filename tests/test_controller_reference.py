"""The operational-space controller's optimised step against a plain numpy transcription of its law (the module
notes of robots.controller), on recorded states: the same torques and joint accelerations to ~1e-12."""

import numpy as np
import pinocchio as pin
import pytest

import robots
import robots.peg.task
from robots.physics import PlantExtras, identified_panda


@pytest.fixture(scope="module")
def panda():
    return robots.Panda()


def _vee_error(R, R_ref):
    """e_o = ½ vee(R R*ᵀ − R* Rᵀ)."""
    S = 0.5 * (R @ R_ref.T - R_ref @ R.T)
    return np.array([S[2, 1], S[0, 2], S[1, 0]])


def _reference_step(ctrl, samples, k, q, dq, mu):
    """τ = nle + τ_0 + b q̇ + Jᵀ λ, λ = (J M⁻¹ Jᵀ + μ I)⁻¹ (a − J̇q̇ − J M⁻¹ τ_0); q̈ = M⁻¹ (τ − b q̇ − nle)."""
    model = ctrl.model
    data = model.createData()
    pin.computeAllTerms(model, data, q, dq)
    M = np.triu(data.M) + np.triu(data.M, 1).T
    fid = ctrl.tool_frame_id
    oMf = pin.updateFramePlacement(model, data, fid)
    J = pin.getFrameJacobian(model, data, fid, pin.LOCAL_WORLD_ALIGNED)
    drift = pin.getFrameClassicalAcceleration(model, data, fid, pin.LOCAL_WORLD_ALIGNED).vector
    twist = J @ dq
    if samples.rotation is None:
        a = np.concatenate([
            samples.acceleration[k] + samples.stiffness[k] @ (samples.position[k] - oMf.translation)
            + samples.damping[k] @ (samples.velocity[k] - twist[:3]),
            -ctrl.orientation_stiffness * _vee_error(oMf.rotation, ctrl.rotation)
            - ctrl.orientation_damping * twist[3:]])
    else:
        error = np.concatenate([oMf.translation - samples.position[k], _vee_error(oMf.rotation, samples.rotation[k])])
        ref_twist = np.concatenate([samples.velocity[k], samples.angular_velocity[k]])
        a = (np.concatenate([samples.acceleration[k], samples.angular_acceleration[k]])
             - samples.stiffness[k] @ error - samples.damping[k] @ (twist - ref_twist))
    tau0 = ctrl.nullspace_stiffness * (ctrl.posture - q) - ctrl.nullspace_damping * dq
    Linv = J @ np.linalg.solve(M, J.T)
    if k % ctrl.singularity_check_every == 0 or mu[0]:
        sigma = np.linalg.eigvalsh(Linv)[0]
        mu[0] = max(ctrl.singularity_threshold - sigma, 0.0) if sigma < ctrl.singularity_threshold else 0.0
    lam = np.linalg.solve(Linv + mu[0] * np.eye(6), a - drift - J @ np.linalg.solve(M, tau0))
    tau = data.nle + tau0 + J.T @ lam + ctrl.joint_damping * dq
    ddq = np.linalg.solve(M, tau - ctrl.joint_damping * dq - data.nle)
    # the scale of the terms summed (gravity dominates): rounding is relative to it, not to the (small) result
    scale = (max(1.0, *(np.abs(v).max() for v in (data.nle, tau0, J.T @ lam))),
             max(1.0, np.abs(np.linalg.solve(M, data.nle)).max(), np.abs(np.linalg.solve(M, tau)).max()))
    return tau, ddq, oMf.translation.copy(), scale


def _pose_plan(panda, plan):
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(0)
    n = len(plan.times)
    R = Rotation.from_rotvec(np.linspace([0.0, 0.0, 0.0], [0.2, -0.1, 0.3], n)).as_matrix() @ panda.vertical_rotation
    K = np.diag([400.0, 300.0, 500.0, 100.0, 120.0, 90.0]) + 20.0 * rng.standard_normal((n - 1, 6, 6))
    return robots.CartesianPlan(plan.times, plan.position, plan.velocity, plan.acceleration, K, 40.0 * np.eye(6),
                                rotation=R, angular_velocity=0.1 * rng.standard_normal((n, 3)),
                                angular_acceleration=0.1 * rng.standard_normal((n - 1, 3)))


@pytest.mark.parametrize("case", ["position", "identified", "damped", "pose"])
def test_controller_step_equals_a_plain_transcription_of_the_law(panda, case):
    """On the states of a simulated 1.5 s motion (every 7th velocity scaled by 1.5, off the closed loop), the step's
    torque, joint acceleration and tool position equal the law written out with numpy solves, within 1e-12 of the
    scale of the terms they sum (gravity's): the position plan, an identified robot (armature, damping 0.5
    compensated), a singularity threshold that damps every step, and a pose plan with coupled 6 × 6 gains."""
    plan = robots.CartesianPlan.minimum_jerk(robots.peg.task.START_POSITION, [0.55, 0.25, 0.33], 1.5, stiffness=400.0)
    log = robots.simulate(panda, plan)
    options = {"identified": {"joint_damping": 0.5}, "damped": {"singularity_threshold": 0.5,
                                                                  "singularity_check_every": 3}}.get(case, {})
    model_panda = identified_panda(panda, PlantExtras()) if case == "identified" else panda
    ctrl = robots.OperationalSpaceController(model_panda, **options)
    samples = (_pose_plan(panda, plan) if case == "pose" else plan).sample(log.t)
    step = ctrl.start(samples)
    mu = [0.0]
    for k in range(0, len(log.t), 5):
        q, dq = log.q[k], log.dq[k] * (1.5 if k % 7 == 0 else 1.0)
        tau, ddq = step(k, q, dq)
        tau_ref, ddq_ref, p_ref, (tau_scale, ddq_scale) = _reference_step(ctrl, samples, k, q, dq, mu)
        np.testing.assert_allclose(tau, tau_ref, rtol=0, atol=1e-12 * tau_scale)
        np.testing.assert_allclose(ddq, ddq_ref, rtol=0, atol=1e-12 * ddq_scale)
        np.testing.assert_allclose(ctrl.tool_position, p_ref, rtol=0, atol=1e-15)
    assert (ctrl.n_damped > 0) == (case == "damped")
