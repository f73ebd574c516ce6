"""The physical judge (robots.peg.judge), the compliance experiment (robots.peg.compliance) and the two command
lines that use them."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("mujoco")

import robots  # noqa: E402
import robots.peg.task
from robots.peg import compliance as contact_task  # noqa: E402
from robots.peg import (
    judge,
    task,  # noqa: E402
)

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def test_perceived_scene_moves_the_hole_by_the_error():
    scene = task.new_situation_scene()
    d = contact_task.error_direction(3)
    assert d[2] == 0.0 and np.linalg.norm(d) == pytest.approx(1.0)
    seen = contact_task.perceived_scene(scene, 0.002, d)
    np.testing.assert_allclose(seen.cylinder.base_center - scene.cylinder.base_center, 0.002 * d, atol=1e-15)
    np.testing.assert_array_equal(seen.obstacle.center, scene.obstacle.center)
    assert contact_task.perceived_scene(scene, 0.0, d).cylinder.base_center.tolist() == \
        scene.cylinder.base_center.tolist()


def test_constant_stiffness_plan_keeps_the_reference_and_holds_the_gain():
    plan = robots.CartesianPlan.minimum_jerk(robots.peg.task.START_POSITION, [0.55, 0.25, 0.33], 1.0,
                                             stiffness=np.diag([100.0, 400.0, 900.0]))
    assert contact_task.median_stiffness(plan) == pytest.approx(1400.0 / 3)
    const = contact_task.constant_stiffness_plan(plan, 250.0)
    np.testing.assert_array_equal(const.position, plan.position)
    np.testing.assert_array_equal(const.acceleration, plan.acceleration)
    np.testing.assert_allclose(const.stiffness, np.broadcast_to(250.0 * np.eye(3), plan.stiffness.shape))
    np.testing.assert_allclose(const.damping, np.broadcast_to(2 * np.sqrt(250.0) * np.eye(3), plan.damping.shape))
    with pytest.raises(ValueError, match="stiffness"):
        contact_task.constant_stiffness_plan(plan, -1.0)


def test_compliance_cells_aggregate_rates_and_medians():
    def rec(e, m, inserted, peak, seed):
        return {"hole_error_mm": e, "clearance_mm": 0.5, "precision_scale": 1.0, "method": m,
                "stiffness_per_s2": 100.0 + seed, "inserted": inserted, "jammed": not inserted, "collided": False,
                "depth": 0.05, "radial_offset": 0.0, "peak_force_N": peak, "rms_force_N": 1.0, "impulse_Ns": 0.1,
                "max_wall_force_N": 1.0, "box_force_N": 0.0, "time_to_insert_s": None, "reasons": []}
    records = [rec(0.0, "A", True, 1.0, 0), rec(0.0, "A", False, 3.0, 1), rec(0.0, "A", True, 10.0, 2),
               rec(2.0, "A", False, 5.0, 0)]
    cells = contact_task.compliance_cells(records)
    assert [c["hole_error_mm"] for c in cells] == [0.0, 2.0]
    a = cells[0]["methods"]["A"]
    assert cells[0]["n_seeds"] == 3 and a["insertion"] == pytest.approx(2 / 3) and a["jam"] == pytest.approx(1 / 3)
    assert a["peak_force_N"] == 3.0 and a["stiffness_per_s2"] == 101.0
    assert set(cells[0]) == {"hole_error_mm", "clearance_mm", "precision_scale", "n_seeds", "methods"}


def test_evaluate_physical_inserts_a_vertical_plan_and_not_a_missed_one():
    """A vertical descent on the true axis goes in; the same descent 4 mm off (beyond clearance + chamfer) lands on
    the rim and does not (the judge, on the true bore)."""
    panda = robots.Panda()
    scene = task.new_situation_scene(obstacle_xy=None)
    plant = robots.physics.MujocoPlant(panda, scene)
    results = {}
    for off in (0.0, 0.004):
        above = task.rim(scene) + [off, 0.0, 0.03]
        plan = robots.CartesianPlan.minimum_jerk(above, above - [0.0, 0.0, 0.03 + task.INSERT_DEPTH], 1.5,
                                                 stiffness=400.0)
        results[off] = judge.evaluate_physical(panda, scene, plan, plant=plant, settle=0.3)
    assert results[0.0].inserted and not results[0.0].collided
    missed = results[0.004]
    assert not missed.inserted and missed.peak_force_N > 1.0
    assert missed.depth < 0.005


@pytest.mark.slow
def test_peg_in_hole_judges_physically_by_default(tmp_path):
    out = subprocess.run([sys.executable, str(EXAMPLES / "peg_in_hole.py"), "--out", str(tmp_path), "--seeds", "1",
                          "--workers", "1", "--no-html"], capture_output=True, text=True, timeout=900)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "physical judge" in out.stdout
    saved = json.loads((tmp_path / "metrics.json").read_text())
    phys, run = saved["physical"], saved["runs"][0]["physical"]
    assert phys["GMR-based GP"]["insertion_rate"] == 1.0 and run["GMR-based GP"]["inserted"]
    assert run["GMR"]["collided"] and not run["GMR"]["inserted"]  # it drives the peg into the box
    assert phys["GMR"]["agreement_rate"] == 1.0  # both judges: no insertion
    assert saved["config"]["plant"]["clearance_mm"] == 0.5
    bad = subprocess.run([sys.executable, str(EXAMPLES / "peg_in_hole.py"), "--plant", "bullet"],
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "--plant" in bad.stderr


@pytest.mark.slow
def test_contact_compliance_quick_writes_the_layout_and_resumes(tmp_path):
    cmd = [sys.executable, str(EXAMPLES / "contact_compliance.py"), "--out", str(tmp_path), "--quick", "--seeds",
           "1", "--workers", "1", "--no-progress"]
    first = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
    assert first.returncode == 0, first.stderr[-3000:]
    data = json.loads((tmp_path / "contact.json").read_text())
    assert [(c["hole_error_mm"], c["clearance_mm"], c["precision_scale"]) for c in data["cells"]] == \
        [(0.0, 0.5, 1.0), (2.0, 0.5, 1.0)]
    for c in data["cells"]:
        assert c["n_seeds"] == 1
        assert set(c["methods"]) == {"GMR-based GP", "MOGP", "constant K (GMR-based GP median)",
                                     "constant K (MOGP median)", *contact_task.TEACHER_METHODS}
        for m in c["methods"].values():
            assert {"insertion", "jam", "peak_force_N", "impulse_Ns", "over_limit", "rim_speed",
                    "time_to_insert_s"} <= set(m)
    assert data["cells"][0]["methods"]["GMR-based GP"]["insertion"] == 1.0  # no error: in
    teacher = data["cells"][0]["methods"]["teacher + hole uncertainty + search"]
    assert teacher["insertion"] == 1.0 and teacher["over_limit"] == 0.0 and teacher["rim_speed"] <= 0.05
    for name in ("contact_success.png", "contact_force.png", "contact_stiffness.png"):
        assert (tmp_path / name).stat().st_size > 10_000
    again = subprocess.run(cmd + ["--no-figures"], capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr[-3000:]
    resumed = json.loads((tmp_path / "contact.json").read_text())
    assert resumed["run"]["seeds_run"] == 0 and resumed["cells"] == data["cells"]
