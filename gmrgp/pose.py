"""Poses as outputs: GMM, GMR and the GMR-based GP on R^d × S³ (position and unit quaternion).

Layout of a data row: ``[inputs (n_inputs), Euclidean outputs (e.g. x, y, z), quaternion (w, x, y, z)]``; the
quaternion convention is :data:`gmrgp.manifolds.CONVENTION`, stated once there. Tangent vectors are
``[Euclidean differences, rotation vector (rad, world coordinates)]``: 6 numbers for a pose (3 + 3).

The geometry is Calinon's ("Gaussians on Riemannian manifolds", RAM 2020), on top of the pure functions of
:mod:`gmrgp.manifolds`:

- :class:`PoseGMM`: each component ℓ has a weight, a mean (Euclidean part and a base quaternion μ_ℓ) and a
  covariance in the tangent space at its mean. EM: the E-step evaluates N(Log_μℓ(z) | 0, Σ_ℓ); the M-step's
  quaternion mean is the weighted Fréchet mean (Gauss-Newton on S³) and Σ_ℓ the weighted scatter of the tangent
  vectors at it, plus the regularisation. The parameters in tangent coordinates are an ordinary
  :class:`gmrgp.GaussianMixture` (``mixture_``; its quaternion block has mean 0) with the base points
  ``orientations_``.
- :class:`PoseGMR`: the Euclidean GMR of that mixture gives h_ℓ(x), the components' conditional means in their own
  tangent spaces and Σ̂_ℓ; the mean pose ŷ(x) solves Σ_ℓ h_ℓ ξ_ℓ = 0 in T_ŷ, with
  ξ_ℓ = Log_ŷ(μ_ℓ) + P_ℓ g_ℓ(x) (P_ℓ the parallel transport from μ_ℓ to ŷ, g_ℓ the component's conditional offset),
  by Gauss-Newton iterations; the covariance is Σ_ℓ h_ℓ (P_ℓ Σ̂_ℓ P_ℓᵀ + ξ_ℓ ξ_ℓᵀ) in T_ŷ.
- :class:`PoseGMRGP`: a GP on the tangent residual r(x) = Log_ŷ(x)(y(x)) around the GMR's mean pose, with kernel
  k(x, x') = Σ_ℓ h_ℓ(x) h_ℓ(x') k_ℓ(x, x') A_ℓ(x) Σ̂_ℓ A_ℓ(x')ᵀ, A_ℓ(x) = diag(I, P_ℓ(x)): each Σ̂_ℓ lives in the
  tangent space of its component and is transported to the tangent spaces of both times, so the kernel is positive
  semi-definite and consistent between times. Via-poses are residuals at their times; the posterior mean pose is
  Exp_ŷ(r̄) and its covariance is transported from T_ŷ to the tangent space at that mean.

Double cover: every map is invariant to the sign of every quaternion of the data (q and −q give bit-identical
models); predicted quaternions are returned with continuous signs along the rows, the first with w >= 0.

Equivariance: rotating the world by r (positions p ↦ R p, quaternions q ↦ r ⊗ q, via-poses likewise, via-point
noise Σ ↦ diag(R, R) Σ diag(R, R)ᵀ) rotates every prediction (mean pose likewise, tangent covariance by
diag(R, R)) exactly, up to rounding, when the regularisation and the noise are isotropic within the position and
the rotation blocks: the defaults (``reg=None``: 1e-6 times the block's mean variance; ``isotropic_noise=True``:
one noise variance per block) are. A per-axis noise (``isotropic_noise=False``) breaks it on purpose. The
maximum-likelihood hyperparameters optimise an invariant objective, so they agree to the optimiser's tolerance.

Without a quaternion block (``orientation=False``) every model is the Euclidean one: :class:`PoseGMM` is
:class:`gmrgp.GaussianMixture`, :class:`PoseGMR` predicts :class:`gmrgp.GMR`'s mean and covariance, and
:class:`PoseGMRGP` with ``isotropic_noise=False`` has :class:`gmrgp.GMRGP`'s likelihood and posterior.
"""

from __future__ import annotations

import threading
import warnings
from collections.abc import Sequence
from functools import cached_property

import numpy as np
from numpy.typing import ArrayLike

from . import _checks, _scales
from ._checks import NotFittedError, as_points, float_array, positive_vector
from ._derived import Derived
from ._gp_engine import (
    Factor,
    FitBox,
    GPConditioning,
    bounds_pair,
    kernel_list,
    kernel_theta_names,
    repeated_inputs,
    repeated_lml,
)
from ._linalg import IllConditionedError, distance, single_thread_blas
from ._via import ViaPointModel, ViaPoints
from .gmm import GaussianMixture, kbins_labels, log_gaussian, log_penalty, logsumexp
from .gmr import GMR
from .kernels import Kernel, Stationary
from .manifolds import (
    check_unit_quaternions,
    continuous,
    exp_map,
    frechet_mean,
    log_map,
    log_relative,
    quaternion_conjugate,
    quaternion_product,
    tangent_basis,
    transport_matrix,
    transport_matrix_entries,
    transport_matrix_relative,
    transport_relative,
)

__all__ = ["PoseGMM", "PoseGMR", "PoseGMRGP", "PoseChart", "mean_quaternion", "pose_log", "pose_exp",
           "rotate_tangent_block", "rotate_tangent_entries", "transported_sum"]


# ---------------------------------------------------------------------------------------------- pure helpers
def pose_log(z: np.ndarray, base: np.ndarray, n_euclidean: int) -> np.ndarray:
    """Tangent vectors of points z (..., n_euclidean + 4) at ``base`` (same shape, broadcast): shape
    (..., n_euclidean + 3), [Euclidean difference, rotation vector Log_base(q)]."""
    e = z[..., :n_euclidean] - base[..., :n_euclidean]
    return np.concatenate([e, log_map(z[..., n_euclidean:], base[..., n_euclidean:])], axis=-1)


def pose_exp(u: np.ndarray, base: np.ndarray, n_euclidean: int) -> np.ndarray:
    """Points Exp_base(u) (..., n_euclidean + 4) of tangent vectors u (..., n_euclidean + 3) at ``base``."""
    e = base[..., :n_euclidean] + u[..., :n_euclidean]
    return np.concatenate([e, exp_map(u[..., n_euclidean:], base[..., n_euclidean:])], axis=-1)


def rotate_tangent_block(cov: np.ndarray, p: np.ndarray, start: int) -> np.ndarray:
    """diag(I, P) C diag(I, P)ᵀ for covariances C (..., D, D) and rotations P (..., 3, 3) acting on dims
    ``start`` … D − 1 (the rotation vector): a tangent covariance moved by the transport P."""
    shape = np.broadcast_shapes(cov.shape[:-2], p.shape[:-2]) + cov.shape[-2:]
    a = np.broadcast_to(np.eye(cov.shape[-1]), shape).copy()
    a[..., start:, start:] = p
    return a @ cov @ np.swapaxes(a, -1, -2)


def rotate_tangent_entries(cov: np.ndarray, p: np.ndarray, start: int) -> np.ndarray:
    """:func:`rotate_tangent_block` entry-first: covariances (D, D, N), rotations (3, 3, N), in place; returns cov."""
    r = slice(start, cov.shape[0])
    cols = cov[:, r].copy()  # C Pᵀ on the rotation columns: Σ_b C_ib P_ab, one (D, N) slab at a time
    for a in range(3):
        cov[:, start + a] = cols[:, 0] * p[a, 0] + cols[:, 1] * p[a, 1] + cols[:, 2] * p[a, 2]
    rows = cov[r].copy()  # P (C Pᵀ) on the rotation rows
    for a in range(3):
        cov[start + a] = p[a, 0] * rows[0] + p[a, 1] * rows[1] + p[a, 2] * rows[2]
    return cov


