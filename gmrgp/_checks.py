"""Validation at the public boundary: every error names the argument and what was expected.

Policy (every public function and constructor of gmrgp, and every field :func:`gmrgp.load` reads from a file):

- a value of the wrong *type* (a string where a number is expected, a float with a fraction where an integer is,
  a bool where a number is, an object that is not array-like) raises ``TypeError``;
- a value of the right type but the wrong *value* (out of range, NaN or infinite, the wrong shape, a ragged
  sequence, a covariance that is not positive definite) raises ``ValueError``;
- the message starts with the argument's name as the caller wrote it (``demos[2]``, ``reg``, ``n_samples``) and
  says what was expected and what was given;
- numerical failures are detected deterministically from the data (never by waiting for a factorisation to fail,
  which depends on rounding and so on the CPU) and raised with a remedy (``IllConditionedError``, a ValueError);
- using a model before ``fit`` raises :class:`NotFittedError`; a bad model file raises ``gmrgp.ModelFileError``
  (a ValueError).
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike


class NotFittedError(RuntimeError):
    """A model was used before :meth:`fit` (or ``from_params``) gave it its fitted attributes."""


class FittedCheck:
    """Mixin of the fitted models: :attr:`is_fitted` (the attribute ``_fitted_by`` exists) and :meth:`check_fitted`
    (:class:`NotFittedError` otherwise, with the hint ``_fit_hint``)."""

    _fitted_by = "means_"
    _fit_hint = "call fit or use from_params"

    @property
    def is_fitted(self) -> bool:
        """True once :meth:`fit` (or ``from_params``) has given the model its fitted attributes."""
        return hasattr(self, self._fitted_by)

    def check_fitted(self) -> None:
        """Raise :class:`NotFittedError` unless the model is fitted."""
        if not self.is_fitted:
            raise NotFittedError(f"this {type(self).__name__} is not fitted yet: {self._fit_hint}")


def integer(value, name: str, minimum: int | None = None) -> int:
    """``value`` as an int: TypeError for a non-integer type (bools, strings, fractional floats are not integers),
    ValueError below ``minimum``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} must be an integer, got {type(value).__name__} {value!r}")
    if not (isinstance(value, numbers.Integral) or (math.isfinite(value) and float(value).is_integer())):
        raise TypeError(f"{name} must be an integer, got {value!r}")
    out = int(value)
    if minimum is not None and out < minimum:
        raise ValueError(f"{name} must be at least {minimum}, got {out}")
    return out


