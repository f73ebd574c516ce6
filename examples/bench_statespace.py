"""How the maximum-likelihood fit of the GMR-based GP grows with the samples per demonstration, for both engines.

    python examples/bench_statespace.py [--sizes 200,2000,20000] [--dense-sizes 200,400,800] [--json ...]
        [--bench-json bench.json] [--figure docs/images/cost.png] [--repeat 5]

The problem: 5 demonstrations of a 3-D letter B (``gmrgp.make_letter_b`` with a third coordinate, 2 s each, T
samples per demonstration), a GMM with C = 6 components, Matérn 5/2 kernels, the data-derived boxes; the same
mixture for both engines. For each engine and T it measures, with BLAS on one thread:

- the MLE's wall time (one ``fit``, L-BFGS-B from the same start) and its number of likelihood evaluations;
- the time of one likelihood-and-gradient evaluation (median of ``--repeat``), the measure that does not depend on
  how many iterations the optimiser needed;
- the peak memory of the MLE (tracemalloc, numpy's arrays included) over a fit of 3 iterations: the working set of
  every iteration (the optimiser adds a few vectors);
- the state-space engine runs its per-time filter compiled by numba when numba is installed (the ``fast`` extra):
  the reference measured in the same run is the blocked numpy filter (``GMRGP_NUMBA=0``), one evaluation at every
  T and the whole MLE at T = 20,000 (``--no-reference-mle`` skips the MLE), with the ratios;
- the growth per decade of T: the ratio of times at T and 10 T (the target is <= 15x; linear is 10x);
- ``fit``'s default on the state-space engine from 1,500 distinct times is coarse to fine (warm starts on every
  100th, 10th, ... sample, then the fit on all of them, which decides the optimum); at T >= 2,000 the fit without
  them (``coarse_to_fine=False``) is measured too: the same maximum of the same likelihood, reached in more
  evaluations of the expensive one;
- the posterior's marginal predictions at N = 1,000, 10,000 and 100,000 times (the model conditioned on 5
  via-points; the fastest of ``--repeat`` calls, as a long call on a shared machine is often pre-empted) and their
  growth per decade of N.

The dense engine factorises an (n D) x (n D) matrix: it runs only at ``--dense-sizes`` (at T = 2,000 it would need
about 2 GB and minutes per evaluation). Prints a table and the CPU's flags; writes JSON and, with ``--figure``, the
log-log plot of time against T for docs/cost.md.
"""

from __future__ import annotations

import argparse
import json
import time
import tracemalloc
import warnings
from pathlib import Path

import numpy as np
from _cli import check_outputs, filter_kind, machine, numpy_filter, positive_int, save_figure, update_bench, write_json
from threadpoolctl import threadpool_limits

import gmrgp

TARGET_GROWTH = 15.0  # per decade of T
TARGET_TIME_S, TARGET_BYTES = 5.0, 1e9  # at T = 20,000


def sizes(text: str) -> list[int]:
    """A comma-separated list of integers >= 20."""
    try:
        out = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected integers separated by commas, got {text!r}") from None
    if not out or min(out) < 20:
        raise argparse.ArgumentTypeError(f"expected integers >= 20 separated by commas, got {text!r}")
    return sorted(set(out))


def problem(n_times: int, random_state: int = 1):
    """The 5 demonstrations (x (5 T, 1), y (5 T, 3)) and the fitted GMR (C = 6) of the benchmark."""
    demos = gmrgp.make_letter_b(5, n_times, random_state=random_state)
    s = np.linspace(0.0, 3.0, n_times)
    demos = [np.column_stack([d, 0.3 * d[:, 0] + np.sin(s)]) for d in demos]
    x, y = gmrgp.stack_demos(demos, dt=2.0 / n_times)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        gmm = gmrgp.GaussianMixture(6, max_iter=200, reg=1e-8).fit(np.hstack([x, y]), n_demos=5)
    return x, y, gmrgp.GMR(gmm, 1)


