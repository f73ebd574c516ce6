"""Online re-planning (examples/online.py, run as a command) and the perception stub (robots.perception): the
scenario end to end (short), no compilation inside the control loop, the faults, the command line, and the animated
meshcat page."""

import base64
import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import robots
import robots.peg.task
from robots.peg import online as replanning
from robots.peg import task
from robots.perception import PerceptionStub, piecewise_motion

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def _run(*args, timeout=600):
    return subprocess.run([sys.executable, str(EXAMPLES / "online.py"), *args], capture_output=True, text=True,
                          timeout=timeout)


@pytest.fixture(scope="module")
def short(tmp_path_factory):
    """Two seeds, one process, with the page."""
    out = tmp_path_factory.mktemp("online")
    done = _run("--out", str(out), "--seeds", "2", "--workers", "1", "--no-progress")
    assert done.returncode == 0, done.stderr[-3000:]
    return out, done, json.loads((out / "online.json").read_text())


# ------------------------------------------------------------------ perception stub
def test_perception_rate_latency_noise_and_faults():
    truth = piecewise_motion([0.5, 0.0, 0.2], [(1.0, 0.0, [0.0, 0.1, 0.0])])  # a jump of 10 cm at t = 1 s
    stub = PerceptionStub(lambda t: {"box": truth(t)}, rate=30.0, noise_std=0.003, latency=0.05,
                          dropouts=[(2.0, 2.3)], outliers=[(2.5, 2.6, "box", [1.0, 0.0, 0.0])], random_state=3)
    polled = {}
    for k in range(1, 3001):  # polled at 1 kHz
        t = k / 1000
        report = stub.poll(t)
        if report is not None:
            assert report.delivered <= t + 1e-12 and report.delivered == pytest.approx(report.taken + 0.05)
            assert t - report.delivered < 1e-3 + 1e-12  # returned at the first poll after its delivery
            polled[report.index] = (t, report)
    # every report is delivered except those whose delivery falls in the drop-out: no report for 0.3 s
    expected = [k for k in range(int((3.0 - 0.05) * 30) + 1) if not 2.0 <= k / 30 + 0.05 < 2.3]
    assert sorted(polled) == expected
    assert np.max(np.diff([t for t, _ in sorted(polled.values(), key=lambda v: v[0])])) == pytest.approx(0.3 + 1 / 30,
                                                                                                         abs=2e-3)
    # noise: about 3 mm per axis around the truth at the time the report was taken (not when delivered)
    errors = np.array([r.positions["box"] - truth(r.taken) for _, r in polled.values() if not r.outlier])
    assert 0.0022 < errors.std() < 0.0038 and np.abs(errors.mean(axis=0)).max() < 0.001
    ghosts = [r for _, r in polled.values() if r.outlier]
    assert [r.index for r in ghosts] == [k for k in expected if 2.5 <= k / 30 < 2.6]
    assert all(r.positions["box"][0] - truth(r.taken)[0] > 0.98 for r in ghosts)
    # the reports do not depend on how often the stub is polled
    slow = stub.reset()
    for t in np.arange(0.02, 3.0, 0.02):
        r = slow.poll(t)
        if r is not None:
            np.testing.assert_array_equal(r.positions["box"], polled[r.index][1].positions["box"])
    assert slow.n_delivered_ < len(polled)  # at 50 Hz, some 30 Hz reports are superseded before being polled


def test_piecewise_motion_is_smooth_and_ends_shifted():
    m = piecewise_motion([0.0, 0.0, 0.0], [(0.5, 0.2, [0.1, 0.0, 0.0]), (1.0, 0.0, [0.0, 0.0, -0.05])])
    t = np.linspace(0.0, 1.5, 1501)
    x = np.array([m(ti) for ti in t])
    np.testing.assert_allclose(x[t <= 0.5], 0.0)
    np.testing.assert_allclose(x[-1], [0.1, 0.0, -0.05])
    v = np.gradient(x[:, 0], t)
    assert v.min() >= -1e-9 and abs(v[(t > 0.49) & (t < 0.502)]).max() < 5e-3  # monotone, starts at rest
    assert v.max() == pytest.approx(1.875 * 0.1 / 0.2, rel=1e-3)  # minimum jerk: peak 15/8 of the mean speed
    assert np.trapezoid(v, t) == pytest.approx(0.1, abs=1e-4)
    with pytest.raises(ValueError, match="moves\\[0\\] duration"):
        piecewise_motion([0, 0, 0], [(0.0, -1.0, [0, 0, 0])])


