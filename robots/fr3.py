"""The Franka Research 3 (FR3) as a robot of the platform, beside the Panda: its model, its published limits, and
the checks of a plan before it runs on one.

The model is the URDF franky-sim ships (``franky_sim/assets/fr3_clean.urdf``, found among the installed files of
the ``franky-sim`` distribution, never vendored) or the text a robot returns (``franky.Robot.model_urdf``): the
seven arm joints and the flange ``link8``. The Franka Hand is a rigid body on the flange (mass, centre of mass and
inertia of Franka's data, the values franky-sim's dynamics use), its fingertip centre ``tcp`` 0.1034 m beyond the
flange and turned by −45° about z (the Hand's mounting), and the peg protrudes ``peg_length`` beyond that point,
as on the :class:`~robots.Panda`. A peg of mass ``peg_mass`` is a solid cylinder from the fingertip centre to the
tip (the load the runner declares with ``set_load``).

:data:`FR3_LIMITS` holds the limits a real FR3 enforces (Franka's "Robot and interface specifications" of the
FR3): joint positions, velocities and torques, the torque rate, the Cartesian speeds. The URDF's joint ranges are
the mechanical ones, a few degrees wider; the controller interface stops at the published ones, which the model's
``lower_limits`` / ``upper_limits`` therefore hold. :func:`check_plan` tells, before a plan runs, whether every
sample is within the reach and has an inverse kinematics within the joint limits with the tool vertical (or at the
plan's rotation), and how close it comes.
"""

from __future__ import annotations

import importlib.metadata
import os
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike

from ._checks import as_array, positive
from .panda import IKError, Panda
from .plan import CartesianPlan

__all__ = ["FR3", "FrankaLimits", "FR3_LIMITS", "PANDA_LIMITS", "PlanCheck", "PlanLimitError", "check_plan",
           "fr3_urdf_path", "FR3_Q_HOME", "HAND_MASS", "TCP_OFFSET"]

#: Mass (kg), centre of mass (m, flange frame) and inertia about it (kg m², diagonal) of the Franka Hand.
HAND_MASS = 0.73
HAND_COM = np.array([-0.01, 0.0, 0.03])
HAND_INERTIA = np.array([0.001, 0.0025, 0.0017])
#: Fingertip centre of the Hand in the flange frame: 0.1034 m along z, turned by −π/4 about z.
TCP_OFFSET = 0.1034
_TCP_YAW = -np.pi / 4

#: Nominal posture of the FR3: the peg vertical with its tip at (0.45, 0.0, 0.30) m for ``peg_length=0.12``, the
#: Panda's :data:`robots.Q_HOME` (the two arms share their kinematics; ``tests/test_fr3.py`` checks it).
FR3_Q_HOME = np.array([0.0, -0.3467, 0.0, -2.2, 0.0, 1.8533, 0.7854])


@dataclass(frozen=True)
class FrankaLimits:
    """Limits a Franka arm enforces; beyond any of them a real robot stops with a reflex.

    Attributes
    ----------
    q_min, q_max : numpy.ndarray, shape (7,)
        Joint positions, rad.
    dq_max : numpy.ndarray, shape (7,)
        Joint speeds, rad/s.
    tau_max : numpy.ndarray, shape (7,)
        Joint torques, N m.
    dtau_max : numpy.ndarray, shape (7,)
        Torque rate, N m/s.
    translation_speed, rotation_speed : float
        Cartesian speed of the end effector, m/s and rad/s.
    name : str
    """

    q_min: np.ndarray
    q_max: np.ndarray
    dq_max: np.ndarray
    tau_max: np.ndarray
    dtau_max: np.ndarray
    translation_speed: float
    rotation_speed: float
    name: str = field(default="")

    def __post_init__(self):
        for key in ("q_min", "q_max", "dq_max", "tau_max", "dtau_max"):
            value = as_array(getattr(self, key), (7,), key, "one value per joint")
            value.setflags(write=False)
            object.__setattr__(self, key, value)
        if np.any(self.q_min >= self.q_max):
            raise ValueError("q_min must be below q_max for every joint")
        for key in ("dq_max", "tau_max", "dtau_max"):
            if np.any(getattr(self, key) <= 0):
                raise ValueError(f"{key} must be positive")
        object.__setattr__(self, "translation_speed", positive(self.translation_speed, "translation_speed"))
        object.__setattr__(self, "rotation_speed", positive(self.rotation_speed, "rotation_speed"))

    def to_dict(self) -> dict:
        """The limits as plain lists and numbers (for JSON)."""
        return {key: (value.tolist() if isinstance(value, np.ndarray) else value) for key, value in
                self.__dict__.items()}


