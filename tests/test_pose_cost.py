"""The pose posterior's faster paths (docs/pose.md, "Cost"): Newton's steps for the GMR's mean quaternion (the same
fixed point), the block-diagonal split of the via-point terms (the same numbers), the workspace the covariance is
built in (never handed out), and the error bound of the one-step mean quaternion (``PoseGMR(max_iter=1)``)."""

from __future__ import annotations

import warnings
from functools import lru_cache

import numpy as np
import pytest
from test_docs_figures import data, page, table
from test_pose import BAXTER
from test_pose_wide_rotation import VIA, axis_angle, wide_demos

import gmrgp
from gmrgp import PoseGMM, PoseGMR, PoseGMRGP
from gmrgp import manifolds as M
from gmrgp.pose import gmr as pose_gmr

#: the bounds docs/pose.md states for the one-step mean quaternion (rad; relative for the covariance)
ONE_STEP_BAXTER = 2e-6
ONE_STEP_WIDE = 1e-8


@lru_cache(maxsize=1)
def wide_mixture(n_components: int = 4):
    """A mixture of the wide-rotation demonstrations (280° about z, across the double cover's seam), EM to a fixed
    number of iterations (fitted once; the tests only read it)."""
    rng = np.random.default_rng(0)
    demos = wide_demos(5, rng)
    held_out = wide_demos(1, rng)[0]
    t = np.linspace(0.0, 1.0, demos[0].shape[0])[:, None]
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", "EM did not converge", RuntimeWarning)  # on purpose: fixed iterations
        gmm = PoseGMM(n_components, tol=1e-300, max_iter=15, min_iter=15).fit(
            np.hstack([np.tile(t, (5, 1)), np.vstack(demos)]), n_demos=5)
    return gmm, t, held_out


def gauss_newton_reference(h, bases, offset, n_steps=300):
    """The mean quaternion by its definition Σ_ℓ h_ℓ (Log_ŷ(μ_ℓ) + P(μ_ℓ → ŷ) g_ℓ) = 0: the plain fixed-point
    step ŷ ← Exp(Σ_ℓ h_ℓ ξ_ℓ) ⊗ ŷ with the tangent-space functions of gmrgp.manifolds, from the most responsible
    base, for every point at once."""
    q = bases[np.argmax(h, axis=0)]
    for _ in range(n_steps):
        xi = M.log_map(bases[:, None], q[None]) + M.transport(offset, bases[:, None], q[None])  # (C, N, 3)
        q = M.exp_map(np.einsum("cn,cni->ni", h, xi), q)
    return q


def fixed_point_residual(h, bases, offset, q):
    xi = M.log_map(bases[:, None], q[None]) + M.transport(offset, bases[:, None], q[None])
    return np.abs(np.einsum("cn,cni->ni", h, xi)).max()


def test_newton_mean_quaternion_is_the_fixed_point_of_the_definition_on_wide_rotations():
    gmm, _, _ = wide_mixture()
    gmr = PoseGMR(gmm)
    x = np.linspace(-0.1, 1.1, 121)[:, None]
    h = gmr.gmr.responsibilities(x).T
    offset = gmr.gmr.component_means(x).transpose(1, 0, 2)[:, :, 3:]
    reference = gauss_newton_reference(h, gmm.orientations_, offset)
    assert fixed_point_residual(h, gmm.orientations_, offset, reference) < 1e-12  # the reference has converged
    mean = gmr.predict(x)[0][:, 3:]
    assert M.geodesic_angle(mean, reference).max() < 1e-12
    assert fixed_point_residual(h, gmm.orientations_, offset, mean) < 1e-12
    # Newton's steps converge quadratically: three from the chordal start are enough, where the plain step is not
    three = pose_gmr.mean_quaternion(h, gmm.orientations_, offset, max_iter=3, tol=0.0)
    assert M.geodesic_angle(three, reference).max() < 1e-12
    plain = M.canonical(gauss_newton_reference(h, gmm.orientations_, offset, n_steps=3))
    assert M.geodesic_angle(plain, reference).max() > 1e3 * M.geodesic_angle(three, reference).max()


