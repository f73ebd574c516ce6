"""Benchmark of the gmrgp core: the whole letter-B pipeline, posterior queries, and the paper's Table 1.

    python examples/bench_gmrgp.py [--json bench_gmrgp.json] [--repeat 7]

Prints a table and writes the numbers as JSON. BLAS is pinned to one thread (small matrices).

- The letter-B pipeline (EM + MLE + posterior) is also reported as a RATIO to a plain numpy reference measured in
  the same run: the same number of EM iterations written the textbook way (np.linalg.cholesky / solve per
  component, a hand-written log-sum-exp), plus the same number of likelihood evaluations, each the dense
  (n D × n D) kernel matrix of the 200 distinct times assembled with np.kron, np.linalg.cholesky for the value and
  np.linalg.inv for the gradient's W = ααᵀ − K⁻¹ (Rasmussen & Williams eq. 5.9) and its 8 traces. The CPU's SIMD
  flags (avx2, avx512f) are printed with it: numpy's exp is vectorised only with AVX-512.
- The posterior at N = 1000 (D = 3, C = 6, V = 5) against its arithmetic floor (the kernel exponentials and the
  gain products as bare numpy/BLAS calls), in CPU time (``time.thread_time``: the machine may be shared), every query
  at inputs the posterior has not just predicted (a query at the end of the last one's inputs takes its kept terms:
  timed apart).
- Table 1 (time of one test-point prediction, mean ± standard deviation over repetitions): on the letter B and, as
  the paper measures it, on the peg-in-hole (robot) demonstrations (examples/peg_in_hole.py, seed 0: 3
  demonstrations of 100 samples, C = 4; MOGP with Q = 4 kernels conditioned on the demonstrations and the start,
  obstacle and end via-points; the GMR-based GP on the via-points only).
"""

from __future__ import annotations

import argparse
import time
import warnings
from pathlib import Path

import numpy as np
from _cli import check_outputs, cpu_flags, filter_kind, machine, numpy_filter, positive_int, update_bench, write_json
from _common import PAPER_BOUNDS, timeit
from _letters import via_points
from _timing import format_table1, one_point_times, wall_and_cpu
from _timing import table1 as baseline_table1
from threadpoolctl import threadpool_limits

import gmrgp

PAPER_CODE_S = 111.0  # the paper's code (GPy 1.13) on the real letter B, measured once on this machine
TARGET_PAPER_RATIO, TARGET_FLOOR_RATIO = 1000.0, 2.0


