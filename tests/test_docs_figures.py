"""The figures the docs quote for a run come from the file that run wrote: each table is read from its page and
compared, cell by cell, with the run's JSON in docs/data/ (at the precision printed: a number agrees when it is
the file's value rounded to its last printed digit), and so are the run times and counts quoted in the text."""

import json
import os
import re
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
UNITS = {"%": 0.01, "cm/s": 0.01, "cm": 0.01, "mm": 1e-3, "m/s": 1.0, "N/m": 1.0, "s": 1.0, "°": 1.0, "N": 1.0,
         "N s": 1.0, "": 1.0}
NUMBER = r"[−-]?\d{1,3}(?: \d{3})+|[−-]?\d+(?:\.\d+)?"  # "1 680" (a thin thousands space) or "6.0"


def data(name: str) -> dict:
    return json.loads((REPO / "docs" / "data" / name).read_text(encoding="utf-8"))


def page(name: str) -> str:
    return (REPO / "docs" / name).read_text(encoding="utf-8")


def table(text: str, first_header: str) -> dict[str, list[str]]:
    """The rows of the Markdown table whose header starts with ``| first_header |``: method -> cells."""
    lines = text.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith(f"| {first_header} |"))
    rows = {}
    for line in lines[start + 2:]:
        if not line.startswith("|"):
            break
        cells = [c.strip().strip("*").strip() for c in line.strip("|").split("|")]
        rows[cells[0]] = cells[1:]
    return rows


def numbers(cell: str) -> list[tuple[float, float]]:
    """The numbers of a cell in SI units with their printing tolerance, one unit of the last printed digit (a value
    may be rounded twice: 1534.98 printed as 1535, then as 1 540); an integer's last printed digit is its last
    non-zero one (stiffness is printed to 10 N/m: 648 as 650). "1400 / 2780 / 1590 N/m", "6.0 cm", "65 %",
    "−3.4 cm (collides)", "1 680 / 7 580", "0.3°, 0.6 mm" (a unit after each number or one for all)."""
    cell = cell.split("(")[0]
    units = "|".join(re.escape(u) for u in sorted(UNITS, key=len, reverse=True) if u)
    found = re.findall(rf"({NUMBER})\s*({units})?(?![\w/])", cell)
    last = next((u for _, u in reversed(found) if u), "")
    out = []
    for text, unit in found:
        scale = UNITS[unit or last]
        text = text.strip().replace(" ", "").replace("−", "-")
        digits = text.lstrip("-")
        step = (10.0 ** -len(text.split(".")[1]) if "." in text  # integers: the unit of their last non-zero digit
                else 10.0 ** (len(digits) - len(digits.rstrip("0"))) if digits.strip("0") else 1.0)
        out.append((float(text) * scale, step * scale * (1 + 1e-9)))
    return out


def agrees(cell: str, *values: float) -> bool:
    got = numbers(cell)
    return len(got) == len(values) and all(abs(v - n) <= tol for (n, tol), v in zip(got, values))


#: The main example's runs and the header of their tables: the default (teacher) timing and the legacy one.
PEG_RUNS = [("peg_in_hole.json", "method", "the run took"), ("peg_in_hole_legacy.json", "method (legacy)",
                                                                "the legacy run took")]


@pytest.mark.parametrize("name, header, took", PEG_RUNS)
def test_the_peg_in_hole_table_is_the_runs_file(name, header, took):
    run = data(name)
    rows = table(page("peg-in-hole.md"), header)
    assert set(rows) == set(run["summary"])
    for method, cells in rows.items():
        m = run["summary"][method]
        k = {phase: m["stiffness_per_phase"][phase]["N_per_m"]["median"] for phase in ("free", "obstacle", "insertion")}
        expected = [(m["success_rate"],), (m["task_success_rate"],), (m["obstacle_clearance"]["median"],),
                    (m["via_point_error"]["end"]["median"],), (k["free"], k["obstacle"], k["insertion"]),
                    (m["push_displacement"]["free"]["median"], m["push_displacement"]["via-point"]["median"])]
        if m["rim_speed"] and m["rim_speed"]["n"]:
            expected += [(m["rim_speed"]["median"],),
                         (m["approach_angle_deg"]["median"], m["axis_distance_above_rim"]["median"])]
        for cell, values in zip(cells, expected):
            assert agrees(cell, *values), (method, cell, values)
    quoted = re.search(rf"{took} (\d+) s \(`wall_time_s`\)", " ".join(page("peg-in-hole.md").split()))
    assert quoted and int(quoted.group(1)) == round(run["wall_time_s"]) and run["config"]["plant"]


