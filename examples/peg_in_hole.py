"""The peg-in-hole experiment on a simulated Franka Panda (the paper's Section 4), end to end.

    python examples/peg_in_hole.py --out results [--seeds 20] [--workers 2] [--timing teacher|legacy]

Demonstrations -> GMR-based GP / MOGP / GMR -> precision -> CasADi LQR -> Cartesian impedance on the Panda, in a
new situation (the cylinder 20 cm lower, a box in the way). Repeats over random seeds (demonstrations, start
pose, via-point jitter) and writes

- ``DIR/metrics.json``: per method, success rate, obstacle clearance, via-point errors, stiffness per phase,
  displacement under a standard push (10 N for 0.2 s), torque saturation; and every run's raw numbers;
- ``DIR/trajectories_3d.png``, ``DIR/outputs_vs_time.png``, ``DIR/stiffness.png`` (seed 0);
- ``DIR/peg_in_hole.html``: the meshcat scene with the reproductions, to open in a browser with no server.

With ``--plant mujoco`` (the default) every reproduction also runs on the MuJoCo plant of the same scene (a bore of
0.5 mm radial clearance with a 2 mm chamfer, friction 0.3; ``robots.physics``) and is judged physically
(``robots.contact``: insertion at >= 90 % of the depth, jam, contact with the box; contact forces): metrics.json
gains ``physical`` (per method, with the agreement rate of the kinematic and physical verdicts) and the table its
physical columns. ``--plant pinocchio``: the kinematic judge alone.

With ``--robot franky-sim`` every method's plan also runs through franky (libfranka's protocol) on a simulated FR3:
franky-sim started as separate processes on loopback addresses (``--robot-jobs``, 2 by default, each serving a
batch of runs), like a robot on the network, with the same scene and bore in its MuJoCo world
(``robots.franka_sim``), in franky's Cartesian impedance controller (``--robot-mode impedance``, default) or the
project's operational-space controller through franky's torque interface (``--robot-mode torque``). franky-sim
steps once per state the client answered (``--pacing lockstep``, default: the physics does not depend on the
machine's load, and a run takes what its CPU work takes) or on the wall clock (``--pacing realtime``): metrics.json
gains ``franka`` (per method: insertion, jam, box contact, forces, agreement with the kinematic and MuJoCo
verdicts, and ``would_stop``: how often, when and why a real FR3 would have stopped; ``robots.limits``) and the
table its columns.

``--robot-ip ADDRESS`` runs the plans on a real FR3 instead. Not run by the project; read docs/franka.md first:
FCI enabled and the robot unlocked, the external enable (e-stop) device in your hand for every run, the workspace
clear and the scene where the plans expect it, every plan tried on franky-sim first (its ``would_stop`` column
empty). The runner sets the collision thresholds of ``robots.limits.DEFAULT_COLLISION`` with
``set_collision_behavior``, approaches each plan's start by a joint motion at 20 % of the robot's dynamics and
checks every plan against the FR3's reach and joint limits before it moves.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

import _peg
import numpy as np
from _cli import check_outputs, machine, positive_int, save_figure, write_json
from _plots import METHOD_COLORS, plot_stiffness, shade_phases

import robots
from robots.peg import judge, task
from robots.peg import runs as experiment
from robots.peg.runs import SeedRun

METHODS = tuple(experiment.METHODS)
SIDE_BY_SIDE_M = 1.4  # the second robot of the page stands this far along y (the tables, 1.4 m wide, abut)


def run(out: Path, n_seeds: int = 20, workers: int = 2, push: task.PushSpec = task.PushSpec(),
        spec: task.SeedSpec = task.SeedSpec(), figures: bool = True, html: bool = True, progress: bool = True,
        plant: str = "mujoco", robot: str | None = None, robot_mode: str = "impedance",
        robot_ip: str | None = None, robot_jobs: int = 2, pacing: str = "lockstep") -> dict:
    """Run the experiment and write its outputs to ``out``; returns the metrics written to metrics.json.

    Every seed runs on ``workers`` joblib processes (``workers == 1``: here, one after the other); seed 0 comes back
    with its logs, plans and posteriors (about 12 MB), which make the figures and the page. With ``robot``
    ("franky-sim", or ``robot_ip``) every seed keeps its plans, which then run through franky (``_franka``).
    """
    from joblib import Parallel, delayed
    from tqdm import tqdm

    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    specs = [spec] + [replace(spec, seed=s) for s in range(1, n_seeds)]
    learners, planner = _peg.learners(), _peg.planner()
    bar = tqdm(total=n_seeds, desc="seeds", unit="seed", disable=not progress, file=sys.stderr)
    jobs = Parallel(n_jobs=min(workers, n_seeds), return_as="generator_unordered")(
        delayed(experiment.run_seed_in_process)(sp, learners, planner, push=push,
                                                keep=sp is spec or robot is not None, plant=plant)
        for sp in specs)
    runs, plans = [], {}
    for r in jobs:
        if robot is not None:
            plans[r.seed] = {name: e.plan for name, e in r.evaluations.items()}
            r = r if r.seed == spec.seed else r.light()
        runs.append(r)
        bar.update()
    bar.close()
    first = next(r for r in runs if r.seed == spec.seed)  # kept: the figures' seed
    runs = [r.light() for r in runs]
    runs.sort(key=lambda r: r.seed)
    metrics = {"config": _peg.config(push, spec), "n_seeds": n_seeds,
               "summary": {name: task.summarise([r.evaluations[name] for r in runs]) for name in METHODS},
               "runs": [r.to_dict() for r in runs]}
    if plant == "mujoco":  # issue 19: physical verdicts and forces, and their agreement with the kinematic judge
        metrics["physical"] = {name: judge.summarise_physical(
            [r.physical[name] for r in runs], [r.evaluations[name].success for r in runs]) for name in METHODS}
        metrics["config"]["plant"] = judge.plant_config()
        metrics["config"]["physical_controller"] = experiment.physical_controller(spec.timing)
        metrics["config"]["force_threshold_N"] = judge.FORCE_THRESHOLD_N
    if robot is not None:  # issue 27: the plans through franky on the robot stack
        import _franka

        from gmrgp.io import atomic_write
        from robots.peg import franka as franka_peg

        stack = _franka.run_on_franka(plans, task.new_situation_scene(), mode=robot_mode, robot_ip=robot_ip,
                                      progress=progress, jobs=robot_jobs, pacing=pacing)
        kinematic = {name: [r.evaluations[name].success for r in runs] for name in METHODS}
        mujoco = ({name: [r.physical[name].inserted for r in runs] for name in METHODS} if plant == "mujoco"
                  else {name: None for name in METHODS})
        metrics["franka"] = {name: franka_peg.summarise_franka(stack["evaluations"][name], kinematic[name],
                                                               mujoco[name]) for name in METHODS}
        metrics["franka_runs"] = {name: [e.to_dict() for e in v] for name, v in stack["evaluations"].items()}
        metrics["config"]["franka"] = {**stack["config"], "wall_time_s": stack["wall_time_s"],
                                       "n_runs": stack["n_runs"], "n_communication_errors": stack["n_errors"],
                                       "n_connection_retries": stack["n_connection_retries"]}
        metrics = _franka.plain(metrics)
        with atomic_write(out / "franka_table.md", "w", encoding="utf-8") as fh:
            fh.write(_franka.table_markdown(metrics))
    if figures:
        metrics["figures"] = make_figures(first, out)
    if html:
        metrics["html"] = str(save_scene_html(first, robots.Panda(), out / "peg_in_hole.html"))
    metrics["wall_time_s"] = time.perf_counter() - t_start
    metrics["machine"] = machine()  # the time is this machine's, at this load
    write_json(out / "metrics.json", metrics)
    return metrics


# ---------------------------------------------------------------------------------------------------- figures
def _box_edges(lower, upper):
    c = np.array([[x, y, z] for x in (lower[0], upper[0]) for y in (lower[1], upper[1]) for z in (lower[2], upper[2])])
    pairs = [(i, j) for i in range(8) for j in range(i + 1, 8) if np.sum(c[i] != c[j]) == 1]
    return [c[[i, j]] for i, j in pairs]


def _cylinder_lines(cyl, n=40):
    a = np.linspace(0, 2 * np.pi, n)
    lines = []
    for r in (cyl.inner_radius, cyl.outer_radius):
        for z in (cyl.base_center[2], cyl.rim_height):
            lines.append(np.c_[cyl.base_center[0] + r * np.cos(a), cyl.base_center[1] + r * np.sin(a), np.full(n, z)])
    return lines


def _paths_3d(plt, first: SeedRun, path: Path) -> Path:
    demos, via = first.draw.demos, first.via
    scene, old = task.new_situation_scene(), task.demonstration_scene()
    fig = plt.figure(figsize=(9, 7.5))
    ax = fig.add_subplot(projection="3d")
    for d in demos:
        ax.plot(*d.T, color="0.6", lw=1)
    for seg in _box_edges(scene.obstacle.lower, scene.obstacle.upper):
        ax.plot(*seg.T, color="tab:red", lw=1)
    for line in _cylinder_lines(scene.cylinder):
        ax.plot(*line.T, color="tab:gray", lw=0.8)
    for line in _cylinder_lines(old.cylinder):
        ax.plot(*line.T, color="0.8", lw=0.6, ls=":")
    for name, e in first.evaluations.items():
        ax.plot(*e.log.tool_position.T, color=METHOD_COLORS[name], lw=2,
                label=f"{name} ({'success' if e.success else 'failure'})")
    ax.scatter(*via.positions.T, color="red", s=30, depthshade=False, label="via-points")
    ax.set(xlabel="x [m]", ylabel="y [m]", zlabel="z [m]", title="Peg-tip paths of the simulated Panda (seed 0)")
    ax.set_box_aspect(np.ptp(np.vstack([np.vstack(demos), via.positions, [[0.3, -0.4, 0.0]]]), axis=0))
    ax.view_init(elev=18, azim=-60)
    ax.legend(loc="upper left", fontsize=8)
    fig.text(0.01, 0.01, "gray: demonstrations (cylinder on its pedestal, dotted); red box: obstacle", fontsize=8)
    save_figure(fig, path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path


def _outputs_vs_time(plt, first: SeedRun, path: Path) -> Path:
    demos, via, methods = first.draw.demos, first.via, first.evaluations
    t, td = task.plan_times(first.draw.timing), task.demo_times(first.draw.timing)
    fig, axes = plt.subplots(3, len(methods), figsize=(4 * len(methods), 7.5), sharex=True, sharey="row")
    for j, (name, e) in enumerate(methods.items()):
        mean, cov = first.posteriors[name].predict(t[:, None])
        sd = np.sqrt(np.diagonal(cov, axis1=1, axis2=2))
        for i, label in enumerate("xyz"):
            a = axes[i, j]
            for d in demos:
                a.plot(td, d[:, i], color="0.7", lw=1)
            a.fill_between(t, mean[:, i] - sd[:, i], mean[:, i] + sd[:, i], color=METHOD_COLORS[name], alpha=0.25)
            a.plot(t, mean[:, i], color=METHOD_COLORS[name], lw=1.5, label="mean ± σ")
            a.plot(e.log.t, e.log.tool_position[:, i], "k--", lw=0.8, label="simulated tip")
            used = [k for k, lab in enumerate(via.labels) if name != "GMR" and (lab != "above-hole" or "+" in name)]
            a.plot(via.times[used], via.positions[used, i], "o", color="red", ms=4, label="via-points")
            if j == 0:
                a.set_ylabel(f"{label} [m]")
            if i == 0:
                a.set_title(name)
        axes[-1, j].set_xlabel("t [s]")
    axes[0, 0].legend(fontsize=7, loc="best")
    fig.suptitle("Each output over time (seed 0): demonstrations in gray, ±1σ tube, via-points in red")
    fig.tight_layout()
    save_figure(fig, path, dpi=100)
    plt.close(fig)
    return path


def _stiffness(plt, first: SeedRun, path: Path) -> Path:
    fig, ax = plt.subplots(figsize=(9, 4.5))
    shade_phases(ax, task.phases(first.via), first.via.times)
    plot_stiffness(ax, {name: e.log for name, e in first.evaluations.items()}, METHOD_COLORS)
    ax.set_title("Cartesian stiffness along the reproduction (seed 0; dotted: via-point times)", pad=16)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)
    return path


def make_figures(first: SeedRun, out: Path) -> list[str]:
    """The experiment's figures for one run (seed 0): 3-D paths, outputs over time, stiffness over time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return [str(_paths_3d(plt, first, out / "trajectories_3d.png")),
            str(_outputs_vs_time(plt, first, out / "outputs_vs_time.png")),
            str(_stiffness(plt, first, out / "stiffness.png"))]


