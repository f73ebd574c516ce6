"""robots.rotations: the layer's one rotation <-> quaternion conversion, vectorised, against Pinocchio's (Eigen's)
per-matrix conversion, and its invariants."""

import numpy as np
import pinocchio as pin
import pytest

from robots.rotations import quaternion_from_rotation, rotation_from_quaternion


def _rotations(n=2000, seed=0):
    rng = np.random.default_rng(seed)
    vecs = rng.normal(size=(n, 3)) * rng.choice([1e-3, 1.0, 3.0], size=(n, 1))
    special = [[np.pi, 0, 0], [0, np.pi, 0], [0, 0, np.pi], [0, 0, 0], [np.pi / np.sqrt(2), np.pi / np.sqrt(2), 0]]
    return np.array([pin.exp3(v) for v in np.vstack([vecs, special])])


def test_quaternions_are_pinocchios_to_the_bit_with_w_non_negative():
    R = _rotations()
    ref = np.array([np.roll(pin.Quaternion(m).coeffs(), 1) for m in R])  # (x, y, z, w) -> (w, x, y, z)
    ref[ref[:, 0] < 0] *= -1.0
    got = quaternion_from_rotation(R)
    np.testing.assert_array_equal(got, ref)
    assert np.all(got[:, 0] >= 0)
    np.testing.assert_allclose(np.linalg.norm(got, axis=1), 1.0, rtol=0, atol=1e-15)


def test_rotations_are_pinocchios_to_the_bit_and_round_trip():
    q = np.random.default_rng(1).normal(size=(1000, 4))  # not unit: normalised first
    ref = np.array([pin.Quaternion(w, x, y, z).normalized().toRotationMatrix() for w, x, y, z in q])
    np.testing.assert_array_equal(rotation_from_quaternion(q), ref)
    R = _rotations(300, seed=2)
    np.testing.assert_allclose(rotation_from_quaternion(quaternion_from_rotation(R)), R, rtol=0, atol=1e-14)


def test_leading_axes_are_kept_and_bad_shapes_refused():
    R = _rotations(7)[:12].reshape(3, 4, 3, 3)
    q = quaternion_from_rotation(R)
    assert q.shape == (3, 4, 4) and rotation_from_quaternion(q).shape == (3, 4, 3, 3)
    assert quaternion_from_rotation(np.eye(3)).shape == (4,)
    with pytest.raises(ValueError, match="rotation"):
        quaternion_from_rotation(np.eye(4))
    with pytest.raises(ValueError, match="quaternion"):
        rotation_from_quaternion(np.ones(3))
