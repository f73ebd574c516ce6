"""Gaussian mixture regression: the conditional of a GMM on z = [x, y] given x."""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

from .._checks import as_points, float_array, integer, single_time
from .._deprecation import renamed_attribute
from .._derived import Derived, forwarded
from .gmm import GaussianMixture, log_gaussian, logsumexp

__all__ = ["GMR"]


def input_indices(in_dims: int | Sequence[int], d: int) -> np.ndarray:
    """The checked indices of the input dimensions of a d-D mixture, from ``in_dims`` as :class:`GMR` takes it."""
    if isinstance(in_dims, (str, bytes)) or (np.ndim(in_dims) == 0 and not isinstance(in_dims, numbers.Real)):
        raise TypeError(f"in_dims must be an integer or a sequence of integers, got {in_dims!r}")
    given = in_dims
    if np.ndim(in_dims) == 0:
        in_dims = list(range(integer(in_dims, "in_dims", minimum=1)))
    flat = np.asarray(in_dims, dtype=object).ravel().tolist()
    in_idx = np.array([integer(i, f"in_dims[{k}]") for k, i in enumerate(flat)], dtype=int)
    if in_idx.size == 0 or in_idx.size >= d or len(set(in_idx.tolist())) != in_idx.size:
        raise ValueError(
            f"in_dims must name between 1 and {d - 1} distinct dimensions of the {d}-D mixture, got {given}"
        )
    if (in_idx < 0).any() or (in_idx >= d).any():
        raise ValueError(f"in_dims must lie in [0, {d - 1}], got {in_idx.tolist()}")
    return in_idx


