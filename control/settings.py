"""How a posterior becomes a plan: one settings object for :func:`~control.plan_from_posterior` and
:class:`~control.RecedingPlanner`.

A task states its plan settings once (``PlanSettings(R=0.1, terminal_weight="hold", ...)``) and gives the same
object to the plan made before the motion and to the re-planner, so the two cannot drift apart.
"""

from __future__ import annotations

import warnings
from dataclasses import asdict, dataclass, fields

import numpy as np
from numpy.typing import ArrayLike

from .lqr import DEFAULT_CONTROL_WEIGHT

__all__ = ["DEFAULT_MAX_PRECISION", "DEFAULT_MIN_VARIANCE", "PlanSettings"]

DEFAULT_MIN_VARIANCE = 1e-6
"""Smallest covariance eigenvalue used (m²): a standard deviation of 1 mm."""

DEFAULT_MAX_PRECISION = 1e6
"""Largest eigenvalue of the position precision (1/m²), applied after ``scale``."""

class _Default:
    """The marker of a keyword the caller did not pass (its value then comes from the settings' defaults)."""

    def __repr__(self) -> str:
        return "<PlanSettings default>"


UNSET = _Default()
"""The default of every plan keyword of `plan_from_posterior` and `RecedingPlanner`: not passed (settings decide)."""


@dataclass(frozen=True)
class PlanSettings:
    """Everything but the posterior, the times and the initial state that decides a tracking plan.

    Q_t = ``scale`` · Σ_t⁻¹ with Σ_t's eigenvalues clipped to ``min_variance`` and the precision's to
    ``max_precision`` (:func:`~control.precision_from_covariance`); control cost R (:class:`~control.TrackingLQR`).

    Parameters
    ----------
    R : float or array-like, default ``DEFAULT_CONTROL_WEIGHT``
        Control weight (s⁴/m² for accelerations in metres), scalar, (D,), (D, D) or time-varying (T, D, D).
    scale : float, default 1.0
        Factor on Σ⁻¹; larger means stiffer tracking.
    min_variance : float, default 1e-6
        Lower bound of the covariance eigenvalues (m²).
    max_precision : float, default 1e6
        Upper bound of the precision eigenvalues after scaling (1/m²); ``np.inf`` for none.
    velocity_precision : float, default 0.0
        Isotropic precision of the velocities (s²/m²).
    terminal_weight : None, "hold", float or array-like, default None
        Extra weight on the last state; "hold": as if the final target were held (:func:`~control.holding_weight`).
    order : int, default 2
        Derivatives in the state (2: [positions, velocities]).
    jit : bool or None, default None
        See :class:`~control.TrackingLQR`.

    Notes
    -----
    With R = r I the position stiffness is about √(scale / (σ² r)) per unit inertia: 1 cm of standard deviation at
    r = 0.1 gives ~100 s⁻², 1 mm ~1000 s⁻².
    """

    R: ArrayLike = DEFAULT_CONTROL_WEIGHT
    scale: float = 1.0
    min_variance: float = DEFAULT_MIN_VARIANCE
    max_precision: float = DEFAULT_MAX_PRECISION
    velocity_precision: float = 0.0
    terminal_weight: ArrayLike | str | None = None
    order: int = 2
    jit: bool | None = None

    def to_dict(self) -> dict:
        """JSON-ready fields (arrays as nested lists)."""
        return {k: (np.asarray(v).tolist() if isinstance(v, np.ndarray) else v) for k, v in asdict(self).items()}


_FIELDS = tuple(f.name for f in fields(PlanSettings))


def resolve_settings(settings: PlanSettings | None, given: dict, where: str) -> PlanSettings:
    """The settings a function plans with: ``settings``, or the keywords ``given`` (name -> value, ``UNSET`` when
    the caller did not pass it) on top of the defaults. Passing both raises TypeError naming the keywords."""
    passed = {k: v for k, v in given.items() if v is not UNSET}
    if settings is None:
        return PlanSettings(**passed)
    if not isinstance(settings, PlanSettings):
        raise TypeError(f"settings is a {type(settings).__name__}, expected a control.PlanSettings or None")
    if passed:
        raise TypeError(f"{where}: give either settings or the keywords {', '.join(sorted(passed))}, not both "
                        "(dataclasses.replace(settings, ...) changes a field)")
    return settings


def renamed_keyword(old: str, new: str, old_value: object, new_value: object, where: str,
                    default: object = None) -> object:
    """The value of a renamed keyword: ``new_value``, or ``old_value`` with a DeprecationWarning (both: TypeError)."""
    if old_value is UNSET:
        return new_value
    if new_value is not default:
        raise TypeError(f"{where}: {old!r} is the deprecated name of {new!r}; give only {new!r}")
    warnings.warn(f"{where}: the keyword {old!r} is deprecated, use {new!r} (the old name goes in the next release)",
                  DeprecationWarning, stacklevel=3)
    return old_value
