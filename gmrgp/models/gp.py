"""The GMR-based Gaussian process (Jaquier, Ginsbourger & Calinon, CoRL 2019, Section 3).

Prior mean: the GMR mean. Kernel (eq. 10):

    k(x, x') = Σ_ℓ h_ℓ(x) h_ℓ(x') Σ̂_ℓ k_ℓ(x, x'),

with one unit-variance scalar kernel k_ℓ per component and the GMR conditional covariances Σ̂_ℓ. The
hyperparameters (one lengthscale per component and a diagonal noise Σ_ε) are fitted by maximum likelihood on the
demonstrations; the model is then conditioned on via-points only, which costs O((V D)³). Vector-valued functions are
flattened time-major, as everywhere in :mod:`gmrgp._gp_engine`.
"""

from __future__ import annotations

import threading
import warnings
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

from .. import _scales
from .._checks import float_array, positive_vector, single_time
from .._derived import Derived, forwarded
from .._engine import statespace as ss
from .._engine.dense import (
    BLOCK,
    BoundWarning,
    Factor,
    GPConditioning,
    fit_box,
    kernel_gradients,
    kernel_list,
    kernel_theta_names,
    kron_blocks,
    maximise,
    repeated_input_count,
    repeated_inputs,
    repeated_lml,
)
from .._engine.linalg import distance
from .._engine.via import ViaPointModel
from ..kernels import Kernel, Stationary
from .gmr import GMR

__all__ = ["GMRGP"]


class _ConditioningSet:
    """What conditioning the prior on one set of via-point inputs and noises costs, whatever their values y.

    A GP's factor of K_vv + Σ, the rows of the set, the prior mean there and the covariance gains do not depend on
    y_v; nor do the prior mean, the weights w_vℓ(x) and the marginal covariances at the inputs x of a prediction.
    A prior keeps the last set it was conditioned on (``condition`` with the same inputs and noises takes its factor
    and gains, and forms only the residual and the mean gain), and the posteriors of one set share the terms of the
    last marginal prediction: a prediction at the end of those inputs (a receding horizon's remaining grid) is a
    slice plus one product for the mean. Each value is the one the full computation gives for these inputs (the
    same operations on the same numbers), except the mean's last product, computed on its own (equal to rounding).
    """

    __slots__ = ("key", "pts", "mean", "factor", "blocks", "prediction")

    def __init__(self, key: tuple, pts: np.ndarray, mean: np.ndarray, factor: Factor):
        self.key, self.pts, self.mean, self.factor = key, pts, mean, factor
        self.blocks: list[np.ndarray] | None = None  # the covariance gains (GMRGP._cov_blocks), set once
        self.prediction: tuple | None = None  # (x, prior mean (D, N), weights (V C, N), covariances (D², N))

    @staticmethod
    def key_of(via) -> tuple:
        return (via.x.shape, via.x.tobytes(), via.via_variance.tobytes())


