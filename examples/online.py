"""Online adaptation: re-plan the peg-in-hole motion while the Panda moves, when perception reports a changed scene.

    python examples/online.py --out results_online [--seeds 20] [--workers 2]

During the motion the box slides sideways into the planned route (at t = 0.6 s) and later the cylinder is moved a
few centimetres on the table (t = 1.2 s). A perception stub (``robots.perception``) reports the box and the
cylinder at 30 Hz with 3 mm of noise and 50 ms of latency; the task's via-point rule is re-applied to every
report and a ``control.RecedingPlanner`` re-plans from the measured state at 50 Hz inside the 1 kHz simulation
(``robots.simulate``'s callback switches the controller with ``set_plan``, blended over 5 ms). Compared over the
seeds: the plan made once at t = 0 for the initial scene (GMR-based GP), re-planning with the GMR-based GP,
re-planning with MOGP, and re-planning with the task-parameterized GMR-based GP (``_peg.frame_learners``, fitted on
the seed's demonstrations with the hole at three positions), which moves the hole's frame to every perceived cylinder
(``RecedingPlanner.update(..., prior=model.at_frames(frames))``) instead of a via-point for the hole. Faults in the
scenario: perception drops out for 0.3 s (the last plan is kept), one burst of reports puts the cylinder out of reach
(rejected, the last feasible plan is kept), and perceived changes of via-points already passed are ignored
(reported). Writes

- ``DIR/online.json``: per method task success, insertion, collision, clearance, end error, stiffness per phase;
  the re-planning latency per cycle (median, 99th percentile, as a fraction of the period; ``latency`` over the
  cycles of every re-planning method, ``latency.per_method`` each; the planner's ``update`` alone in wall time,
  its ``cpu``: median and p99 of the update's CPU time (``time.thread_time``: what a cycle costs when the machine is
  shared and the process pre-empted), and ``with_switch``: the whole cycle with the via-point rule and the
  controller's ``set_plan``), the faults seen,
  ``riccati_functions_built_in_loop`` (Riccati functions built or compiled after ``prepare``, over every run: 0)
  and ``seed0`` (its cycles, its initial via-points, the prior mean's clearance to the box at t = 0 and at the end);
- ``DIR/online_paths.png`` (seed 0, with the moving objects), ``DIR/online_stiffness.png``,
  ``DIR/online_latency.png`` (every re-planning cycle of the run);
- ``DIR/online.html``: the meshcat page animating the box, the cylinder and one robot per re-planning method.
"""

from __future__ import annotations

import argparse
import sys
import time
from functools import partial
from pathlib import Path

import _peg
import numpy as np
from _cli import check_outputs, machine, positive_int, save_figure, write_json
from _plots import METHOD_COLORS, plot_stiffness

import control
import robots
from robots.peg import online as replanning
from robots.peg import task
from robots.peg.online import METHODS, Cycle, Scenario, events, faults_summary, latency_summary, method_summary
from robots.peg.runs import SeedRun

COLORS = {"plan once": "tab:gray", "GMR-based GP": METHOD_COLORS["GMR-based GP"], "MOGP": METHOD_COLORS["MOGP"],
          "GMR-based GP (task frames)": "tab:red"}


def make_planner() -> partial:
    """``control.RecedingPlanner`` with the experiment's plan settings (the same as the plan made before the motion,
    ``_peg.plan_settings``): ``robots.peg.online``'s planner factory."""
    return partial(control.RecedingPlanner, settings=_peg.plan_settings())


def seed0_record(first: SeedRun) -> dict:
    """Seed 0 in detail: every cycle of the re-planning methods, the initial via-points, the prior's clearance."""
    def cycle(c: Cycle) -> dict:
        return {"t": c.t, "status": c.status, "outlier": c.outlier, "plan_from": c.plan_from,
                "ignored": list(c.ignored), "reasons": list(c.reasons)}

    initial = first.details["initial_via"]
    return {"cycles": {m: [cycle(c) for c in first.method_runs()[m].cycles] for m in METHODS[1:]},
            "initial_via_points": {"labels": list(initial.labels), "times_s": initial.times.tolist()},
            "prior_route_obstacle_clearance_m": first.details["prior_route_clearance"]}


