"""Operational-space control and forward-dynamics simulation of the Panda: physical outcomes."""

import warnings

import numpy as np
import pytest

import robots
import robots.peg.task

P0 = np.array([0.45, 0.0, 0.30])


@pytest.fixture(scope="module")
def panda():
    return robots.Panda()


def test_tracks_smooth_reference_with_high_stiffness(panda):
    """Constant K_p = 400 1/s², no disturbance: the tip follows a 0.7 m minimum-jerk motion within 0.5 mm."""
    plan = robots.CartesianPlan.minimum_jerk(robots.peg.task.START_POSITION, [0.55, 0.25, 0.33], 1.5, stiffness=400.0)
    log = robots.simulate(panda, plan)
    assert log.n_saturated == 0
    assert log.tracking_error.max() < 5e-4
    np.testing.assert_allclose(log.tool_position[-1], plan.position[-1], atol=5e-4)
    # the orientation task keeps the peg vertical
    R = panda.forward_kinematics(log.q[-1]).rotation
    np.testing.assert_allclose(R @ [0, 0, 1], [0, 0, -1], atol=1e-3)
    # log layout: one row per control instant
    n = len(log.t)
    assert log.q.shape == log.dq.shape == log.tau.shape == (n, 7)
    assert log.tool_position.shape == log.reference.shape == (n, 3)
    assert log.stiffness.shape == log.stiffness_physical.shape == (n, 3, 3)
    assert np.all(np.abs(log.tau) <= panda.torque_limits + 1e-12)


def test_tracking_with_slower_controller(panda):
    """A 2 ms zero-order-hold controller still tracks within 1 mm."""
    plan = robots.CartesianPlan.minimum_jerk(robots.peg.task.START_POSITION, P0, 1.0, stiffness=400.0)
    log = robots.simulate(panda, plan, control_dt=2e-3)
    assert log.control_dt == 2e-3 and np.allclose(np.diff(log.t), 2e-3)
    assert log.tracking_error.max() < 1e-3


def test_closed_loop_obeys_the_lqr_double_integrator(panda):
    """Starting 1.4 cm off a held reference, the error follows ë = -K_p e - K_d ė (critically damped)."""
    k = 400.0
    w = np.sqrt(k)
    plan = robots.CartesianPlan.hold(P0, 0.5, stiffness=k)  # K_d = 2 sqrt(K_p)
    e0 = np.array([0.01, -0.005, 0.008])
    q0 = panda.inverse_kinematics(P0 + e0, panda.vertical_rotation)
    log = robots.simulate(panda, plan, q0=q0, dq0=np.zeros(7))
    predicted = e0 * ((1 + w * log.t) * np.exp(-w * log.t))[:, None]
    assert np.abs(log.tool_position - P0 - predicted).max() < 0.02 * np.linalg.norm(e0)


def test_push_displacement_scales_with_physical_stiffness(panda):
    """A 3 N push deflects the tip by ≈ (Λ_pos K_p)⁻¹ F; four times the stiffness, a quarter of the deflection."""
    force = np.array([3.0, 0.0, 0.0])
    displacement, predicted = {}, {}
    for k in (400.0, 1600.0):
        plan = robots.CartesianPlan.hold(P0, 1.0, stiffness=k)
        log = robots.simulate(panda, plan, push=robots.Push(force, start=0.2, duration=0.8))
        steady = (log.t > 0.75) & (log.t < 0.99)
        assert np.all(log.external_force[steady] == force)
        displacement[k] = (log.tool_position[steady] - P0).mean(axis=0)
        predicted[k] = np.linalg.solve(log.stiffness_physical[steady].mean(axis=0), force)
        np.testing.assert_allclose(displacement[k], predicted[k], rtol=0.02, atol=2e-5)
    ratio = np.linalg.norm(displacement[400.0]) / np.linalg.norm(displacement[1600.0])
    assert ratio == pytest.approx(4.0, rel=0.03)


def test_gravity_compensation_with_zero_stiffness_stays_put(panda):
    plan = robots.CartesianPlan.hold(P0, 0.5, stiffness=0.0, damping=0.0)
    zero_gains = robots.OperationalSpaceController(panda, orientation_stiffness=0.0, nullspace_stiffness=0.0)
    for controller in (zero_gains, robots.GravityCompensation(panda)):
        log = robots.simulate(panda, plan, controller=controller, q0=panda.q_home, dq0=np.zeros(7))
        assert np.abs(log.q - panda.q_home).max() < 1e-9
        assert np.abs(log.dq).max() < 1e-9


