"""Task frames on real demonstrations: leave one out over the Baxter valve set (issue 21).

    python examples/task_frames.py --data DIR --out DIR [--components 10] [--folds 0 3] [--no-figures]

``--data`` is the folder of ``BaxterValveDemos2.mat`` (Tanwani & Calinon 2016; 8 demonstrations with 2 frames each:
frame 1 on the valve, somewhere else in every demonstration; frame 2 the same in all). Every demonstration in turn is
held out: the models learn from the other 7 and predict its 200 positions

- from its frames alone: TP-GMR (its mean is also the task-parameterized GMR-based GP's prior mean), and, since they
  have no frames, the plain GMR-based GP and ProMP conditioned on the moving frame's origin at the time the
  training demonstrations pass closest to it;
- from its frames and its start as one via-point: the task-parameterized GMR-based GP conditioned on the start, the
  plain GMR-based GP and ProMP on the start and the moving frame's origin;
- full poses (position and orientation, from its frames alone): "TP-GMR (pose)", ``gmrgp.TaskParameterizedPoseGMR``
  (a ``PoseGMM`` per frame, the frames rotating positions and quaternions, the product of their GMR outputs on
  R³ × S³), beside "GMR (pose)", the ``PoseGMR`` of the same data without frames;
- full poses with the joint EM: "TP-GMR (pose, joint EM)", the GMR of ``gmrgp.TaskParameterizedPoseGMM`` (one EM
  over both frames on R³ × S³, the product per component at the held-out frames), its "coupled product" ablation
  (``block_diagonal=False``), "TP GMR-based GP (pose) + start", ``gmrgp.TaskParameterizedPoseGMRGP`` conditioned on
  the start pose, and "GMR-based GP (pose) + start + origin", the frame-free ``PoseGMRGP`` conditioned on the start
  pose and the moving frame's origin (its position only).

``target_ratios`` in the JSON: the task-parameterized pose GMR-based GP's position error over "GMR-based GP + start +
origin"'s and its orientation error over "GMR-based GP (pose) + start + origin"'s, over the whole motion and per
5 s window (``WINDOWS``; every method's ``rmse_window_m`` and, for poses, ``angle_window_mean_deg``).

Every via-point has the variance ``VIA_VARIANCE`` (1 mm standard deviation). Writes ``DIR/task_frames.json`` (per
fold and method: position RMSE over the 200 samples and over the first ``TASK`` (until both frames are passed;
the demonstrations then retract in all directions), the closest approach to each frame's origin; means and
medians over the folds; for the pose methods the orientation error, the geodesic angle in degrees, median and
mean over the samples), ``DIR/predictions.npz`` (key ``"{method}/{i}"`` -> (200, 3) predicted positions of held-out
demonstration i, (200, 7) poses [x, y, z, qw, qx, qy, qz] for the pose methods; ``held_out`` (8, 200, 3) the
demonstrations' positions, ``held_out_poses`` (8, 200, 7) their poses, ``convention`` "wxyz", ``t`` (200,)) and the
figure ``DIR/task_frames.png``.
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path

import numpy as np
from _cli import check_outputs, positive_int, save_figure, write_json
from threadpoolctl import threadpool_limits

import gmrgp
from gmrgp.frames.tp_pose_gmm import product_at

FILE = "BaxterValveDemos2.mat"
VIA_VARIANCE = 1e-6  # m², every via-point (1 mm standard deviation)
TASK = 150  # samples (t <= 15 s): the demonstrations have passed both frames; after it they retract anywhere
METHODS = ("GMR", "TP-GMR", "GMR-based GP + origin", "ProMP + origin",
           "TP GMR-based GP + start", "GMR-based GP + start + origin", "ProMP + start + origin",
           "GMR (pose)", "TP-GMR (pose)", "TP-GMR (pose, joint EM)", "TP-GMR (pose, joint EM, coupled product)",
           "TP GMR-based GP (pose) + start",
           "GMR-based GP (pose) + start + origin")
POSE_ROWS = (1, 2, 3, 4, 5, 6, 7)  # position and quaternion (w, x, y, z) rows of the file
SETTING = {"GMR": "no via-point, no frame", "TP-GMR": "frames",
           "GMR-based GP + origin": "frames", "ProMP + origin": "frames",
           "TP GMR-based GP + start": "frames + start", "GMR-based GP + start + origin": "frames + start",
           "ProMP + start + origin": "frames + start", "GMR (pose)": "no via-point, no frame",
           "TP-GMR (pose)": "frames (rotating poses)", "TP-GMR (pose, joint EM)": "frames (rotating poses)",
           "TP-GMR (pose, joint EM, coupled product)": "frames (rotating poses)",
           "TP GMR-based GP (pose) + start": "frames + start pose",
           "GMR-based GP (pose) + start + origin": "frames + start pose"}
VIA_ROTATION_VARIANCE = 1e-4  # rad², a via-pose's orientation (0.01 rad standard deviation, as examples/pose.py)
FREE_ROTATION_VARIANCE = 1e2  # rad²: the origin via-point of the plain pose GP fixes its position only
GP_STRIDE = 4  # the pose GPs' hyperparameters on every 4th sample (50 times; examples/pose.py takes every 2nd)
#: time windows of the per-window errors (sample ranges): the approach, the two frames, the retraction
WINDOWS = {"0-5 s": (0, 50), "5-10 s": (50, 100), "10-15 s": (100, 150), "15-20 s": (150, 200)}


def pass_time(t: np.ndarray, demos: list[np.ndarray], origins: list[np.ndarray]) -> float:
    """Mean over the demonstrations of the time at which each passes closest to its frame's origin."""
    return float(np.mean([t[np.argmin(np.linalg.norm(y - o, axis=1))] for y, o in zip(demos, origins)]))


