"""What every model that conditions on via-points shares: checked via-points, duplicates merged, copies, samples.

The five conditioning models (GMRGP, MOGP, ProMP, KMP, GMRViaPoints) derive from :class:`ViaPointModel`.

Default noise of via-points (one rule for every model): ``via_variance=None`` uses the model's observation noise
Σ_ε when it has one (GMRGP and MOGP: the fitted noise; ProMP: the regression residual ``noise_variance_``), and
makes the via-points exact (zero noise) in the models without an observation noise (KMP, GMRViaPoints).

How closely a conditioned model passes its via-points: :meth:`ViaPointModel.via_residuals` (the rule for the miss
is in :class:`ViaResiduals`; a :class:`ViaPointMissWarning` names the points missed by more than 3 × their own
standard deviation, with a variance that hits them).

Duplicated via-points (inputs equal within :data:`X_RTOL`, relative to the largest input magnitude) are merged
deterministically, by :func:`merge_via_points`, before any factorisation: two observations of one point are one
observation with the product of their Gaussians (exact for every model here). When their total noise is (near)
zero in a direction in which their values differ, they contradict each other and :class:`IllConditionedError`
names both and the remedy — whatever a Cholesky factorisation would have done with them on this CPU.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import TypeVar

import numpy as np
from numpy.typing import ArrayLike

from .._checks import as_points, float_array, integer, real
from .._checks import random_state as checked_random_state
from .._deprecation import renamed_attribute, renamed_keywords, warn_deprecated
from .._derived import forwarded
from .linalg import IllConditionedError

__all__ = ["ViaPointModel", "ViaPoints", "ViaResiduals", "ViaPointMissWarning", "merge_via_points", "via_points",
           "X_RTOL", "VIA_VARIANCE_RTOL", "MISS_FACTOR"]

#: a via-point is missed when the posterior mean is further from it than this times its own standard deviation
MISS_FACTOR = 3.0

#: two via-point inputs closer than this times max(1, largest |input|) are the same input
X_RTOL = 1e-9
#: a total noise eigenvalue at most this times the model's prior variance scale counts as zero
VIA_VARIANCE_RTOL = 1e-9
#: values of duplicated via-points that differ by at most this times max(1, |y|) are equal
Y_RTOL = 1e-9


@dataclass(frozen=True)
class ViaPoints:
    """Via-points: inputs x (V, n_inputs), values y (V, n_outputs), their noise covariances ``via_variance``
    (V, n_outputs, n_outputs)."""

    x: np.ndarray
    y: np.ndarray
    via_variance: np.ndarray

    noise = renamed_attribute("noise", "via_variance")

    def __len__(self) -> int:
        return self.x.shape[0]

    def take(self, idx) -> ViaPoints:
        return ViaPoints(self.x[idx], self.y[idx], self.via_variance[idx])

    def then(self, other: ViaPoints) -> ViaPoints:
        return ViaPoints(np.vstack([self.x, other.x]), np.vstack([self.y, other.y]),
                         np.concatenate([self.via_variance, other.via_variance]))


class ViaPointMissWarning(UserWarning):
    """The posterior mean misses a via-point by more than its own standard deviation times a factor."""


@dataclass(frozen=True)
class ViaResiduals:
    """How closely a conditioned model's mean passes its via-points (:meth:`ViaPointModel.via_residuals`).

    The rule for the miss: for one via-point and one output, with the prior mean m and variance s_p² at the
    point's input and the point's own variance s_v², the posterior mean there is m + s_p² / (s_p² + s_v²) (y − m),
    so it misses the point by |y − m| · s_v² / (s_p² + s_v²): the further the point from the prior, relative to the
    prior's variance there, and the larger the point's variance, the larger the miss. With s_v² well below s_p²
    the miss is about |y − m| · s_v² / s_p², proportional to the point's variance. Several via-points and
    outputs follow the same rule with matrices.

    Attributes
    ----------
    x : ndarray, shape (n_via, n_inputs)
        The via-points' inputs (as the model holds them: duplicates merged).
    residual : ndarray, shape (n_via, n_outputs)
        y_via − posterior mean at x (a pose model, :class:`gmrgp.PoseGMRGP`: the tangent residuals at its prior
        mean, shape (n_via, D), the coordinates of its ``y_via_`` and ``via_variance_``).
    via_std : ndarray, shape (n_via, n_outputs)
        Each point's own standard deviation per output (the square root of its variance's diagonal).
    posterior_std : ndarray, shape (n_via, n_outputs)
        The posterior's marginal standard deviation there.
    ratio : ndarray, shape (n_via,)
        The largest |residual| / via_std over the outputs (0 for an exact point that is hit to rounding).
    factor : float
        The threshold on ``ratio`` above which a point counts as missed.
    """

    x: np.ndarray
    residual: np.ndarray
    via_std: np.ndarray
    posterior_std: np.ndarray
    ratio: np.ndarray
    factor: float

    @property
    def miss(self) -> np.ndarray:
        """Euclidean norm of each residual, shape (n_via,)."""
        return np.linalg.norm(self.residual, axis=1)

    @property
    def missed(self) -> np.ndarray:
        """Indices of the points missed by more than ``factor`` × their own standard deviation."""
        return np.flatnonzero(self.ratio > self.factor)

    def __repr__(self) -> str:
        return (f"ViaResiduals({self.x.shape[0]} via-points, largest miss {self.miss.max():.3g} "
                f"({self.ratio.max():.3g} x its std), {self.missed.size} missed beyond {self.factor:g} x std)")


def _via_variance_blocks(via_variance: ArrayLike | None, default: np.ndarray, n_via: int, n_out: int) -> np.ndarray:
    """Per-via-point noise covariances, shape (n_via, n_out, n_out)."""
    if via_variance is None:
        out = np.zeros((n_via, n_out, n_out))
        np.einsum("vii->vi", out)[...] = default  # Σ_ε on every diagonal
        return out
    if isinstance(via_variance, (float, int)) and not isinstance(via_variance, bool) \
            and 0.0 <= float(via_variance) < math.inf:  # one variance for all (a re-planner's every cycle): σ² I
        out = np.zeros((n_via, n_out, n_out))
        out.reshape(n_via, n_out * n_out)[:, :: n_out + 1] = float(via_variance)
        return out
    arr = float_array(via_variance, "via_variance")
    if not np.isfinite(arr).all():
        raise ValueError("via_variance contains non-finite value(s) (NaN or inf)")
    if arr.ndim == 0:
        arr = np.full(n_via, float(arr))
    if arr.shape == (n_via,):
        if (arr < 0).any():
            raise ValueError(f"via_variance must be non-negative, got {arr}")
        return arr[:, None, None] * np.eye(n_out)
    if arr.shape == (n_via, n_out, n_out):
        if not np.allclose(arr, np.swapaxes(arr, 1, 2)):
            raise ValueError("via_variance covariances must be symmetric")
        scale = max(float(np.abs(arr).max()), 1e-300)
        if (np.linalg.eigvalsh(arr) < -1e-12 * scale).any():
            raise ValueError("via_variance covariances must be positive semi-definite")
        return arr.copy()
    raise ValueError(
        f"via_variance must be None, a scalar, shape ({n_via},) (one variance per via-point) or "
        f"({n_via}, {n_out}, {n_out}) (one covariance per via-point), got shape {arr.shape}"
    )


def via_points(x_via: ArrayLike, y_via: ArrayLike, via_variance: ArrayLike | None, n_inputs: int | None,
               n_outputs: int, default_variance: np.ndarray, input_name: str = "input dimensions") -> ViaPoints:
    """Checked via-points of any model: x (V, n_inputs), y (V, n_outputs) and noise covariances (V, D, D)."""
    xv = as_points(float_array(x_via, "x_via"), "x_via", n_inputs, input_name)
    yv = as_points(float_array(y_via, "y_via"), "y_via", n_outputs, "output dimensions")
    if yv.shape[0] != xv.shape[0]:
        raise ValueError(f"y_via has {yv.shape[0]} rows but x_via has {xv.shape[0]} (one per via-point)")
    return ViaPoints(xv, yv, _via_variance_blocks(via_variance, default_variance, xv.shape[0], n_outputs))


def _fuse(y1, n1, y2, n2, scale: float, names: tuple[str, str], x) -> tuple[np.ndarray, np.ndarray]:
    """Product of N(y1, n1) and N(y2, n2) in the gain form (singular noises allowed), or IllConditionedError."""
    total = 0.5 * (n1 + n2 + (n1 + n2).T)
    vals, vecs = np.linalg.eigh(total)
    null = vecs[:, vals <= VIA_VARIANCE_RTOL * scale]  # directions with (near) zero total noise
    diff = y2 - y1
    if null.size and np.abs(null.T @ diff).max() > Y_RTOL * max(1.0, np.abs(y1).max(), np.abs(y2).max()):
        raise IllConditionedError(
            f"{names[0]} and {names[1]} share the input x = {np.round(x, 12).tolist()} but ask for different values "
            f"{y1.tolist()} and {y2.tolist()} with (near) zero total noise: give them a positive via_variance, "
            "or remove one of them"
        )
    inv = np.where(vals > VIA_VARIANCE_RTOL * scale, 1.0 / np.where(vals > 0, vals, 1.0), 0.0)
    gain = n1 @ (vecs * inv) @ vecs.T  # G = N₁ (N₁ + N₂)⁺
    noise = n1 - gain @ n1
    return y1 + gain @ diff, 0.5 * (noise + noise.T)


def merge_via_points(old: ViaPoints | None, new: ViaPoints, scale: float = 1.0) -> tuple[np.ndarray, ViaPoints]:
    """Old and new via-points with duplicated inputs merged (see the module docstring).

    Parameters
    ----------
    old : ViaPoints or None
        The via-points a model already holds (numbered first in error messages).
    new : ViaPoints
    scale : float
        The model's prior variance scale: a total noise below ``VIA_VARIANCE_RTOL * scale`` is zero.

    Returns
    -------
    keep : ndarray of int
        Indices of the old via-points left unchanged, in order.
    append : ViaPoints
        The via-points that follow them: old ones merged with a new duplicate (in their order), then the new ones
        that duplicate nothing, in their order. ``old.take(keep).then(append)`` is the merged set.
    """
    n_old = 0 if old is None else len(old)
    full = new if old is None else old.then(new)
    if full.x.shape[1] == 1:  # held via-points never duplicate each other: any duplicate involves a new one
        xs = sorted(full.x[:, 0].tolist())  # a few floats: Python beats numpy's per-call overhead
        tol = X_RTOL * max(1.0, -xs[0], xs[-1])  # (the largest |x|)
        clear = all(b - a > tol for a, b in zip(xs, xs[1:]))
    else:
        tol = X_RTOL * max(1.0, float(np.abs(full.x).max()))
        gap = np.sqrt(((full.x[n_old:, None, :] - full.x[None, :, :]) ** 2).sum(-1))  # new (rows) to all
        gap[np.arange(len(new)), n_old + np.arange(len(new))] = np.inf
        clear = not (gap <= tol).any()
    if clear:  # the common case: no duplicate
        return np.arange(n_old), new
    xs, ys, ns = list(full.x), list(full.y), list(full.via_variance)
    alive = np.ones(len(full), dtype=bool)
    for j in range(n_old, len(full)):  # each new point against every earlier one (short axis)
        dist = np.sqrt(((full.x[:j] - full.x[j]) ** 2).sum(axis=1))
        hits = np.flatnonzero((dist <= tol) & alive[:j])
        if hits.size:
            i = int(hits[0])
            names = (f"via-point {i}", f"via-point {j}")
            if n_old:
                names = tuple(f"{n} (counting the model's {n_old} via-points first)" if k else n
                              for k, n in enumerate(names))
            ys[i], ns[i] = _fuse(ys[i], ns[i], ys[j], ns[j], scale, names, xs[i])
            alive[j] = False
    changed = np.array([i < n_old and (not np.array_equal(ys[i], full.y[i])
                                       or not np.array_equal(ns[i], full.via_variance[i])) for i in range(len(full))],
                       dtype=bool)
    keep = np.flatnonzero(alive[:n_old] & ~changed[:n_old])
    rest = np.r_[np.flatnonzero(changed[:n_old]), n_old + np.flatnonzero(alive[n_old:])].astype(int)
    merged = ViaPoints(np.array(xs)[rest].reshape(-1, full.x.shape[1]), np.array(ys)[rest].reshape(-1, full.y.shape[1]),
                       np.array(ns)[rest].reshape(-1, *full.via_variance.shape[1:]))
    return keep, merged


_Model = TypeVar("_Model", bound="ViaPointModel")  # condition returns a new model of the caller's class


class ViaPointModel:
    """Base of the models that condition on via-points: validation, merging, copies and joint samples.

    Subclasses set ``x_via_``, ``y_via_``, ``via_variance_`` (None before any via-point) and define
    :meth:`_conditioned` and, when they have one, :meth:`_default_via_variance`; ``n_inputs`` and ``n_outputs`` are
    those of the attribute ``gmr`` unless a subclass defines them.
    """

    x_via_: np.ndarray | None = None
    y_via_: np.ndarray | None = None
    via_variance_: np.ndarray | None = None
    noise_via_ = renamed_attribute("noise_via_", "via_variance_")
    _input_name = "input dimensions"
    _joint = True  # predict(x, full_cov=True) exists: joint samples

    # ------------------------------------------------------------------ hooks
    n_inputs = forwarded("gmr.n_inputs", "Number of input dimensions (those of the model's GMR unless the model "
                                         "says otherwise).")
    n_outputs = forwarded("gmr.n_outputs", "Number of output dimensions (those of the model's GMR unless the model "
                                           "says otherwise).")

    def _default_via_variance(self) -> np.ndarray:
        """The noise variances (n_outputs,) of via-points given without one: zero unless the model has Σ_ε."""
        return np.zeros(self.n_outputs)

    def _via_scale(self) -> float:
        """Prior variance scale against which a via-point noise counts as zero."""
        return 1.0

    def _check_ready(self) -> None:
        """Raise NotFittedError when the model cannot condition yet."""

    def _conditioned(self, keep: np.ndarray, append: ViaPoints) -> ViaPointModel:
        """A new model holding ``self.via.take(keep).then(append)``."""
        raise NotImplementedError

    def _fresh(self) -> None:
        """Reset per-object caches of a copy (see :meth:`_replace`)."""

    def _posterior_at_via(self) -> tuple[np.ndarray, np.ndarray]:
        """y_via_ − the posterior mean at x_via_ (n_via, D) and the posterior's marginal variances there (n_via, D),
        in the coordinates of ``y_via_`` and ``via_variance_`` (a pose model: tangent residuals at its prior mean)."""
        mean, cov = self.predict(self.x_via_)
        return self.y_via_ - mean, np.einsum("vii->vi", cov)

    def _condition_held(self, x_via: np.ndarray, y_via: np.ndarray, via_variance: np.ndarray) -> ViaPointModel:
        """:meth:`condition` on points given in the coordinates of ``y_via_`` and ``via_variance_``."""
        return self.condition(x_via, y_via, via_variance)

    def _ensure_derived(self) -> None:
        """Compute what the model derives from its constructor's arguments on first use (:mod:`gmrgp._derived`)."""

    # ------------------------------------------------------------------ shared
    @property
    def via(self) -> ViaPoints | None:
        """The via-points the model holds (None for none)."""
        return None if self.x_via_ is None else ViaPoints(self.x_via_, self.y_via_, self.via_variance_)

    def _replace(self, **changes) -> ViaPointModel:
        """A shallow copy with some attributes changed (the arrays are shared: models never modify them).

        The one place where models are copied; :meth:`_fresh` then resets the copy's own caches.
        """
        self._ensure_derived()  # a copy holds the values derived from the arguments, never derives them again
        new = object.__new__(type(self))
        new.__dict__.update(self.__dict__)
        new.__dict__.update(changes)
        new._fresh()
        return new

    def _with_via(self, via: ViaPoints | None, **changes) -> ViaPointModel:
        """:meth:`_replace` that also sets the via-point attributes."""
        if via is None or len(via) == 0:
            return self._replace(x_via_=None, y_via_=None, via_variance_=None, **changes)
        return self._replace(x_via_=via.x, y_via_=via.y, via_variance_=via.via_variance, **changes)

    def _checked_via(self, x_via, y_via, via_variance) -> ViaPoints:
        return via_points(x_via, y_via, via_variance, self.n_inputs, self.n_outputs, self._default_via_variance(),
                          self._input_name)

    def _plan(self, new: ViaPoints, drop: int | None = None) -> tuple[np.ndarray, ViaPoints]:
        """(keep, append) for adding ``new`` to the held via-points, without via-point ``drop``."""
        old = self.via
        if drop is not None:
            old = old.take(np.delete(np.arange(len(old)), drop))
            keep, append = merge_via_points(old if len(old) else None, new, self._via_scale())
            return np.delete(np.arange(len(self.via)), drop)[keep], append
        return merge_via_points(old, new, self._via_scale())

    @renamed_keywords(noise_variance="via_variance")
    def condition(self: _Model, x_via: ArrayLike, y_via: ArrayLike, via_variance: ArrayLike | None = None) -> _Model:
        """A new model conditioned on via-points (and on those this model already holds).

        Parameters
        ----------
        x_via : array-like, shape (n_via, n_inputs)
        y_via : array-like, shape (n_via, n_outputs)
        via_variance : None, float, array-like of shape (n_via,) or (n_via, n_outputs, n_outputs)
            Noise variance of each via-point (formerly ``noise_variance``, still accepted with a
            DeprecationWarning): None follows the default rule of :mod:`gmrgp._via` (the model's observation
            noise, or exact); a scalar or one variance per point gives σ² I; a covariance per point allows any shape
            (zero makes a point exact). Duplicated inputs are merged (product of Gaussians).

        Returns
        -------
        The conditioned model (a new object; this one is unchanged).
        """
        self._check_ready()
        return self._conditioned(*self._plan(self._checked_via(x_via, y_via, via_variance)))

    def via_residuals(self, factor: float = MISS_FACTOR, warn: bool = True) -> ViaResiduals:
        """How closely the posterior mean passes each via-point, and a warning for the points it misses.

        A point is missed when the mean is further from it, in some output, than ``factor`` times the point's own
        standard deviation (the square root of its variance); the rule that sets the miss is in
        :class:`ViaResiduals`. To pass closer to a missed point, lower its variance: the miss shrinks about in
        proportion to it.

        Parameters
        ----------
        factor : float, default 3.0
            Threshold on |residual| / the point's standard deviation.
        warn : bool, default True
            Issue a :class:`ViaPointMissWarning` naming the missed points (with a variance that would hit them).

        Returns
        -------
        ViaResiduals
        """
        factor = real(factor, "factor", low=0.0, low_open=True)
        if not isinstance(warn, (bool, np.bool_)):
            raise TypeError(f"warn must be a bool, got {type(warn).__name__} {warn!r}")
        if self.x_via_ is None:
            raise ValueError(f"this {type(self).__name__} holds no via-points: condition it first")
        residual, post_var = self._posterior_at_via()
        via_var = np.einsum("vii->vi", self.via_variance_)
        via_std = np.sqrt(np.maximum(via_var, 0.0))
        floor = np.sqrt(VIA_VARIANCE_RTOL * self._via_scale())  # an exact point: hit to rounding
        ratio = (np.abs(residual) / np.maximum(via_std, floor)).max(axis=1)
        out = ViaResiduals(self.x_via_.copy(), residual, via_std,
                           np.sqrt(np.maximum(post_var, 0.0)), ratio, factor)
        if warn and out.missed.size:
            lines = []
            for v in out.missed:
                d = int(np.argmax(np.abs(residual[v]) / np.maximum(via_std[v], floor)))
                hint = self._variance_to_hit(int(v), out)
                lines.append(f"via-point {v} (x = {np.round(self.x_via_[v], 6).tolist()}) by {abs(residual[v, d]):.3g}"
                             f" in output {d}, {ratio[v]:.1f} x its std {via_std[v, d]:.3g}"
                             + ("" if hint is None else f" (with its variance divided by {hint:.3g}, i.e. a "
                                                        f"via_variance of {via_var[v, d] / hint:.2g}, the mean passes "
                                                        f"within {factor:g} x its std: checked)"))
            warnings.warn(f"the posterior mean misses {'; '.join(lines)}. The miss grows with the point's distance "
                          "from the prior mean relative to the prior's variance there (gmrgp.ViaResiduals): lower "
                          "the via-point's variance to pass closer, or accept the miss if the point was a soft "
                          "target", ViaPointMissWarning, stacklevel=2)
        return out

    def _variance_to_hit(self, v: int, residuals: ViaResiduals, tries: int = 12) -> float | None:
        """The divisor of via-point ``v``'s variance (a power of 4 times the first guess) with which the mean passes
        within ``factor`` × its std, found by conditioning again; None if ``tries`` divisions do not.

        Dividing the variance N of a held point by q is conditioning once more on the same point with variance
        N / (q − 1): duplicates merge by the product of their Gaussians, exactly, in every model.
        """
        if not (self.via_variance_[v] > 0).any():
            return None
        x, y = self.x_via_[v:v + 1], self.y_via_[v:v + 1]
        divisor = max(2.0, (residuals.ratio[v] / residuals.factor) ** 2)  # the miss ∝ the variance when it is small
        for _ in range(tries):
            post = self._condition_held(x, y, self.via_variance_[v:v + 1] / (divisor - 1.0))
            at = int(np.argmin(np.abs(post.x_via_ - x).sum(axis=1)))  # the merged point
            if post.via_residuals(residuals.factor, warn=False).ratio[at] <= residuals.factor:
                return divisor
            divisor *= 4.0
        return None

    def sample(self, x: ArrayLike, n_samples: int = 1,
               random_state: int | np.random.Generator | None = None) -> np.ndarray:
        """Joint samples of the trajectory at x, shape (n_samples, n_points, n_outputs).

        Drawn from ``predict(x, full_cov=True)`` with a symmetric square root (robust to a rank-deficient
        covariance, e.g. at exact via-points). ``random_state`` None: the model's ``random_state`` if it has one.
        """
        if not self._joint:
            raise TypeError(f"{type(self).__name__} predicts marginal distributions only: it has no joint samples")
        n = integer(n_samples, "n_samples", minimum=1)
        rng = checked_random_state(getattr(self, "random_state", None) if random_state is None else random_state)
        mean, cov = self.predict(x, full_cov=True)
        vals, vecs = np.linalg.eigh(cov)
        root = vecs * np.sqrt(np.clip(vals, 0.0, None))  # cov = root rootᵀ
        z = rng.standard_normal((n, cov.shape[0]))
        return mean[None] + (z @ root.T).reshape(n, *mean.shape)


def __getattr__(name: str):
    if name == "NOISE_RTOL":  # renamed: one vocabulary (via_variance)
        warn_deprecated("gmrgp._engine.via.NOISE_RTOL", "VIA_VARIANCE_RTOL")
        return VIA_VARIANCE_RTOL
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
