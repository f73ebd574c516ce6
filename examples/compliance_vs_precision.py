"""Compliance vs precision: how the precision scale and the via-point noise trade via-point accuracy for compliance.

    python examples/compliance_vs_precision.py --out DIR [--scales 0.1 0.3 1 ... 100] [--via-noise 1e-8 1e-6 1e-4]
                                               [--methods "GMR-based GP" MOGP ...]

The peg-in-hole task of ``robots.peg.task`` with the models of ``examples/_peg.py`` (the new situation: cylinder
20 cm lower, a box in the way). The models are fitted once (seed 0) and reused; only the conditioning (via-point
noise) and the controller (the ``scale`` in Q_t = scale · Σ_t⁻¹) change. For every method, scale and via-point
noise the reproduction is simulated on the Panda and measured:

- via-point error: distance of the simulated tip to each via-point at its time; summarised as the max (and mean)
  over the via-points the method is conditioned on, without ``start`` (the simulation starts there). GMR uses
  none: its error is reported w.r.t. the same points as the GMR-based GP. ``model_error`` is the same distance
  for the posterior mean: the part of the error no controller can remove;
- push displacement: largest deviation from the unpushed run under the standard push (10 N along +x for 0.2 s)
  in the free motion (where the demonstrations vary most) and just before the ``obstacle-in`` via-point, with
  ``push_saturated_steps``: > 0 when the push drove the joint torques into saturation (soft plans, scale ≲ 0.1),
  where the displacement stops measuring the compliance alone;
- stiffness per phase (Λ K_p, mean eigenvalue, N/m), torque saturation and task success
  (``robots.peg.task.evaluate``).

Writes ``DIR/compliance_vs_precision.json`` (every number), ``DIR/tradeoff.png`` (via-point error vs push
displacement, one line per method along the scale sweep, one panel per via-point noise and push) and
``DIR/stiffness_vs_time.png`` (stiffness along the reproduction at a few scales, phases shaded), and prints a table.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import asdict
from pathlib import Path

import _peg
import numpy as np
from _cli import check_outputs, non_negative_int, positive_float, save_figure, write_json
from _plots import METHOD_COLORS, shade_phases
from threadpoolctl import threadpool_limits

import robots
import robots.peg.task
from robots.peg import runs as experiment
from robots.peg import task

METHODS = tuple(experiment.METHODS)
#: The demonstrations' timing of this sweep: the legacy one (its page's numbers; the via-point noise it sweeps is the
#: end via-point's, which the teacher's timing replaces by the insertion's axis).
TIMING = "legacy"

# half-decades; below ~0.1 the 10 N push moves the softest plans by 20-70 cm and saturates the joint torques, so
# the displacement stops measuring the compliance (flagged by ``push_saturated_steps``, crosses in tradeoff.png)
DEFAULT_SCALES = (0.1, 0.3, 1.0, 3.0, 10.0, 30.0, 100.0)
DEFAULT_VIA_NOISES = (1e-8, 1e-6, 1e-4)  # m²: 0.1 mm, 1 mm, 1 cm standard deviation
COLORS = METHOD_COLORS
MARKERS = ("o", "s", "^", "D", "v", "P", "X")
PUSH_NAMES = ("free", "via-point")
FLOOR = 1e-6  # m: smallest value drawn on the log axes


def used_labels(method: str, via: task.ViaPoints) -> list[str]:
    """The via-points a method is conditioned on, without ``start`` (GMR: the GMR-based GP's ones)."""
    return [lab for lab in via.labels if lab != "start" and (lab != "above-hole" or method == "MOGP + above-hole")]


def stiffness_noise(noises) -> float:
    """The via-point noise of the stiffness figure: the sweep's level closest (in log) to ``task.VIA_VARIANCE``."""
    return float(min(noises, key=lambda v: abs(np.log10(v / task.VIA_VARIANCE))))


def stiffness_scales(scales) -> list[float]:
    """At most three scales for the stiffness figure: the smallest, the (log-)middle one and the largest."""
    s = sorted(scales)
    return sorted({s[0], s[len(s) // 2], s[-1]})


def measure(panda: robots.Panda, scene: robots.PegInHoleScene, posterior, via: task.ViaPoints, start: np.ndarray,
            method: str, scale: float, push: task.PushSpec, push_times: dict[str, float]) -> tuple[dict, object]:
    """One reproduction with its pushes (``robots.peg.task.evaluate``) and this sweep's summaries.

    Returns the metrics and the simulation log of the unpushed run.
    """
    try:
        plan = experiment.plan_reproduction(_peg.planner(scale), posterior, start, TIMING)
        e = task.evaluate(panda, scene, plan, via, push, push_times)
        r, log = e.to_dict(), e.log
    except robots.SimulationDivergedError as exc:
        nan = dict.fromkeys(push_times, np.nan)
        return {"diverged": str(exc), "via_point_error_max": np.nan, "via_point_error_mean": np.nan,
                "model_error_max": np.nan, "push_displacement": nan, "push_saturated_steps": nan}, None
    labels = used_labels(method, via)
    mean, _ = posterior.predict(via.times[:, None])
    model_err = {lab: float(np.linalg.norm(m - p)) for lab, m, p in zip(via.labels, mean, via.positions)}
    errors = [r["via_point_error"][lab] for lab in labels]
    r.update(used_via_points=labels, via_point_error_max=float(max(errors)),
             via_point_error_mean=float(np.mean(errors)), model_error=model_err,
             model_error_max=float(max(model_err[lab] for lab in labels)),
             push_saturated_steps=r.pop("push_saturation"))
    return r, log


def run(out: Path, scales=DEFAULT_SCALES, via_noises=DEFAULT_VIA_NOISES, methods=METHODS, seed: int = 0,
        push: task.PushSpec = task.PushSpec(), figures: bool = True, progress: bool = True) -> dict:
    """Run the sweep and write its outputs to ``out``; returns what is written to compliance_vs_precision.json."""
    from tqdm import tqdm

    scales = sorted({float(s) for s in scales})
    via_noises = sorted({float(v) for v in via_noises})
    unknown = [m for m in methods if m not in METHODS]
    if unknown:
        raise ValueError(f"methods {unknown} are not in robots.peg.runs.METHODS {METHODS}")
    for name, values in (("scales", scales), ("via_noises", via_noises)):
        if not values or not all(np.isfinite(v) and v > 0 for v in values):
            raise ValueError(f"{name} is {values}, expected a non-empty list of positive numbers")
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    threadpool_limits(1)
    panda = robots.Panda()
    scene = task.new_situation_scene()
    draw = task.draw_seed(task.SeedSpec(seed, timing=TIMING))
    start = draw.start
    models, _ = experiment.fit_learners(draw.demos, _peg.learners(), TIMING)  # once: only the conditioning and the
    prior = models[experiment.PRIOR]  # controller change below
    vias = {v: task.via_point_rule(prior.predict_mean, start, scene, via_variance=v, jitter=draw.via_jitter,
                                   timing=TIMING) for v in via_noises}
    via = vias[via_noises[0]]  # the positions and times do not depend on the noise
    push_times = task.push_times(lambda x: prior.predict(x)[1], via)
    k_noise, k_scales = stiffness_noise(via_noises), stiffness_scales(scales)

    rows, traces = [], []
    gmr_cache = {}  # GMR ignores the via-points: one reproduction per scale serves every noise level
    bar = tqdm(total=len(via_noises) * len(scales) * len(methods), desc="sweep", unit="run", disable=not progress,
               file=sys.stderr)
    for noise in via_noises:
        posts = experiment.posteriors(models, vias[noise])
        for method in methods:
            for scale in scales:
                if method == "GMR" and scale in gmr_cache:
                    r, log = gmr_cache[scale]
                else:
                    r, log = measure(panda, scene, posts[method], vias[noise], start, method, scale, push, push_times)
                    if method == "GMR":
                        gmr_cache[scale] = r, log
                if noise == k_noise and scale in k_scales and log is not None:
                    every = max(1, int(round(task.PLAN_DT / log.control_dt)))
                    k_phys = np.trace(log.stiffness_physical, axis1=1, axis2=2) / 3
                    traces.append({"method": method, "scale": scale, "via_noise": noise,
                                   "t": log.t[::every].tolist(), "stiffness_N_per_m": k_phys[::every].tolist()})
                rows.append({"method": method, "scale": scale, "via_noise": noise, **r})
                bar.update()
    bar.close()

    result = {
        "config": {"scales": scales, "via_noises_m2": via_noises, "methods": list(methods), "seed": seed,
                   "controller": {k: v for k, v in _peg.plan_settings().to_dict().items()
                                  if k not in ("scale", "max_precision")},
                   "push": asdict(push), "duration_s": task.DURATION, "plan_dt_s": task.PLAN_DT,
                   "stiffness_figure": {"via_noise_m2": k_noise, "scales": k_scales}},
        "start": start.tolist(),
        "via_points": {"times": via.times.tolist(), "positions": via.positions.tolist(), "labels": via.labels},
        "push_times": push_times,
        "phases": task.phases(via),
        "results": rows,
        "stiffness_traces": traces,
    }
    if figures:
        result["figures"] = make_figures(result, out)
    result["wall_time_s"] = time.perf_counter() - t_start
    write_json(out / "compliance_vs_precision.json", result)
    return result


# ---------------------------------------------------------------------------------------------------- figures
def _series(result: dict, method: str, noise: float, key) -> tuple[np.ndarray, np.ndarray]:
    rows = sorted((r for r in result["results"] if r["method"] == method and r["via_noise"] == noise),
                  key=lambda r: r["scale"])
    return np.array([r["scale"] for r in rows]), np.array([key(r) for r in rows], float)


def make_figures(result: dict, out: Path) -> list[str]:
    """The trade-off figure and the stiffness-over-time figure."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cfg = result["config"]
    methods, noises = cfg["methods"], cfg["via_noises_m2"]
    paths = []

    fig, axes = plt.subplots(len(PUSH_NAMES), len(noises), figsize=(4.6 * len(noises) + 0.6, 8.4), squeeze=False,
                             sharex=True, sharey=True)
    for j, noise in enumerate(noises):
        for i, push_name in enumerate(PUSH_NAMES):
            ax = axes[i, j]
            for method in methods:
                k = METHODS.index(method)  # the same marker whichever methods are drawn
                s, err = _series(result, method, noise, lambda r: r["via_point_error_max"])
                _, disp = _series(result, method, noise, lambda r, p=push_name: r["push_displacement"][p])
                x, y = 100 * np.maximum(disp, FLOOR), 1000 * np.maximum(err, FLOOR)
                ax.plot(x, y, "-", marker=MARKERS[k % len(MARKERS)], color=COLORS[method], ms=5, lw=1.4,
                        label=method)
                ax.plot(x[-1:], y[-1:], marker=MARKERS[k % len(MARKERS)], color=COLORS[method], ms=9, mfc="none")
                _, sat = _series(result, method, noise, lambda r, p=push_name: r["push_saturated_steps"][p])
                if (sat > 0).any():
                    ax.plot(x[sat > 0], y[sat > 0], "x", color="k", ms=8, mew=1.5, ls="none",
                            label="push saturated the torques")
                for xi, yi, si, ha in ((x[0], y[0], s[0], "left"), (x[-1], y[-1], s[-1], "right")):
                    if len(s) > 1 or ha == "left":
                        ax.annotate(f"{si:g}", (xi, yi), xytext=(4 if ha == "left" else -4, 4),
                                    textcoords="offset points", ha=ha, fontsize=7, color=COLORS[method])
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.margins(x=0.1, y=0.12)  # room for the scale labels
            ax.grid(True, which="major", color="0.85", lw=0.6)
            ax.set_title(f"via-point noise {noise:g} m² (σ = {1000 * np.sqrt(noise):.2g} mm)\n"
                         f"push in the {'free motion' if push_name == 'free' else 'via-point phase'} "
                         f"(t = {result['push_times'][push_name]:.2f} s)", fontsize=9)
            if i == len(PUSH_NAMES) - 1:
                ax.set_xlabel("displacement under a 10 N, 0.2 s push [cm]")
            if j == 0:
                ax.set_ylabel("via-point error of the tip (max) [mm]")
    handles, labels = {}, {}
    for ax in axes.flat:  # the saturation marker may be in any panel
        for h, lab in zip(*ax.get_legend_handles_labels()):
            handles.setdefault(lab, h)
    order = sorted(handles, key=lambda lab: lab not in methods)  # methods first, then the saturation marker
    handles, labels = [handles[lab] for lab in order], order
    fig.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize=9, frameon=False)
    fig.suptitle("Compliance vs precision: each line sweeps the precision scale (labels at its ends) from compliant "
                 "(right) to stiff (circled, left);\nbetter is lower left. Error: max over the via-points the method "
                 "is conditioned on (GMR: those of the GMR-based GP)", fontsize=10)
    fig.tight_layout(rect=(0, 0.04, 1, 0.95))
    paths.append(out / "tradeoff.png")
    save_figure(fig, paths[-1], dpi=110)
    plt.close(fig)

    traces = result["stiffness_traces"]
    k_scales = cfg["stiffness_figure"]["scales"]
    if traces:
        fig, axes = plt.subplots(1, len(k_scales), figsize=(4.8 * len(k_scales) + 0.6, 4.8), squeeze=False,
                                 sharey=True)
        phases = result["phases"]
        via = result["via_points"]
        for ax, scale in zip(axes[0], k_scales):
            shade_phases(ax, phases, via["times"], fontsize=7)
            for tr in traces:
                if tr["scale"] == scale:
                    ax.semilogy(tr["t"], tr["stiffness_N_per_m"], color=COLORS[tr["method"]], lw=1.4,
                                label=tr["method"])
            ax.set(xlabel="t [s]", xlim=(0, task.DURATION))
            ax.set_title(f"precision scale {scale:g}", fontsize=10, pad=14)
            ax.grid(True, which="major", axis="y", color="0.85", lw=0.6)
        shown = np.concatenate([tr["stiffness_N_per_m"] for tr in traces])
        axes[0, 0].set_ylim(0.5 * shown.min(), 2.0 * shown.max())
        axes[0, 0].set_ylabel("stiffness Λ K_p, mean eigenvalue [N/m]")
        handles, labels = axes[0, 0].get_legend_handles_labels()
        fig.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize=9, frameon=False)
        fig.suptitle(f"Cartesian stiffness along the reproduction (via-point noise "
                     f"{cfg['stiffness_figure']['via_noise_m2']:g} m²; dotted: via-point times)", fontsize=10)
        fig.tight_layout(rect=(0, 0.07, 1, 1))
        paths.append(out / "stiffness_vs_time.png")
        save_figure(fig, paths[-1], dpi=110)
        plt.close(fig)
    return [str(p) for p in paths]


def print_table(result: dict) -> None:
    """One row per via-point noise, method and scale on stdout."""
    header = ("noise m²", "method", "scale", "err max mm", "err mean mm", "model mm", "push free cm",
              "push via cm", "K free N/m", "K obst N/m", "task", "saturated", "push sat")
    rows = [header]
    for r in result["results"]:
        if "diverged" in r:
            rows.append((f"{r['via_noise']:g}", r["method"], f"{r['scale']:g}", "diverged", *[""] * 9))
            continue
        k, p = r["stiffness"], r["push_displacement"]
        rows.append((f"{r['via_noise']:g}", r["method"], f"{r['scale']:g}", f"{1000 * r['via_point_error_max']:.2f}",
                     f"{1000 * r['via_point_error_mean']:.2f}", f"{1000 * r['model_error_max']:.2f}",
                     *(f"{100 * p[name]:.2f}" for name in PUSH_NAMES),
                     f"{k['free']['N_per_m']:.0f}", f"{k['obstacle']['N_per_m']:.0f}",
                     "yes" if r["task_success"] else "no", str(r["torque_saturation"]),
                     "/".join(str(r["push_saturated_steps"][name]) for name in PUSH_NAMES)))
    widths = [max(len(row[i]) for row in rows) for i in range(len(header))]
    print(f"\ncompliance vs precision: {len(result['results'])} reproductions in {result['wall_time_s']:.1f} s "
          f"(push times: " + ", ".join(f"{k} {v:.2f} s" for k, v in result["push_times"].items()) + ")")
    for row in rows:
        print("  ".join(c.ljust(w) if i == 1 else c.rjust(w) for i, (c, w) in enumerate(zip(row, widths))))


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("results/compliance"),
                        help="output folder (default: results/compliance)")
    parser.add_argument("--scales", type=positive_float, nargs="+", default=list(DEFAULT_SCALES),
                        help="precision scales (default: %(default)s)")
    parser.add_argument("--via-noise", type=positive_float, nargs="+", default=list(DEFAULT_VIA_NOISES),
                        help="via-point noise variances, m² (default: %(default)s)")
    parser.add_argument("--methods", nargs="+", default=list(METHODS), choices=METHODS, metavar="METHOD",
                        help=f"methods among {', '.join(repr(m) for m in METHODS)} (default: all)")
    parser.add_argument("--seed", type=non_negative_int, default=0, help="seed of the demonstrations and the situation")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)
    check_outputs(parser, folders={"--out": args.out})
    result = run(args.out, args.scales, args.via_noise, args.methods, args.seed, progress=not args.no_progress)
    print_table(result)
    print(f"wrote {args.out / 'compliance_vs_precision.json'} and " + ", ".join(result.get("figures", [])))
    return result


if __name__ == "__main__":
    main()