def fit_fold(demos: gmrgp.TaskDemonstrations, train: list[int], n_components: int) -> dict:
    """The models of one fold: TP-GMM and its GMR-based GP, GMM / GMR / GMR-based GP, ProMP (default settings)."""
    x = np.vstack([demos.x[k] for k in train])
    y = np.vstack([demos.y[k] for k in train])
    frames = [demos.frames[k] for k in train]
    with warnings.catch_warnings():  # bounds hit by components that do not matter are recorded in fit_result_
        warnings.simplefilter("ignore", gmrgp.BoundWarning)
        tp = gmrgp.TaskParameterizedGMM(n_components, max_iter=300).fit(x, y, frames)
        tp_gp = gmrgp.TaskParameterizedGMRGP(tp).fit(x, y, frames)
        gmm = gmrgp.GaussianMixture(n_components, max_iter=300).fit(np.hstack([x, y]), n_demos=len(train))
        gmr = gmrgp.GMR(gmm, 1)
        gp = gmrgp.GMRGP(gmr).fit(x, y)
    promp = gmrgp.ProMP(20, shrinkage=0.0).fit(x, y)  # the sample covariance, as in this page's table
    t_pass = pass_time(demos.x[train[0]][:, 0], [demos.y[k] for k in train], [demos.frames[k].b[0] for k in train])
    return {"tp": tp, "tp_gp": tp_gp, "gmr": gmr, "gp": gp, "promp": promp, "t_pass": t_pass}


def fit_pose_fold(x_list: list[np.ndarray], poses: list[np.ndarray], frames: list, train: list[int],
                  n_components: int) -> dict:
    """The pose models of one fold: TP-GMR on poses (a PoseGMM per frame), the joint task-parameterized pose GMM
    and its GMR-based GP, the frame-free PoseGMR and its GMR-based GP."""
    x = np.vstack([x_list[k] for k in train])
    y = np.vstack([poses[k] for k in train])
    fr = [frames[k] for k in train]
    n = x_list[train[0]].shape[0]
    keep = np.concatenate([np.arange(m * n, (m + 1) * n, GP_STRIDE) for m in range(len(train))])
    tp = gmrgp.TaskParameterizedPoseGMR(n_components, max_iter=300).fit(x, y, fr)
    gmr = gmrgp.PoseGMR(gmrgp.PoseGMM(n_components, max_iter=300).fit(np.hstack([x, y]), n_demos=len(train)))
    joint = gmrgp.TaskParameterizedPoseGMM(n_components, max_iter=300).fit(x, y, fr)
    with warnings.catch_warnings():  # bounds hit by components that do not matter are recorded in fit_result_
        warnings.simplefilter("ignore", gmrgp.BoundWarning)
        joint_gp = gmrgp.TaskParameterizedPoseGMRGP(joint).fit(x[keep], y[keep], fr)
        gp = gmrgp.PoseGMRGP(gmr).fit(x[keep], y[keep])
    return {"tp_pose": tp, "gmr_pose": gmr, "tp_pose_joint": joint, "tp_pose_gp": joint_gp, "gp_pose": gp,
            "tp_pose_em_iterations": int(joint.n_iter_)}