@pytest.mark.parametrize("name, header, took", [("peg_in_hole.json", "method", "(0.5 ms plant) took"),
                                                ("peg_in_hole_legacy.json", "method (legacy)",
                                                 "(legacy timing, 0.5 ms plant) took")])
def test_the_contact_pages_physical_table_is_the_same_runs_file(name, header, took):
    run = data(name)
    text = page("contact.md")
    rows = table(text, header)  # the first table of the page whose header starts with "| header |"
    assert set(rows) == set(run["physical"])
    for method, cells in rows.items():
        p, m = run["physical"][method], run["summary"][method]
        expected = [(m["success_rate"],), (p["insertion_rate"],), (p["agreement_rate"],), (p["jam_rate"],),
                    (p["collision_rate"],), (p["median_peak_force_N"], p["median_raw_peak_force_N"]),
                    (p["median_impulse_Ns"],)]
        if p["median_time_to_insert_s"] is not None:
            expected.append((p["median_time_to_insert_s"],))
        for cell, values in zip(cells, expected):
            assert agrees(cell, *values), (method, cell, values)
    boxes = re.findall(r"GMR drives the peg into the box \((\d+) N, raw\)", " ".join(text.split()))
    assert any(agrees(b, run["physical"]["GMR"]["median_box_force_N"]) for b in boxes), boxes
    quoted = re.search(re.escape(took) + r" (\d+) s", " ".join(text.split()))
    assert quoted and int(quoted.group(1)) == round(run["wall_time_s"])


ONLINE_ROWS = {"plan once at t = 0 (GMR-based GP)": "plan once", "re-planning, GMR-based GP": "GMR-based GP",
               "re-planning, MOGP": "MOGP", "re-planning, GMR-based GP (task frames)": "GMR-based GP (task frames)"}


def test_the_online_table_and_fault_counts_are_the_runs_file():
    run = data("online.json")
    text = page("online.md")
    rows = table(text, "method")
    assert set(rows) == set(ONLINE_ROWS)
    for label, cells in rows.items():
        m = run["methods"][ONLINE_ROWS[label]]
        k = {phase: m["stiffness_N_per_m"][phase]["median"] for phase in ("free", "obstacle", "insertion")}
        expected = [(m["task"],), (m["insertion"],), (m["collision"],), (m["clearance_m"]["median"],),
                    (m["end_error_m"]["median"],), (k["free"], k["obstacle"], k["insertion"])]
        for cell, values in zip(cells, expected):
            assert agrees(cell.replace("+", ""), *values), (label, cell, values)
    flat = " ".join(text.split())
    assert f"all {run['faults']['dropout']['cycles']} cycles of the drop-outs" in flat
    assert f"({run['faults']['unreachable']['outlier_cycles']} cycles rejected" in flat
    took = re.search(r"the run took (\d+) s, its `wall_time_s`", flat)
    assert took and int(took.group(1)) == round(run["wall_time_s"])


POSE_ROWS = {"full-pose GMR-based GP (`PoseGMRGP`)": "pose_gmrgp",
             'naive "Euclidean quaternion" GMR-based GP': "naive_quaternion_gmrgp",
             "GMR prior (`PoseGMR`, no via-poses)": "gmr_prior",
             "tangent-space ProMP (one chart at the Fréchet mean)": "tangent_promp"}


