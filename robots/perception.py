"""A perception stub: reports a changing world at a fixed rate, with noise, a latency, drop-outs and outliers.

Generic (no model or planner library): the world is a callable ``truth(t) -> {name: position (3,)}`` (e.g. the
centres of the objects of a scene at time t) and a report is what a vision system would deliver. A report is
*taken* at ``t_k = k / rate`` (k = 0, 1, …), perturbed by Gaussian noise of ``noise_std`` metres per axis, and
*delivered* ``latency`` seconds later; :meth:`PerceptionStub.poll` returns the newest report delivered by the
current time (or None when nothing new arrived). Faults:

- ``dropouts``: intervals of the delivery time in which no report arrives (a camera that stops);
- ``outliers``: ``(t_from, t_to, name, offset)``: the reports taken in [t_from, t_to) put object ``name`` at its
  true position plus ``offset`` (a ghost detection, e.g. far out of reach).

The noise of report k is drawn from its own generator (seeded by ``(random_state, k)``), so the reports do not
depend on how often, or whether, the stub is polled.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import InitVar, dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from ._checks import as_array, count, positive
from ._deprecation import UNSET, renamed

__all__ = ["PerceptionReport", "PerceptionStub", "PiecewiseMotion", "piecewise_motion"]


@dataclass(frozen=True)
class PerceptionReport:
    """One report: when it was taken and delivered (s), the perceived positions by object name (m) and their
    covariances (m², (3, 3) each: what the vision system states about its own error; ``None``: none stated)."""

    index: int
    taken: float
    delivered: float
    positions: dict[str, np.ndarray]
    outlier: bool = False
    covariance: dict[str, np.ndarray] | None = None


@dataclass
class PerceptionStub:
    """Reports ``truth(t)`` at ``rate`` Hz with ``noise_std`` m of Gaussian noise per axis, ``latency`` s late.

    Parameters
    ----------
    truth : callable, t -> dict of str to array-like (3,)
        True positions of the objects at time t (s).
    rate : float, default 30
        Reports per second (taken at k / rate).
    noise_std : float, default 0.003
        Standard deviation of the noise added to every coordinate, m (formerly ``noise``).
    latency : float, default 0.05
        Delay between taking a report and delivering it, s.
    dropouts : sequence of (float, float)
        Delivery-time intervals [start, end) with no report.
    outliers : sequence of (float, float, str, array-like (3,))
        Reports taken in [t_from, t_to) put object ``name`` ``offset`` m away from its true position.
    random_state : int, default 0
        Seed of the noise (formerly ``seed``). The old keywords ``noise`` and ``seed`` still work with a
        DeprecationWarning.

    Attributes
    ----------
    n_polled_, n_delivered_ : int
        Polls made and new reports returned.

    Every report states its covariance, ``noise_std² I`` per object (:attr:`covariance`): the stub's noise is
    what it says it is (an outlier is not announced).
    """

    truth: Callable[[float], Mapping[str, ArrayLike]]
    rate: float = 30.0
    noise_std: float = 0.003
    latency: float = 0.05
    dropouts: Sequence[tuple[float, float]] = ()
    outliers: Sequence[tuple[float, float, str, ArrayLike]] = ()
    random_state: int = 0
    noise: InitVar[float] = field(default=UNSET, kw_only=True)  # deprecated names
    seed: InitVar[int] = field(default=UNSET, kw_only=True)
    n_polled_: int = field(default=0, init=False)
    n_delivered_: int = field(default=0, init=False)
    _last: int = field(default=-1, init=False, repr=False)

    def __post_init__(self, noise=UNSET, seed=UNSET):
        self.noise_std = renamed("noise", "noise_std", noise, self.noise_std, "PerceptionStub", 0.003)
        self.random_state = renamed("seed", "random_state", seed, self.random_state, "PerceptionStub", 0)
        if not callable(self.truth):
            raise TypeError(f"truth must be callable t -> {{name: position}}, got {type(self.truth).__name__}")
        self.rate = positive(self.rate, "rate")
        self.noise_std = positive(self.noise_std, "noise_std", allow_zero=True)
        self.latency = positive(self.latency, "latency", allow_zero=True)
        drops = []
        for i, d in enumerate(self.dropouts):
            a, b = (float(v) for v in as_array(d, (2,), f"dropouts[{i}]", "(start, end), s"))
            if not b > a:
                raise ValueError(f"dropouts[{i}] is ({a}, {b}), expected start < end")
            drops.append((a, b))
        self.dropouts = tuple(drops)
        outs = []
        for i, o in enumerate(self.outliers):
            if len(o) != 4 or not isinstance(o[2], str):
                raise TypeError(f"outliers[{i}] must be (t_from, t_to, name, offset (3,))")
            outs.append((float(o[0]), float(o[1]), o[2], as_array(o[3], (3,), f"outliers[{i}] offset", "m")))
        self.outliers = tuple(outs)
        self.random_state = count(self.random_state, "random_state", minimum=0)

    @property
    def covariance(self) -> np.ndarray:
        """The covariance every report states for each position, ``noise_std² I`` (3, 3), m²."""
        return self.noise_std ** 2 * np.eye(3)

    @property
    def period(self) -> float:
        """Seconds between two reports taken."""
        return 1.0 / self.rate

    def report(self, k: int) -> PerceptionReport:
        """Report ``k`` (taken at k / rate), whether or not it is delivered."""
        taken = k / self.rate
        rng = np.random.default_rng((self.random_state, k))
        positions, outlier = {}, False
        for name, p in sorted(self.truth(taken).items()):
            p = (as_array(p, (3,), f"truth({taken:g})[{name!r}]", "position, m")
                 + self.noise_std * rng.standard_normal(3))
            for t_from, t_to, which, offset in self.outliers:
                if which == name and t_from <= taken < t_to:
                    p, outlier = p + offset, True
            positions[name] = p
        return PerceptionReport(k, taken, taken + self.latency, positions, outlier,
                                {name: self.covariance for name in positions})

    def delivered(self, k: int) -> bool:
        """Whether report ``k`` arrives (its delivery time is outside every drop-out)."""
        t = k / self.rate + self.latency
        return not any(a <= t < b for a, b in self.dropouts)

    def poll(self, t: float) -> PerceptionReport | None:
        """The newest report delivered by time ``t`` and not returned before; None when nothing new arrived."""
        self.n_polled_ += 1
        newest = math.floor((float(t) - self.latency) * self.rate + 1e-9)
        for k in range(newest, self._last, -1):
            if self.delivered(k):
                self._last = newest
                self.n_delivered_ += 1
                return self.report(k)
        self._last = max(self._last, newest)
        return None

    def reset(self) -> PerceptionStub:
        """Forget what was polled (the next poll starts again from the first report); returns self."""
        self._last, self.n_polled_, self.n_delivered_ = -1, 0, 0
        return self


@dataclass(frozen=True, eq=False)
class PiecewiseMotion:
    """A position over time (a picklable callable): ``start``, then each move ``(t_begin, duration, shift)``.

    A move slides the object by ``shift`` (3,) m over ``duration`` s from ``t_begin`` with a smooth
    (minimum-jerk) profile; a zero duration jumps. ``motion(t) -> (3,)``.
    """

    start: np.ndarray
    moves: tuple[tuple[float, float, np.ndarray], ...]

    def __call__(self, t: float) -> np.ndarray:
        p = self.start.copy()
        for t0, duration, shift in self.moves:
            if t >= t0:
                s = 1.0 if duration == 0.0 else min((t - t0) / duration, 1.0)
                p = p + shift * (s**3 * (10 - 15 * s + 6 * s**2))
        return p


def piecewise_motion(start: ArrayLike, moves: Sequence[tuple[float, float, ArrayLike]]) -> PiecewiseMotion:
    """A :class:`PiecewiseMotion` from ``start`` (3,) and moves ``(t_begin, duration, shift (3,))``, validated."""
    p0 = as_array(start, (3,), "start", "position, m")
    steps = []
    for i, m in enumerate(moves):
        if len(m) != 3:
            raise TypeError(f"moves[{i}] must be (t_begin, duration, shift (3,))")
        steps.append((float(m[0]), positive(m[1], f"moves[{i}] duration", allow_zero=True),
                      as_array(m[2], (3,), f"moves[{i}] shift", "m")))
    return PiecewiseMotion(p0, tuple(steps))
