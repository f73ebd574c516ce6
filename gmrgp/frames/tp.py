"""Task-parameterized GMM, GMR and GMR-based GP: priors that follow the objects of a task.

Calinon, *A tutorial on task-parameterized movement learning and retrieval*, Intelligent Service Robotics 9, 2016.
Each demonstration m comes with P task frames (A_mj, b_mj): an output y seen from frame j is X⁽ʲ⁾ = A_mj⁻¹ (y − b_mj);
the inputs (time) pass through every frame unchanged.

Model (:class:`TaskParameterizedGMM`). A mixture over the stacked frame-local vector z = [x, X⁽¹⁾, …, X⁽ᴾ⁾] whose
component c has the input marginal N(x | μ_c^x, Σ_c^xx) (the same in every frame) and, given x, frame-local
outputs independent across frames, X⁽ʲ⁾ | x ~ N(μ_cj^X + Σ_cj^Xx (Σ_c^xx)⁻¹ (x − μ_c^x), Σ̂_cj). Writing N_cj for
the frame's joint Gaussian of [x, X⁽ʲ⁾] (its input block shared):

    log p(z | c) = Σ_j log N_cj([x, X⁽ʲ⁾]) − (P − 1) log N(x | μ_c^x, Σ_c^xx)     (the input counted once)

EM maximises the penalised log-likelihood (1/n) Σ_i log Σ_c π_c p(z_i | c) f_c with
log f_c = −½ [Σ_j tr(R_j Σ_cj⁻¹) − (P − 1) tr(R_x (Σ_c^xx)⁻¹)], the penalty of :class:`~gmrgp.GaussianMixture`
distributed in the same way. The expected complete objective separates into the input marginal and each frame's
conditional, so its exact M-step is the GaussianMixture M-step in every frame (Σ_cj = S_cj / N_c + R_j), whose
input blocks agree: every iteration raises the recorded objective. With one identity frame this is
:class:`~gmrgp.GaussianMixture`, operation for operation.

Reproduction at new frames (A_j, b_j): in world coordinates frame j's component c predicts
y | x ~ N(A_j ŷ_cj(x) + b_j, A_j Σ̂_cj A_jᵀ); their product over the frames is again linear in x,
N(y | a_c + G_c (x − μ_c^x), Σ̂_c) with Σ̂_c = (Σ_j (A_j Σ̂_cj A_jᵀ)⁻¹)⁻¹ (Calinon 2016, eq. 11 on the conditionals).
With the input marginal (counted once, as in the model) it makes a GaussianMixture on [x, y] at the new frames
(:meth:`TaskParameterizedGMM.mixture_at`), whose GMR is TP-GMR and on which the GMR-based GP is built: its kernel's
Σ̂_ℓ change with the frames. The responsibilities h_ℓ(x) do not (the input marginal is frame-free). The
conditionals of that mixture are exactly those of the product of the frames' joint Gaussians (pbdlib's product);
only its input marginal differs, which the product would count P times.

GMR-based GP (:class:`TaskParameterizedGMRGP`): one lengthscale per component shared by the frames and a diagonal
noise in each frame's coordinates, fitted by maximising Σ_j log p_j(X⁽ʲ⁾ | x), the GMR-based GP likelihood of the
demonstrations seen from frame j under frame j's GMR: the frames' product, as in the mixture's objective. With one
identity frame this is :meth:`gmrgp.GMRGP.fit`. :meth:`~TaskParameterizedGMRGP.at_frames` returns a
:class:`~gmrgp.GMRGP` at the new frames (its noise is the diagonal of the product of the frames' noises), conditioned
on via-points as usual.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from .. import _checks, _scales
from .._checks import FittedCheck, as_points, float_array
from .._derived import forwarded
from .._engine import em
from .._engine.dense import FitBox, GPConditioning, fit_box, kernel_list, kernel_theta_names, maximise
from .._engine.em import cholesky_stack, kbins_labels, kmeans_labels, log_gaussian, log_penalty, params_from_labels
from .._engine.linalg import IllConditionedError
from ..kernels import Kernel
from ..models.gmm import GaussianMixture
from ..models.gmr import GMR
from ..models.gp import GMRGP

__all__ = ["TaskFrames", "TaskParameterizedGMM", "TaskParameterizedGMRGP"]

#: the attributes a fit sets (besides :data:`gmrgp._engine.em.RECORDED`)
_FITTED = ("reg_", "weights_", "means_", "covariances_", "_chols", "_log_weights")

#: a frame's A whose smallest singular value is at most this times its largest is singular
FRAME_RTOL = 1e-10


# ---------------------------------------------------------------------------------------------------- frames
@dataclass(frozen=True, eq=False)
class TaskFrames:
    """The P task frames of one demonstration (or of a reproduction): a point X of frame j is A_j X + b_j in the world.

    Parameters
    ----------
    A : array-like, shape (n_frames, n_outputs, n_outputs)
        Each frame's linear part (a rotation for a rigid frame); invertible.
    b : array-like, shape (n_frames, n_outputs)
        Each frame's origin in world coordinates.
    """

    A: np.ndarray
    b: np.ndarray

    def __post_init__(self):
        a = float_array(self.A, "A")
        b = float_array(self.b, "b")
        if a.ndim == 2:  # one frame
            a = a[None]
        if b.ndim == 1:
            b = b[None]
        if a.ndim != 3 or a.shape[1] != a.shape[2] or a.shape[0] < 1:
            raise ValueError(f"A must have shape (n_frames, n_outputs, n_outputs), got {np.shape(self.A)}")
        if b.shape != a.shape[:2]:
            raise ValueError(f"b must have shape {a.shape[:2]} (n_frames, n_outputs) to match A, got "
                             f"{np.shape(self.b)}")
        _checks.check_finite(a, "A")
        _checks.check_finite(b, "b")
        sv = np.linalg.svd(a, compute_uv=False)
        bad = np.flatnonzero(~(sv[:, -1] > FRAME_RTOL * sv[:, 0]))
        if bad.size:
            raise ValueError(f"A[{int(bad[0])}] is singular (singular values {sv[bad[0]].tolist()}): a frame must be "
                             "invertible to see the demonstrations from it")
        a, b = a.copy(), b.copy()
        a.flags.writeable = b.flags.writeable = False
        object.__setattr__(self, "A", a)
        object.__setattr__(self, "b", b)

    @property
    def n_frames(self) -> int:
        return self.A.shape[0]

    @property
    def n_outputs(self) -> int:
        return self.A.shape[1]

    def __len__(self) -> int:
        return self.n_frames

    def to_local(self, y: ArrayLike) -> np.ndarray:
        """World points y (n, n_outputs) seen from every frame: A_j⁻¹ (y − b_j), shape (n_frames, n, n_outputs)."""
        y = as_points(float_array(y, "y"), "y", self.n_outputs, "output dimensions")
        return np.stack([np.linalg.solve(a, (y - b).T).T for a, b in zip(self.A, self.b)])

    def moved(self, rotation: ArrayLike, translation: ArrayLike) -> TaskFrames:
        """The frames after a rigid motion of the world, y ↦ R y + p: A_j ↦ R A_j, b_j ↦ R b_j + p."""
        r = float_array(rotation, "rotation")
        p = float_array(translation, "translation")
        d = self.n_outputs
        if r.shape != (d, d) or p.shape != (d,):
            raise ValueError(f"rotation must have shape ({d}, {d}) and translation ({d},), got {r.shape}, {p.shape}")
        _checks.check_finite(r, "rotation")
        _checks.check_finite(p, "translation")
        return TaskFrames(r @ self.A, self.b @ r.T + p)

    def __repr__(self) -> str:
        return f"TaskFrames(n_frames={self.n_frames}, n_outputs={self.n_outputs}, origins={self.b.tolist()})"


def as_task_frames(frames, name: str = "frames", n_outputs: int | None = None) -> TaskFrames:
    """A :class:`TaskFrames` from itself or an (A, b) pair, checked against ``n_outputs``."""
    if isinstance(frames, TaskFrames):
        out = frames
    elif isinstance(frames, tuple) and len(frames) == 2:
        try:
            out = TaskFrames(*frames)
        except (TypeError, ValueError) as exc:
            raise type(exc)(f"{name}: {exc}") from exc
    else:
        raise TypeError(f"{name} must be a TaskFrames or an (A, b) pair, got {type(frames).__name__}")
    if n_outputs is not None and out.n_outputs != n_outputs:
        raise ValueError(f"{name} act on {out.n_outputs} outputs, the model has {n_outputs}")
    return out


def _frames_per_demo(frames, n_demos: int | None = None) -> list[TaskFrames]:
    """One TaskFrames per demonstration, all with the same number of frames and outputs."""
    if isinstance(frames, (TaskFrames, str, bytes)) or not isinstance(frames, Sequence):
        raise TypeError("frames must be a sequence of TaskFrames (or (A, b) pairs), one per demonstration, got "
                        f"{type(frames).__name__}")
    out = [as_task_frames(f, f"frames[{m}]") for m, f in enumerate(frames)]
    if not out:
        raise ValueError("frames is empty: give one TaskFrames per demonstration")
    shape = (out[0].n_frames, out[0].n_outputs)
    for m, f in enumerate(out):
        if (f.n_frames, f.n_outputs) != shape:
            raise ValueError(f"frames[{m}] has {f.n_frames} frames on {f.n_outputs} outputs, frames[0] has "
                             f"{shape[0]} on {shape[1]}: every demonstration needs the same frames")
    if n_demos is not None and len(out) != n_demos:
        raise ValueError(f"frames has {len(out)} entries for {n_demos} demonstrations")
    return out


def check_demo_count(x: np.ndarray, n_demos: int, name: str = "frames") -> int:
    """The length of each of ``n_demos`` equal-length demonstrations stacked in x, or ValueError.

    Where the first input (the time) restarts, a demonstration ends: when it restarts, the restarts must be the
    boundaries of ``n_demos`` equal parts, so that frames of another count than the demonstrations are refused
    rather than fitted to the wrong samples. Inputs without a restart (or that go back and forth, not a time) say
    nothing of where demonstrations end and are only split evenly.
    """
    n = x.shape[0]
    if n % n_demos:
        raise ValueError(f"x has {n} rows, which does not split into {n_demos} demonstrations of equal length (one "
                         f"per entry of {name}; resample them with gmrgp.resample_demos)")
    t = n // n_demos
    restarts = np.flatnonzero(np.diff(x[:, 0]) < 0) + 1  # first row of each later demonstration
    if restarts.size and np.diff(np.r_[0, restarts, n]).min() >= 2:  # a time column: runs of increasing inputs
        found = restarts.size + 1
        if found != n_demos or (restarts % t).any():
            raise ValueError(f"x's first input restarts at rows {restarts[:5].tolist()}"
                             f"{' ...' if restarts.size > 5 else ''}: x holds {found} demonstrations, but {name} has "
                             f"{n_demos} entries (one per demonstration, in order)")
    return t


def _local_data(x: np.ndarray, y: np.ndarray, frames: list[TaskFrames]) -> np.ndarray:
    """z_j = [x, X⁽ʲ⁾] of equal-length demonstrations stacked one after the other: shape (P, n, n_inputs + D)."""
    t = check_demo_count(x, len(frames))
    local = np.concatenate([f.to_local(y[k * t:(k + 1) * t]) for k, f in enumerate(frames)], axis=1)  # (P, n, D)
    return np.concatenate([np.broadcast_to(x, (local.shape[0],) + x.shape), local], axis=2)


# ---------------------------------------------------------------------------------------------------- the mixture
def _log_joint(z: np.ndarray, log_weights: np.ndarray, means: np.ndarray, chols: np.ndarray, reg: np.ndarray,
               n_in: int) -> np.ndarray:
    """log π_c + log p(z_i | c) + log f_c of the module docstring, shape (n, C); z (P, n, d)."""
    p = z.shape[0]
    joint = log_gaussian(z[0], means[0], chols[0]) + log_weights
    joint += log_penalty(chols[0], reg[0])
    for j in range(1, p):  # frames: the short axis
        joint += log_gaussian(z[j], means[j], chols[j])
        joint += log_penalty(chols[j], reg[j])
    if p > 1:  # the input marginal, counted once (the leading block of a Cholesky factor is the block's factor)
        c_in = np.ascontiguousarray(chols[0][:, :n_in, :n_in])
        joint -= (p - 1) * (log_gaussian(z[0][:, :n_in], means[0][:, :n_in], c_in) + log_penalty(c_in, reg[0][:n_in]))
    return joint


def _estep(z, log_weights, means, chols, reg, n_in):
    """Log-responsibilities (n, C) and the objective per sample."""
    return em.normalise(_log_joint(z, log_weights, means, chols, reg, n_in))


def _mstep(z, log_resp, reg, means, covs, n_in):
    """The GaussianMixture M-step in every frame (its input blocks made equal): weights, means, covariances."""
    steps = [em.gaussian_m_step(zj, log_resp, rj, mj, cj) for zj, rj, mj, cj in zip(z, reg, means, covs)]
    means, covs = np.stack([s[1] for s in steps]), np.stack([s[2] for s in steps])
    _share_inputs(means, covs, n_in)
    return steps[0][0], means, covs


def _share_inputs(means: np.ndarray, covs: np.ndarray, n_in: int) -> None:
    """Every frame's input block set to frame 0's (equal in exact arithmetic: the same data and responsibilities)."""
    means[1:, :, :n_in] = means[0, :, :n_in]
    covs[1:, :, :n_in, :n_in] = covs[0, :, :n_in, :n_in]


def _product_at(weights, means, covs, frames: TaskFrames, n_in: int) -> GaussianMixture:
    """The world mixture on [x, y] at ``frames``: input marginal and the product of the frames' conditionals."""
    i, o = slice(0, n_in), slice(n_in, None)
    p = frames.n_frames
    mean_y = [means[j][:, o] @ frames.A[j].T + frames.b[j] for j in range(p)]  # A_j μ_cj^X + b_j, (C, D)
    cov_yx = [frames.A[j] @ covs[j][:, o, i] for j in range(p)]  # (C, D, n_in)
    cov_yy = [frames.A[j] @ covs[j][:, o, o] @ frames.A[j].T for j in range(p)]  # (C, D, D)
    cov_xx = covs[0][:, i, i]
    if p == 1:  # one frame: the transformed Gaussians themselves
        m_y, c_yx, c_yy = mean_y[0], cov_yx[0], cov_yy[0]
    else:
        gains = [np.linalg.solve(cov_xx, np.swapaxes(c, 1, 2)).swapaxes(1, 2) for c in cov_yx]  # Σ^yx (Σ^xx)⁻¹
        precs = [np.linalg.inv(cy - g @ np.swapaxes(c, 1, 2)) for cy, g, c in zip(cov_yy, gains, cov_yx)]  # Σ̂⁻¹
        precs = [0.5 * (q + np.swapaxes(q, 1, 2)) for q in precs]
        cond = np.linalg.inv(sum(precs))  # Σ̂_c = (Σ_j Σ̂_cj⁻¹)⁻¹ (Calinon 2016, eq. 11)
        cond = 0.5 * (cond + np.swapaxes(cond, 1, 2))
        m_y = np.einsum("cde,ce->cd", cond, sum(np.einsum("cde,ce->cd", q, m) for q, m in zip(precs, mean_y)))
        gain = cond @ sum(q @ g for q, g in zip(precs, gains))  # G_c, (C, D, n_in)
        c_yx = gain @ cov_xx
        c_yy = cond + c_yx @ np.swapaxes(gain, 1, 2)
    d = n_in + m_y.shape[1]
    out_means = np.concatenate([means[0][:, i], m_y], axis=1)
    out_covs = np.empty((weights.shape[0], d, d))
    out_covs[:, i, i], out_covs[:, o, i], out_covs[:, i, o], out_covs[:, o, o] = (
        cov_xx, c_yx, np.swapaxes(c_yx, 1, 2), 0.5 * (c_yy + np.swapaxes(c_yy, 1, 2)))
    return GaussianMixture.from_params(weights, out_means, out_covs)


