"""Baselines and held-out evaluation for pose outputs: what the full-pose GMR-based GP is compared with.

- :class:`NaiveQuaternionGP`: the "Euclidean quaternion" GMR-based GP — today's :class:`gmrgp.GMRGP` on the 7
  numbers [x, y, z, w, x, y, z] (signs made continuous and put in one hemisphere first), the predicted quaternion
  normalised after. Its 4 × 4 quaternion covariance is mapped to a rotation-vector covariance by the Jacobian of
  Log at the normalised mean, 2 E(q̂)ᵀ / |q| (E the tangent_basis of :mod:`gmrgp.manifolds`), so it predicts a 6 × 6
  tangent covariance like the pose model.
- :class:`TangentProMP`: a ProMP (:class:`gmrgp.ProMP`) on [position, Log_b(q)] in the tangent space at one base
  b, the Fréchet mean of every demonstrated orientation (a single chart).
- :func:`pose_errors`: position RMSE and geodesic orientation errors; :func:`fit_pose_methods` and
  :func:`predict_fold` run the four methods of the leave-one-out comparison (the full-pose GMR-based GP, the naive
  baseline, the GMR prior, the tangent ProMP) on one fold.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from .._checks import as_points, float_array, integer, real
from ..baselines.promp import ProMP
from ..models.gmm import GaussianMixture
from ..models.gmr import GMR
from ..models.gp import GMRGP
from .gmm import PoseGMM
from .gmr import PoseGMR, rotate_tangent_block
from .gp import PoseGMRGP
from .manifolds import (
    check_unit_quaternions,
    continuous,
    exp_map,
    frechet_mean,
    geodesic_angle,
    log_map,
    tangent_basis,
    transport_matrix,
)

__all__ = ["NaiveQuaternionGP", "TangentProMP", "PoseErrors", "pose_errors", "fit_pose_methods", "predict_fold",
           "POSE_METHODS"]

#: the methods of the held-out comparison, in the order of the table
POSE_METHODS = ("pose_gmrgp", "naive_quaternion_gmrgp", "gmr_prior", "tangent_promp")


def _hemisphere(q: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Rows of q (n, 4) with continuous signs, the whole trajectory flipped to make its mean dot with reference >= 0."""
    q = continuous(q)
    return -q if np.sum(q @ reference) < 0 else q


