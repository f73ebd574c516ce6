"""Gaussian mixture model fitted by expectation-maximisation in log space."""

from __future__ import annotations

import warnings

import numpy as np
from numpy.typing import ArrayLike
from scipy.cluster.vq import kmeans2

from .. import _checks, _scales
from .._checks import NotFittedError, as_points, check_covariances, check_finite
from .._engine.linalg import IllConditionedError, single_thread_blas

__all__ = ["GaussianMixture", "log_gaussian", "logsumexp"]

_LOG_2PI = np.log(2.0 * np.pi)


def logsumexp(a: np.ndarray, axis: int = -1) -> np.ndarray:
    """log Σ exp(a) along ``axis``, stable for large magnitudes and for rows that are all −inf."""
    amax = np.max(a, axis=axis, keepdims=True)
    amax = np.where(np.isfinite(amax), amax, 0.0)
    out = np.log(np.sum(np.exp(a - amax), axis=axis, keepdims=True)) + amax
    return np.squeeze(out, axis=axis)


def log_gaussian(x: np.ndarray, means: np.ndarray, chols: np.ndarray) -> np.ndarray:
    """log N(x | μ_c, Σ_c) for every sample and component.

    Parameters
    ----------
    x : ndarray, shape (n_points, d)
    means : ndarray, shape (n_components, d)
    chols : ndarray, shape (n_components, d, d)
        Lower Cholesky factors of the covariances.

    Returns
    -------
    ndarray, shape (n_points, n_components)
    """
    n, d = x.shape
    if d == 1:  # one input: vectorised over components and samples at once
        sd = chols[:, 0, 0]
        z = (x - means[:, 0]) / sd
        return -0.5 * (z * z + _LOG_2PI) - np.log(sd)
    return _log_gaussian_from_inverse(x, means, _inverse_factors(chols), chols).T


def _inverse_factors(chols: np.ndarray) -> np.ndarray:
    """L_c⁻¹ of a stack of lower Cholesky factors (C, d, d): forward substitution row by row, vectorised over the
    components (d small: the features)."""
    d = chols.shape[-1]
    inv = np.zeros_like(chols)
    for i in range(d):  # row i of L⁻¹: (e_i − L[i, :i] L⁻¹[:i]) / L[i, i]
        inv[:, i, i] = 1.0
        if i:
            inv[:, i, :i] -= np.einsum("cj,cjk->ck", chols[:, i, :i], inv[:, :i, :i])
        inv[:, i, : i + 1] /= chols[:, i, i, None]
    return inv


def _log_gaussian_from_inverse(x: np.ndarray, means: np.ndarray, inv: np.ndarray, chols: np.ndarray) -> np.ndarray:
    """:func:`log_gaussian` (d >= 2), transposed (C, n), from the inverse factors L_c⁻¹: z = L_c⁻¹ (x − μ_c) for
    every component in one batched product instead of C triangular solves, the samples on the contiguous axis."""
    d = x.shape[1]
    z = inv @ (x.T[None, :, :] - means[:, :, None])  # (C, d, n)
    maha = np.einsum("cdn,cdn->cn", z, z)
    return -0.5 * (maha + d * _LOG_2PI) - np.log(np.diagonal(chols, axis1=1, axis2=2)).sum(1)[:, None]


def cholesky_stack(cov: np.ndarray, reg: float) -> np.ndarray:
    """Cholesky factors of a stack of covariances, adding jitter to any that is numerically singular."""
    try:
        return np.linalg.cholesky(cov)
    except np.linalg.LinAlgError:
        d = cov.shape[-1]
        out = np.empty_like(cov)
        for c, s in enumerate(cov):
            jitter = max(reg, 1e-12 * max(np.trace(s) / d, 1e-300))
            while True:
                try:
                    out[c] = np.linalg.cholesky(s + jitter * np.eye(d))
                    break
                except np.linalg.LinAlgError:
                    jitter *= 10.0
        return out


def log_penalty(chols: np.ndarray, reg: np.ndarray) -> np.ndarray:
    """−tr(R Σ_c⁻¹) / 2 of every component, R = diag(reg), from the Cholesky factors: shape (n_components,).

    tr(R Σ⁻¹) = Σ_j r_j ‖(L⁻¹)_{:, j}‖² with Σ = L Lᵀ. Zero when ``reg`` is zero.
    """
    if not np.any(reg):
        return np.zeros(chols.shape[0])
    return _penalty_from_inverse(_inverse_factors(chols), reg)


