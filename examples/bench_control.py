"""Benchmark of the CasADi tracking LQR: T = 1000, 3-D double integrator (n = 6, m = 3), time-varying full Q.

    python examples/bench_control.py [--json bench_control.json] [--repeat 200] [--horizon 1000]

Prints a table (build and compile time, median/min solve time with the JIT-compiled Riccati function, with CasADi's
virtual machine, and for a plain numpy Riccati loop) and writes the numbers as JSON. BLAS is pinned to one
thread. The goal is a median solve <= 0.5 ms after the first build.

A second part times control.RecedingPlanner cycles on the peg-in-hole sizes (condition + predict + padded LQR
solve, re-planning every 20 ms) as ratios to the re-planning period and to one LQR solve of the same run, for the
GMR-based GP (conditioned on the via-points only) and for MOGP (its factor of the demonstrations is computed once by
``fit``; each cycle extends it by the via-points' block). The GMR-based GP's cycles run twice: reusing the last
cycle's work (the default) and every cycle from scratch (``RecedingPlanner(reuse=False)`` and a prior that has kept
nothing), the reference of the reuse in the same run.

The speed goals are printed as ratios and written into the collected ``bench.json`` (``--bench-json``): the
LQR against the numpy Riccati recursion (>= 150x; against Crocoddyl's DDP when it is installed), the GMR-based GP's
cycle (median <= 0.4 ms, p99 <= 0.2 of the 4 ms period of 250 Hz) and MOGP's (p99 <= 0.2 of the 20 ms period).
"""

from __future__ import annotations

import argparse
import os
import pickle
import platform
import time
from pathlib import Path

import casadi
import numpy as np
from _cli import check_outputs, machine, positive_int, update_bench, write_json
from _timing import wall_and_cpu
from threadpoolctl import threadpool_limits

import control

GOAL_SOLVE_S = 0.5e-3


def problem(T: int, seed: int = 0):
    """A 3-D double integrator at dt = 0.01 s tracking a smooth reference with random full PSD Q_t (6 × 6)."""
    rng = np.random.default_rng(seed)
    system = control.DoubleIntegrator(3, 0.01)
    t = system.dt * np.arange(1, T + 1)
    position = np.stack([0.3 * np.sin(t), 0.2 * np.cos(2 * t), 0.1 * t], axis=1)
    reference = np.hstack([position, np.gradient(position, system.dt, axis=0)])
    M = rng.standard_normal((T, 6, 6))
    Q = 10.0 * M @ M.transpose(0, 2, 1)  # dense: cross-axis and position-velocity terms
    x0 = np.concatenate([position[0] + 0.01, np.zeros(3)])
    return system, x0, reference, Q


def timeit(fn, repeat: int) -> dict:
    """Median and minimum wall time of ``fn`` in seconds, and its median CPU time (``time.thread_time``: what a
    pre-empted call on a shared machine still measures truly), after one warm-up call."""
    samples, cpu = wall_and_cpu(fn, repeat)
    return {"median_s": float(np.median(samples)), "min_s": float(np.min(samples)), "repeat": repeat,
            "median_cpu_s": float(np.median(cpu))}


def numpy_rollout(system, x0, gains, feedforward):
    """The forward pass as a Python loop (the compiled function does it in CasADi instead; this row shows why)."""
    x = np.empty((len(gains) + 1, len(x0)))
    x[0] = x0
    for t in range(len(gains)):
        x[t + 1] = system.A @ x[t] + system.B @ (feedforward[t] - gains[t] @ x[t])
    return x


REPLAN_PERIOD_S = 0.02  # 50 Hz re-planning, the online example's rate
TARGET_LQR_RATIO = 150.0  # the speed goal: the compiled LQR against the numpy Riccati recursion
FAST_PERIOD_S = 0.004  # 250 Hz: the GMR-based GP's cycle, median <= 0.4 ms and p99 <= 0.2 of this period
TARGET_GMRGP_MEDIAN_S, TARGET_P99_FRACTION = 0.4e-3, 0.2