def coupled_product(joint: gmrgp.TaskParameterizedPoseGMM, frames) -> gmrgp.PoseGMM:
    """The joint pose TP-GMM's mixture at ``frames`` with the frames' full Gaussians in the product
    (``block_diagonal=False``): the ablation of its default."""
    return product_at(joint.weights_, joint.means_, joint.orientations_, joint.covariances_, frames, joint.n_inputs,
                      block_diagonal=False)


def predict_pose_fold(models: dict, t: np.ndarray, frames, start: np.ndarray, origin_t: float,
                      origin: np.ndarray) -> dict[str, np.ndarray]:
    """The pose methods' predicted poses (200, 7) of a held-out demonstration (its pose frames, its start pose)."""
    via = np.diag([VIA_VARIANCE] * 3 + [VIA_ROTATION_VARIANCE] * 3)
    free = np.diag([VIA_VARIANCE] * 3 + [FREE_ROTATION_VARIANCE] * 3)
    plain = models["gp_pose"]
    prior_at_origin = plain.predict(np.array([[origin_t]]))[0][0]
    both = np.vstack([start, np.concatenate([origin, prior_at_origin[3:]])])
    return {
        "GMR (pose)": models["gmr_pose"].predict(t)[0],
        "TP-GMR (pose)": models["tp_pose"].predict(t, frames)[0],
        "TP-GMR (pose, joint EM)": models["tp_pose_joint"].gmr_at(frames).predict(t)[0],
        "TP-GMR (pose, joint EM, coupled product)": gmrgp.PoseGMR(coupled_product(models["tp_pose_joint"], frames)
                                                                 ).predict(t)[0],
        "TP GMR-based GP (pose) + start": models["tp_pose_gp"].condition(t[:1], start[None], via[None],
                                                                         frames=frames).predict(t)[0],
        "GMR-based GP (pose) + start + origin": plain.condition(np.vstack([t[:1], [[origin_t]]]), both,
                                                                np.stack([via, free])).predict(t)[0],
    }


def predict_fold(models: dict, t: np.ndarray, frames: gmrgp.TaskFrames, start: np.ndarray) -> dict[str, np.ndarray]:
    """Every method's predicted positions (200, 3) of the held-out demonstration (its frames, its start)."""
    origin_t, origin = np.array([[models["t_pass"]]]), frames.b[:1]
    both_t, both = np.vstack([t[:1], origin_t]), np.vstack([start, origin])
    v1, v2 = np.full(1, VIA_VARIANCE), np.full(2, VIA_VARIANCE)
    return {
        "GMR": models["gmr"].predict_mean(t),
        "TP-GMR": models["tp"].gmr_at(frames).predict_mean(t),
        "GMR-based GP + origin": models["gp"].condition(origin_t, origin, v1).predict(t)[0],
        "ProMP + origin": models["promp"].condition(origin_t, origin, v1).predict(t)[0],
        "TP GMR-based GP + start": models["tp_gp"].condition(t[:1], start[None], v1, frames=frames).predict(t)[0],
        "GMR-based GP + start + origin": models["gp"].condition(both_t, both, v2).predict(t)[0],
        "ProMP + start + origin": models["promp"].condition(both_t, both, v2).predict(t)[0],
    }


