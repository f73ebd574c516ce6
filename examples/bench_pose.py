"""Benchmark: the full-pose posterior (R³ × S³) against the position-only one, measured in the same run.

    python examples/bench_pose.py [--json bench_pose.json] [--repeat 7]

Both are fitted on the same 5 generated peg-in-hole demonstrations with orientation (robots.peg.tilted), C = 6,
conditioned on the same 5 via-points (poses, resp. their positions), and predict mean and marginal covariance at
N = 1000 times: gmrgp.PoseGMRGP (6 × 6 tangent covariances, the GMR's mean quaternion by Gauss-Newton on S³, each
Σ̂_ℓ transported per time) and gmrgp.GMRGP on the positions (3 × 3). The goal is a ratio <= 3 of the median CPU
times (time.thread_time; wall times beside). BLAS on one thread.
"""

from __future__ import annotations

import argparse
import warnings
from pathlib import Path

import numpy as np
from _cli import check_outputs, machine, positive_int, update_bench, write_json
from _timing import wall_and_cpu
from threadpoolctl import threadpool_limits

import gmrgp
from robots.peg import task
from robots.peg import tilted as th

GOAL = 3.0


def timings(fn, repeat: int) -> dict:
    """Median and minimum wall time (perf_counter) and CPU time of this thread (thread_time) of ``fn``, seconds,
    after one warm-up: on a shared machine the CPU time is what preemption does not inflate."""
    wall, cpu = wall_and_cpu(fn, repeat)
    return {"median_s": float(np.median(wall)), "min_s": float(np.min(wall)), "cpu_median_s": float(np.median(cpu)),
            "cpu_min_s": float(np.min(cpu))}


def models(n_components: int = 6, n_demos: int = 5):
    demos = th.make_pose_demos(n_demos, 0)
    t = task.demo_times("legacy")[:, None]
    x, y = np.tile(t, (n_demos, 1)), np.vstack(demos)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # EM's iteration cap: the timing does not depend on it
        gmm = gmrgp.PoseGMM(n_components, reg=1e-5, max_iter=100).fit(np.hstack([x, y]), n_demos=n_demos)
        g3 = gmrgp.GaussianMixture(n_components, reg=1e-8, max_iter=100).fit(np.hstack([x, y[:, :3]]), n_demos=n_demos)
    pose = gmrgp.PoseGMRGP(gmrgp.PoseGMR(gmm), lengthscales=0.5, noise_variance=[1e-6, 1e-6],
                                 isotropic_noise=True, block_diagonal=False)
    position = gmrgp.GMRGP(gmrgp.GMR(g3, 1), lengthscales=0.5, noise_variance=1e-6)
    idx = [0, 25, 50, 75, 99]
    return (pose.condition(t[idx], demos[1][idx], 1e-6), position.condition(t[idx], demos[1][idx, :3], 1e-6))


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json", type=Path, default=Path("bench_pose.json"), help="output JSON (default: %(default)s)")
    parser.add_argument("--bench-json", type=Path, default=Path("bench.json"), help="the collected benchmark rows")
    parser.add_argument("--repeat", type=positive_int, default=7, help="repetitions (default: 7)")
    args = parser.parse_args(argv)
    check_outputs(parser, files={"--json": args.json, "--bench-json": args.bench_json})
    with threadpool_limits(limits=1, user_api="blas"):
        pose, position = models()
        t1000 = np.linspace(0.03, 3.0, 1000)[:, None]
        full = timings(lambda: pose.predict(t1000), 10 * args.repeat)
        reference = timings(lambda: position.predict(t1000), 50 * args.repeat)
        gmr_only = timings(lambda: pose.gmr.predict(t1000), 10 * args.repeat)
    ratio = full["cpu_median_s"] / reference["cpu_median_s"]  # CPU medians: robust to preemption on a shared machine
    print(f"{'posterior N=1000, C=6, V=5 (mean + marginal cov)':58s} {'CPU med (ms)':>12s} {'wall min':>9s} "
          f"{'wall med':>9s}")
    for label, row in (("full pose, D=6 tangent (PoseGMRGP)", full),
                       ("  the pose GMR alone (mean quaternion, transports)", gmr_only),
                       ("position only, D=3 (GMRGP): the reference", reference)):
        print(f"{label:58s} {1e3 * row['cpu_median_s']:12.3f} {1e3 * row['min_s']:9.3f} {1e3 * row['median_s']:9.3f}")
    wall_ratio = full["min_s"] / reference["min_s"]
    print(f"full pose / position only = {ratio:.1f} (CPU medians; wall minima {wall_ratio:.1f}, wall medians "
          f"{full['median_s'] / reference['median_s']:.1f}; goal <= {GOAL:g}: {'met' if ratio <= GOAL else 'NOT met'})")
    result = {"posterior_1000_pose": full, "posterior_1000_position": reference, "pose_gmr_1000": gmr_only,
              "ratio": ratio, "ratio_wall_min": wall_ratio,
              "ratio_wall_median": full["median_s"] / reference["median_s"], "goal": GOAL, "met": bool(ratio <= GOAL),
              "machine": machine()}
    write_json(args.json, result)
    update_bench(args.bench_json, "pose", [
        {"name": "full-pose posterior N=1000 / position-only posterior (CPU medians)", "value": ratio,
         "reference": reference["cpu_median_s"], "target": f"<= {GOAL:g}", "met": bool(ratio <= GOAL)}])
    return result


if __name__ == "__main__":
    main()
