"""A model chosen for what it is used for: adapting to new via-points (leave one demonstration out).

:func:`select_model` scores every candidate by leave-one-demonstration-out conditioning: for each demonstration in
turn, the candidate is fitted to the others, conditioned on via-points taken from the held-out one (by default at
its start, middle and end) and scored on the held-out trajectory by

- the root-mean-square error of the posterior mean, RMSE = (mean over samples of ‖y_t − ŷ_t‖²)^½, and
- the mean log predictive density of the held-out samples, mean over t of log N(y_t | ŷ_t, Σ_t + Σ_ε), each sample
  on its own (the marginals, not the joint density of the trajectory).

The candidate with the lowest mean RMSE over the folds (``criterion="rmse"``), or the highest mean log density
(``criterion="log_density"``), is chosen and fitted to all the demonstrations.

A candidate (:class:`ModelCandidate`) of the GMR-based GP is the number of components, the kernel family
(Matérn 1/2, 3/2, 5/2 or RBF), the noise model: ``"per-output"`` (one maximum-likelihood variance per output,
:meth:`gmrgp.GMRGP.fit`) or ``"shared"`` (one variance for every output: the geometric mean of the per-output
maximum-likelihood variances, with the lengthscales fitted again at it; an approximation of the tied
maximum-likelihood fit, which the engine does not have), and a factor on the maximum-likelihood lengthscales
(``lengthscale_factor``, 1 by default): a hyperparameter chosen by the conditioning score itself rather than by the
likelihood of the demonstrations. Every candidate is the paper's model: the GMR mean, the kernel
Σ_ℓ h_ℓ h_ℓ' Σ̂_ℓ k_ℓ, conditioned on the via-points only. ``options`` carries what other families need
(e.g. a pose model's ``isotropic_noise``); a family other than the GMR-based GP is fitted by the ``fitter``
given to :func:`select_model`.

Cost: one fit per candidate and fold (candidates that differ only in their lengthscale factor count once), plus
one on all the demonstrations. What is exact to share is shared: the
mixture of a fold and a number of components is fitted once and used by every kernel and noise model (EM does not
depend on them), the per-output fit of a kernel is the warm start of its shared-noise fit, and the candidates that
differ only in their lengthscale factor share one maximum-likelihood fit per fold (a factor costs a conditioning
and a prediction, no fit). With joblib installed, ``n_jobs`` runs the folds in parallel processes (joblib is
optional: without it the folds run in turn). A scaled candidate's model is built from the fit's values, so it has
no ``fit_result_`` of its own.
"""

from __future__ import annotations

import inspect
import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import ArrayLike

from .._checks import choice, demo_list, integer, real
from .._engine.dense import BoundWarning
from ..models.gmm import GaussianMixture
from ..models.gmr import GMR
from ..models.gp import GMRGP
from .demos import stack_demos, time_input

__all__ = ["select_model", "ModelCandidate", "ModelSelection", "KERNEL_FAMILIES", "NOISE_MODELS",
           "N_COMPONENTS", "LENGTHSCALE_FACTORS", "heldout_scores", "fit_candidate", "scaled_candidate", "via_indices"]

#: the kernel families of the GMR-based GP a candidate may have
KERNEL_FAMILIES = ("matern12", "matern32", "matern52", "rbf")
#: the noise models of a candidate ("isotropic" / "per-axis" are the pose models', fitted by their own fitter)
NOISE_MODELS = ("per-output", "shared", "isotropic", "per-axis")
#: the default numbers of components of :func:`select_model`
N_COMPONENTS = (4, 6, 8, 10, 12)
#: the default factors on the maximum-likelihood lengthscales (every factor shares its candidate's one fit per fold)
LENGTHSCALE_FACTORS = (0.5, 1.0, 4.0)
#: the default via-points: fractions of the held-out demonstration's samples (its start, middle and end)
VIA_FRACTIONS = (0.0, 0.5, 1.0)