def fold_metrics(pred: np.ndarray, truth: np.ndarray, frames: gmrgp.TaskFrames, pose: np.ndarray) -> dict:
    """Position errors of a prediction (200, 3 or 7); with an orientation, its geodesic angle to ``pose``."""
    err = np.linalg.norm(pred[:, :3] - truth, axis=1)
    out = {"rmse_m": float(np.sqrt(np.mean(err**2))), "rmse_task_m": float(np.sqrt(np.mean(err[:TASK] ** 2))),
           "closest_to_frame_origin_m": [float(np.linalg.norm(pred[:, :3] - b, axis=1).min()) for b in frames.b]}
    out["rmse_window_m"] = {w: float(np.sqrt(np.mean(err[a:b] ** 2))) for w, (a, b) in WINDOWS.items()}
    if pred.shape[1] == 7:
        e = gmrgp.pose_eval.pose_errors(pred, pose)
        out.update(angle_median_deg=e.angle_median_deg, angle_mean_deg=e.angle_mean_deg,
                   angle_window_mean_deg={w: float(np.degrees(e.angle[a:b].mean())) for w, (a, b) in WINDOWS.items()})
    return out


def run(demos: gmrgp.TaskDemonstrations, poses: gmrgp.TaskDemonstrations, folds: list[int], n_components: int,
        progress: bool = True):
    from tqdm import tqdm

    t = demos.x[0]
    pose_frames = [gmrgp.pose_frames_from_affine(f) for f in poses.frames]
    out, preds, fits = [], {}, []
    for i in tqdm(folds, desc="folds", unit="fold", disable=not progress, file=sys.stderr):
        t0 = time.perf_counter()
        train = [k for k in range(len(demos)) if k != i]
        models = fit_fold(demos, train, n_components)
        fold = predict_fold(models, t, demos.frames[i], demos.y[i][0])
        pose_models = fit_pose_fold(poses.x, poses.y, pose_frames, train, n_components)
        fold.update(predict_pose_fold(pose_models, t, pose_frames[i], poses.y[i][0], models["t_pass"],
                                      demos.frames[i].b[0]))
        preds.update({f"{name}/{i}": p for name, p in fold.items()})
        out.append({"held_out": i, "pass_time_s": models["t_pass"], "fit_s": time.perf_counter() - t0,
                    "methods": {name: fold_metrics(p, demos.y[i], demos.frames[i], poses.y[i])
                                for name, p in fold.items()}})
        fits.append({"held_out": i, "tp_lengthscales_s": models["tp_gp"].lengthscales_.tolist(),
                     "tp_noise_variance_m2": models["tp_gp"].noise_variance_.tolist(),
                     "gp_lengthscales_s": models["gp"].lengthscales_.tolist(),
                     "tp_em_iterations": int(models["tp"].n_iter_),
                     "tp_pose_em_iterations": pose_models["tp_pose_em_iterations"],
                     "tp_pose_gp_lengthscales_s": pose_models["tp_pose_gp"].lengthscales_.tolist(),
                     "tp_pose_gp_noise_variance": pose_models["tp_pose_gp"].noise_variance_.tolist()})
    return out, preds, fits


def summary(folds: list[dict]) -> dict:
    res = {}
    for name in METHODS:
        rmse = [f["methods"][name]["rmse_m"] for f in folds]
        task = [f["methods"][name]["rmse_task_m"] for f in folds]
        near = np.array([f["methods"][name]["closest_to_frame_origin_m"] for f in folds])
        res[name] = {"setting": SETTING[name], "rmse_m_mean": float(np.mean(rmse)),
                     "rmse_m_median": float(np.median(rmse)), "rmse_task_m_mean": float(np.mean(task)),
                     "closest_to_frame_origin_m_median": np.median(near, axis=0).tolist()}
        if "angle_median_deg" in folds[0]["methods"][name]:
            res[name]["angle_median_deg_median"] = float(np.median([f["methods"][name]["angle_median_deg"]
                                                                     for f in folds]))
            res[name]["angle_mean_deg_mean"] = float(np.mean([f["methods"][name]["angle_mean_deg"] for f in folds]))
        res[name]["rmse_window_m_mean"] = {w: float(np.mean([f["methods"][name]["rmse_window_m"][w] for f in folds]))
                                           for w in WINDOWS}
        if "angle_window_mean_deg" in folds[0]["methods"][name]:
            res[name]["angle_window_mean_deg_mean"] = {
                w: float(np.mean([f["methods"][name]["angle_window_mean_deg"][w] for f in folds])) for w in WINDOWS}
    return res


