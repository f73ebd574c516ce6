"""What compliance buys in contact: plan to the perceived hole, insert into the true one, in MuJoCo.

    python examples/contact_compliance.py --out DIR [--seeds 20] [--workers 2] [--backend loky|dask]
                                          [--scheduler ADDRESS] [--quick]

The peg-in-hole task of ``robots.peg.task`` (new situation: the hole 20 cm lower, a box in the way) with the
learners and planners of ``examples/_peg.py``. Perception puts the hole ``e`` away from where it is, in a horizontal
direction drawn per seed; every method plans to the perceived hole and its plan runs on the MuJoCo plant of the true
scene (``robots.physics``: a bore of the given radial clearance with a 2 mm 45° chamfer, friction 0.3) and is judged
physically (``robots.contact``). The grid crosses

- the lateral perception error e: 0, 0.5, 1, 2, 4 mm;
- the radial clearance: 0.2, 0.5, 1 mm;
- the precision scale (Q_t = scale · Σ_t⁻¹): 0.1, 1, 10;
- the methods: GMR-based GP, MOGP, and the GMR-based GP's reference tracked with a constant stiffness, at the
  GMR-based GP's and at the MOGP's median stiffness (of the plan at that scale), on the earlier tables'
  ("legacy") demonstrations; and at precision scale 1 the teacher-timed controls (``robots.peg.compliance.
  TEACHER_METHODS``): the GMR-based GP on the teacher's demonstrations with the press bounded to 5 N, its hole
  via-points firm, conditioned with perception's covariance as their via_variance, or firm with that covariance
  carried into the posterior ("hole uncertainty"), and the last with the search beyond the chamfer
  (``robots.peg.search``);

over ``--seeds`` seeds (demonstrations, start, via-point jitter, error direction). Writes

- ``DIR/contact.json``: ``{"cells": [{"hole_error_mm", "clearance_mm", "precision_scale", "n_seeds", "methods":
  {name: {"insertion", "jam", "peak_force_N", "impulse_Ns", "over_limit", "rim_speed", "time_to_insert_s",
  ...}}}], ...}`` (rates and medians over the seeds);
- ``DIR/contact_runs/seed_NNN.json``: every run's numbers, one file per seed (the run resumes from them);
- ``DIR/contact_success.png`` and ``DIR/contact_force.png``: insertion (and jam) rate and median peak force (the
  sensor-filtered ``peak_force_N``) against the error, per method, one panel per clearance and scale.

The seeds run as joblib processes (``--backend loky``, ``--workers``) or on a Dask cluster (``--backend dask``,
``--scheduler``). ``--quick``: 2 seeds of errors 0 and 2 mm, clearance 0.5 mm, scale 1 (tests).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import asdict
from functools import partial
from pathlib import Path

import _peg
from _cli import check_outputs, dask_client, positive_int, save_figure, write_json
from _plots import METHOD_COLORS

from robots.contact import SENSOR_CUTOFF_HZ
from robots.peg import compliance as contact_task
from robots.peg import judge, task
from robots.peg.search import SearchPattern

ERRORS_MM = (0.0, 0.5, 1.0, 2.0, 4.0)
CLEARANCES_MM = (0.2, 0.5, 1.0)
SCALES = (0.1, 1.0, 10.0)
#: The (error, clearance) cells of each teacher-timed control (mm, precision scale 1): the proposed control over
#: the targets' cells, the others where they differ from it (the machine is shared)
TEACHER_CELLS_MM = {"teacher + hole uncertainty + search": [(e, c) for c in (0.2, 0.5) for e in (0.0, 1.0, 2.0, 4.0)],
                    "teacher GMR-based GP": [(2.0, 0.2), (2.0, 0.5), (4.0, 0.5)],
                    "teacher + perception via_variance": [(2.0, 0.5)],
                    "teacher + hole uncertainty": [(2.0, 0.2), (2.0, 0.5), (4.0, 0.5)]}
LEARNED = ("GMR-based GP", "MOGP")
TEACHER = tuple(contact_task.TEACHER_METHODS)
METHODS = LEARNED + tuple(contact_task.CONSTANT_METHODS) + TEACHER
COLORS = {**{m: METHOD_COLORS[m] for m in LEARNED}, "constant K (GMR-based GP median)": "tab:olive",
          "constant K (MOGP median)": "tab:red", "teacher GMR-based GP": "tab:cyan",
          "teacher + perception via_variance": "tab:purple", "teacher + hole uncertainty": "tab:blue",
          "teacher + hole uncertainty + search": "black"}
STYLES = {"constant K (GMR-based GP median)": "--", "constant K (MOGP median)": "--", "teacher GMR-based GP": "-.",
          "teacher + perception via_variance": "-.", "teacher + hole uncertainty": "-.",
          "teacher + hole uncertainty + search": "-"}


def grid(quick: bool = False) -> dict:
    """The grid's axes (errors and clearances in mm)."""
    if quick:
        return {"errors_mm": [0.0, 2.0], "clearances_mm": [0.5], "scales": [1.0],
                "teacher_cells_mm": {m: [[0.0, 0.5], [2.0, 0.5]] for m in TEACHER}}
    return {"errors_mm": list(ERRORS_MM), "clearances_mm": list(CLEARANCES_MM), "scales": list(SCALES),
            "teacher_cells_mm": {m: [list(p) for p in cells] for m, cells in TEACHER_CELLS_MM.items()}}


