"""The peg-in-hole task taught as a person would teach it: the hole shown at several positions, with task frames.

The demonstrations (:func:`draw_frame_seed`) are generated as :func:`~robots.peg.task.make_demos` does, each with
the cylinder somewhere else (:data:`DEMO_HOLES`: moved sideways, perpendicular to the demonstrated route, and down,
10–20 cm from one demonstration to the next). Each comes with two task frames (:func:`task_frames`): the start pose
(the peg tip's first position) and the hole's pose (the rim's centre; the hole stands upright, so both frames are
translations, A = I).

One robustness run (:func:`run_frame_seed`, :func:`robots.peg.runs.run_seed` on this draw) gives every learner the
same multi-position demonstrations:

- the plain learners (``learners``, as :func:`robots.peg.runs.run_seed`'s) see positions only, so they average
  the holes; their via-points and methods are :mod:`robots.peg.runs`'s (the rule on the ``"prior"`` learner's
  mean: start, obstacle, end, and above-hole for "MOGP + above-hole");
- the task-parameterized learners (``frame_learners``: name -> callable ``(demos, dt, frames) -> model`` whose
  ``at_frames((A, b))`` is the prior at the situation's frames) get the start and the obstacle via-points of the
  same rule applied to their own prior mean at the new frames (:func:`~robots.peg.runs.frame_prior`): the hole is
  the hole frame's, no via-point for it.

This module never imports a model library or a planner: they arrive as objects (``planner``: a callable
``(posterior, times, x0) -> plan`` with ``times``, ``states``, ``controls``, ``gains``).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace

import numpy as np

from .._deprecation import moved_name
from ..panda import Panda
from ..scene import PegInHoleScene
from . import task
from .runs import METHODS, Method, SeedRun, frame_prior, run_seed, task_frames

__all__ = ["DEMO_HOLES", "FRAME_METHODS", "FrameSeedDraw", "draw_frame_seed", "frame_demo_scene", "frame_prior",
           "run_frame_seed", "task_frames"]

#: The demonstrated holes: (sideways, vertical) displacement of the cylinder from the paper's demonstration (on its
#: 0.20 m pedestal), m; sideways is perpendicular to the demonstrated route (positive: to the left facing the hole).
#: Any two are 16–19 cm apart; demonstration k shows ``DEMO_HOLES[k % 3]`` (by default 6 demonstrations, each
#: position twice: with 3, the start frame's view of the hole phase spans only a plane, in whose normal it is
#: certain to the regularisation's 0.1 mm, and outweighs the hole frame there).
DEMO_HOLES = ((-0.09, 0.0), (0.09, -0.05), (-0.02, -0.17))

#: The task-parameterized methods of a run: name -> frame learner (conditioned on the start and obstacle
#: via-points of the rule applied to its own prior at the situation's frames). The plain ones are
#: :data:`robots.peg.runs.METHODS`.
FRAME_METHODS: dict[str, str] = {"GMR-based GP (task frames)": "frames"}


def frame_demo_scene(lateral: float, vertical: float = 0.0) -> PegInHoleScene:
    """A demonstration scene with the cylinder moved ``lateral`` sideways (perpendicular to the demonstrated route)
    and ``vertical`` (negative: down; on a pedestal when above the table), m; no obstacle."""
    return task.situation_scene(None, lateral, -vertical, obstacle=None)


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
        raise TypeError(f"spec must be a robots.peg.task.SeedSpec, got {type(spec).__name__}")
    if isinstance(n_demos, bool) or not isinstance(n_demos, (int, np.integer)) or n_demos < 1:
        raise ValueError(f"n_demos must be a positive integer, got {n_demos!r}")
    holes = [tuple(float(v) for v in h) for h in holes]
    if not holes or any(len(h) != 2 for h in holes):
        raise ValueError(f"holes must be a non-empty sequence of (sideways, vertical) pairs, got {holes!r}")
    rng = np.random.default_rng(spec.seed)
    demos, frames, scenes = [], [], []
    for k in range(n_demos):
        scene = frame_demo_scene(*holes[k % len(holes)])
        demo = task.make_demos(1, rng, variability, scene=scene, timing=spec.timing)[0]
        demos.append(demo)
        frames.append(task_frames(demo[0], scene))  # the recording's first pose
        scenes.append(scene)
    start = task.START_POSITION + rng.uniform(-spec.start_jitter, spec.start_jitter, 3)
    jitter = rng.uniform(-spec.via_jitter, spec.via_jitter, (2, 3))
    return FrameSeedDraw(demos, frames, scenes, start, jitter)


def run_frame_seed(spec: task.SeedSpec, learners: Mapping[str, Callable], frame_learners: Mapping[str, Callable],
                   planner: Callable, *, panda: Panda | None = None, scene: PegInHoleScene | None = None,
                   variability: task.DemoVariability = task.DemoVariability(),
                   holes: Sequence[tuple[float, float]] = DEMO_HOLES, n_demos: int = 6,
                   methods: Mapping[str, Method] = METHODS, frame_methods: Mapping[str, str] = FRAME_METHODS,
                   keep: bool = False, plant: str = "pinocchio") -> SeedRun:
    """One robustness run with multi-position demonstrations (:func:`draw_frame_seed`): :func:`run_seed` with the
    frame learners, without pushes.

    Parameters
    ----------
    spec : SeedSpec
    learners : mapping of str to callable (demos, dt) -> model
        Plain learners, as :func:`robots.peg.runs.run_seed`'s (``"prior"``: the via-point rule's prior).
    frame_learners : mapping of str to callable (demos, dt, frames) -> model
        Task-parameterized learners; ``model.at_frames((A, b))`` is the prior at the situation's frames.
    planner : callable (posterior, times, x0) -> plan
    panda : Panda, optional
    scene : PegInHoleScene, optional
        The situation (default :func:`~robots.peg.task.new_situation_scene`).
    variability, holes, n_demos
        The demonstrations (:func:`draw_frame_seed`).
    methods : mapping of str to Method
        The plain methods (default :data:`robots.peg.runs.METHODS`).
    frame_methods : mapping of str to str
        The task-parameterized methods: name -> frame learner (default :data:`FRAME_METHODS`).
    keep : bool
        Keep demonstrations, models, posteriors, plans and logs.
    plant : {"pinocchio", "mujoco"}, default "pinocchio"
        ``"mujoco"`` also judges every reproduction physically, as :func:`robots.peg.runs.run_seed` does:
        ``SeedRun.physical``.
    """
    spec = replace(spec, timing="legacy")  # the frame experiments' tables: the earlier demonstrations' timing
    return run_seed(spec, learners, planner, panda=panda, push=None, methods=methods, scene=scene, keep=keep,
                    plant=plant, draw=draw_frame_seed(spec, variability, holes, n_demos),
                    frame_learners=frame_learners, frame_methods=frame_methods)


def __getattr__(name: str):
    if name == "FrameSeedRun":  # the former result type, for one release: every run is a SeedRun
        return moved_name("robots.peg.frames.FrameSeedRun", "robots.peg.runs", "SeedRun")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