#: the targets' comparisons: (model, reference, quantity)
TARGETS = {"position": ("TP GMR-based GP (pose) + start", "GMR-based GP + start + origin"),
           "orientation": ("TP GMR-based GP (pose) + start", "GMR-based GP (pose) + start + origin")}


def target_ratios(res: dict) -> dict:
    """The task-parameterized pose GMR-based GP's errors over its references' (frames + start): the position RMSE
    over the plain GMR-based GP's, the orientation error over the plain pose GMR-based GP's; over the whole motion
    (mean and median over the folds) and per time window (means over the folds)."""
    (model, ref_p), (_, ref_o) = TARGETS["position"], TARGETS["orientation"]
    m, p, o = res[model], res[ref_p], res[ref_o]
    return {
        "model": model, "position_reference": ref_p, "orientation_reference": ref_o,
        "position_rmse_mean": m["rmse_m_mean"] / p["rmse_m_mean"],
        "position_rmse_median": m["rmse_m_median"] / p["rmse_m_median"],
        "position_rmse_task": m["rmse_task_m_mean"] / p["rmse_task_m_mean"],
        "position_rmse_window": {w: m["rmse_window_m_mean"][w] / p["rmse_window_m_mean"][w] for w in WINDOWS},
        "orientation_mean": m["angle_mean_deg_mean"] / o["angle_mean_deg_mean"],
        "orientation_median": m["angle_median_deg_median"] / o["angle_median_deg_median"],
        "orientation_window": {w: m["angle_window_mean_deg_mean"][w] / o["angle_window_mean_deg_mean"][w]
                               for w in WINDOWS},
    }


