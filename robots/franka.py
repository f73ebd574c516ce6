"""A plan on a Franka's own control stack: :func:`run_plan` executes a :class:`~robots.CartesianPlan` through franky
(libfranka's protocol) on any host that speaks it: franky-sim (:mod:`robots.franka_sim`) or a robot's address.

Two modes, both driven from franky's motion callback, which libfranka's control thread calls once per 1 ms cycle
with the robot state and the motion's own clock (so the plan is indexed by exact cycle, never by wall time):

- ``"impedance"``: franky's ``CartesianImpedanceTrackingMotion``. Each cycle sets the reference of the next one
  (pose, the plan's velocity as twist feed-forward, and its feed-forward acceleration ``[u*; α*]`` as
  ``target_acceleration``, which franky turns into the inertial wrench ``Λ₆(q) [u*; α*]`` with the robot's own
  model at the measured configuration: the 6-D task inertia, whose translational block is what a held orientation
  meets), and at each plan interval the gains. franky's law is then
  ``τ = Jᵀ(K (x* − x) + D (ẋ* − ẋ) + Λ₆(q) ẍ*) + C(q, q̇) q̇ + τ_f(q̇)`` (gravity is the robot's). Without inertia
  decoupling the free-space lag of a compliant arm is the unmodelled remainder over the stiffness; on franky-sim it
  is the joints' dry friction. franky compensates it on the measured speed, ``τ_f = c tanh(q̇ / ε)``
  (:data:`FRICTION_VELOCITY_EPSILON`), which is nothing at rest: a joint the plan starts sticks until the spring
  has built ``c`` (the break-away lag). With ``friction`` given, each cycle adds what the plan's joint speeds
  ``q̇*`` (along its inverse kinematics) call for and the measured ones do not yet deliver,
  ``τ_b = s c clip(s (tanh(q̇* / ε) − tanh(q̇ / ε)), 0, 1)`` with ``s = sign(q̇*)``, as a force through the reference:
  ``p* + K_t⁻¹ (J_vᵀ)⁺ τ_b`` (:class:`Breakaway`).
  franky takes a symmetric 6 × 6 stiffness in N/m and N m/rad; the plan's is an acceleration stiffness ``K_p``
  (1/s²), which the robot turns into ``Λ(q) K_p`` N/m under operational-space control: that product is not
  symmetric. :func:`project_gains` takes ``Λ(q)`` along the plan's inverse kinematics, projects ``Λ K_p`` onto
  franky's shape (``"inertia"``, the default: ``Λ^½ sym(K_p) Λ^½``, the formula of :mod:`robots.export`; the
  plain symmetric part with its negative eigenvalues clipped, ``"symmetric"``; or the base-frame diagonal,
  ``"diagonal"``) and reports the loss (the largest relative error, spectral norm, and the force the difference
  misplaces at the run's tracking errors). The damping (the same projection of ``Λ K_d``) is passed explicitly.
  franky smooths the gains it is given with a first-order filter of ``gains_time_constant`` (0.1 s by default); the
  runner sets it to one plan interval unless told otherwise, and :func:`gain_lag` reports what the smoothing costs
  (the largest deviation of the filtered from the planned stiffness, relative).
- ``"torque"``: the project's :class:`~robots.OperationalSpaceController` on the FR3 model, its torque minus the
  model's gravity (the robot adds its own) through ``SimpleTorqueMotion``, whose watchdog ends the motion when no
  torque arrives within ``signal_timeout``. Here the full stiffness acts as planned. The callback's Python work is
  measured (``FrankaRun.timing``): whether a Python thread holds 1 kHz on this machine.

The run's log is today's :class:`~robots.SimulationLog` (one row per control cycle), so every judge works on it,
with ``contacts`` read from franky-sim's MuJoCo world when a :class:`robots.franka_sim.FrankySimServer` is given.
:func:`robots.limits.would_stop` checks it against the FR3's limits and the collision thresholds the runner set.

Faults end in bounded time with the log so far (``error.log``): no server (:class:`FrankaConnectionError` after
``connect_timeout``), a server that dies or a protocol error mid-motion (:class:`FrankaMotionError`: libfranka's own
exception, or no control cycle for ``stall_timeout``), a reference stream that stops (:class:`ReferenceStreamError`:
franky's watchdog in torque mode, the runner's in impedance mode), a plan outside the reach or the joint limits
(:class:`robots.fr3.PlanLimitError`, before connecting).
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from .contact import ContactLog
from .controller import OperationalSpaceController
from .fr3 import FR3, PlanCheck, check_plan
from .limits import DEFAULT_COLLISION, CollisionThresholds, StopEvent, would_stop
from .plan import CartesianPlan
from .simulation import Push, SimulationLog

__all__ = ["run_plan", "connect", "FrankaRun", "ImpedanceCycle", "TorqueCycle", "CycleFeed", "warm_up", "Breakaway",
           "breakaway",
           "FrankaRunError",
           "FrankaConnectionError", "FrankaMotionError",
           "ReferenceStreamError", "project_gains", "GainProjection", "gain_lag", "misplaced_force",
           "ROTATIONAL_STIFFNESS", "CONTROL_DT", "FRICTION_VELOCITY_EPSILON"]

#: The Franka control period, s.
CONTROL_DT = 1e-3
#: Rotational stiffness of a position plan's orientation task in impedance mode, N m/rad.
ROTATIONAL_STIFFNESS = 60.0
#: rad/s: the joint speed over which franky's Coulomb compensation ``c tanh(q̇ / ε)`` reaches its full value. franky's
#: default (0.03) leaves most of the dry friction uncompensated while a joint starts or turns slowly (at 0.01 rad/s,
#: 32 %), which a compliant arm meets as a lag of about ``c / (Jᵀ K J)``: 4.7 mm on the 3 s plan of the tests. A
#: sharp sign compensates a moving joint fully; at rest (q̇ = 0) it adds nothing, so it cannot drive a held arm.
FRICTION_VELOCITY_EPSILON = 3e-3
#: Wall-clock seconds the approach to a plan's start may take (a lockstep simulator on a loaded machine runs slower
#: than real time: the approach of a few seconds took more than 30 s there).
APPROACH_TIMEOUT_S = 120.0


class FrankaRunError(RuntimeError):
    """A run on the robot stack ended early. ``log`` holds the cycles until then (or None), ``time`` the plan time."""

    def __init__(self, message: str, log: SimulationLog | None = None, time: float | None = None, run=None):
        super().__init__(message)
        self.log, self.time, self.run = log, time, run


class FrankaConnectionError(FrankaRunError):
    """No robot answered at the address within the timeout."""


class FrankaMotionError(FrankaRunError):
    """The motion stopped: the robot reported an error, or the connection was lost mid-motion."""


class ReferenceStreamError(FrankaRunError):
    """The reference (or torque) stream stopped while the robot was in motion; a watchdog ended the motion."""


# ---------------------------------------------------------------------------------------------------- the gains
@dataclass(frozen=True)
class GainProjection:
    """The plan's physical gains and franky's shape of them, per plan interval.

    Attributes
    ----------
    stiffness, damping : numpy.ndarray, shape (T, 6, 6)
        What franky is given (N/m, N m/rad; N s/m, N m s/rad): symmetric, positive semi-definite.
    full_stiffness : numpy.ndarray, shape (T, 3, 3)
        ``Λ(q) K_p``, N/m (a position plan; the translational block of a pose plan).
    relative_error : numpy.ndarray, shape (T,)
        ``‖K_full − K_franky‖₂ / ‖K_full‖₂`` of the translational block.
    method : str
    """

    stiffness: np.ndarray
    damping: np.ndarray
    full_stiffness: np.ndarray
    relative_error: np.ndarray
    method: str

    @property
    def max_relative_error(self) -> float:
        return float(np.max(self.relative_error))


def _symmetric_psd(A: np.ndarray) -> np.ndarray:
    """The symmetric part with its eigenvalues clipped at 1e-9 of the largest (franky's check is exact)."""
    S = 0.5 * (A + np.swapaxes(A, -1, -2))
    w, V = np.linalg.eigh(S)
    floor = 1e-9 * np.max(np.abs(w), axis=-1, keepdims=True)
    out = (V * np.maximum(w, floor)[..., None, :]) @ np.swapaxes(V, -1, -2)
    return 0.5 * (out + np.swapaxes(out, -1, -2))


def project_gains(robot: FR3, plan: CartesianPlan, q_path: np.ndarray, method: str = "inertia",
                  rotational_stiffness: float = ROTATIONAL_STIFFNESS) -> GainProjection:
    """Project the plan's gains onto franky's shape (see the module notes).

    Parameters
    ----------
    robot : FR3
    plan : CartesianPlan
    q_path : numpy.ndarray, shape (T+1, 7)
        The configuration at each plan sample (:func:`robots.fr3.check_plan`'s ``q``).
    method : {"inertia", "symmetric", "diagonal"}
        ``"inertia"`` (default): ``Λ^½ sym(K_p) Λ^½``, congruent to ``sym(K_p)`` (positive definite when it is),
        with the closed loop ``ë + Λ⁻¹ K e = 0`` similar to ``ë + sym(K_p) e = 0`` (equal to the plan's when ``K_p`` is
        symmetric and commutes with Λ); ``"symmetric"``:
        ``sym₊(Λ K_p)``, which loses a whole direction when Λ is anisotropic and ``K_p`` coupled (its symmetric
        part is then indefinite); ``"diagonal"``: the base-frame diagonal of ``Λ K_p``.
    rotational_stiffness : float
        N m/rad, for a position plan (critically damped for a unit inertia).

    Returns
    -------
    GainProjection
    """
    if method not in ("inertia", "symmetric", "diagonal"):
        raise ValueError(f"method must be 'inertia', 'symmetric' or 'diagonal', got {method!r}")
    T = plan.n_steps
    q_path = np.asarray(q_path, float)
    if q_path.shape != (T + 1, 7):
        raise ValueError(f"q_path has shape {q_path.shape}, expected ({T + 1}, 7)")
    lam = robot.translational_inertias(q_path[:-1])  # Λ at each interval's start, (T, 3, 3)
    Kp, Kd = plan.stiffness, plan.damping
    K6 = np.zeros((T, 6, 6))
    D6 = np.zeros((T, 6, 6))
    if plan.has_orientation:
        full6 = np.zeros((T, 6, 6))
        full6[:, :3, :3] = lam
        full6[:, 3:, 3:] = np.eye(3) * 0.01  # a nominal rotational inertia (kg m²) for the rotational block
        Kfull, Dfull = full6 @ Kp, full6 @ Kd
    else:
        Kfull, Dfull = np.zeros((T, 6, 6)), np.zeros((T, 6, 6))
        Kfull[:, :3, :3], Dfull[:, :3, :3] = lam @ Kp, lam @ Kd
        Kfull[:, 3:, 3:] = rotational_stiffness * np.eye(3)
        Dfull[:, 3:, 3:] = 2.0 * np.sqrt(rotational_stiffness) * np.eye(3)  # critical for a unit inertia
    if method == "inertia":  # Λ^½ sym₊(K_p) Λ^½: congruent to sym(K_p), so positive definite when it is
        w, V = np.linalg.eigh(lam)
        half = (V * np.sqrt(w)[:, None, :]) @ np.swapaxes(V, 1, 2)
        K6[:], D6[:] = _symmetric_psd(Kfull), _symmetric_psd(Dfull)
        K6[:, :3, :3] = _symmetric_psd(half @ _symmetric_psd(Kp[:, :3, :3]) @ half)
        D6[:, :3, :3] = _symmetric_psd(half @ _symmetric_psd(Kd[:, :3, :3]) @ half)
    elif method == "symmetric":
        K6[:], D6[:] = _symmetric_psd(Kfull), _symmetric_psd(Dfull)
    else:
        idx = np.arange(6)
        K6[:, idx, idx] = np.maximum(np.diagonal(Kfull, axis1=1, axis2=2), 0.0)
        D6[:, idx, idx] = np.maximum(np.diagonal(Dfull, axis1=1, axis2=2), 0.0)
    full3 = Kfull[:, :3, :3]
    err = np.linalg.norm(full3 - K6[:, :3, :3], ord=2, axis=(1, 2)) / np.linalg.norm(full3, ord=2, axis=(1, 2))
    return GainProjection(K6, D6, full3.copy(), err, method)


def misplaced_force(projection: GainProjection, log: SimulationLog, plan: CartesianPlan) -> np.ndarray:
    """``|(K_full − K_franky)(p − p*)|`` at each logged cycle, N: the force the projection misplaces at the run's
    tracking errors."""
    seg = plan.sample(log.t).segment
    diff = projection.full_stiffness[seg] - projection.stiffness[seg, :3, :3]
    return np.linalg.norm(np.einsum("nij,nj->ni", diff, log.tool_position - log.reference), axis=1)


def gain_lag(projection: GainProjection, plan: CartesianPlan, time_constant: float, dt: float = CONTROL_DT) -> float:
    """The largest relative deviation of franky's filtered stiffness from the planned one (``gains_time_constant``
    ``time_constant``, exact exponential smoothing per cycle): what the smoothing costs."""
    if time_constant <= 0:
        return 0.0
    t = plan.times[0] + dt * np.arange(int(round(plan.duration / dt)) + 1)
    target = projection.stiffness[plan.sample(t).segment][:, :3, :3]
    alpha = 1.0 - np.exp(-dt / time_constant)
    filtered = np.empty_like(target)
    filtered[0] = target[0]
    for k in range(1, len(t)):  # the filter's recursion (cheap); the norms below in one batch
        filtered[k] = filtered[k - 1] + alpha * (target[k] - filtered[k - 1])
    deviation = np.linalg.norm(filtered - target, 2, axis=(1, 2)) / np.linalg.norm(target, 2, axis=(1, 2))
    return float(np.max(deviation))


# ---------------------------------------------------------------------------------------------------- the run
@dataclass(frozen=True, eq=False)
class FrankaRun:
    """One plan run on the robot stack.

    Attributes
    ----------
    log : SimulationLog
    mode : str
    would_stop : StopEvent or None
        The first time and reason a real FR3 would have halted (:func:`robots.limits.would_stop`).
    check : PlanCheck
    projection : GainProjection or None
        Impedance mode's gains (None in torque mode).
    projection_loss : dict
        ``max_relative_error``, ``max_misplaced_force_N`` and ``gain_lag`` (impedance mode).
    timing : dict
        The Python work per control cycle (``median_us``, ``p99_us``, ``max_us``), ``late_cycles`` (cycles after a
        gap of more than 1.5 ms in the motion's clock) and ``n_cycles``.
    gains_time_constant : float
    """

    log: SimulationLog
    mode: str
    would_stop: StopEvent | None
    check: PlanCheck
    projection: GainProjection | None
    projection_loss: dict
    timing: dict
    gains_time_constant: float
    collision: CollisionThresholds = field(default=DEFAULT_COLLISION)

    def summary(self) -> dict:
        """Plain numbers: the log's summary, ``would_stop`` (time and reason or None), loss and timing."""
        out = dict(self.log.summary())
        out["mode"] = self.mode
        out["would_stop"] = None if self.would_stop is None else self.would_stop.to_dict()
        out.update({f"projection_{k}": v for k, v in self.projection_loss.items()})
        out.update({f"cycle_{k}": v for k, v in self.timing.items()})
        out["gains_time_constant_s"] = self.gains_time_constant
        return out


def connect(host: str, timeout: float = 10.0):
    """A ``franky.Robot`` at ``host`` (realtime checks off), or :class:`FrankaConnectionError` after ``timeout`` s
    (the connection runs in a thread, so an address that never answers cannot hang the caller)."""
    import franky

    box: dict = {}

    def target():
        try:
            box["robot"] = franky.Robot(host, realtime_config=franky.RealtimeConfig.Ignore)
        except Exception as exc:  # franky's NetworkException and friends: reported below
            box["error"] = exc

    thread = threading.Thread(target=target, daemon=True)
    thread.start()
    thread.join(timeout)
    if thread.is_alive():
        raise FrankaConnectionError(f"no Franka answered at {host} within {timeout:g} s")
    if "error" in box:
        raise FrankaConnectionError(f"could not connect to a Franka at {host}: {box['error']}")
    return box["robot"]


def _quat_xyzw(R: np.ndarray) -> np.ndarray:
    q = pin.Quaternion(R)
    return np.array([q.x, q.y, q.z, q.w])


class CycleFeed:
    """What the motion callback reads and writes: everything precomputed, so a cycle is a few look-ups."""

    def __init__(self, n: int):
        self.states: list = []
        self.work: list = []
        self.k = -1
        self.last_wall = time.monotonic()
        self.last_feed_wall = time.monotonic()
        self.done = threading.Event()
        self.n = n
        self.stop_at = n + 10
        self.error: BaseException | None = None

    def arrive(self, state, rel) -> int:
        """Log a cycle's robot state; its index k on the motion's clock (ms)."""
        k = int(round(rel.to_sec() / CONTROL_DT))
        self.states.append(state)
        self.k = k
        self.last_wall = time.monotonic()
        return k

    def leave(self, k: int, t0: float, fed: bool) -> None:
        """Close cycle ``k`` begun at ``t0`` (perf_counter): when it was ``fed``, the end of the plan, its work."""
        if fed:
            self.last_feed_wall = self.last_wall
        if k >= self.n:
            self.done.set()
        self.work.append(time.perf_counter() - t0)


def warm_up(controller: OperationalSpaceController, step, n: int, q: np.ndarray) -> None:
    """Build the controller's per-step data of all ``n + 1`` cycles before the loop starts: the controller builds it
    lazily in doubling chunks, and the chunk of 2,048 steps took 14 ms inside one cycle (``bench_franka.py``).
    One step at the last index builds everything; the damping counters it touched are reset."""
    step(n, q, np.zeros(len(q)))
    controller.n_damped, controller.damped = 0, False


class ControlCycle:
    """franky's motion callback, once for both modes: log the cycle's state, command cycle ``k + 1`` (a subclass's
    :meth:`command`) until the feed is told to stop, time the work. Subclasses set ``n`` and ``feed``."""

    n: int
    feed: CycleFeed

    def __call__(self, state, step, rel, absolute, signal) -> None:
        t0 = time.perf_counter()
        k = self.feed.arrive(state, rel)
        j = min(k + 1, self.n)
        fed = j < self.feed.stop_at
        if fed:
            self.command(j, state)
        self.feed.leave(k, t0, fed)

    def command(self, j: int, state) -> None:  # pragma: no cover - abstract
        raise NotImplementedError


class ImpedanceCycle(ControlCycle):
    """The impedance mode's work in each control cycle (franky's motion callback): log the state, set the next
    cycle's reference and, when its plan interval changes, its gains; everything else is precomputed.

    Parameters
    ----------
    motion : franky.CartesianImpedanceTrackingMotion
    refs : list of franky.CartesianReference
        One per cycle (index = the motion's clock in ms).
    gains : list of franky.CartesianImpedanceGains
        One per plan interval.
    segment : numpy.ndarray of int
        The plan interval of each cycle.
    n : int
        The last cycle.
    feed : CycleFeed
    breakaway : Breakaway, optional
        The break-away compensation (the reference of each cycle is then built with its offset).
    """

    def __init__(self, motion, refs, gains, segment, n: int, feed: CycleFeed, breakaway: Breakaway | None = None):
        self.motion, self.refs, self.gains, self.segment, self.n, self.feed = motion, refs, gains, segment, n, feed
        self.last = int(segment[0])
        self.breakaway = breakaway

    def command(self, j: int, state) -> None:
        b = self.breakaway
        if b is None:
            self.motion.set_reference(self.refs[j])
        else:
            self.motion.set_reference(b.reference(j, state.dq))
        s = self.segment[j]
        if s != self.last:
            self.motion.set_gains(self.gains[s])
            self.last = int(s)


class Breakaway:
    """The break-away compensation of the impedance mode (see the module notes), precomputed per cycle: the sign and
    ``tanh(q̇* / ε)`` of the plan's joint speeds, the map ``K_t⁻¹ (J_vᵀ)⁺`` (3 × 7) of a joint torque to the reference's
    offset, and the pieces of each cycle's reference (:meth:`reference` builds it from the measured ``q̇``)."""

    def __init__(self, coulomb, epsilon: float, dq_plan, to_offset, position, quaternions, twists, accelerations):
        import franky

        self.reference_type, self.affine = franky.CartesianReference, franky.Affine
        self.epsilon = float(epsilon)
        self.sign = np.sign(dq_plan)
        self.push = self.sign * np.asarray(coulomb, float)
        self.planned = self.sign * np.tanh(dq_plan / self.epsilon)
        self.to_offset, self.position = to_offset, position
        self.quaternions, self.twists, self.accelerations = quaternions, twists, accelerations

    def torque(self, j: int, dq) -> np.ndarray:
        """``τ_b`` of cycle ``j`` at the measured joint speeds ``dq`` (7,), N m."""
        missing = self.planned[j] - self.sign[j] * np.tanh(np.asarray(dq) / self.epsilon)
        return self.push[j] * np.clip(missing, 0.0, 1.0)

    def reference(self, j: int, dq):
        """franky's reference of cycle ``j``: the plan's pose moved by ``K_t⁻¹ (J_vᵀ)⁺ τ_b``, its twist and
        acceleration."""
        offset = self.to_offset[j] @ self.torque(j, dq)
        return self.reference_type(self.affine(self.position[j] + offset, self.quaternions[j]), self.twists[j],
                                   self.accelerations[j])


def breakaway(robot: FR3, plan: CartesianPlan, q_path: np.ndarray, stiffness: np.ndarray, coulomb,
              epsilon: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The plan's joint speeds ``q̇*`` and the maps ``K_t⁻¹ (J_vᵀ)⁺`` at each of the ``n + 1`` cycles, from its
    inverse kinematics ``q_path`` at the plan's samples (linear between them) and franky's translational stiffness
    ``stiffness`` (T, 6, 6) per plan interval: what :class:`Breakaway` takes."""
    t = np.minimum(plan.times[0] + CONTROL_DT * np.arange(n + 1), plan.times[-1])
    dq_path = np.gradient(q_path, plan.times, axis=0)
    dq = np.array([np.interp(t, plan.times, dq_path[:, j]) for j in range(7)]).T
    q = np.array([np.interp(t, plan.times, q_path[:, j]) for j in range(7)]).T
    seg = np.minimum(plan.sample(t).segment, plan.n_steps - 1)
    maps = np.empty((n + 1, 3, 7))
    for k in range(n + 1):
        Jv = robot.tool_jacobian(q[k])[:3]
        maps[k] = np.linalg.solve(stiffness[seg[k], :3, :3], np.linalg.pinv(Jv.T))
    moving = np.abs(t - plan.times[-1]) > 0  # after the plan the arm holds: no break-away to compensate
    dq[~moving] = 0.0
    return dq, maps


class TorqueCycle(ControlCycle):
    """The torque mode's work in each control cycle: the operational-space controller's step at the next cycle's
    plan sample, minus the model's gravity (the robot adds its own), clipped, published with ``set_torque``.

    Parameters
    ----------
    motion : franky.SimpleTorqueMotion
    step : callable
        :meth:`robots.OperationalSpaceController.start`'s ``step(k, q, dq) -> (tau, ddq)``.
    robot : FR3
    n : int
    feed : CycleFeed
    """

    def __init__(self, motion, step, robot: FR3, n: int, feed: CycleFeed):
        self.motion, self.step, self.n, self.feed = motion, step, n, feed
        self.model, self.data = robot.model, robot.model.createData()
        self.limits = robot.torque_limits

    def command(self, j: int, state) -> None:
        q, dq = np.array(state.q), np.array(state.dq)
        tau, _ = self.step(j, q, dq)
        g = pin.computeGeneralizedGravity(self.model, self.data, q)
        self.motion.set_torque(np.clip(tau, -self.limits, self.limits) - g)


def run_plan(host: str, plan: CartesianPlan, robot: FR3 | None = None, *, mode: str = "impedance",
             server=None, gains_time_constant: float | None = None, projection: str = "inertia",
             rotational_stiffness: float = ROTATIONAL_STIFFNESS, collision: CollisionThresholds = DEFAULT_COLLISION,
             push: Push | list | None = None, hold: float = 0.2, connect_timeout: float = 10.0,
             stall_timeout: float = 0.5, reference_timeout: float = 0.05, stop_stream_at: float | None = None,
             approach_speed: float = 0.2, friction: tuple | None = None,
             retract: float = 0.0, friction_velocity_epsilon: float = FRICTION_VELOCITY_EPSILON,
             check_every: int | None = None, breakaway: bool = True) -> FrankaRun:
    """Run ``plan`` on the Franka at ``host`` through franky (see the module notes).

    Parameters
    ----------
    host : str
        The robot's (or franky-sim's) address.
    plan : CartesianPlan
    robot : FR3, optional
        The model (kinematics, Λ, the torque mode's controller, the limits); default ``FR3()``.
    mode : {"impedance", "torque"}
    server : robots.franka_sim.FrankySimServer, optional
        franky-sim's process: its contacts are logged and ``push`` applied through it.
    gains_time_constant : float, optional
        franky's gain smoothing, s; default one plan interval.
    projection : {"inertia", "symmetric", "diagonal"}
        :func:`project_gains`'s method.
    rotational_stiffness : float
        N m/rad (a position plan, impedance mode).
    collision : CollisionThresholds
        Set with ``set_collision_behavior`` and checked by :func:`robots.limits.would_stop`.
    push : Push or list of Push, optional
        Forces at the peg tip applied in the simulator (needs ``server``), plan time.
    hold : float, default 0.2
        Seconds the last sample is held after the plan.
    connect_timeout, stall_timeout, reference_timeout : float
        s: the connection; no control cycle for this long mid-motion; the impedance mode's reference watchdog.
    stop_stream_at : float, optional
        Fault drill: stop feeding references (torques) from this plan time on, as a crashed planner would.
    approach_speed : float, default 0.2
        franky's relative dynamics factor of the joint motion to the plan's first configuration.
    retract : float, default 0
        m: before the approach, the end effector first moves straight up by this much (a peg out of its bore).
    friction : tuple of two array-likes (7,), optional
        ``(coulomb N m, viscous N m s/rad)`` of franky's friction compensation (an identified robot's joint
        friction; :func:`robots.franka_sim.simulated_friction` for franky-sim's); None: none.
    friction_velocity_epsilon : float, default FRICTION_VELOCITY_EPSILON
        rad/s: the smooth sign's scale of franky's Coulomb compensation.
    check_every : int, optional
        :func:`robots.fr3.check_plan`'s ``every``: 1 in impedance mode (the projection takes Λ at every plan
        sample), default 10 in torque mode (the check alone: its inverse kinematics is most of a run's set-up).
    breakaway : bool, default True
        With ``friction``, the impedance mode's break-away compensation (:class:`Breakaway`).

    Returns
    -------
    FrankaRun

    Raises
    ------
    robots.fr3.PlanLimitError
        Before connecting, when the plan leaves the reach or the joint limits.
    FrankaConnectionError, FrankaMotionError, ReferenceStreamError
        With ``log`` (the cycles so far) and ``time``.
    """
    if mode not in ("impedance", "torque"):
        raise ValueError(f"mode must be 'impedance' or 'torque', got {mode!r}")
    s = _setup_run(plan, robot, mode, push, server, hold, gains_time_constant, projection, rotational_stiffness,
                   stop_stream_at, check_every)
    s.breakaway = bool(breakaway)
    r = connect(host, connect_timeout)
    _prepare(r, s.robot, s.check, collision, approach_speed, retract)
    make = _impedance_motion if mode == "impedance" else _torque_motion
    motion = make(s, _friction(friction, friction_velocity_epsilon), reference_timeout)
    error, wall = _supervise(r, motion, s, server, stall_timeout, reference_timeout)
    return _finish(s, server, wall, error, collision)


@dataclass(eq=False)
class _RunSetup:
    """What a run computes before it connects."""

    plan: CartesianPlan
    robot: FR3
    mode: str
    check: PlanCheck
    pushes: tuple
    n: int
    samples: object
    tc: float
    projection: GainProjection | None
    loss: dict
    feed: CycleFeed
    breakaway: bool = True


def _setup_run(plan, robot, mode, push, server, hold, gains_time_constant, projection, rotational_stiffness,
               stop_stream_at, check_every=None) -> _RunSetup:
    """Validate, check the plan against the robot, and precompute every cycle's reference (and the gains)."""
    if not isinstance(plan, CartesianPlan):
        raise TypeError(f"plan must be a robots.CartesianPlan, got {type(plan).__name__}")
    robot = FR3() if robot is None else robot
    if not isinstance(robot, FR3):
        raise TypeError(f"robot must be a robots.fr3.FR3, got {type(robot).__name__}")
    pushes = () if push is None else tuple(push) if isinstance(push, (list, tuple)) else (push,)
    if pushes and server is None:
        raise ValueError("push needs server= (the simulator applies it)")
    every = 1 if mode == "impedance" else 10 if check_every is None else int(check_every)
    check = check_plan(robot, plan, every=every)
    check.raise_for_reasons()
    n = int(round(plan.duration / CONTROL_DT)) + int(round(hold / CONTROL_DT)) + 1
    samples = plan.sample(plan.times[0] + CONTROL_DT * np.arange(n + 1))
    tc = float(np.min(np.diff(plan.times))) if gains_time_constant is None else float(gains_time_constant)
    proj, loss = None, {}
    if mode == "impedance":
        proj = project_gains(robot, plan, check.q, projection, rotational_stiffness)
        loss = {"max_relative_error": proj.max_relative_error, "gain_lag": gain_lag(proj, plan, tc)}
    feed = CycleFeed(n)
    if stop_stream_at is not None:
        feed.stop_at = int(round((float(stop_stream_at) - plan.times[0]) / CONTROL_DT))
    return _RunSetup(plan, robot, mode, check, pushes, n, samples, tc, proj, loss, feed)


def _prepare(r, robot: FR3, check: PlanCheck, collision: CollisionThresholds, approach_speed: float,
             retract: float) -> None:
    """Collision behaviour, end effector and load; then to the plan's first configuration (bounded)."""
    import franky

    try:
        r.recover_from_errors()
        r.set_collision_behavior(*collision.arguments())
        r.set_ee(robot.end_effector().flatten(order="F").tolist())
        mass, com, inertia = robot.load()
        r.set_load(mass, com, inertia)
        if np.max(np.abs(np.asarray(r.state.q) - check.q[0])) > 2e-3:  # drive to the plan's start first
            r.relative_dynamics_factor = approach_speed
            if retract > 0:  # straight up first (out of a bore), then in joint space
                pose = np.array(r.state.O_T_EE.matrix)
                pose[2, 3] += retract
                r.move(franky.CartesianMotion(franky.Affine(pose), franky.ReferenceType.Absolute), asynchronous=True)
                if not r.join_motion(timeout=APPROACH_TIMEOUT_S):
                    r.stop()
                    raise FrankaMotionError(f"the retraction did not finish within {APPROACH_TIMEOUT_S:g} s")
            r.move(franky.JointMotion(check.q[0].tolist()), asynchronous=True)
            if not r.join_motion(timeout=APPROACH_TIMEOUT_S):
                r.stop()
                raise FrankaMotionError("the approach to the plan's first configuration did not finish within "
                                        f"{APPROACH_TIMEOUT_S:g} s")
    except franky.Exception as exc:  # protocol errors while preparing
        raise FrankaMotionError(f"the robot refused the preparation: {exc}") from exc
    except RuntimeError as exc:
        if isinstance(exc, FrankaRunError):
            raise
        raise FrankaMotionError(f"the robot refused the preparation: {exc}") from exc


def _friction(friction, epsilon: float = FRICTION_VELOCITY_EPSILON):
    """franky's friction compensation from ``(coulomb, viscous)`` with the sign's scale ``epsilon`` (rad/s), or
    None."""
    import franky

    if friction is None:
        return None
    coulomb, viscous = (np.asarray(v, float) for v in friction)
    return franky.FrictionCompensationParams(coulomb.tolist(), viscous.tolist(), (2.0 * coulomb + 0.5).tolist(),
                                             float(epsilon))


def _guarded(motion, callback, feed: CycleFeed):
    """Register ``callback``, which must never raise into libfranka: an error ends the run through the feed."""

    def guarded(*args):
        try:
            callback(*args)
        except Exception as exc:  # reported by the supervising loop
            feed.error = exc
            feed.done.set()

    motion.register_callback(guarded)
    return motion


def _impedance_motion(s: _RunSetup, comp, reference_timeout: float):
    """franky's tracking motion with every cycle's reference and every interval's gains built."""
    import franky

    plan, robot, samples, proj, n = s.plan, s.robot, s.samples, s.projection, s.n
    rotation = samples.rotation if plan.has_orientation else np.broadcast_to(robot.vertical_rotation, (n + 1, 3, 3))
    omega = samples.angular_velocity if plan.has_orientation else np.zeros((n + 1, 3))
    alpha = samples.angular_acceleration if plan.has_orientation else np.zeros((n + 1, 3))
    seg = samples.segment
    # the feed-forward acceleration as franky's target_acceleration: the wrench Λ₆(q) [u*; α*] at the measured q
    refs = [franky.CartesianReference(franky.Affine(samples.position[k], _quat_xyzw(rotation[k])),
                                      franky.Twist(samples.velocity[k], omega[k]),
                                      franky.TwistAcceleration(samples.acceleration[k], alpha[k]))
            for k in range(n + 1)]
    gains = []
    for i in range(plan.n_steps):
        g = franky.CartesianImpedanceGains()
        g.stiffness, g.damping = proj.stiffness[i], proj.damping[i]
        gains.append(g)
    motion = franky.CartesianImpedanceTrackingMotion(gains_time_constant=s.tc, friction=comp)
    motion.set_gains(gains[seg[0]])
    motion.set_reference(refs[0])
    b = None
    if comp is not None and s.breakaway:  # the break-away compensation on top of franky's
        coulomb, eps = np.asarray(comp.coulomb, float).ravel(), float(comp.velocity_epsilon)
        dq_plan, maps = breakaway(robot, plan, s.check.q, proj.stiffness, coulomb, eps, n)
        b = Breakaway(coulomb, eps, dq_plan, maps, samples.position, [r.target.quaternion for r in refs],
                      [r.target_twist for r in refs], [r.target_acceleration for r in refs])
    return _guarded(motion, ImpedanceCycle(motion, refs, gains, seg, n, s.feed, b), s.feed)


def _torque_motion(s: _RunSetup, comp, reference_timeout: float):
    """franky's torque motion fed by the operational-space controller, its per-step data built beforehand."""
    import franky

    plan, robot, q0 = s.plan, s.robot, s.check.q[0]
    controller = OperationalSpaceController(robot, posture=q0,
                                            rotation=robot.vertical_rotation if not plan.has_orientation else None)
    step = controller.start(s.samples)
    warm_up(controller, step, s.n, q0)
    motion = franky.SimpleTorqueMotion(signal_timeout=reference_timeout, friction=comp)
    return _guarded(motion, TorqueCycle(motion, step, robot, s.n, s.feed), s.feed)


def _supervise(r, motion, s: _RunSetup, server, stall_timeout: float, reference_timeout: float):
    """Start the motion and watch it until the plan's last cycle or a fault; returns (error or None, wall s)."""
    feed, t0, dt = s.feed, s.plan.times[0], CONTROL_DT
    if server is not None:
        server.record(rows=s.n + 4000)
    error = None
    wall_start = time.monotonic()
    pending = sorted(s.pushes, key=lambda p: p.start)
    try:
        r.move(motion, asynchronous=True)
        while not feed.done.is_set():
            time.sleep(0.002)
            now, t_now = time.monotonic(), t0 + max(feed.k, 0) * dt
            try:
                r.poll_motion()  # raises what the motion raised
            except Exception as exc:  # franky's ControlException, NetworkException, TorqueSignalTimeoutException
                name = type(exc).__name__
                if "Timeout" in name:
                    error = ReferenceStreamError(f"franky's watchdog ended the motion at t = {t_now:.3f} s: no "
                                                 f"torque within {reference_timeout:g} s ({exc})", time=t_now)
                else:
                    error = FrankaMotionError(f"the motion stopped at t = {t_now:.3f} s: {name}: {exc}", time=t_now)
                break
            if pending and feed.k >= 0 and t_now >= pending[0].start:
                p = pending.pop(0)
                server.push(p.force, p.duration)
            started = feed.k >= 0
            if started and now - feed.last_wall > stall_timeout:
                error = FrankaMotionError(f"no control cycle for {stall_timeout:g} s at t = {t_now:.3f} s: the "
                                          "connection to the robot is lost", time=t_now)
                break
            if not started and now - wall_start > max(stall_timeout, 5.0):
                error = FrankaMotionError("the motion did not start within 5 s", time=t0)
                break
            if s.mode == "impedance" and started and feed.last_wall - feed.last_feed_wall > reference_timeout:
                error = ReferenceStreamError(f"the reference stream stopped at t = {t_now:.3f} s (no reference for "
                                             f"{reference_timeout:g} s): the runner's watchdog stopped the robot",
                                             time=t_now)
                break
    finally:
        _stop(r)
    if feed.error is not None and error is None:
        error = FrankaMotionError(f"the control callback failed: {type(feed.error).__name__}: {feed.error}",
                                  time=t0 + max(feed.k, 0) * dt)
    return error, time.monotonic() - wall_start


def _finish(s: _RunSetup, server, wall: float, error, collision: CollisionThresholds) -> FrankaRun:
    """The log (with the simulator's contacts), then the error with it, or the run with ``would_stop``."""
    feed, plan, robot = s.feed, s.plan, s.robot
    contacts, ext_force = None, None
    if server is not None and server.alive():
        try:
            contacts, ext_force = _contact_log(server.fetch(), feed.states, plan.times[0])
        except RuntimeError:
            contacts = None
    log = _make_log(robot, feed.states, plan, wall, contacts, ext_force, s.pushes)
    if error is not None:
        error.log = log
        raise error
    loss = dict(s.loss)
    if s.projection is not None and log is not None:
        loss["max_misplaced_force_N"] = float(np.max(misplaced_force(s.projection, log, plan)))
    tau_d = np.array([st.tau_J_d for st in feed.states]) if feed.states else None
    # the external wrench: the logged contacts in simulation, the robot's own estimate on a real one
    measured = None if server is not None else np.array([st.O_F_ext_hat_K for st in feed.states])
    stop = would_stop(log, robot, collision=collision, commanded_torque=tau_d, external_wrench=measured)
    return FrankaRun(log, s.mode, stop, s.check, s.projection, loss, _timing(feed), s.tc, collision)

def _stop(r) -> None:
    """Stop the motion (bounded: franky's stop returns at once; join with a timeout; a preempted motion's
    ControlException is the expected end)."""
    try:
        r.stop()
    except Exception:  # a dead connection: nothing left to stop
        pass
    try:
        r.join_motion(timeout=2.0)
    except Exception:  # "Move command preempted" and errors of a motion already reported
        pass


def _timing(feed: CycleFeed) -> dict:
    work = np.array(feed.work) * 1e6
    if not len(work):
        return {"n_cycles": 0}
    rel = np.array([s.time.to_sec() for s in feed.states]) if feed.states else np.zeros(0)
    gaps = np.diff(rel) if len(rel) > 1 else np.zeros(0)
    return {"n_cycles": int(len(work)), "median_us": float(np.median(work)), "p99_us": float(np.percentile(work, 99)),
            "max_us": float(work.max()), "late_cycles": int(np.sum(gaps > 1.5e-3))}


def _make_log(robot: FR3, states: list, plan: CartesianPlan, wall: float, contacts, ext_force, pushes
              ) -> SimulationLog | None:
    if not states:
        return None
    t0 = states[0].time.to_sec()
    t = plan.times[0] + np.array([s.time.to_sec() - t0 for s in states])
    q = np.array([s.q for s in states])
    dq = np.array([s.dq for s in states])
    tau = np.array([s.tau_J for s in states])
    tip = np.array([np.asarray(s.O_T_EE.translation) for s in states])
    samples = plan.sample(t)
    n = len(t)
    ext = np.zeros((n, 3)) if ext_force is None else ext_force
    sat = np.any(np.abs(tau) >= robot.torque_limits - 1e-6, axis=1)
    return SimulationLog(t=t, q=q, dq=dq, tau=tau, tool_position=tip, reference=samples.position,
                         reference_velocity=samples.velocity, stiffness=samples.stiffness, damping=samples.damping,
                         external_force=ext, external_moment=np.zeros((n, 3)), saturated=sat,
                         n_saturated=int(sat.sum()), n_saturated_joint=np.sum(np.abs(tau) >= robot.torque_limits - 1e-6,
                                                                               axis=0),
                         n_damped=0, sim_dt=CONTROL_DT, control_dt=CONTROL_DT, wall_time=wall, pushes=tuple(pushes),
                         panda=robot, contacts=contacts)


def _contact_log(raw: dict, states: list, t_start: float):
    """Align the server's per-step contact rows with the client's cycles by the joint state each step sent (the
    protocol carries it in float32: equal bytes, in order)."""
    n = len(states)
    keys = {}
    server_q = np.asarray(raw["q"], np.float32)
    for i, row in enumerate(server_q):
        keys.setdefault(row.tobytes(), []).append(i)
    rows = np.full(n, -1)
    last = -1
    for k, s in enumerate(states):
        cand = keys.get(np.asarray(s.q, np.float32).tobytes(), [])
        pick = next((i for i in cand if i > last), cand[-1] if cand else -1)
        rows[k] = pick
        if pick >= 0:
            last = pick
    found = rows >= 0
    t0 = states[0].time.to_sec()
    t = t_start + np.array([s.time.to_sec() - t0 for s in states])

    def take(a, fill):
        out = np.full((n,) + a.shape[1:], fill, dtype=float)
        out[found] = a[rows[found]]
        return out

    forces = {p: take(f, 0.0) for p, f in raw["forces"].items()}
    points = {p: take(f, np.nan) for p, f in raw["points"].items()}
    log = ContactLog(t, forces, points, take(raw["penetration"], 0.0), take(raw["n_contacts"], 0).astype(int))
    push = take(raw["push"], 0.0) if "push" in raw else None
    return log, push
