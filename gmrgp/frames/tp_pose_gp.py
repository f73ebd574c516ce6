"""The task-parameterized pose GMR-based GP: the :class:`~gmrgp.PoseGMRGP` on the frames' product of pose mixtures.

Prior at new frames (:meth:`TaskParameterizedPoseGMRGP.at_frames`): a :class:`~gmrgp.PoseGMRGP` whose GMR is the
:class:`~gmrgp.PoseGMR` of :meth:`TaskParameterizedPoseGMM.mixture_at <gmrgp.TaskParameterizedPoseGMM.mixture_at>`
(mean pose, h_ℓ and the tangent Σ̂_ℓ of the frames' product per component), its kernel that of
:class:`~gmrgp.PoseGMRGP` (Σ_ℓ h_ℓ h_ℓ' k_ℓ A_ℓ Σ̂_ℓ A_ℓ'ᵀ, the transports to the mean pose inside), conditioned only
on via-poses.

Hyperparameters (:meth:`TaskParameterizedPoseGMRGP.fit`), as :class:`~gmrgp.TaskParameterizedGMRGP`'s: one kernel per
component shared by the frames and a tangent noise in each frame's coordinates, maximising Σ_j log p_j(Z⁽ʲ⁾ | x), the
pose GMR-based GP likelihood of the demonstrations seen from frame j under frame j's pose GMR
(:meth:`TaskParameterizedPoseGMM.frame_mixture <gmrgp.TaskParameterizedPoseGMM.frame_mixture>`). With one identity
frame this is :meth:`gmrgp.PoseGMRGP.fit`. The noise at new frames is the product of the frames' noises mapped to the
world by diag(R_j, R(q_j)); the prior's ``noise_variance_`` (the default via-pose noise) is its diagonal.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

from .. import _checks, _scales
from .._checks import FittedCheck, as_points, float_array
from .._derived import forwarded
from .._engine.dense import FitBox, GPConditioning, bounds_pair, fit_box, kernel_theta_names, maximise
from ..kernels import Kernel
from ..pose.gmr import PoseGMR
from ..pose.gp import PoseGMRGP
from ..pose.manifolds import matrix_from_quaternion
from .tp_pose import PoseTaskFrames
from .tp_pose_gmm import TaskParameterizedPoseGMM, local_poses, pose_frames_per_demo

__all__ = ["TaskParameterizedPoseGMRGP"]


class _PoseFrameLikelihood(GPConditioning):
    """Σ_j log p_j(Z⁽ʲ⁾ | x): the frames' pose GMR-based GPs sharing their kernels (θ: the kernels' thetas, then the
    log noise variances of frame 0, 1, …), through their public likelihood."""

    def __init__(self, gps: list[PoseGMRGP]):
        self.gps = gps

    @property
    def kernels_(self) -> list[Kernel]:
        return self.gps[0].kernels_

    @property
    def noise_variance_(self) -> np.ndarray:
        return np.stack([gp.noise_variance_ for gp in self.gps])

    def _n_kernel(self) -> int:
        return int(sum(k.theta.size for k in self.kernels_))

    @property
    def theta(self) -> np.ndarray:
        n = self._n_kernel()
        return np.concatenate([self.gps[0].theta[:n]] + [gp.theta[n:] for gp in self.gps])

    def _with_theta(self, theta: np.ndarray) -> _PoseFrameLikelihood:
        sizes = np.cumsum([0] + [k.theta.size for k in self.kernels_])
        kernels = [k.with_theta(theta[a:b]) for k, a, b in zip(self.kernels_, sizes[:-1], sizes[1:])]
        ends = np.cumsum([sizes[-1]] + [gp.theta.size - sizes[-1] for gp in self.gps])
        return _PoseFrameLikelihood([PoseGMRGP(gp.gmr, kernels=kernels, noise_variance=np.exp(theta[a:b]),
                                               isotropic_noise=gp.isotropic_noise, block_diagonal=gp.block_diagonal)
                                     for gp, a, b in zip(self.gps, ends[:-1], ends[1:])])

    def _lml(self, terms, need_grad: bool = True) -> tuple[float, np.ndarray]:
        x, ys = terms
        n = self._n_kernel()
        value, grad_k, grad_noise = 0.0, np.zeros(n), []
        for gp, y in zip(self.gps, ys):  # frames: the short axis
            if need_grad:
                v, g = gp.log_marginal_likelihood(x, y, eval_gradient=True)
                grad_k += g[:n]
                grad_noise.append(g[n:])
            else:
                v = gp.log_marginal_likelihood(x, y)
            value += v
        return (value, np.concatenate([grad_k] + grad_noise)) if need_grad else (value, np.empty(0))


class TaskParameterizedPoseGMRGP(FittedCheck):
    """The GMR-based GP on poses over task frames: prior mean pose and Σ̂_ℓ from the frames' product of pose mixtures.

    Parameters
    ----------
    tpgmm : TaskParameterizedPoseGMM
        A fitted task-parameterized pose mixture.
    lengthscales, noise_variance, kernels, isotropic_noise, block_diagonal
        As :class:`~gmrgp.PoseGMRGP`, for every frame (``noise_variance``: the initial noise of each frame).

    Attributes
    ----------
    kernels_ : list of Kernel
        The maximum-likelihood scalar kernels k_ℓ, shared by the frames.
    noise_variance_ : ndarray, shape (n_frames, n_tangent)
        The maximum-likelihood tangent noise variances, in each frame's coordinates.
    fit_result_ : scipy.optimize.OptimizeResult
        As :class:`~gmrgp.PoseGMRGP`'s.

    Notes
    -----
    New frames are an argument, never a state: :meth:`at_frames` returns a :class:`~gmrgp.PoseGMRGP` in world
    coordinates (``predict``, ``condition``, ``sample``); :meth:`predict` and :meth:`condition` are shorthands.
    """

    _fitted_by, _fit_hint = "noise_variance_", "call fit(x, y, frames) first"

    def __init__(self, tpgmm: TaskParameterizedPoseGMM, lengthscales: None | float | ArrayLike = None,
                 noise_variance: None | float | ArrayLike = None,
                 kernels: None | str | Kernel | Sequence[Kernel] = None, isotropic_noise: bool = False,
                 block_diagonal: bool = True):
        if not isinstance(tpgmm, TaskParameterizedPoseGMM):
            raise TypeError(f"tpgmm must be a TaskParameterizedPoseGMM, got {type(tpgmm).__name__}")
        for name, flag in (("isotropic_noise", isotropic_noise), ("block_diagonal", block_diagonal)):
            if not isinstance(flag, (bool, np.bool_)):
                raise TypeError(f"{name} must be a bool, got {type(flag).__name__}")
        self.tpgmm = tpgmm
        self.lengthscales, self.noise_variance, self.kernels = lengthscales, noise_variance, kernels
        self.isotropic_noise, self.block_diagonal = bool(isotropic_noise), bool(block_diagonal)

    n_components = forwarded("tpgmm.n_components", "Number of components of the mixture (one kernel each).")
    n_inputs = forwarded("tpgmm.n_inputs", "Number of input dimensions.")

    @property
    def lengthscales_(self) -> np.ndarray:
        self.check_fitted()
        return np.array([getattr(k, "lengthscale", np.nan) for k in self.kernels_])

    def _gp(self, gmr: PoseGMR, noise=None, kernels=None) -> PoseGMRGP:
        return PoseGMRGP(gmr, lengthscales=self.lengthscales, kernels=self.kernels if kernels is None else kernels,
                         noise_variance=self.noise_variance if noise is None else noise,
                         isotropic_noise=self.isotropic_noise, block_diagonal=self.block_diagonal)

    def _frame_gmrs(self) -> list[PoseGMR]:
        tp = self.tpgmm
        tp.check_fitted()
        return [PoseGMR(tp.frame_mixture(j)) for j in range(tp.n_frames)]

    def _likelihood(self, kernels=None, noise=None) -> _PoseFrameLikelihood:
        gmrs = self._frame_gmrs()
        first = self._gp(gmrs[0], None if noise is None else noise[0], kernels)
        shared = first.kernels_  # the constructor's or the data's defaults (frame 0's mixture), shared by the frames
        return _PoseFrameLikelihood([first] + [self._gp(g, None if noise is None else noise[j + 1], shared)
                                               for j, g in enumerate(gmrs[1:])])

    def _demos(self, x, y, frames):
        x = as_points(float_array(x, "x"), "x", self.n_inputs, "input dimensions")
        frames = pose_frames_per_demo(frames, self.tpgmm.n_euclidean)
        if frames[0].n_frames != self.tpgmm.n_frames:
            raise ValueError(f"frames hold {frames[0].n_frames} frames, the mixture {self.tpgmm.n_frames}")
        y = float_array(y, "y")
        if y.ndim != 2 or y.shape[0] != x.shape[0]:
            raise ValueError(f"y must have shape ({x.shape[0]}, {self.tpgmm.n_euclidean + 4}), got {y.shape}")
        z = local_poses(x, y, frames)
        return x, [zj[:, self.n_inputs:] for zj in z]

    def fit(self, x: ArrayLike, y: ArrayLike, frames: Sequence[PoseTaskFrames],
            lengthscale_bounds: tuple[float, float] | None = None, noise_bounds: tuple[float, float] | None = None,
            max_iter: int = 200) -> TaskParameterizedPoseGMRGP:
        """Maximum likelihood of the shared kernels and the frames' noises on the demonstrations, each seen from its
        own frames (L-BFGS-B, as :meth:`gmrgp.PoseGMRGP.fit`); returns the model.

        Parameters
        ----------
        x, y, frames
            As :meth:`TaskParameterizedPoseGMM.fit <gmrgp.TaskParameterizedPoseGMM.fit>` (e.g. every other sample of
            the demonstrations the mixture was fitted on).
        lengthscale_bounds, noise_bounds : (low, high) or None
            As :meth:`gmrgp.PoseGMRGP.fit`; None: from the data (each frame's tangent residuals).
        max_iter : int

        Warns
        -----
        BoundWarning
            When a hyperparameter ends on a bound.
        """
        x, ys = self._demos(x, y, frames)
        lik = self._likelihood()
        resids = [gp.residuals(x, yj) for gp, yj in zip(lik.gps, ys)]
        if self.isotropic_noise:  # one (low, high) per block, as PoseGMRGP.fit: rotation invariant
            ls = bounds_pair(_scales.lengthscale_bounds(x) if lengthscale_bounds is None else lengthscale_bounds,
                             "lengthscale_bounds")
            d = self.tpgmm.n_euclidean
            noise = [_scales.noise_bounds(np.array([v[:d].mean(), v[d:].mean()])) if noise_bounds is None else
                     np.tile(bounds_pair(noise_bounds, "noise_bounds"), (2, 1))
                     for v in (_scales.output_variances(r, "y residuals") for r in resids)]
            box = FitBox(np.log(ls), np.log(np.concatenate(noise)))
        else:  # per dimension: PoseGMRGP's (GMRGP's) box and standardised objective, frame by frame
            boxes = [fit_box(x, r, lengthscale_bounds, noise_bounds) for r in resids]
            box = FitBox(boxes[0].lengthscales, np.concatenate([b.noise for b in boxes]),
                         None if boxes[0].std is None else np.concatenate([b.std for b in boxes]),
                         float(sum(b.offset for b in boxes)))
        n_kernel = lik._n_kernel()
        n_noise = box.noise.shape[0] // len(ys)
        bounds = [tuple(box.lengthscales)] * n_kernel + [tuple(b) for b in box.noise]
        names = kernel_theta_names(lik.kernels_) + [f"noise_variance_[{j}, {d}]" for j in range(len(ys))
                                                    for d in range(n_noise)]
        fitted, self.fit_result_ = maximise(lik, (x, ys), bounds, names, max_iter, box)
        self.kernels_, self.noise_variance_ = list(fitted.kernels_), fitted.noise_variance_
        return self

    def log_marginal_likelihood(self, x: ArrayLike, y: ArrayLike, frames: Sequence[PoseTaskFrames]) -> float:
        """Σ_j log p_j(Z⁽ʲ⁾ | x), the objective of :meth:`fit`, at the fitted hyperparameters."""
        self.check_fitted()
        return self._likelihood(self.kernels_, self.noise_variance_)._lml(self._demos(x, y, frames), False)[0]

    # ------------------------------------------------------------------ reproduction
    def frame_gp(self, j: int) -> PoseGMRGP:
        """Frame j's pose GMR-based GP, in frame j's coordinates (what it has learned)."""
        self.check_fitted()
        j = _checks.integer(j, "j")
        if not 0 <= j < self.tpgmm.n_frames:
            raise ValueError(f"j must lie in [0, {self.tpgmm.n_frames - 1}], got {j}")
        return self._likelihood(self.kernels_, self.noise_variance_).gps[j]

    def noise_at(self, frames: PoseTaskFrames) -> np.ndarray:
        """The tangent observation noise in world coordinates at ``frames`` (n_tangent, n_tangent): the product
        (Σ_j (A_j N_j A_jᵀ)⁻¹)⁻¹ of the frames' noises N_j, A_j = diag(R_j, R(q_j))."""
        self.check_fitted()
        if not isinstance(frames, PoseTaskFrames):
            raise TypeError(f"frames must be a PoseTaskFrames, got {type(frames).__name__}")
        d = frames.n_euclidean
        world = []
        for r, q, nv in zip(frames.R, frames.q, self.noise_variance_):
            a = np.zeros((d + 3, d + 3))
            a[:d, :d], a[d:, d:] = r, matrix_from_quaternion(q)
            world.append(a * nv @ a.T)
        if len(world) == 1:
            return world[0]
        out = np.linalg.inv(sum(np.linalg.inv(w) for w in world))
        return 0.5 * (out + out.T)

    def at_frames(self, frames: PoseTaskFrames) -> PoseGMRGP:
        """The pose GMR-based GP prior in world coordinates at new frames (a new model; this one is unchanged)."""
        self.check_fitted()
        noise = np.diag(self.noise_at(frames)).copy()
        if self.isotropic_noise:  # one variance per block, as PoseGMRGP takes it
            d = frames.n_euclidean
            noise = np.array([noise[:d].mean(), noise[d:].mean()])
        return self._gp(self.tpgmm.gmr_at(frames), noise, self.kernels_)

    def predict(self, x: ArrayLike, frames: PoseTaskFrames) -> tuple[np.ndarray, np.ndarray]:
        """``at_frames(frames).predict(x)``: mean poses (N, d + 4) and tangent covariances (N, d + 3, d + 3)."""
        return self.at_frames(frames).predict(x)

    def condition(self, x_via: ArrayLike, y_via: ArrayLike, via_variance: ArrayLike | None = None, *,
                  frames: PoseTaskFrames) -> PoseGMRGP:
        """``at_frames(frames).condition(x_via, y_via, via_variance)``: the posterior at the new frames."""
        return self.at_frames(frames).condition(x_via, y_via, via_variance)

    def __repr__(self) -> str:
        state = "fitted" if self.is_fitted else "not fitted"
        return f"TaskParameterizedPoseGMRGP(n_components={self.n_components}, {state})"