def jobs(axes: dict, seeds, legacy_from: dict | None = None) -> list:
    """``(function, args)`` per seed: ``robots.peg.compliance.compliance_seed`` with the experiment's learners and
    planners (``_peg``'s partials of installed packages), picklable by reference (a worker needs no examples)."""
    planners = {float(s): _peg.planner(s) for s in {*axes["scales"], 1.0}}
    return [(partial(contact_task.compliance_seed, timing="legacy", teacher_methods=TEACHER,
                     make_planner=_peg.receding_planner(), teacher_cells_mm=axes["teacher_cells_mm"]),
             (seed, _peg.learners(), planners, axes["errors_mm"], axes["clearances_mm"],
              () if legacy_from else LEARNED)) for seed in seeds]


def _seed_path(out: Path, seed: int) -> Path:
    return out / "contact_runs" / f"seed_{seed:03d}.json"


def _done(out: Path, seed: int, axes: dict) -> dict | None:
    path = _seed_path(out, seed)
    if not path.exists():
        return None
    try:
        with open(path, encoding="utf-8") as f:
            data = json.load(f)
    except (OSError, ValueError):
        return None
    return data if data.get("axes") == axes else None


def run(out: Path, n_seeds: int = 20, workers: int = 2, backend: str = "loky", quick: bool = False,
        progress: bool = True, legacy_from: dict | None = None) -> dict:
    """Run the seeds not yet in ``out/contact_runs`` (each written when it finishes), then write contact.json.

    ``legacy_from``: an earlier contact.json of the same grid whose cells give today's controls (legacy timing: the
    same code, the same seeds) instead of rerunning them; only the teacher-timed controls run.
    """
    from joblib import Parallel, delayed, parallel_config
    from tqdm import tqdm

    axes = {**grid(quick), "legacy_rerun": legacy_from is None}
    (out / "contact_runs").mkdir(parents=True, exist_ok=True)
    results = {s: r for s in range(n_seeds) if (r := _done(out, s, axes)) is not None}
    todo = [s for s in range(n_seeds) if s not in results]
    t0 = time.perf_counter()
    if todo:
        bar = tqdm(total=len(todo), desc="seeds", unit="seed", disable=not progress, file=sys.stderr)
        with parallel_config(backend=backend, n_jobs=workers if backend == "loky" else -1):
            for run_ in Parallel(return_as="generator_unordered")(delayed(f)(*a)
                                                                  for f, a in jobs(axes, todo, legacy_from)):
                r = {"seed": run_.seed, **run_.details, "wall_s": run_.wall_s, "cpu_s": run_.cpu_s, "axes": axes}
                write_json(_seed_path(out, r["seed"]), r)
                results[r["seed"]] = r
                bar.update()
        bar.close()
    records = [rec for s in sorted(results) for rec in results[s]["records"]]
    cells = contact_task.compliance_cells(records)
    if legacy_from is not None:  # today's controls from the earlier run, the teacher-timed ones beside them
        key = ("hole_error_mm", "clearance_mm", "precision_scale")
        merged = {tuple(c[k] for k in key): c for c in legacy_from["cells"]}
        for c in cells:
            old = merged.setdefault(tuple(c[k] for k in key), {**c, "methods": {}})
            old["methods"] = {**old["methods"], **c["methods"]}
            old["n_seeds_teacher"] = c["n_seeds"]
        cells = [merged[k] for k in sorted(merged)]
    data = {"cells": cells, "methods": list(METHODS), "axes": axes,
            "n_seeds": n_seeds, "plant": judge.plant_config(),
            "timing": {"legacy": task.LEGACY_TIMING.to_dict(), "teacher": task.TEACHER_TIMING.to_dict()},
            "teacher_controller": judge.TEACHER_CONTROLLER, "force_threshold_N": judge.FORCE_THRESHOLD_N,
            "perception_std_m": contact_task.PERCEPTION_STD, "search": asdict(SearchPattern()),
            "run": {"backend": backend, "workers": workers, "seeds_run": len(todo),
                    "wall_time_s": time.perf_counter() - t0,
                    "worker_cpu_s": sum(results[s]["cpu_s"] for s in todo),
                    "load_average": list(os.getloadavg()) if hasattr(os, "getloadavg") else None},
            "notes": {"insertion": "tip inside the true bore at >= 90 % of the planned depth at the end (rate)",
                      "jam": "not inserted, stalled (< 2 mm/s over the last 0.1 s) while touching the bore (rate)",
                      "peak_force_N": "median over seeds of the largest total contact force on the peg once the tip "
                                      "is below rim + 1 cm, as a force sensor of the stated bandwidth reads it "
                                      "(first-order low-pass, robots.contact.sensor_force)",
                      "sensor_cutoff_hz": SENSOR_CUTOFF_HZ,
                      "raw_peak_force_N": "median over seeds of the same peak unfiltered (per 1 ms control period)",
                      "impulse_Ns": "median over seeds of the integral of that (raw) force's magnitude",
                      "precision_scale": "Q_t = scale * Sigma_t^-1 (stiffness ~ sqrt(scale))",
                      "constant K": "the GMR-based GP's reference, K_p = (median of the named plan's K_p) I",
                      "over_limit": "rate of runs whose sensor-filtered force on the peg ever exceeds "
                                    "force_threshold_N (a Franka's collision reflex would have stopped them)",
                      "max_peak_force_N": "largest sensor-filtered peak over the seeds",
                      "rim_speed": "median over seeds of the tip's speed at its first sample below the rim, m/s",
                      "time_to_insert_s": "median over the inserted seeds of the time from the start to 90 % of "
                                          "the depth, s",
                      "teacher": "the teacher-timed controls: precision scale 1 only, legacy timing for the others"}}
    write_json(out / "contact.json", data)
    return data


