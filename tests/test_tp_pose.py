"""gmrgp.tp_pose: task-parameterized GMR on poses (R³ × S³) — one identity frame is PoseGMR, a rigid motion of the
world moves the prediction, the product on the manifold is stationary, pbdlib's frames are read as pose frames."""

import os
from pathlib import Path

import numpy as np
import pytest

import gmrgp
from gmrgp.frames.tp_pose import (
    PoseTaskFrames,
    TaskParameterizedPoseGMR,
    gaussian_product_on_poses,
    pose_frames_from_affine,
)
from gmrgp.pose.gmr import rotate_tangent_block
from gmrgp.pose.manifolds import (
    exp_map,
    geodesic_angle,
    log_map,
    matrix_from_quaternion,
    quaternion_product,
    transport_matrix,
)

T, N_DEMOS = 40, 4


def random_quaternion(rng):
    q = rng.normal(size=4)
    return q / np.linalg.norm(q)


def demos(rng):
    """Poses that rotate and move with time, differently in every demonstration; two frames per demonstration."""
    t = np.linspace(0.0, 1.0, T)[:, None]
    xs, ys, frames = [], [], []
    for _ in range(N_DEMOS):
        q0 = random_quaternion(rng)
        axis = rng.normal(size=3)
        rot = exp_map(2.0 * t * axis / np.linalg.norm(axis), np.broadcast_to(q0, (T, 4)))
        pos = np.hstack([np.sin(3 * t), np.cos(2 * t), t]) + rng.normal(0, 0.01, (T, 3)) + rng.normal(0, 0.2, 3)
        qs = np.stack([random_quaternion(rng) for _ in range(2)])
        frames.append(PoseTaskFrames(matrix_from_quaternion(qs), rng.normal(0, 0.3, (2, 3)), qs))
        xs.append(t)
        ys.append(np.hstack([pos, rot]))
    return np.vstack(xs), np.vstack(ys), frames


def test_one_identity_frame_is_the_pose_gmr():
    x, y, _ = demos(np.random.default_rng(0))
    identity = [PoseTaskFrames(np.eye(3)[None], np.zeros((1, 3)), np.array([[1.0, 0, 0, 0]]))] * N_DEMOS
    tp = TaskParameterizedPoseGMR(3).fit(x, y, identity)
    ref = gmrgp.PoseGMR(gmrgp.PoseGMM(3).fit(np.hstack([x, y]), n_demos=N_DEMOS))
    xt = np.linspace(0, 1, 23)[:, None]
    for a, b in zip(tp.predict(xt, identity[0]), ref.predict(xt)):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-14)


@pytest.mark.slow  # 2-3 s: kept out of the fast loop (under a minute)
def test_rotating_everything_together_rotates_the_prediction():
    rng = np.random.default_rng(1)
    x, y, frames = demos(rng)
    r = random_quaternion(rng)
    rot, shift = matrix_from_quaternion(r), np.array([0.4, -0.2, 0.7])
    moved = [f.moved(rot, shift, r) for f in frames]
    y_moved = np.hstack([y[:, :3] @ rot.T + shift, quaternion_product(r, y[:, 3:])])
    xt = np.linspace(0, 1, 17)[:, None]
    new = PoseTaskFrames(frames[0].R, frames[0].b + 0.1, frames[0].q)  # a new situation
    tp = TaskParameterizedPoseGMR(3).fit(x, y, frames)
    mean, cov = tp.predict(xt, new)
    a = np.zeros((6, 6))
    a[:3, :3], a[3:, 3:] = rot, rot
    for m, c in (tp.predict(xt, new.moved(rot, shift, r)),  # the same model at the moved frames
                 TaskParameterizedPoseGMR(3).fit(x, y_moved, moved).predict(xt, new.moved(rot, shift, r))):
        np.testing.assert_allclose(m[:, :3], mean[:, :3] @ rot.T + shift, atol=1e-9)
        assert geodesic_angle(m[:, 3:], quaternion_product(r, mean[:, 3:])).max() < 1e-8
        np.testing.assert_allclose(c, a @ cov @ a.T, atol=1e-9 * np.abs(cov).max())


