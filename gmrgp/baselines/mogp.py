"""Multi-output GP with a linear-model-of-coregionalisation kernel (the paper's MOGP baseline).

Kernel (Jaquier et al. 2019, Section 2.1; Álvarez et al. 2012):

    k(x, x') = Σ_q Υ_q k_q(x, x'),     Υ_q = W_q W_qᵀ + diag(κ_q),

with Q unit-variance scalar kernels k_q (Matérn 5/2 by default), W_q of shape (D, rank) and κ_q > 0. The prior mean is
zero or a constant vector; the observation noise Σ_ε is diagonal. As in the paper's experiment the model is fitted by
maximum likelihood on the demonstrations, conditioned on them, and then conditioned on via-points.

Repeated inputs: with M demonstrations at the same n inputs, conditioning on all of them equals conditioning on their
mean with noise Σ_ε / M (the mean is a sufficient statistic), and the likelihood separates into a term for the mean
and a residual term (as in :meth:`gmrgp.GMRGP.log_marginal_likelihood`): the cost is that of one demonstration.

Layout as in :mod:`gmrgp._gp_engine` (time-major).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike
from scipy.linalg import blas

from .. import _checks as checks
from .. import _scales
from .._checks import NotFittedError, check_finite, choice, float_array, integer, positive_vector
from .._deprecation import renamed_keywords, warn_deprecated
from .._derived import Derived
from .._engine import dense as engine
from .._engine.dense import Factor, GPConditioning, fit_box, kron_blocks, maximise
from .._engine.linalg import distance, single_thread_blas
from .._engine.via import ViaPointModel, ViaPoints
from ..kernels import Kernel

__all__ = ["MOGP"]


_DEMO_CACHE_SIZE = 1 << 22  # numbers of K(x, X_d) kept for repeated predictions (32 MB)


class MOGP(Derived, GPConditioning, ViaPointModel):
    """Multi-output GP with the linear model of coregionalisation k(x, x') = Σ_q Υ_q k_q(x, x').

    Parameters
    ----------
    n_kernels : int
        Number Q of scalar kernels.
    kernel : str, Kernel or sequence of Kernel
        'matern52' (default), 'matern32' or 'rbf' built with ``lengthscales``; one Kernel used for every q; or Q
        kernels.
    rank : int
        Number of columns of every W_q (rank of the low-rank part of Υ_q).
    mean : {"zero", "constant"}
        Prior mean: zero, or a constant vector c (n_outputs,) learned by :meth:`fit`.
    lengthscales : None, float or array-like, shape (n_kernels,)
        Initial lengthscales of the named kernels. None (default): the inputs' standard deviation, set by the first
        :meth:`fit` (:mod:`gmrgp._scales`; a prior built from ``W`` and never fitted uses 1, the former default).
    noise_variance : None, float or array-like, shape (n_outputs,)
        Initial diagonal of the observation noise Σ_ε. None (default): 1e-3 times each output's variance, set by
        the first :meth:`fit` (a prior built from ``W`` and never fitted uses 1e-2, the former default).
    W : array-like, shape (n_kernels, n_outputs, rank), optional
        Fixed or initial W_q. When omitted, :meth:`fit` initialises them from the data.
    kappa : array-like, shape (n_kernels, n_outputs), optional
        Fixed or initial κ_q (positive). Defaults to 1e-2 times the mean diagonal of W_q W_qᵀ.
    mean_value : array-like, shape (n_outputs,), optional
        Initial constant mean (``mean="constant"`` only).
    random_state : int, numpy Generator or None
        Seed of the random perturbation of the initial W_q in :meth:`fit` (formerly a keyword of :meth:`fit`), and
        of :meth:`sample` when none is given there.

    Attributes
    ----------
    kernels_ : list of Kernel
        The scalar kernels k_q (their lengthscales ``lengthscales_``).
    W_, kappa_, noise_variance_, mean_value_ : ndarray
        W_q (n_kernels, n_outputs, rank), κ_q (n_kernels, n_outputs), Σ_ε (n_outputs,) and the constant mean
        (n_outputs,) or None: the constructor's values, then the maximum-likelihood ones after :meth:`fit`.
    x_train_, y_train_ : ndarray or None
        The demonstrations the model is conditioned on (set by :meth:`fit`).
    n_repeats_ : int
        Number M of demonstrations sharing their inputs (1 when the inputs do not repeat).
    x_via_, y_via_, via_variance_ : ndarray or None
        The via-points this model is conditioned on (duplicates merged).
    fit_result_ : scipy.optimize.OptimizeResult
        Set by :meth:`fit`; ``at_bounds`` as for :class:`gmrgp.GMRGP`.

    Notes
    -----
    Costs, with n points in the conditioning set (demonstration times, then via-points) and D outputs:
    :meth:`condition` on k via-points extends the Cholesky factor by a block, O((n D)² k D + (k D)³);
    :meth:`replace_via_point` deletes one block (refactorising only the rows of the later via-points) and extends by
    one, O((n D)² D). The demonstrations are factorised once, by :meth:`fit`.

    Units: left None, the bounds and initial values follow the data's scales (:mod:`gmrgp._scales`), as for
    :class:`gmrgp.GMRGP`, and W_q and the constant mean are optimised in units of each output's standard deviation,
    so the same demonstrations in other units give the same model, scaled, up to the flat directions of the
    likelihood (some κ end on their lower bound): measured on the letter B (Q = 2), lengthscales within 2e-4 and
    posterior standard deviations within 1e-4 relative with time or outputs ×1000 (GMRGP: 1e-11).
    """

    def __init__(
        self,
        n_kernels: int = 1,
        kernel: str | Kernel | Sequence[Kernel] = "matern52",
        rank: int = 1,
        mean: str = "zero",
        lengthscales: None | float | ArrayLike = None,
        noise_variance: None | float | ArrayLike = None,
        *,
        W: ArrayLike | None = None,
        kappa: ArrayLike | None = None,
        mean_value: ArrayLike | None = None,
        random_state=None,
    ):
        q = integer(n_kernels, "n_kernels", minimum=1)
        self.n_kernels, self.rank, self.mean = q, integer(rank, "rank", minimum=1), choice(mean, "mean",
                                                                                          ("zero", "constant"))
        self.kernel, self.lengthscales = kernel, lengthscales
        self.noise_variance, self.W, self.kappa, self.mean_value = noise_variance, W, kappa, mean_value
        if random_state is not None:
            checks.random_state(random_state)  # a bad seed is reported here, not at fit time
        self.random_state = random_state
        probe = object.__new__(type(self))  # the other arguments are checked as they will be used (tiny arrays)
        probe.__dict__.update(self.__dict__)
        probe._derive()

    _derived_names = frozenset({"kernels_", "_noise0", "W_", "kappa_", "noise_variance_", "mean_value_", "x_train_",
                                "y_train_", "n_repeats_", "_factor", "_x_obs", "_n_fixed"})

    def _derive(self) -> None:
        """The initial kernels, noise and (with ``W``) coregionalisation from the constructor's arguments."""
        q, state = self.n_kernels, self.__dict__
        if "kernels_" not in state:  # values set since (fitted ones) win
            self.kernels_ = engine.kernel_list(self.kernel, q, "kernel",
                                               1.0 if self.lengthscales is None else self.lengthscales,
                                               "scalar kernel (n_kernels)")
        noise = float_array(1e-2 if self.noise_variance is None else self.noise_variance, "noise_variance")
        if noise.ndim > 1:
            raise ValueError(f"noise_variance must be a scalar or have shape (n_outputs,), got shape {noise.shape}")
        self._noise0 = positive_vector(noise, "noise_variance", max(noise.size, 1))  # broadcast once D is known
        if "W_" not in state:
            self.W_ = self.kappa_ = self.noise_variance_ = self.mean_value_ = None
            if self.W is not None:
                w = float_array(self.W, "W")
                if w.ndim != 3 or w.shape[0] != q or w.shape[2] != self.rank:
                    raise ValueError(f"W must have shape ({q}, n_outputs, {self.rank}) (n_kernels, n_outputs, rank), "
                                     f"got {w.shape}")
                check_finite(w, "W")
                self._set_outputs(w.shape[1], w, self.kappa, self.mean_value)
            elif self.kappa is not None or self.mean_value is not None:
                raise ValueError("kappa and mean_value need W (they fix the number of outputs together)")
        for name, value in (("x_train_", None), ("y_train_", None), ("n_repeats_", 1), ("_factor", Factor.empty()),
                            ("_x_obs", None), ("_n_fixed", 0)):
            state.setdefault(name, value)

    def _set_outputs(self, d: int, w: np.ndarray, kappa, mean_value, noise=None) -> None:
        q = self.n_kernels
        self.W_ = w.copy()
        if kappa is None:
            scale = np.mean(np.einsum("qdr,qdr->qd", w, w)) if w.size else 1.0
            kappa = np.full((q, d), 1e-2 * max(scale, 1e-12))
        kap = float_array(kappa, "kappa")
        if kap.shape != (q, d):
            raise ValueError(f"kappa must have shape ({q}, {d}) (n_kernels, n_outputs), got {kap.shape}")
        check_finite(kap, "kappa")
        if (kap <= 0).any():
            raise ValueError("kappa must be positive")
        self.kappa_ = kap.copy()
        if noise is None:
            noise = self._noise0 if self._noise0.size > 1 else self._noise0[0]
        self.noise_variance_ = positive_vector(noise, "noise_variance", d)
        if self.mean == "constant":
            c = np.zeros(d) if mean_value is None else float_array(mean_value, "mean_value")
            if c.shape != (d,):
                raise ValueError(f"mean_value must have shape ({d},) (n_outputs), got {c.shape}")
            check_finite(c, "mean_value")
            self.mean_value_ = c.copy()
        elif mean_value is not None:
            raise ValueError("mean_value is only used with mean='constant'")

    # ------------------------------------------------------------------ hyperparameters
    def _check_ready(self) -> None:
        if self.W_ is None:
            raise NotFittedError("this MOGP has no coregionalisation matrices yet: call fit, or give W")

    @property
    def n_outputs(self) -> int:
        self._check_ready()
        return self.W_.shape[1]

    @property
    def n_inputs(self) -> int | None:
        return None if self._x_obs is None else self._x_obs.shape[1]

    @property
    def n_observations_(self) -> int:
        """Number of points of the conditioning set: the demonstrations' times, then the via-points."""
        return 0 if self._x_obs is None else self._x_obs.shape[0]

    @property
    def lengthscales_(self) -> np.ndarray:
        """Lengthscale of each kernel, shape (n_kernels,) (NaN for composite kernels)."""
        return np.array([getattr(k, "lengthscale", np.nan) for k in self.kernels_])

    @property
    def coregionalisation_(self) -> np.ndarray:
        """Υ_q = W_q W_qᵀ + diag(κ_q), shape (n_kernels, n_outputs, n_outputs)."""
        self._check_ready()
        return self.W_ @ np.swapaxes(self.W_, 1, 2) + self.kappa_[:, :, None] * np.eye(self.W_.shape[1])

    @property
    def theta(self) -> np.ndarray:
        """Hyperparameters: kernel thetas, W (flattened), log κ, log noise variances, then the constant mean."""
        self._check_ready()
        parts = [k.theta for k in self.kernels_] + [self.W_.ravel(), np.log(self.kappa_).ravel(),
                                                    np.log(self.noise_variance_)]
        if self.mean == "constant":
            parts.append(self.mean_value_)
        return np.concatenate(parts)

    def _with_theta(self, theta: np.ndarray) -> MOGP:
        q, d, r = self.W_.shape
        sizes = np.cumsum([0] + [k.theta.size for k in self.kernels_])
        kernels = [k.with_theta(theta[a:b]) for k, a, b in zip(self.kernels_, sizes[:-1], sizes[1:])]
        i = sizes[-1]
        w = theta[i:i + q * d * r].reshape(q, d, r).copy()
        i += q * d * r
        kappa = np.exp(theta[i:i + q * d]).reshape(q, d)
        i += q * d
        noise = np.exp(theta[i:i + d])
        i += d
        mean_value = theta[i:i + d].copy() if self.mean == "constant" else None
        return self._replace(kernels_=kernels, W_=w, kappa_=kappa, noise_variance_=noise, mean_value_=mean_value)

    def _prior_mean(self, n: int) -> np.ndarray:
        d = self.n_outputs
        return np.zeros((n, d)) if self.mean == "zero" else np.broadcast_to(self.mean_value_, (n, d))

    def _scalar_kernels(self, r: np.ndarray) -> np.ndarray:
        return np.stack([k.from_distance(r) for k in self.kernels_])

    def _k0(self) -> np.ndarray:
        """k_q(x, x) of every (stationary) scalar kernel, shape (n_kernels,)."""
        return self._scalar_kernels(np.zeros((1, 1)))[:, 0, 0]

    def _cross_cov(self, x1: np.ndarray, x2: np.ndarray) -> np.ndarray:
        """Σ_q k_q(x1, x2) ⊗ Υ_q, time-major (n1 D, n2 D)."""
        return kron_blocks(self._scalar_kernels(distance(x1, x2)), self.coregionalisation_.reshape(self.n_kernels, -1))

    def _points(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return x, self._prior_mean(x.shape[0])

    def _default_via_variance(self) -> np.ndarray:
        return self.noise_variance_

    def _via_scale(self) -> float:
        return float(np.diagonal(np.tensordot(self._k0(), self.coregionalisation_, axes=1)).max())

    # ------------------------------------------------------------------ likelihood
    def _y_columns(self) -> int | None:
        return None if self.W_ is None else self.n_outputs

    @staticmethod
    def _likelihood_terms(x: np.ndarray, y: np.ndarray, engine_name: str = "auto") -> engine.RepeatedInputs:
        if engine_name not in ("auto", "dense"):
            raise ValueError(f"engine must be 'auto' or 'dense' for MOGP (it has no state-space engine), "
                             f"got {engine_name!r}")
        return engine.repeated_inputs(x, y)

    def _lml(self, data, need_grad: bool = True) -> tuple[float, np.ndarray]:
        """Log marginal likelihood of the demonstrations and its gradient w.r.t. ``theta``.

        The repeated-input likelihood of :func:`gmrgp._gp_engine.repeated_lml`, with K = Σ_q k_q ⊗ Υ_q; gradients
        ½ tr(W dC/dθ) (Rasmussen & Williams eq. 5.9) with W = ααᵀ − C⁻¹.
        """
        n, d = data.ybar.shape
        coreg = self.coregionalisation_.reshape(self.n_kernels, d * d)
        kq = self._scalar_kernels(data.r)  # (Q, n, n)
        rbar = data.ybar - self._prior_mean(n)
        value, w4, alpha, noise_grad = engine.repeated_lml(kron_blocks(kq, coreg), self.noise_variance_, data, rbar,
                                                    need_grad)
        if not need_grad:
            return value, np.empty(0)
        grads = engine.kernel_gradients(w4, coreg, self.kernels_, data)  # d/dθ_q: M dk_q ⊗ Υ_q
        # dℓ/dΥ_q[d, e] = ½ M Σ_ij k_q(x_i, x_j) W[(i,d),(j,e)] (symmetric)
        g = 0.5 * data.m * (kq.reshape(-1, n * n) @ w4).reshape(-1, d, d)
        grads.append((2.0 * g @ self.W_).ravel())  # Υ = W Wᵀ + diag κ: dℓ/dW = (G + Gᵀ) W
        grads.append((np.diagonal(g, axis1=1, axis2=2) * self.kappa_).ravel())  # dℓ/dlog κ
        grads.append(noise_grad)  # dℓ/dlog σ²_d
        if self.mean == "constant":
            grads.append(np.sqrt(data.m) * alpha.reshape(n, d).sum(0))  # dℓ/dc
        return value, np.concatenate(grads)

    def _initialise(self, y: np.ndarray, rng: np.random.Generator, x: np.ndarray | None = None) -> None:
        """W_q, κ_q from the output covariance (split over the kernels, randomly perturbed); the lengthscales and
        noise left None from the data x, y (:mod:`gmrgp._scales`); spread lengthscales."""
        d = y.shape[1]
        q, r = self.n_kernels, self.rank
        centre = y.mean(0) if self.mean == "constant" else np.zeros(d)
        s = (y - centre).T @ (y - centre) / y.shape[0] + 1e-12 * np.eye(d)
        vals, vecs = np.linalg.eigh(s)
        vals, vecs = vals[::-1], vecs[:, ::-1]
        cols = min(r, d)
        w = np.zeros((q, d, r))
        w[:, :, :cols] = vecs[:, :cols] * np.sqrt(0.9 * np.clip(vals[:cols], 0, None) / q)
        w += 0.1 * np.sqrt(np.trace(s) / (d * q)) * rng.standard_normal(w.shape)
        kappa = np.tile(0.1 * np.diag(s) / q, (q, 1))
        noise = _scales.initial_noise(np.var(y, axis=0)) if self.noise_variance is None else None
        self._set_outputs(d, w, kappa, centre if self.mean == "constant" else None, noise)
        if self.lengthscales is None and x is not None and isinstance(self.kernel, str):
            ls0 = _scales.initial_lengthscale(np.cov(x.T, bias=True))
            self.kernels_ = engine.kernel_list(self.kernel, q, "kernel", ls0, "scalar kernel (n_kernels)")
        ls = self.lengthscales_
        if q > 1 and np.isfinite(ls).all() and np.allclose(ls, ls[0]):  # break the symmetry between kernels
            self.kernels_ = [k.with_theta(k.theta + np.log(2.0) * (i - (q - 1) / 2))
                             for i, k in enumerate(self.kernels_)]

    def fit(self, x: ArrayLike, y: ArrayLike, lengthscale_bounds: tuple[float, float] | None = None,
            noise_bounds: tuple[float, float] | None = None, random_state=None, max_iter: int = 300) -> MOGP:
        """Maximum-likelihood hyperparameters (L-BFGS-B, analytic gradients), then condition on the demonstrations.

        Learns the lengthscales, W_q, log κ_q, the log noise variances and the constant mean (if any). Without W
        given at construction, W_q and κ_q start from the output covariance split over the Q kernels, perturbed with
        ``random_state``; equal initial lengthscales are spread by factors of 2 to break the symmetry between
        kernels. A refit starts from the current values.

        Parameters
        ----------
        x : array-like, shape (n_points, n_inputs)
            Demonstrations stacked one after the other (as :func:`gmrgp.stack_demos` returns).
        y : array-like, shape (n_points, n_outputs)
        lengthscale_bounds, noise_bounds : (low, high) or None
            Box constraints on every lengthscale and noise variance. None (default): from the data, by the rule of
            :meth:`gmrgp.GMRGP.fit` (:mod:`gmrgp._scales`).
        random_state : int, numpy Generator or None
            Deprecated (removed in the next release): give ``random_state`` to the constructor. When given, it
            is used instead of the constructor's.

        Returns
        -------
        MOGP
            ``self``, conditioned on the demonstrations (via-points are dropped).

        Warns
        -----
        BoundWarning
            When a lengthscale, κ or noise variance ends on a bound (named, with the bound; also in
            ``fit_result_.at_bounds``).
        """
        x, y = self._data(x, y)
        box = fit_box(x, y, lengthscale_bounds, noise_bounds)
        if random_state is not None:
            warn_deprecated("MOGP.fit(random_state=...)", "MOGP(random_state=...)")
        if self.W_ is None:
            self._initialise(y, checks.random_state(self.random_state if random_state is None else random_state), x)
        q, d, r = self.W_.shape
        n_kernel = sum(k.theta.size for k in self.kernels_)
        scale = max(float(np.var(y, axis=0).max()), 1e-12)
        n_mean = d if self.mean == "constant" else 0
        bounds = ([tuple(box.lengthscales)] * n_kernel + [(None, None)] * (q * d * r)
                  + [(np.log(1e-8 * scale), np.log(1e3 * scale))] * (q * d) + [tuple(b) for b in box.noise]
                  + [(None, None)] * n_mean)
        units = None if box.std is None else np.concatenate(  # W_q[d, :] and the mean's c_d in units of σ_d
            [np.ones(n_kernel), np.repeat(box.std, r)[None].repeat(q, 0).ravel(), np.ones(q * d + d),
             box.std[:n_mean]])
        names = (engine.kernel_theta_names(self.kernels_) + [None] * (q * d * r)
                 + [f"kappa_[{i}, {j}]" for i in range(q) for j in range(d)]
                 + [f"noise_variance_[{j}]" for j in range(d)] + [None] * n_mean)
        fitted, self.fit_result_ = maximise(self, self._likelihood_terms(x, y), bounds, names, max_iter, box, units)
        self.kernels_, self.W_, self.kappa_ = fitted.kernels_, fitted.W_, fitted.kappa_
        self.noise_variance_, self.mean_value_ = fitted.noise_variance_, fitted.mean_value_
        with single_thread_blas():
            self._condition_on_demos(x, y)
        return self

    # ------------------------------------------------------------------ conditioning
    _what = "the kernel matrix of the data and via-points"
    _remedy = "raise via_variance (the via-points' noise), or raise the model's noise"

    def _condition_on_demos(self, x: np.ndarray, y: np.ndarray) -> None:
        """Posterior given the demonstrations: their mean with noise Σ_ε / M when the M inputs repeat (exact).

        The demonstrations' times are the first points of the conditioning set; via-points come after them.
        """
        m = engine.repeated_input_count(x)
        x0 = x[: x.shape[0] // m]
        ybar = y.reshape(m, x0.shape[0], -1).mean(0)
        d = self.n_outputs
        noise = np.broadcast_to(np.diag(self.noise_variance_ / m), (x0.shape[0], d, d))
        self.x_train_, self.y_train_, self.n_repeats_ = x, y, m
        self.x_via_ = self.y_via_ = self.via_variance_ = None
        self._factor, self._x_obs = self._extended(Factor.empty(), None, ViaPoints(x0, ybar, noise))
        self._n_fixed = x0.shape[0]
        self._demo_cache = {}  # shared by the models conditioned on top of this one (see _demo_marginals)

    @renamed_keywords(noise_variance="via_variance")
    def condition(self, x_via: ArrayLike, y_via: ArrayLike, via_variance: ArrayLike | None = None) -> MOGP:
        """A new model conditioned additionally on via-points (a block extension of the factor; see Notes).

        Parameters
        ----------
        x_via : array-like, shape (n_via, n_inputs)
        y_via : array-like, shape (n_via, n_outputs)
        via_variance : None, float, array-like of shape (n_via,) or (n_via, n_outputs, n_outputs)
            The via-points' noise variance (formerly ``noise_variance``, deprecated): None uses Σ_ε; a scalar or one
            variance per point gives σ² I; one covariance per point (zero is exact).
            Duplicated inputs are merged (product of Gaussians).
        """
        with single_thread_blas():
            return super().condition(x_via, y_via, via_variance)

    # ------------------------------------------------------------------ prediction
    def _predict_joint(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        n, d = x.shape[0], self.n_outputs
        mean, cov = self._prior_mean(n).copy(), self._cross_cov(x, x)
        if self._factor.size:
            g = self._cross_cov(x, self._x_obs)  # K(x, X)
            mean += (g @ self._factor.alpha).reshape(n, d)
            b = g @ self._factor.inv.T  # K(x, X) L⁻ᵀ
            cov -= b @ b.T
        return mean, cov

    def _demo_marginals(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """K(x, X_d) and the marginal covariances given the demonstrations alone, at x (n, 1), or None.

        They do not depend on the via-points: the last ones computed are kept (up to ``_DEMO_CACHE_SIZE`` numbers of
        K(x, X_d)) and shared by every model conditioned on this fit, and a later x equal to the end of the kept one
        (a receding planner's remaining horizon on its fixed grid) takes the end of them.
        """
        cache, f, d = self.__dict__.get("_demo_cache"), self._factor, self.n_outputs
        nf = self._n_fixed * d
        if cache is None or x.shape[0] * d * nf > _DEMO_CACHE_SIZE:
            return None
        key = (self.kernels_, self.W_, self.kappa_, self.noise_variance_, self.mean_value_)  # this fit's values
        entry = cache.get("entry")
        n = x.shape[0]
        if not (entry is not None and all(a is b for a, b in zip(entry[0], key)) and entry[1].shape[0] >= n
                and np.array_equal(entry[1][entry[1].shape[0] - n:], x)):
            coreg = self.coregionalisation_
            inv = f.inv[:nf, :nf]  # L_d⁻¹: the demonstrations' rows come first and never change
            g = kron_blocks(self._scalar_kernels(distance(x, self._x_obs[: self._n_fixed])),
                            coreg.reshape(-1, d * d))  # K(x, X_d)
            cov = np.empty((n, d, d))
            cov[...] = np.tensordot(self._k0(), coreg, axes=1)  # Σ_q k_q(x, x) Υ_q
            b = blas.dtrmm(1.0, inv.T, g.T, lower=0, trans_a=1).T.reshape(n, d, nf)  # K(x, X_d) L_d⁻ᵀ
            cov -= b @ b.transpose(0, 2, 1)
            entry = (key, x.copy(), g, cov)
            cache["entry"] = entry  # one assignment: a thread predicting meanwhile sees the old entry or this one
        m = entry[1].shape[0] - n
        return entry[2][m * d:], entry[3][m:]

    def _predict_marginal(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Marginals in blocks of points: K(x, X) of a block holds at most 2¹⁹ numbers (4 MB), whatever N.

        With via-points on top of the demonstrations, L⁻¹ = [[L_d⁻¹, 0], [M, L_v⁻¹]] and K(x, X) L⁻ᵀ splits into
        K(x, X_d) L_d⁻ᵀ, which the via-points leave unchanged (:meth:`_demo_marginals`), and
        K(x, X_d) Mᵀ + K(x, X_v) L_v⁻ᵀ: (N D) × (n D) × (V D) multiply-adds instead of (N D) × (n D)² / 2.
        """
        n, d = x.shape[0], self.n_outputs
        f, nf = self._factor, self._n_fixed * self.n_outputs
        demo = self._demo_marginals(x) if 0 < nf < f.size else None
        if demo is not None:
            g_d, cov = demo
            g_v = kron_blocks(self._scalar_kernels(distance(x, self._x_obs[self._n_fixed:])),
                              self.coregionalisation_.reshape(-1, d * d))  # K(x, X_v)
            b = g_d @ f.inv[nf:, :nf].T
            b += blas.dtrmm(1.0, f.inv[nf:, nf:].T, g_v.T, lower=0, trans_a=1).T
            # the mean as m(x) + K(x, X) α with the whole α (rounding as in the general path, α being ill-conditioned
            # where K(x, X) L⁻ᵀ z is not)
            mean = self._prior_mean(n) + (g_d @ f.alpha[:nf] + g_v @ f.alpha[nf:]).reshape(n, d)
            b = b.reshape(n, d, -1)
            return mean, cov - b @ b.transpose(0, 2, 1)
        coreg = self.coregionalisation_
        mean = np.array(self._prior_mean(n))
        cov = np.empty((n, d, d))
        cov[...] = np.tensordot(self._k0(), coreg, axes=1)  # Σ_q k_q(x, x) Υ_q
        f = self._factor
        block = max(1, min(engine.BLOCK, (1 << 19) // max(1, d * f.size)))
        for start in range(0, n if f.size else 0, block):
            sl = slice(start, start + block)
            g = kron_blocks(self._scalar_kernels(distance(x[sl], self._x_obs)), coreg.reshape(-1, d * d))  # K(x, X)
            mean[sl] += (g @ f.alpha).reshape(-1, d)
            # K(x, X) L⁻ᵀ as (L⁻¹ K(X, x))ᵀ by a triangular product (half the multiply-adds of a dense one)
            b = blas.dtrmm(1.0, f.inv.T, g.T, lower=0, trans_a=1).T.reshape(-1, d, f.size)
            cov[sl] -= b @ b.transpose(0, 2, 1)
        return mean, cov

    def __repr__(self) -> str:
        state = ("prior" if self.x_train_ is None
                 else f"{self.n_repeats_} x {self.x_train_.shape[0] // self.n_repeats_}"
                 " demonstration points")
        if self.x_via_ is not None:
            state += f", {self.x_via_.shape[0]} via-points"
        return f"MOGP(n_kernels={self.n_kernels}, {self.kernels_[0]!r}, rank={self.rank}, mean={self.mean!r}, {state})"
