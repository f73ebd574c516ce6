"""Task-parameterized GMR on poses (R^d × S³): frames that rotate positions and orientations.

A pose frame j is (R_j, b_j, q_j): a local pose (X, Q) of frame j is (R_j X + b_j, q_j ⊗ Q) in the world, where R_j
acts on the Euclidean outputs (a rotation for a rigid frame, or any invertible matrix) and the unit quaternion q_j on
the orientation (pbdlib's layout: the quaternion block of a frame's A is the left quaternion-product matrix of q_j,
(w, x, y, z); :func:`pose_frames_from_affine` reads it). With rotation vectors in world coordinates
(:mod:`gmrgp.manifolds`: Exp_Q(u) = Exp(u) ⊗ Q), a tangent vector [e, u] at a local pose is [R_j e, R(q_j) u] in the
world: the tangent covariance maps by diag(R_j, R(q_j)).

Model (:class:`TaskParameterizedPoseGMR`): the second of the two reproductions of Calinon's tutorial (*A tutorial on
task-parameterized movement learning and retrieval*, 2016, Sec. 3.3: "GMR in each frame, then the product"), on the
manifold as in Calinon, *Gaussians on Riemannian manifolds*, RAM 2020:

- fit: the demonstrations are seen from every frame (X = R_j⁻¹ (y − b_j), Q = q_j* ⊗ q) and a
  :class:`~gmrgp.PoseGMM` is fitted in each frame, each with its own EM;
- reproduction at new frames: each frame's :class:`~gmrgp.PoseGMR` predicts N(ŷ_j(x), Σ_j(x)) in its coordinates;
  mapped to the world, the frames' Gaussians are fused by the product of Gaussians on R^d × S³ (Calinon 2020,
  eq. 11–12): Gauss-Newton in the tangent space at the estimate μ,

      Λ_j = (P_j Σ_j P_jᵀ)⁻¹,  Σ = (Σ_j Λ_j)⁻¹,  μ ← Exp_μ(Σ Σ_j Λ_j Log_μ(μ_j))       (product on the manifold)

  with P_j = diag(I, transport from μ_j to μ), until the step is below ``tol``; Σ is the covariance at μ.

What this is not: the joint TP-GMM EM (one set of responsibilities over every frame, as
:class:`~gmrgp.TaskParameterizedGMM`) on S³ and the GMR-based GP on top of it, which are
:class:`~gmrgp.TaskParameterizedPoseGMM` (:mod:`gmrgp.frames.tp_pose_gmm`) and
:class:`~gmrgp.TaskParameterizedPoseGMRGP` (:mod:`gmrgp.frames.tp_pose_gp`); the per-frame EM here has no such
coupling, which is exact for the product of the frames' GMR outputs but not the product of component Gaussians
before the regression.

Exact properties (tested): with one identity frame the prediction is :class:`~gmrgp.PoseGMR`'s (the same data, the
same EM); moving the world by a rotation and a translation (demonstrations and frames together) leaves every frame's
data unchanged, so the prediction at moved frames is the moved prediction, to rounding.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from .. import _checks
from .._checks import FittedCheck, float_array
from .._derived import forwarded
from .._engine import em
from ..pose.gmm import PoseGMM, pose_exp
from ..pose.gmr import PoseGMR, rotate_tangent_block
from ..pose.manifolds import (
    check_unit_quaternions,
    continuous,
    log_map,
    matrix_from_quaternion,
    quaternion_conjugate,
    quaternion_product,
    transport_matrix,
)
from .tp import TaskFrames, check_demo_count

__all__ = ["PoseTaskFrames", "TaskParameterizedPoseGMR", "pose_frames_from_affine"]


@dataclass(frozen=True, eq=False)
class PoseTaskFrames:
    """The P pose frames of one demonstration: a local pose (X, Q) of frame j is (R_j X + b_j, q_j ⊗ Q) in the world.

    Parameters
    ----------
    R : array-like, shape (n_frames, d, d)
        Linear part on the Euclidean outputs; invertible.
    b : array-like, shape (n_frames, d)
        Origins, world coordinates.
    q : array-like, shape (n_frames, 4)
        Orientations, unit quaternions (w, x, y, z).
    """

    R: np.ndarray
    b: np.ndarray
    q: np.ndarray

    def __post_init__(self):
        r, b = float_array(self.R, "R"), float_array(self.b, "b")
        try:
            positions = TaskFrames(r, b)  # validates shapes, finiteness, invertibility
        except ValueError as exc:  # TaskFrames names its A: here it is R
            raise ValueError(str(exc).replace("A[", "R[").replace("A must", "R must").replace("A contains",
                                                                                          "R contains")) from None
        q = check_unit_quaternions(np.atleast_2d(float_array(self.q, "q")), "q")
        if q.shape != (positions.n_frames, 4):
            raise ValueError(f"q must have shape ({positions.n_frames}, 4) (one quaternion per frame), got "
                             f"{np.shape(self.q)}")
        q = q.copy()
        q.flags.writeable = False
        object.__setattr__(self, "R", positions.A)
        object.__setattr__(self, "b", positions.b)
        object.__setattr__(self, "q", q)
        object.__setattr__(self, "_positions", positions)

    n_frames = forwarded("_positions.n_frames", "Number of frames.")
    n_euclidean = forwarded("_positions.n_outputs", "Dimension of the frames' Euclidean part (that of the position).")

    def to_local(self, y: ArrayLike) -> np.ndarray:
        """World poses y (n, d + 4) seen from every frame: shape (n_frames, n, d + 4)."""
        y = float_array(y, "y")
        d = self.n_euclidean
        if y.ndim != 2 or y.shape[1] != d + 4:
            raise ValueError(f"y must have shape (n, {d + 4}) (positions and a quaternion), got {y.shape}")
        positions = self._positions.to_local(y[:, :d])  # (n_frames, n, d)
        return np.stack([np.hstack([p, quaternion_product(quaternion_conjugate(q), y[:, d:])])
                         for p, q in zip(positions, self.q)])

    def moved(self, rotation: ArrayLike, translation: ArrayLike, quaternion: ArrayLike) -> PoseTaskFrames:
        """The frames after a rigid motion of the world (p ↦ rotation p + translation, Q ↦ quaternion ⊗ Q);
        ``rotation`` is ``quaternion``'s matrix for a rigid motion."""
        r, p = float_array(rotation, "rotation"), float_array(translation, "translation")
        d = self.n_euclidean
        if r.shape != (d, d):
            raise ValueError(f"rotation must have shape ({d}, {d}) (the frames' Euclidean part), got {r.shape}")
        if p.shape != (d,):
            raise ValueError(f"translation must have shape ({d},), got {p.shape}")
        q = float_array(quaternion, "quaternion")
        if q.shape != (4,):
            raise ValueError(f"quaternion must have shape (4,) (w, x, y, z), got {q.shape}")
        _checks.check_finite(r, "rotation")
        _checks.check_finite(p, "translation")
        q = check_unit_quaternions(q, "quaternion")
        return PoseTaskFrames(r @ self.R, self.b @ r.T + p, quaternion_product(q, self.q))

    def __repr__(self) -> str:
        return f"PoseTaskFrames(n_frames={self.n_frames}, origins={self.b.tolist()})"