def _penalty_from_inverse(inv: np.ndarray, reg: np.ndarray) -> np.ndarray:
    """:func:`log_penalty` from the inverse factors L_c⁻¹ (C, d, d)."""
    return -0.5 * np.einsum("cij,cij,j->c", inv, inv, reg)


def _estep(x, log_weights, means, chols, penalty=None, reg=None):
    """Log-responsibilities (n, C) and the average objective per sample (1/n) Σ_i log Σ_c π_c N(x_i | μ_c, Σ_c) f_c,
    with the factors log f_c = ``penalty`` (C,) or :func:`log_penalty` of ``reg`` (computed from the same inverse
    factors as the densities); neither: the plain log-likelihood."""
    if x.shape[1] >= 2:  # (C, n): the reductions over the components go across rows
        inv = _inverse_factors(chols)
        joint = _log_gaussian_from_inverse(x, means, inv, chols)
        joint += log_weights[:, None]
        if reg is not None and np.any(reg):
            penalty = _penalty_from_inverse(inv, reg)
        if penalty is not None:
            joint += penalty[:, None]
        log_norm = logsumexp(joint, axis=0)
        return (joint - log_norm).T, float(log_norm.mean())
    joint = log_gaussian(x, means, chols) + log_weights
    if reg is not None:
        penalty = log_penalty(chols, reg)
    if penalty is not None:
        joint += penalty
    log_norm = logsumexp(joint, axis=1)
    return joint - log_norm[:, None], float(log_norm.mean())


