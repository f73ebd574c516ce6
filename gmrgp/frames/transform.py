"""A model seen in another frame: outputs moved by a rigid transform (rotation and translation).

Demonstrations recorded in one frame (another robot's base, a motion-capture room) and a task in another: with the
rotation R (n_outputs × n_outputs, orthonormal, det +1) and the translation p of the recording frame in the task
frame, a Gaussian prediction N(m, Σ) becomes N(R m + p, R Σ Rᵀ) — exactly, for every input. :class:`Transformed`
wraps any model with ``predict(x) -> (mean, cov)`` that way, and conditions it on via-points given in the task
frame by mapping them back (y → Rᵀ (y − p), noise covariance N → Rᵀ N R), so that

    Transformed(model, R, p).condition(x, y, N) == Transformed(model.condition(x, Rᵀ(y − p), Rᵀ N R), R, p).

The wrapped model is not changed; a planner (``control.plan_from_posterior``) takes the wrapper as a posterior.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from .._checks import float_array
from .._engine.via import ViaResiduals

__all__ = ["Transformed"]

_ORTHO_ATOL = 1e-9


def _checked_rotation(rotation, n: int) -> np.ndarray:
    R = float_array(rotation, "rotation")
    if R.shape != (n, n):
        raise ValueError(f"rotation has shape {R.shape}, expected ({n}, {n}) (one row per output)")
    if not np.isfinite(R).all() or not np.allclose(R @ R.T, np.eye(n), atol=_ORTHO_ATOL) or np.linalg.det(R) < 0:
        raise ValueError("rotation must be a rotation matrix (orthonormal with determinant +1)")
    return R


class Transformed:
    """A model whose outputs are moved by a rigid transform (module notes).

    Parameters
    ----------
    model : object with ``predict(x) -> (mean (N, D), cov (N, D, D))`` (and ``condition`` to condition)
    rotation : array-like, shape (D, D), optional
        Rotation from the model's frame to the new one (default: the identity).
    translation : array-like, shape (D,), optional
        The model frame's origin in the new frame (default: zero).
    """

    def __init__(self, model, rotation: ArrayLike | None = None, translation: ArrayLike | None = None):
        self.model = model
        self.rotation = rotation
        self.translation = translation

    @property
    def n_outputs(self) -> int:
        """Number of outputs (those of the wrapped model)."""
        return int(self.model.n_outputs)

    def _transform(self) -> tuple[np.ndarray, np.ndarray]:
        if not callable(getattr(self.model, "predict", None)):
            raise TypeError(f"model must have a predict(x) method, got {type(self.model).__name__}")
        n = self.n_outputs
        R = np.eye(n) if self.rotation is None else _checked_rotation(self.rotation, n)
        p = np.zeros(n) if self.translation is None else float_array(self.translation, "translation")
        if p.shape != (n,) or not np.isfinite(p).all():
            raise ValueError(f"translation must be {n} finite numbers (one per output), got shape {p.shape}")
        return R, p

    def predict(self, x: ArrayLike, **kwargs) -> tuple[np.ndarray, np.ndarray]:
        """Mean R m(x) + p (n, D) and covariance R Σ(x) Rᵀ (n, D, D) of the wrapped model's prediction.

        Keyword arguments go to the wrapped model's ``predict`` (``full_cov=True``: the joint covariance
        (n D, n D) is transformed block by block).
        """
        R, p = self._transform()
        mean, cov = self.model.predict(x, **kwargs)
        if cov.ndim == 2:  # the joint covariance of n points, (n D, n D)
            n = mean.shape[0]
            blocks = cov.reshape(n, R.shape[0], n, R.shape[0])
            cov = np.einsum("ia,pajb,kb->pijk", R, blocks, R).reshape(cov.shape)
        else:
            cov = R @ cov @ R.T
        return mean @ R.T + p, cov

    def condition(self, x_via: ArrayLike, y_via: ArrayLike, via_variance: ArrayLike | None = None) -> Transformed:
        """The wrapper of the wrapped model conditioned on via-points given in the new frame (module notes).

        ``via_variance`` as for the wrapped model's ``condition``: a scalar or one variance per point (σ² I,
        unchanged by the rotation), a covariance (n_via, D, D) per point, rotated back as Rᵀ N R, or None (the
        wrapped model's default, in its own frame).
        """
        R, p = self._transform()
        y = float_array(y_via, "y_via")
        if y.ndim != 2 or y.shape[1] != R.shape[0]:
            raise ValueError(f"y_via has shape {y.shape}, expected (n_via, {R.shape[0]})")
        noise = via_variance
        if noise is not None:
            arr = float_array(noise, "via_variance")
            n = R.shape[0]
            if arr.ndim == 3 and arr.shape != (y.shape[0], n, n):
                raise ValueError(f"via_variance has shape {arr.shape}: a covariance per via-point must have shape "
                                 f"({y.shape[0]}, {n}, {n}) (n_via, n_outputs, n_outputs)")
            if arr.ndim > 3:
                raise ValueError(f"via_variance must be a scalar, shape ({y.shape[0]},) or ({y.shape[0]}, {n}, {n}), "
                                 f"got shape {arr.shape}")
            noise = R.T @ arr @ R if arr.ndim == 3 else arr
        return Transformed(self.model.condition(x_via, (y - p) @ R, noise), self.rotation, self.translation)

    def via_residuals(self, *args, **kwargs) -> ViaResiduals:
        """The wrapped model's :meth:`via_residuals`, in its own frame (a rotation keeps the misses' lengths)."""
        return self.model.via_residuals(*args, **kwargs)

    def __repr__(self) -> str:
        R, p = self._transform()
        angle = float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1)))) if R.shape == (3, 3) else None
        turn = f"rotation {angle:.1f}°" if angle is not None else f"rotation {R.shape}"
        return f"Transformed({self.model!r}, {turn}, translation {np.round(p, 4).tolist()})"