# ---------------------------------------------------------------------------------------------------- figure
def figure(demos: gmrgp.TaskDemonstrations, preds: dict, i: int, path: Path) -> Path:
    """The demonstrations in world and in each frame's coordinates (x-z), and the reproductions of held-out i."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 4, figsize=(20, 5.6), gridspec_kw={"width_ratios": [1, 1, 1, 1.3]})
    colours = plt.cm.viridis(np.linspace(0, 0.9, len(demos)))
    # each frame's local axes closest to world x and z (signed), so that the frame views face as the world view
    a0 = demos.frames[0].A
    axis = [[(int(np.argmax(np.abs(a[r]))), float(np.sign(a[r][np.argmax(np.abs(a[r]))]))) for r in (0, 2)]
            for a in a0]
    for k, (y, f) in enumerate(zip(demos.y, demos.frames)):
        axes[0].plot(y[:, 0], y[:, 2], color=colours[k], lw=1)
        axes[0].plot(*f.b[0, [0, 2]], "o", color=colours[k], ms=6)
        local = f.to_local(y)
        for j in range(2):
            (u, su), (v, sv) = axis[j]
            axes[j + 1].plot(su * local[j, :, u], sv * local[j, :, v], color=colours[k], lw=1)
    axes[0].plot(*demos.frames[0].b[1, [0, 2]], "k*", ms=14, label="frame 2's origin (all demos)")
    axes[0].plot([], [], "ko", ms=6, label="frame 1's origin (one per demo)")
    axes[0].set_title("demonstrations in world coordinates")
    for j in range(2):
        axes[j + 1].plot(0, 0, "k*" if j else "ko", ms=10)
        axes[j + 1].set_title(f"seen from frame {j + 1} (origin: marker)")
        (u, su), (v, sv) = axis[j]
        names = "xyz"
        axes[j + 1].set_xlabel(f"{'-' if su < 0 else ''}frame-{j + 1} {names[u]} [m] (~ world x)")
        axes[j + 1].set_ylabel(f"{'-' if sv < 0 else ''}frame-{j + 1} {names[v]} [m] (~ world z)")
    ax = axes[3]
    y, f = demos.y[i], demos.frames[i]
    for k, other in enumerate(demos.y):
        if k != i:
            ax.plot(other[:, 0], other[:, 2], color="0.85", lw=0.8)
    ax.plot(y[:, 0], y[:, 2], "k", lw=2.5, label=f"held-out demo {i}")
    styles = {"GMR": ("tab:gray", "--"), "TP-GMR": ("tab:green", "-"), "GMR-based GP + origin": ("tab:orange", "-"),
              "ProMP + origin": ("tab:purple", "-"), "TP GMR-based GP + start": ("tab:blue", "-.")}
    for name, (c, ls) in styles.items():
        p = preds[f"{name}/{i}"]
        ax.plot(p[:, 0], p[:, 2], color=c, ls=ls, lw=1.6, label=name)
    ax.plot(*f.b[0, [0, 2]], "ko", ms=8)
    ax.plot(*f.b[1, [0, 2]], "k*", ms=12)
    ax.set_title(f"held-out demo {i}: reproductions from its frames", fontsize=10)
    ax.legend(fontsize=7, loc="upper left", ncol=2)
    for a in (axes[0], ax):
        a.set_xlabel("world x [m]")
        a.set_ylabel("world z [m]")
    axes[0].legend(fontsize=8, loc="best")
    for a in axes:
        a.set_aspect("equal", adjustable="datalim")
        a.grid(alpha=0.3)
    fig.suptitle("Baxter valve: the valve frame (1) moves between demonstrations, frame 2 does not (side view x-z)")
    fig.tight_layout()
    save_figure(fig, path, dpi=100)
    plt.close(fig)
    return path


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", type=Path, required=True, help=f"folder holding {FILE}")
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    parser.add_argument("--components", type=positive_int, default=10, help="mixture components (default 10)")
    parser.add_argument("--folds", type=int, nargs="+", default=None, help="held-out demonstrations (default all)")
    parser.add_argument("--no-figures", action="store_true")
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    path = args.data / FILE if args.data.is_dir() else args.data
    if not path.is_file():
        parser.error(f"argument --data: no {FILE} in {str(args.data)!r}")
    check_outputs(parser, folders={"--out": args.out})
    try:
        demos = gmrgp.read_task_demos(path)
        poses = gmrgp.read_task_demos(path, output_rows=POSE_ROWS)
    except (OSError, ValueError) as exc:
        parser.error(f"argument --data: cannot read {str(path)!r}: {exc}")
    folds = list(range(len(demos))) if args.folds is None else args.folds
    if any(not 0 <= i < len(demos) for i in folds):
        parser.error(f"argument --folds: each must lie in [0, {len(demos) - 1}], got {folds}")
    with threadpool_limits(1):
        results, preds, fits = run(demos, poses, folds, args.components, progress=not args.no_progress)
    data = {"data": FILE, "n_demos": len(demos), "n_components": args.components, "via_variance_m2": VIA_VARIANCE,
            "outputs": "position (m); pose methods: position and quaternion (w, x, y, z)", "folds": results,
            "fits": fits, "summary": summary(results), "windows": {w: list(r) for w, r in WINDOWS.items()}}
    data["target_ratios"] = target_ratios(data["summary"])
    with gmrgp.io.atomic_write(args.out / "predictions.npz") as f:
        np.savez(f, held_out=np.stack(demos.y), held_out_poses=np.stack(poses.y), convention="wxyz",
                 t=demos.x[0][:, 0], **preds)
    if not args.no_figures:
        data["figure"] = str(figure(demos, preds, folds[0], args.out / "task_frames.png"))
    write_json(args.out / "task_frames.json", data)
    for name, s in data["summary"].items():
        print(f"{name:32s} {s['setting']:24s} RMSE {100 * s['rmse_m_mean']:5.1f} cm (median "
              f"{100 * s['rmse_m_median']:5.1f}; t <= 15 s: {100 * s['rmse_task_m_mean']:5.1f}); "
              "closest to frame 1 / 2: "
              + " / ".join(f"{100 * v:.1f}" for v in s["closest_to_frame_origin_m_median"]) + " cm"
              + (f"; orientation {s['angle_median_deg_median']:.1f} deg (mean {s['angle_mean_deg_mean']:.1f})"
                 if "angle_median_deg_median" in s else ""))
    return data


if __name__ == "__main__":
    main()
