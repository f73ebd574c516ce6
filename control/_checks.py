"""Argument checks of control's public functions: one policy, every message starts with the argument's name.

- a value of the wrong *type* (a string or a bool where a number is expected, an integer given with a fraction, an
  object that is not array-like, a model without ``predict``) raises ``TypeError``;
- a value of the right type but the wrong *value* (out of range, NaN or infinite, the wrong shape, a ragged
  sequence, a matrix that is not positive semi-definite) raises ``ValueError``.

(The same policy as gmrgp's; control does not import gmrgp, so it states it again here.)
"""

from __future__ import annotations

import math
import numbers

import numpy as np


def _is_real_scalar(value) -> bool:
    if isinstance(value, (bool, np.bool_)):
        return False
    if isinstance(value, numbers.Real):
        return True
    return isinstance(value, np.ndarray) and value.ndim == 0 and value.dtype.kind in "iuf"


def integer(value, name: str, minimum: int | None = None) -> int:
    """``value`` as an int: TypeError unless it is an integer (a float without a fraction counts), ValueError below
    ``minimum``."""
    number = (value.item() if isinstance(value, np.ndarray) else value) if _is_real_scalar(value) else None
    whole = number is not None and (isinstance(number, numbers.Integral)
                                    or (math.isfinite(number) and float(number).is_integer()))
    if not whole:
        raise TypeError(f"{name} must be an integer, got {type(value).__name__} {value!r}")
    if minimum is not None and int(number) < minimum:
        raise ValueError(f"{name} is {int(number)}, expected an integer >= {minimum}")
    return int(number)


def real(value, name: str, *, positive: bool = False, non_negative: bool = False, allow_inf: bool = False) -> float:
    """``value`` as a float: TypeError unless it is a real number, ValueError when NaN, infinite (unless
    ``allow_inf``: +inf only) or out of the asked range."""
    if not _is_real_scalar(value):
        raise TypeError(f"{name} must be a real number, got {type(value).__name__} {value!r}")
    out = float(value)
    if math.isnan(out) or (math.isinf(out) and not (allow_inf and out > 0)):
        raise ValueError(f"{name} is {out}, expected a finite number" + (" (or inf)" if allow_inf else ""))
    if positive and not out > 0:
        raise ValueError(f"{name} is {out}, expected a positive number")
    if non_negative and not out >= 0:
        raise ValueError(f"{name} is {out}, expected a non-negative number")
    return out


def float_array(value, name: str) -> np.ndarray:
    """``value`` as a float ndarray (no copy when it already is one): TypeError when it does not hold real
    numbers (strings, booleans, complex numbers, objects), ValueError when it is ragged."""
    if isinstance(value, np.ndarray):
        if value.dtype.kind not in "iuf":
            raise TypeError(f"{name} must hold real numbers, got an array of dtype {value.dtype}")
        return value.astype(float, copy=False)
    if isinstance(value, (str, bytes, bool, np.bool_)) or value is None:
        raise TypeError(f"{name} must be array-like of real numbers, got {type(value).__name__} {value!r}")
    try:
        raw = np.asarray(value)
    except ValueError as exc:  # numpy >= 1.24: ragged nested sequences
        raise ValueError(f"{name} is ragged (its rows have different lengths): {exc}") from None
    if raw.dtype == object:
        try:
            return np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            raise TypeError(f"{name} must be array-like of real numbers, got {type(value).__name__}") from None
    if raw.dtype.kind not in "iuf":
        raise TypeError(f"{name} must hold real numbers, got values of dtype {raw.dtype}")
    return raw.astype(float, copy=False)


def flag(value, name: str) -> bool:
    """``value`` as a bool: TypeError unless it is one."""
    if not isinstance(value, (bool, np.bool_)):
        raise TypeError(f"{name} must be True or False, got {type(value).__name__} {value!r}")
    return bool(value)


def frozen(a: np.ndarray) -> bool:
    """Whether no one can change ``a``'s numbers: it and every array it is a view of are read-only."""
    while isinstance(a, np.ndarray):
        if a.flags.writeable:
            return False
        a = a.base
    return a is None


def frozen_copy(a: np.ndarray) -> np.ndarray:
    """A read-only copy of ``a``."""
    copy = a.copy()
    copy.setflags(write=False)
    return copy


def same_numbers(kept: np.ndarray, a: np.ndarray) -> bool:
    """Whether ``a`` holds the numbers of ``kept`` (which is :func:`frozen`): the same read-only memory (a view of
    it handed back: no comparison needed), or equal values."""
    if kept.shape != a.shape:
        return False
    if kept.strides == a.strides and kept.__array_interface__["data"] == a.__array_interface__["data"] and frozen(a):
        return True
    return bool(np.array_equal(kept, a))