# ---------------------------------------------------------------------------------------------------- outputs
def run(out: Path, n_seeds: int = 20, workers: int = 2, scenario: Scenario = Scenario(), figures: bool = True,
        html: bool = True, progress: bool = True) -> dict:
    """Run every seed on ``workers`` joblib processes (``workers == 1``: here, one after the other; never more busy
    processes than ``workers``: the latency is timed); seed 0 comes back with its logs and models (about 7 MB) for
    the figures and the page. Writes online.json, the figures and the page; returns what online.json holds."""
    from joblib import Parallel, delayed
    from tqdm import tqdm

    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    bar = tqdm(total=n_seeds, desc="seeds", unit="seed", disable=not progress, file=sys.stderr)
    jobs = Parallel(n_jobs=min(workers, n_seeds), return_as="generator_unordered")(
        delayed(replanning.run_online_seed_in_process)(s, _peg.learners(), make_planner(), scenario=scenario,
                                                       keep=s == 0, riccati_counter=control.riccati_functions_built,
                                                       frame_learners=_peg.frame_learners())
        for s in range(n_seeds))
    results = []
    for r in jobs:
        results.append(r)
        bar.update()
    bar.close()
    first = next(r for r in results if r.seed == 0)
    results = [r if r is not first else r.light() for r in results]
    results.sort(key=lambda r: r.seed)
    metrics = {"methods": {m: method_summary([r.method_runs()[m] for r in results]) for m in METHODS},
               "latency": latency_summary(results, scenario.period), "n_seeds": n_seeds,
               "faults": faults_summary(results, scenario), "scenario": scenario.to_dict(),
               "events_seed0": events(first.method_runs()["GMR-based GP"].cycles, scenario),
               "riccati_functions_built_in_loop": sum(r.method_runs()[m].built_in_loop for r in results
                                                      for m in METHODS),
               "seed0": seed0_record(first),
               "per_seed": [{"seed": r.seed, **{m: {"task": e.task_success, "collision": bool(e.obstacle_collision),
                                                   "clearance_m": e.obstacle_clearance,
                                                   "end_error_m": e.via_point_error["end"]}
                                               for m, e in ((m, r.evaluations[m]) for m in METHODS)}}
                            for r in results]}
    if figures:
        metrics["figures"] = make_figures(first, results, scenario, out)
    if html:
        metrics["html"] = str(save_html(first, robots.Panda(), scenario, out / "online.html"))
    metrics["wall_time_s"] = time.perf_counter() - t_start
    metrics["machine"] = machine()  # the time is this machine's, at this load
    write_json(out / "online.json", metrics)
    return metrics


def _footprint(ax, box, **kw):
    lo, hi = box.lower, box.upper
    ax.plot([lo[0], hi[0], hi[0], lo[0], lo[0]], [lo[1], lo[1], hi[1], hi[1], lo[1]], **kw)


def _circle(ax, cyl, **kw):
    a = np.linspace(0, 2 * np.pi, 60)
    for r in (cyl.inner_radius, cyl.outer_radius):
        ax.plot(cyl.base_center[0] + r * np.cos(a), cyl.base_center[1] + r * np.sin(a), **kw)


