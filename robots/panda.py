"""The Franka Panda from example-robot-data as a 7-joint Pinocchio model holding a peg.

The URDF is loaded by path (``example_robot_data.robots_loader.getModelPath``), the two finger joints are
locked closed on the peg (each finger at ``peg_radius`` from the centre) with
``pinocchio.buildReducedModel`` (their inertia is merged into joint 7), and an operational frame
``"peg_tip"`` is added at the tip of a peg that protrudes ``peg_length`` beyond the fingertip centre
point ``panda_hand_tcp`` along its z axis. With the hand pointing down the peg axis from the tip to the
hand is world +z.
"""

from __future__ import annotations

import importlib.metadata
import os

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike

from ._checks import as_array, count, positive
from ._deprecation import UNSET, renamed

__all__ = ["IKError", "Panda", "panda_urdf_path", "VERTICAL_ROTATION", "Q_HOME", "REACH", "SHOULDER"]

LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED

#: Tool orientation with the peg vertical: tool z axis pointing down (world -z), tool x along world x.
VERTICAL_ROTATION = np.diag([1.0, -1.0, -1.0])

#: Nominal posture: the peg vertical with its tip at (0.45, 0.0, 0.30) m for ``peg_length=0.12`` (found
#: by :meth:`Panda.inverse_kinematics` from the Franka "ready" posture [0, -π/4, 0, -3π/4, 0, π/2, π/4] and
#: rounded). The 6x7 tool Jacobian's condition number there is about 9 and every joint is at least
#: 0.87 rad from its limits.
Q_HOME = np.array([0.0, -0.3467, 0.0, -2.2, 0.0, 1.8533, 0.7854])

#: The Panda's second joint, m: the centre of its reachable sphere (joint 1 turns about the base's z axis).
SHOULDER = np.array([0.0, 0.0, 0.333])

#: Reach of the Panda from :data:`SHOULDER`, m (Franka's data sheet: 855 mm); :meth:`Panda.reachable` uses it.
REACH = 0.85

_FINGER_JOINTS = ("panda_finger_joint1", "panda_finger_joint2")
_FINGER_MAX = 0.04  # m, URDF upper limit of each finger joint


class IKError(ValueError):
    """Raised when :meth:`Panda.inverse_kinematics` cannot reach a target.

    Attributes
    ----------
    residual : float
        Best position residual reached, m.
    orientation_residual : float
        Orientation residual at that solution, rad (0 when no rotation was requested).
    q_best : numpy.ndarray, shape (7,)
        The configuration with the smallest residual.
    """

    def __init__(self, message: str, residual: float, orientation_residual: float, q_best: np.ndarray):
        super().__init__(message)
        self.residual = float(residual)
        self.orientation_residual = float(orientation_residual)
        self.q_best = np.asarray(q_best, dtype=float)


def panda_urdf_path() -> tuple[str, str]:
    """Return ``(urdf_path, package_dir)`` of the Panda shipped with example-robot-data.

    example-robot-data >= 4.4 installs only the robot files (no Python module): the URDF is found among the
    distribution's installed files. The loaders' ``example_robot_data`` module is used when that fails.
    """
    sub = os.path.join("robots", "panda_description", "urdf", "panda.urdf")
    urdf = None
    try:
        files = importlib.metadata.files("example-robot-data") or []
        urdf = next((str(f.locate()) for f in files if str(f).replace("\\", "/").endswith(sub.replace(os.sep, "/"))),
                    None)
    except importlib.metadata.PackageNotFoundError:
        pass
    if urdf is None or not os.path.isfile(urdf):
        try:
            from example_robot_data.robots_loader import getModelPath
        except ImportError:
            raise ImportError(
                "the Panda's URDF was not found: install example-robot-data (pip install example-robot-data)"
            ) from None
        urdf = os.path.join(getModelPath(sub), sub)
    # mesh URIs are package://example-robot-data/robots/..., resolved against the folder that holds
    # example-robot-data/ (four levels above the URDF)
    package_dir = os.path.normpath(os.path.join(os.path.dirname(urdf), *[os.pardir] * 4))
    return urdf, package_dir