def test_perception_rejects_bad_arguments():
    truth = lambda t: {"a": np.zeros(3)}  # noqa: E731
    with pytest.raises(TypeError, match="truth must be callable"):
        PerceptionStub(3.0)
    with pytest.raises(ValueError, match="rate"):
        PerceptionStub(truth, rate=0.0)
    with pytest.raises(ValueError, match="dropouts\\[0\\]"):
        PerceptionStub(truth, dropouts=[(1.0, 0.5)])
    with pytest.raises(TypeError, match="outliers\\[0\\]"):
        PerceptionStub(truth, outliers=[(1.0, 2.0, 3, [0, 0, 0])])


# ------------------------------------------------------------------ the scenario (seed 0 of the short run)
@pytest.mark.slow  # uses a run of examples/online.py (a subprocess)
def test_no_compilation_after_the_first_cycle_and_every_fault_handled(short):
    """After prepare(), no Riccati function is built or compiled in the loop; the drop-out keeps the plan, the ghost
    cylinder (out of reach) is rejected with the last feasible plan kept, changes of passed via-points are ignored."""
    _, _, data = short
    assert data["riccati_functions_built_in_loop"] == 0  # over every seed and method, counted by control
    scenario, seed0 = data["scenario"], data["seed0"]
    cycles = seed0["cycles"]["GMR-based GP"]
    status = [c["status"] for c in cycles]
    assert len(cycles) == 150 and status.count("replanned") > 60  # 50 Hz over 3 s, 30 Hz perception
    d0, d1 = scenario["dropout_s"]
    assert all(c["status"] == "no update" for c in cycles if d0 + scenario["perception_latency_s"] <= c["t"] < d1)
    ghosts = [c for c in cycles if c["outlier"]]
    assert ghosts and all(c["status"] == "rejected" and "unreachable" in c["reasons"][-1] for c in ghosts)
    assert all(c["status"] != "rejected" for c in cycles if not c["outlier"])
    ignored = [c for c in cycles if c["ignored"]]
    initial = seed0["initial_via_points"]
    t_in = initial["times_s"][1] if "obstacle-in" in initial["labels"] else 0.9
    assert ignored and all(c["t"] > t_in - 0.2 for c in ignored) and "in the past" in ignored[0]["reasons"][0]
    # a rejected cycle keeps the plan of the last cycle that re-planned
    last = None
    for c in cycles:
        if c["status"] == "replanned":
            assert c["plan_from"] == pytest.approx(c["t"])
            last = c["t"]
        elif c["status"] == "rejected":
            assert last is not None and c["plan_from"] == pytest.approx(last)
    # re-planning avoided the box that slid into the route and reached the moved hole
    gp = data["per_seed"][0]["GMR-based GP"]
    assert data["per_seed"][0]["seed"] == 0 and not gp["collision"] and gp["clearance_m"] > 0.02


@pytest.mark.slow  # uses a run of examples/online.py (a subprocess)
def test_scenario_plan_once_hits_the_box_and_misses_the_hole(short):
    """By construction: the box ends in the route of the initial plan, the hole beyond its tolerance."""
    _, _, data = short
    scenario = data["scenario"]
    shift = np.linalg.norm(np.subtract(scenario["cylinder_end"], scenario["cylinder_start"]))
    assert shift > scenario["hole_tolerance_m"] > 0  # the inner radius less the peg's
    route = data["seed0"]["prior_route_obstacle_clearance_m"]  # seed 0's GMR mean, in the scene at t = 0 and after
    assert route["final"] < 0 <= route["initial"]
    # the box starts where the scene at t = 0 has it: test_the_page_animates_the_box_and_the_cylinder_... checks it
    moved = np.linalg.norm(np.subtract(scenario["box_end"], scenario["box_start"]))
    assert 0.10 <= moved <= 0.15