def save_scene_html(first: SeedRun, panda: robots.Panda, path: Path) -> Path:
    """The meshcat page: scene, demonstrations, every method's path, the GMR-based GP's tube, and two robots
    reproducing the motion at the same time side by side, the GMR-based GP's (green, on the left) and the MOGP's
    (orange, on the right, in its own copy of the scene 1.4 m along y), with a legend.

    Each robot is an entry of the meshcat controls (``robot``: GMR-based GP, ``robot_MOGP``): tick one off to
    see one at a time. Collision meshes keep the two-robot page small (~2 MB). With a physical
    run (``--plant mujoco``) the GMR-based GP's robot plays its MuJoCo run, the bore is drawn transparent and the
    contact forces are arrows.
    """
    from matplotlib.colors import to_rgb

    from robots.viz import SceneViewer

    rgb = {name: to_rgb(c) for name, c in METHOD_COLORS.items()}  # the figures' colours
    # the MOGP robot beside the first one, in its own copy of the scene (in one place the two would z-fight);
    # the camera looks at the middle of the two tables, from the front, so both holes show
    viewer = SceneViewer(panda, task.new_situation_scene(), meshes="collision", robot_color=rgb["GMR-based GP"],
                         camera_position=(1.55, SIDE_BY_SIDE_M / 2, 1.0), camera_target=(0.45, SIDE_BY_SIDE_M / 2, 0.1))
    viewer.add_robot("MOGP", color=rgb["MOGP"], offset=(0.0, SIDE_BY_SIDE_M, 0.0))
    viewer.add_demos(first.draw.demos)
    t = task.plan_times(first.draw.timing)
    for name, e in first.evaluations.items():
        viewer.add_trajectory(name, e.log.tool_position, color=rgb[name])
    if "MOGP" in first.evaluations:
        viewer.add_trajectory("MOGP", first.evaluations["MOGP"].log.tool_position, color=rgb["MOGP"], robot="MOGP")
    viewer.add_legend({"left robot: GMR-based GP" + (" (MuJoCo run, contact forces red)" if first.physical else ""):
                       rgb["GMR-based GP"], "right robot: MOGP": rgb["MOGP"],
                       **{f"path: {name}": rgb[name] for name in first.evaluations}, "demonstrations": (0.55,) * 3})
    mean, cov = first.posteriors["GMR-based GP"].predict(t[:, None])
    viewer.add_covariance_tube("GMR-based GP tube", mean, cov, color=rgb["GMR-based GP"], every=10)
    viewer.add_via_points(first.via.positions)
    physical = (first.physical or {}).get("GMR-based GP")
    if physical is not None and physical.log is not None:  # issue 19: the physical run, forces, the bore seen through
        viewer.add_bore(robots.physics.MujocoPlant(panda, task.new_situation_scene()))
        viewer.animate(physical.log, fps=30)
        viewer.add_contact_forces(physical.log, fps=30)
    else:
        viewer.animate(first.evaluations["GMR-based GP"].log, fps=30)
    if "MOGP" in first.evaluations:
        viewer.animate(first.evaluations["MOGP"].log, fps=30, robot="MOGP")
    viewer.save_html(path)
    viewer.close()
    return path


