"""A pose posterior seen in one chart: tangent vectors at a fixed base, for vector planners.

See :mod:`gmrgp.pose` for the geometry and the conventions.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from .. import _checks
from .._derived import Derived
from .gmr import PoseGMR, rotate_tangent_block
from .gp import PoseGMRGP
from .manifolds import (
    check_unit_quaternions,
    continuous,
    exp_map,
    frechet_mean,
    log_map,
    transport_matrix,
)

__all__ = ["PoseChart"]


def _unit_base(base: ArrayLike) -> np.ndarray:
    """The chart's base as a unit quaternion (4,), checked (ValueError naming ``base``)."""
    unit = check_unit_quaternions(_checks.float_array(base, "base"), "base")
    if unit.shape != (4,):
        raise ValueError(f"base must be one quaternion (4,), got shape {unit.shape}")
    return unit


class PoseChart(Derived):
    """A pose model seen in one chart: ``predict(x)`` → ([position, Log_b(q)] (n, 6), covariance (n, 6, 6) in T_b).

    Planners that work on vectors (a tracking LQR, :func:`control.plan_from_posterior`) see a pose posterior through
    it: the rotation vector ω = Log_b(q) in the tangent space at one base b (world coordinates), the covariance
    parallel-transported from the tangent space at each predicted mean to T_b. Near b (the trajectory's orientations
    within a few tens of degrees of it) differences of ω are the tangent error to first order; the orientation of a
    chart point is Exp_b(ω) = Exp(ω) ⊗ b.

    Parameters
    ----------
    model : object with ``predict(x) -> (mean (n, n_euclidean + 4), cov (n, n_euclidean + 3, n_euclidean + 3))``
        A :class:`PoseGMRGP`, :class:`PoseGMR`, or a baseline with the same outputs.
    base : array-like, shape (4,)
        The chart's base quaternion (w, x, y, z); :meth:`around` picks the Fréchet mean of the predicted ones.
    n_euclidean : int
        Euclidean columns before the quaternion (3 for a pose).
    """

    def __init__(self, model, base: ArrayLike, n_euclidean: int = 3):
        if isinstance(model, type) or not callable(getattr(model, "predict", None)):
            raise TypeError(f"model must be a fitted model with a predict(x) method, got {type(model).__name__}")
        _unit_base(base)  # checked here, normalised on first use
        self.model = model
        self.base = base
        self.n_euclidean = _checks.integer(n_euclidean, "n_euclidean", minimum=0)

    _derived_names = frozenset({"_base"})

    def _derive(self) -> None:
        if "_base" not in self.__dict__:
            self._base = _unit_base(self.base)

    @classmethod
    def around(cls, model: PoseGMR | PoseGMRGP, x: ArrayLike, n_euclidean: int = 3) -> PoseChart:
        """The chart whose base is the Fréchet mean of the orientations ``model`` predicts at inputs x."""
        if isinstance(model, type) or not callable(getattr(model, "predict", None)):
            raise TypeError(f"model must be a fitted model with a predict(x) method, got {type(model).__name__}")
        n_euclidean = _checks.integer(n_euclidean, "n_euclidean", minimum=0)
        mean, _ = model.predict(x)
        if mean.ndim != 2 or mean.shape[1] != n_euclidean + 4:
            raise ValueError(f"model predicts {mean.shape[-1]} columns, but n_euclidean={n_euclidean} needs "
                             f"{n_euclidean + 4} (the Euclidean columns and a quaternion)")
        return cls(model, frechet_mean(check_unit_quaternions(mean[:, n_euclidean:], "predicted mean")), n_euclidean)

    def predict(self, x: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Chart coordinates [Euclidean, ω] (n, D) and their covariance (n, D, D) at inputs x."""
        mean, cov = self.model.predict(x)
        ne = self.n_euclidean
        q = mean[:, ne:]
        chart = np.hstack([mean[:, :ne], log_map(q, self._base[None])])
        return chart, rotate_tangent_block(cov, transport_matrix(q, self._base[None]), ne)

    def to_pose(self, chart: ArrayLike) -> np.ndarray:
        """Poses (n, n_euclidean + 4) of chart coordinates (n, n_euclidean + 3)."""
        c = _checks.float_array(chart, "chart")
        d = self.n_euclidean + 3
        if c.ndim != 2 or c.shape[1] != d:
            raise ValueError(f"chart must have shape (n, {d}) (the Euclidean columns and a rotation vector), got "
                             f"{c.shape}")
        _checks.check_finite(c, "chart")
        return np.hstack([c[:, :self.n_euclidean], continuous(exp_map(c[:, self.n_euclidean:], self._base[None]))])
