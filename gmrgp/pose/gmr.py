"""The pose GMR on R^d × S³: the mean pose by Newton's method on S³, the covariance transported to it.

See :mod:`gmrgp.pose` for the geometry and the conventions.
"""

from __future__ import annotations

from functools import cached_property

import numpy as np
from numpy.typing import ArrayLike

from .. import _checks
from .._checks import as_points, float_array
from .._derived import forwarded
from ..models.gmr import GMR
from .gmm import PoseGMM
from .manifolds import (
    continuous,
    log_relative,
    quaternion_conjugate,
    quaternion_product,
    tangent_basis,
    transport_matrix_entries,
    transport_matrix_relative,
    transport_relative,
)

__all__ = ["PoseGMR"]


def rotate_tangent_block(cov: np.ndarray, p: np.ndarray, start: int) -> np.ndarray:
    """diag(I, P) C diag(I, P)ᵀ for covariances C (..., D, D) and rotations P (..., 3, 3) acting on dims
    ``start`` … D − 1 (the rotation vector): a tangent covariance moved by the transport P."""
    shape = np.broadcast_shapes(cov.shape[:-2], p.shape[:-2]) + cov.shape[-2:]
    a = np.broadcast_to(np.eye(cov.shape[-1]), shape).copy()
    a[..., start:, start:] = p
    return a @ cov @ np.swapaxes(a, -1, -2)


def rotate_tangent_entries(cov: np.ndarray, p: np.ndarray, start: int) -> np.ndarray:
    """:func:`rotate_tangent_block` entry-first: covariances (D, D, N), rotations (3, 3, N), in place; returns cov."""
    r = slice(start, cov.shape[0])
    cols = cov[:, r].copy()  # C Pᵀ on the rotation columns: Σ_b C_ib P_ab, one (D, N) slab at a time
    for a in range(3):
        cov[:, start + a] = cols[:, 0] * p[a, 0] + cols[:, 1] * p[a, 1] + cols[:, 2] * p[a, 2]
    rows = cov[r].copy()  # P (C Pᵀ) on the rotation rows
    for a in range(3):
        cov[start + a] = p[a, 0] * rows[0] + p[a, 1] * rows[1] + p[a, 2] * rows[2]
    return cov


def transported_sum(weights: np.ndarray, cov: np.ndarray, p: np.ndarray | None, start: int,
                    scratch: dict | None = None) -> np.ndarray:
    """Σ_ℓ w_ℓ A_ℓ C_ℓ A_ℓᵀ with A_ℓ = diag(I, P_ℓ): shape (D, D, N), entry-first with the points last.

    weights (C, N); covariances C_ℓ (C, D, D); rotations P (3, 3, C, N) acting on dims ``start`` … D − 1 (None: the
    identity). The blocks are Σ_ℓ w_ℓ C_EE (one product), Σ_ℓ C_ER (w_ℓ P_ℓ)ᵀ (one product with the weights
    w_ℓ P_ℓ[a, b] in rows (b, ℓ); skipped when every C_ER is zero) and Σ_ℓ (w_ℓ P_ℓ) (C_RR P_ℓᵀ), entry by entry over
    the long axis (numpy's batched 3 × 3 products cost far more than their arithmetic). ``scratch``: a dict whose
    arrays of the right shapes are reused from call to call (fresh arrays of this size page-fault on every
    allocation); the result is one of them.
    """
    s = np.ascontiguousarray(cov.transpose(1, 2, 0))  # (D, D, C)
    d = s.shape[0]
    c, n = weights.shape
    ws = {} if scratch is None else scratch
    if ws.get("out") is None or ws["out"].shape != (d, d, n):
        ws.update(out=np.empty((d, d, n)), wp=np.empty((3, c, 3, n)), right=np.empty((c, 3, 3, n)))
    out = np.matmul(s.reshape(d * d, c), weights, out=ws["out"].reshape(d * d, n)).reshape(d, d, n)  # Σ_ℓ w_ℓ C_ℓ
    if p is None:
        return out
    e, r = slice(0, start), slice(start, d)
    wp = np.multiply(p.transpose(1, 2, 0, 3), weights[None, :, None, :], out=ws["wp"])  # (w P)[a, b] at [b, ℓ, a, n]
    if start and np.any(s[e, r]):
        out[e, r] = (s[e, r].reshape(start, 3 * c) @ wp.reshape(3 * c, 3 * n)).reshape(start, 3, n)
        out[r, e] = out[e, r].transpose(1, 0, 2)  # (C_ER Pᵀ)_ia = Σ_b C_ib P_ab: one product over rows (b, ℓ)
    else:
        out[e, r] = 0.0
        out[r, e] = 0.0
    right = np.matmul(cov[:, None, r, r], p.transpose(2, 0, 1, 3), out=ws["right"])  # C_RR P_ℓᵀ at [ℓ, a', b, n]
    for a in range(3):  # Σ_ℓ Σ_b (w P)_ab (C_RR Pᵀ)_ba', symmetric
        for b in range(a + 1):
            out[start + a, start + b] = out[start + b, start + a] = np.einsum("bcn,cbn->n", wp[:, :, a], right[:, b])
    return out