class Panda:
    """7-DoF Franka Panda (fingers locked on a peg) with a tool frame at the peg tip.

    Parameters
    ----------
    peg_length : float, default 0.12
        Length of the peg beyond the fingertip centre point, m (the tool frame sits at its tip).
    peg_radius : float, default 0.008
        Peg radius, m; the fingers are locked at this opening.
    q_home : array-like, shape (7,), optional
        Nominal posture (null-space target of the controller, first IK seed). Defaults to :data:`Q_HOME`.

    Attributes
    ----------
    model, data : pinocchio.Model, pinocchio.Data
        The reduced 7-joint model and a data buffer owned by this object (kinematics helpers use it;
        controllers and simulators create their own ``model.createData()``).
    lower_limits, upper_limits : numpy.ndarray, shape (7,)
        Joint position limits, rad.
    velocity_limits, torque_limits : numpy.ndarray, shape (7,)
        Joint speed (rad/s) and torque (N m) limits from the URDF (87 N m for joints 1-4, 12 N m for 5-7).
    tool_frame : str
        ``"peg_tip"``; ``tool_frame_id`` is its index in ``model.frames``.
    vertical_rotation : numpy.ndarray, shape (3, 3)
        Tool orientation holding the peg vertical (:data:`VERTICAL_ROTATION`).
    """

    nq = 7
    #: Centre of the reachable sphere and its radius, m (:meth:`reachable`).
    shoulder = SHOULDER
    reach = REACH
    #: The robot's name in messages.
    robot_name = "Panda"
    #: The posture :attr:`q_home` defaults to.
    default_q_home = Q_HOME

    def __init__(self, peg_length: float = 0.12, peg_radius: float = 0.008, q_home: ArrayLike | None = None):
        self.peg_length = positive(peg_length, "peg_length", allow_zero=True)
        self.peg_radius = positive(peg_radius, "peg_radius", allow_zero=True)
        if self.peg_radius > _FINGER_MAX:
            raise ValueError(f"peg_radius={peg_radius} m exceeds the Panda finger opening ({_FINGER_MAX} m per finger)")
        self.model, tcp = self.arm_model()
        tcp_frame = self.model.frames[tcp]
        placement = tcp_frame.placement * pin.SE3(np.eye(3), np.array([0.0, 0.0, self.peg_length]))
        self.tool_frame = "peg_tip"
        self.tool_frame_id = self.model.addFrame(
            pin.Frame(self.tool_frame, tcp_frame.parentJoint, tcp, placement, pin.FrameType.OP_FRAME)
        )
        self.data = self.model.createData()
        self.lower_limits = self.model.lowerPositionLimit.copy()
        self.upper_limits = self.model.upperPositionLimit.copy()
        self.velocity_limits = self.model.velocityLimit.copy()
        self.torque_limits = self.model.effortLimit.copy()
        self.vertical_rotation = VERTICAL_ROTATION.copy()
        self.q_home = self.default_q_home.copy() if q_home is None else self.check_configuration(q_home, "q_home")

    def arm_model(self) -> tuple[pin.Model, int]:
        """The arm's 7-joint Pinocchio model holding the peg, and the index of its fingertip-centre frame.

        The peg-tip frame is added ``peg_length`` beyond that frame along its z axis by ``__init__``; a robot of
        the same family (:class:`robots.fr3.FR3`) overrides this method and keeps everything else. Sets
        ``urdf_path`` and ``package_dir``.
        """
        self.urdf_path, self.package_dir = panda_urdf_path()
        full = pin.buildModelFromUrdf(self.urdf_path)
        self._locked_joints = [full.getJointId(name) for name in _FINGER_JOINTS]
        q_lock = pin.neutral(full)
        q_lock[full.nq - len(_FINGER_JOINTS) :] = self.peg_radius
        self._full_model, self._q_lock = full, q_lock
        model = pin.buildReducedModel(full, self._locked_joints, q_lock)
        model.name = "panda_with_peg"
        return model, model.getFrameId("panda_hand_tcp")

    def __repr__(self) -> str:
        return f"Panda(peg_length={self.peg_length}, peg_radius={self.peg_radius})"

    def geometry_model(self, kind: str = "visual") -> pin.GeometryModel:
        """The robot's geometry on the 7-joint :attr:`model`: meshes of the URDF, fingers locked as in the model.

        Parameters
        ----------
        kind : {"visual", "collision"}, default "visual"
            Which geometry of the URDF to load.

        Returns
        -------
        pinocchio.GeometryModel
            A new model (built on every call); its objects' placements follow ``model``'s joints.
        """
        if kind not in ("visual", "collision"):
            raise ValueError(f"kind must be 'visual' or 'collision', got {kind!r}")
        geometry_type = pin.GeometryType.VISUAL if kind == "visual" else pin.GeometryType.COLLISION
        full_geometry = pin.buildGeomFromUrdf(self._full_model, self.urdf_path, geometry_type,
                                              package_dirs=[self.package_dir])
        _, geometry = pin.buildReducedModel(self._full_model, full_geometry, self._locked_joints, self._q_lock)
        return geometry

    # ------------------------------------------------------------------ validation
    def check_configuration(self, q: ArrayLike, name: str = "q") -> np.ndarray:
        """Return ``q`` as a float array of shape (7,), raising ``ValueError`` naming ``name`` otherwise."""
        return as_array(q, (self.nq,), name, f"one angle per {self.robot_name} arm joint, rad")

    def within_limits(self, q: ArrayLike, tol: float = 1e-9) -> bool:
        """True when ``q`` (7,) lies within the joint limits (up to ``tol``)."""
        q = self.check_configuration(q)
        return bool(np.all(q >= self.lower_limits - tol) and np.all(q <= self.upper_limits + tol))

    # ------------------------------------------------------------------ kinematics
    def forward_kinematics(self, q: ArrayLike) -> pin.SE3:
        """Tool (peg tip) pose in the world frame.

        Parameters
        ----------
        q : array-like, shape (7,)

        Returns
        -------
        oMf : pinocchio.SE3
            A copy of the tool placement (``oMf.translation`` (3,), ``oMf.rotation`` (3, 3)).
        """
        q = self.check_configuration(q)
        pin.forwardKinematics(self.model, self.data, q)
        return pin.SE3(pin.updateFramePlacement(self.model, self.data, self.tool_frame_id))

    def tool_positions(self, q: ArrayLike) -> np.ndarray:
        """Tool positions along a joint trajectory.

        Parameters
        ----------
        q : array-like, shape (n_points, 7)

        Returns
        -------
        numpy.ndarray, shape (n_points, 3)
        """
        q = as_array(q, (-1, self.nq), "q", "one configuration per row")
        out = np.empty((len(q), 3))
        for i, qi in enumerate(q):  # Pinocchio kinematics is per configuration
            pin.forwardKinematics(self.model, self.data, qi)
            out[i] = pin.updateFramePlacement(self.model, self.data, self.tool_frame_id).translation
        return out

    def tool_jacobian(self, q: ArrayLike, reference_frame: pin.ReferenceFrame = LWA) -> np.ndarray:
        """Tool Jacobian ``J`` with ``[v; ω] = J q̇``.

        Parameters
        ----------
        q : array-like, shape (7,)
        reference_frame : pinocchio.ReferenceFrame, default LOCAL_WORLD_ALIGNED
            LOCAL_WORLD_ALIGNED: linear velocity of the tip point and angular velocity, both in world axes.

        Returns
        -------
        numpy.ndarray, shape (6, 7)
        """
        q = self.check_configuration(q)
        return pin.computeFrameJacobian(self.model, self.data, q, self.tool_frame_id, reference_frame).copy()

    def mass_matrix(self, q: ArrayLike) -> np.ndarray:
        """Joint-space inertia ``M(q)``, shape (7, 7), symmetric."""
        q = self.check_configuration(q)
        M = pin.crba(self.model, self.data, q).copy()
        return np.triu(M) + np.triu(M, 1).T

    def translational_inertia(self, q: ArrayLike) -> np.ndarray:
        """Translational task inertia of the tool point ``Λ_pos = (J_p M⁻¹ J_pᵀ)⁻¹``, shape (3, 3), kg.

        This is the factor between a force on the tool and the tool acceleration it causes, which makes the
        physical stiffness of the operational-space controller ``Λ_pos K_p`` (N/m).
        """
        J = self.tool_jacobian(q)[:3]
        return np.linalg.inv(J @ np.linalg.solve(self.mass_matrix(q), J.T))

    def translational_inertias(self, q: ArrayLike) -> np.ndarray:
        """:meth:`translational_inertia` along a joint trajectory ``q`` (n_points, 7) -> (n_points, 3, 3).

        Pinocchio fills ``M`` and ``J_p`` per configuration; the solves and inverses are batched.
        """
        q = as_array(q, (-1, self.nq), "q", "one configuration per row")
        n = len(q)
        M = np.empty((n, self.nq, self.nq))
        Jp = np.empty((n, 3, self.nq))
        model, data, fid = self.model, self.data, self.tool_frame_id
        for i, qi in enumerate(q):  # Pinocchio algorithms are per configuration
            M[i] = pin.crba(model, data, qi)
            Jp[i] = pin.computeFrameJacobian(model, data, qi, fid, LWA)[:3]
        M = np.triu(M) + np.swapaxes(np.triu(M, 1), 1, 2)
        return np.linalg.inv(Jp @ np.linalg.solve(M, np.swapaxes(Jp, 1, 2)))

    def manipulability(self, q: ArrayLike) -> float:
        """Yoshikawa manipulability ``sqrt(det(J Jᵀ))`` of the 6-D tool Jacobian."""
        J = self.tool_jacobian(q)
        return float(np.sqrt(max(np.linalg.det(J @ J.T), 0.0)))

    def inverse_kinematics(
        self, position: ArrayLike, rotation: ArrayLike | None = None, q0: ArrayLike | None = None, *,
        tol: float = 1e-6, rotation_tol: float = 1e-5, max_iter: int = 200, restarts: int = 8,
        damping: float = 1e-6, random_state: int = 0, seed: int = UNSET,
    ) -> np.ndarray:
        """Joint configuration placing the tool at ``position`` (and ``rotation``) within the joint limits.

        Damped least squares ``Δq = Jᵀ (J Jᵀ + λ² I)⁻¹ e`` on the world-frame error ``e`` (position, and
        ``log3(R* Rᵀ)`` when a rotation is given), plus a small null-space pull towards ``q_home`` while the
        error exceeds 1 mm, each iterate clipped into the joint limits. Starts from ``q0`` (else
        ``q_home``), then from ``restarts`` seeded random configurations until one converges.

        Parameters
        ----------
        position : array-like, shape (3,)
            Target tool position, m.
        rotation : array-like, shape (3, 3), optional
            Target tool orientation; ``None`` constrains the position only. Pass
            ``panda.vertical_rotation`` to hold the peg vertical.
        q0 : array-like, shape (7,), optional
            Initial guess.
        tol, rotation_tol : float
            Convergence thresholds on the position (m) and orientation (rad) residual norms.
        max_iter : int
            Iterations per start.
        restarts : int
            Number of extra random starts.
        damping : float
            λ² of the damped least squares, m².
        random_state : int, default 0
            Seed of the random restarts (the result is deterministic). (Formerly ``seed``, which still works with
            a DeprecationWarning.)

        Returns
        -------
        q : numpy.ndarray, shape (7,)

        Raises
        ------
        IKError
            When no start converges; carries the best residual.
        """
        tol = positive(tol, "tol")
        rotation_tol = positive(rotation_tol, "rotation_tol")
        damping = positive(damping, "damping", allow_zero=True)
        max_iter = count(max_iter, "max_iter")
        restarts = count(restarts, "restarts", minimum=0)
        random_state = count(renamed("seed", "random_state", seed, random_state, "Panda.inverse_kinematics", 0),
                             "random_state", minimum=0)
        target_p = as_array(position, (3,), "position", "tool position, m")
        target_R = None
        if rotation is not None:
            target_R = as_array(rotation, (3, 3), "rotation", "rotation matrix")
            if not np.allclose(target_R @ target_R.T, np.eye(3), atol=1e-6) or np.linalg.det(target_R) < 0:
                raise ValueError("rotation is not a rotation matrix (orthonormal with determinant +1)")
        starts = self._ik_starts(q0, restarts, random_state)

        best = (np.inf, np.inf, starts[0])
        for q_start in starts:
            q, err_p, err_r = self._dls(target_p, target_R, q_start, tol, rotation_tol, max_iter, damping)
            if err_p <= tol and err_r <= rotation_tol:
                return q
            if err_p + 0.1 * err_r < best[0] + 0.1 * best[1]:
                best = (err_p, err_r, q)
        what = "position" if target_R is None else "pose"
        raise IKError(
            f"inverse_kinematics: target {what} at {np.round(target_p, 4).tolist()} m not reached within the "
            f"joint limits from {len(starts)} starts: best residual {best[0]:.3g} m"
            + (f", {best[1]:.3g} rad" if target_R is not None else "")
            + f" (tolerance {tol:g} m). The target is probably outside the {self.robot_name}'s workspace "
            f"(reach about {self.reach:g} m from joint 2 at z = {self.shoulder[2]:g} m, minus the peg).",
            best[0],
            best[1] if target_R is not None else 0.0,
            best[2],
        )

    def reachable(self, points: ArrayLike) -> np.ndarray:
        """Which points are within :attr:`reach` of :attr:`shoulder` and not below the base (z >= 0).

        Parameters
        ----------
        points : array-like, shape (n_points, 3)
            Positions in the base frame, m (e.g. via-points of the peg tip).

        Returns
        -------
        numpy.ndarray of bool, shape (n_points,)
        """
        p = as_array(points, (-1, 3), "points", "positions, m")
        return (np.linalg.norm(p - self.shoulder, axis=1) <= self.reach) & (p[:, 2] >= 0.0)

    def tool_state(self, q: ArrayLike, dq: ArrayLike) -> np.ndarray:
        """The tool's [position, linear velocity], shape (6,), from the joint state (``q`` (7,), ``dq`` (7,))."""
        q = self.check_configuration(q)
        dq = as_array(dq, (self.nq,), "dq", "joint velocities, rad/s")
        return np.r_[self.tool_positions(q[None])[0], self.tool_jacobian(q)[:3] @ dq]

    def _ik_starts(self, q0, restarts: int, seed: int) -> list[np.ndarray]:
        """``q0`` (if given), ``q_home``, then ``restarts`` seeded random configurations inside the limits."""
        starts = [self.check_configuration(q0, "q0")] if q0 is not None else []
        starts.append(self.q_home)
        rng = np.random.default_rng(seed)
        span = self.upper_limits - self.lower_limits
        starts += [self.lower_limits + span * (0.1 + 0.8 * rng.random(self.nq)) for _ in range(restarts)]
        return starts

    def _dls(self, target_p, target_R, q, tol, rotation_tol, max_iter, damping):
        model, data, fid = self.model, self.data, self.tool_frame_id
        lo = self.lower_limits + 1e-6
        hi = self.upper_limits - 1e-6
        q = np.clip(q, lo, hi)
        rows = 3 if target_R is None else 6
        e = np.zeros(rows)
        eye = np.eye(rows)
        err_p = err_r = np.inf
        for _ in range(max_iter):
            pin.forwardKinematics(model, data, q)
            oMf = pin.updateFramePlacement(model, data, fid)
            e[:3] = target_p - oMf.translation
            if target_R is not None:
                e[3:] = pin.log3(target_R @ oMf.rotation.T)
                err_r = float(np.linalg.norm(e[3:]))
            else:
                err_r = 0.0
            err_p = float(np.linalg.norm(e[:3]))
            if err_p <= tol and err_r <= rotation_tol:
                break
            pin.computeJointJacobians(model, data, q)
            J = pin.getFrameJacobian(model, data, fid, LWA)[:rows]
            A = np.linalg.solve(J @ J.T + damping * eye, np.column_stack([e, J]))
            dq = J.T @ A[:, 0]
            if err_p + err_r > 1e-3:  # null-space pull towards q_home while far (it would bias the fine steps)
                dq += 0.05 * (self.q_home - q - J.T @ (A[:, 1:] @ (self.q_home - q)))
            norm = np.linalg.norm(dq)
            if norm > 0.5:
                dq *= 0.5 / norm
            q = np.clip(pin.integrate(model, q, dq), lo, hi)
        return q, err_p, err_r
