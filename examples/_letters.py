"""The letter data of figures.py and compare_methods.py: generated or read (``--data``), the number of components
(``--components auto|N``), the via-points, and every method fitted on them.

The paper's convention for the handwritten letters: the first 5 demonstrations, each at t = 0.01 · (1, …, 200) s.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass, replace
from pathlib import Path

import _common as common
import numpy as np

import gmrgp

# The authors' via-points on the real letter B (their script): t = 0, 1, 1.9 s.
AUTHORS_T_VIA = np.array([[0.0], [1.0], [1.9]])
AUTHORS_Y_VIA = np.array([[-12.5, -11.5], [-0.5, -1.5], [-14.0, -7.5]])
# How they lie relative to the real letter, measured once on 2Dletters/B.mat (first 5 demonstrations, t = 0.01 ·
# (1..200) s) with `reference_frame(demos, times)` below: the demonstrations' mean at the via-point times (t = 0 is
# before the first sample: the mean at t = 0.01 s) and the range (max − min) of that mean per output. The rule
# `via_points` applies to any 2-D demonstrations: the mean there plus the authors' offsets scaled by the ratio of
# the ranges. On the real letter it gives the authors' points back (to rounding).
REAL_B_MEAN_AT_VIA = np.array([[-6.899817850637523, -8.951219512195124],
                               [-3.1061339589940404, 0.8095776555882125],
                               [-5.1315318951234605, -8.616710436010054]])
REAL_B_MEAN_RANGE = np.array([15.120165897782474, 16.610906001787946])
PAPER_DURATION = 2.0  # s: the via-point times scale with the demonstrations' duration
# auto: BIC over these candidates (k-bins EM); BIC keeps falling on time-indexed demonstrations (to C ≈ 19 on the
# letter B), so auto takes the smallest C that reaches AUTO_FRACTION of BIC's decrease over the range
AUTO_CANDIDATES = range(2, 13)
AUTO_FRACTION = 0.8


# ---------------------------------------------------------------------------------------------- arguments
def components_arg(text: str) -> int | str:
    """``auto`` or a positive integer (the argparse type of ``--components``)."""
    if text == "auto":
        return text
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected 'auto' or a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected 'auto' or a positive integer, got {text!r}")
    return value


COMPONENTS_HELP = (f"number of Gaussian components C (default {common.N_COMPONENTS}, the paper's), or 'auto': BIC "
                   f"over C = {AUTO_CANDIDATES.start}..{AUTO_CANDIDATES.stop - 1}; as BIC keeps falling on "
                   "time-indexed demonstrations (on the letter B to C ~ 19), auto takes the smallest C reaching "
                   f"{AUTO_FRACTION * 100:.0f}%% of BIC's decrease over that range")  # %% : argparse formats help
DATA_HELP = ("demonstrations to use instead of the generated letter B: a CSV, NPZ or .mat file, or a folder of them "
             "(gmrgp.read_demos; "
             "2 outputs), e.g. the 2-D letters' B.mat; the first --demos of them, at their time column or else at "
             "t = 0.01 * (1..n) s")


def add_data_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", type=Path, metavar="FILE", help=DATA_HELP)
    parser.add_argument("--components", type=components_arg, default=common.N_COMPONENTS, metavar="auto|N",
                        help=COMPONENTS_HELP)
    parser.add_argument("--demo-id", metavar="COLUMN",
                        help="with --data: a CSV column holding the demonstration id (several demonstrations in one "
                             "file); else one file (or a folder of CSV files, one per demonstration)")
    parser.add_argument("--demos", type=_at_least_two, default=common.N_DEMOS, metavar="N",
                        help=f"with --data: use the first N demonstrations (default {common.N_DEMOS}, the paper's)")


def _at_least_two(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 2:
        raise argparse.ArgumentTypeError(f"expected an integer >= 2, got {text!r}")
    return value


# ---------------------------------------------------------------------------------------------- the data
@dataclass
class Letter:
    """Equal-length 2-D demonstrations, stacked, with their via-points and number of components."""

    demos: list[np.ndarray]  # n_demos arrays (n_points, 2)
    x: np.ndarray  # (n_demos * n_points, 1): time
    y: np.ndarray  # (n_demos * n_points, 2)
    t_via: np.ndarray  # (3, 1)
    y_via: np.ndarray  # (3, 2)
    n_components: int
    source: str
    fit_bounds: dict  # the paper's bounds on the generated letter; {} (the library's defaults) on --data
    selection: gmrgp.ComponentSelection | None = None

    @property
    def n_demos(self) -> int:
        return len(self.demos)

    @property
    def t_demo(self) -> np.ndarray:
        """The demonstrations' times, shape (n_points,)."""
        return self.x[: self.x.shape[0] // self.n_demos, 0]


def reference_frame(demos: list[np.ndarray], times: np.ndarray, t_via: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The demonstrations' mean at ``t_via`` (clamped to the sampled times) and the range of the mean per output."""
    mean = np.mean(demos, axis=0)
    at = np.column_stack([np.interp(t_via[:, 0], times, mean[:, d]) for d in range(mean.shape[1])])
    return at, np.ptp(mean, axis=0)


def via_points(demos: list[np.ndarray], times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The authors' three via-points placed the same way relative to these demonstrations (module notes)."""
    t_via = AUTHORS_T_VIA * (times[-1] / PAPER_DURATION)
    at, spread = reference_frame(demos, times, t_via)
    return t_via, at + (AUTHORS_Y_VIA - REAL_B_MEAN_AT_VIA) * (spread / REAL_B_MEAN_RANGE)


def choose_components(x: np.ndarray, y: np.ndarray, n_demos: int) -> gmrgp.ComponentSelection:
    """BIC over ``AUTO_CANDIDATES``; the chosen C is the smallest reaching ``AUTO_FRACTION`` of BIC's decrease
    (the library's knee rule)."""
    n_points = x.shape[0] // n_demos
    candidates = [c for c in AUTO_CANDIDATES if c <= n_points]
    return gmrgp.select_n_components(np.hstack([x, y]), candidates, n_demos=n_demos, rule="knee",
                                     fraction=AUTO_FRACTION)


def load_letter(parser: argparse.ArgumentParser | None = None, data: Path | None = None,
                components: int | str = common.N_COMPONENTS, n_demos: int = common.N_DEMOS,
                demo_id: str | None = None) -> Letter:
    """The generated letter B (``data`` None) or the first ``n_demos`` demonstrations of ``data``; bad files and
    arguments end in ``parser.error`` (one line, exit 2; ``parser`` may be None for the generated letter)."""
    if data is None and demo_id is not None and parser is not None:
        parser.error("argument --demo-id: applies to --data FILE only")
    if data is None:
        demos, x, y = common.letter_b()
        source, bounds = (f"gmrgp.make_letter_b({common.N_DEMOS}, {common.N_POINTS}, "
                          f"random_state={common.SEED})"), dict(common.PAPER_BOUNDS)
    else:
        try:
            read = gmrgp.read_demos(data, demo_id=demo_id)
        except (OSError, ValueError, TypeError) as exc:
            parser.error(f"argument --data: {exc}")
        if read.n_outputs != 2:
            parser.error(f"argument --data: {data} has {read.n_outputs} outputs {list(read.output_names)}; the "
                         "letter figures and comparison need 2")
        if read.n_demos < 2:
            parser.error(f"argument --data: {data} holds {read.n_demos} demonstration; at least 2 are needed")
        k = min(n_demos, read.n_demos)
        read = replace(read, demos=read.demos[:k], times=None if read.times is None else read.times[:k],
                       inputs=None, sources=read.sources[:k])
        if (read.lengths != read.lengths[0]).any():
            read = read.resampled(int(np.median(read.lengths)))
        x, y = read.to_xy(dt=None if read.times is not None else common.DT)
        demos = read.demos
        source, bounds = f"{data.name} (first {k} demonstrations)", {}
    times = x[: x.shape[0] // len(demos), 0]
    if np.any(np.diff(times) <= 0):
        parser.error(f"argument --data: the time column of {data} is not increasing")
    selection = None
    if components == "auto":
        selection = choose_components(x, y, len(demos))
        components = selection.n_components
    elif components > times.size:
        parser.error(f"argument --components: {components} components for {times.size} samples per demonstration")
    t_via, y_via = via_points(demos, times)
    return Letter(demos, x, y, t_via, y_via, int(components), source, bounds, selection)


# ---------------------------------------------------------------------------------------------- the methods
# The fitting is common.fit_*, with the letter's data, C, number of demonstrations and bounds (the paper's on the
# generated letter, with its former initial values and GMM reg; {} on --data: the library's data-scaled defaults).
def fit_gmr(letter: Letter) -> gmrgp.GMR:
    return common.fit_gmr(letter.x, letter.y, letter.n_components, letter.n_demos, paper=bool(letter.fit_bounds))


def fit_gp(gmr: gmrgp.GMR, letter: Letter, quick: bool = False) -> gmrgp.GMRGP:
    return common.fit_gp(gmr, letter.x, letter.y, quick, letter.fit_bounds)


def fit_mogp(letter: Letter, n_kernels: int, quick: bool = False) -> gmrgp.MOGP:
    return common.fit_mogp(letter.x, letter.y, n_kernels, quick, letter.fit_bounds)


def fit_methods(letter: Letter, quick: bool = False, mogp_kernels: int = common.MOGP_KERNELS
                ) -> dict[str, common.Method]:
    """Every method on the letter, conditioned on its via-points (:func:`common.fit_methods`)."""
    return common.fit_methods(letter.x, letter.y, letter.t_via, letter.y_via, quick, n_components=letter.n_components,
                              n_demos=letter.n_demos, bounds=letter.fit_bounds, mogp_kernels=mogp_kernels)
