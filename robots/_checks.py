"""Validation helpers shared by the robots package (public-boundary checks that name the argument)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike


def as_array(x: ArrayLike, shape: tuple, name: str, what: str = "") -> np.ndarray:
    """Return ``x`` as a finite float array of exactly ``shape`` (``-1`` = any length).

    Raises
    ------
    TypeError
        Naming ``name`` when ``x`` is not array-like of numbers (a string, an object, text entries).
    ValueError
        Naming ``name`` when the shape is wrong (ragged included) or a value is not finite.
    """
    try:
        arr = np.array(x, dtype=float)
    except TypeError as exc:
        raise TypeError(f"{name} must be array-like of numbers, got {type(x).__name__}: {exc}") from None
    except ValueError as exc:
        if isinstance(x, (str, bytes)) or _has_text(x):
            raise TypeError(f"{name} must be array-like of numbers, got text: {exc}") from None
        raise ValueError(f"{name} could not be converted to a float array: {exc}") from None
    ok = arr.ndim == len(shape) and all(s == -1 or s == n for s, n in zip(shape, arr.shape))
    if not ok:
        expected = "(" + ", ".join("N" if s == -1 else str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"
        suffix = f" ({what})" if what else ""
        raise ValueError(f"{name} has shape {arr.shape}, expected {expected}{suffix}")
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise ValueError(f"{name} contains a non-finite value at index {tuple(int(i) for i in bad)}")
    return arr


def _has_text(x) -> bool:
    """True when ``x`` holds strings (a wrong type), False for a ragged sequence of numbers (a wrong value)."""
    try:
        return np.asarray(x).dtype.kind in "USO" and any(isinstance(v, (str, bytes)) for v in np.ravel(
            np.asarray(x, dtype=object)))
    except (TypeError, ValueError):
        return False


def positive(x: float, name: str, allow_zero: bool = False) -> float:
    """Return ``x`` as a float, checking it is finite and positive (or non-negative)."""
    if isinstance(x, (str, bytes, bool, np.bool_)) or x is None:
        raise TypeError(f"{name} must be a number, got {type(x).__name__}")
    try:
        v = float(x)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be a number, got {x!r}") from None
    if not np.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"{name} must be finite and {bound}, got {x!r}")
    return v


def count(x: int, name: str, minimum: int = 1) -> int:
    """An integer >= ``minimum``.

    An integral float (``10.0``) is accepted; other types, NaN and fractional floats raise ``TypeError`` (not an
    integer), an integer below ``minimum`` raises ``ValueError``.
    """
    if isinstance(x, (bool, np.bool_)) or not isinstance(x, (int, float, np.integer, np.floating)):
        raise TypeError(f"{name} must be an integer, got {type(x).__name__}")
    if isinstance(x, (float, np.floating)) and not (np.isfinite(x) and x == int(x)):
        raise TypeError(f"{name} must be an integer, got {x!r}")
    if x < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {x!r}")
    return int(x)


def gain_matrices(k: ArrayLike, n: int, name: str, symmetric: bool = False, size: int = 3) -> np.ndarray:
    """Broadcast a gain to ``(n, size, size)`` (size 3: position; 6: the pose's [position, rotation]).

    Accepts a scalar (isotropic), ``(size,)`` (diagonal), ``(size, size)`` (constant) or ``(n, size, size)``
    (time-varying). With ``symmetric=True`` the matrices must be symmetric positive semi-definite (LQR gains
    of a coupled cost need not be symmetric, so plans only require finite values).
    """
    arr = np.asarray(k, dtype=float)
    d = size
    if arr.ndim == 0:
        mats = np.broadcast_to(arr * np.eye(d), (n, d, d))
    elif arr.shape == (d,):
        mats = np.broadcast_to(np.diag(arr), (n, d, d))
    elif arr.shape == (d, d):
        mats = np.broadcast_to(arr, (n, d, d))
    elif arr.shape == (n, d, d):
        mats = arr
    else:
        raise ValueError(
            f"{name} has shape {arr.shape}, expected a scalar, ({d},), ({d}, {d}) or ({n}, {d}, {d}) (one matrix per "
            "step)"
        )
    mats = np.array(mats, dtype=float)
    if not np.all(np.isfinite(mats)):
        raise ValueError(f"{name} contains non-finite values")
    if not symmetric:
        return mats
    if not np.allclose(mats, np.swapaxes(mats, 1, 2), atol=1e-9 * max(1.0, float(np.abs(mats).max()))):
        raise ValueError(f"{name} must be symmetric")
    eig_min = np.linalg.eigvalsh(mats).min() if n else 0.0
    if eig_min < -1e-9 * max(1.0, float(np.abs(mats).max())):
        raise ValueError(f"{name} must be positive semi-definite (smallest eigenvalue {eig_min:.3g})")
    return mats


def critical_damping(stiffness: np.ndarray, ratio: float = 1.0) -> np.ndarray:
    """Damping ``2 ζ K^{1/2}`` for symmetric PSD stiffness matrices ``(n, 3, 3)`` (vectorised over n)."""
    w, v = np.linalg.eigh(stiffness)
    root = np.sqrt(np.clip(w, 0.0, None))
    return 2.0 * ratio * np.einsum("nij,nj,nkj->nik", v, root, v)