@dataclass(frozen=True)
class ModelCandidate:
    """One model to score: the number of components, the kernel family, the noise model and the lengthscale factor.

    Attributes
    ----------
    n_components : int
    kernel : str
        One of :data:`KERNEL_FAMILIES`.
    noise : str
        "per-output" or "shared" (the GMR-based GP); "isotropic" or "per-axis" for a pose model's fitter.
    options : tuple of (str, value) pairs
        Further keywords for a custom ``fitter`` (e.g. ``(("isotropic_noise", False),)``); sorted, hashable.
    lengthscale_factor : float
        The model's lengthscales are the maximum-likelihood ones times this (> 0; 1: as fitted). The kernel stays
        the paper's; only the range of its correlations within a component changes.
    """

    n_components: int
    kernel: str = "matern52"
    noise: str = "per-output"
    options: tuple = field(default=())
    lengthscale_factor: float = 1.0

    def __post_init__(self):
        integer(self.n_components, "n_components", minimum=1)
        choice(self.kernel, "kernel", KERNEL_FAMILIES)
        choice(self.noise, "noise", NOISE_MODELS)
        if not isinstance(self.options, tuple):
            raise TypeError(f"options must be a tuple of (name, value) pairs, got {type(self.options).__name__}")
        object.__setattr__(self, "lengthscale_factor",
                           real(self.lengthscale_factor, "lengthscale_factor", low=0.0, low_open=True))

    @property
    def fitted_part(self) -> ModelCandidate:
        """The candidate whose maximum-likelihood fit this one scales: the same with ``lengthscale_factor=1``."""
        return replace(self, lengthscale_factor=1.0)

    def label(self) -> str:
        extra = "".join(f", {k}={v!r}" for k, v in self.options)
        scaled = "" if self.lengthscale_factor == 1.0 else f", lengthscales × {self.lengthscale_factor:g}"
        return f"C={self.n_components}, {self.kernel}, {self.noise} noise{scaled}{extra}"


@dataclass(frozen=True)
class ModelSelection:
    """The scores of every candidate and the chosen one, fitted to all the demonstrations.

    Attributes
    ----------
    candidates : tuple of ModelCandidate
    rmse : ndarray, shape (n_candidates, n_demos)
        RMSE of the conditioned posterior mean on each held-out demonstration (inf when the fit failed).
    log_density : ndarray, shape (n_candidates, n_demos)
        Mean log predictive density of each held-out demonstration's samples (−inf when the fit failed).
    predictions : ndarray, shape (n_candidates, n_demos, n_points, n_outputs)
        The conditioned posterior mean on each held-out demonstration (NaN when the fit failed): the scores can be
        recomputed from it.
    criterion : str
        "rmse" (lowest mean RMSE) or "log_density" (highest mean log density).
    best_index : int
    best : ModelCandidate
    model : object
        The best candidate fitted to all the demonstrations (a :class:`gmrgp.GMRGP` with the default fitter).
    via_fractions : tuple of float
        Where the via-points were taken, as fractions of each held-out demonstration's samples.
    via_variance : float or None
        Their variance (None: each model's own default noise).
    n_fits : int
        Model fits done (distinct fitted parts × folds, plus the final one: the factors share their fits).
    seconds : float
        Wall time of the selection.
    """

    candidates: tuple
    rmse: np.ndarray
    log_density: np.ndarray
    predictions: np.ndarray
    criterion: str
    best_index: int
    best: ModelCandidate
    model: object
    via_fractions: tuple
    via_variance: float | None
    n_fits: int
    seconds: float

    @property
    def scores(self) -> np.ndarray:
        """The criterion of every candidate, lower is better (mean RMSE, or minus the mean log density)."""
        return _scores(self.rmse, self.log_density, self.criterion)

    def rows(self) -> list[dict]:
        """The table of scores: one dict per candidate (``n_components``, ``kernel``, ``noise``, ``options``,
        ``lengthscale_factor``, ``rmse_mean``, ``rmse_median``, ``log_density_mean``, ``chosen``)."""
        return [{"n_components": c.n_components, "kernel": c.kernel, "noise": c.noise, "options": dict(c.options),
                 "lengthscale_factor": c.lengthscale_factor, "rmse_mean": float(np.mean(r)),
                 "rmse_median": float(np.median(r)),
                 "log_density_mean": float(np.mean(ld)), "chosen": i == self.best_index}
                for i, (c, r, ld) in enumerate(zip(self.candidates, self.rmse, self.log_density))]

    def __repr__(self) -> str:
        return (f"ModelSelection({self.best.label()} by {self.criterion} of {len(self.candidates)} candidates, "
                f"{self.rmse.shape[1]} folds, {self.n_fits} fits in {self.seconds:.1f} s)")


