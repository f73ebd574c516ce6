"""Gaussian mixture model fitted by expectation-maximisation in log space."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from .. import _checks, _scales
from .._checks import FittedCheck, as_points, check_covariances, check_finite
from .._deprecation import warn_deprecated
from .._engine import em
from .._engine.em import (  # noqa: F401  (the mixture's building blocks: importable from here as before)
    cholesky_stack,
    kbins_labels,
    kmeans_labels,
    log_gaussian,
    log_penalty,
    logsumexp,
    params_from_labels,
)
from .._engine.linalg import IllConditionedError

__all__ = ["GaussianMixture"]

#: the attributes a fit sets (besides :data:`gmrgp._engine.em.RECORDED`)
_FITTED = ("reg_", "weights_", "means_", "covariances_", "_chols", "_log_weights")

class GaussianMixture(FittedCheck):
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
        n_components, reg, tol, max_iter, min_iter = em.check_settings(n_components, reg, tol, max_iter, min_iter)
        _checks.choice(init, "init", ("kbins", "kmeans"))
        if random_state is not None:
            _checks.random_state(random_state)  # a bad seed is reported here, not at fit time
        self.n_components = n_components
        self.init = init
        self.reg = reg
        self.tol = tol
        self.max_iter = max_iter
        self.min_iter = min_iter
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
        self._log_weights = em.log_weights(weights)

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
        labels = self._labels(x, n_demos)
        reg = _scales.gmm_regularisation(x) if self.reg is None else np.full(x.shape[1], self.reg)
        jitter = self.reg or 0.0

        def factored(weights, means, covs):  # the parameters with the factors the E-step needs
            return weights, means, covs, cholesky_stack(covs, jitter), em.log_weights(weights)

        run = em.run(lambda p: em.gaussian_e_step(x, p[4], p[1], p[3], reg=reg),
                     lambda log_resp, p: factored(*em.gaussian_m_step(x, log_resp, reg, p[1], p[2])),
                     factored(*params_from_labels(x, labels, self.n_components, reg)),
                     tol=self.tol, max_iter=self.max_iter, min_iter=self.min_iter)

        def install(params):
            self.reg_ = reg
            self.weights_, self.means_, self.covariances_, self._chols, self._log_weights = params
            self._check_degenerate()  # a failed fit leaves the mixture unfitted, not holding singular parameters

        em.finish(self, run, _FITTED, install, tol=self.tol)
        return self

    def _labels(self, x: np.ndarray, n_demos: int | None) -> np.ndarray:
        """The initial hard labels of the samples (``init``), after the checks of X against the settings."""
        n = x.shape[0]
        if self.n_components > n:
            raise ValueError(f"n_components={self.n_components} is larger than the number of samples in X ({n})")
        if self.init != "kbins":
            return kmeans_labels(x, self.n_components, _checks.random_state(self.random_state))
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
        return kbins_labels(n, n_demos, self.n_components)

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
        return np.exp(em.gaussian_e_step(x, self._log_weights, self.means_, self._chols)[0])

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


def __getattr__(name: str):
    if name == "m_step":  # the M-step moved to the EM core with the other mixtures' steps
        warn_deprecated("gmrgp.models.gmm.m_step", "gmrgp._engine.em.gaussian_m_step (internal)")
        return em.gaussian_m_step
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
