"""The one per-seed run of the peg-in-hole experiments: draw -> fit the learners -> via-point rule -> posteriors ->
plans -> judges (kinematic on Pinocchio's plant, physical on MuJoCo's) -> one result, :class:`SeedRun`.

Each experiment is a thin layer on these steps (:mod:`robots.peg.frames`: another draw and task-parameterized
learners; :mod:`robots.peg.online`: plans made while the scene moves; :mod:`robots.peg.compliance`: plans to a
perceived hole judged on plants of several clearances), and every one returns a :class:`SeedRun`.

robots imports neither a model library nor a planner: the run is given them as picklable, duck-typed pieces of
installed packages, and returns plain results (numbers, no functions), so a run is the unit of work of a joblib
process or of a Dask worker that has only the installed packages (no example scripts):

- ``learners``: a mapping name -> callable ``(demos, dt) -> fitted model``, e.g.
  ``functools.partial(gmrgp.pipeline.fit_gmrgp, n_components=4)``; the entry :data:`PRIOR` gives the prior (its
  ``predict_mean`` or ``predict`` is the via-point rule's prior mean, its covariance times the pushes), the others
  models with ``condition(x_via, y_via, via_variance)`` returning a posterior with ``predict``;
- ``frame_learners`` (optional): name -> callable ``(demos, dt, frames) -> model`` whose ``at_frames((A, b))`` is the
  prior at a situation's task frames (:func:`task_frames`), for a draw with frames;
- ``planner``: a callable ``(posterior, times, x0) -> plan`` with ``times``, ``states``, ``controls``, ``gains``
  (:meth:`~robots.CartesianPlan.from_lqr`), e.g. ``functools.partial(control.plan_from_posterior, settings=...)``;
- ``describe`` (optional): a mapping learner name -> callable ``model -> dict`` of plain numbers, e.g.
  ``gmrgp.pipeline.fit_summary``, kept in :attr:`SeedRun.fit_summaries`.

Warnings raised while fitting (e.g. a hyperparameter on its bound) are recorded in :attr:`SeedRun.fit_warnings`
instead of being shown (:func:`fit_models`, the one policy): a library does not print, and a worker's warnings
would be lost. :func:`in_process` runs any of the runs with one BLAS thread, the unit of work of a process.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from .._checks import as_array
from .._threads import single_blas_thread
from ..panda import Panda
from ..physics import MujocoPlant
from ..plan import CartesianPlan
from ..scene import PegInHoleScene
from ..simulation import SimulationLog
from . import task
from .judge import TEACHER_CONTROLLER, evaluate_physical

__all__ = ["PRIOR", "Method", "METHODS", "SeedRun", "MethodRun", "fit_models", "fit_learners", "prior_mean",
           "posteriors", "task_frames", "frame_prior", "frame_posteriors", "plan_reproduction", "judge_physically",
           "run_seed", "in_process", "run_seed_in_process", "physical_controller", "demo_dt"]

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
    """One robustness run of any experiment: its situation and every method's outcome.

    ``evaluations``: method -> :class:`~robots.peg.task.Evaluation` (the kinematic judge, on Pinocchio's plant);
    ``physical``: method -> :class:`~robots.peg.judge.PhysicalEvaluation` (the physical judge, when asked for);
    ``frame_via``: the task-parameterized methods' own via-points; ``details``: what an experiment adds, plain
    values (:mod:`robots.peg.online`: ``cycles`` and ``built_in_loop`` per method, ``initial_via``,
    ``prior_route_clearance``; :mod:`robots.peg.compliance`: ``direction``, ``records``). ``draw``, ``models`` and
    ``posteriors`` are kept only when asked for (``keep=True``: the figures of one seed).
    """

    seed: int
    start: np.ndarray
    via: task.ViaPoints | None
    push_times: dict[str, float] | None
    evaluations: dict[str, task.Evaluation]
    fit_warnings: tuple[str, ...] = ()
    fit_summaries: dict[str, dict] = field(default_factory=dict)
    wall_s: float = float("nan")  # the run's wall-clock and CPU time in the process that ran it, s
    cpu_s: float = float("nan")
    draw: object | None = field(default=None, repr=False)  # task.SeedDraw, frames.FrameSeedDraw
    models: dict[str, object] | None = field(default=None, repr=False)
    posteriors: dict[str, object] | None = field(default=None, repr=False)
    physical: dict[str, object] | None = None
    frame_via: dict[str, task.ViaPoints] = field(default_factory=dict)
    details: dict[str, object] = field(default_factory=dict)

    def to_dict(self) -> dict:
        """JSON-ready numbers (no plans, logs or models)."""
        out = {"seed": self.seed, "start": self.start.tolist(),
               "via_points": None if self.via is None else self.via.to_dict(), "push_times": self.push_times,
               "methods": {name: e.to_dict() for name, e in self.evaluations.items()}}
        if self.physical is not None:
            out["physical"] = {name: e.to_dict() for name, e in self.physical.items()}
        if self.frame_via:
            out["frame_via_points"] = {name: v.to_dict() for name, v in self.frame_via.items()}
        return out

    def light(self) -> SeedRun:
        """The numbers only (no logs, plans, models): what crosses a process boundary."""
        evaluations = {k: replace(e, plan=None, log=None) for k, e in self.evaluations.items()}
        physical = None if self.physical is None else {k: replace(e, log=None) for k, e in self.physical.items()}
        return replace(self, evaluations=evaluations, draw=None, models=None, posteriors=None, physical=physical)

    def method_runs(self) -> dict[str, MethodRun]:
        """Every method's :class:`MethodRun` (its evaluation, log and re-planning cycles)."""
        cycles, built = self.details.get("cycles", {}), self.details.get("built_in_loop", {})
        return {name: MethodRun(e.log, e, list(cycles.get(name, [])), int(built.get(name, 0)))
                for name, e in self.evaluations.items()}

    def __getitem__(self, key: str) -> object:
        """The former dict results of ``run_online_seed`` and ``compliance_seed`` (deprecated: use the attributes,
        :attr:`details` and :meth:`method_runs`)."""
        warnings.warn(f"SeedRun[{key!r}] (the dict result of run_online_seed and compliance_seed before 0.2) is "
                      "deprecated: use the attributes, SeedRun.details or SeedRun.method_runs()", DeprecationWarning,
                      stacklevel=2)
        if key == "runs":
            return self.method_runs()
        if key in self.details:
            return self.details[key]
        if key in ("seed", "via", "draw", "models", "wall_s", "cpu_s"):
            return getattr(self, key)
        raise KeyError(key)


@dataclass(eq=False)
class MethodRun:
    """One method of a run: the simulation log, its evaluation and its re-planning cycles (empty when planned once).

    ``built_in_loop``: Riccati functions built or compiled during the run, after the planner's prepare.
    """

    log: SimulationLog | None
    evaluation: task.Evaluation
    cycles: list = field(default_factory=list)
    built_in_loop: int = 0

    def light(self) -> MethodRun:
        """Without the log and the plan: what crosses a process boundary."""
        return MethodRun(None, replace(self.evaluation, plan=None, log=None), self.cycles, self.built_in_loop)


def demo_dt(timing: str | task.DemoTiming = task.DEFAULT_TIMING) -> float:
    """The demonstrations' sampling step of a timing, s (``DEMO_DT`` in the legacy timing)."""
    timing = task.timing_of(timing)
    return task.DEMO_DT if timing is task.LEGACY_TIMING else timing.dt


def fit_models(demos: Sequence[np.ndarray], learners: Mapping[str, Callable], *args, dt: float = task.DEMO_DT
               ) -> tuple[dict[str, object], tuple[str, ...]]:
    """Every learner ``fit(demos, dt, *args)``; returns (models, the warnings raised, recorded as text).

    The one policy for warnings raised while fitting: recorded (each text once), never shown.
    """
    if not isinstance(learners, Mapping) or not all(callable(f) for f in learners.values()):
        raise TypeError(f"learners must be a mapping name -> callable (demos, dt{', ...' if args else ''}) -> model, "
                        f"got {type(learners).__name__}")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        models = {name: fit(demos, dt, *args) for name, fit in learners.items()}
    return models, tuple(dict.fromkeys(f"{w.category.__name__}: {w.message}" for w in caught))


def fit_learners(demos: Sequence[np.ndarray], learners: Mapping[str, Callable],
                 timing: str | task.DemoTiming = task.DEFAULT_TIMING) -> tuple[dict[str, object], tuple[str, ...]]:
    """Every learner on the demonstrations (sampled every ``timing``'s step: ``DEMO_DT`` in the legacy timing);
    returns (models, warnings raised).

    Raises
    ------
    TypeError
        When ``learners`` is not a mapping of callables or has no :data:`PRIOR` entry.
    """
    if isinstance(learners, Mapping) and PRIOR not in learners:
        raise TypeError(f"learners has no {PRIOR!r} entry (the via-point rule's prior); keys: {sorted(learners)}")
    return fit_models(demos, learners, dt=demo_dt(timing))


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


def task_frames(start: np.ndarray, scene: PegInHoleScene) -> tuple[np.ndarray, np.ndarray]:
    """The task's two frames (A (2, 3, 3), b (2, 3)): the start pose at ``start``, the hole's pose at its rim.

    Both upright (A = I): a point X of frame j is X + b_j in the world.
    """
    start = as_array(start, (3,), "start", "peg-tip position, m")
    return np.stack([np.eye(3), np.eye(3)]), np.stack([start, task.rim(scene)])


def frame_prior(model, start: np.ndarray, scene: PegInHoleScene, jitter: np.ndarray | None = None,
                timing: str | task.DemoTiming = task.DEFAULT_TIMING) -> tuple[object, task.ViaPoints]:
    """A task-parameterized model's prior at the situation's frames and its via-points: the rule on its own prior
    mean without "above-hole" and "end" (the hole is the hole frame's), i.e. the start and the obstacle's.

    ``model.at_frames((A, b))`` gives the prior; the fitted model is unchanged.
    """
    prior = model.at_frames(task_frames(start, scene))
    via = task.via_point_rule(prior_mean(prior), start, scene, jitter=jitter, timing=timing)
    for label in task.HOLE_LABELS:  # legacy: above-hole and end; teacher: the insertion axis too
        via = via.without(label)
    return prior, via


def frame_posteriors(models: Mapping[str, object], frame_methods: Mapping[str, str], start: np.ndarray,
                     scene: PegInHoleScene, jitter: np.ndarray | None = None,
                     timing: str | task.DemoTiming = task.DEFAULT_TIMING
                     ) -> tuple[dict[str, object], dict[str, task.ViaPoints]]:
    """The task-parameterized methods (name -> frame learner): each prior at the situation's frames conditioned on
    its own via-points (:func:`frame_prior`); returns (posteriors, via-points) by method."""
    posts, vias = {}, {}
    for name, learner in frame_methods.items():
        prior, vias[name] = frame_prior(models[learner], start, scene, jitter, timing)
        posts[name] = prior.condition(*vias[name])
    return posts, vias


def plan_reproduction(planner: Callable, posterior: object, start: np.ndarray,
                      timing: str | task.DemoTiming = task.DEFAULT_TIMING) -> CartesianPlan:
    """The reproduction's Cartesian plan: ``planner(posterior, plan_times(timing), x0)`` from rest at ``start``."""
    return CartesianPlan.from_lqr(planner(posterior, task.plan_times(timing), np.r_[start, 0.0, 0.0, 0.0]))


def judge_physically(panda: Panda, scene: PegInHoleScene, plans: Mapping[str, CartesianPlan], keep: bool = False,
                     **options) -> dict[str, object]:
    """Every plan run on the MuJoCo plant of ``scene`` (one compiled plant) and judged physically
    (:func:`robots.peg.judge.evaluate_physical`, with ``options``: ``force_limit``, ``controller_options``)."""
    world = MujocoPlant(panda, scene)
    return {name: evaluate_physical(panda, scene, plan, plant=world, keep_log=keep, **options)
            for name, plan in plans.items()}


def _checked_methods(methods: Mapping[str, Method] | Sequence[str]) -> dict[str, Method]:
    if isinstance(methods, Mapping):
        return dict(methods)
    unknown = [m for m in methods if m not in METHODS]
    if unknown:
        raise ValueError(f"methods {unknown} are not in robots.peg.runs.METHODS {list(METHODS)}")
    return {m: METHODS[m] for m in methods}


def _checked(spec, planner, plant, frame_learners) -> None:
    if plant not in ("pinocchio", "mujoco"):
        raise ValueError(f"plant must be 'pinocchio' or 'mujoco', got {plant!r}")
    if not isinstance(spec, task.SeedSpec):
        raise TypeError(f"spec must be a robots.peg.task.SeedSpec, got {type(spec).__name__}")
    if not callable(planner):
        raise TypeError(f"planner must be a callable (posterior, times, x0) -> plan, got {type(planner).__name__}")
    if frame_learners is not None and (not isinstance(frame_learners, Mapping)
                                       or not all(callable(f) for f in frame_learners.values())):
        raise TypeError(f"frame_learners must be a mapping name -> callable (demos, dt, frames) -> model, got "
                        f"{type(frame_learners).__name__}")


def run_seed(spec: task.SeedSpec, learners: Mapping[str, Callable], planner: Callable, *, panda: Panda | None = None,
             push: task.PushSpec | None = task.PushSpec(), methods: Mapping[str, Method] | Sequence[str] = METHODS,
             scene: PegInHoleScene | None = None, variability: task.DemoVariability = task.DemoVariability(),
             obstacle_out_time: float | None = None, describe: Mapping[str, Callable] | None = None,
             keep: bool = False, plant: str = "pinocchio", draw: object | None = None,
             frame_learners: Mapping[str, Callable] | None = None, frame_methods: Mapping[str, str] | None = None
             ) -> SeedRun:
    """One robustness run: draw -> models -> via-points -> every method's posterior, plan and judges.

    Parameters
    ----------
    spec : SeedSpec
        The run's random draw (demonstrations, start, via-point jitter).
    learners, planner, describe, frame_learners
        See the module's description.
    panda : Panda, optional
        Built here when None (cheap).
    push : PushSpec or None
        The standard pushes (None: no pushes).
    methods : mapping of str to Method, or sequence of names of :data:`METHODS`
    scene, variability, obstacle_out_time
        The situation (defaults: the paper's, :func:`~robots.peg.task.new_situation_scene`).
    keep : bool
        Keep the logs, plans, demonstrations, models and posteriors (else :meth:`SeedRun.light`).
    plant : {"pinocchio", "mujoco"}, default "pinocchio"
        ``"mujoco"`` also runs every reproduction on the MuJoCo plant of the scene and judges it physically
        (:func:`judge_physically`): ``SeedRun.physical``.
    draw : object, optional
        The seed's draw (``demos``, ``start``, ``via_jitter``; ``frames`` for the frame learners); default
        :func:`~robots.peg.task.draw_seed` of ``spec`` and ``variability``.
    frame_methods : mapping of str to str, optional
        Task-parameterized methods: name -> frame learner (:func:`frame_posteriors`).
    """
    wall, cpu = time.perf_counter(), time.process_time()
    _checked(spec, planner, plant, frame_learners)
    methods = _checked_methods(methods)
    panda = Panda() if panda is None else panda
    draw = task.draw_seed(spec, variability) if draw is None else draw
    models, caught = fit_learners(draw.demos, learners, spec.timing)
    if frame_learners:
        frame_models, more = fit_models(draw.demos, frame_learners, draw.frames, dt=demo_dt(spec.timing))
        models.update(frame_models)
        caught += more
    prior = models[PRIOR]
    scene = task.new_situation_scene() if scene is None else scene
    via = task.via_point_rule(prior_mean(prior), draw.start, scene, jitter=draw.via_jitter,
                              obstacle_out_time=obstacle_out_time, timing=spec.timing)
    posts = posteriors(models, via, methods)
    frame_posts, frame_via = frame_posteriors(models, frame_methods or {}, draw.start, scene, draw.via_jitter,
                                              spec.timing)
    posts.update(frame_posts)
    push_at = task.push_times(lambda x: prior.predict(x)[1], via) if push is not None else None
    evaluations = {name: task.evaluate(panda, scene, plan_reproduction(planner, post, draw.start, spec.timing), via,
                                       push, push_at) for name, post in posts.items()}
    summaries = {name: describe_model(models[name]) for name, describe_model in (describe or {}).items()}
    physical = None
    if plant == "mujoco":  # issue 19: the physical judge
        physical = judge_physically(panda, scene, {name: e.plan for name, e in evaluations.items()}, keep,
                                    **physical_controller(spec.timing))
    run = SeedRun(spec.seed, draw.start, via, push_at, evaluations, caught, summaries, time.perf_counter() - wall,
                  time.process_time() - cpu, draw, models, posts, physical, frame_via)
    return run if keep else run.light()


def physical_controller(timing: str | task.DemoTiming) -> dict:
    """The keywords of :func:`robots.peg.judge.evaluate_physical` for a timing: the teacher's controls press with at
    most :data:`~robots.peg.judge.PRESS_FORCE_N` (:data:`~robots.peg.judge.TEACHER_CONTROLLER`); the legacy ones
    are the earlier tables' (no bound)."""
    if task.timing_of(timing).insertion_speed is None:
        return {}
    options = dict(TEACHER_CONTROLLER)
    return {"force_limit": options.pop("force_limit"), "controller_options": options}


def in_process(function: Callable, *args, **kwargs) -> object:
    """``function(*args, **kwargs)`` with one BLAS thread (threadpoolctl, when installed): the unit of work of a
    joblib process or a Dask worker (small dense problems gain nothing from BLAS threads)."""
    with single_blas_thread():
        return function(*args, **kwargs)


def run_seed_in_process(spec: task.SeedSpec, learners: Mapping[str, Callable], planner: Callable,
                        **kwargs) -> SeedRun:
    """:func:`run_seed` with its own Panda and one BLAS thread (:func:`in_process`)."""
    return in_process(run_seed, spec, learners, planner, **kwargs)
