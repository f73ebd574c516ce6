"""The tilted-hole situation: demonstrations insert vertically, the new bore's axis is tilted (a slanted face).

Everything is generated, as in :mod:`robots.peg_in_hole` (whose demonstrated positions, times and via-point
heights it reuses), and orientations are plain arrays: rotation matrices, or unit quaternions (w, x, y, z) for the
models. Units: metres, seconds, radians.

- :func:`make_pose_demos`: the peg-in-hole demonstrations with the peg's orientation, (100, 7) rows
  [x, y, z, qw, qx, qy, qz]: vertical with a few degrees of random tilt during the free motion, vertical (to a
  fraction of a degree) over the hole and during the insertion.
- :class:`TiltedBore`: the bore, its rim at the demonstrated cylinder's and its axis tilted by ``TILT`` (25°) about
  the horizontal x axis; :func:`tilted_bore`.
- :func:`pose_via_points`: start (the robot's pose), above the hole (``PRE_INSERT`` out along the tilted axis,
  the peg aligned with it), at the rim and the end (``INSERT_DEPTH`` inside, aligned), with a 6 × 6 tangent
  variance each.
- :func:`evaluate_pose_plan` (kinematic judge): simulate a plan on the Panda and measure the angle between the peg
  and bore axes when the tip crosses the rim, how deep the tip gets, whether it ends on the axis, and the smallest
  clearance of the peg (a capsule sampled along its axis) to the bore's wall: negative means the peg would
  penetrate the wall (no contact is simulated).
- :func:`run_tilted_seed`: one seed of the experiment (draw, fit, via-poses, posteriors, plans, judge), a
  :class:`robots.peg.runs.SeedRun` like every experiment's, from the learners and planners it is given.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike

from .._checks import as_array, positive
from ..panda import VERTICAL_ROTATION, Panda
from ..plan import CartesianPlan
from ..rotations import quaternion_from_rotation, rotation_from_quaternion
from ..simulation import SimulationLog, simulate
from .runs import SeedRun, fit_models
from .task import (
    ALIGN_TIME,
    DURATION,
    INSERT_DEPTH,
    PRE_INSERT,
    demo_times,
    demonstration_scene,
    make_demos,
    plan_times,
)
from .task import rim as scene_rim

__all__ = ["TILT", "ORIENTATION_VIA_STD", "TiltedBore", "tilted_bore", "tilt_rotation", "make_pose_demos",
           "quaternion_from_rotation", "rotation_from_quaternion", "peg_axes", "PoseViaPoints", "pose_via_points",
           "PoseEvaluation", "measure_pose", "evaluate_pose_plan", "PoseMethod", "POSE_METHODS", "PoseSeedDraw",
           "run_tilted_seed"]

#: Tilt of the new bore's axis from the vertical, rad (about the world x axis).
TILT = np.radians(25.0)
#: Standard deviation of the orientation via-poses, rad (1e-4 rad ≈ 0.006°, as exact as the 0.1 mm of the positions).
ORIENTATION_VIA_STD = 1e-4


def tilt_rotation(angle: float = TILT) -> np.ndarray:
    """The rotation by ``angle`` about the world x axis, (3, 3)."""
    return pin.exp3(np.array([float(angle), 0.0, 0.0]))


def peg_axes(rotation: ArrayLike) -> np.ndarray:
    """The peg's axis (unit, from the tip up the peg) of tool rotations (..., 3, 3): −R e_z (the tool's z points
    from the peg into the hole; +z of the world for the vertical peg)."""
    return -np.asarray(rotation, dtype=float)[..., :, 2]


@dataclass(frozen=True)
class TiltedBore:
    """A straight bore: rim centre (3,), unit axis pointing out of the bore (3,), inner radius, depth (m)."""

    rim: np.ndarray
    axis: np.ndarray
    inner_radius: float = 0.02
    depth: float = 0.08

    def __post_init__(self):
        object.__setattr__(self, "rim", as_array(self.rim, (3,), "rim", "centre of the opening, m"))
        axis = as_array(self.axis, (3,), "axis", "unit vector out of the bore")
        if not np.linalg.norm(axis) > 0:
            raise ValueError("axis must be non-zero")
        object.__setattr__(self, "axis", axis / np.linalg.norm(axis))
        object.__setattr__(self, "inner_radius", positive(self.inner_radius, "inner_radius"))
        object.__setattr__(self, "depth", positive(self.depth, "depth"))

    @property
    def rotation(self) -> np.ndarray:
        """The tool rotation that aligns the peg with the axis (the vertical one tilted like the bore), (3, 3)."""
        tilt = np.cross([0.0, 0.0, 1.0], self.axis)
        angle = np.arctan2(np.linalg.norm(tilt), self.axis[2])
        vec = np.zeros(3) if angle == 0 else tilt / np.linalg.norm(tilt) * angle
        return pin.exp3(vec) @ VERTICAL_ROTATION

    def local(self, points: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Height along the axis above the rim (negative inside) and distance from the axis of points (..., 3)."""
        d = np.asarray(points, dtype=float) - self.rim
        h = d @ self.axis
        return h, np.linalg.norm(d - h[..., None] * self.axis, axis=-1)

    def point(self, height: float) -> np.ndarray:
        """The point of the axis ``height`` above the rim (negative: inside), (3,)."""
        return self.rim + float(height) * self.axis


