"""The block-diagonal kernel of the pose GP (``block_diagonal=True``): no position–rotation coupling in Σ̂_ℓ."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from test_pose import fixed_model, path_demos, rotate_world

import gmrgp
from gmrgp import PoseGMRGP
from gmrgp import manifolds as M


def _via(demos, turn):
    """Via-poses of demonstration 2 at three times, their orientations turned by ``turn`` rad about a fixed axis."""
    via = demos[2][[0, 30, 59]].copy()
    via[:, 4:] = M.exp_map(np.tile([0.0, turn, 0.0], (3, 1)), via[:, 4:])
    return via


def test_block_diagonal_kernel_decouples_position_from_the_via_orientations():
    demos = path_demos()
    t = np.linspace(0.0, 1.0, 17)[:, None]
    noise = np.stack([np.diag([1e-4] * 3 + [1e-3] * 3)] * 3)
    moved = {}
    for block in (False, True):
        model = fixed_model(demos, block_diagonal=block)
        means = [model.condition(v[:, :1], v[:, 1:], noise).predict(t)[0] for v in (_via(demos, 0.0),
                                                                                   _via(demos, 0.6))]
        moved[block] = np.abs(means[1][:, :3] - means[0][:, :3]).max()
        # the orientation follows its via-poses either way
        assert M.geodesic_angle(means[1][:, 3:], means[0][:, 3:]).max() > 0.05
    # the coupled kernel moves the position when only the via orientations change; the block-diagonal one cannot
    assert moved[False] > 1e-4
    assert moved[True] < 1e-12
    # the joint prior is block-diagonal in every tangent space
    model = fixed_model(demos, block_diagonal=True)
    x = np.linspace(0.0, 1.0, 5)[:, None]
    cov = model._cross_cov(model._points(x)[0], model._points(x)[0]).reshape(5, 6, 5, 6)
    assert np.abs(cov[:, :3, :, 3:]).max() == 0.0


def test_block_diagonal_is_equivariant_and_survives_a_file(tmp_path):
    demos = path_demos()
    r = M.exp_map(np.array([[0.4, -0.8, 0.3]]), np.array([[1.0, 0.0, 0.0, 0.0]]))[0]
    t = np.linspace(0.0, 1.0, 11)[:, None]
    via = demos[1][[0, 40]]
    post = fixed_model(demos, block_diagonal=True).condition(via[:, :1], via[:, 1:], 1e-4)
    turned = fixed_model([rotate_world(r, d) for d in demos], block_diagonal=True)
    vr = rotate_world(r, via)
    post_r = turned.condition(vr[:, :1], vr[:, 1:], 1e-4)
    mean, cov = post.predict(t)
    mean_r, cov_r = post_r.predict(t)
    rot = M.matrix_from_quaternion(r)
    np.testing.assert_allclose(mean_r[:, :3], mean[:, :3] @ rot.T, atol=1e-9)
    assert M.geodesic_angle(mean_r[:, 3:], M.quaternion_product(r, mean[:, 3:])).max() < 1e-9
    big = np.kron(np.eye(2), rot)
    np.testing.assert_allclose(cov_r, big @ cov @ big.T, atol=1e-9)
    path = tmp_path / "m.npz"
    gmrgp.save(post, path)
    back = gmrgp.load(path)
    assert back.block_diagonal
    for a, b in zip(post.predict(t), back.predict(t)):
        np.testing.assert_allclose(b, a, rtol=0, atol=1e-12)


def test_block_diagonal_must_be_a_bool():
    model = fixed_model(path_demos())
    with pytest.raises(TypeError, match="block_diagonal"):
        PoseGMRGP(model.gmr, block_diagonal="yes")


def _rows(text: str, heading: str) -> dict:
    """Rows | `key` ... | position | median | mean | of the section under ``heading`` (to the next ## heading)."""
    section = text.split(f"## {heading}\n", 1)[1].split("\n## ", 1)[0]
    return {m.group(1): tuple(float(m.group(k)) for k in (2, 3, 4))
            for m in re.finditer(r"^\| `(\w+)`[^|]*\| ([\d.]+) \| ([\d.]+) \| ([\d.]+) \|", section, re.M)}


def test_docs_baxter_ablation_table_is_the_json_a_run_wrote():
    """docs/pose.md's table of the full-pose model's settings is docs/data/pose.json (examples/pose.py --ablation;
    tests/test_docs_figures.py checks the methods' table), whose defaults meet issue 29's targets: position within
    1.02× the naive model's, orientation no worse."""
    repo = Path(__file__).resolve().parent.parent
    result = json.loads((repo / "docs" / "data" / "pose.json").read_text())
    rows = _rows((repo / "docs" / "pose.md").read_text(encoding="utf-8"), "Real demonstrations: the Baxter valve "
                 "(leave-one-out)")
    recorded = result["ablation"]
    assert set(rows) == set(recorded)
    for key, values in rows.items():
        want = recorded[key]
        np.testing.assert_allclose(values, [want["position_rmse_mm"], want["angle_median_deg"],
                                            want["angle_mean_deg"]], rtol=0, atol=0.051)
    full, naive = result["methods"]["pose_gmrgp"], result["methods"]["naive_quaternion_gmrgp"]
    assert full["position_rmse_mm"] <= 1.02 * naive["position_rmse_mm"]
    assert full["angle_median_deg"] <= naive["angle_median_deg"]
    assert len(full["folds"]) == 8
