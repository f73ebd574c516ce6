"""robots.export: plan files for other controllers (CSV / NPZ), validated on reading and writing."""

import json

import numpy as np
import pytest
from conftest import pose_plan


def test_plan_files_are_dimension_generic_and_validated(tmp_path):
    from robots.export import PlanFile, PlanFileError, read_plan_file, write_plan_file

    n = 50
    t = 0.002 * np.arange(n)
    pose = np.column_stack([np.sin(t), np.cos(t), t, np.ones(n), np.zeros((n, 3))])  # position + quaternion
    base = np.diag([800.0, 800.0, 900.0, 30.0, 30.0, 30.0])
    K = base * (1 + t)[:, None, None]
    D = 2 * np.sqrt(base) * np.ones((n, 1, 1))
    six = PlanFile(t, pose, K, D, ("x", "y", "z", "qw", "qx", "qy", "qz"), "N/m", "N s/m", {"rate": 500.0})
    for ext in ("csv", "npz"):
        write_plan_file(six, tmp_path / f"six.{ext}")
        back = read_plan_file(tmp_path / f"six.{ext}")
        assert back.stiffness.shape == (n, 6, 6) and back.pose_names == six.pose_names
        np.testing.assert_array_equal(back.stiffness, K)
        np.testing.assert_array_equal(back.pose, pose)
    # a file that is not what the writer wrote is refused, naming the file and the field
    text = (tmp_path / "six.csv").read_text().splitlines()
    cases = {
        "version": (1, lambda m: {**m, "version": 3}, r"version 3 is not supported \(written by a newer"),
        "units": (1, lambda m: {**m, "stiffness_unit": "lbf/in"}, r"units must be"),
    }
    for name, (line, change, message) in cases.items():
        meta = json.loads(text[line][1:])
        bad = tmp_path / f"bad_{name}.csv"
        bad.write_text("\n".join(text[:line] + ["# " + json.dumps(change(meta))] + text[line + 1:]) + "\n")
        with pytest.raises(PlanFileError, match=rf"bad_{name}\.csv.*{message}"):
            read_plan_file(bad)
    rows = [r.split(",") for r in text[3:]]
    rows[10][0] = str(float(rows[10][0]) + 1e-3)  # a time off the grid
    (tmp_path / "bad_t.csv").write_text("\n".join(text[:3] + [",".join(r) for r in rows]) + "\n")
    with pytest.raises(PlanFileError, match=r"bad_t\.csv.*uniform step"):
        read_plan_file(tmp_path / "bad_t.csv")
    K_bad = K.copy()
    K_bad[3, 0, 1] += 5.0
    with pytest.raises(PlanFileError, match="stiffness is not symmetric"):
        write_plan_file(PlanFile(t, pose, K_bad, D, six.pose_names, "N/m", "N s/m", {}), tmp_path / "x.npz")
    assert not (tmp_path / "x.npz").exists()


def test_a_pose_plan_is_exported_with_its_orientation(tmp_path):
    import pinocchio as pin

    import robots
    from robots.export import plan_file, read_plan_file, write_plan_file

    moved = robots.transform_plan(pose_plan(), robots.rotation_about_z(0.4), np.array([0.1, -0.2, 0.0]))
    exported = plan_file(moved, rate=200.0)
    assert exported.pose_names == ("x", "y", "z", "qw", "qx", "qy", "qz") and exported.stiffness.shape[1:] == (6, 6)
    q = exported.pose[:, 3:]
    expected = np.array([pin.Quaternion(r).coeffs() for r in moved.sample(exported.t).rotation])  # (x, y, z, w)
    expected = np.column_stack([expected[:, 3], expected[:, :3]]) * np.sign(expected[:, 3:])
    np.testing.assert_allclose(q, expected, atol=1e-12)
    write_plan_file(exported, tmp_path / "pose.csv")
    np.testing.assert_allclose(read_plan_file(tmp_path / "pose.csv").pose, exported.pose, rtol=1e-15)


def test_the_repr_gives_the_range_of_the_stiffness_eigenvalues():
    """A stiffness with known eigenvalues (87 to 19,100 N/m, turned by a rotation per sample): the repr states
    their range, not a mean over the axes."""
    from robots.export import PlanFile

    n = 4
    t = 0.001 * np.arange(n)
    eig = np.array([[87.0, 400.0, 900.0], [500.0, 500.0, 500.0], [1200.0, 3000.0, 19100.0], [300.0, 310.0, 320.0]])
    rng = np.random.default_rng(0)
    turns = np.linalg.qr(rng.standard_normal((n, 3, 3)))[0]
    K = turns @ (eig[:, :, None] * np.eye(3)) @ np.swapaxes(turns, 1, 2)
    plan = PlanFile(t, np.zeros((n, 3)), K, 2 * np.sqrt(K.max()) * np.tile(np.eye(3), (n, 1, 1)), ("x", "y", "z"),
                    "N/m", "N s/m", {"rate": 1000.0})
    assert "stiffness eigenvalues 87..1.91e+04 N/m" in repr(plan)
