"""Kernelized movement primitives (Huang, Rozo, Silvério & Caldwell, IJRR 2019), a baseline of the paper's appendix.

A reference database {x_n, μ_n, Σ_n}, n = 1..N, comes from a GMR at the reference inputs x_ref. With the block
kernel matrix K = [k(x_i, x_j) I_D] and Σ = blockdiag(Σ_1, …, Σ_N), KMP predicts (Huang et al. 2019, Sec. 3.1 and
3.2, mean and covariance of the KMP prediction; their Algorithm 1):

    E[ξ(x*)] = k* (K + λ Σ)⁻¹ μ                                      (mean, regularisation λ)
    D[ξ(x*)] = N / λ_c · (k(x*, x*) I − k* (K + λ_c Σ)⁻¹ k*ᵀ)         (covariance, regularisation λ_c)

with k* = [k(x*, x_1) I_D, …, k(x*, x_N) I_D]. Via-points (desired points with a small covariance) are inserted into
the reference database, replacing a reference point at (nearly) the same input (Huang et al. 2019, Sec. 4.1,
"trajectory modulation"); N then counts the points of the updated database.

Checked against the authors' public code (Huang's robInfLib-matlab: the mean with λ, the covariance with λ_c and
the factor N / λ_c, insertion by replacing a reference point at the via-point's time, else appending; they replace
within a fixed 5e-4 s, here within half the reference spacing, which is unit-free). Their time-driven KMP also
models the velocity ([ξ, ξ̇] with a derivative kernel); this one models the outputs only. Two consequences of the
formulas, tested in ``tests/test_baselines.py``:

- the variance at a via-point of covariance Σ_v is at most N Σ_v (N / λ_c times a GP posterior at a point observed
  with noise λ_c Σ_v), and equal to it within 1–2 % when Σ_v is small (1e-6 as Huang et al., 1e-4 as the figures),
  whatever the GMR: it depends on GMR's variability only when Σ_v is of the order of GMR's covariance;
- the mean is a regression on the reference with noise λ Σ_n, so a small λ holds the reference tightly and a
  via-point changes the mean only near it (0.18 s wide at half height on the letter B with λ = 1e-2 and a Matérn
  5/2 of 0.3 s); with Huang et al.'s λ = 1 (RBF, ℓ = 1/√12 s) the change spans about 0.5 s, with ℓ = 1 s the letter.

KMP has no likelihood and no joint covariance over several inputs: its hyperparameters (λ, λ_c, the kernel) are set by
hand, and it predicts marginal distributions only, so it offers neither ``fit``, ``log_marginal_likelihood`` nor
``sample``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike
from scipy.linalg import cho_solve, solve_triangular

from .._checks import as_points, float_array, real
from .._deprecation import renamed_keywords
from .._derived import Derived
from .._engine.linalg import cholesky, distance, single_thread_blas
from .._engine.via import X_RTOL, ViaPointModel, ViaPoints
from ..kernels import Kernel, make_kernel
from ..models.gmr import GMR

__all__ = ["KMP"]


def _reference_inputs(x_ref: ArrayLike, n_inputs: int) -> np.ndarray:
    """``x_ref`` checked: distinct finite rows (n_ref, n_inputs)."""
    x_ref = as_points(float_array(x_ref, "x_ref"), "x_ref", n_inputs, "input dimensions")
    if np.unique(x_ref, axis=0).shape[0] != x_ref.shape[0]:
        raise ValueError("x_ref has repeated rows: give distinct reference inputs")
    return x_ref


class KMP(Derived, ViaPointModel):
    """Kernelized movement primitive with a GMR reference trajectory.

    Parameters
    ----------
    gmr : GMR
        Gives the reference means μ_n and covariances Σ_n at ``x_ref``.
    x_ref : array-like, shape (n_ref, n_inputs)
        Reference inputs (e.g. a time grid over the demonstrations).
    lambda_mean : float
        λ, regularisation of the mean prediction (small: the mean follows the reference closely).
    lambda_cov : float
        λ_c, regularisation of the covariance prediction (it also scales it by N / λ_c).
    kernel : str or Kernel
        Scalar kernel k, 'matern52' (default), 'matern32' or 'rbf' built with ``lengthscale``, or a Kernel.
    lengthscale : float
        Lengthscale of the named kernel (in input units; Huang et al. use an RBF of lengthscale ≈ 0.3 s for 2 s
        demonstrations).

    Attributes
    ----------
    kernel_ : Kernel
        The scalar kernel built from ``kernel`` and ``lengthscale``.
    x_ref_ : ndarray, shape (n_ref, n_inputs)
        The checked reference inputs.
    x_db_, mean_db_, cov_db_ : ndarray, shapes (N, n_inputs), (N, n_outputs), (N, n_outputs, n_outputs)
        The (updated) reference database.
    x_via_, y_via_, via_variance_ : ndarray or None
        The via-points (duplicated inputs merged).

    Notes
    -----
    The constructor only checks and stores its arguments (as given); the reference database and its factors are
    computed on first use.
    """

    _joint = False  # marginal predictions only

    def __init__(
        self,
        gmr: GMR,
        x_ref: ArrayLike,
        lambda_mean: float = 1.0,
        lambda_cov: float = 60.0,
        kernel: str | Kernel = "matern52",
        lengthscale: float = 0.3,
    ):
        if not isinstance(gmr, GMR):
            raise TypeError(f"gmr must be a GMR, got {type(gmr).__name__}")
        real(lambda_mean, "lambda_mean", low=0.0, low_open=True)  # validated here, used on first use
        real(lambda_cov, "lambda_cov", low=0.0, low_open=True)
        make_kernel(kernel, real(lengthscale, "lengthscale", low=0.0, low_open=True))
        _reference_inputs(x_ref, gmr.n_inputs)
        self.gmr = gmr
        self.x_ref, self.lambda_mean, self.lambda_cov = x_ref, lambda_mean, lambda_cov
        self.kernel, self.lengthscale = kernel, lengthscale

    _derived_names = frozenset({"kernel_", "x_ref_", "x_db_", "mean_db_", "cov_db_", "_alpha", "_linv_t",
                                "_lambda_mean", "_lambda_cov"})

    def _derive(self) -> None:
        """The reference database (the GMR at ``x_ref``) and its factors, on first use."""
        self.kernel_ = make_kernel(self.kernel, real(self.lengthscale, "lengthscale"))
        self._lambda_mean, self._lambda_cov = real(self.lambda_mean, "lambda_mean"), real(self.lambda_cov, "lambda_cov")
        self.x_ref_ = _reference_inputs(self.x_ref, self.gmr.n_inputs)
        mean, cov = self.gmr.predict(self.x_ref_)
        self.x_db_, self.mean_db_, self.cov_db_ = self.x_ref_, mean, cov
        self._factorise()

    def _block_matrix(self, lam: float) -> np.ndarray:
        """K + λ Σ, time-major (N D, N D)."""
        n, d = self.mean_db_.shape
        k = self.kernel_(self.x_db_)
        a = np.kron(k, np.eye(d))
        a.reshape(n, d, n, d)[np.arange(n), :, np.arange(n), :] += lam * self.cov_db_
        return a

    def _factorise(self) -> None:
        remedy = "raise lambda_mean / lambda_cov, the via_variance of the via-points, or remove duplicated via-points"
        with single_thread_blas():
            chol_m = cholesky(self._block_matrix(self._lambda_mean), "the KMP matrix K + λΣ", remedy)
            self._alpha = cho_solve((chol_m, True), self.mean_db_.ravel(), check_finite=False).reshape(
                self.mean_db_.shape)  # (K + λΣ)⁻¹ μ
            chol_c = cholesky(self._block_matrix(self._lambda_cov), "the KMP matrix K + λ_c Σ", remedy)
            n = self.x_db_.shape[0] * self.n_outputs
            self._linv_t = solve_triangular(chol_c, np.eye(n), lower=True, check_finite=False).T  # L⁻ᵀ

    def predict(self, x: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """KMP mean and covariance at x (marginal).

        Parameters
        ----------
        x : array-like, shape (n_points, n_inputs)
            Query inputs; each is predicted on its own (KMP has no joint distribution).

        Returns
        -------
        mean : ndarray, shape (n_points, n_outputs)
            k* (K + λΣ)⁻¹ μ.
        cov : ndarray, shape (n_points, n_outputs, n_outputs)
            N/λ_c (k** − k* (K + λ_c Σ)⁻¹ k*ᵀ), symmetrised.
        """
        x = as_points(float_array(x, "x"), "x", self.n_inputs, "input dimensions")
        n_db, d = self.mean_db_.shape
        with single_thread_blas():
            ks = self.kernel_(x, self.x_db_)  # k(x*, x_n), (n, N)
            mean = ks @ self._alpha  # k* (K + λΣ)⁻¹ μ
            # b[i, d, :] = (k*(x_i) ⊗ I)[d, :] L⁻ᵀ, so b bᵀ = k* (K + λ_c Σ)⁻¹ k*ᵀ
            b = (ks @ self._linv_t.reshape(n_db, d * n_db * d)).reshape(x.shape[0], d, n_db * d)
            k0 = self.kernel_.from_distance(np.zeros((1, 1)))[0, 0]
            # N/λ_c (k** − k*(K + λ_c Σ)⁻¹ k*ᵀ)
            cov = (n_db / self._lambda_cov) * (k0 * np.eye(d) - b @ b.transpose(0, 2, 1))
        return mean, 0.5 * (cov + cov.transpose(0, 2, 1))

    def _via_scale(self) -> float:
        return float(np.diagonal(self.cov_db_, axis1=1, axis2=2).max())

    @renamed_keywords(noise_variance="via_variance")
    def condition(
        self,
        x_via: ArrayLike,
        y_via: ArrayLike,
        via_variance: ArrayLike | None = None,
        replace_radius: float | None = None,
    ) -> KMP:
        """A new KMP whose reference database holds the via-points (desired points with a small covariance).

        Rule (Huang et al. 2019, Sec. 4.1): a via-point replaces the nearest database point when their inputs are
        closer than ``replace_radius`` (or equal); otherwise it is appended. The default radius is half the smallest
        spacing of the reference inputs, so a via-point inside the reference range takes the place of its nearest
        reference point (the kernel matrix stays well conditioned) and one outside is appended.

        Parameters
        ----------
        x_via : array-like, shape (n_via, n_inputs)
        y_via : array-like, shape (n_via, n_outputs)
        via_variance : None, float, array-like of shape (n_via,) or (n_via, n_outputs, n_outputs)
            (Formerly ``noise_variance``, deprecated.) Covariance of the desired points in the database; None (the
            default rule of KMP, which has no observation noise) makes them exact. Huang et al. use 1e-6.
        replace_radius : float, optional
        """
        if replace_radius is None:
            r = distance(self.x_ref_, self.x_ref_)
            r[np.diag_indices_from(r)] = np.inf
            replace_radius = 0.5 * float(r.min()) if self.x_ref_.shape[0] > 1 else 0.0
        else:
            replace_radius = real(replace_radius, "replace_radius", low=0.0)
        keep, append = self._plan(self._checked_via(x_via, y_via, via_variance))
        return self._conditioned(keep, append, replace_radius)

    def _conditioned(self, keep: np.ndarray, append: ViaPoints, replace_radius: float = 0.0) -> KMP:
        """Insert the via-points ``append`` into the database (held via-points merged with a new one included)."""
        x_db, mean_db, cov_db = self.x_db_.copy(), self.mean_db_.copy(), self.cov_db_.copy()
        same = X_RTOL * max(1.0, float(np.abs(x_db).max()), float(np.abs(append.x).max()))
        for v in range(len(append)):  # loop over via-points (short axis)
            dist = distance(append.x[v:v + 1], x_db)[0]
            j = int(np.argmin(dist))
            if dist[j] < replace_radius or dist[j] <= same:
                x_db[j], mean_db[j], cov_db[j] = append.x[v], append.y[v], append.via_variance[v]
            else:
                x_db = np.vstack([x_db, append.x[v:v + 1]])
                mean_db = np.vstack([mean_db, append.y[v:v + 1]])
                cov_db = np.concatenate([cov_db, append.via_variance[v:v + 1]])
        via = append if self.via is None else self.via.take(keep).then(append)
        new = self._with_via(via, x_db_=x_db, mean_db_=mean_db, cov_db_=cov_db)
        new._factorise()
        return new

    def __repr__(self) -> str:
        via = "" if self.x_via_ is None else f", {self.x_via_.shape[0]} via-points"
        return (f"KMP({self.kernel_!r}, lambda_mean={self._lambda_mean:g}, lambda_cov={self._lambda_cov:g}, "
                f"N={self.x_db_.shape[0]}{via})")