@pytest.mark.parametrize("via_variance", ["scalar", "coupled"])
def test_block_diagonal_split_equals_dense_conditioning(via_variance):
    """The default kernel (block-diagonal Σ̂_ℓ) with a scalar via-pose noise takes the split path (each column
    block of B on its own rows); a via-pose noise with position–rotation terms does not. Both agree with dense
    conditioning of the joint prior (the kernel from A_ℓ(x) matrices) to rounding."""
    gmm, t, held_out = wide_mixture()
    model = PoseGMRGP(PoseGMR(gmm), lengthscales=0.3, noise_variance=[1e-4] * 3 + [1e-3] * 3)
    truth = held_out.copy()
    truth[:, 3:] = M.quaternion_product(np.tile(axis_angle((1.0, 0.5, 0.0), np.radians(90.0)), (len(truth), 1)),
                                        truth[:, 3:])
    noise = np.diag([1e-6] * 3 + [1e-4] * 3)
    if via_variance == "coupled":
        noise[0, 4] = noise[4, 0] = 5e-6
    post = model.condition(t[VIA], truth[VIA], np.tile(noise, (VIA.size, 1, 1)))
    assert post._split_blocks == (via_variance == "scalar")  # an internal, read to know which path ran
    x = np.linspace(0.0, 1.0, 45)[:, None]
    mean, cov = post.predict(x)
    joint_mean, joint = post.predict(x, full_cov=True)
    np.testing.assert_allclose(joint_mean[:, :3], mean[:, :3], rtol=0, atol=1e-12)
    assert M.geodesic_angle(joint_mean[:, 3:], mean[:, 3:]).max() < 1e-12
    blocks = np.stack([joint[6 * i:6 * i + 6, 6 * i:6 * i + 6] for i in range(x.shape[0])])
    moved = pose_gmr.rotate_tangent_block(blocks, M.transport_matrix(post.gmr.predict(x)[0][:, 3:], mean[:, 3:]), 3)
    np.testing.assert_allclose(cov, moved, rtol=0, atol=1e-11 * np.abs(moved).max())
    if via_variance == "scalar":
        assert not np.any(cov[:, :3, 3:])  # no position–rotation terms, as dense conditioning gives to rounding


@pytest.mark.parametrize("n_points", [1, 7])
def test_returned_covariances_are_new_arrays(n_points):
    """The covariance is built in a per-thread workspace: what predict returns is never that workspace."""
    gmm, t, held_out = wide_mixture()
    gp = PoseGMRGP(PoseGMR(gmm), lengthscales=0.3, noise_variance=[1e-4, 1e-3], isotropic_noise=True)
    x = np.linspace(0.0, 1.0, n_points)[:, None]
    for model in (gp, gp.condition(t[VIA], held_out[VIA], 1e-5)):
        _, cov = model.predict(x)
        kept = cov.copy()
        model.predict(x * 0.5)
        np.testing.assert_array_equal(cov, kept)


def one_step_errors(gmm, x, condition=None):
    """Largest angle (rad) between the one-step and the converged mean quaternions, and the largest relative
    difference of the covariances, of the GMR prior and (with ``condition``: (x_via, y_via, noise)) of the default
    GMR-based GP's posterior."""
    exact, fast = PoseGMR(gmm), PoseGMR(gmm, max_iter=1)
    out = []
    for make in ((lambda g: g),) + (() if condition is None else (
            (lambda g: PoseGMRGP(g, lengthscales=0.3, noise_variance=[1e-4] * 3 + [1e-3] * 3).condition(*condition)),)):
        (m0, c0), (m1, c1) = make(exact).predict(x), make(fast).predict(x)
        rel = np.linalg.norm(c1 - c0, axis=(1, 2)) / np.linalg.norm(c0, axis=(1, 2))
        out.append((M.geodesic_angle(m0[:, 3:], m1[:, 3:]).max(), np.abs(m0[:, :3] - m1[:, :3]).max(), rel.max()))
    return out


