"""The GP engine shared by GMRGP and MOGP: kernels of the form Σ_c w_c ⊗ B_c, the repeated-input likelihood and its
gradients, and conditioning by block updates of a Cholesky factor.

Layout: a vector-valued function on N inputs is flattened time-major, entry ``n * D + d``. Every observation is a
point with D rows (one block), so point j of the conditioning set owns rows j D … (j + 1) D − 1 of the factor.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, TypeVar

import numpy as np
from numpy.typing import ArrayLike
from scipy.linalg import lapack
from scipy.optimize import minimize

from .. import _scales
from .._checks import as_points, flag, float_array, integer, positive_vector
from .._deprecation import renamed_keywords
from ..kernels import Kernel, make_kernel
from .linalg import cholesky, distance, gaussian_log_likelihood, single_thread_blas

__all__ = ["BoundHit", "BoundWarning", "Factor", "FitBox", "GPConditioning", "RepeatedInputs", "fit_box", "maximise",
           "kron_blocks", "repeated_input_count", "repeated_inputs"]

_LOG_2PI = np.log(2.0 * np.pi)
BLOCK = 2048  # points per block in marginal predictions: bounds the workspace (about 2 MB at V = 5, C = 6, D = 3)


def bounds_pair(value, name: str) -> tuple[float, float]:
    """(low, high) with 0 < low <= high < inf, for box constraints on positive hyperparameters."""
    arr = float_array(value, name)
    if arr.shape != (2,) or not np.isfinite(arr).all() or not 0 < arr[0] <= arr[1]:
        raise ValueError(f"{name} must be (low, high) with 0 < low <= high, got {value!r}")
    return float(arr[0]), float(arr[1])


class BoundWarning(UserWarning):
    """A maximum-likelihood hyperparameter ended on a bound of its box, and widening the box would change the fit
    (:attr:`BoundHit.matters`). Hits that would not change it are only recorded in ``fit_result_.at_bounds``."""


@dataclass(frozen=True)
class BoundHit:
    """A hyperparameter that ended on a bound: its name (e.g. ``noise_variance_[1]``), ``side`` ("lower" or
    "upper") and the bound, in the hyperparameter's own units (a variance, a lengthscale).

    ``gain`` is what widening the box would change: the largest increase of the log marginal likelihood when this
    hyperparameter alone moves 10 or 100 times beyond the bound (nan when not checked). Below
    :data:`WIDEN_GAIN` (1 nat: a likelihood ratio of e) the data cannot tell the wider value from the bound, so
    widening the box would not change the fit: :attr:`matters` is False and no warning is issued for it.
    """

    name: str
    side: str
    bound: float
    gain: float = float("nan")

    @property
    def matters(self) -> bool:
        """Whether widening the box would change the fit (``gain`` at least :data:`WIDEN_GAIN`, or unchecked)."""
        return not self.gain < WIDEN_GAIN


#: log-likelihood gain (nats) from which a hyperparameter on a bound is constrained by it (see BoundHit)
WIDEN_GAIN = 1.0
#: how far beyond a bound the check of BoundHit.gain looks (factors of the hyperparameter)
WIDEN_FACTORS = (10.0, 100.0)


def kernel_theta_names(kernels: list[Kernel]) -> list[str]:
    """A name for every entry of the kernels' thetas: ``lengthscales_[c]`` for one-parameter kernels, else
    ``kernels_[c].theta[i]``."""
    return [f"lengthscales_[{c}]" if k.theta.size == 1 else f"kernels_[{c}].theta[{i}]"
            for c, k in enumerate(kernels) for i in range(k.theta.size)]


def kernel_list(kernels, n: int, name: str, lengthscales: ArrayLike = 1.0, what: str = "component") -> list[Kernel]:
    """n scalar kernels from a name (built with ``lengthscales``), one Kernel (copied n times) or n Kernels."""
    if kernels is None or isinstance(kernels, str):
        ls = positive_vector(float_array(lengthscales, "lengthscales"), "lengthscales", n)
        return [make_kernel(kernels or "matern52", l_) for l_ in ls]
    if isinstance(kernels, Kernel):
        return [kernels.with_theta(kernels.theta) for _ in range(n)]
    if not isinstance(kernels, Sequence) or not all(isinstance(k, Kernel) for k in kernels):
        raise TypeError(f"{name} must be None, a name, a Kernel or a sequence of Kernel, got {kernels!r}")
    if len(kernels) != n:
        raise ValueError(f"{name} must hold one Kernel per {what} ({n}), got {len(kernels)}")
    return list(kernels)


def kron_blocks(w: np.ndarray, mats_flat: np.ndarray) -> np.ndarray:
    """Σ_c w_c ⊗ B_c for scalar weights w (C, n, m) and matrices B (C, D²) flattened: time-major (n D, m D)."""
    c, n, m = w.shape
    d = int(round(np.sqrt(mats_flat.shape[1])))
    out = (w.reshape(c, n * m).T @ mats_flat).reshape(n, m, d, d)
    return out.transpose(0, 2, 1, 3).reshape(n * d, m * d)


# ---------------------------------------------------------------------------------------------- likelihood
def repeated_input_count(x: np.ndarray) -> int:
    """Number M of identical input blocks x = [x₀; x₀; …; x₀] (1 when the inputs do not repeat)."""
    n = x.shape[0]
    hits = np.flatnonzero((x[1:] == x[0]).all(axis=1)) + 1
    if hits.size == 0:
        return 1
    block = int(hits[0])
    if n % block or not (x.reshape(n // block, block, -1) == x[:block]).all():
        return 1
    return n // block


@dataclass(frozen=True)
class RepeatedInputs:
    """Demonstrations at M repeats of n inputs: the hyperparameter-free parts of the likelihood."""

    m: int  # number M of repeats
    x0: np.ndarray  # (n, n_inputs), the inputs of one repeat
    ybar: np.ndarray  # (n, D), mean over the repeats
    s: np.ndarray  # (D,), Σ_m Σ_i (y_mid − ȳ_id)²
    r: np.ndarray  # (n, n), distances between the inputs x0


def repeated_inputs(x: np.ndarray, y: np.ndarray) -> RepeatedInputs:
    m = repeated_input_count(x)
    x0 = x[: x.shape[0] // m]
    yy = y.reshape(m, x0.shape[0], -1)
    ybar = yy.mean(0)
    return RepeatedInputs(m, x0, ybar, ((yy - ybar) ** 2).sum(axis=(0, 1)), distance(x0, x0))


def repeated_lml(k: np.ndarray, noise: np.ndarray, data: RepeatedInputs, rbar: np.ndarray, need_grad: bool):
    """log N of M demonstrations sharing their inputs, and the pieces of its gradient.

    With M demonstrations at the same inputs, K_full = J_M ⊗ K + I_M ⊗ (I_n ⊗ Σ_ε). Rotating by an orthonormal basis
    whose first vector is 1/√M separates it into M K + I ⊗ Σ_ε for the mean residual √M r̄ and I ⊗ Σ_ε for the M − 1
    residuals around the mean: one n D × n D factorisation however many demonstrations.

    Parameters
    ----------
    k : ndarray, shape (n D, n D)
        The prior covariance K of one repeat (time-major, without noise).
    noise : ndarray, shape (D,)
        Σ_ε.
    rbar : ndarray, shape (n, D)
        Mean residual ȳ − m(x₀).

    Returns
    -------
    value : float
    w4 : ndarray, shape (n², D²) or None
        W = α αᵀ − (M K + N)⁻¹ arranged [(i, j), (d, e)] = W[(i, d), (j, e)]: d value / dθ = ½ M Σ W ∘ dK/dθ
        (Rasmussen & Williams eq. 5.9).
    alpha : ndarray, shape (n D,)
        (M K + N)⁻¹ √M r̄.
    noise_grad : ndarray, shape (D,) or None
        d value / d log σ²_d.
    """
    m, s = data.m, data.s
    n, d = rbar.shape
    cov = m * k
    cov[np.diag_indices(n * d)] += np.tile(noise, n)  # M K + I_n ⊗ Σ_ε
    value, alpha, wmat = gaussian_log_likelihood(cov, np.sqrt(m) * rbar.ravel(),
                                                 "the kernel matrix of the demonstrations", need_grad)
    value += -0.5 * (s / noise).sum() - 0.5 * (m - 1) * n * (np.log(noise).sum() + d * _LOG_2PI)
    if not need_grad:
        return value, None, alpha, None
    w4 = wmat.reshape(n, d, n, d).transpose(0, 2, 1, 3).reshape(n * n, d * d)
    diag_w = np.diagonal(wmat).reshape(n, d).sum(0)
    return value, w4, alpha, 0.5 * noise * diag_w + 0.5 * s / noise - 0.5 * (m - 1) * n


def kernel_gradients(w4: np.ndarray, mats_flat: np.ndarray, kernels: list[Kernel], data: RepeatedInputs,
                     weights: np.ndarray | None = None) -> list[np.ndarray]:
    """d value / dθ of every scalar kernel of K = Σ_c (w_c k_c) ⊗ B_c: ½ M Σ_ij (W ∘ B_c)_ij w_c,ij dk_c,ij / dθ.

    ``weights`` (C, n, n) multiplies each scalar kernel (GMRGP: h_ℓ(x_i) h_ℓ(x_j)); None for none (MOGP).
    """
    n = data.r.shape[0]
    wt = w4 @ mats_flat.T  # contract W with every B_c once, (n², C)
    grads = []
    for c, k in enumerate(kernels):
        dk = k.gradient_from_distance(data.r)  # (n, n, n_theta)
        if weights is not None:
            dk = dk * weights[c][:, :, None]
        grads.append(0.5 * data.m * (wt[:, c] @ dk.reshape(n * n, -1)))
    return grads


@dataclass(frozen=True)
class FitBox:
    """The box of a fit: log-space bounds of the lengthscales (2,) and noise variances (n_outputs, 2); when derived
    from the data, the outputs' standard deviations (n_outputs,) and the offset n Σ_d log σ_d with which the
    log-likelihood becomes that of the standardised outputs (log p(y / σ) = log p(y) + n Σ_d log σ_d)."""

    lengthscales: np.ndarray
    noise: np.ndarray
    std: np.ndarray | None = None
    offset: float = 0.0


def _bound_hits(theta: np.ndarray, lo: np.ndarray, hi: np.ndarray, names: list, tol: float = 1e-6) -> tuple:
    """A :class:`BoundHit` for each named entry of θ (log space where bounded) within ``tol`` of a bound."""
    hits = []
    for i, name in enumerate(names):
        if name is None or not lo[i] < hi[i]:
            continue
        for side, b in (("lower", lo[i]), ("upper", hi[i])):
            if np.isfinite(b) and abs(theta[i] - b) <= tol:
                hits.append(BoundHit(name, side, float(np.exp(b))))
    return tuple(hits)


def _widening_gains(model, terms, hits: tuple, names: list, theta: np.ndarray) -> tuple:
    """The hits with their :attr:`BoundHit.gain`: log-likelihood at θ_i moved by each of WIDEN_FACTORS beyond the
    bound (θ in log space, the other entries fixed), minus the fitted one; two likelihood evaluations per hit."""
    if not hits:
        return hits
    base = model._lml(terms, need_grad=False)[0]
    out = []
    for h in hits:
        i = names.index(h.name)
        gains = []
        for factor in WIDEN_FACTORS:
            moved = theta.copy()
            moved[i] += np.log(factor) if h.side == "upper" else -np.log(factor)
            try:
                gains.append(model._with_theta(moved)._lml(terms, need_grad=False)[0] - base)
            except (np.linalg.LinAlgError, ValueError, FloatingPointError):
                continue  # the likelihood cannot be evaluated there: no evidence either way
        out.append(BoundHit(h.name, h.side, h.bound, float(max(gains)) if gains else float("nan")))
    return tuple(out)


def _meaning(hit: BoundHit) -> str:
    """What a hyperparameter on this bound means for the model."""
    if hit.name.startswith("lengthscales_") and hit.side == "upper":
        return ("a lengthscale longer than the motion: that component's correlation stays near 1 over its whole time "
                "span, so its GP part is a smooth offset of the GMR mean there (usually harmless)")
    if hit.name.startswith("lengthscales_"):
        return "a lengthscale at the sampling step: that component's deviations are uncorrelated from sample to sample"
    if hit.name.startswith("noise_variance_") and hit.side == "upper":
        return "the demonstrations scatter around the prior mean more than the box allows"
    if hit.name.startswith("noise_variance_"):
        return "the demonstrations follow the prior mean to within the smallest noise the box allows"
    return "the optimum may lie outside the box"


def bound_message(hits: tuple) -> str:
    """The BoundWarning for the hits that widening the box would change (empty when there are none)."""
    acting = [h for h in hits if h.matters]
    if not acting:
        return ""
    parts = [f"{h.name} on its {h.side} bound {h.bound:.4g} ({_meaning(h)}; "
             + (f"widening the box gains {h.gain:.3g} in log-likelihood)" if np.isfinite(h.gain) else "unchecked)")
             for h in acting]
    quiet = [h.name for h in hits if not h.matters]
    rest = (f" Also on a bound, without effect on the fit (widening would gain < {WIDEN_GAIN:g} nat): "
            f"{', '.join(quiet)}." if quiet else "")
    return ("maximum-likelihood hyperparameters constrained by their box: " + "; ".join(parts)
            + ". Widen lengthscale_bounds / noise_bounds (a (low, high) pair) past these bounds, or give the values "
            "you want as the initial values with a fixed box (low == high)." + rest)


# ---------------------------------------------------------------------------------------------- conditioning
def _tri_inverse(chol: np.ndarray) -> np.ndarray:
    """L⁻¹ of a lower-triangular factor (LAPACK dtrtri; L has a positive diagonal, checked by :func:`cholesky`)."""
    inv, info = lapack.dtrtri(chol, lower=1)
    if info != 0:  # pragma: no cover - cholesky rejected zero pivots
        raise ValueError(f"triangular inverse failed (info {info})")
    return inv


@dataclass(frozen=True)
class Factor:
    """Cholesky factor of K + N over a conditioning set, kept with its inverse and the solved residual.

    chol : L with K + N = L Lᵀ (lower); inv : L⁻¹ (lower); resid : y − m(x) (flat); z : L⁻¹ (y − m(x));
    alpha : (K + N)⁻¹ (y − m(x)).
    """

    chol: np.ndarray
    inv: np.ndarray
    resid: np.ndarray
    z: np.ndarray
    alpha: np.ndarray = field(init=False, repr=False)  # (K + N)⁻¹ (y − m(x)) = L⁻ᵀ z, computed once

    def __post_init__(self) -> None:
        object.__setattr__(self, "alpha", self.inv.T @ self.z)

    @classmethod
    def empty(cls) -> Factor:
        return cls(np.zeros((0, 0)), np.zeros((0, 0)), np.zeros(0), np.zeros(0))

    @property
    def size(self) -> int:
        return self.z.shape[0]

    def with_residual(self, resid: np.ndarray) -> Factor:
        """The same factor for another residual y − m(x) of the same conditioning set (its inputs and noises): what
        :meth:`extend` of an empty factor gives for that residual, without factorising again."""
        return Factor(self.chol, self.inv, resid, self.inv @ resid)

    def extend(self, k21: np.ndarray, k22: np.ndarray, r2: np.ndarray, what: str, remedy: str) -> Factor:
        """The factor of the set extended by a block: K₂₁ (k, n) with the old set, K₂₂ + N₂ (k, k), residual r₂.

        [[L₁, 0], [B, L₂]] with B = K₂₁ L₁⁻ᵀ and L₂ L₂ᵀ = K₂₂ + N₂ − B Bᵀ (the covariance of the new block given the
        old one): cost O(n² k + n k² + k³) for n old rows, none of them refactorised.
        """
        n1, k = self.size, k22.shape[0]
        if n1 == 0:  # the first block: a plain factorisation
            l2 = cholesky(0.5 * (k22 + k22.T), what, remedy)
            l2inv = _tri_inverse(l2)
            return Factor(l2, l2inv, r2, l2inv @ r2)
        b = k21 @ self.inv.T
        schur = k22 - b @ b.T
        l2 = cholesky(0.5 * (schur + schur.T), what, remedy)
        l2inv = _tri_inverse(l2)
        chol = np.zeros((n1 + k, n1 + k))
        inv = np.zeros((n1 + k, n1 + k))
        chol[:n1, :n1], chol[n1:, :n1], chol[n1:, n1:] = self.chol, b, l2
        inv[:n1, :n1], inv[n1:, :n1], inv[n1:, n1:] = self.inv, -l2inv @ (b @ self.inv), l2inv
        z = np.concatenate([self.z, l2inv @ (r2 - b @ self.z)])
        return Factor(chol, inv, np.concatenate([self.resid, r2]), z)

    def delete(self, start: int, stop: int, what: str, remedy: str) -> Factor:
        """The factor without rows and columns start … stop − 1.

        With L = [[L₁₁, 0, 0], [L₂₁, L₂₂, 0], [L₃₁, L₃₂, L₃₃]], the result is [[L₁₁, 0], [L₃₁, L₃₃']] with
        L₃₃' L₃₃'ᵀ = L₃₃ L₃₃ᵀ + L₃₂ L₃₂ᵀ: only the t trailing rows are refactorised, cost O(t³ + t² n).
        """
        lo = self.chol
        l31, l32, l33 = lo[stop:, :start], lo[stop:, start:stop], lo[stop:, stop:]
        t = l33.shape[0]
        l3 = cholesky(l33 @ l33.T + l32 @ l32.T, what, remedy) if t else np.zeros((0, 0))
        l3inv = _tri_inverse(l3) if t else l3
        inv11 = self.inv[:start, :start]
        chol = np.zeros((start + t, start + t))
        inv = np.zeros_like(chol)
        chol[:start, :start], chol[start:, :start], chol[start:, start:] = lo[:start, :start], l31, l3
        inv[:start, :start], inv[start:, :start], inv[start:, start:] = inv11, -l3inv @ (l31 @ inv11), l3inv
        r = np.concatenate([self.resid[:start], self.resid[stop:]])
        z = np.concatenate([self.z[:start], l3inv @ (self.resid[stop:] - l31 @ self.z[:start])])
        return Factor(chol, inv, r, z)


_Model = TypeVar("_Model")  # condition returns a new model of the caller's class


def fit_box(x: np.ndarray, y: np.ndarray, lengthscale_bounds, noise_bounds) -> FitBox:
    """The box of the fit (:class:`FitBox`): the given (low, high), or when None the data's by the rule of
    :mod:`gmrgp._scales` (the sampling step and extent of x, the variance of each output of y)."""
    if lengthscale_bounds is None:
        ls = _scales.lengthscale_bounds(x)
    else:
        ls = bounds_pair(lengthscale_bounds, "lengthscale_bounds")
    if noise_bounds is None:
        var = _scales.output_variances(y)
        noise = _scales.noise_bounds(var)
        box = FitBox(np.log(ls), np.log(noise), np.sqrt(var), 0.5 * y.shape[0] * float(np.log(var).sum()))
    else:
        box = FitBox(np.log(ls), np.log(np.tile(bounds_pair(noise_bounds, "noise_bounds"), (y.shape[1], 1))))
    return box


def maximise(model: _Model, terms, bounds: list, names: list, max_iter: int, box: FitBox | None = None,
             units: np.ndarray | None = None) -> tuple[_Model, Any]:
    """Maximum-likelihood θ of ``model`` (a :class:`GPConditioning`: its ``theta`` and the hooks ``_with_theta``
    and ``_lml``) by L-BFGS-B with analytic gradients, from ``theta`` clipped into ``bounds``.

    In the data's units when the box came from the data (``box.std`` set): L-BFGS-B stops when the objective
    gains less than a fraction of its own size, and takes steps of the size of the entries of θ, so the
    objective is the log-likelihood of the outputs divided by their standard deviations (``box.offset``) and the
    entries of θ that are not in log space are optimised divided by ``units`` (e.g. σ_d for MOGP's W and mean):
    the same iterations in any units. With an explicit noise box, the log-likelihood and θ as they are (as
    before that rule). ``fun`` of the result is −log-likelihood.

    Returns the model with the optimal θ and the optimiser's result, whose ``at_bounds`` lists a
    :class:`BoundHit` for every hyperparameter ``names[i]`` that ended on a bound (a :class:`BoundWarning`
    names them; fixed ones, low == high, and unnamed ones are not reported). Warns when it did not converge.
    """
    lo = np.array([-np.inf if b[0] is None else b[0] for b in bounds])
    hi = np.array([np.inf if b[1] is None else b[1] for b in bounds])
    offset = 0.0 if box is None else box.offset
    u = np.ones(lo.size) if units is None or box is None or box.std is None else units  # θ = u ∘ (θ / u)
    scaled = [(None if a is None else a / s, None if b is None else b / s) for (a, b), s in zip(bounds, u)]

    def objective(v):
        value, grad = model._with_theta(v * u)._lml(terms)
        return -(value + offset), -grad * u

    with single_thread_blas():
        result = minimize(objective, np.clip(model.theta, lo, hi) / u, jac=True, method="L-BFGS-B", bounds=scaled,
                          options={"maxiter": integer(max_iter, "max_iter", minimum=1)})
    result.x = result.x * u
    result.fun = float(result.fun) + offset
    if not result.success:
        warnings.warn(f"hyperparameter optimisation did not converge: {result.message}", RuntimeWarning,
                      stacklevel=3)
    fitted = model._with_theta(result.x)
    result.at_bounds = _widening_gains(fitted, terms, _bound_hits(result.x, lo, hi, names), names, result.x)
    message = bound_message(result.at_bounds)
    if message:
        warnings.warn(message, BoundWarning, stacklevel=3)
    return fitted, result


class GPConditioning:
    """Conditioning of a GP by block updates of its factor, for GMRGP and MOGP.

    The model provides ``_points(x)`` (the rows it needs of each point of the conditioning set, e.g. the inputs and
    what depends on them alone, and the prior mean (n, D)), ``_cross_cov(p1, p2)`` (prior covariance of two sets of
    such rows, (n1 D, n2 D)) and the attributes ``_factor`` (:class:`Factor`), ``_x_obs`` (the rows of the
    conditioning set, or None)
    and ``_n_fixed`` (points of the set that are not via-points, which come first: MOGP's demonstrations).
    """

    _remedy = "raise via_variance (the via-points' noise)"
    _what = "the via-point kernel matrix"

    # ------------------------------------------------------------------ likelihood of demonstrations
    def _y_columns(self) -> int | None:
        return self.n_outputs

    def _data(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        """Checked demonstrations x (n_points, n_inputs) and y (n_points, n_outputs)."""
        x = as_points(float_array(x, "x"), "x", self.n_inputs, "input dimensions")
        y = as_points(float_array(y, "y"), "y", self._y_columns(), "output dimensions")
        if x.shape[0] != y.shape[0]:
            raise ValueError(f"x has {x.shape[0]} rows but y has {y.shape[0]}")
        return x, y

    def log_marginal_likelihood(self, x: ArrayLike, y: ArrayLike, eval_gradient: bool = False,
                                engine: str = "auto") -> float | tuple[float, np.ndarray]:
        """log p(y | x) of demonstrations under the prior (the data and via-points the model holds are ignored).

        Parameters
        ----------
        x : array-like, shape (n_points, n_inputs)
            Demonstrations stacked one after the other; when they share their inputs the exact repeated-input
            structure is used (cost of one demonstration).
        y : array-like, shape (n_points, n_outputs)
        eval_gradient : bool
            Also return the gradient w.r.t. ``theta``.
        engine : {'auto', 'dense', 'statespace'}
            As in ``fit`` (the GMR-based GP; MOGP has the dense engine only).

        Returns
        -------
        float, or (float, ndarray of the shape of ``theta``) with ``eval_gradient``
        """
        self._check_ready()
        eval_gradient = flag(eval_gradient, "eval_gradient")
        x, y = self._data(x, y)
        value, grad = self._lml(self._likelihood_terms(x, y, engine), eval_gradient)
        return (value, grad) if eval_gradient else value

    def _lml(self, terms, need_grad: bool = True) -> tuple[float, np.ndarray]:
        """The hook :func:`maximise` needs: the log marginal likelihood of ``terms`` (what ``_likelihood_terms``
        made of the data) and, with ``need_grad``, its gradient w.r.t. ``theta``."""
        raise NotImplementedError

    def _with_theta(self: _Model, theta: np.ndarray) -> _Model:
        """The hook :func:`maximise` needs: a copy of the model with hyperparameters ``theta``."""
        raise NotImplementedError

    # ------------------------------------------------------------------ prediction
    def _predict_one(self, x) -> tuple[np.ndarray, np.ndarray] | None:
        """A fast path for one input, or None (then x is checked and goes the general way)."""
        return None

    def predict(
        self, x: ArrayLike, full_cov: bool = False, include_noise: bool = False
    ) -> tuple[np.ndarray, np.ndarray]:
        """Mean and covariance of the GP (prior, or posterior given its conditioning set).

        Parameters
        ----------
        x : array-like, shape (n_points, n_inputs)
        full_cov : bool
            False: marginal covariances (n_points, n_outputs, n_outputs), never an N x N matrix, computed in blocks
            of points (memory bounded by a block, whatever N).
            True: the joint covariance (n_points * n_outputs, n_points * n_outputs), time-major.
        include_noise : bool
            Add the observation noise Σ_ε (noisy predictions of a new demonstration).

        Returns
        -------
        mean : ndarray, shape (n_points, n_outputs)
        cov : ndarray, shape (n_points, n_outputs, n_outputs) or (n_points * n_outputs, n_points * n_outputs)
        """
        self._check_ready()
        full_cov, include_noise = flag(full_cov, "full_cov"), flag(include_noise, "include_noise")
        out = None if full_cov else self._predict_one(x)
        if out is None:
            x = as_points(float_array(x, "x"), "x", self.n_inputs, "input dimensions")
            out = self._predict_joint(x) if full_cov else self._predict_marginal(x)
        mean, cov = out
        if include_noise:
            noise = self._default_via_variance()  # Σ_ε
            if full_cov:
                cov[np.diag_indices(cov.shape[0])] += np.tile(noise, mean.shape[0])
            else:
                cov += np.diag(noise)
        return mean, cov

    # ------------------------------------------------------------------ conditioning

    def _points(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Rows of the conditioning set for inputs x (here the inputs themselves) and the prior mean (n, D)."""
        raise NotImplementedError

    def _fresh(self) -> None:
        self.__dict__.pop("_unchanged", None)  # what a model that reuses gains learns of its parent

    def _set_terms(self, via) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The rows of ``via``'s points (:meth:`_points`), their prior mean (V, D) and K(x_v, x_v) + blockdiag(Σ_v):
        what the factor of a block needs besides the values y."""
        d = via.y.shape[1]
        v = len(via)
        pts, mean = self._points(via.x)
        k22 = self._cross_cov(pts, pts)
        idx = np.arange(v)
        k22.reshape(v, d, v, d)[idx, :, idx, :] += via.via_variance  # + blockdiag(Σ_v)
        return pts, mean, k22

    def _extended(self, factor: Factor, x_obs: np.ndarray | None, via) -> tuple:
        """(factor, x_obs) with the points of ``via`` appended (block extension)."""
        d = via.y.shape[1]
        v = len(via)
        pts, mean, k22 = self._set_terms(via)
        r2 = (via.y - mean).ravel()
        if x_obs is None:
            return factor.extend(np.zeros((v * d, 0)), k22, r2, self._what, self._remedy), pts
        k21 = self._cross_cov(pts, x_obs)
        return factor.extend(k21, k22, r2, self._what, self._remedy), np.vstack([x_obs, pts])

    def _without(self, drop: np.ndarray) -> tuple:
        """(factor, x_obs) without the via-points ``drop`` (indices into ``x_via_``), one block deletion each."""
        factor, x_obs, d = self._factor, self._x_obs, self.n_outputs
        for i in sorted((int(i) for i in drop), reverse=True):  # last first: the earlier rows keep their place
            j = self._n_fixed + i
            factor = factor.delete(j * d, (j + 1) * d, self._what, self._remedy)
            x_obs = np.delete(x_obs, j, axis=0)
        return factor, (x_obs if x_obs is not None and x_obs.shape[0] else None)

    def _conditioned(self, keep: np.ndarray, append):
        """The model holding ``via.take(keep).then(append)``: delete the dropped blocks, extend by the new ones."""
        n_old = 0 if self.x_via_ is None else self.x_via_.shape[0]
        factor, x_obs = self._factor, self._x_obs
        unchanged = n_old  # leading via-points whose rows of the factor stay as they are
        if keep.size < n_old:
            dropped = np.setdiff1d(np.arange(n_old), keep)
            factor, x_obs = self._without(dropped)
            unchanged = int(dropped[0])
        if len(append):
            factor, x_obs = self._extended(factor, x_obs, append)
        via = append
        if keep.size:
            held = self.via.take(keep)
            via = held.then(append) if len(append) else held
        return self._with_via(via, _factor=factor, _x_obs=x_obs, _unchanged=unchanged)

    @renamed_keywords(noise_variance="via_variance")
    def condition(self: _Model, x_via: ArrayLike, y_via: ArrayLike, via_variance: ArrayLike | None = None) -> _Model:
        """A new model conditioned on via-points (and on those this model already holds).

        Incremental: the Cholesky factor L of the conditioning set (n rows) is extended by a block,
        [[L, 0], [B, L₂]] with B = K₂₁ L⁻ᵀ, L₂ L₂ᵀ = K₂₂ + N₂ − B Bᵀ, at a cost O(n² k + n k² + k³) for k new rows
        (k = D · new via-points), instead of O((n + k)³) from scratch. A new via-point at the input of a held one is
        merged with it (product of Gaussians): that block is deleted and the merged one appended.

        Parameters
        ----------
        x_via : array-like, shape (n_via, n_inputs)
        y_via : array-like, shape (n_via, n_outputs)
        via_variance : None, float, array-like of shape (n_via,) or (n_via, n_outputs, n_outputs)
            Observation noise variance of each via-point (formerly ``noise_variance``, deprecated): None uses the
            model's Σ_ε; a scalar or one variance per point gives
            σ² I; a covariance per point allows any shape (zero makes a point exact).

        Returns
        -------
        The posterior, a new model; ``predict``, ``sample``, ``condition`` and ``replace_via_point`` work on it.
        """
        return super().condition(x_via, y_via, via_variance)

    @renamed_keywords(noise_variance="via_variance")
    def replace_via_point(self: _Model, index: int, x_via: ArrayLike, y_via: ArrayLike,
                          via_variance: ArrayLike | None = None) -> _Model:
        """A new model in which via-point ``index`` is moved to (x_via, y_via) with a new noise.

        The factor is updated, not recomputed: the point's block is deleted (the rows after it are refactorised,
        O(t³ + t² n) for t later rows of n) and the moved point is appended by a block extension (O(n² D)).
        The result equals conditioning the prior on the new set of via-points.

        Parameters
        ----------
        index : int
            Index into ``x_via_`` (negative counts from the end).
        x_via : array-like, shape (1, n_inputs)
        y_via : array-like, shape (1, n_outputs)
        via_variance : None, float or array-like
            As in :meth:`condition` (None: the model's default rule).
        """
        n = 0 if self.x_via_ is None else self.x_via_.shape[0]
        i = integer(index, "index")
        if not -n <= i < n:
            raise ValueError(f"index must lie in [{-n}, {n - 1}] (the model holds {n} via-points), got {index}")
        new = self._checked_via(x_via, y_via, via_variance)
        if len(new) != 1:
            raise ValueError(f"x_via must hold one via-point to move via-point {i} to, got {len(new)}")
        return self._conditioned(*self._plan(new, drop=i % n))