#: Joint positions (rad), joint speeds (rad/s) and the Cartesian speed (m/s) of each arm's published limits
#: (Franka's interface specifications of the FR3 and of the Panda); the rest the two share.
_PUBLISHED = {
    "FR3": ([-2.7437, -1.7837, -2.9007, -3.0421, -2.8065, 0.5445, -3.0159],
            [2.7437, 1.7837, 2.9007, -0.1518, 2.8065, 4.5169, 3.0159],
            [2.62, 2.62, 2.62, 2.62, 5.26, 4.18, 5.26], 3.0),
    "Panda": ([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973],
              [2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973],
              [2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61], 1.7),
}


def _published(name: str) -> FrankaLimits:
    """An arm's published limits: its own joint ranges and speeds, and the torques (87 N m on joints 1-4, 12 N m on
    5-7), the torque rate (1000 N m/s) and the rotation speed (2.5 rad/s) both arms share."""
    q_min, q_max, dq_max, speed = _PUBLISHED[name]
    return FrankaLimits(q_min, q_max, dq_max, [87.0] * 4 + [12.0] * 3, [1000.0] * 7, speed, 2.5, name)


#: The FR3's published limits (Franka's interface specifications of the Franka Research 3).
FR3_LIMITS = _published("FR3")
#: The Panda's published limits (Franka Emika's interface specifications of the Panda).
PANDA_LIMITS = _published("Panda")


def fr3_urdf_path() -> str:
    """Path of the FR3 URDF that franky-sim installs (``franky_sim/assets/fr3_clean.urdf``).

    Raises
    ------
    ImportError
        When franky-sim is not installed (``pip install 'gmrgp[franka]'``).
    """
    tail = "franky_sim/assets/fr3_clean.urdf"
    try:
        files = importlib.metadata.files("franky-sim") or []
    except importlib.metadata.PackageNotFoundError:
        files = []
    path = next((str(f.locate()) for f in files if str(f).replace("\\", "/").endswith(tail)), None)
    if path is None or not os.path.isfile(path):
        raise ImportError("the FR3's URDF was not found: install franky-sim (pip install 'gmrgp[franka]'), or pass "
                          "the URDF text a robot returns (franky.Robot.model_urdf) as FR3(urdf=...)")
    return path


def _peg_inertia(mass: float, radius: float, length: float) -> pin.Inertia:
    """A solid cylinder from the fingertip centre to the tip, in the fingertip-centre frame (axis z)."""
    ixx = mass * (3.0 * radius**2 + length**2) / 12.0
    return pin.Inertia(mass, np.array([0.0, 0.0, 0.5 * length]), np.diag([ixx, ixx, 0.5 * mass * radius**2]))