def _scores(rmse: np.ndarray, log_density: np.ndarray, criterion: str) -> np.ndarray:
    if criterion == "rmse":
        return rmse.mean(axis=1)
    return -log_density.mean(axis=1)


def heldout_scores(model, x: np.ndarray, y: np.ndarray) -> tuple[float, float, np.ndarray]:
    """RMSE and mean log predictive density of a model's marginals at x against y (n, D), and the model's mean at x.

    The density includes the observation noise when ``predict`` takes ``include_noise`` (GMRGP, MOGP, ProMP), else
    it is the posterior's own (KMP, GMRViaPoints).
    """
    if "include_noise" in inspect.signature(model.predict).parameters:
        mean, cov = model.predict(x, include_noise=True)
    else:  # a model without an observation noise
        mean, cov = model.predict(x)
    err = y - mean
    rmse = float(np.sqrt(np.mean(np.sum(err * err, axis=1))))
    chol = np.linalg.cholesky(cov)  # (n, D, D)
    z = np.linalg.solve(chol, err[:, :, None])[:, :, 0]
    logdet = 2.0 * np.log(np.diagonal(chol, axis1=1, axis2=2)).sum(axis=1)
    d = y.shape[1]
    logpdf = -0.5 * (np.sum(z * z, axis=1) + logdet + d * np.log(2.0 * np.pi))
    return rmse, float(np.mean(logpdf)), mean


def _gmr(demos: list[np.ndarray], dt: float, n_components: int, gmm_options: Mapping) -> GMR:
    x, y = stack_demos(demos, dt=dt)
    gmm = GaussianMixture(n_components, **dict(gmm_options)).fit(np.hstack([x, y]), n_demos=len(demos))
    return GMR(gmm, 1)


def fit_candidate(candidate: ModelCandidate, demos: Sequence[ArrayLike], dt: float, *,
                  gmm_options: Mapping | None = None, fit_options: Mapping | None = None,
                  gmr: GMR | None = None) -> GMRGP:
    """The GMR-based GP of a candidate fitted to the demonstrations (``gmr``: its mixture, when already fitted).

    Parameters
    ----------
    candidate : ModelCandidate
        With ``noise`` "per-output" or "shared".
    demos : sequence of array-like, each shape (n_points, n_outputs)
    dt : float
    gmm_options, fit_options : mapping, optional
        Keywords of :class:`gmrgp.GaussianMixture` and of :meth:`gmrgp.GMRGP.fit`.
    gmr : GMR, optional
        The mixture's regression of these demonstrations with ``candidate.n_components`` (fitted when None).
    """
    if not isinstance(candidate, ModelCandidate):
        raise TypeError(f"candidate must be a ModelCandidate, got {type(candidate).__name__}")
    if candidate.noise not in ("per-output", "shared"):
        raise ValueError(f"candidate.noise {candidate.noise!r} is a pose model's: give select_model a fitter for it")
    demos = demo_list(demos)
    if gmr is None:
        gmr = _gmr(demos, dt, candidate.n_components, gmm_options or {})
    x, y = stack_demos(demos, dt=dt)
    fit_options = dict(fit_options or {})
    gp = GMRGP(gmr, kernels=candidate.kernel, **dict(candidate.options)).fit(x, y, **fit_options)
    if candidate.noise == "shared":  # one variance for all outputs, the lengthscales fitted again at it
        shared = float(np.exp(np.mean(np.log(gp.noise_variance_))))
        fit_options["noise_bounds"] = (shared, shared)
        gp = GMRGP(gmr, lengthscales=gp.lengthscales_, noise_variance=shared,
                   kernels=candidate.kernel, **dict(candidate.options)).fit(x, y, **fit_options)
    return scaled_candidate(gp, candidate)


