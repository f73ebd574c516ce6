"""Plans on a Franka's control stack: franky against franky-sim served in its own process on loopback.

Every test starts a server process (about 2 s); all are slow. Each address is a fresh 127.0.0.x so that parallel
runs never share libfranka's fixed port. The tests of a physical property (tracking, stiffness, contact) run the
server in lockstep (a step per answered state): on the shared machine a real-time server meets a pre-empted client
whose torques arrive cycles late, which is a property of the machine, not of the controller. The faults run in real
time, as a robot would.
"""

from __future__ import annotations

import os
import threading
import time

import numpy as np
import pytest

pytest.importorskip("franky")
pytest.importorskip("franky_sim")

from robots import CartesianPlan, Push  # noqa: E402
from robots.fr3 import FR3, PlanLimitError  # noqa: E402
from robots.franka import (  # noqa: E402
    FrankaConnectionError,
    FrankaMotionError,
    ReferenceStreamError,
    run_plan,
)
from robots.franka_sim import FrankySimServer, SimWorld, simulated_friction  # noqa: E402

pytestmark = pytest.mark.slow
_COUNTER = [0]
#: A wall-clock bound that tells "ended" from "hung" on the shared 2-core machine: at a load average of 15 the set-up
#: of a run (inverse kinematics, connection, the controller's data) took 15-20 s; the runner's own timeouts are 0.5 s
#: (no cycle), 50 ms (no reference) and 10 s (no connection).
HANG_S = 60.0


def _host() -> str:
    _COUNTER[0] += 1
    return f"127.0.{(os.getpid() % 200) + 20}.{_COUNTER[0] + 10}"


@pytest.fixture(scope="module")
def robot():
    return FR3()


def _free_plan(robot, stiffness=2500.0, duration=3.0):
    start = robot.forward_kinematics(robot.q_home).translation
    return CartesianPlan.minimum_jerk(start, start + [0.1, 0.08, -0.05], duration, stiffness=stiffness)


@pytest.mark.parametrize("mode", ["torque", "impedance"])
def test_free_space_plan_is_tracked(robot, mode):
    plan = _free_plan(robot)
    bound = 2e-3
    with FrankySimServer(SimWorld(), hostname=_host(), pacing="lockstep") as server:
        run = run_plan(server.host, plan, robot, mode=mode, server=server, friction=simulated_friction())
    s = run.summary()
    assert s["max_tracking_error_m"] <= bound, s
    assert run.timing["late_cycles"] == 0  # lockstep: every state is answered before the next step, whatever the load
    assert run.would_stop is None
    assert run.log.t[-1] >= plan.times[-1]
    # the log's tool position is the robot's own end effector (the peg tip after set_ee): it agrees with the model
    tip = robot.tool_positions(run.log.q[::200])
    assert np.max(np.linalg.norm(tip - run.log.tool_position[::200], axis=1)) < 1e-4


def test_torque_mode_agrees_with_the_mujoco_plant(robot):
    from robots import simulate
    from robots.physics import MujocoPlant, PlantExtras

    plan = _free_plan(robot)
    with FrankySimServer(SimWorld(), hostname=_host(), pacing="lockstep") as server:
        run = run_plan(server.host, plan, robot, mode="torque", server=server, friction=simulated_friction())
    panda = robots_panda()
    ours = simulate(panda, plan, plant=MujocoPlant(panda, extras=PlantExtras.off()), warn=False)
    p_ours = np.array([np.interp(run.log.t, ours.t, ours.tool_position[:, i]) for i in range(3)]).T
    assert np.max(np.linalg.norm(p_ours - run.log.tool_position, axis=1)) <= 2e-3


def robots_panda():
    from robots import Panda

    return Panda()


def _stiffness_steps(robot, low, high, half=2.0):
    p = robot.forward_kinematics(robot.q_home).translation
    times = np.arange(0.0, 2 * half + 1e-9, 0.01)
    T = len(times) - 1
    K = np.where(times[:-1, None, None] < half, low, high) * np.eye(3)
    return CartesianPlan(times, np.tile(p, (T + 1, 1)), np.zeros((T + 1, 3)), np.zeros((T, 3)), K,
                         2.0 * np.sqrt(K))


@pytest.mark.parametrize("mode", ["torque", pytest.param("impedance", marks=pytest.mark.xfail(
    strict=False, reason="franky's impedance on franky-sim: each push moves the tip about 60 % of K⁻¹F (4.6 of 7.6 mm "
    "at the low stiffness, 1.5 of 1.9 mm at the high one), a ratio of 3.0 for 4.0; the joints' dry friction and the "
    "runner's rotational stiffness (3.7 at 300 N m/rad) both enter; docs/franka.md"))])
def test_a_push_displaces_the_tip_in_inverse_proportion_to_the_stiffness(robot, mode):
    plan = _stiffness_steps(robot, 900.0, 3600.0)
    force = np.array([0.0, 0.0, 15.0])
    pushes = [Push(force, 0.6, 1.2), Push(force, 2.6, 1.2)]
    with FrankySimServer(SimWorld(), hostname=_host(), pacing="lockstep") as server:
        run = run_plan(server.host, plan, robot, mode=mode, server=server, push=pushes, friction=simulated_friction())
    log = run.log
    assert np.max(np.abs(log.external_force[:, 2])) == pytest.approx(15.0)
    moved = []
    for p in pushes:
        before = (log.t > p.start - 0.4) & (log.t < p.start - 0.05)
        during = (log.t > p.start + p.duration - 0.4) & (log.t < p.start + p.duration - 0.02)
        moved.append(np.linalg.norm(log.tool_position[during].mean(0) - log.tool_position[before].mean(0)))
    # the stiffness along the push: Λ(q) K_p (torque mode) or franky's projected stiffness (impedance mode)
    lam = robot.translational_inertia(log.q[0])
    K = [lam @ (900.0 * np.eye(3)), lam @ (3600.0 * np.eye(3))]
    if mode == "impedance":
        K = [run.projection.stiffness[0, :3, :3], run.projection.stiffness[-1, :3, :3]]
    u = force / np.linalg.norm(force)
    expected = [np.linalg.norm(np.linalg.solve(k, force)) for k in K]
    ratio, expected_ratio = moved[0] / moved[1], expected[0] / expected[1]
    assert ratio == pytest.approx(expected_ratio, rel=0.2), (moved, expected, u)


