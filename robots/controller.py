"""Torque controllers for the Panda: operational-space (Cartesian impedance) control driven by a plan.

Operational-space law (Khatib 1987) implemented by :class:`OperationalSpaceController`::

    a_pos = u*_t - K_p,t (p - p*) - K_d,t (v - v*)                      plan (LQR) acceleration, m/s²
    a_rot = -k_o e_o - d_o ω,     e_o = vee(skew(R R_dᵀ)) ≈ rotation-vector error (constant gains)
    Λ     = (J M⁻¹ Jᵀ)⁻¹                        6x6 task inertia (damped near singularities)
    J̄     = M⁻¹ Jᵀ Λ                            dynamically consistent pseudo-inverse
    τ_0   = k_n (q_posture - q) - d_n q̇         posture task
    τ     = Jᵀ Λ (a - J̇q̇) + nle(q, q̇) + (I - Jᵀ J̄ᵀ) τ_0 + b q̇

(``nle`` = Coriolis + gravity from the same rnea pass, ``b`` the modelled joint viscous damping). The
null-space and task terms are combined into one solve: ``τ = nle + b q̇ + τ_0 + Jᵀ Λ (a - J̇q̇ - J M⁻¹ τ_0)``.
With a perfect model the tool acceleration is exactly ``a`` (the posture torque is invisible to the task),
so the tool position obeys the LQR double-integrator model ``p̈ = u``; an external force ``F`` on the tool
adds ``(Λ⁻¹)_pp F`` to the tool acceleration, i.e. the physical stiffness is ``Λ_pos K_p`` (N/m) with the
translational task inertia ``Λ_pos = ((J M⁻¹ Jᵀ)_pp)⁻¹`` (kg).

Controllers follow the protocol of :class:`TorqueController` used by :func:`robots.simulate`:
``step = controller.start(samples)`` receives the plan evaluated at every control instant
(:class:`robots.PlanSamples`) and returns a specialised ``step(k, q, q̇) -> (τ (7,), q̈ (7,) or None)``.
:meth:`OperationalSpaceController.set_plan` switches to a new plan from a given control step on, optionally
blending the commanded acceleration over a few steps (no force jump).

Implementation: the task force is obtained with ``pinocchio.forwardDynamics(model, data, τ_in, J, γ, μ)`` (the KKT solve
of ``M q̈ + nle = τ_in + Jᵀ λ``, ``J q̈ + γ = 0``) with ``τ_in = nle + τ_0`` and ``γ = J̇q̇ - a``: its multiplier is
exactly ``λ = Λ (a - J̇q̇ - J M⁻¹ τ_0)`` (Gauss' principle), so ``τ = τ_in + Jᵀ λ`` is the operational-space torque
above, computed with Pinocchio's Cholesky of ``M`` in one C++ call. A control step is about twenty Python-level calls,
all bound in a closure: the per-step quantities are gathered in one preallocated vector and a single matrix-vector
product per step yields γ, τ_in, the tool position and ``τ_in + b q̇``; the per-step reference is computed vectorised,
in chunks of steps as the steps reach them (so a plan switch costs the next few steps, not the remaining horizon). The
KKT solve's joint acceleration is returned with the torque, and :func:`robots.simulate` uses it in place of an ABA pass
when the model is the simulated one.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import fields, replace

import numpy as np
import pinocchio as pin
from scipy.linalg import lapack

from ._checks import as_array, count, gain_matrices, positive
from .panda import LWA, Panda
from .plan import CartesianPlan, PlanSamples

#: A controller's specialised step: ``step(k, q, dq) -> (tau (7,), ddq (7,) or None)``.
StepFunction = Callable[[int, np.ndarray, np.ndarray], tuple[np.ndarray, "np.ndarray | None"]]

__all__ = ["TorqueController", "OperationalSpaceController", "GravityCompensation"]


class TorqueController:
    """Base class of the controller protocol of :func:`robots.simulate`.

    ``step = controller.start(samples)`` receives the plan evaluated at every control instant and returns a
    callable ``step(k, q, dq) -> (tau, ddq)`` for control step ``k``: the torque (7,), a fresh array the caller
    may modify, and the joint acceleration (7,) that this torque produces on ``model`` with ``joint_damping``
    at ``(q, dq)``, or ``None`` when the controller does not compute it (the simulator then runs ABA).
    :meth:`compute` returns the torque alone. ``start`` also sets ``samples`` (the active plan samples). After
    each call ``tool_position`` (3,) holds the tool position (a fresh array) and ``damped`` whether the
    singularity damping was active (``n_damped`` counts such steps).
    """

    def __init__(self, panda: Panda):
        if not isinstance(panda, Panda):
            raise TypeError(f"panda must be a robots.Panda, got {type(panda).__name__}")
        self.panda = panda
        self.model = panda.model
        self.data = panda.model.createData()  # the controller's own buffer (model/data split)
        self.tool_frame_id = panda.tool_frame_id
        self.tool_position = np.zeros(3)
        self.damped = False
        self.n_damped = 0
        self.joint_damping = np.zeros(7)
        self.samples: PlanSamples | None = None
        self._step = None

    def start(self, samples: PlanSamples) -> StepFunction:
        """Receive the plan evaluated at the control instants; return ``step(k, q, dq) -> (tau, ddq or None)``."""
        raise NotImplementedError  # pragma: no cover - interface

    def compute(self, k: int, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """Joint torque (7,) at control step ``k`` for the state ``(q, q̇)`` (after :meth:`start`)."""
        if self._step is None:
            raise RuntimeError(f"{type(self).__name__}.compute called before start(samples)")
        return self._step(k, q, dq)[0]


class GravityCompensation(TorqueController):
    """``τ = g(q) + b q̇``: gravity (and modelled joint damping) compensation only, ignoring the plan.

    With gravity compensated the remaining dynamics conserve the kinetic energy ``½ q̇ᵀ M q̇`` (the
    Coriolis forces do no work), which makes it a sanity check of the simulator.
    """

    def __init__(self, panda: Panda, joint_damping: float | np.ndarray = 0.0):
        super().__init__(panda)
        self.joint_damping = _joint_vector(joint_damping, "joint_damping")

    def start(self, samples: PlanSamples | None) -> StepFunction:
        model, data, fid, b = self.model, self.data, self.tool_frame_id, self.joint_damping
        self.samples = samples

        def step(k, q, dq):
            tau = pin.computeGeneralizedGravity(model, data, q) + b * dq
            pin.forwardKinematics(model, data, q)
            self.tool_position = pin.updateFramePlacement(model, data, fid).translation
            return tau, None

        self._step = step
        return step


class OperationalSpaceController(TorqueController):
    """Cartesian impedance via operational-space control: plan-driven position, constant-gain orientation; or, for
    a pose plan (:attr:`robots.CartesianPlan.rotation`), the plan's orientation with its time-varying 6 × 6 (coupled)
    stiffness and damping in place of ``orientation_stiffness`` / ``orientation_damping`` and ``rotation``.

    Parameters
    ----------
    panda : Panda
    orientation_stiffness : float, default 400
        ``k_o`` of the orientation task, 1/s² (rad/s² per rad of error).
    orientation_damping : float, optional
        ``d_o``, 1/s; defaults to critical damping ``2 sqrt(k_o)``.
    nullspace_stiffness : float, default 10
        ``k_n`` of the posture task, N m/rad.
    nullspace_damping : float, optional
        ``d_n``, N m s/rad; defaults to ``2 sqrt(k_n)`` (critical for a unit joint inertia).
    posture : array-like, shape (7,), optional
        Posture of the null-space task; defaults to ``panda.q_home``.
    rotation : array-like, shape (3, 3), optional
        Tool orientation to hold; defaults to ``panda.vertical_rotation`` (peg vertical).
    joint_damping : float or array-like, shape (7,), default 0
        Modelled viscous joint damping ``b`` (N m s/rad), compensated by ``+ b q̇``; pass the simulator's
        value for a perfect model.
    singularity_threshold : float, default 1e-2
        ``ε`` on the eigenvalues ``σ`` of ``Λ⁻¹ = J M⁻¹ Jᵀ`` (1/kg, 1/(kg m²)). When ``σ_min < ε`` (tested
        exactly by a Cholesky factorisation of ``Λ⁻¹ - ε I``) the task inertia is damped,
        ``Λ = (J M⁻¹ Jᵀ + μ I)⁻¹`` with ``μ = ε - σ_min``, which caps it at ``1/ε`` (100 kg by default) and
        bounds the task force in the singular direction; ``μ = 0`` (exact Λ) otherwise.
    singularity_check_every : int, default 10
        The test runs every this many control steps, and at every step while the damping is active.
    force_limit : float, optional
        N: bound the reference's lead into the surface along ``force_axis`` so that the impedance's static force
        there, ``Λ_aa K_aa lead`` (the task inertia and the plan's stiffness along the axis), never exceeds it.
        When the reference leads the tip along the axis by more than ``force_limit / (Λ_aa K_aa)``, it waits: its
        position along the axis is held that far ahead of the tip and its velocity and feedforward along the axis
        are dropped (a stalled peg is pressed with at most ``force_limit``, not with the stiffness times the
        remaining depth). ``Λ_aa`` is refreshed with the singularity test. Position plans only. None: off.
    force_axis : array-like, shape (3,), default (0, 0, -1)
        The direction into the surface (world axes; normalised): downwards, the peg's insertion.

    Notes
    -----
    The orientation error ``e_o = ½ vee(R R_dᵀ - R_d Rᵀ)`` equals ``sin θ`` times the rotation axis: the
    rotation-vector error for small errors, computed together with the position as one linear map of the
    tool pose entries.
    """

    def __init__(
        self,
        panda: Panda,
        *,
        orientation_stiffness: float = 400.0,
        orientation_damping: float | None = None,
        nullspace_stiffness: float = 10.0,
        nullspace_damping: float | None = None,
        posture: np.ndarray | None = None,
        rotation: np.ndarray | None = None,
        joint_damping: float | np.ndarray = 0.0,
        singularity_threshold: float = 1e-2,
        singularity_check_every: int = 10,
        force_limit: float | None = None,
        force_axis: np.ndarray = (0.0, 0.0, -1.0),
    ):
        super().__init__(panda)
        self.force_limit = None if force_limit is None else positive(force_limit, "force_limit")
        axis = as_array(force_axis, (3,), "force_axis", "direction into the surface")
        if not np.linalg.norm(axis) > 0:
            raise ValueError("force_axis must be a non-zero vector")
        self.force_axis = axis / np.linalg.norm(axis)
        self.n_lead_limited = 0  # control steps at which the reference waited (force_limit)
        self.orientation_stiffness = positive(orientation_stiffness, "orientation_stiffness", allow_zero=True)
        self.orientation_damping = (
            2.0 * float(np.sqrt(self.orientation_stiffness))
            if orientation_damping is None
            else positive(orientation_damping, "orientation_damping", allow_zero=True)
        )
        self.nullspace_stiffness = positive(nullspace_stiffness, "nullspace_stiffness", allow_zero=True)
        self.nullspace_damping = (
            2.0 * float(np.sqrt(self.nullspace_stiffness))
            if nullspace_damping is None
            else positive(nullspace_damping, "nullspace_damping", allow_zero=True)
        )
        self.posture = panda.q_home.copy() if posture is None else panda.check_configuration(posture, "posture")
        if rotation is None:
            self.rotation = panda.vertical_rotation.copy()
        else:
            self.rotation = as_array(rotation, (3, 3), "rotation", "rotation matrix")
            if (
                not np.allclose(self.rotation @ self.rotation.T, np.eye(3), atol=1e-6)
                or np.linalg.det(self.rotation) < 0
            ):
                raise ValueError("rotation is not a rotation matrix (orthonormal with determinant +1)")
        self.joint_damping = _joint_vector(joint_damping, "joint_damping")
        self.singularity_threshold = positive(singularity_threshold, "singularity_threshold")
        self.singularity_check_every = count(singularity_check_every, "singularity_check_every")
        self._law: _StepLaw | None = None  # per control step c_k and A_k, built lazily (see start)
        self._A_template: np.ndarray | None = None  # the plan-independent part of A_k (see _template)

        # [p; e_o] = G vec(oMf.homogeneous)  (row-major vec of the 4x4 pose)
        G = np.zeros((6, 16))
        G[0, 3], G[1, 7], G[2, 11] = 1.0, 1.0, 1.0
        G[3:] = _orientation_rows(self.rotation[None])[0]
        self._G = G

    # ------------------------------------------------------------------ protocol
    @property
    def samples(self) -> PlanSamples | None:
        """The active plan evaluated at the control instants (after :meth:`start`; switches spliced in when read)."""
        if self._switches:
            self._samples = _spliced(self._samples, self._switches)
            self._switches = []
        return self._samples

    @samples.setter
    def samples(self, value: PlanSamples | None) -> None:
        self._samples = value
        self._switches: list[tuple[int, CartesianPlan]] = []  # (from_step, plan) not yet spliced into _samples

    def start(self, samples: PlanSamples) -> StepFunction:
        """Prepare the per-step data and return the specialised ``step(k, q, dq) -> (tau, ddq)``.

        ``ddq = M⁻¹ (τ - b q̇ - nle)`` is the joint acceleration of the KKT solve (what τ does to ``model``). The
        per-step data (:meth:`_step_maps`) is built in chunks as the steps reach it (the first 64 steps, then
        doubling), so that starting and switching plans cost the steps about to run, not the whole horizon.
        """
        if not isinstance(samples, PlanSamples):
            raise TypeError(f"samples must be robots.PlanSamples (CartesianPlan.sample), got {type(samples).__name__}")
        self.n_damped = 0
        self.damped = False
        self.samples = samples
        self._A_template = self._template()
        self.n_lead_limited = 0
        extra = None
        if self.force_limit is not None:
            if samples.rotation is not None:
                raise ValueError("force_limit applies to position plans only (this plan has an orientation)")
            extra = self._lead_data
        self._law = _StepLaw(samples.t, self._step_maps, lambda a, b: _sliced(samples, a, b), extra)
        self._step = self._make_step(self._law)
        return self._step

    def set_plan(self, plan: CartesianPlan, from_step: int, blend_steps: int = 0) -> None:
        """Switch to ``plan`` from control step ``from_step`` on (after :meth:`start`; also during a simulation).

        The new plan is evaluated at the remaining control instants (``samples.t[from_step:]``, its own clock:
        a plan starting at the current time and state is the usual re-plan). Over the first ``blend_steps``
        steps the commanded task acceleration moves linearly from the old law to the new one,
        ``a = (1 - w) a_old + w a_new`` with ``w = i / (blend_steps + 1)``, i = 1, 2, …, so the torque has no
        jump; ``blend_steps=0`` switches at once. ``samples`` then holds the new plan's samples from
        ``from_step`` on.

        The cost does not grow with the remaining horizon: the new plan is evaluated over the blend and the next
        few steps only (the rest as the steps reach it, see :meth:`start`), and ``samples`` is spliced when read;
        ``examples/bench_robots.py`` reports it as a fraction of a control step and of a re-planning period.
        """
        if self._samples is None or self._law is None:
            raise RuntimeError(f"{type(self).__name__}.set_plan called before start(samples)")
        if not isinstance(plan, CartesianPlan):
            raise TypeError(f"plan must be a robots.CartesianPlan, got {type(plan).__name__}")
        law = self._law
        n = law.n
        from_step = count(from_step, "from_step", minimum=0)
        if from_step >= n:
            raise ValueError(f"from_step={from_step} is beyond the last control step {n - 1}")
        blend_steps = count(blend_steps, "blend_steps", minimum=0)
        blend = min(blend_steps, n - from_step)
        law.materialise(from_step + blend)  # the old law over the blend (and every earlier step)
        law.switch(lambda a, b: plan.sample(law.t[a:b]), from_step, blend)
        for i in range(blend):  # a is linear in (c_k, A_k): blending them blends a
            w = (i + 1) / (blend_steps + 1)
            old_c, old_A = law.old[0][i], law.old[1][i]
            law.c[from_step + i] = (1.0 - w) * old_c + w * law.c[from_step + i]
            law.A[from_step + i] = (1.0 - w) * old_A + w * law.A[from_step + i]
        self._switches = [(f, p) for f, p in self._switches if f < from_step] + [(from_step, plan)]

    def _step_maps(self, samples: PlanSamples) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """Per control instant, ``c_k`` (6,) and the map ``A_k`` (23, 56) of the step (one per plan interval).

        ``c = u* + K_p p* + K_d v*`` is formed for every control instant (vectorised over time), so that
        ``a_pos = c - K_p p - K_d v``; the linear map ``A_s`` (23x56) from the per-step vector ``x`` (layout
        ``_X``) to ``[γ; τ_in; p; τ_in + b q̇]`` (:meth:`_template`) is formed once per run of samples of one plan
        interval.
        """
        n = len(samples.t)
        segment = samples.segment
        change = segment[1:] != segment[:-1]  # runs of one plan interval (its gains)
        if samples.rotation is not None:  # and of one reference rotation (after the plan's end: its final one)
            change |= np.any(samples.rotation[1:] != samples.rotation[:-1], axis=(1, 2))
        first = np.concatenate(([0], np.flatnonzero(change) + 1))
        run = np.concatenate(([0], np.cumsum(change)))
        A = np.empty((len(first), _ROWS, _X["size"]))
        A[...] = self._A_template  # the parts that do not depend on the plan (see _template)
        if samples.rotation is not None:  # a pose plan: 6 × 6 gains on [p − p*; e_o(R, R*)] and [v − v*; ω − ω*]
            return self._pose_step_maps(samples, first, run, A)
        c6 = np.zeros((n, 6))
        c6[:, :3] = (
            samples.acceleration
            + np.einsum("nij,nj->ni", samples.stiffness, samples.position)
            + np.einsum("nij,nj->ni", samples.damping, samples.velocity)
        )
        A[:, :3, _X["pose"]] = np.einsum("sij,jk->sik", samples.stiffness[first], self._G[:3])
        A[:, :3, _X["velocity"].start:_X["velocity"].start + 3] = samples.damping[first]
        views = list(A)
        return list(c6), [views[s] for s in run.tolist()]

    def _lead_data(self, samples: PlanSamples) -> list[tuple]:
        """Per control instant, what the lead limit needs: ``(p*·a, v*·a, u*·a, K_p a, K_d a, aᵀ K_p a)``."""
        a = self.force_axis
        kpa = np.einsum("nij,j->ni", samples.stiffness, a)
        kda = np.einsum("nij,j->ni", samples.damping, a)
        kaa = kpa @ a
        return list(zip((samples.position @ a).tolist(), (samples.velocity @ a).tolist(),
                        (samples.acceleration @ a).tolist(), kpa, kda, kaa.tolist()))

    def _pose_step_maps(self, samples: PlanSamples, first: np.ndarray, run: np.ndarray, A: np.ndarray):
        """:meth:`_step_maps` of a pose plan: the plan's K_p, K_d (6 × 6) replace the constant orientation gains.

        a = u* − K_p [p − p*; e_o] − K_d [v − v*; ω − ω*] = c − K_p [G_p; G_o(R*)] vec(oMf) − K_d J q̇ with
        c = u* + K_p[:, :3] p* + K_d [v*; ω*], e_o = G_o(R*) vec(oMf) linear in the pose for the interval's R*.
        """
        kp, kd = samples.stiffness, samples.damping
        u = np.concatenate([samples.acceleration, samples.angular_acceleration], axis=1)
        c6 = (u + np.einsum("nij,nj->ni", kp[:, :, :3], samples.position)
              + np.einsum("nij,nj->ni", kd, np.concatenate([samples.velocity, samples.angular_velocity], axis=1)))
        rows = np.concatenate([np.broadcast_to(self._G[:3], (len(first), 3, 16)),
                               _orientation_rows(samples.rotation[first])], axis=1)  # [G_p; G_o(R*)], (S, 6, 16)
        A[:, :6, _X["pose"]] = kp[first] @ rows
        A[:, :6, _X["velocity"]] = kd[first]
        views = list(A)
        return list(c6), [views[s] for s in run.tolist()]

    def _template(self) -> np.ndarray:
        """The map A_s (23, 56) with the plan's blocks (K_p, K_d) zero: [γ; τ_in; p; τ_in + b q̇] = A_s x, x laid out
        in _X.

        γ    = K_s G vec(oMf) + D_s J q̇ + J̇q̇ - c          (= J̇q̇ - a,  a = c - K [p; e_o] - D J q̇),
        K_s = diag(K_p, k_o I), D_s = diag(K_d, d_o I);
        τ_in = nle + k_n (q_0 - q) - d_n q̇                 (Coriolis + gravity + posture task τ_0);
        p    = G_p vec(oMf)                                 (tool position, copied exactly: one 1 per row);
        τ_in + b q̇                                          (the torque but for the task term Jᵀ λ).
        """
        eye6, eye7 = np.eye(6), np.eye(7)
        A = np.zeros((_ROWS, _X["size"]))
        A[3:6, _X["pose"]] = self.orientation_stiffness * self._G[3:]
        A[3:6, _X["velocity"].start + 3:_X["velocity"].stop] = self.orientation_damping * np.eye(3)
        A[:6, _X["drift"]] = eye6
        A[:6, _X["c"]] = -eye6
        A[6:13, _X["q"]] = -self.nullspace_stiffness * eye7
        A[6:13, _X["dq"]] = -self.nullspace_damping * eye7
        A[6:13, _X["nle"]] = eye7
        A[6:13, _X["one"]] = self.nullspace_stiffness * self.posture
        A[13:16, _X["pose"]] = self._G[:3]
        A[16:] = A[6:13]
        A[16:, _X["dq"]] += np.diag(self.joint_damping)
        return A

    # ------------------------------------------------------------------ single evaluation
    def torque(self, q: np.ndarray, dq: np.ndarray, position: np.ndarray, velocity: np.ndarray,
               acceleration: np.ndarray, stiffness: float | np.ndarray, damping: float | np.ndarray) -> np.ndarray:
        """Joint torque for one state and one reference (validated; for use outside the simulator).

        Parameters
        ----------
        q, dq : array-like, shape (7,)
        position, velocity, acceleration : array-like, shape (3,)
            ``p*`` (m), ``v*`` (m/s), feedforward ``u*`` (m/s²).
        stiffness, damping : float or array-like, shape (3,) or (3, 3)
            ``K_p`` (1/s²), ``K_d`` (1/s).

        Returns
        -------
        tau : numpy.ndarray, shape (7,)
            Not clipped to the torque limits (the simulator does that).
        """
        q = self.panda.check_configuration(q, "q")
        dq = as_array(dq, (7,), "dq", "joint velocity, rad/s")
        p = as_array(position, (3,), "position")
        kp = gain_matrices(stiffness, 1, "stiffness")
        kd = gain_matrices(damping, 1, "damping")
        samples = PlanSamples(
            t=np.zeros(1),
            position=p[None],
            velocity=as_array(velocity, (3,), "velocity")[None],
            acceleration=as_array(acceleration, (3,), "acceleration")[None],
            segment=np.zeros(1, dtype=int),
            stiffness=kp,
            damping=kd,
        )
        step = self.start(samples)
        return step(0, q, dq)[0]

    # ------------------------------------------------------------------ internals
    def _make_step(self, law: _StepLaw):
        # Python-level calls dominate a step's cost, so a step is kept to about twenty of them: everything the hot
        # loop touches is bound to closure cells (no attribute look-ups), the per-step quantities are copied
        # into one preallocated vector x (slice assignments, no concatenate) and a single matrix-vector
        # product A_k x gives the constraint drift γ, the torque τ_in of the KKT solve, the tool position
        # (a view of the fresh y: cheaper than converting the pose a second time) and τ_in + b q̇. Pinocchio's
        # M, nle, λ and the tool frame's rotation and translation are read through views of its data bound once
        # (the calls write them in place; λ is sized to the 6 task rows by a first solve here), so no step
        # allocates them.
        model, data, fid = self.model, self.data, self.tool_frame_id
        C6, A, ready, materialise = law.c, law.A, law.ready, law.materialise  # lists mutated in place, never rebound
        E, limit, axis, inertia_aa = law.E, self.force_limit, self.force_axis, [0.0]
        axis6 = np.r_[axis, 0.0, 0.0, 0.0]
        x = np.zeros(_X["size"])
        x[_X["one"]] = 1.0
        x_pose = x[_X["pose"]].reshape(4, 4)  # views into x, written in place every step
        x_pose[3, 3] = 1.0  # the homogeneous matrix's last row, constant
        x_rotation, x_translation = x_pose[:3, :3], x_pose[:3, 3]
        x_velocity, x_drift, x_c = x[_X["velocity"]], x[_X["drift"]], x[_X["c"]]
        x_q, x_dq, x_nle = x[_X["q"]], x[_X["dq"]], x[_X["nle"]]
        eps = self.singularity_threshold
        eps_eye, eye6 = eps * np.eye(6), np.eye(6)
        every = self.singularity_check_every
        all_terms, place, jacobian = pin.computeAllTerms, pin.updateFramePlacement, pin.getFrameJacobian
        drift_of, constrained = pin.getFrameClassicalAcceleration, pin.forwardDynamics
        dposv, dpotrf, eigvalsh = lapack.dposv, lapack.dpotrf, np.linalg.eigvalsh
        mu = [0.0]  # current Tikhonov damping of Λ⁻¹
        ctrl = self
        zero = np.zeros(model.nv)
        all_terms(model, data, self.panda.q_home, zero)
        constrained(model, data, zero, jacobian(model, data, fid, LWA), np.zeros(6), 0.0)
        M, nle, lam = data.M, data.nle, data.lambda_c  # live views (see above)
        tool = data.oMf[fid]
        rotation, translation = tool.rotation, tool.translation
        if lam.shape != (6,) or M.flags.owndata or nle.flags.owndata or rotation.flags.owndata:
            raise RuntimeError("this pinocchio version returns copies of its data: the controller needs views")

        def step(k, q, dq):
            if k >= ready[0]:  # the per-step data of step k is not built yet
                materialise(k + 1)
            all_terms(model, data, q, dq)  # M, nle (rnea), joint Jacobians, drift accelerations
            place(model, data, fid)  # updates rotation, translation
            J = jacobian(model, data, fid, LWA)
            if k % every == 0 or mu[0]:  # singularity check: is σ_min(J M⁻¹ Jᵀ) < ε ?
                _, X, info = dposv(M, J.T)
                Linv = J.dot(X)
                if dpotrf(Linv - eps_eye)[1]:  # not positive definite: σ_min < ε
                    mu[0] = max(eps - float(eigvalsh(Linv)[0]), 0.0)
                else:
                    mu[0] = 0.0
                ctrl.damped = mu[0] > 0.0
                ctrl.n_damped += ctrl.damped
                if limit is not None:
                    inertia_aa[0] = float(axis6.dot(np.linalg.solve(Linv + mu[0] * eye6, axis6)))
            x_rotation[...] = rotation
            x_translation[...] = translation
            x_velocity[...] = J.dot(dq)  # [v; ω] = J q̇ (the method: np.dot(out=) dispatches slower)
            x_drift[...] = drift_of(model, data, fid, LWA).vector  # J̇q̇ (classical acceleration at q̈ = 0)
            x_c[...] = C6[k]
            if limit is not None:  # the reference waits: its lead into the surface bounded (force_limit)
                pa, va, ua, kpa, kda, kaa = E[k]  # Λ_aa (inertia_aa) refreshed with the singularity test
                excess = (pa - axis.dot(translation)) - limit / (inertia_aa[0] * kaa) if kaa > 0.0 else 0.0
                if excess > 0.0:
                    x_c[:3] -= excess * kpa + max(va, 0.0) * kda + max(ua, 0.0) * axis
                    ctrl.n_lead_limited += 1
            x_q[...] = q
            x_dq[...] = dq
            x_nle[...] = nle
            y = A[k].dot(x)  # [γ; τ_in; p]: γ = J̇q̇ - a, τ_in = nle + τ_0  (constraint J q̈ + γ = 0)
            tau_in = y[6:13]
            # λ = (J M⁻¹ Jᵀ + μ I)⁻¹ (a - J̇q̇ - J M⁻¹ (τ_in - nle)) = Λ (a - J̇q̇ - J M⁻¹ τ_0);
            # the returned q̈ = M⁻¹ (τ_in + Jᵀ λ - nle) is what the torque below does to the model
            ddq = constrained(model, data, tau_in, J, y[:6], mu[0])
            tau = lam.dot(J)  # Jᵀ λ
            tau += y[16:]  # + τ_in + b q̇
            ctrl.tool_position = y[13:16]
            return tau, ddq

        return step


def _orientation_rows(rotation: np.ndarray) -> np.ndarray:
    """G_o(R*) (S, 3, 16): e_o = ½ vee(R R*ᵀ − R* Rᵀ) = G_o vec(oMf.homogeneous) for reference rotations R* (S, 3, 3).

    e_o is linear in the entries R_ij of the tool rotation: column 4 i + j is ½ vee(A − Aᵀ) with A = E_ij R*ᵀ, whose
    row i is column j of R* (the other rows zero).
    """
    out = np.zeros((rotation.shape[0], 3, 16))
    for i in range(3):
        for j in range(3):
            a = np.zeros((rotation.shape[0], 3, 3))
            a[:, i, :] = rotation[:, :, j]
            out[:, :, 4 * i + j] = 0.5 * np.stack([a[:, 2, 1] - a[:, 1, 2], a[:, 0, 2] - a[:, 2, 0],
                                                   a[:, 1, 0] - a[:, 0, 1]], axis=1)
    return out


#: Layout of the per-step vector x of :meth:`OperationalSpaceController._make_step` (slices into x).
_X = {
    "pose": slice(0, 16),  # vec(oMf.homogeneous), row-major
    "velocity": slice(16, 22),  # J q̇
    "drift": slice(22, 28),  # J̇q̇
    "c": slice(28, 34),  # c_k = [u* + K_p p* + K_d v*; 0]
    "q": slice(34, 41),
    "dq": slice(41, 48),
    "nle": slice(48, 55),  # Coriolis + gravity
    "one": 55,  # constant 1 (carries k_n q_0)
    "size": 56,
}
#: Rows of the step's map A_k: [γ (6); τ_in (7); p (3); τ_in + b q̇ (7)].
_ROWS = 23


class _StepLaw:
    """The per-step data ``c_k``, ``A_k`` of :meth:`OperationalSpaceController._make_step`, built in chunks.

    ``c[k]``, ``A[k]`` are valid for ``k < ready[0]``; :meth:`materialise` extends them from ``source(a, b)`` (the
    active plan's samples at steps ``a..b-1``) by at least ``chunk`` steps, doubling ``chunk`` each time.
    """

    first_chunk = 64

    def __init__(self, t: np.ndarray, maps, source, extra=None):
        self.t, self.n, self.maps, self.source, self.extra = t, len(t), maps, source, extra
        self.c: list = [None] * self.n
        self.A: list = [None] * self.n
        self.E: list = [None] * self.n  # per-step data of the lead limit (extra(samples)), when there is one
        self.ready = [0]  # a list: the step closure holds it
        self.chunk = self.first_chunk
        self.old: tuple[list, list] = ([], [])  # the old law over the last switch's blend

    def materialise(self, stop: int) -> None:
        """Make steps ``< stop`` valid (from the active source)."""
        a = self.ready[0]
        if stop <= a:
            return
        b = min(self.n, max(stop, a + self.chunk))
        samples = self.source(a, b)
        self.c[a:b], self.A[a:b] = self.maps(samples)
        if self.extra is not None:
            self.E[a:b] = self.extra(samples)
        self.ready[0] = b
        self.chunk *= 2

    def switch(self, source, from_step: int, blend: int) -> None:
        """``source`` from ``from_step`` on; the old law's first ``blend`` steps from there are kept in ``old``."""
        self.old = (self.c[from_step:from_step + blend], self.A[from_step:from_step + blend])
        self.source, self.chunk, self.ready[0] = source, self.first_chunk, from_step
        self.materialise(from_step + max(blend, 1))


def _sliced(samples: PlanSamples, a: int, b: int) -> PlanSamples:
    """Steps ``a..b-1`` of ``samples`` (a position plan's absent orientation fields stay None)."""
    return PlanSamples(*(None if getattr(samples, f.name) is None else getattr(samples, f.name)[a:b]
                         for f in fields(PlanSamples)))


def _spliced(samples: PlanSamples, switches: list[tuple[int, CartesianPlan]]) -> PlanSamples:
    """``samples`` switched to each ``plan`` from its step on (steps increasing), each plan's intervals numbered
    after the ones before it."""
    t = samples.t
    bounds = [f for f, _ in switches] + [len(t)]
    pieces = [_sliced(samples, 0, bounds[0])]
    top = int(pieces[0].segment.max()) + 1 if bounds[0] else 0
    for (a, plan), b in zip(switches, bounds[1:]):
        piece = plan.sample(t[a:b])
        pieces.append(replace(piece, segment=piece.segment + top))  # distinct from the earlier plans' intervals
        top = int(pieces[-1].segment.max()) + 1 if b > a else top
    kinds = {p.rotation is None for p in pieces if len(p.t)}
    if len(kinds) > 1:
        raise ValueError("a switch between a position plan and a pose plan is not supported: give plans of one kind")
    return PlanSamples(*(None if getattr(pieces[0], f.name) is None else
                         np.concatenate([getattr(p, f.name) for p in pieces]) for f in fields(PlanSamples)))


def _joint_vector(x, name: str) -> np.ndarray:
    """A non-negative per-joint value: a scalar broadcast to (7,) or a (7,) array."""
    arr = np.asarray(x, dtype=float)
    if arr.ndim == 0:
        arr = np.full(7, float(arr))
    arr = as_array(arr, (7,), name, "a scalar or one value per joint")
    if np.any(arr < 0):
        raise ValueError(f"{name} must be non-negative, got {arr}")
    return arr
