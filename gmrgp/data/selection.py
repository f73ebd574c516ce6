"""Choosing the number of Gaussian components C of a mixture from data.

Every candidate C is scored; the choice (``rule="minimum"``, the default) is the candidate of the **lowest score**
(ties: the smallest C), or (``rule="knee"``) the smallest C that reaches ``fraction`` (80 %) of the score's decrease
over the candidates: the first C whose score is at most s_first − fraction · (s_first − s_min). The criteria:

- ``"bic"``: the Bayesian information criterion of the mixture fitted to all of X,
  −2 log L + p log N (:meth:`gmrgp.GaussianMixture.bic`; p free parameters, N samples).
- ``"aic"``: Akaike's criterion of the same fit, −2 log L + 2 p.
- ``"cv"``: the held-out deviance over demonstrations, −2 Σ_k log p(demonstration k | mixture fitted to the
  others) (needs ``n_demos >= 2``).

On time-indexed demonstrations successive samples are strongly correlated, so the likelihood of all samples keeps
growing with C faster than BIC's penalty: BIC then tends to the largest candidate (on five synthetic letters B of
200 samples it still falls at C = 12 and goes on to about C = 19; the GMR of its choice follows the demonstrations'
mean well). Leaving whole demonstrations out (``"cv"``) asks instead how well the mixture predicts a new
demonstration; with a few demonstrations that differ in timing it prefers few, broad components (2 to 5 on the same
letters, whose GMR mean is then about as far from the demonstrations' mean as they are from each other), and it
costs ``n_demos`` fits per candidate.

Why time-indexed, DTW-aligned demonstrations push every criterion towards large C: the mixture models the joint
density of (time, outputs), and after alignment every demonstration runs on the reference's clock, so that density
is a thin tube around one curve. Each added component follows the curve more closely and shrinks the components'
covariances, and every one of the n_demos × n_points samples rewards it, while successive samples are nearly copies
of each other (BIC's and AIC's penalties count them as independent). Leaving a demonstration out does not stop it:
the held-out demonstration was warped onto the same clock, so it lies in the same tube, and the timing variation
that would have penalised narrow components was removed by the alignment. On 15 such synthetic reaching motions
(``tests/test_recordings.py``'s data, candidates 2..10) BIC and AIC are lowest at C = 10, the largest, and the
held-out deviance at C = 9. The score's decrease, though, is concentrated in the first few components (there the
knee is C = 6 for BIC and cv, 7 for AIC): ``rule="knee"`` takes the smallest C that reaches 80 % of it, a model
that follows the demonstrations' mean without one component per bend of the noise.

When the choice is the largest candidate a :class:`UserWarning` says so and what to do for the criterion in use.
EM runs up to ``max_iter = 500`` iterations here (:data:`DEFAULT_MAX_ITER`; GaussianMixture's own default is 100): on
the synthetic reaching motions above, 672 EM fits (three data sets, C = 2..15, all data and every left-out fold)
needed at most 294 iterations (median 52; 16 % needed more than 100).
"""

from __future__ import annotations

import warnings
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from .._checks import as_points, choice, integer, real
from .._engine.linalg import IllConditionedError
from ..models.gmm import GaussianMixture

__all__ = ["ComponentSelection", "select_n_components", "DEFAULT_MAX_ITER", "KNEE_FRACTION"]

_CRITERIA = ("bic", "aic", "cv")
_RULES = ("minimum", "knee")
#: EM iterations per fit unless ``max_iter`` is given (see the module notes for the measurement)
DEFAULT_MAX_ITER = 500
#: the knee rule's default fraction of the score's decrease
KNEE_FRACTION = 0.8


