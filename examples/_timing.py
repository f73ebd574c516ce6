"""Timing helpers of the benchmark examples (imported from the scripts' own folder): wall and CPU times of a call,
one-point prediction times and the paper's Table 1 on the letter B. Measurement and printing only: the models come
from ``_letters``.
"""

from __future__ import annotations

import time

import _letters
import numpy as np
from threadpoolctl import threadpool_limits


def wall_and_cpu(fn, repeat: int) -> tuple[np.ndarray, np.ndarray]:
    """Wall times (``time.perf_counter``) and CPU times of this thread (``time.thread_time``: what preemption on a
    shared machine does not inflate) of ``repeat`` calls of ``fn``, seconds, after one warm-up call."""
    fn()
    wall, cpu = [], []
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.thread_time()
        fn()
        cpu.append(time.thread_time() - c0)
        wall.append(time.perf_counter() - t0)
    return np.array(wall), np.array(cpu)


def one_point_times(models: dict[str, object], x1: np.ndarray, n_repeat: int = 20, number: int = 200
                    ) -> dict[str, dict[str, float]]:
    """Time of ``predict(x1)`` (one test point, mean and covariance) of every model: mean, standard deviation and
    median over ``n_repeat`` samples, each the average of ``number`` calls (after one warm-up call)."""
    out = {}
    for name, model in models.items():
        model.predict(x1)
        samples = []
        for _ in range(n_repeat):
            t0 = time.perf_counter()
            for _ in range(number):
                model.predict(x1)
            samples.append((time.perf_counter() - t0) / number)
        s = np.array(samples)
        out[name] = {"mean_s": float(s.mean()), "sd_s": float(s.std(ddof=1)) if s.size > 1 else 0.0,
                     "median_s": float(np.median(s)), "n_repeat": n_repeat, "calls_per_sample": number}
    return out


def format_table1(rows: dict[str, dict[str, dict[str, float]]]) -> str:
    """Table 1 as text: one row per data set, mean ± standard deviation in µs per method."""
    names = ("GMR", "MOGP", "GMR-based GP")
    lines = [f"{'data':34s}" + "".join(f"{n:>22s}" for n in names)]
    for data, times in rows.items():
        cells = "".join(f"{times[n]['mean_s'] * 1e6:>12.1f} ± {times[n]['sd_s'] * 1e6:5.1f} µs" for n in names)
        lines.append(f"{data:34s}{cells}")
    return "\n".join(lines)


def table1(letter: _letters.Letter | None = None, n_repeat: int = 20, quick: bool = False, number: int = 200,
           show: bool = True) -> dict[str, dict[str, float]]:
    """Time to predict ONE test point (mean and covariance) with GMR, MOGP and the GMR-based GP (paper's Table 1).

    Every model is fitted on the letter's demonstrations (default: the generated B); MOGP and the GMR-based GP are
    conditioned on the three via-points (MOGP also on the demonstrations, as in the paper). One BLAS thread.
    Prints the table (unless ``show`` is False) and returns :func:`one_point_times` of {"GMR", "MOGP",
    "GMR-based GP"}.
    """
    letter = _letters.load_letter() if letter is None else letter
    with threadpool_limits(1):
        methods = _letters.fit_methods(letter, quick=quick)
        models = {
            "GMR": methods["GMR (via-points step by step)"].prior,
            "MOGP": methods["MOGP"].posterior,
            "GMR-based GP": methods["GMR-based GP"].posterior,
        }
        x1 = np.array([[0.617 * letter.t_demo[-1]]])
        times = one_point_times(models, x1, n_repeat, number)
    if not show:
        return times
    n_obs = np.unique(letter.x[:, 0]).size + letter.t_via.shape[0]  # MOGP conditions on the distinct times
    print(f"Table 1: time to predict one test point (mean ± sd of {n_repeat} x {number} calls, one BLAS thread)")
    print(format_table1({f"letter B ({letter.n_demos} demos)": times}))
    print(f"(MOGP conditions on {n_obs} points x 2 outputs: the demonstrations' mean, exact for repeated inputs, "
          "plus the 3 via-points; the GMR-based GP on the 3 via-points only)")
    return times
