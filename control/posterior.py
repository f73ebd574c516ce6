"""From a posterior (anything with ``predict(x) -> (mean, cov)``) to a compliant tracking plan.

"The required tracking precision is proportional to the inverse of the posterior covariance" (Calinon 2016):
where the demonstrations (or the via-points) agree the plan is stiff, where they vary it is compliant.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike

from ._checks import float_array, integer, real, same_numbers
from .lqr import DEFAULT_CONTROL_WEIGHT, TrackingLQR, TrackingPlan
from .settings import DEFAULT_MAX_PRECISION, DEFAULT_MIN_VARIANCE, UNSET, PlanSettings, resolve_settings
from .systems import DoubleIntegrator

# the building blocks (uniform_times, predict_pair, checked_prediction, tracking_plan) are public to the package's
# modules (the re-planner uses them) but not exported from ``control``
__all__ = [
    "COVARIANCE_RTOL",
    "DEFAULT_MAX_PRECISION",
    "DEFAULT_MIN_VARIANCE",
    "Posterior",
    "plan_from_mean_covariance",
    "plan_from_posterior",
    "precision_from_covariance",
]

COVARIANCE_RTOL = 1e-9
"""Eigenvalues of a covariance trajectory down to −COVARIANCE_RTOL times its largest entry are rounding (zero)."""

_TIME_RTOL = 1e-6
_HOLD_RTOL = 1e-12  # a final precision this close to the last one reuses its holding weight (receding planner)


class Posterior(Protocol):
    """What :func:`plan_from_posterior` needs: mean (N, D) and covariance (N, D, D) at inputs x (N, 1)."""

    def predict(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...


def _definite(M: np.ndarray) -> np.ndarray:
    """Which symmetric matrices (T, D, D), D <= 3, are positive definite: Sylvester's criterion (every leading
    minor > 0) in closed form, vectorised over T."""
    a = M[:, 0, 0]
    ok = a > 0
    if M.shape[1] >= 2:
        b, c = M[:, 0, 1], M[:, 1, 1]
        ok &= a * c - b * b > 0
    if M.shape[1] == 3:
        e, f, g = M[:, 0, 2], M[:, 1, 2], M[:, 2, 2]  # [[a, b, e], [b, c, f], [e, f, g]]
        ok &= a * (c * g - f * f) - b * (b * g - f * e) + e * (b * f - c * e) > 0
    return ok


def _unclipped_inverse(unit: np.ndarray, bound: float) -> tuple[np.ndarray, np.ndarray]:
    """For D <= 3: which covariances (T, D, D) have every eigenvalue above ``bound`` (Sylvester's criterion on
    unit − bound I) and their inverses (adjugate / determinant), vectorised over T.

    Where no eigenvalue is clipped, V diag(1 / λ) Vᵀ is the inverse itself: this gives it without T small
    eigen-decompositions (each costs more in numpy's per-matrix overhead than its arithmetic).
    """
    d = unit.shape[1]
    ok = _definite(unit - bound * np.eye(d))
    a = unit[:, 0, 0]
    if d == 1:
        return ok, 1.0 / np.where(ok, a, 1.0)[:, None, None]
    b, c = unit[:, 0, 1], unit[:, 1, 1]
    if d == 2:
        det = np.where(ok, a * c - b * b, 1.0)
        return ok, np.stack([np.stack([c, -b], -1), np.stack([-b, a], -1)], -2) / det[:, None, None]
    e, f, g = unit[:, 0, 2], unit[:, 1, 2], unit[:, 2, 2]  # [[a, b, e], [b, c, f], [e, f, g]]
    co = np.stack([c * g - f * f, e * f - b * g, b * f - c * e,
                   e * f - b * g, a * g - e * e, b * e - a * f,
                   b * f - c * e, b * e - a * f, a * c - b * b], -1).reshape(-1, 3, 3)  # cofactors (symmetric)
    det = np.where(ok, a * co[:, 0, 0] + b * co[:, 0, 1] + e * co[:, 0, 2], 1.0)
    return ok, co / det[:, None, None]


def _power_of_four(top: float) -> int:
    """The even exponent e with top <= 2^e < 4 top: the matrices are divided by 2^e, which is exact."""
    e = math.frexp(top)[1]
    return e + (e & 1)


def _spectrum(cov: np.ndarray, top: float | None = None, rows: np.ndarray | None = None
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Eigenvalues (T, D) and eigenvectors (T, D, D) of a trajectory of covariances, rounding clipped, and each
    matrix's lowest eigenvalue before the clipping (T,).

    Definiteness is judged against the scale of the whole trajectory (its largest entry): a covariance made exact
    by a noise-free via-point is zero up to rounding, and rounding of zero is not an indefinite matrix. Eigenvalues
    down to −COVARIANCE_RTOL times that scale count as zero (and are clipped to it); below, the covariance is not
    positive semi-definite. The matrices are divided by the power of four next to the scale first (exactly, so
    each matrix's result does not depend on the trajectory it is part of), so no entry up to the largest float
    overflows. ``top``: that scale when ``cov`` holds the ``rows`` of a trajectory (named in the error).
    """
    if top is None:
        top = float(np.abs(cov).max(initial=0.0))
    if top == 0.0:
        return (np.zeros(cov.shape[:2]), np.broadcast_to(np.eye(cov.shape[1]), cov.shape).copy(),
                np.zeros(cov.shape[0]))
    e = _power_of_four(top)
    unit = np.ldexp(cov, -e)
    variances, vectors = np.linalg.eigh(0.5 * unit + 0.5 * unit.transpose(0, 2, 1))
    lowest = np.ldexp(variances.min(axis=1, initial=0.0), e)
    negative = lowest < -COVARIANCE_RTOL * top
    if negative.any():
        t = int(np.argmax(negative))
        where = t if rows is None else int(rows[t])
        raise ValueError(f"cov[{where}] is not positive semi-definite (eigenvalue {lowest[t]:.3g}, "
                         f"below −{COVARIANCE_RTOL:g} times the largest entry of the trajectory, {top:.3g})")
    return np.ldexp(np.maximum(variances, 0.0), e), vectors, lowest


def precision_from_covariance(cov: ArrayLike, scale: float = 1.0, min_variance: float = DEFAULT_MIN_VARIANCE,
                              max_precision: float = DEFAULT_MAX_PRECISION, *, velocity_precision: float = 0.0,
                              order: int = 2) -> np.ndarray:
    """State precision Q_t from position covariances Σ_t, with bounded eigenvalues.

    Position block, by eigen-decomposition Σ_t = V diag(λ) Vᵀ:

        Q_t^pos = V diag(min(scale / max(λ, min_variance), max_precision)) Vᵀ

    so a near-zero variance (a via-point the posterior passes through exactly) gives a large but bounded
    precision, hence bounded gains. Velocity block: ``velocity_precision`` · I (default 0: velocities are free
    and damping comes from the control cost alone); the blocks of higher derivatives (order 3) and all cross
    blocks are zero.

    Parameters
    ----------
    cov : array-like, shape (T, D, D)
        Position covariances (m²), symmetric positive semi-definite up to rounding.
    scale : float, default 1.0
        Factor on Σ⁻¹ (dimensionless); larger means stiffer tracking.
    min_variance : float, default 1e-6
        Lower bound of the covariance eigenvalues (m²).
    max_precision : float, default 1e6
        Upper bound of the precision eigenvalues after scaling (1/m²); ``np.inf`` for none.
    velocity_precision : float, default 0.0
        Isotropic precision of the velocities (s²/m²), ≥ 0.
    order : int, default 2
        Derivatives in the state (2: [positions, velocities]); the state has order · D entries.

    Returns
    -------
    Q : ndarray, shape (T, order · D, order · D)
    """
    return _precision_terms(cov, scale, min_variance, max_precision, velocity_precision, order)[0]


def _precision_terms(cov: ArrayLike, scale: float, min_variance: float, max_precision: float,
                     velocity_precision: float, order: int) -> tuple[np.ndarray, float, np.ndarray, np.ndarray]:
    """:func:`precision_from_covariance` (arguments checked) with the largest entry of ``cov`` and the rows' kinds
    and lowest eigenvalues (:func:`_position_precision`)."""
    cov = float_array(cov, "cov")
    if cov.ndim != 3 or cov.shape[1] != cov.shape[2] or cov.shape[1] == 0:
        raise ValueError(f"cov has shape {cov.shape}, expected (T, D, D)")
    if not np.isfinite(cov).all():
        raise ValueError("cov contains non-finite values")
    scale = real(scale, "scale", positive=True)
    min_variance = real(min_variance, "min_variance", positive=True)
    max_precision = real(max_precision, "max_precision", positive=True, allow_inf=True)
    velocity_precision = real(velocity_precision, "velocity_precision", non_negative=True)
    order = integer(order, "order", minimum=1)
    T, D = cov.shape[0], cov.shape[1]
    Q = np.zeros((T, order * D, order * D))
    top = float(np.abs(cov).max(initial=0.0))
    kind, lowest = _position_precision(cov, top, scale, min_variance, max_precision, Q)
    if order >= 2 and velocity_precision > 0:
        Q[:, D : 2 * D, D : 2 * D] = velocity_precision * np.eye(D)
    return Q, top, kind, lowest


# how a row's precision was formed (_position_precision): closed-form inverse; every eigenvalue clipped; by
# eigen-decomposition with an eigenvalue above the bound (or no test of the clipped ones); by eigen-decomposition with
# none above it, but one below the semi-definiteness tolerance (which alone decides between it and _HELD)
_UNCLIPPED, _HELD, _EIGEN, _EIGEN_LOW = 0, 1, 2, 3


def _position_precision(cov: np.ndarray, top: float, scale: float, min_variance: float, max_precision: float,
                        Q: np.ndarray, rows: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The position block of :func:`precision_from_covariance` into Q[:, :D, :D] for covariances ``cov`` (T', D,
    D), the ``rows`` of a trajectory whose largest entry is ``top`` (default: all of it).

    Row by row: each precision depends on its own covariance and on ``top`` only through the tolerance of the
    semi-definiteness check (the matrices are divided by the power of four next to ``top``, exactly). Returns each
    row's kind (_UNCLIPPED: closed-form inverse, _HELD: every eigenvalue clipped, _EIGEN: eigen-decomposition) and
    its lowest eigenvalue (NaN where not computed): what a receding planner needs to reuse rows for another
    ``top`` (:func:`_cached_precision`). ``_EIGEN_LOW`` marks the eigen-decomposed rows with no eigenvalue above
    the bound.
    """
    T, D = cov.shape[0], cov.shape[1]
    rows = np.arange(T) if rows is None else rows
    kind = np.full(T, _EIGEN, dtype=np.int8)
    lowest = np.full(T, np.nan)
    rest = np.arange(T)
    if D <= 3 and top > 0.0:  # times without clipping: Q = scale Σ⁻¹ in closed form; the others by eigenvalues
        e = _power_of_four(top)
        unit = np.ldexp(cov, -e)
        unit = 0.5 * unit + 0.5 * unit.transpose(0, 2, 1)
        bound = math.ldexp(max(min_variance, scale / max_precision), -e)  # the eigenvalues below it are clipped
        ok, inv = _unclipped_inverse(unit, bound)
        ok &= scale / D >= top * np.finfo(float).tiny  # no precision underflows (the unit matrices' trace <= D)
        Q[rows[ok], :D, :D] = math.ldexp(scale, -e) * inv[ok]
        kind[ok] = _UNCLIPPED
        # every eigenvalue clipped (exact via-points): Q = min(scale / min_variance, max_precision) I, as the
        # eigen-decomposition gives it, once no eigenvalue is above the bound nor below −COVARIANCE_RTOL
        held = min(scale / min_variance, max_precision)
        if held >= np.finfo(float).tiny:
            below = ~ok & _definite(bound * np.eye(D) - unit)  # no eigenvalue above the bound
            flat = below & _tolerated(unit, math.ldexp(COVARIANCE_RTOL * top, -e))
            Q[rows[flat], :D, :D] = held * np.eye(D)
            kind[flat] = _HELD
            kind[below & ~flat] = _EIGEN_LOW
            ok |= flat
        rest = np.flatnonzero(~ok)
    if rest.size:
        lowest[rest] = _clipped_precision(cov, rest, top, scale, min_variance, max_precision, Q, rows)
    if not np.isfinite(Q[rows, :D, :D]).all():  # only with max_precision = inf and an extreme scale / min_variance
        raise ValueError(f"the precision overflows (scale / min_variance = {scale / min_variance:.3g} with "
                         "max_precision = inf); give a finite max_precision")
    return kind, lowest


def _tolerated(unit: np.ndarray, tolerance: float) -> np.ndarray:
    """Which matrices (T, D, D), D <= 3, have no eigenvalue below −``tolerance`` (Sylvester's criterion on
    unit + tolerance I)."""
    return _definite(unit + tolerance * np.eye(unit.shape[1]))


def _clipped_precision(cov: np.ndarray, rest: np.ndarray, top: float, scale: float, min_variance: float,
                       max_precision: float, Q: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """V diag(min(scale / max(λ, min_variance), max_precision)) Vᵀ of cov[rest] into Q[rows[rest], :D, :D]
    (eigen-decompositions, definiteness judged against the whole trajectory's largest entry ``top``); returns
    their lowest eigenvalues."""
    D = cov.shape[1]
    variances, vectors, lowest = _spectrum(cov[rest], top, rows[rest])
    precisions = scale / np.maximum(variances, min_variance)
    underflow = precisions.min(axis=1, initial=np.inf) < np.finfo(float).tiny
    if underflow.any():
        i = int(np.argmax(underflow))
        raise ValueError(f"cov[{rows[rest[i]]}] has a variance of {variances[i].max():.3g} m², whose precision "
                         f"(scale / variance = {precisions[i].min():.3g}) underflows; check the units of the "
                         "posterior (m²) and scale")
    precisions = np.minimum(precisions, max_precision)  # clipped spectrum
    block = (vectors * precisions[:, None, :]) @ vectors.transpose(0, 2, 1)  # V diag(q) Vᵀ
    Q[rows[rest], :D, :D] = 0.5 * block + 0.5 * block.transpose(0, 2, 1)  # (the closed forms are symmetric)
    return lowest


def uniform_times(times: ArrayLike) -> tuple[np.ndarray, float]:
    """``times`` as a checked, uniform grid (T+1,) and its step dt; ValueError naming ``times`` otherwise."""
    times = float_array(times, "times")
    if times.ndim == 2 and times.shape[1] == 1:
        times = times[:, 0]
    if times.ndim != 1 or times.shape[0] < 2:
        raise ValueError(f"times has shape {times.shape}, expected (T+1,) with T >= 1")
    if not np.isfinite(times).all():
        raise ValueError("times contains non-finite values")
    steps = np.diff(times)
    dt = float(steps.mean())
    if not dt > 0 or np.abs(steps - dt).max() > _TIME_RTOL * dt:
        raise ValueError("times is not increasing with a uniform step (max deviation "
                         f"{np.abs(steps - dt).max():.3g} s from the mean step {dt:.6g} s)")
    return times, dt


def plan_from_mean_covariance(times: ArrayLike, mean: ArrayLike, cov: ArrayLike, x0: ArrayLike | None = None, *,
                              R: ArrayLike = DEFAULT_CONTROL_WEIGHT, scale: float = 1.0,
                              min_variance: float = DEFAULT_MIN_VARIANCE,
                              max_precision: float = DEFAULT_MAX_PRECISION, velocity_precision: float = 0.0,
                              terminal_weight: ArrayLike | str | None = None, order: int = 2,
                              jit: bool | None = None) -> TrackingPlan:
    """Plan tracking a predicted mean with precision from the predicted covariance.

    The system is a :class:`~control.DoubleIntegrator` (control = acceleration for ``order = 2``) with the
    time step of ``times``. Reference at times[t], t = 1..T: positions ``mean[t]``, velocities (and
    accelerations for ``order = 3``) by finite differences of the mean over all of ``times``
    (``numpy.gradient``: central differences inside, one-sided at the ends). Precision from ``cov[1:]`` by
    :func:`precision_from_covariance`.

    Parameters
    ----------
    times : array-like, shape (T+1,) or (T+1, 1)
        Uniformly spaced times (s); x0 is at times[0].
    mean : array-like, shape (T+1, D)
        Predicted positions at ``times``.
    cov : array-like, shape (T+1, D, D)
        Predicted covariances at ``times`` (cov[0] is not used).
    x0 : array-like, shape (order · D,), optional
        Initial state; default [mean[0], zero velocity (and acceleration)].
    R, jit
        See :class:`~control.TrackingLQR` (for metre-scale demonstrations take R = 0.1: see
        :data:`~control.DEFAULT_CONTROL_WEIGHT`).
    terminal_weight : None, "hold", float or array-like, shape (order · D, order · D)
        Extra weight on the last state (:meth:`~control.TrackingLQR.solve`); "hold" uses
        :func:`holding_weight`, so the gains stay up to the end as if the final target were held.
    scale, min_variance, max_precision, velocity_precision, order
        See :func:`precision_from_covariance`.

    Returns
    -------
    TrackingPlan
    """
    times, dt = uniform_times(times)
    order = integer(order, "order", minimum=1)
    mean, cov = checked_prediction(times.shape[0], mean, cov)
    lqr = TrackingLQR(DoubleIntegrator(mean.shape[1], dt, order=order), R, jit=jit)
    return tracking_plan(lqr, times, mean, cov, x0, scale=scale, min_variance=min_variance,
                          max_precision=max_precision, velocity_precision=velocity_precision,
                          terminal_weight=terminal_weight)


def checked_prediction(N: int, mean: ArrayLike, cov: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """mean (N, D) finite and cov (N, D, D), or a ValueError naming them."""
    mean = float_array(mean, "mean")
    if mean.ndim != 2 or mean.shape[0] != N or mean.shape[1] == 0:
        raise ValueError(f"mean has shape {mean.shape}, expected ({N}, D) (one row per time)")
    D = mean.shape[1]
    cov = float_array(cov, "cov")
    if cov.shape != (N, D, D):
        raise ValueError(f"cov has shape {cov.shape}, expected ({N}, {D}, {D})")
    if not np.isfinite(mean).all():
        raise ValueError("mean contains non-finite values")
    return mean, cov


def tracking_plan(lqr: TrackingLQR, times: np.ndarray, mean: np.ndarray, cov: np.ndarray, x0: ArrayLike | None, *,
                  scale: float, min_variance: float, max_precision: float, velocity_precision: float,
                  terminal_weight: ArrayLike | str | None, horizon: int | None = None,
                  hold_cache: dict | None = None, precision_cache: dict | None = None,
                  factor_cache: dict | None = None) -> TrackingPlan:
    """The plan of :func:`plan_from_mean_covariance` on a given LQR (its system's dt is the step of ``times``).

    ``horizon`` pads the LQR problem (:meth:`TrackingLQR.solve`); ``hold_cache`` (a dict) keeps the holding
    weight of the last final precision, which a receding planner meets again (up to rounding) at every cycle.
    ``precision_cache`` (a dict) keeps the last covariances and their precisions: covariances equal to the end of
    those (a receding planner's remaining horizon, when only the via-points' positions moved: a GP's covariance
    does not depend on them) take the end of the precisions instead of being bounded and inverted again.
    ``factor_cache`` (a dict): :meth:`TrackingLQR.solve`'s, the recursion's factors of the last precisions, so
    that a plan for the end of them runs only the reference's affine pass.
    """
    order = lqr.system.n_states // mean.shape[1]
    settings = (scale, min_variance, max_precision, velocity_precision, order)
    Q = _cached_precision(precision_cache, cov[1:], settings)
    if Q is None:
        Q, top, kind, lowest = _precision_terms(cov[1:], *settings)
        if precision_cache is not None:
            Q.setflags(write=False)  # shared by the plans that take its end
            precision_cache["entry"] = _KeptPrecision.of(cov[1:].copy(), Q, settings, top, kind, lowest)
    derivatives = [mean]
    for _ in range(order - 1):
        derivatives.append(_gradient(derivatives[-1], lqr.system.dt))  # finite differences of the mean
    reference = np.concatenate(derivatives, axis=1)[1:]
    if x0 is None:
        x0 = np.concatenate((mean[0], np.zeros((order - 1) * mean.shape[1])))
    return lqr.solve(x0, reference, Q, terminal_weight=_terminal(lqr, Q[-1], terminal_weight, hold_cache),
                     t0=times[0], horizon=horizon, factor_cache=factor_cache)


def _terminal(lqr: TrackingLQR, Q_last: np.ndarray, terminal_weight: ArrayLike | str | None,
              hold_cache: dict | None) -> ArrayLike | None:
    """The terminal weight of a plan whose last precision is ``Q_last``: :func:`holding_weight` for "hold" (kept
    in ``hold_cache`` for the same final precision, up to rounding), else ``terminal_weight`` as given."""
    if not isinstance(terminal_weight, str):
        return terminal_weight
    if terminal_weight != "hold":
        raise ValueError(f"terminal_weight is {terminal_weight!r}, expected 'hold', a scalar or a matrix")
    cached = None if hold_cache is None else hold_cache.get("Q")
    if cached is not None and (Q_last.tolist() == hold_cache["rows"]
                               or np.abs(Q_last - cached).max() <= _HOLD_RTOL * np.abs(cached).max()):
        return hold_cache["weight"]  # the same final precision (up to rounding)
    weight = holding_weight(lqr.system.A, lqr.system.B, Q_last, lqr.R if lqr.R.ndim == 2 else lqr.R[-1])
    if hold_cache is not None:
        weight.setflags(write=False)  # the same object at every cycle: the LQR checks it once
        hold_cache.update(Q=Q_last.copy(), rows=Q_last.tolist(), weight=weight)
    return weight


def tail_plan(lqr: TrackingLQR, plan: TrackingPlan, shift: int, x0: np.ndarray, t0: float, *, scale: float,
              min_variance: float, max_precision: float, velocity_precision: float,
              terminal_weight: ArrayLike | str | None, horizon: int | None, hold_cache: dict | None,
              precision_cache: dict, factor_cache: dict | None) -> TrackingPlan | None:
    """The plan :func:`tracking_plan` makes from ``x0`` at ``plan.times[shift]`` (given as ``t0``: the caller's grid)
    for the same posterior at the end of ``plan``'s times (a receding planner whose posterior did not change),
    without predicting again; None when ``precision_cache`` does not hold ``plan``'s covariances (then predict and
    call :func:`tracking_plan`).

    ``plan`` must come from :func:`tracking_plan` (or this function) with the same ``precision_cache`` and settings:
    the cache then holds its covariances at its end (a GP's covariance does not depend on the via-points' values).
    The precisions are those of the end of them, judged for the end's largest entry (:func:`_cached_precision`), as
    from scratch. The reference is the end of ``plan``'s: for order 2 every velocity but the two at the ends of a
    prediction is a central difference of the mean, the same in both (the one-sided one at the start belongs to the
    dropped first time, the one at the end is the same). Not for order 3 (its accelerations at the start differ).
    """
    order = lqr.system.n_states // plan.position_dim
    entry = precision_cache.get("entry")
    n = plan.horizon - shift
    if order != 2 or entry is None or entry.cov.shape[0] < plan.horizon or not 1 <= n <= plan.horizon:
        return None
    settings = (scale, min_variance, max_precision, velocity_precision, order)
    Q = _cached_precision(precision_cache, entry.cov[entry.cov.shape[0] - n:], settings)
    if Q is None:
        return None
    return lqr.solve(x0, plan.reference[shift:], Q, terminal_weight=_terminal(lqr, Q[-1], terminal_weight, hold_cache),
                     t0=t0, horizon=horizon, factor_cache=factor_cache)


def _gradient(f: np.ndarray, dt: float) -> np.ndarray:
    """``numpy.gradient(f, dt, axis=0)`` for uniform steps and at least 2 rows, as the same operations without its
    general-purpose set-up: central differences inside, one-sided ones at the ends."""
    out = np.empty_like(f)
    out[1:-1] = (f[2:] - f[:-2]) / (2.0 * dt)
    out[0] = (f[1] - f[0]) / dt
    out[-1] = (f[-1] - f[-2]) / dt
    return out


@dataclass(frozen=True)
class _KeptPrecision:
    """The covariances and precisions of a receding planner's last cycle, with the largest entry of the covariances
    and each row's kind and lowest eigenvalue (:func:`_position_precision`)."""

    cov: np.ndarray
    Q: np.ndarray
    settings: tuple
    top: float
    kind: np.ndarray
    lowest: np.ndarray
    row_top: np.ndarray  # the largest |entry| of each covariance (their maximum is ``top``)
    safe: np.ndarray | None = None  # rows held at every smaller largest entry (_surely_held), when first needed

    @classmethod
    def of(cls, cov: np.ndarray, Q: np.ndarray, settings: tuple, top: float, kind: np.ndarray,
           lowest: np.ndarray) -> _KeptPrecision:
        """The entry for covariances ``cov`` (kept as given: pass a copy) and what :func:`_precision_terms` made of
        them."""
        cov.setflags(write=False)  # (tail_plan hands back views of it)
        return cls(cov, Q, settings, top, kind, lowest, np.abs(cov).max(axis=(1, 2), initial=0.0))


def _cached_precision(cache: dict | None, cov: np.ndarray, settings: tuple) -> np.ndarray | None:
    """The precisions of ``cov`` from the kept ones when ``cov`` equals the end of the kept covariances with the
    same settings, else None.

    A row's precision depends on its covariance alone, and on the trajectory's largest entry only through the
    semi-definiteness tolerance (:func:`_position_precision`): with the same largest entry the end of the kept
    precisions is returned as is; with another one (it left the horizon) the rows that tolerance decides (every
    eigenvalue clipped, or a negative lowest eigenvalue) are judged again and the others kept, so every row is
    the one :func:`precision_from_covariance` gives for ``cov``.
    """
    entry = None if cache is None else cache.get("entry")
    if entry is None or entry.settings != settings:
        return None
    kept, n = entry.cov, cov.shape[0]
    m = kept.shape[0] - n
    if m < 0 or kept.shape[1:] != cov.shape[1:] or not same_numbers(kept[m:], cov):
        return None
    top = float(entry.row_top[m:].max(initial=0.0))  # the largest entry of cov (equal to the end of the kept ones)
    if top == entry.top:
        return entry.Q[m:]
    scale, min_variance, max_precision, _, _ = settings
    D = cov.shape[1]
    if top == 0.0 or not scale / D >= entry.top * np.finfo(float).tiny:
        return None  # (a trajectory of zeros; a precision that underflowed at the old scale: judged anew)
    kind, lowest, Q = entry.kind[m:], entry.lowest[m:], entry.Q[m:]
    held = min(scale / min_variance, max_precision)
    flat = again = np.zeros(0, dtype=int)
    safe = entry.safe if entry.safe is not None or D != 3 else _surely_held(entry.cov, entry.kind, entry.top)
    if D <= 3 and held >= np.finfo(float).tiny:  # the rows with no eigenvalue above the bound: the tolerance
        # decides (a τ-free test decided the rest); rows surely held at any smaller tolerance need no test
        doubt = (kind == _EIGEN_LOW) | ((kind == _HELD) if safe is None else (kind == _HELD) & ~safe[m:])
        candidates = np.flatnonzero(doubt)
    if D <= 3 and held >= np.finfo(float).tiny and candidates.size:
        e = _power_of_four(top)
        unit = np.ldexp(cov[candidates], -e)
        tolerated = _tolerated(0.5 * unit + 0.5 * unit.transpose(0, 2, 1), math.ldexp(COVARIANCE_RTOL * top, -e))
        flat = candidates[tolerated & (kind[candidates] == _EIGEN_LOW)]  # held now
        again = candidates[~tolerated & (kind[candidates] == _HELD)]  # no longer held: eigen-decomposed
    below = np.flatnonzero(((kind == _EIGEN) | (kind == _EIGEN_LOW)) & (lowest < -COVARIANCE_RTOL * top))
    redo = np.union1d(np.setdiff1d(below, flat), again) if below.size else again  # (an error, as a first time)
    if flat.size or redo.size:
        kind, lowest, Q = kind.copy(), lowest.copy(), Q.copy()
        Q[flat, :D, :D] = held * np.eye(D)
        kind[flat], lowest[flat] = _HELD, np.nan
        if redo.size:
            lowest[redo] = _clipped_precision(cov, redo, top, scale, min_variance, max_precision, Q, np.arange(n))
            kind[redo] = _EIGEN_LOW
        Q.setflags(write=False)
    cache["entry"] = _KeptPrecision(entry.cov[m:], Q, settings, top, kind, lowest, entry.row_top[m:],
                                    None if safe is None else safe[m:])
    return Q


_SURE = 1e-4  # a held row whose lowest eigenvalue exceeds this times its largest entry stays tolerated (_surely_held)


def _surely_held(cov: np.ndarray, kind: np.ndarray, top: float) -> np.ndarray:
    """Which rows of a kept trajectory (D = 3) are held (every eigenvalue clipped) and pass the tolerance test of
    :func:`_tolerated` at every largest entry up to ``top``, as computed in floating point: those need no test when
    the largest entry falls (it never rises: the covariances are the ends of the kept ones).

    The test is Sylvester's criterion on M = unit + τ I (unit: the symmetrised covariance divided exactly by a power
    of four, τ <= that of ``top``). The leading minors of M are at least λ_min(M), λ_min(M)², λ_min(M)³ (Cauchy's
    interlacing) and are computed with errors below 2 ε ‖M‖, 6 ε ‖M‖² and 120 ε ‖M‖³ (‖M‖ the largest entry; M's
    entries themselves are rounded by at most ε ‖M‖): so every computed minor is positive when λ_min(M) > (120 ε)^(1/3)
    ‖M‖ ≈ 3e-5 ‖M‖. With λ_min(M) >= λ_min(unit) − ε ‖M‖ and the eigenvalue computed to 64 · 3 ε of the matrix's
    largest entry (LAPACK's backward stability, generously), a held row whose computed lowest eigenvalue, less that
    error, exceeds ``_SURE`` = 1e-4 times (its largest entry + the tolerance) passes the test at every such τ.
    ``tests/test_replanning_reuse.py`` checks the precisions against those from scratch over receding horizons.
    """
    safe = np.zeros(kind.shape, dtype=bool)
    rows = np.flatnonzero(kind == _HELD)
    if rows.size:
        c = cov[rows]
        c = 0.5 * c + 0.5 * c.transpose(0, 2, 1)
        size = np.abs(c).max(axis=(1, 2))
        low = np.linalg.eigvalsh(c)[:, 0] - 64 * 3 * np.finfo(float).eps * size
        safe[rows] = low > _SURE * (size + COVARIANCE_RTOL * top)
    safe.setflags(write=False)
    return safe


def holding_weight(A: ArrayLike, B: ArrayLike, Q: ArrayLike, R: ArrayLike) -> np.ndarray:
    """Terminal weight that makes the plan's end behave as if the last target were held forever.

    The infinite-horizon cost-to-go X of tracking with precision Q (discrete algebraic Riccati equation,
    X = Q + Aᵀ X A − Aᵀ X B (R + Bᵀ X B)⁻¹ Bᵀ X A) replaces Q at the last step: the weight returned is X − Q.
    Without it a finite horizon's gains fall to zero over its last steps, leaving the final pose compliant.
    """
    from scipy.linalg import solve_discrete_are

    A, B, Q, R = (float_array(a, name) for a, name in ((A, "A"), (B, "B"), (Q, "Q"), (R, "R")))
    n = A.shape[0] if A.ndim == 2 else -1
    if A.shape != (n, n) or B.ndim != 2 or B.shape[0] != n:
        raise ValueError(f"A has shape {A.shape} and B {B.shape}, expected (n, n) and (n, m)")
    if Q.shape != (n, n) or R.shape != (B.shape[1], B.shape[1]):
        raise ValueError(f"Q has shape {Q.shape} and R {R.shape}, expected ({n}, {n}) and "
                         f"({B.shape[1]}, {B.shape[1]})")
    try:
        X = solve_discrete_are(A, B, Q, R)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise ValueError(f"no stationary holding weight for the final precision ({exc}); "
                         "give the position a positive precision at the last step") from exc
    W = X - Q
    return (W + W.T) / 2


def predict_pair(posterior: Posterior, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``posterior.predict(x)`` as a (mean, cov) pair; TypeError naming ``posterior.predict`` otherwise."""
    prediction = posterior.predict(x)
    if not isinstance(prediction, (tuple, list)) or len(prediction) != 2:
        raise TypeError(f"posterior.predict returned a {type(prediction).__name__}, expected a (mean, cov) pair")
    return prediction[0], prediction[1]


def plan_from_posterior(posterior: Posterior, times: ArrayLike, x0: ArrayLike | None = None, *,
                        settings: PlanSettings | None = None, R: ArrayLike = UNSET, scale: float = UNSET,
                        min_variance: float = UNSET, max_precision: float = UNSET,
                        velocity_precision: float = UNSET, terminal_weight: ArrayLike | str | None = UNSET,
                        order: int = UNSET, jit: bool | None = UNSET) -> TrackingPlan:
    """Predict, turn the covariance into precision, and plan, in one call.

    Calls ``posterior.predict(times.reshape(-1, 1))`` once, at all T+1 times (times[0] gives the default x0
    and anchors the finite differences), then :func:`plan_from_mean_covariance`. Works with any model with
    that ``predict`` (GMRGP, MOGP, GMR, ProMP, KMP, ...).

    Parameters
    ----------
    posterior : object with ``predict(x) -> (mean, cov)``
        ``x`` of shape (N, 1) (time), mean (N, D), cov (N, D, D).
    times : array-like, shape (T+1,) or (T+1, 1)
        Uniformly spaced times (s).
    x0 : array-like, shape (order · D,), optional
        See :func:`plan_from_mean_covariance`.
    settings : PlanSettings, optional
        All the settings at once (the same object a :class:`~control.RecedingPlanner` takes); then none of the
        keywords below may be given.
    R, scale, min_variance, max_precision, velocity_precision, terminal_weight, order, jit
        See :func:`plan_from_mean_covariance`; a keyword not given takes :class:`PlanSettings`' default.

    Returns
    -------
    TrackingPlan
    """
    s = resolve_settings(settings, {"R": R, "scale": scale, "min_variance": min_variance,
                                    "max_precision": max_precision, "velocity_precision": velocity_precision,
                                    "terminal_weight": terminal_weight, "order": order, "jit": jit},
                         "plan_from_posterior")
    if not callable(getattr(posterior, "predict", None)):
        raise TypeError(f"posterior is a {type(posterior).__name__} without a predict(x) method")
    times, _ = uniform_times(times)
    mean, cov = predict_pair(posterior, times.reshape(-1, 1))
    return plan_from_mean_covariance(times, mean, cov, x0, R=s.R, scale=s.scale, min_variance=s.min_variance,
                                     max_precision=s.max_precision, velocity_precision=s.velocity_precision,
                                     terminal_weight=s.terminal_weight, order=s.order, jit=s.jit)