def quaternion_covariance_to_tangent(mean_q: np.ndarray, cov7: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Normalised quaternions (n, 4) and the 6 × 6 tangent covariances [position, rotation vector] of Gaussians on
    [p, q] ∈ R⁷ (mean (n, 4) quaternion part, cov (n, 7, 7)), by the Jacobian of (p, Log_q̂(q/|q|)) at the mean."""
    norm = np.linalg.norm(mean_q, axis=1)
    unit = mean_q / norm[:, None]
    jac = np.zeros((mean_q.shape[0], 6, 7))
    jac[:, :3, :3] = np.eye(3)
    jac[:, 3:, 3:] = 2.0 * np.swapaxes(tangent_basis(unit), 1, 2) / norm[:, None, None]  # dω = 2 E(q̂)ᵀ dq / |q|
    return unit, jac @ cov7 @ np.swapaxes(jac, 1, 2)


class NaiveQuaternionGP:
    """The Euclidean-quaternion baseline: GMM, GMR and GMR-based GP on the 7 numbers of a pose, normalised after.

    Parameters
    ----------
    n_components : int
    reg : float or None
        Of the :class:`gmrgp.GaussianMixture`.
    """

    def __init__(self, n_components: int, reg: float | None = None):
        integer(n_components, "n_components", minimum=1)
        if reg is not None:
            real(reg, "reg", low=0.0)
        self.n_components, self.reg = n_components, reg

    def fit(self, x: ArrayLike, y: ArrayLike, n_demos: int, gp_stride: int = 1) -> NaiveQuaternionGP:
        """EM on [x, y] and MLE of the GP (on every ``gp_stride``-th sample of each demonstration)."""
        x = as_points(float_array(x, "x"), "x")
        y = as_points(float_array(y, "y"), "y", 7, "x, y, z, qw, qx, qy, qz")
        y = y.copy()
        n = x.shape[0] // n_demos
        self.reference_ = frechet_mean(check_unit_quaternions(y[:, 3:], "y[:, 3:]"))
        for m in range(n_demos):
            y[m * n:(m + 1) * n, 3:] = _hemisphere(y[m * n:(m + 1) * n, 3:], self.reference_)
        gmm = GaussianMixture(self.n_components, reg=self.reg, max_iter=500).fit(np.hstack([x, y]), n_demos=n_demos)
        keep = np.concatenate([np.arange(m * n, (m + 1) * n, gp_stride) for m in range(n_demos)])
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # bound hits are reported by the pose model's fit, not the baseline's
            self.gp_ = GMRGP(GMR(gmm, x.shape[1])).fit(x[keep], y[keep])
        return self

    def condition(self, x_via: ArrayLike, y_via: ArrayLike, via_variance: ArrayLike) -> NaiveQuaternionGP:
        """A new baseline conditioned on via-poses (7 numbers each, signs moved to the prior mean's hemisphere);
        ``via_variance`` is a 6 × 6 tangent noise per via-pose, mapped to the 7 numbers (position block as is,
        rotation block as a quaternion covariance E Σ_ω Eᵀ / 4)."""
        xv = as_points(float_array(x_via, "x_via"), "x_via", 1)
        yv = as_points(float_array(y_via, "y_via"), "y_via", 7).copy()
        prior = self.gp_.predict(xv)[0]
        q = check_unit_quaternions(yv[:, 3:], "y_via[:, -4:]")
        yv[:, 3:] = np.where(np.sum(q * prior[:, 3:], 1)[:, None] < 0, -q, q)
        noise6 = np.asarray(via_variance, dtype=float)
        noise = np.zeros((len(xv), 7, 7))
        e = tangent_basis(yv[:, 3:])
        noise[:, :3, :3] = noise6[:, :3, :3]
        noise[:, 3:, 3:] = 0.25 * e @ noise6[:, 3:, 3:] @ np.swapaxes(e, 1, 2)
        noise[:, :3, 3:] = 0.5 * noise6[:, :3, 3:] @ np.swapaxes(e, 1, 2)
        noise[:, 3:, :3] = np.swapaxes(noise[:, :3, 3:], 1, 2)
        noise += 1e-12 * np.eye(7)  # the radial direction of the quaternion: no information
        new = object.__new__(NaiveQuaternionGP)
        new.__dict__.update(self.__dict__)
        new.gp_ = self.gp_.condition(xv, yv, noise)
        return new

    def predict(self, x: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Normalised mean pose (n, 7) and tangent covariance (n, 6, 6) (see the module docstring)."""
        mean, cov = self.gp_.predict(x)
        unit, tangent = quaternion_covariance_to_tangent(mean[:, 3:], cov)
        return np.hstack([mean[:, :3], continuous(unit)]), tangent


class TangentProMP:
    """A ProMP on [position, Log_b(q)] in the tangent space at one base b (the Fréchet mean of the demonstrations).

    Parameters
    ----------
    n_basis : int
        Of the :class:`gmrgp.ProMP`.
    """

    def __init__(self, n_basis: int = 20):
        integer(n_basis, "n_basis", minimum=2)
        self.n_basis = n_basis

    def fit(self, x: ArrayLike, y: ArrayLike) -> TangentProMP:
        """Fit the ProMP to [position, Log_base(q)] of poses y (n, 7) at inputs x, the base their Fréchet mean."""
        y = as_points(float_array(y, "y"), "y", 7)
        q = check_unit_quaternions(y[:, 3:], "y[:, 3:]")
        self.base_ = frechet_mean(q)
        self.promp_ = ProMP(self.n_basis).fit(x, np.hstack([y[:, :3], log_map(q, self.base_)]))
        return self

    def condition(self, x_via: ArrayLike, y_via: ArrayLike, via_variance: ArrayLike) -> TangentProMP:
        """Via-poses mapped to the chart (their rotational noise transported from the via-pose to the base)."""
        yv = as_points(float_array(y_via, "y_via"), "y_via", 7)
        q = check_unit_quaternions(yv[:, 3:], "y_via[:, -4:]")
        noise = rotate_tangent_block(np.asarray(via_variance, dtype=float), transport_matrix(q, self.base_[None]), 3)
        new = object.__new__(TangentProMP)
        new.__dict__.update(self.__dict__)
        new.promp_ = self.promp_.condition(x_via, np.hstack([yv[:, :3], log_map(q, self.base_)]), noise)
        return new

    def predict(self, x: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Mean pose (n, 7) and its tangent covariance (n, 6, 6), transported from the base to the mean."""
        mean, cov = self.promp_.predict(x)
        q = exp_map(mean[:, 3:], self.base_[None])
        cov = rotate_tangent_block(cov, transport_matrix(self.base_[None], q), 3)
        return np.hstack([mean[:, :3], continuous(q)]), cov


@dataclass(frozen=True)
class PoseErrors:
    """Errors of predicted poses against a recorded one: position error (m) and geodesic angle (rad) per sample."""

    position: np.ndarray
    angle: np.ndarray

    @property
    def position_rmse_mm(self) -> float:
        """Root mean square of the position error, mm."""
        return float(1000.0 * np.sqrt(np.mean(self.position ** 2)))

    @property
    def angle_median_deg(self) -> float:
        """Median geodesic angle, degrees."""
        return float(np.degrees(np.median(self.angle)))

    @property
    def angle_mean_deg(self) -> float:
        """Mean geodesic angle, degrees."""
        return float(np.degrees(np.mean(self.angle)))


def pose_errors(predicted: ArrayLike, truth: ArrayLike) -> PoseErrors:
    """Position distance and geodesic orientation angle between two pose trajectories (n, 7), (w, x, y, z) last."""
    p, t = np.asarray(predicted, dtype=float), np.asarray(truth, dtype=float)
    return PoseErrors(np.linalg.norm(p[:, :3] - t[:, :3], axis=1), geodesic_angle(p[:, 3:], t[:, 3:]))


def fit_pose_methods(x: np.ndarray, y: np.ndarray, n_demos: int, n_components: int = 6, gp_stride: int = 2,
                     n_basis: int = 20) -> dict:
    """The four methods of the comparison fitted on demonstrations (x (n, 1) time, y (n, 7) poses, stacked).

    The GMR-based GPs are fitted by maximum likelihood on every ``gp_stride``-th sample of each demonstration (the
    mixtures on all of them). Returns {method: model with condition / predict}; "gmr_prior" is the PoseGMR (it
    ignores via-poses).
    """
    gmm = PoseGMM(n_components, max_iter=500).fit(np.hstack([x, y]), n_demos=n_demos)
    gmr = PoseGMR(gmm)
    n = x.shape[0] // n_demos
    keep = np.concatenate([np.arange(m * n, (m + 1) * n, gp_stride) for m in range(n_demos)])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # hyperparameters on a bound: recorded in fit_result_.at_bounds
        pose = PoseGMRGP(gmr).fit(x[keep], y[keep])
    return {"pose_gmrgp": pose, "naive_quaternion_gmrgp": NaiveQuaternionGP(n_components).fit(x, y, n_demos,
                                                                                                gp_stride),
            "gmr_prior": gmr, "tangent_promp": TangentProMP(n_basis).fit(x, y)}


def predict_fold(models: dict, x_via: np.ndarray, y_via: np.ndarray, via_variance: np.ndarray,
                 x: np.ndarray) -> dict:
    """{method: (mean (n, 7), tangent covariance (n, 6, 6))} after conditioning each model on the via-poses."""
    out = {}
    for name, model in models.items():
        post = model if name == "gmr_prior" else model.condition(x_via, y_via, via_variance)
        mean, cov = post.predict(x)
        out[name] = (mean, cov)
    return out
