"""The MuJoCo contact plant against Pinocchio and against physics: free-space agreement, resting contact, a bore
that admits a free peg and jams a misaligned one, energy, and the contact log's forces."""

import numpy as np
import pytest

pytest.importorskip("mujoco")
import mujoco  # noqa: E402

import robots  # noqa: E402
import robots.peg.task
from robots.contact import ContactRecorder, force_metrics, judge  # noqa: E402
from robots.peg import task  # noqa: E402
from robots.physics import Bore, ContactModel, FreePeg, MujocoPlant, PlantExtras  # noqa: E402

G = 9.81


@pytest.fixture(scope="module")
def panda():
    return robots.Panda()


def _free_space_plan():
    return robots.CartesianPlan.minimum_jerk(robots.peg.task.START_POSITION, [0.55, 0.25, 0.33], 1.5, stiffness=400.0)


def test_plant_is_the_controllers_robot(panda):
    """Joint-space inertia, gravity torque and the peg tip of MuJoCo's model equal Pinocchio's (extras off)."""
    import pinocchio as pin

    plant = MujocoPlant(panda, None, extras=PlantExtras.off())
    m, d = plant.model, plant.new_data()
    pd = panda.model.createData()
    rng = np.random.default_rng(0)
    for _ in range(5):
        q = rng.uniform(panda.lower_limits, panda.upper_limits)
        d.qpos[:7] = q
        mujoco.mj_forward(m, d)
        M = np.zeros((7, 7))
        mujoco.mj_fullM(m, d, M)
        np.testing.assert_allclose(M, panda.mass_matrix(q), atol=1e-10)
        np.testing.assert_allclose(d.qfrc_bias, pin.computeGeneralizedGravity(panda.model, pd, q), atol=1e-9)
        pose = panda.forward_kinematics(q)
        np.testing.assert_allclose(d.site("peg_tip").xpos, pose.translation, atol=1e-12)
        np.testing.assert_allclose(d.site("peg_tip").xmat.reshape(3, 3), pose.rotation, atol=1e-12)


def test_same_torques_same_tip_motion_without_extras(panda):
    """Extras off: the torques of a Pinocchio (ABA) run replayed open loop in MuJoCo move the tip within 1 mm over
    0.5 s."""
    ref = robots.simulate(panda, _free_space_plan(), duration=0.5)
    plant = MujocoPlant(panda, None, contact=ContactModel(timestep=1e-3), extras=PlantExtras.off())  # ABA's 1 ms
    m, d = plant.model, plant.new_data()
    d.qpos[:7], d.qvel[:7] = ref.q[0], ref.dq[0]
    tips = []
    for tau in ref.tau[:-1]:
        d.qfrc_applied[:7] = tau
        mujoco.mj_step(m, d)
        mujoco.mj_kinematics(m, d)  # mj_step leaves the kinematics of the state before the step
        tips.append(d.site("peg_tip").xpos.copy())
    assert np.abs(np.array(tips) - ref.tool_position[1:]).max() <= 1e-3
    assert np.abs(np.array(tips) - ref.tool_position[1:]).max() <= 1e-9  # in fact the same integrator
    assert ref.t[-1] == pytest.approx(0.5)


@pytest.mark.slow
def test_closed_loop_with_extras_agrees_over_the_whole_task(panda):
    """Extras on (damping, armature, dry friction), the same controller law and the task's plan (the GMR of the
    peg demonstrations, in the default timing): the MuJoCo and Pinocchio tip paths agree within 1 mm."""
    gmrgp = pytest.importorskip("gmrgp")
    control = pytest.importorskip("control")
    demos = task.make_demos(3, 0)
    x, y = gmrgp.stack_demos(demos, dt=task.DEMO_DT)
    gmr = gmrgp.GMR(gmrgp.GaussianMixture(4, reg=1e-8).fit(np.hstack([x, y]), n_demos=3), 1)
    lqr = control.plan_from_posterior(gmr, task.plan_times(), np.r_[demos[0][0], 0, 0, 0], R=0.1,
                                      min_variance=1e-6, max_precision=1e6, terminal_weight="hold")
    plan = robots.CartesianPlan.from_lqr(lqr)
    ref = robots.simulate(panda, plan)
    physical = robots.simulate(panda, plan, plant=MujocoPlant(panda, None, extras=PlantExtras()))
    assert physical.t[-1] == pytest.approx(task.plan_times()[-1])  # the default timing's plan duration
    assert np.abs(physical.tool_position - ref.tool_position).max() <= 1e-3
    assert physical.contacts.n_contacts.max() == 0  # free space


