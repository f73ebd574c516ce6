"""Rotation matrices and unit quaternions (w, x, y, z), vectorised over any leading axes: the layer's one converter
each way (the pose plans' files, the plant's geoms and the pose demonstrations use them)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["quaternion_from_rotation", "rotation_from_quaternion"]


def quaternion_from_rotation(rotation: ArrayLike) -> np.ndarray:
    """Unit quaternions (..., 4) (w, x, y, z), w >= 0, of rotation matrices (..., 3, 3).

    Eigen's (and so Pinocchio's ``pin.Quaternion(R)``) branches and operations, vectorised: from the trace when it
    is positive, else from the largest diagonal entry; the same numbers to the last bit, with the sign of the double
    cover chosen so that w >= 0.
    """
    r = np.asarray(rotation, dtype=float)
    if r.shape[-2:] != (3, 3):
        raise ValueError(f"rotation has shape {r.shape}, expected (..., 3, 3)")
    R = r.reshape(-1, 3, 3)
    q = np.empty((len(R), 4))  # (w, x, y, z)
    trace = (R[:, 1, 1] + R[:, 2, 2]) + R[:, 0, 0]  # Eigen's (vectorised) order of the sum
    pos = trace > 0.0
    if pos.any():
        m = R[pos]
        t = np.sqrt(trace[pos] + 1.0)
        q[pos, 0] = 0.5 * t
        t = 0.5 / t
        q[pos, 1] = (m[:, 2, 1] - m[:, 1, 2]) * t
        q[pos, 2] = (m[:, 0, 2] - m[:, 2, 0]) * t
        q[pos, 3] = (m[:, 1, 0] - m[:, 0, 1]) * t
    d = R[:, [0, 1, 2], [0, 1, 2]]
    pivot = np.where(d[:, 1] > d[:, 0], 1, 0)
    pivot = np.where(d[:, 2] > d[np.arange(len(R)), pivot], 2, pivot)
    for i in range(3):  # the largest diagonal entry's axis i, then j, k cyclic
        sel = ~pos & (pivot == i)
        if not sel.any():
            continue
        j, k, m = (i + 1) % 3, (i + 2) % 3, R[sel]
        t = np.sqrt(m[:, i, i] - m[:, j, j] - m[:, k, k] + 1.0)
        q[sel, 1 + i] = 0.5 * t
        t = 0.5 / t
        q[sel, 0] = (m[:, k, j] - m[:, j, k]) * t
        q[sel, 1 + j] = (m[:, j, i] + m[:, i, j]) * t
        q[sel, 1 + k] = (m[:, k, i] + m[:, i, k]) * t
    q[q[:, 0] < 0] *= -1.0
    return q.reshape(r.shape[:-2] + (4,))


def rotation_from_quaternion(quaternion: ArrayLike) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of quaternions (..., 4) (w, x, y, z), normalised first (Eigen's
    ``normalized().toRotationMatrix()``, vectorised)."""
    q = np.asarray(quaternion, dtype=float)
    if q.shape[-1:] != (4,):
        raise ValueError(f"quaternion has shape {q.shape}, expected (..., 4)")
    w, x, y, z = np.moveaxis(q, -1, 0)
    norm = np.sqrt((x * x + z * z) + (y * y + w * w))  # Eigen's order of the sum (coefficients x, y, z, w)
    w, x, y, z = w / norm, x / norm, y / norm, z / norm
    tx, ty, tz = 2.0 * x, 2.0 * y, 2.0 * z  # Eigen's toRotationMatrix
    twx, twy, twz, txx, txy, txz, tyy, tyz, tzz = tx * w, ty * w, tz * w, tx * x, ty * x, tz * x, ty * y, tz * y, tz * z
    out = np.empty(q.shape[:-1] + (3, 3))
    out[..., 0, 0], out[..., 0, 1], out[..., 0, 2] = 1.0 - (tyy + tzz), txy - twz, txz + twy
    out[..., 1, 0], out[..., 1, 1], out[..., 1, 2] = txy + twz, 1.0 - (txx + tzz), tyz - twx
    out[..., 2, 0], out[..., 2, 1], out[..., 2, 2] = txz - twy, tyz + twx, 1.0 - (txx + tyy)
    return out
