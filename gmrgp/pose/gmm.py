"""The pose GMM on R^d × S³: EM with each component's covariance in the tangent space at its mean.

See :mod:`gmrgp.pose` for the geometry and the conventions.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from .. import _checks, _scales
from .._checks import FittedCheck, as_points, float_array
from .._engine import em
from .._engine.em import cholesky_stack, kbins_labels, log_gaussian, log_penalty
from .._engine.linalg import IllConditionedError
from ..models.gmm import GaussianMixture
from .manifolds import (
    check_unit_quaternions,
    exp_map,
    frechet_mean,
    log_map,
)

__all__ = ["PoseGMM", "pose_log", "pose_exp"]  # also pose_log_densities, pose_m_step, pose_start: the pose mixtures' EM


def pose_log(z: np.ndarray, base: np.ndarray, n_euclidean: int) -> np.ndarray:
    """Tangent vectors of points z (..., n_euclidean + 4) at ``base`` (same shape, broadcast): shape
    (..., n_euclidean + 3), [Euclidean difference, rotation vector Log_base(q)]."""
    e = z[..., :n_euclidean] - base[..., :n_euclidean]
    return np.concatenate([e, log_map(z[..., n_euclidean:], base[..., n_euclidean:])], axis=-1)


def pose_exp(u: np.ndarray, base: np.ndarray, n_euclidean: int) -> np.ndarray:
    """Points Exp_base(u) (..., n_euclidean + 4) of tangent vectors u (..., n_euclidean + 3) at ``base``."""
    e = base[..., :n_euclidean] + u[..., :n_euclidean]
    return np.concatenate([e, exp_map(u[..., n_euclidean:], base[..., n_euclidean:])], axis=-1)


def check_pose_rows(y, name: str, n_cols: int | None, orientation: bool, n_rows: int | None = None) -> np.ndarray:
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
#: the attributes a fit sets (besides :data:`gmrgp._engine.em.RECORDED`)
_FITTED = ("reg_", "mixture_", "orientations_")


def pose_log_densities(xe: np.ndarray, q: np.ndarray, means_e: np.ndarray, bases: np.ndarray, chols: np.ndarray,
                       reg: np.ndarray) -> np.ndarray:
    """log N(Log_μℓ(z_i) | 0, Σ_ℓ) + log f_ℓ of every sample and component, shape (n, C): the tangent Gaussians at
    the components' means (Calinon 2020, eq. 10) with the penalty of :func:`gmrgp._engine.em.log_penalty`.

    xe (n, d) Euclidean columns, q (n, 4) quaternions; means_e (C, d), bases (C, 4), chols (C, d + 3, d + 3) the
    Cholesky factors of the tangent covariances; reg (d + 3,). The E-step of :class:`PoseGMM` and of every mixture
    built of pose Gaussians (the task-parameterized one, :mod:`gmrgp.frames.tp_pose_gmm`).
    """
    zero = np.zeros((1, chols.shape[1]))
    out = np.empty((xe.shape[0], bases.shape[0]))
    for k in range(bases.shape[0]):  # loop over components, vectorised over samples
        u = np.hstack([xe - means_e[k], log_map(q, bases[k])])  # Log_μℓ(z), Calinon 2020 eq. 10
        out[:, k] = log_gaussian(u, zero, chols[k:k + 1])[:, 0]
    out += log_penalty(chols, reg)
    return out


def _pose_estep(xe, q, weights, means_e, bases, covs, reg, jitter):
    """Log-responsibilities (n, C) and the mean penalised log-likelihood of the tangent Gaussians."""
    joint = pose_log_densities(xe, q, means_e, bases, cholesky_stack(covs, jitter), reg)
    joint += em.log_weights(weights)
    return em.normalise(joint)


def pose_m_step(xe: np.ndarray, q: np.ndarray, resp: np.ndarray, nk: np.ndarray, alive: np.ndarray, reg: np.ndarray,
                means_e: np.ndarray, bases: np.ndarray,
                covs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The manifold M-step of pose Gaussians given the responsibilities (n, C), their sums N_c and the components
    that hold samples (:func:`gmrgp._engine.em.responsibility_sums`): the Euclidean means, the base quaternions
    (weighted Fréchet means, Calinon 2020 eq. 7, from the previous bases) and the tangent scatter at them + R; a
    component that holds no sample unchanged. Returns new (means_e, bases, covs)."""
    means_e, bases, covs = means_e.copy(), bases.copy(), covs.copy()
    for k in np.flatnonzero(alive):
        means_e[k] = resp[:, k] @ xe / nk[k]
        bases[k] = frechet_mean(q, resp[:, k], start=bases[k])  # weighted Fréchet mean, Calinon 2020 eq. 7
        u = np.hstack([xe - means_e[k], log_map(q, bases[k])])
        covs[k] = (resp[:, k, None] * u).T @ u / nk[k] + np.diag(reg)
    return means_e, bases, em.symmetrised(covs)


def _pose_mstep(xe, q, log_resp, reg, means_e, bases, covs):
    """The weights, the Euclidean means, the base quaternions (weighted Fréchet means) and the tangent scatter at
    them + R, a component that holds no sample unchanged."""
    resp, nk, alive = em.responsibility_sums(log_resp)
    return (em.mixture_weights(nk, xe.shape[0]),) + pose_m_step(xe, q, resp, nk, alive, reg, means_e, bases, covs)


