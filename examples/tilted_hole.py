"""The tilted hole: demonstrations insert vertically, the new bore is tilted 25° — full pose vs two baselines.

    python examples/tilted_hole.py --out results/tilted_hole [--seeds 5]

Per seed: 5 generated demonstrations with orientation (robots.peg.tilted.make_pose_demos) → three models,
conditioned on the same via-poses (start; above the hole, at the rim and inside it, aligned with the tilted bore):

- "full pose": gmrgp.PoseGMRGP (R³ × S³), its posterior seen in one chart (gmrgp.PoseChart) → control's LQR on the
  6-D [position, rotation vector] with precision from the 6 × 6 tangent covariance → a pose plan (6 × 6 stiffness)
  → the operational-space controller following the plan's orientation;
- "naive quaternion": gmrgp.pose_eval.NaiveQuaternionGP (the 4 numbers fitted, normalised after), same chain;
- "position only": today's GMR-based GP on the positions, the peg held vertical (constant orientation gains).

Each plan is simulated on the Panda and judged kinematically (robots.peg.tilted.evaluate_pose_plan): the angle
between peg and bore axes when the tip crosses the rim, the final depth and offset, the smallest clearance to the
bore's wall (negative: the peg would go through it), inserted or not. Writes ``DIR/tilted_hole.json``,
``DIR/tilted_hole.png`` (peg-to-bore angle and rotational stiffness over time, seed 0) and ``DIR/tilted_hole.html``
(meshcat: the tilted bore and the three reproductions of seed 0 animated).
"""

from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

import numpy as np
from _cli import check_outputs, positive_int, save_figure, write_json

import control
import gmrgp
import robots
from gmrgp.pose.baselines import NaiveQuaternionGP
from robots.peg import task
from robots.peg import tilted as th

METHODS = ("full pose", "naive quaternion", "position only")
COLORS = {"full pose": "tab:green", "naive quaternion": "tab:orange", "position only": "tab:blue"}
N_DEMOS = 5
#: the task's explicit settings (as examples/peg_in_hole.py): bounds scaled to metres and radians, and a GMM
#: regularisation of 1e-5 (m², rad²) that keeps 5 demonstrations' 6 × 6 covariances well conditioned
BOUNDS = {"lengthscale_bounds": (0.05, 5.0), "noise_bounds": (1e-8, 1e-4)}
POSE_REG = 1e-5
CONTROL_WEIGHT, MIN_VARIANCE = 0.1, 1e-6