def test_kinetic_energy_conserved_under_gravity_compensation(panda):
    """With gravity compensated and no damping the Coriolis forces do no work: ½ q̇ᵀ M q̇ is constant;
    joint damping makes it decrease monotonically."""
    plan = robots.CartesianPlan.hold(P0, 0.4, stiffness=0.0, damping=0.0)
    dq0 = np.array([0.3, -0.2, 0.4, 0.3, -0.5, 0.4, 0.6])

    def kinetic(log):
        return np.array([0.5 * v @ panda.mass_matrix(q) @ v for q, v in zip(log.q, log.dq)])

    free = kinetic(robots.simulate(panda, plan, robots.GravityCompensation(panda), panda.q_home, dq0))
    assert np.ptp(free) < 2e-3 * free[0]
    damped = robots.simulate(panda, plan, robots.GravityCompensation(panda), panda.q_home, dq0, joint_damping=0.5)
    energy = kinetic(damped)
    assert np.all(np.diff(energy) < 1e-12) and energy[-1] < 0.9 * energy[0]


def test_torque_saturation_is_clipped_and_counted(panda):
    plan = robots.CartesianPlan.hold(P0, 0.1, stiffness=4e4)
    q0 = panda.inverse_kinematics(P0 + [0.05, 0.0, 0.0], panda.vertical_rotation)
    log = robots.simulate(panda, plan, q0=q0, dq0=np.zeros(7))
    assert log.n_saturated > 0 and log.saturated.sum() == log.n_saturated
    assert log.n_saturated_joint.sum() >= log.n_saturated
    assert np.all(np.abs(log.tau) <= panda.torque_limits + 1e-12)


def test_singularity_damping_bounds_the_task_inertia(panda):
    """With ε above σ_min(J M⁻¹ Jᵀ) the damped Λ is used: finite, smaller torques, steps counted."""
    sigma_min = np.linalg.eigvalsh(np.linalg.inv(panda.translational_inertia(panda.q_home))).min()
    exact = robots.OperationalSpaceController(panda)
    damped = robots.OperationalSpaceController(panda, singularity_threshold=5.0 * sigma_min)
    args = (panda.q_home, np.zeros(7), P0 + [0.02, 0.0, 0.0], np.zeros(3), np.zeros(3), 400.0, 40.0)
    tau_exact, tau_damped = exact.torque(*args), damped.torque(*args)
    assert exact.n_damped == 0 and damped.n_damped == 1
    assert np.all(np.isfinite(tau_damped))
    g, _ = robots.GravityCompensation(panda).start(None)(0, panda.q_home, np.zeros(7))
    assert np.linalg.norm(tau_damped - g) < np.linalg.norm(tau_exact - g)


def test_divergence_is_detected_with_the_step(panda):
    class Exploding(robots.TorqueController):
        def start(self, samples):
            def step(k, q, dq):
                return (np.full(7, np.nan) if k >= 3 else np.zeros(7)), None

            return step

    plan = robots.CartesianPlan.hold(P0, 0.05, stiffness=100.0)
    with pytest.raises(robots.SimulationDivergedError) as info:
        robots.simulate(panda, plan, controller=Exploding(panda), q0=panda.q_home)
    err = info.value
    assert err.step == 4 and err.time == pytest.approx(0.004)
    assert "non-finite" in str(err) and "t = 0.0040" in str(err)
    assert len(err.log.t) == 4


def test_default_initial_state_is_on_the_plan(panda):
    plan = robots.CartesianPlan.hold(P0, 0.01, stiffness=100.0)
    log = robots.simulate(panda, plan)
    np.testing.assert_allclose(log.tool_position[0], P0, atol=1e-6)