def print_table(metrics: dict) -> None:
    """The results per method (medians over the seeds) on stdout."""
    rows = [("method", "insertion", "task", "from top", "clearance cm", "end err mm", "K free N/m", "K obst N/m",
             "K ins N/m", "push free cm", "push via cm", "rim speed m/s", "saturated", "would stop", "first reason")]
    for name, e in metrics["summary"].items():
        k, push = e["stiffness_per_phase"], e.get("push_displacement", {})
        rows.append((name, f"{e['success_rate']:.0%}", f"{e['task_success_rate']:.0%}",
                     f"{e['entered_from_top_rate']:.0%}",
                     f"{100 * e['obstacle_clearance']['median']:.1f}",
                     f"{1000 * e['via_point_error']['end']['median']:.1f}",
                     *(f"{k[ph]['N_per_m']['median']:.0f}" for ph in ("free", "obstacle", "insertion")),
                     *(f"{100 * push[p]['median']:.1f}" if p in push else "-" for p in ("free", "via-point")),
                     f"{e['rim_speed']['median']:.2f}" if e["rim_speed"] else "-",
                     f"{e['torque_saturation']['median']:.0f}", *_stop_cells(e)))
    print(f"\n{metrics['n_seeds']} seeds in {metrics['wall_time_s']:.1f} s (medians over seeds)")
    _print_rows(rows)
    if "physical" in metrics:  # issue 19: the physical columns, the kinematic verdict beside them
        rows = [("method", "kinematic", "physical", "agree", "jam", "box contact", "over limit", "peak N", "max peak N",
                 "RMS N", "impulse N s", "wall N", "box N", "rim cm/s", "t insert s", "would stop", "first reason")]
        for name, p in metrics["physical"].items():
            med = [p[k] for k in ("median_peak_force_N", "max_peak_force_N", "median_rms_force_N",
                                  "median_impulse_Ns", "median_max_wall_force_N", "median_box_force_N")]
            speed = p["median_rim_speed"]
            rows.append((name, f"{metrics['summary'][name]['success_rate']:.0%}", f"{p['insertion_rate']:.0%}",
                         f"{p['agreement_rate']:.0%}", f"{p['jam_rate']:.0%}", f"{p['collision_rate']:.0%}",
                         f"{p['n_over_limit']}",
                         *("-" if v is None else f"{v:.1f}" if i != 3 else f"{v:.3f}" for i, v in enumerate(med)),
                         "-" if speed is None else f"{100 * speed:.1f}",
                         "-" if p["median_time_to_insert_s"] is None else f"{p['median_time_to_insert_s']:.1f}",
                         *_stop_cells(p)))
        print("\nphysical judge (MuJoCo; bore clearance {clearance_mm} mm, chamfer {chamfer_mm} mm, friction "
              "{friction}; over limit: runs whose 30 Hz sensor force exceeds {threshold} N):".format(
                  threshold=judge.FORCE_THRESHOLD_N, **metrics["config"]["plant"]))
        _print_rows(rows)
    if "franka" in metrics:  # issue 27: the robot stack beside the plants
        cfg = metrics["config"]["franka"]
        rows = [("method", "kinematic", "MuJoCo", "franky-sim", "agree kin", "agree MuJoCo", "jam", "box",
                 "would stop", "first reason", "peak N", "track mm")]
        for name, f in metrics["franka"].items():
            mujoco = metrics.get("physical", {}).get(name, {}).get("insertion_rate")
            rows.append((name, f"{metrics['summary'][name]['success_rate']:.0%}",
                         "-" if mujoco is None else f"{mujoco:.0%}", f"{f['insertion_rate']:.0%}",
                         f"{f['agreement_kinematic']:.0%}",
                         f"{f['agreement_mujoco']:.0%}" if "agreement_mujoco" in f else "-",
                         f"{f['jam_rate']:.0%}", f"{f['collision_rate']:.0%}", *_stop_cells(f),
                         f"{f['median_peak_force_N']:.1f}",
                         f"{1000 * f['median_max_tracking_error_m']:.1f}"))
        print(f"\nthrough franky on {cfg['robot']} ({cfg['mode']} mode; {cfg['n_runs']} runs in "
              f"{cfg['wall_time_s']:.0f} s, {cfg['n_communication_errors']} communication errors):")
        _print_rows(rows)