class TaskParameterizedGMM(FittedCheck):
    """Task-parameterized Gaussian mixture model over P frames, fitted by exact EM (see the module docstring).

    Parameters
    ----------
    n_components : int
        Number of Gaussians C.
    n_inputs : int
        The first ``n_inputs`` columns of the mixture are the inputs (time), which every frame passes unchanged.
    init : {"kbins", "kmeans"}
        As :class:`~gmrgp.GaussianMixture` ("kmeans" clusters the stacked frame-local vectors).
    reg : float or None
        The regularisation R of each frame (None: 1e-6 times each frame-local feature's variance; a float: R = reg I).
    tol, max_iter, min_iter, random_state
        As :class:`~gmrgp.GaussianMixture`.

    Attributes
    ----------
    weights_ : ndarray, shape (n_components,)
    means_ : ndarray, shape (n_frames, n_components, n_inputs + n_outputs)
        Each frame's component means in that frame's coordinates (their input parts equal).
    covariances_ : ndarray, shape (n_frames, n_components, n_inputs + n_outputs, n_inputs + n_outputs)
    reg_ : ndarray, shape (n_frames, n_inputs + n_outputs)
    converged_ : bool
    n_iter_ : int
    log_likelihood_history_ : ndarray, shape (n_iter_ + 1,)
        The penalised objective per sample of the module docstring at the initial parameters and after every EM
        iteration: it never decreases.
    """

    def __init__(self, n_components: int, *, n_inputs: int = 1, init: str = "kbins", reg: float | None = None,
                 tol: float = 1e-5, max_iter: int = 100, min_iter: int = 5, random_state=None):
        n_components, reg, tol, max_iter, min_iter = em.check_settings(n_components, reg, tol, max_iter, min_iter)
        self.n_components = n_components
        self.n_inputs = _checks.integer(n_inputs, "n_inputs", minimum=1)
        self.init = _checks.choice(init, "init", ("kbins", "kmeans"))
        self.reg, self.tol, self.max_iter, self.min_iter = reg, tol, max_iter, min_iter
        if random_state is not None:
            _checks.random_state(random_state)
        self.random_state = random_state

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_params(cls, weights: ArrayLike, means: ArrayLike, covariances: ArrayLike, *, n_inputs: int = 1,
                    reg: float | None = None) -> TaskParameterizedGMM:
        """A fitted model with the given parameters (shapes as the attributes; the input blocks must agree)."""
        weights = float_array(weights, "weights")
        means = float_array(means, "means")
        covariances = float_array(covariances, "covariances")
        if means.ndim != 3 or covariances.ndim != 4 or covariances.shape[:3] != means.shape:
            raise ValueError(f"means must have shape (n_frames, n_components, d) and covariances (n_frames, "
                             f"n_components, d, d), got {means.shape} and {covariances.shape}")
        model = cls(weights.shape[0] if weights.ndim == 1 else 1, n_inputs=n_inputs, reg=reg)
        if means.shape[2] <= model.n_inputs:
            raise ValueError(f"means have {means.shape[2]} dimensions, not more than n_inputs={model.n_inputs}")
        frames = [GaussianMixture.from_params(weights, m, c) for m, c in zip(means, covariances)]  # validated
        i = model.n_inputs
        if not (np.array_equal(means[1:, :, :i], np.broadcast_to(means[0, :, :i], means[1:, :, :i].shape)) and
                np.array_equal(covariances[1:, :, :i, :i],
                               np.broadcast_to(covariances[0, :, :i, :i], covariances[1:, :, :i, :i].shape))):
            raise ValueError("the frames' input blocks (means[:, :, :n_inputs], covariances[:, :, :n_inputs, "
                             ":n_inputs]) must be equal: the inputs pass unchanged through every frame")
        model._set_params(frames[0].weights_, means.copy(), covariances.copy())
        model.converged_, model.n_iter_, model.log_likelihood_history_ = True, 0, np.empty(0)
        return model

    def _set_params(self, weights, means, covs):
        self.weights_, self.means_, self.covariances_ = weights, means, covs
        self._chols = np.stack([cholesky_stack(c, self.reg or 0.0) for c in covs])
        self._log_weights = em.log_weights(weights)

    # ------------------------------------------------------------------ fitting
    def _labels(self, z: np.ndarray, n_demos: int) -> np.ndarray:
        n = z.shape[1]
        if self.n_components > n:
            raise ValueError(f"n_components={self.n_components} is larger than the number of samples in x ({n})")
        if self.init == "kbins":
            if n // n_demos < self.n_components:
                raise ValueError(f"each demonstration has {n // n_demos} samples, fewer than "
                                 f"n_components={self.n_components}")
            return kbins_labels(n, n_demos, self.n_components)
        stacked = np.concatenate([z[0]] + [zj[:, self.n_inputs:] for zj in z[1:]], axis=1)
        return kmeans_labels(stacked, self.n_components, _checks.random_state(self.random_state))

    def fit(self, x: ArrayLike, y: ArrayLike, frames: Sequence[TaskFrames]) -> TaskParameterizedGMM:
        """Fit by EM on the demonstrations seen from every frame; returns the fitted model.

        Parameters
        ----------
        x : array-like, shape (n_points, n_inputs)
            Equal-length demonstrations stacked one after the other.
        y : array-like, shape (n_points, n_outputs)
            Their outputs in world coordinates.
        frames : sequence of TaskFrames (or (A, b) pairs)
            One per demonstration, in order: the frames that demonstration was shown with.

        Raises
        ------
        IllConditionedError
            A fitted covariance is singular relative to its scale in some frame; raise ``reg``.
        """
        x = as_points(float_array(x, "x"), "x", self.n_inputs, "input dimensions")
        y = as_points(float_array(y, "y"), "y", None, "output dimensions")
        if x.shape[0] != y.shape[0]:
            raise ValueError(f"x has {x.shape[0]} rows but y has {y.shape[0]}")
        frames = _frames_per_demo(frames)
        if frames[0].n_outputs != y.shape[1]:
            raise ValueError(f"frames act on {frames[0].n_outputs} outputs, y has {y.shape[1]} columns")
        z = _local_data(x, y, frames)
        labels = self._labels(z, len(frames))
        reg = np.stack([_scales.gmm_regularisation(zj) if self.reg is None else np.full(z.shape[2], self.reg)
                        for zj in z])
        n_in = self.n_inputs
        reg[1:, :n_in] = reg[0, :n_in]
        init = [params_from_labels(zj, labels, self.n_components, rj) for zj, rj in zip(z, reg)]
        means, covs = np.stack([m for _, m, _ in init]), np.stack([c for _, _, c in init])
        _share_inputs(means, covs, n_in)
        jitter = self.reg or 0.0

        def factored(weights, means, covs):  # the parameters with the factors the E-step needs
            return weights, means, covs, np.stack([cholesky_stack(c, jitter) for c in covs]), em.log_weights(weights)

        run = em.run(lambda q: _estep(z, q[4], q[1], q[3], reg, n_in),
                     lambda log_resp, q: factored(*_mstep(z, log_resp, reg, q[1], q[2], n_in)),
                     factored(init[0][0], means, covs), tol=self.tol, max_iter=self.max_iter, min_iter=self.min_iter)

        def install(params):
            self.reg_ = reg
            self.weights_, self.means_, self.covariances_, self._chols, self._log_weights = params
            for j in range(z.shape[0]):
                bad = _checks.singular_covariances(self.covariances_[j], self.means_[j])
                if bad.size:
                    raise IllConditionedError(
                        f"the covariance of component {int(bad[0])} in frame {j} is singular relative to its scale: "
                        f"the demonstrations seen from frame {j} are degenerate in some direction; raise reg (now "
                        f"{self.reg})")

        em.finish(self, run, _FITTED, install, tol=self.tol)
        return self

    # ------------------------------------------------------------------ evaluation
    @property
    def n_frames(self) -> int:
        self.check_fitted()
        return self.means_.shape[0]

    @property
    def n_outputs(self) -> int:
        self.check_fitted()
        return self.means_.shape[2] - self.n_inputs

    def objective(self, x: ArrayLike, y: ArrayLike, frames: Sequence[TaskFrames]) -> float:
        """The penalised objective per sample that EM maximises (module docstring), at the current parameters."""
        self.check_fitted()
        x = as_points(float_array(x, "x"), "x", self.n_inputs, "input dimensions")
        y = as_points(float_array(y, "y"), "y", self.n_outputs, "output dimensions")
        frames = _frames_per_demo(frames)
        z = _local_data(x, y, frames)
        reg = getattr(self, "reg_", None)
        reg = np.zeros(self.means_.shape[::2]) if reg is None else reg
        return _estep(z, self._log_weights, self.means_, self._chols, reg, self.n_inputs)[1]

    def frame_mixture(self, j: int) -> GaussianMixture:
        """The mixture on [x, X⁽ʲ⁾] in frame j's coordinates (what frame j has learned)."""
        self.check_fitted()
        j = _checks.integer(j, "j")
        if not 0 <= j < self.n_frames:
            raise ValueError(f"j must lie in [0, {self.n_frames - 1}], got {j}")
        return GaussianMixture.from_params(self.weights_, self.means_[j], self.covariances_[j], reg=self.reg)

    def mixture_at(self, frames: TaskFrames | tuple) -> GaussianMixture:
        """The mixture on [x, y] in world coordinates at new frames (product of the frames' conditionals)."""
        self.check_fitted()
        frames = as_task_frames(frames, "frames", self.n_outputs)
        if frames.n_frames != self.n_frames:
            raise ValueError(f"frames has {frames.n_frames} frames, the model was fitted with {self.n_frames}")
        return _product_at(self.weights_, self.means_, self.covariances_, frames, self.n_inputs)

    def gmr_at(self, frames: TaskFrames | tuple) -> GMR:
        """TP-GMR: the GMR of :meth:`mixture_at` (``predict``, ``predict_mean``, … in world coordinates)."""
        return GMR(self.mixture_at(frames), self.n_inputs)

    def __repr__(self) -> str:
        return f"TaskParameterizedGMM(n_components={self.n_components}, n_inputs={self.n_inputs}, init={self.init!r})"


