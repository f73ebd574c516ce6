"""Speed of the Panda simulation: µs per 1 kHz simulation step and real-time factor.

Rows: the simulator alone (ABA + semi-implicit integration + logging, torque from a gravity compensation
held for 100 ms), the operational-space controller alone (one control step), and simulation + controller
at several controller periods (zero-order hold in between; at 10 ms the joint-space null-space damping
of the default gains is no longer stable under the hold, so the table stops at 5 ms). The simulator reuses the
controller's KKT joint acceleration instead of an ABA pass on the first step after each control instant (same
model, same state, torque applied unmodified); the "ABA every step" row disables that reuse
(``simulate(..., reuse_acceleration=False)``) to show its effect. Each row is the best of ``--repeats`` runs of a
``--duration`` s minimum-jerk motion from the demonstration start towards the cylinder. BLAS is pinned to one thread
(threadpoolctl): tiny matrices only lose from threading. The simulator's speed goal is >= 25x real time with
the controller at 1 kHz. The ``set_plan`` row switches the controller to a new plan every 20 ms (blended over 5 ms)
during a simulation, as online re-planning does (``examples/online.py``), and reports the median call as a fraction
of the 20 ms re-planning period and in controller steps.

The speed goal of the step: the simulation step with the controller at 1 kHz against a bare ABA step (pinocchio.aba on
the same model and states, in a Python loop, nothing else), measured in the same run (target <= 2x); written into the
collected ``bench.json`` (``--bench-json``).

Usage: python examples/bench_robots.py [--duration 3] [--repeats 3] [--json bench_robots.json] [--bench-json ...]
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from pathlib import Path

import numpy as np
from _cli import check_outputs, positive_float, positive_int, update_bench, write_json
from threadpoolctl import threadpool_limits

import robots
import robots.peg.task

REQUIRED_REAL_TIME_FACTOR = 25.0  # the simulator's speed goal, with the controller at 1 kHz (the simulator's rate)
TARGET_OVER_ABA = 2.0  # the speed goal: a simulation step with the controller at 1 kHz against a bare ABA step


def _replan(plan: robots.CartesianPlan, t0: float, k: int) -> robots.CartesianPlan:
    """A re-plan at ``t0``: minimum jerk from the reference there to a goal moved by up to 1 cm, its own clock."""
    goal = plan.position[-1] + 0.01 * np.array([np.sin(k), np.cos(k), 0.0])
    new = robots.CartesianPlan.minimum_jerk(plan.sample(t0).position[0], goal, plan.times[-1] - t0, stiffness=500.0)
    return robots.CartesianPlan(new.times + t0, new.position, new.velocity, new.acceleration, new.stiffness,
                                new.damping)


def _best(fn, repeats: int) -> float:
    return min(fn() for _ in range(repeats))


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=positive_float, default=3.0, help="simulated seconds per run")
    parser.add_argument("--repeats", type=positive_int, default=3, help="runs per row (the best is kept)")
    parser.add_argument("--json", type=Path, default=Path("bench_robots.json"), help="where to write the results")
    parser.add_argument("--bench-json", type=Path, default=Path("bench.json"), help="the collected benchmark rows")
    args = parser.parse_args(argv)
    check_outputs(parser, files={"--json": args.json, "--bench-json": args.bench_json})

    panda = robots.Panda()
    sim_dt = 1e-3
    n_steps = int(round(args.duration / sim_dt))
    plan = robots.CartesianPlan.minimum_jerk(robots.peg.task.START_POSITION, [0.55, 0.25, 0.33], args.duration,
                                             stiffness=400.0)
    q0 = panda.inverse_kinematics(plan.position[0], panda.vertical_rotation, panda.q_home)
    rows = []

    def run_sim(control_dt, controller=None, reuse=True):
        return robots.simulate(panda, plan, controller=controller, q0=q0, sim_dt=sim_dt, control_dt=control_dt,
                               reuse_acceleration=reuse)

    def add(name, control_dt, us_per_step, extra=None):
        row = {
            "case": name,
            "control_dt_ms": None if control_dt is None else 1e3 * control_dt,
            "us_per_sim_step": us_per_step,
            "real_time_factor": 1e6 * sim_dt / us_per_step if us_per_step else None,
        }
        row.update(extra or {})
        rows.append(row)

    with threadpool_limits(limits=1, user_api="blas"):
        # 1. simulator alone
        def sim_only():
            log = run_sim(0.1, robots.GravityCompensation(panda))
            return 1e6 * log.wall_time / n_steps

        add("simulation only (ABA + integrate + log)", None, _best(sim_only, args.repeats))

        # 1b. a bare ABA step: pinocchio.aba on the same model and states, nothing else
        import pinocchio as pin

        states = run_sim(0.1, robots.GravityCompensation(panda))
        tau = np.zeros(panda.model.nv)
        data = panda.model.createData()

        def bare_aba(clock=time.perf_counter):
            q, dq = states.q, states.dq
            start = clock()
            for k in range(len(q)):
                pin.aba(panda.model, data, q[k], dq[k], tau)
            return 1e6 * (clock() - start) / len(q)

        add("bare ABA step (pinocchio.aba only)", None, _best(bare_aba, args.repeats),
            {"us_cpu": _best(lambda: bare_aba(time.thread_time), args.repeats)})

        # 2. controller alone, on the states of a simulated run
        log = run_sim(1e-3)
        ctrl = robots.OperationalSpaceController(panda)
        step = ctrl.start(plan.sample(log.t))

        def controller_only():
            q, dq = log.q, log.dq
            start = time.perf_counter()
            for k in range(len(q)):
                step(k, q[k], dq[k])
            return 1e6 * (time.perf_counter() - start) / len(q)

        per_call = _best(controller_only, args.repeats)
        add("operational-space controller alone (per call)", None, None, {"us_per_control_step": per_call})

        # 2b. a plan switch during a simulation, as online re-planning does it (examples/online.py)
        period_steps, blend_steps = 20, 5
        plans = {k: _replan(plan, 1e-3 * k, k) for k in range(period_steps, n_steps - period_steps, period_steps)}

        def switching():
            controller, spent = robots.OperationalSpaceController(panda), []

            def callback(k, t, q, dq):
                if k in plans:
                    clock = time.perf_counter()
                    controller.set_plan(plans[k], k, blend_steps)
                    spent.append(time.perf_counter() - clock)

            robots.simulate(panda, plan, controller, q0=q0, callback=callback)
            return 1e6 * float(np.median(spent))

        us_switch = _best(switching, args.repeats)
        add(f"set_plan every {period_steps} ms, blend {blend_steps} ms (median call)", None, None,
            {"us_per_set_plan": us_switch, "over_replanning_period": us_switch / (1e3 * period_steps),
             "in_control_steps": us_switch / per_call})

        # 3. simulation + controller at several controller periods
        for control_dt in (1e-3, 2e-3, 4e-3, 5e-3):
            err = []

            cpu = []

            def full(control_dt=control_dt, err=err, cpu=cpu):
                c0 = time.thread_time()
                log = run_sim(control_dt)
                cpu.append(1e6 * (time.thread_time() - c0) / n_steps)  # the whole run: simulate's own setup too
                err.append(float(log.tracking_error.max()))
                return 1e6 * log.wall_time / n_steps

            us = _best(full, args.repeats)
            add(
                f"simulation + OSC controller every {1e3 * control_dt:g} ms",
                control_dt,
                us,
                {"max_tracking_error_mm": 1e3 * max(err), "us_cpu": min(cpu)},
            )
            if control_dt == 1e-3:
                err_aba = []

                def full_aba(err=err_aba):
                    log = run_sim(1e-3, reuse=False)
                    err.append(float(log.tracking_error.max()))
                    return 1e6 * log.wall_time / n_steps

                add(
                    "  same, ABA every step (no ddq reuse)",
                    1e-3,
                    _best(full_aba, args.repeats),
                    {"max_tracking_error_mm": 1e3 * max(err_aba)},
                )

    at_1khz = next(r for r in rows if r["control_dt_ms"] == 1.0)
    aba_row = next(r for r in rows if r["case"].startswith("bare ABA"))
    aba = aba_row["us_per_sim_step"]
    over_aba = at_1khz["us_per_sim_step"] / aba
    goal_rows = [{"name": "Panda simulation step, controller at 1 kHz / bare ABA step", "value": over_aba,
                   "reference": aba * 1e-6, "target": f"<= {TARGET_OVER_ABA:g}", "met": over_aba <= TARGET_OVER_ABA},
                  {"name": "Panda simulation step, controller at 1 kHz / bare ABA step (CPU time)",
                   "value": at_1khz["us_cpu"] / aba_row["us_cpu"], "target": f"<= {TARGET_OVER_ABA:g}",
                   "met": at_1khz["us_cpu"] / aba_row["us_cpu"] <= TARGET_OVER_ABA},
                  {"name": "Panda simulation step alone (ABA + integrate + log) / bare ABA step",
                   "value": rows[0]["us_per_sim_step"] / aba, "reference": aba * 1e-6, "target": None, "met": None}]
    result = {
        "benchmark": "robots simulation",
        "requirement": {
            "real_time_factor_at_1khz_control": REQUIRED_REAL_TIME_FACTOR,
            "measured": at_1khz["real_time_factor"],
            "met": at_1khz["real_time_factor"] >= REQUIRED_REAL_TIME_FACTOR,
        },
        "sim_dt_s": sim_dt,
        "simulated_seconds_per_run": args.duration,
        "repeats": args.repeats,
        "machine": {"python": platform.python_version(), "cpus": os.cpu_count(), "processor": platform.processor()},
        "load_average": os.getloadavg() if hasattr(os, "getloadavg") else None,
        "rows": rows,
        "goal_rows": goal_rows,
    }
    print(f"{'case':<48} {'ctrl dt':>8} {'µs/step':>9} {'× real time':>12} {'max err':>9}")
    for r in rows:
        dt = "-" if r["control_dt_ms"] is None else f"{r['control_dt_ms']:g} ms"
        us = next(r[key] for key in ("us_per_sim_step", "us_per_control_step", "us_per_set_plan") if r.get(key))
        rtf = "-" if r["real_time_factor"] is None else f"{r['real_time_factor']:.1f}"
        err = f"{r['max_tracking_error_mm']:.3f} mm" if "max_tracking_error_mm" in r else "-"
        print(f"{r['case']:<48} {dt:>8} {us:>9.1f} {rtf:>12} {err:>9}")
    switch = next(r for r in rows if "us_per_set_plan" in r)
    print(f"set_plan: {switch['over_replanning_period']:.1%} of the {period_steps} ms re-planning period, "
          f"{switch['in_control_steps']:.1f} controller steps")
    req = result["requirement"]
    print(
        f"speed goal of the simulator: >= {req['real_time_factor_at_1khz_control']:g}x real time with the controller "
        f"at 1 kHz: {'met' if req['met'] else 'NOT met'} ({req['measured']:.1f}x)"
    )
    print(f"speed goal of the step: a simulation step with the controller at 1 kHz takes {over_aba:.1f}x a bare ABA "
          f"step ({at_1khz['us_per_sim_step']:.1f} µs against {aba:.1f} µs, same run; target <= {TARGET_OVER_ABA:g}x): "
          f"{'met' if over_aba <= TARGET_OVER_ABA else 'NOT met'}; the simulation step alone: "
          f"{rows[0]['us_per_sim_step'] / aba:.1f}x; CPU time: {at_1khz['us_cpu'] / aba_row['us_cpu']:.1f}x "
          f"({at_1khz['us_cpu']:.1f} µs against {aba_row['us_cpu']:.1f} µs); load average {result['load_average']}")
    write_json(args.json, result, indent=2)
    update_bench(args.bench_json, "robots", goal_rows)
    print(f"wrote {args.json} and {args.bench_json}")
    return result


if __name__ == "__main__":
    main()