def replanning_problem(seed: int = 0, model_kind: str = "gmrgp"):
    """A GMR-based GP (or an MOGP with 3 kernels, fitted) of the peg-in-hole sizes: 3-D positions over 3 s,
    planned at dt = 0.01 s, 5 via-points."""
    import gmrgp

    rng = np.random.default_rng(seed)
    t = np.linspace(0.03, 3.0, 100)
    s = np.clip(t / 2.0, 0, 1) ** 3 * (10 - 15 * np.clip(t / 2.0, 0, 1) + 6 * np.clip(t / 2.0, 0, 1) ** 2)
    start, goal = np.array([0.3, 0.3, 0.4]), np.array([0.55, -0.1, 0.15])
    demos = []
    for _ in range(5):
        bump = np.sin(np.pi * s)[:, None] * rng.normal([0.0, 0.0, 0.03], 0.02, 3)
        demos.append(np.column_stack([t, start + s[:, None] * (goal - start) + bump]))
    data = np.vstack(demos)
    gmm = gmrgp.GaussianMixture(4, random_state=seed, reg=1e-8).fit(data, n_demos=5)  # the former defaults
    model = gmrgp.GMRGP(gmrgp.GMR(gmm, 1), lengthscales=1.0, noise_variance=1e-4)
    if model_kind == "mogp":
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            model = gmrgp.MOGP(3, lengthscales=1.0, noise_variance=1e-4, random_state=seed).fit(
                data[:, :1], data[:, 1:], max_iter=50)
    x_via = np.array([[0.0], [0.8], [1.4], [2.0], [3.0]])
    y_via = model.predict(x_via)[0] + np.array([[0, 0, 0], [0.0, 0.05, 0.12], [0.0, 0.05, 0.12], [0, 0, 0.02],
                                                [0, 0, 0]])
    return model, 0.01 * np.arange(301), x_via, y_via