def tilted_bore(angle: float = TILT) -> TiltedBore:
    """The bore at the demonstrated cylinder's rim, its axis tilted by ``angle`` about the world x axis."""
    return TiltedBore(scene_rim(demonstration_scene()), tilt_rotation(angle) @ np.array([0.0, 0.0, 1.0]))


def make_pose_demos(n_demos: int = 3, random_state: int | np.random.Generator | None = 0,
                    tilt_std: float = np.radians(4.0), aligned_std: float = np.radians(0.3)) -> list[np.ndarray]:
    """Demonstrations with orientation, each (100, 7): :func:`robots.peg_in_hole.make_demos` positions and the peg
    vertical, tilted during the free motion by a random smooth rotation (standard deviation ``tilt_std`` per
    axis at mid-motion, zero at the start and at the alignment) plus ``aligned_std`` of constant wobble."""
    rng = np.random.default_rng(random_state)
    positions = make_demos(n_demos, rng, timing="legacy")
    t = demo_times("legacy")
    s = np.clip(t / ALIGN_TIME, 0.0, 1.0)
    bump = 64.0 * s**3 * (1.0 - s) ** 3
    out = []
    for p in positions:
        a, wobble = rng.standard_normal(3) * tilt_std, rng.standard_normal(3) * aligned_std
        rot = np.array([pin.exp3(b * a + wobble) @ VERTICAL_ROTATION for b in bump])
        out.append(np.hstack([p, quaternion_from_rotation(rot)]))
    return out


@dataclass(frozen=True)
class PoseViaPoints:
    """Via-poses: times (V,), poses (V, 7) [x, y, z, qw, qx, qy, qz], labels, 6 × 6 tangent variances (V, 6, 6)
    (``via_variance``, formerly ``noise``)."""

    times: np.ndarray
    poses: np.ndarray
    labels: tuple[str, ...]
    via_variance: np.ndarray

    @property
    def noise(self) -> np.ndarray:
        """Deprecated name of :attr:`via_variance`."""
        warnings.warn("PoseViaPoints.noise is deprecated, use PoseViaPoints.via_variance", DeprecationWarning,
                      stacklevel=2)
        return self.via_variance

    def to_dict(self) -> dict:
        """Plain lists (JSON-ready): times, poses, labels."""
        return {"times": self.times.tolist(), "poses": self.poses.tolist(), "labels": list(self.labels)}