@dataclass(frozen=True, repr=False)
class ComponentSelection:
    """The choice of the number of components and the scores of every candidate.

    Attributes
    ----------
    n_components : int
        The chosen C (by ``rule``).
    criterion : str
        "bic", "aic" or "cv".
    candidates : ndarray of int, shape (n_candidates,)
        The candidates, increasing.
    scores : ndarray, shape (n_candidates,)
        The criterion of every candidate (lower is better; inf when its fit failed numerically).
    log_likelihood : ndarray, shape (n_candidates,)
        The total log-likelihood entering the score: on X for "bic"/"aic", held out for "cv".
    n_parameters : ndarray of int, shape (n_candidates,)
        Free parameters of a mixture with that many components.
    converged : ndarray of bool, shape (n_candidates,)
        Whether every EM run of the candidate converged.
    model : GaussianMixture
        The mixture of the chosen C fitted to all of X.
    on_boundary : bool
        Whether the choice is the largest candidate (the score may still fall beyond the range).
    rule : str
        "minimum" (the lowest score) or "knee" (the smallest C reaching ``fraction`` of the decrease).
    fraction : float
        The knee rule's fraction (unused by "minimum").
    """

    n_components: int
    criterion: str
    candidates: np.ndarray
    scores: np.ndarray
    log_likelihood: np.ndarray
    n_parameters: np.ndarray
    converged: np.ndarray
    model: GaussianMixture
    on_boundary: bool
    rule: str = "minimum"
    fraction: float = KNEE_FRACTION

    def __repr__(self) -> str:
        rule = "lowest score" if self.rule == "minimum" else f"knee at {self.fraction:.0%} of the decrease"
        return (f"ComponentSelection(C = {self.n_components} by {self.criterion} ({rule}) of candidates "
                f"{self.candidates[0]}..{self.candidates[-1]}, {int(self.converged.sum())}/{self.converged.size} "
                f"converged{', on the boundary' if self.on_boundary else ''})")

    def rows(self) -> list[dict]:
        """The table of scores: one dict per candidate (``n_components``, ``score``, ``log_likelihood``,
        ``n_parameters``, ``converged``, ``chosen``)."""
        return [
            {"n_components": int(c), "score": float(s), "log_likelihood": float(ll), "n_parameters": int(p),
             "converged": bool(ok), "chosen": int(c) == self.n_components}
            for c, s, ll, p, ok in zip(self.candidates, self.scores, self.log_likelihood, self.n_parameters,
                                       self.converged)
        ]


def _candidates(candidates) -> np.ndarray:
    if isinstance(candidates, (str, bytes)) or not isinstance(candidates, Iterable):
        raise TypeError(f"candidates must be an iterable of integers (e.g. range(2, 13)), got "
                        f"{type(candidates).__name__}")
    values = [integer(c, "candidates", 1) for c in candidates]
    if not values:
        raise ValueError("candidates is empty: give at least one number of components")
    if len(set(values)) != len(values):
        raise ValueError(f"candidates has repeated values: {values}")
    return np.array(sorted(values), dtype=int)


def _fit(X: np.ndarray, c: int, n_demos: int | None, init: str, n_init: int, rng: np.random.Generator,
         gmm_kwargs: dict) -> tuple[GaussianMixture, bool]:
    """The best of ``n_init`` EM runs (k-bins is deterministic: one run), and whether all converged."""
    best, best_ll, all_converged = None, -np.inf, True
    for _ in range(1 if init == "kbins" else n_init):
        gmm = GaussianMixture(c, init=init, random_state=int(rng.integers(2**31)), **gmm_kwargs)
        with warnings.catch_warnings():  # non-convergence is recorded in the table instead
            warnings.simplefilter("ignore", RuntimeWarning)
            gmm.fit(X, n_demos=n_demos)
        all_converged &= bool(gmm.converged_)
        ll = float(gmm.score_samples(X).sum())
        if ll > best_ll:
            best, best_ll = gmm, ll
    return best, all_converged


def _checked_options(x: np.ndarray, cands: np.ndarray, n_demos, criterion, init, n_init) -> tuple[int | None, str, int]:
    """The checked ``n_demos``, ``init`` (its default filled in) and ``n_init`` of :func:`select_n_components`."""
    if not isinstance(criterion, str):
        raise TypeError(f"criterion must be a str, got {type(criterion).__name__}")
    if criterion not in _CRITERIA:
        raise ValueError(f"criterion must be one of {_CRITERIA}, got {criterion!r}")
    if n_demos is not None:
        n_demos = integer(n_demos, "n_demos", 1)
        if x.shape[0] % n_demos:
            raise ValueError(f"X has {x.shape[0]} samples, which does not split into n_demos={n_demos} "
                             "demonstrations of equal length (resample them with gmrgp.resample_demos)")
    init = ("kbins" if n_demos is not None else "kmeans") if init is None else init
    if init not in ("kbins", "kmeans"):
        raise ValueError(f"init must be 'kbins' or 'kmeans', got {init!r}")
    n_init = integer(n_init, "n_init", 1)
    if criterion == "cv" and (n_demos is None or n_demos < 2):
        raise ValueError("criterion='cv' leaves demonstrations out: give n_demos >= 2")
    n_per_fit = x.shape[0] // (n_demos or 1) if init == "kbins" else x.shape[0]
    if criterion == "cv" and init == "kmeans":
        n_per_fit = x.shape[0] - x.shape[0] // n_demos
    if cands[-1] > n_per_fit:
        what = "samples per demonstration" if init == "kbins" else "samples in a fit"
        raise ValueError(f"candidates go up to {cands[-1]} components, more than the {n_per_fit} {what}")
    return n_demos, init, n_init


