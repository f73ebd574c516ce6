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
  update of size B D + S: predicted covariance Σ_cond + G P_a Gᵀ, a Cholesky factor of its f-block plus the
  noise, the likelihood term, and the new state (mean, covariance).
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

Demonstrations sharing their times, on different grids, with several observations at one time or none at
another: the observations at each distinct time t_i (m_i of them, noise Σ_ε each) are reduced exactly to their mean
with noise Σ_ε / m_i and a residual term, as the dense engine's repeated-input likelihood does.

Kernels without a state-space form (RBF, sums and products, user kernels) and more than one input keep the dense
engine: :func:`supports` says why, and forcing ``engine="statespace"`` on them raises ``ValueError``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import blas, lapack

from ._linalg import IllConditionedError
from .kernels import Kernel, Matern12, Matern32, Matern52

__all__ = ["StateSpaceData", "engine_choice", "state_dim", "state_space_form", "statespace_data", "statespace_lml",
           "supports", "transition"]

_LOG_2PI = np.log(2.0 * np.pi)
#: order of the dense factorisation (the inputs of one repeat: the distinct times when the demonstrations share their
#: times) above which ``engine="auto"`` chooses the state-space engine; the crossover measured in CPU time (D = 2-3,
#: C = 3-6): below it the dense factorisation of the repeated-input likelihood is cheaper
AUTO_MIN_TIMES = 150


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
        self.uniform = len(set(self.orders)) == 1  # one order p: the block-diagonal products are single calls
        self.p_inf = np.zeros((self.size, self.size))
        for c, f in enumerate(self.forms):
            sl = slice(self.offsets[c], self.offsets[c + 1])
            self.p_inf[sl, sl] = np.kron(np.eye(d), f.p_inf)


def _block_pieces(kernels, layout: _Layout, roots, cov_flat, data: StateSpaceData, idx, anchors, noise):
    """G (nb, B D + S, S), Σ_cond = Σ_joint − G P∞ Gᵀ (nb, B D + S, B D + S) and the noise (nb, B D) of a group."""
    t = data.t[idx]  # (nb, B)
    h = data.h[:, idx]  # (C, nb, B)
    t_end = t[:, -1]
    nb, b = t.shape
    d = roots.shape[1]
    s_dim, f_dim = layout.size, b * d
    g = np.zeros((nb, f_dim + s_dim, s_dim))
    joint = np.zeros((nb, f_dim + s_dim, f_dim + s_dim))
    g_f = g[:, :f_dim].reshape(nb, b, d, s_dim)
    w_f = joint[:, :f_dim, f_dim:].reshape(nb, b, d, s_dim)
    r = np.abs(t[:, :, None] - t[:, None, :])
    weights = np.empty((len(kernels), nb * b * b))  # h_ℓ(t_i) h_ℓ(t_j) k_ℓ(t_i, t_j)
    phis = []
    for c, (k, form) in enumerate(zip(kernels, layout.forms)):
        lam, p, off = layout.rates[c], form.order, layout.offsets[c]
        phi_u = transition(form, lam * (t - anchors[:, None]))[:, :, 0, :]  # e₁ᵀ φ(t − t_a), (nb, B, p)
        w = (transition(form, lam * (t_end[:, None] - t)) @ form.p_inf)[:, :, :, 0]  # (φ(t_e − t) P∞)[:, 0]
        hw = h[c][:, :, None, None, None] * roots[c][None, None, :, :, None]  # h A_ℓ, (nb, B, D, D, 1)
        g_f[..., off: off + d * p] = (hw * phi_u[:, :, None, None, :]).reshape(nb, b, d, d * p)
        w_f[..., off: off + d * p] = (hw * w[:, :, None, None, :]).reshape(nb, b, d, d * p)
        phi_e = transition(form, lam * (t_end - anchors))  # (nb, p, p)
        phis.append(phi_e)
        for e in range(d):
            sl = slice(f_dim + off + e * p, f_dim + off + (e + 1) * p)
            g[:, sl, off + e * p: off + (e + 1) * p] = phi_e
            # Σ_cond's chain blocks of the state: P∞ − φ P∞ φᵀ
            joint[:, sl, sl] = form.p_inf - phi_e @ form.p_inf @ np.swapaxes(phi_e, 1, 2)
        weights[c] = (h[c][:, :, None] * h[c][:, None, :] * k.from_distance(r)).reshape(-1)
    kff = (weights.T @ cov_flat).reshape(nb, b, b, d, d)  # Σ_ℓ (h h k)_ℓ ⊗ Σ̂_ℓ
    joint[:, :f_dim, :f_dim] = kff.transpose(0, 1, 3, 2, 4).reshape(nb, f_dim, f_dim)
    # Σ_cond = Σ_joint − G P∞ Gᵀ by blocks, G = [U; Φ] with Φ and P∞ block-diagonal by chains
    u = g[:, :f_dim]
    up = (u.reshape(-1, s_dim) @ layout.p_inf).reshape(nb, f_dim, s_dim)  # U P∞
    joint[:, :f_dim, :f_dim] -= up @ np.swapaxes(u, 1, 2)
    fx = joint[:, :f_dim, f_dim:]
    fx -= up @ np.swapaxes(g[:, f_dim:], 1, 2)  # U P∞ Φᵀ (Φ: the rows of G of the state)
    phis_t = np.stack(phis, axis=1) if layout.uniform else phis
    joint[:, f_dim:, :f_dim] = np.swapaxes(fx, 1, 2)
    obs_noise = (noise[None, :] / data.counts[idx][:, :, None]).reshape(nb, f_dim)  # Σ_ε / m_i
    return g, joint, obs_noise, phis_t  # φ(t_e − t_a) per component: (nb, C, p, p), or a list of (nb, p, p)