def m_step(x: np.ndarray, log_resp: np.ndarray, reg: np.ndarray, prev_means: np.ndarray,
           prev_covs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The M-step (shared with :mod:`gmrgp.tp`): weights, means and covariances maximising the expected complete
    penalised log-likelihood.

    With the factor f_c = exp(−tr(R Σ_c⁻¹) / 2), R = diag(reg), the covariance part of component c is
    −N_c / 2 (log |Σ_c| + tr(Σ_c⁻¹ (S_c / N_c + R))), maximal at Σ_c = S_c / N_c + R; the means and weights are those
    of plain EM (f_c does not depend on them).

    A component that holds (almost) no sample keeps its previous mean and covariance with a vanishing weight,
    so it never produces NaN.
    """
    n, d = x.shape
    resp = np.exp(log_resp)
    nk = resp.sum(0)
    alive = nk > 10 * np.finfo(float).eps * n
    means = prev_means.copy()
    covs = prev_covs.copy()
    means[alive] = (resp[:, alive].T @ x) / nk[alive, None]
    diff = x.T[None, :, :] - means[alive][:, :, None]  # (alive, d, n): the samples on the contiguous axis
    weighted = resp.T[alive][:, None, :] * diff
    covs[alive] = weighted @ diff.transpose(0, 2, 1) / nk[alive, None, None] + np.diag(reg)  # S_c / N_c + R
    covs = 0.5 * (covs + np.swapaxes(covs, 1, 2))
    weights = np.maximum(nk, 0.0) / n
    return weights, means, covs


def params_from_labels(x: np.ndarray, labels: np.ndarray, n_components: int,
                       reg: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Initial weights (C,), means (C, d) and covariances (C, d, d) from hard labels (n,), each covariance + R.

    A cluster with too few points for a full covariance is averaged with the data's covariance; an empty one gets
    the data's mean and covariance. Shared with the task-parameterized mixture (:mod:`gmrgp.tp`).
    """
    d = x.shape[1]
    weights = np.empty(n_components)
    means = np.empty((n_components, d))
    covs = np.empty((n_components, d, d))
    global_cov = np.atleast_2d(np.cov(x.T)) + np.diag(reg)
    for c in range(n_components):
        members = x[labels == c]
        weights[c] = members.shape[0]
        if members.shape[0] == 0:
            means[c], covs[c] = x.mean(0), global_cov
        else:
            means[c] = members.mean(0)
            diff = members - means[c]
            covs[c] = diff.T @ diff / max(members.shape[0] - 1, 1) + np.diag(reg)
            if members.shape[0] <= d:  # too few points for a full covariance
                covs[c] = 0.5 * (covs[c] + global_cov)
    return weights / weights.sum(), means, covs


def kbins_labels(n_samples: int, n_demos: int, n_components: int) -> np.ndarray:
    """Component labels splitting each of ``n_demos`` equal-length demonstrations into equal time bins."""
    n_per_demo = n_samples // n_demos
    edges = np.round(np.linspace(0, n_per_demo, n_components + 1)).astype(int)
    per_demo = np.searchsorted(edges, np.arange(n_per_demo), side="right") - 1
    return np.tile(per_demo, n_demos)


def kmeans_labels(x: np.ndarray, n_components: int, rng: np.random.Generator, max_iter: int = 20) -> np.ndarray:
    """k-means++ seeding followed by ``max_iter`` Lloyd iterations (scipy's ``kmeans2``); returns the labels (n,).

    An empty cluster is allowed (the initialisation gives it the data's mean and covariance), so scipy's warning
    about it is silenced. Measured against the former hand-written loop on the letter B (1000 × 3, 6 clusters,
    20 seeds): same mean inertia at 20 iterations, in less time.
    """
    with warnings.catch_warnings(), np.errstate(invalid="ignore"):  # identical samples: k-means++ divides 0 by 0
        warnings.filterwarnings("ignore", message="One of the clusters is empty")
        try:
            _, labels = kmeans2(x, n_components, iter=max_iter, minit="++", rng=rng, check_finite=False)
        except TypeError:  # scipy < 1.15 calls the generator ``seed``
            _, labels = kmeans2(x, n_components, iter=max_iter, minit="++", seed=rng, check_finite=False)
    return labels


class GaussianMixture:
    """Gaussian mixture model with full covariances, fitted by EM.

    Parameters
    ----------
    n_components : int
        Number of Gaussians C.
    init : {"kbins", "kmeans"}
        Initialisation. "kbins" splits every demonstration into C equal time bins (needs ``n_demos`` in
        :meth:`fit` and equal-length demonstrations stacked one after the other); "kmeans" uses k-means++
        seeding and Lloyd iterations (``scipy.cluster.vq.kmeans2``) seeded from ``random_state``.
    reg : float or None
        The regularisation R added to every covariance (see Notes). None (default): R = 1e-6 · diag(var(X_j)),
        relative to each feature's variance (:mod:`gmrgp._scales`), so the mixture does not depend on the units of
        the data; a constant feature's variance is floored at 1e-6 times the data's overall variance (the mean
        variance of the non-constant features; their mean square when every feature is constant), so planar
        demonstrations recorded in 3-D, a constant input or identical samples fit, and GMR predicts the constant.
        A float: R = ``reg`` · I, >= 0, in the data's units (the former default was 1e-8). With ``reg=0`` on
        degenerate data (a constant column, linearly dependent columns) :meth:`fit` raises ``IllConditionedError``:
        raise ``reg``.
    tol : float
        EM stops when the average log-likelihood per sample gains less than ``tol``.
    max_iter, min_iter : int
        Iteration limits of EM.
    random_state : int, numpy Generator or None
        Seed for k-means++ and for :meth:`sample` when none is given there.

    Raises
    ------
    TypeError, ValueError
        An argument of the wrong type or value (the message names it).
    NotFittedError
        A method that needs the fitted parameters called before :meth:`fit` or :meth:`from_params`
        (see :attr:`is_fitted`, :meth:`check_fitted`).

    Attributes
    ----------
    weights_ : ndarray, shape (n_components,)
    means_ : ndarray, shape (n_components, n_features)
    covariances_ : ndarray, shape (n_components, n_features, n_features)
    reg_ : ndarray, shape (n_features,)
        The diagonal of R added to every covariance (see Notes).
    converged_ : bool
    n_iter_ : int
    log_likelihood_history_ : ndarray, shape (n_iter_ + 1,)
        The objective EM maximises, per sample, at the initial parameters and after every EM iteration (never
        decreasing): the penalised log-likelihood of Notes (the plain average log-likelihood when ``reg`` is 0).

    Notes
    -----
    EM maximises the penalised log-likelihood (1/n) Σ_i log Σ_c π_c N(x_i | μ_c, Σ_c) exp(−tr(R Σ_c⁻¹) / 2) with
    R = diag(``reg_``). Its exact M-step is Σ_c = S_c / N_c + R (S_c the responsibility-weighted scatter, N_c the
    responsibilities' sum), so the regularised covariance is a true maximiser and every EM iteration raises the
    recorded objective; the E-step's responsibilities carry the same factor. :meth:`score_samples`,
    :meth:`predict_proba` and :meth:`bic` are those of the plain mixture (without the factor).
    """

    def __init__(
        self,
        n_components: int,
        *,
        init: str = "kbins",
        reg: float | None = None,
        tol: float = 1e-5,
        max_iter: int = 100,
        min_iter: int = 5,
        random_state=None,
    ):
        n_components = _checks.integer(n_components, "n_components", minimum=1)
        _checks.choice(init, "init", ("kbins", "kmeans"))
        reg = None if reg is None else _checks.real(reg, "reg", low=0.0)
        tol = _checks.real(tol, "tol", low=0.0, low_open=True)
        max_iter = _checks.integer(max_iter, "max_iter", minimum=1)
        min_iter = _checks.integer(min_iter, "min_iter", minimum=0)
        if random_state is not None:
            _checks.random_state(random_state)  # a bad seed is reported here, not at fit time
        self.n_components = int(n_components)
        self.init = init
        self.reg = reg
        self.tol = float(tol)
        self.max_iter = int(max_iter)
        self.min_iter = int(min_iter)
        self.random_state = random_state

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_params(cls, weights: ArrayLike, means: ArrayLike, covariances: ArrayLike, *,
                    reg: float | None = None) -> GaussianMixture:
        """A mixture with the given parameters (no fitting).

        Parameters
        ----------
        weights : array-like, shape (n_components,)
            Non-negative, summing to one.
        means : array-like, shape (n_components, n_features)
        covariances : array-like, shape (n_components, n_features, n_features)
            Symmetric positive definite (judged relative to each matrix's scale).
        reg : float or None
            Stored as the model's ``reg`` (used only if the mixture is refitted).
        """
        weights = np.atleast_1d(_checks.float_array(weights, "weights"))
        means = _checks.float_array(means, "means")
        covariances = _checks.float_array(covariances, "covariances")
        n_components = weights.shape[0]
        if weights.ndim != 1:
            raise ValueError(f"weights must have shape (n_components,), got {weights.shape}")
        check_finite(weights, "weights")
        if (weights < 0).any() or not np.isclose(weights.sum(), 1.0, atol=1e-8):
            raise ValueError(f"weights must be non-negative and sum to 1, got sum {weights.sum():.6g}")
        if means.ndim != 2 or means.shape[0] != n_components:
            raise ValueError(f"means must have shape ({n_components}, n_features), got {means.shape}")
        check_finite(means, "means")
        d = means.shape[1]
        if covariances.shape != (n_components, d, d):
            raise ValueError(f"covariances must have shape ({n_components}, {d}, {d}), got {covariances.shape}")
        check_covariances(covariances, "covariances")
        gmm = cls(n_components, reg=reg)
        gmm._set_params(weights, means, covariances)
        gmm.converged_, gmm.n_iter_ = True, 0
        gmm.log_likelihood_history_ = np.empty(0)
        return gmm

    def _set_params(self, weights, means, covariances):
        self.weights_ = weights
        self.means_ = means
        self.covariances_ = covariances
        self._chols = cholesky_stack(covariances, self.reg or 0.0)
        with np.errstate(divide="ignore"):
            self._log_weights = np.log(weights)

    # ------------------------------------------------------------------ fitting
    def fit(self, X: ArrayLike, n_demos: int | None = None) -> GaussianMixture:
        """Fit by EM and return the fitted model.

        Parameters
        ----------
        X : array-like, shape (n_samples, n_features)
            With ``init="kbins"``: ``n_demos`` equal-length demonstrations stacked one after the other.
        n_demos : int, optional
            Number of demonstrations in ``X`` (k-bins only; default 1).

        Raises
        ------
        IllConditionedError
            A fitted covariance is singular relative to its scale (judged deterministically, the same on every
            CPU): the data are degenerate in some direction; raise ``reg``.
        """
        x = as_points(X, "X")
        n, d = x.shape
        if self.n_components > n:
            raise ValueError(f"n_components={self.n_components} is larger than the number of samples in X ({n})")
        if self.init == "kbins":
            n_demos = 1 if n_demos is None else _checks.integer(n_demos, "n_demos", minimum=1)
            if n % n_demos:
                raise ValueError(
                    f"X has {n} samples, which does not split into n_demos={n_demos} demonstrations of equal "
                    "length (k-bins needs equal lengths: resample them with gmrgp.resample_demos)"
                )
            if n // n_demos < self.n_components:
                raise ValueError(
                    f"each demonstration has {n // n_demos} samples, fewer than n_components={self.n_components}"
                )
            labels = kbins_labels(n, n_demos, self.n_components)
        else:
            labels = kmeans_labels(x, self.n_components, _checks.random_state(self.random_state))
        reg = self.reg_ = _scales.gmm_regularisation(x) if self.reg is None else np.full(d, self.reg)
        weights, means, covs = params_from_labels(x, labels, self.n_components, reg)
        self._set_params(weights, means, covs)

        self.converged_ = False
        with single_thread_blas():
            log_resp, ll = _estep(x, self._log_weights, self.means_, self._chols, reg=reg)
            history = [ll]
            for it in range(1, self.max_iter + 1):
                self._set_params(*m_step(x, log_resp, reg, self.means_, self.covariances_))
                log_resp, ll = _estep(x, self._log_weights, self.means_, self._chols, reg=reg)
                history.append(ll)
                if it >= self.min_iter and abs(history[-1] - history[-2]) < self.tol:
                    self.converged_ = True
                    break
        self.n_iter_ = it
        self.log_likelihood_history_ = np.asarray(history)
        try:
            self._check_degenerate()
        except IllConditionedError:
            for name in ("reg_", "weights_", "means_", "covariances_", "converged_", "n_iter_",
                         "log_likelihood_history_", "_chols", "_log_weights"):
                delattr(self, name)  # a failed fit leaves the mixture unfitted, not holding singular parameters
            raise
        if not self.converged_:
            warnings.warn(
                f"EM did not converge in {self.max_iter} iterations (last gain "
                f"{history[-1] - history[-2]:.3g} > tol={self.tol}); raise max_iter or tol",
                RuntimeWarning,
                stacklevel=2,
            )
        return self

    def _check_degenerate(self) -> None:
        """Raise when a fitted covariance is singular relative to its scale (e.g. a constant column, reg=0).

        Judged from the eigenvalues of each covariance scaled to unit diagonal (:func:`_checks.singular_covariances`),
        so the answer is the same on every CPU; GMR would otherwise fail later on a factorisation.
        """
        bad = _checks.singular_covariances(self.covariances_, self.means_)  # all: GMR factorises every one
        if bad.size:
            c = int(bad[0])
            diag = np.diag(self.covariances_[c])
            flat = np.flatnonzero(~(diag > _checks.FLAT_RTOL * np.square(self.means_[c]))).tolist()
            what = (f"dimension(s) {flat} of X have (almost) no variance in it, e.g. a constant column"
                    if flat else "some dimensions of X are (almost) linearly dependent in it")
            raise IllConditionedError(
                f"the covariance of component {c} (of {self.n_components}; {bad.size} singular) is singular relative "
                f"to its scale: {what}; raise reg (now {self.reg}; R = {self.reg_.tolist()}) or "
                "remove the degenerate dimensions"
            )

    # ------------------------------------------------------------------ evaluation
    @property
    def is_fitted(self) -> bool:
        """True once :meth:`fit` or :meth:`from_params` has given the mixture its parameters."""
        return hasattr(self, "means_")

    def check_fitted(self) -> None:
        """Raise :class:`NotFittedError` unless the mixture is fitted."""
        if not self.is_fitted:
            raise NotFittedError("this GaussianMixture is not fitted yet: call fit or use from_params")

    @property
    def n_features(self) -> int:
        self.check_fitted()
        return self.means_.shape[1]

    def score_samples(self, X: ArrayLike) -> np.ndarray:
        """log p(x) of each sample, shape (n_samples,)."""
        self.check_fitted()
        x = as_points(X, "X", self.n_features, "features")
        return logsumexp(log_gaussian(x, self.means_, self._chols) + self._log_weights, axis=1)

    def score(self, X: ArrayLike) -> float:
        """Average log-likelihood per sample."""
        return float(self.score_samples(X).mean())

    def predict_proba(self, X: ArrayLike) -> np.ndarray:
        """Posterior probability of each component for each sample, shape (n_samples, n_components)."""
        self.check_fitted()
        x = as_points(X, "X", self.n_features, "features")
        return np.exp(_estep(x, self._log_weights, self.means_, self._chols)[0])

    def n_parameters(self) -> int:
        d = self.n_features
        return (self.n_components - 1) + self.n_components * (d + d * (d + 1) // 2)

    def bic(self, X: ArrayLike) -> float:
        """Bayesian information criterion on X (lower is better)."""
        x = as_points(X, "X", self.n_features, "features")
        return float(-2.0 * self.score_samples(x).sum() + self.n_parameters() * np.log(x.shape[0]))

    def sample(self, n_samples: int, random_state=None) -> np.ndarray:
        """Draw samples, shape (n_samples, n_features)."""
        self.check_fitted()
        n_samples = _checks.integer(n_samples, "n_samples", minimum=0)
        rng = _checks.random_state(self.random_state if random_state is None else random_state)
        labels = rng.choice(self.n_components, size=n_samples, p=self.weights_ / self.weights_.sum())
        z = rng.standard_normal((n_samples, self.n_features))
        return self.means_[labels] + np.einsum("nij,nj->ni", self._chols[labels], z)

    def __repr__(self) -> str:
        return f"GaussianMixture(n_components={self.n_components}, init={self.init!r}, reg={self.reg!r})"