def _stop_cells(entry: dict) -> tuple[str, str]:
    """The would-stop columns of a summary (``robots.limits.stop_rates``): the rate and the most frequent reason."""
    if "would_stop_rate" not in entry:  # a metrics.json written before the column
        return "-", "-"
    reasons = entry["would_stop_reasons"]
    return f"{entry['would_stop_rate']:.0%}", max(reasons, key=reasons.get) if reasons else "-"


def _print_rows(rows) -> None:
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    for r in rows:
        print("  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths))))


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("results"), help="output folder (default: results)")
    parser.add_argument("--seeds", type=positive_int, default=20, help="number of robustness runs (default 20)")
    parser.add_argument("--workers", type=positive_int, default=2, help="processes (default 2)")
    parser.add_argument("--no-html", action="store_true", help="skip the meshcat page")
    parser.add_argument("--timing", choices=sorted(task.TIMINGS), default=task.DEFAULT_TIMING,
                        help="the demonstrations' timing: teacher (default: 1 cm/s through the rim, the press "
                             "bounded to 5 N on the physical plant) or legacy (the earlier tables' 3 s task)")
    parser.add_argument("--plant", choices=("mujoco", "pinocchio"), default="mujoco",
                        help="mujoco (default): also judge every run physically, with contact; pinocchio: kinematic "
                             "judge only")
    parser.add_argument("--robot", choices=("franky-sim",), default=None,
                        help="also run every plan through franky on franky-sim, a simulated FR3 served on loopback")
    parser.add_argument("--robot-ip", metavar="ADDRESS", default=None,
                        help="run the plans on the real FR3 at ADDRESS (read docs/franka.md's safety notes first)")
    parser.add_argument("--robot-mode", choices=("impedance", "torque"), default="impedance",
                        help="franky's impedance controller (default) or the project's through the torque interface")
    parser.add_argument("--robot-jobs", type=positive_int, default=2,
                        help="franky-sim servers run in parallel, each on its own loopback address (default 2)")
    parser.add_argument("--pacing", choices=("lockstep", "realtime"), default="lockstep",
                        help="franky-sim's loop: lockstep (default: a step per answered state, as fast as the machine "
                             "allows, whatever its load) or realtime (franky-sim's wall clock)")
    args = parser.parse_args(argv)
    if args.robot is not None and args.robot_ip is not None:
        parser.error("give --robot franky-sim or --robot-ip ADDRESS, not both")
    check_outputs(parser, folders={"--out": args.out})
    robot = "fr3" if args.robot_ip is not None else args.robot
    metrics = run(args.out, args.seeds, args.workers, spec=task.SeedSpec(timing=args.timing), html=not args.no_html,
                  plant=args.plant, robot=robot, robot_mode=args.robot_mode, robot_ip=args.robot_ip,
                  robot_jobs=args.robot_jobs, pacing=args.pacing)
    print_table(metrics)
    print(f"wrote {args.out / 'metrics.json'} and the figures in {args.out}")
    return metrics


if __name__ == "__main__":
    main()