def _held_out(x: np.ndarray, c: int, n_demos: int, init: str, n_init: int, rng: np.random.Generator,
              gmm_kwargs: dict) -> tuple[float, bool, int]:
    """Leave-one-demonstration-out: the held-out log-likelihood Σ_k log p(demonstration k | the others' fit),
    whether every fit converged, and the mixture's number of free parameters."""
    folds = np.arange(x.shape[0]) // (x.shape[0] // n_demos)
    held, ok_all = 0.0, True
    for fold in range(n_demos):
        train = folds != fold
        gmm, ok = _fit(x[train], c, n_demos - 1, init, n_init, rng, gmm_kwargs)
        held += float(gmm.score_samples(x[~train]).sum())
        ok_all &= ok
    return held, ok_all, gmm.n_parameters()


def _score_candidates(x: np.ndarray, cands: np.ndarray, criterion: str, n_demos: int | None, init: str, n_init: int,
                      rng: np.random.Generator, gmm_kwargs: dict):
    """The score, log-likelihood, number of parameters and convergence of every candidate (inf, -inf, 0 and False
    when its fit failed numerically), and the mixtures fitted to all of x (by C; none for "cv")."""
    scores = np.full(cands.size, np.inf)
    loglik = np.full(cands.size, -np.inf)
    n_params = np.zeros(cands.size, dtype=int)
    converged = np.zeros(cands.size, dtype=bool)
    fits: dict[int, GaussianMixture] = {}
    for k, c in enumerate(cands):
        try:
            if criterion == "cv":
                loglik[k], converged[k], n_params[k] = _held_out(x, int(c), n_demos, init, n_init, rng, gmm_kwargs)
                scores[k] = -2.0 * loglik[k]
            else:
                gmm, converged[k] = _fit(x, int(c), n_demos, init, n_init, rng, gmm_kwargs)
                fits[int(c)] = gmm
                loglik[k] = float(gmm.score_samples(x).sum())
                n_params[k] = gmm.n_parameters()
                scores[k] = gmm.bic(x) if criterion == "bic" else -2.0 * loglik[k] + 2.0 * n_params[k]
        except (IllConditionedError, np.linalg.LinAlgError):
            continue  # the table keeps inf for this candidate
    return scores, loglik, n_params, converged, fits


def _warn_choice(on_boundary: bool, converged: bool, criterion: str, rule: str, fraction: float, chosen: int,
                 max_iter: int) -> None:
    """The warnings of a choice: on the largest candidate, or a chosen fit that did not converge (at the caller of
    :func:`select_n_components`)."""
    if on_boundary:
        warnings.warn(_boundary_message(criterion, rule, fraction, chosen), UserWarning, stacklevel=3)
    if not converged:
        warnings.warn(f"EM did not converge for the chosen C = {chosen} in max_iter={max_iter} iterations: raise "
                      "max_iter (or tol)", UserWarning, stacklevel=3)