def scaled_candidate(gp: GMRGP, candidate: ModelCandidate) -> GMRGP:
    """The model of ``candidate`` from the maximum-likelihood fit ``gp`` of its :attr:`ModelCandidate.fitted_part`:
    the lengthscales × ``candidate.lengthscale_factor``, the noise as fitted (``gp`` itself at factor 1)."""
    if candidate.lengthscale_factor == 1.0:
        return gp
    return GMRGP(gp.gmr, lengthscales=gp.lengthscales_ * candidate.lengthscale_factor,
                 noise_variance=gp.noise_variance_, kernels=candidate.kernel, **dict(candidate.options))


def via_indices(n_points: int, fractions: Sequence[float]) -> np.ndarray:
    """The samples nearest to fraction × (n − 1), halves up (0.5 → sample n // 2)."""
    return np.unique(np.floor(np.asarray(fractions) * (n_points - 1) + 0.5).astype(int))


def _fold(k: int, demos: list[np.ndarray], dt: float, candidates: tuple, via_fractions: tuple,
          via_variance: float | None, fitter: Callable | None, scorer: Callable, gmm_options: Mapping,
          fit_options: Mapping) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The scores of every candidate on held-out demonstration k (mixtures shared across kernels and noises)."""
    train = [d for i, d in enumerate(demos) if i != k]
    test = demos[k]
    x_test = time_input(test.shape[0], dt)
    via = via_indices(test.shape[0], via_fractions)
    rmse = np.full(len(candidates), np.inf)
    logd = np.full(len(candidates), -np.inf)
    means = np.full((len(candidates),) + test.shape, np.nan)
    mixtures: dict[int, GMR] = {}
    fits: dict[ModelCandidate, GMRGP] = {}  # one maximum-likelihood fit per fitted part, for every factor
    for i, cand in enumerate(candidates):  # loop over candidates (short axis)
        try:
            with warnings.catch_warnings():  # a fold's fit on a bound or not converged is scored as it is
                warnings.simplefilter("ignore", BoundWarning)
                warnings.simplefilter("ignore", RuntimeWarning)
                if fitter is not None:
                    model = fitter(train, dt, cand)
                else:
                    if cand.n_components not in mixtures:
                        mixtures[cand.n_components] = _gmr(train, dt, cand.n_components, gmm_options)
                    base = cand.fitted_part
                    if base not in fits:  # a failed fit is remembered: its factors are never chosen
                        fits[base] = None
                        fits[base] = fit_candidate(base, train, dt, fit_options=fit_options,
                                                   gmr=mixtures[cand.n_components])
                    if fits[base] is None:
                        continue
                    model = scaled_candidate(fits[base], cand)
                post = model.condition(x_test[via], test[via], via_variance=via_variance)
                rmse[i], logd[i], means[i] = scorer(post, x_test, test)
        except (ValueError, np.linalg.LinAlgError):  # a degenerate fit (e.g. too many components): never chosen
            continue
    return rmse, logd, means


def _checked_folds(demos, dt, via_fractions, via_variance) -> tuple[list, float, tuple, float | None]:
    """The demonstrations (at least 3, of one shape), dt, the via-point fractions and variance of
    :func:`select_model`, checked."""
    dt = real(dt, "dt", low=0.0, low_open=True)
    demos = demo_list(demos)
    if len(demos) < 3:
        raise ValueError(f"demos must hold at least 3 demonstrations (one is held out in turn), got {len(demos)}")
    if len({d.shape for d in demos}) != 1:
        raise ValueError("demos must have equal lengths and outputs; resample them first with resample_demos")
    fractions = tuple(real(f, "via_fractions", low=0.0, high=1.0) for f in via_fractions)
    if not fractions:
        raise ValueError("via_fractions must hold at least one fraction")
    if via_variance is not None:
        via_variance = real(via_variance, "via_variance", low=0.0)
    return demos, dt, fractions, via_variance


def _candidate_list(candidates, n_components, kernels, noise, lengthscale_factors) -> tuple[ModelCandidate, ...]:
    """The candidates of :func:`select_model`: those given, checked, or every combination of the grid."""
    if candidates is None:
        for kern in kernels:
            choice(kern, "kernels", KERNEL_FAMILIES)
        factors = [real(f, "lengthscale_factors", low=0.0, low_open=True) for f in lengthscale_factors]
        cands = tuple(ModelCandidate(int(c), k, nz, lengthscale_factor=f)
                      for c in n_components for k in kernels for nz in noise for f in factors)
    else:
        cands = tuple(candidates)
        for c in cands:
            if not isinstance(c, ModelCandidate):
                raise TypeError(f"candidates must hold ModelCandidate, got {type(c).__name__}")
    if not cands:
        raise ValueError("no candidates to score")
    if len(set(cands)) < len(cands):
        raise ValueError("candidates must be distinct")
    return cands


def _order_key(candidate: ModelCandidate) -> tuple:
    """A total order of candidates that does not depend on the order they were given in (for ties)."""
    return (candidate.n_components, candidate.kernel, candidate.noise, candidate.lengthscale_factor,
            repr(candidate.options))


def _best(scores: np.ndarray, cands: tuple) -> int:
    """The lowest score's candidate; a tie goes to the same candidate whatever the order given."""
    tied = np.flatnonzero(scores == scores.min())
    return int(min(tied, key=lambda i: _order_key(cands[i])))