def evaluation_times(gp, x, y, engine: str, repeat: int) -> tuple[float, float]:
    """Median wall and CPU time of one likelihood-and-gradient evaluation (after one untimed call)."""
    gp.log_marginal_likelihood(x, y, eval_gradient=True, engine=engine)
    evals, evals_cpu = [], []
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.thread_time()
        gp.log_marginal_likelihood(x, y, eval_gradient=True, engine=engine)
        evals.append(time.perf_counter() - t0)
        evals_cpu.append(time.thread_time() - c0)
    return float(np.median(evals)), float(np.median(evals_cpu))


def reference(gmr, x, y, repeat: int, mle: bool) -> dict:
    """The blocked numpy filter on the same problem: one evaluation and, with ``mle``, the fit."""
    with numpy_filter(), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        wall, cpu = evaluation_times(gmrgp.GMRGP(gmr, kernels="matern52"), x, y, "statespace", repeat)
        out = {"evaluation_s": wall, "evaluation_cpu_s": cpu}
        if mle:
            t0, c0 = time.perf_counter(), time.thread_time()
            fitted = gmrgp.GMRGP(gmr, kernels="matern52").fit(x, y, engine="statespace")
            out.update(mle_s=time.perf_counter() - t0, mle_cpu_s=time.thread_time() - c0,
                       evaluations=int(fitted.fit_result_.nfev), log_likelihood=float(-fitted.fit_result_.fun))
    return out


def measure(engine: str, n_times: int, repeat: int, reference_mle: bool = True) -> dict:
    x, y, gmr = problem(n_times)
    start = gmrgp.GMRGP(gmr, kernels="matern52")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        evals, evals_cpu = evaluation_times(start, x, y, engine, repeat)
        t0, c0 = time.perf_counter(), time.thread_time()
        fitted = gmrgp.GMRGP(gmr, kernels="matern52").fit(x, y, engine=engine)
        mle, mle_cpu = time.perf_counter() - t0, time.thread_time() - c0
        tracemalloc.start()
        gmrgp.GMRGP(gmr, kernels="matern52").fit(x, y, engine=engine, max_iter=3)
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
    res = fitted.fit_result_
    direct = None
    if engine == "statespace" and n_times >= 2000:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            t0, c0 = time.perf_counter(), time.thread_time()
            model = gmrgp.GMRGP(gmr, kernels="matern52").fit(x, y, engine=engine, coarse_to_fine=False)
            direct = {"mle_s": time.perf_counter() - t0, "mle_cpu_s": time.thread_time() - c0,
                      "evaluations": int(model.fit_result_.nfev), "log_likelihood": float(-model.fit_result_.fun)}
    numpy_ref = None
    if engine == "statespace" and filter_kind() == "compiled":
        numpy_ref = reference(gmr, x, y, repeat, reference_mle and n_times >= 20000)
    return {"direct": direct, "coarse_nfev": list(getattr(res, "coarse_nfev", [])), "engine": engine,
            "filter": filter_kind() if engine == "statespace" else None, "numpy_filter": numpy_ref,
            "samples_per_demo": n_times, "mle_s": mle, "mle_cpu_s": mle_cpu,
            "evaluations": int(res.nfev),
            "iterations": int(res.nit), "evaluation_s": evals,
            "evaluation_cpu_s": evals_cpu, "peak_bytes": int(peak),
            "log_likelihood": float(-res.fun), "lengthscales": fitted.lengthscales_.tolist(),
            "noise_variance": fitted.noise_variance_.tolist()}


def prediction_times(repeat: int) -> list[dict]:
    """The fastest of ``repeat`` marginal predictions at N times of the fitted T = 200 model given 5 via-points."""
    x, y, gmr = problem(200)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        gp = gmrgp.GMRGP(gmr).fit(x, y)
    t_via = np.linspace(0.1, 1.9, 5)[:, None]
    post = gp.condition(t_via, gp.predict(t_via)[0] + 0.5)
    out = []
    for n in (1000, 10000, 100000):
        t = np.linspace(0.0, 2.0, n)[:, None]
        samples, cpu = [], []
        for _ in range(max(3, repeat)):
            t0, c0 = time.perf_counter(), time.thread_time()
            post.predict(t)
            samples.append(time.perf_counter() - t0)
            cpu.append(time.thread_time() - c0)
        out.append({"n_times": n, "predict_s": float(np.min(samples)), "predict_cpu_s": float(np.min(cpu))})
    return out


