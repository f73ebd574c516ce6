"""Small dense linear-algebra helpers shared by the models (Cholesky with a remedy, Gaussian likelihoods,
Euclidean distances)."""

from __future__ import annotations

import numpy as np
from scipy.linalg import cho_solve, lapack


class IllConditionedError(ValueError):
    """A kernel matrix could not be factorised; the message says which and how to fix it."""


#: a pivot of the Cholesky factorisation whose square is at most this fraction of its diagonal entry is a rounded
#: zero: the matrix is singular (e.g. two exact observations of one point), whatever the CPU's rounding gave
PIVOT_RTOL = 1e-12


def cholesky(a: np.ndarray, what: str, remedy: str = "raise noise_variance") -> np.ndarray:
    """Lower Cholesky factor of a symmetric positive-definite matrix, with an actionable error.

    Besides LAPACK's own failure (a non-positive pivot), a pivot L_kk with L_kk² <= :data:`PIVOT_RTOL` · A_kk is
    rejected: it is what rounding leaves of an exactly singular matrix, and succeeding on it would depend on the CPU.
    """
    c, info = lapack.dpotrf(a, lower=1, clean=1, overwrite_a=0)
    if info == 0:
        pivots = np.diagonal(c)
        small = np.flatnonzero(pivots * pivots <= PIVOT_RTOL * np.diagonal(a))
        info = int(small[0]) + 1 if small.size else 0
    if info != 0:
        raise IllConditionedError(
            f"{what} of size {a.shape[0]} is not numerically positive definite "
            f"(Cholesky failed at pivot {info}); {remedy}"
        )
    return c


def cho_inverse(chol: np.ndarray) -> np.ndarray:
    """Inverse of A = L Lᵀ from its lower Cholesky factor L (symmetric, full)."""
    inv, info = lapack.dpotri(chol, lower=1)
    if info != 0:  # pragma: no cover - dpotri only fails on a singular factor
        raise IllConditionedError("matrix inverse from its Cholesky factor failed; raise noise_variance")
    return np.tril(inv) + np.tril(inv, -1).T


def gaussian_log_likelihood(
    cov: np.ndarray, resid: np.ndarray, what: str = "kernel matrix", need_inverse: bool = True
) -> tuple[float, np.ndarray | None, np.ndarray | None]:
    """log N(resid | 0, cov) and the matrix W = α αᵀ − cov⁻¹ that gives its gradients.

    d log N / dθ = ½ tr(W dcov/dθ) (Rasmussen & Williams, eq. 5.9).

    Returns
    -------
    value : float
    alpha : ndarray, shape (n,) — cov⁻¹ resid
    w : ndarray, shape (n, n) or None when ``need_inverse`` is false
    """
    chol = cholesky(cov, what)
    alpha = cho_solve((chol, True), resid, check_finite=False)
    n = resid.shape[0]
    value = -0.5 * resid @ alpha - np.log(np.diag(chol)).sum() - 0.5 * n * np.log(2.0 * np.pi)
    if not need_inverse:
        return float(value), alpha, None
    w = np.outer(alpha, alpha)
    w -= cho_inverse(chol)
    return float(value), alpha, w


_BLAS_CONTROLLER: list = []  # one threadpoolctl controller, made on first use (when numpy and scipy are loaded)


def single_thread_blas():
    """Context manager limiting BLAS to one thread (threadpoolctl when installed, else a no-op).

    Small dense problems run many times faster on one thread than on two competing ones. The libraries are
    inspected once per process: a fresh ``threadpool_limits`` scans them on every call, about 30 times the cost
    of reusing one controller (``examples/bench_gmrgp.py``).
    """
    if not _BLAS_CONTROLLER:
        try:
            from threadpoolctl import ThreadpoolController
        except ImportError:  # pragma: no cover - threadpoolctl is optional
            _BLAS_CONTROLLER.append(None)
        else:
            _BLAS_CONTROLLER.append(ThreadpoolController())
    controller = _BLAS_CONTROLLER[0]
    if controller is None:  # pragma: no cover - threadpoolctl is optional
        from contextlib import nullcontext

        return nullcontext()
    return controller.limit(limits=1, user_api="blas")


def distance(x: np.ndarray, x2: np.ndarray) -> np.ndarray:
    """Euclidean distances between the rows of x (n, d) and x2 (m, d), shape (n, m)."""
    if x.shape[1] == 1:
        return np.abs(x - x2.T)
    sq = (x * x).sum(1)[:, None] + (x2 * x2).sum(1)[None, :] - 2.0 * x @ x2.T
    return np.sqrt(np.maximum(sq, 0.0))