# ---------------------------------------------------------------------------------------------------- figures
def make_figures(data: dict, out: Path) -> list[str]:
    """Insertion/jam rate and median peak force against the error: one panel per (clearance, scale)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    axes_ = data["axes"]
    cl, sc = axes_["clearances_mm"], axes_["scales"]
    cells = {(c["clearance_mm"], c["precision_scale"], c["hole_error_mm"]): c for c in data["cells"]}
    paths = []
    for kind, fname in (("success", "contact_success.png"), ("force", "contact_force.png")):
        fig, axs = plt.subplots(len(cl), len(sc), figsize=(max(4.2 * len(sc), 10.0), 3.3 * len(cl) + 1.0),
                                sharex=True, sharey=True,
                                squeeze=False)
        for i, c in enumerate(cl):
            for j, s in enumerate(sc):
                ax = axs[i, j]
                errs = [e for e in axes_["errors_mm"] if (c, s, e) in cells]
                for m in data["methods"]:
                    here = [(e, cells[(c, s, e)]["methods"][m]) for e in errs if m in cells[(c, s, e)]["methods"]]
                    if not here:  # the teacher-timed controls: scale 1 and their clearances only
                        continue
                    es, ms = [e for e, _ in here], [x for _, x in here]
                    if kind == "success":
                        ax.plot(es, [x["insertion"] for x in ms], marker="o", color=COLORS[m],
                                ls=STYLES.get(m, "-"), label=f"{m}: inserted")
                        ax.plot(es, [x["jam"] for x in ms], marker="x", color=COLORS[m], ls=":", lw=0.8,
                                label=f"{m}: jammed")
                    else:
                        ax.semilogy(es, [max(x["peak_force_N"] or 0.0, 0.1) for x in ms], marker="o",
                                    color=COLORS[m], ls=STYLES.get(m, "-"), label=m)
                if kind == "force":
                    ax.axhline(judge.FORCE_THRESHOLD_N, color="red", lw=0.6, ls=":")
                ax.set_title(f"clearance {c:g} mm, scale {s:g}", fontsize=9)
                ax.axvline(c + 2.0, color="0.6", lw=0.6, ls=":")  # clearance + chamfer width
                if i == len(cl) - 1:
                    ax.set_xlabel("perception error [mm]")
                if j == 0:
                    ax.set_ylabel("rate over seeds" if kind == "success" else "median peak force [N], 30 Hz (0 → 0.1)")
        if kind == "success":
            axs[0, 0].set_ylim(-0.05, 1.05)
        legend = {}
        for ax in axs.flat:  # every method once (the teacher-timed ones are in the scale-1 panels only)
            for handle, label in zip(*ax.get_legend_handles_labels()):
                legend.setdefault(label, handle)
        handles, labels = list(legend.values()), list(legend)
        fig.legend(handles, labels, loc="lower center", ncol=4 if kind == "success" else 2, fontsize=7, frameon=False)
        what = "insertion (o, solid/dashed) and jam (x, dotted) rates" if kind == "success" else (
            f"median peak force (as a {SENSOR_CUTOFF_HZ:g} Hz force sensor reads it)")
        fig.suptitle(f"Plan to the perceived hole, insert into the true one: {what}\n({data['n_seeds']} seeds; "
                     "dotted grey: clearance + 2 mm chamfer)", fontsize=10)
        fig.tight_layout(rect=(0, 0.1 if kind == "success" else 0.07, 1, 0.93))
        paths.append(str(save_figure(fig, out / fname, dpi=100)))
        plt.close(fig)
    return paths


def stiffness_figure(out: Path, seed: int = 0, error_mm: float = 2.0) -> dict:
    """The plan's stiffness along the teacher-timed reproduction (seed ``seed``, perceived hole ``error_mm`` off):
    the hole's via-points firm (before), conditioned with perception's covariance as their via_variance, and firm
    with perception's uncertainty carried into the posterior (after); sideways (x, y) and along the axis (z).
    Writes ``contact_stiffness.png``; returns the numbers at the rim."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from robots import CartesianPlan
    from robots.peg import runs

    draw = task.draw_seed(task.SeedSpec(seed))
    models, _ = runs.fit_learners(draw.demos, {k: v for k, v in _peg.learners().items() if k != "mogp"})
    prior = runs.prior_mean(models[runs.PRIOR])
    scene = task.new_situation_scene()
    direction = contact_task.error_direction(np.random.SeedSequence([seed, contact_task.DIRECTION_STREAM]))
    perceived = contact_task.perceived_scene(scene, error_mm / 1000, direction)
    cov = contact_task.PERCEPTION_STD ** 2 * np.eye(3)
    firm = task.via_point_rule(prior, draw.start, perceived, jitter=draw.via_jitter).without("above-hole")
    loose = task.via_point_rule(prior, draw.start, perceived, jitter=draw.via_jitter,
                                hole_variance=task.hole_via_variance(cov)).without("above-hole")
    posteriors = {"hole via-points firm (before)": models["gp"].condition(*firm),
                  "perception covariance as via_variance": models["gp"].condition(*loose),
                  "perception covariance carried into the posterior (after)":
                      task.HoleUncertainPosterior(models["gp"], firm, cov)}
    styles = {"hole via-points firm (before)": ("0.4", "-"),
              "perception covariance as via_variance": ("tab:purple", "--"),
              "perception covariance carried into the posterior (after)": ("tab:blue", "-")}
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), sharex=True)
    rim_time = task.TEACHER_TIMING.rim_time
    numbers = {}
    for name, post in posteriors.items():
        plan = CartesianPlan.from_lqr(_peg.planner()(post, task.plan_times(), np.r_[draw.start, 0.0, 0.0, 0.0]))
        kp = np.diagonal(plan.stiffness, axis1=1, axis2=2)
        t = plan.times[:-1]
        colour, ls = styles[name]
        axes[0].plot(t, 0.5 * (kp[:, 0] + kp[:, 1]), color=colour, ls=ls, label=name)
        axes[1].plot(t, kp[:, 2], color=colour, ls=ls, label=name)
        i = int(np.argmin(np.abs(t - rim_time)))
        numbers[name] = {"lateral_per_s2": float(0.5 * (kp[i, 0] + kp[i, 1])), "axial_per_s2": float(kp[i, 2])}
    for ax, what in zip(axes, ("sideways (mean of x, y)", "along the insertion axis (z)")):
        ax.axvline(rim_time, color="k", lw=0.6, ls=":")
        ax.axvspan(task.TEACHER_TIMING.insertion_start, task.TEACHER_TIMING.insertion_end, color="0.92")
        ax.set(xlabel="t [s]", ylabel="plan stiffness K_p [1/s²]", title=what,
               xlim=(1.5, task.TEACHER_TIMING.plan_duration))
    axes[0].legend(fontsize=7, loc="center right")
    fig.suptitle(f"Teacher-timed GMR-based GP, seed {seed}, hole perceived {error_mm:g} mm off, perception σ = "
                 f"{1000 * contact_task.PERCEPTION_STD:g} mm (grey band: insertion; dotted: rim)", fontsize=9)
    fig.tight_layout()
    save_figure(fig, out / "contact_stiffness.png", dpi=100)
    plt.close(fig)
    return numbers


