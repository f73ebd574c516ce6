"""Where the manifold model wins: orientations that rotate widely, via-poses far from the demonstrations.

Generated demonstrations turn 280° about the vertical (through 180°, where the stored quaternions, w >= 0, jump
sign: the double cover's seam), with a constant tilt of their own (15° standard deviation). The new situation is
a held-out demonstration rotated in the world by 60°, 90° or 120° about three axes, so that its via-poses lie that
far (± 25°) from every demonstration; both models (with their defaults) see 15 via-poses of it (every 4th sample)
and predict all 60 samples; the median geodesic error over the 3 axes and all samples is compared per offset. The
full-pose GMR-based GP interpolates the via-poses in the tangent spaces; the naive model adds and normalises
4-vectors, whose sums are other rotations when the correction is a large rotation and the prior turns between the
via-poses.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from gmrgp import PoseGMM, PoseGMR, PoseGMRGP
from gmrgp import manifolds as M
from gmrgp.pose.baselines import NaiveQuaternionGP, pose_errors

N_SAMPLES, N_DEMOS, N_COMPONENTS = 60, 5, 4
VIA = np.arange(0, N_SAMPLES, 4)
#: world rotations of the new situation
ANGLES_DEG = (60.0, 90.0, 120.0)
AXES = ((1.0, 0.5, 0.0), (0.0, 0.0, 1.0), (0.0, 1.0, 0.0))
IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])


def axis_angle(axis, angle: float) -> np.ndarray:
    axis = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    return np.concatenate([[np.cos(angle / 2)], np.sin(angle / 2) * axis])


def wide_demos(n_demos: int, rng: np.random.Generator) -> list[np.ndarray]:
    """Poses (N_SAMPLES, 7) turning 280° about z, each with its own tilt; quaternions stored with w >= 0."""
    s = np.linspace(0.0, 1.0, N_SAMPLES)
    out = []
    for _ in range(n_demos):
        yaw = np.radians(20.0 + 280.0 * s + rng.normal(0.0, 5.0))
        tilt = np.radians(rng.normal(0.0, 15.0, 2))
        wobble = np.stack([tilt[0] + 0.0 * s, tilt[1] * np.cos(np.pi * s), 0.0 * s], axis=1)
        turn = np.stack([np.cos(yaw / 2), 0.0 * s, 0.0 * s, np.sin(yaw / 2)], axis=1)
        q = M.canonical(M.quaternion_product(M.exp_map(wobble, np.tile(IDENTITY, (N_SAMPLES, 1))), turn))
        p = np.stack([0.3 * np.cos(np.pi * s), 0.3 * np.sin(np.pi * s), 0.1 * s], axis=1) + rng.normal(0, 0.01, 3)
        out.append(np.hstack([p, q]))
    return out


@pytest.mark.slow
def test_wide_rotations_the_naive_model_errs_at_least_twice_as_much():
    rng = np.random.default_rng(0)
    t = np.linspace(0.0, 1.0, N_SAMPLES)[:, None]
    train = wide_demos(N_DEMOS, rng)
    held_out = wide_demos(1, rng)[0]
    x, y = np.tile(t, (N_DEMOS, 1)), np.vstack(train)
    # the data are what the case claims: a span over 180° that crosses the seam (stored signs jump)
    q0 = train[0][:, 3:]
    assert np.degrees(M.geodesic_angle(q0[:-1], q0[1:]).sum()) > 180.0  # the rotation's path length
    assert np.any(np.sum(q0[1:] * q0[:-1], axis=1) < 0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # hyperparameters on a bound are not what this test is about
        gmm = PoseGMM(N_COMPONENTS, max_iter=200).fit(np.hstack([x, y]), n_demos=N_DEMOS)
        full = PoseGMRGP(PoseGMR(gmm)).fit(x, y)
        naive = NaiveQuaternionGP(N_COMPONENTS).fit(x, y, N_DEMOS)
    noise = np.tile(np.diag([1e-6] * 3 + [1e-4] * 3), (VIA.size, 1, 1))
    errors = {"full": [], "naive": []}
    for axis in AXES:
        for angle in ANGLES_DEG:
            r = axis_angle(axis, np.radians(angle))
            truth = held_out.copy()
            truth[:, 3:] = M.quaternion_product(np.tile(r, (N_SAMPLES, 1)), held_out[:, 3:])
            # the via-poses lie far from every demonstration at their times (the offset, give or take the spread)
            away = np.degrees([M.geodesic_angle(truth[VIA, 3:], d[VIA, 3:]) for d in train])
            assert angle - 25.0 <= away.min() and away.max() <= angle + 25.0
            for name, model in (("full", full), ("naive", naive)):
                mean = model.condition(t[VIA], truth[VIA], noise).predict(t)[0]
                errors[name].append(pose_errors(mean, truth).angle)
    median = {name: np.degrees(np.median(np.reshape(e, (len(AXES), len(ANGLES_DEG), -1)), axis=(0, 2)))
              for name, e in errors.items()}
    ratio = median["naive"] / median["full"]
    # both reach their via-poses; between them the naive 4-vectors err at least twice as much at every offset,
    # the more so the larger the rotation
    assert np.all(median["full"] < 3.0), median
    assert np.all(ratio >= 2.0), ratio
    assert np.all(np.diff(median["naive"]) > 0), median