def test_one_step_mean_quaternion_within_its_stated_bound_on_wide_rotations():
    gmm, t, held_out = wide_mixture()
    x = np.linspace(0.0, 1.0, 400)[:, None]
    for angle, shift, rel in one_step_errors(gmm, x, (t[VIA], held_out[VIA], 1e-5)):
        assert angle < ONE_STEP_WIDE and shift < ONE_STEP_WIDE and rel < ONE_STEP_WIDE


@pytest.mark.slow
@pytest.mark.skipif(not BAXTER, reason="../shared/data/baxter_valve is absent")
def test_one_step_mean_quaternion_within_its_stated_bound_on_the_baxter_data():
    demos = gmrgp.read_struct_demos(BAXTER)
    x, y = demos.to_xy()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        gmm = PoseGMM(6, max_iter=200).fit(np.hstack([x, y]), n_demos=demos.n_demos)
    t = demos.times[0][:, None]
    via = [0, t.shape[0] // 2, t.shape[0] - 1]
    dense = np.linspace(t.min(), t.max(), 1000)[:, None]
    for angle, shift, rel in one_step_errors(gmm, dense, (t[via], demos.demos[0][via], 1e-5)):
        assert angle < ONE_STEP_BAXTER and rel < ONE_STEP_BAXTER and shift < 1e-3 * ONE_STEP_BAXTER
    # docs/pose.md: Newton's steps converge quadratically (two within 1e-13 rad), the plain step linearly
    gmr = PoseGMR(gmm)
    h = gmr.gmr.responsibilities(dense).T
    offset = gmr.gmr.component_means(dense).transpose(1, 0, 2)[:, :, 3:]
    reference = gauss_newton_reference(h, gmm.orientations_, offset)
    two = pose_gmr.mean_quaternion(h, gmm.orientations_, offset, max_iter=2, tol=0.0)
    assert M.geodesic_angle(two, reference).max() < 1e-13
    five = M.canonical(gauss_newton_reference(h, gmm.orientations_, offset, n_steps=5))
    assert M.geodesic_angle(five, reference).max() > 1e-13


def test_the_cost_table_and_the_benchmarks_row_are_the_runs_files():
    """docs/pose.md's "Cost" table and docs/benchmarks.md's row quote docs/data/bench_pose.json (and the run on the
    code before, bench_pose_before.json) at their printed precision."""
    run, before = data("bench_pose.json"), data("bench_pose_before.json")
    rows = table(page("pose.md"), "posterior, N = 1000")
    keys = {"full pose, the defaults": ("posterior_1000_pose", "ratio"),
            "full pose, coupled kernel": ("posterior_1000_pose_coupled", "ratio_coupled"),
            "full pose, defaults with the one-step": ("posterior_1000_pose_one_step", "ratio_one_step"),
            "position only": ("posterior_1000_position", None)}
    for label, cells in rows.items():
        time_key, ratio_key = next(v for k, v in keys.items() if label.startswith(k))
        assert cells[0] == f"{1e3 * run[time_key]['cpu_median_s']:.2f} ms"
        assert cells[1] == ("1" if ratio_key is None else f"{run[ratio_key]:.1f}")
    text = page("pose.md")
    assert f"{1e3 * before['posterior_1000_pose']['cpu_median_s']:.2f} ms against" in text
    assert f"{1e3 * before['posterior_1000_position']['cpu_median_s']:.2f} ms, **{before['ratio']:.1f}**" in text
    assert f"load average {run['machine']['load_average'][0]:.0f} on" in text
    row = next(line for line in page("benchmarks.md").splitlines() if line.startswith("| full-pose posterior"))
    for value in (f"{1e3 * run['posterior_1000_pose']['cpu_median_s']:.2f} ms", f"**{run['ratio']:.1f}**",
                  f"{1e3 * run['posterior_1000_position']['cpu_median_s']:.2f} ms", f"ratio {before['ratio']:.1f}",
                  f"coupled kernel {run['ratio_coupled']:.1f}", f"one-step mean quaternion {run['ratio_one_step']:.1f}",
                  f"{1e3 * before['posterior_1000_pose']['cpu_median_s']:.2f} ms"):
        assert value in row, value
    assert run["met"] == (run["ratio"] <= run["goal"]) and not run["met"]  # the page says: not met