def _paths(plt, first: SeedRun, scenario: Scenario, path: Path) -> Path:
    fig, (top, side) = plt.subplots(1, 2, figsize=(12, 5.2), width_ratios=(1, 1.6))
    s0, s1 = scenario.initial_scene, scenario.final_scene
    _footprint(top, s0.obstacle, color="tab:red", ls=":", lw=1.2, label="box at t = 0 (planned for)")
    _footprint(top, s1.obstacle, color="tab:red", lw=1.5, label=f"box from t = {sum(scenario.box_slide):.1f} s")
    _circle(top, s0.cylinder, color="tab:blue", ls=":", lw=1)
    _circle(top, s1.cylinder, color="tab:blue", lw=1.5)
    for d in first.draw.demos:
        top.plot(d[:, 0], d[:, 1], color="0.75", lw=0.8)
    for name, r in first.method_runs().items():
        e = r.evaluation
        tip = r.log.tool_position
        top.plot(tip[:, 0], tip[:, 1], color=COLORS[name], lw=2,
                 label=f"{name} ({'success' if e.task_success else 'failure'})")
        side.plot(r.log.t, tip[:, 2], color=COLORS[name], lw=2, label=name)
    top.set(xlabel="x [m]", ylabel="y [m]", title="Top view (seed 0; dotted: the objects at t = 0)")
    top.set_aspect("equal")
    top.legend(fontsize=7, loc="lower right")
    side.axhline(s1.obstacle.upper[2], color="tab:red", lw=1, label="box top")
    side.axhline(s1.cylinder.rim_height, color="tab:blue", lw=1, ls="--", label="rim")
    for name, (a, b) in (("box slides", scenario.box_slide), ("cylinder moves", scenario.hole_move[:2]),
                         ("drop-out", (scenario.dropout[0], scenario.dropout[1] - scenario.dropout[0])),
                         ("ghost", (scenario.outlier[0], scenario.outlier[1] - scenario.outlier[0]))):
        side.axvspan(a, a + b, color={"drop-out": "0.8", "ghost": "tab:pink"}.get(name, "0.9"), lw=0)
        side.text(a + b / 2, 1.045 if name == "ghost" else 1.01, name, transform=side.get_xaxis_transform(),
                  ha="center", fontsize=7)
    via = first.via
    used = np.array([lab != "above-hole" for lab in via.labels])
    side.plot(via.times[used], via.positions[used, 2], "o", color="red", ms=4, label="via-points (final scene)")
    side.plot(via.times[~used], via.positions[~used, 2], "o", mfc="none", color="red", ms=5,
              label="above-hole (not used)")
    side.set(xlabel="t [s]", ylabel="tip height z [m]", xlim=(0, task.DURATION))
    side.legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)
    return path


def _stiffness(plt, first: SeedRun, scenario: Scenario, path: Path) -> Path:
    fig, ax = plt.subplots(figsize=(9, 4.5))
    plot_stiffness(ax, {name: r.log for name, r in first.method_runs().items()}, COLORS, lw=1.2)
    for name, t in (("box slides", scenario.box_slide[0]), ("cylinder moves", scenario.hole_move[0]),
                    ("drop-out", scenario.dropout[0])):
        ax.axvline(t, color="k", ls=":", lw=0.8)
        ax.text(t, 1.01, name, transform=ax.get_xaxis_transform(), ha="center", fontsize=7)
    ax.set_title("Stiffness along the motion (seed 0): re-planning re-shapes it around the moved objects", pad=14)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)
    return path