def _mean_quaternion_plan(bases: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """What :func:`mean_quaternion` needs of the bases μ_ℓ (C, 4) alone: the matrix (4 C, 4) of q ↦ μ_ℓ ⊗ q*
    (rows: entry i, then ℓ), [μ_ℓ | E_ℓ] (4, 4 C) and the signs sign(μ_ℓ · μ_k) (C, C)."""
    c = bases.shape[0]
    left = quaternion_product(bases[:, None, :], quaternion_conjugate(np.eye(4))[None])  # (C, j, i)
    left = np.ascontiguousarray(left.transpose(2, 0, 1).reshape(4 * c, 4))
    combine = np.hstack([bases.T, tangent_basis(bases).transpose(1, 2, 0).reshape(4, 3 * c)])
    return left, combine, np.where(bases @ bases.T < 0, -1.0, 1.0)


def mean_quaternion(h: np.ndarray, bases: np.ndarray, offset: np.ndarray, max_iter: int = 30,
                    tol: float = 1e-13, plan: tuple | None = None) -> np.ndarray:
    """The GMR's mean quaternion ŷ (N, 4): the solution of Σ_ℓ h_ℓ ξ_ℓ = 0, ξ_ℓ = Log_ŷ(μ_ℓ) + P_ℓ g_ℓ, in T_ŷ.

    h (C, N) weights, bases μ_ℓ (C, 4), offsets g_ℓ (C, N, 3) (rotation vectors at μ_ℓ). Newton's method from the
    chordal mean: F = Σ_ℓ h_ℓ ξ_ℓ is evaluated at most ``max_iter`` times; when it is below ``tol`` rad at every
    point the iteration stops (the plain step ŷ ← Exp(F) ⊗ ŷ would move ŷ by less), otherwise ŷ ← Exp(−J⁻¹ F) ⊗ ŷ
    (:func:`_newton_step`: quadratic convergence to the same fixed point, where the plain step converges linearly,
    about 50× per step on the Baxter data). ``max_iter=1`` is one Newton step from the start, unchecked: the
    one-step mean of docs/pose.md ("Cost"), within 2e-6 rad of the converged one on the Baxter data.
    Each evaluation works on S³'s embedding in R⁴, where every term is a product with the fixed μ_ℓ and
    E_ℓ = E(μ_ℓ) (:func:`gmrgp.manifolds.tangent_basis`): μ_ℓ ⊗ ŷ* = (μ_ℓ · ŷ, −E_ℓᵀ ŷ) is one product for all ℓ;
    with s_ℓ = sign(μ_ℓ · ŷ), c_ℓ = |μ_ℓ · ŷ| = cos θ_ℓ, Log_ŷ(μ_ℓ) = 2 (θ_ℓ / sin θ_ℓ) E(ŷ)ᵀ s_ℓ μ_ℓ and
    P_ℓ g_ℓ = E(ŷ)ᵀ s_ℓ (E_ℓ g_ℓ − μ_ℓ (E_ℓᵀ ŷ) · g_ℓ / (1 + c_ℓ)) (the sphere's transport; E(ŷ)ᵀ ŷ = 0), so
    Σ_ℓ h_ℓ ξ_ℓ = E(ŷ)ᵀ U = vec(U ⊗ ŷ*), U = Σ_ℓ h_ℓ [(2 s_ℓ θ_ℓ / sin θ_ℓ − (E_ℓᵀ ŷ) · g_ℓ / (1 + c_ℓ)) μ_ℓ
    + s_ℓ E_ℓ g_ℓ]: two products with (4 C, N) arrays per evaluation, the tangent-space formulas to rounding. The
    start, the chordal mean of the first-order conditional quaternions μ_ℓ + E_ℓ g_ℓ / 2 with the signs of the most
    responsible one's base, only sets how many steps are taken. ``plan``: what depends on the bases alone (computed
    when None; :class:`PoseGMR` keeps it).
    """
    c, n = h.shape
    g = np.ascontiguousarray(offset.transpose(2, 0, 1))  # entry-first (3, C, N)
    left, combine, signs = _mean_quaternion_plan(bases) if plan is None else plan
    z = np.empty((4 * c, n))  # the weights of U: [coefficient of μ_ℓ (C) | s_ℓ h_ℓ g_ℓ (3 C)]
    zg = z[c:].reshape(3, c, n)
    hs = h * signs[:, np.argmax(h, axis=0)]  # signs of the most responsible component's base
    z[:c] = hs
    np.multiply(g, 0.5 * hs, out=zg)
    mean_q = combine @ z  # (4, N)
    mean_q /= np.sqrt(np.sum(mean_q * mean_q, axis=0))
    r, prod = np.empty((4, c, n)), np.empty((3, c, n))  # reused by every step
    for _ in range(max_iter):
        np.matmul(left, mean_q, out=r.reshape(4 * c, n))  # (μ_ℓ · ŷ, −E_ℓᵀ ŷ)
        cm = r[0]
        s = np.where(cm < 0, -1.0, 1.0)
        cos = np.minimum(cm * s, 1.0)
        sin2 = (1.0 - cos) * (1.0 + cos)
        ratio = np.divide(np.arccos(cos), np.sqrt(sin2), out=np.ones_like(cos), where=sin2 > 1e-16)  # θ / sin θ
        hs = h * s
        dot = np.sum(np.multiply(r[1:], g, out=prod), axis=0)  # −(E_ℓᵀ ŷ) · g_ℓ
        z[:c] = 2.0 * hs * ratio + h * dot / (1.0 + cos)
        np.multiply(g, hs, out=zg)
        u = combine @ z
        step = _vec_times_conjugate(u, mean_q)  # F = Σ_ℓ h_ℓ ξ_ℓ = E(ŷ)ᵀ U = vec(U ⊗ ŷ*), (3, N)
        if np.abs(step).max() < tol:  # converged: the plain step F would move ŷ by less than tol
            break
        mean_q = exp_columns(_newton_step(step, u, mean_q, h, r, g, s, cos, ratio, sin2, dot), mean_q)
    return np.ascontiguousarray(mean_q.T)


def _newton_step(grad: np.ndarray, u: np.ndarray, q: np.ndarray, h: np.ndarray, r: np.ndarray, g: np.ndarray,
                 s: np.ndarray, cos: np.ndarray, ratio: np.ndarray, sin2: np.ndarray, dot: np.ndarray) -> np.ndarray:
    """−J⁻¹ F: Newton's step on F(ŷ) = Σ_ℓ h_ℓ ξ_ℓ = E(ŷ)ᵀ U(ŷ) (``grad`` (3, N)), J = dF/dε for ŷ ← Exp(ε) ⊗ ŷ.

    With dŷ = E(ŷ) ε / 2, 2 J = −(ŷ · U) I − [F]× + Σ_ℓ h_ℓ a_ℓ t_ℓᵀ, a_ℓ = vec(μ_ℓ ⊗ ŷ*),
    t_ℓ = α_ℓ a_ℓ − (c_ℓ g_ℓ − a_ℓ × g_ℓ) / (1 + |c_ℓ|), c_ℓ = μ_ℓ · ŷ,
    α_ℓ = −2 (1 − θ_ℓ cot θ_ℓ) / sin² θ_ℓ + s_ℓ (E_ℓᵀ ŷ) · g_ℓ / (1 + |c_ℓ|)²: the derivatives of U's coefficients
    of μ_ℓ. With g = 0 and one component, −J is the Hessian nnᵀ + θ cot θ (I − nnᵀ) of d²/2 on S³. The step changes
    how fast the iteration converges (quadratically, against linearly for the plain step ε = F), never its fixed
    point F = 0. Where J is poorly conditioned, the plain step is kept."""
    c, a = r[0], r[1:]  # μ_ℓ · ŷ (signed), a_ℓ (3, C, N)
    curv = np.divide(1.0 - cos * ratio, sin2, out=np.full_like(cos, 1.0 / 3.0), where=sin2 > 1e-6)
    den = 1.0 / (1.0 + cos)
    hden = h * den
    beta = h * (-2.0 * curv - s * dot * den * den)  # h_ℓ α_ℓ (dot = −(E_ℓᵀ ŷ) · g_ℓ)
    t = c * g  # h_ℓ t_ℓ, (3, C, N)
    t[0] -= a[1] * g[2] - a[2] * g[1]  # − a × g
    t[1] -= a[2] * g[0] - a[0] * g[2]
    t[2] -= a[0] * g[1] - a[1] * g[0]
    t *= -hden
    t += beta * a
    j = np.einsum("icn,jcn->ijn", a, t)  # Σ_ℓ h_ℓ a_ℓ t_ℓᵀ, (3, 3, N)
    diag = -np.sum(u * q, axis=0)
    f0, f1, f2 = grad
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = j
    m00 += diag
    m11 += diag
    m22 += diag
    m01 += f2  # − [F]×
    m02 -= f1
    m10 -= f2
    m12 += f0
    m20 += f1
    m21 -= f0
    c00, c01, c02 = m11 * m22 - m12 * m21, m02 * m21 - m01 * m22, m01 * m12 - m02 * m11  # adjugate rows
    c10, c11, c12 = m12 * m20 - m10 * m22, m00 * m22 - m02 * m20, m02 * m10 - m00 * m12
    c20, c21, c22 = m10 * m21 - m11 * m20, m01 * m20 - m00 * m21, m00 * m11 - m01 * m10
    det = m00 * c00 + m01 * c10 + m02 * c20  # det(2 J)
    out = np.stack([c00 * f0 + c01 * f1 + c02 * f2, c10 * f0 + c11 * f1 + c12 * f2, c20 * f0 + c21 * f1 + c22 * f2])
    good = np.abs(det) > 1e-3 * np.abs(diag) ** 3  # |det 2J| against its scale |ŷ · U|³
    np.divide(out, det * -0.5, out=out, where=good)  # −J⁻¹ F = −2 (2J)⁻¹ F
    return np.where(good, out, grad)


def _vec_times_conjugate(u: np.ndarray, q: np.ndarray) -> np.ndarray:
    """The vector part of u ⊗ q* for entry-first quaternions (4, N): u_v q_w − u_w q_v − u_v × q_v, (3, N)."""
    uw, ux, uy, uz = u
    qw, qx, qy, qz = q
    return np.stack([ux * qw - uw * qx - (uy * qz - uz * qy),
                     uy * qw - uw * qy - (uz * qx - ux * qz),
                     uz * qw - uw * qz - (ux * qy - uy * qx)])


def exp_coefficients(step: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """cos(|u|/2) and sin(|u|/2)/|u| (N,) of entry-first rotation vectors u (3, N): Exp(u) = (cos, sin/|u| · u)."""
    theta = np.sqrt(np.sum(step * step, axis=0))
    return np.cos(0.5 * theta), np.divide(np.sin(0.5 * theta), theta, out=np.full_like(theta, 0.5), where=theta > 0)


def exp_columns(step: np.ndarray, q: np.ndarray, coefficients: tuple | None = None) -> np.ndarray:
    """:func:`gmrgp.manifolds.exp_map` for entry-first rotation vectors (3, N) and quaternions (4, N):
    cos(|u|/2) q + sin(|u|/2)/|u| (0, u) ⊗ q, with (0, u) ⊗ q = (−u · q_v, q_w u + u × q_v).
    ``coefficients``: :func:`exp_coefficients` of ``step`` when the caller has them."""
    cos, half = exp_coefficients(step) if coefficients is None else coefficients
    ux, uy, uz = step
    qw, qx, qy, qz = q
    tangent = np.stack([-(ux * qx + uy * qy + uz * qz), qw * ux + uy * qz - uz * qy, qw * uy + uz * qx - ux * qz,
                        qw * uz + ux * qy - uy * qx])
    return cos * q + half * tangent


class PoseGMR:
    """Gaussian mixture regression of the pose on the inputs of a :class:`PoseGMM` (Calinon 2020, Section IV).

    Parameters
    ----------
    gmm : PoseGMM
        Fitted; its first ``gmm.n_inputs`` columns are the inputs.
    max_iter : int
        Evaluations of the mean quaternion's equation in its Newton iteration (default 30; three reach 1e-13 rad on
        the Baxter data). 1: one Newton step from the chordal start, without the check (faster, within 2e-6 rad of
        the converged mean on the Baxter data, docs/pose.md "Cost").
    tol : float
        The iteration stops when Σ_ℓ h_ℓ ξ_ℓ is below ``tol`` rad at every input (default 1e-13).

    Attributes
    ----------
    gmr : GMR
        The Euclidean GMR of the tangent-coordinate mixture: h_ℓ(x), the components' conditional means in their own
        tangent spaces, Σ̂_ℓ (``conditional_covariances_``) (built on first use).
    """

    def __init__(self, gmm: PoseGMM, max_iter: int = 30, tol: float = 1e-13):
        if not isinstance(gmm, PoseGMM):
            raise TypeError(f"gmm must be a PoseGMM, got {type(gmm).__name__}")
        gmm.check_fitted()
        self.gmm = gmm
        self.max_iter = _checks.integer(max_iter, "max_iter", minimum=1)
        self.tol = _checks.real(tol, "tol", low=0.0, low_open=True)

    @cached_property
    def gmr(self) -> GMR:
        """The Euclidean GMR of the tangent-coordinate mixture (built on first use)."""
        return GMR(self.gmm.mixture_, self.gmm.n_inputs)

    n_components = forwarded("gmm.n_components", "Number of components of the mixture.")
    n_inputs = forwarded("gmm.n_inputs", "Number of input dimensions.")
    orientation = forwarded("gmm.orientation", "Whether the output ends with a unit quaternion.")

    @property
    def n_euclidean_outputs(self) -> int:
        """Number of Euclidean output columns (before the quaternion)."""
        return self.gmm.n_euclidean - self.n_inputs

    @property
    def n_outputs(self) -> int:
        """Columns of a predicted mean (a quaternion counts 4)."""
        return self.n_euclidean_outputs + (4 if self.orientation else 0)

    n_tangent = forwarded("gmr.n_outputs", "Dimension of the output's tangent space (a quaternion counts 3).")

    def _inputs(self, x: ArrayLike, name: str = "x") -> np.ndarray:
        return as_points(float_array(x, name), name, self.n_inputs, "input dimensions")

    def terms(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray]:
        """For checked inputs x (N, n_inputs): h (C, N), the mean pose ŷ (N, n_outputs), the transports P_ℓ from the
        components' base quaternions to ŷ (C, N, 3, 3) (None without orientation) and the component means ξ_ℓ in
        T_ŷ minus their weighted mean (C, N, n_tangent)."""
        h, comp, mean_e, mean_q, rel = self._solve(x)
        ne = self.n_euclidean_outputs
        if mean_q is None:
            return h, mean_e, None, comp - mean_e
        rel = np.moveaxis(rel, 0, -1)
        xi = log_relative(rel) + transport_relative(comp[:, :, ne:], rel)  # ξ_ℓ at the solution
        xi -= np.einsum("cn,cni->ni", h, xi)  # the residual of the iteration (below tol)
        dev = np.concatenate([comp[:, :, :ne] - mean_e, xi], axis=-1)
        return h, np.hstack([mean_e, continuous(mean_q)]), transport_matrix_relative(rel), dev

    def prior_terms(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """h (C, N), the mean pose (N, n_outputs; the quaternions' signs as iterated: the GMR-based GP makes them
        continuous after its retraction) and the transports entry-first, P_ℓ[a, b] at [a, b, ℓ, n] (3, 3, C, N)
        (None without orientation): :meth:`terms` as the GMR-based GP needs them."""
        h, comp, mean_e, mean_q, rel = self._solve(x)
        if mean_q is None:
            return h, mean_e, None
        return h, np.hstack([mean_e, mean_q]), transport_matrix_entries(rel)

    def _solve(self, x: np.ndarray):
        """h (C, N), the component means (C, N, D) in their tangent spaces, the Euclidean mean (N, n_euclidean), the
        mean quaternion (N, 4) (signs as iterated) and the relative quaternions canonical(μ_ℓ ⊗ ŷ*) (C, N, 4) (None,
        None without orientation)."""
        h = self.gmr.responsibilities(x).T  # (C, N), eq. 3
        comp = self.gmr.component_means(x).transpose(1, 0, 2)  # (C, N, D), each in its component's tangent space
        ne = self.n_euclidean_outputs
        mean_e = np.einsum("cn,cnd->nd", h, comp[:, :, :ne])  # eq. 2
        if not self.orientation:
            return h, comp, mean_e, None, None
        mean_q = mean_quaternion(h, self.gmm.orientations_, comp[:, :, ne:], self.max_iter, self.tol, self._plan)
        c = self.n_components
        rel = (self._plan[0] @ mean_q.T).reshape(4, c, -1)  # μ_ℓ ⊗ ŷ*, entry-first (4, C, N): linear in ŷ
        rel *= np.where(rel[0] < 0, -1.0, 1.0)  # canonical
        return h, comp, mean_e, mean_q, rel

    @cached_property
    def _plan(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The bases' constants of :func:`mean_quaternion`; its first, q ↦ μ_ℓ ⊗ q* (4 C, 4), gives every relative
        quaternion in one product."""
        return _mean_quaternion_plan(self.gmm.orientations_)

    def predict(self, x: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Mean pose and tangent covariance.

        Parameters
        ----------
        x : array-like, shape (n_points, n_inputs)
            The inputs (e.g. times, one column).

        Returns
        -------
        mean : ndarray, shape (n_points, n_outputs)
            [Euclidean mean, quaternion (w, x, y, z)] (continuous signs, the first with w >= 0).
        cov : ndarray, shape (n_points, n_tangent, n_tangent)
            Σ_ℓ h_ℓ (A_ℓ Σ̂_ℓ A_ℓᵀ + ξ_ℓ ξ_ℓᵀ) in the tangent space at the mean (law of total covariance).
        """
        if not self.orientation:
            return self.gmr.predict(x)
        h, mean, p, dev = self.terms(self._inputs(x))
        pt = np.ascontiguousarray(p.transpose(2, 3, 0, 1))  # (3, 3, C, N)
        cov = transported_sum(h, self.gmr.conditional_covariances_, pt, self.n_euclidean_outputs)  # (D, D, N)
        hd = (h[:, :, None] * dev).transpose(2, 0, 1)  # (D, C, N)
        dv = dev.transpose(2, 0, 1)
        for i in range(cov.shape[0]):  # Σ_ℓ h_ℓ ξ_ℓ ξ_ℓᵀ, entry rows (short axis)
            cov[i] += np.einsum("cn,dcn->dn", hd[i], dv)
        return mean, np.ascontiguousarray(cov.transpose(2, 0, 1))

    def __repr__(self) -> str:
        return f"PoseGMR(n_components={self.n_components}, orientation={self.orientation})"


# ---------------------------------------------------------------------------------------------- GMR-based GP