# ---------------------------------------------------------------------------------------------------- the GP
class _FrameLikelihood(GPConditioning):
    """The fit's objective Σ_j log p_j(X⁽ʲ⁾ | x): the frames' GMR-based GPs sharing their kernels (θ: the kernels'
    thetas, then the log noise variances of frame 0, 1, …)."""

    def __init__(self, gmrs: list[GMR], kernels: list[Kernel], noise: np.ndarray):
        self.gmrs, self.kernels_, self.noise_variance_ = gmrs, kernels, noise

    @property
    def n_inputs(self) -> int:
        return self.gmrs[0].n_inputs

    @property
    def n_outputs(self) -> int:
        return self.gmrs[0].n_outputs

    @property
    def theta(self) -> np.ndarray:
        return np.concatenate([k.theta for k in self.kernels_] + [np.log(self.noise_variance_).ravel()])

    def _with_theta(self, theta: np.ndarray) -> _FrameLikelihood:
        sizes = np.cumsum([0] + [k.theta.size for k in self.kernels_])
        kernels = [k.with_theta(theta[a:b]) for k, a, b in zip(self.kernels_, sizes[:-1], sizes[1:])]
        return _FrameLikelihood(self.gmrs, kernels, np.exp(theta[sizes[-1]:]).reshape(self.noise_variance_.shape))

    def frame_gps(self) -> list[GMRGP]:
        return [GMRGP(g, noise_variance=nv, kernels=self.kernels_) for g, nv in zip(self.gmrs, self.noise_variance_)]

    def _lml(self, terms, need_grad: bool = True) -> tuple[float, np.ndarray]:
        x, ys = terms
        n_kernel = self.theta.size - self.noise_variance_.size
        value, grad_k, grad_noise = 0.0, np.zeros(n_kernel), []
        for gp, y in zip(self.frame_gps(), ys):  # frames: the short axis
            if need_grad:
                v, g = gp.log_marginal_likelihood(x, y, eval_gradient=True)
                grad_k += g[:n_kernel]
                grad_noise.append(g[n_kernel:])
            else:
                v = gp.log_marginal_likelihood(x, y)
            value += v
        if not need_grad:
            return value, np.empty(0)
        return value, np.concatenate([grad_k] + grad_noise)


