"""Aligning demonstrations of different lengths and speeds: resampling, and multivariate dynamic time warping.

The DTW distance between two sequences a (n, d) and b (m, d) is

    DTW(a, b) = sqrt( min over warping paths P of  Σ_{(i, j) ∈ P} ‖a_i − b_j‖² ),

the square root of the smallest sum of *squared* Euclidean distances between matched samples, over paths from
(0, 0) to (n − 1, m − 1) that advance by (1, 1), (1, 0) or (0, 1). This is the "dependent" multivariate DTW of
``dtaidistance.dtw_ndim`` with its default ``inner_dist="squared euclidean"``, which :func:`dtw` uses when it is
installed (optional extra ``gmrgp[align]``); otherwise a numpy recurrence computes the same distance and path (the
accumulated cost is filled one anti-diagonal at a time, every cell of which depends only on the two previous
anti-diagonals, so each step is one vectorised operation; ties in the back-tracking prefer the diagonal step, then
a step in ``a``, then a step in ``b``, as in dtaidistance).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike
from scipy.spatial.distance import cdist

from .._checks import as_points, integer, real
from .demos import resample_demos, stack_demos
from .readers import Demonstrations, DemoSequence

__all__ = ["Alignment", "align_demos", "dtw"]

_BACKENDS = ("auto", "dtaidistance", "numpy")


def _dtaidistance():
    """The ``dtaidistance.dtw_ndim`` module with its compiled extension, or None."""
    try:
        from dtaidistance import (
            dtw_cc,  # noqa: F401  (the compiled part; without it dtaidistance is pure Python)
            dtw_ndim,
        )
    except ImportError:
        return None
    return dtw_ndim


def _window_mask(n: int, m: int, window: int | None) -> np.ndarray | None:
    """Cells (i, j) allowed by a Sakoe-Chiba band of half-width ``window`` widened by the length difference
    (the band of dtaidistance: −(window − 1) − max(0, n − m) <= j − i <= window − 1 + max(0, m − n))."""
    if window is None:
        return None
    diff = np.arange(m)[None, :] - np.arange(n)[:, None]
    return (diff >= -(window - 1) - max(0, n - m)) & (diff <= window - 1 + max(0, m - n))


def _dtw_numpy(a: np.ndarray, b: np.ndarray, window: int | None) -> tuple[float, np.ndarray]:
    n, m = a.shape[0], b.shape[0]
    cost = cdist(a, b, "sqeuclidean")
    mask = _window_mask(n, m, window)
    if mask is not None:
        cost[~mask] = np.inf
    acc = np.full((n + 1, m + 1), np.inf)
    acc[0, 0] = 0.0
    flat, cflat, stride = acc.ravel(), cost.ravel(), m + 1
    for k in range(2, n + m + 1):  # anti-diagonal i + j = k of the 1-based accumulated cost
        i = np.arange(max(1, k - m), min(n, k - 1) + 1)
        idx = i * stride + (k - i)
        best = np.minimum(np.minimum(flat[idx - stride - 1], flat[idx - stride]), flat[idx - 1])
        flat[idx] = cflat[(i - 1) * m + (k - i - 1)] + best
    total = acc[n, m]
    if not np.isfinite(total):
        raise ValueError(f"window={window} leaves no warping path between sequences of lengths {n} and {m}")
    path = [(n - 1, m - 1)]
    i, j = n, m
    while i > 1 or j > 1:
        step = int(np.argmin((acc[i - 1, j - 1], acc[i - 1, j], acc[i, j - 1])))
        i, j = (i - 1, j - 1) if step == 0 else (i - 1, j) if step == 1 else (i, j - 1)
        path.append((i - 1, j - 1))
    return float(np.sqrt(total)), np.array(path[::-1], dtype=np.intp)


def _check_backend(backend: str):
    if not isinstance(backend, str):
        raise TypeError(f"backend must be a str, got {type(backend).__name__}")
    if backend not in _BACKENDS:
        raise ValueError(f"backend must be one of {_BACKENDS}, got {backend!r}")
    lib = _dtaidistance() if backend != "numpy" else None
    if backend == "dtaidistance" and lib is None:
        raise ValueError("backend='dtaidistance' needs the dtaidistance package: pip install 'gmrgp[align]'")
    return lib


def dtw(
    a: ArrayLike, b: ArrayLike, *, window: int | None = None, backend: str = "auto"
) -> tuple[float, np.ndarray]:
    """Multivariate dynamic time warping distance and path between two sequences.

    Parameters
    ----------
    a : array-like, shape (n_points_a, n_outputs)
    b : array-like, shape (n_points_b, n_outputs)
    window : int, optional
        Sakoe-Chiba band: matched indices differ by less than ``window`` (plus the length difference).
    backend : {"auto", "dtaidistance", "numpy"}
        "auto" uses dtaidistance's compiled code when it is installed, else the numpy recurrence.

    Returns
    -------
    distance : float
        sqrt of the smallest sum of squared Euclidean distances along a warping path (see the module notes).
    path : ndarray of int, shape (n_steps, 2)
        Matched index pairs (index in ``a``, index in ``b``), from (0, 0) to (n_points_a − 1, n_points_b − 1),
        each row advancing by (1, 1), (1, 0) or (0, 1).
    """
    a = as_points(a, "a")
    b = as_points(b, "b", a.shape[1], "output dimensions of a")
    if window is not None:
        window = integer(window, "window", 1)
    lib = _check_backend(backend)
    if lib is None:
        return _dtw_numpy(a, b, window)
    kwargs = {} if window is None else {"window": window}
    if a.shape[1] == 1:  # dtaidistance takes one output as a 1-D series (same squared-Euclidean cost)
        a, b = a[:, 0], b[:, 0]
    path, dist = lib.warping_path(np.ascontiguousarray(a), np.ascontiguousarray(b), include_distance=True,
                                  use_c=True, **kwargs)
    if not np.isfinite(dist):
        raise ValueError(f"window={window} leaves no warping path between sequences of lengths "
                         f"{a.shape[0]} and {b.shape[0]}")
    return float(dist), np.asarray(path, dtype=np.intp).reshape(-1, 2)


@dataclass(frozen=True, repr=False, eq=False)
class Alignment(DemoSequence):
    """Demonstrations brought to a common length: a sequence of (n_points, n_outputs) arrays.

    ``len(aligned)``, ``for d in aligned`` and ``aligned[k]`` give the number of demonstrations, their aligned
    arrays and one of them; ``aligned[a:b]`` (a slice, or a list of indices) is an :class:`Alignment` of those only
    (their paths and distances
    with them; ``reference`` and ``times`` unchanged: the common clock stays the reference's).

    Attributes
    ----------
    demos : list of ndarray, each shape (n_points, n_outputs)
        The aligned demonstrations.
    method : str
        "resample" or "dtw".
    reference : int or None
        DTW: index of the reference demonstration in the input (None for resampling, or when an external
        reference sequence was given).
    paths : list of ndarray of int, each shape (n_steps_k, 2), or None
        DTW: the warp of every demonstration, as matched pairs (index in demonstration k, index in the
        reference), in the original samples.
    distances : ndarray, shape (n_demos,), or None
        DTW: the distance of every demonstration to the reference (see :func:`dtw`).
    backend : str or None
        DTW: "dtaidistance" or "numpy".
    times : ndarray, shape (n_points,), or None
        The common time of the aligned samples, when the input was a :class:`gmrgp.Demonstrations` with times:
        the reference's times for DTW (None with an external reference), the mean of the resampled times for
        resampling.
    """

    demos: list[np.ndarray]
    method: str
    reference: int | None = None
    paths: list[np.ndarray] | None = None
    distances: np.ndarray | None = None
    backend: str | None = None
    times: np.ndarray | None = None

    def _subset(self, keep: list[int]) -> Alignment:
        def pick(items):
            return None if items is None else [items[i] for i in keep]

        return Alignment(pick(self.demos), self.method, self.reference, pick(self.paths),
                         None if self.distances is None else self.distances[keep], self.backend, self.times)

    def __repr__(self) -> str:
        n_points, n_outputs = self.demos[0].shape
        parts = [f"method={self.method!r}", f"{len(self.demos)} demonstrations x {n_points} samples",
                 f"{n_outputs} outputs"]
        if self.method == "dtw":
            parts.append("external reference" if self.reference is None else f"reference {self.reference}")
            parts.append(f"DTW distances {self.distances.min():.3g}..{self.distances.max():.3g} ({self.backend})")
        if self.times is not None:
            parts.append(f"time {self.times[0]:g}..{self.times[-1]:g}")
        return f"Alignment({', '.join(parts)})"

    def to_xy(self, dt: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The aligned demonstrations stacked one after the other with a time input.

        Parameters
        ----------
        dt : float, optional
            Sampling period of the paper's time input ``dt · (1, ..., n_points)``; default: :attr:`times` when
            known, else 0.01 (as :func:`gmrgp.stack_demos`).

        Returns
        -------
        x : ndarray, shape (n_demos * n_points, 1)
        y : ndarray, shape (n_demos * n_points, n_outputs)
        """
        if dt is None and self.times is not None:
            y = stack_demos(self.demos)[1]
            return np.tile(self.times[:, None], (len(self.demos), 1)), y
        return stack_demos(self.demos, 0.01 if dt is None else real(dt, "dt", low=0.0, low_open=True))


def _warp_to_reference(demo: np.ndarray, path: np.ndarray, n_ref: int) -> np.ndarray:
    """The demonstration on the reference's samples: at reference index j, the mean of the samples matched to j."""
    counts = np.bincount(path[:, 1], minlength=n_ref).astype(float)
    sums = np.stack([np.bincount(path[:, 1], weights=demo[path[:, 0], c], minlength=n_ref)
                     for c in range(demo.shape[1])], axis=1)
    return sums / counts[:, None]


def _pairwise(demos: list[np.ndarray], window: int | None, backend: str) -> np.ndarray:
    n = len(demos)
    dist = np.zeros((n, n))
    for p in range(n):
        for q in range(p + 1, n):
            dist[p, q] = dist[q, p] = dtw(demos[p], demos[q], window=window, backend=backend)[0]
    return dist


def align_demos(
    demos: Sequence[ArrayLike] | Demonstrations,
    method: str = "dtw",
    n_points: int | None = None,
    reference: int | ArrayLike | None = None,
    *,
    window: int | None = None,
    backend: str = "auto",
) -> Alignment:
    """Bring demonstrations of different lengths and speeds to a common length.

    - ``method="resample"``: every demonstration is resampled linearly in normalised time to ``n_points``
      samples (default: the median length) — right when demonstrations differ only in duration.
    - ``method="dtw"``: every demonstration is time-warped onto a reference demonstration by multivariate DTW
      (:func:`dtw`); at each reference sample the aligned demonstration is the mean of the samples matched to
      it. The default reference is the medoid: the demonstration with the smallest sum of DTW distances to the
      others. The aligned demonstrations have the reference's length, resampled to ``n_points`` when it is given.

    Parameters
    ----------
    demos : sequence of array-like, each shape (n_points_i, n_outputs), or Demonstrations
        The outputs are aligned (their extra inputs, if any, are not); the times of a Demonstrations give
        :attr:`Alignment.times`. DTW compares outputs in their own units: standardise outputs of different units
        (metres and radians) before aligning, or the largest dominates.
    method : {"dtw", "resample"}
    n_points : int, optional
        Common number of samples of the result.
    reference : int or array-like of shape (n_points_ref, n_outputs), optional
        DTW: index of the reference demonstration, or a reference sequence (default: the medoid).
    window : int, optional
        DTW: Sakoe-Chiba band (see :func:`dtw`).
    backend : {"auto", "dtaidistance", "numpy"}
        DTW implementation (see :func:`dtw`).

    Returns
    -------
    Alignment
    """
    arrays, times = _checked_demos(demos)
    if not isinstance(method, str):
        raise TypeError(f"method must be a str, got {type(method).__name__}")
    if method not in ("dtw", "resample"):
        raise ValueError(f"method must be 'dtw' or 'resample', got {method!r}")
    if n_points is not None:
        n_points = integer(n_points, "n_points", 2)
    if window is not None:
        window = integer(window, "window", 1)
    if method == "resample":
        if reference is not None:
            raise ValueError("reference applies to method='dtw' only")
        return _resample_alignment(arrays, times, n_points)
    lib = _check_backend(backend)
    return _dtw_alignment(arrays, times, n_points, reference, window, "numpy" if lib is None else "dtaidistance")


def _checked_demos(demos) -> tuple[list[np.ndarray], list[np.ndarray] | None]:
    """The demonstrations of :func:`align_demos` as checked 2-D arrays, and their times (None without)."""
    times = None
    if isinstance(demos, Demonstrations):
        demos, times = demos.demos, demos.times
    if isinstance(demos, np.ndarray) and demos.ndim == 2:
        raise ValueError("demos must be a sequence of demonstrations (a list of arrays), got one 2-D array")
    if not isinstance(demos, Sequence | np.ndarray):
        raise TypeError(f"demos must be a sequence of arrays, got {type(demos).__name__}")
    if len(demos) == 0:
        raise ValueError("demos is empty: give at least one demonstration")
    arrays = [as_points(d, f"demos[{k}]") for k, d in enumerate(demos)]
    if len({a.shape[1] for a in arrays}) != 1:
        raise ValueError(f"demos have different numbers of output dimensions: {[a.shape[1] for a in arrays]}")
    for k, a in enumerate(arrays):
        if a.shape[0] < 2:
            raise ValueError(f"demos[{k}] has {a.shape[0]} sample(s); a demonstration needs at least 2")
    return arrays, times


def _resample_alignment(arrays: list[np.ndarray], times, n_points: int | None) -> Alignment:
    """``method="resample"``: every demonstration resampled to ``n_points`` (default: the median length)."""
    n = int(np.median([a.shape[0] for a in arrays])) if n_points is None else n_points
    common_t = None if times is None else np.mean(resample_demos([t[:, None] for t in times], n), axis=0)[:, 0]
    return Alignment(demos=resample_demos(arrays, n), method="resample", times=common_t)


def _dtw_reference(arrays: list[np.ndarray], reference, window: int | None,
                   backend: str) -> tuple[int | None, np.ndarray]:
    """The checked DTW reference of :func:`align_demos`: its index (None for a given sequence) and its samples."""
    if reference is None:  # the medoid
        ref_index = int(np.argmin(_pairwise(arrays, window, backend).sum(axis=1))) if len(arrays) > 1 else 0
        return ref_index, arrays[ref_index]
    if isinstance(reference, (int, np.integer)) and not isinstance(reference, bool):
        ref_index = integer(reference, "reference", -len(arrays))
        if ref_index >= len(arrays):
            raise ValueError(f"reference={reference} is not the index of one of the {len(arrays)} demonstrations")
        ref_index %= len(arrays)
        return ref_index, arrays[ref_index]
    if isinstance(reference, (bool, float, str)):
        raise TypeError(f"reference must be an int index or an array, got {type(reference).__name__}")
    return None, as_points(reference, "reference", arrays[0].shape[1], "output dimensions of the demonstrations")


def _dtw_alignment(arrays: list[np.ndarray], times, n_points: int | None, reference, window: int | None,
                   backend: str) -> Alignment:
    """``method="dtw"``: every demonstration warped onto the reference, then resampled to ``n_points`` if given."""
    ref_index, ref = _dtw_reference(arrays, reference, window, backend)
    paths, dists, aligned = [], [], []
    for a in arrays:
        d, path = dtw(a, ref, window=window, backend=backend)
        paths.append(path)
        dists.append(d)
        aligned.append(_warp_to_reference(a, path, ref.shape[0]))
    ref_t = times[ref_index] if times is not None and ref_index is not None else None
    if n_points is not None and n_points != ref.shape[0]:
        aligned = resample_demos(aligned, n_points)
        ref_t = None if ref_t is None else resample_demos([ref_t[:, None]], n_points)[0][:, 0]
    return Alignment(demos=aligned, method="dtw", reference=ref_index, paths=paths, distances=np.array(dists),
                     backend=backend, times=ref_t)
