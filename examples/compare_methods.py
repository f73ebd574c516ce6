"""Compare the GMR-based GP with its baselines on the letter-B demonstrations and the same three via-points.

    python examples/compare_methods.py [--out DIR] [--json PATH] [--repeat 20] [--table1] [--quick]
                                       [--data FILE] [--components auto|N] [--demos N]

The letter is the generated B (``gmrgp.make_letter_b``, fixed seed, the paper's bounds) or ``--data FILE`` (e.g.
the 2-D letters' B.mat, with the authors' via-points); see examples/_letters.py for the via-point rule.

Metrics (printed as a table and written as JSON):
- via-point error: largest distance between the posterior mean and a via-point (the via-point noise is 1e-4);
- distance to the prior mean away from via-points: RMS of ‖m_post(t) − m_prior(t)‖ over the times further than
  0.2 s from every via-point, each method against its own mean before the via-points (GMR for GMR with via-points,
  the MOGP conditioned on the demonstrations);
- smoothness: integrated squared jerk ∫ ‖d³m/dt³‖² dt of the posterior mean, by finite differences on a 1 ms grid
  (a discontinuous mean makes it grow like 1/h⁵ with the grid step h);
- largest step ‖m(t + 1 ms) − m(t)‖ of the posterior mean on the same grid (a jump shows directly);
- predicted variance (trace of the marginal covariance) at the via-points and, averaged, away from them;
- time to condition on the three via-points and to predict the 200 demonstration times (median of ``--repeat``).

``_timing.table1(letter, n_repeat)`` times one test point for GMR, MOGP and the GMR-based GP side by side (the
paper's Table 1), with ``_timing.one_point_times``; examples/bench_gmrgp.py uses both (it also times the peg-in-hole
models).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import _common as common
import _letters
import numpy as np
from _cli import check_outputs, positive_int, write_json
from _timing import table1
from threadpoolctl import threadpool_limits

AWAY = 0.2  # s: "away from via-points" means further than this from every via-point
JERK_DT = 1e-3


def _median_time(fn, repeat: int, number: int = 1) -> float:
    return common.timeit(fn, repeat, number)["median_s"]


def integrated_squared_jerk(predict, t0: float, t1: float, dt: float = JERK_DT) -> float:
    """∫ ‖d³m/dt³‖² dt of the mean of ``predict`` on [t0, t1], third finite differences on a grid of step dt."""
    t = np.arange(t0, t1 + 0.5 * dt, dt)[:, None]
    mean = predict(t)[0]
    jerk = np.diff(mean, n=3, axis=0) / dt**3
    return float((jerk**2).sum() * dt)


def max_step(predict, t0: float, t1: float, dt: float = JERK_DT) -> float:
    """Largest ‖m(t + dt) − m(t)‖ on the grid: a direct measure of jumps (about speed · dt for a smooth mean)."""
    t = np.arange(t0, t1 + 0.5 * dt, dt)[:, None]
    return float(np.linalg.norm(np.diff(predict(t)[0], axis=0), axis=1).max())


def metrics(method: common.Method, t_grid: np.ndarray, t_via: np.ndarray, y_via: np.ndarray,
            repeat: int = 20) -> dict:
    post, prior = method.posterior, method.prior
    mean_post, cov_post = post.predict(t_grid)
    mean_prior = prior.predict(t_grid)[0]
    mean_via, cov_via = post.predict(t_via)
    away = np.abs(t_grid - t_via.T).min(axis=1) > AWAY
    dist = np.linalg.norm(mean_post - mean_prior, axis=1)
    tr_grid = np.trace(cov_post, axis1=1, axis2=2)
    return {
        "via_point_error": float(np.linalg.norm(mean_via - y_via, axis=1).max()),
        "distance_to_prior_away_rms": float(np.sqrt((dist[away] ** 2).mean())),
        "integrated_squared_jerk": integrated_squared_jerk(post.predict, float(t_grid[0, 0]), float(t_grid[-1, 0])),
        "prior_integrated_squared_jerk": integrated_squared_jerk(prior.predict, float(t_grid[0, 0]),
                                                                 float(t_grid[-1, 0])),
        "max_step_1ms": max_step(post.predict, float(t_grid[0, 0]), float(t_grid[-1, 0])),
        "variance_at_via_points": float(np.trace(cov_via, axis1=1, axis2=2).mean()),
        "variance_away_from_via_points": float(tr_grid[away].mean()),
        "condition_s": _median_time(method.condition, repeat),
        "predict_200_s": _median_time(lambda: post.predict(t_grid), repeat),
    }


COLUMNS = [
    ("via_point_error", "via err", "{:9.2e}"),
    ("distance_to_prior_away_rms", "dist prior", "{:10.3f}"),
    ("integrated_squared_jerk", "sq. jerk", "{:9.3g}"),
    ("prior_integrated_squared_jerk", "prior jerk", "{:10.3g}"),
    ("max_step_1ms", "max step", "{:9.3f}"),
    ("variance_at_via_points", "var@via", "{:9.2e}"),
    ("variance_away_from_via_points", "var away", "{:9.3f}"),
    ("condition_s", "cond [ms]", "{:9.3f}"),
    ("predict_200_s", "pred [ms]", "{:9.3f}"),
]


def format_table(results: dict[str, dict]) -> str:
    width = max(len(name) for name in results) + 2
    head = "method".ljust(width) + " ".join(f"{label:>{max(9, len(label))}}" for _, label, _ in COLUMNS)
    lines = [head, "-" * len(head)]
    for name, row in results.items():
        cells = []
        for key, label, fmt in COLUMNS:
            value = row[key] * 1e3 if key.endswith("_s") else row[key]
            cells.append(f"{fmt.format(value):>{max(9, len(label))}}")
        lines.append(name.ljust(width) + " ".join(cells))
    return "\n".join(lines)


def compare(letter: _letters.Letter, repeat: int = 20, quick: bool = False) -> dict:
    """Fit every method on the letter's demonstrations, condition on its via-points, and compute the metrics."""
    with threadpool_limits(1):
        methods = _letters.fit_methods(letter, quick=quick)
        t_grid = letter.t_demo[:, None]
        results = {name: metrics(m, t_grid, letter.t_via, letter.y_via, repeat=repeat) for name, m in methods.items()}
    return {
        "setup": {
            "demos": letter.source, "n_demos": letter.n_demos,
            "n_components": letter.n_components,
            "components_auto": None if letter.selection is None else letter.selection.rows(),
            "t_via": letter.t_via.ravel().tolist(), "y_via": letter.y_via.tolist(),
            "via_noise_variance": common.VIA_NOISE, "fit_bounds": letter.fit_bounds or "library defaults",
            "away_from_via_s": AWAY, "jerk_grid_s": JERK_DT, "mogp_kernels": common.MOGP_KERNELS,
            "kmp": common.KMP_SETTINGS, "promp": common.PROMP_SETTINGS, "gmr_via_window_s": common.GMR_VIA_WINDOW,
            "repeat": repeat, "quick": quick,
        },
        "methods": results,
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, help="folder for compare_methods.json")
    parser.add_argument("--json", type=Path, help="path of the JSON file (overrides --out)")
    parser.add_argument("--repeat", type=positive_int, default=20, help="timing repetitions (median)")
    parser.add_argument("--table1", action="store_true", help="also time one test point (the paper's Table 1)")
    parser.add_argument("--quick", action="store_true", help="few optimiser iterations (for tests)")
    _letters.add_data_arguments(parser)
    args = parser.parse_args(argv)
    path = args.json or (args.out / "compare_methods.json" if args.out else None)
    if args.json is None and args.out is not None:
        check_outputs(parser, folders={"--out": args.out})
    if args.json is not None:
        check_outputs(parser, files={"--json": args.json})
    letter = _letters.load_letter(parser, args.data, args.components, args.demos, args.demo_id)
    if letter.selection is not None:
        print(f"--components auto: C = {letter.n_components} (BIC over "
              f"{letter.selection.candidates[0]}..{letter.selection.candidates[-1]})")
    result = compare(letter, args.repeat, args.quick)
    print(f"{letter.source}, C = {letter.n_components}, 3 via-points (noise {common.VIA_NOISE:g}); variances are "
          "traces of the marginal covariance")
    print(format_table(result["methods"]))
    if args.table1:
        result["table1_seconds_per_test_point"] = table1(letter, args.repeat, args.quick)
    if path is not None:
        write_json(path, result, indent=2)
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
