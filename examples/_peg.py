"""The wiring of the peg-in-hole examples (imported from the scripts' own folder): which package functions, with
which of the experiment's settings, make the learners and the planner that ``robots.peg.runs`` is given.

Only references to installed packages (``gmrgp.pipeline``, ``control``) bound with :func:`functools.partial`: the
pieces pickle by reference, so a Dask worker with the packages installed runs them without this folder.
"""

from __future__ import annotations

from functools import partial

import control
from gmrgp import pipeline
from robots.peg import task

N_COMPONENTS = 4  # GMM components (and MOGP kernels)
# explicit settings, not the library's data-derived defaults: the paper's bounds scaled to a task in metres, reg at
# the former absolute default, so the study's results stay as they were
BOUNDS = {"lengthscale_bounds": (0.05, 5.0), "noise_bounds": (1e-8, 1e-4)}  # s, m²
GMM_OPTIONS = {"max_iter": 500, "reg": 1e-8}
INITIAL = {"lengthscales": 0.5, "noise_variance": 1e-6}
MOGP_ITERATIONS = 40  # L-BFGS-B iterations (its likelihood changes by < 0.1 % beyond 30 here)
MOGP_SEED = 0
CONTROL_WEIGHT = 0.1  # R = r I, s⁴/m²
MIN_VARIANCE = 1e-6  # m², 1 mm standard deviation


def learners(mogp_mean: str = "constant", mogp_iterations: int = MOGP_ITERATIONS) -> dict:
    """GMM (C = 4) and GMR; GMR-based GP (MLE); MOGP with Q = C Matérn 5/2 kernels (MLE, capped at
    ``MOGP_ITERATIONS``), within ``BOUNDS``: ``robots.peg.runs``'s learners, picklable."""
    return {"prior": partial(pipeline.fit_gmr, n_components=N_COMPONENTS, gmm_options=GMM_OPTIONS),
            "gp": partial(pipeline.fit_gmrgp, n_components=N_COMPONENTS, gmm_options=GMM_OPTIONS,
                          fit_options=BOUNDS, **INITIAL),
            "mogp": partial(pipeline.fit_mogp, n_kernels=N_COMPONENTS, mean=mogp_mean, random_state=MOGP_SEED,
                            fit_options={**BOUNDS, "max_iter": mogp_iterations}, **INITIAL)}


def frame_learners() -> dict:
    """The task-parameterized GMR-based GP (``gmrgp.pipeline.fit_task_gmrgp``, the GMR-based GP's settings):
    ``robots.peg.frames``' frame learners, picklable."""
    return {"frames": partial(pipeline.fit_task_gmrgp, n_components=N_COMPONENTS, gmm_options=GMM_OPTIONS,
                              fit_options=BOUNDS, **INITIAL)}


def plan_settings(scale: float = 1.0) -> control.PlanSettings:
    """Q_t = scale · Σ_t⁻¹ with Σ's eigenvalues clipped to 1 mm² (so the precision to scale / 1e-6), R = 0.1 I,
    stiff at the end ("hold"): the experiment's plans, before the motion and when re-planning."""
    return control.PlanSettings(R=CONTROL_WEIGHT, scale=scale, min_variance=MIN_VARIANCE,
                                max_precision=scale / MIN_VARIANCE, terminal_weight="hold")


def planner(scale: float = 1.0) -> partial:
    """``control.plan_from_posterior`` with :func:`plan_settings`: ``robots.peg.runs``'s planner, picklable."""
    return partial(control.plan_from_posterior, settings=plan_settings(scale))


def receding_planner(scale: float = 1.0) -> partial:
    """``control.RecedingPlanner`` with :func:`plan_settings`: the re-planner of the search (``robots.peg.search``),
    picklable."""
    return partial(control.RecedingPlanner, settings=plan_settings(scale))


def describe() -> dict:
    """What the runs report of the fitted MOGP (its hyperparameters, which ended on a bound)."""
    return {"mogp": pipeline.fit_summary}


def config(push: task.PushSpec, spec: task.SeedSpec) -> dict:
    """The settings of a run, JSON-ready."""
    from dataclasses import asdict

    box = task.new_situation_scene().obstacle
    return {"controller": plan_settings().to_dict(), "learners": {"n_components": N_COMPONENTS, "bounds": BOUNDS,
                                                                   "gmm": GMM_OPTIONS, "initial": INITIAL,
                                                                   "mogp_iterations": MOGP_ITERATIONS},
            "push": asdict(push), "robustness": asdict(spec), "duration_s": task.timing_of(spec.timing).duration,
            "timing": task.timing_of(spec.timing).to_dict(),
            "plan_dt_s": task.PLAN_DT, "demo_dt_s": task.timing_of(spec.timing).dt,
            "via_variance_m2": task.VIA_VARIANCE,
            "obstacle": {"center": box.center.tolist(), "size": box.size.tolist()}}