class TaskParameterizedGMRGP(FittedCheck):
    """The GMR-based GP on a task-parameterized mixture: prior mean and kernel from the frames' product.

    Parameters
    ----------
    tpgmm : TaskParameterizedGMM
        A fitted task-parameterized mixture.
    lengthscales : None, float or array-like, shape (n_components,)
        Initial lengthscale of each component's kernel (None: the inputs' standard deviation, from the mixture).
    noise_variance : None, float, array-like of shape (n_outputs,) or (n_frames, n_outputs)
        Initial noise variance of each output in each frame's coordinates (None: 1e-3 times the frame-local outputs'
        variance, from each frame's mixture).
    kernels : None, str, Kernel or sequence of Kernel
        As :class:`~gmrgp.GMRGP`.

    Attributes
    ----------
    kernels_ : list of Kernel
        The maximum-likelihood scalar kernels k_ℓ (set by :meth:`fit` or :meth:`from_params`).
    noise_variance_ : ndarray, shape (n_frames, n_outputs)
        The maximum-likelihood noise variances, in each frame's coordinates.
    fit_result_ : scipy.optimize.OptimizeResult
        Set by :meth:`fit` (``at_bounds`` as for :class:`~gmrgp.GMRGP`).

    Notes
    -----
    New frames are an argument, never a state: :meth:`at_frames` returns a :class:`~gmrgp.GMRGP` in world
    coordinates (``predict``, ``condition``, ``sample``, ``save``); :meth:`predict`, :meth:`condition` and
    :meth:`sample` are shorthands for it.
    """

    def __init__(self, tpgmm: TaskParameterizedGMM, lengthscales: None | float | ArrayLike = None,
                 noise_variance: None | float | ArrayLike = None,
                 kernels: None | str | Kernel | Sequence[Kernel] = None):
        if not isinstance(tpgmm, TaskParameterizedGMM):
            raise TypeError(f"tpgmm must be a TaskParameterizedGMM, got {type(tpgmm).__name__}")
        self.tpgmm = tpgmm
        self.lengthscales, self.noise_variance, self.kernels = lengthscales, noise_variance, kernels

    @classmethod
    def from_params(cls, tpgmm: TaskParameterizedGMM, kernels: Sequence[Kernel],
                    noise_variance: ArrayLike) -> TaskParameterizedGMRGP:
        """A fitted model with the given kernels (one per component) and noise variances (n_frames, n_outputs)."""
        model = cls(tpgmm, kernels=list(kernels), noise_variance=noise_variance)
        lik = model._initial()
        model.kernels_, model.noise_variance_ = lik.kernels_, lik.noise_variance_
        return model

    n_components = forwarded("tpgmm.n_components", "Number of components of the mixture (one kernel each).")
    n_inputs = forwarded("tpgmm.n_inputs", "Number of input dimensions.")
    n_outputs = forwarded("tpgmm.n_outputs", "Number of output dimensions.")
    _fitted_by = "noise_variance_"

    @property
    def lengthscales_(self) -> np.ndarray:
        self.check_fitted()
        return np.array([getattr(k, "lengthscale", np.nan) for k in self.kernels_])

    def _initial(self) -> _FrameLikelihood:
        """The frames' likelihood at the constructor's hyperparameters (or the data's scales, as GMRGP's)."""
        tp = self.tpgmm
        tp.check_fitted()
        mixtures = [tp.frame_mixture(j) for j in range(tp.n_frames)]
        moments = [_scales.mixture_moments(g.weights_, g.means_, g.covariances_)[1] for g in mixtures]
        i, p, d = tp.n_inputs, tp.n_frames, tp.n_outputs
        ls = self.lengthscales
        if ls is None:
            ls = _scales.initial_lengthscale(moments[0][:i, :i])
        kernels = kernel_list(self.kernels, tp.n_components, "kernels", ls)
        if self.noise_variance is None:
            noise = np.stack([_scales.initial_noise(np.diag(c)[i:]) for c in moments])
        else:
            noise = float_array(self.noise_variance, "noise_variance")
            if noise.ndim < 2:
                noise = np.broadcast_to(_checks.positive_vector(noise, "noise_variance", d), (p, d)).copy()
            elif noise.shape != (p, d):
                raise ValueError(f"noise_variance must be a float, shape ({d},) or ({p}, {d}), got {noise.shape}")
            else:
                noise = np.stack([_checks.positive_vector(v, "noise_variance", d) for v in noise])
        return _FrameLikelihood([GMR(g, i) for g in mixtures], kernels, noise)

    def _demos(self, x, y, frames):
        x = as_points(float_array(x, "x"), "x", self.n_inputs, "input dimensions")
        y = as_points(float_array(y, "y"), "y", self.n_outputs, "output dimensions")
        if x.shape[0] != y.shape[0]:
            raise ValueError(f"x has {x.shape[0]} rows but y has {y.shape[0]}")
        frames = _frames_per_demo(frames)
        if frames[0].n_frames != self.tpgmm.n_frames or frames[0].n_outputs != self.n_outputs:
            raise ValueError(f"frames hold {frames[0].n_frames} frames on {frames[0].n_outputs} outputs, the mixture "
                             f"{self.tpgmm.n_frames} on {self.n_outputs}")
        z = _local_data(x, y, frames)
        return x, [zj[:, self.n_inputs:] for zj in z]

    def log_marginal_likelihood(self, x: ArrayLike, y: ArrayLike, frames: Sequence[TaskFrames]) -> float:
        """Σ_j log p_j(X⁽ʲ⁾ | x), the objective of :meth:`fit`, at the fitted hyperparameters."""
        self.check_fitted()
        lik = _FrameLikelihood(self._initial().gmrs, self.kernels_, self.noise_variance_)
        return lik._lml(self._demos(x, y, frames), need_grad=False)[0]

    def fit(self, x: ArrayLike, y: ArrayLike, frames: Sequence[TaskFrames],
            lengthscale_bounds: tuple[float, float] | None = None, noise_bounds: tuple[float, float] | None = None,
            max_iter: int = 200) -> TaskParameterizedGMRGP:
        """Maximum likelihood of the lengthscales and the frames' noises on the demonstrations, each seen from its
        own frames (L-BFGS-B, as :meth:`gmrgp.GMRGP.fit`); returns the model.

        Parameters
        ----------
        x, y, frames
            As :meth:`TaskParameterizedGMM.fit` (the demonstrations the mixture was fitted on, or others).
        lengthscale_bounds, noise_bounds : (low, high) or None
            As :meth:`gmrgp.GMRGP.fit`; None: from the data, the noise bounds from each frame's outputs.
        max_iter : int

        Warns
        -----
        BoundWarning
            When a hyperparameter ends on a bound.
        """
        x, ys = self._demos(x, y, frames)
        lik = self._initial()
        boxes = [fit_box(x, yj, lengthscale_bounds, noise_bounds) for yj in ys]
        box = FitBox(boxes[0].lengthscales, np.concatenate([b.noise for b in boxes]),
                     None if boxes[0].std is None else np.concatenate([b.std for b in boxes]),
                     float(sum(b.offset for b in boxes)))
        n_kernel = lik.theta.size - lik.noise_variance_.size
        bounds = [tuple(box.lengthscales)] * n_kernel + [tuple(b) for b in box.noise]
        names = kernel_theta_names(lik.kernels_) + [f"noise_variance_[{j}, {d}]" for j in range(len(ys))
                                                    for d in range(self.n_outputs)]
        fitted, self.fit_result_ = maximise(lik, (x, ys), bounds, names, max_iter, box)
        self.kernels_, self.noise_variance_ = fitted.kernels_, fitted.noise_variance_
        return self

    # ------------------------------------------------------------------ reproduction
    def frame_gp(self, j: int) -> GMRGP:
        """Frame j's GMR-based GP, in frame j's coordinates (what it has learned)."""
        self.check_fitted()
        lik = _FrameLikelihood(self._initial().gmrs, self.kernels_, self.noise_variance_)
        j = _checks.integer(j, "j")
        if not 0 <= j < self.tpgmm.n_frames:
            raise ValueError(f"j must lie in [0, {self.tpgmm.n_frames - 1}], got {j}")
        return lik.frame_gps()[j]

    def noise_at(self, frames: TaskFrames | tuple) -> np.ndarray:
        """The observation noise in world coordinates at ``frames``, (n_outputs, n_outputs): the product
        (Σ_j (A_j N_j A_jᵀ)⁻¹)⁻¹ of the frames' noises N_j = diag(noise_variance_[j])."""
        self.check_fitted()
        frames = as_task_frames(frames, "frames", self.n_outputs)
        world = [a * nv @ a.T for a, nv in zip(frames.A, self.noise_variance_)]  # A_j diag(n_j) A_jᵀ
        if len(world) == 1:
            return world[0]
        out = np.linalg.inv(sum(np.linalg.inv(w) for w in world))
        return 0.5 * (out + out.T)

    def at_frames(self, frames: TaskFrames | tuple) -> GMRGP:
        """The GMR-based GP prior in world coordinates at new frames (a new model; this one is unchanged).

        Its mean is TP-GMR's, its kernel Σ_ℓ h_ℓ(x) h_ℓ(x') Σ̂_ℓ k_ℓ(x, x') with the Σ̂_ℓ of the frames' product and
        the fitted k_ℓ; its ``noise_variance_`` (the default via-point noise) is the diagonal of :meth:`noise_at`.
        """
        self.check_fitted()
        gmr = self.tpgmm.gmr_at(frames)
        return GMRGP(gmr, noise_variance=np.diag(self.noise_at(frames)).copy(), kernels=self.kernels_)

    def predict(self, x: ArrayLike, frames: TaskFrames | tuple, full_cov: bool = False,
                include_noise: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """``at_frames(frames).predict(x, full_cov, include_noise)``."""
        return self.at_frames(frames).predict(x, full_cov=full_cov, include_noise=include_noise)

    def condition(self, x_via: ArrayLike, y_via: ArrayLike, via_variance: ArrayLike | None = None, *,
                  frames: TaskFrames | tuple) -> GMRGP:
        """``at_frames(frames).condition(x_via, y_via, via_variance)``: the posterior at the new frames."""
        return self.at_frames(frames).condition(x_via, y_via, via_variance)

    def sample(self, x: ArrayLike, n_samples: int = 1, random_state=None, *,
               frames: TaskFrames | tuple) -> np.ndarray:
        """``at_frames(frames).sample(x, n_samples, random_state)``."""
        return self.at_frames(frames).sample(x, n_samples, random_state)

    def __repr__(self) -> str:
        state = "fitted" if self.is_fitted else "not fitted"
        return f"TaskParameterizedGMRGP(n_components={self.n_components}, {state})"