def _xy(demos: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    t = task.demo_times()[:, None]
    return np.tile(t, (len(demos), 1)), np.vstack(demos)


def fit_pose(demos: list[np.ndarray], dt: float, n_components: int = 4) -> gmrgp.PoseGMRGP:
    """The full-pose model (R³ × S³) on the demonstrations (each (100, 7))."""
    x, y = _xy(demos)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", gmrgp.BoundWarning)
        gmm = gmrgp.PoseGMM(n_components, reg=POSE_REG, max_iter=500).fit(np.hstack([x, y]), n_demos=len(demos))
        return gmrgp.PoseGMRGP(gmrgp.PoseGMR(gmm), lengthscales=0.5, isotropic_noise=True,  # the settings of its table
                               block_diagonal=False).fit(x, y, **BOUNDS)


def fit_naive(demos: list[np.ndarray], dt: float, n_components: int = 4) -> NaiveQuaternionGP:
    x, y = _xy(demos)
    return NaiveQuaternionGP(n_components, reg=POSE_REG).fit(x, y, len(demos))


def fit_position(demos: list[np.ndarray], dt: float, n_components: int = 4) -> gmrgp.GMRGP:
    """Today's GMR-based GP on the positions alone."""
    x, y = _xy(demos)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", gmrgp.BoundWarning)
        g3 = gmrgp.GaussianMixture(n_components, max_iter=500, reg=1e-8).fit(np.hstack([x, y[:, :3]]),
                                                                              n_demos=len(demos))
        return gmrgp.GMRGP(gmrgp.GMR(g3, 1), lengthscales=0.5, noise_variance=1e-6).fit(x, y[:, :3], **BOUNDS)


#: the three models of the comparison, in the order they are fitted
LEARNERS = {"full pose": fit_pose, "naive quaternion": fit_naive, "position only": fit_position}


def pose_plan(posterior, times: np.ndarray, start: np.ndarray | None = None) -> robots.CartesianPlan:
    """posterior (pose outputs) → one chart → 6-D tracking LQR → a pose plan with (T, 6, 6) stiffness (it starts at
    the chart's predicted start)."""
    chart = gmrgp.PoseChart.around(posterior, times[:, None])
    first = chart.predict(times[:1, None])[0][0]
    plan = control.plan_from_posterior(chart, times, np.r_[first, np.zeros(6)], R=CONTROL_WEIGHT,
                                       min_variance=MIN_VARIANCE, max_precision=1.0 / MIN_VARIANCE,
                                       terminal_weight="hold", jit=False)
    return robots.CartesianPlan.from_lqr(plan, base_rotation=th.rotation_from_quaternion(chart.base))


def position_plan(posterior, times: np.ndarray, start: np.ndarray) -> robots.CartesianPlan:
    plan = control.plan_from_posterior(posterior, times, np.r_[start, 0.0, 0.0, 0.0], R=CONTROL_WEIGHT,
                                       min_variance=MIN_VARIANCE, max_precision=1.0 / MIN_VARIANCE,
                                       terminal_weight="hold", jit=False)
    return robots.CartesianPlan.from_lqr(plan)


PLANNERS = {"full pose": pose_plan, "naive quaternion": pose_plan, "position only": position_plan}


def run_seed(seed: int, panda: robots.Panda, bore: th.TiltedBore, keep: bool = False) -> tuple[dict, dict | None]:
    """One seed (``robots.peg.tilted.run_tilted_seed``) as the JSON row, and with ``keep`` what the figures draw."""
    run = th.run_tilted_seed(seed, LEARNERS, PLANNERS, panda=panda, bore=bore, n_demos=N_DEMOS, keep=True)
    out = {"seed": seed, "via": run.via.to_dict(),
           "methods": {name: {**run.evaluations[name].to_dict(),
                              "stiffness_shape": list(run.evaluations[name].plan.stiffness.shape)}
                       for name in METHODS}}
    kept = {"demos": run.draw.demos, "via": run.via, "evaluations": run.evaluations,
            "plans": {name: e.plan for name, e in run.evaluations.items()}}
    return out, kept if keep else None


def summarise(runs: list[dict]) -> dict:
    table = {}
    for name in METHODS:
        rows = [r["methods"][name] for r in runs]
        table[name] = {
            "inserted": f"{sum(r['inserted'] for r in rows)}/{len(rows)}",
            "rim_angle_deg_mean": float(np.nanmean([r["rim_angle_deg"] for r in rows])),
            "rim_angle_deg_max": float(np.nanmax([r["rim_angle_deg"] for r in rows])),
            "min_wall_clearance_mm": 1000 * float(np.min([r["min_wall_clearance"] for r in rows])),
            "final_depth_mm_mean": 1000 * float(np.mean([r["final_depth"] for r in rows])),
            "final_offset_mm_max": 1000 * float(np.max([r["final_offset"] for r in rows])),
            "max_tracking_error_mm": 1000 * float(np.max([r["max_tracking_error"] for r in rows])),
        }
    return table


def figure(path: Path, kept: dict, bore: th.TiltedBore) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_a, ax_k) = plt.subplots(1, 2, figsize=(12, 4.2))
    for name in METHODS:
        log = kept["evaluations"][name].log
        axes = th.peg_axes(log.tool_rotation)
        angle = np.degrees(np.arccos(np.clip(axes @ bore.axis, -1.0, 1.0)))
        ax_a.plot(log.t, angle, color=COLORS[name], label=name)
        plan = kept["plans"][name]
        k = plan.stiffness
        rot = np.trace(k[:, 3:, 3:], axis1=1, axis2=2) / 3 if plan.has_orientation else np.full(len(k), np.nan)
        ax_k.semilogy(plan.times[:-1], rot, color=COLORS[name], label=name)
    h_tip = bore.local(kept["evaluations"]["full pose"].log.tool_position)[0]
    t_rim = kept["evaluations"]["full pose"].log.t[np.argmax(h_tip <= 0)]
    for ax in (ax_a, ax_k):
        ax.axvline(t_rim, color="0.5", ls=":", lw=1)
        ax.set_xlabel("time (s)")
    ax_a.set_ylabel("angle between peg and bore axes (°)")
    ax_a.set_title("peg vs tilted bore (dotted: the full-pose tip at the rim)")
    ax_a.legend()
    ax_k.set_ylabel("rotational stiffness tr(K_rr)/3 (1/s²)")
    ax_k.set_title("rotational stiffness of the plan (position only: constant)")
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)
    return path


