"""EM for Gaussian mixtures (private): the one skeleton under every mixture of gmrgp.

:class:`gmrgp.GaussianMixture`, the task-parameterized mixture (:mod:`gmrgp.frames.tp`), the pose mixture
(:mod:`gmrgp.pose.gmm`) and the task-parameterized pose mixture (:mod:`gmrgp.frames.tp_pose_gmm`) are fitted by
the same loop, stopped by the same test and finished by the same rule; each supplies its own sufficient statistics:

- the start, from hard labels (:func:`kbins_labels` / :func:`kmeans_labels`): :func:`moments_from_labels` takes each
  cluster's location and deviations from the model (:func:`params_from_labels` for Euclidean data);
- the E-step: the model's log π_c + log p(z_i | c) + log f_c, normalised by :func:`normalise`;
- the M-step: :func:`responsibility_sums` (N_c and the components that hold samples), the model's locations and
  scatter, :func:`mixture_weights` and :func:`symmetrised` (:func:`gaussian_m_step` for Euclidean data);
- :func:`run`: the iterations (initial objective, then M-step / E-step until the gain is below ``tol`` after
  ``min_iter`` iterations, or ``max_iter``), returning an :class:`EMRun`;
- :func:`finish`: the fitted attributes installed and checked; a failed check (a singular covariance) leaves the
  model unfitted, holding none of the run's attributes, and EM that did not converge warns.

The Gaussian densities and the penalty f_c = exp(−tr(R Σ_c⁻¹) / 2) that all of them evaluate are here too.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.cluster.vq import kmeans2

from .. import _checks
from .linalg import single_thread_blas

__all__ = ["logsumexp", "log_gaussian", "inverse_factors", "log_gaussian_from_inverse", "cholesky_stack",
           "log_penalty", "penalty_from_inverse", "log_weights", "kbins_labels", "kmeans_labels",
           "moments_from_labels", "params_from_labels", "normalise", "responsibility_sums", "mixture_weights",
           "symmetrised", "gaussian_m_step", "gaussian_e_step", "EMRun", "run", "finish", "check_settings",
           "RECORDED"]

_LOG_2PI = np.log(2.0 * np.pi)

#: the attributes :func:`finish` records from a run on every model
RECORDED = ("converged_", "n_iter_", "log_likelihood_history_")


# ---------------------------------------------------------------------------------------------- densities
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
    d = x.shape[1]
    if d == 1:  # one input: vectorised over components and samples at once
        sd = chols[:, 0, 0]
        z = (x - means[:, 0]) / sd
        return -0.5 * (z * z + _LOG_2PI) - np.log(sd)
    return log_gaussian_from_inverse(x, means, inverse_factors(chols), chols).T


def inverse_factors(chols: np.ndarray) -> np.ndarray:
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


def log_gaussian_from_inverse(x: np.ndarray, means: np.ndarray, inv: np.ndarray, chols: np.ndarray) -> np.ndarray:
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
    return penalty_from_inverse(inverse_factors(chols), reg)


def penalty_from_inverse(inv: np.ndarray, reg: np.ndarray) -> np.ndarray:
    """:func:`log_penalty` from the inverse factors L_c⁻¹ (C, d, d)."""
    return -0.5 * np.einsum("cij,cij,j->c", inv, inv, reg)


def log_weights(weights: np.ndarray) -> np.ndarray:
    """log π_c (−inf for a weight of 0, without a warning)."""
    with np.errstate(divide="ignore"):
        return np.log(weights)


# ---------------------------------------------------------------------------------------------- the start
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


def moments_from_labels(labels: np.ndarray, n_components: int, reg: np.ndarray,
                        cluster: Callable[[np.ndarray], tuple[Any, np.ndarray]], overall: Any,
                        overall_cov: np.ndarray) -> tuple[np.ndarray, list, np.ndarray]:
    """Initial weights (C,), locations (a list of C) and covariances (C, d, d) from hard labels (n,), each + R.

    ``cluster(mask)`` gives the location of the samples ``mask`` selects and their deviations from it (m, d) (for
    Euclidean data the mean and the differences; for poses the tangent vectors at the cluster's mean); the
    covariance is their scatter / (m − 1). A cluster with too few points for a full covariance is averaged with the
    data's covariance ``overall_cov`` + R; an empty one gets ``overall`` and that covariance.
    """
    d = reg.size
    weights = np.empty(n_components)
    locations = []
    covs = np.empty((n_components, d, d))
    global_cov = overall_cov + np.diag(reg)
    for c in range(n_components):
        mask = labels == c
        count = int(np.count_nonzero(mask))
        weights[c] = count
        if count == 0:
            locations.append(overall)
            covs[c] = global_cov
            continue
        location, dev = cluster(mask)
        locations.append(location)
        covs[c] = dev.T @ dev / max(count - 1, 1) + np.diag(reg)
        if count <= d:  # too few points for a full covariance
            covs[c] = 0.5 * (covs[c] + global_cov)
    return weights / weights.sum(), locations, covs


def params_from_labels(x: np.ndarray, labels: np.ndarray, n_components: int,
                       reg: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`moments_from_labels` of Euclidean data x (n, d): weights (C,), means (C, d), covariances (C, d, d)."""

    def cluster(mask):
        members = x[mask]
        mean = members.mean(0)
        return mean, members - mean

    weights, means, covs = moments_from_labels(labels, n_components, reg, cluster, x.mean(0),
                                               np.atleast_2d(np.cov(x.T)))
    return weights, np.array(means).reshape(n_components, x.shape[1]), covs


# ---------------------------------------------------------------------------------------------- the steps
def normalise(joint: np.ndarray, axis: int = 1) -> tuple[np.ndarray, float]:
    """Log-responsibilities (n, C) and the objective per sample (1/n) Σ_i log Σ_c exp(joint_ic) from the joint log
    terms, the components on ``axis`` (1: joint is (n, C); 0: (C, n), the reductions across rows)."""
    log_norm = logsumexp(joint, axis=axis)
    if axis == 0:
        return (joint - log_norm).T, float(log_norm.mean())
    return joint - log_norm[:, None], float(log_norm.mean())


def gaussian_e_step(x, log_weights, means, chols, penalty=None, reg=None):
    """The E-step of a Euclidean mixture: :func:`normalise` of log π_c + log N(x_i | μ_c, Σ_c) + log f_c, with the
    factors log f_c = ``penalty`` (C,) or :func:`log_penalty` of ``reg`` (computed from the same inverse factors as
    the densities); neither: the plain log-likelihood."""
    if x.shape[1] >= 2:  # (C, n): the reductions over the components go across rows
        inv = inverse_factors(chols)
        joint = log_gaussian_from_inverse(x, means, inv, chols)
        joint += log_weights[:, None]
        if reg is not None and np.any(reg):
            penalty = penalty_from_inverse(inv, reg)
        if penalty is not None:
            joint += penalty[:, None]
        return normalise(joint, axis=0)
    joint = log_gaussian(x, means, chols) + log_weights
    if reg is not None:
        penalty = log_penalty(chols, reg)
    if penalty is not None:
        joint += penalty
    return normalise(joint, axis=1)


def responsibility_sums(log_resp: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The responsibilities (n, C), their sums N_c (C,) and the components that hold samples (N_c above rounding):
    a component that holds none keeps its previous parameters with a vanishing weight, so it never produces NaN."""
    resp = np.exp(log_resp)
    nk = resp.sum(0)
    return resp, nk, nk > 10 * np.finfo(float).eps * log_resp.shape[0]


def mixture_weights(nk: np.ndarray, n: int) -> np.ndarray:
    """The M-step's weights π_c = N_c / n."""
    return np.maximum(nk, 0.0) / n


def symmetrised(covs: np.ndarray) -> np.ndarray:
    """(Σ + Σᵀ) / 2 of a stack of matrices."""
    return 0.5 * (covs + np.swapaxes(covs, -1, -2))


def gaussian_m_step(x: np.ndarray, log_resp: np.ndarray, reg: np.ndarray, prev_means: np.ndarray,
                    prev_covs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The M-step of a Euclidean mixture: weights, means and covariances maximising the expected complete
    penalised log-likelihood.

    With the factor f_c = exp(−tr(R Σ_c⁻¹) / 2), R = diag(reg), the covariance part of component c is
    −N_c / 2 (log |Σ_c| + tr(Σ_c⁻¹ (S_c / N_c + R))), maximal at Σ_c = S_c / N_c + R; the means and weights are those
    of plain EM (f_c does not depend on them).
    """
    resp, nk, alive = responsibility_sums(log_resp)
    means = prev_means.copy()
    covs = prev_covs.copy()
    means[alive] = (resp[:, alive].T @ x) / nk[alive, None]
    diff = x.T[None, :, :] - means[alive][:, :, None]  # (alive, d, n): the samples on the contiguous axis
    weighted = resp.T[alive][:, None, :] * diff
    covs[alive] = weighted @ diff.transpose(0, 2, 1) / nk[alive, None, None] + np.diag(reg)  # S_c / N_c + R
    return mixture_weights(nk, x.shape[0]), means, symmetrised(covs)


# ---------------------------------------------------------------------------------------------- the loop
@dataclass(frozen=True)
class EMRun:
    """What :func:`run` returns: the last parameters, the objective per sample at the start and after every
    iteration, the number of iterations and whether the gain fell below the tolerance."""

    params: Any
    history: np.ndarray
    n_iter: int
    converged: bool

    @property
    def last_gain(self) -> float:
        return float(self.history[-1] - self.history[-2]) if self.history.size > 1 else float("nan")


def run(e_step: Callable[[Any], tuple[np.ndarray, float]], m_step: Callable[[np.ndarray, Any], Any], start: Any, *,
        tol: float, max_iter: int, min_iter: int) -> EMRun:
    """EM from the parameters ``start``: ``e_step(params) -> (log_resp, objective)``, ``m_step(log_resp, params)
    -> params``; stops after ``min_iter`` iterations once the objective gains less than ``tol``, or at
    ``max_iter`` (BLAS on one thread: the matrices are small)."""
    params, converged, it = start, False, 0
    with single_thread_blas():
        log_resp, objective = e_step(params)
        history = [objective]
        for it in range(1, max_iter + 1):
            params = m_step(log_resp, params)
            log_resp, objective = e_step(params)
            history.append(objective)
            if it >= min_iter and abs(history[-1] - history[-2]) < tol:
                converged = True
                break
    return EMRun(params, np.asarray(history), it, converged)


def finish(model: Any, em: EMRun, fitted: Sequence[str], install: Callable[[Any], None], *, tol: float,
           stacklevel: int = 3) -> None:
    """Record ``em`` on ``model`` (:data:`RECORDED`) and ``install(em.params)`` its fitted attributes (which checks
    them and raises, e.g. :class:`~gmrgp.IllConditionedError` on a singular covariance).

    Whatever ``install`` raises leaves the model unfitted: none of ``fitted`` nor of :data:`RECORDED` remains (not
    those of an earlier fit either: they were about to be replaced). EM that did not converge warns
    (RuntimeWarning; ``stacklevel`` counts from here: the default names the line that called ``fit``).
    """
    try:
        model.converged_, model.n_iter_, model.log_likelihood_history_ = em.converged, em.n_iter, em.history
        install(em.params)
    except BaseException:
        for name in (*fitted, *RECORDED):
            model.__dict__.pop(name, None)
        raise
    if not em.converged:
        warnings.warn(f"EM did not converge in {em.n_iter} iterations (last gain {em.last_gain:.3g} > tol={tol}); "
                      "raise max_iter or tol", RuntimeWarning, stacklevel=stacklevel)


def check_settings(n_components, reg, tol, max_iter, min_iter) -> tuple[int, float | None, float, int, int]:
    """The EM settings every mixture takes, checked (each named in its error) and as plain numbers, equal to the
    values given: (n_components, reg, tol, max_iter, min_iter)."""
    return (int(_checks.integer(n_components, "n_components", minimum=1)),
            None if reg is None else _checks.real(reg, "reg", low=0.0),
            float(_checks.real(tol, "tol", low=0.0, low_open=True)),
            int(_checks.integer(max_iter, "max_iter", minimum=1)),
            int(_checks.integer(min_iter, "min_iter", minimum=0)))