@pytest.mark.parametrize(
    "kwargs, error, match",
    [
        (dict(q0=np.zeros(6)), ValueError, r"q0 has shape \(6,\), expected \(7,\)"),
        (dict(q0=np.full(7, np.inf)), ValueError, "q0 contains a non-finite value"),
        (dict(dq0=np.zeros(3)), ValueError, r"dq0 has shape \(3,\)"),
        (dict(control_dt=1.5e-3), ValueError, "not an integer multiple of sim_dt"),
        (dict(sim_dt=0.0), ValueError, "sim_dt must be finite and > 0"),
        (dict(joint_damping=-1.0), ValueError, "joint_damping must be non-negative"),
        (dict(push=[robots.Push([1.0, 0.0, 0.0], 0.0, 0.01), "push"]), TypeError, "robots.Push"),
        (dict(controller="osc"), TypeError, "TorqueController"),
    ],
)
def test_simulate_rejects_bad_input(panda, kwargs, error, match):
    plan = robots.CartesianPlan.hold(P0, 0.01, stiffness=100.0)
    with pytest.raises(error, match=match):
        robots.simulate(panda, plan, **kwargs)


def test_simulate_rejects_non_plans(panda):
    with pytest.raises(TypeError, match="CartesianPlan.from_lqr"):
        robots.simulate(panda, {"times": [0, 1]})
    with pytest.raises(ValueError, match="push force has shape"):
        robots.Push([1.0, 0.0], 0.0, 1.0)


def test_moment_push_deflects_the_orientation_task(panda):
    """A moment M on the tool gives the static error K⁻¹ (J M⁻¹ Jᵀ) [0; M] of the 6-D task (rotation part)."""
    moment = np.array([0.0, 0.0, 0.3])
    controller = robots.OperationalSpaceController(panda, orientation_stiffness=400.0)
    plan = robots.CartesianPlan.hold(P0, 0.8, stiffness=400.0)
    log = robots.simulate(panda, plan, controller, push=robots.Push(np.zeros(3), 0.1, 0.7, moment=moment))
    k = np.argmin(np.abs(log.t - 0.75))
    assert np.all(log.external_moment[k] == moment)
    A = panda.forward_kinematics(log.q[k]).rotation @ panda.vertical_rotation.T
    e_o = 0.5 * np.array([A[2, 1] - A[1, 2], A[0, 2] - A[2, 0], A[1, 0] - A[0, 1]])
    J = panda.tool_jacobian(log.q[k])
    lam_inv = J @ np.linalg.solve(panda.mass_matrix(log.q[k]), J.T)
    predicted = (lam_inv @ np.concatenate([np.zeros(3), moment]))[3:] / 400.0
    np.testing.assert_allclose(e_o, predicted, rtol=0.05, atol=1e-4)
    assert abs(e_o[2]) > 0.01  # a visible twist about the vertical


@pytest.mark.parametrize("push", [None, robots.Push([8.0, -3.0, 2.0], 0.3, 0.2)])
def test_reused_controller_acceleration_equals_independent_aba(panda, push):
    """At 1 kHz the simulator reuses the acceleration of the controller's own dynamics solve; ABA agrees."""
    plan = robots.CartesianPlan.minimum_jerk(robots.peg.task.START_POSITION, [0.55, 0.25, 0.33], 1.0, stiffness=900.0)
    fast = robots.simulate(panda, plan, joint_damping=0.3, push=push)
    aba = robots.simulate(panda, plan, joint_damping=0.3, push=push, reuse_acceleration=False)
    np.testing.assert_allclose(fast.q, aba.q, rtol=0, atol=1e-10)
    np.testing.assert_allclose(fast.dq, aba.dq, rtol=0, atol=1e-9)
    np.testing.assert_allclose(fast.tau, aba.tau, rtol=0, atol=1e-8)


def _switching_run(panda, new_plan, k_switch, blend_steps):
    """Hold P0; at control step ``k_switch`` switch to ``new_plan`` through the simulator's callback."""
    plan = robots.CartesianPlan.hold(P0, 0.6, stiffness=400.0)
    controller = robots.OperationalSpaceController(panda)

    def callback(k, t, q, dq):
        if k == k_switch:
            controller.set_plan(new_plan, from_step=k, blend_steps=blend_steps)

    return robots.simulate(panda, plan, controller, q0=panda.inverse_kinematics(P0, panda.vertical_rotation),
                           callback=callback)