def pose_frames_from_affine(frames: TaskFrames, n_euclidean: int = 3, atol: float = 1e-9) -> PoseTaskFrames:
    """Pose frames from affine frames on [positions, quaternion] (e.g. :func:`gmrgp.read_task_demos` with the
    pose rows): A_j = diag(R_j, L(q_j)) with L(q) the left quaternion-product matrix (L(q) v = q ⊗ v), b_j = [b, 0].

    Raises
    ------
    ValueError
        When a frame's A is not of that form (to ``atol``) or it translates the quaternion.
    """
    if not isinstance(frames, TaskFrames):
        raise TypeError(f"frames must be a gmrgp.TaskFrames, got {type(frames).__name__}")
    d = _checks.integer(n_euclidean, "n_euclidean", minimum=1)
    atol = _checks.real(atol, "atol", low=0.0)
    if frames.n_outputs != d + 4:
        raise ValueError(f"frames act on {frames.n_outputs} outputs, expected {d + 4} (positions and a quaternion)")
    a, b = frames.A, frames.b
    q = a[:, d:, d]  # L(q) e_w = q
    for j in range(frames.n_frames):
        left = quaternion_product(q[j], np.eye(4)).T  # columns q ⊗ e_k
        if (np.abs(a[j, :d, d:]).max() > atol or np.abs(a[j, d:, :d]).max() > atol
                or np.abs(a[j, d:, d:] - left).max() > atol or np.abs(b[j, d:]).max() > atol
                or abs(np.linalg.norm(q[j]) - 1.0) > 1e-5):
            raise ValueError(f"frame {j} is not diag(R, L(q)) with a unit q and no translation of the quaternion: "
                             "not a pose frame")
    return PoseTaskFrames(a[:, :d, :d], b[:, :d], q / np.linalg.norm(q, axis=1, keepdims=True))


