"""The peg-in-hole task taught as a person would teach it: the hole shown at several positions, with task frames.

The demonstrations (:func:`draw_frame_seed`) are generated as :func:`~robots.peg_in_hole.make_demos` does, each with
the cylinder somewhere else (:data:`DEMO_HOLES`: moved sideways, perpendicular to the demonstrated route, and down,
10–20 cm from one demonstration to the next). Each comes with two task frames (:func:`task_frames`): the start pose
(the peg tip's first position) and the hole's pose (the rim's centre; the hole stands upright, so both frames are
translations, A = I).

One robustness run (:func:`run_frame_seed`) gives every learner the same multi-position demonstrations:

- the plain learners (``learners``: name -> callable ``(demos, dt) -> model``) see positions only, so they average
  the holes; their via-points are today's rule (:func:`~robots.peg_in_hole.via_point_rule` on the ``"prior"``
  learner's mean: start, obstacle, end, and above-hole for "MOGP + above-hole");
- the task-parameterized learners (``frame_learners``: name -> callable ``(demos, dt, frames) -> model`` whose
  ``at_frames((A, b))`` is the prior at the situation's frames) get the start and the obstacle via-points of the
  same rule applied to their own prior mean at the new frames: the hole is the hole frame's, no via-point for it.

This module never imports a model library or a planner: they arrive as objects (``planner``: a callable
``(posterior, times, x0) -> plan`` with ``times``, ``states``, ``controls``, ``gains``).
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from . import peg_in_hole as task
from ._checks import as_array
from .panda import Panda
from .plan import CartesianPlan
from .scene import PegInHoleScene

__all__ = ["DEMO_HOLES", "FRAME_METHODS", "FrameSeedDraw", "FrameSeedRun", "draw_frame_seed", "frame_demo_scene",
           "hole_offset", "run_frame_seed", "task_frames"]

#: The demonstrated holes: (sideways, vertical) displacement of the cylinder from the paper's demonstration (on its
#: 0.20 m pedestal), m; sideways is perpendicular to the demonstrated route (positive: to the left facing the hole).
#: Any two are 16–19 cm apart; demonstration k shows ``DEMO_HOLES[k % 3]`` (by default 6 demonstrations, each
#: position twice: with 3, the start frame's view of the hole phase spans only a plane, in whose normal it is
#: certain to the regularisation's 0.1 mm, and outweighs the hole frame there).
DEMO_HOLES = ((-0.09, 0.0), (0.09, -0.05), (-0.02, -0.17))

#: The methods of a run: name -> (learner, via-points). Via-points: "task" (the rule's without above-hole), "all",
#: None (the model itself), "frames" (start and obstacle via-points of the rule on the model's own prior).
FRAME_METHODS: dict[str, tuple[str, str | None]] = {
    "GMR-based GP": ("gp", "task"), "MOGP": ("mogp", "task"), "MOGP + above-hole": ("mogp", "all"),
    "GMR": ("prior", None), "GMR-based GP (task frames)": ("frames", "frames")}


def hole_offset(lateral: float, vertical: float = 0.0) -> np.ndarray:
    """The cylinder's displacement (3,), m: ``lateral`` sideways (perpendicular to the demonstrated route), then
    ``vertical`` (negative: down)."""
    lateral = float(as_array(lateral, (), "lateral", "sideways displacement, m"))
    vertical = float(as_array(vertical, (), "vertical", "vertical displacement, m"))
    return np.r_[task.route_point(1.0, lateral) - task.route_point(1.0), vertical]


def frame_demo_scene(lateral: float, vertical: float = 0.0) -> PegInHoleScene:
    """A demonstration scene with the cylinder displaced (on a pedestal when above the table), no obstacle."""
    return task.new_situation_scene(obstacle_xy=None, hole_offset=hole_offset(lateral, vertical))


def task_frames(start: np.ndarray, scene: PegInHoleScene) -> tuple[np.ndarray, np.ndarray]:
    """The task's two frames (A (2, 3, 3), b (2, 3)): the start pose at ``start``, the hole's pose at its rim.

    Both upright (A = I): a point X of frame j is X + b_j in the world.
    """
    start = as_array(start, (3,), "start", "peg-tip position, m")
    return np.stack([np.eye(3), np.eye(3)]), np.stack([start, task.rim(scene)])


@dataclass(frozen=True, eq=False)
class FrameSeedDraw:
    """What one run draws: demonstrations (n_demos of (100, 3)), their frames ((A, b) each), the demonstrated scenes,
    the new start (3,) and the obstacle via-point jitter (2, 3)."""

    demos: list[np.ndarray]
    frames: list[tuple[np.ndarray, np.ndarray]]
    scenes: list[PegInHoleScene]
    start: np.ndarray
    via_jitter: np.ndarray


def draw_frame_seed(spec: task.SeedSpec, variability: task.DemoVariability = task.DemoVariability(),
                    holes: Sequence[tuple[float, float]] = DEMO_HOLES, n_demos: int = 6) -> FrameSeedDraw:
    """Multi-position demonstrations with their frames, the new start and the via-point jitter (one generator)."""
    if not isinstance(spec, task.SeedSpec):
        raise TypeError(f"spec must be a robots.peg_in_hole.SeedSpec, got {type(spec).__name__}")
    if isinstance(n_demos, bool) or not isinstance(n_demos, (int, np.integer)) or n_demos < 1:
        raise ValueError(f"n_demos must be a positive integer, got {n_demos!r}")
    holes = [tuple(float(v) for v in h) for h in holes]
    if not holes or any(len(h) != 2 for h in holes):
        raise ValueError(f"holes must be a non-empty sequence of (sideways, vertical) pairs, got {holes!r}")
    rng = np.random.default_rng(spec.seed)
    demos, frames, scenes = [], [], []
    for k in range(n_demos):
        scene = frame_demo_scene(*holes[k % len(holes)])
        demo = task.make_demos(1, rng, variability, scene=scene)[0]
        demos.append(demo)
        frames.append(task_frames(demo[0], scene))  # the recording's first pose
        scenes.append(scene)
    start = task.START_POSITION + rng.uniform(-spec.start_jitter, spec.start_jitter, 3)
    jitter = rng.uniform(-spec.via_jitter, spec.via_jitter, (2, 3))
    return FrameSeedDraw(demos, frames, scenes, start, jitter)


@dataclass(eq=False)
class FrameSeedRun:
    """One run: the plain rule's via-points ``via`` (the phases of every evaluation), the task-parameterized
    models' own via-points ``frame_via`` (per learner), every method's :class:`~robots.peg_in_hole.Evaluation`."""

    seed: int
    start: np.ndarray
    via: task.ViaPoints
    frame_via: dict[str, task.ViaPoints]
    evaluations: dict[str, task.Evaluation]
    fit_warnings: tuple[str, ...] = ()
    draw: FrameSeedDraw | None = field(default=None, repr=False)
    models: dict[str, object] | None = field(default=None, repr=False)
    posteriors: dict[str, object] | None = field(default=None, repr=False)

    def light(self) -> FrameSeedRun:
        """The numbers only (no logs, plans, models): what crosses a process boundary."""
        evaluations = {k: replace(e, plan=None, log=None) for k, e in self.evaluations.items()}
        return replace(self, evaluations=evaluations, draw=None, models=None, posteriors=None)


def _mean_of(model) -> Callable[[np.ndarray], np.ndarray]:
    mean = getattr(model, "predict_mean", None)
    return mean if callable(mean) else (lambda x: model.predict(x)[0])


def run_frame_seed(spec: task.SeedSpec, learners: Mapping[str, Callable], frame_learners: Mapping[str, Callable],
                   planner: Callable, *, panda: Panda | None = None, scene: PegInHoleScene | None = None,
                   variability: task.DemoVariability = task.DemoVariability(),
                   holes: Sequence[tuple[float, float]] = DEMO_HOLES, n_demos: int = 6,
                   methods: Mapping[str, tuple[str, str | None]] = FRAME_METHODS, keep: bool = False) -> FrameSeedRun:
    """One robustness run with multi-position demonstrations: fit, via-points, reproductions, kinematic judge.

    Parameters
    ----------
    spec : SeedSpec
    learners : mapping of str to callable (demos, dt) -> model
        Plain learners; ``"prior"`` gives the via-point rule's prior mean (``predict_mean`` or ``predict``).
    frame_learners : mapping of str to callable (demos, dt, frames) -> model
        Task-parameterized learners; ``model.at_frames((A, b))`` is the prior at the situation's frames.
    planner : callable (posterior, times, x0) -> plan
    panda : Panda, optional
    scene : PegInHoleScene, optional
        The situation (default :func:`~robots.peg_in_hole.new_situation_scene`).
    variability, holes, n_demos
        The demonstrations (:func:`draw_frame_seed`).
    methods : mapping of str to (learner, via-points)
        Default :data:`FRAME_METHODS`.
    keep : bool
        Keep demonstrations, models, posteriors, plans and logs.
    """
    if not callable(planner):
        raise TypeError(f"planner must be a callable (posterior, times, x0) -> plan, got {type(planner).__name__}")
    for name, group in (("learners", learners), ("frame_learners", frame_learners)):
        if not isinstance(group, Mapping) or not all(callable(f) for f in group.values()):
            raise TypeError(f"{name} must be a mapping name -> callable, got {type(group).__name__}")
    if "prior" not in learners:
        raise TypeError(f"learners has no 'prior' entry (the via-point rule's prior); keys: {sorted(learners)}")
    panda = Panda() if panda is None else panda
    scene = task.new_situation_scene() if scene is None else scene
    draw = draw_frame_seed(spec, variability, holes, n_demos)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        models = {name: fit(draw.demos, task.DEMO_DT) for name, fit in learners.items()}
        models.update({name: fit(draw.demos, task.DEMO_DT, draw.frames) for name, fit in frame_learners.items()})
    via = task.via_point_rule(_mean_of(models["prior"]), draw.start, scene, jitter=draw.via_jitter)
    frames = task_frames(draw.start, scene)
    priors = {name: models[name].at_frames(frames) for name in frame_learners}  # new frames: an argument
    frame_via = {name: task.via_point_rule(_mean_of(p), draw.start, scene, jitter=draw.via_jitter)
                 .without("above-hole").without("end") for name, p in priors.items()}
    sets = {"task": via.without("above-hole"), "all": via}
    posts = {}
    for name, (learner, which) in methods.items():
        if which == "frames":
            v = frame_via[learner]
            posts[name] = priors[learner].condition(v.times[:, None], v.positions, v.noise)
        elif which is None:
            posts[name] = models[learner]
        else:
            v = sets[which]
            posts[name] = models[learner].condition(v.times[:, None], v.positions, v.noise)
    evaluations = {}
    for name, post in posts.items():
        plan = CartesianPlan.from_lqr(planner(post, task.plan_times(), np.r_[draw.start, 0.0, 0.0, 0.0]))
        evaluations[name] = task.evaluate(panda, scene, plan, via, push=None)
    notes = tuple(dict.fromkeys(f"{w.category.__name__}: {w.message}" for w in caught))
    run = FrameSeedRun(spec.seed, draw.start, via, frame_via, evaluations, notes, draw, models, posts)
    return run if keep else run.light()
