"""The exact O(T) likelihood of the GMR-based GP for Matérn kernels of half-integer order: a state-space engine.

Why a state space
-----------------
A unit-variance Matérn kernel of order ν = p − 1/2 (p = 1, 2, 3 for ν = 1/2, 3/2, 5/2) is the covariance of the
first entry of a linear stochastic differential equation with p states (Hartikainen & Särkkä 2010). In the scaled
basis z = [f, f'/λ, f''/λ²], λ = √(2ν) / ℓ, its transition over a step Δ is φ(λΔ) = exp(F₁ λΔ) with a fixed
companion matrix F₁ whose eigenvalues are all −1, so φ(s) = e^{−s} (I + N s + N² s²/2), N = F₁ + I nilpotent
(exact, no matrix exponential), and its stationary covariance P∞ does not depend on ℓ. The GMR-based GP's kernel
(eq. 10) Σ_ℓ h_ℓ(t) h_ℓ(t') Σ̂_ℓ k_ℓ(t, t') is the covariance of f(t) = Σ_ℓ h_ℓ(t) A_ℓ g_ℓ(t) with A_ℓ A_ℓᵀ = Σ̂_ℓ
(any square root) and D independent Matérn processes g_ℓ per component: a linear-Gaussian state-space model with
S = D Σ_ℓ p_ℓ states (3 C D for Matérn 5/2) observed through the time-varying matrix
H(t) = [h_ℓ(t) A_ℓ ⊗ e₁ᵀ]_ℓ. Its likelihood is exact and linear in the number of distinct times.

The formulation chosen: a blocked Kalman filter with its adjoint
----------------------------------------------------------------
- The distinct times are cut into blocks of B consecutive times (B D ≈ S). Given the state x_a at the last time of
  the previous block (the anchor), the block's values f_b and the state x_e at its own last time are jointly
  Gaussian: [f_b; x_e] = G x_a + (a part independent of the past) with G = [H(t) φ(t − t_a); φ(t_e − t_a)], and the
  conditional covariance Σ_cond = Σ_joint − G P∞ Gᵀ, where Σ_joint is the stationary joint covariance (the dense
  kernel on the block's times, K(t, x_e) = H(t) P∞ φ(t_e − t)ᵀ, P∞). The filter step is then one dense Gaussian
  update of size B D + S: predicted covariance Π = Σ_cond + G P_a Gᵀ = Σ_joint + G (P_a − P∞) Gᵀ, a Cholesky
  factor of it with the noise on its f-block, the likelihood term, and the new state (mean, covariance).
- Gradients are the exact reverse-mode derivative (adjoint) of that recursion: one backward sweep carries the
  adjoints of the state's mean and covariance, and the derivatives of the per-block pieces (Σ_joint, G, the
  noise) are contracted with their adjoints in one vectorised pass over all blocks. The cost is a few times the
  likelihood's, whatever the number of hyperparameters.

Why not the alternatives: a per-time Kalman filter with sensitivity recursions carries one S × S derivative of the
covariance per hyperparameter (C + D of them) and loops over every time in Python; the block-banded precision
with a selected inverse needs a banded factorisation of bandwidth ≈ S over T S unknowns and a Python loop for the
selected inverse; the Fisher-identity (EM) gradient through a smoother needs Q(Δ)⁻¹, whose condition number grows as
(λΔ)^{−2(p−1)} for small steps. The blocked filter keeps every operation a dense BLAS-3 product on matrices of about
2 S rows, loops T / B times (not T) in Python, needs no inverse of a process-noise covariance, and stores
O(T S) numbers. It is the same model as the dense engine, so the two agree to rounding (tests/test_statespace.py).

Compiled: a per-time filter
---------------------------
With numba installed (the optional ``fast`` extra) :func:`statespace_lml` runs :func:`pertime_lml` instead: the
filter step per distinct time of :mod:`gmrgp._engine.compiled`, which uses the structure the blocked filter cannot
(block-diagonal transition, rank-D observation with C non-zeros per row), about 2.6 times fewer operations, as
compiled loops with no per-call cost. The same number to rounding (1e-10 in the tests); ``GMRGP_NUMBA=0`` in the
environment, read at every call, runs the blocked filter instead.

Demonstrations sharing their times, on different grids, with several observations at one time or none at
another: the observations at each distinct time t_i (m_i of them, noise Σ_ε each) are reduced exactly to their mean
with noise Σ_ε / m_i and a residual term, as the dense engine's repeated-input likelihood does.

Kernels without a state-space form (RBF, sums and products, user kernels) and more than one input keep the dense
engine: :func:`supports` says why, and forcing ``engine="statespace"`` on them raises ``ValueError``.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import blas, lapack

from ..kernels import Kernel, Matern12, Matern32, Matern52
from . import compiled
from .linalg import IllConditionedError

__all__ = ["StateSpaceData", "coarse_steps", "engine_choice", "state_dim", "state_space_form", "statespace_data",
           "pertime_lml", "preconditioner", "statespace_lml", "subsample", "supports", "transition"]

_LOG_2PI = np.log(2.0 * np.pi)
#: order of the dense factorisation (the inputs of one repeat: the distinct times when the demonstrations share their
#: times) above which ``engine="auto"`` chooses the state-space engine; the crossover measured in CPU time (D = 2-3,
#: C = 3-6): below it the dense factorisation of the repeated-input likelihood is cheaper
AUTO_MIN_TIMES = 150

#: distinct times from which ``fit`` on the state-space engine starts coarse to fine (:func:`coarse_steps`)
COARSE_MIN_TIMES = 10 * AUTO_MIN_TIMES
#: the subsampling factor between two levels of coarse to fine
COARSE_FACTOR = 10


@dataclass(frozen=True)
class StateSpaceForm:
    """The state-space form of a unit-variance Matérn kernel in the scaled basis [f, f'/λ, ...]: λ = ``rate`` / ℓ,
    the companion matrix ``f1`` (p, p) of unit λ and the stationary covariance ``p_inf`` (p, p)."""

    rate: float
    f1: np.ndarray
    p_inf: np.ndarray

    def __post_init__(self) -> None:  # N^k for k = 0 … p − 1, N = F₁ + I nilpotent, flattened (p, p²)
        n = self.f1 + np.eye(self.order)
        powers = np.stack([np.linalg.matrix_power(n, k) for k in range(self.order)])
        object.__setattr__(self, "powers", powers.reshape(self.order, -1))

    @property
    def order(self) -> int:
        return self.f1.shape[0]


_FORMS = {  # keyed by the exact kernel type: a subclass may change the formula
    Matern12: StateSpaceForm(1.0, np.array([[-1.0]]), np.array([[1.0]])),
    Matern32: StateSpaceForm(np.sqrt(3.0), np.array([[0.0, 1.0], [-1.0, -2.0]]), np.eye(2)),
    Matern52: StateSpaceForm(np.sqrt(5.0), np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [-1.0, -3.0, -3.0]]),
                             np.array([[1.0, 0.0, -1.0 / 3.0], [0.0, 1.0 / 3.0, 0.0], [-1.0 / 3.0, 0.0, 1.0]])),
}


def state_space_form(kernel: Kernel) -> StateSpaceForm | None:
    """The exact state-space form of ``kernel`` (Matérn 1/2, 3/2, 5/2), or None when it has none."""
    return _FORMS.get(type(kernel))


def state_dim(kernels: list[Kernel], n_outputs: int) -> int:
    """S = D Σ_ℓ p_ℓ, the state dimension of the GMR-based GP with these (state-space) kernels."""
    return n_outputs * sum(state_space_form(k).order for k in kernels)


def supports(kernels: list[Kernel], n_inputs: int) -> str | None:
    """None when the state-space engine applies, else the reason it does not (for the error message)."""
    if n_inputs != 1:
        return f"it needs one input (time), the model has {n_inputs}"
    bad = sorted({type(k).__name__ for k in kernels if state_space_form(k) is None})
    if bad:
        return (f"kernels {', '.join(bad)} have no exact state-space form (only Matern12, Matern32 and Matern52 "
                "have one)")
    return None


def engine_choice(engine: str, kernels: list[Kernel], n_inputs: int, n_times: int) -> str:
    """'dense' or 'statespace' for ``engine`` ('auto', 'dense' or 'statespace') and ``n_times``, the inputs the dense
    engine would factorise (one repeat's); ValueError when 'statespace' is asked of a model it does not apply to."""
    if not isinstance(engine, str):
        raise TypeError(f"engine must be 'auto', 'dense' or 'statespace', got {type(engine).__name__}")
    if engine not in ("auto", "dense", "statespace"):
        raise ValueError(f"engine must be 'auto', 'dense' or 'statespace', got {engine!r}")
    reason = supports(kernels, n_inputs)
    if engine == "statespace" and reason is not None:
        raise ValueError(f"engine='statespace' does not apply: {reason}; use engine='dense' (or 'auto')")
    if engine == "auto":
        return "statespace" if reason is None and n_times > AUTO_MIN_TIMES else "dense"
    return engine



def coarse_steps(n_times: int, min_times: int = COARSE_MIN_TIMES) -> list[int]:
    """The subsampling steps of the warm starts of a fit on ``n_times`` distinct times, coarsest first: every
    ``COARSE_FACTOR``-th, ``COARSE_FACTOR²``-th, ... distinct time while that leaves more than ``AUTO_MIN_TIMES``
    of them; none below ``min_times``. The last fit is always on all the data, so the optimum is the full
    likelihood's (the warm starts only cut the evaluations of the expensive one: about 89 → 22 at T = 20,000)."""
    steps = []
    if n_times >= min_times:
        k = COARSE_FACTOR
        while n_times // k > AUTO_MIN_TIMES:
            steps.insert(0, k)
            k *= COARSE_FACTOR
    return steps


def preconditioner(hess_inv, units: np.ndarray | None = None) -> np.ndarray:
    """The units of the next level of coarse to fine: √diag of the inverse Hessian that L-BFGS-B built on this level
    (``hess_inv``, in this level's variables θ / ``units``), in θ. The next level's variables are then of unit
    curvature, as far as the diagonal goes, so it needs fewer steps (34 → 20 evaluations of the full likelihood at
    T = 20,000); the optimum is the same, as only the optimiser's coordinates change."""
    diag = np.diag(hess_inv.todense()) if hasattr(hess_inv, "todense") else np.diag(np.asarray(hess_inv))
    scale = np.sqrt(np.maximum(diag, 1e-12 * max(float(diag.max()), 1e-300)))
    return scale if units is None else scale * units

def subsample(t: np.ndarray, step: int) -> np.ndarray:
    """The mask of the observations at every ``step``-th distinct time of t (n_points,): on a shared grid, every
    ``step``-th sample of each demonstration; on different grids, the same times for all of them."""
    times = np.unique(t)
    return np.isin(t, times[::step])

def transition(form: StateSpaceForm, s: np.ndarray) -> np.ndarray:
    """φ(s) = exp(F₁ s) = e^{−s} Σ_k (N s)^k / k!, N = F₁ + I nilpotent, for s >= 0 of any shape: (..., p, p)."""
    p = form.order
    s = np.asarray(s, dtype=float)
    powers = np.stack([s**k / math.factorial(k) for k in range(p)], axis=-1)  # s^k / k!, (..., p)
    out = powers @ form.powers  # Σ_k (s^k / k!) N^k
    out *= np.exp(-s)[..., None]
    return out.reshape(s.shape + (p, p))


def transition_dlog(form: StateSpaceForm, s: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """d φ(λΔ) / d log ℓ = −s F₁ φ(s) (s = λΔ and λ ∝ 1/ℓ)."""
    return -np.asarray(s)[..., None, None] * (form.f1 @ phi)


# ---------------------------------------------------------------------------------------------- data
@dataclass(frozen=True)
class StateSpaceData:
    """The hyperparameter-free part of the likelihood: the distinct times t (n,), sorted, the observations' count
    m_i (n,), their mean residual r̄ (n, D) around the prior mean, the responsibilities h (C, n), the sum of squares
    around the means ``ss`` (D,), Σ_i (m_i − 1) ``n_extra`` and Σ_i log m_i ``log_counts``, and the blocks: index
    arrays (n_blocks, B) of each group of equal-sized blocks with the anchor time of each block."""

    t: np.ndarray
    counts: np.ndarray
    rbar: np.ndarray
    h: np.ndarray
    ss: np.ndarray
    n_extra: float
    log_counts: float
    groups: tuple
    workspace: threading.local = field(default_factory=threading.local, repr=False, compare=False)


def _block_size(state_dim: int, n_outputs: int) -> int:
    return max(4, int(np.ceil(state_dim / n_outputs)))


def statespace_data(t: np.ndarray, resid: np.ndarray, h_fn, state_dim: int) -> StateSpaceData:
    """The reduction of observations at times t (n_points,) with residuals y − m(t) (n_points, D) to their distinct
    times (``h_fn(times)`` gives the responsibilities (C, n)), blocked for a state of ``state_dim`` entries."""
    times, inverse, counts = np.unique(t, return_inverse=True, return_counts=True)
    d = resid.shape[1]
    sums = np.zeros((times.size, d))
    np.add.at(sums, inverse, resid)
    rbar = sums / counts[:, None]
    ss = ((resid - rbar[inverse]) ** 2).sum(0)
    n = times.size
    b = min(_block_size(state_dim, d), n)
    n_full = n // b
    groups = []
    if n_full:
        idx = np.arange(n_full * b).reshape(n_full, b)
        groups.append(idx)
    if n % b:
        groups.append(np.arange(n_full * b, n)[None, :])
    anchors = []
    for idx in groups:  # the anchor of a block: the last time of the block before it (the first block: its own first)
        first = idx[:, 0]
        anchors.append(np.where(first > 0, times[np.maximum(first - 1, 0)], times[0]))
    return StateSpaceData(times, counts, rbar, h_fn(times), ss, float((counts - 1).sum()),
                          float(np.log(counts).sum()), tuple(zip(groups, anchors)))


# ---------------------------------------------------------------------------------------------- the model's pieces
def _scratch(data: StateSpaceData, name: str, shape: tuple, layout: _Layout | None = None) -> np.ndarray:
    """A buffer of ``data``'s per-thread workspace, zero when created and reused by every later evaluation: the
    per-block arrays are of order 100 MB at T = 20,000, and a fresh one page-faults on every evaluation (glibc maps
    arrays above 32 MB anew each time), which costs as much as the filter's arithmetic."""
    store = data.workspace.__dict__
    key = (name, shape, None if layout is None else tuple(layout.orders))
    buf = store.get(key)
    if buf is None:
        buf = store[key] = np.zeros(shape)
    return buf


def _square_roots(cov: np.ndarray) -> np.ndarray:
    """A_ℓ with A_ℓ A_ℓᵀ = Σ̂_ℓ (symmetric square roots, so a singular Σ̂_ℓ is allowed)."""
    w, v = np.linalg.eigh(cov)
    return (v * np.sqrt(np.maximum(w, 0.0))[:, None, :]) @ np.swapaxes(v, 1, 2)


class _Layout:
    """The state's layout (component, output, derivative order), its stationary covariance and the offsets."""

    def __init__(self, kernels: list[Kernel], n_outputs: int):
        self.forms = [state_space_form(k) for k in kernels]
        self.rates = np.array([f.rate / k.lengthscale for f, k in zip(self.forms, kernels)])  # λ_ℓ
        self.orders = [f.order for f in self.forms]
        d = n_outputs
        self.offsets = np.concatenate([[0], np.cumsum([d * p for p in self.orders])]).astype(int)
        self.size = int(self.offsets[-1])
        self.n_outputs = d
        self.p_inf = np.zeros((self.size, self.size))
        for c, f in enumerate(self.forms):
            sl = slice(self.offsets[c], self.offsets[c + 1])
            self.p_inf[sl, sl] = np.kron(np.eye(d), f.p_inf)


def _block_pieces(kernels, layout: _Layout, roots, cov_flat, data: StateSpaceData, idx, anchors, noise):
    """G (nb, B D + S, S), Σ_joint (nb, B D + S, B D + S) and the noise (nb, B D) of a group."""
    t = data.t[idx]  # (nb, B)
    h = data.h[:, idx]  # (C, nb, B)
    t_end = t[:, -1]
    nb, b = t.shape
    d = roots.shape[1]
    s_dim, f_dim = layout.size, b * d
    g = _scratch(data, "g", (nb, f_dim + s_dim, s_dim), layout)  # its zeros stay: the same entries are set each time
    joint = _scratch(data, "joint", (nb, f_dim + s_dim, f_dim + s_dim))  # every entry is set
    g_f = g[:, :f_dim].reshape(nb, b, d, s_dim)
    w_f = joint[:, :f_dim, f_dim:].reshape(nb, b, d, s_dim)
    r = np.abs(t[:, :, None] - t[:, None, :])
    weights = np.empty((len(kernels), nb * b * b))  # h_ℓ(t_i) h_ℓ(t_j) k_ℓ(t_i, t_j)
    for c, (k, form) in enumerate(zip(kernels, layout.forms)):
        lam, p, off = layout.rates[c], form.order, layout.offsets[c]
        phi_u = transition(form, lam * (t - anchors[:, None]))[:, :, 0, :]  # e₁ᵀ φ(t − t_a), (nb, B, p)
        w = (transition(form, lam * (t_end[:, None] - t)) @ form.p_inf)[:, :, :, 0]  # (φ(t_e − t) P∞)[:, 0]
        hw = h[c][:, :, None, None, None] * roots[c][None, None, :, :, None]  # h A_ℓ, (nb, B, D, D, 1)
        g_f[..., off: off + d * p] = (hw * phi_u[:, :, None, None, :]).reshape(nb, b, d, d * p)
        w_f[..., off: off + d * p] = (hw * w[:, :, None, None, :]).reshape(nb, b, d, d * p)
        phi_e = transition(form, lam * (t_end - anchors))  # (nb, p, p)
        for e in range(d):
            sl = slice(f_dim + off + e * p, f_dim + off + (e + 1) * p)
            g[:, sl, off + e * p: off + (e + 1) * p] = phi_e
        weights[c] = (h[c][:, :, None] * h[c][:, None, :] * k.from_distance(r)).reshape(-1)
    kff = (weights.T @ cov_flat).reshape(nb, b, b, d, d)  # Σ_ℓ (h h k)_ℓ ⊗ Σ̂_ℓ
    joint[:, :f_dim, :f_dim] = kff.transpose(0, 1, 3, 2, 4).reshape(nb, f_dim, f_dim)
    joint[:, f_dim:, :f_dim] = np.swapaxes(joint[:, :f_dim, f_dim:], 1, 2)
    joint[:, f_dim:, f_dim:] = layout.p_inf  # the state's stationary covariance
    obs_noise = (noise[None, :] / data.counts[idx][:, :, None]).reshape(nb, f_dim)  # Σ_ε / m_i
    return g, joint, obs_noise


def _not_pd(remedy: str = "raise noise_variance (or its lower bound)") -> IllConditionedError:
    return IllConditionedError(f"the state-space likelihood's innovation covariance is not numerically positive "
                               f"definite; {remedy}")


def statespace_lml(kernels: list[Kernel], cov: np.ndarray, noise: np.ndarray, data: StateSpaceData,
                   need_grad: bool = True) -> tuple[float, np.ndarray]:
    """log p(demonstrations) and its gradient w.r.t. [log ℓ_ℓ (C), log σ²_d (D)], exactly, in O(T).

    The filter keeps the state's covariance as a Cholesky factor L_a; the factor of the whole predicted covariance
    Π = [[S_f, Σ_fx], [Σ_xf, Σ_xx]] (S_f with the noise) is [[L_f, 0], [M, L_x]] with L_x the factor of the next
    state's covariance Σ_xx − Σ_xf S_f⁻¹ Σ_fx: one factorisation per block gives the likelihood term and the next
    factor.

    The loop does only what is sequential, in BLAS calls on whole blocks: per block P_a − P∞, the products
    G (P_a − P∞) and G m_a (Φ dense inside G: one BLAS call beats C D small ones), Π = Σ_joint + G (P_a − P∞) Gᵀ
    by ``dgemm`` and its ``dpotrf``, both in place in the block's own slice of Σ_joint (its transpose view is in
    Fortran order, and Σ_joint is symmetric: no copy), and one triangular solve. Σ_joint, G and the noise are
    built for all blocks at once before it (no Σ_cond: P∞ is subtracted inside the loop, where P_a is), the
    log-determinant and the quadratic form summed after it.

    Parameters
    ----------
    kernels : list of Kernel
        Matérn 1/2, 3/2 or 5/2, one per component.
    cov : ndarray, shape (n_components, n_outputs, n_outputs)
        The GMR's conditional covariances Σ̂_ℓ.
    noise : ndarray, shape (n_outputs,)
        Σ_ε.
    data : StateSpaceData

    With numba installed (and ``GMRGP_NUMBA`` not "0") the per-time filter of :func:`pertime_lml` computes the same
    number; the blocked numpy filter below runs otherwise.
    """
    if compiled.enabled():  # the per-time filter, compiled (gmrgp._engine.compiled): the same number
        return pertime_lml(kernels, cov, noise, data, need_grad)
    d = cov.shape[1]
    layout = _Layout(kernels, d)
    roots = _square_roots(cov)
    cov_flat = cov.reshape(cov.shape[0], -1)
    s_dim = layout.size
    mean_a, chol_a = np.zeros(s_dim), np.linalg.cholesky(layout.p_inf)
    value = 0.0
    tapes = []
    for idx, anchors in data.groups:
        g, sig, obs_noise = _block_pieces(kernels, layout, roots, cov_flat, data, idx, anchors, noise)
        nb, f_dim = obs_noise.shape
        sig.reshape(nb, -1)[:, :: f_dim + s_dim + 1][:, :f_dim] += obs_noise  # + Σ_ε / m_i on the diagonal
        resid = data.rbar[idx].reshape(nb, -1)
        zs = _scratch(data, "z", (nb, f_dim))
        state = _scratch(data, "state", (nb if need_grad else 1, s_dim + 1, s_dim))  # the tape: [P_a − P∞; m_aᵀ]
        gd = np.empty((f_dim + s_dim, s_dim))  # G (P_a − P∞)
        for j in range(nb):  # the filter over the blocks (module notes)
            diff = state[j if need_grad else 0, :s_dim]
            np.subtract(chol_a @ chol_a.T, layout.p_inf, out=diff)
            state[j if need_grad else 0, s_dim] = mean_a
            np.matmul(g[j], diff, out=gd)
            # Π = Σ_joint + G (P_a − P∞) Gᵀ, in place in sig[j].T (Fortran order; Σ_joint is symmetric)
            pred = blas.dgemm(1.0, gd.T, g[j].T, trans_a=1, beta=1.0, c=sig[j].T, overwrite_c=1)
            chol, info = lapack.dpotrf(pred, lower=1, clean=1, overwrite_a=1)  # in place: sig[j].T is the factor
            if info != 0:
                raise _not_pd()
            gm = g[j] @ mean_a  # [H φ m_a; Φ m_a]
            z, _ = lapack.dtrtrs(chol[:f_dim, :f_dim], resid[j] - gm[:f_dim], lower=1)  # L_f⁻¹ v
            zs[j] = z
            mean_a = gm[f_dim:] + chol[f_dim:, :f_dim] @ z  # Φ m_a + M z
            chol_a = chol[f_dim:, f_dim:]
        diag = np.diagonal(sig, axis1=1, axis2=2)[:, :f_dim]  # the factors' diagonals (sig[j] holds L_jᵀ)
        value += -0.5 * np.vdot(zs, zs) - np.log(diag).sum()
        tapes.append((g, sig, obs_noise, zs, state))
    n = data.t.size
    value += (-0.5 * n * d * _LOG_2PI - 0.5 * (data.ss / noise).sum()
              - 0.5 * data.n_extra * (np.log(noise).sum() + d * _LOG_2PI) - 0.5 * d * data.log_counts)
    if not need_grad:
        return float(value), np.empty(0)
    ls_grad, noise_grad = _backward(kernels, layout, roots, cov, data, tapes)
    noise_grad = noise_grad + 0.5 * data.ss / noise - 0.5 * data.n_extra
    return float(value), np.concatenate([ls_grad, noise_grad])


def _pertime_pieces(kernels, cov, data: StateSpaceData):
    """The inputs of :mod:`gmrgp._engine.compiled`'s filter: φ_ℓ (T, p, p, C) of every step, ∂φ_ℓ / ∂ log ℓ_ℓ
    (T, p, p, C) and P∞ (S, S) of the state z = (A ⊗ I_p) x in the derivative-order-major layout (that module's
    notes; p the largest order, a lower one padded with zeros). φ is computed once per distinct step (a shared grid
    has one or a few) and spread to the times."""
    forms = [state_space_form(k) for k in kernels]
    n_c, d = cov.shape[0], cov.shape[1]
    p = max(f.order for f in forms)
    steps, where = np.unique(np.diff(data.t, prepend=data.t[0]), return_inverse=True)
    phi_u = np.zeros((steps.size, p, p, n_c))
    dphi_u = np.zeros((steps.size, p, p, n_c))
    pinf = np.zeros((p, n_c, d, p, n_c, d))
    groups: dict = {}
    for c, f in enumerate(forms):  # the components of one Matérn order at once
        groups.setdefault(id(f), (f, []))[1].append(c)
    for form, cs in groups.values():
        q = form.order
        s = np.array([form.rate / kernels[c].lengthscale for c in cs])[:, None] * steps  # (n, n_steps)
        tr = transition(form, s)  # (n, n_steps, q, q)
        phi_u[:, :q, :q, cs] = np.moveaxis(tr, 0, -1)
        dphi_u[:, :q, :q, cs] = np.moveaxis(transition_dlog(form, s, tr), 0, -1)
        for c in cs:
            pinf[:q, c, :, :q, c, :] = form.p_inf[:, None, :, None] * cov[c][None, :, None, :]
    s_dim = p * n_c * d
    phi = np.take(phi_u, where, axis=0, out=_scratch(data, "pt_phi", (data.t.size, p, p, n_c)))
    dphi = np.take(dphi_u, where, axis=0, out=_scratch(data, "pt_dphi", (data.t.size, p, p, n_c)))
    return phi, dphi, pinf.reshape(s_dim, s_dim)


def pertime_lml(kernels: list[Kernel], cov: np.ndarray, noise: np.ndarray, data: StateSpaceData,
                need_grad: bool = True, use_numba: bool = True) -> tuple[float, np.ndarray]:
    """:func:`statespace_lml` by the per-time filter of :mod:`gmrgp._engine.compiled` and its adjoint: the same
    number (to rounding) in about 2.6 times fewer operations, with no per-call cost when numba compiles it
    (``use_numba``; without numba, or with ``use_numba=False``, it runs as plain Python: for tests on small
    problems)."""
    forward, backward = compiled.kernels(use_numba)
    phi, dphi, pinf = _pertime_pieces(kernels, cov, data)
    n_t, d = data.rbar.shape
    s_dim = pinf.shape[0]
    rows = n_t if need_grad else 1
    tapes = (_scratch(data, "pt_u", (rows, s_dim * (s_dim + 1) // 2)), _scratch(data, "pt_b", (rows, d, s_dim)),
             _scratch(data, "pt_kt", (rows, d, s_dim)), _scratch(data, "pt_l", (rows, d, d)),
             _scratch(data, "pt_a", (rows, d)), _scratch(data, "pt_m", (rows, s_dim)))
    hc = np.ascontiguousarray(data.h.T)
    noise_t = noise[None, :] / data.counts[:, None]
    quad, logdet = forward(phi, hc, pinf, np.ascontiguousarray(data.rbar), noise_t, *tapes, need_grad)
    if not np.isfinite(quad):
        raise _not_pd()
    value = (-0.5 * quad - logdet - 0.5 * n_t * d * _LOG_2PI - 0.5 * (data.ss / noise).sum()
             - 0.5 * data.n_extra * (np.log(noise).sum() + d * _LOG_2PI) - 0.5 * d * data.log_counts)
    if not need_grad:
        return float(value), np.empty(0)
    ls_grad = np.zeros(cov.shape[0])
    noise_bar = _scratch(data, "pt_noise_bar", (n_t, d))
    backward(phi, dphi, hc, *tapes, ls_grad, noise_bar)
    noise_grad = (noise_bar * noise_t).sum(0) + 0.5 * data.ss / noise - 0.5 * data.n_extra
    return float(value), np.concatenate([ls_grad, noise_grad])


def _backward(kernels, layout, roots, cov, data, tapes):
    """The adjoint sweep of :func:`statespace_lml` and the contraction of the adjoints with the pieces' derivatives:
    (d value / d log ℓ (C,), d value / d log σ² without the residual term (D,)).

    With Σ_cond = Σ_joint − G P∞ Gᵀ the predicted covariance is Π = Σ_joint + G (P_a − P∞) Gᵀ. Per block, with
    W = L_f⁻¹, the gain K = Σ_xf S_f⁻¹ = M W, α = S_f⁻¹ v = Wᵀ z and β = Kᵀ m̄ (m̄, P̄ the adjoints of the next
    state's mean and covariance), the adjoint of Π is
    Π̄ = [[½(ααᵀ − S_f⁻¹) − ½(βαᵀ + αβᵀ) + Kᵀ P̄ K, ½ α m̄ᵀ − Kᵀ P̄], [·ᵀ, P̄]];
    the state's adjoints are P̄_a = Gᵀ Π̄ G and m̄_a = Gᵀ [α − β; m̄], and the adjoint of G is
    2 Π̄ G (P_a − P∞) + [α − β; m̄] m_aᵀ, formed for all blocks at once after the sweep (only the rows of the
    block's values and the chain blocks of Φ are contracted).
    """
    s_dim = layout.size
    mean_bar, cov_bar = np.zeros(s_dim), np.zeros((s_dim, s_dim))
    ls_grad, noise_grad = np.zeros(len(kernels)), np.zeros(layout.n_outputs)
    results = []
    for g, sig, obs_noise, zs, state in reversed(tapes):
        nb, f_dim = obs_noise.shape
        n_all = f_dim + s_dim
        pi_bar = _scratch(data, "pi_bar", (nb, n_all, n_all))
        fgm = _scratch(data, "fgm", (nb, n_all, s_dim + 1))  # [Π̄ G, ½ [α − β; m̄]]
        fg = np.empty((n_all, s_dim))
        for j in range(nb - 1, -1, -1):
            chol = sig[j].T
            w, _ = lapack.dtrtri(chol[:f_dim, :f_dim], lower=1)  # L_f⁻¹ (its upper triangle: zeros)
            gain = chol[f_dim:, :f_dim] @ w  # K = M L_f⁻¹
            alpha = zs[j] @ w  # Wᵀ z
            beta = mean_bar @ gain  # Kᵀ m̄
            pk = cov_bar @ gain  # P̄ K
            pb = pi_bar[j]
            u = alpha - beta
            ff = gain.T @ pk
            ff -= 0.5 * (w.T @ w)
            ff += 0.5 * (np.outer(u, u) - np.outer(beta, beta))  # ½(ααᵀ − βαᵀ − αβᵀ)
            pb[:f_dim, :f_dim] = ff
            x_half = np.outer(0.5 * mean_bar, alpha) - pk  # ½ x̄ = ½ m̄ αᵀ − P̄ K
            pb[f_dim:, :f_dim] = x_half
            pb[:f_dim, f_dim:] = x_half.T
            pb[f_dim:, f_dim:] = cov_bar
            mu = fgm[j, :, s_dim]
            mu[:f_dim] = u
            mu[f_dim:] = mean_bar
            np.matmul(pb, g[j], out=fg)
            fgm[j, :, :s_dim] = fg
            cov_bar = g[j].T @ fg
            cov_bar += cov_bar.T
            cov_bar *= 0.5
            mean_bar = mu @ g[j]
            mu *= 0.5
        # Ḡ = 2 Π̄ G (P_a − P∞) + [α − β; m̄] m_aᵀ = 2 [Π̄ G, ½ μ̄] [P_a − P∞; m_aᵀ], all blocks at once
        g_bar = np.matmul(fgm, state, out=_scratch(data, "g_bar", (nb, n_all, s_dim)))
        g_bar *= 2.0
        noise_bar = np.diagonal(pi_bar, axis1=1, axis2=2)[:, :f_dim] * obs_noise  # d / d log σ²: ∂R/∂log σ² = R
        results.append((pi_bar, g_bar, noise_bar))
    for (idx, anchors), (pi_bar, g_bar, noise_bar) in zip(data.groups, reversed(results)):
        f_dim = noise_bar.shape[1]
        gx_bar = _chain_blocks(g_bar[:, f_dim:], layout)
        ls_grad += _contract(kernels, layout, roots, cov, data, idx, anchors, pi_bar[:, :f_dim, :f_dim],
                             pi_bar[:, :f_dim, f_dim:], g_bar[:, :f_dim], gx_bar)
        noise_grad += noise_bar.reshape(idx.shape[0], idx.shape[1], -1).sum(axis=(0, 1))
    return ls_grad, noise_grad


def _chain_blocks(a: np.ndarray, layout: _Layout) -> list:
    """The diagonal chain blocks of a (nb, S, S): per component (nb, D, p, p)."""
    d = layout.n_outputs
    out = []
    for c, p in enumerate(layout.orders):
        sl = slice(layout.offsets[c], layout.offsets[c + 1])
        blocks = a[:, sl, sl].reshape(a.shape[0], d, p, d, p)
        out.append(np.einsum("beiej->beij", blocks))
    return out


def _contract(kernels, layout, roots, cov, data, idx, anchors, ff_bar, fx_bar, gf_bar, gx_bar) -> np.ndarray:
    """Σ over a group's blocks of ⟨Σ̄, ∂Σ_joint / ∂ log ℓ_ℓ⟩ + ⟨Ḡ, ∂G / ∂ log ℓ_ℓ⟩, for every component ℓ: the
    adjoints of the block's covariance ``ff_bar`` (nb, B D, B D) and of its cross-covariance with the end state
    ``fx_bar`` (nb, B D, S; one half of the symmetric adjoint), of G's rows ``gf_bar`` (nb, B D, S) and of Φ's chain
    blocks ``gx_bar`` (per component (nb, D, p, p)); strided views are fine."""
    t = data.t[idx]
    h = data.h[:, idx]
    t_end = t[:, -1]
    nb, b = t.shape
    d = cov.shape[1]
    r = np.abs(t[:, :, None] - t[:, None, :])
    ff_bar = ff_bar.reshape(nb, b, d, b, d)
    w_bar = fx_bar.reshape(nb, b, d, -1)  # ⟨Σ̄, ∂Σ_joint⟩ off the diagonal: 2 ⟨Σ̄_fx, ∂W⟩
    gf_bar = gf_bar.reshape(nb, b, d, -1)
    # ⟨Σ̄_ff, ∂K_bb⟩: contract with every Σ̂_ℓ at once, (nb, B, B, C)
    ff_c = (np.ascontiguousarray(ff_bar.transpose(0, 1, 3, 2, 4)).reshape(-1, d * d)
            @ cov.reshape(len(kernels), -1).T).reshape(nb, b, b, -1)
    out = np.zeros(len(kernels))
    for c, (k, form) in enumerate(zip(kernels, layout.forms)):
        lam, p, off = layout.rates[c], form.order, layout.offsets[c]
        cols = slice(off, off + d * p)
        dk = k.gradient_from_distance(r)[..., 0] * h[c][:, :, None] * h[c][:, None, :]  # (nb, B, B)
        out[c] += np.vdot(ff_c[..., c], dk)
        s_u = lam * (t - anchors[:, None])
        dphi_u = transition_dlog(form, s_u, transition(form, s_u))[:, :, 0, :]  # (nb, B, p)
        s_w = lam * (t_end[:, None] - t)
        dw = (transition_dlog(form, s_w, transition(form, s_w)) @ form.p_inf)[:, :, :, 0]
        # Σ_de A_de Ḡ[n, i, d, (e, j)], (nb, B, p): one pass, no copy of the strided adjoints
        gfc = np.einsum("nidej,de->nij", gf_bar[..., cols].reshape(nb, b, d, d, p), roots[c])
        wc = 2.0 * np.einsum("nidej,de->nij", w_bar[..., cols].reshape(nb, b, d, d, p), roots[c])
        out[c] += np.vdot(h[c][:, :, None] * gfc, dphi_u) + np.vdot(h[c][:, :, None] * wc, dw)
        s_e = lam * (t_end - anchors)
        dphi_e = transition_dlog(form, s_e, transition(form, s_e))  # (nb, p, p)
        out[c] += np.vdot(gx_bar[c].sum(axis=1), dphi_e)
    return out