# ------------------------------------------------------------------ end to end
@pytest.mark.slow  # uses a run of examples/online.py (a subprocess)
def test_the_task_frames_replanner_moves_the_hole_frame_without_compiling(short):
    """The task-parameterized re-planner swaps its prior (the hole frame at the perceived cylinder) in the loop:
    nothing compiled, the ghost cylinder's prior rejected (its mean out of reach), the moved hole reached without a
    hole via-point, at a latency of the plain GMR-based GP's order."""
    _, _, data = short
    assert data["riccati_functions_built_in_loop"] == 0
    cycles = data["seed0"]["cycles"]["GMR-based GP (task frames)"]
    assert sum(c["status"] == "replanned" for c in cycles) > 60
    ghosts = [c for c in cycles if c["outlier"]]
    assert ghosts and all(c["status"] == "rejected" and "the new prior's mean" in c["reasons"][-1] for c in ghosts)
    assert all(c["status"] != "rejected" for c in cycles if not c["outlier"])
    frames, once = data["methods"]["GMR-based GP (task frames)"], data["methods"]["plan once"]
    assert frames["collision"] == 0.0 and frames["end_error_m"]["median"] < once["end_error_m"]["median"] / 2
    lat = data["latency"]["per_method"]
    assert lat["GMR-based GP (task frames)"]["median_s"] < lat["MOGP"]["median_s"]


@pytest.mark.slow  # uses a run of examples/online.py (a subprocess)
def test_short_run_writes_online_json_and_replanning_beats_plan_once(short):
    out, done, data = short
    assert set(data["methods"]) == {"plan once", "GMR-based GP", "MOGP", "GMR-based GP (task frames)"}
    assert data["n_seeds"] == 2
    for entry in data["methods"].values():
        assert {"task", "insertion", "clearance_m", "end_error_m", "stiffness_N_per_m"} <= set(entry)
        assert 0.0 <= entry["task"] <= 1.0
        assert set(entry["stiffness_N_per_m"]) == {"free", "obstacle", "approach", "insertion"}
    latency = data["latency"]
    assert {"median_s", "p99_s", "period_s"} <= set(latency) and latency["period_s"] == pytest.approx(0.02)
    assert 0 < latency["median_s"] <= latency["p99_s"]
    assert latency["median_over_period"] == pytest.approx(latency["median_s"] / latency["period_s"])
    once, gp, mogp = (data["methods"][m] for m in ("plan once", "GMR-based GP", "MOGP"))
    assert once["task"] == 0.0 and once["collision"] == 1.0  # the plan made at t = 0 runs into the slid box
    assert max(gp["task"], mogp["task"]) > once["task"]
    assert gp["collision"] == 0.0 and gp["clearance_m"]["min"] > 0.0
    assert gp["end_error_m"]["median"] < once["end_error_m"]["median"] / 2  # it followed the moved cylinder
    faults = data["faults"]
    assert faults["dropout"]["cycles"] > 0 and faults["dropout"]["kept_last_plan"] == faults["dropout"]["cycles"]
    u = faults["unreachable"]
    assert u["outlier_cycles"] > 0 and u["rejected_kept_last_plan"] == u["outlier_cycles"]
    assert faults["past_via_points"]["cycles_with_ignored"] > 0
    for name in ("online_paths.png", "online_stiffness.png", "online_latency.png", "online.html"):
        assert (out / name).stat().st_size > 10_000, name
    assert "GMR-based GP" in done.stdout and "re-planning latency" in done.stdout


