"""Speed of the physical (MuJoCo) simulation: plant + controller per 1 ms step against a bare ``mj_step``.

Two motions on the MuJoCo plant of the peg-in-hole scene without its box (robot, table, a bore of 0.5 mm clearance
with a 2 mm chamfer), at the plant's default 0.5 ms time step (two ``mj_step`` per 1 ms control step) and at 1 ms
(one):

- ``free``: a 1.5 s minimum-jerk motion from the demonstration start towards the hole, no contact;
- ``insertion``: 1.5 s down into the bore from 3 cm above its rim, 1 mm off its axis, so the peg meets the chamfer
  and slides down the bore (contact with the chamfer, then the peg inside the bore's boxes: MuJoCo tests the peg
  against every box whose bounding box it overlaps on every step, contact or not).

Per motion: ``robots.simulate(..., plant=...)`` (the operational-space controller, the plant, the contact log, the
simulation log) in µs per 1 ms step and as a real-time factor; and, in the same run, the reference: the bare
``mj_step`` calls of a control period on the same model at the logged states with the logged torques (the same
contacts, nothing else; the cost of setting the state is timed apart and subtracted). The issue's goals: plant +
controller <= 3x the bare step, and >= 20x real time. Each row is the best of ``--repeats``. BLAS on one thread.
On a loaded machine the CPU-time columns (thread CPU seconds; the plant + controller column includes the run's
plan sampling and log, an upper bound) are the ones to compare.

Usage: python examples/bench_contact.py [--repeats 5] [--json bench_contact.json]
"""

from __future__ import annotations

import argparse
import itertools
import os
import platform
import time
from pathlib import Path

import numpy as np
from _cli import check_outputs, positive_int, write_json
from threadpoolctl import threadpool_limits

import robots
import robots.peg.task
from robots.peg import task
from robots.physics import ContactModel, MujocoPlant, plant_controller

GOAL_RATIO = 3.0
GOAL_REAL_TIME = 20.0


def _bare(plant: MujocoPlant, log: robots.SimulationLog, clock=time.perf_counter) -> float:
    """Seconds of bare mj_step calls (a control period's worth each) at ``log``'s states with its torques (the same
    contacts), less the cost of setting the state (timed separately)."""
    import mujoco

    m, d = plant.model, plant.new_data()
    sub = int(round(log.control_dt / m.opt.timestep))
    qpos, qvel, qfrc, step = d.qpos, d.qvel, d.qfrc_applied, mujoco.mj_step
    states = list(zip(log.q[:-1], log.dq[:-1], log.tau[:-1]))
    start = clock()
    for q, dq, tau in states:
        qpos[:7], qvel[:7], qfrc[:7] = q, dq, tau
        step(m, d, sub)
    total = clock() - start
    start = clock()
    for q, dq, tau in states:
        qpos[:7], qvel[:7], qfrc[:7] = q, dq, tau
    return total - (clock() - start)


def _simulate_cpu(panda, plan, q0, plant) -> tuple[robots.SimulationLog, float]:
    """A run and its CPU seconds (the whole ``simulate`` call but the controller's construction: the plan's sampling
    and the log included, so an upper bound)."""
    controller = plant_controller(panda, plant)
    start = time.thread_time()
    log = robots.simulate(panda, plan, controller, q0=q0, plant=plant)
    return log, time.thread_time() - start


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=positive_int, default=5, help="runs per row (the best is kept)")
    parser.add_argument("--json", type=Path, default=Path("bench_contact.json"), help="where to write the results")
    args = parser.parse_args(argv)
    check_outputs(parser, files={"--json": args.json})

    panda = robots.Panda()
    scene = task.new_situation_scene(obstacle_xy=None)  # the free motion passes where the box would stand
    plants = {5e-4: MujocoPlant(panda, scene), 1e-3: MujocoPlant(panda, scene, contact=ContactModel(timestep=1e-3))}
    above = task.rim(scene) + [0.001, 0.0, 0.03]
    motions = {
        "free": (robots.CartesianPlan.minimum_jerk(robots.peg.task.START_POSITION, [0.55, 0.25, 0.33], 1.5,
                                                   stiffness=400.0), None),
        "insertion": (robots.CartesianPlan.minimum_jerk(above, above - [0.0, 0.0, 0.08], 1.5, stiffness=400.0),
                      panda.inverse_kinematics(above, panda.vertical_rotation, panda.q_home)),
    }
    rows = []
    with threadpool_limits(1):
        for (name, (plan, q0)), (dt, plant) in itertools.product(motions.items(), plants.items()):
            runs = [_simulate_cpu(panda, plan, q0, plant) for _ in range(args.repeats)]
            log = min((g for g, _ in runs), key=lambda g: g.wall_time)
            n = len(log.t) - 1
            bare = min(_bare(plant, log) for _ in range(args.repeats))
            bare_cpu = min(_bare(plant, log, time.thread_time) for _ in range(args.repeats))
            us, us_bare = 1e6 * log.wall_time / n, 1e6 * bare / n
            us_cpu, us_bare_cpu = 1e6 * min(c for _, c in runs) / n, 1e6 * bare_cpu / n
            rows.append({"motion": name, "timestep_ms": 1e3 * dt, "steps": n, "us_per_step": us,
                         "bare_mj_step_us": us_bare, "us_cpu_per_step": us_cpu, "bare_mj_step_us_cpu": us_bare_cpu,
                         "ratio_to_bare_cpu": us_cpu / us_bare_cpu,
                         "ratio_to_bare": us / us_bare, "real_time_factor": 1e-3 / (us * 1e-6),
                         "contact_steps": int(np.count_nonzero(log.contacts.n_contacts)),
                         "max_contacts": int(log.contacts.n_contacts.max())})
    print(f"{'motion':<10} {'dt ms':>5} {'µs/step':>8} {'bare mj_step µs':>16} {'ratio':>6} {'× real time':>12} "
          f"{'contact steps':>14} {'CPU µs/step':>12} {'bare CPU µs':>12} {'CPU ratio':>10}")
    for r in rows:
        print(f"{r['motion']:<10} {r['timestep_ms']:>5.2f} {r['us_per_step']:>8.1f} {r['bare_mj_step_us']:>16.1f} "
              f"{r['ratio_to_bare']:>6.2f} "
              f"{r['real_time_factor']:>12.1f} {r['contact_steps']:>8}/{r['steps']} {r['us_cpu_per_step']:>12.1f} "
              f"{r['bare_mj_step_us_cpu']:>12.1f} {r['ratio_to_bare_cpu']:>10.2f}")
    print(f"goals: ratio <= {GOAL_RATIO}, >= {GOAL_REAL_TIME}x real time; load average {os.getloadavg()[0]:.1f}")
    result = {"rows": rows, "goals": {"ratio_to_bare": GOAL_RATIO, "real_time_factor": GOAL_REAL_TIME},
              "machine": {"processor": platform.processor(), "cpu_count": os.cpu_count(),
                          "load_average": list(os.getloadavg())}}
    write_json(args.json, result, indent=2)
    print(f"wrote {args.json}")
    return result


if __name__ == "__main__":
    main()
