"""Optimal control for learned trajectory distributions: a CasADi finite-horizon tracking LQR.

Any posterior with ``predict(x) -> (mean (N, D), cov (N, D, D))`` becomes a compliant tracking plan: the
tracking precision is the inverse of the predicted covariance (clipped), so the controller is stiff where the
demonstrations agree and compliant where they vary (Calinon 2016).

>>> import numpy as np, control
>>> system = control.DoubleIntegrator(dim=3, dt=0.01)            # state [p, v], control = acceleration
>>> lqr = control.TrackingLQR(system, R=1e-2)
>>> T = 100
>>> Q = control.precision_from_covariance(np.tile(1e-2 * np.eye(3), (T, 1, 1)))
>>> plan = lqr.solve(np.zeros(6), np.tile([0.1, 0, 0, 0, 0, 0], (T, 1)), Q)
>>> plan.gains.shape, plan.stiffness.shape
((100, 3, 6), (100, 3, 3))

:class:`RecedingPlanner` re-plans during the motion: each cycle conditions the model on the via-points perception
reports, predicts the rest of the horizon and re-solves from the measured state, on compiled functions built once.

The modules: :mod:`control.systems` (``DoubleIntegrator``, ``LinearSystem``), :mod:`control.lqr` (``TrackingLQR``,
``TrackingPlan``; the compiled Riccati function, built once per shape and cached, underneath), :mod:`control.posterior`
(posterior → precision → plan: ``precision_from_covariance``, ``plan_from_posterior``), :mod:`control.receding`
(``RecedingPlanner``) and :mod:`control.settings` (``PlanSettings``, the one settings object of both).

Depends on numpy and casadi (and scipy for :func:`holding_weight`); never on ``gmrgp`` or ``robots``.
(Not python-control, which shares the import name.)

Errors: an argument of the wrong type raises ``TypeError``, one of the wrong value (shape, range, NaN, a matrix
that is not positive semi-definite) ``ValueError``; both messages start with the argument's name. A solution
that overflows raises ``FloatingPointError`` with a remedy.
"""

from .lqr import (
    DEFAULT_CONTROL_WEIGHT,
    RiccatiFunctionInfo,
    TrackingLQR,
    TrackingPlan,
    riccati_functions_built,
    riccati_numpy,
)
from .posterior import (
    COVARIANCE_RTOL,
    DEFAULT_MAX_PRECISION,
    DEFAULT_MIN_VARIANCE,
    Posterior,
    holding_weight,
    plan_from_mean_covariance,
    plan_from_posterior,
    precision_from_covariance,
)
from .receding import ConditionableModel, CycleTimings, PlanStatus, RecedingPlanner, ReplanResult
from .settings import PlanSettings
from .systems import DoubleIntegrator, LinearSystem

__all__ = [
    "COVARIANCE_RTOL",
    "DEFAULT_CONTROL_WEIGHT",
    "DEFAULT_MAX_PRECISION",
    "DEFAULT_MIN_VARIANCE",
    "ConditionableModel",
    "CycleTimings",
    "DoubleIntegrator",
    "holding_weight",
    "LinearSystem",
    "plan_from_mean_covariance",
    "plan_from_posterior",
    "PlanSettings",
    "PlanStatus",
    "Posterior",
    "precision_from_covariance",
    "RecedingPlanner",
    "ReplanResult",
    "riccati_functions_built",
    "riccati_numpy",
    "RiccatiFunctionInfo",
    "TrackingLQR",
    "TrackingPlan",
]