def test_the_baxter_pose_table_is_the_runs_file():
    run = data("pose.json")
    rows = table(page("pose.md"), "method")  # the leave-one-out table, the page's first "| method |" table
    assert set(rows) == set(POSE_ROWS) and run["n_demos"] == 8
    for label, cells in rows.items():
        m = run["methods"][POSE_ROWS[label]]
        for cell, value in zip(cells, (m["position_rmse_mm"], m["angle_median_deg"], m["angle_mean_deg"])):
            assert agrees(cell, value), (label, cell, value)  # the header gives the units: mm, °


def test_the_baxter_task_frames_tables_are_the_runs_file():
    run = data("task_frames.json")["summary"]
    text = page("task_frames.md")
    rows = table(text, "method")  # positions: the page's first "| method |" table
    names = {label: re.sub(r": `\w+`$", "", label.split(" (= ")[0]) for label in rows}  # without the class name
    assert set(names.values()) == set(run)
    for label, cells in rows.items():
        m = run[names[label]]
        assert cells[0] == m["setting"]
        rmse = numbers(cells[1].replace("(median", "/"))
        for (n, tol), v in zip(rmse, (m["rmse_m_mean"], m["rmse_m_median"])):
            assert abs(100 * v - n) <= tol, (label, cells[1])
        assert agrees(cells[2], 100 * m["rmse_task_m_mean"]) and agrees(cells[3], *(100 * np.asarray(
            m["closest_to_frame_origin_m_median"]))), label
    angles = table(text[text.index("| method | given | orientation error"):], "method")
    for label, cells in angles.items():
        m = run[label]
        assert agrees(cells[1], m["angle_median_deg_median"]) and agrees(cells[2], m["angle_mean_deg_mean"]), label


def test_the_cost_pages_measured_table_is_the_runs_file():
    """docs/cost.md's "Measured" table against bench_statespace.py's JSON: each engine's MLE (CPU and wall), its
    evaluations, one evaluation (and the numpy filter's, same run) and the peak memory; the fits without warm starts
    and the numpy filter's fit."""
    run = data("statespace.json")["runs"]
    text = page("cost.md")
    by_label = {}
    for line in text[text.index("| engine | T | MLE, CPU |"):].splitlines()[2:]:
        if not line.startswith("|"):
            break
        cells = [c.strip() for c in line.strip("|").split("|")]
        by_label[(cells[0], int(cells[1].replace(",", "")))] = cells[2:]
    assert len(by_label) == len(run) + sum(bool(r.get("direct")) for r in run) + sum(
        "mle_cpu_s" in (r.get("numpy_filter") or {}) for r in run)  # no row without its run
    for r in run:
        label = r["engine"] + (" (compiled)" if r.get("filter") == "compiled" else "")
        cells = by_label[(label, r["samples_per_demo"])]
        assert agrees(cells[0], r["mle_cpu_s"]) and agrees(cells[1], r["mle_s"]), (label, cells)
        assert cells[2].split()[0] == str(r["evaluations"]), (label, cells[2])
        assert agrees(cells[3], 1e3 * r["evaluation_cpu_s"]), (label, cells[3])  # ms
        assert agrees(cells[5], r["peak_bytes"] / 1e6), (label, cells[5])  # MB
        if r.get("numpy_filter"):
            assert agrees(cells[4], 1e3 * r["numpy_filter"]["evaluation_cpu_s"]), (label, cells[4])
            if "mle_cpu_s" in r["numpy_filter"]:
                ref = by_label[("statespace, numpy filter", r["samples_per_demo"])]
                assert agrees(ref[0], r["numpy_filter"]["mle_cpu_s"]) and agrees(ref[1], r["numpy_filter"]["mle_s"])
        if r.get("direct"):
            direct = by_label[("… without warm starts", r["samples_per_demo"])]
            assert agrees(direct[0], r["direct"]["mle_cpu_s"]) and agrees(direct[1], r["direct"]["mle_s"])
            assert direct[2] == str(r["direct"]["evaluations"])