def gaussian_product_on_poses(means: np.ndarray, covs: np.ndarray, n_euclidean: int, max_iter: int = 30,
                              tol: float = 1e-12) -> tuple[np.ndarray, np.ndarray]:
    """The product of P Gaussians on R^d × S³ per point (Calinon 2020, eq. 11–12), by Gauss-Newton.

    Parameters
    ----------
    means : ndarray, shape (P, N, d + 4)
        The Gaussians' mean poses.
    covs : ndarray, shape (P, N, d + 3, d + 3)
        Their covariances, each in the tangent space at its mean.
    n_euclidean : int
    max_iter, tol
        Iterations and the step (norm of the tangent update) at which they stop.

    Returns
    -------
    mean : ndarray, shape (N, d + 4)
    cov : ndarray, shape (N, d + 3, d + 3)
        In the tangent space at ``mean``. With P = 1: ``means[0]``, ``covs[0]``.
    """
    d = n_euclidean
    if means.shape[0] == 1:
        return means[0].copy(), covs[0].copy()
    mu = means[0].copy()
    for _ in range(max_iter):
        lam_sum, info = 0.0, 0.0
        for m, c in zip(means, covs):  # frames: the short axis
            p = transport_matrix(m[:, d:], mu[:, d:])  # (N, 3, 3)
            lam = np.linalg.inv(rotate_tangent_block(c, p, d))
            lam = 0.5 * (lam + np.swapaxes(lam, 1, 2))
            u = np.concatenate([m[:, :d] - mu[:, :d], log_map(m[:, d:], mu[:, d:])], axis=1)
            lam_sum = lam_sum + lam
            info = info + np.einsum("nij,nj->ni", lam, u)
        step = np.linalg.solve(lam_sum, info[..., None])[..., 0]
        mu = pose_exp(step, mu, d)
        if np.abs(step).max() < tol:
            break
    cov = np.linalg.inv(lam_sum)
    return mu, 0.5 * (cov + np.swapaxes(cov, 1, 2))


