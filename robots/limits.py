"""Would a real Franka have stopped? The robot's limits and reflexes, checked by the project on a run's log.

franky-sim (like the project's own plants) enforces none of the limits a real FR3 stops at, so every run is checked
afterwards against :class:`robots.fr3.FrankaLimits` and the collision thresholds the runner sets with
``set_collision_behavior`` (:class:`CollisionThresholds`). :func:`would_stop` returns the first :class:`StopEvent`
(time and reason) or None. The checks, per control instant:

- joint positions outside ``[q_min, q_max]``, joint speeds above ``dq_max``, joint torques above ``tau_max``;
- the torque rate ``|Δτ| / Δt`` of the commanded torque above ``dtau_max``;
- the end effector's speed ``|J_p q̇|`` above ``translation_speed`` (and ``|J_o q̇|`` above ``rotation_speed``);
- the estimated external wrench above the upper collision thresholds: the force on the tool above
  ``force_upper[:3]``, and the joint torques ``Jᵀ F`` it implies above ``torque_upper``.

The external wrench is the project's estimate: in simulation the sum of the logged contact forces on the robot
(:class:`robots.contact.ContactLog`), read through the robot's own estimate's bandwidth
(:func:`robots.contact.sensor_force`, 30 Hz), acting at the tool (the peg's contacts are near its tip); on a real
robot the measured wrench ``O_F_ext_hat_K`` it estimates from its joint torque sensors (``external_wrench=``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ._checks import as_array
from .contact import sensor_force
from .fr3 import PANDA_LIMITS, FrankaLimits

__all__ = ["CollisionThresholds", "StopEvent", "would_stop", "contact_wrench", "DEFAULT_COLLISION", "stop_summary",
           "stop_rates"]


@dataclass(frozen=True)
class CollisionThresholds:
    """The thresholds of ``set_collision_behavior``: above the upper ones a Franka stops with a reflex.

    Attributes
    ----------
    torque_lower, torque_upper : numpy.ndarray, shape (7,)
        External joint torque, N m (lower: reported as contact; upper: reflex).
    force_lower, force_upper : numpy.ndarray, shape (6,)
        External wrench at the end effector, N and N m.
    """

    torque_lower: np.ndarray = field(default_factory=lambda: np.array([20.0, 20.0, 18.0, 18.0, 16.0, 14.0, 12.0]))
    torque_upper: np.ndarray = field(default_factory=lambda: np.array([40.0, 40.0, 36.0, 36.0, 32.0, 28.0, 24.0]))
    force_lower: np.ndarray = field(default_factory=lambda: np.array([20.0, 20.0, 20.0, 25.0, 25.0, 25.0]))
    force_upper: np.ndarray = field(default_factory=lambda: np.array([40.0, 40.0, 40.0, 50.0, 50.0, 50.0]))

    def __post_init__(self):
        for key, n in (("torque_lower", 7), ("torque_upper", 7), ("force_lower", 6), ("force_upper", 6)):
            value = as_array(getattr(self, key), (n,), key)
            if np.any(value <= 0):
                raise ValueError(f"{key} must be positive")
            object.__setattr__(self, key, value)
        if np.any(self.torque_lower > self.torque_upper) or np.any(self.force_lower > self.force_upper):
            raise ValueError("the lower collision thresholds must not exceed the upper ones")

    def arguments(self) -> tuple[list, list, list, list]:
        """The four lists of ``franky.Robot.set_collision_behavior(lower τ, upper τ, lower F, upper F)``."""
        return (self.torque_lower.tolist(), self.torque_upper.tolist(), self.force_lower.tolist(),
                self.force_upper.tolist())

    def to_dict(self) -> dict:
        return {key: getattr(self, key).tolist() for key in ("torque_lower", "torque_upper", "force_lower",
                                                               "force_upper")}


#: The thresholds the runner sets unless told otherwise (twice libfranka's example defaults).
DEFAULT_COLLISION = CollisionThresholds()


@dataclass(frozen=True)
class StopEvent:
    """The first reason a real Franka would have stopped.

    Attributes
    ----------
    time : float
        s (the log's clock).
    reason : str
        ``"joint_position"``, ``"joint_velocity"``, ``"joint_torque"``, ``"torque_rate"``, ``"cartesian_speed"``,
        ``"rotation_speed"``, ``"collision_force"`` or ``"collision_torque"``.
    detail : str
        What exceeded which limit, in words.
    """

    time: float
    reason: str
    detail: str

    def to_dict(self) -> dict:
        return {"time_s": self.time, "reason": self.reason, "detail": self.detail}


def contact_wrench(contacts, t: np.ndarray) -> np.ndarray:
    """The external force on the robot from a contact log, (N, 3), through the 30 Hz sensor filter."""
    if contacts is None:
        return np.zeros((len(t), 3))
    return sensor_force(t, contacts.force(None, None))


def would_stop(log, robot, limits: FrankaLimits | None = None, collision: CollisionThresholds = DEFAULT_COLLISION, *,
               external_wrench: np.ndarray | None = None, commanded_torque: np.ndarray | None = None,
               ) -> StopEvent | None:
    """The first time and reason a real Franka would have stopped during a run, or None.

    Parameters
    ----------
    log : robots.SimulationLog
        Any run: the project's plants or the franky runner (``log.contacts`` feeds the wrench estimate).
    robot : robots.Panda or robots.fr3.FR3
        For the tool Jacobian.
    limits : FrankaLimits, optional
        Defaults to ``robot.limits`` (an FR3), else :data:`robots.fr3.PANDA_LIMITS`.
    collision : CollisionThresholds, default DEFAULT_COLLISION
    external_wrench : array-like, shape (N, 6) or (N, 3), optional
        The robot's own estimate (``O_F_ext_hat_K`` of a real run); default: :func:`contact_wrench` of the log.
    commanded_torque : array-like, shape (N, 7), optional
        The torque whose rate is checked; default ``log.tau``.

    Returns
    -------
    StopEvent or None
    """
    limits = getattr(robot, "limits", PANDA_LIMITS) if limits is None else limits
    if not isinstance(limits, FrankaLimits):
        raise TypeError(f"limits must be a robots.fr3.FrankaLimits, got {type(limits).__name__}")
    if not isinstance(collision, CollisionThresholds):
        raise TypeError(f"collision must be a robots.limits.CollisionThresholds, got {type(collision).__name__}")
    t, q, dq = log.t, log.q, log.dq
    n = len(t)
    events = []

    def first(mask: np.ndarray, reason: str, describe):
        rows = np.flatnonzero(mask.any(axis=1) if mask.ndim == 2 else mask)
        if len(rows):
            k = int(rows[0])
            events.append(StopEvent(float(t[k]), reason, describe(k)))

    tol = 1e-9
    low, high = q < limits.q_min - tol, q > limits.q_max + tol
    first(low | high, "joint_position", lambda k: _joint_text(q[k], limits.q_min, limits.q_max, "rad"))
    first(np.abs(dq) > limits.dq_max, "joint_velocity",
          lambda k: _over_text(np.abs(dq[k]), limits.dq_max, "rad/s"))
    first(np.abs(log.tau) > limits.tau_max + 1e-6, "joint_torque",
          lambda k: _over_text(np.abs(log.tau[k]), limits.tau_max, "N m"))
    tau_c = log.tau if commanded_torque is None else as_array(commanded_torque, (n, 7), "commanded_torque")
    if n > 1:
        rate = np.zeros((n, 7))
        rate[1:] = np.abs(np.diff(tau_c, axis=0)) / np.diff(t)[:, None]
        first(rate > limits.dtau_max, "torque_rate", lambda k: _over_text(rate[k], limits.dtau_max, "N m/s"))
    if external_wrench is None:
        force = contact_wrench(log.contacts, t)
    else:
        wrench = np.asarray(external_wrench, float)
        force = as_array(wrench[:, :3] if wrench.ndim == 2 else wrench, (n, 3), "external_wrench")
    # the tool's twist J(q) q̇ only where a limit can be crossed (or a force acts): |ω| <= Σ|q̇_j| and
    # |v| <= Σ|q̇_j| r_j, with r_j the tool's distance from joint j's axis: below the flange's reach from the shoulder,
    # the Hand (0.2 m with margin), the peg and the shoulder's height (joint 1's axis passes through the base)
    spin = np.abs(dq).sum(axis=1)
    lever = robot.reach + 0.2 + robot.peg_length + float(np.linalg.norm(robot.shoulder))
    rows = np.flatnonzero((spin > limits.rotation_speed) | (spin * lever > limits.translation_speed)
                          | np.any(force != 0.0, axis=1))
    J = np.zeros((n, 6, 7))
    for k in rows:
        J[k] = robot.tool_jacobian(q[k])
    twist = np.einsum("nij,nj->ni", J, dq)
    v, w = np.linalg.norm(twist[:, :3], axis=1), np.linalg.norm(twist[:, 3:], axis=1)
    first(v > limits.translation_speed, "cartesian_speed",
          lambda k: f"the end effector moves at {v[k]:.2f} m/s (limit {limits.translation_speed:g} m/s)")
    first(w > limits.rotation_speed, "rotation_speed",
          lambda k: f"the end effector turns at {w[k]:.2f} rad/s (limit {limits.rotation_speed:g} rad/s)")
    over_f = np.abs(force) > collision.force_upper[:3]
    first(over_f, "collision_force", lambda k: _over_text(np.abs(force[k]), collision.force_upper[:3], "N",
                                                          axes="xyz"))
    tau_ext = np.einsum("nji,nj->ni", J[:, :3, :], force)
    first(np.abs(tau_ext) > collision.torque_upper, "collision_torque",
          lambda k: _over_text(np.abs(tau_ext[k]), collision.torque_upper, "N m"))
    if not events:
        return None
    return min(events, key=lambda e: e.time)


def stop_summary(event: StopEvent | None) -> dict | None:
    """``event`` as plain numbers (``{"time_s", "reason", "detail"}``), or None: a run record's ``would_stop``."""
    return None if event is None else event.to_dict()


def stop_rates(stops) -> dict:
    """Over runs' ``would_stop`` records (each None or a :func:`stop_summary`): ``would_stop_rate``,
    ``would_stop_reasons`` (count per reason) and ``median_would_stop_time_s`` (None when no run would stop)."""
    stops = list(stops)
    if not stops:
        raise ValueError("stops is empty, expected one would_stop record per run")
    reasons: dict = {}
    for s in stops:
        if s is not None:
            reasons[s["reason"]] = reasons.get(s["reason"], 0) + 1
    times = [float(s["time_s"]) for s in stops if s is not None]
    return {"would_stop_rate": float(np.mean([s is not None for s in stops])), "would_stop_reasons": reasons,
            "median_would_stop_time_s": float(np.median(times)) if times else None}


def _over_text(value, limit, unit, axes=None) -> str:
    j = int(np.argmax(value / limit))
    name = f"axis {axes[j]}" if axes else f"joint {j + 1}"
    return f"{name} at {value[j]:.3g} {unit} (limit {limit[j]:g} {unit})"


def _joint_text(q, lo, hi, unit) -> str:
    out = np.maximum(lo - q, q - hi)
    j = int(np.argmax(out))
    return f"joint {j + 1} at {q[j]:.4f} {unit}, outside [{lo[j]:g}, {hi[j]:g}] {unit}"
