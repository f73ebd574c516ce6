"""robots.peg_frames: multi-position demonstrations with task frames, and one run with the task-parameterized GP."""

from __future__ import annotations

import functools

import numpy as np
import pytest

from robots.peg import frames as peg_frames
from robots.peg import task


def test_demonstrations_end_in_their_own_hole_and_carry_its_frame():
    draw = peg_frames.draw_frame_seed(task.SeedSpec(seed=3))
    rims = [task.rim(s) for s in draw.scenes]
    assert len(draw.demos) == 6 and len(draw.frames) == 6
    for demo, (a, b), scene, rim in zip(draw.demos, draw.frames, draw.scenes, rims):
        np.testing.assert_array_equal(a, np.stack([np.eye(3), np.eye(3)]))
        np.testing.assert_allclose(b[0], demo[0])  # the start frame: the recording's first pose
        np.testing.assert_allclose(b[1], rim)  # the hole frame: the rim's centre
        end = rim - [0.0, 0.0, task.INSERT_DEPTH]
        assert np.linalg.norm(demo[-1] - end) < 0.006  # alignment noise only
        assert scene.insertion_success(demo).success
    gaps = [np.linalg.norm(rims[k + 1] - rims[k]) for k in range(5)]
    assert all(0.10 <= g <= 0.20 for g in gaps)  # the hole moved 10-20 cm between demonstrations
    again = peg_frames.draw_frame_seed(task.SeedSpec(seed=3))
    for u, v in zip(draw.demos, again.demos):
        np.testing.assert_array_equal(u, v)


def test_demonstrated_holes_move_perpendicular_to_the_route():
    route = task.route_point(1.0) - task.route_point(0.0)
    scene = peg_frames.frame_demo_scene(0.2, -0.1)
    off = scene.cylinder.base_center - task.demonstration_scene().cylinder.base_center
    assert abs(off[:2] @ route) < 1e-12 and np.linalg.norm(off[:2]) == pytest.approx(0.2)
    assert off[2] == pytest.approx(-0.1) and scene.obstacle is None and scene.pedestal is not None


def test_bad_arguments():
    with pytest.raises(TypeError, match="spec must be"):
        peg_frames.draw_frame_seed(0)
    with pytest.raises(ValueError, match="n_demos"):
        peg_frames.draw_frame_seed(task.SeedSpec(), n_demos=0)
    with pytest.raises(TypeError, match="'prior'"):
        peg_frames.run_frame_seed(task.SeedSpec(), {}, {}, lambda *a: None)
    with pytest.raises(ValueError, match="plant"):
        peg_frames.run_frame_seed(task.SeedSpec(), {"prior": len}, {}, len, plant="bullet")
    with pytest.raises(TypeError, match="planner"):
        peg_frames.run_frame_seed(task.SeedSpec(), {"prior": len}, {}, None)


@pytest.mark.slow
def test_task_frames_gp_inserts_into_a_hole_moved_beyond_the_demonstrated_ones():
    import control
    from gmrgp import pipeline
    from robots.peg import runs as experiment

    gmm = {"max_iter": 500, "reg": 1e-8}
    prior = functools.partial(pipeline.fit_gmr, n_components=4, gmm_options=gmm)
    frames = functools.partial(pipeline.fit_task_gmrgp, n_components=4, gmm_options=gmm, lengthscales=0.5,
                               noise_variance=1e-6,
                               fit_options={"lengthscale_bounds": (0.05, 5.0), "noise_bounds": (1e-8, 1e-4)})
    settings = control.PlanSettings(R=0.1, min_variance=1e-6, max_precision=1e6, terminal_weight="hold")
    planner = functools.partial(control.plan_from_posterior, settings=settings)
    scene = task.situation_scene(None, 0.20, 0.20)  # 20 cm sideways and down: beyond every demonstrated hole
    run = peg_frames.run_frame_seed(task.SeedSpec(seed=1), {"prior": prior}, {"frames": frames}, planner,
                                    scene=scene, methods={"GMR": experiment.METHODS["GMR"]},
                                    frame_methods={"tp": "frames"}, keep=True)
    assert run.frame_via["tp"].labels[0] == "start" and "end" not in run.frame_via["tp"].labels
    assert run.evaluations["tp"].task_success  # inserted and no collision, without a via-point for the hole
    assert not run.evaluations["GMR"].success  # the demonstrations' average misses it


@pytest.mark.slow
def test_frame_situations_example_answers_bad_arguments_and_writes_its_map(tmp_path):
    import json
    import subprocess
    import sys
    from pathlib import Path

    script = Path(__file__).resolve().parents[1] / "examples" / "frame_situations.py"
    bad = subprocess.run([sys.executable, str(script), "--out", str(tmp_path), "--fractions", "2"],
                         capture_output=True, text=True, timeout=300)
    assert bad.returncode == 2 and "argument --fractions" in bad.stderr
    subprocess.run([sys.executable, str(script), "--out", str(tmp_path), "--quick", "--seeds", "1", "--workers", "1",
                    "--no-progress"], check=True, capture_output=True, timeout=900)
    data = json.loads((tmp_path / "frame_situations.json").read_text())
    assert [c["situation"]["hole_lateral_m"] for c in data["cells"]] == [0.0, 0.2]
    from robots.peg import runs as experiment

    assert set(data["cells"][0]["methods"]) == set(peg_frames.FRAME_METHODS) | set(experiment.METHODS)
    assert (tmp_path / "frame_situations.png").stat().st_size > 0