def pose_via_points(start: ArrayLike, bore: TiltedBore, position_variance: float = 1e-8,
                    orientation_variance: float = ORIENTATION_VIA_STD ** 2) -> PoseViaPoints:
    """Start (t = 0, the peg vertical at ``start``), above the hole (``ALIGN_TIME``, ``PRE_INSERT`` out along the
    axis), at the rim (half-way through the insertion, when the demonstrations cross their rim) and the end
    (``DURATION``, ``INSERT_DEPTH`` inside), the last three with the peg aligned with the bore: the demonstrations
    descend vertically, so the tilted straight insertion is given by three points of its axis."""
    start = as_array(start, (3,), "start", "peg-tip position, m")
    q_start = quaternion_from_rotation(VERTICAL_ROTATION)
    q_bore = quaternion_from_rotation(bore.rotation)
    poses = np.array([np.r_[start, q_start], np.r_[bore.point(PRE_INSERT), q_bore], np.r_[bore.point(0.0), q_bore],
                      np.r_[bore.point(-INSERT_DEPTH), q_bore]])
    variance = np.diag([positive(position_variance, "position_variance", allow_zero=True)] * 3
                    + [positive(orientation_variance, "orientation_variance", allow_zero=True)] * 3)
    times = np.array([0.0, ALIGN_TIME, 0.5 * (ALIGN_TIME + DURATION), DURATION])
    return PoseViaPoints(times, poses, ("start", "above-hole", "rim", "end"), np.tile(variance, (4, 1, 1)))


@dataclass(frozen=True)
class PoseEvaluation:
    """What the kinematic judge measures on one reproduction (angles in degrees, lengths in metres)."""

    rim_angle_deg: float  # angle between the peg and bore axes when the tip crosses the rim (nan: never)
    final_depth: float  # how far the tip ends below the rim, along the axis
    final_offset: float  # the tip's final distance from the axis
    min_wall_clearance: float  # smallest clearance of the peg to the bore's wall while inside (negative: through it)
    inserted: bool  # final depth >= 0.8 INSERT_DEPTH, tip within (inner radius - peg radius) of the axis, no wall hit
    max_tracking_error: float  # of the tip, m
    log: SimulationLog | None = None
    plan: CartesianPlan | None = field(default=None, repr=False)

    def to_dict(self) -> dict:
        """The numbers as plain floats and bools (JSON-ready), without the log and the plan."""
        return {k: (bool(v) if isinstance(v, (bool, np.bool_)) else float(v)) for k, v in self.__dict__.items()
                if k not in ("log", "plan")}


def measure_pose(bore: TiltedBore, tip: ArrayLike, rotation: ArrayLike, peg_radius: float = 0.008,
                 peg_length: float = 0.12, n_samples: int = 25) -> dict:
    """The judge's numbers for a tip path (T, 3) and tool rotations (T, 3, 3) (see :class:`PoseEvaluation`)."""
    tip = as_array(tip, (-1, 3), "tip", "peg-tip positions, m")
    rot = as_array(rotation, (len(tip), 3, 3), "rotation", "tool rotation per sample")
    axes = peg_axes(rot)
    h_tip, rho_tip = bore.local(tip)
    below = np.flatnonzero(h_tip <= 0.0)
    angle = np.nan
    if below.size:
        k = int(below[0])
        a = axes[k] if k == 0 else axes[k - 1] + (axes[k] - axes[k - 1]) * h_tip[k - 1] / (h_tip[k - 1] - h_tip[k])
        angle = float(np.degrees(np.arccos(np.clip(a @ bore.axis / np.linalg.norm(a), -1.0, 1.0))))
    s = np.linspace(0.0, peg_length, n_samples)
    pts = tip[:, None, :] + s[None, :, None] * axes[:, None, :]
    h, rho = bore.local(pts)
    inside = h < 0.0
    clearance = np.where(inside, bore.inner_radius - peg_radius - rho, np.inf)
    min_clear = float(clearance.min()) if inside.any() else np.inf
    depth, offset = float(-h_tip[-1]), float(rho_tip[-1])
    inserted = bool(depth >= 0.8 * INSERT_DEPTH and offset <= bore.inner_radius - peg_radius and min_clear >= 0.0)
    return {"rim_angle_deg": angle, "final_depth": depth, "final_offset": offset, "min_wall_clearance": min_clear,
            "inserted": inserted}