def print_table(data: dict) -> None:
    """Insertion / jam rate and median peak force per cell and method on stdout; then the teacher-timed controls
    with the force verdict, the rim speed and the time to insert."""
    today = [m for m in data["methods"] if m not in TEACHER]
    short = {m: m.replace("constant K ", "K=").replace(" median", "") for m in data["methods"]}
    print(f"{'e mm':>5} {'c mm':>5} {'scale':>5} | " + " | ".join(f"{short[m]:^26}" for m in today))
    for c in data["cells"]:
        cols = [f"{x['insertion']:4.0%} jam {x['jam']:4.0%} {x['peak_force_N'] or 0:7.0f} N"
                for x in (c["methods"][m] for m in today)]
        print(f"{c['hole_error_mm']:5.1f} {c['clearance_mm']:5.1f} {c['precision_scale']:5g} | " + " | ".join(cols))
    print("\nteacher-timed controls (scale 1): insertion, jam, over the force limit, sensor peak median / max, "
          "rim speed median, time to insert median / max")
    for m in TEACHER:
        print(m)
        for c in data["cells"]:
            x = c["methods"].get(m)
            if x is None:
                continue
            speed = "-" if x.get("rim_speed") is None else f"{100 * x['rim_speed']:.1f} cm/s"
            t = "-" if x.get("time_to_insert_s") is None else (f"{x['time_to_insert_s']:.1f} / "
                                                              f"{x['max_time_to_insert_s']:.1f} s")
            print(f"  e {c['hole_error_mm']:3.1f} mm, c {c['clearance_mm']:3.1f} mm: {x['insertion']:4.0%} jam "
                  f"{x['jam']:4.0%} over {x['over_limit']:4.0%}  {x['peak_force_N'] or 0:5.1f} / "
                  f"{x['max_peak_force_N'] or 0:5.1f} N  {speed}  {t}")


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("contact"), help="output folder (default: contact)")
    parser.add_argument("--seeds", type=positive_int, default=None, help="seeds (default 20; 2 with --quick)")
    parser.add_argument("--workers", type=positive_int, default=2, help="joblib processes (default 2)")
    parser.add_argument("--backend", choices=("loky", "dask"), default="loky",
                        help="loky: processes here (default); dask: a Dask cluster")
    parser.add_argument("--scheduler", default=None,
                        help="with --backend dask: the scheduler's address (default: a local cluster of --workers)")
    parser.add_argument("--quick", action="store_true", help="2 seeds, errors 0 and 2 mm, clearance 0.5 mm, scale 1")
    parser.add_argument("--no-figures", action="store_true", help="skip the figures")
    parser.add_argument("--legacy-from", type=Path, default=None,
                        help="an earlier contact.json whose cells give today's (legacy-timed) controls: only the "
                             "teacher-timed controls run")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)
    if args.scheduler is not None and args.backend != "dask":
        parser.error("argument --scheduler: only with --backend dask")
    check_outputs(parser, folders={"--out": args.out})
    legacy = None
    if args.legacy_from is not None:
        try:
            legacy = json.loads(args.legacy_from.read_text(encoding="utf-8"))
            legacy["cells"]
        except (OSError, ValueError, KeyError, TypeError) as exc:
            parser.error(f"argument --legacy-from: cannot read the cells of {args.legacy_from}: {exc}")
    n_seeds = args.seeds or (2 if args.quick else 20)
    with dask_client(parser, args.backend, args.scheduler, args.workers, 10.0):  # joblib's Dask backend uses it
        data = run(args.out, n_seeds, args.workers, args.backend, args.quick, progress=not args.no_progress,
                   legacy_from=legacy)
    if not args.no_figures:
        data["figures"] = make_figures(data, args.out)
        data["stiffness_at_rim_per_s2"] = stiffness_figure(args.out)
        data["figures"].append(str(args.out / "contact_stiffness.png"))
        write_json(args.out / "contact.json", data)
    print_table(data)
    print(f"{data['run']['seeds_run']} seeds run in {data['run']['wall_time_s']:.1f} s; "
          f"wrote {args.out / 'contact.json'}")
    return data


if __name__ == "__main__":
    main()