def select_n_components(
    X: ArrayLike,
    candidates: Iterable[int] = range(2, 13),
    n_demos: int | None = None,
    criterion: str = "bic",
    *,
    rule: str = "minimum",
    fraction: float = KNEE_FRACTION,
    init: str | None = None,
    n_init: int = 1,
    random_state=None,
    **gmm_kwargs,
) -> ComponentSelection:
    """Choose the number of Gaussian components for X by BIC, AIC or cross-validation over demonstrations.

    The rule is in the module notes: every candidate is fitted (:class:`gmrgp.GaussianMixture`) and scored, and
    the candidate of the lowest score is chosen (``rule="minimum"``), or the smallest that reaches ``fraction`` of
    the score's decrease over the candidates (``rule="knee"``; recommended on time-indexed demonstrations, on which
    every criterion keeps falling, see the module notes).

    Parameters
    ----------
    X : array-like, shape (n_samples, n_features)
        The joint data z = [x, y], e.g. ``np.hstack(gmrgp.stack_demos(demos))``: with ``n_demos``,
        equal-length demonstrations stacked one after the other.
    candidates : iterable of int
        Numbers of components to try.
    n_demos : int, optional
        Number of demonstrations in X (k-bins initialisation; needed by "cv").
    criterion : {"bic", "aic", "cv"}
    rule : {"minimum", "knee"}
        How the scores choose C.
    fraction : float, default 0.8
        The knee rule: the fraction of the decrease (s_first − s_min) the chosen C reaches, in (0, 1].
    init : {"kbins", "kmeans"}, optional
        Initialisation of EM (default: "kbins" when ``n_demos`` is given, else "kmeans").
    n_init : int
        k-means: EM runs per fit from different seeds; the one of the highest likelihood is kept.
    random_state : int, numpy Generator or None
        Seeds of the k-means runs.
    **gmm_kwargs
        Further arguments of :class:`gmrgp.GaussianMixture` (``reg``, ``tol``, ``max_iter``, ...); ``max_iter``
        defaults to :data:`DEFAULT_MAX_ITER` (500) here.

    Returns
    -------
    ComponentSelection

    Warns
    -----
    UserWarning
        When the choice is the largest candidate (with what to do for the criterion and rule in use), or when the
        chosen fit did not converge.
    """
    x = as_points(X, "X")
    cands = _candidates(candidates)
    n_demos, init, n_init = _checked_options(x, cands, n_demos, criterion, init, n_init)
    choice(rule, "rule", _RULES)
    fraction = real(fraction, "fraction", low=0.0, high=1.0, low_open=True)
    gmm_kwargs.setdefault("max_iter", DEFAULT_MAX_ITER)
    rng = np.random.default_rng(random_state)

    scores, loglik, n_params, converged, fits = _score_candidates(x, cands, criterion, n_demos, init, n_init, rng,
                                                                  gmm_kwargs)
    if not np.isfinite(scores).any():
        raise IllConditionedError(f"no candidate of {cands.tolist()} could be fitted: raise reg, or give fewer "
                                  "components")
    best = _choice(scores, rule, fraction)
    chosen = int(cands[best])
    model = fits.get(chosen)
    if model is None:
        model, ok = _fit(x, chosen, n_demos, init, n_init, rng, gmm_kwargs)
        if not ok:
            converged[best] = False
    on_boundary = cands.size > 1 and best == cands.size - 1
    _warn_choice(on_boundary, bool(converged[best]), criterion, rule, fraction, chosen, gmm_kwargs["max_iter"])
    return ComponentSelection(n_components=chosen, criterion=criterion, candidates=cands, scores=scores,
                              log_likelihood=loglik, n_parameters=n_params, converged=converged, model=model,
                              on_boundary=bool(on_boundary), rule=rule, fraction=fraction)


def _choice(scores: np.ndarray, rule: str, fraction: float) -> int:
    """Index of the chosen candidate: the first minimum, or the first finite score reaching ``fraction`` of the
    decrease from the first finite score to the minimum (the knee rule)."""
    best = int(np.argmin(scores))  # the first minimum: the smallest C on ties
    if rule == "minimum":
        return best
    finite = np.isfinite(scores)
    first = scores[finite][0]
    target = first - fraction * (first - scores[best])
    return int(np.flatnonzero(finite & (scores <= target))[0])


def _boundary_message(criterion: str, rule: str, fraction: float, chosen: int) -> str:
    """What a choice on the largest candidate means, and what to do, for the criterion and rule in use."""
    if rule == "knee":
        return (f"the knee of the {criterion} scores ({fraction:.0%} of their decrease) is the largest candidate, "
                f"C = {chosen}: the score still falls steeply there; widen candidates")
    advice = ("widen candidates, or take rule='knee' (the smallest C reaching 80 % of the score's decrease): on "
              "time-indexed, DTW-aligned demonstrations every criterion keeps falling (gmrgp.selection's notes)")
    if criterion == "cv":
        return (f"the held-out (cv) deviance is lowest at the largest candidate, C = {chosen}: it may keep falling "
                f"beyond the range; {advice}")
    return (f"the {criterion} score is lowest at the largest candidate, C = {chosen}: it may keep falling beyond the "
            f"range; {advice}, or criterion='cv' (leave one demonstration out)")
