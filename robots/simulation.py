"""Forward-dynamics simulation of the Panda under a torque controller driven by a Cartesian plan.

Each simulation step (``sim_dt``, 1 ms by default) computes the joint acceleration with the articulated-body
algorithm ``q̈ = ABA(q, q̇, τ - b q̇ + J_pᵀ F_ext)`` and integrates semi-implicitly (symplectic Euler)
``q̇ ← q̇ + dt q̈``, ``q ← pin.integrate(q, dt q̇)``. The controller runs every ``control_dt`` (a multiple of
``sim_dt``) and its torque, clipped to the Panda's torque limits, is held in between (zero-order hold).

Controller hand-off (the protocol of :class:`~robots.TorqueController`): ``step(k, q, q̇)`` returns
``(τ, q̈)``, where ``q̈`` is the joint acceleration the torque produces on ``controller.model`` with
``controller.joint_damping`` at that state, or ``None`` when the controller does not have it. The first
simulation step after each control instant starts from the very state the controller evaluated; when the
controller models this robot (same ``Model`` object and joint damping) and the torque is applied unmodified (not
clipped, no push), its ``q̈`` replaces the ABA pass (they agree to rounding; the speed-up is measured by
``examples/bench_robots.py``). All other steps use ABA on the simulator's own ``Data``.

Plants: the same loop steps any world with the small interface of :class:`Plant` (its ``timestep``, ``new_data``
and ``step(data, τ, wrench) -> (q, q̇, contacts)``), such as the MuJoCo contact plant of :mod:`robots.physics`:
saturation, pushes, log, callback and the divergence check (:class:`SimulationDivergedError`, with the log and the
index of the integration step) are the same on every plant.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import Protocol, runtime_checkable

import numpy as np
import pinocchio as pin

from ._checks import as_array, positive
from ._deprecation import moved_name
from ._threads import single_blas_thread
from .controller import OperationalSpaceController, TorqueController
from .panda import LWA, Panda
from .physics import MujocoPlant, plant_controller, resolve_plant
from .plan import CartesianPlan, PlanSamples
from .sanity import check_start, physical_checks, physical_warnings

__all__ = ["Plant", "Push", "SimulationLog", "SimulationDivergedError", "SimulationWarning", "push_schedule",
           "simulate", "substeps", "DAMPED_WARN_S", "TRACKING_WARN_M"]

#: |q̇|² beyond which the state is declared diverged even if finite, (rad/s)².
_DIVERGED_SPEED2 = 1e8

#: simulate warns when the singularity damping of the task inertia was active for longer than this in all, s
DAMPED_WARN_S = 0.1
#: simulate warns when the tool is further than this from the plan's reference (without pushes), m
TRACKING_WARN_M = 0.01


class SimulationWarning(UserWarning):
    """A simulation ran but should not be trusted as it is: long singularity damping, or a large tracking error."""


@dataclass(frozen=True)
class Push:
    """A constant external wrench on the tool point over ``[start, start + duration)``.

    Parameters
    ----------
    force : array-like, shape (3,)
        Force in world axes applied at the peg tip, N.
    start, duration : float
        Seconds from the start of the simulation.
    moment : array-like, shape (3,), default zero
        Moment in world axes, N m.
    """

    force: np.ndarray
    start: float
    duration: float
    moment: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self):
        object.__setattr__(self, "force", as_array(self.force, (3,), "push force", "N in world axes"))
        object.__setattr__(self, "moment", as_array(self.moment, (3,), "push moment", "N m in world axes"))
        object.__setattr__(self, "start", positive(self.start, "push start", allow_zero=True))
        object.__setattr__(self, "duration", positive(self.duration, "push duration"))


@dataclass(frozen=True, eq=False, repr=False)
class SimulationLog:
    """Trajectory of a simulation, one row per control instant (``N = n_control_steps + 1``).

    Attributes
    ----------
    t : numpy.ndarray, shape (N,)
        Time, s (the plan's clock).
    q, dq : numpy.ndarray, shape (N, 7)
        Joint positions (rad) and velocities (rad/s).
    tau : numpy.ndarray, shape (N, 7)
        Applied (clipped) controller torque held from ``t[k]`` to ``t[k+1]``, N m.
    tool_position : numpy.ndarray, shape (N, 3)
        Peg-tip position, m.
    reference, reference_velocity : numpy.ndarray, shape (N, 3)
        Plan reference ``p*`` (m) and ``v*`` (m/s).
    stiffness, damping : numpy.ndarray, shape (N, 3, 3), or (N, 6, 6) for a pose plan
        Plan gains ``K_p`` (1/s²) and ``K_d`` (1/s).
    tool_rotation : numpy.ndarray, shape (N, 3, 3)
        Tool rotation (computed on first access from ``q``).
    task_inertia : numpy.ndarray, shape (N, 3, 3)
        Translational task inertia ``Λ_pos = ((J M⁻¹ Jᵀ)_pp)⁻¹`` (kg) along the trajectory (computed on first
        access from ``q``, outside the timed loop).
    stiffness_physical : numpy.ndarray, shape (N, 3, 3)
        ``Λ_pos K_p``, N/m: the static force per metre of tool displacement under the operational-space
        controller (also computed on first access).
    external_force, external_moment : numpy.ndarray, shape (N, 3)
        Push force (N) and moment (N m) acting at ``t[k]``.
    saturated : numpy.ndarray of bool, shape (N,)
        The controller torque exceeded a joint torque limit at that step and was clipped.
    n_saturated : int
        Number of saturated control steps; ``n_saturated_joint`` (7,) counts per joint.
    n_damped : int
        Control steps where the singularity damping of the task inertia was active.
    sim_dt, control_dt : float
        Step sizes, s.
    wall_time : float
        Seconds spent in the integration loop.
    """

    t: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    tau: np.ndarray
    tool_position: np.ndarray
    reference: np.ndarray
    reference_velocity: np.ndarray
    stiffness: np.ndarray
    damping: np.ndarray
    external_force: np.ndarray
    external_moment: np.ndarray
    saturated: np.ndarray
    n_saturated: int
    n_saturated_joint: np.ndarray
    n_damped: int
    sim_dt: float
    control_dt: float
    wall_time: float
    pushes: tuple = field(default=())
    panda: Panda | None = field(default=None, repr=False)
    contacts: object = field(default=None, repr=False)  # robots.contact.ContactLog of a physical (MuJoCo) run

    @cached_property
    def task_inertia(self) -> np.ndarray:
        """``Λ_pos`` (N, 3, 3), kg."""
        if self.panda is None:
            return np.full((len(self.t), 3, 3), np.nan)
        return self.panda.translational_inertias(self.q)

    @cached_property
    def stiffness_physical(self) -> np.ndarray:
        """``Λ_pos K_p`` (N, 3, 3), N/m (the position block of a pose plan's 6 × 6 ``K_p``)."""
        return self.task_inertia @ self.stiffness[:, :3, :3]

    @cached_property
    def tool_rotation(self) -> np.ndarray:
        """Tool rotation (N, 3, 3) along the trajectory, from ``q`` (computed on first access)."""
        if self.panda is None:
            return np.full((len(self.t), 3, 3), np.nan)
        return np.array([self.panda.forward_kinematics(q).rotation for q in self.q])

    @property
    def tracking_error(self) -> np.ndarray:
        """``|p - p*|`` per sample, shape (N,), m."""
        return np.linalg.norm(self.tool_position - self.reference, axis=1)

    @property
    def real_time_factor(self) -> float:
        """Simulated seconds per wall-clock second."""
        return float((self.t[-1] - self.t[0]) / self.wall_time) if self.wall_time > 0 else np.inf

    def summary(self) -> dict:
        """The checks to read after a run, as plain numbers.

        Returns
        -------
        dict
            ``max_tracking_error_m`` and ``rms_tracking_error_m`` (|p − p*|), ``t_max_tracking_error_s``,
            ``n_damped`` and ``damped_s`` (control steps, and seconds, under singularity damping), ``n_saturated``
            (steps with a clipped torque), ``final_error_m``, and the thresholds of :func:`simulate`'s warnings,
            ``tracking_warn_m`` (:data:`TRACKING_WARN_M`) and ``damped_warn_s`` (:data:`DAMPED_WARN_S`).
        """
        err = self.tracking_error
        k = int(np.argmax(err))
        return {"max_tracking_error_m": float(err[k]), "t_max_tracking_error_s": float(self.t[k]),
                "rms_tracking_error_m": float(np.sqrt(np.mean(err**2))), "final_error_m": float(err[-1]),
                "n_damped": int(self.n_damped), "damped_s": float(self.n_damped * self.control_dt),
                "n_saturated": int(self.n_saturated), "tracking_warn_m": TRACKING_WARN_M,
                "damped_warn_s": DAMPED_WARN_S, **physical_checks(self)}

    def __repr__(self) -> str:
        s = self.summary()
        return (f"SimulationLog({len(self.t)} control steps, t = {self.t[0]:g}..{self.t[-1]:g} s, tracking error "
                f"max {1e3 * s['max_tracking_error_m']:.3g} mm, rms {1e3 * s['rms_tracking_error_m']:.3g} mm, "
                f"{s['n_damped']} damped, {s['n_saturated']} saturated steps)")


class SimulationDivergedError(RuntimeError):
    """The simulated state became non-finite (or beyond 10⁴ rad/s).

    Attributes
    ----------
    step : int
        Index of the simulation step (of ``sim_dt``) after which the state diverged.
    time : float
        Simulation time of that step, s.
    log : SimulationLog
        The log up to the last finite control instant.
    """

    def __init__(self, message: str, step: int, time: float, log: SimulationLog | None):
        super().__init__(message)
        self.step = step
        self.time = time
        self.log = log


def simulate(panda: Panda, plan: CartesianPlan, controller: TorqueController | None = None,
             q0: np.ndarray | None = None, dq0: np.ndarray | None = None, *, sim_dt: float = 1e-3,
             control_dt: float = 1e-3, duration: float | None = None, push: Push | list[Push] | None = None,
             joint_damping: float | np.ndarray = 0.0, single_thread_blas: bool = True, reuse_acceleration: bool = True,
             callback: Callable[[int, float, np.ndarray, np.ndarray], None] | None = None,
             plant: object = "pinocchio", warn: bool = True) -> SimulationLog:
    """Simulate the Panda tracking ``plan``: one loop (controller, saturation, log, divergence check, pushes,
    callback) stepping Pinocchio's ABA or a plant (:class:`Plant`).

    After the run, read ``log.summary()``; a :class:`SimulationWarning` says when the singularity damping was active
    for more than :data:`DAMPED_WARN_S` or, in a run without pushes of an operational-space controller on the
    Pinocchio plant (no contact), the tracking error exceeded :data:`TRACKING_WARN_M`, with what to change.

    Parameters
    ----------
    panda : Panda
    plan : CartesianPlan
        Use ``CartesianPlan.from_lqr(lqr_plan)`` for the control package's plans.
    controller : TorqueController, optional
        Defaults to ``OperationalSpaceController(panda, joint_damping=joint_damping)`` (a perfect model), or for a
        MuJoCo plant the one that compensates its damping and models its armature (``physics.plant_controller``).
    q0, dq0 : array-like, shape (7,), optional
        Initial state; default: the inverse kinematics of ``plan.position[0]`` with the controller's tool orientation
        (seeded at ``panda.q_home``), and the minimum-norm velocity giving the tool the plan's initial velocity.
    sim_dt : float, default 1e-3
        Integration step of the Pinocchio plant, s (a plant object steps at its own ``timestep``).
    control_dt : float, default 1e-3
        Controller period, an integer multiple of the integration step; the torque is held in between.
    duration : float, optional
        Simulated time, s; defaults to ``plan.duration`` (the plan holds its last sample afterwards).
    push : Push or list of Push, optional
        External wrenches on the tool, times in seconds from the start (the controller does not know them).
    joint_damping : float or array-like, shape (7,), default 0
        Viscous joint damping ``b`` of the Pinocchio plant, N m s/rad.
    single_thread_blas : bool, default True
        Limit BLAS to one thread during the loop (threadpoolctl, when installed).
    reuse_acceleration : bool, default True
        On the Pinocchio plant, use the joint acceleration a controller's step returns in place of an ABA pass when
        it is valid for this robot (see the module notes); ``False`` runs ABA on every step (same to rounding).
    callback : callable, optional
        ``callback(k, t, q, dq)`` at every control instant ``k`` (time ``t``), before the controller; the state
        arrays must not be modified. It may switch the controller's plan from step ``k`` on
        (:meth:`OperationalSpaceController.set_plan`).
    plant : {"pinocchio", "mujoco"}, robots.physics.MujocoPlant or a Plant, default "pinocchio"
        Pinocchio's ABA (no contact), MuJoCo with contacts (``"mujoco"``: the robot over a table; a ``MujocoPlant``
        carries its scene and bore), or any object with :class:`Plant`'s interface. The log of a plant with contacts
        carries ``contacts`` (:class:`robots.contact.ContactLog`); its ``sim_dt`` is the plant's ``timestep``.
    warn : bool, default True
        Issue the :class:`SimulationWarning` of the checks above.

    Returns
    -------
    SimulationLog

    Raises
    ------
    SimulationDivergedError
        When the state becomes non-finite (or beyond 1e4 rad/s), on every plant: with the index of the
        integration step, its time and the log up to the last finite control instant.
    ValueError
        For configurations of the wrong size, non-finite inputs or inconsistent step sizes.
    """
    world, controller = _world(panda, plant, controller)
    setup = _setup(panda, plan, controller, q0, dq0, sim_dt, control_dt, duration, push, joint_damping, world)
    if callback is not None and not callable(callback):
        raise TypeError(f"callback must be callable, got {type(callback).__name__}")
    with single_blas_thread(single_thread_blas):
        log = _run(panda, setup, callback, world, bool(reuse_acceleration))
    if warn:  # in contact the tracking error is the contact's: only the damping is checked
        tracking = world is None and isinstance(setup.controller, OperationalSpaceController)
        for message in run_warnings(log, tracking) + physical_warnings(log):
            warnings.warn(message, SimulationWarning, stacklevel=2)
    return log


@runtime_checkable
class Plant(Protocol):
    """The small interface of a simulated world that :func:`simulate` steps (:class:`robots.physics.MujocoPlant` is
    one). The loop, the saturation, the pushes' schedule, the log and the divergence check are :func:`simulate`'s.

    ``timestep`` : float
        Its integration step, s (the control period is an integer number of them).
    ``new_data(q, dq)``
        A fresh state of the world with the robot at joint positions ``q`` and velocities ``dq`` (7,).
    ``step(data, tau, wrench) -> (q, dq, contacts)``
        One ``timestep`` under joint torques ``tau`` (7,) and ``wrench`` (6,) ``[force, moment]`` at the tool in world
        axes (or None); returns the robot's new joint positions and velocities (fresh arrays) and the step's
        contacts (None without contact), which ``contact_recorder``'s ``record(row, contacts, weight)`` reads.
    ``contact_recorder(data, n_rows)`` (optional)
        A recorder of the contacts of a run of ``n_rows`` control instants starting at ``data``'s state, with
        ``record(row, contacts, weight)`` and ``log(t) -> robots.contact.ContactLog``.
    """

    timestep: float

    def new_data(self, q: np.ndarray, dq: np.ndarray) -> object: ...

    def step(self, data: object, tau: np.ndarray, wrench: np.ndarray | None
             ) -> tuple[np.ndarray, np.ndarray, object]: ...


def _world(panda: Panda, plant: object, controller: TorqueController | None):
    """The plant object of ``plant`` (None: Pinocchio's ABA) and the controller (the plant's default when None)."""
    if isinstance(plant, str) and plant == "pinocchio":
        return None, controller
    if isinstance(plant, (str, MujocoPlant)):
        plant = resolve_plant(plant, panda)
        return plant, plant_controller(panda, plant) if controller is None else controller
    if not isinstance(plant, Plant):
        raise TypeError("plant must be 'pinocchio', 'mujoco', a robots.physics.MujocoPlant or an object with "
                        f"timestep, new_data and step (robots.simulation.Plant), got {type(plant).__name__}")
    return plant, controller


def run_warnings(log: SimulationLog, tracking: bool = True) -> list[str]:
    """The messages of :func:`simulate`'s checks (module constants :data:`DAMPED_WARN_S`, :data:`TRACKING_WARN_M`);
    ``tracking``: the controller tracks the plan (the tracking error is checked)."""
    s, out = log.summary(), []
    if s["damped_s"] > DAMPED_WARN_S:
        out.append(f"the singularity damping of the task inertia was active for {s['n_damped']} control steps "
                   f"({s['damped_s']:.2f} s, more than {DAMPED_WARN_S:g} s): the arm ran near a stretched or singular "
                   "posture, where it is softer than planned in one direction. Move the plan towards the robot's "
                   "base (robots.transform_plan; robots.check_reach tells which samples are out of the safe "
                   "region, robots.workspace.VERTICAL_BOX where the tool can be held vertical)")
    if tracking and not log.pushes and s["max_tracking_error_m"] > TRACKING_WARN_M:
        where = (f"the tool was {1e3 * s['max_tracking_error_m']:.1f} mm from the plan's reference at "
                 f"t = {s['t_max_tracking_error_s']:.2f} s (more than {1e3 * TRACKING_WARN_M:g} mm)")
        start = float(log.tracking_error[0])
        if start > TRACKING_WARN_M:
            out.append(f"{where}: the run started {1e3 * start:.1f} mm from the plan's first position (q0): start "
                       "at the plan's start (leave q0 None), or read log.summary() after the approach")
        else:
            causes = []
            step = np.linalg.norm(np.diff(log.reference, axis=0), axis=1)
            moved = log.control_dt * np.maximum(np.linalg.norm(log.reference_velocity[1:], axis=1),
                                                np.linalg.norm(log.reference_velocity[:-1], axis=1))
            jumps = np.flatnonzero(step - moved > 0.5 * TRACKING_WARN_M)  # a switch to a plan starting elsewhere
            if jumps.size:
                k = int(jumps[0])
                causes.append(f"the reference jumped by {1e3 * step[k]:.1f} mm at t = {log.t[k + 1]:.2f} s (a new "
                              "plan starting away from the tool): start new plans at the current state")
            if s["n_damped"]:
                causes.append(f"{s['n_damped']} steps under singularity damping: move the plan into the workspace")
            if s["n_saturated"]:
                causes.append(f"{s['n_saturated']} torque-saturated steps: slow the motion down")
            if not causes:
                causes.append("no damping, no saturation and no jump of the reference: the plan's gains and "
                              "feedforward do not hold the tool on its reference; stiffen it (a smaller control "
                              "weight R) or check that its accelerations match its positions")
            out.append(f"{where}; {'; '.join(causes)} (log.summary() has the numbers)")
    return out


@dataclass(eq=False)
class _Setup:
    """Validated inputs of one simulation and the schedules derived from them."""

    controller: TorqueController
    q: np.ndarray
    dq: np.ndarray
    sim_dt: float
    control_dt: float
    sub: int  # simulation steps per control step
    t_ctrl: np.ndarray  # (n_ctrl + 1,) control instants
    samples: PlanSamples
    b: np.ndarray  # joint damping (7,)
    pushes: tuple
    ext: np.ndarray  # (n_sim, 6) external [force, moment] per simulation step
    active: list  # (n_sim,) a push acts during that simulation step


def _setup(panda, plan, controller, q0, dq0, sim_dt, control_dt, duration, push, joint_damping, world) -> _Setup:
    if not isinstance(panda, Panda):
        raise TypeError(f"panda must be a robots.Panda, got {type(panda).__name__}")
    if not isinstance(plan, CartesianPlan):
        raise TypeError(f"plan must be a robots.CartesianPlan (use CartesianPlan.from_lqr), got {type(plan).__name__}")
    sim_dt = positive(sim_dt, "sim_dt") if world is None else positive(world.timestep, "plant timestep")
    control_dt = positive(control_dt, "control_dt")
    sub = substeps(control_dt, sim_dt, "sim_dt" if world is None else "the plant's timestep")
    duration = plan.duration if duration is None else positive(duration, "duration")
    n_ctrl = max(1, int(round(duration / control_dt)))
    b = np.asarray(joint_damping, dtype=float)
    b = np.full(7, float(b)) if b.ndim == 0 else as_array(b, (7,), "joint_damping", "N m s/rad per joint")
    if np.any(b < 0):
        raise ValueError(f"joint_damping must be non-negative, got {b}")
    if controller is None:
        controller = OperationalSpaceController(panda, joint_damping=b)
    elif not isinstance(controller, TorqueController):
        raise TypeError(f"controller must be a robots.TorqueController, got {type(controller).__name__}")
    pushes = () if push is None else tuple(push) if isinstance(push, (list, tuple)) else (push,)
    for p in pushes:
        if not isinstance(p, Push):
            raise TypeError(f"push must be a robots.Push or a list of them, got {type(p).__name__}")
    q, dq = _initial_state(panda, plan, controller, q0, dq0)
    t_ctrl = float(plan.times[0]) + control_dt * np.arange(n_ctrl + 1)
    ext, active = push_schedule(pushes, n_ctrl * sub, sim_dt)
    return _Setup(controller, q, dq, sim_dt, control_dt, sub, t_ctrl, plan.sample(t_ctrl), b, pushes, ext, active)


def _initial_state(panda: Panda, plan: CartesianPlan, controller: TorqueController, q0, dq0):
    rotation = plan.rotation[0] if plan.has_orientation else getattr(controller, "rotation", panda.vertical_rotation)
    if q0 is None:
        q0 = panda.inverse_kinematics(plan.position[0], rotation, panda.q_home)
    q = panda.check_configuration(q0, "q0").copy()
    if dq0 is None:
        J0 = panda.tool_jacobian(q)
        omega = plan.angular_velocity[0] if plan.has_orientation else np.zeros(3)
        dq = np.linalg.lstsq(J0, np.concatenate([plan.velocity[0], omega]), rcond=None)[0]
    else:
        dq = as_array(dq0, (7,), "dq0", "joint velocity, rad/s").copy()
    return q, dq


def push_schedule(pushes: Sequence[Push], n_steps: int, sim_dt: float) -> tuple[np.ndarray, list[bool]]:
    """External wrench per simulation step and whether a push acts then.

    Parameters
    ----------
    pushes : sequence of Push
    n_steps : int
        Number of simulation steps.
    sim_dt : float
        Simulation step, s; step ``i`` covers ``[i sim_dt, (i + 1) sim_dt)`` and a push acts on the steps that
        start within ``[start, start + duration)``.

    Returns
    -------
    wrench : numpy.ndarray, shape (n_steps, 6)
        ``[force, moment]`` summed over the pushes, N and N m.
    active : list of bool, length n_steps
    """
    active = [False] * n_steps
    ext = np.zeros((n_steps, 6))
    for p in pushes:
        i0 = int(np.ceil(p.start / sim_dt - 1e-9))
        i1 = min(n_steps, int(np.ceil((p.start + p.duration) / sim_dt - 1e-9)))
        ext[i0:i1, :3] += p.force
        ext[i0:i1, 3:] += p.moment
        active[i0:i1] = [True] * max(0, i1 - i0)
    return ext, active


def substeps(control_dt: float, sim_dt: float, what: str = "sim_dt") -> int:
    """The number of integration steps of ``sim_dt`` per control period ``control_dt`` (ValueError when it is not an
    integer); ``what`` names the integration step in the message."""
    ratio = control_dt / sim_dt
    sub = int(round(ratio))
    if sub < 1 or abs(ratio - sub) > 1e-9 * max(1.0, ratio):
        raise ValueError(f"control_dt={control_dt} s is not an integer multiple of {what}={sim_dt} s")
    return sub


def _aba_stepper(panda: Panda, s: _Setup) -> Callable:
    """Pinocchio's plant: ``advance(q, dq, tau, wrench, ddq) -> (q, dq, None)``, one semi-implicit Euler step of
    ``q̈ = ABA(q, q̇, τ - b q̇ + J_pᵀ F_ext)`` (``ddq``: the controller's q̈ at this state, used in place of ABA)."""
    model, data, fid, b = panda.model, panda.model.createData(), panda.tool_frame_id, s.b
    damped = bool(np.any(b))
    dt_vec = np.full(7, s.sim_dt)  # array-array products are cheaper than scalar-array ones on 7-vectors
    aba, integrate, frame_jacobian = pin.aba, pin.integrate, pin.computeFrameJacobian

    def advance(q, dq, tau, wrench, ddq):
        if ddq is not None and wrench is None:  # the controller's q̈ at this very state, unmodified torque
            ddq = ddq * dt_vec
        else:
            u = tau - b * dq if damped else tau
            if wrench is not None:
                u = u + wrench.dot(frame_jacobian(model, data, q, fid, LWA))  # Jᵀ [F; M]
            ddq = aba(model, data, q, dq, u)  # q̈ = ABA(q, q̇, τ)
            ddq *= dt_vec
        dq = dq + ddq  # semi-implicit Euler: velocity first,
        return integrate(model, q, dq * dt_vec), dq, None  # then the configuration with the new velocity

    return advance


def _run(panda: Panda, s: _Setup, callback, world, reuse: bool) -> SimulationLog:
    """The loop: controller (zero-order hold), saturation, the plant's steps, divergence check, log.

    The loop appends references to the fresh arrays each step produces (q, dq, tau, pose are new objects every
    step and never mutated afterwards) instead of copying rows into preallocated arrays. Saturation and divergence
    are pre-filtered in Python floats (cheaper than numpy calls on 7-vectors); see ``examples/bench_robots.py``.
    """
    controller, q, dq, sub, ext, active, t_ctrl = s.controller, s.q, s.dq, s.sub, s.ext, s.active, s.t_ctrl
    n_ctrl = len(t_ctrl) - 1
    recorder = None
    if world is None:  # the controller's q̈ is valid when it models this robot (same Model, same damping)
        advance = _aba_stepper(panda, s)
        reuse = reuse and controller.model is panda.model and np.array_equal(controller.joint_damping, s.b)
    else:
        data, reuse = world.new_data(q, dq), False
        check_start(world, data)  # robots.sanity: no run starts inside a body
        if callable(getattr(world, "contact_recorder", None)):
            recorder = world.contact_recorder(data, n_ctrl + 1)

        def advance(q, dq, tau, wrench, ddq):
            return world.step(data, tau, wrench)

    record, weight = (recorder.record if recorder is not None else None), 1.0 / sub
    step = controller.start(s.samples)
    rows = ([], [], [], [])  # q, dq, tau, tool position per control instant
    log_q, log_dq, log_tau, log_p = (r.append for r in rows)
    sat, sat_joint = np.zeros(n_ctrl + 1, dtype=bool), np.zeros(7, dtype=int)
    lim = panda.torque_limits.copy()
    inv_lim = 1.0 / lim
    w1, w2, w3, w4, w5, w6, w7 = (inv_lim * inv_lim).tolist()  # saturation-bound weights 1 / τ_max,i²
    clip, absolute = np.clip, np.abs
    i = 0
    start = time.perf_counter()
    for k in range(n_ctrl + 1):
        if callback is not None:
            callback(k, float(t_ctrl[k]), q, dq)
        out = step(k, q, dq)  # the controller protocol: (tau, ddq or None)
        if type(out) is not tuple:
            raise _not_a_step_result(out)
        tau, ddq = out
        if not reuse:
            ddq = None
        # Saturation: Σ (τ_i / τ_max,i)² bounds max |τ_i / τ_max,i|² from above, so it pre-filters the exact
        # per-joint test; the threshold sits just below 1 so that rounding never hides a saturation; NaN never
        # saturates (the divergence check catches it).
        t1, t2, t3, t4, t5, t6, t7 = tau.tolist()
        bound = t1 * t1 * w1 + t2 * t2 * w2 + t3 * t3 * w3 + t4 * t4 * w4 + t5 * t5 * w5 + t6 * t6 * w6 + t7 * t7 * w7
        if bound > 0.999:
            over = absolute(tau) > lim
            if over.any():
                sat[k] = True
                sat_joint += over
                clip(tau, -lim, lim, out=tau)
                ddq = None  # the applied torque is no longer the controller's
        log_q(q)
        log_dq(dq)
        log_tau(tau)
        log_p(controller.tool_position)
        if k == n_ctrl:
            break
        for _ in range(sub):
            q, dq, contacts = advance(q, dq, tau, ext[i] if active[i] else None, ddq)
            ddq = None  # valid at the control instant's state only
            if contacts is not None:  # every step's contacts: the row holds the period's mean force
                record(k + 1, contacts, weight)
            i += 1
            v1, v2, v3, v4, v5, v6, v7 = dq.tolist()  # |q̇|²: False for NaN/inf too
            if not v1 * v1 + v2 * v2 + v3 * v3 + v4 * v4 + v5 * v5 + v6 * v6 + v7 * v7 < _DIVERGED_SPEED2:
                log = _make_log(panda, s, rows, sat, sat_joint, k + 1, time.perf_counter() - start, recorder)
                raise _diverged(dq, i, float(t_ctrl[0]) + i * s.sim_dt, log)
    return _make_log(panda, s, rows, sat, sat_joint, n_ctrl + 1, time.perf_counter() - start, recorder)


def _not_a_step_result(out) -> TypeError:
    return TypeError(f"a controller's step must return the tuple (tau, ddq or None), got {type(out).__name__} "
                     "(see robots.TorqueController)")


def _diverged(dq: np.ndarray, i: int, t: float, log: SimulationLog) -> SimulationDivergedError:
    what = "non-finite" if not np.all(np.isfinite(dq)) else "larger than 1e4 rad/s"
    return SimulationDivergedError(
        f"simulation diverged at step {i} (t = {t:.4f} s): the joint velocity became {what}; reduce sim_dt or the "
        "gains, or check the plan for non-physical values", i, t, log)


def _make_log(panda: Panda, s: _Setup, rows, sat, sat_joint, n_rows: int, wall: float, recorder=None
              ) -> SimulationLog:
    sl = slice(0, n_rows)
    samples = s.controller.samples if s.controller.samples is not None else s.samples  # a switched plan's
    ext_ctrl = np.zeros((len(s.t_ctrl), 6))
    ext_ctrl[:-1] = s.ext[:: s.sub]
    qs, dqs, taus, ps = rows
    return SimulationLog(
        t=s.t_ctrl[sl].copy(),
        q=np.array(qs[:n_rows]).reshape(n_rows, 7),
        dq=np.array(dqs[:n_rows]).reshape(n_rows, 7),
        tau=np.array(taus[:n_rows]).reshape(n_rows, 7),
        tool_position=np.array(ps[:n_rows]).reshape(n_rows, 3),
        reference=samples.position[sl].copy(),
        reference_velocity=samples.velocity[sl].copy(),
        stiffness=samples.stiffness[sl].copy(),
        damping=samples.damping[sl].copy(),
        external_force=ext_ctrl[sl, :3].copy(),
        external_moment=ext_ctrl[sl, 3:].copy(),
        saturated=sat[sl].copy(),
        n_saturated=int(sat[sl].sum()),
        n_saturated_joint=sat_joint.copy(),
        n_damped=int(s.controller.n_damped),
        sim_dt=s.sim_dt,
        control_dt=s.control_dt,
        wall_time=wall,
        pushes=s.pushes,
        panda=panda,
        contacts=None if recorder is None else recorder.log(s.t_ctrl),
    )


def __getattr__(name: str):
    if name == "SimulationDiverged":  # the former name, for one release
        return moved_name("robots.SimulationDiverged", __name__, "SimulationDivergedError")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
