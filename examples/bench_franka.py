"""The work the franky runner adds inside the 1 kHz loop, per control cycle: median and 99th percentile, µs.

Offline rows (no robot): the per-cycle callbacks of ``robots.franka`` (``ImpedanceCycle``: the next reference, the
gains at each plan interval, the state logged; ``TorqueCycle``: the operational-space controller's step, the
model's gravity, ``set_torque``) called 3,000 times on the states of a logged run, against the reference of the
same run: an empty Python callback of the same signature (what any Python work in libfranka's loop costs at least).
Targets: impedance median <= 50 µs, p99 <= 200 µs. Wall and CPU time (``time.thread_time``) per call: on the shared
machine the wall p99 is the scheduler's (a pre-empted call), the CPU p99 the callback's own.

Live rows (``--live N``, needs franky-sim): a 3 s free-space plan run N times per mode through franky on franky-sim
served in its own process on loopback, first in lockstep (a step per answered state: the physics of the controller,
whatever the machine's load), then in real time (franky-sim's wall clock, as a robot: a pre-empted client's torques
arrive late): the callback's time measured inside libfranka's loop, the late cycles (gaps of more than 1.5 ms in the
motion's clock), the tracking error, and the runs that ended in a communication error. The shared machine pre-empts
the loop: the load average is printed, and each live row keeps it before and after its runs.

Usage: python examples/bench_franka.py [--live 3] [--json bench_franka.json]
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np
from _cli import check_outputs, machine, positive_int, write_json

import robots
from robots.fr3 import FR3, check_plan
from robots.franka import (
    CONTROL_DT,
    FRICTION_VELOCITY_EPSILON,
    Breakaway,
    CycleFeed,
    ImpedanceCycle,
    TorqueCycle,
    breakaway,
    project_gains,
    warm_up,
)
from robots.franka_sim import simulated_friction


class _State:
    """What the callbacks read of franky's RobotState (q, dq), from a logged run."""

    __slots__ = ("q", "dq")

    def __init__(self, q, dq):
        self.q, self.dq = q, dq


class _Clock:
    __slots__ = ("s",)

    def __init__(self, s):
        self.s = s

    def to_sec(self):
        return self.s


def _plan(robot):
    start = robot.forward_kinematics(robot.q_home).translation
    return robots.CartesianPlan.minimum_jerk(start, start + [0.1, 0.08, -0.05], 3.0, stiffness=2500.0)


def _percentiles(seconds) -> dict:
    us = 1e6 * np.asarray(seconds)
    return {"median_us": float(np.median(us)), "p99_us": float(np.percentile(us, 99)), "max_us": float(us.max())}


def _warm_step(robot, q0, samples, n):
    controller = robots.OperationalSpaceController(robot, posture=q0)
    step = controller.start(samples)
    warm_up(controller, step, n, q0)  # as run_plan does: no chunk of the plan is built inside the loop
    return step


def _breakaway(robot, plan, check, proj, samples, refs, n):
    """The break-away compensation run_plan adds with franky-sim's friction (as run_plan builds it)."""
    coulomb, _ = simulated_friction()
    dq_plan, maps = breakaway(robot, plan, check.q, proj.stiffness, coulomb, FRICTION_VELOCITY_EPSILON, n)
    return Breakaway(coulomb, FRICTION_VELOCITY_EPSILON, dq_plan, maps, samples.position,
                     [r.target.quaternion for r in refs], [r.target_twist for r in refs],
                     [r.target_acceleration for r in refs])


def offline(robot) -> list[dict]:
    import franky

    plan = _plan(robot)
    check = check_plan(robot, plan)
    n = int(round(plan.duration / CONTROL_DT))
    t = plan.times[0] + CONTROL_DT * np.arange(n + 1)
    samples = plan.sample(t)
    log = robots.simulate(robot, plan, warn=False)  # states along the plan (the project's Pinocchio plant)
    states = [_State(log.q[k], log.dq[k]) for k in range(min(len(log.t), n + 1))]
    clocks = [_Clock(k * CONTROL_DT) for k in range(n + 1)]
    proj = project_gains(robot, plan, check.q)
    refs = [franky.CartesianReference(franky.Affine(samples.position[k], [1.0, 0.0, 0.0, 0.0]),
                                      franky.Twist(samples.velocity[k], np.zeros(3)),
                                      franky.TwistAcceleration(samples.acceleration[k], np.zeros(3)))
            for k in range(n + 1)]  # as run_plan builds them: pose, twist and acceleration feed-forward
    gains = []
    for s in range(plan.n_steps):
        g = franky.CartesianImpedanceGains()
        g.stiffness, g.damping = proj.stiffness[s], proj.damping[s]
        gains.append(g)
    rows = []

    def empty(state, step, rel, absolute, signal):
        return None

    for name, make in (("empty Python callback (reference)", lambda feed: empty),
                       ("impedance: ImpedanceCycle", lambda feed: ImpedanceCycle(
                           franky.CartesianImpedanceTrackingMotion(), refs, gains, samples.segment, n, feed)),
                       ("impedance: ImpedanceCycle + Breakaway", lambda feed: ImpedanceCycle(
                           franky.CartesianImpedanceTrackingMotion(), refs, gains, samples.segment, n, feed,
                           _breakaway(robot, plan, check, proj, samples, refs, n))),
                       ("torque: TorqueCycle (OSC step)", lambda feed: TorqueCycle(
                           franky.SimpleTorqueMotion(), _warm_step(robot, check.q[0], samples, n), robot, n, feed))):
        feed = CycleFeed(n)
        callback = make(feed)
        spent, cpu = [], []
        for k in range(len(states)):
            start, start_cpu = time.perf_counter(), time.thread_time()
            callback(states[k], None, clocks[k], None, None)
            spent.append(time.perf_counter() - start)
            cpu.append(time.thread_time() - start_cpu)
        cpu_us = 1e6 * np.array(cpu)
        rows.append({"case": name, **_percentiles(spent), "cpu_median_us": float(np.median(cpu_us)),
                     "cpu_p99_us": float(np.percentile(cpu_us, 99))})
    ref = rows[0]["median_us"]
    for r in rows:
        r["ratio_to_empty_callback"] = r["median_us"] / ref
    return rows