def _latency(plt, results: list[SeedRun], scenario: Scenario, path: Path) -> Path:
    fig, ax = plt.subplots(figsize=(8, 4.2))
    period_ms = 1e3 * scenario.period
    for name in METHODS[1:]:
        cycles = [c for r in results for c in r.method_runs()[name].cycles if c.status == "replanned"]
        lat = 1e3 * np.array([c.latency for c in cycles])
        ax.hist(lat, bins=np.geomspace(0.2, 2 * period_ms, 50), color=COLORS[name], alpha=0.6,
                label=f"{name}: median {np.median(lat):.2f} ms, p99 {np.percentile(lat, 99):.2f} ms")
        full = 1e3 * np.array([c.cycle_s for c in cycles])
        ax.hist(full, bins=np.geomspace(0.2, 2 * period_ms, 50), histtype="step", color=COLORS[name], lw=1.2,
                label=f"{name}, whole cycle (+ rule, set_plan): median {np.median(full):.2f} ms")
    ax.axvline(period_ms, color="red", lw=1.2, label=f"re-planning period {period_ms:.0f} ms")
    ax.set_xscale("log")
    ax.set(xlabel="latency per re-planning cycle [ms] (filled: the planner's update; outline: the whole cycle)",
           ylabel="cycles",
           title=f"Re-planning latency ({len(results)} seeds, every cycle that re-planned)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)
    return path


def make_figures(first: SeedRun, results: list[SeedRun], scenario: Scenario, out: Path) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return [str(_paths(plt, first, scenario, out / "online_paths.png")),
            str(_stiffness(plt, first, scenario, out / "online_stiffness.png")),
            str(_latency(plt, results, scenario, out / "online_latency.png"))]


def save_html(first: SeedRun, panda: robots.Panda, scenario: Scenario, path: Path) -> Path:
    """The meshcat page: the moving box and cylinder, one robot per re-planning method, every method's path."""
    from matplotlib.colors import to_rgb

    from robots.viz import SceneViewer

    viewer = SceneViewer(panda, scenario.initial_scene, meshes="collision",
                         robot_color=to_rgb(COLORS["GMR-based GP"]))
    viewer.add_robot("MOGP", color=to_rgb(COLORS["MOGP"]))
    for name, r in first.method_runs().items():
        viewer.add_trajectory(name, r.log.tool_position, color=to_rgb(COLORS[name]))
    viewer.add_via_points(first.via.positions)
    viewer.animate(first.method_runs()["GMR-based GP"].log, fps=30, scene_at=scenario.scene_at)
    viewer.animate(first.method_runs()["MOGP"].log, fps=30, robot="MOGP")
    viewer.save_html(path)
    viewer.close()
    return path


def print_table(metrics: dict) -> None:
    rows = [("method", "task", "insertion", "collision", "clearance cm", "end err mm", "K obst N/m", "K ins N/m")]
    for name, e in metrics["methods"].items():
        k = e["stiffness_N_per_m"]
        rows.append((name, f"{e['task']:.0%}", f"{e['insertion']:.0%}", f"{e['collision']:.0%}",
                     f"{100 * e['clearance_m']['median']:.1f}", f"{1000 * e['end_error_m']['median']:.1f}",
                     f"{k['obstacle']['median']:.0f}", f"{k['insertion']['median']:.0f}"))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    print(f"\n{metrics['n_seeds']} seeds in {metrics['wall_time_s']:.1f} s (medians over seeds)")
    for r in rows:
        print("  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths))))
    for name, lat in metrics["latency"]["per_method"].items():
        cpu = lat.get("cpu")
        cpu_text = "" if cpu is None else (f"; CPU time median {1e3 * cpu['median_s']:.2f} ms, p99 "
                                           f"{1e3 * cpu['p99_s']:.2f} ms")
        print(f"re-planning latency, {name}: median {1e3 * lat['median_s']:.2f} ms, p99 {1e3 * lat['p99_s']:.2f} ms"
              f" = {lat['median_over_period']:.1%} / {lat['p99_over_period']:.1%} of the "
              f"{1e3 * lat['period_s']:.0f} ms period ({lat['cycles']} cycles){cpu_text}")


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("results_online"), help="output folder")
    parser.add_argument("--seeds", type=positive_int, default=20, help="number of seeds (default 20)")
    parser.add_argument("--workers", type=positive_int, default=2, help="processes (default 2)")
    parser.add_argument("--no-html", action="store_true", help="skip the meshcat page")
    parser.add_argument("--no-figures", action="store_true", help="skip the figures")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)
    check_outputs(parser, folders={"--out": args.out})
    metrics = run(args.out, args.seeds, args.workers, figures=not args.no_figures, html=not args.no_html,
                  progress=not args.no_progress)
    print_table(metrics)
    print(f"wrote {args.out / 'online.json'} and the figures in {args.out}")
    return metrics


if __name__ == "__main__":
    main()