def evaluate_pose_plan(panda: Panda, bore: TiltedBore, plan: CartesianPlan, *, keep_log: bool = False,
                       **simulate_kwargs) -> PoseEvaluation:
    """Simulate ``plan`` on the Panda (operational-space control; a pose plan drives the orientation, a position
    plan holds the peg vertical) and judge it kinematically (:func:`measure_pose`)."""
    log = simulate(panda, plan, **simulate_kwargs)
    numbers = measure_pose(bore, log.tool_position, log.tool_rotation, panda.peg_radius, panda.peg_length)
    return PoseEvaluation(**numbers, max_tracking_error=float(log.tracking_error.max()),
                          log=log if keep_log else None, plan=plan if keep_log else None)


@dataclass(frozen=True)
class PoseMethod:
    """A reproduction of the tilted-hole experiment: learner ``learner``'s model conditioned on the via-poses, or on
    their positions alone (``positions_only``: a position model, the peg held vertical)."""

    learner: str
    positions_only: bool = False


#: The comparison: the full pose (R³ × S³), the naive quaternion baseline, and the positions alone.
POSE_METHODS: dict[str, PoseMethod] = {"full pose": PoseMethod("full pose"),
                                       "naive quaternion": PoseMethod("naive quaternion"),
                                       "position only": PoseMethod("position only", positions_only=True)}


@dataclass(frozen=True, eq=False)
class PoseSeedDraw:
    """What one seed draws: pose demonstrations (n_demos of (100, 7)) and the start (3,), the first one's."""

    demos: list[np.ndarray]
    start: np.ndarray


def run_tilted_seed(seed: int, learners: Mapping[str, Callable], planners: Mapping[str, Callable], *,
                    methods: Mapping[str, PoseMethod] = POSE_METHODS, panda: Panda | None = None,
                    bore: TiltedBore | None = None, n_demos: int = 5, keep: bool = False) -> SeedRun:
    """One seed of the tilted-hole experiment: draw -> fit -> via-poses -> posteriors -> plans -> kinematic judge.

    Parameters
    ----------
    seed : int
        The demonstrations' ``random_state`` (:func:`make_pose_demos`).
    learners : mapping of str to callable (demos, dt) -> model
        Models with ``condition(x_via, y_via, via_variance)`` (fitting warnings are recorded,
        :func:`robots.peg.runs.fit_models`).
    planners : mapping of str to callable (posterior, times, start) -> CartesianPlan
        One per method (a pose plan for a pose posterior).
    methods : mapping of str to PoseMethod
    panda : Panda, optional
    bore : TiltedBore, optional
        Default :func:`tilted_bore`.
    n_demos : int, default 5
    keep : bool
        Keep the draw, models, posteriors, plans and logs.

    Returns
    -------
    SeedRun
        ``via``: the :class:`PoseViaPoints`; ``evaluations``: method -> :class:`PoseEvaluation`.
    """
    wall, cpu = time.perf_counter(), time.process_time()
    panda = Panda() if panda is None else panda
    bore = tilted_bore() if bore is None else bore
    draw = make_pose_demos(n_demos, seed)
    draw = PoseSeedDraw(draw, draw[0][0, :3])
    models, caught = fit_models(draw.demos, learners)
    via = pose_via_points(draw.start, bore)
    tv, posts, evaluations = via.times[:, None], {}, {}
    for name, m in methods.items():
        if m.positions_only:
            posts[name] = models[m.learner].condition(tv, via.poses[:, :3], via.via_variance[:, 0, 0])
        else:
            posts[name] = models[m.learner].condition(tv, via.poses, via.via_variance)
        plan = planners[name](posts[name], plan_times("legacy"), draw.start)
        evaluations[name] = evaluate_pose_plan(panda, bore, plan, keep_log=True)
    run = SeedRun(int(seed), draw.start, via, None, evaluations, caught, wall_s=time.perf_counter() - wall,
                  cpu_s=time.process_time() - cpu, draw=draw, models=models, posteriors=posts)
    return run if keep else run.light()


# re-exported so that a wiring script needs only this module for the task's constants
__all__ += ["ALIGN_TIME", "DURATION", "INSERT_DEPTH", "PRE_INSERT"]