def test_the_product_on_the_manifold_is_stationary_and_euclidean_when_orientations_agree():
    rng = np.random.default_rng(2)
    n = 5
    base = np.broadcast_to(random_quaternion(rng), (n, 4))
    rotations = np.stack([exp_map(rng.normal(0, 0.5, (n, 3)), base) for _ in range(3)])
    means = np.concatenate([rng.normal(size=(3, n, 3)), rotations], axis=2)
    g = rng.normal(size=(3, n, 6, 6))
    covs = g @ np.swapaxes(g, -1, -2) + 0.1 * np.eye(6)
    mu, cov = gaussian_product_on_poses(means, covs, 3)
    grad = 0.0
    for m, c in zip(means, covs):  # Σ_j Λ_j Log_μ(μ_j) = 0 at the product's mean
        lam = np.linalg.inv(rotate_tangent_block(c, transport_matrix(m[:, 3:], mu[:, 3:]), 3))
        grad = grad + np.einsum("nij,nj->ni", lam, np.hstack([m[:, :3] - mu[:, :3], log_map(m[:, 3:], mu[:, 3:])]))
    assert np.abs(grad).max() < 1e-9
    same = means.copy()
    same[:, :, 3:] = means[0, :, 3:]  # equal orientations, no position-rotation coupling: the Euclidean product
    covs[..., :3, 3:] = covs[..., 3:, :3] = 0.0
    mu, cov = gaussian_product_on_poses(same, covs, 3)
    lam = np.linalg.inv(covs)
    ref_cov = np.linalg.inv(lam.sum(0))
    u = np.concatenate([same[..., :3], np.zeros((3, n, 3))], axis=2)
    ref = np.einsum("nij,nj->ni", ref_cov, np.einsum("pnij,pnj->ni", lam, u))
    np.testing.assert_allclose(mu[:, :3], ref[:, :3], atol=1e-10)
    assert geodesic_angle(exp_map(ref[:, 3:], same[0, :, 3:]), mu[:, 3:]).max() < 1e-10
    np.testing.assert_allclose(cov, ref_cov, rtol=1e-8, atol=1e-12)


def test_frames_are_validated():
    f = gmrgp.TaskFrames(np.eye(7)[None] * 2.0, np.zeros((1, 7)))
    with pytest.raises(ValueError, match="not diag"):
        pose_frames_from_affine(f)
    with pytest.raises(ValueError, match="q must have shape"):
        PoseTaskFrames(np.eye(3)[None], np.zeros((1, 3)), np.array([[1.0, 0, 0, 0]] * 2))
    with pytest.raises(TypeError, match="PoseTaskFrames"):
        TaskParameterizedPoseGMR(2).fit(np.zeros((4, 1)), np.zeros((4, 7)), [object()])


BAXTER = Path(os.environ.get("GMRGP_BAXTER_VALVE", Path(__file__).parents[1] / ".." / "shared" / "data" /
                             "baxter_valve")) / "BaxterValveDemos2.mat"


@pytest.mark.skipif(not BAXTER.exists(), reason="the Baxter valve data (../shared/data) is absent")
def test_baxter_frames_are_pose_frames_and_reproduce_pbdlibs_local_data():
    from scipy.io import loadmat

    data = gmrgp.read_task_demos(BAXTER, output_rows=(1, 2, 3, 4, 5, 6, 7))
    local = np.asarray(loadmat(BAXTER)["s"][0, 0]["Data"], float)  # (15, 2, 200): the demo seen from each frame
    mine = pose_frames_from_affine(data.frames[0]).to_local(data.y[0])
    for j in range(2):
        np.testing.assert_allclose(mine[j][:, :3], local[1:4, j].T, atol=1e-12)
        assert geodesic_angle(mine[j][:, 3:], local[4:8, j].T / np.linalg.norm(local[4:8, j], axis=0)[:, None]
                              ).max() < 1e-5