def test_switching_to_the_same_plan_changes_nothing(panda):
    same = robots.CartesianPlan.hold(P0, 0.6, stiffness=400.0)
    plain = robots.simulate(panda, same, q0=panda.inverse_kinematics(P0, panda.vertical_rotation))
    switched = _switching_run(panda, same, 300, 0)
    np.testing.assert_array_equal(switched.tau, plain.tau)
    np.testing.assert_array_equal(switched.q, plain.q)
    blended = _switching_run(panda, same, 300, 10)  # (1 - w) A + w A: equal up to rounding
    np.testing.assert_allclose(blended.tau, plain.tau, rtol=0, atol=1e-10)
    np.testing.assert_allclose(blended.q, plain.q, rtol=0, atol=1e-12)


def test_a_new_plan_mid_run_is_followed_and_blending_removes_the_torque_jump(panda):
    """A plan 3 cm away from t = 0.3 s: the tip goes there; blended over 50 ms the torque changes ~smoothly."""
    target = P0 + [0.03, 0.0, 0.0]
    new = robots.CartesianPlan.from_accelerations(target, np.zeros(3), np.zeros((30, 3)), 0.01, 400.0, t0=0.3)
    jumps = {}  # largest joint-torque change per control step around the switch, N m
    for blend in (0, 50):
        log = _switching_run(panda, new, 300, blend)
        assert log.n_saturated == 0
        np.testing.assert_allclose(log.tool_position[-1], target, atol=1e-3)  # the new plan is followed
        np.testing.assert_allclose(log.reference[300:], np.broadcast_to(target, (len(log.t) - 300, 3)), atol=1e-12)
        step = np.abs(np.diff(log.tau, axis=0)).max(axis=1)  # largest joint-torque change per control step
        jumps[blend] = step[295:360].max()
        assert step[100:290].max() < 1e-3 * jumps[blend]  # a steady hold before the switch
    # the immediate switch jumps; blended over 50 steps, no step carries more than 1.5x its even share
    assert jumps[50] < 1.5 * jumps[0] / 50


def _spliced_by_hand(samples, plan, k):
    """``samples`` up to step k, then ``plan`` at the remaining instants, its intervals numbered after the old ones."""
    new = plan.sample(samples.t[k:])
    offset = samples.segment[:k].max() + 1 if k else 0
    join = lambda a, b: np.concatenate([a[:k], b])  # noqa: E731
    return robots.PlanSamples(join(samples.t, new.t), join(samples.position, new.position),
                              join(samples.velocity, new.velocity), join(samples.acceleration, new.acceleration),
                              join(samples.segment, new.segment + offset), join(samples.stiffness, new.stiffness),
                              join(samples.damping, new.damping))


def _replans(n):
    """A hold of P0 sampled at n 1 ms instants and three plans that start later (each 1-2 cm away, other gains)."""
    t = 1e-3 * np.arange(n)
    hold = robots.CartesianPlan.hold(P0, t[-1], stiffness=400.0)
    plans = [robots.CartesianPlan.minimum_jerk(P0, P0 + d, 0.3, stiffness=kp) for d, kp in
             (([0.01, 0.0, 0.0], 300.0), ([0.0, 0.02, 0.0], 600.0), ([0.0, 0.0, -0.01], 900.0))]
    shifted = [robots.CartesianPlan(p.times + t0, p.position, p.velocity, p.acceleration, p.stiffness, p.damping)
               for p, t0 in zip(plans, (0.037, 0.1, 0.09))]
    return hold.sample(t), shifted


def test_switched_plans_equal_a_controller_started_on_the_spliced_samples(panda):
    """After several switches (one overriding a later one) every step, visited in any order, is the step of a
    controller started on the spliced samples, and ``samples`` is that splice."""
    samples, plans = _replans(601)
    switched = robots.OperationalSpaceController(panda)
    step = switched.start(samples)
    expected = samples
    for plan, k in zip(plans, (37, 100, 90)):  # the third switch (step 90) replaces the second (step 100) entirely
        step(k - 1, panda.q_home, np.zeros(7))
        switched.set_plan(plan, k)
        expected = _spliced_by_hand(expected, plan, k)
    for name in ("t", "position", "velocity", "acceleration", "segment", "stiffness", "damping"):
        np.testing.assert_array_equal(getattr(switched.samples, name), getattr(expected, name), err_msg=name)
    reference = robots.OperationalSpaceController(panda).start(expected)
    rng = np.random.default_rng(0)
    for k in (500, 200, 89, 90, 600, 0, 36, 37, 300):  # jumps ahead and back
        q, dq = panda.q_home + 0.05 * rng.standard_normal(7), 0.1 * rng.standard_normal(7)
        (tau, ddq), (tau_ref, ddq_ref) = step(k, q, dq), reference(k, q, dq)
        np.testing.assert_allclose(tau, tau_ref, rtol=0, atol=1e-10, err_msg=f"step {k}")
        np.testing.assert_allclose(ddq, ddq_ref, rtol=0, atol=1e-10, err_msg=f"step {k}")