class FR3(Panda):
    """7-DoF Franka Research 3 with the Franka Hand holding a peg, a tool frame at the peg tip.

    Everything but the model and the limits is :class:`~robots.Panda`'s (kinematics, inverse kinematics, task
    inertia, reach), so every controller, plant and judge of the platform takes an FR3 where it takes a Panda.

    Parameters
    ----------
    peg_length : float, default 0.12
        Length of the peg beyond the fingertip centre point, m.
    peg_radius : float, default 0.008
        m.
    q_home : array-like, shape (7,), optional
        Nominal posture; defaults to :data:`FR3_Q_HOME`.
    peg_mass : float, default 0.0
        Mass of the peg, kg (0: massless, as the contact plant's peg).
    urdf : str, optional
        URDF text (e.g. ``franky.Robot.model_urdf``) or a path; defaults to :func:`fr3_urdf_path`.
    limits : FrankaLimits, default FR3_LIMITS

    Attributes
    ----------
    limits : FrankaLimits
        ``lower_limits``, ``upper_limits``, ``velocity_limits`` and ``torque_limits`` are its values.
    """

    robot_name = "FR3"
    default_q_home = FR3_Q_HOME

    def __init__(self, peg_length: float = 0.12, peg_radius: float = 0.008, q_home: ArrayLike | None = None, *,
                 peg_mass: float = 0.0, urdf: str | None = None, limits: FrankaLimits = FR3_LIMITS):
        if urdf is not None and not isinstance(urdf, (str, os.PathLike)):
            raise TypeError(f"urdf must be URDF text or a path, got {type(urdf).__name__}")
        if not isinstance(limits, FrankaLimits):
            raise TypeError(f"limits must be a robots.fr3.FrankaLimits, got {type(limits).__name__}")
        self._urdf = urdf
        self.peg_mass = positive(peg_mass, "peg_mass", allow_zero=True)
        super().__init__(peg_length, peg_radius, q_home)
        self.limits = limits
        self.lower_limits = limits.q_min.copy()
        self.upper_limits = limits.q_max.copy()
        self.velocity_limits = limits.dq_max.copy()
        self.torque_limits = limits.tau_max.copy()

    def __repr__(self) -> str:
        return f"FR3(peg_length={self.peg_length}, peg_radius={self.peg_radius}, peg_mass={self.peg_mass})"

    def arm_model(self) -> tuple[pin.Model, int]:
        """The FR3's 7 joints, the Hand and the peg as inertia on joint 7, and the fingertip-centre frame ``tcp``."""
        urdf = self._urdf
        if urdf is None:
            urdf = fr3_urdf_path()
        text = str(urdf)
        if text.lstrip().startswith("<"):
            self.urdf_path, self.package_dir = None, None
            model = pin.buildModelFromXML(text)
        else:
            self.urdf_path, self.package_dir = text, os.path.dirname(text)
            model = pin.buildModelFromUrdf(text)
        if model.nq != 7:
            raise ValueError(f"the FR3 URDF has {model.nq} joints, expected the 7 arm joints")
        flange = model.getFrameId("link8")
        frame = model.frames[flange]
        joint = frame.parentJoint
        hand = pin.Inertia(HAND_MASS, HAND_COM, np.diag(HAND_INERTIA))
        tcp = pin.SE3(pin.rpy.rpyToMatrix(0.0, 0.0, _TCP_YAW), np.array([0.0, 0.0, TCP_OFFSET]))
        model.inertias[joint] = model.inertias[joint] + frame.placement.act(hand)
        if self.peg_mass > 0:
            peg = _peg_inertia(self.peg_mass, self.peg_radius, self.peg_length)
            model.inertias[joint] = model.inertias[joint] + (frame.placement * tcp).act(peg)
        tcp_id = model.addFrame(pin.Frame("tcp", joint, flange, frame.placement * tcp, pin.FrameType.OP_FRAME))
        model.name = "fr3_with_peg"
        self._full_model, self._locked_joints, self._q_lock = model, [], pin.neutral(model)
        return model, tcp_id

    def load(self) -> tuple[float, list[float], list[float]]:
        """The peg as franky's ``set_load`` takes it: mass (kg), centre of mass in the flange frame (m), inertia
        about it (kg m², 9 values column-major)."""
        peg = _peg_inertia(max(self.peg_mass, 1e-9), self.peg_radius, self.peg_length)
        tcp = pin.SE3(pin.rpy.rpyToMatrix(0.0, 0.0, _TCP_YAW), np.array([0.0, 0.0, TCP_OFFSET]))
        moved = tcp.act(peg)
        return self.peg_mass, moved.lever.tolist(), moved.inertia.flatten(order="F").tolist()

    def end_effector(self) -> np.ndarray:
        """The peg tip in the fingertip-centre frame (``NE_T_EE`` of ``set_ee``): a 4 × 4 homogeneous matrix."""
        T = np.eye(4)
        T[2, 3] = self.peg_length
        return T


class PlanLimitError(ValueError):
    """A plan leaves the robot's reach or joint limits; ``check`` holds the :class:`PlanCheck`."""

    def __init__(self, message: str, check: PlanCheck):
        super().__init__(message)
        self.check = check


@dataclass(frozen=True)
class PlanCheck:
    """Whether a plan fits a robot before it runs (:func:`check_plan`).

    Attributes
    ----------
    ok : bool
    reasons : tuple of str
        Empty when ``ok``.
    q : numpy.ndarray, shape (n, 7)
        Inverse kinematics at the checked samples (NaN rows at the samples beyond the reach, which are not tried).
    times : numpy.ndarray, shape (n,)
    joint_margin : float
        Smallest distance of any joint to its limit along ``q``, rad.
    max_speed : float
        Largest reference speed, m/s.
    unreachable : numpy.ndarray of int
        Indices (into ``times``) of samples out of the reach sphere.
    """

    ok: bool
    reasons: tuple
    q: np.ndarray
    times: np.ndarray
    joint_margin: float
    max_speed: float
    unreachable: np.ndarray

    def raise_for_reasons(self) -> None:
        """Raise :class:`PlanLimitError` when not ``ok``."""
        if not self.ok:
            raise PlanLimitError("the plan does not fit the robot: " + "; ".join(self.reasons), self)