def meshcat_page(path: Path, panda: robots.Panda, kept: dict, bore: th.TiltedBore) -> Path:
    from robots.viz import SceneViewer

    viewer = SceneViewer(panda, meshes="collision", camera_position=(1.2, 0.3, 0.32), camera_target=(0.55, 0.25, 0.3))
    viewer.add_tilted_bore("tilted bore", bore.rim, bore.axis, bore.inner_radius, bore.depth)
    viewer.add_demos([d[:, :3] for d in kept["demos"]])
    viewer.add_via_points(kept["via"].poses[:, :3])
    first = True
    for name in METHODS:
        log = kept["evaluations"][name].log
        robot = None if first else name
        if not first:
            viewer.add_robot(name, color=COLORS_RGB[name])
        viewer.add_trajectory(name, log.tool_position, COLORS_RGB[name])
        viewer.animate(log, robot=robot)
        first = False
    return Path(viewer.save_html(path))


COLORS_RGB = {"full pose": (0.17, 0.63, 0.17), "naive quaternion": (1.0, 0.5, 0.05),
              "position only": (0.12, 0.47, 0.71)}


def run(out: Path, n_seeds: int, progress: bool) -> dict:
    panda = robots.Panda()
    bore = th.tilted_bore()
    runs, kept = [], None
    seeds = range(n_seeds)
    if progress:
        from tqdm import tqdm

        seeds = tqdm(seeds, desc="tilted hole", file=sys.stderr)
    for seed in seeds:
        row, k = run_seed(seed, panda, bore, keep=seed == 0)
        runs.append(row)
        kept = k if k is not None else kept
    result = {"tilt_deg": float(np.degrees(th.TILT)), "n_demos": N_DEMOS, "seeds": n_seeds,
              "bore": {"rim": bore.rim.tolist(), "axis": bore.axis.tolist(), "inner_radius": bore.inner_radius},
              "peg_radius": panda.peg_radius, "summary": summarise(runs), "runs": runs}
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "tilted_hole.json", result)
    result["figures"] = [str(figure(out / "tilted_hole.png", kept, bore)),
                         str(meshcat_page(out / "tilted_hole.html", panda, kept, bore))]
    return result


def print_table(result: dict) -> None:
    print(f"tilted hole ({result['tilt_deg']:.0f}°), {result['seeds']} seeds, kinematic judge")
    print(f"{'method':18s} {'inserted':>9s} {'rim angle mean/max (°)':>23s} {'min wall clearance (mm)':>24s}")
    for name, row in result["summary"].items():
        print(f"{name:18s} {row['inserted']:>9s} {row['rim_angle_deg_mean']:11.2f} / {row['rim_angle_deg_max']:<9.2f}"
              f" {row['min_wall_clearance_mm']:24.2f}")


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("results/tilted_hole"), help="output folder")
    parser.add_argument("--seeds", type=positive_int, default=5, help="number of seeds (default: 5)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)
    check_outputs(parser, folders={"--out": args.out})
    result = run(args.out, args.seeds, progress=not args.no_progress)
    print_table(result)
    print(f"wrote {args.out / 'tilted_hole.json'} and " + ", ".join(result["figures"]))
    return result


if __name__ == "__main__":
    main()