def test_the_pipeline_rows_are_the_runs_files():
    """The real-B pipeline's hot-path row (docs/cost.md) and the letter-B row (docs/benchmarks.md) against the
    bench_gmrgp.py runs they quote: the ratio to the paper's 111 s and the CPU times."""
    real = data("bench_gmrgp_real_b.json")["pipeline"]
    row = next(line for line in page("cost.md").splitlines() if line.startswith("| real-B pipeline (EM C = 6"))
    measured = row.split("|")[3]
    ratio, rest = measured.split("× in CPU time (", 1)
    assert agrees(ratio, 111.0 / real["total_cpu_s"]), measured
    assert agrees(rest.split(" ms")[0], 1e3 * real["total_cpu_s"]), measured
    assert agrees(rest.split("EM ")[1].split(" ms")[0], 1e3 * real["em_cpu_s"]), measured
    assert agrees(rest.split("MLE ")[1].split(" ms")[0], 1e3 * real["mle_cpu_s"]), measured
    synthetic = data("bench_gmrgp.json")["pipeline"]
    row = next(line for line in page("benchmarks.md").splitlines() if line.startswith("| letter-B pipeline: EM"))
    cell = row.split("|")[2]
    assert agrees(cell.split(" ms CPU")[0], 1e3 * synthetic["total_cpu_s"]), cell
    assert f"{synthetic['em_iterations']:.0f} iterations" in row
    assert f"({synthetic['mle_evaluations']:.0f} evaluations" in row


def test_the_baxter_pose_frames_ratios_are_the_runs_file():
    """The targets' ratios of the task-parameterized pose GMR-based GP, over the whole motion and per window."""
    file = data("task_frames.json")
    ratios, windows = file["target_ratios"], list(file["windows"])
    text = page("task_frames.md")
    rows = table(text[text.index("| ratio | whole motion"):], "ratio")
    expected = {"position / GMR-based GP + start + origin": (
                    ratios["position_rmse_mean"], ratios["position_rmse_median"],
                    *[ratios["position_rmse_window"][w] for w in windows]),
                "orientation / GMR-based GP (pose) + start + origin": (
                    ratios["orientation_mean"], ratios["orientation_median"],
                    *[ratios["orientation_window"][w] for w in windows])}
    assert set(rows) == set(expected)
    for label, cells in rows.items():
        values = [numbers(c)[0][0] for c in cells]
        assert len(values) == len(expected[label])
        for cell, v in zip(cells, expected[label]):
            assert agrees(cell.replace("×", ""), v), (label, cell, v)


@pytest.mark.parametrize("cell, values", [("1400 / 2780 / 1590 N/m", (1396.0, 2776.0, 1587.0)), ("65 %", (0.65,)),
                                          ("−3.4 cm (collides)", (-0.034,)), ("1 680 / 7 580", (1681.6, 7576.8)),
                                          ("95.7", (95.726,)), ("0.3°, 0.6 mm", (0.2806, 5.56e-4))])
def test_a_printed_number_agrees_with_its_value_at_the_printed_precision(cell, values):
    assert agrees(cell, *values)
    assert not agrees(cell, *[1.4 * v for v in values])  # a value beyond the printed precision does not


VALVE = Path(os.environ.get("GMRGP_BAXTER_VALVE", REPO.parent / "shared" / "data" / "baxter_valve")) / \
    "BaxterValveDemos2.mat"