def test_resting_peg_weight_and_penetration():
    """A 0.19 kg peg standing on the table: normal force = weight within 2 %, penetration <= 0.1 mm."""
    peg = FreePeg([0.5, 0.0, 0.002])
    plant = MujocoPlant(None, None, free_peg=peg)
    m, d = plant.model, plant.new_data()
    n = 1000
    rec = ContactRecorder(plant, n)
    for k in range(n):
        mujoco.mj_step(m, d)
        rec.record(k, d)
    log = rec.log(np.arange(1, n + 1) * m.opt.timestep)
    force = log.force("peg", "table")[-100:]
    assert np.abs(force[:, 2] / (peg.mass * G) - 1.0).max() <= 0.02
    assert np.abs(force[:, :2]).max() <= 0.02 * peg.mass * G
    assert log.penetration[-100:].max() <= 1e-4
    assert d.site("peg_tip").xpos[2] >= -1e-4


def _drop(scene, bore, peg, friction, seconds=1.5):
    plant = MujocoPlant(None, scene, bore, ContactModel(friction=friction), free_peg=peg)
    m, d = plant.model, plant.new_data()
    n = int(round(seconds / m.opt.timestep))
    rec, tips = ContactRecorder(plant, n), np.empty((n, 3))
    for k in range(n):
        mujoco.mj_step(m, d)
        mujoco.mj_kinematics(m, d)
        rec.record(k, d)
        tips[k] = d.site("peg_tip").xpos
    t = np.arange(1, n + 1) * m.opt.timestep
    c = scene.cylinder
    return plant, t, tips, rec.log(t), judge(t, tips, rec.log(t), c.base_center[:2], c.rim_height,
                                              plant.bore_radius, c.height)


def test_frictionless_peg_released_above_an_aligned_bore_reaches_the_bottom():
    scene = task.new_situation_scene(obstacle_xy=None)
    c = scene.cylinder
    peg = FreePeg(np.r_[c.base_center[:2] + [3e-4, 0.0], c.rim_height + 0.01])  # within the clearance
    plant, t, tips, log, verdict = _drop(scene, Bore(clearance=5e-4), peg, friction=0.0)
    assert verdict.inserted and not verdict.jammed
    assert tips[-1, 2] == pytest.approx(c.base_center[2], abs=1e-4)  # on the floor
    support = log.force("peg", ("bore floor", "table"))[-1]  # the floor box lies flush with the table top
    assert support[2] == pytest.approx(peg.mass * G, rel=0.02)


@pytest.mark.slow  # 2-3 s: kept out of the fast loop (under a minute)
def test_zero_clearance_misaligned_peg_jams_and_the_judge_says_so():
    """1 mm off the axis, zero clearance: the peg lands in the chamfer, slides down it and stalls at the bore's
    edge, supported by the chamfer; the judge reports a jam. The same peg with 0.5 mm clearance goes in."""
    scene = task.new_situation_scene(obstacle_xy=None)
    c = scene.cylinder
    peg = FreePeg(np.r_[c.base_center[:2] + [1e-3, 0.0], c.rim_height + 0.01])
    _, _, tips, log, verdict = _drop(scene, Bore(clearance=0.0), peg, friction=0.3)
    assert verdict.jammed and not verdict.inserted
    assert 0.0 < verdict.depth < Bore().chamfer_height + 5e-4  # stopped at the entry, at the foot of the chamfer
    assert np.linalg.norm(log.force("peg", ("bore chamfer", "bore wall"))[-1]) == pytest.approx(peg.mass * G,
                                                                                                rel=0.05)
    *_, verdict_clear = _drop(scene, Bore(clearance=5e-4), peg, friction=0.3)
    assert verdict_clear.inserted and not verdict_clear.jammed


