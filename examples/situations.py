"""The situation map: where does MOGP miss the hole? The peg-in-hole experiment over a grid of new situations.

    python examples/situations.py --out DIR [--seeds 20] [--workers 2] [--quick]
    python examples/situations.py --out DIR --backend dask --scheduler tcp://HOST:8786

Two parts, every cell repeated over ``--seeds`` robustness runs (demonstrations, start, via-point jitter) with the
four methods of ``robots.peg.runs.METHODS`` (no pushes):

- the map, crossed fully: the obstacle's position along the demonstrated route (a fraction of the way from the
  start to the demonstrated hole) x the hole's displacement (20 cm down, as in the paper, and moved sideways,
  perpendicular to the route, by 0, 5, 10 or 20 cm);
- one-at-a-time sweeps around the paper's setting (its obstacle, the hole 20 cm down): the time of the last
  obstacle via-point (the rule's, far from the 2.0 s alignment, or moved close to it), the demonstrations'
  variability (x0.5, x1, x2), the MOGP's mean function (constant, or zero as GPy's default in the paper); and
  the hole moved sideways by 5, 10 or 20 cm without the drop.

Writes ``DIR/situations.json`` (``{"cells": [{"situation": {...}, "n_seeds": n, "methods": {name: {"insertion":
rate, "task": rate, "approach_angle_deg": median, ...}}}]}``) atomically after every cell; a second run skips the
cells already there (same situation, at least as many seeds), so an interrupted run resumes; ``"runs"`` lists every
run (backend, the ``grid`` of situations asked, cells and seeds run, times). Then the figures
``DIR/situations_success.png``, ``DIR/situations_approach.png`` and ``DIR/situations_sweeps.png``.

``--mechanism`` instead writes ``DIR/mechanism.json`` and ``DIR/situations_shift.png``: the numbers behind the
methods' behaviour (the demonstrations' spread, the prior's and the posteriors' means near the hole, the fitted
lengthscales), medians over the seeds, in the paper's setting and with the hole also 20 cm sideways.

The seeds run in parallel through joblib: processes on this machine (``--workers``), or a Dask cluster
(``--backend dask``; needs ``pip install "gmrgp[cluster]"`` here and this project installed on the scheduler and
every worker: the tasks reference its packages only, never this folder). A broken cluster stops the run with an
error (exit status 1): a seed that fails there (e.g. the scheduler cannot deserialise it) at once, and no seed
finishing within ``--timeout`` seconds (default 120; no worker, or workers that stopped because they cannot import
the packages); ``--timeout`` is also the wait to connect to ``--scheduler``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import _peg
import numpy as np
from _cli import check_outputs, dask_client, positive_float, positive_int, save_figure, write_json
from _plots import METHOD_COLORS

from robots.peg import runs as experiment
from robots.peg import task

METHODS = tuple(experiment.METHODS)
DEFAULT_TIMEOUT = 120.0  # s, --timeout: the Dask client's wait to connect, and for the next seed to finish

HOLE_DROP = -task.HOLE_OFFSET[2]  # m, the paper's 20 cm
FRACTIONS = (0.2, 0.4, 0.6, 0.8)  # obstacle positions along the route, start -> demonstrated hole
LATERALS = (0.0, 0.05, 0.10, 0.20)  # m, the hole's sideways displacement (with the 20 cm drop)
OUT_TIMES = (1.5, 1.8)  # s, the last obstacle via-point moved towards the alignment time
VARIABILITIES = (0.5, 2.0)  # x today's demonstrator variability
MOGP_MEANS = ("zero",)  # besides the experiment's "constant"
PAPER_MOGP_MEAN = "constant"  # the experiment's MOGP mean (examples/peg_in_hole.py)


# ---------------------------------------------------------------------------------------------------- the grid
def situation(obstacle_fraction: float | None = None, hole_lateral: float = 0.0, hole_drop: float = HOLE_DROP,
              obstacle_out_time: float | None = None, variability: float = 1.0,
              mogp_mean: str = PAPER_MOGP_MEAN, part: str = "map") -> dict:
    """One cell's coordinates, JSON-ready; ``obstacle_fraction=None`` is the paper's obstacle (``OBSTACLE_XY``)."""
    scene = task.situation_scene(obstacle_fraction, hole_lateral, hole_drop)
    offset = scene.cylinder.base_center - task.demonstration_scene().cylinder.base_center
    return {"part": part, "obstacle_fraction": obstacle_fraction,
            "obstacle_xy_m": np.round(scene.obstacle.center[:2], 6).tolist(), "hole_lateral_m": hole_lateral,
            "hole_drop_m": hole_drop, "hole_offset_m": np.round(offset, 6).tolist(),
            "obstacle_out_time_s": obstacle_out_time, "variability": variability, "mogp_mean": mogp_mean}


def grid(quick: bool = False) -> list[dict]:
    """The cells: the map (obstacle position x hole displacement), then the one-at-a-time sweeps."""
    fractions, laterals = ((0.35, 0.65), (0.0, 0.20)) if quick else (FRACTIONS, LATERALS)
    cells = [situation(f, lat) for lat in laterals for f in fractions]
    if quick:
        return cells + [situation(mogp_mean="zero", part="sweep")]
    cells.append(situation(part="sweep"))  # the paper's setting, the sweeps' centre
    cells += [situation(obstacle_out_time=t, part="sweep") for t in OUT_TIMES]
    cells += [situation(variability=v, part="sweep") for v in VARIABILITIES]
    cells += [situation(mogp_mean=m, part="sweep") for m in MOGP_MEANS]
    cells += [situation(hole_lateral=lat, hole_drop=0.0, part="sweep") for lat in LATERALS if lat > 0]
    return cells


def cell_key(sit: dict) -> str:
    return json.dumps(sit, sort_keys=True)


def situation_kwargs(sit: dict) -> dict:
    """The :func:`robots.peg.runs.run_seed` keywords of a cell (the learners and the planner included)."""
    return {"learners": _peg.learners(sit["mogp_mean"]), "planner": _peg.planner(),
            # the coordinates the cell records (rounded to the micrometre): what is simulated is what the JSON says
            "scene": task.new_situation_scene(obstacle_xy=sit["obstacle_xy_m"], hole_offset=sit["hole_offset_m"]),
            "variability": task.DemoVariability().scaled(sit["variability"]),
            "obstacle_out_time": sit["obstacle_out_time_s"], "push": None, "describe": _peg.describe()}


def seed_record(run: experiment.SeedRun) -> dict:
    """One robustness run of a cell reduced to the numbers situations.json keeps per seed."""
    methods = {name: {"insertion": e.success, "task": e.task_success, "entered_from_top": e.entered_from_top,
                      "obstacle_collision": e.obstacle_collision, "approach_angle_deg": e.approach_angle_deg,
                      "axis_distance_above_rim_m": e.axis_distance_above_rim,
                      "height_above_rim_at_alignment_m": e.height_above_rim_at_alignment,
                      "axis_distance_at_alignment_m": e.axis_distance_at_alignment,
                      "end_error_m": e.via_point_error["end"]} for name, e in run.evaluations.items()}
    mogp = run.fit_summaries["mogp"]
    upper = {h["name"] for h in mogp["at_bounds"] if h["side"] == "upper"}
    return {"seed": run.seed, "via_points": run.via.to_dict(), "methods": methods,
            "mogp": {"lengthscales_s": mogp["lengthscales"], "noise_variance_m2": mogp["noise_variance"],
                     "noise_at_upper_bound": [f"noise_variance_[{j}]" in upper
                                              for j in range(len(mogp["noise_variance"]))]},
            "wall_s": run.wall_s, "cpu_s": run.cpu_s}


def _median(stats: dict | None) -> float | None:
    return None if stats is None else stats["median"]


def summarise_cell(sit: dict, runs: list[experiment.SeedRun]) -> dict:
    """A cell of situations.json: rates and medians per method over its seeds (``robots.peg.task.summarise``),
    the per-seed numbers beside."""
    runs = sorted(runs, key=lambda r: r.seed)
    records = [seed_record(r) for r in runs]
    ls = np.array([r["mogp"]["lengthscales_s"] for r in records])
    noise = np.array([r["mogp"]["noise_variance_m2"] for r in records])
    mogp_fit = {"lengthscales_s_median": np.median(ls, axis=0).tolist(),
                "lengthscales_s_range": [float(ls.min()), float(ls.max())],
                "noise_variance_m2_median": np.median(noise, axis=0).tolist(),
                "noise_at_upper_bound_rate": float(np.mean([r["mogp"]["noise_at_upper_bound"] for r in records]))}
    methods = {}
    for name in METHODS:
        s = task.summarise([r.evaluations[name] for r in runs])
        m = {"insertion": s["success_rate"], "task": s["task_success_rate"],
             "entered_from_top": s["entered_from_top_rate"], "obstacle_collision": s["obstacle_collision_rate"],
             "approach_angle_deg": _median(s["approach_angle_deg"]),
             "axis_distance_above_rim_m": _median(s["axis_distance_above_rim"]),
             "height_above_rim_at_alignment_m": _median(s["height_above_rim_at_alignment"]),
             "axis_distance_at_alignment_m": _median(s["axis_distance_at_alignment"]),
             "end_error_m": _median(s["via_point_error"]["end"]),
             "n_crossed_rim": 0 if s["approach_angle_deg"] is None else s["approach_angle_deg"]["n"]}
        if name.startswith("MOGP"):
            m.update(mogp_fit)
        methods[name] = m
    out_times = [r.via.time_of("obstacle-out") for r in runs if "obstacle-out" in r.via.labels]
    return {"situation": sit, "n_seeds": len(runs), "methods": methods,
            "obstacle_out_time_s_median": float(np.median(out_times)) if out_times else None, "seeds": records}


# ---------------------------------------------------------------------------------------------------- the run
@dataclass
class Progress:
    cells_run: int = 0
    seeds_run: int = 0
    wall_time_s: float = 0.0
    worker_wall_s: float = 0.0  # summed over the seeds, as each worker measured it
    worker_cpu_s: float = 0.0


def load(path: Path) -> dict:
    """The JSON of a previous run, or an empty map."""
    if path.exists():
        with open(path, encoding="utf-8") as f:
            return json.load(f)
    return {"cells": [], "runs": []}


class ClusterError(RuntimeError):
    """A Dask cluster that failed a run or made no progress within the timeout."""


def _loky_results(jobs: list[tuple[dict, int]], workers: int):
    """(index, run) of every job, on ``workers`` joblib processes here (in order)."""
    from joblib import Parallel, delayed

    calls = (delayed(experiment.run_seed_in_process)(task.SeedSpec(seed=seed), **situation_kwargs(sit))
             for sit, seed in jobs)
    yield from enumerate(Parallel(n_jobs=workers, return_as="generator")(calls))


def _dask_results(jobs: list[tuple[dict, int]], client, timeout: float):
    """(index, run) of every job as it finishes on the Dask cluster of ``client`` (``distributed``'s public API).

    The tasks reference installed packages only (``robots.peg.runs.run_seed_in_process`` with ``gmrgp`` learners
    and a ``control`` planner), so the workers need the packages, not this folder. Raises :class:`ClusterError` when
    a task fails (e.g. a worker cannot import a package, the scheduler cannot deserialise a task) or when no task
    finishes within ``timeout`` seconds (no worker, workers lost); the other tasks are cancelled.
    """
    from distributed import wait

    futures = {}
    for i, (sit, seed) in enumerate(jobs):
        fut = client.submit(experiment.run_seed_in_process, task.SeedSpec(seed=seed), **situation_kwargs(sit),
                            key=f"situation-seed-{i}-{seed}", pure=False)
        futures[fut] = i
    pending = set(futures)
    try:
        while pending:
            try:
                done, pending = wait(pending, timeout=timeout, return_when="FIRST_COMPLETED")
            except TimeoutError:
                workers = len(client.scheduler_info().get("workers", {}))
                raise ClusterError(f"no seed finished within {timeout:g} s ({len(pending)} of {len(jobs)} waiting, "
                                   f"{workers} workers connected; a worker that cannot import this project's packages "
                                   "stops): check that every worker has the project installed (--timeout)") from None
            for fut in done:
                if fut.status != "finished":
                    exc = fut.exception()
                    what = " ".join(str(exc).split())  # one line
                    raise ClusterError(f"a seed failed on the cluster ({type(exc).__name__}: {what}); check that "
                                       "the scheduler and every worker have this project and its dependencies "
                                       "installed") from exc
                yield futures[fut], fut.result()
    finally:
        client.cancel(list(pending))


def run(out: Path, cells: list[dict], n_seeds: int = 20, workers: int = 2, backend: str = "loky",
        progress: bool = True, client=None, timeout: float = DEFAULT_TIMEOUT) -> dict:
    """Run the cells not yet in ``out/situations.json`` and write it after every finished cell; returns it.

    ``backend``: ``"loky"`` (joblib processes on this machine) or ``"dask"`` (the cluster of the
    ``distributed.Client`` ``client``, waiting at most ``timeout`` s for each next seed: :func:`_dask_results`).
    """
    from tqdm import tqdm

    path = out / "situations.json"
    data = load(path)
    data.setdefault("runs", [])
    done = {cell_key(c["situation"]): c for c in data["cells"] if c["n_seeds"] >= n_seeds}
    todo = [s for s in cells if cell_key(s) not in done]
    stats = Progress(cells_run=len(todo), seeds_run=len(todo) * n_seeds)
    t0 = time.perf_counter()
    order = {cell_key(s): i for i, s in enumerate(cells)}

    def save(finished: dict) -> None:
        kept = {cell_key(c["situation"]): c for c in data["cells"]}
        kept.update(finished)
        data["cells"] = sorted(kept.values(), key=lambda c: order.get(cell_key(c["situation"]), len(order)))
        write_json(path, data)

    if todo:
        jobs = [(s, seed) for s in todo for seed in range(n_seeds)]
        pending: dict[str, list] = {cell_key(s): [] for s in todo}
        finished = dict(done)
        bar = tqdm(total=len(jobs), desc=f"{len(todo)} cells", unit="seed", disable=not progress, file=sys.stderr)
        results = (_dask_results(jobs, client, timeout) if backend == "dask"
                   else _loky_results(jobs, min(workers, len(jobs))))
        for i, result in results:
            key = cell_key(jobs[i][0])
            pending[key].append(result)
            stats.worker_wall_s += result.wall_s
            stats.worker_cpu_s += result.cpu_s
            bar.update()
            if len(pending[key]) == n_seeds:
                finished[key] = summarise_cell(jobs[i][0], pending.pop(key))
                save(finished)
        bar.close()
    stats.wall_time_s = time.perf_counter() - t0
    data["runs"].append({"backend": backend, "workers": workers, "n_seeds": n_seeds, "grid": list(cells),
                         "cells_run": stats.cells_run,
                         "seeds_run": stats.seeds_run, "wall_time_s": stats.wall_time_s,
                         "seconds_per_seed": stats.wall_time_s / max(stats.seeds_run, 1),
                         "worker_wall_s": stats.worker_wall_s, "worker_cpu_s": stats.worker_cpu_s,
                         "load_average": list(os.getloadavg()) if hasattr(os, "getloadavg") else None})
    data["methods"] = list(METHODS)
    data["notes"] = {
        "insertion": "entered the hole from the top, no wall contact, ended below the rim (rate over seeds)",
        "task": "insertion and no collision with the obstacle (rate over seeds)",
        "approach_angle_deg": "tip velocity's angle from the downward vertical as it last crosses the rim's plane "
                              "(median over seeds that cross it)",
        "axis_distance_above_rim_m": f"horizontal distance from the hole's axis where the tip last descends "
                                     f"through the plane {task.APPROACH_HEIGHT} m above the rim (median)",
        "hole_lateral_m": "sideways displacement of the hole, perpendicular to the demonstrated route (positive: "
                          "to the left facing the hole)",
        "obstacle_fraction": "obstacle position along the route, start (0) to the demonstrated hole (1); null: "
                             "the paper's obstacle",
    }
    save({})
    return data


# ---------------------------------------------------------------------------------------------------- mechanism
def mechanism_one(seed: int, hole_lateral: float = 0.0) -> dict:
    """The numbers behind the methods' behaviour in one run of the paper's setting (or the hole moved sideways).

    In the legacy timing (the paper's 3 s reproductions, which docs/situations.md discusses). The demonstrations'
    spread at the alignment, the prior's and the posteriors' means at the alignment and at the end, when MOGP's mean
    passes the demonstrated final depth, the GMR-based GP's lengthscales, MOGP's standard deviation. Heights are
    relative to the new rim, m; spreads are standard deviations across the demonstrations.
    """
    sit = situation(hole_lateral=hole_lateral, part="sweep")
    kwargs = situation_kwargs(sit)
    # the paper's setting and its 3 s timing: the times below (2.0-3.0 s) are the legacy timing's
    run = experiment.run_seed_in_process(task.SeedSpec(seed=seed, timing="legacy"), keep=True, **kwargs)
    scene, old = kwargs["scene"], task.demonstration_scene()
    rim, old_rim = task.rim(scene), task.rim(old)
    t = task.plan_times("legacy")
    demos = np.stack(run.draw.demos)  # (3, 100, 3)
    td = task.demo_times("legacy")
    i_align = int(np.argmin(np.abs(td - task.ALIGN_TIME)))
    free = (td > 0.5) & (td < 1.5)
    spread = demos.std(axis=0)  # (100, 3)
    out = {"seed": seed, "hole_lateral_m": hole_lateral,
           "demo_sd_at_alignment_m": spread[i_align].tolist(), "demo_time_at_alignment_s": float(td[i_align]),
           "demo_range_at_alignment_m": np.ptp(demos[:, i_align], axis=0).tolist(),
           "demo_sd_free_max_m": float(np.linalg.norm(spread[free], axis=1).max()),
           "gp_lengthscales_s": [float(v) for v in run.models["gp"].lengthscales_],
           "mogp_lengthscales_s": sorted(float(k.lengthscale) for k in run.models["mogp"].kernels_),
           "mogp_noise_variance_m2": [float(v) for v in run.models["mogp"].noise_variance_]}
    prior_mean, prior_cov = run.models[experiment.PRIOR].predict(t[:, None])
    prior_sd = np.sqrt(np.diagonal(prior_cov, axis1=1, axis2=2))
    k_align = int(np.argmin(np.abs(t - task.ALIGN_TIME)))
    out["prior_sd_at_alignment_m"] = prior_sd[k_align].tolist()
    out["prior_sd_at_end_m"] = prior_sd[-1].tolist()
    out["prior_sd_free_m"] = [float(prior_sd[(t > 0.5) & (t < 1.5)].max(axis=1).min()),
                              float(prior_sd[(t > 0.5) & (t < 1.5)].max())]
    means = {"prior": prior_mean}
    for name in ("GMR-based GP", "MOGP", "MOGP + above-hole"):
        mean, cov = run.posteriors[name].predict(t[:, None])
        means[name] = mean
        if name == "MOGP":
            out["mogp_sd_m"] = float(np.median(np.sqrt(np.diagonal(cov, axis1=1, axis2=2))))
    for name, mean in means.items():
        z, d = mean[:, 2] - rim[2], np.linalg.norm(mean[:, :2] - rim[:2], axis=1)
        entry = {"height_above_rim_at": {f"{tt:.2f}": float(np.interp(tt, t, z)) for tt in (2.0, 2.5, 2.75, 3.0)},
                 "axis_distance_at": {f"{tt:.2f}": float(np.interp(tt, t, d)) for tt in (2.0, 2.5, 2.75, 3.0)}}
        below_old = np.flatnonzero(mean[:, 2] < old_rim[2] - task.INSERT_DEPTH - 1e-3)
        entry["time_below_demonstrated_end_s"] = float(t[below_old[0]]) if below_old.size else None
        out[name] = entry
    for name, e in run.evaluations.items():
        out.setdefault(name, {}).update({"rim_speed_m_s": e.rim_speed, "approach_angle_deg": e.approach_angle_deg,
                                         "insertion": e.success})
    inertia = np.linalg.eigvalsh(run.evaluations["GMR-based GP"].log.task_inertia)  # (N, 3), kg, ascending
    out["task_inertia_eigenvalues_kg"] = np.median(inertia, axis=0).tolist()
    out["logs"] = {name: e.log.tool_position[::10].tolist() for name, e in run.evaluations.items()}
    out["log_t"] = run.evaluations["GMR-based GP"].log.t[::10].tolist()
    out["means"] = {name: m.tolist() for name, m in means.items()}
    out["rim"] = rim.tolist()
    out["demos"] = demos.tolist()
    return out


def mechanism(out: Path, n_seeds: int, workers: int, progress: bool = True) -> dict:
    """:func:`mechanism_one` over seeds, in the paper's setting and with the hole 20 cm sideways; writes
    ``out/mechanism.json`` (medians; the figure's paths of seed 0) and ``out/situations_shift.png``."""
    from joblib import Parallel, delayed
    from tqdm import tqdm

    jobs = [(s, lat) for lat in (0.0, 0.20) for s in range(n_seeds)]
    runs = list(tqdm(Parallel(n_jobs=workers, return_as="generator")(delayed(mechanism_one)(s, lat)
                                                                      for s, lat in jobs),
                     total=len(jobs), desc="mechanism", unit="seed", disable=not progress, file=sys.stderr))
    result = {}
    for lat in (0.0, 0.20):
        rs = [r for r in runs if r["hole_lateral_m"] == lat]
        result[f"hole_lateral_{100 * lat:.0f}cm"] = {"n_seeds": len(rs), "range": {
            k: [float(np.min([r[k] for r in rs])), float(np.max([r[k] for r in rs]))]
            for k in ("gp_lengthscales_s", "mogp_lengthscales_s", "demo_sd_free_max_m", "mogp_sd_m")},
            "median": _nested_median(
            [{k: v for k, v in r.items() if k not in ("logs", "log_t", "means", "demos", "rim", "seed")}
             for r in rs])}
    result["figure"] = str(_shift_figure([r for r in runs if r["seed"] == 0], out / "situations_shift.png"))
    write_json(out / "mechanism.json", result)
    return result


def _nested_median(dicts: list[dict]):
    """Element-wise median of equally shaped nested dicts/lists of numbers (None ignored)."""
    first = dicts[0]
    if isinstance(first, dict):
        return {k: _nested_median([d[k] for d in dicts]) for k in first}
    if isinstance(first, list):
        return [_nested_median([d[i] for d in dicts]) for i in range(len(first))]
    if isinstance(first, bool) or first is None or isinstance(first, (int, float)):
        vals = [float(d) for d in dicts if d is not None]
        return float(np.median(vals)) if vals else None
    return first


def _shift_figure(seed0: list[dict], path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t, td = task.plan_times("legacy"), task.demo_times("legacy")  # the mechanism runs in the legacy timing
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.8))
    paper = next(r for r in seed0 if r["hole_lateral_m"] == 0.0)
    side = next(r for r in seed0 if r["hole_lateral_m"] > 0.0)
    colours = dict(METHOD_COLORS, prior="0.3")
    for ax, r, what in ((axes[0], paper, "height"), (axes[1], side, "distance")):
        rim = np.array(r["rim"])
        for d in np.array(r["demos"]):
            y = d[:, 2] - rim[2] if what == "height" else np.linalg.norm(d[:, :2] - rim[:2], axis=1)
            ax.plot(td, 100 * y, color="0.75", lw=1)
        for name, mean in r["means"].items():
            mean = np.array(mean)
            y = mean[:, 2] - rim[2] if what == "height" else np.linalg.norm(mean[:, :2] - rim[:2], axis=1)
            prior = name == "prior"
            ax.plot(t, 100 * y, color=colours[name], lw=1.2 if prior else 1.8, ls="--" if prior else "-",
                    label="GMR (prior) mean" if prior else f"{name} mean")
        ax.axvline(task.ALIGN_TIME, color="k", lw=0.6, ls=":")
        ax.axhline(0.0, color="k", lw=0.6)
        ax.set_xlim(1.5, task.DURATION)
        ax.set_xlabel("t [s] (dotted: the demonstrated alignment time)")
        ax.grid(alpha=0.3)
    axes[0].set_ylim(-8, 45)
    axes[1].set_ylim(-2, 30)
    axes[0].set_ylabel("height above the new rim [cm]")
    axes[1].set_ylabel("horizontal distance from the new hole's axis [cm]")
    axes[0].set_title("paper's setting (hole 20 cm down): height of the means", fontsize=10)
    axes[1].set_title("hole 20 cm down and 20 cm sideways: distance of the means", fontsize=10)
    axes[0].legend(fontsize=8, loc="upper right")
    # side view of the simulated tip near the hole (20 cm sideways): height against distance from the axis
    ax, rim = axes[2], np.array(side["rim"])
    c = task.new_situation_scene().cylinder
    for sign in (-1, 1):
        ax.fill_between(100 * sign * np.array([c.inner_radius, c.outer_radius]), -100 * c.height, 0.0,
                        color="0.6", lw=0)
    log_t = np.array(side["log_t"])
    last = log_t >= task.DURATION - 1.0
    for name, tip in side["logs"].items():
        if name == "GMR":
            continue
        p = np.array(tip)[last]
        ax.plot(100 * np.linalg.norm(p[:, :2] - rim[:2], axis=1), 100 * (p[:, 2] - rim[2]), color=colours[name],
                lw=1.8, label=f"{name} ({'inserts' if side[name]['insertion'] else 'fails'})")
    ax.axhline(100 * task.APPROACH_HEIGHT, color="k", lw=0.6, ls=":")
    ax.set(xlim=(-4, 25), ylim=(-8, 30), xlabel="horizontal distance from the new hole's axis [cm]",
           ylabel="height above the new rim [cm]")
    ax.set_aspect("equal")
    ax.set_title("same, simulated tip over the last 1 s (gray: the cylinder's wall)", fontsize=10)
    ax.legend(fontsize=8, loc="upper left")
    ax.grid(alpha=0.3)
    fig.suptitle("Where the posteriors put the peg in the last 1.5 s (seed 0; gray: demonstrations, relative to the "
                 "new hole; 0 = at the rim / on the axis)", fontsize=11)
    fig.tight_layout()
    save_figure(fig, path, dpi=100)
    plt.close(fig)
    return path


# ---------------------------------------------------------------------------------------------------- figures
def _map_cells(data: dict) -> tuple[list[float], list[float], dict]:
    cells = [c for c in data["cells"] if c["situation"]["part"] == "map"]
    fractions = sorted({c["situation"]["obstacle_fraction"] for c in cells})
    laterals = sorted({c["situation"]["hole_lateral_m"] for c in cells})
    by = {(c["situation"]["obstacle_fraction"], c["situation"]["hole_lateral_m"]): c for c in cells}
    return fractions, laterals, by


def _heatmaps(plt, data: dict, rows: list[tuple[str, str, str, float, float, str, float]], title: str,
              path: Path) -> Path:
    """One panel per method (columns) and per metric (rows) over obstacle position x hole displacement."""
    fractions, laterals, by = _map_cells(data)
    fig, axes = plt.subplots(len(rows), len(METHODS), figsize=(3.3 * len(METHODS) + 1.2, 3.1 * len(rows) + 0.9),
                             squeeze=False, constrained_layout=True)
    for i, (key, label, cmap, vmin, vmax, fmt, scale) in enumerate(rows):
        for j, name in enumerate(METHODS):
            ax = axes[i, j]
            z = np.full((len(laterals), len(fractions)), np.nan)
            for (f, lat), c in by.items():
                v = c["methods"][name][key]
                z[laterals.index(lat), fractions.index(f)] = np.nan if v is None else scale * v
            im = ax.imshow(z, origin="lower", cmap=cmap, vmin=vmin, vmax=vmax, aspect="auto")
            for (r, col), v in np.ndenumerate(z):
                rgb = np.array(im.cmap(im.norm(v))[:3]) if np.isfinite(v) else np.ones(3)
                dark = rgb @ [0.299, 0.587, 0.114] < 0.5  # perceived luminance of the cell's colour
                ax.text(col, r, "—" if np.isnan(v) else format(v, fmt), ha="center", va="center", fontsize=10,
                        color="white" if dark else "black")
            ax.set_xticks(range(len(fractions)), [f"{f:.2f}" for f in fractions])
            ax.set_yticks(range(len(laterals)), [f"{100 * lat:.0f}" for lat in laterals])
            if i == 0:
                ax.set_title(name)
            if i == len(rows) - 1:
                ax.set_xlabel("obstacle position along the route\n(0 = start, 1 = demonstrated hole)")
            if j == 0:
                ax.set_ylabel("hole moved sideways [cm]\n(and 20 cm down)")
        fig.colorbar(im, ax=axes[i, :], shrink=0.9).set_label(label, fontsize=9)
    n = min(c["n_seeds"] for c in by.values())
    fig.suptitle(f"{title} ({n} seeds per cell)")
    save_figure(fig, path, dpi=100)
    plt.close(fig)
    return path


def _sweeps(plt, data: dict, path: Path) -> Path:
    """The one-at-a-time sweeps around the paper's setting: rates and approach angle per method."""
    sweep = [c for c in data["cells"] if c["situation"]["part"] == "sweep"]
    centre = situation(part="sweep")
    base = next((c for c in sweep if cell_key(c["situation"]) == cell_key(centre)), None)

    def level(c: dict) -> tuple[str, str] | None:
        s = c["situation"]
        if s["obstacle_out_time_s"] is not None:
            return "last obstacle via-point", f"at {s['obstacle_out_time_s']:.1f} s"
        if s["variability"] != 1.0:
            return "demonstrations' variability", f"x{s['variability']:g}"
        if s["mogp_mean"] != PAPER_MOGP_MEAN:
            return "MOGP mean function", s["mogp_mean"]
        if s["hole_drop_m"] == 0.0:
            return "hole moved sideways only (no drop)", f"{100 * s['hole_lateral_m']:.0f} cm"
        return None

    axes_levels: dict[str, list[tuple[str, dict]]] = {}
    for c in sweep:
        lv = level(c)
        if lv:
            axes_levels.setdefault(lv[0], []).append((lv[1], c))
    if base is not None:
        out = base.get("obstacle_out_time_s_median")
        centre_labels = {"last obstacle via-point": f"rule's ({out:.2f} s)" if out else "rule's",
                         "demonstrations' variability": "x1", "MOGP mean function": PAPER_MOGP_MEAN}
        for name, label in centre_labels.items():
            if name in axes_levels or not axes_levels:
                axes_levels.setdefault(name, []).insert(0, (label, base))
    for levels in axes_levels.values():
        levels.sort(key=lambda lc: _sort_value(lc[1]["situation"]))
    metrics = [("insertion", "insertion success rate [%]", 100.0), ("task", "task success rate [%]", 100.0),
               ("approach_angle_deg", "approach angle at the rim [deg]", 1.0)]
    ncol = max(len(axes_levels), 1)
    fig, axes = plt.subplots(len(metrics), ncol, figsize=(max(4.0 * ncol + 0.5, 8.0), 9.5), squeeze=False)
    width = 0.8 / len(METHODS)
    for j, (axis_name, levels) in enumerate(axes_levels.items()):
        for i, (key, label, scale) in enumerate(metrics):
            ax = axes[i, j]
            for k, name in enumerate(METHODS):
                v = np.array([np.nan if c["methods"][name][key] is None else scale * c["methods"][name][key]
                              for _, c in levels])
                x = np.arange(len(levels)) + (k - (len(METHODS) - 1) / 2) * width
                ax.bar(x, np.nan_to_num(v), width, color=METHOD_COLORS[name],
                       label=name if (i, j) == (0, 0) else None)
                for xi, vi in zip(x, v):
                    ax.text(xi, 0 if np.isnan(vi) else vi, "—" if np.isnan(vi) else f"{vi:.0f}", ha="center",
                            va="bottom", fontsize=7)
            ax.set_xticks(range(len(levels)), [lab for lab, _ in levels])
            ax.set_xlim(-0.5, len(levels) - 0.5)
            ax.set_ylim(0, 112 if scale == 100.0 else None)
            if j == 0:
                ax.set_ylabel(label)
            elif scale == 100.0:
                ax.set_yticklabels([])
            if i == 0:
                ax.set_title(f"{axis_name}", fontsize=10)
            ax.grid(axis="y", alpha=0.3)
    for ax in axes[-1]:
        ax.set_ylim(0, ax.get_ylim()[1] * 1.12)
    fig.legend(loc="lower center", ncol=len(METHODS), fontsize=9)
    n = min((c["n_seeds"] for c in sweep), default=0)
    fig.suptitle(f"One at a time around the paper's setting (its obstacle, hole 20 cm down; {n} seeds per bar)\n"
                 "numbers on the bars: rates in %, angles in degrees (measured where the tip crosses the rim's "
                 "plane, wherever that is); —: never crosses it", fontsize=10)
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    save_figure(fig, path, dpi=100)
    plt.close(fig)
    return path


def _sort_value(s: dict) -> tuple:
    return (s["obstacle_out_time_s"] or 0.0, s["variability"], s["mogp_mean"] != PAPER_MOGP_MEAN, s["hole_lateral_m"])


def make_figures(data: dict, out: Path) -> list[str]:
    """The heat maps (success; approach) over the map and the bar charts of the sweeps."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    if any(c["situation"]["part"] == "map" for c in data["cells"]):
        paths.append(_heatmaps(plt, data, [
            ("insertion", "insertion success [%]", "RdYlGn", 0, 100, ".0f", 100),
            ("task", "task success [%]", "RdYlGn", 0, 100, ".0f", 100)],
            "Success over the new situations: top row, insertion (from the top, no wall contact, below the rim); "
            "bottom row,\ntask (insertion and no collision with the box); % of the seeds",
            out / "situations_success.png"))
        paths.append(_heatmaps(plt, data, [
            ("approach_angle_deg", "angle at the rim\n[deg from vertical]", "magma_r", 0, 90, ".0f", 1),
            ("axis_distance_above_rim_m", f"distance from the axis\n{100 * task.APPROACH_HEIGHT:.0f} cm above "
             "the rim [cm]", "magma_r", 0, 20, ".1f", 100)],
            "How the peg approaches the hole: top row, the tip's angle from vertical as it crosses the rim; bottom "
            f"row, its distance\nfrom the hole's axis {100 * task.APPROACH_HEIGHT:.0f} cm above the rim (medians "
            "over seeds; —: never gets down there)",
            out / "situations_approach.png"))
    if any(c["situation"]["part"] == "sweep" for c in data["cells"]):
        paths.append(_sweeps(plt, data, out / "situations_sweeps.png"))
    return [str(p) for p in paths]


def print_table(data: dict) -> None:
    """Per cell and method: insertion / task rate and the median approach angle, on stdout."""
    for c in data["cells"]:
        s = c["situation"]
        where = "paper's obstacle" if s["obstacle_fraction"] is None else f"obstacle at {s['obstacle_fraction']:.2f}"
        extra = [f"out-time {s['obstacle_out_time_s']} s" if s["obstacle_out_time_s"] else "",
                 f"variability x{s['variability']:g}" if s["variability"] != 1 else "",
                 f"MOGP mean {s['mogp_mean']}" if s["mogp_mean"] != PAPER_MOGP_MEAN else ""]
        hole = f"hole {100 * s['hole_drop_m']:.0f} cm down, {100 * s['hole_lateral_m']:.0f} cm sideways"
        head = ", ".join([where, hole] + [e for e in extra if e])
        cols = []
        for name, m in c["methods"].items():
            angle = "-" if m["approach_angle_deg"] is None else f"{m['approach_angle_deg']:.0f}°"
            cols.append(f"{name}: {m['insertion']:.0%}/{m['task']:.0%} {angle}")
        print(f"{head:60s} | " + " | ".join(cols))


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("situations"), help="output folder (default: situations)")
    parser.add_argument("--seeds", type=positive_int, default=None,
                        help="robustness runs per cell (default 20; 2 with --quick)")
    parser.add_argument("--workers", type=positive_int, default=2, help="joblib processes (default 2)")
    parser.add_argument("--backend", choices=("loky", "dask"), default="loky",
                        help="loky: processes here (default); dask: a Dask cluster")
    parser.add_argument("--scheduler", default=None,
                        help="with --backend dask: the scheduler's address (default: a local cluster of --workers)")
    parser.add_argument("--timeout", type=positive_float, default=DEFAULT_TIMEOUT,
                        help="with --backend dask: seconds to wait for the scheduler, and for the next seed to "
                             f"finish, before stopping with an error (default {DEFAULT_TIMEOUT:g})")
    parser.add_argument("--quick", action="store_true", help="a 2 x 2 map and one sweep cell (tests)")
    parser.add_argument("--no-figures", action="store_true", help="skip the figures")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--mechanism", action="store_true",
                        help="instead of the map: the numbers behind the methods' behaviour in the paper's setting "
                             "and with the hole 20 cm sideways (DIR/mechanism.json, DIR/situations_shift.png)")
    args = parser.parse_args(argv)
    if args.scheduler is not None and args.backend != "dask":
        parser.error("argument --scheduler: only with --backend dask")
    check_outputs(parser, folders={"--out": args.out})
    path = args.out / "situations.json"
    if path.exists():
        try:
            load(path)["cells"]
        except (ValueError, KeyError, TypeError) as exc:
            parser.error(f"argument --out: {str(path)!r} is not a situation map ({exc}); choose another folder")
    n_seeds = args.seeds or (2 if args.quick else 20)
    if args.mechanism:
        result = mechanism(args.out, n_seeds, args.workers, progress=not args.no_progress)
        print(json.dumps(result, indent=1))
        return result
    with dask_client(parser, args.backend, args.scheduler, args.workers, args.timeout) as client:
        try:
            data = run(args.out, grid(args.quick), n_seeds, args.workers, args.backend,
                       progress=not args.no_progress, client=client, timeout=args.timeout)
        except ClusterError as exc:
            sys.exit(f"situations.py: error: {exc}")
    if not args.no_figures:
        data["figures"] = make_figures(data, args.out)
        write_json(path, data)
    print_table(data)
    last = data["runs"][-1]
    print(f"{last['cells_run']} cells ({last['seeds_run']} seeds) run in {last['wall_time_s']:.1f} s on "
          f"{args.workers} {args.backend} workers; wrote {path}")
    return data


if __name__ == "__main__":
    main()