@pytest.mark.skipif(not VALVE.exists(), reason="the Baxter valve data (../shared/data/baxter_valve) is absent")
def test_the_baxter_spread_per_window_is_the_datas():
    """The demonstrations' spread per 5 s window seen from the world and from each frame (RMS distance to the mean
    position over the 8 demonstrations; mean geodesic angle to the Fréchet mean orientation), as the page prints."""
    import gmrgp
    from gmrgp.pose.manifolds import frechet_mean, geodesic_angle

    demos = gmrgp.read_task_demos(VALVE, output_rows=(1, 2, 3, 4, 5, 6, 7))
    frames = [gmrgp.pose_frames_from_affine(f) for f in demos.frames]
    world = np.stack(demos.y)
    local = np.stack([f.to_local(y) for f, y in zip(frames, demos.y)]).transpose(1, 0, 2, 3)  # (2, 8, 200, 7)
    views = {"world": world, "frame 1 (valve)": local[0], "frame 2 (fixed)": local[1]}
    windows = list(data("task_frames.json")["windows"].values())
    text = page("task_frames.md")
    rows = table(text[text.index("| seen from | 0–5 s"):], "seen from")
    assert set(rows) == set(views)
    for name, cells in rows.items():
        v = views[name]
        dist = np.linalg.norm(v[..., :3] - v[..., :3].mean(0), axis=2)
        angle = np.stack([geodesic_angle(v[:, k, 3:], frechet_mean(v[:, k, 3:])[None]) for k in range(v.shape[1])], 1)
        for cell, (a, b) in zip(cells, windows):
            assert agrees(cell.replace("/", " "), float(np.sqrt(np.mean(dist[:, a:b] ** 2))),
                          float(np.degrees(angle[:, a:b].mean()))), (name, cell)


@pytest.mark.skipif(not VALVE.exists(), reason="the Baxter valve data (../shared/data/baxter_valve) is absent")
def test_the_baxter_bound_of_the_whole_motion_is_the_datas():
    """Exact up to 15 s and the other 7 demonstrations' mean after: the whole-motion RMSE (mean over the folds) and
    its ratio to the plain GMR-based GP's, as the page prints."""
    import gmrgp

    y = np.stack(gmrgp.read_task_demos(VALVE).y)  # (8, 200, 3)
    err = np.stack([np.linalg.norm(y[i] - np.delete(y, i, 0).mean(0), axis=1) for i in range(len(y))])
    err[:, :150] = 0.0
    bound = float(np.mean(np.sqrt(np.mean(err ** 2, axis=1))))
    reference = data("task_frames.json")["summary"]["GMR-based GP + start + origin"]["rmse_m_mean"]
    text = page("task_frames.md")
    cells = table(text[text.index("| bound (leave one out)"):], "bound (leave one out)")[
        "exact until 15 s, then the other 7 demonstrations' mean"]
    assert agrees(cells[0], 100 * bound) and agrees(cells[1].replace("×", ""), bound / reference)


def test_the_online_cpu_latency_table_is_the_runs_file():
    run = data("online_latency.json")
    rows = table(page("online.md"), "model (CPU time)")
    assert set(rows) == set(run["latency"]["per_method"])
    for method, cells in rows.items():
        cpu = run["latency"]["per_method"][method]["cpu"]
        assert agrees(cells[0], 1e3 * cpu["median_s"]) and agrees(cells[1], 1e3 * cpu["p99_s"]), method


def test_the_reuse_and_posterior_benchmark_rows_are_the_runs_files():
    control, core = data("bench_control.json"), data("bench_gmrgp_posterior.json")
    rows = table(page("benchmarks.md"), "what")
    cycle = next(cells for name, cells in rows.items() if name.startswith("re-planning cycle"))
    r = control["replanning"]
    def first(cell: str, *values: float) -> bool:  # the leading numbers ("p99" is one too)
        return all(abs(v - n) <= tol for (n, tol), v in zip(numbers(cell), values))

    assert first(cycle[0], 1e3 * r["median_cpu_s"], 1e3 * r["p99_cpu_s"])
    assert first(cycle[1], 1e3 * r["from_scratch"]["median_cpu_s"])
    assert first(cycle[2], r["median_cpu_s"] / r["from_scratch"]["median_cpu_s"], 99, r["p99_cpu_s"] / 0.004)
    posterior = next(cells for name, cells in rows.items() if name.startswith("GMR-based GP posterior mean"))
    assert agrees(posterior[0], 1e3 * core["posterior_1000"]["median_cpu_s"])
    assert agrees(posterior[2], core["posterior_1000_floor_ratio_cpu"])
    flat = " ".join(page("benchmarks.md").split())
    assert f"is {core['posterior_1000_floor_ratio_cpu']:.2f} × its arithmetic floor" in flat
    assert f"{core['posterior_1000_repeated_inputs']['median_cpu_s'] * 1e6:.0f} µs" in flat
