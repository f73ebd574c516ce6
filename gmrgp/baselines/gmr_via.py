"""GMR adapted to via-points step by step (the paper's argument for not running GMR with via-points on the robot).

At every query input x, the GMR Gaussian N(ŷ(x), Σ̂(x)) is fused, by a product of Gaussians, with every via-point
(x_v, y_v, Σ_v) that is *active* at x, one after the other in the order the via-points were given:

    rule: via-point v is active at x when ‖x − x_v‖ ≤ window;
    fusion (product of Gaussians, in the gain form that allows Σ_v = 0):
        G = Σ (Σ + Σ_v)⁻¹,   μ ← μ + G (y_v − μ),   Σ ← Σ − G Σ.

Each time step is adapted on its own, without any correlation across time, so the adapted trajectory is exactly the
via-point at x_v (for Σ_v = 0), the plain GMR outside the windows, and it jumps at the window edges ‖x − x_v‖ = window.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from .._checks import as_points, float_array, real
from .._deprecation import renamed_keywords
from .._engine.linalg import IllConditionedError, distance
from .._engine.via import ViaPointModel, ViaPoints
from ..models.gmr import GMR

__all__ = ["GMRViaPoints", "condition_gmr"]


class GMRViaPoints(ViaPointModel):
    """A GMR whose output Gaussians are fused with nearby via-points, time step by time step.

    Parameters
    ----------
    gmr : GMR
    window : float
        Half-width (in input units) of the window in which a via-point acts (see the module docstring).

    Attributes
    ----------
    x_via_, y_via_, via_variance_ : ndarray or None, shapes (n_via, n_inputs), (n_via, n_outputs),
        (n_via, n_outputs, n_outputs)
        The via-points (duplicated inputs merged); ``via_variance=None`` makes them exact.
    """

    _joint = False  # each time step is adapted on its own: no joint distribution over several inputs

    def __init__(self, gmr: GMR, window: float = 0.1):
        if not isinstance(gmr, GMR):
            raise TypeError(f"gmr must be a GMR, got {type(gmr).__name__}")
        self.gmr, self.window = gmr, real(window, "window", low=0.0)

    def _via_scale(self) -> float:
        return float(np.diagonal(self.gmr.conditional_covariances_, axis1=1, axis2=2).max())

    def _conditioned(self, keep: np.ndarray, append: ViaPoints) -> GMRViaPoints:
        """The via-points appended after those the model holds; exact ones must not share a window."""
        via = append if self.via is None else self.via.take(keep).then(append)
        exact = np.flatnonzero(np.all(via.via_variance == 0, axis=(1, 2)))
        if exact.size > 1:
            r = distance(via.x[exact], via.x[exact])
            r[np.diag_indices_from(r)] = np.inf
            if (r <= 2 * self.window).any():
                raise ValueError(
                    "two exact (zero-noise) via-points have overlapping windows: give them a positive "
                    "via_variance or a smaller window"
                )
        return self._with_via(via)

    def predict(self, x: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Mean and covariance at x after fusing the active via-points.

        Parameters
        ----------
        x : array-like, shape (n_points, n_inputs)
            Every input is adapted on its own (no correlation across inputs).

        Returns
        -------
        mean : ndarray, shape (n_points, n_outputs)
            The GMR mean fused with the via-points active at each input.
        cov : ndarray, shape (n_points, n_outputs, n_outputs)
        """
        x = as_points(float_array(x, "x"), "x", self.n_inputs, "input dimensions")
        mean, cov = self.gmr.predict(x)
        if self.x_via_ is None:
            return mean, cov
        active = distance(x, self.x_via_) <= self.window  # (n_points, n_via)
        for v in range(self.x_via_.shape[0]):  # loop over via-points, vectorised over the inputs
            idx = np.flatnonzero(active[:, v])
            if idx.size == 0:
                continue
            s = cov[idx]
            try:
                gain = np.linalg.solve(s + self.via_variance_[v], s).transpose(0, 2, 1)  # G = Σ (Σ + Σ_v)⁻¹
            except np.linalg.LinAlgError:
                raise IllConditionedError(
                    f"the GMR covariance plus the covariance of via-point {v} is singular; give the via-point a "
                    "positive via_variance"
                ) from None
            mean[idx] += np.einsum("nde,ne->nd", gain, self.y_via_[v] - mean[idx])
            new = s - gain @ s
            cov[idx] = 0.5 * (new + new.transpose(0, 2, 1))
        return mean, cov

    def __repr__(self) -> str:
        via = "no via-points" if self.x_via_ is None else f"{self.x_via_.shape[0]} via-points"
        return f"GMRViaPoints(window={self.window:g}, {via})"


@renamed_keywords(noise_variance="via_variance")
def condition_gmr(
    gmr: GMR, x_via: ArrayLike, y_via: ArrayLike, via_variance: ArrayLike | None = None, window: float = 0.1
) -> GMRViaPoints:
    """GMR fused with via-points step by step: ``GMRViaPoints(gmr, window).condition(x_via, y_via, via_variance)``
    (``noise_variance=``, the former name of ``via_variance``, still works with a DeprecationWarning)."""
    return GMRViaPoints(gmr, window).condition(x_via, y_via, via_variance)