def transported_sum(weights: np.ndarray, cov: np.ndarray, p: np.ndarray | None, start: int) -> np.ndarray:
    """Σ_ℓ w_ℓ A_ℓ C_ℓ A_ℓᵀ with A_ℓ = diag(I, P_ℓ): shape (D, D, N), entry-first with the points last.

    weights (C, N); covariances C_ℓ (C, D, D); rotations P (3, 3, C, N) acting on dims ``start`` … D − 1 (None: the
    identity). The blocks are Σ_ℓ w_ℓ C_EE (one product), Σ_ℓ C_ER (w_ℓ P_ℓ)ᵀ (one product with the weights
    w_ℓ P_ℓ[a, b] in rows (b, ℓ)) and Σ_ℓ (w_ℓ P_ℓ) (C_RR P_ℓᵀ), entry by entry over the long axis (numpy's
    batched 3 × 3 products cost far more than their arithmetic).
    """
    s = np.ascontiguousarray(cov.transpose(1, 2, 0))  # (D, D, C)
    d = s.shape[0]
    out = np.tensordot(s, weights, axes=1)  # Σ_ℓ w_ℓ C_ℓ, (D, D, N): every block when P = I
    if p is None:
        return out
    c, n = weights.shape
    e, r = slice(0, start), slice(start, d)
    wp = np.multiply(p.transpose(1, 2, 0, 3), weights[None, :, None, :], out=np.empty((3, c, 3, n)))  # (w P)[a, b]
    out[e, r] = (s[e, r].reshape(start, 3 * c) @ wp.reshape(3 * c, 3 * n)).reshape(start, 3, n)  # at [b, ℓ, a, n]
    out[r, e] = out[e, r].transpose(1, 0, 2)  # (C_ER Pᵀ)_ia = Σ_b C_ib P_ab: one product over rows (b, ℓ)
    right = np.matmul(cov[:, None, r, r], p.transpose(2, 0, 1, 3))  # (C_RR P_ℓᵀ)[b, a'] at [ℓ, a', b, n]
    for a in range(3):  # Σ_ℓ Σ_b (w P)_ab (C_RR Pᵀ)_ba', symmetric
        for b in range(a + 1):
            out[start + a, start + b] = out[start + b, start + a] = np.einsum("bcn,cbn->n", wp[:, :, a], right[:, b])
    return out


