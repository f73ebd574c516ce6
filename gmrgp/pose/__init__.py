"""Poses as outputs: GMM, GMR and the GMR-based GP on R^d × S³ (position and unit quaternion).

Layout of a data row: ``[inputs (n_inputs), Euclidean outputs (e.g. x, y, z), quaternion (w, x, y, z)]``; the
quaternion convention is :data:`gmrgp.manifolds.CONVENTION`, stated once there. Tangent vectors are
``[Euclidean differences, rotation vector (rad, world coordinates)]``: 6 numbers for a pose (3 + 3).

The geometry is Calinon's ("Gaussians on Riemannian manifolds", RAM 2020), on top of the pure functions of
:mod:`gmrgp.manifolds`:

- :class:`PoseGMM`: each component ℓ has a weight, a mean (Euclidean part and a base quaternion μ_ℓ) and a
  covariance in the tangent space at its mean. EM: the E-step evaluates N(Log_μℓ(z) | 0, Σ_ℓ); the M-step's
  quaternion mean is the weighted Fréchet mean (Gauss-Newton on S³) and Σ_ℓ the weighted scatter of the tangent
  vectors at it, plus the regularisation. The parameters in tangent coordinates are an ordinary
  :class:`gmrgp.GaussianMixture` (``mixture_``; its quaternion block has mean 0) with the base points
  ``orientations_``.
- :class:`PoseGMR`: the Euclidean GMR of that mixture gives h_ℓ(x), the components' conditional means in their own
  tangent spaces and Σ̂_ℓ; the mean pose ŷ(x) solves Σ_ℓ h_ℓ ξ_ℓ = 0 in T_ŷ, with
  ξ_ℓ = Log_ŷ(μ_ℓ) + P_ℓ g_ℓ(x) (P_ℓ the parallel transport from μ_ℓ to ŷ, g_ℓ the component's conditional offset),
  by Newton iterations; the covariance is Σ_ℓ h_ℓ (P_ℓ Σ̂_ℓ P_ℓᵀ + ξ_ℓ ξ_ℓᵀ) in T_ŷ.
- :class:`PoseGMRGP`: a GP on the tangent residual r(x) = Log_ŷ(x)(y(x)) around the GMR's mean pose, with kernel
  k(x, x') = Σ_ℓ h_ℓ(x) h_ℓ(x') k_ℓ(x, x') A_ℓ(x) Σ̂_ℓ A_ℓ(x')ᵀ, A_ℓ(x) = diag(I, P_ℓ(x)): each Σ̂_ℓ lives in the
  tangent space of its component and is transported to the tangent spaces of both times, so the kernel is positive
  semi-definite and consistent between times. By default Σ̂_ℓ loses its position–rotation blocks in the kernel
  (``block_diagonal=True``) and the noise is one variance per tangent dimension (``isotropic_noise=False``).
  Via-poses are residuals at their times; the posterior mean pose is Exp_ŷ(r̄) and its covariance is transported
  from T_ŷ to the tangent space at that mean.

Double cover: every map is invariant to the sign of every quaternion of the data (q and −q give bit-identical
models); predicted quaternions are returned with continuous signs along the rows, the first with w >= 0.

Equivariance: rotating the world by r (positions p ↦ R p, quaternions q ↦ r ⊗ q, via-poses likewise, via-point
noise Σ ↦ diag(R, R) Σ diag(R, R)ᵀ) rotates every prediction (mean pose likewise, tangent covariance by
diag(R, R)) exactly, up to rounding, when the regularisation and the noise are isotropic within the position and
the rotation blocks: ``reg=None`` (the default: 1e-6 times the block's mean variance) and ``isotropic_noise=True``
(one noise variance per block; not the default) are. The default per-axis noise breaks it on purpose; the
block-diagonal kernel keeps it. The
maximum-likelihood hyperparameters optimise an invariant objective, so they agree to the optimiser's tolerance.

Without a quaternion block (``orientation=False``) every model is the Euclidean one: :class:`PoseGMM` is
:class:`gmrgp.GaussianMixture`, :class:`PoseGMR` predicts :class:`gmrgp.GMR`'s mean and covariance, and
:class:`PoseGMRGP` with ``isotropic_noise=False`` has :class:`gmrgp.GMRGP`'s likelihood and posterior.
"""


from .._deprecation import warn_deprecated
from . import gmr as _gmr
from .chart import PoseChart
from .gmm import PoseGMM, pose_exp, pose_log
from .gmr import PoseGMR
from .gp import PoseGMRGP

__all__ = ["PoseGMM", "PoseGMR", "PoseGMRGP", "PoseChart", "pose_log", "pose_exp"]

#: helpers of the pose models that this module exported before it became a package: internal now, each in its
#: model's module; the old names work for one release, with a DeprecationWarning
_MOVED = {"mean_quaternion": "gmr", "rotate_tangent_block": "gmr", "rotate_tangent_entries": "gmr",
          "transported_sum": "gmr"}
_MODULES = {"gmr": _gmr}


def __getattr__(name: str):
    if name in _MOVED:
        warn_deprecated(f"gmrgp.pose.{name}", f"gmrgp.pose.{_MOVED[name]}.{name} (internal)")
        return getattr(_MODULES[_MOVED[name]], name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