class _CountingPlan(robots.CartesianPlan):
    """A plan that records how many instants each ``sample`` call evaluates."""

    def sample(self, t):
        self.__dict__.setdefault("sampled", []).append(np.size(t))
        return super().sample(t)


def test_a_switch_evaluates_the_new_plan_over_the_next_steps_only(panda):
    """set_plan's work does not grow with the remaining horizon: however long the run, a switch evaluates the new
    plan at a bounded number of instants (the blend and the steps about to run), the rest as the steps reach them."""
    hold = robots.CartesianPlan.hold(P0, 10.0, stiffness=400.0)
    evaluated = {}
    for n in (1_001, 10_001):
        controller = robots.OperationalSpaceController(panda)
        step = controller.start(hold.sample(1e-3 * np.arange(n)))
        plan = _CountingPlan(*(getattr(hold, f) for f in ("times", "position", "velocity", "acceleration",
                                                           "stiffness", "damping")))
        step(0, panda.q_home, np.zeros(7))
        controller.set_plan(plan, 1, blend_steps=5)
        evaluated[n] = sum(plan.sampled)
        for k in range(1, 200):  # the steps reach further: the plan is evaluated as they go, in growing chunks
            step(k, panda.q_home, np.zeros(7))
        assert sum(plan.sampled) >= 199
    assert evaluated[1_001] == evaluated[10_001] < 100


def test_a_blended_step_is_the_weighted_mean_of_the_old_and_new_laws(panda):
    """The torque is affine in (c_k, A_k), so a blended step's torque is (1 - w) τ_old + w τ_new, w = i / (b + 1)."""
    samples, plans = _replans(401)
    k0, blend = 120, 8
    blended = robots.OperationalSpaceController(panda)
    step = blended.start(samples)
    blended.set_plan(plans[0], 37)  # an earlier switch: the "old law" is already a switched one
    old_samples = _spliced_by_hand(samples, plans[0], 37)
    step(k0 + blend + 3, panda.q_home, np.zeros(7))  # built beyond the blend before the switch
    blended.set_plan(plans[2], k0, blend_steps=blend)
    old = robots.OperationalSpaceController(panda).start(old_samples)
    new = robots.OperationalSpaceController(panda).start(_spliced_by_hand(old_samples, plans[2], k0))
    rng = np.random.default_rng(1)
    for i in range(blend + 2):
        k = k0 + i
        q, dq = panda.q_home + 0.05 * rng.standard_normal(7), 0.1 * rng.standard_normal(7)
        w = min((i + 1) / (blend + 1), 1.0)
        expected = (1 - w) * old(k, q, dq)[0] + w * new(k, q, dq)[0]
        np.testing.assert_allclose(step(k, q, dq)[0], expected, rtol=0, atol=1e-9, err_msg=f"step {k}")
    assert not np.allclose(old(k0, q, dq)[0], new(k0, q, dq)[0], atol=1e-3)  # the two laws differ


@pytest.mark.parametrize(
    "kwargs, error, match",
    [
        (dict(from_step=np.nan), TypeError, "from_step must be an integer"),
        (dict(from_step=10_000), ValueError, "beyond the last control step"),
        (dict(from_step=1, blend_steps=-1), ValueError, "blend_steps must be an integer >= 0"),
        (dict(from_step="1"), TypeError, "from_step must be an integer"),
    ],
)
def test_set_plan_rejects_bad_input(panda, kwargs, error, match):
    plan = robots.CartesianPlan.hold(P0, 0.01, stiffness=100.0)
    controller = robots.OperationalSpaceController(panda)
    with pytest.raises(RuntimeError, match="before start"):
        controller.set_plan(plan, 0)
    controller.start(plan.sample(np.linspace(0, 0.01, 11)))
    with pytest.raises(error, match=match):
        controller.set_plan(plan, **kwargs)
    with pytest.raises(TypeError, match="CartesianPlan"):
        controller.set_plan({"times": [0, 1]}, 0)


