"""Unit quaternions as points of S³: products, exp/log maps at a base point, parallel transport, the double cover.

Small pure functions, vectorised over leading axes (``q`` of shape (..., 4), tangent vectors of shape (..., 3)), in
the spirit of pbdlib and geomstats; the pose models of :mod:`gmrgp.pose` and anyone else (task-parameterised
models, a controller) build on them.

Conventions (stated once, used everywhere in gmrgp):

- A quaternion is stored **(w, x, y, z)**, scalar first (:data:`CONVENTION`), as in the Baxter data.
- q and −q are one orientation (the double cover of SO(3) by S³). Every function here is invariant to the sign of
  its quaternion arguments, except :func:`quaternion_product` and :func:`canonical` / :func:`continuous`, which
  choose a sign.
- Tangent vectors are **rotation vectors in world (spatial) coordinates** at the base point: ``exp_map(u, base)``
  is the rotation by |u| radians about u/|u| applied after ``base``, i.e. ``Exp(u) ⊗ base``. They are the
  coordinates of S³'s tangent space T_base S³ in the orthonormal basis E_i(base) = (0, e_i) ⊗ base, times 2: the
  geodesic distance on S³ is half the rotation angle, so a covariance of rotation vectors (rad²) is 4 times the
  covariance of S³ tangent coordinates. The geometry is that of the round sphere (Calinon, "Gaussians on Riemannian
  manifolds", RAM 2020): :func:`log_map` / :func:`exp_map` are its Riemannian log and exp, and
  :func:`transport_matrix` its Levi-Civita parallel transport along the shortest geodesic.
- Rotating the world by r (q ↦ r ⊗ q for every quaternion) maps every tangent vector u to R(r) u and every
  transport matrix P to R P Rᵀ: the functions are equivariant.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

__all__ = [
    "CONVENTION",
    "UNIT_ATOL",
    "canonical",
    "check_unit_quaternions",
    "continuous",
    "exp_map",
    "frechet_mean",
    "geodesic_angle",
    "log_map",
    "log_relative",
    "matrix_from_quaternion",
    "quaternion_conjugate",
    "quaternion_from_matrix",
    "quaternion_mean",
    "quaternion_product",
    "tangent_basis",
    "transport",
    "transport_matrix",
    "transport_matrix_entries",
    "transport_matrix_relative",
    "transport_relative",
]

#: storage order of a quaternion's four numbers
CONVENTION = "wxyz"
#: largest | |q| − 1 | accepted as a unit quaternion (recorded data is normalised to about 1e-6)
UNIT_ATOL = 1e-4


def check_unit_quaternions(q: ArrayLike, name: str, atol: float = UNIT_ATOL) -> np.ndarray:
    """``q`` (..., 4) as a float array normalised to unit length, or ValueError naming ``name``.

    A quaternion whose norm differs from 1 by more than ``atol`` (a non-unit quaternion, a zero row) is refused,
    not silently normalised: it is a sign of a wrong column order or of data that are not orientations.
    """
    arr = np.asarray(q, dtype=float)
    if arr.ndim == 0 or arr.shape[-1] != 4:
        raise ValueError(f"{name} must hold quaternions (w, x, y, z) in its last axis of length 4, got shape "
                         f"{arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} contains non-finite value(s) (NaN or inf)")
    norm = np.linalg.norm(arr, axis=-1)
    bad = np.abs(norm - 1.0) > atol
    if bad.any():
        idx = np.unravel_index(int(np.argmax(bad)), bad.shape)
        raise ValueError(f"{name} holds non-unit quaternion(s): {int(bad.sum())} with | |q| - 1 | > {atol:g}, e.g. "
                         f"{name}[{', '.join(map(str, idx))}] has norm {norm[idx]:.6g} (quaternions are (w, x, y, z), "
                         "unit length)")
    return arr / norm[..., None]


def quaternion_product(q1: ArrayLike, q2: ArrayLike) -> np.ndarray:
    """Hamilton product q1 ⊗ q2 of (w, x, y, z) quaternions, broadcast over leading axes: shape (..., 4)."""
    a, b = np.asarray(q1, dtype=float), np.asarray(q2, dtype=float)
    a0, a1, a2, a3 = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    b0, b1, b2, b3 = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a0 * b0 - a1 * b1 - a2 * b2 - a3 * b3  # w₁w₂ − v₁·v₂
    out[..., 1] = a0 * b1 + a1 * b0 + a2 * b3 - a3 * b2  # w₁v₂ + w₂v₁ + v₁ × v₂
    out[..., 2] = a0 * b2 - a1 * b3 + a2 * b0 + a3 * b1
    out[..., 3] = a0 * b3 + a1 * b2 - a2 * b1 + a3 * b0
    return out


def quaternion_conjugate(q: ArrayLike) -> np.ndarray:
    """q* = (w, −x, −y, −z): the inverse of a unit quaternion."""
    out = np.array(q, dtype=float)
    out[..., 1:] *= -1.0
    return out


def canonical(q: ArrayLike) -> np.ndarray:
    """q with the sign that makes w >= 0 (rows with w = 0 unchanged): one representative of ±q."""
    arr = np.asarray(q, dtype=float)
    return np.where(arr[..., :1] < 0, -arr, arr)


def continuous(q: ArrayLike) -> np.ndarray:
    """A trajectory (n, 4) with signs chosen so that consecutive rows have q_i · q_{i-1} >= 0, the first canonical.

    The rotations are unchanged; only the representative of ±q flips (for plotting, or for a Euclidean baseline).
    """
    arr = canonical(np.asarray(q, dtype=float))
    if arr.ndim != 2 or arr.shape[0] < 2:
        return arr
    flips = np.sum(arr[1:] * arr[:-1], axis=-1) < 0
    sign = np.concatenate([[1.0], np.where(np.cumsum(flips) % 2 == 1, -1.0, 1.0)])
    return arr * sign[:, None]


def exp_map(u: ArrayLike, base: ArrayLike) -> np.ndarray:
    """The point Exp(u) ⊗ base of S³ reached from ``base`` (..., 4) along the rotation vector u (..., 3), rad.

    Exp(u) = (cos(|u|/2), sin(|u|/2) u/|u|), without a branch at u = 0 (``np.sinc``).
    """
    u = np.asarray(u, dtype=float)
    theta = np.linalg.norm(u, axis=-1, keepdims=True)
    step = np.concatenate([np.cos(0.5 * theta), 0.5 * np.sinc(theta / (2.0 * np.pi)) * u], axis=-1)
    return quaternion_product(step, base)


def log_map(q: ArrayLike, base: ArrayLike) -> np.ndarray:
    """The rotation vector u (..., 3), |u| <= π, with exp_map(u, base) = ±q: the Riemannian log of S³ at ``base``.

    Invariant to the signs of q and base (the shorter of the two geodesics to ±q is taken).
    """
    return log_relative(canonical(quaternion_product(q, quaternion_conjugate(base))))  # q ⊗ base*


def log_relative(rel: np.ndarray) -> np.ndarray:
    """The rotation vector (..., 3) of relative quaternions ``rel`` (..., 4) with w >= 0 (:func:`canonical`):
    2 atan2(|v|, w) v / |v| (for callers that have q ⊗ base*)."""
    w, v = rel[..., :1], rel[..., 1:]
    s = np.linalg.norm(v, axis=-1, keepdims=True)
    small = s < 1e-8
    factor = np.where(small, 2.0 / np.where(w > 0, w, 1.0), 2.0 * np.arctan2(s, w) / np.where(small, 1.0, s))
    return factor * v


def geodesic_angle(q1: ArrayLike, q2: ArrayLike) -> np.ndarray:
    """Rotation angle (rad, in [0, π]) between the orientations q1 and q2: |log_map(q1, q2)|."""
    return np.linalg.norm(log_map(q1, q2), axis=-1)


def tangent_basis(q: ArrayLike) -> np.ndarray:
    """The orthonormal basis E_i(q) = (0, e_i) ⊗ q of T_q S³ as columns, shape (..., 4, 3).

    (0, e) ⊗ (w, v) = (−e·v, w e + e × v): the first row is −vᵀ, the block below w I − [v]×. A rotation vector u at
    q is the S³ tangent vector E(q) u / 2.
    """
    q = np.asarray(q, dtype=float)
    w, v = q[..., 0], q[..., 1:]
    out = np.empty(q.shape[:-1] + (4, 3))
    out[..., 0, :] = -v
    out[..., 1:, :] = w[..., None, None] * np.eye(3)
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    out[..., 1, 1] += z  # −[v]× = [[0, z, −y], [−z, 0, x], [y, −x, 0]]
    out[..., 1, 2] -= y
    out[..., 2, 0] -= z
    out[..., 2, 2] += x
    out[..., 3, 0] += y
    out[..., 3, 1] -= x
    return out


def transport_matrix(base_from: ArrayLike, base_to: ArrayLike) -> np.ndarray:
    """Levi-Civita parallel transport on S³ from ``base_from`` to ``base_to`` along the shortest geodesic, as the
    matrix (..., 3, 3) acting on rotation vectors: u_to = P u_from.

    On the unit sphere, with c = q₀ · q₁ >= 0 (base_to's sign flipped into base_from's hemisphere), a tangent vector
    v at q₀ moves to v − (q₀ + q₁)(q₁ · v)/(1 + c). In the bases E(q) of :func:`tangent_basis` this is
    P = E(q₁)ᵀ E(q₀) − (E(q₁)ᵀ q₀)(q₁ᵀ E(q₀))/(1 + c) = r_w I − [r_v]× + r_v r_vᵀ/(1 + r_w) with r = q₀ ⊗ q₁*
    (r_w = c): the rotation by minus the S³ angle between the bases (half the rotation between the orientations)
    about r_v. P(q, q) = I; P(q₁, q₀) = P(q₀, q₁)ᵀ.
    """
    return transport_matrix_relative(canonical(quaternion_product(base_from, quaternion_conjugate(base_to))))


def transport_matrix_relative(r: np.ndarray) -> np.ndarray:
    """:func:`transport_matrix` given the relative quaternions r = canonical(q₀ ⊗ q₁*) (..., 4)."""
    return np.moveaxis(transport_matrix_entries(np.moveaxis(r, -1, 0)), (0, 1), (-2, -1))


def transport_matrix_entries(r: np.ndarray) -> np.ndarray:
    """:func:`transport_matrix_relative` entry-first: relative quaternions r (4, ...) → matrices (3, 3, ...)
    (for callers that hold many points on their last axes)."""
    w, v = r[0], r[1:]
    out = v[:, None] * (v[None, :] / (1.0 + w))
    out[0, 0] += w
    out[1, 1] += w
    out[2, 2] += w
    x, y, z = v[0], v[1], v[2]  # − [v]× = [[0, z, −y], [−z, 0, x], [y, −x, 0]]
    out[0, 1] += z
    out[0, 2] -= y
    out[1, 0] -= z
    out[1, 2] += x
    out[2, 0] += y
    out[2, 1] -= x
    return out


def transport(u: ArrayLike, base_from: ArrayLike, base_to: ArrayLike) -> np.ndarray:
    """Rotation vectors u (..., 3) at ``base_from`` parallel-transported to ``base_to`` (:func:`transport_matrix`):
    r_w u − r_v × u + r_v (r_v · u)/(1 + r_w), r = q₀ ⊗ q₁*."""
    r = canonical(quaternion_product(base_from, quaternion_conjugate(base_to)))
    return transport_relative(np.asarray(u, dtype=float), r)


def transport_relative(u: np.ndarray, r: np.ndarray) -> np.ndarray:
    """:func:`transport` given the relative quaternion r = canonical(q₀ ⊗ q₁*) (..., 4) (for callers that have it)."""
    w, v = r[..., :1], r[..., 1:]
    return w * u - np.cross(v, u) + v * (np.sum(v * u, axis=-1, keepdims=True) / (1.0 + w))


def quaternion_mean(q: ArrayLike, weights: ArrayLike | None = None) -> np.ndarray:
    """The chordal (eigenvector) mean of quaternions (n, 4): the unit eigenvector of Σ_i w_i q_i q_iᵀ with the
    largest eigenvalue, canonical sign. Exactly invariant to the sign of every q_i; a starting point of
    :func:`frechet_mean`."""
    q = np.asarray(q, dtype=float)
    w = np.ones(q.shape[0]) if weights is None else np.asarray(weights, dtype=float)
    m = np.einsum("n,ni,nj->ij", w, q, q)
    vecs = np.linalg.eigh(0.5 * (m + m.T))[1]
    return canonical(vecs[:, -1])


def frechet_mean(q: ArrayLike, weights: ArrayLike | None = None, start: ArrayLike | None = None,
                 max_iter: int = 50, tol: float = 1e-13) -> np.ndarray:
    """Weighted Fréchet (Karcher) mean of quaternions (n, 4) on S³, canonical sign.

    Gauss-Newton on the manifold (Calinon 2020, eq. 7): μ ← exp_μ(Σ_i w_i log_μ(q_i) / Σ_i w_i), from ``start``
    (default :func:`quaternion_mean`), until the step is below ``tol`` rad.
    """
    q = np.asarray(q, dtype=float)
    w = np.ones(q.shape[0]) if weights is None else np.asarray(weights, dtype=float)
    w = w / w.sum()
    mu = quaternion_mean(q, w) if start is None else np.asarray(start, dtype=float)
    for _ in range(max_iter):
        step = w @ log_map(q, mu)
        mu = exp_map(step, mu)
        if np.linalg.norm(step) < tol:
            break
    return canonical(mu)


def matrix_from_quaternion(q: ArrayLike) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of unit quaternions (..., 4) (w, x, y, z)."""
    q = np.asarray(q, dtype=float)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    out = np.empty(q.shape[:-1] + (3, 3))
    out[..., 0, 0] = 1 - 2 * (y * y + z * z)
    out[..., 0, 1] = 2 * (x * y - w * z)
    out[..., 0, 2] = 2 * (x * z + w * y)
    out[..., 1, 0] = 2 * (x * y + w * z)
    out[..., 1, 1] = 1 - 2 * (x * x + z * z)
    out[..., 1, 2] = 2 * (y * z - w * x)
    out[..., 2, 0] = 2 * (x * z - w * y)
    out[..., 2, 1] = 2 * (y * z + w * x)
    out[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return out


def quaternion_from_matrix(rot: ArrayLike) -> np.ndarray:
    """Unit quaternions (..., 4) (w, x, y, z), canonical sign, of rotation matrices (..., 3, 3).

    The eigenvector of the symmetric 4 × 4 matrix of Bar-Itzhack (2000): robust for every angle, including π.
    """
    r = np.asarray(rot, dtype=float)
    k = np.empty(r.shape[:-2] + (4, 4))
    k[..., 0, 0] = r[..., 0, 0] + r[..., 1, 1] + r[..., 2, 2]
    k[..., 1, 1] = r[..., 0, 0] - r[..., 1, 1] - r[..., 2, 2]
    k[..., 2, 2] = -r[..., 0, 0] + r[..., 1, 1] - r[..., 2, 2]
    k[..., 3, 3] = -r[..., 0, 0] - r[..., 1, 1] + r[..., 2, 2]
    k[..., 0, 1] = k[..., 1, 0] = r[..., 2, 1] - r[..., 1, 2]
    k[..., 0, 2] = k[..., 2, 0] = r[..., 0, 2] - r[..., 2, 0]
    k[..., 0, 3] = k[..., 3, 0] = r[..., 1, 0] - r[..., 0, 1]
    k[..., 1, 2] = k[..., 2, 1] = r[..., 0, 1] + r[..., 1, 0]
    k[..., 1, 3] = k[..., 3, 1] = r[..., 0, 2] + r[..., 2, 0]
    k[..., 2, 3] = k[..., 3, 2] = r[..., 1, 2] + r[..., 2, 1]
    vecs = np.linalg.eigh(k / 3.0)[1]
    return canonical(vecs[..., :, -1])