def _n_fits(cands: tuple, n_demos: int, fitter: Callable | None) -> int:
    """Model fits of a selection: one per fitted part (every candidate with a custom fitter) and fold, plus the
    final one."""
    n_fitted = len(cands) if fitter is not None else len({c.fitted_part for c in cands})
    return n_fitted * n_demos + 1


def _run_folds(args: tuple, n_demos: int, n_jobs: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`_fold` of every held-out demonstration, in ``n_jobs`` processes (joblib, when installed) or in turn:
    the RMSE and log density (n_candidates, n_demos) and the means (n_candidates, n_demos, n_points, D)."""
    folds = None
    if n_jobs > 1:
        try:
            import joblib
        except ImportError:
            joblib = None
        if joblib is not None:
            folds = joblib.Parallel(n_jobs=n_jobs)(joblib.delayed(_fold)(k, *args) for k in range(n_demos))
    if folds is None:
        folds = [_fold(k, *args) for k in range(n_demos)]
    return (np.column_stack([f[0] for f in folds]), np.column_stack([f[1] for f in folds]),
            np.stack([f[2] for f in folds], axis=1))


def _fit_chosen(candidate: ModelCandidate, demos: list, dt: float, fitter: Callable | None, gmm_options, fit_options):
    """The chosen candidate fitted to all the demonstrations (its bounds already judged on the folds)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", BoundWarning)
        if fitter is not None:
            return fitter(demos, dt, candidate)
        return fit_candidate(candidate, demos, dt, gmm_options=gmm_options, fit_options=fit_options)


def select_model(
    demos: Sequence[ArrayLike],
    dt: float = 0.01,
    *,
    n_components: Sequence[int] = N_COMPONENTS,
    kernels: Sequence[str] = ("matern52",),
    noise: Sequence[str] = ("per-output",),
    lengthscale_factors: Sequence[float] = LENGTHSCALE_FACTORS,
    candidates: Sequence[ModelCandidate] | None = None,
    criterion: str = "rmse",
    via_fractions: Sequence[float] = VIA_FRACTIONS,
    via_variance: float | None = None,
    fitter: Callable | None = None,
    scorer: Callable = heldout_scores,
    gmm_options: Mapping | None = None,
    fit_options: Mapping | None = None,
    n_jobs: int = 1,
) -> ModelSelection:
    """Choose the model that adapts best to new via-points, by leave-one-demonstration-out conditioning.

    Parameters
    ----------
    demos : sequence of array-like, each shape (n_points, n_outputs)
        At least 3 demonstrations of equal length (resample them first: :func:`gmrgp.resample_demos`).
    dt : float
        Sampling period (sample i, from 1, at i · dt).
    n_components, kernels, noise, lengthscale_factors : sequences
        The grid of candidates (every combination), used when ``candidates`` is None. The defaults, for a quick
        start: C in :data:`N_COMPONENTS` with the Matérn 5/2 kernel, per-output noise and the maximum-likelihood
        lengthscales × each of :data:`LENGTHSCALE_FACTORS`; ``kernels=KERNEL_FAMILIES`` adds Matérn 1/2, 3/2 and
        RBF (4 × the fits). A factor costs no fit (above).
    candidates : sequence of ModelCandidate, optional
        The candidates, instead of the grid.
    criterion : {'rmse', 'log_density'}
        The lowest mean RMSE over the folds (default), or the highest mean log predictive density.
    via_fractions : sequence of float in [0, 1]
        Where the via-points are taken in each held-out demonstration, as fractions of its samples (default its
        start, middle and end).
    via_variance : float, optional
        Their variance; None: each model's own default (the fitted noise).
    fitter : callable, optional
        ``fitter(train_demos, dt, candidate) -> model`` with ``condition`` and ``predict``: for other families
        (e.g. pose models with ``noise="isotropic"`` / ``"per-axis"``). None: the GMR-based GP (:func:`fit_candidate`).
    scorer : callable
        ``scorer(posterior, x, y) -> (error, log_density, mean)`` of a held-out demonstration y at its inputs x:
        :func:`heldout_scores` by default (Euclidean RMSE; a pose model needs its own, e.g. with geodesic errors).
    gmm_options, fit_options : mapping, optional
        Keywords of :class:`gmrgp.GaussianMixture` and of :meth:`gmrgp.GMRGP.fit` (default fitter only).
    n_jobs : int
        Parallel processes for the folds (joblib, when installed; 1: in turn).

    Returns
    -------
    ModelSelection
        The scores table, the chosen candidate and the chosen model fitted to all the demonstrations.

    Notes
    -----
    Cost: (n_fitted × n_demos + 1) model fits, n_fitted the candidates with distinct (C, kernel, noise, options)
    (every candidate with a custom ``fitter``); the mixtures are fitted once per fold and number of components.
    On 7 LASA demonstrations of 100 samples in 2-D the default grid is 36 fits and 105 conditionings
    (docs/heldout.md gives the measured time).
    """
    t_start = time.perf_counter()
    demos, dt, fractions, via_variance = _checked_folds(demos, dt, via_fractions, via_variance)
    criterion = choice(criterion, "criterion", ("rmse", "log_density"))
    n_jobs = integer(n_jobs, "n_jobs", minimum=1)
    cands = _candidate_list(candidates, n_components, kernels, noise, lengthscale_factors)
    if not callable(scorer):
        raise TypeError(f"scorer must be callable, got {type(scorer).__name__}")
    args = (demos, dt, cands, fractions, via_variance, fitter, scorer, dict(gmm_options or {}),
            dict(fit_options or {}))
    rmse, logd, means = _run_folds(args, len(demos), n_jobs)
    scores = _scores(rmse, logd, criterion)
    if not np.isfinite(scores).any():
        raise ValueError("every candidate failed on some fold: give fewer components or other kernels")
    best = _best(scores, cands)
    model = _fit_chosen(cands[best], demos, dt, fitter, gmm_options, fit_options)
    return ModelSelection(cands, rmse, logd, means, criterion, best, cands[best], model, fractions, via_variance,
                          _n_fits(cands, len(demos), fitter), time.perf_counter() - t_start)