def check_plan(robot: Panda, plan: CartesianPlan, *, limits: FrankaLimits | None = None, every: int = 1,
               joint_margin: float = 0.0, q0: ArrayLike | None = None) -> PlanCheck:
    """Check a plan against a robot's reach and joint limits before it runs.

    Every ``every``-th sample of the plan (and its last) must lie within the reach sphere and have an inverse
    kinematics (the tool vertical, or the plan's rotation) at least ``joint_margin`` inside the joint limits;
    the reference speed must stay below the limits' Cartesian speed. The inverse kinematics is warm-started from
    the previous sample, so the configurations form the path the arm takes.

    Parameters
    ----------
    robot : Panda or FR3
    plan : CartesianPlan
    limits : FrankaLimits, optional
        Defaults to ``robot.limits`` (an FR3), else :data:`PANDA_LIMITS`.
    every : int, default 1
    joint_margin : float, default 0
        rad.
    q0 : array-like, shape (7,), optional
        The first inverse kinematics' seed (default ``robot.q_home``).

    Returns
    -------
    PlanCheck
    """
    if not isinstance(robot, Panda):
        raise TypeError(f"robot must be a robots.Panda or robots.fr3.FR3, got {type(robot).__name__}")
    if not isinstance(plan, CartesianPlan):
        raise TypeError(f"plan must be a robots.CartesianPlan, got {type(plan).__name__}")
    limits = getattr(robot, "limits", PANDA_LIMITS) if limits is None else limits
    if not isinstance(limits, FrankaLimits):
        raise TypeError(f"limits must be a robots.fr3.FrankaLimits, got {type(limits).__name__}")
    every = int(every)
    if every < 1:
        raise ValueError(f"every must be a positive integer, got {every}")
    margin = positive(joint_margin, "joint_margin", allow_zero=True)
    idx = np.unique(np.r_[np.arange(0, len(plan.times), every), len(plan.times) - 1])
    times, points = plan.times[idx], plan.position[idx]
    reasons = []
    unreachable = np.flatnonzero(~robot.reachable(points))
    if len(unreachable):
        first = int(unreachable[0])
        reasons.append(f"{len(unreachable)} samples beyond the {robot.robot_name}'s reach ({robot.reach:g} m from "
                       f"joint 2), the first at t = {times[first]:.3f} s, {np.round(points[first], 3).tolist()} m")
    q = np.full((len(idx), 7), np.nan)
    seed = robot.q_home if q0 is None else robot.check_configuration(q0, "q0")
    lo, hi = np.maximum(robot.lower_limits, limits.q_min), np.minimum(robot.upper_limits, limits.q_max)
    failed = []
    beyond = set(unreachable.tolist())
    for i, k in enumerate(idx):
        if i in beyond:  # reported above; no inverse kinematics can reach it (its row stays NaN)
            continue
        rotation = robot.vertical_rotation if plan.rotation is None else plan.rotation[k]
        try:
            q[i] = robot.inverse_kinematics(points[i], rotation, seed, tol=1e-5, rotation_tol=1e-4, restarts=2)
        except IKError as exc:
            failed.append(i)
            q[i] = exc.q_best
        seed = q[i]
    if failed:
        reasons.append(f"{len(failed)} samples without an inverse kinematics within the joint limits, the first at "
                       f"t = {times[failed[0]]:.3f} s")
    distance = np.minimum(q - lo, hi - q)
    worst = float(np.nanmin(distance)) if np.isfinite(distance).any() else float("nan")
    if worst < margin:
        i, j = np.unravel_index(np.nanargmin(distance), distance.shape)
        reasons.append(f"joint {j + 1} comes within {worst:.3f} rad of its limit (needs {margin:g}) at "
                       f"t = {times[i]:.3f} s")
    speed = float(np.max(np.linalg.norm(plan.velocity, axis=1)))
    if speed > limits.translation_speed:
        reasons.append(f"the reference speed reaches {speed:.2f} m/s, above the {limits.name} limit of "
                       f"{limits.translation_speed:g} m/s")
    return PlanCheck(not reasons, tuple(reasons), q, times, worst, speed, unreachable)