def replanning_cycle(repeat: int, jit: bool, max_incremental: int = 0, model_kind: str = "gmrgp",
                     reuse: bool = True) -> dict:
    """Latency of RecedingPlanner cycles (condition + predict + padded LQR solve) over a 3 s motion, re-planning
    every 20 ms with the obstacle via-points perceived with 2 mm of noise, as ratios to the period and to one LQR
    solve of the full horizon measured in the same run. ``reuse=False``: every cycle from scratch (the planner's
    ``reuse=False``, and a prior that has kept nothing of its last conditioning: a fresh copy before each cycle,
    outside the timed call), the reference of the reuse."""
    model, times, x_via, y_via = replanning_problem(model_kind=model_kind)
    planner = control.RecedingPlanner(model, times, via_variance=1e-8, R=0.1, max_precision=1e6, jit=jit,
                                      max_incremental=max_incremental, reuse=reuse).prepare()
    pickled = pickle.dumps(model)
    rng = np.random.default_rng(1)
    state = np.r_[y_via[0], 0.0, 0.0, 0.0]
    planner.update(0.0, state, x_via, y_via)  # first cycle (warm-up)
    results, cpu = [], []
    cycle_times = np.arange(REPLAN_PERIOD_S, times[-1] - 0.05, REPLAN_PERIOD_S)
    for _ in range(max(1, repeat // len(cycle_times))):
        for t in cycle_times:
            noisy = y_via.copy()
            noisy[1:3] += rng.normal(0.0, 0.002, (2, 3))
            if not reuse:
                planner.model = pickle.loads(pickled)
            c0 = time.thread_time()
            results.append(planner.update(float(t), state, x_via, noisy))
            cpu.append(time.thread_time() - c0)
    if not all(r.replanned for r in results):
        raise RuntimeError(f"a benchmark cycle did not re-plan: {next(r for r in results if not r.replanned)}")
    latency = np.array([r.latency for r in results])
    parts = {name: float(np.median([getattr(r.timings, name) for r in results]))
             for name in ("condition_s", "predict_s", "solve_s")}
    lqr = control.TrackingLQR(control.DoubleIntegrator(3, 0.01), 0.1, jit=jit)
    plan = results[0].plan
    reference = timeit(lambda: lqr.solve(plan.states[0], plan.reference, plan.Q, horizon=300), 50)
    return {"median_s": float(np.median(latency)), "p99_s": float(np.percentile(latency, 99)),
            "median_cpu_s": float(np.median(cpu)), "p99_cpu_s": float(np.percentile(cpu, 99)),
            "cycles_without_prediction": int(sum(r.timings.predict_s == 0.0 for r in results)),
            "period_s": REPLAN_PERIOD_S, "cycles": len(results), "parts_median_s": parts,
            "lqr_solve_median_s": reference["median_s"],
            "median_over_period": float(np.median(latency)) / REPLAN_PERIOD_S,
            "p99_over_period": float(np.percentile(latency, 99)) / REPLAN_PERIOD_S,
            "median_over_lqr_solve": float(np.median(latency)) / reference["median_s"],
            "problem": {"T": 300, "dt": 0.01, "D": 3, "n_via": 5,
                        "model": "GMR-based GP (4 components)" if model_kind == "gmrgp" else "MOGP (3 kernels)"}}


def crocoddyl_ratio(T: int, repeat: int, solve_s: float) -> dict | None:
    """Crocoddyl's DDP on an LQ problem of the same sizes (the 3-D double integrator, T steps, its LQR action
    model), when Crocoddyl is installed; None otherwise (it is not a dependency, and installing it here would
    downgrade example-robot-data). Its API differs between versions: a failure is reported, not raised."""
    try:
        import crocoddyl
    except ImportError:
        return None
    try:
        system = control.DoubleIntegrator(3, 0.01)
        model = crocoddyl.ActionModelLQR(6, 3)
        model.Fx, model.Fu = system.A, system.B
        solver = crocoddyl.SolverDDP(crocoddyl.ShootingProblem(np.zeros(6), [model] * T, model))
        samples = []
        for _ in range(max(3, repeat // 20)):
            t0 = time.perf_counter()
            solver.solve([], [], 1)
            samples.append(time.perf_counter() - t0)
    except (AttributeError, TypeError, RuntimeError) as exc:
        return {"error": f"{type(exc).__name__}: {exc}", "version": getattr(crocoddyl, "__version__", "?")}
    median = float(np.median(samples))
    return {"crocoddyl_ddp_s": median, "crocoddyl_over_jit": median / solve_s, "version": crocoddyl.__version__}


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json", type=Path, default=Path("bench_control.json"), help="where to write the results")
    parser.add_argument("--repeat", type=positive_int, default=200,
                        help="samples of the JIT solve (fewer for the others)")
    parser.add_argument("--horizon", type=positive_int, default=1000, help="T")
    parser.add_argument("--bench-json", type=Path, default=Path("bench.json"), help="the collected benchmark rows")
    args = parser.parse_args(argv)
    check_outputs(parser, files={"--json": args.json, "--bench-json": args.bench_json})
    T = args.horizon
    system, x0, reference, Q = problem(T)
    R = control.DEFAULT_CONTROL_WEIGHT

    with threadpool_limits(1):
        jit = control.TrackingLQR(system, R, jit=True)
        t0 = time.perf_counter()
        jit_info = jit.prepare(T)
        first_build_s = time.perf_counter() - t0
        vm = control.TrackingLQR(system, R, jit=False)
        vm_info = vm.prepare(T)
        times = {
            "casadi_jit": timeit(lambda: jit.solve(x0, reference, Q), args.repeat),
            "casadi_vm": timeit(lambda: vm.solve(x0, reference, Q), max(5, args.repeat // 20)),
            "numpy_riccati": timeit(lambda: control.riccati_numpy(system.A, system.B, Q, reference, vm.R),
                                    max(3, args.repeat // 50)),
        }
        plan = jit.solve(x0, reference, Q)
        times["numpy_rollout"] = timeit(lambda: numpy_rollout(system, x0, plan.gains, plan.feedforward),
                                        max(3, args.repeat // 50))
        replanning = replanning_cycle(args.repeat, jit_info.jit)
        scratch = replanning_cycle(args.repeat, jit_info.jit, reuse=False)
        replanning["from_scratch"] = {key: scratch[key] for key in ("median_s", "p99_s", "median_cpu_s", "p99_cpu_s",
                                                                   "parts_median_s")}
        replanning["incremental_median_s"] = replanning_cycle(args.repeat, jit_info.jit, max_incremental=2)["median_s"]
        mogp_cycle = replanning_cycle(args.repeat, jit_info.jit, model_kind="mogp")
        croc = crocoddyl_ratio(T, args.repeat, times["casadi_jit"]["median_s"])

    gains, feedforward = control.riccati_numpy(system.A, system.B, Q, reference, vm.R)
    agreement = {
        "jit_vs_numpy_gains": float(np.abs(plan.gains - gains).max() / np.abs(gains).max()),
        "vm_vs_numpy_gains": float(np.abs(vm.solve(x0, reference, Q).gains - gains).max() / np.abs(gains).max()),
        "jit_vs_numpy_states": float(np.abs(plan.states - numpy_rollout(system, x0, gains, feedforward)).max()),
    }

    def ms(seconds: float) -> str:
        return f"{seconds * 1e3:10.3f} ms"

    jit_label = "on" if jit_info.jit else "OFF (no compiler / failed)"
    print(f"tracking LQR, T = {T}, n = 6, m = 3, time-varying full Q; BLAS 1 thread; JIT {jit_label}")
    print(f"{'':34s} {'median':>13s} {'min':>13s} {'goal':>10s}")
    rows = [
        ("graph build (CasADi, once)", jit_info.build_time, None, None),
        ("JIT compile (gcc, once)", jit_info.compile_time, None, None),
        ("first prepare, total", first_build_s, None, None),
        (f"solve, CasADi JIT {'on' if jit_info.jit else 'off'}", times["casadi_jit"]["median_s"],
         times["casadi_jit"]["min_s"], GOAL_SOLVE_S),
        ("solve, CasADi virtual machine", times["casadi_vm"]["median_s"], times["casadi_vm"]["min_s"], None),
        ("numpy Riccati loop (gains only)", times["numpy_riccati"]["median_s"], times["numpy_riccati"]["min_s"], None),
        ("numpy rollout loop (states only)", times["numpy_rollout"]["median_s"], times["numpy_rollout"]["min_s"], None),
    ]
    for name, median, minimum, goal in rows:
        low = "" if minimum is None else ms(minimum)
        target = "" if goal is None else f"<= {goal * 1e3:g} ms"
        print(f"{name:34s} {ms(median):>13s} {low:>13s} {target:>10s}")
    print(f"agreement with numpy (relative, gains): JIT {agreement['jit_vs_numpy_gains']:.1e}, "
          f"VM {agreement['vm_vs_numpy_gains']:.1e}")
    parts = replanning["parts_median_s"]
    print("re-planning cycle (condition + predict + padded LQR; GMR-based GP, T = 300, dt = 0.01 s, D = 3, "
          f"5 via-points; {replanning['cycles']} cycles): median {ms(replanning['median_s']).strip()} = "
          f"{replanning['median_over_period']:.1%} of the {REPLAN_PERIOD_S * 1e3:g} ms period, p99 "
          f"{replanning['p99_over_period']:.1%}; {replanning['median_over_lqr_solve']:.1f}x one LQR solve of the "
          f"horizon ({ms(replanning['lqr_solve_median_s']).strip()})")
    print(f"  every cycle from scratch in the same run (no reuse of the last cycle's work): median "
          f"{ms(scratch['median_cpu_s']).strip()} CPU, p99 {ms(scratch['p99_cpu_s']).strip()}; with reuse "
          f"{ms(replanning['median_cpu_s']).strip()} and {ms(replanning['p99_cpu_s']).strip()} CPU "
          f"({replanning['median_cpu_s'] / scratch['median_cpu_s']:.2f}x and "
          f"{replanning['p99_cpu_s'] / scratch['p99_cpu_s']:.2f}x); {replanning['cycles_without_prediction']} of the "
          f"{replanning['cycles']} cycles had the last posterior (the via-points that moved were behind) and planned "
          "the end of the last plan without predicting")
    print(f"  parts (median): condition {ms(parts['condition_s']).strip()}, predict {ms(parts['predict_s']).strip()}, "
          f"precision + LQR {ms(parts['solve_s']).strip()}; moving points incrementally (replace_via_point): "
          f"{replanning['incremental_median_s'] / replanning['median_s']:.2f}x the from-scratch cycle")
    met = times["casadi_jit"]["median_s"] <= GOAL_SOLVE_S and jit_info.jit
    print(f"goal (median JIT solve <= {GOAL_SOLVE_S * 1e3:g} ms): {'met' if met else 'NOT met'}")
    lqr_ratio = times["numpy_riccati"]["median_s"] / times["casadi_jit"]["median_s"]
    lqr_ratio_cpu = times["numpy_riccati"]["median_cpu_s"] / times["casadi_jit"]["median_cpu_s"]
    mp = mogp_cycle["parts_median_s"]
    goal_rows = [
        {"name": "LQR T=1000 n=6 m=3: numpy Riccati / compiled solve", "value": lqr_ratio,
         "reference": times["numpy_riccati"]["median_s"], "target": f">= {TARGET_LQR_RATIO:g}",
         "met": lqr_ratio >= TARGET_LQR_RATIO},
        {"name": "LQR T=1000 n=6 m=3: numpy Riccati / compiled solve (CPU time)", "value": lqr_ratio_cpu,
         "target": f">= {TARGET_LQR_RATIO:g}", "met": lqr_ratio_cpu >= TARGET_LQR_RATIO},
        {"name": "GMR-based GP re-planning cycle median (s)", "value": replanning["median_s"],
         "target": f"<= {TARGET_GMRGP_MEDIAN_S:g}", "met": replanning["median_s"] <= TARGET_GMRGP_MEDIAN_S},
        {"name": "GMR-based GP re-planning cycle p99 / 4 ms period", "value": replanning["p99_s"] / FAST_PERIOD_S,
         "target": f"<= {TARGET_P99_FRACTION:g}", "met": replanning["p99_s"] / FAST_PERIOD_S <= TARGET_P99_FRACTION},
        {"name": "MOGP re-planning cycle p99 / 20 ms period", "value": mogp_cycle["p99_over_period"],
         "target": f"<= {TARGET_P99_FRACTION:g}", "met": mogp_cycle["p99_over_period"] <= TARGET_P99_FRACTION},
        {"name": "GMR-based GP re-planning cycle median (s, CPU time)", "value": replanning["median_cpu_s"],
         "target": f"<= {TARGET_GMRGP_MEDIAN_S:g}", "met": replanning["median_cpu_s"] <= TARGET_GMRGP_MEDIAN_S},
        {"name": "GMR-based GP re-planning cycle p99 (s, CPU time)", "value": replanning["p99_cpu_s"],
         "target": f"<= {TARGET_P99_FRACTION * FAST_PERIOD_S:g}",
         "met": replanning["p99_cpu_s"] <= TARGET_P99_FRACTION * FAST_PERIOD_S},
        {"name": "GMR-based GP re-planning cycle median, reuse / from scratch (CPU time)",
         "value": replanning["median_cpu_s"] / scratch["median_cpu_s"], "target": None, "met": None},
        {"name": "GMR-based GP re-planning cycle p99 (CPU time) / 4 ms period",
         "value": replanning["p99_cpu_s"] / FAST_PERIOD_S, "target": f"<= {TARGET_P99_FRACTION:g}",
         "met": replanning["p99_cpu_s"] / FAST_PERIOD_S <= TARGET_P99_FRACTION},
        {"name": "MOGP re-planning cycle p99 (CPU time) / 20 ms period",
         "value": mogp_cycle["p99_cpu_s"] / REPLAN_PERIOD_S, "target": f"<= {TARGET_P99_FRACTION:g}",
         "met": mogp_cycle["p99_cpu_s"] / REPLAN_PERIOD_S <= TARGET_P99_FRACTION},
    ]
    if croc is not None and "error" not in croc:
        goal_rows.append({"name": "Crocoddyl DDP / compiled solve", "value": croc["crocoddyl_over_jit"],
                           "reference": croc["crocoddyl_ddp_s"], "target": None, "met": None})
    print(f"LQR: the numpy Riccati recursion takes {lqr_ratio:.0f}x the compiled solve (target >= "
          f"{TARGET_LQR_RATIO:g}x); " + ("Crocoddyl is not installed (not a dependency): no DDP ratio" if croc is None
                                         else f"Crocoddyl {croc['version']}: {croc['error']}" if "error" in croc
                                         else f"Crocoddyl {croc['version']} DDP: {croc['crocoddyl_over_jit']:.1f}x"))
    print(f"MOGP re-planning cycle (3 kernels, its factor of the demonstrations cached; {mogp_cycle['cycles']} cycles):"
          f" median {ms(mogp_cycle['median_s']).strip()}, p99 {mogp_cycle['p99_over_period']:.1%} of the 20 ms period "
          f"(condition {ms(mp['condition_s']).strip()}, predict {ms(mp['predict_s']).strip()}, precision + LQR "
          f"{ms(mp['solve_s']).strip()})")
    load = os.getloadavg() if hasattr(os, "getloadavg") else None
    print(f"load average {load}: on a shared machine pre-emption inflates wall times; CPU times beside them; "
          f"CPU flags {machine()['cpu_flags']}")
    for row in goal_rows:
        verdict = "" if row["met"] is None else ("met" if row["met"] else "NOT met")
        print(f"  speed goal: {row['name']}: {row['value']:.4g} (target {row['target']}) {verdict}")
    update_bench(args.bench_json, "control", goal_rows)

    result = {
        "machine": machine() | {"casadi": casadi.__version__, "processor": platform.processor() or platform.machine()},
        "problem": {"T": T, "n_states": 6, "n_controls": 3, "dt": system.dt, "Q": "random full PSD, time-varying",
                    "R": R},
        "jit": jit_info.jit,
        "build_s": jit_info.build_time,
        "compile_s": jit_info.compile_time,
        "first_prepare_s": first_build_s,
        "vm_build_s": vm_info.build_time,
        "solve": times,
        "agreement": agreement,
        "goal_solve_median_s": GOAL_SOLVE_S,
        "goal_met": bool(met),
        "replanning": replanning,
        "replanning_mogp": mogp_cycle,
        "crocoddyl": croc,
        "goal_rows": goal_rows,
    }
    write_json(args.json, result, indent=2)
    print(f"wrote {args.json}")
    return result


if __name__ == "__main__":
    main()
