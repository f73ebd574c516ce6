"""Probabilistic movement primitives (Paraschos et al., NeurIPS 2013), a baseline of the paper's appendix.

A trajectory is y_d(t) = φ(t)ᵀ w_d + ε with N normalised Gaussian basis functions φ of normalised time
z = (t − t₀) / (t₁ − t₀) over the demonstrations' time range. Each demonstration gives a weight vector by ridge
regression; the weight distribution N(μ_w, Σ_w) over all outputs together (full joint covariance across outputs and
time) is their sample mean and covariance, shrunk towards a multiple of the identity (:func:`shrunk_covariance`):
M demonstrations give a sample covariance of rank M − 1 in D N dimensions, which lets via-points move the trajectory
only within the span of the demonstrations' deviations (movement_primitives' ProMP, without shrinkage, is
``shrinkage=0``). Via-points condition the weight distribution (Gaussian conditioning of
w on y_v = H_v w + ε_v, with one covariance per via-point).

Weights are ordered output-major (w = [w_1; …; w_D], w_d ∈ R^N); predictions are time-major like every model here.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike
from scipy.linalg import cho_solve, solve_triangular

from .._checks import NotFittedError, as_points, choice, demo_list, float_array, integer, real
from .._deprecation import renamed_attribute, renamed_keywords
from .._engine.dense import repeated_input_count
from .._engine.linalg import cholesky, gaussian_log_likelihood, single_thread_blas
from .._engine.via import ViaPointModel, ViaPoints
from ..data.demos import time_input
from ..models.gmm import logsumexp

__all__ = ["ProMP", "shrunk_covariance", "ledoit_wolf_shrinkage"]


def _split_demos(x: np.ndarray, y: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """Stacked demonstrations: equal blocks when the inputs repeat, else split where time goes backwards."""
    m = repeated_input_count(x)
    if m > 1:
        n = x.shape[0] // m
        return [(x[i * n:(i + 1) * n], y[i * n:(i + 1) * n]) for i in range(m)]
    starts = np.r_[0, np.flatnonzero(np.diff(x[:, 0]) < 0) + 1, x.shape[0]]
    return [(x[a:b], y[a:b]) for a, b in itertools.pairwise(starts)]


def ledoit_wolf_shrinkage(samples: np.ndarray) -> float:
    """The Ledoit-Wolf intensity a in [0, 1] of the shrinkage towards (tr S / p) I (J. Multivariate Anal. 88, 2004).

    Parameters
    ----------
    samples : ndarray, shape (n_samples, p)

    Returns
    -------
    float
        a = min(b̄², d²) / d² with S = XᵀX / n of the centred samples X, m = tr S / p, d² = ‖S − m I‖²_F and
        b̄² = Σ_k ‖x_k x_kᵀ − S‖²_F / n² (1 when d² = 0: the samples are isotropic or identical).
    """
    x = samples - samples.mean(0)
    n, p = x.shape
    s = x.T @ x / n
    m = np.trace(s) / p
    d2 = float(((s - m * np.eye(p)) ** 2).sum())
    if not d2 > 0.0:
        return 1.0
    # Σ_k ‖x_k x_kᵀ − S‖²_F = Σ_k ‖x_k‖⁴ − n ‖S‖²_F (expanded: no (n, p, p) array)
    b2 = float(((x * x).sum(1) ** 2).sum() - n * (s * s).sum()) / n ** 2
    return min(max(b2, 0.0), d2) / d2


def shrunk_covariance(samples: np.ndarray, shrinkage: float | str = "ledoit-wolf") -> tuple[np.ndarray, float]:
    """Sample covariance of ``samples`` (n_samples, p), unbiased, shrunk: (1 − a) S + a (tr S / p) I.

    ``shrinkage`` is a in [0, 1] or 'ledoit-wolf' (:func:`ledoit_wolf_shrinkage`). Returns the covariance and a.
    """
    n, p = samples.shape
    dev = samples - samples.mean(0)
    cov = dev.T @ dev / max(n - 1, 1)
    cov = 0.5 * (cov + cov.T)
    a = ledoit_wolf_shrinkage(samples) if isinstance(shrinkage, str) else float(shrinkage)
    if a > 0.0:
        cov *= 1.0 - a
        cov[np.diag_indices(p)] += a * np.trace(dev.T @ dev / max(n - 1, 1)) / p
    return cov, a


class ProMP(ViaPointModel):
    """Probabilistic movement primitive with Gaussian basis functions in normalised time.

    Parameters
    ----------
    n_basis : int
        Number N of basis functions (centres evenly spaced on [0, 1] in normalised time).
    basis_std : float, optional
        Standard deviation of every basis function in normalised time; default the spacing of the centres.
    reg : float
        Ridge added to ΦᵀΦ in the per-demonstration regressions, to the diagonal of Σ_w, and floor of the fitted
        observation noise.
    shrinkage : float or {'ledoit-wolf'}
        Shrinkage a of the weights' sample covariance S towards (tr S / p) I: Σ_w = (1 − a) S + a (tr S / p) I + reg I.
        'ledoit-wolf' (default) estimates a from the weights (:func:`ledoit_wolf_shrinkage`); 0 is the plain sample
        covariance (the former behaviour, and movement_primitives'). With few demonstrations S has rank
        M − 1 < D N, and via-points away from the demonstrations' span bend the whole trajectory without it.

    Attributes
    ----------
    weight_mean_ : ndarray, shape (n_outputs * n_basis,)
    weight_cov_ : ndarray, shape (n_outputs * n_basis, n_outputs * n_basis)
        The weight distribution (conditioned on the via-points, if any).
    weights_ : ndarray, shape (n_demos, n_outputs * n_basis)
        The weights of every demonstration.
    shrinkage_ : float
        The shrinkage intensity a used for Σ_w.
    noise_variance_ : ndarray, shape (n_outputs,)
        Mean squared residual of the regressions (the default noise of via-points).
    time_range_ : (float, float)
        (t₀, t₁), the demonstrations' time range mapped to [0, 1].
    centres_, basis_std_ : ndarray, float
        Centres and standard deviation of the basis functions in normalised time (``width_`` is a deprecated alias
        of ``basis_std_``).
    x_via_, y_via_, via_variance_ : ndarray or None
        The via-points (duplicated inputs merged).
    """

    _input_name = "time"
    width_ = renamed_attribute("width_", "basis_std_")

    @renamed_keywords(width="basis_std")
    def __init__(self, n_basis: int = 20, basis_std: float | None = None, reg: float = 1e-6,
                 shrinkage: float | str = "ledoit-wolf"):
        self.n_basis = integer(n_basis, "n_basis", minimum=2)
        self.basis_std = None if basis_std is None else real(basis_std, "basis_std", low=0.0, low_open=True)
        self.reg = real(reg, "reg", low=0.0)
        self.shrinkage = (choice(shrinkage, "shrinkage", ("ledoit-wolf",)) if isinstance(shrinkage, str)
                          else real(shrinkage, "shrinkage", low=0.0, high=1.0))

    # ------------------------------------------------------------------ basis
    def _check_ready(self) -> None:
        if not hasattr(self, "weight_mean_"):
            raise NotFittedError("this ProMP is not fitted yet: call fit or fit_demos")

    @property
    def n_inputs(self) -> int:
        return 1

    @property
    def n_outputs(self) -> int:
        self._check_ready()
        return self.noise_variance_.size

    def _phi(self, t: np.ndarray) -> np.ndarray:
        t0, t1 = self.time_range_
        z = (t[:, 0] - t0) / (t1 - t0)
        log_b = -0.5 * ((z[:, None] - self.centres_[None]) / self.basis_std_) ** 2
        return np.exp(log_b - logsumexp(log_b, axis=1)[:, None])  # normalised: Σ_i φ_i(t) = 1

    def basis(self, x: ArrayLike) -> np.ndarray:
        """Normalised basis functions φ(t), shape (n_points, n_basis)."""
        self._check_ready()
        return self._phi(as_points(float_array(x, "x"), "x", 1, "time"))

    def _design(self, phi: np.ndarray) -> np.ndarray:
        """H with y.ravel() (time-major) = H w (output-major), shape (n D, D N)."""
        d = self.n_outputs
        n, nb = phi.shape
        return np.einsum("ni,de->ndei", phi, np.eye(d)).reshape(n * d, d * nb)

    # ------------------------------------------------------------------ fitting
    def fit(self, x: ArrayLike, y: ArrayLike) -> ProMP:
        """Fit the weight distribution to demonstrations stacked one after the other.

        Parameters
        ----------
        x : array-like, shape (n_points, 1)
            Time. Demonstrations sharing their inputs (as :func:`gmrgp.stack_demos` returns) are split into equal
            blocks; otherwise a new demonstration starts wherever time decreases.
        y : array-like, shape (n_points, n_outputs)

        Returns
        -------
        ProMP
            ``self``, fitted (any via-points are dropped).
        """
        x = as_points(float_array(x, "x"), "x", 1, "time")
        y = as_points(float_array(y, "y"), "y", None, "output dimensions")
        if x.shape[0] != y.shape[0]:
            raise ValueError(f"x has {x.shape[0]} rows but y has {y.shape[0]}")
        demos = _split_demos(x, y)
        if any(dx.shape[0] < 2 for dx, _ in demos):
            raise ValueError("every demonstration in x needs at least 2 points (time decreases between demos)")
        t0, t1 = float(x.min()), float(x.max())
        if not t1 > t0:
            raise ValueError("x spans no time: the demonstrations need at least two distinct times")
        self.time_range_ = (t0, t1)
        self.centres_ = np.linspace(0.0, 1.0, self.n_basis)
        self.basis_std_ = 1.0 / (self.n_basis - 1) if self.basis_std is None else self.basis_std
        d, nb = y.shape[1], self.n_basis
        weights, sq, count = [], np.zeros(d), 0
        with single_thread_blas():
            for dx, dy in demos:  # loop over demonstrations (short axis)
                phi = self._phi(dx)
                gram = phi.T @ phi + self.reg * np.eye(nb)
                w = np.linalg.solve(gram, phi.T @ dy)  # ridge regression, (N, D)
                sq += ((dy - phi @ w) ** 2).sum(0)
                count += dx.shape[0]
                weights.append(w.T.ravel())
        self.weights_ = np.array(weights)
        self.n_demos_ = len(demos)
        self.weight_mean_ = self.weights_.mean(0)
        cov, self.shrinkage_ = shrunk_covariance(self.weights_, self.shrinkage)
        self.weight_cov_ = cov + self.reg * np.eye(d * nb)
        self.noise_variance_ = np.maximum(sq / count, self.reg)
        self._prior_weights = (self.weight_mean_, self.weight_cov_)
        self.x_via_ = self.y_via_ = self.via_variance_ = None
        return self

    def fit_demos(self, demos: Sequence[ArrayLike], dt: float = 0.01) -> ProMP:
        """Fit to a list of demonstrations (any lengths), sample i (from 1) of each at time i · dt."""
        dt = real(dt, "dt", low=0.0, low_open=True)
        demos = demo_list(demos)
        x = np.vstack([time_input(a.shape[0], dt) for a in demos])
        return self.fit(x, np.vstack(demos))

    # ------------------------------------------------------------------ conditioning and prediction
    def _default_via_variance(self) -> np.ndarray:
        return self.noise_variance_

    def _via_scale(self) -> float:
        return float(np.diagonal(self._prior_weights[1]).max())

    def _conditioned(self, keep: np.ndarray, append: ViaPoints) -> ProMP:
        """The fitted weight distribution conditioned on all via-points: Gaussian conditioning of w on
        y_v = H_v w + ε_v (the held ones with ``keep``, then ``append``)."""
        via = append if self.via is None else self.via.take(keep).then(append)
        v, d = via.y.shape
        mean0, cov0 = self._prior_weights
        h = self._design(self._phi(via.x))
        with single_thread_blas():
            s = h @ cov0 @ h.T
            s.reshape(v, d, v, d)[np.arange(v), :, np.arange(v), :] += via.via_variance  # H Σ_w Hᵀ + blockdiag(Σ_v)
            chol = cholesky(0.5 * (s + s.T), "the via-point covariance of the ProMP",
                            "raise via_variance (the via-points' noise)")
            hs = h @ cov0  # H Σ_w
            gain = cho_solve((chol, True), hs, check_finite=False).T  # Σ_w Hᵀ S⁻¹
            mean = mean0 + gain @ (via.y.ravel() - h @ mean0)
            a = solve_triangular(chol, hs, lower=True, check_finite=False)
            cov = cov0 - a.T @ a  # Σ_w − Σ_w Hᵀ S⁻¹ H Σ_w
        return self._with_via(via, weight_mean_=mean, weight_cov_=0.5 * (cov + cov.T))

    def predict(
        self, x: ArrayLike, full_cov: bool = False, include_noise: bool = False
    ) -> tuple[np.ndarray, np.ndarray]:
        """Mean and covariance of the trajectory at x.

        Parameters
        ----------
        x : array-like, shape (n_points, 1)
        full_cov : bool
            False: marginal covariances (n_points, n_outputs, n_outputs); True: the joint covariance
            (n_points * n_outputs, n_points * n_outputs), time-major.
        include_noise : bool
            Add ``noise_variance_``.

        Returns
        -------
        mean : ndarray, shape (n_points, n_outputs)
        cov : ndarray, shape (n_points, n_outputs, n_outputs) or (n_points * n_outputs, n_points * n_outputs)
        """
        self._check_ready()
        phi = self._phi(as_points(float_array(x, "x"), "x", 1, "time"))
        n, nb = phi.shape
        d = self.n_outputs
        mean = phi @ self.weight_mean_.reshape(d, nb).T
        if full_cov:
            h = self._design(phi)
            cov = h @ self.weight_cov_ @ h.T
            if include_noise:
                cov[np.diag_indices(n * d)] += np.tile(self.noise_variance_, n)
        else:
            s4 = self.weight_cov_.reshape(d, nb, d, nb)
            cov = np.einsum("ni,diej,nj->nde", phi, s4, phi, optimize=True)
            if include_noise:
                cov += np.diag(self.noise_variance_)
        return mean, cov

    def log_marginal_likelihood(self, x: ArrayLike, y: ArrayLike) -> float:
        """Σ_m log N(y_m | H_m μ_w, H_m Σ_w H_mᵀ + I ⊗ Σ_y) of demonstrations stacked as in :meth:`fit`."""
        self._check_ready()
        x = as_points(float_array(x, "x"), "x", 1, "time")
        y = as_points(float_array(y, "y"), "y", self.n_outputs, "output dimensions")
        if x.shape[0] != y.shape[0]:
            raise ValueError(f"x has {x.shape[0]} rows but y has {y.shape[0]}")
        total = 0.0
        for dx, dy in _split_demos(x, y):
            mean, cov = self.predict(dx, full_cov=True, include_noise=True)
            total += gaussian_log_likelihood(cov, (dy - mean).ravel(), "the ProMP trajectory covariance", False)[0]
        return float(total)

    def __repr__(self) -> str:
        state = "unfitted" if not hasattr(self, "weight_mean_") else f"{self.n_demos_} demonstrations"
        if self.x_via_ is not None:
            state += f", {self.x_via_.shape[0]} via-points"
        return f"ProMP(n_basis={self.n_basis}, basis_std={self.basis_std!r}, shrinkage={self.shrinkage!r}, {state})"