@pytest.mark.parametrize("every, error", [(np.nan, TypeError), (2.5, TypeError), ("10", TypeError), (0, ValueError)])
def test_singularity_check_every_must_be_a_positive_integer(panda, every, error):
    with pytest.raises(error, match="singularity_check_every must be an integer"):
        robots.OperationalSpaceController(panda, singularity_check_every=every)


def test_a_step_that_returns_a_bare_torque_is_a_named_error(panda):
    class Bare(robots.TorqueController):
        def start(self, samples):
            return lambda k, q, dq: np.zeros(7)

    with pytest.raises(TypeError, match=r"must return the tuple \(tau, ddq or None\)"):
        robots.simulate(panda, robots.CartesianPlan.hold(P0, 0.01, stiffness=100.0), Bare(panda), q0=panda.q_home)


@pytest.mark.slow
def test_simulate_warns_when_damping_is_long_or_tracking_is_poor_and_says_true_things():
    import robots
    from robots.simulation import DAMPED_WARN_S, TRACKING_WARN_M, SimulationWarning

    panda = robots.Panda()
    # towards a stretched arm: 28 cm along x in 1 s, to x = 0.78 m with the tool vertical (out of the safe region)
    move = robots.CartesianPlan.minimum_jerk([0.5, 0.0, 0.35], [0.78, 0.0, 0.35], 1.0, 400.0)
    far = robots.CartesianPlan.from_accelerations(move.position[0], np.zeros(3), move.acceleration, 0.01, 400.0)
    check = robots.check_reach(panda, far.position[::10])
    with pytest.warns(SimulationWarning) as rec:
        log = robots.simulate(panda, far, duration=1.5)
    said = " ".join(str(w.message) for w in rec)
    summary = log.summary()
    assert summary["damped_s"] > DAMPED_WARN_S and not check.all_ok  # the check said so beforehand
    assert f"active for {log.n_damped} control steps" in said and "robots.check_reach" in said
    assert summary["max_tracking_error_m"] > TRACKING_WARN_M
    assert f"{1e3 * summary['max_tracking_error_m']:.1f} mm" in said
    # the same motion inside the region: reached with margin, no warning
    near = robots.transform_plan(far, translation=[-0.2, 0.0, 0.0])
    assert robots.check_reach(panda, near.position[::10]).all_ok
    with warnings.catch_warnings():
        warnings.simplefilter("error", SimulationWarning)
        assert robots.simulate(panda, near, duration=1.5).summary()["n_damped"] == 0
    # soft and fast: a 30 cm move in 0.4 s at a low stiffness lags by centimetres
    soft = robots.CartesianPlan.minimum_jerk([0.4, -0.15, 0.3], [0.4, 0.15, 0.3], 0.4, 2.0)
    soft = robots.CartesianPlan(soft.times, soft.position, soft.velocity, 0 * soft.acceleration, soft.stiffness,
                                soft.damping)  # no feedforward: only the springs pull
    with pytest.warns(SimulationWarning, match=r"mm from the plan's reference") as rec:
        log = robots.simulate(panda, soft)
    assert log.summary()["max_tracking_error_m"] > TRACKING_WARN_M
    assert "no damping, no saturation and no jump" in " ".join(str(w.message) for w in rec)
    # a run that starts off the plan says so (not a cause it did not have)
    hold = robots.CartesianPlan.hold([0.45, 0.0, 0.3], 0.2, 400.0)
    q0 = panda.inverse_kinematics([0.45, 0.02, 0.3], panda.vertical_rotation)
    with pytest.warns(SimulationWarning, match=r"started 20\.0 mm from the plan's first position"):
        robots.simulate(panda, hold, q0=q0)
    # a switch to a plan that starts 3 cm away: the jump is named
    controller = robots.OperationalSpaceController(panda)
    other = robots.CartesianPlan.hold([0.45, 0.03, 0.3], 0.2, 400.0)

    def switch(k, t, q, dq):
        if k == 100:
            controller.set_plan(other, from_step=k)

    with pytest.warns(SimulationWarning, match=r"the reference jumped by 30\.0 mm at t = 0\.10 s"):
        robots.simulate(panda, hold, controller, callback=switch)
    assert not any("damping of the task inertia was active" in str(w.message) for w in rec)
    assert log.summary()["damped_s"] <= DAMPED_WARN_S

