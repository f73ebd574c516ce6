"""Benchmark: the full-pose posterior (R³ × S³) against the position-only one, measured in the same run.

    python examples/bench_pose.py [--json bench_pose.json] [--repeat 7]

Both are fitted on the same 5 generated peg-in-hole demonstrations with orientation (robots.peg.tilted), C = 6,
conditioned on the same 5 via-points (poses, resp. their positions), and predict mean and marginal covariance at
N = 1000 times: gmrgp.PoseGMRGP (6 × 6 tangent covariances, the GMR's mean quaternion by Newton's method on S³, each
Σ̂_ℓ transported per time) and gmrgp.GMRGP on the positions (3 × 3). The pose model is timed with its defaults
(block-diagonal kernel, one noise variance per tangent dimension), with the coupled kernel (isotropic_noise=True,
block_diagonal=False, the former defaults) and with the one-step mean quaternion (PoseGMR(max_iter=1)). Every call
predicts at other inputs than the model's last call (two grids alternate), so no model reuses its last prediction;
the models are timed in turns, call by call, so that the machine's load falls on all of them alike. The goal is a
ratio <= 4 of the median CPU times (time.thread_time; wall times beside). BLAS on one thread.
"""

from __future__ import annotations

import argparse
import time
import warnings
from pathlib import Path

import numpy as np
from _cli import check_outputs, machine, positive_int, update_bench, write_json
from threadpoolctl import threadpool_limits

import gmrgp
from robots.peg import task
from robots.peg import tilted as th

GOAL = 4.0
N_POINTS = 1000


def models(n_components: int = 6, n_demos: int = 5) -> dict:
    """{name: conditioned model}: the pose model's three variants and the position-only reference."""
    demos = th.make_pose_demos(n_demos, 0)
    t = task.demo_times("legacy")[:, None]
    x, y = np.tile(t, (n_demos, 1)), np.vstack(demos)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # EM's iteration cap: the timing does not depend on it
        gmm = gmrgp.PoseGMM(n_components, reg=1e-5, max_iter=100).fit(np.hstack([x, y]), n_demos=n_demos)
        g3 = gmrgp.GaussianMixture(n_components, reg=1e-8, max_iter=100).fit(np.hstack([x, y[:, :3]]), n_demos=n_demos)
    idx = [0, 25, 50, 75, 99]
    xv, yv = t[idx], demos[1][idx]
    gmr = gmrgp.PoseGMR(gmm)
    pose = {"pose": gmrgp.PoseGMRGP(gmr, lengthscales=0.5, noise_variance=[1e-6] * 6),
            "pose_coupled": gmrgp.PoseGMRGP(gmr, lengthscales=0.5, noise_variance=[1e-6, 1e-6], isotropic_noise=True,
                                            block_diagonal=False),
            "pose_one_step": gmrgp.PoseGMRGP(gmrgp.PoseGMR(gmm, max_iter=1), lengthscales=0.5,
                                             noise_variance=[1e-6] * 6)}
    out = {name: m.condition(xv, yv, 1e-6) for name, m in pose.items()}
    out["pose_gmr"] = gmr
    out["position"] = gmrgp.GMRGP(gmrgp.GMR(g3, 1), lengthscales=0.5, noise_variance=1e-6).condition(xv, yv[:, :3],
                                                                                                   1e-6)
    return out


def timings(fitted: dict, repeat: int) -> dict:
    """Per model: median and minimum wall time (perf_counter) and CPU time of this thread (thread_time) of
    ``predict`` at N_POINTS times, seconds; the models in turns, each call at the other of two grids."""
    grids = [np.linspace(0.03, 3.0, N_POINTS)[:, None], np.linspace(0.03, 3.0, N_POINTS)[:, None] + 1e-9]
    wall = {name: [] for name in fitted}
    cpu = {name: [] for name in fitted}
    for k in range(repeat + 2):  # the first two rounds warm up (per-thread workspaces, caches)
        for name, model in fitted.items():
            x = grids[k % 2]
            t0, c0 = time.perf_counter(), time.thread_time()
            model.predict(x)
            if k >= 2:
                cpu[name].append(time.thread_time() - c0)
                wall[name].append(time.perf_counter() - t0)
    return {name: {"median_s": float(np.median(wall[name])), "min_s": float(np.min(wall[name])),
                   "cpu_median_s": float(np.median(cpu[name])), "cpu_min_s": float(np.min(cpu[name]))}
            for name in fitted}


LABELS = {"pose": "full pose, D=6 tangent (PoseGMRGP, defaults)",
          "pose_coupled": "  coupled kernel, isotropic noise (former defaults)",
          "pose_one_step": "  defaults, one-step mean quaternion (max_iter=1)",
          "pose_gmr": "  the pose GMR alone (mean quaternion, transports)",
          "position": "position only, D=3 (GMRGP): the reference"}


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json", type=Path, default=Path("bench_pose.json"), help="output JSON (default: %(default)s)")
    parser.add_argument("--bench-json", type=Path, default=Path("bench.json"), help="the collected benchmark rows")
    parser.add_argument("--repeat", type=positive_int, default=7, help="repetitions, × 50 calls (default: 7)")
    args = parser.parse_args(argv)
    check_outputs(parser, files={"--json": args.json, "--bench-json": args.bench_json})
    with threadpool_limits(limits=1, user_api="blas"):
        rows = timings(models(), 50 * args.repeat)
    reference = rows["position"]["cpu_median_s"]
    ratios = {name: row["cpu_median_s"] / reference for name, row in rows.items()}  # CPU medians: robust to
    print(f"{'posterior N=1000, C=6, V=5 (mean + marginal cov)':58s} {'CPU med (ms)':>12s} {'wall min':>9s} "  # load
          f"{'wall med':>9s} {'ratio':>6s}")
    for name, row in rows.items():
        print(f"{LABELS[name]:58s} {1e3 * row['cpu_median_s']:12.3f} {1e3 * row['min_s']:9.3f} "
              f"{1e3 * row['median_s']:9.3f} {ratios[name]:6.2f}")
    ratio = ratios["pose"]
    wall_ratio = rows["pose"]["min_s"] / rows["position"]["min_s"]
    print(f"full pose / position only = {ratio:.2f} (CPU medians; wall minima {wall_ratio:.2f}; coupled "
          f"{ratios['pose_coupled']:.2f}, one-step mean {ratios['pose_one_step']:.2f}; goal <= {GOAL:g}: "
          f"{'met' if ratio <= GOAL else 'NOT met'})")
    result = {"posterior_1000_pose": rows["pose"], "posterior_1000_pose_coupled": rows["pose_coupled"],
              "posterior_1000_pose_one_step": rows["pose_one_step"], "pose_gmr_1000": rows["pose_gmr"],
              "posterior_1000_position": rows["position"], "ratio": ratio, "ratio_coupled": ratios["pose_coupled"],
              "ratio_one_step": ratios["pose_one_step"], "ratio_wall_min": wall_ratio, "goal": GOAL,
              "met": bool(ratio <= GOAL), "inputs": "two grids alternate: no call at its model's last inputs",
              "machine": machine()}
    write_json(args.json, result)
    update_bench(args.bench_json, "pose", [
        {"name": "full-pose posterior N=1000 / position-only posterior (CPU medians)", "value": ratio,
         "reference": reference, "target": f"<= {GOAL:g}", "met": bool(ratio <= GOAL)}])
    return result


if __name__ == "__main__":
    main()
