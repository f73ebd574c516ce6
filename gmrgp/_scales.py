"""Default hyperparameter scales derived from the data: the one rule that makes the defaults unit-free.

A hyperparameter left at its default (None) is set relative to a scale of the data, never to an absolute number,
so demonstrations recorded in other units (metres or millimetres, seconds or samples) give the same model, scaled:

================================  ==========================================================================
lengthscale bounds                [Δ, 5 · extent]: Δ the sampling step (smallest distance between two distinct
                                  inputs), extent the diagonal of the inputs' bounding box (their range, for time)
initial lengthscale               the inputs' standard deviation (root mean of the per-input variances)
noise-variance bounds             [1e-6 · var(y_d), var(y_d)] for each output d
initial noise variance            1e-3 · var(y_d)
GMM regularisation R              1e-6 · diag(var(x_j)) for each feature j (GaussianMixture ``reg=None``)
variance floor                    in the three rows above, the var(·) of a constant column is replaced by
                                  1e-6 · the data's overall variance (the mean variance of its non-constant
                                  columns; when every column is constant, their mean square; 1 when all are
                                  zero): a constant column (planar demonstrations recorded in 3-D, every
                                  sample identical) gets a small positive regularisation and noise box instead
                                  of none; every other column keeps its own variance
================================  ==========================================================================

var and standard deviation are over all samples (every demonstration). GMRGP takes the initial values from its
GMR's mixture, whose overall mean and covariance equal the data's (plus R) after every EM iteration; the bounds
always come from the data given to ``fit``. With the letter B (time 0–2 s sampled every 0.01 s) the lengthscale
bounds are [0.01, 9.95] s, the former absolute defaults (0.01, 10).
"""

from __future__ import annotations

import numpy as np

from ._checks import FLAT_RTOL

#: lower lengthscale bound, in sampling steps
LENGTHSCALE_LOW = 1.0
#: upper lengthscale bound, in input extents
LENGTHSCALE_HIGH = 5.0
#: noise-variance bounds and initial value, as fractions of each output's variance
NOISE_LOW, NOISE_HIGH, NOISE_INIT = 1e-6, 1.0, 1e-3
#: GMM regularisation, as a fraction of each feature's variance
GMM_REG = 1e-6
#: floor of a column's variance in the defaults, as a fraction of the data's overall variance
VARIANCE_FLOOR = 1e-6


def _distinct(x: np.ndarray) -> np.ndarray:
    return np.unique(x, axis=0)


def lengthscale_bounds(x: np.ndarray, name: str = "x") -> tuple[float, float]:
    """(LENGTHSCALE_LOW · Δ, LENGTHSCALE_HIGH · extent) of inputs x (n, n_inputs); ValueError for one distinct input."""
    u = _distinct(x)
    if u.shape[0] < 2:
        raise ValueError(f"{name} holds a single distinct input: lengthscale bounds cannot be derived from it; "
                         "give lengthscale_bounds")
    if u.shape[1] == 1:
        step = float(np.diff(u[:, 0]).min())
    else:  # nearest distinct neighbour, over at most 2000 points (O(n²) memory otherwise)
        v = u[:: max(1, u.shape[0] // 2000)]
        d2 = np.sum((v[:, None, :] - v[None, :, :]) ** 2, axis=-1)
        d2[np.diag_indices_from(d2)] = np.inf
        step = float(np.sqrt(d2.min()))
    extent = float(np.linalg.norm(np.ptp(u, axis=0)))
    return LENGTHSCALE_LOW * step, LENGTHSCALE_HIGH * extent


def initial_lengthscale(input_cov: np.ndarray) -> float:
    """The inputs' standard deviation, sqrt(tr(Σ_x) / n_inputs), from their covariance (n_inputs, n_inputs)."""
    cov = np.atleast_2d(input_cov)
    return float(np.sqrt(np.trace(cov) / cov.shape[0]))


def floored_variances(a: np.ndarray) -> np.ndarray:
    """Variance of each column of ``a`` (n, k); a constant column's floored at VARIANCE_FLOOR times the data's
    overall variance.

    The overall variance is the mean variance of the non-constant columns; a column counts as constant when its
    variance is at most ``FLAT_RTOL`` times its mean squared (what rounding leaves of a constant, judged as
    :func:`gmrgp._checks.singular_covariances` judges it). When every column is constant (every sample identical) it
    is their mean square, and 1 when they are all zero. Only constant columns are floored: the others keep their
    variance exactly, however small, so the rule stays unit-free for them.
    """
    var = np.var(a, axis=0)
    square = np.square(np.mean(a, axis=0))
    live = var > FLAT_RTOL * square
    if live.any():
        overall = float(var[live].mean())
    else:
        overall = float(square.mean()) if square.any() else 1.0
    return np.where(live, var, np.maximum(var, VARIANCE_FLOOR * overall))


def output_variances(y: np.ndarray, name: str = "y") -> np.ndarray:
    """Variance of each output column (n_outputs,), floored (:func:`floored_variances`: positive even for a
    constant output, whose noise box then lies far below the other outputs' variances)."""
    return floored_variances(y)


def noise_bounds(var: np.ndarray) -> np.ndarray:
    """[NOISE_LOW, NOISE_HIGH] · var_d for each output: shape (n_outputs, 2)."""
    return np.column_stack([NOISE_LOW * var, NOISE_HIGH * var])


def initial_noise(var: np.ndarray) -> np.ndarray:
    """NOISE_INIT · var_d, shape (n_outputs,)."""
    return NOISE_INIT * np.asarray(var, dtype=float)


def gmm_regularisation(x: np.ndarray) -> np.ndarray:
    """GMM_REG · var(x_j) for each feature j, shape (n_features,), the variances floored (:func:`floored_variances`),
    so a constant feature gets a positive regularisation relative to the data's overall scale."""
    return GMM_REG * floored_variances(x)


def mixture_moments(weights: np.ndarray, means: np.ndarray, covs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Overall mean (d,) and covariance (d, d) of a Gaussian mixture (law of total covariance)."""
    mean = weights @ means
    second = np.einsum("c,cij->ij", weights, covs + means[:, :, None] * means[:, None, :])
    return mean, second - np.outer(mean, mean)