def _not_pd(remedy: str = "raise noise_variance (or its lower bound)") -> IllConditionedError:
    return IllConditionedError(f"the state-space likelihood's innovation covariance is not numerically positive "
                               f"definite; {remedy}")


def _phi_block(phis, j: int, layout: _Layout):
    """φ(t_e − t_a) of block j of a group, per component: (C, p, p) or a list."""
    return phis[j] if layout.uniform else [ph[j] for ph in phis]


def _left(phi, x: np.ndarray, layout: _Layout) -> np.ndarray:
    """Φ x for Φ = blockdiag_ℓ(I_D ⊗ φ_ℓ) and x (S, m): the transition of the state, chain by chain."""
    d, m = layout.n_outputs, x.shape[1]
    if layout.uniform:
        c, p = len(layout.orders), layout.orders[0]
        return np.matmul(phi[:, None], x.reshape(c, d, p, m)).reshape(-1, m)
    out = np.empty_like(x)
    for c, p in enumerate(layout.orders):
        sl = slice(layout.offsets[c], layout.offsets[c + 1])
        out[sl] = np.matmul(phi[c], x[sl].reshape(d, p, m)).reshape(-1, m)
    return out


def _right(x: np.ndarray, phi, layout: _Layout) -> np.ndarray:
    """x Φ for x (r, S)."""
    d, r = layout.n_outputs, x.shape[0]
    if layout.uniform:
        c, p = len(layout.orders), layout.orders[0]
        return np.matmul(x.reshape(r, c, d, p), phi).reshape(r, -1)
    out = np.empty_like(x)
    for c, p in enumerate(layout.orders):
        sl = slice(layout.offsets[c], layout.offsets[c + 1])
        out[:, sl] = np.matmul(x[:, sl].reshape(r, d, p), phi[c]).reshape(r, -1)
    return out


def _transpose(phi, layout: _Layout):
    return np.swapaxes(phi, -1, -2) if layout.uniform else [ph.T for ph in phi]


def _chain_blocks(a: np.ndarray, b: np.ndarray, layout: _Layout) -> list:
    """The diagonal chain blocks of a b for a (S, S'), b (S', S): per component (D, p, p)."""
    d = layout.n_outputs
    if layout.uniform:
        p = layout.orders[0]
        nc = layout.size // p
        out = np.einsum("kis,skj->kij", a.reshape(nc, p, -1), b.reshape(-1, nc, p))
        return [out[c * d:(c + 1) * d] for c in range(len(layout.orders))]
    out = []
    for c, p in enumerate(layout.orders):
        sl = slice(layout.offsets[c], layout.offsets[c + 1])
        out.append(np.einsum("eis,sej->eij", a[sl].reshape(d, p, -1), b[:, sl].reshape(-1, d, p)))
    return out