class GMR(Derived):
    """Gaussian mixture regression of the output dimensions on the input dimensions of a GMM.

    Parameters
    ----------
    gmm : GaussianMixture
        A fitted mixture on the joint [input, output] space.
    in_dims : int or sequence of int
        Indices of the input dimensions (an int ``k`` means the first ``k`` dimensions). The other dimensions,
        in their order, are the outputs. Kept as given; the indices are ``in_dims_``.

    Attributes
    ----------
    in_dims_, out_dims_ : ndarray of int
        Indices of the input and output dimensions (``out_dims`` is a deprecated alias of ``out_dims_``).
    conditional_covariances_ : ndarray, shape (n_components, n_outputs, n_outputs)
        Σ̂_ℓ = Σ_ℓ^Y − Σ_ℓ^YX (Σ_ℓ^X)⁻¹ Σ_ℓ^XY.
    mean_coefficients_ : ndarray, shape (n_outputs, 2 n_components) or None
        With one input, [μ^Y | Σ^YX (Σ^X)⁻¹], so that ŷ(t) = A [h; h ∘ (t − μ^X)] (eq. 2); None otherwise.

    Notes
    -----
    The constructor only checks and stores its arguments; the conditional terms (the attributes above) are computed from
    the mixture on first use (a mixture refitted afterwards needs a new GMR).
    """

    def __init__(self, gmm: GaussianMixture, in_dims: int | Sequence[int] = 1):
        if not isinstance(gmm, GaussianMixture):
            raise TypeError(f"gmm must be a GaussianMixture, got {type(gmm).__name__}")
        gmm.check_fitted()
        input_indices(in_dims, gmm.n_features)  # validated here, used from the first prediction on
        self.gmm = gmm
        self.in_dims = in_dims

    _derived_names = frozenset({
        "in_dims_", "out_dims_", "_mean_x", "_mean_y", "_chol_x", "_gain", "conditional_covariances_",
        "_log_weights", "_mean_y_t", "_inv_sd_half", "_mean_coef_t", "mean_coefficients_", "_log_norm", "_point"})

    def _derive(self) -> None:
        """The conditional terms of the mixture (eqs. 2–3), computed once, on first use."""
        gmm = self.gmm
        d = gmm.n_features
        self.in_dims_ = i = input_indices(self.in_dims, d)
        self.out_dims_ = o = np.setdiff1d(np.arange(d), i)
        cov = gmm.covariances_
        cov_x = cov[:, i][:, :, i]
        cov_yx = cov[:, o][:, :, i]
        self._mean_x = gmm.means_[:, i]
        self._mean_y = gmm.means_[:, o]
        self._chol_x = np.linalg.cholesky(cov_x)
        self._gain = np.linalg.solve(cov_x, np.swapaxes(cov_yx, 1, 2)).swapaxes(1, 2)  # Σ^YX (Σ^X)⁻¹
        cond = cov[:, o][:, :, o] - self._gain @ np.swapaxes(cov_yx, 1, 2)
        self.conditional_covariances_ = 0.5 * (cond + np.swapaxes(cond, 1, 2))
        with np.errstate(divide="ignore"):
            self._log_weights = np.log(gmm.weights_)
        self._mean_y_t = np.ascontiguousarray(self._mean_y.T)  # (D, C)
        sd = self._chol_x[:, 0, 0]
        self._inv_sd_half = (math.sqrt(0.5) / sd)[:, None]  # 1 / (√2 σ^X), (C, 1), used when there is one input
        self._mean_coef_t = np.hstack([self._mean_y_t, self._gain[:, :, 0].T]) if i.size == 1 else None
        self.mean_coefficients_ = self._mean_coef_t
        self._log_norm = (self._log_weights - np.log(sd) - 0.5 * np.log(2.0 * np.pi))[:, None]
        self._point = None  # per-component floats of the one-point path, built on first use

    out_dims = renamed_attribute("out_dims", "out_dims_")

    n_components = forwarded("gmm.n_components", "Number of components of the mixture.")
    n_inputs = forwarded("in_dims_.size", "Number of input dimensions.")
    n_outputs = forwarded("out_dims_.size", "Number of output dimensions.")

    def _inputs(self, x: ArrayLike, name: str = "x") -> np.ndarray:
        return as_points(float_array(x, name), name, self.n_inputs, "input dimensions")

    # ------------------------------------------------------------------ pure computations on checked inputs
    # Internally the long axis (points) is last and contiguous: h is (C, N), component means (C, D, N).
    def _joint_t(self, x: np.ndarray, dev: np.ndarray | None = None) -> np.ndarray:
        """log π_ℓ N(x | μ^X_ℓ, Σ^X_ℓ), shape (C, N); with one input, ``dev`` (C, N) receives x − μ^X_ℓ."""
        if self.n_inputs == 1:  # the common case (time input): a handful of vectorised operations
            dev = np.subtract(x[:, 0], self._mean_x, out=dev)
            joint = dev * self._inv_sd_half  # (x − μ^X) / (√2 σ^X)
            np.square(joint, out=joint)
            return np.subtract(self._log_norm, joint, out=joint)
        return (log_gaussian(x, self._mean_x, self._chol_x) + self._log_weights).T

    @staticmethod
    def _normalise(joint: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """h_ℓ from the log joints (C, N), in log space; ``joint`` is overwritten."""
        joint -= joint.max(axis=0)
        e = np.exp(joint, out=joint if out is None else out)  # never 0/0: the largest term of a column is 1
        e /= e.sum(axis=0)
        return e

    def _resp_t(self, x: np.ndarray) -> np.ndarray:
        """h_ℓ(x) (eq. 3), normalised in log space, shape (n_components, n_points)."""
        return self._normalise(self._joint_t(x))

    def point_terms(self, t: float) -> tuple[list[float], list[float]]:
        """h_ℓ(t) and t − μ^X_ℓ at one time t of a one-input GMR, as Python floats (eq. 3).

        For one-point fast paths (``t`` is a checked finite float): no numpy overhead.
        """
        if self._point is None:
            self._point = list(zip(self._mean_x[:, 0].tolist(), self._inv_sd_half[:, 0].tolist(),
                                   self._log_norm[:, 0].tolist()))
        joint, u = [], []
        for mu, inv_sd_half, log_norm in self._point:
            dt = t - mu
            u.append(dt)
            joint.append(log_norm - (dt * inv_sd_half) ** 2)  # log π_ℓ N(t | μ^X_ℓ, Σ^X_ℓ)
        top = max(joint)
        e = [math.exp(j - top) for j in joint]
        norm = 1.0 / sum(e)
        return [ei * norm for ei in e], u

    def _log_resp(self, x: np.ndarray) -> np.ndarray:
        joint = log_gaussian(x, self._mean_x, self._chol_x) + self._log_weights
        return joint - logsumexp(joint, axis=1)[:, None]

    def _component_means_t(self, x: np.ndarray) -> np.ndarray:
        """ŷ_ℓ(x) = μ^Y_ℓ + Σ^YX_ℓ (Σ^X_ℓ)⁻¹ (x − μ^X_ℓ) (eq. 2), shape (n_components, n_outputs, n_points)."""
        if self.n_inputs == 1:
            out = (x[:, 0] - self._mean_x)[:, None, :] * self._gain[:, :, :1]
        else:
            out = np.einsum("cdi,cin->cdn", self._gain, x.T[None] - self._mean_x[:, :, None])
        out += self._mean_y[:, :, None]
        return out

    def _terms_t(self, x: np.ndarray):
        """h (C, N), component means (C, D, N) and the GMR mean Σ_ℓ h_ℓ ŷ_ℓ (D, N) (eq. 2)."""
        h = self._resp_t(x)
        means = self._component_means_t(x)
        mean = (h[:, None, :] * means).sum(axis=0)
        return h, means, mean

    def mean_terms(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """h_ℓ(x) (C, N) and the GMR mean ŷ(x) (D, N), points last, without forming the component means (eq. 2).

        For callers that have checked x (a finite float array (n_points, n_inputs)), e.g. the GMR-based GP.
        """
        if self.n_inputs == 1:  # Σ_ℓ h_ℓ μ^Y_ℓ + Σ_ℓ (Σ^YX (Σ^X)⁻¹)_ℓ h_ℓ (x − μ^X_ℓ): one product with [h; h ∘ dev]
            c = self.n_components
            z = np.empty((2 * c, x.shape[0]))
            h = self._normalise(self._joint_t(x, dev=z[c:]), out=z[:c])
            z[c:] *= h
            return h, self._mean_coef_t @ z
        h = self._resp_t(x)
        return h, (h[:, None, :] * self._component_means_t(x)).sum(axis=0)

    # ------------------------------------------------------------------ public API
    def log_responsibilities(self, x: ArrayLike) -> np.ndarray:
        """log h_ℓ(x), shape (n_points, n_components); finite far from the data."""
        return self._log_resp(self._inputs(x))

    def responsibilities(self, x: ArrayLike) -> np.ndarray:
        """h_ℓ(x), shape (n_points, n_components); each row sums to one."""
        return self._resp_t(self._inputs(x)).T

    def component_means(self, x: ArrayLike) -> np.ndarray:
        """Per-component conditional means ŷ_ℓ(x), shape (n_points, n_components, n_outputs)."""
        return self._component_means_t(self._inputs(x)).transpose(2, 0, 1)

    def predict_mean(self, x: ArrayLike) -> np.ndarray:
        """GMR mean ŷ(x) = Σ_ℓ h_ℓ(x) ŷ_ℓ(x), shape (n_points, n_outputs)."""
        return self.mean_terms(self._inputs(x))[1].T

    def predict(self, x: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """GMR mean and covariance (law of total covariance).

        Parameters
        ----------
        x : array-like, shape (n_points, n_inputs)

        Returns
        -------
        mean : ndarray, shape (n_points, n_outputs)
            ŷ(x) = Σ_ℓ h_ℓ(x) ŷ_ℓ(x) (eq. 2).
        cov : ndarray, shape (n_points, n_outputs, n_outputs)
            Σ_ℓ h_ℓ (Σ̂_ℓ + ŷ_ℓ ŷ_ℓᵀ) − ŷ ŷᵀ.
        """
        t = single_time(x) if self.n_inputs == 1 else None  # None: the checked path below
        if t is not None:  # one time: floats beat numpy's per-call overhead
            h, u = self.point_terms(t)
            h = np.array(h)
            means = self._mean_y + self._gain[:, :, 0] * np.array(u)[:, None]  # ŷ_ℓ(t), (C, D)
            mean = h @ means
            dev = means - mean
            cov = self.conditional_covariances_.T @ h + (dev.T * h) @ dev  # law of total covariance
            return mean[None], cov[None]
        h, means, mean = self._terms_t(self._inputs(x))
        d = self.n_outputs
        cov = self.conditional_covariances_.reshape(-1, d * d).T @ h  # Σ_ℓ h_ℓ Σ̂_ℓ, (D², N)
        dev = means - mean  # Σ_ℓ h_ℓ (ŷ_ℓ − ŷ)(ŷ_ℓ − ŷ)ᵀ, the numerically stable form
        cov += np.einsum("cn,cdn,cen->den", h, dev, dev).reshape(d * d, -1)
        return mean.T, cov.T.reshape(-1, d, d)

    def __repr__(self) -> str:
        return f"GMR(n_components={self.n_components}, in_dims={self.in_dims_.tolist()})"