@pytest.mark.slow  # uses a run of examples/online.py (a subprocess)
def test_the_page_animates_the_box_and_the_cylinder_to_where_they_went(short):
    import umsgpack

    out, _, data = short
    html = (out / "online.html").read_text(encoding="utf-8")
    blobs = re.findall(r'fetch\("data:application/octet-binary;base64,([A-Za-z0-9+/=]+)"\)', html)
    commands = [umsgpack.unpackb(base64.b64decode(b)) for b in blobs]
    (animation,) = [c for c in commands if c["type"] == "set_animation"]
    scenario = data["scenario"]  # the scene at t = 0 and at the end
    for suffix, start, end in (("scene/obstacle", scenario["box_start"], scenario["box_end"]),
                               ("scene/cylinder", scenario["cylinder_start"], scenario["cylinder_end"])):
        clip = next(a["clip"] for a in animation["animations"] if a["path"].endswith(suffix))
        keys = next(t["keys"] for t in clip["tracks"] if t["name"] == ".position")
        values = np.array([k["value"] for k in keys])
        np.testing.assert_allclose(values[0], start, atol=1e-6)
        np.testing.assert_allclose(values[-1], end, atol=1e-6)
    paths = {a["path"] for a in animation["animations"]}
    assert any(p.endswith("robot/peg") for p in paths) and any(p.endswith("robot_MOGP/peg") for p in paths)


@pytest.mark.slow  # a run of examples/online.py and headless Chromium
@pytest.mark.browser
def test_the_page_renders_both_robots_and_the_box(short, tmp_path, screenshot):
    out, _, _ = short
    img = screenshot(out / "online.html", tmp_path / "online.png", tmp_path / "profile")
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    orange = (r > 0.6) & (g > 0.25) & (g < 0.75 * r) & (b < 0.35 * r)  # MOGP's robot (tab:orange, shaded)
    green = (g > 0.3) & (r < 0.6 * g) & (b < 0.6 * g)  # the GMR-based GP's (tab:green)
    red = (r > 0.5) & (g < 0.35 * r) & (b < 0.35 * r)  # the box
    assert orange.mean() > 0.005 and green.mean() > 0.002 and red.mean() > 0.003, (orange.mean(), green.mean(),
                                                                                      red.mean())


# ------------------------------------------------------------------ command line
@pytest.mark.parametrize("args, message", [
    (["--seeds", "0"], "argument --seeds: expected a positive integer"),
    (["--workers", "two"], "argument --workers: expected a positive integer"),
    (["--seeds", "2.5"], "argument --seeds"),
])
@pytest.mark.slow  # runs examples/online.py as a subprocess
def test_bad_arguments_exit_2_with_one_line(tmp_path, args, message):
    done = _run("--out", str(tmp_path), *args, timeout=120)
    assert done.returncode == 2 and "Traceback" not in done.stderr
    assert message in done.stderr.strip().splitlines()[-1]  # argparse: the usage, then one line naming the argument
    assert not (tmp_path / "online.json").exists()


@pytest.mark.slow  # runs examples/online.py as a subprocess
def test_out_onto_a_file_exits_2(tmp_path):
    (tmp_path / "file").write_text("x")
    done = _run("--out", str(tmp_path / "file"), timeout=120)
    assert done.returncode == 2 and "argument --out" in done.stderr and "Traceback" not in done.stderr


@pytest.fixture(scope="module")
def panda():
    return robots.Panda()


def test_the_scenario_moves_the_box_and_the_hole_as_stated():
    s = replanning.Scenario()
    start, end = s.truth(0.0), s.truth(task.DURATION)
    np.testing.assert_allclose(start["obstacle"], s.initial_scene.obstacle.center, atol=1e-15)
    np.testing.assert_allclose(end["obstacle"][:2], task.route_point(s.box_fraction), atol=1e-12)
    np.testing.assert_allclose(end["cylinder"] - start["cylinder"], s.hole_move[2], atol=1e-12)
    mid = s.box_slide[0] + s.box_slide[1] / 2
    assert 0 < np.linalg.norm(s.truth(mid)["obstacle"] - start["obstacle"]) < np.linalg.norm(
        end["obstacle"] - start["obstacle"])
    # the perception of the scenario: its noise is the scenario's, its reports reproducible per random_state
    p, q = s.perception(4), s.perception(4)
    a, b = p.report(7), q.report(7)
    np.testing.assert_array_equal(a.positions["obstacle"], b.positions["obstacle"])
    assert p.noise_std == s.noise_std and s.to_dict()["reach_m"] == robots.panda.REACH