#: The live rows: (mode, pacing, run_plan options, label, runs: None for N). First the impedance mode's friction
#: ablation (lockstep is deterministic: one run each): franky's own compensation, its sign sharpened, and the
#: break-away compensation (the default).
LIVE = (("impedance", "lockstep", {"friction_velocity_epsilon": 0.03, "breakaway": False},
         "franky's friction compensation (eps 0.03 rad/s)", 1),
        ("impedance", "lockstep", {"breakaway": False}, "eps 3 mrad/s, no break-away", 1),
        ("impedance", "lockstep", {}, "", None), ("torque", "lockstep", {}, "", None),
        ("impedance", "realtime", {}, "", None), ("torque", "realtime", {}, "", None))


def live(robot, n_runs: int) -> list[dict]:
    from robots.franka import FrankaRunError, run_plan
    from robots.franka_sim import FrankySimServer, SimWorld

    plan = _plan(robot)
    rows = []
    for mode, pacing, options, label, runs in LIVE:
        runs = n_runs if runs is None else runs
        medians, p99s, late, errors, tracking = [], [], [], [], []
        load = os.getloadavg()
        for i in range(runs):
            host = f"127.0.{(os.getpid() % 200) + 20}.{len(rows) * n_runs + i + 50}"
            with FrankySimServer(SimWorld(), hostname=host, pacing=pacing) as server:
                try:
                    run = run_plan(server.host, plan, robot, mode=mode, server=server, friction=simulated_friction(),
                                   **options)
                except FrankaRunError as exc:
                    errors.append(f"{type(exc).__name__}: {exc}")
                    continue
            medians.append(run.timing["median_us"])
            p99s.append(run.timing["p99_us"])
            late.append(run.timing["late_cycles"])
            tracking.append(run.log.summary()["max_tracking_error_m"])
        case = f"live {mode} (franky-sim, {pacing}{', ' + label if label else ''})"
        rows.append({"case": case, "runs": runs, "errors": len(errors), "mode": mode, "pacing": pacing,
                     "options": options, "load_average": [load[0], os.getloadavg()[0]],
                     "error_messages": errors,
                     "median_us": float(np.median(medians)) if medians else None,
                     "p99_us": float(np.median(p99s)) if p99s else None,
                     "late_cycles_median": float(np.median(late)) if late else None,
                     "max_tracking_error_mm": [1e3 * e for e in tracking]})
    return rows


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--live", type=positive_int, default=None, metavar="N",
                        help="also run N free-space plans per mode on franky-sim")
    parser.add_argument("--json", type=Path, default=Path("bench_franka.json"), help="output JSON")
    args = parser.parse_args(argv)
    check_outputs(parser, files={"--json": args.json})
    robot = FR3()
    load = os.getloadavg()
    rows = offline(robot)
    if args.live:
        rows += live(robot, args.live)
    print(f"load average {load[0]:.1f} {load[1]:.1f} {load[2]:.1f} on {os.cpu_count()} cores")
    print(f"{'case':72s} {'median µs':>10s} {'p99 µs':>10s} {'CPU p99':>8s} {'ratio':>7s}  notes")
    for r in rows:
        ratio = f"{r['ratio_to_empty_callback']:.1f}x" if "ratio_to_empty_callback" in r else "-"
        notes = (f"{r['errors']}/{r['runs']} communication errors, late cycles {r['late_cycles_median']}, "
                 f"tracking {', '.join(f'{e:.1f}' for e in r['max_tracking_error_mm'])} mm"
                 if "runs" in r else "")
        med = "-" if r.get("median_us") is None else f"{r['median_us']:.1f}"
        p99 = "-" if r.get("p99_us") is None else f"{r['p99_us']:.1f}"
        cpu = f"{r['cpu_p99_us']:.1f}" if "cpu_p99_us" in r else "-"
        print(f"{r['case']:72s} {med:>10s} {p99:>10s} {cpu:>8s} {ratio:>7s}  {notes}")
    out = {"rows": rows, "machine": machine(), "load_average": list(load),
           "targets": {"impedance_median_us": 50.0, "impedance_p99_us": 200.0}}
    write_json(args.json, out)
    print(f"wrote {args.json}")
    return out


if __name__ == "__main__":
    main()