def test_mechanical_energy_never_rises_without_control(panda):
    """No torque, joint damping + armature + dry friction: the robot falls from its home posture (reaching the
    table) and its energy never rises above its earlier minimum by more than 0.1 J (of about 50 J dissipated)."""
    plant = MujocoPlant(panda, None, extras=PlantExtras())
    m, d = plant.model, plant.new_data()
    d.qpos[:7], d.qvel[:7] = panda.q_home, 0.3
    mujoco.mj_forward(m, d)
    energy = np.empty(3000)
    for k in range(len(energy)):
        mujoco.mj_step(m, d)
        mujoco.mj_energyPos(m, d)
        mujoco.mj_energyVel(m, d)
        energy[k] = d.energy.sum()
    assert np.max(energy - np.minimum.accumulate(energy)) <= 0.1
    assert energy[0] - energy[-1] > 10.0  # it did dissipate


def test_pressing_on_the_table_logs_the_force_the_torques_balance(panda):
    """The robot's peg held 5 mm below the table top by the impedance, at rest: the contact force in the log equals
    the tip force that balances the applied torques, g(q) - τ = Jᵀ [F; M] (least squares on the 7 joints, within
    5 %), and it is the impedance's Λ K_p Δz to 15 % (the orientation task couples in)."""
    import pinocchio as pin

    target = np.array([0.45, 0.0, -0.005])
    plan = robots.CartesianPlan.hold(target, 1.0, stiffness=200.0)
    scene = task.new_situation_scene(obstacle_xy=None, hole_offset=[0.0, 0.4, -0.2])  # bore out of the way
    q0 = panda.inverse_kinematics([0.45, 0.0, 0.002], panda.vertical_rotation, panda.q_home)
    log = robots.simulate(panda, plan, q0=q0, dq0=np.zeros(7), plant=MujocoPlant(panda, scene))
    assert np.abs(log.dq[-50:]).max() < 1e-3  # at rest
    f_log = log.contacts.force("peg", "table")[-50:].mean(axis=0)
    q = log.q[-1]
    g = pin.computeGeneralizedGravity(panda.model, panda.model.createData(), q)
    wrench = np.linalg.lstsq(panda.tool_jacobian(q).T, g - log.tau[-50:].mean(axis=0), rcond=None)[0]
    np.testing.assert_allclose(f_log, wrench[:3], atol=0.05 * np.linalg.norm(f_log))
    assert f_log[2] > 1.0
    impedance = panda.translational_inertia(q) @ (200.0 * (log.tool_position[-1] - target))
    assert f_log[2] == pytest.approx(impedance[2], rel=0.15)
    m = force_metrics(log.t, log.tool_position, log.contacts, scene.cylinder.rim_height, 0.05)
    assert m.max_wall_force_N == 0.0 and m.box_force_N == 0.0


def test_simulate_rejects_an_unknown_plant(panda):
    with pytest.raises(ValueError, match="plant must be"):
        robots.simulate(panda, _free_space_plan(), plant="bullet")
    with pytest.raises(TypeError, match="plant must be"):
        robots.simulate(panda, _free_space_plan(), plant=3)


