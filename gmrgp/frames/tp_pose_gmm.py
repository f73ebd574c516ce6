"""The task-parameterized GMM on poses (R^d × S³): one EM over every frame, each frame's components on the manifold.

Calinon, *A tutorial on task-parameterized movement learning and retrieval*, 2016, on the manifold as in Calinon,
*Gaussians on Riemannian manifolds*, RAM 2020 (pbdlib's TP-GMM on R³ × S³). Each demonstration m comes with P pose
frames (R_mj, b_mj, q_mj) (:class:`~gmrgp.PoseTaskFrames`); seen from frame j a pose (y, q) is
z_j = [x, R_j⁻¹ (y − b_j), q_j* ⊗ q], the inputs (time) unchanged.

Model (:class:`TaskParameterizedPoseGMM`). Component c has, in every frame j, a Gaussian on R^{n_in + d} × S³ in the
tangent space at its mean (μ_cj^E, μ_cj^q): N_cj(z_j) = N(Log_{μ_cj}(z_j) | 0, Σ_cj), the input block of μ_cj and Σ_cj
the same in every frame. As in :mod:`gmrgp.frames.tp`, the inputs are counted once:

    log p(z | c) = Σ_j log N_cj(z_j) − (P − 1) log N(x | μ_c^x, Σ_c^xx)

E-step: the responsibilities of the product over frames (one set for all frames, pbdlib's TP-GMM), with the
penalty of :class:`~gmrgp.PoseGMM` distributed as in the Euclidean TP-GMM. M-step: the pose GMM's manifold M-step
(:func:`gmrgp.pose.gmm.pose_m_step`: Euclidean means, weighted Fréchet means of the frame-local quaternions, the
tangent scatter there + R_j) in every frame with the shared responsibilities, the input blocks made equal (they are
in exact arithmetic). The loop, the stopping test and the finish are :mod:`gmrgp._engine.em`'s. With one identity
frame this is :class:`~gmrgp.PoseGMM`, operation for operation (tested).

Reproduction at new frames (:meth:`TaskParameterizedPoseGMM.mixture_at`): frame j's component c moves to the world
as (μ_c^x, R_j μ_cj^X + b_j, q_j ⊗ μ_cj^q) with tangent covariance A_j Σ_cj A_jᵀ, A_j = diag(I, R_j, R(q_j)); the P
Gaussians are multiplied on R^{n_in + d} × S³ per component, their input marginal counted once
(:func:`product_with_inputs`: the product of the frames' conditionals given the inputs, by Gauss-Newton in the
tangent space at the product's mean with each precision transported there, then the shared input marginal). The
result is a :class:`~gmrgp.PoseGMM` in world coordinates, whose :class:`~gmrgp.PoseGMR` is TP-GMR on poses and on
which the GMR-based GP is built (:mod:`gmrgp.frames.tp_pose_gp`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

from .. import _checks
from .._checks import FittedCheck, float_array
from .._engine import em
from .._engine.em import cholesky_stack, kbins_labels, log_gaussian, log_penalty
from .._engine.linalg import IllConditionedError
from ..models.gmm import GaussianMixture
from ..pose.gmm import PoseGMM, check_pose_rows, pose_log_densities, pose_m_step, pose_start
from ..pose.gmr import PoseGMR, rotate_tangent_block
from ..pose.manifolds import canonical, matrix_from_quaternion, quaternion_product, transport_matrix
from .tp import check_demo_count
from .tp_pose import PoseTaskFrames, gaussian_product_on_poses

__all__ = ["TaskParameterizedPoseGMM", "pose_frames_per_demo", "local_poses"]

#: the attributes a fit sets (besides :data:`gmrgp._engine.em.RECORDED`)
_FITTED = ("reg_", "weights_", "means_", "orientations_", "covariances_")


def pose_frames_per_demo(frames, n_euclidean: int | None = None) -> list[PoseTaskFrames]:
    """``frames`` checked: a non-empty sequence of :class:`~gmrgp.PoseTaskFrames`, one per demonstration, all with
    the same number of frames (on ``n_euclidean`` positions when given)."""
    if isinstance(frames, PoseTaskFrames) or not isinstance(frames, Sequence) or not frames:
        raise TypeError("frames must be a non-empty sequence of PoseTaskFrames, one per demonstration")
    if not all(isinstance(f, PoseTaskFrames) for f in frames):
        raise TypeError("frames must hold PoseTaskFrames (see gmrgp.pose_frames_from_affine)")
    shape = (frames[0].n_frames, frames[0].n_euclidean if n_euclidean is None else n_euclidean)
    for m, f in enumerate(frames):
        if (f.n_frames, f.n_euclidean) != shape:
            raise ValueError(f"frames[{m}] has {f.n_frames} frames on {f.n_euclidean} positions, expected {shape[0]} "
                             f"on {shape[1]}: every demonstration needs the same frames")
    return list(frames)


def local_poses(x: np.ndarray, y: np.ndarray, frames: list[PoseTaskFrames]) -> np.ndarray:
    """z_j = [x, R_j⁻¹ (y − b_j), q_j* ⊗ q] of equal-length demonstrations stacked one after the other: shape
    (P, n, n_inputs + d + 4)."""
    t = check_demo_count(x, len(frames))
    local = np.concatenate([f.to_local(y[k * t:(k + 1) * t]) for k, f in enumerate(frames)], axis=1)  # (P, n, d+4)
    return np.concatenate([np.broadcast_to(x, (local.shape[0],) + x.shape), local], axis=2)


# ---------------------------------------------------------------------------------------------------- EM
def _log_joint(ze, q, log_weights, means_e, bases, chols, reg, n_in):
    """log π_c + log p(z_i | c) + log f_c of the module docstring, (n, C); ze (P, n, n_in + d), q (P, n, 4)."""
    p = ze.shape[0]
    joint = pose_log_densities(ze[0], q[0], means_e[0], bases[0], chols[0], reg[0])
    for j in range(1, p):  # frames: the short axis
        joint += pose_log_densities(ze[j], q[j], means_e[j], bases[j], chols[j], reg[j])
    joint += log_weights
    if p > 1:  # the input marginal, counted once (the leading block of a Cholesky factor is the block's factor)
        c_in = np.ascontiguousarray(chols[0][:, :n_in, :n_in])
        joint -= (p - 1) * (log_gaussian(ze[0][:, :n_in], means_e[0][:, :n_in], c_in)
                            + log_penalty(c_in, reg[0][:n_in]))
    return joint


def tp_pose_e_step(ze: np.ndarray, q: np.ndarray, params: tuple, reg: np.ndarray, n_in: int,
                   jitter: float) -> tuple[np.ndarray, float]:
    """Log-responsibilities (n, C) and the objective per sample of the task-parameterized pose mixture;
    ``params`` = (weights (C,), means_e (P, C, n_in + d), bases (P, C, 4), covariances (P, C, D, D))."""
    weights, means_e, bases, covs = params
    chols = np.stack([cholesky_stack(c, jitter) for c in covs])
    return em.normalise(_log_joint(ze, q, em.log_weights(weights), means_e, bases, chols, reg, n_in))


def tp_pose_m_step(ze: np.ndarray, q: np.ndarray, log_resp: np.ndarray, reg: np.ndarray, params: tuple,
                   n_in: int) -> tuple:
    """The pose GMM's manifold M-step in every frame with the shared responsibilities, the input blocks of the
    frames made equal (frame 0's): new (weights, means_e, bases, covariances)."""
    resp, nk, alive = em.responsibility_sums(log_resp)
    _, means_e, bases, covs = params
    steps = [pose_m_step(zj, qj, resp, nk, alive, rj, mj, bj, cj)
             for zj, qj, rj, mj, bj, cj in zip(ze, q, reg, means_e, bases, covs)]
    means_e, bases, covs = (np.stack([s[k] for s in steps]) for k in range(3))
    _share_inputs(means_e, covs, n_in)
    return em.mixture_weights(nk, ze.shape[1]), means_e, bases, covs


def _share_inputs(means: np.ndarray, covs: np.ndarray, n_in: int) -> None:
    """Every frame's input block set to frame 0's (equal in exact arithmetic: the same data and responsibilities)."""
    means[1:, :, :n_in] = means[0, :, :n_in]
    covs[1:, :, :n_in, :n_in] = covs[0, :, :n_in, :n_in]


def decoupled(covs: np.ndarray, n_in: int, ne: int) -> np.ndarray:
    """Joint covariances (..., D, D) on [inputs, positions, rotation] with the position–rotation block of their
    conditional given the inputs set to zero (Σ̂^pr = 0), the input marginal and the regression gains kept: positive
    definite whenever the covariance is."""
    i, o = slice(0, n_in), slice(n_in, None)
    sxx, soi = covs[..., i, i], covs[..., o, i]
    gain = np.swapaxes(np.linalg.solve(sxx, np.swapaxes(soi, -1, -2)), -1, -2)  # Σ^oi (Σ^ii)⁻¹
    explained = gain @ np.swapaxes(soi, -1, -2)
    cond = covs[..., o, o] - explained
    p = ne - n_in
    cond[..., :p, p:] = 0.0
    cond[..., p:, :p] = 0.0
    out = covs.copy()
    out[..., o, o] = em.symmetrised(cond + explained)
    return out


def product_with_inputs(means: np.ndarray, covs: np.ndarray, n_in: int,
                        n_euclidean: int) -> tuple[np.ndarray, np.ndarray]:
    """The product over P Gaussians on R^{n_in} × R^d × S³ that share their input marginal N(x | μ^x, Σ^xx), the
    input counted once: N(x | μ^x, Σ^xx) Π_j N_j(y | x), per point.

    Each Gaussian's conditional given x is linear in x in the tangent space at its mean: at x = μ^x its mean is the
    Gaussian's own (y part), its covariance Σ̂_j = Σ_j^yy − G_j Σ_j^xy with G_j = Σ_j^yx (Σ^xx)⁻¹. Their product at
    μ^x is the product on R^d × S³ (:func:`gmrgp.frames.tp_pose.gaussian_product_on_poses`: Gauss-Newton in the
    tangent space at its mean ŷ): Σ̂ = (Σ_j Λ_j)⁻¹ with Λ_j = (A_j Σ̂_j A_jᵀ)⁻¹, A_j = diag(I, P_j) (P_j the transport
    to ŷ), and its gain G = Σ̂ Σ_j Λ_j A_j G_j (Calinon 2016, eq. 11 on the conditionals, as
    :class:`~gmrgp.TaskParameterizedGMM`'s product). The joint returned is (μ^x, ŷ) with covariance
    [[Σ^xx, Σ^xx Gᵀ], [G Σ^xx, Σ̂ + G Σ^xx Gᵀ]] in the tangent space at it.

    Parameters
    ----------
    means : ndarray, shape (P, N, n_in + d + 4)
    covs : ndarray, shape (P, N, n_in + d + 3, n_in + d + 3)
        Tangent covariances; the input blocks equal across the P Gaussians.
    n_in, n_euclidean : int
        Inputs and Euclidean outputs (d).

    Returns
    -------
    mean : ndarray, shape (N, n_in + d + 4)
    cov : ndarray, shape (N, n_in + d + 3, n_in + d + 3)
    """
    i, o, d = slice(0, n_in), slice(n_in, None), n_euclidean
    sxx = covs[0][:, i, i]
    gains = np.swapaxes(np.linalg.solve(sxx[None], np.swapaxes(covs[:, :, o, i], -1, -2)), -1, -2)  # (P, N, D, n_in)
    cond = em.symmetrised(covs[:, :, o, o] - gains @ np.swapaxes(covs[:, :, o, i], -1, -2))
    y_mean, y_cov = gaussian_product_on_poses(means[:, :, n_in:], cond, d)
    if means.shape[0] == 1:
        gain = gains[0]
    else:
        info_gain = 0.0
        for m, c, g in zip(means, cond, gains):  # frames: the short axis
            p = transport_matrix(m[:, n_in + d:], y_mean[:, d:])
            a = np.broadcast_to(np.eye(d + 3), p.shape[:1] + (d + 3, d + 3)).copy()
            a[:, d:, d:] = p
            info_gain = info_gain + np.linalg.solve(rotate_tangent_block(c, p, d), a @ g)  # Λ_j A_j G_j
        gain = y_cov @ info_gain
    cross = gain @ sxx  # Σ^yx, (N, D, n_in)
    cov = np.empty(covs.shape[1:])
    cov[:, i, i], cov[:, o, i], cov[:, i, o] = sxx, cross, np.swapaxes(cross, -1, -2)
    cov[:, o, o] = em.symmetrised(y_cov + cross @ np.swapaxes(gain, -1, -2))
    return np.concatenate([means[0][:, i], y_mean], axis=1), cov


def product_at(weights: np.ndarray, means_e: np.ndarray, bases: np.ndarray, covs: np.ndarray, frames: PoseTaskFrames,
               n_in: int, block_diagonal: bool = False) -> PoseGMM:
    """The world mixture at ``frames`` (module docstring): every component's frames moved to the world and
    multiplied on R^{n_in + d} × S³, the input marginal counted once (:func:`product_with_inputs`).
    ``block_diagonal``: each frame's Gaussian with the position–rotation block of its covariance given the inputs set
    to zero before the product (:func:`decoupled`)."""
    d = frames.n_euclidean
    ne = n_in + d
    if block_diagonal:
        covs = decoupled(covs, n_in, ne)
    world_means, world_covs = [], []
    for j in range(frames.n_frames):
        a = np.eye(ne + 3)
        a[n_in:ne, n_in:ne], a[ne:, ne:] = frames.R[j], matrix_from_quaternion(frames.q[j])
        world_means.append(np.hstack([means_e[j][:, :n_in], means_e[j][:, n_in:] @ frames.R[j].T + frames.b[j],
                                      quaternion_product(frames.q[j], bases[j])]))
        world_covs.append(a @ covs[j] @ a.T)
    mean, cov = product_with_inputs(np.stack(world_means), np.stack(world_covs), n_in, d)
    mixture = GaussianMixture.from_params(weights, np.hstack([mean[:, :ne], np.zeros((weights.size, 3))]), cov)
    return PoseGMM.from_params(mixture, canonical(mean[:, ne:]), n_inputs=n_in)


# ---------------------------------------------------------------------------------------------------- the model
class TaskParameterizedPoseGMM(FittedCheck):
    """Task-parameterized Gaussian mixture on R^d × S³ over P pose frames, fitted by one EM (module docstring).

    Parameters
    ----------
    n_components : int
    n_inputs : int
        The first ``n_inputs`` columns are the inputs (time), which every frame passes unchanged.
    reg : float or None
        Each frame's tangent regularisation, as :class:`~gmrgp.PoseGMM`'s (None: from that frame's local data,
        the input block shared).
    tol, max_iter, min_iter
        As :class:`~gmrgp.PoseGMM` (k-bins start).
    block_diagonal : bool
        At reproduction (:meth:`mixture_at`), multiply each frame's Gaussians without the position–rotation block
        of their covariance given the inputs (:func:`decoupled`; default; the fit is unchanged): a frame's
        orientation then does not move the product's position through that coupling, which drags the position when
        the frames disagree on the orientation (docs/task_frames.md: on the Baxter valve folds the coupled product
        is worse in position and orientation). False: the product of the full Gaussians (with one frame: that
        frame's mixture moved to the world).

    Attributes
    ----------
    weights_ : ndarray, shape (n_components,)
    means_ : ndarray, shape (n_frames, n_components, n_inputs + d)
        Each frame's Euclidean component means (inputs, then positions) in that frame's coordinates.
    orientations_ : ndarray, shape (n_frames, n_components, 4)
        Each frame's base quaternions, frame-local.
    covariances_ : ndarray, shape (n_frames, n_components, n_inputs + d + 3, n_inputs + d + 3)
        In the tangent space at each frame's component mean; the input blocks equal across frames.
    reg_ : ndarray, shape (n_frames, n_inputs + d + 3)
    converged_, n_iter_, log_likelihood_history_
        As :class:`~gmrgp.PoseGMM` (the objective of the module docstring per sample).
    """

    _fitted_by, _fit_hint = "weights_", "call fit(x, y, frames) first"

    def __init__(self, n_components: int, *, n_inputs: int = 1, reg: float | None = None, tol: float = 1e-5,
                 max_iter: int = 100, min_iter: int = 5, block_diagonal: bool = True):
        n_components, reg, tol, max_iter, min_iter = em.check_settings(n_components, reg, tol, max_iter, min_iter)
        self.n_components, self.n_inputs = n_components, _checks.integer(n_inputs, "n_inputs", minimum=1)
        self.reg, self.tol, self.max_iter, self.min_iter = reg, tol, max_iter, min_iter
        if not isinstance(block_diagonal, (bool, np.bool_)):
            raise TypeError(f"block_diagonal must be a bool, got {type(block_diagonal).__name__}")
        self.block_diagonal = bool(block_diagonal)

    @property
    def n_frames(self) -> int:
        self.check_fitted()
        return self.means_.shape[0]

    @property
    def n_euclidean(self) -> int:
        """Number of Euclidean outputs (the positions, without the inputs)."""
        self.check_fitted()
        return self.means_.shape[2] - self.n_inputs

    def _local(self, x, y, frames, n_euclidean=None):
        x = _checks.as_points(float_array(x, "x"), "x", self.n_inputs, "input dimensions")
        frames = pose_frames_per_demo(frames, n_euclidean)
        y = check_pose_rows(y, "y", frames[0].n_euclidean + 4, True, x.shape[0])
        z = local_poses(x, y, frames)
        ne = z.shape[2] - 4
        return np.ascontiguousarray(z[:, :, :ne]), np.ascontiguousarray(z[:, :, ne:]), len(frames)

    def fit(self, x: ArrayLike, y: ArrayLike, frames: Sequence[PoseTaskFrames]) -> TaskParameterizedPoseGMM:
        """Fit by one EM over every frame (k-bins start) and return the fitted model.

        Parameters
        ----------
        x : array-like, shape (n, n_inputs)
            Equal-length demonstrations stacked one after the other.
        y : array-like, shape (n, d + 4)
            World positions and unit quaternions (w, x, y, z), of either sign.
        frames : sequence of PoseTaskFrames
            One per demonstration, in order (the same number of frames in each).

        Raises
        ------
        IllConditionedError
            A fitted tangent covariance is singular relative to its scale in some frame: raise ``reg``.
        """
        ze, q, n_demos = self._local(x, y, frames)
        p, n, c, n_in = ze.shape[0], ze.shape[1], self.n_components, self.n_inputs
        if n // n_demos < c:
            raise ValueError(f"each demonstration has {n // n_demos} samples, fewer than n_components={c}")
        labels = kbins_labels(n, n_demos, c)
        starts = [pose_start(ze[j], q[j], labels, c, None, n_in, self.reg) for j in range(p)]
        reg = np.stack([r for _, r in starts])
        if p > 1 and not np.array_equal(reg[1:, :n_in], np.broadcast_to(reg[0, :n_in], reg[1:, :n_in].shape)):
            reg[1:, :n_in] = reg[0, :n_in]  # the same inputs in every frame: the same regularisation
            starts = [pose_start(ze[j], q[j], labels, c, reg[j], n_in) for j in range(p)]
        start = tuple(np.stack([s[k] for s, _ in starts]) for k in range(4))
        start = (start[0][0],) + start[1:]
        _share_inputs(start[1], start[3], n_in)
        jitter = self.reg or 0.0
        run = em.run(lambda prm: tp_pose_e_step(ze, q, prm, reg, n_in, jitter),
                     lambda log_resp, prm: tp_pose_m_step(ze, q, log_resp, reg, prm, n_in),
                     start, tol=self.tol, max_iter=self.max_iter, min_iter=self.min_iter)

        def install(params):
            self.reg_ = reg
            self.weights_, self.means_, self.orientations_, self.covariances_ = params
            for j in range(p):
                bad = _checks.singular_covariances(self.covariances_[j])
                if bad.size:
                    raise IllConditionedError(
                        f"the tangent covariance of component {int(bad[0])} in frame {j} is singular relative to its "
                        f"scale: raise reg (now {self.reg})")

        em.finish(self, run, _FITTED, install, tol=self.tol)
        return self

    # ------------------------------------------------------------------ evaluation
    def objective(self, x: ArrayLike, y: ArrayLike, frames: Sequence[PoseTaskFrames]) -> float:
        """The penalised objective per sample that EM maximises (module docstring), at the current parameters."""
        self.check_fitted()
        ze, q, _ = self._local(x, y, frames, self.n_euclidean)
        params = (self.weights_, self.means_, self.orientations_, self.covariances_)
        return tp_pose_e_step(ze, q, params, self.reg_, self.n_inputs, self.reg or 0.0)[1]

    def frame_mixture(self, j: int) -> PoseGMM:
        """Frame j's :class:`~gmrgp.PoseGMM` in frame j's coordinates (what frame j has learned)."""
        self.check_fitted()
        j = _checks.integer(j, "j")
        if not 0 <= j < self.n_frames:
            raise ValueError(f"j must lie in [0, {self.n_frames - 1}], got {j}")
        c = self.n_components
        mixture = GaussianMixture.from_params(self.weights_, np.hstack([self.means_[j], np.zeros((c, 3))]),
                                              self.covariances_[j], reg=self.reg)
        return PoseGMM.from_params(mixture, self.orientations_[j], n_inputs=self.n_inputs)

    def mixture_at(self, frames: PoseTaskFrames) -> PoseGMM:
        """The :class:`~gmrgp.PoseGMM` on [x, y, q] in world coordinates at new frames (the frames' product per
        component, the input marginal counted once)."""
        self.check_fitted()
        if not isinstance(frames, PoseTaskFrames):
            raise TypeError(f"frames must be a PoseTaskFrames, got {type(frames).__name__}")
        if frames.n_frames != self.n_frames or frames.n_euclidean != self.n_euclidean:
            raise ValueError(f"frames has {frames.n_frames} frames on {frames.n_euclidean} positions, the model "
                             f"{self.n_frames} on {self.n_euclidean}")
        return product_at(self.weights_, self.means_, self.orientations_, self.covariances_, frames, self.n_inputs,
                          self.block_diagonal)

    def gmr_at(self, frames: PoseTaskFrames) -> PoseGMR:
        """TP-GMR on poses: the :class:`~gmrgp.PoseGMR` of :meth:`mixture_at` (``predict`` in world coordinates)."""
        return PoseGMR(self.mixture_at(frames))

    def __repr__(self) -> str:
        return f"TaskParameterizedPoseGMM(n_components={self.n_components}, n_inputs={self.n_inputs})"