def letter_data(path: Path | None):
    """The 5 demonstrations (x, y), the authors' 3 via-points placed on them and the source: the real letter B
    (``--data``, e.g. 2Dletters/B.mat, read by gmrgp.read_demos) or the generated one."""
    if path is None:
        demos = gmrgp.make_letter_b(5, 200, random_state=0)
        source = "gmrgp.make_letter_b(5, 200, random_state=0)"
    else:
        read = gmrgp.read_demos(path)
        demos = [np.asarray(d, dtype=float) for d in read.demos[:5]]
        source = f"{path.name} (first 5 demonstrations)"
    x, y = gmrgp.stack_demos(demos)
    t_via, y_via = via_points(demos, x[: len(x) // 5, 0])  # the authors' via-points (on the real B: theirs)
    return x, y, t_via, y_via, source


def letter_b_pipeline(x, y, t_via, y_via):
    """EM (C = 6) on 5 x 200 points, MLE of 6 lengthscales + 2 noises (the paper's boxes), posterior on 250 times
    given the 3 via-points."""
    t0, c0 = time.perf_counter(), time.thread_time()
    gmm = gmrgp.GaussianMixture(6, max_iter=500, reg=1e-8).fit(np.hstack([x, y]), n_demos=5)  # EM to convergence
    t1, c1 = time.perf_counter(), time.thread_time()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", gmrgp.BoundWarning)  # the paper's noise box binds on the letters
        gp = gmrgp.GMRGP(gmrgp.GMR(gmm, 1), lengthscales=1.0, noise_variance=1e-4).fit(x, y, **PAPER_BOUNDS)
    t2, c2 = time.perf_counter(), time.thread_time()
    post = gp.condition(t_via, y_via)
    post.predict(np.linspace(0.01, 2.5, 250)[:, None])
    t3, c3 = time.perf_counter(), time.thread_time()
    return {"em_s": t1 - t0, "mle_s": t2 - t1, "posterior_s": t3 - t2, "total_s": t3 - t0, "total_cpu_s": c3 - c0,
            "em_cpu_s": c1 - c0, "mle_cpu_s": c2 - c1, "posterior_cpu_s": c3 - c2,
            "em_iterations": gmm.n_iter_, "em_converged": bool(gmm.converged_),
            "mle_evaluations": int(gp.fit_result_.nfev), "engine": gp.fit_result_.engine}


# ---------------------------------------------------------------------------------------------- numpy reference
def numpy_em(X: np.ndarray, n_components: int, n_iter: int, reg: float = 1e-8) -> float:
    """``n_iter`` textbook EM iterations of a full-covariance GMM in plain numpy (k-bins start); returns the
    final mean log-likelihood (so the work cannot be skipped)."""
    n, d = X.shape
    bins = np.array_split(np.arange(n // 5), n_components)
    labels = np.concatenate([np.full(b.size, k) for k, b in enumerate(bins)] * 5)
    means = np.array([X[labels == k].mean(0) for k in range(n_components)])
    covs = np.array([np.cov(X[labels == k].T) + reg * np.eye(d) for k in range(n_components)])
    weights = np.full(n_components, 1.0 / n_components)
    ll = -np.inf
    for _ in range(n_iter):
        logp = np.empty((n, n_components))
        for k in range(n_components):  # E-step
            chol = np.linalg.cholesky(covs[k])
            z = np.linalg.solve(chol, (X - means[k]).T)
            logp[:, k] = (np.log(weights[k]) - 0.5 * (z**2).sum(0) - np.log(np.diag(chol)).sum()
                          - 0.5 * d * np.log(2 * np.pi))
        top = logp.max(1, keepdims=True)
        lse = top[:, 0] + np.log(np.exp(logp - top).sum(1))
        ll = lse.mean()
        resp = np.exp(logp - lse[:, None])
        nk = resp.sum(0)  # M-step
        weights = nk / n
        means = (resp.T @ X) / nk[:, None]
        for k in range(n_components):
            diff = X - means[k]
            covs[k] = (resp[:, k, None] * diff).T @ diff / nk[k] + reg * np.eye(d)
    return float(ll)


def numpy_lml(gp: gmrgp.GMRGP, x: np.ndarray, y: np.ndarray, n_eval: int) -> float:
    """``n_eval`` dense evaluations of the GMR-based GP's log marginal likelihood and its gradient in plain numpy
    (the demonstrations' mean at the distinct times with M-fold precision, as the library reduces them)."""
    n_rep = 5
    t0 = x[: x.shape[0] // n_rep]
    ybar = y.reshape(n_rep, t0.shape[0], -1).mean(0)
    mean, _ = gp.gmr.predict(t0)
    h = gp.gmr.responsibilities(t0)  # (n, C)
    cond = [gp.gmr.gmm.covariances_[k][1:, 1:] - gp.gmr.gmm.covariances_[k][1:, :1]
            @ np.linalg.inv(gp.gmr.gmm.covariances_[k][:1, :1]) @ gp.gmr.gmm.covariances_[k][:1, 1:]
            for k in range(gp.n_components)]  # Σ̂_ℓ
    r = np.abs(t0 - t0.T)
    resid = np.sqrt(n_rep) * (ybar - mean).ravel()
    n, d = ybar.shape
    value = 0.0
    for _ in range(n_eval):
        k_all = np.zeros((n * d, n * d))
        grads = []
        for k, ls in enumerate(gp.lengthscales_):
            s = np.sqrt(5.0) * r / ls
            e = np.exp(-s)
            hh = np.outer(h[:, k], h[:, k])
            k_all += np.kron(hh * (1 + s + s**2 / 3) * e, cond[k])  # Matérn 5/2
            grads.append(np.kron(hh * (s**2 / 3) * (1 + s) * e, cond[k]))  # d/d log ℓ
        cov = n_rep * k_all + np.diag(np.tile(gp.noise_variance_, n))
        chol = np.linalg.cholesky(cov)
        inv = np.linalg.inv(cov)
        alpha = inv @ resid
        value = -0.5 * resid @ alpha - np.log(np.diag(chol)).sum()
        w = np.outer(alpha, alpha) - inv
        _ = [0.5 * n_rep * (w * g).sum() for g in grads]
    return float(value)


def numpy_reference(x: np.ndarray, y: np.ndarray, iterations: int, evaluations: int) -> dict:
    """Times of the plain numpy reference of the letter-B pipeline (module notes), on the same data."""
    gmm = gmrgp.GaussianMixture(6, max_iter=500, reg=1e-8).fit(np.hstack([x, y]), n_demos=5)
    gp = gmrgp.GMRGP(gmrgp.GMR(gmm, 1), lengthscales=1.0, noise_variance=1e-4)
    t0, c0 = time.perf_counter(), time.thread_time()
    numpy_em(np.hstack([x, y]), 6, iterations)
    t1 = time.perf_counter()
    numpy_lml(gp, x, y, evaluations)
    t2, c2 = time.perf_counter(), time.thread_time()
    return {"em_s": t1 - t0, "mle_s": t2 - t1, "total_s": t2 - t0, "total_cpu_s": c2 - c0,
            "em_iterations": iterations, "mle_evaluations": evaluations}


def posterior_floor(post: gmrgp.GMRGP, n: int, repeat: int) -> dict:
    """The arithmetic floor of N marginal predictions (eqs. 5-6) with this model's formulas, measured: the
    exponentials (V C kernel values and C responsibilities per time) and the products of the V triangular gain
    blocks with the weights (block g: (D² [+ D]) x (g + 1) C times (g + 1) C x N), as single numpy/BLAS calls on
    preallocated arrays (no reduction, no bookkeeping)."""
    v, c, d = post.x_via_.shape[0], post.n_components, post.n_outputs
    args = np.linspace(-3.0, 0.0, (v * c + c) * n)
    exps = np.empty_like(args)
    w = np.random.default_rng(0).uniform(0.0, 1.0, (v * c, n))
    gains = [np.random.default_rng(g).standard_normal((d * d + (d if g == v - 1 else 0), (g + 1) * c))
             for g in range(v)]
    outs = [np.empty((gain.shape[0], n)) for gain in gains]

    def floor():
        np.exp(args, out=exps)
        for g, gain in enumerate(gains):
            np.matmul(gain, w[: (g + 1) * c], out=outs[g])

    return timed(floor, repeat)


def timed(fn, repeat: int) -> dict:
    """Median and minimum wall time of ``fn`` and its median CPU time (``time.thread_time``, what pre-emption on a
    shared machine does not inflate), seconds, after one warm-up call."""
    wall, cpu = wall_and_cpu(fn, repeat)
    return {"median_s": float(np.median(wall)), "min_s": float(np.min(wall)), "median_cpu_s": float(np.median(cpu))}


def fresh_queries(post: gmrgp.GMRGP, x: np.ndarray, repeat: int) -> dict:
    """:func:`timed` of ``post.predict`` at inputs it has not just predicted: the grid ``x`` and the grid shifted by
    1e-7, in turn (a prediction at the end of the last one's inputs reuses the kept terms of that prediction: the
    receding planner's case, timed apart)."""
    grids, turn = (x, x + 1e-7), [0]

    def query():
        turn[0] ^= 1
        return post.predict(grids[turn[0]])

    return timed(query, repeat)


# ---------------------------------------------------------------------------------------------- Table 1
def peg_models() -> dict[str, object]:
    """GMR, MOGP and the GMR-based GP of the peg-in-hole experiment (seed 0), conditioned as in the experiment."""
    import _peg  # the experiment's wiring (robots, control): imported only here

    from robots.peg import runs as experiment
    from robots.peg import task

    # the legacy timing: the paper's few via-points (the teacher's timing conditions on the insertion's axis too)
    draw = task.draw_seed(task.SeedSpec(0, timing="legacy"))
    models, _ = experiment.fit_learners(draw.demos, _peg.learners(), "legacy")  # warnings recorded, not shown
    via = task.via_point_rule(models[experiment.PRIOR].predict_mean, draw.start, task.new_situation_scene(),
                              jitter=draw.via_jitter, timing="legacy")
    posts = experiment.posteriors(models, via)
    return {"GMR": posts["GMR"], "MOGP": posts["MOGP"], "GMR-based GP": posts["GMR-based GP"]}


def query_model(n_out: int = 3, n_components: int = 6, n_via: int = 5):
    """A fitted GMR-based GP with D = 3 outputs conditioned on V via-points."""
    demos = gmrgp.make_letter_b(5, 200, random_state=1)
    demos = [np.column_stack([d, 0.3 * d[:, 0] + np.sin(np.linspace(0, 3, 200))])[:, :n_out] for d in demos]
    x, y = gmrgp.stack_demos(demos)
    gmm = gmrgp.GaussianMixture(n_components, max_iter=500, reg=1e-8).fit(np.hstack([x, y]), n_demos=5)
    gp = gmrgp.GMRGP(gmrgp.GMR(gmm, 1), lengthscales=0.2, noise_variance=1e-3)
    tv = np.linspace(0.05, 1.95, n_via)[:, None]
    return gp.condition(tv, gp.predict(tv)[0] + 0.5)


def numpy_posterior(post: gmrgp.GMRGP, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The same posterior marginals (eqs. 5-6) written plainly in numpy from the model's public attributes: dense
    K(x, x_v) built component by component, one Cholesky solve, the diagonal blocks of K_xv K⁻¹ K_vx."""
    gmr, xv = post.gmr, post.x_via_
    n, v, d = x.shape[0], xv.shape[0], post.n_outputs
    h, hv = gmr.responsibilities(x), gmr.responsibilities(xv)  # (N, C), (V, C)
    cov_c = gmr.conditional_covariances_  # (C, D, D)
    k_xv = np.zeros((n, d, v, d))
    prior_cov = np.zeros((n, d, d))
    for c, kern in enumerate(post.kernels_):  # loop over components, vectorised over time
        w = h[:, c, None] * kern(x, xv) * hv[None, :, c]  # h_c(x) k_c(x, x_v) h_c(x_v), (N, V)
        k_xv += w[:, None, :, None] * cov_c[c][None, :, None, :]
        prior_cov += (h[:, c] ** 2 * kern(x[:1], x[:1])[0, 0])[:, None, None] * cov_c[c]
    k_vv = np.zeros((v, d, v, d))
    for c, kern in enumerate(post.kernels_):
        k_vv += (hv[:, c, None] * kern(xv, xv) * hv[None, :, c])[:, None, :, None] * cov_c[c][None, :, None, :]
    k_vv = k_vv.reshape(v * d, v * d)
    k_vv += np.einsum("vde,vw->vdwe", post.via_variance_, np.eye(v)).reshape(v * d, v * d)
    chol = np.linalg.cholesky(k_vv)
    resid = (post.y_via_ - gmr.predict_mean(xv)).ravel()
    alpha = np.linalg.solve(chol.T, np.linalg.solve(chol, resid))
    k_flat = k_xv.reshape(n * d, v * d)
    mean = gmr.predict_mean(x) + (k_flat @ alpha).reshape(n, d)
    b = np.linalg.solve(chol, k_flat.T).T.reshape(n, d, v * d)  # L⁻¹ K_vx, per time
    return mean, prior_cov - b @ b.transpose(0, 2, 1)


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json", type=Path, default=Path("bench_gmrgp.json"), help="where to write the results")
    parser.add_argument("--repeat", type=positive_int, default=7, help="samples per timing")
    parser.add_argument("--table1-repeat", type=positive_int, default=20,
                        help="Table 1: samples (each the mean of 200 calls) for the mean ± standard deviation")
    parser.add_argument("--data", type=Path, default=None, metavar="FILE",
                        help="the real letter B for the pipeline (e.g. 2Dletters/B.mat, read by gmrgp.read_demos); "
                             "default: the generated letter")
    parser.add_argument("--bench-json", type=Path, default=Path("bench.json"), help="the collected benchmark rows")
    args = parser.parse_args(argv)
    check_outputs(parser, files={"--json": args.json, "--bench-json": args.bench_json})
    try:
        letter = letter_data(args.data)
    except (OSError, ValueError, TypeError) as exc:
        parser.error(f"argument --data: {exc}")

    with threadpool_limits(1):
        runs = [letter_b_pipeline(*letter[:4]) for _ in range(args.repeat)]
        pipeline = {k: float(np.median([r[k] for r in runs])) for k in runs[0] if k != "engine"}
        pipeline["engine"] = runs[0]["engine"]
        with numpy_filter():  # the same pipeline on the state-space engine's blocked numpy filter, same run
            plain = [letter_b_pipeline(*letter[:4]) for _ in range(args.repeat)]
        pipeline_numpy_filter = {k: float(np.median([r[k] for r in plain])) for k in plain[0] if k != "engine"}
        refs = [numpy_reference(letter[0], letter[1], int(pipeline["em_iterations"]), int(pipeline["mle_evaluations"]))
                for _ in range(max(1, args.repeat // 2))]
        reference = {k: float(np.median([r[k] for r in refs])) for k in refs[0]}
        post = query_model()
        t1000 = np.linspace(0.01, 2.0, 1000)[:, None]
        one = np.array([[1.234]])
        batch = fresh_queries(post, t1000, 50 * args.repeat)
        repeated = timed(lambda: post.predict(t1000), 50 * args.repeat)  # the kept terms of the last prediction
        dense = timed(lambda: numpy_posterior(post, t1000), 5 * args.repeat)
        n_exp = post.n_components * post.x_via_.shape[0] * t1000.shape[0]
        exp_floor = timed(lambda a=np.linspace(-3.0, 0.0, n_exp): np.exp(a), 50 * args.repeat)
        floor = posterior_floor(post, t1000.shape[0], 50 * args.repeat)
        agreement = float(np.max(np.abs(np.asarray(numpy_posterior(post, t1000)[1])
                                        - post.predict(t1000)[1])) / np.max(np.abs(post.predict(t1000)[1])))
        single = timeit(lambda: post.predict(one), 10, number=2000)
        table1 = {"letter B": baseline_table1(n_repeat=args.table1_repeat, show=False),
                  "peg-in-hole": one_point_times(peg_models(), one, args.table1_repeat)}
    flags = cpu_flags()
    ratio = {k: pipeline[k] / reference[k] for k in ("em_s", "mle_s", "total_s", "total_cpu_s")}

    rows = [
        ("B pipeline: EM, C=6, 5x200", pipeline["em_s"], None),
        ("B pipeline: MLE 6 lengthscales + 2 noises", pipeline["mle_s"], None),
        ("B pipeline: condition (3 via) + predict 250", pipeline["posterior_s"], None),
        ("B pipeline: total", pipeline["total_s"], 1.0),
        ("numpy reference: EM, same iterations", reference["em_s"], None),
        ("numpy reference: dense LML+grad, same evals", reference["mle_s"], None),
        ("numpy reference: total", reference["total_s"], None),
        ("posterior N=1000, D=3, C=6, V=5 (mean+cov)", batch["median_s"], 0.5e-3),
        ("numpy reference: dense posterior N=1000", dense["median_s"], None),
        (f"arithmetic floor: {n_exp} np.exp (the kernel values)", exp_floor["median_s"], None),
        ("arithmetic floor: exponentials + gain products", floor["median_s"], None),
        ("posterior one point", single["median_s"], 50e-6),
    ]
    print(f"{'benchmark':48s} {'median':>12s} {'goal':>10s}")
    for name, value, goal in rows:
        g = "" if goal is None else (f"<= {goal * 1e3:g} ms" if goal >= 1e-3 else f"<= {goal * 1e6:g} µs")
        v = f"{value * 1e3:9.3f} ms" if value >= 1e-3 else f"{value * 1e6:9.1f} µs"
        print(f"{name:48s} {v:>12s} {g:>10s}")
    print(f"pipeline / numpy reference: EM {ratio['em_s']:.2f}, MLE {ratio['mle_s']:.2f}, total "
          f"{ratio['total_s']:.2f} ({int(pipeline['em_iterations'])} EM iterations, "
          f"{int(pipeline['mle_evaluations'])} likelihood evaluations; CPU avx2={flags['avx2']}, "
          f"avx512f={flags['avx512f']})")
    print(f"posterior N=1000: {batch['median_s'] / dense['median_s']:.3f} x the dense numpy reference "
          f"(agreement {agreement:.1e} relative), {batch['median_s'] / exp_floor['median_s']:.1f} x the time of its "
          f"{n_exp} kernel exponentials")
    floor_ratio = batch["median_cpu_s"] / floor["median_cpu_s"]
    paper_ratio = PAPER_CODE_S / pipeline["total_s"]
    paper_ratio_cpu = PAPER_CODE_S / pipeline["total_cpu_s"]
    goal_rows = [
        {"name": "posterior N=1000 D=3 C=6 V=5 / its arithmetic floor", "value": floor_ratio,
         "reference": floor["median_s"], "target": f"<= {TARGET_FLOOR_RATIO:g}",
         "met": floor_ratio <= TARGET_FLOOR_RATIO},
        {"name": f"real-B pipeline: the paper's code ({PAPER_CODE_S:g} s, stored, GPy 1.13) / this project",
         "value": paper_ratio, "reference": PAPER_CODE_S, "target": f">= {TARGET_PAPER_RATIO:g}",
         "met": paper_ratio >= TARGET_PAPER_RATIO},
        {"name": f"real-B pipeline: the paper's code ({PAPER_CODE_S:g} s) / this project's CPU time",
         "value": paper_ratio_cpu, "reference": PAPER_CODE_S, "target": f">= {TARGET_PAPER_RATIO:g}",
         "met": paper_ratio_cpu >= TARGET_PAPER_RATIO},
        {"name": "real-B pipeline: plain numpy/scipy version of the same algorithm / this project, same run",
         "value": 1.0 / ratio["total_s"], "reference": reference["total_s"], "target": None, "met": None},
        {"name": "real-B pipeline: plain numpy/scipy version / this project, same run, CPU time",
         "value": 1.0 / ratio["total_cpu_s"], "reference": reference["total_cpu_s"], "target": None, "met": None},
    ]
    print(f"posterior N=1000: {floor_ratio:.2f} x its arithmetic floor in CPU time (the exponentials and the gain "
          f"products as bare numpy/BLAS calls, {floor['median_cpu_s'] * 1e6:.1f} µs; target <= {TARGET_FLOOR_RATIO:g}; "
          f"every query at new inputs: at the end of the last one's it takes {repeated['median_cpu_s'] * 1e6:.1f} µs, "
          f"its kept terms)")
    print(f"pipeline on {letter[4]}: {pipeline['total_s'] * 1e3:.1f} ms (EM {pipeline['em_s'] * 1e3:.1f}, MLE "
          f"{pipeline['mle_s'] * 1e3:.1f} [{pipeline['engine']} engine], posterior "
          f"{pipeline['posterior_s'] * 1e3:.1f}); "
          f"the paper's code took {PAPER_CODE_S:g} s (stored figure, GPy 1.13, its MLE 111.4 s): {paper_ratio:.0f}x "
          f"(target >= {TARGET_PAPER_RATIO:g}x); the plain numpy/scipy version of the same algorithm, same run: "
          f"{1.0 / ratio['total_s']:.2f}x; in CPU time: {pipeline['total_cpu_s'] * 1e3:.1f} ms, "
          f"{paper_ratio_cpu:.0f}x the paper's code, {1.0 / ratio['total_cpu_s']:.2f}x the plain version "
          f"(EM {pipeline['em_cpu_s'] * 1e3:.1f}, MLE {pipeline['mle_cpu_s'] * 1e3:.1f}, posterior "
          f"{pipeline['posterior_cpu_s'] * 1e3:.1f} ms CPU; state-space filter: {filter_kind()})")
    print(f"the same pipeline on the numpy filter, same run: {pipeline_numpy_filter['total_cpu_s'] * 1e3:.1f} ms CPU "
          f"(MLE {pipeline_numpy_filter['mle_cpu_s'] * 1e3:.1f} ms), "
          f"{PAPER_CODE_S / pipeline_numpy_filter['total_cpu_s']:.0f}x the paper's code; compiled / numpy filter "
          f"{pipeline['total_cpu_s'] / pipeline_numpy_filter['total_cpu_s']:.2f} (MLE "
          f"{pipeline['mle_cpu_s'] / pipeline_numpy_filter['mle_cpu_s']:.2f})")
    update_bench(args.bench_json, "gmrgp", goal_rows)
    print(f"Table 1: one test point, mean ± sd of {args.table1_repeat} samples of 200 calls, one BLAS thread")
    print(format_table1({"letter B (5 x 200, 3 via)": table1["letter B"],
                         "peg-in-hole (3 x 100, 4 via)": table1["peg-in-hole"]}))
    result = {
        "machine": machine(),
        "pipeline": pipeline,
        "statespace_filter": filter_kind(),
        "pipeline_numpy_filter": pipeline_numpy_filter,
        "numpy_reference": reference,
        "pipeline_over_reference": ratio,
        "posterior_1000": batch,
        "posterior_1000_repeated_inputs": repeated,
        "posterior_1000_floor_ratio_cpu": floor_ratio,
        "posterior_1000_numpy_reference": dense,
        "posterior_1000_exp_floor": exp_floor,
        "posterior_1000_over_reference": batch["median_s"] / dense["median_s"],
        "posterior_1000_over_exp_floor": batch["median_s"] / exp_floor["median_s"],
        "posterior_1000_agreement": agreement,
        "posterior_1000_floor": floor,
        "pipeline_data": letter[4],
        "goal_rows": goal_rows,
        "posterior_one_point": single,
        "table1_seconds_per_test_point": table1,
        "rows": [{"name": n, "seconds": v, "goal_seconds": g} for n, v, g in rows],
    }
    write_json(args.json, result, indent=2)
    print(f"wrote {args.json}")
    return result


if __name__ == "__main__":
    main()
