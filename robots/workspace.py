"""Placing a plan in the Panda's workspace: a rigid transform of a plan, and where the arm reaches it.

Recordings from another robot (or a motion-capture room) are in their own frame. A plan is arrays, so moving it
into the workspace is a rigid transform of its arrays (:func:`transform_plan`): with the rotation R and the
translation p (the recording frame's pose in the robot's base frame),

    position → R position + p,   velocity → R velocity,   feedforward → R feedforward,
    K_p → R K_p Rᵀ,   K_d → R K_d Rᵀ.

For the plans of ``control`` (an LQR on an isotropic double integrator with R = r I) this is exact: the plan of
the transformed posterior (mean R m + p, covariance R Σ Rᵀ) is the transformed plan (``tests/test_recordings.py``
checks it). The stiffness ellipsoids turn with the motion, so a motion stiff along the recording's z stays stiff
along the rotated axis.

Where the arm reaches a placement: :func:`check_reach` follows a path with the tool held in a given orientation
(vertical by default) by warm-started inverse kinematics and reports, at every sample, whether the pose is reached
within the joint limits and how far the arm is from the singular postures at which the operational-space
controller damps its task inertia (the smallest eigenvalue of Λ⁻¹ = J M⁻¹ Jᵀ against the controller's
``singularity_threshold``). :func:`vertical_workspace` does this over a grid: the map behind the box
:data:`VERTICAL_BOX`. (:meth:`Panda.reachable` is the data sheet's sphere of reach, whatever the orientation; these
are the stricter places where the tool can be held vertical, away from singular postures.)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from ._checks import as_array, count, positive
from .panda import IKError, Panda
from .plan import CartesianPlan

__all__ = ["ReachCheck", "VERTICAL_BOX", "check_reach", "rotation_about_z", "transform_plan", "vertical_workspace"]

#: Tool positions (m, base frame; x, y, z rows of (low, high)) that the Panda reaches with the peg held vertical,
#: within the joint limits and with the smallest eigenvalue of Λ⁻¹ at least 3 × the controller's default
#: singularity threshold: the largest box of such positions of :func:`vertical_workspace` on a 5 cm grid over
#: x 0.2-0.8 m, y ±0.5 m, z 0-0.7 m (57 % of that grid qualifies; the box's 7 × 15 × 8 grid points all do).
#: Check a particular path with :func:`check_reach`.
VERTICAL_BOX = np.array([[0.30, 0.60], [-0.35, 0.35], [0.0, 0.35]])

#: Margin on the singularity threshold that :func:`check_reach` asks for (the controller damps below 1 ×).
REACH_MARGIN = 3.0


def _rotation(rotation: ArrayLike) -> np.ndarray:
    R = as_array(rotation, (3, 3), "rotation", "rotation matrix")
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-9) or np.linalg.det(R) < 0:
        raise ValueError("rotation is not a rotation matrix (orthonormal with determinant +1)")
    return R


def rotation_about_z(angle: float) -> np.ndarray:
    """The rotation (3, 3) by ``angle`` radians about the vertical axis."""
    c, s = np.cos(float(angle)), np.sin(float(angle))
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def transform_plan(plan: CartesianPlan, rotation: ArrayLike | None = None,
                   translation: ArrayLike | None = None) -> CartesianPlan:
    """The plan moved by a rigid transform (module notes): positions R p + t, velocities, feedforward and gains
    rotated. A pose plan's reference rotations become R R*_t, its angular velocities and feedforward turn with R,
    and its 6 × 6 gains with diag(R, R).

    Parameters
    ----------
    plan : CartesianPlan
    rotation : array-like, shape (3, 3), optional
        Rotation from the plan's frame to the workspace (default: the identity).
    translation : array-like, shape (3,), optional
        Position of the plan's origin in the workspace, m (default: zero).

    Returns
    -------
    CartesianPlan
    """
    if not isinstance(plan, CartesianPlan):
        raise TypeError(f"plan must be a robots.CartesianPlan (use CartesianPlan.from_lqr), got {type(plan).__name__}")
    R = np.eye(3) if rotation is None else _rotation(rotation)
    p = np.zeros(3) if translation is None else as_array(translation, (3,), "translation", "m")
    if plan.rotation is None:
        return CartesianPlan(plan.times, plan.position @ R.T + p, plan.velocity @ R.T, plan.acceleration @ R.T,
                             R @ plan.stiffness @ R.T, R @ plan.damping @ R.T)
    G = np.kron(np.eye(2), R)  # a pose plan: [position, rotation-vector error] both turn with R (world axes)
    return CartesianPlan(plan.times, plan.position @ R.T + p, plan.velocity @ R.T, plan.acceleration @ R.T,
                         G @ plan.stiffness @ G.T, G @ plan.damping @ G.T, rotation=R @ plan.rotation,
                         angular_velocity=plan.angular_velocity @ R.T,
                         angular_acceleration=plan.angular_acceleration @ R.T)


@dataclass(frozen=True, repr=False)
class ReachCheck:
    """Where the arm reaches a path (:func:`check_reach`).

    Attributes
    ----------
    positions : ndarray, shape (n, 3)
        The tool positions checked, m.
    q : ndarray, shape (n, 7)
        The configurations found (the best attempt where the pose is not reached).
    reached : ndarray of bool, shape (n,)
        The pose is reached within the joint limits.
    singularity_margin : ndarray, shape (n,)
        Smallest eigenvalue of Λ⁻¹ = J M⁻¹ Jᵀ divided by the controller's singularity threshold: the controller
        damps below 1.
    margin : float
        The margin asked for (:data:`REACH_MARGIN`).
    """

    positions: np.ndarray
    q: np.ndarray
    reached: np.ndarray
    singularity_margin: np.ndarray
    margin: float

    @property
    def ok(self) -> np.ndarray:
        """Reached, with the singularity margin asked for, per sample."""
        return self.reached & (self.singularity_margin >= self.margin)

    @property
    def all_ok(self) -> bool:
        """Every sample reached with the margin."""
        return bool(self.ok.all())

    def __repr__(self) -> str:
        return (f"ReachCheck({self.reached.sum()}/{self.reached.size} reached, {self.ok.sum()} with singularity "
                f"margin >= {self.margin:g} (smallest {self.singularity_margin.min():.3g}))")


def _singularity_margin(panda: Panda, q: np.ndarray, threshold: float) -> float:
    J = panda.tool_jacobian(q)
    lam_inv = J @ np.linalg.solve(panda.mass_matrix(q), J.T)
    return float(np.linalg.eigvalsh(0.5 * (lam_inv + lam_inv.T))[0] / threshold)


def check_reach(panda: Panda, positions: ArrayLike, rotation: ArrayLike | None = None, *,
                singularity_threshold: float = 1e-2, margin: float = REACH_MARGIN,
                q0: ArrayLike | None = None, restarts: int = 2) -> ReachCheck:
    """Follow a path of tool positions with the tool in ``rotation`` (default: vertical), by inverse kinematics
    warm-started from the previous sample, and measure the distance from singular postures (module notes).

    Parameters
    ----------
    panda : Panda
    positions : array-like, shape (n, 3)
        Tool positions, m (e.g. a plan's ``position``, every few samples).
    rotation : array-like, shape (3, 3), optional
        Tool orientation (default ``panda.vertical_rotation``: the peg vertical).
    singularity_threshold : float, default 1e-2
        The controller's (:class:`robots.OperationalSpaceController`).
    margin : float, default 3
        Singularity margin counted as safe.
    q0 : array-like, shape (7,), optional
        First IK guess (default ``panda.q_home``).
    restarts : int, default 2
        Random IK restarts per sample when the warm start fails (:meth:`Panda.inverse_kinematics`).

    Returns
    -------
    ReachCheck
    """
    if not isinstance(panda, Panda):
        raise TypeError(f"panda must be a robots.Panda, got {type(panda).__name__}")
    pts = as_array(positions, (-1, 3), "positions", "tool positions, m")
    if pts.shape[0] == 0:
        raise ValueError("positions is empty: give at least one tool position (shape (n, 3), n >= 1)")
    restarts = count(restarts, "restarts", minimum=0)
    R = panda.vertical_rotation if rotation is None else _rotation(rotation)
    threshold = positive(singularity_threshold, "singularity_threshold")
    margin = positive(margin, "margin")
    guess = panda.q_home if q0 is None else panda.check_configuration(q0, "q0")
    qs, reached, sing = [], [], []
    for p in pts:
        try:
            q = panda.inverse_kinematics(p, R, guess, restarts=restarts)
            ok = True
        except IKError as exc:
            q, ok = exc.q_best, False
        qs.append(q)
        reached.append(ok)
        sing.append(_singularity_margin(panda, q, threshold))
        guess = q if ok else guess
    return ReachCheck(pts, np.array(qs).reshape(-1, 7), np.array(reached), np.array(sing), margin)


def vertical_workspace(panda: Panda, x: ArrayLike, y: ArrayLike, z: ArrayLike, *,
                       singularity_threshold: float = 1e-2, margin: float = REACH_MARGIN) -> np.ndarray:
    """Which grid positions the Panda reaches with the tool vertical and the singularity margin.

    The grid is visited row by row in a serpentine order, each IK warm-started from its neighbour (without random
    restarts: a position counts as reached when the arm gets there from its neighbour, as a motion would).

    Parameters
    ----------
    panda : Panda
    x, y, z : array-like, shape (n_x,), (n_y,), (n_z,)
        Grid coordinates, m.
    singularity_threshold, margin : float
        See :func:`check_reach`.

    Returns
    -------
    ok : ndarray of bool, shape (n_x, n_y, n_z)
    """
    if not isinstance(panda, Panda):
        raise TypeError(f"panda must be a robots.Panda, got {type(panda).__name__}")
    xs, ys, zs = (as_array(np.atleast_1d(a) if not isinstance(a, (str, bytes)) else a, (-1,), name, "grid, m")
                  for a, name in ((x, "x"), (y, "y"), (z, "z")))
    for a, name in ((xs, "x"), (ys, "y"), (zs, "z")):
        if a.size == 0:
            raise ValueError(f"{name} is empty: give at least one grid coordinate")
    ok = np.zeros((xs.size, ys.size, zs.size), dtype=bool)
    for k, zk in enumerate(zs):
        for i, xi in enumerate(xs):
            order = range(ys.size) if i % 2 == 0 else range(ys.size - 1, -1, -1)
            path = np.array([[xi, ys[j], zk] for j in order])
            check = check_reach(panda, path, singularity_threshold=singularity_threshold, margin=margin, restarts=0)
            ok[i, list(order), k] = check.ok
    return ok