def test_bore_geometry_leaves_the_bore_free():
    """No bore box reaches inside the bore's radius below the chamfer, and the chamfer opens by its width."""
    from robots.physics import bore_boxes

    bore = Bore(clearance=5e-4)
    r_in = 0.008 + bore.clearance
    boxes = bore_boxes(np.zeros(2), 0.0, 0.08, r_in, bore)
    rng = np.random.default_rng(1)
    pts = np.c_[rng.uniform(-0.03, 0.03, (20000, 2)), rng.uniform(0.0, 0.08, 20000)]
    inside_any = np.zeros(len(pts), bool)
    for b in boxes:
        w, x, y, z = b["quat"]
        R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                      [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                      [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
        local = (pts - b["pos"]) @ R
        inside_any |= np.all(np.abs(local) <= b["half"], axis=1)
    rho, z = np.hypot(pts[:, 0], pts[:, 1]), pts[:, 2]
    rim = 0.08
    free_radius = r_in + np.clip(z - (rim - bore.chamfer_height), 0.0, None)  # the chamfer's cone at 45°
    assert not np.any(inside_any & (rho < free_radius - 1e-6))
    solid = (rho > free_radius + 5e-4) & (rho < r_in + bore.wall_thickness - 1e-3) & (z > 1e-3) & (z < rim - 1e-4)
    assert np.all(inside_any[solid])


def _strike_the_table(panda, contact=ContactModel(), extras=PlantExtras(frictionloss=0.0)):
    """The impedance drives the peg tip down into the table top (z = 0) at about 0.7 m/s."""
    scene = task.new_situation_scene(obstacle_xy=None, hole_offset=[0.0, 0.4, -0.2])  # bore out of the way
    q0 = panda.inverse_kinematics([0.45, 0.0, 0.08], panda.vertical_rotation, panda.q_home)
    plan = robots.CartesianPlan.minimum_jerk([0.45, 0.0, 0.08], [0.45, 0.0, -0.03], 0.25, stiffness=400.0)
    log = robots.simulate(panda, plan, q0=q0, dq0=np.zeros(7), duration=0.4,
                          plant=MujocoPlant(panda, scene, contact=contact, extras=extras))
    force = log.contacts.force("peg", "table")
    return log, force, int(np.flatnonzero(np.linalg.norm(force, axis=1) > 0)[0])


def test_impact_impulse_is_the_momentum_the_contact_removes(panda):
    """The peg strikes the table at 0.7 m/s: the logged contact impulse over the first 1, 3 and 10 ms equals the
    generalized momentum the arm loses beyond what the torques, gravity, Coriolis and damping account for,
    Σ_k [M(q_k)(q̇_{k+1} − q̇_k) − h (τ_k − n(q_k, q̇_k) − b q̇_{k+1})] = Jᵀ [F; M] h (Pinocchio, to 0.1 %), and the
    operational-space inertia Λ = (J M⁻¹ Jᵀ)⁻¹ times the tip's velocity change predicts it (to 10 %: the torques act
    too). The first millisecond carries most of it: the raw peak is that step's impulse over 1 ms."""
    import pinocchio as pin

    from robots.physics import identified_panda

    extras = PlantExtras(frictionloss=0.0)  # no dry friction: every other generalized force is known
    log, force, i = _strike_the_table(panda, ContactModel(timestep=1e-3), extras)  # one MuJoCo step per row
    model = identified_panda(panda, extras).model
    data, tip, h = model.createData(), panda.tool_frame_id, log.t[1] - log.t[0]

    def inertia(q):
        M = pin.crba(model, data, q)
        return np.triu(M) + np.triu(M, 1).T

    J = pin.computeFrameJacobian(model, data, log.q[i - 1], tip, pin.LOCAL_WORLD_ALIGNED)
    v_before = J @ log.dq[i - 1]
    assert v_before[2] < -0.5  # a fast approach
    for n in (1, 3, 10):
        p = np.zeros(7)
        for k in range(i - 1, i - 1 + n):
            p += inertia(log.q[k]) @ (log.dq[k + 1] - log.dq[k]) - h * (
                log.tau[k] - pin.nonLinearEffects(model, data, log.q[k], log.dq[k]) - extras.joint_damping
                * log.dq[k + 1])
        wrench = np.linalg.lstsq(J.T, p, rcond=None)[0]
        impulse = force[i:i + n].sum(axis=0) * h
        np.testing.assert_allclose(wrench[:3], impulse, atol=1e-3 * np.linalg.norm(impulse))
    lam = np.linalg.inv(J @ np.linalg.solve(inertia(log.q[i - 1]), J.T))  # the face constrains the whole tip
    v_after = pin.computeFrameJacobian(model, data, log.q[i + 2], tip, pin.LOCAL_WORLD_ALIGNED) @ log.dq[i + 2]
    impulse = force[i:i + 3].sum(axis=0) * h
    np.testing.assert_allclose((lam @ (v_after - v_before))[:3], impulse, atol=0.1 * np.linalg.norm(impulse))
    assert np.linalg.norm(force[i]) * h > 0.9 * np.linalg.norm(impulse)


def test_rigid_impact_peak_follows_the_contact_time_constant_the_sensor_peak_much_less(panda):
    """The same strike with solref's time constant 2 ms and 8 ms: the raw peak falls about as 1 / time constant (more
    than 3.5 times) while the impulse of the first 20 ms stays within 15 %; through the 30 Hz sensor filter the peak
    changes by less than half as much as the raw one. With a 0.25 ms time step (4 per control period, each logged:
    the row is the period's mean) and a 0.5 ms time constant the impulse is again the same."""
    from robots.contact import SENSOR_CUTOFF_HZ, sensor_force

    raw, sensed, impulse = [], [], []
    for contact in (ContactModel(), ContactModel(solref=(0.008, 1.0)), ContactModel(timestep=2.5e-4,
                                                                                   solref=(0.0005, 1.0))):
        log, force, i = _strike_the_table(panda, contact)
        raw.append(np.linalg.norm(force, axis=1).max())
        sensed.append(np.linalg.norm(sensor_force(log.t, force, SENSOR_CUTOFF_HZ), axis=1).max())
        impulse.append(np.linalg.norm(force[i:i + 20].sum(axis=0)) * (log.t[1] - log.t[0]))
    assert raw[0] / raw[1] > 3.5
    assert impulse[1:] == pytest.approx([impulse[0]] * 2, rel=0.15)
    assert np.log(sensed[0] / sensed[1]) < 0.5 * np.log(raw[0] / raw[1])


def test_sensor_filter_passes_a_steady_force_and_reads_an_impulse_over_its_time_constant():
    """First-order low-pass, exact for a force held over each period: a constant force settles to itself; an
    impulse J in one 1 ms period reads J (1 − exp(−h/τ)) / h and then decays as exp(−t/τ), τ = 1 / (2π f_c)."""
    from robots.contact import sensor_force

    t = np.arange(0.0, 0.5, 1e-3)
    steady = sensor_force(t, np.tile([3.0, -1.0, 2.0], (len(t), 1)), 30.0)
    np.testing.assert_allclose(steady[-1], [3.0, -1.0, 2.0], rtol=1e-12)
    pulse = np.zeros(len(t))
    pulse[100] = 10.0 / 1e-3  # 10 N s in one period
    y = sensor_force(t, pulse, 30.0)
    tau = 1.0 / (2 * np.pi * 30.0)
    assert y[100] == pytest.approx(10.0 * -np.expm1(-1e-3 / tau) / 1e-3, rel=1e-12)
    np.testing.assert_allclose(y[101:150], y[100] * np.exp(-(t[101:150] - t[100]) / tau), rtol=1e-9)
    with pytest.raises(ValueError, match="cutoff_hz"):
        sensor_force(t, pulse, 0.0)
    with pytest.raises(ValueError, match="increasing"):
        sensor_force(t[::-1], pulse)


@pytest.mark.parametrize("offset, height, velocity", [((-0.0021, -0.0075), 2e-4, (0.09, 0.36, -2.23)),
                                                      ((0.0, -0.0078), 1e-4, (0.0, 0.0, -2.0))])
def test_a_fast_strike_on_the_rim_gives_back_no_speed(panda, offset, height, velocity):
    """The peg arrives at the rim at 2 to 2.3 m/s (MOGP's plans do), about 8 mm off the axis of a 1 mm clearance
    bore: at the plant's 0.5 ms step the tip is never faster than it arrived, in either clearance. At a 1 ms step
    it travels 2 mm into the rim's boxes before its first contact step and the solver launches it (the cause of the
    grid's 0.1 MN peaks at 1 ms)."""
    import pinocchio as pin

    from robots.physics import identified_panda

    scene = task.new_situation_scene(obstacle_xy=None)
    start = np.r_[scene.cylinder.base_center[:2] + offset, scene.cylinder.rim_height + height]
    q0 = panda.inverse_kinematics(start, panda.vertical_rotation, panda.q_home)
    model = identified_panda(panda, PlantExtras()).model
    data = model.createData()

    def jacobian(q):
        return pin.computeFrameJacobian(model, data, q, panda.tool_frame_id, pin.LOCAL_WORLD_ALIGNED)

    dq0 = np.linalg.pinv(jacobian(q0)) @ np.r_[velocity, 0.0, 0.0, 0.0]
    plan = robots.CartesianPlan.hold(start - [0.0, 0.0, 0.01], 0.05, stiffness=100.0)
    fastest = {}
    for label, contact, clearance in (("0.5 ms", ContactModel(), 1e-3), ("0.5 ms", ContactModel(), 5e-4),
                                      ("1 ms", ContactModel(timestep=1e-3), 1e-3)):
        log = robots.simulate(panda, plan, q0=q0, dq0=dq0, duration=0.03,
                              plant=MujocoPlant(panda, scene, Bore(clearance=clearance), contact=contact))
        assert log.contacts.n_contacts.any()
        speed = [np.linalg.norm(jacobian(q)[:3] @ dq) for q, dq in zip(log.q, log.dq)]
        fastest[label] = max(fastest.get(label, 0.0), max(speed) / speed[0])
    assert fastest["0.5 ms"] <= 1.01
    assert fastest["1 ms"] > 2.0