def test_a_server_that_is_not_there_is_a_clear_error_in_bounded_time(robot):
    plan = _free_plan(robot, duration=1.0)
    start = time.monotonic()
    with pytest.raises(FrankaConnectionError, match="127.0"):
        run_plan(_host(), plan, robot, connect_timeout=5.0)
    assert time.monotonic() - start < 10.0


def test_a_server_killed_mid_motion_ends_the_run_with_the_log_so_far(robot):
    plan = _free_plan(robot, duration=6.0)
    with FrankySimServer(SimWorld(), hostname=_host()) as server:
        killer = threading.Timer(2.5, server.kill)  # after connecting, within the plan (it starts where the robot is)
        killer.start()
        start = time.monotonic()
        with pytest.raises(FrankaMotionError) as info:
            run_plan(server.host, plan, robot, server=server)
        killer.cancel()
    assert time.monotonic() - start < HANG_S
    log = info.value.log
    assert log is not None and 0.0 < log.t[-1] < plan.times[-1]


@pytest.mark.parametrize("mode", ["torque", "impedance"])
def test_a_stopped_reference_stream_is_caught_by_a_watchdog(robot, mode):
    plan = _free_plan(robot, duration=2.0)
    with FrankySimServer(SimWorld(), hostname=_host()) as server:
        start = time.monotonic()
        with pytest.raises(ReferenceStreamError) as info:
            run_plan(server.host, plan, robot, mode=mode, server=server, stop_stream_at=1.0)
    assert time.monotonic() - start < HANG_S
    log = info.value.log
    assert log is not None and 0.95 <= log.t[-1] <= 1.3


def test_a_plan_outside_the_reach_fails_before_connecting(robot):
    start = robot.forward_kinematics(robot.q_home).translation
    plan = CartesianPlan.minimum_jerk(start, [1.2, 0.0, 0.3], 2.0, stiffness=400.0)
    t0 = time.monotonic()
    with pytest.raises(PlanLimitError, match="reach"):
        run_plan(_host(), plan, robot)
    assert time.monotonic() - t0 < HANG_S


def test_franky_sim_is_driven_from_an_exported_file_alone(robot, tmp_path):
    from robots.franka_export import controller_schedule, run_schedule, write_schedule

    plan = _free_plan(robot, stiffness=2500.0, duration=2.0)
    path = tmp_path / "schedule.npz"
    write_schedule(controller_schedule(plan, robot), path)
    with FrankySimServer(SimWorld(), hostname=_host()) as server:  # the server starts at robot.q_home: the plan's start
        out = run_schedule(server.host, path)
    assert out["t"][-1] >= plan.duration - 1e-9
    assert np.max(np.linalg.norm(out["tip"] - out["reference"], axis=1)) < 0.02
    assert np.linalg.norm(out["tip"][-1] - plan.position[-1]) < 0.01


def test_contacts_are_read_from_the_simulator_and_balance_the_controller(robot):
    """The peg pressed onto the box's top: the logged contact force balances the controller's spring (torque
    mode)."""
    from robots.peg.franka import franky_world
    from robots.peg.task import new_situation_scene

    scene = new_situation_scene()
    top = float(scene.obstacle.upper[2])
    above = np.r_[scene.obstacle.center[:2], top + 0.02]  # 2 cm over the middle of the box's top
    times = np.arange(0.0, 2.0 + 1e-9, 0.01)
    T = len(times) - 1
    target = np.where(times[:, None] < 0.5, above, above - [0.0, 0.0, 0.03])  # 1 cm below the top
    plan = CartesianPlan(times, target, np.zeros((T + 1, 3)), np.zeros((T, 3)), 400.0, 40.0)
    q0 = robot.inverse_kinematics(above, robot.vertical_rotation, robot.q_home)
    with FrankySimServer(franky_world(scene, robot, q0=q0), hostname=_host(), pacing="lockstep") as server:
        run = run_plan(server.host, plan, robot, mode="torque", server=server, friction=simulated_friction())
    log = run.log
    late = log.t > 1.5
    box = log.contacts.force("peg", "box")[late].mean(axis=0)
    assert box[2] > 1.0  # the box pushes the peg up
    lam = robot.translational_inertia(log.q[-1])
    spring = lam @ (400.0 * (log.reference[late] - log.tool_position[late]).mean(axis=0))  # the controller's force
    assert box[2] == pytest.approx(-spring[2], rel=0.2)
    assert abs(log.tool_position[late, 2].mean() - top) < 2e-3  # the tip rests on the box


def test_the_example_refuses_two_robots_in_one_line():
    import subprocess
    import sys
    from pathlib import Path

    script = Path(__file__).resolve().parents[1] / "examples" / "peg_in_hole.py"
    out = subprocess.run([sys.executable, str(script), "--robot", "franky-sim", "--robot-ip", "192.0.2.1"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 2 and "not both" in out.stderr