def statespace_lml(kernels: list[Kernel], cov: np.ndarray, noise: np.ndarray, data: StateSpaceData,
                   need_grad: bool = True) -> tuple[float, np.ndarray]:
    """log p(demonstrations) and its gradient w.r.t. [log ℓ_ℓ (C), log σ²_d (D)], exactly, in O(T).

    The filter keeps the state's covariance as a Cholesky factor L_a: G P_a Gᵀ = (G L_a)(G L_a)ᵀ is one
    symmetric rank-S product, and the factor of the whole predicted covariance [[S_f, Σ_fx], [Σ_xf, Σ_xx]]
    (S_f with the noise) is [[L_f, 0], [M, L_x]] with L_x the factor of the next state's covariance
    Σ_xx − Σ_xf S_f⁻¹ Σ_fx: one factorisation per block gives the likelihood term and the next factor.

    Parameters
    ----------
    kernels : list of Kernel
        Matérn 1/2, 3/2 or 5/2, one per component.
    cov : ndarray, shape (n_components, n_outputs, n_outputs)
        The GMR's conditional covariances Σ̂_ℓ.
    noise : ndarray, shape (n_outputs,)
        Σ_ε.
    data : StateSpaceData
    """
    d = cov.shape[1]
    layout = _Layout(kernels, d)
    roots = _square_roots(cov)
    cov_flat = cov.reshape(cov.shape[0], -1)
    s_dim = layout.size
    mean_a, chol_a = np.zeros(s_dim), np.linalg.cholesky(layout.p_inf)
    value = 0.0
    pieces, tape = [], []
    for idx, anchors in data.groups:
        g, sig, obs_noise, phis = _block_pieces(kernels, layout, roots, cov_flat, data, idx, anchors, noise)
        pieces.append((g, obs_noise, phis))
        resid = data.rbar[idx].reshape(idx.shape[0], -1)
        f_dim = resid.shape[1]
        diag = np.diag_indices(f_dim)
        for j in range(idx.shape[0]):  # the filter over the blocks (module notes)
            g_f, phi = g[j, :f_dim], _phi_block(phis, j, layout)
            gl = np.vstack([g_f @ chol_a, _left(phi, chol_a, layout)])  # G L_a
            pred = blas.dsyrk(1.0, gl, beta=1.0, c=sig[j], lower=1)  # Σ_cond + G P_a Gᵀ (lower triangle)
            pred[diag] += obs_noise[j]
            chol, info = lapack.dpotrf(pred, lower=1, clean=1, overwrite_a=1)
            if info != 0:
                raise _not_pd()
            z, _ = lapack.dtrtrs(chol[:f_dim, :f_dim], resid[j] - g_f @ mean_a, lower=1)  # L_f⁻¹ v
            value += -0.5 * z @ z - np.log(np.diagonal(chol)[:f_dim]).sum()
            if need_grad:
                tape.append((chol, z, mean_a, chol_a))
            mean_a = _left(phi, mean_a[:, None], layout)[:, 0] + chol[f_dim:, :f_dim] @ z
            chol_a = chol[f_dim:, f_dim:]
    n = data.t.size
    value += (-0.5 * n * d * _LOG_2PI - 0.5 * (data.ss / noise).sum()
              - 0.5 * data.n_extra * (np.log(noise).sum() + d * _LOG_2PI) - 0.5 * d * data.log_counts)
    if not need_grad:
        return float(value), np.empty(0)
    grads = _backward(kernels, layout, roots, cov, data, pieces, tape)
    noise_grad = grads[1] + 0.5 * data.ss / noise - 0.5 * data.n_extra
    return float(value), np.concatenate([grads[0], noise_grad])


