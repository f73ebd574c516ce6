"""Shared setup of the examples: the synthetic letter-B demonstrations, the via-points, and every fitted method.

Everything is generated (``gmrgp.make_letter_b`` with a fixed seed): the examples never load external data.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field

import numpy as np

import gmrgp

SEED = 0
N_DEMOS = 5
N_POINTS = 200  # dt = 0.01 s: t = 0.01 … 2.00 s
DT = 0.01
N_COMPONENTS = 6
VIA_NOISE = 1e-4  # variance of every via-point, the same for every method
MOGP_KERNELS = 3
# the paper's hyperparameter boxes; with them the examples keep the former absolute settings (initial values, GMM reg)
PAPER_BOUNDS = {"lengthscale_bounds": (0.01, 10.0), "noise_bounds": (1e-3, 0.05)}
PAPER_INITIAL = {"GMR-based GP": {"lengthscales": 1.0, "noise_variance": 1e-4},
                 "MOGP": {"lengthscales": 1.0, "noise_variance": 1e-2}, "GMM reg": 1e-8}
# 5 demonstrations give a rank-4 weight covariance: reg (added to its diagonal) lets ProMP reach 3 via-points of
# noise 1e-4 (with the default 1e-6 it misses them by up to 3 units and bends the whole letter instead)
# the paper's ProMP: the weights' sample covariance plus reg (shrinkage=0; the shrunk default is compared on
# docs/heldout.md)
PROMP_SETTINGS = {"n_basis": 20, "reg": 1e-2, "shrinkage": 0.0}
# hand-tuned (KMP has no likelihood): small λ so that the mean follows the GMR, λ_c so that the median ratio of the
# KMP to the GMR variance is about 1 on the B
KMP_SETTINGS = {"lambda_mean": 1e-2, "lambda_cov": 22.0, "kernel": "matern52", "lengthscale": 0.3}
GMR_VIA_WINDOW = 0.1  # s: half-width of the window in which GMR fuses a via-point

# the paper's Fig. 3 one-dimensional example
FIG3_WEIGHTS = [0.5, 0.5]
FIG3_MEANS = [[0.3, 1.4], [1.7, 0.4]]
FIG3_COVS = [[[0.25, -0.07], [-0.07, 0.25]], [[0.08, 0.0], [0.0, 0.08]]]
FIG3_T = np.linspace(-0.8, 2.8, 361)[:, None]
FIG3_VIA_B = (np.array([[0.3], [2.4]]), np.array([[1.5], [0.3]]))
FIG3_VIA_C = (np.array([[0.3], [2.4], [1.0]]), np.array([[1.5], [0.3], [1.0]]))


def letter_b(n_points: int = N_POINTS, seed: int = SEED):
    """Demonstrations (list of (n_points, 2)) and their stacked (x, y) with a time input."""
    demos = gmrgp.make_letter_b(N_DEMOS, n_points, random_state=seed)
    x, y = gmrgp.stack_demos(demos, DT)
    return demos, x, y


def fit_gmr(x: np.ndarray, y: np.ndarray, n_components: int = N_COMPONENTS, n_demos: int = N_DEMOS,
            paper: bool = True) -> gmrgp.GMR:
    """GMR (time input) of the stacked demonstrations; ``paper``: the former absolute GMM regularisation, else the
    library's default (relative to each feature's variance)."""
    reg = PAPER_INITIAL["GMM reg"] if paper else None
    gmm = gmrgp.GaussianMixture(n_components, max_iter=500, reg=reg).fit(np.hstack([x, y]), n_demos=n_demos)
    return gmrgp.GMR(gmm, 1)


def fit_gp(gmr: gmrgp.GMR, x: np.ndarray, y: np.ndarray, quick: bool = False,
           bounds: dict = PAPER_BOUNDS) -> gmrgp.GMRGP:
    """GMR-based GP by maximum likelihood within ``bounds`` (the paper's, with its initial values; ``{}``: the
    library's data-scaled defaults)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # non-converged MLE of the quick runs
        initial = PAPER_INITIAL["GMR-based GP"] if bounds else {}
        return gmrgp.GMRGP(gmr, **initial).fit(x, y, max_iter=30 if quick else 200, **bounds)


def fit_mogp(x: np.ndarray, y: np.ndarray, n_kernels: int = MOGP_KERNELS, quick: bool = False,
             bounds: dict = PAPER_BOUNDS) -> gmrgp.MOGP:
    """MOGP with ``n_kernels`` latent kernels by maximum likelihood within ``bounds`` (as :func:`fit_gp`)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        initial = PAPER_INITIAL["MOGP"] if bounds else {}
        return gmrgp.MOGP(n_kernels, **initial).fit(x, y, random_state=SEED, max_iter=20 if quick else 300, **bounds)


def fig3_gmr() -> gmrgp.GMR:
    """The GMR of the paper's two-component one-dimensional example (Fig. 3)."""
    gmm = gmrgp.GaussianMixture.from_params(FIG3_WEIGHTS, FIG3_MEANS, FIG3_COVS)
    return gmrgp.GMR(gmm, 1)


@dataclass
class Method:
    """A method before (``prior``) and after (``posterior``) the via-points, with its conditioning time."""

    name: str
    prior: object
    posterior: object
    condition: callable = field(repr=False)  # () -> posterior, for timing
    condition_s: float = 0.0


def fit_methods(x: np.ndarray, y: np.ndarray, t_via: np.ndarray, y_via: np.ndarray, quick: bool = False, *,
                n_components: int = N_COMPONENTS, n_demos: int = N_DEMOS, bounds: dict = PAPER_BOUNDS,
                mogp_kernels: int = MOGP_KERNELS) -> dict[str, Method]:
    """GMR-based GP, GMR (+ via-points step by step), MOGP, ProMP and KMP fitted on the same ``n_demos`` stacked
    demonstrations (GMR and GMR-based GP with ``n_components``; GPs within ``bounds``, see :func:`fit_gp`) and
    conditioned on the same via-points with the same noise. ``quick``: short optimisations, one MOGP kernel."""
    gmr = fit_gmr(x, y, n_components, n_demos, paper=bool(bounds))
    gp = fit_gp(gmr, x, y, quick, bounds)
    mogp = fit_mogp(x, y, 1 if quick else mogp_kernels, quick, bounds)
    promp = gmrgp.ProMP(**PROMP_SETTINGS).fit(x, y)
    kmp = gmrgp.KMP(gmr, x[: x.shape[0] // n_demos], **KMP_SETTINGS)  # the reference: one demonstration's times
    gmr_via = gmrgp.GMRViaPoints(gmr, GMR_VIA_WINDOW)
    methods = {}
    for name, prior in (("GMR-based GP", gp), ("GMR (via-points step by step)", gmr_via), ("MOGP", mogp),
                        ("ProMP", promp), ("KMP", kmp)):
        def cond(prior=prior):
            return prior.condition(t_via, y_via, VIA_NOISE)

        t0 = time.perf_counter()
        post = cond()
        methods[name] = Method(name, prior, post, cond, time.perf_counter() - t0)
    methods["GMR (via-points step by step)"].prior = gmr
    return methods


def ellipse(mean: np.ndarray, cov: np.ndarray, n_sigma: float = 1.0, n: int = 40) -> np.ndarray:
    """Points (n, 2) of the n_sigma ellipse of a 2-D Gaussian."""
    vals, vecs = np.linalg.eigh(cov)
    a = np.linspace(0, 2 * np.pi, n)
    circle = np.stack([np.cos(a), np.sin(a)])
    return mean + (n_sigma * vecs @ (np.sqrt(np.clip(vals, 0, None))[:, None] * circle)).T


def timeit(fn, repeat: int, number: int = 1) -> dict:
    """Median and minimum wall time of ``fn`` in seconds (``number`` calls per sample, after one warm-up)."""
    fn()
    samples = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        samples.append((time.perf_counter() - t0) / number)
    return {"median_s": float(np.median(samples)), "min_s": float(np.min(samples))}
