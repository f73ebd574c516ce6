"""Demonstration helpers: stacking with a time input, resampling, and a synthetic handwritten letter "B"."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike
from scipy.interpolate import make_interp_spline

from .. import _checks
from .._checks import demo_list
from .._deprecation import renamed_keywords

__all__ = ["stack_demos", "resample_demos", "make_letter_b", "time_input"]


def time_input(n_points: int, dt: float = 0.01) -> np.ndarray:
    """The paper's time input t = dt · (1, …, n_points), shape (n_points, 1)."""
    n_points = _checks.integer(n_points, "n_points", minimum=1)
    dt = _checks.real(dt, "dt", low=0.0, low_open=True)
    return dt * np.arange(1, n_points + 1, dtype=float)[:, None]


def stack_demos(demos: Sequence[ArrayLike], dt: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
    """Stack equal-length demonstrations one after the other with a time input.

    Parameters
    ----------
    demos : sequence of array-like, each shape (n_points, n_outputs)
    dt : float
        Sampling period; sample i (from 1) of every demonstration is at time i · dt.

    Returns
    -------
    x : ndarray, shape (n_demos * n_points, 1)
    y : ndarray, shape (n_demos * n_points, n_outputs)
    """
    dt = _checks.real(dt, "dt", low=0.0, low_open=True)
    demos = demo_list(demos)
    lengths = {a.shape[0] for a in demos}
    if len(lengths) != 1:
        raise ValueError(
            f"demos have unequal lengths {sorted(lengths)}; resample them first with resample_demos"
        )
    t = time_input(demos[0].shape[0], dt)
    return np.tile(t, (len(demos), 1)), np.vstack(demos)


def resample_demos(demos: Sequence[ArrayLike], n_points: int) -> list[np.ndarray]:
    """Resample demonstrations of any lengths to ``n_points`` samples each (linear in normalised time)."""
    n_points = _checks.integer(n_points, "n_points", minimum=2)
    out = []
    for arr in demo_list(demos):
        phase = np.linspace(0.0, 1.0, arr.shape[0])
        new = np.linspace(0.0, 1.0, n_points)
        out.append(np.column_stack([np.interp(new, phase, col) for col in arr.T]))
    return out


# A one-stroke capital B in a box of about ±12: up the spine, round the upper bowl, round the lower bowl.
_B_KNOTS = np.array([
    [-6.0, -12.0], [-6.5, -4.0], [-6.5, 4.0], [-6.0, 12.0],                  # spine, bottom to top
    [1.0, 12.5], [6.5, 10.0], [7.0, 5.5], [3.5, 1.5], [-3.5, 0.5],            # upper bowl
    [4.0, -0.5], [9.0, -4.0], [8.5, -9.5], [3.0, -12.5], [-4.5, -11.5],       # lower bowl
])


def _smooth_noise(rng: np.random.Generator, phase: np.ndarray, n_waves: int, amplitude: float) -> np.ndarray:
    """A smooth random function of the phase: a few low-frequency sines with random phases."""
    freqs = np.arange(1, n_waves + 1)
    amps = amplitude * rng.standard_normal(n_waves) / freqs
    offs = rng.uniform(0, 2 * np.pi, n_waves)
    return (amps[:, None] * np.sin(np.pi * freqs[:, None] * phase[None] + offs[:, None])).sum(0)


#: timing noise above this fraction of the duration stalls the pen for most of the stroke: no longer a letter
_MAX_TIMING_NOISE = 0.5
#: every stroke segment lasts at least this fraction of its nominal duration (1 / number of segments)
_MIN_SEGMENT = 0.25


def _with_min_gaps(t: np.ndarray, floor: float) -> np.ndarray:
    """Increasing breakpoints t[0] = 0 < … < t[-1] = 1 whose gaps are all at least ``floor``.

    Returned unchanged (bit for bit) when they already are; otherwise every gap keeps ``floor`` plus a share of
    the remaining time proportional to its excess over ``floor`` (continuous in t, no zero-length segment).
    """
    gaps = np.diff(t)
    if gaps.min() >= floor:
        return t
    excess = np.maximum(gaps - floor, 0.0)
    gaps = floor + (1.0 - floor * gaps.size) * excess / excess.sum()
    out = np.r_[0.0, np.cumsum(gaps)]
    out[-1] = 1.0
    return out


@renamed_keywords(spatial_noise="spatial_std", timing_noise="timing_std")
def make_letter_b(
    n_demos: int = 5, n_points: int = 200, random_state=None, spatial_std: float = 0.6,
    timing_std: float = 0.04,
) -> list[np.ndarray]:
    """Synthetic handwritten demonstrations of the letter "B".

    Each demonstration follows one smooth stroke (spine up, upper bowl, lower bowl) with a bell-shaped speed
    profile on every stroke segment, a random smooth spatial deformation, a small random scale and offset, and a
    random monotone time warp, so that demonstrations differ in shape and timing as human ones do.

    Parameters
    ----------
    n_demos, n_points : int
        Number of demonstrations and samples per demonstration (dt = 0.01 s in the paper's convention).
    random_state : int, numpy Generator or None
    spatial_std : float
        Standard deviation of the smooth deformation's amplitude (coordinate units; the letter spans about ±12),
        >= 0 (formerly ``spatial_noise``, still accepted with a DeprecationWarning).
    timing_std : float
        Standard deviation (formerly ``timing_noise``) of the time warp and of the shifts of the cusp times, as a
        fraction of the duration, in
        [0, 0.5]. Every stroke segment keeps at least a quarter of its nominal duration, so the stroke never
        jumps (and the output is never NaN) whatever the seed.

    Returns
    -------
    list of ndarray, each shape (n_points, 2)
    """
    n_demos = _checks.integer(n_demos, "n_demos", minimum=1)
    n_points = _checks.integer(n_points, "n_points", minimum=10)
    rng = _checks.random_state(random_state)
    spatial_std = _checks.real(spatial_std, "spatial_std", low=0.0)
    timing_std = _checks.real(timing_std, "timing_std", low=0.0, high=_MAX_TIMING_NOISE)
    chord = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(_B_KNOTS, axis=0), axis=1))]
    path = make_interp_spline(chord / chord[-1], _B_KNOTS, k=3)
    # slow down at the two cusps (top of the spine, middle of the B): time spent ∝ a bump at each segment
    cusps = chord[[0, 3, 8, len(chord) - 1]] / chord[-1]
    n_seg = len(cusps) - 1
    demos = []
    for _ in range(n_demos):
        tau = np.linspace(0.0, 1.0, n_points)
        warp = tau + timing_std * np.sin(np.pi * tau) * rng.standard_normal()
        warp = np.clip(np.maximum.accumulate(warp), 0.0, 1.0)
        # minimum-jerk-like progress within each segment between cusps
        seg_t = np.linspace(0.0, 1.0, n_seg + 1) + np.r_[0, timing_std * rng.standard_normal(n_seg - 1), 0]
        seg_t = _with_min_gaps(np.sort(np.clip(seg_t, 0, 1)), _MIN_SEGMENT / n_seg)
        k = np.clip(np.searchsorted(seg_t, warp, side="right") - 1, 0, n_seg - 1)
        u = (warp - seg_t[k]) / (seg_t[k + 1] - seg_t[k])
        u = 10 * u**3 - 15 * u**4 + 6 * u**5
        s = cusps[k] + u * (cusps[k + 1] - cusps[k])
        xy = path(s)
        scale = 1.0 + 0.04 * rng.standard_normal(2)
        offset = 0.4 * rng.standard_normal(2)
        deform = np.column_stack([_smooth_noise(rng, s, 4, spatial_std) for _ in range(2)])
        demos.append(xy * scale + offset + deform)
    return demos