def pose_regularisation(tangent: np.ndarray, reg: float | None, n_inputs: int) -> np.ndarray:
    """The tangent regularisation of :class:`PoseGMM` (``reg`` of its docstring) from the data's tangent vectors
    (n, d + 3) at their mean pose: ``reg`` · 1, or, for None, 1e-6 times each input's variance and the mean variance
    of the Euclidean outputs and of the rotation vectors on their blocks."""
    d = tangent.shape[1]
    if reg is not None:
        return np.full(d, reg)
    var = np.var(tangent, axis=0)
    ni, ne = n_inputs, d - 3
    out = _scales.GMM_REG * var
    out[ni:ne] = _scales.GMM_REG * var[ni:ne].mean() if ne > ni else out[ni:ne]
    out[ne:] = _scales.GMM_REG * var[ne:].mean()
    return out


def pose_start(xe: np.ndarray, q: np.ndarray, labels: np.ndarray, n_components: int,
               reg: np.ndarray | None, n_inputs: int, reg_setting: float | None = None):
    """The start of pose EM from hard labels (:func:`gmrgp._engine.em.moments_from_labels`): each cluster's mean
    pose and its samples' tangent scatter there. ``reg``: the regularisation, or None for
    :func:`pose_regularisation` of the data (``reg_setting``, ``n_inputs``). Returns (weights, means_e, bases, covs),
    reg."""
    centre = frechet_mean(q)
    tangent_all = np.hstack([xe - xe.mean(0), log_map(q, centre)])
    if reg is None:
        reg = pose_regularisation(tangent_all, reg_setting, n_inputs)

    def cluster(mask):  # a cluster's mean pose and its samples' tangent vectors there
        mean_e, base = xe[mask].mean(0), frechet_mean(q[mask])
        return (mean_e, base), np.hstack([xe[mask] - mean_e, log_map(q[mask], base)])

    weights, locations, covs = em.moments_from_labels(labels, n_components, reg, cluster, (xe.mean(0), centre),
                                                      np.cov(tangent_all.T))
    return (weights, np.stack([m for m, _ in locations]), np.stack([b for _, b in locations]), covs), reg


class PoseGMM(FittedCheck):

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

    _fitted_by = "mixture_"

    def __init__(self, n_components: int, *, n_inputs: int = 1, orientation: bool = True, reg: float | None = None,
                 tol: float = 1e-5, max_iter: int = 100, min_iter: int = 5):
        n_components, reg, tol, max_iter, min_iter = em.check_settings(n_components, reg, tol, max_iter, min_iter)
        n_inputs = _checks.integer(n_inputs, "n_inputs", minimum=1)
        if not isinstance(orientation, (bool, np.bool_)):
            raise TypeError(f"orientation must be a bool, got {type(orientation).__name__}")
        self.n_components, self.n_inputs, self.orientation = n_components, n_inputs, orientation
        self.reg, self.tol, self.max_iter, self.min_iter = reg, tol, max_iter, min_iter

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
    def n_euclidean(self) -> int:
        """Number of Euclidean columns (inputs included) of a data row."""
        self.check_fitted()
        return self.mixture_.n_features - (3 if self.orientation else 0)

    @property
    def n_features(self) -> int:
        """Number of columns of a data row (a quaternion counts 4)."""
        return self.n_euclidean + (4 if self.orientation else 0)

    # ------------------------------------------------------------------ fitting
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
                                  min_iter=self.min_iter)
            try:
                gmm.fit(X, n_demos)
            except IllConditionedError:  # unfitted, as GaussianMixture is (em.finish)
                for name in (*_FITTED, *em.RECORDED):
                    self.__dict__.pop(name, None)
                raise
            self.mixture_, self.orientations_, self.reg_ = gmm, None, gmm.reg_
            self.converged_, self.n_iter_, self.log_likelihood_history_ = (gmm.converged_, gmm.n_iter_,
                                                                          gmm.log_likelihood_history_)
            return self
        z = check_pose_rows(X, "X", None, True)
        n, c = z.shape[0], self.n_components
        ne = z.shape[1] - 4
        if ne < self.n_inputs:
            raise ValueError(f"X has {z.shape[1]} columns: fewer than n_inputs={self.n_inputs} plus a quaternion")
        n_demos = 1 if n_demos is None else _checks.integer(n_demos, "n_demos", minimum=1)
        if n % n_demos or n // n_demos < c:
            raise ValueError(f"X has {n} samples, which does not split into n_demos={n_demos} demonstrations of equal "
                             f"length of at least n_components={c} samples")
        xe, q = z[:, :ne], z[:, ne:]
        start, reg = pose_start(xe, q, kbins_labels(n, n_demos, c), c, None, self.n_inputs, self.reg)
        jitter = self.reg or 0.0
        run = em.run(lambda p: _pose_estep(xe, q, *p, reg, jitter), lambda r, p: _pose_mstep(xe, q, r, reg, *p[1:]),
                     start, tol=self.tol, max_iter=self.max_iter, min_iter=self.min_iter)

        def install(params):
            weights, means_e, bases, covs = params
            bad = _checks.singular_covariances(covs)
            if bad.size:
                raise IllConditionedError(f"the tangent covariance of component {int(bad[0])} is singular relative to "
                                          f"its scale: raise reg (now {self.reg})")
            means = np.hstack([means_e, np.zeros((c, 3))])
            self.mixture_ = GaussianMixture.from_params(weights, means, em.symmetrised(covs), reg=self.reg)
            self.mixture_.reg_ = self.reg_ = reg
            self.orientations_ = bases

        em.finish(self, run, _FITTED, install, tol=self.tol)
        return self

    def __repr__(self) -> str:
        return f"PoseGMM(n_components={self.n_components}, n_inputs={self.n_inputs}, orientation={self.orientation})"


# ---------------------------------------------------------------------------------------------- GMR
