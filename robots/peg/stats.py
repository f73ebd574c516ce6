"""The one reduction of a metric over runs: its finite values (``None`` and NaN count as missing) and their
statistics, the same keys for every summary of the experiments."""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

__all__ = ["finite_values", "finite_stats", "finite_median"]


def finite_values(values: Iterable[float | None]) -> np.ndarray:
    """The finite values among ``values`` as a float array (``None``, NaN and infinities left out)."""
    v = np.asarray([np.nan if x is None else x for x in values], float)
    return v[np.isfinite(v)]


def finite_stats(values: Iterable[float | None]) -> dict[str, float] | None:
    """``mean``, ``std``, ``min``, ``median``, ``max`` and ``n`` (how many were finite) of the finite values, or None
    when there is none."""
    v = finite_values(values)
    if v.size == 0:
        return None
    return {"mean": float(v.mean()), "std": float(v.std()), "min": float(v.min()), "median": float(np.median(v)),
            "max": float(v.max()), "n": int(v.size)}


def finite_median(values: Iterable[float | None]) -> float | None:
    """The median of the finite values among ``values``, or None when there is none."""
    v = finite_values(values)
    return float(np.median(v)) if v.size else None
