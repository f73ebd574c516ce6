"""Full-pose demonstrations: leave-one-out on the Baxter valve recordings (position + unit quaternion).

    python examples/pose.py --data path/to/baxter_valve --out results/pose

For every demonstration i in turn, the four methods of gmrgp.pose_eval are fitted on the 7 others and conditioned on
3 via-poses of demonstration i (its start, middle and end sample; noise 1 mm and 0.01 rad standard deviation); the
whole held-out trajectory is then predicted. Writes:

- ``pose.json``: per method, the position RMSE (mm) and the median and mean geodesic orientation error (degrees)
  over all held-out samples (and per fold);
- ``predictions.npz``: key ``"{method}/{i}"`` → (200, 7) predicted [x, y, z, qw, qx, qy, qz], plus ``held_out``
  (the indices), ``convention`` ("wxyz") and ``via_indices``, so the errors can be recomputed from the raw file;
- ``pose_orientation.png``: the orientation over time as rotation-vector components in the tangent space of the
  GMR's mean (fold 0), demonstrations and tubes (±2 σ) of the prior and of the reproduction.

``--ablation`` also fits the full-pose GMR-based GP with the other settings of its noise and kernel
(``isotropic_noise``, ``block_diagonal``) on each fold's mixture and writes their errors under ``"ablation"``.
"""

from __future__ import annotations

import argparse
import io
import sys
import warnings
from pathlib import Path

import numpy as np
from _cli import check_outputs, positive_int, save_figure, write_json

import gmrgp
from gmrgp import manifolds
from gmrgp.io import atomic_write
from gmrgp.pose.baselines import POSE_METHODS, fit_pose_methods, pose_errors, predict_fold

FILE = "BaxterValveDemos2.mat"
VIA_STD = (1e-3, 0.01)  # m, rad
#: the settings of the full-pose GMR-based GP compared by --ablation (the defaults are per-axis, block-diagonal)
ABLATION = {"isotropic_coupled": dict(isotropic_noise=True, block_diagonal=False),
            "per_axis_coupled": dict(isotropic_noise=False, block_diagonal=False),
            "isotropic_block_diagonal": dict(isotropic_noise=True, block_diagonal=True)}


def via_variance(n_via: int) -> np.ndarray:
    return np.tile(np.diag([VIA_STD[0] ** 2] * 3 + [VIA_STD[1] ** 2] * 3), (n_via, 1, 1))


def pooled(errors: list, per_fold: list) -> dict:
    both = gmrgp.pose_eval.PoseErrors(np.concatenate([e.position for e in errors]),
                                      np.concatenate([e.angle for e in errors]))
    return {"position_rmse_mm": both.position_rmse_mm, "angle_median_deg": both.angle_median_deg,
            "angle_mean_deg": both.angle_mean_deg, "folds": per_fold}


def fold_row(i: int, e) -> dict:
    return {"held_out": i, "position_rmse_mm": e.position_rmse_mm, "angle_median_deg": e.angle_median_deg,
            "angle_mean_deg": e.angle_mean_deg}


def run(data: Path, out: Path, n_components: int, gp_stride: int, folds: list[int] | None, progress: bool,
        ablation: bool = False) -> dict:
    demos = gmrgp.read_struct_demos(data / FILE)
    n_demos = demos.n_demos
    t = demos.times[0][:, None]
    n = t.shape[0]
    via = [0, n // 2, n - 1]
    folds = list(range(n_demos)) if folds is None else folds
    predictions, per_fold, errors = {}, {m: [] for m in POSE_METHODS}, {m: [] for m in POSE_METHODS}
    variants = ABLATION if ablation else {}
    ab_fold, ab_errors = {v: [] for v in variants}, {v: [] for v in variants}
    figure_fold = None
    iterator = folds
    if progress:
        from tqdm import tqdm

        iterator = tqdm(folds, desc="leave-one-out", file=sys.stderr)
    for i in iterator:
        train = [d for k, d in enumerate(demos.demos) if k != i]
        x = np.tile(t, (len(train), 1))
        y = np.vstack(train)
        models = fit_pose_methods(x, y, len(train), n_components=n_components, gp_stride=gp_stride)
        truth = demos.demos[i]
        fold = predict_fold(models, t[via], truth[via], via_variance(len(via)), t)
        for m in POSE_METHODS:
            predictions[f"{m}/{i}"] = fold[m][0]
            e = pose_errors(fold[m][0], truth)
            errors[m].append(e)
            per_fold[m].append(fold_row(i, e))
        keep = np.concatenate([np.arange(m * n, (m + 1) * n, gp_stride) for m in range(len(train))])
        for v, options in variants.items():
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # hyperparameters on a bound, as in fit_pose_methods
                gp = gmrgp.PoseGMRGP(models["gmr_prior"], **options).fit(x[keep], y[keep])
            e = pose_errors(gp.condition(t[via], truth[via], via_variance(len(via))).predict(t)[0], truth)
            ab_errors[v].append(e)
            ab_fold[v].append(fold_row(i, e))
        if figure_fold is None:
            figure_fold = (i, models, fold, train, truth)
    table = {m: pooled(errors[m], per_fold[m]) for m in POSE_METHODS}
    result = {"data": FILE, "n_demos": n_demos, "n_points": n, "held_out": folds, "via_indices": via,
              "via_std": {"position_m": VIA_STD[0], "rotation_rad": VIA_STD[1]}, "n_components": n_components,
              "gp_stride": gp_stride, "convention": manifolds.CONVENTION, "methods": table}
    if variants:
        result["ablation"] = {v: {**ABLATION[v], **pooled(ab_errors[v], ab_fold[v])} for v in variants}
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "pose.json", result)
    buf = io.BytesIO()
    np.savez(buf, held_out=np.array(folds), convention=np.array(manifolds.CONVENTION), via_indices=np.array(via),
             **predictions)
    with atomic_write(out / "predictions.npz") as f:
        f.write(buf.getvalue())
    result["figures"] = [str(orientation_figure(out / "pose_orientation.png", t, via, *figure_fold))]
    return result


