"""The peg-in-hole experiment one robustness run at a time: demonstrations -> learned models -> via-point rule ->
posteriors -> plans -> simulation on the Panda -> evaluation.

robots imports neither a model library nor a planner: :func:`run_seed` is given them as picklable, duck-typed
pieces of installed packages, and returns plain results (numbers, no functions), so a run is the unit of work of a
joblib process or of a Dask worker that has only the installed packages (no example scripts):

- ``learners``: a mapping name -> callable ``(demos, dt) -> fitted model``, e.g.
  ``functools.partial(gmrgp.pipeline.fit_gmrgp, n_components=4)``; the entry :data:`PRIOR` gives the prior (its
  ``predict_mean`` or ``predict`` is the via-point rule's prior mean, its covariance times the pushes), the others
  models with ``condition(x_via, y_via, via_variance)`` returning a posterior with ``predict``;
- ``planner``: a callable ``(posterior, times, x0) -> plan`` with ``times``, ``states``, ``controls``, ``gains``
  (:meth:`~robots.CartesianPlan.from_lqr`), e.g. ``functools.partial(control.plan_from_posterior, settings=...)``;
- ``describe`` (optional): a mapping learner name -> callable ``model -> dict`` of plain numbers, e.g.
  ``gmrgp.pipeline.fit_summary``, kept in :attr:`SeedRun.fit_summaries`.

Warnings raised while fitting (e.g. a hyperparameter on its bound) are recorded in :attr:`SeedRun.fit_warnings`
instead of being shown: a library does not print, and a worker's warnings would be lost.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from ..panda import Panda
from ..physics import MujocoPlant
from ..plan import CartesianPlan
from ..scene import PegInHoleScene
from . import task
from .judge import TEACHER_CONTROLLER, evaluate_physical

__all__ = ["PRIOR", "Method", "METHODS", "SeedRun", "fit_learners", "posteriors", "plan_reproduction", "run_seed",
           "run_seed_in_process", "physical_controller"]

#: The learner whose model is the prior of the via-point rule (and of the unconditioned reproduction "GMR").
PRIOR = "prior"


@dataclass(frozen=True)
class Method:
    """A reproduction: the model of learner ``learner`` conditioned on the via-points ``via``.

    ``via``: ``"task"`` (the rule's via-points without ``above-hole``), ``"all"`` (with it) or ``None`` (the model
    itself, unconditioned).
    """

    learner: str
    via: str | None = "task"

    def __post_init__(self):
        if self.via not in ("task", "all", None):
            raise ValueError(f"Method.via is {self.via!r}, expected 'task', 'all' or None")


#: The paper's comparison: GMR-based GP and MOGP on the same via-points, MOGP with the supplementary above-hole
#: via-point (the paper's remark), and GMR (no via-points: the GMR-based GP's prior mean).
METHODS: dict[str, Method] = {"GMR-based GP": Method("gp"), "MOGP": Method("mogp"),
                              "MOGP + above-hole": Method("mogp", "all"), "GMR": Method(PRIOR, None)}


@dataclass(eq=False)
class SeedRun:
    """One robustness run: its situation and every method's :class:`~robots.peg_in_hole.Evaluation`.

    ``draw``, ``models`` and ``posteriors`` are kept only when asked for (``keep=True``: the figures of one seed).
    """

    seed: int
    start: np.ndarray
    via: task.ViaPoints
    push_times: dict[str, float] | None
    evaluations: dict[str, task.Evaluation]
    fit_warnings: tuple[str, ...] = ()
    fit_summaries: dict[str, dict] = field(default_factory=dict)
    wall_s: float = float("nan")  # the run's wall-clock and CPU time in the process that ran it, s
    cpu_s: float = float("nan")
    draw: task.SeedDraw | None = field(default=None, repr=False)
    models: dict[str, object] | None = field(default=None, repr=False)
    posteriors: dict[str, object] | None = field(default=None, repr=False)
    physical: dict[str, object] | None = None  # robots.contact_task.PhysicalEvaluation per method (plant="mujoco")

    def to_dict(self) -> dict:
        """JSON-ready numbers (no plans, logs or models)."""
        out = {"seed": self.seed, "start": self.start.tolist(), "via_points": self.via.to_dict(),
               "push_times": self.push_times,
               "methods": {name: e.to_dict() for name, e in self.evaluations.items()}}
        if self.physical is not None:
            out["physical"] = {name: e.to_dict() for name, e in self.physical.items()}
        return out

    def light(self) -> SeedRun:
        """The numbers only (no logs, plans, models): what crosses a process boundary."""
        evaluations = {k: replace(e, plan=None, log=None) for k, e in self.evaluations.items()}
        physical = None if self.physical is None else {k: replace(e, log=None) for k, e in self.physical.items()}
        return replace(self, evaluations=evaluations, draw=None, models=None, posteriors=None, physical=physical)


def fit_learners(demos: Sequence[np.ndarray], learners: Mapping[str, Callable],
                 timing: str | task.DemoTiming = task.DEFAULT_TIMING) -> tuple[dict[str, object], tuple[str, ...]]:
    """Every learner on the demonstrations (sampled every ``timing``'s step: ``DEMO_DT`` in the legacy timing);
    returns (models, warnings raised).

    Raises
    ------
    TypeError
        When ``learners`` is not a mapping of callables or has no :data:`PRIOR` entry.
    """
    if not isinstance(learners, Mapping) or not all(callable(f) for f in learners.values()):
        raise TypeError(f"learners must be a mapping name -> callable (demos, dt) -> model, got "
                        f"{type(learners).__name__}")
    if PRIOR not in learners:
        raise TypeError(f"learners has no {PRIOR!r} entry (the via-point rule's prior); keys: {sorted(learners)}")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        dt = task.DEMO_DT if task.timing_of(timing) is task.LEGACY_TIMING else task.timing_of(timing).dt
        models = {name: fit(demos, dt) for name, fit in learners.items()}
    return models, tuple(dict.fromkeys(f"{w.category.__name__}: {w.message}" for w in caught))


def prior_mean(prior: object) -> Callable[[np.ndarray], np.ndarray]:
    """The prior's mean as a callable x (n, 1) -> (n, D): its ``predict_mean`` when it has one, else ``predict``'s."""
    mean = getattr(prior, "predict_mean", None)
    return mean if callable(mean) else (lambda x: prior.predict(x)[0])


def posteriors(models: Mapping[str, object], via: task.ViaPoints,
               methods: Mapping[str, Method] = METHODS) -> dict[str, object]:
    """Every method's model of the situation, each with ``predict(x) -> (mean (n, 3), cov (n, 3, 3))``."""
    sets = {"task": via.without("above-hole"), "all": via}
    return {name: models[m.learner] if m.via is None else models[m.learner].condition(*sets[m.via])
            for name, m in methods.items()}


def plan_reproduction(planner: Callable, posterior: object, start: np.ndarray,
                      timing: str | task.DemoTiming = task.DEFAULT_TIMING) -> CartesianPlan:
    """The reproduction's Cartesian plan: ``planner(posterior, plan_times(timing), x0)`` from rest at ``start``."""
    return CartesianPlan.from_lqr(planner(posterior, task.plan_times(timing), np.r_[start, 0.0, 0.0, 0.0]))


def run_seed(spec: task.SeedSpec, learners: Mapping[str, Callable], planner: Callable, *, panda: Panda | None = None,
             push: task.PushSpec | None = task.PushSpec(), methods: Mapping[str, Method] | Sequence[str] = METHODS,
             scene: PegInHoleScene | None = None, variability: task.DemoVariability = task.DemoVariability(),
             obstacle_out_time: float | None = None, describe: Mapping[str, Callable] | None = None,
             keep: bool = False, plant: str = "pinocchio") -> SeedRun:
    """One robustness run: demos -> models -> via-points -> every method's reproduction and metrics.

    Parameters
    ----------
    spec : SeedSpec
        The run's random draw (demonstrations, start, via-point jitter).
    learners, planner, describe
        See the module's description.
    panda : Panda, optional
        Built here when None (cheap).
    push : PushSpec or None
        The standard pushes (None: no pushes).
    methods : mapping of str to Method, or sequence of names of :data:`METHODS`
    scene, variability, obstacle_out_time
        The situation (defaults: the paper's, :func:`~robots.peg_in_hole.new_situation_scene`).
    keep : bool
        Keep the logs, plans, demonstrations, models and posteriors (else :meth:`SeedRun.light`).
    plant : {"pinocchio", "mujoco"}, default "pinocchio"
        ``"mujoco"`` also runs every reproduction on the MuJoCo plant of the scene and judges it physically
        (:func:`robots.contact_task.evaluate_physical`, one compiled plant for every method): ``SeedRun.physical``.
    """
    if plant not in ("pinocchio", "mujoco"):
        raise ValueError(f"plant must be 'pinocchio' or 'mujoco', got {plant!r}")
    wall, cpu = time.perf_counter(), time.process_time()
    if not isinstance(spec, task.SeedSpec):
        raise TypeError(f"spec must be a robots.peg_in_hole.SeedSpec, got {type(spec).__name__}")
    if not callable(planner):
        raise TypeError(f"planner must be a callable (posterior, times, x0) -> plan, got {type(planner).__name__}")
    if not isinstance(methods, Mapping):
        unknown = [m for m in methods if m not in METHODS]
        if unknown:
            raise ValueError(f"methods {unknown} are not in robots.experiment.METHODS {list(METHODS)}")
        methods = {m: METHODS[m] for m in methods}
    panda = Panda() if panda is None else panda
    draw = task.draw_seed(spec, variability)
    models, caught = fit_learners(draw.demos, learners, spec.timing)
    prior = models[PRIOR]
    scene = task.new_situation_scene() if scene is None else scene
    via = task.via_point_rule(prior_mean(prior), draw.start, scene, jitter=draw.via_jitter,
                              obstacle_out_time=obstacle_out_time, timing=spec.timing)
    posts = posteriors(models, via, methods)
    push_at = task.push_times(lambda x: prior.predict(x)[1], via) if push is not None else None
    evaluations = {name: task.evaluate(panda, scene, plan_reproduction(planner, posts[name], draw.start, spec.timing),
                                       via, push, push_at) for name in methods}
    summaries = {name: describe_model(models[name]) for name, describe_model in (describe or {}).items()}
    physical = None
    if plant == "mujoco":  # issue 19: the physical judge
        world = MujocoPlant(panda, scene)
        physical = {name: evaluate_physical(panda, scene, e.plan, plant=world, keep_log=keep,
                                            **physical_controller(spec.timing)) for name, e in evaluations.items()}
    run = SeedRun(spec.seed, draw.start, via, push_at, evaluations, caught, summaries,
                  time.perf_counter() - wall, time.process_time() - cpu, draw, models, posts, physical)
    return run if keep else run.light()


def physical_controller(timing: str | task.DemoTiming) -> dict:
    """The keywords of :func:`robots.peg.judge.evaluate_physical` for a timing: the teacher's controls press with at
    most :data:`~robots.peg.judge.PRESS_FORCE_N` (:data:`~robots.peg.judge.TEACHER_CONTROLLER`); the legacy ones
    are the earlier tables' (no bound)."""
    if task.timing_of(timing).insertion_speed is None:
        return {}
    options = dict(TEACHER_CONTROLLER)
    return {"force_limit": options.pop("force_limit"), "controller_options": options}


def run_seed_in_process(spec: task.SeedSpec, learners: Mapping[str, Callable], planner: Callable,
                        **kwargs) -> SeedRun:
    """:func:`run_seed` with its own Panda and one BLAS thread (threadpoolctl, when installed): the unit of work of
    a joblib process or a Dask worker (small dense problems gain nothing from BLAS threads)."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover - optional
        return run_seed(spec, learners, planner, **kwargs)
    with threadpool_limits(1):
        return run_seed(spec, learners, planner, **kwargs)