class GMRGP(Derived, GPConditioning, ViaPointModel):
    """Multi-output GP whose prior mean and kernel come from a GMR (the GMR-based GP).

    Parameters
    ----------
    gmr : GMR
        The Gaussian mixture regression that gives the prior mean, responsibilities h_ℓ and covariances Σ̂_ℓ.
    lengthscales : None, float or array-like, shape (n_components,)
        Lengthscale of each component's scalar kernel (used when ``kernels`` is None or a name). None (default):
        the inputs' standard deviation, from the GMR's mixture (:mod:`gmrgp._scales`; the former default was 1).
    noise_variance : None, float or array-like, shape (n_outputs,)
        Diagonal of the observation noise Σ_ε, used in the likelihood of demonstrations and as the default
        noise of via-points. None (default): 1e-3 times each output's variance, from the GMR's mixture (the former
        default was 1e-4) (the initial value of ``noise_variance_``, which :meth:`fit` sets to its maximum-likelihood
        value).
    kernels : None, str, Kernel or sequence of Kernel
        Scalar kernels k_ℓ: a name ('matern52' by default, 'matern32', 'matern12', 'rbf') built with
        ``lengthscales``, one kernel used (as is) for every component, or one kernel per component.

    Attributes
    ----------
    kernels_ : list of Kernel
        The scalar kernels k_ℓ (their lengthscales ``lengthscales_``, shape (n_components,)): built from the
        constructor's arguments on first use (the constructor only checks and stores them), then the
        maximum-likelihood ones after :meth:`fit`.
    noise_variance_ : ndarray, shape (n_outputs,)
        Σ_ε: the constructor's, then the maximum-likelihood one after :meth:`fit`.
    x_via_, y_via_ : ndarray or None, shapes (n_via, n_inputs), (n_via, n_outputs)
        The via-points this model is conditioned on (None for the prior), duplicates merged.
    via_variance_ : ndarray or None, shape (n_via, n_outputs, n_outputs)
    fit_result_ : scipy.optimize.OptimizeResult
        Set by :meth:`fit`; its ``at_bounds`` is a tuple of :class:`gmrgp.BoundHit` (name, side, bound), one for
        every hyperparameter that ended on a bound (empty when none did).

    Notes
    -----
    Costs, for V via-points held, D outputs and k new ones: :meth:`condition` extends the Cholesky factor of
    K_vv + Σ by a block, O((V D)² k D + (k D)³), and rebuilds the prediction gains, O(V² D³ C);
    :meth:`replace_via_point` deletes one block (refactorising the t = D · (later via-points) rows after it, O(t³))
    and extends by one, O((V D)² D). Neither refactorises the whole matrix. :meth:`fit` has two exact likelihood
    engines: dense, O((n D)³) for n distinct inputs, and for Matérn kernels of one input a state-space one, O(T) in
    the number of distinct times (``engine``; docs/cost.md).
    """

    _n_fixed = 0  # every observation of the conditioning set is a via-point

    def __init__(
        self,
        gmr: GMR,
        lengthscales: None | float | ArrayLike = None,
        noise_variance: None | float | ArrayLike = None,
        kernels: None | str | Kernel | Sequence[Kernel] = None,
    ):
        if not isinstance(gmr, GMR):
            raise TypeError(f"gmr must be a GMR, got {type(gmr).__name__}")
        if lengthscales is not None or kernels is not None:  # validated here, built on first use
            kernel_list(kernels, gmr.n_components, "kernels", 1.0 if lengthscales is None else lengthscales)
        if noise_variance is not None:
            positive_vector(float_array(noise_variance, "noise_variance"), "noise_variance", gmr.n_outputs)
        self.gmr = gmr
        self.lengthscales, self.noise_variance, self.kernels = lengthscales, noise_variance, kernels

    _derived_names = frozenset({"_kernels", "noise_variance_", "_inv_ls", "_sigma_scale", "_k0", "_point",
                                "_point_path", "_factor", "_x_obs", "_local", "_cov", "_cov_flat", "_cov_flat_t",
                                "_set", "_last_set", "_via_top"})

    def _derive(self) -> None:
        """The initial kernels and noise from the constructor's arguments (the data's scales, from the GMR's
        mixture, for those left None: :mod:`gmrgp._scales`), and the GMR's covariances in the layouts used."""
        gmr, lengthscales, noise_variance = self.gmr, self.lengthscales, self.noise_variance
        if lengthscales is None or noise_variance is None:
            _, cov = _scales.mixture_moments(gmr.gmm.weights_, gmr.gmm.means_, gmr.gmm.covariances_)
            if lengthscales is None:
                lengthscales = _scales.initial_lengthscale(cov[np.ix_(gmr.in_dims_, gmr.in_dims_)])
            if noise_variance is None:
                noise_variance = _scales.initial_noise(np.diag(cov)[gmr.out_dims_])
        state = self.__dict__
        if "_kernels" not in state:  # values set since (fitted ones) win
            self.kernels_ = kernel_list(self.kernels, gmr.n_components, "kernels", lengthscales)
        if "noise_variance_" not in state:
            self.noise_variance_ = positive_vector(float_array(noise_variance, "noise_variance"), "noise_variance",
                                                   gmr.n_outputs)
        state.setdefault("_factor", Factor.empty())
        state.setdefault("_x_obs", None)
        state.setdefault("_local", threading.local())
        state.setdefault("_set", None)
        state.setdefault("_last_set", None)
        self._cov = gmr.conditional_covariances_  # Σ̂_ℓ, (C, D, D)
        self._cov_flat = self._cov.reshape(gmr.n_components, -1)
        self._cov_flat_t = np.ascontiguousarray(self._cov_flat.T)  # (D², C)
        self._via_top = float(np.diagonal(self._cov, axis1=1, axis2=2).max())  # the prior variance scale

    # ------------------------------------------------------------------ hyperparameters
    n_components = forwarded("gmr.n_components", "Number of components of the mixture (one kernel each).")

    @property
    def lengthscales_(self) -> np.ndarray:
        """Lengthscale of each component's kernel, shape (n_components,) (NaN for composite kernels)."""
        return np.array([getattr(k, "lengthscale", np.nan) for k in self.kernels_])

    @property
    def theta(self) -> np.ndarray:
        """All hyperparameters in log space: the kernels' thetas, then log noise variances (n_outputs)."""
        return np.concatenate([k.theta for k in self.kernels_] + [np.log(self.noise_variance_)])

    def _with_theta(self, theta: np.ndarray) -> GMRGP:
        new = self._replace()
        sizes = np.cumsum([0] + [k.theta.size for k in self.kernels_])
        new.kernels_ = [k.with_theta(theta[a:b]) for k, a, b in zip(self.kernels_, sizes[:-1], sizes[1:])]
        new.noise_variance_ = np.exp(theta[sizes[-1]:])
        return new

    # ------------------------------------------------------------------ kernel pieces (checked inputs)
    @property
    def kernels_(self) -> list[Kernel]:
        """The scalar kernel k_ℓ of each component (the constructor's, then the maximum-likelihood ones after fit)."""
        return self._kernels

    @kernels_.setter
    def kernels_(self, kernels: list[Kernel]) -> None:
        if getattr(self, "x_via_", None) is not None:
            raise ValueError("kernels of a conditioned model cannot change: set them on the prior, then condition")
        self._kernels = list(kernels)
        kinds = {type(k) for k in self._kernels}
        # the same stationary kernel type everywhere: evaluate all components in one vectorised call
        self._inv_ls = self._sigma_scale = None
        if len(kinds) == 1 and issubclass(kinds.pop(), Stationary):
            self._inv_ls = np.array([1.0 / k.lengthscale for k in self._kernels])[:, None, None]
            self._sigma_scale = (self._kernels[0].neg_scale * self._inv_ls).reshape(1, -1, 1)  # (1, C, 1)
        k0 = np.array([k.from_distance(np.zeros((1, 1)))[0, 0] for k in self._kernels])  # k_ℓ(x, x)
        self._k0 = None if np.all(k0 == 1.0) else k0[:, None]
        self._point = None  # the one-point plan, rebuilt on demand
        self._point_path = self._inv_ls is not None and self.gmr.n_inputs == 1
        self._last_set = None  # the conditioning set of the last condition (other kernels, another factor)

    def _scalar_kernels(self, r: np.ndarray) -> np.ndarray:
        """k_ℓ at the distances r (n, m), stacked (C, n, m)."""
        if self._inv_ls is not None:
            return self._kernels[0].profile(r * self._inv_ls)
        return np.stack([k.from_distance(r) for k in self._kernels])

    def _cross_weights(self, x1, h1, x2, h2) -> np.ndarray:
        """h_ℓ(x1) h_ℓ(x2) k_ℓ(x1, x2) for responsibilities h1 (C, n1), h2 (C, n2): shape (C, n1, n2)."""
        w = self._scalar_kernels(distance(x1, x2))
        w *= h1[:, :, None]
        w *= h2[:, None, :]
        return w

    def _prior_t(self, x: np.ndarray):
        """Prior mean (D, N), responsibilities (C, N) and marginal covariances Σ_ℓ h_ℓ² k_ℓ(x, x) Σ̂_ℓ (D², N).

        The points are the last, contiguous axis. k_ℓ(x, x) = 1 except for sums of kernels.
        """
        h, mean = self.gmr.mean_terms(x)
        hh = h * h
        if self._k0 is not None:
            hh *= self._k0
        return mean, h, self._cov_flat_t @ hh

    # ------------------------------------------------------------------ conditioning
    def _default_via_variance(self) -> np.ndarray:
        return self.noise_variance_

    def _via_scale(self) -> float:
        return self._via_top

    def _points(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Rows [x | h(x)ᵀ] of the conditioning set (responsibilities evaluated once per via-point) and m(x)."""
        h, mean = self.gmr.mean_terms(x)
        return np.hstack([x, h.T]), mean.T

    def _cross_cov(self, p1: np.ndarray, p2: np.ndarray) -> np.ndarray:
        """K(x1, x2) = Σ_ℓ h_ℓ(x1) h_ℓ(x2) k_ℓ(x1, x2) Σ̂_ℓ (eq. 10), time-major (n1 D, n2 D), from rows of
        :meth:`_points`."""
        i = self.n_inputs
        w = self._cross_weights(p1[:, :i], p1[:, i:].T, p2[:, :i], p2[:, i:].T)
        return kron_blocks(w, self._cov_flat)

    def _fresh(self) -> None:
        """A copy gets its own scratch arrays and one-point plan, and the gains of its factor; it shares a
        conditioning set only when made from it (``_set_of``), and keeps none of its parent's."""
        self._local = threading.local()
        self._point = None
        self._last_set = None
        self._set = self.__dict__.pop("_set_of", None)
        unchanged = self.__dict__.pop("_unchanged", 0)
        if self.x_via_ is not None:
            self._gains(unchanged)

    def _conditioned(self, keep: np.ndarray, append):
        """The prior conditioned on a new set: with the factor and gains of the last set when its inputs and noises
        are the same (only the residual y − m(x_v) is new), else as every conditioning (the set is then kept)."""
        if self.x_via_ is not None or keep.size or not len(append):
            return super()._conditioned(keep, append)
        key = _ConditioningSet.key_of(append)
        shared = self.__dict__.get("_last_set")
        if shared is None or shared.key != key:
            pts, mean, k22 = self._set_terms(append)
            r2 = (append.y - mean).ravel()
            factor = Factor.empty().extend(np.zeros((r2.size, 0)), k22, r2, self._what, self._remedy)
            shared = _ConditioningSet(key, pts, mean, factor)
            self._last_set = shared
        else:
            factor = shared.factor.with_residual((append.y - shared.mean).ravel())
        return self._with_via(append, _factor=factor, _x_obs=shared.pts, _unchanged=0, _set_of=shared)

    def _gains(self, start: int = 0) -> None:
        """The matrices of the marginal and one-point paths: the covariance gains (:meth:`_cov_blocks`, those of
        the conditioning set when it has them) and the mean gain Σ̂ α, stacked under the last block."""
        v, d = self.y_via_.shape
        shared = self._set
        blocks = None if shared is None else shared.blocks
        if blocks is None:
            blocks = self._cov_blocks(start)
            if shared is not None:
                shared.blocks = blocks
        gain = self._cov @ self._factor.alpha.reshape(v, d).T  # Σ̂_ℓ α_v, (C, D, V)
        gain *= self._x_obs[:, None, self.n_inputs:].T  # h_ℓ(x_v)
        mean_gain = np.ascontiguousarray(gain.transpose(1, 2, 0)).reshape(d, -1)  # (D, V C), v-major
        self._tri_blocks = blocks
        self._mean_gain = mean_gain
        self.__dict__.pop("_stacked_gains", None)  # (of the model this one was copied from)

    @property
    def _tri_gains(self) -> list[np.ndarray]:
        """The covariance gains with the mean gain Σ̂ α stacked under the last block, built on first use (a
        prediction at the end of its conditioning set's last one needs the mean gain alone)."""
        gains = self.__dict__.get("_stacked_gains")
        if gains is None:
            blocks = self._tri_blocks
            gains = self.__dict__["_stacked_gains"] = blocks[:-1] + [np.vstack([blocks[-1], self._mean_gain])]
        return gains

    def _cov_blocks(self, start: int = 0) -> list[np.ndarray]:
        """The covariance gains of the marginal and one-point paths, from the factor L of K_vv + Σ.

        K(x, x_v) = Σ_ℓ h_ℓ(x) k_ℓ(x, x_v) h_ℓ(x_v) Σ̂_ℓ: the weights w_vℓ(x) = h_ℓ(x) k_ℓ(x, x_v) go v-major, and
        h_ℓ(x_v) and Σ̂_ℓ are folded into the solved factors once, so a query is products with the (V C, N) weights.
        L⁻ᵀ is upper triangular: its column block g (columns k with k // D = g) involves only via-points v <= g, so
        block g of L⁻¹ K(x_v, x) is a product with the first (g + 1) C weight rows. The last block also gives the
        mean correction Σ̂ α.

        Block g depends only on rows g of L⁻¹ and via-points v <= g: the ``start`` first blocks of the model this one
        was derived from are reused (an extension changes no old row of L⁻¹), so an update costs O((V − start) V D³ C).
        """
        v, d = self.y_via_.shape
        h_v = np.ascontiguousarray(self._x_obs[:, self.n_inputs:].T)  # h_ℓ(x_v), (C, V), from the rows of the set
        linv = self._factor.inv  # L⁻¹
        rows = linv[start * d:].reshape(v - start, d, v, d).transpose(2, 3, 0, 1)  # L⁻ᵀ[(v, e), (g, k)], g >= start
        rows = np.ascontiguousarray(rows)
        full = np.einsum("cde,vegk,cv->gdkvc", self._cov, rows, h_v)  # (V − start, D, D, V, C)
        blocks = self._tri_blocks[:start] if start else []
        return blocks + [np.ascontiguousarray(full[g - start, :, :, : g + 1].reshape(d * d, -1))
                         for g in range(start, v)]

    # ------------------------------------------------------------------ prediction
    def _predict_one(self, x) -> tuple[np.ndarray, np.ndarray] | None:
        """The float-arithmetic path when x is one time of a one-input model with one stationary kernel type."""
        if not self._point_path:
            return None
        t = single_time(x)
        if t is None:  # not one number: the checked path names the argument
            return None
        mean, cov = self._predict_point(t)
        return mean[None], cov[None]

    def _predict_joint(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        n, d = x.shape[0], self.n_outputs
        mean, h, _ = self._prior_t(x)
        cov = kron_blocks(self._cross_weights(x, h, x, h), self._cov_flat)
        if self.x_via_ is not None:
            b = self._via_products(x, h)
            mean += b[-d:]  # eq. 5
            g_rows = b[:-d].reshape(-1, d, d, n).transpose(3, 1, 0, 2).reshape(n * d, -1)  # rows (n, d)
            cov -= g_rows @ g_rows.T  # eq. 6
        return np.ascontiguousarray(mean.T), cov

    def _predict_marginal(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        n, d = x.shape[0], self.n_outputs
        if n <= BLOCK and self._set is not None:
            mean, cov = self._shared_marginals_t(x)
            return np.ascontiguousarray(mean.T), np.array(cov.T, order="C").reshape(n, d, d)  # (copies of the kept)
        if n <= BLOCK:
            mean, cov = self._marginals_t(x)
        else:  # blocks of points keep the temporaries small and in cache
            mean, cov = np.empty((d, n)), np.empty((d * d, n))
            for start in range(0, n, BLOCK):
                sl = slice(start, start + BLOCK)
                mean[:, sl], cov[:, sl] = self._marginals_t(x[sl])
        return np.ascontiguousarray(mean.T), cov.T.reshape(n, d, d)

    def _point_plan(self):
        """Constants of the one-point path (built once per model).

        With the vector z = [h, h ∘ (t − μ^X), h ∘ h, w] (3C + C V entries) everything is linear:
        mean = A z and [vec(Σ_ℓ h_ℓ² Σ̂_ℓ); vec(L⁻¹ K(x_v, t))] = B z[2C:], so a query is two products.
        """
        d, c = self.n_outputs, self.n_components
        v = 0 if self.x_via_ is None else self.x_via_.shape[0]
        mean_mat = np.zeros((d, 3 * c + v * c))  # A = [μ^Y | Σ^YX (Σ^X)⁻¹ | 0 | Σ̂ α]
        mean_mat[:, : 2 * c] = self.gmr.mean_coefficients_
        cov_mat = np.zeros((d * d + v * d * d, c + v * c))  # B = diag(Σ̂, Σ̂ L⁻ᵀ), the triangular blocks made dense
        cov_mat[: d * d, :c] = self._cov_flat_t
        via = None
        if v:
            mean_mat[:, 3 * c:] = self._tri_gains[-1][-d:]
            dense = cov_mat[d * d:, c:].reshape(d, v, d, v * c)  # rows (d, g, k): b = y[D²:].reshape(D, V D)
            for blk, gain in enumerate(self._tri_gains):
                dense[:, blk, :, : gain.shape[1]] = gain[: d * d].reshape(d, d, -1)
            via = (self.x_via_[:, 0].tolist(), self._inv_ls.ravel().tolist())
        self._point = (mean_mat, cov_mat, via, self.kernels_[0].weighted_values, d)
        return self._point

    def _predict_point(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Mean (D,) and covariance (D, D) at one time t: the formulas of :meth:`_marginals_t` on floats.

        A single point spends its time in per-call overhead, not arithmetic: the C- and C·V-long pieces are
        computed as Python floats and joined into one vector for two small products.
        """
        mean_mat, cov_mat, via, weighted, d = self._point or self._point_plan()
        h, u = self.gmr.point_terms(t)  # eq. 3
        z = h + [hc * uc for hc, uc in zip(h, u)] + [hc * hc for hc in h]
        if via is not None:
            xv, inv_ls = via
            z += weighted([abs(t - tv) for tv in xv], inv_ls, h)  # w_vℓ(t) = h_ℓ(t) k_ℓ(t, t_v), v-major
        z = np.array(z)
        mean = mean_mat @ z  # eqs. 2 and 5
        y = cov_mat @ z[2 * len(h):]
        cov = y[: d * d].reshape(d, d)
        if via is not None:
            b = y[d * d:].reshape(d, -1)
            cov -= b @ b.T  # eq. 6
        return mean, cov

    def _workspace(self, n: int) -> dict[str, np.ndarray]:
        """Scratch arrays for n points, kept per thread and reused across calls.

        The weight and product arrays are large enough for fresh allocations to page-fault on every call (they
        cost more than the arithmetic); reusing them avoids that. One set per thread keeps predictions thread-safe.
        """
        cache = self._local.__dict__
        if n not in cache:
            if len(cache) > 2:  # one block size and one tail in steady state
                cache.clear()
            v, c, d = self.x_via_.shape[0], self.n_components, self.n_outputs
            cache[n] = {"w": np.empty((v, c, n)), "work": np.empty((v, c, n)), "r": np.empty((v, n)),
                        "b": np.empty((v * d * d + d, n)), "red": np.empty((d, d, n))}
        return cache[n]

    def _via_kernels_t(self, x: np.ndarray, h: np.ndarray, ws: dict[str, np.ndarray],
                       out: np.ndarray | None = None) -> np.ndarray:
        """h_ℓ(x) k_ℓ(x_v, x), v-major: shape (V C, N), row v C + ℓ; in the workspace, or in ``out`` (V, C, N) when
        given (a prediction that keeps them)."""
        v, n = self.x_via_.shape[0], x.shape[0]
        if self._sigma_scale is not None:  # one stationary kernel type: in place on the workspace
            r = ws["r"]
            if x.shape[1] == 1:
                np.subtract(self.x_via_, x.T, out=r)
                np.abs(r, out=r)
            else:
                r[...] = distance(self.x_via_, x)
            out = ws["w"] if out is None else out
            sigma = np.multiply(r[:, None, :], self._sigma_scale, out=out)  # σ = scale · r / ℓ_ℓ, (V, C, N)
            w = self._kernels[0].profile_inplace(sigma, ws["work"])
        else:
            r = distance(self.x_via_, x)
            w = np.stack([k.from_distance(r) for k in self._kernels], axis=1)
        w *= h
        return w.reshape(v * self.n_components, n)

    def _via_products(self, x: np.ndarray, h: np.ndarray) -> np.ndarray:
        """L⁻¹ K(x_v, x) in rows (g, d, k) (block g, output row d, column k of the block), then the mean
        correction K(x, x_v) (K_vv + Σ)⁻¹ (y_v − m(x_v)) in the last D rows: shape (V D² + D, N), a workspace array."""
        ws = self._workspace(x.shape[0])
        return self._via_products_of(self._via_kernels_t(x, h, ws), x.shape[0], ws)

    def _via_products_of(self, w: np.ndarray, n: int, ws: dict[str, np.ndarray]) -> np.ndarray:
        """:meth:`_via_products` from the weights w (V C, N) of :meth:`_via_kernels_t`."""
        c, dd = self.n_components, self.n_outputs ** 2
        b = ws["b"]
        for g, gain in enumerate(self._tri_gains):
            np.matmul(gain, w[: (g + 1) * c], out=b[g * dd: g * dd + gain.shape[0]])
        return b

    def _marginals_t(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Mean (D, N) and marginal covariances (D², N) at checked inputs x (N, n_inputs)."""
        mean, h, cov = self._prior_t(x)
        if self.x_via_ is not None:
            d, n = mean.shape
            b = self._via_products(x, h)
            mean += b[-d:]  # m(x) + K(x, x_v) (K_vv + Σ)⁻¹ (y_v − m(x_v)), eq. 5
            g_rows = b[:-d].reshape(-1, d, d, n)
            red = np.einsum("gdkn,gekn->den", g_rows, g_rows, out=self._workspace(n)["red"])
            cov -= red.reshape(d * d, n)  # eq. 6, marginals only
        return mean, cov

    def _shared_marginals_t(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`_marginals_t` through the conditioning set's last prediction: at the end of its inputs, the
        prior mean, weights and covariances are sliced from it and the mean is m(x) + (Σ̂ α-gain) w(x); otherwise
        computed in full and kept for the next call (the arrays handed out are always new)."""
        last = self._set.prediction
        n = x.shape[0]
        if last is not None and last[0].shape[0] >= n and np.array_equal(last[0][last[0].shape[0] - n:], x):
            s = last[0].shape[0] - n
            mean = self._mean_gain @ last[2][:, s:]
            mean += last[1][:, s:]  # m(x) + K(x, x_v) (K_vv + Σ)⁻¹ (y_v − m(x_v)), eq. 5
            return mean, last[3][:, s:]  # (a view: _predict_marginal hands out a copy)
        prior, h, cov = self._prior_t(x)
        d = prior.shape[0]
        ws = self._workspace(n)
        w = self._via_kernels_t(x, h, ws, out=np.empty((self.x_via_.shape[0], self.n_components, n)))  # (kept)
        b = self._via_products_of(w, n, ws)
        mean = prior + b[-d:]  # eq. 5
        g_rows = b[:-d].reshape(-1, d, d, n)
        cov -= np.einsum("gdkn,gekn->den", g_rows, g_rows, out=ws["red"]).reshape(d * d, n)  # eq. 6
        self._set.prediction = (x.copy(), prior, w, cov)
        return mean, cov  # (kept: _predict_marginal hands out a copy)

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state.pop("_local", None)  # per-thread scratch arrays
        state["_set"] = state["_last_set"] = None  # shared caches (a copy computes its own)
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._local = threading.local()

    # ------------------------------------------------------------------ likelihood and fitting
    def _likelihood_terms(self, x: np.ndarray, y: np.ndarray, engine: str = "auto"):
        """Everything of the likelihood that does not depend on the hyperparameters, for the engine chosen by
        :func:`gmrgp._statespace.engine_choice` (the dense one factorises one repeat of the inputs)."""
        n_dense = x.shape[0] // repeated_input_count(x)
        if ss.engine_choice(engine, self.kernels_, self.n_inputs, n_dense) == "statespace":
            h, mean = self.gmr.mean_terms(x)
            return ss.statespace_data(x[:, 0], y - mean.T, lambda t: self.gmr.mean_terms(t[:, None])[0],
                                      ss.state_dim(self.kernels_, self.n_outputs))
        data = repeated_inputs(x, y)
        mean, h, _ = self._prior_t(data.x0)
        hh = h[:, :, None] * h[:, None, :]  # h_ℓ(x_i) h_ℓ(x_j), (C, n, n)
        return data, data.ybar - mean.T, hh

    def _lml(self, terms, need_grad: bool = True) -> tuple[float, np.ndarray]:
        """Log marginal likelihood of the demonstrations and its gradient w.r.t. ``theta`` (repeated inputs: one
        n D × n D factorisation however many demonstrations, :func:`gmrgp._gp_repeated_lml`; or the state-space
        engine's blocked Kalman filter and its adjoint, :func:`gmrgp._statespace.statespace_lml`)."""
        if isinstance(terms, ss.StateSpaceData):
            return ss.statespace_lml(self.kernels_, self._cov, self.noise_variance_, terms, need_grad)
        data, rbar, hh = terms
        k = kron_blocks(self._scalar_kernels(data.r) * hh, self._cov_flat)  # (C, n, n) weights ⊗ Σ̂_ℓ
        value, w4, _, noise_grad = repeated_lml(k, self.noise_variance_, data, rbar, need_grad)
        if not need_grad:
            return value, np.empty(0)
        return value, np.concatenate(kernel_gradients(w4, self._cov_flat, self.kernels_, data, hh) + [noise_grad])

    def fit(
        self,
        x: ArrayLike,
        y: ArrayLike,
        lengthscale_bounds: tuple[float, float] | None = None,
        noise_bounds: tuple[float, float] | None = None,
        max_iter: int = 200,
        engine: str = "auto",
        coarse_to_fine: bool | None = None,
    ) -> GMRGP:
        """Maximise the log marginal likelihood over lengthscales and noise (L-BFGS-B) from the current values;
        returns the model.

        Parameters
        ----------
        x : array-like, shape (n_points, n_inputs)
        y : array-like, shape (n_points, n_outputs)
        lengthscale_bounds, noise_bounds : (low, high) or None
            Box constraints on every lengthscale and noise variance. None (default): from the data
            (:mod:`gmrgp._scales`): lengthscales in [sampling step, 5 × input extent], the noise variance of output
            d in [1e-6, 1] × var(y_d) (a constant output's variance floored as for the GMM's regularisation). The
            paper's bounds for the letter B were (0.01, 10) and (1e-3, 0.05).
        max_iter : int
            Iterations of L-BFGS-B.
        engine : {'auto', 'dense', 'statespace'}
            How the likelihood is computed; both are exact and agree to rounding. 'dense': one factorisation of
            order n D (n distinct inputs of a repeat), O(n³). 'statespace': a blocked Kalman filter and its adjoint,
            O(n) in the number of distinct times (:mod:`gmrgp._statespace`); it needs one input and Matérn 1/2, 3/2
            or 5/2 kernels (RBF, sums and products have no exact state-space form: ValueError). 'auto' (default):
            the state-space engine when it applies and the dense one would factorise more than
            ``gmrgp._statespace.AUTO_MIN_TIMES`` inputs (the distinct times, when the demonstrations share them).
            ``fit_result_.engine`` records the choice.
        coarse_to_fine : bool or None
            State-space engine only: warm starts from fits on every 100th, 10th, ... distinct time
            (:func:`gmrgp._statespace.coarse_steps`; each in its own data's box, so a coarse grid's lengthscales stay
            above its own sampling step), then the fit on all the data in its box, which decides the optimum: the
            full likelihood's, reached in fewer of its evaluations. Each level is scaled by the curvature the
            previous one found (:func:`gmrgp._statespace.preconditioner`). None (default): on from
            ``gmrgp._statespace.COARSE_MIN_TIMES`` distinct times. ``fit_result_.coarse_nfev`` lists the
            evaluations of each warm start (``nfev`` those of the full likelihood).

        Warns
        -----
        BoundWarning
            When a hyperparameter ends on a bound (named, with the bound; also in ``fit_result_.at_bounds``).
        """
        if self.x_via_ is not None:
            raise ValueError("fit the prior model before conditioning it on via-points")
        x, y = self._data(x, y)
        box = fit_box(x, y, lengthscale_bounds, noise_bounds)
        n_kernel = self.theta.size - self.n_outputs
        bounds = [tuple(box.lengthscales)] * n_kernel + [tuple(b) for b in box.noise]
        names = kernel_theta_names(self.kernels_) + [f"noise_variance_[{d}]" for d in range(self.n_outputs)]
        terms = self._likelihood_terms(x, y, engine)
        statespace = isinstance(terms, ss.StateSpaceData)
        if coarse_to_fine is not None and not isinstance(coarse_to_fine, bool):
            raise TypeError(f"coarse_to_fine must be a bool or None, got {type(coarse_to_fine).__name__}")
        steps = ss.coarse_steps(terms.t.size, 0 if coarse_to_fine else ss.COARSE_MIN_TIMES) \
            if statespace and coarse_to_fine is not False else []
        start, coarse_nfev, units = self, [], None
        for step in steps:  # warm starts, coarsest first, each in its own data's box
            keep = ss.subsample(x[:, 0], step)
            coarse = fit_box(x[keep], y[keep], lengthscale_bounds, noise_bounds)  # (its own sampling step)
            with warnings.catch_warnings():  # an intermediate fit: only the last one's bounds and convergence count
                warnings.simplefilter("ignore", BoundWarning)
                warnings.simplefilter("ignore", RuntimeWarning)
                start, res = maximise(start, start._likelihood_terms(x[keep], y[keep], "statespace"),
                                             [tuple(coarse.lengthscales)] * n_kernel + [tuple(b) for b in coarse.noise],
                                             names, max_iter, coarse, units)
            coarse_nfev.append(int(res.nfev))
            units = ss.preconditioner(res.hess_inv, units)
        fitted, self.fit_result_ = maximise(start, terms, bounds, names, max_iter, box, units)
        self.fit_result_.engine = "statespace" if statespace else "dense"
        self.fit_result_.coarse_nfev = coarse_nfev
        self.kernels_, self.noise_variance_ = fitted.kernels_, fitted.noise_variance_
        return self

    def __repr__(self) -> str:
        via = "prior" if self.x_via_ is None else f"{self.x_via_.shape[0]} via-points"
        ls = self.lengthscales_[np.isfinite(self.lengthscales_)]
        fit = getattr(self, "fit_result_", None)
        fitted = "" if fit is None else f", fitted ({len(getattr(fit, 'at_bounds', ()))} on a bound)"
        scales = f" lengthscales {ls.min():.3g}..{ls.max():.3g}" if ls.size else ""
        return (f"GMRGP({type(self.kernels_[0]).__name__}{scales}, "
                f"n_components={self.n_components}, {self.n_inputs} -> {self.n_outputs} outputs, {via}{fitted})")
