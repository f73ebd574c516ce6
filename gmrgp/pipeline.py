"""Demonstrations in, a fitted model out, in one call: the learners a task (or a cluster worker) is given.

Each function takes the demonstrations (a sequence of equal-length arrays (n_points, n_outputs), sampled every
``dt`` seconds from ``dt``), stacks them with a time input (:func:`gmrgp.stack_demos`) and returns the fitted model.
Bound with :func:`functools.partial` they are picklable learners that refer only to this installed package (a
parallel worker unpickles them with gmrgp installed and nothing else), e.g.::

    learners = {"prior": partial(fit_gmr, n_components=4),
                "gp": partial(fit_gmrgp, n_components=4, fit_options={"max_iter": 100})}

:func:`fit_summary` reduces a fitted GP to plain numbers (what crosses a process boundary).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike

from .baselines.mogp import MOGP
from .data.demos import stack_demos
from .frames.tp import TaskFrames, TaskParameterizedGMM, TaskParameterizedGMRGP
from .models.gmm import GaussianMixture
from .models.gmr import GMR
from .models.gp import GMRGP

__all__ = ["fit_gmr", "fit_gmrgp", "fit_mogp", "fit_task_gmrgp", "fit_summary"]


def fit_gmr(demos: Sequence[ArrayLike], dt: float, n_components: int, *,
            gmm_options: Mapping | None = None) -> GMR:
    """GMM on z = [t, y] (EM, ``n_demos`` for its time-based initialisation) and its GMR of y given t.

    Parameters
    ----------
    demos : sequence of array-like, each shape (n_points, n_outputs)
    dt : float
        Sampling period, s (sample i, from 1, at i · dt).
    n_components : int
    gmm_options : mapping, optional
        Keywords of :class:`gmrgp.GaussianMixture` (``max_iter``, ``reg``, ...).
    """
    x, y = stack_demos(demos, dt=dt)
    gmm = GaussianMixture(n_components, **dict(gmm_options or {})).fit(np.hstack([x, y]), n_demos=len(demos))
    return GMR(gmm, x.shape[1])


def fit_gmrgp(demos: Sequence[ArrayLike], dt: float, n_components: int, *, gmm_options: Mapping | None = None,
              fit_options: Mapping | None = None, **gp_options) -> GMRGP:
    """The GMR-based GP of the demonstrations: :func:`fit_gmr`, then :meth:`GMRGP.fit` (maximum likelihood).

    ``gp_options`` are :class:`gmrgp.GMRGP` keywords (``lengthscales``, ``noise_variance``, ``kernels``);
    ``fit_options`` those of :meth:`GMRGP.fit` (``lengthscale_bounds``, ``noise_bounds``, ``max_iter``).
    """
    gmr = fit_gmr(demos, dt, n_components, gmm_options=gmm_options)
    x, y = stack_demos(demos, dt=dt)
    return GMRGP(gmr, **gp_options).fit(x, y, **dict(fit_options or {}))


def fit_mogp(demos: Sequence[ArrayLike], dt: float, n_kernels: int, *, fit_options: Mapping | None = None,
             **mogp_options) -> MOGP:
    """The MOGP baseline of the demonstrations: :class:`gmrgp.MOGP` (``mogp_options``) fitted by maximum likelihood
    (``fit_options``: the keywords of :meth:`MOGP.fit`)."""
    x, y = stack_demos(demos, dt=dt)
    return MOGP(n_kernels, **mogp_options).fit(x, y, **dict(fit_options or {}))


def fit_task_gmrgp(demos: Sequence[ArrayLike], dt: float, frames: Sequence[TaskFrames], n_components: int,
                   *, gmm_options: Mapping | None = None, fit_options: Mapping | None = None,
                   **gp_options) -> TaskParameterizedGMRGP:
    """The task-parameterized GMR-based GP of demonstrations shown with their task frames (:mod:`gmrgp.tp`).

    Parameters
    ----------
    demos : sequence of array-like, each shape (n_points, n_outputs)
    dt : float
    frames : sequence of TaskFrames or (A, b) pairs
        One per demonstration: the frames it was shown with.
    n_components : int
    gmm_options : mapping, optional
        Keywords of :class:`gmrgp.TaskParameterizedGMM` (``max_iter``, ``reg``, ...).
    fit_options : mapping, optional
        Keywords of :meth:`gmrgp.TaskParameterizedGMRGP.fit`.
    **gp_options
        Keywords of :class:`gmrgp.TaskParameterizedGMRGP` (``lengthscales``, ``noise_variance``, ``kernels``).
    """
    x, y = stack_demos(demos, dt=dt)
    tp = TaskParameterizedGMM(n_components, **dict(gmm_options or {})).fit(x, y, frames)
    return TaskParameterizedGMRGP(tp, **gp_options).fit(x, y, frames, **dict(fit_options or {}))


def fit_summary(model: GMRGP | MOGP) -> dict:
    """A fitted GP's hyperparameters as plain numbers (JSON-ready).

    Returns
    -------
    dict
        ``lengthscales`` (sorted, one per kernel), ``noise_variance`` (one per output) and ``at_bounds``: the
        hyperparameters that ended on a bound of the fit, each ``{"name", "side", "bound"}``
        (``fit_result_.at_bounds``).
    """
    result = getattr(model, "fit_result_", None)
    hits = () if result is None else getattr(result, "at_bounds", ())
    return {"lengthscales": sorted(float(k.lengthscale) for k in model.kernels_),
            "noise_variance": [float(v) for v in np.ravel(model.noise_variance_)],
            "at_bounds": [{"name": h.name, "side": h.side, "bound": float(h.bound)} for h in hits]}