def _mean_quaternion_plan(bases: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """What :func:`mean_quaternion` needs of the bases μ_ℓ (C, 4) alone: the matrix (4 C, 4) of q ↦ μ_ℓ ⊗ q*
    (rows: entry i, then ℓ), [μ_ℓ | E_ℓ] (4, 4 C) and the signs sign(μ_ℓ · μ_k) (C, C)."""
    c = bases.shape[0]
    left = quaternion_product(bases[:, None, :], quaternion_conjugate(np.eye(4))[None])  # (C, j, i)
    left = np.ascontiguousarray(left.transpose(2, 0, 1).reshape(4 * c, 4))
    combine = np.hstack([bases.T, tangent_basis(bases).transpose(1, 2, 0).reshape(4, 3 * c)])
    return left, combine, np.where(bases @ bases.T < 0, -1.0, 1.0)


def mean_quaternion(h: np.ndarray, bases: np.ndarray, offset: np.ndarray, max_iter: int = 30,
                    tol: float = 1e-13, plan: tuple | None = None) -> np.ndarray:
    """The GMR's mean quaternion ŷ (N, 4): the solution of Σ_ℓ h_ℓ ξ_ℓ = 0, ξ_ℓ = Log_ŷ(μ_ℓ) + P_ℓ g_ℓ, in T_ŷ.

    h (C, N) weights, bases μ_ℓ (C, 4), offsets g_ℓ (C, N, 3) (rotation vectors at μ_ℓ). Gauss-Newton from the
    chordal mean: ŷ ← Exp(Σ_ℓ h_ℓ ξ_ℓ) ⊗ ŷ until the step is below ``tol`` rad at every point (at most ``max_iter``
    steps). Each step works on S³'s embedding in R⁴, where every term is a product with the fixed μ_ℓ and
    E_ℓ = E(μ_ℓ) (:func:`gmrgp.manifolds.tangent_basis`): μ_ℓ ⊗ ŷ* = (μ_ℓ · ŷ, −E_ℓᵀ ŷ) is one product for all ℓ;
    with s_ℓ = sign(μ_ℓ · ŷ), c_ℓ = |μ_ℓ · ŷ| = cos θ_ℓ, Log_ŷ(μ_ℓ) = 2 (θ_ℓ / sin θ_ℓ) E(ŷ)ᵀ s_ℓ μ_ℓ and
    P_ℓ g_ℓ = E(ŷ)ᵀ s_ℓ (E_ℓ g_ℓ − μ_ℓ (E_ℓᵀ ŷ) · g_ℓ / (1 + c_ℓ)) (the sphere's transport; E(ŷ)ᵀ ŷ = 0), so
    Σ_ℓ h_ℓ ξ_ℓ = E(ŷ)ᵀ U = vec(U ⊗ ŷ*), U = Σ_ℓ h_ℓ [(2 s_ℓ θ_ℓ / sin θ_ℓ − (E_ℓᵀ ŷ) · g_ℓ / (1 + c_ℓ)) μ_ℓ
    + s_ℓ E_ℓ g_ℓ]: two products with (4 C, N) arrays per step, the iterates of the tangent-space formulas to
    rounding. The start, the chordal mean of the first-order conditional quaternions μ_ℓ + E_ℓ g_ℓ / 2 with the
    signs of the most responsible one's base, only sets how many steps are taken. ``plan``: what depends on the bases
    alone (computed when None; :class:`PoseGMR` keeps it).
    """
    c, n = h.shape
    g = np.ascontiguousarray(offset.transpose(2, 0, 1))  # entry-first (3, C, N)
    left, combine, signs = _mean_quaternion_plan(bases) if plan is None else plan
    z = np.empty((4 * c, n))  # the weights of U: [coefficient of μ_ℓ (C) | s_ℓ h_ℓ g_ℓ (3 C)]
    zg = z[c:].reshape(3, c, n)
    hs = h * signs[:, np.argmax(h, axis=0)]  # signs of the most responsible component's base
    z[:c] = hs
    np.multiply(g, 0.5 * hs, out=zg)
    mean_q = combine @ z  # (4, N)
    mean_q /= np.sqrt(np.sum(mean_q * mean_q, axis=0))
    r, prod = np.empty((4, c, n)), np.empty((3, c, n))  # reused by every step
    for _ in range(max_iter):
        np.matmul(left, mean_q, out=r.reshape(4 * c, n))  # (μ_ℓ · ŷ, −E_ℓᵀ ŷ)
        cm = r[0]
        s = np.where(cm < 0, -1.0, 1.0)
        cos = np.minimum(cm * s, 1.0)
        sin2 = (1.0 - cos) * (1.0 + cos)
        ratio = np.divide(np.arccos(cos), np.sqrt(sin2), out=np.ones_like(cos), where=sin2 > 1e-16)  # θ / sin θ
        hs = h * s
        dot = np.sum(np.multiply(r[1:], g, out=prod), axis=0)  # −(E_ℓᵀ ŷ) · g_ℓ
        z[:c] = 2.0 * hs * ratio + h * dot / (1.0 + cos)
        np.multiply(g, hs, out=zg)
        step = _vec_times_conjugate(combine @ z, mean_q)  # E(ŷ)ᵀ U = vec(U ⊗ ŷ*), (3, N)
        mean_q = _exp_t(step, mean_q)
        if np.abs(step).max() < tol:
            break
    return np.ascontiguousarray(mean_q.T)


def _vec_times_conjugate(u: np.ndarray, q: np.ndarray) -> np.ndarray:
    """The vector part of u ⊗ q* for entry-first quaternions (4, N): u_v q_w − u_w q_v − u_v × q_v, (3, N)."""
    uw, ux, uy, uz = u
    qw, qx, qy, qz = q
    return np.stack([ux * qw - uw * qx - (uy * qz - uz * qy),
                     uy * qw - uw * qy - (uz * qx - ux * qz),
                     uz * qw - uw * qz - (ux * qy - uy * qx)])


def _exp_t(step: np.ndarray, q: np.ndarray) -> np.ndarray:
    """:func:`gmrgp.manifolds.exp_map` for entry-first rotation vectors (3, N) and quaternions (4, N):
    cos(|u|/2) q + sin(|u|/2)/|u| (0, u) ⊗ q, with (0, u) ⊗ q = (−u · q_v, q_w u + u × q_v)."""
    theta = np.sqrt(np.sum(step * step, axis=0))
    half = np.divide(np.sin(0.5 * theta), theta, out=np.full_like(theta, 0.5), where=theta > 0)
    ux, uy, uz = step
    qw, qx, qy, qz = q
    tangent = np.stack([-(ux * qx + uy * qy + uz * qz), qw * ux + uy * qz - uz * qy, qw * uy + uz * qx - ux * qz,
                        qw * uz + ux * qy - uy * qx])
    return np.cos(0.5 * theta) * q + half * tangent


def _check_pose_rows(y, name: str, n_cols: int | None, orientation: bool, n_rows: int | None = None) -> np.ndarray:
    """y (n, n_cols) finite, its last 4 columns unit quaternions (normalised) when ``orientation``."""
    arr = as_points(float_array(y, name), name, n_cols, "columns: Euclidean, then a quaternion (w, x, y, z)"
                    if orientation else "")
    if n_rows is not None and arr.shape[0] != n_rows:
        raise ValueError(f"{name} has {arr.shape[0]} rows, expected {n_rows}")
    if orientation:
        if arr.shape[1] < 4:
            raise ValueError(f"{name} has {arr.shape[1]} columns: a pose needs a quaternion (w, x, y, z) in the last 4")
        arr = arr.copy()
        arr[:, -4:] = check_unit_quaternions(arr[:, -4:], f"{name}[:, -4:]")
    return arr


# ---------------------------------------------------------------------------------------------- GMM
class PoseGMM:
    """Gaussian mixture on R^d × S³, fitted by EM in the tangent spaces of its components (Calinon 2020).

    Parameters
    ----------
    n_components : int
    n_inputs : int
        Number of leading input columns (time: 1). They and the following Euclidean columns form the R^d part.
    orientation : bool
        True (default): the last 4 columns are a unit quaternion (w, x, y, z). False: all columns are Euclidean
        and the mixture is :class:`gmrgp.GaussianMixture` (same fit, same default ``reg``).
    reg : float or None
        Regularisation added to every covariance in tangent coordinates. None (default): 1e-6 times the variance of
        each input column, and 1e-6 times the mean variance of the Euclidean outputs and of the rotation vectors
        (at the data's Fréchet mean) on their blocks (isotropic within each block, so that EM is equivariant to a
        rotation of the world); a float: ``reg`` · I.
    tol, max_iter, min_iter
        As :class:`gmrgp.GaussianMixture` (k-bins initialisation).

    Attributes
    ----------
    mixture_ : GaussianMixture
        The parameters in tangent coordinates ([inputs, Euclidean outputs, rotation vector]); the rotation block of
        every mean is 0 (the component's base point is ``orientations_[ℓ]``).
    orientations_ : ndarray, shape (n_components, 4) or None
        The base quaternion μ_ℓ of every component, w >= 0 (None without orientation).
    reg_ : ndarray, shape (n_tangent,)
    converged_, n_iter_, log_likelihood_history_
        As :class:`gmrgp.GaussianMixture` (the penalised log-likelihood of the tangent Gaussians).
    """

    def __init__(self, n_components: int, *, n_inputs: int = 1, orientation: bool = True, reg: float | None = None,
                 tol: float = 1e-5, max_iter: int = 100, min_iter: int = 5):
        self.n_components = _checks.integer(n_components, "n_components", minimum=1)
        self.n_inputs = _checks.integer(n_inputs, "n_inputs", minimum=1)
        if not isinstance(orientation, (bool, np.bool_)):
            raise TypeError(f"orientation must be a bool, got {type(orientation).__name__}")
        self.orientation = bool(orientation)
        self.reg = None if reg is None else _checks.real(reg, "reg", low=0.0)
        self.tol = _checks.real(tol, "tol", low=0.0, low_open=True)
        self.max_iter = _checks.integer(max_iter, "max_iter", minimum=1)
        self.min_iter = _checks.integer(min_iter, "min_iter", minimum=0)

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_params(cls, mixture: GaussianMixture, orientations: ArrayLike | None, n_inputs: int = 1) -> PoseGMM:
        """A mixture from tangent-coordinate parameters and base quaternions (no fitting; used by :mod:`gmrgp.io`)."""
        if not isinstance(mixture, GaussianMixture):
            raise TypeError(f"mixture must be a GaussianMixture, got {type(mixture).__name__}")
        mixture.check_fitted()
        model = cls(mixture.n_components, n_inputs=n_inputs, orientation=orientations is not None, reg=mixture.reg)
        if orientations is not None:
            check_unit_quaternions(orientations, "orientations")
            ori = np.array(orientations, dtype=float)  # kept as given (unit to UNIT_ATOL): a file reloads exactly
            if ori.shape != (mixture.n_components, 4):
                raise ValueError(f"orientations must have shape ({mixture.n_components}, 4), got {ori.shape}")
            if mixture.n_features < n_inputs + 3 or np.abs(mixture.means_[:, -3:]).max() > 0:
                raise ValueError("mixture's means must have a zero rotation block (the last 3 tangent dimensions)")
            model.orientations_ = ori
        else:
            model.orientations_ = None
        model.mixture_ = mixture
        model.reg_ = getattr(mixture, "reg_", None)
        model.converged_, model.n_iter_, model.log_likelihood_history_ = True, 0, np.empty(0)
        return model

    @property
    def is_fitted(self) -> bool:
        """True once :meth:`fit` or :meth:`from_params` has given the mixture its parameters."""
        return hasattr(self, "mixture_")

    def check_fitted(self) -> None:
        """Raise :class:`NotFittedError` unless the mixture is fitted."""
        if not self.is_fitted:
            raise NotFittedError("this PoseGMM is not fitted yet: call fit or use from_params")

    @property
    def n_euclidean(self) -> int:
        """Number of Euclidean columns (inputs included) of a data row."""
        self.check_fitted()
        return self.mixture_.n_features - (3 if self.orientation else 0)

    @property
    def n_features(self) -> int:
        """Number of columns of a data row (a quaternion counts 4)."""
        return self.n_euclidean + (4 if self.orientation else 0)

    # ------------------------------------------------------------------ fitting
    def _regularisation(self, x: np.ndarray, tangent: np.ndarray) -> np.ndarray:
        d = tangent.shape[1]
        if self.reg is not None:
            return np.full(d, self.reg)
        var = np.var(tangent, axis=0)
        ni, ne = self.n_inputs, d - 3
        out = _scales.GMM_REG * var
        out[ni:ne] = _scales.GMM_REG * var[ni:ne].mean() if ne > ni else out[ni:ne]
        out[ne:] = _scales.GMM_REG * var[ne:].mean()
        return out

    def fit(self, X: ArrayLike, n_demos: int | None = None) -> PoseGMM:
        """Fit by EM on the manifold (k-bins start) and return the fitted model.

        Parameters
        ----------
        X : array-like, shape (n_samples, n_features)
            Rows [inputs, Euclidean outputs, quaternion (w, x, y, z)]; ``n_demos`` equal-length demonstrations
            stacked one after the other. Quaternions must be unit (to 1e-4; they are normalised) and may have
            either sign.
        n_demos : int, optional
            Number of demonstrations (default 1).

        Raises
        ------
        ValueError
            A non-unit quaternion (naming ``X``), a bad shape.
        IllConditionedError
            A fitted covariance is singular relative to its scale: raise ``reg``.
        """
        if not self.orientation:
            gmm = GaussianMixture(self.n_components, reg=self.reg, tol=self.tol, max_iter=self.max_iter,
                                  min_iter=self.min_iter).fit(X, n_demos)
            self.mixture_, self.orientations_, self.reg_ = gmm, None, gmm.reg_
            self.converged_, self.n_iter_, self.log_likelihood_history_ = (gmm.converged_, gmm.n_iter_,
                                                                          gmm.log_likelihood_history_)
            return self
        z = _check_pose_rows(X, "X", None, True)
        n, c = z.shape[0], self.n_components
        ne = z.shape[1] - 4
        if ne < self.n_inputs:
            raise ValueError(f"X has {z.shape[1]} columns: fewer than n_inputs={self.n_inputs} plus a quaternion")
        n_demos = 1 if n_demos is None else _checks.integer(n_demos, "n_demos", minimum=1)
        if n % n_demos or n // n_demos < c:
            raise ValueError(f"X has {n} samples, which does not split into n_demos={n_demos} demonstrations of equal "
                             f"length of at least n_components={c} samples")
        xe, q = z[:, :ne], z[:, ne:]
        centre = frechet_mean(q)
        tangent_all = np.hstack([xe - xe.mean(0), log_map(q, centre)])
        reg = self.reg_ = self._regularisation(xe, tangent_all)
        d = reg.size
        labels = kbins_labels(n, n_demos, c)
        weights, means_e, bases, covs = np.empty(c), np.empty((c, ne)), np.empty((c, 4)), np.empty((c, d, d))
        global_cov = np.cov(tangent_all.T) + np.diag(reg)
        for k in range(c):
            m = labels == k
            weights[k] = m.sum()
            means_e[k] = xe[m].mean(0)
            bases[k] = frechet_mean(q[m])
            u = np.hstack([xe[m] - means_e[k], log_map(q[m], bases[k])])
            covs[k] = u.T @ u / max(m.sum() - 1, 1) + np.diag(reg)
            if m.sum() <= d:
                covs[k] = 0.5 * (covs[k] + global_cov)
        weights /= weights.sum()
        history, self.converged_ = [], False
        with single_thread_blas():
            log_resp, ll = self._estep(xe, q, weights, means_e, bases, covs, reg)
            history.append(ll)
            for it in range(1, self.max_iter + 1):
                weights, means_e, bases, covs = self._mstep(xe, q, log_resp, reg, means_e, bases, covs)
                log_resp, ll = self._estep(xe, q, weights, means_e, bases, covs, reg)
                history.append(ll)
                if it >= self.min_iter and abs(history[-1] - history[-2]) < self.tol:
                    self.converged_ = True
                    break
        self.n_iter_, self.log_likelihood_history_ = it, np.asarray(history)
        bad = _checks.singular_covariances(covs)
        if bad.size:
            raise IllConditionedError(f"the tangent covariance of component {int(bad[0])} is singular relative to its "
                                      f"scale: raise reg (now {self.reg})")
        if not self.converged_:
            warnings.warn(f"EM did not converge in {self.max_iter} iterations; raise max_iter or tol", RuntimeWarning,
                          stacklevel=2)
        means = np.hstack([means_e, np.zeros((c, 3))])
        self.mixture_ = GaussianMixture.from_params(weights, means, 0.5 * (covs + np.swapaxes(covs, 1, 2)),
                                                    reg=self.reg)
        self.mixture_.reg_ = reg
        self.orientations_ = bases
        return self

    @staticmethod
    def _estep(xe, q, weights, means_e, bases, covs, reg):
        """Log-responsibilities (n, C) and the mean penalised log-likelihood of the tangent Gaussians."""
        chols = np.linalg.cholesky(covs)
        zero = np.zeros((1, covs.shape[1]))
        joint = np.empty((xe.shape[0], weights.size))
        with np.errstate(divide="ignore"):
            logw = np.log(weights)
        for k in range(weights.size):  # loop over components, vectorised over samples
            u = np.hstack([xe - means_e[k], log_map(q, bases[k])])  # Log_μℓ(z), Calinon 2020 eq. 10
            joint[:, k] = log_gaussian(u, zero, chols[k:k + 1])[:, 0] + logw[k]
        joint += log_penalty(chols, reg)
        norm = logsumexp(joint, axis=1)
        return joint - norm[:, None], float(norm.mean())

    @staticmethod
    def _mstep(xe, q, log_resp, reg, means_e, bases, covs):
        n = xe.shape[0]
        resp = np.exp(log_resp)
        nk = resp.sum(0)
        alive = nk > 10 * np.finfo(float).eps * n
        means_e, bases, covs = means_e.copy(), bases.copy(), covs.copy()
        for k in np.flatnonzero(alive):
            means_e[k] = resp[:, k] @ xe / nk[k]
            bases[k] = frechet_mean(q, resp[:, k], start=bases[k])  # weighted Fréchet mean, Calinon 2020 eq. 7
            u = np.hstack([xe - means_e[k], log_map(q, bases[k])])
            covs[k] = (resp[:, k, None] * u).T @ u / nk[k] + np.diag(reg)
        return np.maximum(nk, 0.0) / n, means_e, bases, 0.5 * (covs + np.swapaxes(covs, 1, 2))

    def __repr__(self) -> str:
        return f"PoseGMM(n_components={self.n_components}, n_inputs={self.n_inputs}, orientation={self.orientation})"


# ---------------------------------------------------------------------------------------------- GMR
class PoseGMR:
    """Gaussian mixture regression of the pose on the inputs of a :class:`PoseGMM` (Calinon 2020, Section IV).

    Parameters
    ----------
    gmm : PoseGMM
        Fitted; its first ``gmm.n_inputs`` columns are the inputs.
    max_iter : int
        Gauss-Newton iterations of the mean quaternion (default 30).
    tol : float
        They stop when the update is below ``tol`` rad at every input (default 1e-13).

    Attributes
    ----------
    gmr : GMR
        The Euclidean GMR of the tangent-coordinate mixture: h_ℓ(x), the components' conditional means in their own
        tangent spaces, Σ̂_ℓ (``conditional_covariances_``) (built on first use).
    """

    def __init__(self, gmm: PoseGMM, max_iter: int = 30, tol: float = 1e-13):
        if not isinstance(gmm, PoseGMM):
            raise TypeError(f"gmm must be a PoseGMM, got {type(gmm).__name__}")
        gmm.check_fitted()
        self.gmm = gmm
        self.max_iter = _checks.integer(max_iter, "max_iter", minimum=1)
        self.tol = _checks.real(tol, "tol", low=0.0, low_open=True)

    @cached_property
    def gmr(self) -> GMR:
        """The Euclidean GMR of the tangent-coordinate mixture (built on first use)."""
        return GMR(self.gmm.mixture_, self.gmm.n_inputs)

    @property
    def n_components(self) -> int:
        """Number of components of the mixture."""
        return self.gmm.n_components

    @property
    def n_inputs(self) -> int:
        """Number of input dimensions."""
        return self.gmm.n_inputs

    @property
    def orientation(self) -> bool:
        """Whether the output ends with a unit quaternion."""
        return self.gmm.orientation

    @property
    def n_euclidean_outputs(self) -> int:
        """Number of Euclidean output columns (before the quaternion)."""
        return self.gmm.n_euclidean - self.n_inputs

    @property
    def n_outputs(self) -> int:
        """Columns of a predicted mean (a quaternion counts 4)."""
        return self.n_euclidean_outputs + (4 if self.orientation else 0)

    @property
    def n_tangent(self) -> int:
        """Dimension of the output's tangent space (a quaternion counts 3)."""
        return self.gmr.n_outputs

    def _inputs(self, x: ArrayLike, name: str = "x") -> np.ndarray:
        return as_points(float_array(x, name), name, self.n_inputs, "input dimensions")

    def terms(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray]:
        """For checked inputs x (N, n_inputs): h (C, N), the mean pose ŷ (N, n_outputs), the transports P_ℓ from the
        components' base quaternions to ŷ (C, N, 3, 3) (None without orientation) and the component means ξ_ℓ in
        T_ŷ minus their weighted mean (C, N, n_tangent)."""
        h, comp, mean_e, mean_q, rel = self._solve(x)
        ne = self.n_euclidean_outputs
        if mean_q is None:
            return h, mean_e, None, comp - mean_e
        rel = np.moveaxis(rel, 0, -1)
        xi = log_relative(rel) + transport_relative(comp[:, :, ne:], rel)  # ξ_ℓ at the solution
        xi -= np.einsum("cn,cni->ni", h, xi)  # the residual of the iteration (below tol)
        dev = np.concatenate([comp[:, :, :ne] - mean_e, xi], axis=-1)
        return h, np.hstack([mean_e, continuous(mean_q)]), transport_matrix_relative(rel), dev

    def prior_terms(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """h (C, N), the mean pose (N, n_outputs) and the transports entry-first, P_ℓ[a, b] at [a, b, ℓ, n]
        (3, 3, C, N) (None without orientation): :meth:`terms` as the GMR-based GP needs them."""
        h, comp, mean_e, mean_q, rel = self._solve(x)
        if mean_q is None:
            return h, mean_e, None
        return h, np.hstack([mean_e, continuous(mean_q)]), transport_matrix_entries(rel)

    def _solve(self, x: np.ndarray):
        """h (C, N), the component means (C, N, D) in their tangent spaces, the Euclidean mean (N, n_euclidean), the
        mean quaternion (N, 4) (signs as iterated) and the relative quaternions canonical(μ_ℓ ⊗ ŷ*) (C, N, 4) (None,
        None without orientation)."""
        h = self.gmr.responsibilities(x).T  # (C, N), eq. 3
        comp = self.gmr.component_means(x).transpose(1, 0, 2)  # (C, N, D), each in its component's tangent space
        ne = self.n_euclidean_outputs
        mean_e = np.einsum("cn,cnd->nd", h, comp[:, :, :ne])  # eq. 2
        if not self.orientation:
            return h, comp, mean_e, None, None
        mean_q = mean_quaternion(h, self.gmm.orientations_, comp[:, :, ne:], self.max_iter, self.tol, self._plan)
        c = self.n_components
        rel = (self._plan[0] @ mean_q.T).reshape(4, c, -1)  # μ_ℓ ⊗ ŷ*, entry-first (4, C, N): linear in ŷ
        rel *= np.where(rel[0] < 0, -1.0, 1.0)  # canonical
        return h, comp, mean_e, mean_q, rel

    @cached_property
    def _plan(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The bases' constants of :func:`mean_quaternion`; its first, q ↦ μ_ℓ ⊗ q* (4 C, 4), gives every relative
        quaternion in one product."""
        return _mean_quaternion_plan(self.gmm.orientations_)

    def predict(self, x: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Mean pose and tangent covariance.

        Parameters
        ----------
        x : array-like, shape (n_points, n_inputs)

        Returns
        -------
        mean : ndarray, shape (n_points, n_outputs)
            [Euclidean mean, quaternion (w, x, y, z)] (continuous signs, the first with w >= 0).
        cov : ndarray, shape (n_points, n_tangent, n_tangent)
            Σ_ℓ h_ℓ (A_ℓ Σ̂_ℓ A_ℓᵀ + ξ_ℓ ξ_ℓᵀ) in the tangent space at the mean (law of total covariance).
        """
        if not self.orientation:
            return self.gmr.predict(x)
        h, mean, p, dev = self.terms(self._inputs(x))
        pt = np.ascontiguousarray(p.transpose(2, 3, 0, 1))  # (3, 3, C, N)
        cov = transported_sum(h, self.gmr.conditional_covariances_, pt, self.n_euclidean_outputs)  # (D, D, N)
        hd = (h[:, :, None] * dev).transpose(2, 0, 1)  # (D, C, N)
        dv = dev.transpose(2, 0, 1)
        for i in range(cov.shape[0]):  # Σ_ℓ h_ℓ ξ_ℓ ξ_ℓᵀ, entry rows (short axis)
            cov[i] += np.einsum("cn,dcn->dn", hd[i], dv)
        return mean, np.ascontiguousarray(cov.transpose(2, 0, 1))

    def __repr__(self) -> str:
        return f"PoseGMR(n_components={self.n_components}, orientation={self.orientation})"


# ---------------------------------------------------------------------------------------------- GMR-based GP
class PoseGMRGP(Derived, GPConditioning, ViaPointModel):
    """The GMR-based GP on poses: a GP on the tangent residual around the GMR's mean pose.

    Parameters
    ----------
    gmr : PoseGMR
    lengthscales : None, float or array-like, shape (n_components,)
        Of the scalar kernels k_ℓ (None: the inputs' standard deviation, from the mixture).
    noise_variance : None, float or array-like
        The demonstrations' observation noise Σ_ε in tangent coordinates (m², rad²): with ``isotropic_noise`` one
        variance per block (Euclidean, rotation), shape (2,) (or (1,) without orientation), else one per tangent
        dimension. None: 1e-3 times the block's (or the dimension's) mean prior variance.
    kernels : None, str, Kernel or sequence of Kernel
        As :class:`gmrgp.GMRGP`.
    isotropic_noise : bool
        One noise variance per block (default; keeps the model equivariant to a rotation of the world) or one per
        tangent dimension (as :class:`gmrgp.GMRGP`).

    Attributes
    ----------
    kernels_, noise_variance_ (shape (n_tangent,), the diagonal of Σ_ε), fit_result_
        As :class:`gmrgp.GMRGP`.
    x_via_ : ndarray or None, shape (n_via, n_inputs)
    y_via_ : ndarray or None, shape (n_via, n_tangent)
        The via-poses as tangent residuals Log_ŷ(x_v)(y_v) at the prior mean; :attr:`pose_via_` gives the poses.
    via_variance_ : ndarray or None, shape (n_via, n_tangent, n_tangent)
        Their noise, in the tangent space of the prior mean.
    """

    _n_fixed = 0
    _input_name = "input dimensions"

    def __init__(self, gmr: PoseGMR, lengthscales: None | float | ArrayLike = None,
                 noise_variance: None | float | ArrayLike = None,
                 kernels: None | str | Kernel | Sequence[Kernel] = None, isotropic_noise: bool = True):
        if not isinstance(gmr, PoseGMR):
            raise TypeError(f"gmr must be a PoseGMR, got {type(gmr).__name__}")
        if not isinstance(isotropic_noise, (bool, np.bool_)):
            raise TypeError(f"isotropic_noise must be a bool, got {type(isotropic_noise).__name__}")
        self.gmr = gmr
        self.lengthscales, self.noise_variance, self.kernels = lengthscales, noise_variance, kernels
        self.isotropic_noise = bool(isotropic_noise)
        if noise_variance is not None:
            self._checked_noise(noise_variance)  # validated here, used on first need
        if kernels is not None or lengthscales is not None:
            kernel_list(kernels, gmr.n_components, "kernels", 1.0 if lengthscales is None else lengthscales)

    _derived_names = frozenset({"_kernels", "_noise", "_factor", "_x_obs", "_local"})

    def _checked_noise(self, noise_variance) -> np.ndarray:
        """The noise variances (one per block or per dimension) of an explicit ``noise_variance``."""
        noise = float_array(noise_variance, "noise_variance")
        if self.isotropic_noise and noise.shape == (self.n_outputs,) and self.n_outputs != self._n_noise:
            if any(np.ptp(noise[b]) > 0 for b in self._blocks):  # the full diagonal: constant on every block
                raise ValueError(f"noise_variance must be one variance per block ({self._n_noise}) with "
                                 f"isotropic_noise=True, or constant on each block, got {noise}")
            noise = self._block_means(noise)
        return positive_vector(noise, "noise_variance", self._n_noise)

    def _derive(self) -> None:
        """The initial hyperparameters from the constructor's arguments, or the data's scales (from the mixture) for
        those left None (:mod:`gmrgp._derived`: run on first use; values set since, e.g. fitted ones, win)."""
        gmr, state = self.gmr, self.__dict__
        _, cov = _scales.mixture_moments(gmr.gmm.mixture_.weights_, gmr.gmm.mixture_.means_,
                                         gmr.gmm.mixture_.covariances_)
        ni = gmr.n_inputs
        if "_kernels" not in state:
            ls = _scales.initial_lengthscale(cov[:ni, :ni]) if self.lengthscales is None else self.lengthscales
            state["_kernels"] = kernel_list(self.kernels, gmr.n_components, "kernels", ls)
        if "_noise" not in state:
            if self.noise_variance is None:
                var = np.diag(cov)[ni:]
                noise = _scales.initial_noise(self._block_means(var) if self.isotropic_noise else var)
            else:
                noise = self._checked_noise(self.noise_variance)
            state["_noise"] = self._expand(noise)
        state.setdefault("_factor", Factor.empty())
        state.setdefault("_x_obs", None)
        state.setdefault("_local", threading.local())

    @property
    def kernels_(self) -> list[Kernel]:
        """The scalar kernels k_ℓ (the constructor's or the data's defaults, then the maximum-likelihood ones)."""
        return self._kernels

    @kernels_.setter
    def kernels_(self, kernels: list[Kernel]) -> None:
        self.__dict__["_kernels"] = list(kernels)

    @property
    def noise_variance_(self) -> np.ndarray:
        """The diagonal of Σ_ε, shape (n_tangent,) (constant on each block with ``isotropic_noise``)."""
        return self._noise

    @noise_variance_.setter
    def noise_variance_(self, noise: np.ndarray) -> None:
        self.__dict__["_noise"] = np.asarray(noise, dtype=float)

    # ------------------------------------------------------------------ blocks of the noise
    @property
    def n_outputs(self) -> int:
        """Tangent dimension of the output (the GP's output dimension)."""
        return self.gmr.n_tangent

    @property
    def n_components(self) -> int:
        """Number of components of the mixture (one kernel each)."""
        return self.gmr.n_components

    @property
    def _blocks(self) -> list[slice]:
        ne = self.gmr.n_euclidean_outputs
        blocks = [slice(0, ne)] if ne else []
        return blocks + ([slice(ne, ne + 3)] if self.gmr.orientation else [])

    @property
    def _n_noise(self) -> int:
        return len(self._blocks) if self.isotropic_noise else self.n_outputs

    def _block_means(self, v: np.ndarray) -> np.ndarray:
        return np.array([v[b].mean() for b in self._blocks])

    def _expand(self, noise: np.ndarray) -> np.ndarray:
        if not self.isotropic_noise:
            return noise
        out = np.empty(self.n_outputs)
        for b, s in zip(self._blocks, noise):
            out[b] = s
        return out

    @property
    def theta(self) -> np.ndarray:
        """The kernels' log hyperparameters, then the log noise variances (one per block or per dimension)."""
        noise = self._block_means(self.noise_variance_) if self.isotropic_noise else self.noise_variance_
        return np.concatenate([k.theta for k in self.kernels_] + [np.log(noise)])

    def _with_theta(self, theta: np.ndarray) -> PoseGMRGP:
        new = self._replace()
        sizes = np.cumsum([0] + [k.theta.size for k in self.kernels_])
        new.kernels_ = [k.with_theta(theta[a:b]) for k, a, b in zip(self.kernels_, sizes[:-1], sizes[1:])]
        new.noise_variance_ = self._expand(np.exp(theta[sizes[-1]:]))
        return new

    @property
    def lengthscales_(self) -> np.ndarray:
        """The kernels' lengthscales, shape (n_components,) (NaN for a kernel without one)."""
        return np.array([getattr(k, "lengthscale", np.nan) for k in self.kernels_])

    # ------------------------------------------------------------------ kernel pieces
    def _transports(self, p: np.ndarray | None, n: int) -> np.ndarray:
        """A_ℓ(x) = diag(I, P_ℓ(x)), shape (C, N, D, D)."""
        d = self.n_outputs
        a = np.broadcast_to(np.eye(d), (self.n_components, n, d, d)).copy()
        if p is not None:
            a[:, :, d - 3:, d - 3:] = p
        return a

    def _pose_terms(self, x: np.ndarray):
        """h (C, N), prior mean pose (N, n_outputs_pose) and A_ℓ (C, N, D, D) at checked inputs."""
        h, mean, p, _ = self.gmr.terms(x)
        return h, mean, self._transports(p, x.shape[0])

    def _points(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Rows [x | h(x)ᵀ | A_ℓ(x) flattened] of the conditioning set, and the prior mean of the residual (zero)."""
        h, _, a = self._pose_terms(x)
        n = x.shape[0]
        rows = np.hstack([x, h.T, a.transpose(1, 0, 2, 3).reshape(n, -1)])
        return rows, np.zeros((n, self.n_outputs))

    def _split(self, rows: np.ndarray):
        i, c, d = self.gmr.n_inputs, self.n_components, self.n_outputs
        return rows[:, :i], rows[:, i:i + c].T, rows[:, i + c:].reshape(-1, c, d, d).transpose(1, 0, 2, 3)

    def _scalar_kernels(self, r: np.ndarray) -> np.ndarray:
        return np.stack([k.from_distance(r) for k in self.kernels_])

    def _cross_cov(self, p1: np.ndarray, p2: np.ndarray) -> np.ndarray:
        """K(x1, x2) = Σ_ℓ h_ℓ h_ℓ' k_ℓ A_ℓ(x1) Σ̂_ℓ A_ℓ(x2)ᵀ, time-major (n1 D, n2 D)."""
        x1, h1, a1 = self._split(p1)
        x2, h2, a2 = self._split(p2)
        w = self._scalar_kernels(distance(x1, x2)) * h1[:, :, None] * h2[:, None, :]
        return self._kernel(w, a1, a2)

    def _kernel(self, w: np.ndarray, a1: np.ndarray, a2: np.ndarray) -> np.ndarray:
        """Σ_ℓ A_ℓ(x1) (w_ℓ ⊗ Σ̂_ℓ) A_ℓ(x2)ᵀ for weights w (C, n1, n2)."""
        cov = self.gmr.gmr.conditional_covariances_
        n1, n2, d = w.shape[1], w.shape[2], self.n_outputs
        out = np.zeros((n1, d, n2, d))
        for c in range(self.n_components):  # short axis
            s1 = a1[c] @ cov[c]  # A_ℓ(x1) Σ̂_ℓ, (n1, D, D)
            out += np.einsum("nm,nab,mcb->namc", w[c], s1, a2[c], optimize=True)
        return out.reshape(n1 * d, n2 * d)

    def _default_via_noise(self) -> np.ndarray:
        return self.noise_variance_

    def _via_scale(self) -> float:
        return float(np.diagonal(self.gmr.gmr.conditional_covariances_, axis1=1, axis2=2).max())

    # ------------------------------------------------------------------ via-poses
    def _checked_via(self, x_via, y_via, noise_variance) -> ViaPoints:
        """Via-poses as tangent residuals at the prior mean, their noise transported there."""
        gmr = self.gmr
        xv = as_points(float_array(x_via, "x_via"), "x_via", gmr.n_inputs, "input dimensions")
        yv = _check_pose_rows(y_via, "y_via", gmr.n_outputs, gmr.orientation, xv.shape[0])
        _, mean, p, _ = gmr.terms(xv)
        resid = pose_log(yv, mean, gmr.n_euclidean_outputs) if gmr.orientation else yv - mean
        from ._via import via_points

        via = via_points(xv, resid, noise_variance, gmr.n_inputs, self.n_outputs, self._default_via_noise())
        if gmr.orientation and noise_variance is not None:  # given at the via-pose: moved to the prior mean's space
            back = transport_matrix(yv[:, -4:], mean[:, -4:])
            via = ViaPoints(via.x, via.y, rotate_tangent_block(via.noise, back, gmr.n_euclidean_outputs))
        return via

    def condition(self, x_via: ArrayLike, y_via: ArrayLike, via_variance: ArrayLike | None = None) -> PoseGMRGP:
        """A new model conditioned on via-poses (and on those this model holds).

        Parameters
        ----------
        x_via : array-like, shape (n_via, n_inputs)
        y_via : array-like, shape (n_via, n_outputs)
            Poses [Euclidean, quaternion (w, x, y, z)], unit quaternions of either sign.
        via_variance : None, float, array-like of shape (n_via,) or (n_via, D, D)
            Tangent noise of each via-pose (m², rad²; D = 6 for a pose), in the tangent space at the via-pose
            (transported to the prior mean's). None: the model's Σ_ε.
        """
        return ViaPointModel.condition(self, x_via, y_via, via_variance)

    def condition_residuals(self, x_via: ArrayLike, r_via: ArrayLike, via_variance: ArrayLike) -> PoseGMRGP:
        """A new model conditioned on via-points given as tangent residuals at the prior mean (what ``y_via_`` and
        ``via_variance_`` hold; :mod:`gmrgp.io` reloads a model this way).

        Parameters
        ----------
        x_via : array-like, shape (n_via, n_inputs)
        r_via : array-like, shape (n_via, D)
        via_variance : array-like, shape (n_via, D, D)
            In the tangent space of the prior mean.
        """
        from ._via import via_points

        via = via_points(x_via, r_via, via_variance, self.gmr.n_inputs, self.n_outputs, self._default_via_noise())
        return self._conditioned(*self._plan(via))

    @property
    def pose_via_(self) -> np.ndarray | None:
        """The via-poses (n_via, n_outputs) (Exp of the residuals at the prior mean)."""
        if self.x_via_ is None:
            return None
        _, mean, _, _ = self.gmr.terms(self.x_via_)
        return self._retract(self.y_via_, mean)

    def _retract(self, r: np.ndarray, mean: np.ndarray) -> np.ndarray:
        if not self.gmr.orientation:
            return mean + r
        ne = self.gmr.n_euclidean_outputs
        if r.ndim != 2:
            return pose_exp(r, mean, ne)
        q = _exp_t(np.ascontiguousarray(r[:, ne:].T), np.ascontiguousarray(mean[:, ne:].T)).T  # Exp(r) ⊗ ŷ
        return np.hstack([mean[:, :ne] + r[:, :ne], continuous(q)])

    # ------------------------------------------------------------------ prediction
    def _fresh(self) -> None:
        GPConditioning._fresh(self)
        self._local = threading.local()
        if self.x_via_ is not None:
            self._gains()

    def _gains(self) -> None:
        """G_ℓv = h_ℓ(x_v) Σ̂_ℓ A_ℓ(x_v)ᵀ folded with L⁻¹ and α, built once per conditioned model.

        Rows k < V D of Γ_ℓv = [L⁻¹_v G_ℓvᵀ; (G_ℓv α_v)ᵀ] (V D + 1, D) give B = L⁻¹ K(x_v, x), the last row the mean
        correction. Their Euclidean columns are summed with the weights w_vℓ(x) = h_ℓ(x) k_ℓ(x, x_v) (one product,
        ``_gain_e``); their rotation columns b with the weights w_vℓ(x) P_ℓ(x)[a, b] (``_gain_r``), which carry the
        transport A_ℓ(x)ᵀ = diag(I, P_ℓ(x)ᵀ) of every component into the same product.
        """
        xv, hv, av = self._split(self._x_obs)
        cov = self.gmr.gmr.conditional_covariances_
        v, d = self.y_via_.shape
        c, ne = self.n_components, self.gmr.n_euclidean_outputs
        g = np.einsum("cv,cab,cvdb->cvad", hv, cov, av)  # (C, V, D, D)
        alpha = self._factor.alpha.reshape(v, d)
        linv = self._factor.inv.reshape(v * d, v, d)  # L⁻¹ columns by via-point
        gamma = np.concatenate([np.einsum("kve,cvae->cvka", linv, g),  # L⁻¹[:, v] G_ℓvᵀ, (C, V, V D, D)
                                np.einsum("cvad,vd->cva", g, alpha)[:, :, None]], axis=2)  # + G_ℓv α_v
        rows = v * d + 1
        self._gain_e = np.ascontiguousarray(gamma[..., :ne].transpose(3, 2, 0, 1).reshape(ne * rows, c * v))
        self._gain_r = (None if not self.gmr.orientation else  # columns (v, ℓ, b): L⁻¹ is lower triangular, so
                        # the rows of via-point block g use only the first (g + 1) C 3 columns
                        np.ascontiguousarray(gamma[..., ne:].transpose(2, 1, 0, 3).reshape(rows, v * c * 3)))

    @property
    def _kernel_plan(self) -> tuple[np.ndarray | None, np.ndarray]:
        """1 / ℓ_ℓ (C, 1, 1) when every k_ℓ is the same stationary type (one vectorised call; else None) and
        k_ℓ(x, x) (C, 1), kept with the kernels they come from."""
        plan = self.__dict__.get("_plan")
        if plan is None or plan[0] is not self.kernels_:
            kernels = self.kernels_
            same = len({type(k) for k in kernels}) == 1 and isinstance(kernels[0], Stationary)
            inv_ls = np.array([1.0 / k.lengthscale for k in kernels])[:, None, None] if same else None
            k0 = np.array([k.from_distance(np.zeros((1, 1)))[0, 0] for k in kernels])[:, None]
            plan = self.__dict__["_plan"] = (kernels, inv_ls, k0)
        return plan[1], plan[2]

    def _workspace(self, n: int) -> dict[str, np.ndarray]:
        """Scratch arrays of the marginal posterior at n points, per thread, reused across calls (fresh arrays of a
        few hundred kB page-fault on every allocation, which costs more than their arithmetic)."""
        cache = self._local.__dict__
        if n not in cache:
            if len(cache) > 2:
                cache.clear()
            v, c, d = self.x_via_.shape[0], self.n_components, self.n_outputs
            rows = v * d + 1
            cache[n] = {"b": np.empty((d, rows, n)), "u": np.empty((v, c, 3, 3, n)), "rot": np.empty((rows, 3 * n))}
        return cache[n]

    def _residual_marginals(self, x: np.ndarray):
        """Residual mean (N, D), covariance entry-first (D, D, N) and the prior mean pose at checked inputs.

        Small matrices are held entry-first with the points last, (rows, columns, ..., N); components and
        via-points are folded into matrix products with the gains of :meth:`_gains`: Σ_ℓ h_ℓ² A_ℓ Σ̂_ℓ A_ℓᵀ (the
        marginal of eq. 10), the mean correction Σ_ℓ A_ℓ Σ_v w_vℓ G_ℓv α_v (eq. 5) and
        B = Σ_ℓ Σ_v w_vℓ L⁻¹_v G_ℓvᵀ A_ℓᵀ, Σ −= Bᵀ B (eq. 6).
        """
        gmr = self.gmr
        h, mean_pose, pt = gmr.prior_terms(x)  # transports (3, 3, C, N)
        ne, d, n = gmr.n_euclidean_outputs, self.n_outputs, x.shape[0]
        inv_ls, k0 = self._kernel_plan
        cov = transported_sum(h * h * k0, gmr.gmr.conditional_covariances_, pt, ne)  # (D, D, N)
        if self.x_via_ is None:
            return np.zeros((n, d)), cov, mean_pose
        v = self.x_via_.shape[0]
        rows = v * d + 1
        r = distance(self.x_via_, x)
        w = self.kernels_[0].profile(r * inv_ls) if inv_ls is not None else self._scalar_kernels(r)
        w *= h[:, None, :]  # h_ℓ(x) k_ℓ(x_v, x), (C, V, N)
        ws = self._workspace(n)
        b = ws["b"]  # [B rows (g, k) | mean], by column of Bᵀ
        np.matmul(self._gain_e, w.reshape(-1, n), out=b[:ne].reshape(ne * rows, n))
        if pt is not None:  # weights w_vℓ P_ℓ[a, b] in rows (v, ℓ, b), columns (a, n)
            u = np.multiply(w.transpose(1, 0, 2)[:, :, None, None, :], pt.transpose(2, 1, 0, 3)[None], out=ws["u"])
            u = u.reshape(-1, 3 * n)  # (V C 3, 3 N)
            rot, gain, width = ws["rot"], self._gain_r, 3 * self.n_components
            for g in range(v - 1):  # block g of B: via-points v <= g
                np.matmul(gain[g * d:(g + 1) * d, :(g + 1) * width], u[:(g + 1) * width], out=rot[g * d:(g + 1) * d])
            np.matmul(gain[(v - 1) * d:], u, out=rot[(v - 1) * d:])  # the last block and the mean row
            b[ne:] = rot.reshape(rows, 3, n).transpose(1, 0, 2)
        mean = np.ascontiguousarray(b[:, -1].T)
        for i in range(d):  # Bᵀ B, lower triangle, mirrored
            for j in range(i + 1):
                cov[i, j] -= np.einsum("kn,kn->n", b[i, :-1], b[j, :-1])
                cov[j, i] = cov[i, j]
        return mean, cov, mean_pose

    def predict(self, x: ArrayLike, full_cov: bool = False,
                include_noise: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Mean pose and tangent covariance of the GP (prior, or posterior given its via-poses).

        Parameters
        ----------
        x : array-like, shape (n_points, n_inputs)
        full_cov : bool
            True: the joint covariance of the residual (n_points D, n_points D), time-major, in the tangent spaces
            of the prior mean (for samples); the mean is still the pose.
        include_noise : bool
            Add Σ_ε.

        Returns
        -------
        mean : ndarray, shape (n_points, n_outputs)
            [Euclidean, quaternion (w, x, y, z)], continuous signs (first row w >= 0).
        cov : ndarray, shape (n_points, D, D)
            In the tangent space at the predicted mean pose (D = 6 for a pose: position m², rotation vector rad²).
        """
        x = as_points(float_array(x, "x"), "x", self.gmr.n_inputs, "input dimensions")
        if full_cov:
            mean_r, cov_r, prior = self._residual_joint(x)
        else:
            mean_r, cov_r, prior = self._residual_marginals(x)
        if include_noise:
            if full_cov:
                cov_r[np.diag_indices(cov_r.shape[0])] += np.tile(self.noise_variance_, x.shape[0])
            else:
                cov_r += np.diag(self.noise_variance_)[:, :, None]
        mean = self._retract(mean_r, prior)
        if full_cov:
            return mean, cov_r
        if self.gmr.orientation:  # from the prior mean's tangent space to the posterior mean's
            rel = quaternion_product(prior[:, -4:], quaternion_conjugate(mean[:, -4:])).T
            rel *= np.where(rel[0] < 0, -1.0, 1.0)  # canonical
            cov_r = rotate_tangent_entries(cov_r, transport_matrix_entries(rel), self.gmr.n_euclidean_outputs)
        return mean, np.ascontiguousarray(cov_r.transpose(2, 0, 1))

    def _residual_joint(self, x: np.ndarray):
        pts, _ = self._points(x)
        k = self._cross_cov(pts, pts)
        d = self.n_outputs
        mean = np.zeros(x.shape[0] * d)
        if self.x_via_ is not None:
            kxv = self._cross_cov(pts, self._x_obs)
            b = self._factor.inv @ kxv.T
            mean = kxv @ self._factor.alpha
            k -= b.T @ b
        _, prior, _, _ = self.gmr.terms(x)
        return mean.reshape(-1, d), 0.5 * (k + k.T), prior

    def sample(self, x: ArrayLike, n_samples: int = 1,
               random_state: int | np.random.Generator | None = None) -> np.ndarray:
        """Joint samples of the pose trajectory at x, shape (n_samples, n_points, n_outputs): Gaussian residuals in
        the tangent spaces of the prior mean, mapped by Exp."""
        n = _checks.integer(n_samples, "n_samples", minimum=1)
        rng = _checks.random_state(random_state)
        x = as_points(float_array(x, "x"), "x", self.gmr.n_inputs, "input dimensions")
        mean, cov, prior = self._residual_joint(x)
        vals, vecs = np.linalg.eigh(cov)
        root = vecs * np.sqrt(np.clip(vals, 0.0, None))
        r = mean[None] + (rng.standard_normal((n, cov.shape[0])) @ root.T).reshape(n, *mean.shape)
        return np.stack([self._retract(ri, prior) for ri in r])

    # ------------------------------------------------------------------ likelihood and fitting
    def residuals(self, x: ArrayLike, y: ArrayLike) -> np.ndarray:
        """Tangent residuals Log_ŷ(x)(y) of poses y (n, n_outputs) at the prior mean, shape (n, D)."""
        x = as_points(float_array(x, "x"), "x", self.gmr.n_inputs, "input dimensions")
        y = _check_pose_rows(y, "y", self.gmr.n_outputs, self.gmr.orientation, x.shape[0])
        _, mean, _, _ = self.gmr.terms(x)
        return pose_log(y, mean, self.gmr.n_euclidean_outputs) if self.gmr.orientation else y - mean

    def _likelihood_terms(self, x: np.ndarray, resid: np.ndarray):
        data = repeated_inputs(x, resid)
        h, _, a = self._pose_terms(data.x0)
        return data, data.ybar, h[:, :, None] * h[:, None, :], a

    def _lml(self, terms, need_grad: bool = True):
        data, rbar, hh, a = terms
        w = self._scalar_kernels(data.r) * hh
        k = self._kernel(w, a, a)
        value, w4, _, noise_grad = repeated_lml(k, self.noise_variance_, data, rbar, need_grad)
        if not need_grad:
            return value, np.empty(0)
        n, d = rbar.shape
        wmat = w4.reshape(n, n, d, d)
        cov = self.gmr.gmr.conditional_covariances_
        grads = []
        for c, kern in enumerate(self.kernels_):  # ½ M Σ_ij tr(A_iᵀ W_ij A_j Σ̂ᵀ) h_i h_j dk_ij
            t = np.einsum("iba,ijbc,jcd,ad->ij", a[c], wmat, a[c], cov[c], optimize=True)
            dk = kern.gradient_from_distance(data.r) * hh[c][:, :, None]
            grads.append(0.5 * data.m * (t.ravel() @ dk.reshape(n * n, -1)))
        if self.isotropic_noise:
            noise_grad = np.array([noise_grad[b].sum() for b in self._blocks])
        return value, np.concatenate(grads + [noise_grad])

    def log_marginal_likelihood(self, x: ArrayLike, y: ArrayLike,
                                eval_gradient: bool = False) -> float | tuple[float, np.ndarray]:
        """log p(residuals of the poses y | x) under the prior (see :meth:`gmrgp.GMRGP.log_marginal_likelihood`)."""
        x = as_points(float_array(x, "x"), "x", self.gmr.n_inputs, "input dimensions")
        value, grad = self._lml(self._likelihood_terms(x, self.residuals(x, y)), eval_gradient)
        return (value, grad) if eval_gradient else value

    def fit(self, x: ArrayLike, y: ArrayLike, lengthscale_bounds: tuple[float, float] | None = None,
            noise_bounds: tuple[float, float] | None = None, max_iter: int = 200) -> PoseGMRGP:
        """Maximum-likelihood lengthscales and noise (L-BFGS-B) on the demonstrations' tangent residuals.

        Parameters
        ----------
        x : array-like, shape (n_points, n_inputs)
        y : array-like, shape (n_points, n_outputs)
            Poses (unit quaternions of either sign).
        lengthscale_bounds, noise_bounds
            As :meth:`gmrgp.GMRGP.fit`; None: from the data (noise: [1e-6, 1] times each block's mean residual
            variance, so the box is rotation invariant).
        """
        if self.x_via_ is not None:
            raise ValueError("fit the prior model before conditioning it on via-poses")
        x = as_points(float_array(x, "x"), "x", self.gmr.n_inputs, "input dimensions")
        resid = self.residuals(x, y)
        if self.isotropic_noise:  # the noise box per block: rotation invariant
            ls = _scales.lengthscale_bounds(x) if lengthscale_bounds is None else lengthscale_bounds
            ls = bounds_pair(ls, "lengthscale_bounds")
            if noise_bounds is None:
                noise = _scales.noise_bounds(self._block_means(_scales.output_variances(resid, "y residuals")))
            else:
                noise = np.tile(bounds_pair(noise_bounds, "noise_bounds"), (self._n_noise, 1))
            box = FitBox(np.log(ls), np.log(noise))
        else:  # per dimension: GMRGP's box and standardised objective
            box = self._fit_box(x, resid, lengthscale_bounds, noise_bounds)
        n_kernel = self.theta.size - self._n_noise
        bounds = [tuple(box.lengthscales)] * n_kernel + [tuple(b) for b in box.noise]
        names = kernel_theta_names(self.kernels_) + [f"noise_variance_[{d}]" for d in range(self._n_noise)]
        fitted, self.fit_result_ = self._maximise(self._likelihood_terms(x, resid), bounds, names, max_iter, box)
        self.kernels_, self.noise_variance_ = fitted.kernels_, fitted.noise_variance_
        return self

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state.pop("_local", None)
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._local = threading.local()

    def __repr__(self) -> str:
        via = "prior" if self.x_via_ is None else f"{self.x_via_.shape[0]} via-poses"
        return f"PoseGMRGP(n_components={self.n_components}, orientation={self.gmr.orientation}, {via})"


# ---------------------------------------------------------------------------------------------- one chart for planning
class PoseChart:
    """A pose model seen in one chart: ``predict(x)`` → ([position, Log_b(q)] (n, 6), covariance (n, 6, 6) in T_b).

    Planners that work on vectors (a tracking LQR, :func:`control.plan_from_posterior`) see a pose posterior through
    it: the rotation vector ω = Log_b(q) in the tangent space at one base b (world coordinates), the covariance
    parallel-transported from the tangent space at each predicted mean to T_b. Near b (the trajectory's orientations
    within a few tens of degrees of it) differences of ω are the tangent error to first order; the orientation of a
    chart point is Exp_b(ω) = Exp(ω) ⊗ b.

    Parameters
    ----------
    model : object with ``predict(x) -> (mean (n, n_euclidean + 4), cov (n, n_euclidean + 3, n_euclidean + 3))``
        A :class:`PoseGMRGP`, :class:`PoseGMR`, or a baseline with the same outputs.
    base : array-like, shape (4,)
        The chart's base quaternion (w, x, y, z); :meth:`around` picks the Fréchet mean of the predicted ones.
    n_euclidean : int
        Euclidean columns before the quaternion (3 for a pose).
    """

    def __init__(self, model, base: ArrayLike, n_euclidean: int = 3):
        if not callable(getattr(model, "predict", None)):
            raise TypeError(f"model must have a predict(x) method, got {type(model).__name__}")
        self.model = model
        self.base = check_unit_quaternions(np.asarray(base, dtype=float), "base")
        if self.base.shape != (4,):
            raise ValueError(f"base must be one quaternion (4,), got shape {self.base.shape}")
        self.n_euclidean = _checks.integer(n_euclidean, "n_euclidean", minimum=0)

    @classmethod
    def around(cls, model: PoseGMR | PoseGMRGP, x: ArrayLike, n_euclidean: int = 3) -> PoseChart:
        """The chart whose base is the Fréchet mean of the orientations ``model`` predicts at inputs x."""
        mean, _ = model.predict(x)
        return cls(model, frechet_mean(check_unit_quaternions(mean[:, n_euclidean:], "predicted mean")), n_euclidean)

    def predict(self, x: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Chart coordinates [Euclidean, ω] (n, D) and their covariance (n, D, D) at inputs x."""
        mean, cov = self.model.predict(x)
        ne = self.n_euclidean
        q = mean[:, ne:]
        chart = np.hstack([mean[:, :ne], log_map(q, self.base[None])])
        return chart, rotate_tangent_block(cov, transport_matrix(q, self.base[None]), ne)

    def to_pose(self, chart: ArrayLike) -> np.ndarray:
        """Poses (n, n_euclidean + 4) of chart coordinates (n, n_euclidean + 3)."""
        c = np.asarray(chart, dtype=float)
        return np.hstack([c[:, :self.n_euclidean], continuous(exp_map(c[:, self.n_euclidean:], self.base[None]))])
