"""The robot stack of the peg-in-hole example: every method's plan through franky, on franky-sim served in its own
process on loopback (``--robot franky-sim``) or on a real FR3 (``--robot-ip``), judged physically with the FR3's
limits checked. Imported from the scripts' own folder.
"""

from __future__ import annotations

import sys
import time

from robots.fr3 import FR3, check_plan
from robots.franka_sim import FrankySimServer, simulated_friction
from robots.limits import DEFAULT_COLLISION
from robots.peg import franka as franka_peg

#: The loopback address franky-sim serves on.
HOSTNAME = "127.0.0.1"


def run_on_franka(plans: dict, scene, *, mode: str = "impedance", robot_ip: str | None = None,
                  progress: bool = True) -> dict:
    """Every plan of ``plans`` ({seed: {method: CartesianPlan}}) on the robot stack.

    Returns ``{"evaluations": {method: [FrankaEvaluation per seed]}, "wall_time_s", "n_runs", "n_errors",
    "config"}``. With ``robot_ip`` the plans run on that robot (no contact log: its own wrench estimate is checked).
    """
    from tqdm import tqdm

    robot = FR3()
    evaluations: dict = {}
    start = time.perf_counter()
    n = sum(len(v) for v in plans.values())
    bar = tqdm(total=n, desc=f"franky ({mode})", unit="run", disable=not progress, file=sys.stderr)
    friction = simulated_friction() if robot_ip is None else None
    if robot_ip is not None:  # a real robot: one plan after the other, each after a joint motion to its start
        for seed in sorted(plans):
            for name, plan in plans[seed].items():
                e = franka_peg.evaluate_on_franka(None, plan, scene, robot, host=robot_ip, mode=mode)
                evaluations.setdefault(name, []).append(e)
                bar.update()
    else:
        first = plans[min(plans)]
        q_start = check_plan(robot, next(iter(first.values())), every=1000).q[0]
        with FrankySimServer(franka_peg.franky_world(scene, robot, q0=q_start), hostname=HOSTNAME) as server:
            for seed in sorted(plans):
                for name, plan in plans[seed].items():
                    e = franka_peg.evaluate_on_franka(server, plan, scene, robot, mode=mode, friction=friction)
                    evaluations.setdefault(name, []).append(e)
                    bar.update()
    bar.close()
    n_errors = sum(e.error is not None for v in evaluations.values() for e in v)
    return {"evaluations": evaluations, "wall_time_s": time.perf_counter() - start, "n_runs": n,
            "n_errors": n_errors,
            "config": {"robot": "franky-sim (FR3, MuJoCo, 1 kHz wall clock)" if robot_ip is None else "FR3",
                       "mode": mode, "host": HOSTNAME if robot_ip is None else robot_ip,
                       "collision": DEFAULT_COLLISION.to_dict(), "friction_compensation": friction is not None}}


def table_markdown(metrics: dict) -> str:
    """The robot stack's table of a metrics.json (per method: the three judges' insertion rates and their
    agreement, jam, box contact, would-stop rate and first reason, median peak force and tracking error)."""
    cfg = metrics["config"]["franka"]
    lines = [f"{metrics['n_seeds']} seeds, {cfg['mode']} mode on {cfg['robot']}: {cfg['n_runs']} runs in "
             f"{cfg['wall_time_s']:.0f} s, {cfg['n_communication_errors']} communication errors.", "",
             "| method | kinematic | MuJoCo plant | franky-sim | agree (kin.) | agree (MuJoCo) | jam | box "
             "| would stop "
             "| first reason | peak N | tracking mm |", "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, f in metrics["franka"].items():
        mujoco = metrics.get("physical", {}).get(name, {}).get("insertion_rate")
        reasons = f["would_stop_reasons"]
        lines.append(" | ".join([
            f"| {name}", f"{metrics['summary'][name]['success_rate']:.0%}",
            "-" if mujoco is None else f"{mujoco:.0%}", f"{f['insertion_rate']:.0%}",
            f"{f['agreement_kinematic']:.0%}",
            f"{f['agreement_mujoco']:.0%}" if "agreement_mujoco" in f else "-", f"{f['jam_rate']:.0%}",
            f"{f['collision_rate']:.0%}", f"{f['would_stop_rate']:.0%}",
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
