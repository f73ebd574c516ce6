"""The peg-in-hole task taught as a person would teach it: the hole shown at several positions, with task frames.

The demonstrations (:func:`draw_frame_seed`) are generated as :func:`~robots.peg_in_hole.make_demos` does, each with
the cylinder somewhere else (:data:`DEMO_HOLES`: moved sideways, perpendicular to the demonstrated route, and down,
10–20 cm from one demonstration to the next). Each comes with two task frames (:func:`task_frames`): the start pose
(the peg tip's first position) and the hole's pose (the rim's centre; the hole stands upright, so both frames are
translations, A = I).

One robustness run (:func:`run_frame_seed`) gives every learner the same multi-position demonstrations:

- the plain learners (``learners``, as :func:`robots.experiment.run_seed`'s) see positions only, so they average
  the holes; their via-points and methods are :mod:`robots.experiment`'s (the rule on the ``"prior"`` learner's
  mean: start, obstacle, end, and above-hole for "MOGP + above-hole");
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

from .._checks import as_array
from ..panda import Panda
from ..physics import MujocoPlant
from ..scene import PegInHoleScene
from . import task
from .judge import evaluate_physical
from .runs import METHODS, PRIOR, Method, fit_learners, plan_reproduction, posteriors, prior_mean

__all__ = ["DEMO_HOLES", "FRAME_METHODS", "FrameSeedDraw", "FrameSeedRun", "draw_frame_seed", "frame_demo_scene",
           "frame_prior", "run_frame_seed", "task_frames"]

#: The demonstrated holes: (sideways, vertical) displacement of the cylinder from the paper's demonstration (on its
#: 0.20 m pedestal), m; sideways is perpendicular to the demonstrated route (positive: to the left facing the hole).
#: Any two are 16–19 cm apart; demonstration k shows ``DEMO_HOLES[k % 3]`` (by default 6 demonstrations, each
#: position twice: with 3, the start frame's view of the hole phase spans only a plane, in whose normal it is
#: certain to the regularisation's 0.1 mm, and outweighs the hole frame there).
DEMO_HOLES = ((-0.09, 0.0), (0.09, -0.05), (-0.02, -0.17))

#: The task-parameterized methods of a run: name -> frame learner (conditioned on the start and obstacle
#: via-points of the rule applied to its own prior at the situation's frames). The plain ones are
#: :data:`robots.experiment.METHODS`.
FRAME_METHODS: dict[str, str] = {"GMR-based GP (task frames)": "frames"}


def frame_demo_scene(lateral: float, vertical: float = 0.0) -> PegInHoleScene:
    """A demonstration scene with the cylinder moved ``lateral`` sideways (perpendicular to the demonstrated route)
    and ``vertical`` (negative: down; on a pedestal when above the table), m; no obstacle."""
    return task.situation_scene(None, lateral, -vertical, obstacle=None)


def task_frames(start: np.ndarray, scene: PegInHoleScene) -> tuple[np.ndarray, np.ndarray]:
    """The task's two frames (A (2, 3, 3), b (2, 3)): the start pose at ``start``, the hole's pose at its rim.

    Both upright (A = I): a point X of frame j is X + b_j in the world.
    """
    start = as_array(start, (3,), "start", "peg-tip position, m")
    return np.stack([np.eye(3), np.eye(3)]), np.stack([start, task.rim(scene)])


def frame_prior(model, start: np.ndarray, scene: PegInHoleScene, jitter: np.ndarray | None = None
                ) -> tuple[object, task.ViaPoints]:
    """A task-parameterized model's prior at the situation's frames and its via-points: the rule on its own prior
    mean without "above-hole" and "end" (the hole is the hole frame's), i.e. the start and the obstacle's.

    ``model.at_frames((A, b))`` gives the prior; the fitted model is unchanged.
    """
    prior = model.at_frames(task_frames(start, scene))
    via = task.via_point_rule(prior_mean(prior), start, scene, jitter=jitter).without("above-hole").without("end")
    return prior, via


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
    models' own via-points ``frame_via`` (per method), every method's :class:`~robots.peg_in_hole.Evaluation`."""

    seed: int
    start: np.ndarray
    via: task.ViaPoints
    frame_via: dict[str, task.ViaPoints]
    evaluations: dict[str, task.Evaluation]
    fit_warnings: tuple[str, ...] = ()
    draw: FrameSeedDraw | None = field(default=None, repr=False)
    models: dict[str, object] | None = field(default=None, repr=False)
    posteriors: dict[str, object] | None = field(default=None, repr=False)
    physical: dict[str, object] | None = None  # robots.contact_task.PhysicalEvaluation per method (plant="mujoco")

    def light(self) -> FrameSeedRun:
        """The numbers only (no logs, plans, models): what crosses a process boundary."""
        evaluations = {k: replace(e, plan=None, log=None) for k, e in self.evaluations.items()}
        physical = None if self.physical is None else {k: replace(e, log=None) for k, e in self.physical.items()}
        return replace(self, evaluations=evaluations, draw=None, models=None, posteriors=None, physical=physical)


def run_frame_seed(spec: task.SeedSpec, learners: Mapping[str, Callable], frame_learners: Mapping[str, Callable],
                   planner: Callable, *, panda: Panda | None = None, scene: PegInHoleScene | None = None,
                   variability: task.DemoVariability = task.DemoVariability(),
                   holes: Sequence[tuple[float, float]] = DEMO_HOLES, n_demos: int = 6,
                   methods: Mapping[str, Method] = METHODS, frame_methods: Mapping[str, str] = FRAME_METHODS,
                   keep: bool = False, plant: str = "pinocchio") -> FrameSeedRun:
    """One robustness run with multi-position demonstrations: fit, via-points, reproductions, kinematic judge.

    Parameters
    ----------
    spec : SeedSpec
    learners : mapping of str to callable (demos, dt) -> model
        Plain learners, as :func:`robots.experiment.run_seed`'s (``"prior"``: the via-point rule's prior).
    frame_learners : mapping of str to callable (demos, dt, frames) -> model
        Task-parameterized learners; ``model.at_frames((A, b))`` is the prior at the situation's frames.
    planner : callable (posterior, times, x0) -> plan
    panda : Panda, optional
    scene : PegInHoleScene, optional
        The situation (default :func:`~robots.peg_in_hole.new_situation_scene`).
    variability, holes, n_demos
        The demonstrations (:func:`draw_frame_seed`).
    methods : mapping of str to Method
        The plain methods (default :data:`robots.experiment.METHODS`).
    frame_methods : mapping of str to str
        The task-parameterized methods: name -> frame learner (default :data:`FRAME_METHODS`).
    keep : bool
        Keep demonstrations, models, posteriors, plans and logs.
    plant : {"pinocchio", "mujoco"}, default "pinocchio"
        ``"mujoco"`` also judges every reproduction physically, as :func:`robots.experiment.run_seed` does
        (:func:`robots.contact_task.evaluate_physical`): ``FrameSeedRun.physical``.
    """
    if plant not in ("pinocchio", "mujoco"):
        raise ValueError(f"plant must be 'pinocchio' or 'mujoco', got {plant!r}")
    if not callable(planner):
        raise TypeError(f"planner must be a callable (posterior, times, x0) -> plan, got {type(planner).__name__}")
    if not isinstance(frame_learners, Mapping) or not all(callable(f) for f in frame_learners.values()):
        raise TypeError(f"frame_learners must be a mapping name -> callable (demos, dt, frames) -> model, got "
                        f"{type(frame_learners).__name__}")
    panda = Panda() if panda is None else panda
    scene = task.new_situation_scene() if scene is None else scene
    draw = draw_frame_seed(spec, variability, holes, n_demos)
    models, caught = fit_learners(draw.demos, learners)
    with warnings.catch_warnings(record=True) as more:
        warnings.simplefilter("always")
        models.update({name: fit(draw.demos, task.DEMO_DT, draw.frames) for name, fit in frame_learners.items()})
    via = task.via_point_rule(prior_mean(models[PRIOR]), draw.start, scene, jitter=draw.via_jitter)
    posts = posteriors(models, via, methods)
    frame_via = {}
    for name, learner in frame_methods.items():
        prior, frame_via[name] = frame_prior(models[learner], draw.start, scene, draw.via_jitter)
        posts[name] = prior.condition(*frame_via[name])
    evaluations = {name: task.evaluate(panda, scene, plan_reproduction(planner, post, draw.start), via, push=None)
                   for name, post in posts.items()}
    physical = None
    if plant == "mujoco":  # the physical judge of the contact work
        world = MujocoPlant(panda, scene)
        physical = {name: evaluate_physical(panda, scene, e.plan, plant=world, keep_log=keep)
                    for name, e in evaluations.items()}
    notes = caught + tuple(dict.fromkeys(f"{w.category.__name__}: {w.message}" for w in more))
    run = FrameSeedRun(spec.seed, draw.start, via, frame_via, evaluations, notes, draw, models, posts, physical)
    return run if keep else run.light()