def _backward(kernels, layout, roots, cov, data, pieces, tape):
    """The adjoint sweep of :func:`statespace_lml` and the contraction of the adjoints with the pieces' derivatives:
    (d value / d log ℓ (C,), d value / d log σ² without the residual term (D,)).

    With Σ_cond = Σ_joint − G P∞ Gᵀ the predicted covariance is Σ_joint + G (P_a − P∞) Gᵀ, so the adjoint of G is
    μ̄ m_aᵀ + 2 Σ̄ G (P_a − P∞); only its rows of the block's values and the chain blocks of φ(t_e − t_a) are needed.
    """
    s_dim = layout.size
    mean_bar, cov_bar = np.zeros(s_dim), np.zeros((s_dim, s_dim))
    k_iter = len(tape)
    bars = []
    for g, obs_noise, phis in reversed(pieces):
        nb, f_dim = obs_noise.shape
        ff_bar = np.empty((nb, f_dim, f_dim))  # adjoint of the block's covariance S_f
        xf_bar = np.empty((nb, s_dim, f_dim))  # adjoint of Σ_xf (both off-diagonal halves)
        gf_bar = np.empty((nb, f_dim, s_dim))  # adjoint of the rows H(t) φ(t − t_a) of G
        gx_bar = [np.empty((nb, layout.n_outputs, p, p)) for p in layout.orders]  # of the chain blocks of Φ
        noise_bar = np.empty((nb, f_dim))
        for j in range(nb - 1, -1, -1):
            k_iter -= 1
            chol, z, mean_a, chol_a = tape[k_iter]
            l_f, m_fac = chol[:f_dim, :f_dim], chol[f_dim:, :f_dim]
            g_f, phi = g[j, :f_dim], _phi_block(phis, j, layout)
            alpha, _ = lapack.dtrtrs(l_f, z, lower=1, trans=1)  # S_f⁻¹ v
            s_inv, _ = lapack.dpotri(l_f, lower=1)
            s_inv = np.tril(s_inv) + np.tril(s_inv, -1).T
            gain = lapack.dtrtrs(l_f, np.ascontiguousarray(m_fac.T), lower=1, trans=1)[0].T  # Σ_xf S_f⁻¹
            beta = gain.T @ mean_bar
            cb_g = cov_bar @ gain
            s_bar = 0.5 * (np.outer(alpha, alpha) - s_inv) - 0.5 * (np.outer(beta, alpha) + np.outer(alpha, beta))
            s_bar += gain.T @ cb_g
            x_bar = np.outer(mean_bar, alpha) - 2.0 * cb_g
            mu_f_bar = alpha - beta  # μ̄_f = −v̄
            fg = np.vstack([s_bar, 0.5 * x_bar]) @ g_f + np.vstack([0.5 * x_bar.T, cov_bar]) @ g[j, f_dim:]
            p_a = chol_a @ chol_a.T
            diff = p_a - layout.p_inf
            gf_bar[j] = np.outer(mu_f_bar, mean_a) + 2.0 * fg[:f_dim] @ diff
            blocks = _chain_blocks(fg[f_dim:], diff, layout)
            for c, p in enumerate(layout.orders):
                sl = slice(layout.offsets[c], layout.offsets[c + 1])
                gx_bar[c][j] = mean_bar[sl].reshape(-1, p)[:, :, None] * mean_a[sl].reshape(-1, p)[:, None, :]
                gx_bar[c][j] += 2.0 * blocks[c]
            phi_t = _transpose(phi, layout)
            mean_bar = g_f.T @ mu_f_bar + _left(phi_t, mean_bar[:, None], layout)[:, 0]
            cov_bar = g_f.T @ fg[:f_dim] + _left(phi_t, fg[f_dim:], layout)
            cov_bar = 0.5 * (cov_bar + cov_bar.T)
            ff_bar[j], xf_bar[j] = s_bar, x_bar
            noise_bar[j] = np.diagonal(s_bar) * obs_noise[j]  # d / d log σ²: ∂R/∂log σ² = R
        bars.append((ff_bar, xf_bar, gf_bar, gx_bar, noise_bar))
    bars.reverse()
    ls_grad, noise_grad = np.zeros(len(kernels)), np.zeros(layout.n_outputs)
    for (idx, anchors), bar in zip(data.groups, bars):
        ls_grad += _contract(kernels, layout, roots, cov, data, idx, anchors, *bar[:4])
        noise_grad += bar[4].reshape(idx.shape[0], idx.shape[1], -1).sum(axis=(0, 1))
    return ls_grad, noise_grad


def _contract(kernels, layout, roots, cov, data, idx, anchors, ff_bar, xf_bar, gf_bar, gx_bar) -> np.ndarray:
    """Σ over a group's blocks of ⟨Σ̄, ∂Σ_joint / ∂ log ℓ_ℓ⟩ + ⟨Ḡ, ∂G / ∂ log ℓ_ℓ⟩, for every component ℓ."""
    t = data.t[idx]
    h = data.h[:, idx]
    t_end = t[:, -1]
    nb, b = t.shape
    d = cov.shape[1]
    r = np.abs(t[:, :, None] - t[:, None, :])
    ff_bar = ff_bar.reshape(nb, b, d, b, d)
    w_bar = np.swapaxes(xf_bar, 1, 2).reshape(nb, b, d, -1)  # ⟨Σ̄, ∂Σ_joint⟩ off the diagonal: ⟨x̄ᵀ, ∂W⟩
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
        root = roots[c].reshape(-1)  # A_ℓ, (D²,)
        gfc = (root @ gf_bar[..., cols].reshape(nb, b, d * d, p))  # Σ_de A_de Ḡ[n, i, d, (e, j)], (nb, B, p)
        wc = (root @ w_bar[..., cols].reshape(nb, b, d * d, p))
        out[c] += np.vdot(h[c][:, :, None] * gfc, dphi_u) + np.vdot(h[c][:, :, None] * wc, dw)
        s_e = lam * (t_end - anchors)
        dphi_e = transition_dlog(form, s_e, transition(form, s_e))  # (nb, p, p)
        out[c] += np.vdot(gx_bar[c].sum(axis=1), dphi_e)
    return out
