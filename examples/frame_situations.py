"""The peg task taught with the hole at three positions: the situation map's hole-displacement cells, with task frames.

    python examples/frame_situations.py --out DIR [--seeds 20] [--workers 2] [--fractions paper] [--quick]

Every run draws 6 demonstrations, the cylinder at three positions (``robots.peg.frames.DEMO_HOLES``, each twice: 9 cm
to one side on its 0.20 m pedestal, 9 cm to the other 5 cm lower, 2 cm to the first side 17 cm lower; 16-19 cm
apart), and gives them to every method:

- "GMR-based GP (task frames)": the task-parameterized GMR-based GP (frames: the start pose and the hole's), at the
  situation's frames, conditioned on the start and the obstacle via-points of the rule on its own prior;
- "GMR-based GP", "MOGP", "MOGP + above-hole", "GMR": ``robots.peg.runs``'s methods and the learners of
  ``examples/peg_in_hole.py`` (``_peg.py``), on the same demonstrations
  without their frames (their prior averages the holes) and today's via-points (start, obstacle, end; the
  supplementary above-hole one for "MOGP + above-hole"; none for GMR).

Cells: the hole moved 0, 5, 10, 20 cm sideways and 20 cm down, with the obstacle at the paper's position (default) or
along the route (``--fractions 0.2 0.4 0.6 0.8``, the map's). Judge: kinematic (the scene's insertion and collision
checks on the simulated tip). Writes ``DIR/frame_situations.json`` (per cell and method: insertion and task rates,
median approach angle and axis distance, the seeds' numbers) and ``DIR/frame_situations.png``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import _peg
import numpy as np
from _cli import check_outputs, positive_int, save_figure, write_json
from _plots import METHOD_COLORS

from robots.peg import frames as peg_frames
from robots.peg import runs as experiment
from robots.peg import task

LATERALS = (0.0, 0.05, 0.10, 0.20)  # m sideways, with the 20 cm drop
METHODS = (*peg_frames.FRAME_METHODS, *experiment.METHODS)
COLOURS = {"GMR-based GP (task frames)": "tab:red", **METHOD_COLORS}


# ---------------------------------------------------------------------------------------------------- cells
def situation(lateral: float, fraction: float | None) -> dict:
    scene = task.situation_scene(fraction, lateral, task.PEDESTAL_HEIGHT)
    moved = scene.cylinder.base_center - task.demonstration_scene().cylinder.base_center
    return {"hole_lateral_m": lateral, "hole_drop_m": task.PEDESTAL_HEIGHT, "obstacle_fraction": fraction,
            "obstacle_xy_m": np.round(scene.obstacle.center[:2], 6).tolist(),
            "hole_offset_m": np.round(moved, 6).tolist()}


def run_one(sit: dict, seed: int, plant: str = "pinocchio") -> dict:
    """One run of one cell, reduced to numbers (a joblib worker's unit)."""
    wall = time.perf_counter()
    scene = task.situation_scene(sit["obstacle_fraction"], sit["hole_lateral_m"], sit["hole_drop_m"])
    run = experiment.in_process(peg_frames.run_frame_seed, task.SeedSpec(seed=seed), _peg.learners(),
                                _peg.frame_learners(), _peg.planner(), scene=scene, plant=plant)
    return {"seed": seed, "wall_s": time.perf_counter() - wall, "via_points": run.via.to_dict(),
            "frame_via_points": {k: v.to_dict() for k, v in run.frame_via.items()},
            "methods": {name: {"insertion": e.success, "task": e.task_success,
                               "obstacle_collision": e.obstacle_collision,
                               "approach_angle_deg": e.approach_angle_deg,
                               "axis_distance_above_rim_m": e.axis_distance_above_rim,
                               "end_error_m": e.via_point_error["end"],
                               **({} if run.physical is None else
                                  {"physical": run.physical[name].to_dict()})}
                        for name, e in run.evaluations.items()}}


def _job(sit: dict, k: int, seed: int, plant: str) -> tuple[int, dict]:
    return k, run_one(sit, seed, plant)


def _median(values):
    v = [x for x in values if x is not None]
    return float(np.median(v)) if v else None


def summarise(sit: dict, runs: list[dict]) -> dict:
    methods = {}
    for name in METHODS:
        rs = [r["methods"][name] for r in runs]
        methods[name] = {"insertion": float(np.mean([r["insertion"] for r in rs])),
                         "task": float(np.mean([r["task"] for r in rs])),
                         "obstacle_collision": float(np.mean([r["obstacle_collision"] for r in rs])),
                         "approach_angle_deg": _median(r["approach_angle_deg"] for r in rs),
                         "axis_distance_above_rim_m": _median(r["axis_distance_above_rim_m"] for r in rs)}
        if "physical" in rs[0]:  # the physical judge: inserted (no jam), and without touching the box
            ph = [r["physical"] for r in rs]
            methods[name]["physical_insertion"] = float(np.mean([p["inserted"] for p in ph]))
            methods[name]["physical_task"] = float(np.mean([p["inserted"] and not p["collided"] for p in ph]))
    return {"situation": sit, "n_seeds": len(runs), "methods": methods,
            "seeds": sorted(runs, key=lambda r: r["seed"])}


def figure(cells: list[dict], path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(METHODS)
    fig, axes = plt.subplots(2, len(cells), figsize=(3.6 * len(cells), 6.4), squeeze=False, sharey=True)
    for j, cell in enumerate(cells):
        s = cell["situation"]
        where = "paper's obstacle" if s["obstacle_fraction"] is None else f"obstacle at {s['obstacle_fraction']}"
        for i, key in enumerate(("insertion", "task")):
            ax = axes[i, j]
            v = [100 * cell["methods"][n][key] for n in names]
            ax.bar(range(len(names)), v, color=[COLOURS[n] for n in names])
            for k, vk in enumerate(v):
                ax.text(k, vk + 1, f"{vk:.0f}", ha="center", fontsize=8)
            ax.set_xticks(range(len(names)), [n.replace(" (task frames)", "\n(task frames)") for n in names],
                          rotation=60, fontsize=7, ha="right")
            ax.set_ylim(0, 112)
            ax.axhline(90, color="k", lw=0.6, ls=":")
            if j == 0:
                ax.set_ylabel(f"{key} success [%]")
            if i == 0:
                ax.set_title(f"{100 * s['hole_lateral_m']:.0f} cm sideways, 20 cm down\n{where}", fontsize=9)
    n = min(c["n_seeds"] for c in cells)
    fig.suptitle(f"6 demonstrations with the hole at 3 positions ({n} seeds per bar; dotted: 90 %)", fontsize=10)
    fig.tight_layout()
    save_figure(fig, path, dpi=100)
    plt.close(fig)
    return path


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    parser.add_argument("--seeds", type=positive_int, default=None, help="runs per cell (default 20; 2 with --quick)")
    parser.add_argument("--workers", type=positive_int, default=2, help="joblib processes (default 2)")
    parser.add_argument("--fractions", nargs="+", default=["paper"],
                        help="obstacle positions along the route, or 'paper' (default)")
    parser.add_argument("--quick", action="store_true", help="the 0 and 20 cm cells only")
    parser.add_argument("--plant", choices=("pinocchio", "mujoco"), default="pinocchio",
                        help="mujoco: also judge every reproduction physically (contact in MuJoCo)")
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    try:
        fractions = [None if f == "paper" else float(f) for f in args.fractions]
    except ValueError:
        parser.error(f"argument --fractions: expected numbers in (0, 1) or 'paper', got {args.fractions}")
    if any(f is not None and not 0.0 < f < 1.0 for f in fractions):
        parser.error(f"argument --fractions: expected numbers in (0, 1) or 'paper', got {args.fractions}")
    check_outputs(parser, folders={"--out": args.out})
    n_seeds = args.seeds or (2 if args.quick else 20)
    laterals = (0.0, 0.20) if args.quick else LATERALS
    cells = [situation(lat, f) for f in fractions for lat in laterals]
    from joblib import Parallel, delayed
    from tqdm import tqdm

    t0 = time.perf_counter()
    jobs = [(k, seed) for k in range(len(cells)) for seed in range(n_seeds)]
    runs: dict[int, list[dict]] = {k: [] for k in range(len(cells))}
    bar = tqdm(total=len(jobs), unit="seed", disable=args.no_progress, file=sys.stderr)
    for k, result in Parallel(n_jobs=args.workers, return_as="generator_unordered")(
            delayed(_job)(cells[k], k, s, args.plant) for k, s in jobs):
        runs[k].append(result)
        bar.update()
    bar.close()
    summary = [summarise(cells[k], runs[k]) for k in range(len(cells))]
    data = {"cells": summary, "methods": list(METHODS), "demo_holes_m": peg_frames.DEMO_HOLES,
            "n_seeds": n_seeds, "wall_time_s": time.perf_counter() - t0,
            "judge": "kinematic" + (" and physical (MuJoCo)" if args.plant == "mujoco" else ""),
            "notes": {"insertion": "entered from the top, no wall contact, ended below the rim (rate over seeds)",
                      "task": "insertion and no collision with the obstacle (rate over seeds)"}}
    data["figure"] = str(figure(summary, args.out / "frame_situations.png"))
    write_json(args.out / "frame_situations.json", data)
    for c in summary:
        s = c["situation"]
        head = f"{100 * s['hole_lateral_m']:3.0f} cm sideways, obstacle {s['obstacle_fraction'] or 'paper'}"
        print(head + " | " + " | ".join(f"{n}: {m['insertion']:.0%}/{m['task']:.0%}"
                                        + (f" (physical {m['physical_insertion']:.0%}/{m['physical_task']:.0%})"
                                           if "physical_insertion" in m else "") for n, m in c["methods"].items()))
    return data


if __name__ == "__main__":
    main()