def growth(runs: list[dict], key: str) -> list[dict]:
    """Ratios of ``key`` between sizes a decade apart (runs sorted by size), per engine."""
    out = []
    for a in runs:
        for b in runs:
            if b["engine"] == a["engine"] and b["samples_per_demo"] == 10 * a["samples_per_demo"]:
                out.append({"engine": a["engine"], "from": a["samples_per_demo"], "to": b["samples_per_demo"],
                            "quantity": key, "ratio": b[key] / a[key]})
    return out


def plot(runs: list[dict], path: Path) -> None:
    """Log-log: the MLE's CPU and wall time against T (left), one likelihood-and-gradient evaluation (right)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for engine, color in (("dense", "C0"), ("statespace", "C1")):
        sel = [r for r in runs if r["engine"] == engine]
        if not sel:
            continue
        t = np.array([r["samples_per_demo"] for r in sel])
        axes[0].loglog(t, [r["mle_cpu_s"] for r in sel], "o-", color=color, label=f"{engine}: CPU time")
        axes[0].loglog(t, [r["mle_s"] for r in sel], "o:", color=color, alpha=0.5, label=f"{engine}: wall time")
        direct = [(r["samples_per_demo"], r["direct"]["mle_cpu_s"]) for r in sel if r.get("direct")]
        if direct:
            axes[0].loglog(*zip(*direct), "x", color=color, ms=8, label=f"{engine}: CPU time without warm starts")
        key = "evaluation_cpu_s" if "evaluation_cpu_s" in sel[0] else "evaluation_s"
        axes[1].loglog(t, [r[key] for r in sel], "s-", color=color, label=engine)
    for ax, key, what, where in ((axes[0], "mle_cpu_s", "maximum-likelihood fit", "upper left"),
                                 (axes[1], None, "one likelihood + gradient evaluation", "upper left")):
        ref = [r for r in runs if r["engine"] == "statespace"] or runs
        key = key or ("evaluation_cpu_s" if "evaluation_cpu_s" in ref[0] else "evaluation_s")
        t_ref = np.array([ref[0]["samples_per_demo"], 20000.0])
        lo, hi = ax.get_ylim()
        for power, ls in ((1, "--"), (3, "-.")):
            ax.loglog(t_ref, ref[0][key] * (t_ref / t_ref[0]) ** power, "k" + ls, lw=0.8, label=f"∝ T^{power}")
        ax.set_ylim(lo, hi)
        ax.set_xlabel("samples per demonstration T (5 demonstrations, D = 3, C = 6)")
        ax.set_ylabel("seconds")
        ax.set_title(what)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7, loc=where, framealpha=0.5)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", type=sizes, default=[200, 2000, 20000], help="T for the state-space engine")
    parser.add_argument("--dense-sizes", type=sizes, default=[200, 400, 800], help="T for the dense engine")
    parser.add_argument("--repeat", type=positive_int, default=5, help="samples of one evaluation's time")
    parser.add_argument("--no-reference-mle", action="store_true",
                        help="skip the MLE with the numpy filter at T = 20,000 (the reference of the compiled one)")
    parser.add_argument("--json", type=Path, default=Path("bench_statespace.json"), help="the results")
    parser.add_argument("--bench-json", type=Path, default=Path("bench.json"), help="the collected benchmark rows")
    parser.add_argument("--figure", type=Path, default=None, help="the log-log plot (PNG)")
    parser.add_argument("--replot", type=Path, default=None, metavar="JSON",
                        help="only draw --figure from the runs of an earlier --json")
    args = parser.parse_args(argv)
    if args.replot is not None:
        if args.figure is None:
            parser.error("argument --replot: needs --figure")
        try:
            runs = json.loads(args.replot.read_text())["runs"]
        except (OSError, ValueError, KeyError) as exc:
            parser.error(f"argument --replot: {exc}")
        check_outputs(parser, files={"--figure": args.figure})
        plot(runs, args.figure)
        print(f"wrote {args.figure}")
        return {"runs": runs}
    files = {"--json": args.json, "--bench-json": args.bench_json}
    if args.figure is not None:
        files["--figure"] = args.figure
    check_outputs(parser, files=files)

    runs = []
    with threadpool_limits(1):
        for engine, grid in (("dense", args.dense_sizes), ("statespace", args.sizes)):
            for n in grid:
                runs.append(measure(engine, n, args.repeat, not args.no_reference_mle))
                r = runs[-1]
                print(f"  {engine:10s} T={n:6d}: MLE {r['mle_s']:8.2f} s ({r['evaluations']} evaluations), one "
                      f"evaluation {r['evaluation_s'] * 1e3:9.1f} ms, peak {r['peak_bytes'] / 1e6:8.1f} MB", flush=True)
        predictions = prediction_times(args.repeat)
    grow = growth(runs, "mle_s") + growth(runs, "mle_cpu_s") + growth(runs, "evaluation_s")
    both = [(a, b) for a in runs for b in runs if a["engine"] == "dense" and b["engine"] == "statespace"
            and a["samples_per_demo"] == b["samples_per_demo"]]
    info = machine()
    print(f"\n{'engine':10s} {'T':>6s} {'MLE s':>9s} {'CPU s':>9s} {'evals':>6s} {'eval ms':>9s} {'peak MB':>9s} "
          f"{'log-lik':>14s}")
    for r in runs:
        print(f"{r['engine']:10s} {r['samples_per_demo']:6d} {r['mle_s']:9.2f} {r['mle_cpu_s']:9.2f} "
              f"{r['evaluations']:6d} "
              f"{r['evaluation_s'] * 1e3:9.1f} {r['peak_bytes'] / 1e6:9.1f} {r['log_likelihood']:14.6f}")
    for g in grow:
        print(f"growth per decade, {g['engine']}, {g['quantity']}, T {g['from']} -> {g['to']}: {g['ratio']:.1f}x "
              f"(target <= {TARGET_GROWTH:g}x)")
    for a, b in both:
        print(f"T={a['samples_per_demo']}: dense / state-space, same run: MLE {a['mle_s'] / b['mle_s']:.1f}x, one "
              f"evaluation {a['evaluation_s'] / b['evaluation_s']:.1f}x; log-likelihoods differ by "
              f"{abs(a['log_likelihood'] - b['log_likelihood']) / abs(a['log_likelihood']):.1e} relative")
    for r in runs:
        ref = r.get("numpy_filter")
        if ref:
            print(f"T={r['samples_per_demo']}: one evaluation, numpy filter / compiled, same run: "
                  f"{ref['evaluation_cpu_s'] / r['evaluation_cpu_s']:.2f}x in CPU time "
                  f"({ref['evaluation_cpu_s'] * 1e3:.1f} against {r['evaluation_cpu_s'] * 1e3:.1f} ms)")
            if "mle_cpu_s" in ref:
                print(f"T={r['samples_per_demo']}: MLE, numpy filter / compiled, same run: "
                      f"{ref['mle_cpu_s'] / r['mle_cpu_s']:.2f}x in CPU time ({ref['mle_cpu_s']:.2f} against "
                      f"{r['mle_cpu_s']:.2f} s; {ref['evaluations']} and {r['evaluations']} evaluations; "
                      f"log-likelihoods {ref['log_likelihood']:.6f} and {r['log_likelihood']:.6f})")
    for r in runs:
        c = r["direct"]
        if c:
            print(f"without warm starts, T={r['samples_per_demo']}: {c['mle_s']:.2f} s wall, {c['mle_cpu_s']:.2f} s "
                  f"CPU ({c['evaluations']} evaluations at full T, against {r['evaluations']} after warm starts of "
                  f"{r['coarse_nfev']} evaluations); log-likelihood {c['log_likelihood']:.6f} against "
                  f"{r['log_likelihood']:.6f} coarse to fine")
    for a, b in zip(predictions[:-1], predictions[1:]):
        print(f"prediction (mean + marginal covariances): N {a['n_times']} -> {b['n_times']}: wall "
              f"{b['predict_s'] / a['predict_s']:.1f}x ({b['predict_s'] * 1e6 / b['n_times']:.2f} µs per time), CPU "
              f"{b['predict_cpu_s'] / a['predict_cpu_s']:.1f}x "
              f"({b['predict_cpu_s'] * 1e6 / b['n_times']:.2f} µs per time)")
    print(f"CPU: {info['processor']}, {info['cpus']} cores, avx2={info['cpu_flags']['avx2']}, "
          f"avx512f={info['cpu_flags']['avx512f']}; BLAS on one thread; load average {info['load_average']}; "
          f"state-space filter: {filter_kind()}")

    rows = []
    for g in grow:
        rows.append({"name": f"{g['engine']} {g['quantity']} growth T {g['from']} -> {g['to']}", "value": g["ratio"],
                     "target": f"<= {TARGET_GROWTH:g}", "met": g["ratio"] <= TARGET_GROWTH})
    for r in runs:
        if r["engine"] == "statespace" and r["samples_per_demo"] == 20000:
            rows.append({"name": "state-space MLE T=20000 (s, wall)", "value": r["mle_s"],
                         "target": f"<= {TARGET_TIME_S:g}", "met": r["mle_s"] <= TARGET_TIME_S})
            rows.append({"name": "state-space MLE T=20000 (s, CPU)", "value": r["mle_cpu_s"],
                         "target": f"<= {TARGET_TIME_S:g}", "met": r["mle_cpu_s"] <= TARGET_TIME_S})
            ref = r.get("numpy_filter") or {}
            if "mle_cpu_s" in ref:
                rows.append({"name": "state-space MLE T=20000: numpy filter / compiled filter, same run (CPU)",
                             "value": ref["mle_cpu_s"] / r["mle_cpu_s"], "reference": ref["mle_cpu_s"],
                             "target": None, "met": None})
            if r["direct"]:
                rows.append({"name": "state-space MLE T=20000 without warm starts (s, CPU)",
                             "value": r["direct"]["mle_cpu_s"], "target": None, "met": None})
            rows.append({"name": "state-space MLE T=20000 peak memory (bytes)", "value": r["peak_bytes"],
                         "target": "<= 1e9", "met": r["peak_bytes"] <= TARGET_BYTES})
    for r in runs:
        ref = r.get("numpy_filter")
        if ref:
            rows.append({"name": f"state-space evaluation T={r['samples_per_demo']}: numpy filter / compiled filter, "
                                 "same run (CPU)", "value": ref["evaluation_cpu_s"] / r["evaluation_cpu_s"],
                         "reference": ref["evaluation_cpu_s"], "target": None, "met": None})
    for a, b in both:
        rows.append({"name": f"dense / state-space MLE, T={a['samples_per_demo']}", "value": a["mle_s"] / b["mle_s"],
                     "reference": a["mle_s"], "target": None, "met": None})
    for a, b in zip(predictions[:-1], predictions[1:]):
        for key, what in (("predict_s", "wall"), ("predict_cpu_s", "CPU")):
            ratio = b[key] / a[key]
            rows.append({"name": f"prediction growth ({what} time) N {a['n_times']} -> {b['n_times']}", "value": ratio,
                         "target": f"<= {TARGET_GROWTH:g}", "met": ratio <= TARGET_GROWTH})
    result = {"machine": info, "runs": runs, "growth": grow, "predictions": predictions, "rows": rows}
    write_json(args.json, result, indent=2)
    update_bench(args.bench_json, "statespace", rows)
    if args.figure is not None:
        plot(runs, args.figure)
        print(f"wrote {args.figure}")
    print(f"wrote {args.json} and {args.bench_json}")
    return result


if __name__ == "__main__":
    main()
