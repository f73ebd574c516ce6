"""The peg-in-hole task on the robot stack: a reproduction run through franky on franky-sim's scene, judged physically
and checked against the FR3's limits (the task on top of :mod:`robots.franka`, as :mod:`robots.peg.judge` is on top of
the MuJoCo plant).

:func:`franky_world` is the server's world of a scene (table, box, pedestal, the bore of the contact plant),
:func:`evaluate_on_franka` one plan on it: on franky-sim the arm is put at rest at the plan's first configuration
(the side channel's ``reset``: no run inherits the last one's state); on a real robot it lifts the peg straight up
(out of the last run's bore) and drives there. The plan runs for its duration plus
:data:`robots.peg.judge.SETTLE`, the judge and the force
metrics of :mod:`robots.contact` read the log and its contacts, and :func:`robots.limits.would_stop` says whether a
real FR3 would have stopped. A communication error of the protocol (the shared machine pre-empting the 1 kHz loop)
is reported, not raised: ``error`` holds it, the verdict is then that of the log so far.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np

from ..contact import ContactLog
from ..fr3 import FR3, check_plan
from ..franka import FrankaRunError, run_plan
from ..franka_sim import FrankySimError, FrankySimServer, SimWorld, world_boxes
from ..limits import DEFAULT_COLLISION, CollisionThresholds, stop_summary, would_stop
from ..physics import Bore, ContactModel
from ..plan import CartesianPlan
from ..scene import PegInHoleScene
from .judge import SETTLE, PhysicalEvaluation, finite_median, summarise_physical, verdict_of_log
from .task import INSERT_DEPTH

__all__ = ["FrankaEvaluation", "franky_world", "evaluate_on_franka", "summarise_franka", "evaluate_batch"]


def franky_world(scene: PegInHoleScene, robot: FR3, bore: Bore = Bore(), friction: float | None = None,
                 q0=None, contact: ContactModel = ContactModel()) -> SimWorld:
    """franky-sim's world of ``scene``: the robot's peg, the initial configuration ``q0`` (default
    ``robot.q_home``; in the new situation the Hand there touches the box: start at a plan's first configuration),
    the scene's boxes and the bore, with the contact plant's contact model (``contact``: its time step, solver
    parameters and friction, unless ``friction`` is given)."""
    q0 = robot.q_home if q0 is None else robot.check_configuration(q0, "q0")
    friction = contact.friction if friction is None else float(friction)
    return SimWorld(robot.peg_length, robot.peg_radius, robot.peg_mass, tuple(float(v) for v in q0),
                    tuple(world_boxes(scene, bore, robot.peg_radius)), friction, contact.timestep, contact.solref,
                    contact.solimp, contact.iterations)


@dataclass(eq=False)
class FrankaEvaluation(PhysicalEvaluation):
    """One reproduction through franky: the physical verdict and forces of :class:`robots.peg.judge.
    PhysicalEvaluation` (``would_stop`` with the torques the robot was commanded and the collision thresholds the
    runner set), and what the run adds: ``error``, the run's communication error (or None), ``max_tracking_error_m``
    and ``cycle_p99_us`` (the callback's work per cycle, µs).
    """

    error: str | None = None
    max_tracking_error_m: float | None = None
    cycle_p99_us: float | None = None
    connection_attempts: int = 1

    def to_dict(self) -> dict:
        """The numbers as a JSON-ready dict (numpy values as Python ones; without the log)."""
        out = super().to_dict()
        out.update(error=self.error, max_tracking_error_m=self.max_tracking_error_m, cycle_p99_us=self.cycle_p99_us,
                   connection_attempts=self.connection_attempts)
        return _plain(out)


def _plain(value):
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, (np.ndarray, np.generic)):
        return value.tolist()
    return value


def evaluate_on_franka(server, plan: CartesianPlan, scene: PegInHoleScene, robot: FR3 | None = None, *,
                       host: str | None = None, bore: Bore = Bore(), mode: str = "impedance",
                       depth: float = INSERT_DEPTH, settle: float = SETTLE,
                       collision: CollisionThresholds = DEFAULT_COLLISION, keep_log: bool = False,
                       retract: float = 0.12, **options) -> FrankaEvaluation:
    """Run ``plan`` on franky-sim's scene through franky and judge it physically.

    Parameters
    ----------
    server : robots.franka_sim.FrankySimServer or None
        Serving :func:`franky_world` of ``scene`` (started by the caller; reused across runs). None: a real robot at
        ``host`` (no contact log: the judge reads the tip alone, ``would_stop`` the robot's own wrench estimate).
    plan : CartesianPlan
    scene : PegInHoleScene
    robot : FR3, optional
    host : str, optional
        A real robot's address (with ``server=None``).
    bore : Bore
        The server's bore (its radius enters the judge).
    mode : {"impedance", "torque"}
    depth, settle : float
        The planned depth below the rim (m) and the seconds held after the plan.
    collision : CollisionThresholds
    keep_log : bool
    retract : float, default 0.12
        m straight up before the approach to the plan's start (the last run's peg out of the bore).
    options
        Passed to :func:`robots.franka.run_plan` (``friction``, ``gains_time_constant``, ...).
    """
    robot = FR3() if robot is None else robot
    check = check_plan(robot, plan, every=10)
    check.raise_for_reasons()
    if server is not None:
        server.reset(check.q[0])  # between runs the simulated arm starts where the plan does (at rest)
        host = server.host
    elif host is None:
        raise ValueError("give server= (franky-sim) or host= (a robot's address)")
    error = None
    try:
        run = run_plan(host, plan, robot, mode=mode, server=server, hold=settle, collision=collision,
                       retract=retract if server is None else 0.0, **options)
        log, stop, p99 = run.log, run.would_stop, run.timing.get("p99_us")
    except FrankaRunError as exc:
        if exc.log is None:
            raise
        log, error, p99 = exc.log, f"{type(exc).__name__}: {exc}", None
        stop = would_stop(log, robot, collision=collision)
    contacts = log.contacts
    if contacts is None:  # a real robot: no contact log
        contacts = ContactLog(log.t, {}, {}, np.zeros(len(log.t)), np.zeros(len(log.t), dtype=int))
    return verdict_of_log(replace(log, contacts=contacts), scene, robot.peg_radius + bore.clearance, depth,
                          keep_log, robot=robot, cls=FrankaEvaluation, would_stop=stop_summary(stop), error=error,
                          max_tracking_error_m=float(np.max(log.tracking_error)), cycle_p99_us=p99)


def summarise_franka(evaluations, kinematic_success=None, mujoco_inserted=None) -> dict:
    """Rates and medians of one method's franky runs over seeds (:func:`robots.peg.judge.summarise_physical`'s),
    the communication errors and tracking, and the agreement with the other judges."""
    rs = list(evaluations)
    if not rs:
        raise ValueError("evaluations is empty, expected at least one FrankaEvaluation")
    out = summarise_physical(rs)
    out["error_rate"] = float(np.mean([r.error is not None for r in rs]))
    out["median_max_tracking_error_m"] = finite_median([r.max_tracking_error_m for r in rs])
    out["connection_retries"] = int(sum(r.connection_attempts - 1 for r in rs))
    for key, other in (("agreement_kinematic", kinematic_success), ("agreement_mujoco", mujoco_inserted)):
        if other is not None:
            other = [bool(v) for v in other]
            if len(other) != len(rs):
                raise ValueError(f"{key}: {len(other)} verdicts for {len(rs)} evaluations")
            out[key] = float(np.mean([a == r.inserted for a, r in zip(other, rs)]))
    return out


def evaluate_batch(world: SimWorld, runs, scene: PegInHoleScene, *, hostname: str, mode: str = "impedance",
                   pacing: str = "lockstep", attempts: int = 3, **options) -> list:
    """Every ``(key, plan)`` of ``runs`` on one franky-sim server of ``world`` at ``hostname`` (started and closed
    here), one after the other: ``[(key, FrankaEvaluation)]``. Picklable, so batches run in parallel processes, each
    with its own server on its own loopback address. ``options`` go to :func:`evaluate_on_franka`.

    A run that ends before it moved (a :class:`robots.franka.FrankaRunError` without a log: a failed connection,
    e.g. libfranka's "TCP connection got interrupted" on the loaded machine, or a refused preparation) is tried
    again, ``attempts`` times in all; the tries are counted in ``FrankaEvaluation.connection_attempts``. A run that
    never gets going is recorded as not inserted, with its ``error``: one lost run never loses the batch.
    """
    out = []
    server = FrankySimServer(world, hostname=hostname, pacing=pacing).start()
    try:
        for key, plan in runs:
            attempt = 0
            while True:
                attempt += 1
                try:
                    e = evaluate_on_franka(server, plan, scene, mode=mode, **options)
                    break
                except (FrankaRunError, FrankySimError) as exc:  # ended before it moved (no log), or the server
                    e = _not_run(exc)
                    if attempt >= attempts:
                        break
                    if not server.alive():  # a server that died is started again
                        server.close()
                        server = FrankySimServer(world, hostname=hostname, pacing=pacing).start()
                    time.sleep(1.0)
            e.connection_attempts = attempt
            out.append((key, e))
    finally:
        server.close()
    return out


def _not_run(exc: Exception) -> FrankaEvaluation:
    """The record of a run that never connected: no verdict but "not inserted", its error kept."""
    nan = float("nan")
    return FrankaEvaluation(False, False, False, nan, nan, nan, nan, nan, nan, nan, None,
                            [f"not run: {exc}"], error=f"{type(exc).__name__}: {exc}", max_tracking_error_m=nan)