class TaskParameterizedPoseGMR(FittedCheck):
    """Task-parameterized GMR on R^d × S³: a :class:`~gmrgp.PoseGMM` per frame, the product of their GMR outputs.

    Parameters
    ----------
    n_components : int
    n_inputs : int, default 1
    reg, tol, max_iter, min_iter
        As :class:`~gmrgp.PoseGMM`, for every frame.

    Attributes
    ----------
    gmrs_ : list of PoseGMR
        One per frame, in that frame's coordinates.
    n_euclidean_ : int
    """

    _fitted_by, _fit_hint = "gmrs_", "call fit(x, y, frames) first"

    def __init__(self, n_components: int, *, n_inputs: int = 1, reg: float | None = None, tol: float = 1e-5,
                 max_iter: int = 100, min_iter: int = 5):
        n_components, reg, tol, max_iter, min_iter = em.check_settings(n_components, reg, tol, max_iter, min_iter)
        self.n_components, self.n_inputs = n_components, _checks.integer(n_inputs, "n_inputs", minimum=1)
        self.reg, self.tol, self.max_iter, self.min_iter = reg, tol, max_iter, min_iter

    def _gmm(self) -> PoseGMM:
        return PoseGMM(self.n_components, n_inputs=self.n_inputs, orientation=True, reg=self.reg, tol=self.tol,
                       max_iter=self.max_iter, min_iter=self.min_iter)

    def fit(self, x: ArrayLike, y: ArrayLike, frames: Sequence[PoseTaskFrames]) -> TaskParameterizedPoseGMR:
        """Fit on equal-length demonstrations stacked one after the other.

        Parameters
        ----------
        x : array-like, shape (n, n_inputs)
        y : array-like, shape (n, d + 4)
            Positions and unit quaternions.
        frames : sequence of PoseTaskFrames
            One per demonstration (the same number of frames in each).
        """
        x, y = float_array(x, "x"), float_array(y, "y")
        if isinstance(frames, PoseTaskFrames) or not isinstance(frames, Sequence) or not frames:
            raise TypeError("frames must be a non-empty sequence of PoseTaskFrames, one per demonstration")
        if not all(isinstance(f, PoseTaskFrames) for f in frames):
            raise TypeError("frames must hold PoseTaskFrames (see pose_frames_from_affine)")
        n_demos, n_frames = len(frames), frames[0].n_frames
        if any(f.n_frames != n_frames or f.n_euclidean != frames[0].n_euclidean for f in frames):
            raise ValueError("every demonstration needs the same frames")
        if x.ndim != 2 or x.shape[1] != self.n_inputs or y.ndim != 2 or y.shape[0] != x.shape[0]:
            raise ValueError(f"x must have shape (n, {self.n_inputs}) and y (n, d + 4), got {x.shape}, {y.shape}")
        _checks.check_finite(x, "x")
        check_demo_count(x, n_demos)
        t = x.shape[0] // n_demos
        local = np.concatenate([f.to_local(y[k * t:(k + 1) * t]) for k, f in enumerate(frames)], axis=1)
        self.gmrs_ = [PoseGMR(self._gmm().fit(np.hstack([x, local[j]]), n_demos=n_demos)) for j in range(n_frames)]
        self.n_euclidean_ = frames[0].n_euclidean
        return self

    def frame_predictions(self, x: ArrayLike, frames: PoseTaskFrames) -> tuple[np.ndarray, np.ndarray]:
        """Every frame's GMR in world coordinates at ``frames``: means (P, N, d + 4), covariances (P, N, d+3, d+3)."""
        self.check_fitted()
        if not isinstance(frames, PoseTaskFrames):
            raise TypeError(f"frames must be a PoseTaskFrames, got {type(frames).__name__}")
        if frames.n_frames != len(self.gmrs_) or frames.n_euclidean != self.n_euclidean_:
            raise ValueError(f"frames has {frames.n_frames} frames on {frames.n_euclidean} positions, the model "
                             f"{len(self.gmrs_)} on {self.n_euclidean_}")
        d = self.n_euclidean_
        means, covs = [], []
        for gmr, r, b, q in zip(self.gmrs_, frames.R, frames.b, frames.q):
            m, c = gmr.predict(x)
            means.append(np.hstack([m[:, :d] @ r.T + b, quaternion_product(q, m[:, d:])]))
            a = np.zeros((d + 3, d + 3))
            a[:d, :d], a[d:, d:] = r, matrix_from_quaternion(q)
            covs.append(a @ c @ a.T)
        return np.stack(means), np.stack(covs)

    def predict(self, x: ArrayLike, frames: PoseTaskFrames) -> tuple[np.ndarray, np.ndarray]:
        """The pose at new frames: mean (N, d + 4) (continuous quaternion signs, the first with w >= 0) and its
        covariance (N, d + 3, d + 3) in the tangent space at the mean."""
        means, covs = self.frame_predictions(x, frames)
        mean, cov = gaussian_product_on_poses(means, covs, self.n_euclidean_)
        d = self.n_euclidean_
        return np.hstack([mean[:, :d], continuous(mean[:, d:])]), cov

    def __repr__(self) -> str:
        return f"TaskParameterizedPoseGMR(n_components={self.n_components}, n_inputs={self.n_inputs})"