def real(value, name: str, *, low: float | None = None, high: float | None = None, low_open: bool = False,
         high_open: bool = False) -> float:
    """``value`` as a finite float: TypeError for a non-number, ValueError when NaN, infinite or out of range
    (``low``/``high`` inclusive unless ``low_open``/``high_open``)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        if isinstance(value, np.ndarray) and value.ndim == 0 and np.issubdtype(value.dtype, np.number):
            value = value.item()
        else:
            raise TypeError(f"{name} must be a real number, got {type(value).__name__} {value!r}")
    out = float(value)
    if not math.isfinite(out):
        raise ValueError(f"{name} must be finite, got {out}")
    if low is not None and (out <= low if low_open else out < low):
        raise ValueError(f"{name} must be {'>' if low_open else '>='} {low}, got {out}")
    if high is not None and (out >= high if high_open else out > high):
        raise ValueError(f"{name} must be {'<' if high_open else '<='} {high}, got {out}")
    return out


def random_state(value, name: str = "random_state") -> np.random.Generator:
    """A numpy Generator from None, a non-negative integer, a SeedSequence or a Generator (returned as is)."""
    if value is None or isinstance(value, (np.random.Generator, np.random.SeedSequence)):
        return np.random.default_rng(value)
    seed = integer(value, name, minimum=0) if not isinstance(value, np.random.BitGenerator) else value
    return np.random.default_rng(seed)


def flag(value, name: str) -> bool:
    """``value`` as a bool: TypeError unless it is one (an array's truth value is never guessed)."""
    if not isinstance(value, (bool, np.bool_)):
        raise TypeError(f"{name} must be True or False, got {type(value).__name__} {value!r}")
    return bool(value)


def choice(value, name: str, options: tuple[str, ...]) -> str:
    """``value`` when it is one of the strings ``options``: TypeError for a non-string, ValueError otherwise."""
    if not isinstance(value, str):
        raise TypeError(f"{name} must be a string, one of {list(options)}, got {type(value).__name__} {value!r}")
    if value not in options:
        raise ValueError(f"{name} must be one of {list(options)}, got {value!r}")
    return value


def float_array(value, name: str) -> np.ndarray:
    """``value`` as a float ndarray: TypeError when it is not numeric (strings, objects), ValueError when ragged."""
    if isinstance(value, np.ndarray) and value.dtype.kind in "biuf":
        if value.dtype.kind == "b":
            raise TypeError(f"{name} must hold numbers, got an array of booleans")
        return value.astype(float, copy=False)
    if value is None or isinstance(value, (str, bytes)):
        raise TypeError(f"{name} must be array-like of numbers, got {type(value).__name__} {value!r}")
    try:
        arr = np.asarray(value, dtype=float)
    except ValueError as exc:
        if "inhomogeneous" in str(exc) or "sequence" in str(exc):
            raise ValueError(f"{name} is ragged (its rows have different lengths): {exc}") from None
        raise TypeError(f"{name} must hold numbers: {exc}") from None
    except TypeError as exc:
        raise TypeError(f"{name} must be array-like of numbers, got {type(value).__name__}: {exc}") from None
    return arr


#: smallest eigenvalue of a covariance scaled to unit diagonal below which it counts as singular (its condition
#: number in the scale of its own variables is then above 1e10: far from what rounding gives on any CPU, d·ε ≈ 1e-15,
#: and far below what a Cholesky factorisation still resolves, so a matrix that passes always factorises)
SINGULAR_RTOL = 1e-10
#: a variance at most this fraction of its variable's squared mean counts as zero: a constant variable, whose
#: variance rounding leaves at about (n ε mean)². Small variances as such are no numerical problem (Cholesky is
#: insensitive to the scale of each variable), so this is judged against the variable's own magnitude only.
FLAT_RTOL = 1e-20


def singular_covariances(cov: np.ndarray, means: np.ndarray | None = None, rtol: float = SINGULAR_RTOL) -> np.ndarray:
    """Indices of the matrices of a stack (k, d, d) that are singular relative to their scale.

    A matrix is singular relative to its scale when a variance is zero or negative, or (given the ``means``,
    shape (k, d)) at most :data:`FLAT_RTOL` times its mean squared (a constant variable), or when its correlation
    matrix D^-1/2 Σ D^-1/2 has an eigenvalue below ``rtol`` (variables linearly dependent, or indefinite).
    Both tests are invariant to the units of each variable. Eigenvalues of a symmetric matrix are computed to
    within d·ε of its norm, so the answer does not depend on rounding except within 1e5·ε of the threshold.
    """
    cov = np.asarray(cov, dtype=float)
    diag = np.diagonal(cov, axis1=-2, axis2=-1)
    flat = ~(diag > 0)
    if means is not None:
        flat |= diag <= FLAT_RTOL * np.square(means)
    scale = 1.0 / np.sqrt(np.where(flat, 1.0, diag))
    corr = cov * scale[:, :, None] * scale[:, None, :]
    corr = 0.5 * (corr + np.swapaxes(corr, -1, -2))
    low = np.linalg.eigvalsh(corr)[:, 0] < rtol
    return np.flatnonzero(flat.any(-1) | low)


def as_points(a: ArrayLike, name: str, n_cols: int | None = None, what: str = "") -> np.ndarray:
    """Return ``a`` as a finite float array of shape (n_points, n_cols).

    A 1-D array is read as one column when ``n_cols`` is 1 (or unknown), and as a single point when ``n_cols``
    equals its length and is larger than 1.
    """
    arr = float_array(a, name)
    if arr.ndim == 1:
        if n_cols is not None and n_cols > 1 and arr.shape[0] == n_cols:
            arr = arr[None, :]
        else:
            arr = arr[:, None]
    elif arr.ndim == 0:
        arr = arr.reshape(1, 1)
    if arr.ndim != 2:
        raise ValueError(f"{name} must be 2-D (n_points, n_columns), got an array of shape {arr.shape}")
    if n_cols is not None and arr.shape[1] != n_cols:
        raise ValueError(f"{name} has {arr.shape[1]} columns, expected {n_cols}{f' ({what})' if what else ''}")
    if arr.shape[0] == 0:
        raise ValueError(f"{name} has no rows")
    check_finite(arr, name)
    return arr


def check_finite(arr: np.ndarray, name: str) -> None:
    # a few numbers (via-points) as Python floats: cheaper than numpy's per-call overhead
    if not (all(map(math.isfinite, arr.ravel().tolist())) if arr.size <= 32 else np.isfinite(arr).all()):
        bad = int(np.size(arr) - np.count_nonzero(np.isfinite(arr)))
        raise ValueError(f"{name} contains {bad} non-finite value(s) (NaN or inf)")


def positive_vector(value: ArrayLike, name: str, size: int, allow_zero: bool = False) -> np.ndarray:
    """Broadcast a scalar or a vector of length ``size`` to shape (size,), checking its sign."""
    arr = float_array(value, name)
    if arr.ndim == 0:
        arr = np.full(size, float(arr))
    if arr.shape != (size,):
        raise ValueError(f"{name} must be a scalar or have shape ({size},), got shape {arr.shape}")
    check_finite(arr, name)
    if (arr < 0).any() if allow_zero else (arr <= 0).any():
        sign = "non-negative" if allow_zero else "positive"
        raise ValueError(f"{name} must be {sign}, got {arr}")
    return arr


def check_covariances(cov: np.ndarray, name: str) -> None:
    """Check a stack of symmetric positive-definite matrices, shape (k, d, d).

    Positive definiteness is judged relative to each matrix's scale (:func:`singular_covariances`), not by
    whether a Cholesky factorisation happens to succeed: the same input gives the same answer on every CPU.
    """
    check_finite(cov, name)
    if not np.allclose(cov, np.swapaxes(cov, -1, -2), rtol=1e-8, atol=1e-12):
        raise ValueError(f"{name} must be symmetric")
    bad = singular_covariances(cov)
    if bad.size:
        raise ValueError(
            f"{name} must be positive definite: {name}[{int(bad[0])}] is singular or indefinite relative to its "
            f"scale (smallest eigenvalue of its correlation matrix below {SINGULAR_RTOL:g})"
        )


def single_time(x: ArrayLike) -> float | None:
    """x as one finite float when it holds exactly one number (one time of a one-input model), else None.

    The one-point fast paths use it; anything else (several values, a non-finite value, booleans, strings, objects,
    ragged sequences) gives None and goes through :func:`as_points`, whose errors name the argument.
    """
    try:
        arr = np.asarray(x)
    except (TypeError, ValueError):  # ragged or not array-like
        return None
    if arr.dtype.kind not in "iuf" or arr.size != 1 or arr.ndim > 2:
        return None
    t = float(arr.item())
    return t if math.isfinite(t) else None


def demo_list(demos: Sequence[ArrayLike], name: str = "demos") -> list[np.ndarray]:
    """Demonstrations as a list of checked, finite (n_points >= 2, n_outputs) arrays of one output dimension."""
    if isinstance(demos, (str, bytes)) or not hasattr(demos, "__len__") or not hasattr(demos, "__getitem__"):
        raise TypeError(f"{name} must be a sequence of arrays (one per demonstration), got {type(demos).__name__}")
    if len(demos) == 0:
        raise ValueError(f"{name} is empty: give at least one demonstration")
    out = []
    for i, d in enumerate(demos):
        arr = float_array(d, f"{name}[{i}]")
        if arr.ndim == 1:
            arr = arr[:, None]
        if arr.ndim != 2 or arr.shape[0] < 2:
            raise ValueError(f"{name}[{i}] must have shape (n_points >= 2, n_outputs), got {arr.shape}")
        check_finite(arr, f"{name}[{i}]")
        out.append(arr)
    if len({a.shape[1] for a in out}) != 1:
        raise ValueError(f"{name} have different numbers of output dimensions: {[a.shape[1] for a in out]}")
    return out