def orientation_figure(path: Path, t: np.ndarray, via: list[int], i: int, models: dict, fold: dict, train: list,
                       truth: np.ndarray) -> Path:
    """Rotation-vector components Log_m(t)(q) in the tangent space of the GMR mean m(t), with ±2 σ tubes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    prior_mean, prior_cov = models["gmr_prior"].predict(t)
    post_mean, post_cov = fold["pose_gmrgp"]
    base = prior_mean[:, 3:]
    tt = t[:, 0]
    fig, axes = plt.subplots(2, 3, figsize=(13, 6.5), sharex=True)
    for k in range(3):
        ax_p, ax_r = axes[0, k], axes[1, k]
        for d in train:
            ax_p.plot(tt, d[:, k], color="0.7", lw=0.8)
            ax_r.plot(tt, manifolds.log_map(d[:, 3:], base)[:, k], color="0.7", lw=0.8)
        for mean, cov, colour, label in ((prior_mean, prior_cov, "tab:blue", "GMR prior"),
                                         (post_mean, post_cov, "tab:red", "full-pose GMR-based GP")):
            sd = np.sqrt(np.maximum(cov[:, k, k], 0.0))
            ax_p.plot(tt, mean[:, k], color=colour, label=label)
            ax_p.fill_between(tt, mean[:, k] - 2 * sd, mean[:, k] + 2 * sd, color=colour, alpha=0.2)
            rv = manifolds.log_map(mean[:, 3:], base)[:, k]
            sr = np.sqrt(np.maximum(cov[:, 3 + k, 3 + k], 0.0))
            ax_r.plot(tt, rv, color=colour, label=label)
            ax_r.fill_between(tt, rv - 2 * sr, rv + 2 * sr, color=colour, alpha=0.2)
        ax_p.plot(tt, truth[:, k], "k--", lw=1, label=f"held-out demonstration {i}")
        ax_r.plot(tt, manifolds.log_map(truth[:, 3:], base)[:, k], "k--", lw=1)
        ax_p.plot(tt[via], truth[via, k], "ko", ms=5, label="via-poses")
        ax_r.plot(tt[via], manifolds.log_map(truth[via, 3:], base[via])[:, k], "ko", ms=5)
        ax_p.set_ylabel(f"position {'xyz'[k]} (m)")
        ax_r.set_ylabel(f"rotation vector ω{'xyz'[k]} (rad)")
        ax_r.set_xlabel("time (s)")
    axes[0, 0].legend(fontsize=8, loc="best")
    fig.suptitle("Baxter valve: orientation in the tangent space of the GMR mean (grey: the 7 training "
                 "demonstrations; tubes ±2σ)")
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)
    return path


def print_table(result: dict) -> None:
    print(f"leave-one-out over {len(result['held_out'])} demonstrations, via-poses at samples {result['via_indices']}")
    print(f"{'method':28s} {'pos RMSE (mm)':>14s} {'angle median (°)':>17s} {'angle mean (°)':>15s}")
    for m, row in result["methods"].items():
        print(f"{m:28s} {row['position_rmse_mm']:14.1f} {row['angle_median_deg']:17.2f} {row['angle_mean_deg']:15.2f}")
    for m, row in result.get("ablation", {}).items():
        print(f"{'pose_gmrgp/' + m:36s} {row['position_rmse_mm']:14.1f} {row['angle_median_deg']:17.2f} "
              f"{row['angle_mean_deg']:15.2f}")


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", type=Path, required=True, help=f"folder holding {FILE}")
    parser.add_argument("--out", type=Path, default=Path("results/pose"), help="output folder (default: results/pose)")
    parser.add_argument("--components", type=positive_int, default=6, help="GMM components (default: 6)")
    parser.add_argument("--gp-stride", type=positive_int, default=2,
                        help="the GPs' likelihood uses every this many samples (default: 2)")
    parser.add_argument("--folds", type=int, nargs="+", default=None, help="held-out indices (default: all)")
    parser.add_argument("--ablation", action="store_true",
                        help="also fit the full-pose model with the other noise / kernel settings")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)
    if not (args.data / FILE).is_file():
        parser.error(f"argument --data: {str(args.data / FILE)!r} does not exist")
    if args.folds is not None and any(not 0 <= f < 8 for f in args.folds):
        parser.error("argument --folds: indices must lie in [0, 7] (the 8 Baxter demonstrations)")
    check_outputs(parser, folders={"--out": args.out})
    result = run(args.data, args.out, args.components, args.gp_stride, args.folds, progress=not args.no_progress,
                 ablation=args.ablation)
    print_table(result)
    print(f"wrote {args.out / 'pose.json'}, {args.out / 'predictions.npz'} and " + ", ".join(result["figures"]))
    return result


if __name__ == "__main__":
    main()
