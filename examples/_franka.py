"""The robot stack of the peg-in-hole example: every method's plan through franky, on franky-sim served in its own
process on loopback (``--robot franky-sim``) or on a real FR3 (``--robot-ip``), judged physically with the FR3's
limits checked. Imported from the scripts' own folder.
"""

from __future__ import annotations

import os
import sys
import time

from robots.fr3 import FR3, check_plan
from robots.franka_sim import simulated_friction
from robots.limits import DEFAULT_COLLISION
from robots.peg import franka as franka_peg

#: Runs per franky-sim server (a batch): small enough for the progress bar, large enough that the server's start
#: (about 2 s) stays a small part of it.
BATCH = 10


def hostnames(n: int) -> list[str]:
    """``n`` loopback addresses for this process's servers (libfranka's port is fixed: one address per server; the
    process id keeps two runs of the example on one machine apart)."""
    base = os.getpid() % 250
    return [f"127.1.{base}.{j + 1}" for j in range(n)]


def run_on_franka(plans: dict, scene, *, mode: str = "impedance", robot_ip: str | None = None,
                  progress: bool = True, jobs: int = 2, pacing: str = "lockstep") -> dict:
    """Every plan of ``plans`` ({seed: {method: CartesianPlan}}) on the robot stack.

    On franky-sim the runs go in batches of :data:`BATCH` to ``jobs`` processes, each batch on its own server
    (``pacing``: ``"lockstep"`` steps the simulator once per answered state, so the result does not depend on the
    machine's load and the runs go as fast as the processes allow; ``"realtime"`` is franky-sim's wall clock).
    Returns ``{"evaluations": {method: [FrankaEvaluation per seed]}, "wall_time_s", "n_runs", "n_errors",
    "config"}``. With ``robot_ip`` the plans run on that robot, one after the other (no contact log: its own wrench
    estimate is checked).
    """
    from joblib import Parallel, delayed
    from tqdm import tqdm

    robot = FR3()
    start = time.perf_counter()
    keys = [(seed, name) for seed in sorted(plans) for name in plans[seed]]
    bar = tqdm(total=len(keys), desc=f"franky ({mode})", unit="run", disable=not progress, file=sys.stderr)
    friction = simulated_friction() if robot_ip is None else None
    results = {}
    if robot_ip is not None:  # a real robot: one plan after the other, each after a joint motion to its start
        for seed, name in keys:
            results[seed, name] = franka_peg.evaluate_on_franka(None, plans[seed][name], scene, robot, host=robot_ip,
                                                                mode=mode)
            bar.update()
    else:
        first = plans[min(plans)]
        q_start = check_plan(robot, next(iter(first.values())), every=1000).q[0]
        world = franka_peg.franky_world(scene, robot, q0=q_start)
        batches = [keys[i:i + BATCH] for i in range(0, len(keys), BATCH)]
        hosts = hostnames(len(batches))  # one address per batch: a batch's server never meets another's
        work = Parallel(n_jobs=min(jobs, len(batches)), return_as="generator_unordered")(
            delayed(franka_peg.evaluate_batch)(world, [(k, plans[k[0]][k[1]]) for k in batch], scene, hostname=host,
                                               mode=mode, pacing=pacing, friction=friction)
            for batch, host in zip(batches, hosts))
        for done in work:
            results.update(dict(done))
            bar.update(len(done))
    bar.close()
    evaluations: dict = {}
    for seed, name in keys:
        evaluations.setdefault(name, []).append(results[seed, name])
    n_errors = sum(e.error is not None for v in evaluations.values() for e in v)
    retries = sum(e.connection_attempts - 1 for v in evaluations.values() for e in v)
    robot_name = f"franky-sim (FR3, MuJoCo, 1 kHz, {pacing})" if robot_ip is None else "FR3"
    return {"evaluations": evaluations, "wall_time_s": time.perf_counter() - start, "n_runs": len(keys),
            "n_errors": n_errors, "n_connection_retries": retries,
            "config": {"robot": robot_name, "mode": mode, "host": "loopback" if robot_ip is None else robot_ip,
                       "pacing": pacing if robot_ip is None else None, "jobs": jobs if robot_ip is None else 1,
                       "collision": DEFAULT_COLLISION.to_dict(), "friction_compensation": friction is not None}}


def table_markdown(metrics: dict) -> str:
    """The robot stack's table of a metrics.json (per method: the three judges' insertion rates and their
    agreement, jam, box contact, how often a real arm would have stopped on the MuJoCo plant (a Panda) and on
    franky-sim (an FR3) and the first reason, median peak force and tracking error)."""
    cfg = metrics["config"]["franka"]
    lines = [f"{metrics['n_seeds']} seeds, {cfg['mode']} mode on {cfg['robot']}: {cfg['n_runs']} runs in "
             f"{cfg['wall_time_s']:.0f} s ({cfg.get('jobs', 1)} servers), {cfg['n_communication_errors']} "
             "communication errors.", "",
             "| method | kinematic | MuJoCo plant | franky-sim | agree (kin.) | agree (MuJoCo) | jam | box "
             "| would stop (plant) | would stop (franky-sim) | first reason | peak N | tracking mm |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, f in metrics["franka"].items():
        physical = metrics.get("physical", {}).get(name, {})
        mujoco, plant_stop = physical.get("insertion_rate"), physical.get("would_stop_rate")
        reasons = f["would_stop_reasons"]
        lines.append(" | ".join([
            f"| {name}", f"{metrics['summary'][name]['success_rate']:.0%}",
            "-" if mujoco is None else f"{mujoco:.0%}", f"{f['insertion_rate']:.0%}",
            f"{f['agreement_kinematic']:.0%}",
            f"{f['agreement_mujoco']:.0%}" if "agreement_mujoco" in f else "-", f"{f['jam_rate']:.0%}",
            f"{f['collision_rate']:.0%}", "-" if plant_stop is None else f"{plant_stop:.0%}",
            f"{f['would_stop_rate']:.0%}",
            max(reasons, key=reasons.get) if reasons else "-", f"{f['median_peak_force_N']:.0f}",
            f"{1000 * f['median_max_tracking_error_m']:.1f} |"]))
    return "\n".join(lines) + "\n"


def plain(value):
    """``value`` with numpy arrays and scalars as Python lists and numbers (JSON-ready), recursively."""
    import numpy as np

    if isinstance(value, dict):
        return {k: plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    if isinstance(value, (np.ndarray, np.generic)):
        return value.tolist()
    return value
