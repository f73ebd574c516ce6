"""The peg-in-hole task of the paper's Section 4 as a library: scenes, demonstrations, via-point rule, evaluation.

Everything here is generated (no external data) and needs no model library: the via-point rule receives the prior
mean as a callable, and a reproduction arrives as a :class:`~robots.CartesianPlan`. Units: metres, seconds; world
frame at the Panda's base on the table (z = 0).

- Demonstrations (:func:`make_demos` in :func:`demonstration_scene`): the peg tip starts near
  :data:`START_POSITION`, moves freely, stops ``PRE_INSERT`` above a hollow cylinder standing on a 0.20 m
  pedestal and inserts the peg vertically.
- New situation (:func:`new_situation_scene`): the hole displaced (by default 20 cm down, on the table) and a box
  standing on the table, by default between the start and the cylinder and tall enough to block the demonstrated
  route. Every part is a parameter (obstacle position along the route, its size, the hole's displacement).
- Via-points (:func:`via_point_rule`): start, two points over the obstacle where the prior runs into it, above the
  hole, in the hole. It can be re-applied mid-motion (``start_time``) to a perceived scene.
- Evaluation (:func:`evaluate`): simulate a plan on the Panda, measure it with the scene's own checks, and the
  displacement under standard pushes; :func:`summarise` aggregates evaluations over seeds.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from .._checks import as_array, positive
from .._deprecation import UNSET, moved_name, renamed
from ..limits import stop_rates, stop_summary, would_stop
from ..panda import Panda
from ..plan import CartesianPlan
from ..scene import DEFAULT_CYLINDER_XY, Box, HollowCylinder, PegInHoleScene
from ..simulation import Push, SimulationLog, simulate
from .stats import finite_stats

#: Start of the demonstrated motions (peg tip), m.
START_POSITION = np.array([0.35, -0.35, 0.40])
#: Horizontal position of the cylinder axis in the demonstrations, m.
CYLINDER_XY = np.array(DEFAULT_CYLINDER_XY)

__all__ = [
    "DemoTiming", "TEACHER_TIMING", "LEGACY_TIMING", "TIMINGS", "DEFAULT_TIMING", "timing_of", "AXIS_SPACING",
    "AXIAL_VIA_VARIANCE", "HOLE_VIA_VARIANCE", "HOLE_LABELS", "HoleUncertainPosterior", "hole_via_points",
    "hole_via_variance",
    "START_POSITION", "CYLINDER_XY", "DURATION", "DEMO_DT", "PLAN_DT", "ALIGN_TIME", "PRE_INSERT", "INSERT_DEPTH",
    "CLEARANCE", "FOOTPRINT_MARGIN",
    "VIA_VARIANCE", "OBSTACLE_XY", "OBSTACLE_SIZE", "HOLE_OFFSET", "PEDESTAL_HEIGHT",
    "demonstration_scene", "new_situation_scene", "situation_scene", "moved_scene", "route_point", "rim",
    "DemoVariability", "demo_times", "plan_times", "make_demos", "check_feasible",
    "ViaPoints", "ViaTriple", "via_point_rule", "phases", "PushSpec", "push_times", "SeedSpec", "SeedDraw", "draw_seed",
    "Evaluation", "evaluate", "measure", "summarise", "APPROACH_HEIGHT", "approach_metrics", "alignment_metrics",
]

DURATION = 3.0  # s, every demonstration and reproduction of the legacy timing (LEGACY_TIMING.duration)
DEMO_DT = 0.03  # s, demonstration sampling of the legacy timing (100 samples)
PLAN_DT = 0.01  # s, control plan sampling (300 steps in the legacy timing)
ALIGN_TIME = 2.0  # s, when the demonstrator is aligned above the hole (both timings)
PRE_INSERT = 0.05  # m, tip height above the rim when aligned
INSERT_DEPTH = 0.05  # m, tip depth below the rim at the end
CLEARANCE = 0.06  # m, via-points over the obstacle: this far above its top
FOOTPRINT_MARGIN = 0.04  # m, ... where the prior path comes within this distance of the obstacle's footprint
VIA_VARIANCE = 1e-8  # m², variance of every via-point (0.1 mm standard deviation: where the robot must be)
PEDESTAL_HEIGHT = 0.20  # m, the cylinder's support in the demonstrations
#: Horizontal centre of the new situation's box, m: between the start and the cylinder.
OBSTACLE_XY = np.array([0.46, -0.06])
#: Edge lengths of the box, m: 0.42 m tall, above the demonstrated route (which passes at ~0.33-0.40 m).
OBSTACLE_SIZE = np.array([0.10, 0.10, 0.42])
#: Displacement of the cylinder from the demonstrated one in the new situation, m (20 cm down, onto the table).
HOLE_OFFSET = np.array([0.0, 0.0, -PEDESTAL_HEIGHT])
#: Height above the rim at which the approach's horizontal distance from the hole's axis is measured, m.
APPROACH_HEIGHT = 0.05


# ---------------------------------------------------------------------------------------------------- scenes
def _pedestal(x: float, y: float, height: float) -> Box:
    return Box(center=np.array([x, y, 0.5 * height]), size=np.array([0.12, 0.12, height]))


def demonstration_scene(**overrides: object) -> PegInHoleScene:
    """The demonstration situation: the cylinder on a 0.20 m pedestal at ``CYLINDER_XY``, no obstacle.

    Keyword arguments override :class:`PegInHoleScene` fields.
    """
    x, y = CYLINDER_XY
    kwargs = dict(
        cylinder=HollowCylinder(base_center=np.array([x, y, PEDESTAL_HEIGHT])),
        pedestal=_pedestal(x, y, PEDESTAL_HEIGHT),
        obstacle=None,
    )
    kwargs.update(overrides)
    return PegInHoleScene(**kwargs)


def new_situation_scene(
    obstacle_xy: Sequence[float] | np.ndarray | None = OBSTACLE_XY,
    hole_offset: Sequence[float] | np.ndarray = HOLE_OFFSET,
    obstacle_size: Sequence[float] | np.ndarray = OBSTACLE_SIZE,
    **overrides: object,
) -> PegInHoleScene:
    """A new situation: the demonstrated cylinder displaced by ``hole_offset`` and a box on the table.

    The defaults are the paper's setting: the cylinder 20 cm lower (on the table) and a 0.10 x 0.10 x 0.42 m box
    at ``OBSTACLE_XY``, tall enough to block the demonstrated route.

    Parameters
    ----------
    obstacle_xy : array-like, shape (2,), or None
        Horizontal centre of the box (it stands on the table), m; ``None``: no obstacle. See :func:`route_point`.
    hole_offset : array-like, shape (3,)
        Displacement of the cylinder's base from the demonstrated one, m. A base above the table stands on a
        pedestal.
    obstacle_size : array-like, shape (3,)
        Edge lengths of the box, m.
    **overrides
        :class:`PegInHoleScene` fields.
    """
    offset = as_array(hole_offset, (3,), "hole_offset", "displacement of the cylinder, m")
    base = np.r_[CYLINDER_XY, PEDESTAL_HEIGHT] + offset
    if base[2] < -1e-12:
        raise ValueError(f"hole_offset {offset.tolist()} puts the cylinder {-base[2]:.3f} m below the table")
    base[2] = max(base[2], 0.0)
    kwargs = dict(
        cylinder=HollowCylinder(base_center=base),
        pedestal=_pedestal(base[0], base[1], base[2]) if base[2] > 1e-12 else None,
        obstacle=None,
    )
    if obstacle_xy is not None:
        xy = as_array(obstacle_xy, (2,), "obstacle_xy", "horizontal centre of the box, m")
        size = as_array(obstacle_size, (3,), "obstacle_size", "edge lengths, m")
        kwargs["obstacle"] = Box(center=np.r_[xy, 0.5 * size[2]], size=size)
    kwargs.update(overrides)
    return PegInHoleScene(**kwargs)


def situation_scene(obstacle_fraction: float | None = None, hole_lateral: float = 0.0,
                    hole_drop: float = PEDESTAL_HEIGHT, **overrides: object) -> PegInHoleScene:
    """A new situation placed along the demonstrated route (:func:`new_situation_scene` by route coordinates).

    Parameters
    ----------
    obstacle_fraction : float, optional
        The box's centre this fraction of the way from the start to the demonstrated hole (:func:`route_point`);
        ``None``: the paper's box at ``OBSTACLE_XY``.
    hole_lateral : float, default 0
        The hole moved sideways, perpendicular to the route (positive: to the left facing the hole), m.
    hole_drop : float, default ``PEDESTAL_HEIGHT``
        The hole moved down by this much, m (the paper's 20 cm: onto the table).
    **overrides
        :func:`new_situation_scene` keywords (``obstacle_size``, :class:`PegInHoleScene` fields).
    """
    xy = OBSTACLE_XY if obstacle_fraction is None else route_point(obstacle_fraction)
    lateral = float(as_array(hole_lateral, (), "hole_lateral"))
    drop = float(as_array(hole_drop, (), "hole_drop"))
    offset = np.r_[route_point(1.0, lateral) - route_point(1.0), -drop]
    return new_situation_scene(obstacle_xy=xy, hole_offset=offset, **overrides)


def moved_scene(scene: PegInHoleScene, obstacle_by: ArrayLike = (0.0, 0.0, 0.0),
                hole_by: ArrayLike = (0.0, 0.0, 0.0)) -> PegInHoleScene:
    """``scene`` with its obstacle moved by ``obstacle_by`` and its cylinder (with its pedestal) by ``hole_by``, m.

    For a scene that changes during the motion, or a perceived one (add the perception noise to the shifts).
    """
    d_obstacle = as_array(obstacle_by, (3,), "obstacle_by", "shift of the obstacle, m")
    d_hole = as_array(hole_by, (3,), "hole_by", "shift of the cylinder, m")
    if scene.obstacle is None and np.any(d_obstacle):
        raise ValueError("obstacle_by moves an obstacle, but the scene has none")
    c = scene.cylinder
    return replace(
        scene,
        obstacle=None if scene.obstacle is None else Box(scene.obstacle.center + d_obstacle, scene.obstacle.size),
        cylinder=HollowCylinder(c.base_center + d_hole, c.inner_radius, c.wall_thickness, c.height),
        pedestal=None if scene.pedestal is None else Box(scene.pedestal.center + d_hole, scene.pedestal.size))


def route_point(fraction: float, lateral: float = 0.0) -> np.ndarray:
    """Horizontal point ``fraction`` of the way from the start to the demonstrated cylinder's axis, (2,), m.

    ``lateral`` moves it perpendicular to that line (positive: to the left when facing the cylinder), m. Use it to
    place an obstacle along the demonstrated route: ``new_situation_scene(obstacle_xy=route_point(0.5))``.
    """
    fraction = float(as_array(fraction, (), "fraction"))
    lateral = float(as_array(lateral, (), "lateral"))
    d = CYLINDER_XY - START_POSITION[:2]
    normal = np.array([-d[1], d[0]]) / np.linalg.norm(d)
    return START_POSITION[:2] + fraction * d + lateral * normal


def rim(scene: PegInHoleScene) -> np.ndarray:
    """Centre of the cylinder's top opening, (3,)."""
    return scene.insertion_target(0.0)


# ---------------------------------------------------------------------------------------------------- timing
def _minimum_jerk_integral(s: np.ndarray) -> np.ndarray:
    """∫₀ˢ of the minimum-jerk profile: s⁴ (5/2 − 3 s + s²); 1/2 at s = 1."""
    s = np.clip(s, 0.0, 1.0)
    return s**4 * (2.5 - 3.0 * s + s**2)


@dataclass(frozen=True)
class DemoTiming:
    """When the demonstrator does what: the approach, the slow-down above the hole and the insertion (s, m, m/s).

    Two timings are defined (:data:`TIMINGS`):

    - ``"teacher"`` (:data:`TEACHER_TIMING`, the gentle-insertion controls'), as a person teaches it: the approach to
      ``PRE_INSERT`` above the rim in ``approach`` s; a slow-down to ``contact_height`` above the rim in
      ``slow_down`` s (minimum jerk, to rest); the insertion at ``insertion_speed`` through the rim down to
      ``rim_depth`` below it (the chamfer and the bore's mouth), then at ``bore_speed`` to ``INSERT_DEPTH`` below
      the rim; each change of speed a minimum-jerk velocity profile of ``ramp`` s; the peg held there until
      ``duration``. The rim is crossed at ``insertion_speed``. A reproduction's plan ends ``plan_hold`` s after the
      insertion (:attr:`plan_duration`); the demonstrations' longer hold is the horizon of a search
      (:mod:`robots.peg.search`), which plans to ``duration``.
    - ``"legacy"`` (:data:`LEGACY_TIMING`: the timing of the earlier tables): the approach in 2 s, then one
      minimum-jerk descent from ``PRE_INSERT`` above to ``INSERT_DEPTH`` below the rim in 1 s (0.19 m/s at the
      rim); 3 s in all, plans too.

    ``insertion_speed=None`` is the legacy descent. Demonstrations have ``n_samples`` samples, every
    ``duration / n_samples`` s.
    """

    name: str = "teacher"
    approach: float = ALIGN_TIME
    slow_down: float = 0.6
    contact_height: float = 0.005
    insertion_speed: float | None = 0.01
    rim_depth: float = 0.003
    bore_speed: float = 0.03
    ramp: float = 0.2
    duration: float = 9.5
    n_samples: int = 100
    plan_hold: float = 0.5

    def __post_init__(self):
        for name in ("approach", "slow_down", "contact_height", "rim_depth", "bore_speed", "ramp", "duration",
                     "plan_hold"):
            object.__setattr__(self, name, positive(getattr(self, name), f"DemoTiming.{name}", allow_zero=True))
        if self.insertion_speed is not None:
            object.__setattr__(self, "insertion_speed", positive(self.insertion_speed, "DemoTiming.insertion_speed"))
            positive(self.bore_speed, "DemoTiming.bore_speed")
            positive(self.ramp, "DemoTiming.ramp")
            v, w, r = self.insertion_speed, self.bore_speed, self.ramp
            if self.contact_height < 0.5 * v * r:
                raise ValueError("DemoTiming.contact_height is shorter than the speed ramp: the rim would be crossed "
                                 "before the insertion speed is reached")
            if self._travel - self._rim_travel < 0.5 * r * (v + w) + 0.5 * w * r:
                raise ValueError("DemoTiming: the bore is too short for the ramps to bore_speed and back")
        if self.insertion_end > self.duration + 1e-9:
            raise ValueError(f"DemoTiming: the insertion ends at {self.insertion_end:.3f} s, after the duration "
                             f"{self.duration} s")

    @classmethod
    def legacy(cls) -> DemoTiming:
        """The earlier tables' timing: 2 s approach, 1 s minimum-jerk insertion, 3 s."""
        return cls("legacy", ALIGN_TIME, 0.0, PRE_INSERT, None, 0.0, 0.0, 0.0, DURATION, 100)

    @property
    def plan_duration(self) -> float:
        """A reproduction's horizon, s: ``plan_hold`` after the insertion's end (at most ``duration``); the legacy
        timing's ``duration``."""
        if self.insertion_speed is None:
            return self.duration
        return min(self.duration, self.insertion_end + self.plan_hold)

    @property
    def dt(self) -> float:
        """Demonstration sampling step, s."""
        return self.duration / self.n_samples

    @property
    def insertion_start(self) -> float:
        """When the slow insertion starts (the tip ``contact_height`` above the rim, at rest), s."""
        return self.approach + self.slow_down

    @property
    def _travel(self) -> float:
        return self.contact_height + INSERT_DEPTH

    @property
    def _rim_travel(self) -> float:
        return self.contact_height + self.rim_depth

    def _phases(self) -> tuple[np.ndarray, np.ndarray]:
        """Durations and distances of the insertion's five phases (ramp up, rim, change, bore, ramp down)."""
        v, w, r = self.insertion_speed, self.bore_speed, self.ramp
        d_rim = self._rim_travel - 0.5 * v * r
        d_bore = self._travel - self._rim_travel - 0.5 * r * (v + w) - 0.5 * w * r
        return (np.array([r, d_rim / v, r, d_bore / w, r]),
                np.array([0.5 * v * r, d_rim, 0.5 * r * (v + w), d_bore, 0.5 * w * r]))

    @property
    def insertion_end(self) -> float:
        """When the tip reaches ``INSERT_DEPTH`` below the rim, s."""
        if self.insertion_speed is None:
            return self.duration
        return self.insertion_start + float(self._phases()[0].sum())

    @property
    def rim_time(self) -> float:
        """When the demonstrated tip crosses the rim, s."""
        if self.insertion_speed is None:
            return self.approach + 0.5 * (self.duration - self.approach)  # PRE_INSERT = INSERT_DEPTH: half-way
        v = self.insertion_speed
        return self.insertion_start + self.ramp + (self.contact_height - 0.5 * v * self.ramp) / v

    @property
    def rim_speed(self) -> float:
        """The demonstrated tip's speed at the rim, m/s."""
        if self.insertion_speed is None:
            return 1.875 * (PRE_INSERT + INSERT_DEPTH) / (self.duration - self.approach)  # minimum jerk's peak
        return self.insertion_speed

    @property
    def peak_speed(self) -> float:
        """The demonstrated tip's largest speed after the approach (in the bore), m/s."""
        if self.insertion_speed is None:
            return self.rim_speed
        return max(self.bore_speed, self.insertion_speed, 1.875 * (PRE_INSERT - self.contact_height) / self.slow_down)

    def descent(self, t: ArrayLike) -> np.ndarray:
        """Fraction of the descent from ``PRE_INSERT`` above to ``INSERT_DEPTH`` below the rim done at ``t``, in
        [0, 1] (0 before the approach's end)."""
        t = np.asarray(t, float)
        if self.insertion_speed is None:
            return _minimum_jerk((t - self.approach) / (self.duration - self.approach))
        first = (PRE_INSERT - self.contact_height) * _minimum_jerk((t - self.approach) / max(self.slow_down, 1e-12))
        v, w, r = self.insertion_speed, self.bore_speed, self.ramp
        durations, distances = self._phases()
        starts, done = np.r_[0.0, np.cumsum(durations)], np.r_[0.0, np.cumsum(distances)]
        tau = np.clip(t - self.insertion_start, 0.0, starts[-1])
        phase = np.clip(np.searchsorted(starts, tau, side="right") - 1, 0, 4)
        u = np.clip((tau - starts[phase]) / durations[phase], 0.0, 1.0)
        within = np.select([phase == 0, phase == 1, phase == 2, phase == 3],
                           [v * r * _minimum_jerk_integral(u), v * (tau - starts[1]),
                            v * r * u + (w - v) * r * _minimum_jerk_integral(u), w * (tau - starts[3])],
                           w * r * (u - _minimum_jerk_integral(u)))
        d = np.where(t > self.insertion_start, done[phase] + within, 0.0)
        return (first + np.minimum(d, self._travel)) / (PRE_INSERT + INSERT_DEPTH)

    def height(self, t: ArrayLike) -> np.ndarray:
        """The demonstrated tip's height above the rim at ``t`` >= ``approach``, m."""
        return PRE_INSERT - (PRE_INSERT + INSERT_DEPTH) * self.descent(t)

    def scaled_speed(self, factor: float) -> DemoTiming:
        """The same timing with both insertion speeds times ``factor`` (a demonstrator's own pace)."""
        if self.insertion_speed is None:
            return self
        return replace(self, insertion_speed=self.insertion_speed * factor, bore_speed=self.bore_speed * factor)

    def to_dict(self) -> dict:
        """JSON-ready fields and the derived times and speeds."""
        return {"name": self.name, "approach_s": self.approach, "slow_down_s": self.slow_down,
                "contact_height_m": self.contact_height, "insertion_speed_m_per_s": self.insertion_speed,
                "rim_depth_m": self.rim_depth, "bore_speed_m_per_s": self.bore_speed,
                "ramp_s": self.ramp, "duration_s": self.duration, "n_samples": self.n_samples,
                "insertion_start_s": self.insertion_start, "rim_time_s": self.rim_time,
                "insertion_end_s": self.insertion_end, "plan_duration_s": self.plan_duration,
                "rim_speed_m_per_s": self.rim_speed,
                "peak_insertion_speed_m_per_s": self.peak_speed}


#: The teacher's timing, the peg task's default: approach 2 s, slow-down 0.6 s to 5 mm above the rim, 1 cm/s through
#: the rim to 3 mm below it, 3 cm/s in the bore, at the end depth by 5.2 s; plans end 0.5 s later, the
#: demonstrations hold to 9.5 s (a search's horizon).
TEACHER_TIMING = DemoTiming()
#: The timing of the earlier tables (3 s, 0.19 m/s at the rim).
LEGACY_TIMING = DemoTiming.legacy()
#: The timings by name.
TIMINGS = {"teacher": TEACHER_TIMING, "legacy": LEGACY_TIMING}
#: The default timing of the peg task (``"legacy"`` reproduces the earlier tables).
DEFAULT_TIMING = "teacher"


def timing_of(timing: str | DemoTiming) -> DemoTiming:
    """The :class:`DemoTiming` named ``timing`` (a key of :data:`TIMINGS`), or ``timing`` itself."""
    if isinstance(timing, DemoTiming):
        return timing
    if timing not in TIMINGS:
        raise ValueError(f"timing is {timing!r}, expected one of {sorted(TIMINGS)} or a DemoTiming")
    return TIMINGS[timing]


# ---------------------------------------------------------------------------------------------------- demos
def _minimum_jerk(s: np.ndarray) -> np.ndarray:
    s = np.clip(s, 0.0, 1.0)
    return s**3 * (10 - 15 * s + 6 * s**2)


def _bump(s: np.ndarray) -> np.ndarray:
    """64 s³ (1 − s)³ on [0, 1]: zero with zero slope and curvature at both ends, 1 at s = ½."""
    s = np.clip(s, 0.0, 1.0)
    return 64.0 * s**3 * (1.0 - s) ** 3


@dataclass(frozen=True)
class DemoVariability:
    """Standard deviations of the demonstrator's variability (metres; timing as a fraction of the duration)."""

    lateral: float = 0.035  # sideways deviation in the middle of the free motion
    height: float = 0.02  # deviation of the height of the arc (mean arc 3 cm)
    start: float = 0.01  # start position
    timing: float = 0.08  # time warp of the free motion
    alignment: float = 0.0015  # position above the hole and at the end: small, the task is precise here
    insertion_speed: float = 0.05  # the teacher's insertion speed, relative (clipped to ±2.5 σ); not in "legacy"
    slow_down: float = 0.05  # the teacher's slow-down duration, relative (clipped to ±2.5 σ); not in "legacy"

    def __post_init__(self):
        for name in ("lateral", "height", "start", "timing", "alignment", "insertion_speed", "slow_down"):
            object.__setattr__(self, name, positive(getattr(self, name), f"DemoVariability.{name}", allow_zero=True))
        if max(self.insertion_speed, self.slow_down) >= 0.3:
            raise ValueError("DemoVariability.insertion_speed and slow_down must be below 0.3 (relative)")

    def scaled(self, factor: float) -> DemoVariability:
        """Every standard deviation times ``factor`` (e.g. 0.5 or 2)."""
        f = positive(factor, "factor", allow_zero=True)
        return DemoVariability(self.lateral * f, self.height * f, self.start * f, self.timing * f, self.alignment * f,
                               min(self.insertion_speed * f, 0.29), min(self.slow_down * f, 0.29))


def demo_times(timing: str | DemoTiming = DEFAULT_TIMING) -> np.ndarray:
    """Sample times of every demonstration, shape (n_samples,): dt · (1, …, n_samples) (legacy: DEMO_DT · (1, …,
    100))."""
    timing = timing_of(timing)
    if timing.insertion_speed is None and timing.duration == DURATION:
        return DEMO_DT * np.arange(1, int(round(DURATION / DEMO_DT)) + 1)  # the legacy samples, bit for bit
    return timing.dt * np.arange(1, timing.n_samples + 1)


def plan_times(timing: str | DemoTiming = DEFAULT_TIMING, duration: float | None = None) -> np.ndarray:
    """Times of a reproduction's plan: 0, PLAN_DT, …, ``duration`` (default: the timing's
    :attr:`~DemoTiming.plan_duration`; 301 times in the legacy timing)."""
    end = timing_of(timing).plan_duration if duration is None else positive(duration, "duration")
    return PLAN_DT * np.arange(int(round(end / PLAN_DT)) + 1)


def make_demos(n_demos: int = 3, random_state: int | np.random.Generator | None = 0,
               variability: DemoVariability = DemoVariability(),
               scene: PegInHoleScene | None = None, *, rng: object = UNSET,
               timing: str | DemoTiming = DEFAULT_TIMING) -> list[np.ndarray]:
    """Time-aligned demonstrations of the peg-tip position, each (n_samples, 3) (times :func:`demo_times`).

    Free motion from the start to ``PRE_INSERT`` above the rim (0 ≤ t ≤ ``ALIGN_TIME``: a minimum-jerk transport
    with a random sideways and upward arc and a random time warp), then the vertical insertion to ``INSERT_DEPTH``
    below the rim with the ``timing``'s profile (:class:`DemoTiming`: ``"teacher"``, the teacher's slow-down above
    the hole and 1 cm/s through the rim; ``"legacy"``, the default: one minimum-jerk descent in 1 s, the earlier
    tables' demonstrations, bit for bit). Variability is large in the free motion and millimetric near the hole.
    ``scene`` defaults to :func:`demonstration_scene`. ``random_state``: a seed or a generator (formerly
    ``rng``, which still works with a DeprecationWarning).
    """
    random_state = renamed("rng", "random_state", rng, random_state, "make_demos", 0)
    if isinstance(n_demos, bool) or not isinstance(n_demos, (int, np.integer)) or n_demos < 1:
        raise ValueError(f"n_demos must be a positive integer, got {n_demos!r}")
    if not isinstance(variability, DemoVariability):
        raise TypeError(f"variability must be a robots.peg_in_hole.DemoVariability, got {type(variability).__name__}")
    timing = timing_of(timing)
    rng = np.random.default_rng(random_state)
    top = rim(demonstration_scene() if scene is None else scene)
    t = demo_times(timing)
    free = t <= timing.approach
    s_free = t / timing.approach
    descent = timing.descent(t)
    demos = []
    for _ in range(n_demos):
        if timing.insertion_speed is not None:  # the teacher's own pace (the legacy demonstrations draw nothing)
            pace = np.clip(rng.standard_normal(2), -2.5, 2.5) * [variability.insertion_speed, variability.slow_down]
            own = replace(timing.scaled_speed(1.0 + pace[0]), slow_down=timing.slow_down * (1.0 + pace[1]))
            descent = own.descent(t)
        start = START_POSITION + variability.start * rng.standard_normal(3)
        above = top + np.r_[variability.alignment * rng.standard_normal(2), PRE_INSERT]
        end = np.r_[above[:2] + 0.3 * variability.alignment * rng.standard_normal(2), top[2] - INSERT_DEPTH]
        warp = variability.timing * rng.standard_normal()
        s = np.clip(s_free + warp * np.sin(np.pi * s_free) / np.pi, 0.0, 1.0)  # monotone for |warp| < 1
        direction = (above - start)[:2] / np.linalg.norm((above - start)[:2])
        arc = np.r_[-direction[1], direction[0], 0.0] * variability.lateral * rng.standard_normal()
        arc[2] = 0.03 + variability.height * rng.standard_normal()
        path = start + np.outer(_minimum_jerk(s), above - start) + np.outer(_bump(s), arc)
        path[~free] = above + np.outer(descent[~free], end - above)
        demos.append(path)
    return demos


def check_feasible(panda: Panda, path: np.ndarray, every: int = 5) -> np.ndarray:
    """Inverse kinematics with the peg vertical along a tip path (every ``every``-th sample), warm-started.

    Returns the joint configurations (n, 7); raises ``robots.IKError`` where a point is out of reach.
    """
    path = as_array(path, (-1, 3), "path", "peg-tip positions, m")
    q = panda.q_home
    out = []
    for p in path[::every]:
        q = panda.inverse_kinematics(p, panda.vertical_rotation, q0=q)
        out.append(q)
    return np.array(out)


# ---------------------------------------------------------------------------------------------------- via-points
class ViaTriple(NamedTuple):
    """Via-points as every model's ``condition(x_via, y_via, via_variance)`` takes them: ``model.condition(*via)``.

    x : (V, 1) times, s; y : (V, D) positions, m; via_variance : (V,) variances, m².
    """

    x: np.ndarray
    y: np.ndarray
    via_variance: np.ndarray


@dataclass
class ViaPoints:
    """Via-points of a situation: times (V,), positions (V, 3), labels and variances (V,).

    Unpacks as a :class:`ViaTriple` into any model's ``condition``: ``model.condition(*via)``, or
    ``model.condition(*via.without("above-hole"))``; the labels stay alongside.
    """

    times: np.ndarray
    positions: np.ndarray
    labels: list[str]
    via_variance: np.ndarray

    @property
    def triple(self) -> ViaTriple:
        """(x (V, 1), y (V, 3), via_variance (V,)): the arguments of ``condition``."""
        return ViaTriple(self.times[:, None], self.positions, self.via_variance)

    def __iter__(self):
        return iter(self.triple)

    @property
    def noise(self) -> np.ndarray:
        """Deprecated name of :attr:`via_variance`."""
        warnings.warn("ViaPoints.noise is deprecated, use ViaPoints.via_variance", DeprecationWarning, stacklevel=2)
        return self.via_variance

    def without(self, label: str) -> ViaPoints:
        """The via-points without those labelled ``label``."""
        return self.subset([lab != label for lab in self.labels])

    def subset(self, keep: ArrayLike) -> ViaPoints:
        """The via-points where ``keep`` (V,) is true, in order (every field, the variances as they are)."""
        keep = np.flatnonzero(np.asarray(keep, bool))
        return ViaPoints(self.times[keep], self.positions[keep], [self.labels[i] for i in keep],
                         self.via_variance[keep])

    def is_hole(self) -> np.ndarray:
        """(V,) bool: the via-points of the hole (labels in :data:`HOLE_LABELS`)."""
        return np.array([lab in HOLE_LABELS for lab in self.labels], dtype=bool)

    def time_of(self, label: str) -> float:
        """Time of the via-point labelled ``label`` (``ValueError`` when absent)."""
        if label not in self.labels:
            raise ValueError(f"no via-point labelled {label!r} (labels: {self.labels})")
        return float(self.times[self.labels.index(label)])

    def to_dict(self) -> dict:
        """JSON-ready times, positions and labels."""
        return {"times": self.times.tolist(), "positions": self.positions.tolist(), "labels": list(self.labels)}


def via_point_rule(prior_mean: Callable[[np.ndarray], np.ndarray], start: np.ndarray, scene: PegInHoleScene,
                   via_variance: float = VIA_VARIANCE, jitter: np.ndarray | None = None, *, start_time: float = 0.0,
                   obstacle_out_time: float | None = None, noise: float = UNSET,
                   timing: str | DemoTiming = DEFAULT_TIMING, hole_variance: ArrayLike | None = None) -> ViaPoints:
    """The via-point rule, computed from the scene and the prior, the same for every method.

    1. ``start`` (t = ``start_time``, 0 before the motion): the robot's peg-tip position.
    2. ``obstacle-in`` / ``obstacle-out``: the first and last times at which the prior mean (the GMR mean, the
       demonstrations' average shared by all methods) comes within ``FOOTPRINT_MARGIN`` of the obstacle's
       footprint; there, the prior's horizontal position lifted to ``CLEARANCE`` above the obstacle's top. Points
       at or before ``start_time`` are dropped (re-planning mid-motion).
    3. ``above-hole`` (t = ``ALIGN_TIME``): ``PRE_INSERT`` above the rim, on the hole's axis. Only the
       "MOGP + above-hole" reproduction uses it (the paper's remark); the others use ``without("above-hole")``.
    4. ``end`` (t = the timing's ``insertion_end``; ``DURATION`` in the legacy timing): ``INSERT_DEPTH`` below
       the rim, on the hole's axis.
    5. The teacher's timing adds the insertion axis (:func:`hole_via_points`): they carry the demonstrated slow
       insertion to the perceived hole (with ``end`` alone the descent bends within a kernel lengthscale).

    The hole's via-points take ``hole_variance`` (3, 3) when given (e.g. :func:`hole_via_variance`); in the
    teacher's timing they default to ``HOLE_VIA_VARIANCE`` on every axis (firm: the posterior passes the axis).

    Parameters
    ----------
    prior_mean : callable, x (n, 1) -> mean (n, 3)
    start : array-like, shape (3,)
    scene : PegInHoleScene
        The situation (or the perceived one).
    via_variance : float
        Variance of every via-point, m² (``VIA_VARIANCE``: 0.1 mm standard deviation). Formerly ``noise``, which
        still works with a DeprecationWarning.
    jitter : array-like, shape (2, 3), optional
        Offsets added to the two obstacle via-points (robustness runs).
    start_time : float, default 0
        Time of the ``start`` via-point, s (the current time when re-planning).
    obstacle_out_time : float, optional
        Moves the ``obstacle-out`` via-point to this time (the prior's position then, lifted over the obstacle).
    timing : str or DemoTiming, default DEFAULT_TIMING
        The demonstrations' timing (:func:`timing_of`): when the hole's via-points are.
    hole_variance : array-like, shape (3, 3), optional
        m²; the returned ``via_variance`` is then (V, 3, 3), else (V,).
    """
    start = as_array(start, (3,), "start", "peg-tip position, m")
    via_variance = positive(renamed("noise", "via_variance", noise, via_variance, "via_point_rule", VIA_VARIANCE),
                            "via_variance", allow_zero=True)
    start_time = positive(start_time, "start_time", allow_zero=True)
    timing = timing_of(timing)
    if start_time >= timing.approach:
        raise ValueError(f"start_time={start_time} s is not before the alignment time {timing.approach} s")
    t = np.linspace(0.0, timing.duration, 601)
    mean = prior_mean(t[:, None])
    times, points, labels = [start_time], [start], ["start"]
    box = scene.obstacle
    if box is not None:
        half = box.size[:2] / 2 + FOOTPRINT_MARGIN
        inside = np.flatnonzero(np.all(np.abs(mean[:, :2] - box.center[:2]) <= half, axis=1))
        if inside.size:
            height = box.upper[2] + CLEARANCE
            i_out = inside[-1]
            if obstacle_out_time is not None:
                i_out = int(np.argmin(np.abs(t - positive(obstacle_out_time, "obstacle_out_time"))))
            for k, (label, i) in enumerate((("obstacle-in", inside[0]), ("obstacle-out", i_out))):
                if t[i] > start_time:
                    times.append(t[i])
                    points.append(np.r_[mean[i, :2], height] + (0.0 if jitter is None else jitter[k]))
                    labels.append(label)
    top, n_task = rim(scene), len(times)
    for label, when, height in hole_via_points(timing):
        times.append(when)
        points.append(top + [0.0, 0.0, height])
        labels.append(label)
    return ViaPoints(np.array(times), np.array(points), labels,
                     _via_variances(len(times), n_task, via_variance, hole_variance, timing))


def _via_variances(n: int, n_task: int, via_variance: float, hole_variance: ArrayLike | None,
                   timing: DemoTiming) -> np.ndarray:
    """(n,) ``via_variance``; or (n, 3, 3) with the hole's via-points (from ``n_task`` on) at ``hole_variance``
    (the teacher's timing by default: ``HOLE_VIA_VARIANCE``, firm)."""
    if hole_variance is None and timing.insertion_speed is not None:
        hole_variance = HOLE_VIA_VARIANCE * np.eye(3)
    if hole_variance is None:
        return np.full(n, via_variance)
    cov = as_array(hole_variance, (3, 3), "hole_variance", "covariance of the hole's via-points, m²")
    variance = np.broadcast_to(via_variance * np.eye(3), (n, 3, 3)).copy()
    variance[n_task:] = cov
    return variance


#: Seconds between the ``axis`` via-points of the teacher's insertion (:func:`via_point_rule`). Between two
#: via-points the posterior mean falls back towards the prior's, which is 0.2 m away (the demonstrated hole), the more
#: so where the mixture's weights h_ℓ pass from one component to the next; at 0.25 s it left the demonstrated
#: profile by 4-6 mm along the axis and by 52 mm in one of six seeds, at 0.1 s by up to 3.6 mm, at 0.05 s (an eighth
#: of the shortest fitted lengthscale, about 0.4 s) by at most 0.45 mm.
AXIS_SPACING = 0.05


def hole_via_points(timing: str | DemoTiming = DEFAULT_TIMING) -> list[tuple[str, float, float]]:
    """The via-points of the hole as (label, time s, height above the rim m), in time order (see
    :func:`via_point_rule`)."""
    timing = timing_of(timing)
    if timing.insertion_speed is None:
        return [("above-hole", timing.approach, PRE_INSERT), ("end", timing.duration, -INSERT_DEPTH)]
    named = [("above-hole", timing.approach, PRE_INSERT), ("rim", timing.insertion_start, timing.contact_height),
             ("end", timing.insertion_end, -INSERT_DEPTH)]
    if timing.duration > timing.insertion_end + AXIS_SPACING / 2:
        named.append(("hold", timing.duration, -INSERT_DEPTH))
    n = int(np.floor((timing.duration - timing.approach) / AXIS_SPACING + 1e-9))
    axis = [timing.approach + k * AXIS_SPACING for k in range(1, n + 1)]
    axis = [("axis", w, float(timing.height(w))) for w in axis
            if min(abs(w - when) for _, when, _ in named) > AXIS_SPACING / 4]
    return sorted(named + axis, key=lambda v: v[1])


#: Variance of the hole's via-points in the teacher's timing, every axis, m² (1 µm standard deviation). A via-point
#: of variance s_v² at distance |y − m| from a prior of variance s_p² is missed by about |y − m| s_v² / s_p²
#: (the miss rule of gmrgp's ``ViaResiduals``): the new hole is 0.2 m from the demonstrated one and the prior's
#: variance in the bore is 1e-6 m² or less, so ``VIA_VARIANCE`` (1e-8) misses the axis by 2-4 mm (sideways too: the
#: outputs are correlated) and puts the reference on the bore's wall; 1e-12 keeps the miss below 0.05 mm, a quarter
#: of the tightest clearance (0.2 mm). The plan's stiffness does not change: the planner clips variances at 1 mm².
HOLE_VIA_VARIANCE = 1e-12
#: Variance of the hole's via-points along the insertion axis when their lateral variance is perception's
#: (:func:`hole_via_variance`), m²: ``HOLE_VIA_VARIANCE``.
AXIAL_VIA_VARIANCE = HOLE_VIA_VARIANCE


def hole_via_variance(covariance: ArrayLike, axial_variance: float = AXIAL_VIA_VARIANCE,
                      axis: ArrayLike = (0.0, 0.0, 1.0)) -> np.ndarray:
    """The via-point covariance of the hole from what perception reports: its lateral part and a firm axis.

    ``P C P + axial_variance a aᵀ`` with ``P = I − a aᵀ`` the projection onto the plane across the insertion
    axis ``a``: sideways the via-points are as uncertain as perception says the hole is (the posterior, hence the
    plan, is compliant there); along the axis they keep ``axial_variance`` (default ``AXIAL_VIA_VARIANCE``: firm, so the
    plan pushes the peg in; the rim or the floor take up a depth error, and the controller's lead limit bounds
    what it costs in force). The lateral–axial cross-covariance is dropped.

    Parameters
    ----------
    covariance : array-like, shape (3, 3)
        Perception's covariance of the hole's position, m² (:attr:`robots.perception.PerceptionReport.covariance`).
    axial_variance : float, default AXIAL_VIA_VARIANCE
        m².
    axis : array-like, shape (3,)
        The insertion axis (normalised here).
    """
    c = as_array(covariance, (3, 3), "covariance", "perception covariance, m²")
    if not np.allclose(c, c.T, atol=1e-15) or np.linalg.eigvalsh(0.5 * (c + c.T))[0] < -1e-15:
        raise ValueError("covariance must be symmetric positive semi-definite")
    a = as_array(axis, (3,), "axis", "insertion axis")
    norm = np.linalg.norm(a)
    if norm == 0:
        raise ValueError("axis must be a non-zero vector")
    a = a / norm
    p = np.eye(3) - np.outer(a, a)
    return p @ c @ p + positive(axial_variance, "axial_variance", allow_zero=True) * np.outer(a, a)


def phases(via: ViaPoints) -> dict[str, tuple[float, float]]:
    """Time intervals of the task's phases (free, obstacle, approach, insertion), from the via-points."""
    t_in, t_out = via.time_of("obstacle-in"), via.time_of("obstacle-out")
    return {"free": (0.1, t_in - 0.15), "obstacle": (t_in - 0.1, t_out + 0.1),
            "approach": (t_out + 0.15, via.time_of("above-hole")), "insertion": (via.time_of("above-hole"),
                                                                                float(via.times.max()))}


HOLE_LABELS = ("above-hole", "rim", "axis", "end", "hold", "lift")


class HoleUncertainPosterior:
    """A posterior whose hole via-points are where perception sees the hole, with perception's uncertainty of that
    position carried into its covariance.

    The posterior mean is linear in the via-points' positions, so moving every hole via-point (those labelled
    :data:`HOLE_LABELS`) by ε moves the mean by ``W(x) ε`` with ``W(x) = ∂ mean(x) / ∂ hole`` (n, D, D'), exactly
    what conditioning with the hole ``ε`` away gives (computed here so: one conditioning per lateral axis, the hole
    moved by ``step``). If the hole is at the perceived position plus ε, ε ~ N(0, C) (perception's covariance,
    lateral axes), the plan's distribution is the posterior's with the covariance ``Σ(x) + W(x) C W(x)ᵀ``: compliant
    sideways where the hole is uncertain, and as before far from it (W vanishes there). The mean is the posterior's.

    Conditioning a model can only shrink its covariance; a via-point's variance therefore cannot make the plan
    softer than the prior (docs/contact.md): this is the hole's uncertainty propagated instead.

    Parameters
    ----------
    model : object with ``condition`` (and its posteriors with ``predict``)
    via : ViaPoints
        The via-points, the hole's at the perceived hole.
    covariance : array-like, shape (3, 3)
        Perception's covariance of the hole's position, m²; its lateral block (x, y) is used (the depth is taken
        up by contact, :func:`hole_via_variance`).
    step : float, default 1e-3
        m, the hole's shift for W (the result does not depend on it but for rounding).
    """

    def __init__(self, model: object, via: ViaPoints, covariance: ArrayLike, step: float = 1e-3):
        cov = as_array(covariance, (3, 3), "covariance", "perception covariance, m²")
        self.covariance = cov[:2, :2].copy()
        self.step = positive(step, "step")
        hole = via.is_hole()
        if not hole.any():
            raise ValueError(f"via has no hole via-point (labels {via.labels})")
        self.via = via
        self.posterior = model.condition(*via)
        shifted = []
        for axis in range(2):
            y = via.positions.copy()
            y[hole, axis] += self.step
            shifted.append(model.condition(via.times[:, None], y, via.via_variance))
        self.shifted = shifted

    @classmethod
    def _from_parts(cls, posterior, shifted, covariance, step, via):
        out = cls.__new__(cls)
        out.posterior, out.shifted, out.covariance, out.step, out.via = posterior, shifted, covariance, step, via
        return out

    def predict(self, x: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Mean (n, D) and covariance (n, D, D) with the hole's uncertainty: ``Σ + W C Wᵀ``."""
        mean, cov = self.posterior.predict(x)
        w = np.stack([(s.predict(x)[0] - mean) / self.step for s in self.shifted], axis=2)  # (n, D, 2)
        return mean, cov + np.einsum("nij,jk,nlk->nil", w, self.covariance, w)

    def sensitivity(self, x: ArrayLike) -> np.ndarray:
        """``W(x)`` (n, D, 2): how the mean moves per metre of the hole's lateral shift."""
        mean = self.posterior.predict(x)[0]
        return np.stack([(s.predict(x)[0] - mean) / self.step for s in self.shifted], axis=2)

    def condition(self, x_via: ArrayLike, y_via: ArrayLike, via_variance: ArrayLike | None = None
                  ) -> HoleUncertainPosterior:
        """The same conditioned on more (not the hole's) via-points: every part conditioned on them."""
        return self._from_parts(self.posterior.condition(x_via, y_via, via_variance),
                                [s.condition(x_via, y_via, via_variance) for s in self.shifted], self.covariance,
                                self.step, self.via)


# ---------------------------------------------------------------------------------------------------- seeds
@dataclass(frozen=True)
class PushSpec:
    """A standard push: ``force`` N along +x (across the motion) for ``duration`` s."""

    force: float = 10.0
    duration: float = 0.2
    window: float = 0.5  # s after the push's start over which the displacement is measured


def push_times(prior_covariance: Callable[[np.ndarray], np.ndarray], via: ViaPoints) -> dict[str, float]:
    """The two standard pushes: where the demonstrations vary most in the free motion, and at a via-point.

    ``free``: the time in [0.2, t_obstacle-in − 0.3] s where the prior covariance (callable x (n, 1) -> (n, 3, 3),
    e.g. the GMR's) has the largest trace; ``via-point``: starting 0.1 s before the ``obstacle-in`` via-point.
    """
    t_in = via.time_of("obstacle-in")
    t = np.linspace(0.2, max(t_in - 0.3, 0.25), 60)
    cov = prior_covariance(t[:, None])
    return {"free": float(t[np.argmax(np.trace(cov, axis1=1, axis2=2))]), "via-point": t_in - 0.1}


@dataclass(frozen=True)
class SeedSpec:
    """What varies from one robustness run to the next, and the stated ranges."""

    seed: int = 0
    start_jitter: float = 0.02  # m, uniform in ±start_jitter on each axis
    via_jitter: float = 0.01  # m, uniform in ±via_jitter on each axis, obstacle via-points
    timing: str = DEFAULT_TIMING  # the demonstrations' timing, a key of TIMINGS ("legacy": the earlier tables)


@dataclass(frozen=True, eq=False)
class SeedDraw:
    """What one robustness run draws: demonstrations (3 of (100, 3)), start (3,), obstacle via-point jitter (2, 3)."""

    demos: list[np.ndarray]
    start: np.ndarray
    via_jitter: np.ndarray
    timing: str = DEFAULT_TIMING  # the demonstrations' timing (a key of TIMINGS)


def draw_seed(spec: SeedSpec, variability: DemoVariability = DemoVariability(), n_demos: int = 3) -> SeedDraw:
    """Demonstrations, new start and via-point jitter of one robustness run (one generator, seeded by ``spec``)."""
    rng = np.random.default_rng(spec.seed)
    demos = make_demos(n_demos, rng, variability, timing=spec.timing)
    start = START_POSITION + rng.uniform(-spec.start_jitter, spec.start_jitter, 3)
    jitter = rng.uniform(-spec.via_jitter, spec.via_jitter, (2, 3))
    return SeedDraw(demos, start, jitter, timing_of(spec.timing).name)


# ---------------------------------------------------------------------------------------------------- evaluation
@dataclass(eq=False)
class Evaluation:
    """The measured outcome of one reproduction (see :func:`evaluate`); :meth:`to_dict` gives the JSON numbers.

    ``success`` is the insertion (entered from above, no wall contact, ended below the rim); ``task_success`` adds
    no collision with the obstacle. Clearances, errors and speeds in m and m/s; ``stiffness`` per phase as the
    plan's acceleration gain (1/s²) and the physical stiffness (N/m), mean eigenvalues. ``push_displacement``
    (m) and ``push_saturation`` (control steps after the push's start at which the pushed run clipped a torque
    and the unpushed one did not) per push, ``None`` without pushes.
    """

    success: bool
    task_success: bool
    insertion_reasons: list[str]
    entered_from_top: bool
    wall_contact: bool
    obstacle_collision: bool
    obstacle_clearance: float
    min_clearance: float
    via_point_error: dict[str, float]
    stiffness: dict[str, dict[str, float]]
    torque_saturation: int
    peak_speed: float
    rim_speed: float | None  # None: never below the rim
    tracking_rms: float
    push_displacement: dict[str, float] | None = None
    push_saturation: dict[str, int] | None = None
    approach_angle_deg: float | None = None  # see approach_metrics; None: never descends through the rim's plane
    axis_distance_above_rim: float | None = None  # m, see approach_metrics
    height_above_rim_at_alignment: float | None = None  # m, see alignment_metrics
    axis_distance_at_alignment: float | None = None  # m, see alignment_metrics
    would_stop: dict | None = None  # when and why a real Franka would have halted (robots.limits.would_stop)
    plan: CartesianPlan | None = field(default=None, repr=False)
    log: SimulationLog | None = field(default=None, repr=False)

    def to_dict(self) -> dict:
        """The metrics as a JSON-ready dict (without the plan and the log)."""
        out = {k: getattr(self, k) for k in _METRIC_FIELDS}
        if self.push_displacement is not None:
            out["push_displacement"], out["push_saturation"] = self.push_displacement, self.push_saturation
        return out


_METRIC_FIELDS = ("success", "task_success", "insertion_reasons", "entered_from_top", "wall_contact",
                  "obstacle_collision", "obstacle_clearance", "min_clearance", "via_point_error", "stiffness",
                  "torque_saturation", "peak_speed", "rim_speed", "tracking_rms", "approach_angle_deg",
                  "axis_distance_above_rim", "height_above_rim_at_alignment", "axis_distance_at_alignment",
                  "would_stop")


def _mean_eig(k: np.ndarray) -> np.ndarray:
    """Mean eigenvalue of the symmetric part of each 3 x 3 gain (= trace / 3)."""
    return np.trace(k, axis1=1, axis2=2) / 3.0


def evaluate(panda: Panda, scene: PegInHoleScene, plan: CartesianPlan, via: ViaPoints,
             push: PushSpec | None = PushSpec(), push_at: dict[str, float] | None = None) -> Evaluation:
    """Simulate ``plan`` on the Panda and measure it with the scene's own checks (and the pushes at ``push_at``).

    Parameters
    ----------
    panda : Panda
    scene : PegInHoleScene
    plan : CartesianPlan
        The reproduction (``CartesianPlan.from_lqr`` of a plan made from a posterior).
    via : ViaPoints
        The situation's via-points (errors are measured at each, phases follow from them).
    push : PushSpec, optional
    push_at : dict of str to float, optional
        Push start times by name (:func:`push_times`); no pushes when ``None`` or ``push`` is ``None``.
    """
    if not isinstance(plan, CartesianPlan):
        raise TypeError(f"plan must be a robots.CartesianPlan (use CartesianPlan.from_lqr), got {type(plan).__name__}")
    result = measure(scene, simulate(panda, plan), via, plan)
    if push is not None and push_at:
        result.push_displacement, result.push_saturation = _pushes(panda, plan, result.log, push, push_at)
    return result


def measure(scene: PegInHoleScene, log: SimulationLog, via: ViaPoints, plan: CartesianPlan | None = None
            ) -> Evaluation:
    """The :class:`Evaluation` of a simulation log (no pushes): insertion, collisions, via-point errors, speeds.

    The per-phase acceleration gain is the plan's (per plan interval) when ``plan`` is given, else the log's (per
    control instant: the plan actually applied, also after a mid-run switch).
    """
    if not isinstance(log, SimulationLog):
        raise TypeError(f"log must be a robots.SimulationLog, got {type(log).__name__}")
    tip = log.tool_position
    insertion = scene.insertion_success(tip)
    speed = np.linalg.norm(np.gradient(tip, log.t, axis=0), axis=1)  # m/s
    below = np.flatnonzero(tip[:, 2] < scene.cylinder.rim_height)  # the tip's first sample below the rim
    via_err = {lab: float(np.linalg.norm([np.interp(t, log.t, tip[:, i]) for i in range(3)] - p))
               for lab, t, p in zip(via.labels, via.times, via.positions)}
    collision = scene.collides_with_obstacle(tip)
    angle, axis_distance = approach_metrics(scene, log.t, tip)
    height_at_align, distance_at_align = alignment_metrics(scene, log.t, tip)
    return Evaluation(
        success=bool(insertion.success), task_success=bool(insertion.success and not collision),
        insertion_reasons=list(insertion.reasons), entered_from_top=bool(insertion.entered_from_top),
        wall_contact=bool(scene.wall_contact(tip)), obstacle_collision=bool(collision),
        obstacle_clearance=float(scene.obstacle_clearance(tip).min()), min_clearance=float(scene.min_clearance(tip)),
        via_point_error=via_err, stiffness=_phase_stiffness(plan, log, via), torque_saturation=int(log.n_saturated),
        peak_speed=float(speed.max()), rim_speed=float(speed[below[0]]) if below.size else None,
        tracking_rms=float(np.sqrt(np.mean(np.sum((tip - log.reference) ** 2, axis=1)))),
        approach_angle_deg=angle, axis_distance_above_rim=axis_distance,
        height_above_rim_at_alignment=height_at_align, axis_distance_at_alignment=distance_at_align,
        would_stop=None if log.panda is None else stop_summary(would_stop(log, log.panda)), plan=plan, log=log)


def _last_descent(z: np.ndarray, level: float, until: int | None = None) -> int | None:
    """Index k of the last downward crossing of ``level`` (z[k-1] >= level > z[k]) with k <= ``until``."""
    k = np.flatnonzero((z[:-1] >= level) & (z[1:] < level)) + 1
    if until is not None:
        k = k[k <= until]
    return int(k[-1]) if k.size else None


def _tip_path(t: ArrayLike, tip_path: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    tip = as_array(tip_path, (-1, 3), "tip_path", "peg-tip positions, m")
    return as_array(t, (tip.shape[0],), "t", "sample times, s"), tip


def approach_metrics(scene: PegInHoleScene, t: ArrayLike, tip_path: ArrayLike) -> tuple[float | None, float | None]:
    """How the tip approaches the hole: its angle at the rim and its offset from the axis above it.

    Both are measured on the tip's last descent: ``k``, the last downward crossing of the rim's plane
    (z = ``rim_height``), and before it the last downward crossing of the plane ``APPROACH_HEIGHT`` above the rim.

    Parameters
    ----------
    scene : PegInHoleScene
    t : array-like, shape (n_samples,)
        Sample times, s (increasing).
    tip_path : array-like, shape (n_samples, 3)
        Peg-tip positions, m.

    Returns
    -------
    approach_angle_deg : float or None
        Angle of the tip's velocity from the downward vertical as it crosses the rim's plane, degrees (0: straight
        down, 90: sideways); the velocity is the difference quotient over the crossing sample interval. ``None``
        when the tip never descends through the rim's plane.
    axis_distance_above_rim : float or None
        Horizontal distance of the tip from the hole's axis where it crosses the plane ``APPROACH_HEIGHT`` above
        the rim (linear interpolation between samples), m. ``None`` when it never descends through that plane
        (before its last crossing of the rim's plane, if any).
    """
    t, tip = _tip_path(t, tip_path)
    z_rim, axis = scene.cylinder.rim_height, scene.cylinder.base_center[:2]
    k_rim = _last_descent(tip[:, 2], z_rim)
    angle = None
    if k_rim is not None:
        v = (tip[k_rim] - tip[k_rim - 1]) / (t[k_rim] - t[k_rim - 1])
        angle = float(np.degrees(np.arctan2(np.hypot(v[0], v[1]), -v[2])))
    level = z_rim + APPROACH_HEIGHT
    k_up = _last_descent(tip[:, 2], level, until=k_rim)
    distance = None
    if k_up is not None:
        a, b = tip[k_up - 1], tip[k_up]
        s = (a[2] - level) / (a[2] - b[2])  # in (0, 1]
        distance = float(np.linalg.norm(a[:2] + s * (b[:2] - a[:2]) - axis))
    return angle, distance


def alignment_metrics(scene: PegInHoleScene, t: ArrayLike, tip_path: ArrayLike) -> tuple[float, float]:
    """Where the tip is at ``ALIGN_TIME``, when the demonstrator is aligned above the hole (linear interpolation).

    The arguments are :func:`approach_metrics`'s: the scene, the sample times (s) and the peg-tip path (m).

    Returns
    -------
    height_above_rim : float
        The tip's height above the rim's centre, m (negative: below the rim).
    axis_distance : float
        Its horizontal distance from the hole's axis, m.
    """
    t, tip = _tip_path(t, tip_path)
    at = np.array([np.interp(ALIGN_TIME, t, tip[:, i]) for i in range(3)])
    top = rim(scene)
    return float(at[2] - top[2]), float(np.linalg.norm(at[:2] - top[:2]))


def _phase_stiffness(plan: CartesianPlan | None, log: SimulationLog, via: ViaPoints) -> dict[str, dict[str, float]]:
    k_gain, t_gain = (_mean_eig(plan.stiffness), plan.times[:-1]) if plan is not None else (
        _mean_eig(log.stiffness), log.t)  # (T,), 1/s²
    k_phys = _mean_eig(log.stiffness_physical)  # (N,), N/m
    stiffness = {}
    for name, (a, b) in phases(via).items():
        sel_gain = (t_gain >= a) & (t_gain < b)
        sel_log = (log.t >= a) & (log.t < b)
        stiffness[name] = {"acceleration_gain": float(k_gain[sel_gain].mean()),
                           "N_per_m": float(k_phys[sel_log].mean())}
    return stiffness


def _pushes(panda: Panda, plan: CartesianPlan, log: SimulationLog, push: PushSpec,
            push_at: dict[str, float]) -> tuple[dict[str, float], dict[str, int]]:
    displacement, saturation = {}, {}
    tip = log.tool_position
    for name, t0 in push_at.items():
        # a deliberate 10 N push: the departure it causes is what is measured here, not a fault to warn of (the
        # nominal run keeps its warnings)
        pushed = simulate(panda, plan, duration=min(t0 + push.window, DURATION),
                          push=Push([push.force, 0.0, 0.0], t0, push.duration), warn=False)
        n = len(pushed.t)  # the same clock as the nominal run, cut after the window
        sel = pushed.t >= t0
        displacement[name] = float(np.linalg.norm(pushed.tool_position[sel] - tip[:n][sel], axis=1).max())
        # control steps after t0 at which the pushed run clipped a torque and the unpushed one did not: above
        # zero the push left the linear impedance regime and the displacement no longer measures compliance
        saturation[name] = int(pushed.saturated[sel].sum() - log.saturated[:n][sel].sum())
    return displacement, saturation


def summarise(evaluations: Sequence[Evaluation]) -> dict:
    """Success rates and metric distributions (mean, std, min, median, max, and n: the runs where the metric is
    defined) of one method over robustness runs."""
    rs = list(evaluations)
    if not rs:
        raise ValueError("evaluations is empty, expected at least one Evaluation")
    entry = {
        "success_rate": float(np.mean([r.success for r in rs])),
        "task_success_rate": float(np.mean([r.task_success for r in rs])),
        "entered_from_top_rate": float(np.mean([r.entered_from_top for r in rs])),
        "wall_contact_rate": float(np.mean([r.wall_contact for r in rs])),
        "obstacle_collision_rate": float(np.mean([r.obstacle_collision for r in rs])),
        "obstacle_clearance": finite_stats([r.obstacle_clearance for r in rs]),
        "via_point_error": {lab: finite_stats([r.via_point_error[lab] for r in rs]) for lab in rs[0].via_point_error},
        "stiffness_per_phase": {ph: {unit: finite_stats([r.stiffness[ph][unit] for r in rs])
                                     for unit in rs[0].stiffness[ph]} for ph in rs[0].stiffness},
        "torque_saturation": finite_stats([r.torque_saturation for r in rs]),
        "peak_speed": finite_stats([r.peak_speed for r in rs]),
        "rim_speed": finite_stats([r.rim_speed for r in rs]),
        "approach_angle_deg": finite_stats([r.approach_angle_deg for r in rs]),
        "axis_distance_above_rim": finite_stats([r.axis_distance_above_rim for r in rs]),
        "height_above_rim_at_alignment": finite_stats([r.height_above_rim_at_alignment for r in rs]),
        "axis_distance_at_alignment": finite_stats([r.axis_distance_at_alignment for r in rs]),
    }
    entry.update(stop_rates([r.would_stop for r in rs]))
    if rs[0].push_displacement is not None:
        entry["push_displacement"] = {k: finite_stats([r.push_displacement[k] for r in rs])
                                      for k in rs[0].push_displacement}
    return entry


def __getattr__(name: str):
    if name == "VIA_NOISE":  # the former name of VIA_VARIANCE (a variance, m²), for one release
        return moved_name("robots.peg.task.VIA_NOISE", __name__, "VIA_VARIANCE")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
