"""The FR3 beside the Panda, the gain projection onto franky's shape, and the would-stop checker (no server)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("franky_sim")

from robots import CartesianPlan, Panda  # noqa: E402
from robots.fr3 import FR3, FR3_LIMITS, FR3_Q_HOME, PlanLimitError, check_plan  # noqa: E402
from robots.franka import gain_lag, project_gains  # noqa: E402
from robots.limits import CollisionThresholds, stop_rates, would_stop  # noqa: E402
from robots.simulation import SimulationLog  # noqa: E402


@pytest.fixture(scope="module")
def fr3():
    return FR3()


def test_fr3_home_holds_the_peg_vertical_at_the_nominal_point(fr3):
    pose = fr3.forward_kinematics(FR3_Q_HOME)
    assert np.allclose(pose.translation, [0.45, 0.0, 0.30], atol=2e-4)
    assert np.allclose(pose.rotation, fr3.vertical_rotation, atol=1e-3)
    assert fr3.within_limits(FR3_Q_HOME)


def test_fr3_limits_are_inside_the_urdf_ranges(fr3):
    model = fr3.model
    assert np.all(FR3_LIMITS.q_min >= model.lowerPositionLimit - 1e-9)
    assert np.all(FR3_LIMITS.q_max <= model.upperPositionLimit + 1e-9)
    assert np.allclose(FR3_LIMITS.tau_max, model.effortLimit)
    assert np.array_equal(fr3.lower_limits, FR3_LIMITS.q_min)


def test_fr3_and_panda_share_their_kinematics_but_not_their_inertia():
    fr3, panda = FR3(), Panda()
    rng = np.random.default_rng(0)
    for _ in range(5):
        q = fr3.q_home + 0.3 * rng.standard_normal(7)
        assert np.allclose(fr3.forward_kinematics(q).translation, panda.forward_kinematics(q).translation, atol=1e-3)
    assert not np.allclose(fr3.mass_matrix(fr3.q_home), panda.mass_matrix(fr3.q_home), atol=1e-3)


def test_the_peg_load_adds_its_mass_to_the_model():
    light, heavy = FR3(), FR3(peg_mass=0.2)
    total = sum(i.mass for i in heavy.model.inertias) - sum(i.mass for i in light.model.inertias)
    assert total == pytest.approx(0.2)
    mass, com, inertia = heavy.load()
    assert mass == 0.2 and com[2] == pytest.approx(0.1034 + 0.06)
    assert np.allclose(np.reshape(inertia, (3, 3)), np.reshape(inertia, (3, 3)).T)


def test_check_plan_flags_reach_and_speed(fr3):
    start = fr3.forward_kinematics(fr3.q_home).translation
    ok = check_plan(fr3, CartesianPlan.minimum_jerk(start, start + [0.05, 0, 0], 1.0, stiffness=100.0), every=10)
    assert ok.ok and ok.joint_margin > 0
    far = check_plan(fr3, CartesianPlan.minimum_jerk(start, [1.3, 0, 0.3], 1.0, stiffness=100.0), every=50)
    assert not far.ok and len(far.unreachable) and "reach" in far.reasons[0]
    with pytest.raises(PlanLimitError):
        far.raise_for_reasons()
    fast = check_plan(fr3, CartesianPlan.minimum_jerk(start, start + [0.3, 0, 0], 0.1, stiffness=100.0), every=5)
    assert any("speed" in r for r in fast.reasons)


def _plan_with_gains(fr3, K):
    start = fr3.forward_kinematics(fr3.q_home).translation
    times = np.linspace(0.0, 0.2, 21)
    T = len(times) - 1
    return CartesianPlan(times, np.tile(start, (T + 1, 1)), np.zeros((T + 1, 3)), np.zeros((T, 3)), K, 40.0)


def test_symmetric_projection_is_exact_for_a_symmetric_physical_stiffness(fr3):
    plan = _plan_with_gains(fr3, 400.0)
    q = np.tile(fr3.q_home, (plan.n_steps + 1, 1))
    proj = project_gains(fr3, plan, q)
    lam = fr3.translational_inertia(fr3.q_home)
    assert np.allclose(proj.stiffness[0, :3, :3], lam * 400.0)  # Λ (400 I) is symmetric: nothing lost
    assert proj.max_relative_error < 1e-12
    assert np.allclose(proj.stiffness, np.swapaxes(proj.stiffness, 1, 2))


def test_projection_loss_is_the_norm_of_what_is_dropped(fr3):
    K = np.array([[900.0, 300.0, 0.0], [-200.0, 400.0, 0.0], [0.0, 0.0, 600.0]])  # an LQR's non-symmetric gain
    plan = _plan_with_gains(fr3, K)
    q = np.tile(fr3.q_home, (plan.n_steps + 1, 1))
    full = fr3.translational_inertia(fr3.q_home) @ K
    sym = 0.5 * (full + full.T)
    w, V = np.linalg.eigh(sym)
    kept = V @ np.diag(np.maximum(w, 0)) @ V.T
    expected = np.linalg.norm(full - kept, 2) / np.linalg.norm(full, 2)
    proj = project_gains(fr3, plan, q, method="symmetric")
    assert proj.relative_error[0] == pytest.approx(expected, rel=1e-9)
    diag = project_gains(fr3, plan, q, method="diagonal")
    assert diag.relative_error[0] >= proj.relative_error[0] - 1e-12  # the diagonal loses at least as much


def test_inertia_projection_keeps_the_closed_loop_rates(fr3):
    K = np.array([[900.0, 300.0, 0.0], [-200.0, 400.0, 0.0], [0.0, 0.0, 600.0]])
    plan = _plan_with_gains(fr3, K)
    q = np.tile(fr3.q_home, (plan.n_steps + 1, 1))
    proj = project_gains(fr3, plan, q)  # the default, "inertia"
    lam = fr3.translational_inertia(fr3.q_home)
    k = proj.stiffness[0, :3, :3]
    assert np.allclose(k, k.T) and np.all(np.linalg.eigvalsh(k) > 0)
    # Λ⁻¹ K is similar to sym(K_p): the same closed-loop rates ë + Λ⁻¹ K e = 0 as the symmetrised plan
    rates = np.sort(np.linalg.eigvals(np.linalg.solve(lam, k)).real)
    assert np.allclose(rates, np.sort(np.linalg.eigvalsh(0.5 * (K + K.T))), rtol=1e-8)


def test_gain_lag_grows_with_the_time_constant(fr3):
    start = fr3.forward_kinematics(fr3.q_home).translation
    times = np.linspace(0.0, 1.0, 101)
    T = len(times) - 1
    K = np.where(times[:-1, None, None] < 0.5, 100.0, 900.0) * np.eye(3)
    plan = CartesianPlan(times, np.tile(start, (T + 1, 1)), np.zeros((T + 1, 3)), np.zeros((T, 3)), K, 20.0)
    proj = project_gains(fr3, plan, np.tile(fr3.q_home, (T + 1, 1)))
    lags = [gain_lag(proj, plan, tc) for tc in (0.0, 0.01, 0.1)]
    assert lags[0] == 0.0 and 0 < lags[1] < lags[2] < 1.0
    # a step from 100 to 900 seen one cycle later through the filter: (1 - α) of the jump, relative to 900
    alpha = 1 - np.exp(-1e-3 / 0.1)
    assert lags[2] == pytest.approx((1 - alpha) * 800 / 900, rel=1e-6)


def _log(fr3, q, dq, tau, t=None):
    n = len(q)
    t = np.arange(n) * 1e-3 if t is None else t
    z = np.zeros((n, 3))
    return SimulationLog(t=t, q=q, dq=dq, tau=tau, tool_position=z, reference=z, reference_velocity=z,
                         stiffness=np.zeros((n, 3, 3)), damping=np.zeros((n, 3, 3)), external_force=z,
                         external_moment=z, saturated=np.zeros(n, bool), n_saturated=0,
                         n_saturated_joint=np.zeros(7, int), n_damped=0, sim_dt=1e-3, control_dt=1e-3, wall_time=1.0,
                         panda=fr3)


def test_would_stop_names_the_first_limit_crossed(fr3):
    n = 50
    q = np.tile(fr3.q_home, (n, 1))
    dq = np.zeros((n, 7))
    tau = np.zeros((n, 7))
    assert would_stop(_log(fr3, q, dq, tau), fr3) is None
    tau[30:, 2] = 5.0  # a 5 N m step in one cycle: 5000 N m/s
    dq[40:, 4] = 6.0  # beyond joint 5's 5.26 rad/s
    event = would_stop(_log(fr3, q, dq, tau), fr3)
    assert event.reason == "torque_rate" and event.time == pytest.approx(0.030)
    tau[:] = 0.0
    event = would_stop(_log(fr3, q, dq, tau), fr3)
    assert event.reason in ("joint_velocity", "rotation_speed", "cartesian_speed") and event.time == pytest.approx(0.04)


def test_would_stop_sees_a_collision_through_the_external_wrench(fr3):
    n = 200
    q = np.tile(fr3.q_home, (n, 1))
    log = _log(fr3, q, np.zeros((n, 7)), np.zeros((n, 7)))
    wrench = np.zeros((n, 3))
    wrench[100:, 2] = 60.0
    event = would_stop(log, fr3, external_wrench=wrench)
    assert event.reason == "collision_force" and event.time == pytest.approx(0.1)
    loose = CollisionThresholds(force_upper=[100.0] * 6, force_lower=[20.0] * 6,
                                torque_upper=[100.0] * 7, torque_lower=[20.0] * 7)
    assert would_stop(log, fr3, collision=loose, external_wrench=wrench) is None


def test_controller_schedule_fields(fr3, tmp_path):
    from robots.export import PlanFileError
    from robots.franka_export import DAMPING_RATIO, controller_schedule, read_schedule, write_schedule

    start = fr3.forward_kinematics(fr3.q_home).translation
    K = np.array([[900.0, 300.0, 0.0], [300.0, 400.0, 0.0], [0.0, 0.0, 600.0]])
    plan = CartesianPlan.minimum_jerk(start, start + [0.05, 0.0, 0.0], 0.5, stiffness=K)
    sched = controller_schedule(plan, fr3, rate=100.0)
    n = len(sched["t"])
    assert n == 51 and sched["stiffness"].shape == (n, 6, 6)
    # panda-py's explicit damping is the matrix square root: D D = 4 ζ² K (the element-wise √K is not)
    D = sched["panda_py_damping"]
    assert np.allclose(D @ D, 4 * DAMPING_RATIO**2 * sched["stiffness"], rtol=1e-9, atol=1e-6)
    elementwise = 2 * np.sqrt(np.abs(sched["stiffness"][0]))
    assert not np.allclose(elementwise @ elementwise, 4 * sched["stiffness"][0], rtol=1e-3)
    # the diagonal ROS gains drop the coupling, and the loss says how much (independently recomputed)
    k = sched["stiffness"][0]
    dropped = k - np.diag(np.diag(k))
    assert sched["ros_diagonal_loss"][0] == pytest.approx(np.linalg.norm(dropped, 2) / np.linalg.norm(k, 2))
    assert np.array_equal(sched["ros_stiffness_diagonal"][0], np.diag(k))
    # unit quaternions of the vertical tool, x y z w
    assert np.allclose(np.linalg.norm(sched["quaternion_xyzw"], axis=1), 1.0)
    assert np.allclose(np.abs(sched["quaternion_xyzw"][0]), [1.0, 0.0, 0.0, 0.0], atol=1e-6)
    path = tmp_path / "plan.npz"
    write_schedule(sched, path)
    back = read_schedule(path)
    assert np.array_equal(back["stiffness"], sched["stiffness"]) and back["meta"]["rate_hz"] == 100.0
    bad = dict(sched)
    bad["stiffness"] = sched["stiffness"] + np.triu(np.ones((6, 6)), 1)
    write_schedule(bad, tmp_path / "bad.npz")
    with pytest.raises(PlanFileError, match="bad.npz"):
        read_schedule(tmp_path / "bad.npz")


def test_would_stop_finds_the_speed_limits_the_full_jacobian_finds(fr3):
    """The Jacobians only where a limit can be crossed: the same first event as the twist at every row."""
    rng = np.random.default_rng(3)
    n = 400
    q = np.clip(fr3.q_home + 0.3 * rng.standard_normal((n, 7)), FR3_LIMITS.q_min + 0.01, FR3_LIMITS.q_max - 0.01)
    dq = np.zeros((n, 7))
    dq[150:] = rng.uniform(-1.2, 1.2, (n - 150, 7))  # slow at first, then fast enough for the Cartesian limits
    log = _log(fr3, q, dq, np.zeros((n, 7)))
    twist = np.array([fr3.tool_jacobian(qk) @ dk for qk, dk in zip(q, dq)])
    over = (np.linalg.norm(twist[:, :3], axis=1) > FR3_LIMITS.translation_speed) | (
        np.linalg.norm(twist[:, 3:], axis=1) > FR3_LIMITS.rotation_speed) | np.any(np.abs(dq) > FR3_LIMITS.dq_max, 1)
    event = would_stop(log, fr3)
    assert event.reason in ("joint_velocity", "cartesian_speed", "rotation_speed")
    assert over.any() and event.time == pytest.approx(log.t[np.flatnonzero(over)[0]])


def test_stop_rates_count_the_runs_and_their_reasons():
    stops = [None, {"time_s": 1.0, "reason": "collision_force", "detail": ""},
             {"time_s": 3.0, "reason": "collision_force", "detail": ""}, {"time_s": 2.0, "reason": "torque_rate",
                                                                         "detail": ""}]
    out = stop_rates(stops)
    assert out["would_stop_rate"] == pytest.approx(0.75)
    assert out["would_stop_reasons"] == {"collision_force": 2, "torque_rate": 1}
    assert out["median_would_stop_time_s"] == pytest.approx(2.0)
    assert stop_rates([None])["median_would_stop_time_s"] is None


def test_breakaway_adds_only_the_friction_the_measured_speed_does_not_compensate(fr3):
    """τ_b: the full Coulomb torque on a joint that rests while the plan moves it, nothing on one moving at least as
    fast as planned, never against the planned direction, and the offset is K_t⁻¹ (J_vᵀ)⁺ τ_b."""
    from robots.franka import Breakaway

    c, eps = np.full(7, 1.1), 3e-3
    planned = np.array([[0.2, -0.2, 0.0, 0.05, -0.05, 0.2, 0.0]])
    maps = np.random.default_rng(0).standard_normal((1, 3, 7))
    import franky

    b = Breakaway(c, eps, planned, maps, np.zeros((1, 3)), [[0.0, 0.0, 0.0, 1.0]],
                  [franky.Twist([0.0] * 3, [0.0] * 3)], [franky.TwistAcceleration([0.0] * 3, [0.0] * 3)])
    at_rest = b.torque(0, np.zeros(7))
    assert at_rest == pytest.approx(c * np.tanh(planned[0] / eps))
    assert b.torque(0, 1.5 * planned[0]) == pytest.approx(np.zeros(7))
    backwards = b.torque(0, -planned[0])
    assert np.all(backwards * planned[0] >= 0) and np.all(np.abs(backwards) <= c + 1e-12)
    ref = b.reference(0, np.zeros(7))  # the reference moved by the force that realises τ_b
    assert np.asarray(ref.target.translation) == pytest.approx(maps[0] @ at_rest)
