"""A search beyond the chamfer: the re-planner moves the hole's via-points along a pattern when the peg stalls on
the surface.

Where the peg lands outside the chamfer's capture range (the perceived hole more than the chamfer's width plus the
clearance from the true one), the plan presses it on the rim and nothing in the plan can find the hole. A person
who teaches the task feels for it. Here the robot does so within the learned model: "stalled on the surface" is an
observation (from the measured tip alone: slower than ``stall_speed`` over ``stall_window`` while the reference
leads it into the surface by more than ``lead`` and the tip is above ``rim - entered``), and the answer to it is a
re-plan. The hole's via-points (:data:`robots.peg.task.HOLE_LABELS`) move to the next point of a
:class:`SearchPattern` around the perceived hole (rings of points, ``lift`` above the rim), re-timed so that the
demonstrated insertion (:func:`robots.peg.task.hole_via_points`) starts again from there; the re-planner
(``update(t, state, x_via, y_via, prior=...)``, e.g. a ``control.RecedingPlanner``) conditions the prior on them
with the other via-points (start, obstacle) and re-plans from the measured state. The motion is always the
posterior's plan: no trajectory bypasses it.

The search is bounded: at most the pattern's points, and only while the re-timed insertion still ends within the
plan's horizon; then it stops and reports why (``SearchOutcome.status``: ``"exhausted"`` or ``"out of time"``), and
the run ends at the horizon like any other. robots imports no planner: ``make_planner(model, times, *,
via_variance)`` is given (a ``functools.partial`` of ``control.RecedingPlanner``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass, field

import numpy as np

from .._checks import count, positive
from ..panda import Panda
from ..physics import MujocoPlant, plant_controller
from ..plan import CartesianPlan
from ..simulation import simulate
from . import task
from .judge import SETTLE, TEACHER_CONTROLLER, PhysicalEvaluation, physical_verdict

__all__ = ["SearchPattern", "SearchOutcome", "search_via_points", "search_run"]


@dataclass(frozen=True)
class SearchPattern:
    """Where and how the search feels for the hole (m, s, m/s).

    ``radii`` and ``points``: rings of search points around the perceived hole (``points[i]`` on ring ``radii[i]``,
    every other ring turned by half a step), tried in that order; ``lift``: the height above the rim of a search
    point, reached ``move_time`` s after the stall; the stall test (see the module) every ``period_steps`` control
    steps, not before ``settle`` s after a move. The default rings are :meth:`for_chamfer`'s for the plant's nominal
    bore (2 mm chamfer, 0.5 mm clearance): 6 points at 2.5 mm, 13 at 5 mm.
    """

    radii: tuple[float, ...] = (0.0025, 0.005)
    points: tuple[int, ...] = (6, 13)
    lift: float = 0.002
    move_time: float = 0.25
    stall_speed: float = 0.002
    stall_window: float = 0.1
    lead: float = 0.001
    entered: float = 0.003
    settle: float = 0.2
    period_steps: int = 10

    def __post_init__(self):
        if len(self.radii) != len(self.points) or not self.radii:
            raise ValueError("SearchPattern.radii and points must have the same (non-zero) length")
        for r in self.radii:
            positive(r, "SearchPattern.radii[]")
        for n in self.points:
            count(n, "SearchPattern.points[]")
        for name in ("lift", "move_time", "stall_speed", "stall_window", "lead", "entered", "settle"):
            positive(getattr(self, name), f"SearchPattern.{name}", allow_zero=name in ("lead", "settle"))
        count(self.period_steps, "SearchPattern.period_steps")

    @classmethod
    def for_chamfer(cls, chamfer: float, clearance: float, reach: float = 0.005, **options) -> SearchPattern:
        """The rings from the bore's geometry: the capture range ``ρ = chamfer + clearance`` (m), within which the
        chamfer guides the peg in.

        A stall on the surface says the hole is more than ρ from where the tip is, so the first ring is at ρ, the
        next ones every ρ up to ``reach``; on a ring of radius r the points are a chord ρ apart,
        ``ceil(π / asin(ρ / 2r))`` of them. A hole on a ring is then at most ρ/2 from a point, one between two rings
        at most about 0.7 ρ (2.5 to 6 mm off with the nominal bore: within 1.76 mm of a point, ρ = 2.5 mm): inside
        the capture range, with a margin for the lateral stiffness that holds the peg back on the chamfer.
        ``options``: the other fields.
        """
        rho = positive(chamfer, "chamfer") + positive(clearance, "clearance", allow_zero=True)
        radii = tuple(rho * k for k in range(1, max(int(np.floor(positive(reach, "reach") / rho + 1e-9)), 1) + 1))
        points = tuple(int(np.ceil(np.pi / np.arcsin(min(rho / (2.0 * r), 1.0)) - 1e-9)) for r in radii)
        return cls(radii=radii, points=points, **options)

    def offsets(self) -> np.ndarray:
        """The search points' horizontal offsets from the perceived hole, (K, 2), in the order they are tried."""
        out = []
        for i, (r, n) in enumerate(zip(self.radii, self.points)):
            angles = 2.0 * np.pi * (np.arange(n) + 0.5 * (i % 2)) / n
            out.append(r * np.c_[np.cos(angles), np.sin(angles)])
        return np.vstack(out)

    @property
    def reach(self) -> float:
        """The largest radius searched, m."""
        return float(max(self.radii))


@dataclass
class SearchOutcome:
    """What the search did: ``status`` ``"not needed"`` (never stalled), ``"found"`` (the tip entered the bore),
    ``"exhausted"`` (every point tried), ``"out of time"`` (the insertion would no longer end within the horizon);
    ``stalls``: the times of the stalls (s); ``points_tried``; ``found_at`` (s, the tip ``entered`` below the rim)."""

    status: str = "not needed"
    points_tried: int = 0
    stalls: list[float] = field(default_factory=list)
    found_at: float | None = None
    replan_failures: list[str] = field(default_factory=list)
    reach_m: float = 0.0

    @property
    def failed(self) -> bool:
        """The search gave up (exhausted or out of time) without the peg entering the bore."""
        return self.status in ("exhausted", "out of time")

    def to_dict(self) -> dict:
        return asdict(self)


def search_via_points(via: task.ViaPoints, offset: np.ndarray, t_from: float | None, timing: task.DemoTiming,
                      end_time: float, pattern: SearchPattern = SearchPattern()) -> task.ViaPoints | None:
    """The hole's via-points moved by ``offset`` (2,) m, re-timed from a stall at ``t_from`` (None: as in ``via``).

    Re-timed: a point ``pattern.lift`` above the rim at ``t_from + move_time`` (label ``"lift"``), then the
    demonstrated insertion's via-points from that height on, shifted in time to follow it, and one at the end depth
    at ``end_time``. None when the re-timed insertion would not reach the end depth by ``end_time``.
    """
    hole = via.subset(via.is_hole() & (np.array(via.labels) != "above-hole"))
    positions, times, variance = hole.positions.copy(), hole.times.copy(), hole.via_variance
    top = via.positions[list(via.labels).index("end")] + [0.0, 0.0, task.INSERT_DEPTH]  # the rim's centre
    if t_from is None:
        positions[:, :2] += offset
        return task.ViaPoints(times, positions, hole.labels, variance)
    grid = np.linspace(timing.insertion_start, timing.insertion_end, 4001)
    t_lift = float(grid[np.argmin(np.abs(timing.height(grid) - pattern.lift))])
    shift = t_from + pattern.move_time - t_lift
    profile = [(lab, when + shift, h) for lab, when, h in task.hole_via_points(timing)
               if when > t_lift + 1e-9 and lab != "hold"]
    if timing.insertion_end + shift > end_time + 1e-9:
        return None
    profile = [("lift", t_from + pattern.move_time, pattern.lift)] + [p for p in profile if p[1] < end_time - 1e-9]
    if end_time - profile[-1][1] > task.AXIS_SPACING / 2:
        profile.append(("hold", end_time, -task.INSERT_DEPTH))
    labels = [lab for lab, _, _ in profile]
    new_positions = np.array([np.r_[top[:2] + offset, top[2] + h] for _, _, h in profile])
    return task.ViaPoints(np.array([w for _, w, _ in profile]), new_positions, labels,
                          np.broadcast_to(variance[0], (len(profile),) + variance.shape[1:]).copy())


def search_run(panda: Panda, plant: MujocoPlant, model: object, via: task.ViaPoints, start: np.ndarray,
               make_planner: Callable, covariance: np.ndarray, *, timing: str | task.DemoTiming = "teacher",
               pattern: SearchPattern = SearchPattern(), controller_options: dict | None = None,
               settle: float = SETTLE, blend_steps: int = 5, keep_log: bool = False) -> PhysicalEvaluation:
    """Run the teacher-timed plan with perception's hole uncertainty on ``plant`` and search when it stalls.

    Parameters
    ----------
    panda, plant
        The robot and the true scene's plant.
    model : object with ``condition``
        The prior (the fitted GMR-based GP).
    via : ViaPoints
        The situation's via-points (:func:`robots.peg.task.via_point_rule`, the hole's at the perceived hole), without
        ``above-hole``.
    start : array-like, shape (3,)
    make_planner : callable
        ``make_planner(model, times, *, via_variance)`` -> a prepared-on-demand re-planner with ``update``.
    covariance : array-like, shape (3, 3)
        Perception's covariance of the hole (:class:`robots.peg.task.HoleUncertainPosterior`).
    timing, pattern, settle, blend_steps, keep_log
        The demonstrations' timing, the search, the seconds after the plan, the blend of a new plan (control
        steps), keep the log.
    controller_options : dict, optional
        The plant controller's keywords (default :data:`robots.peg.judge.TEACHER_CONTROLLER`: the press bounded).

    Returns
    -------
    PhysicalEvaluation
        With ``search`` (:meth:`SearchOutcome.to_dict`).
    """
    timing = task.timing_of(timing)
    times = task.plan_times(timing, timing.duration)  # the search plans to the demonstrations' end
    others = via.subset(~via.is_hole())  # start and obstacle: one variance each (the trace's mean, m²)
    other_variance = others.via_variance if others.via_variance.ndim == 1 else \
        np.einsum("vii->v", others.via_variance) / 3.0
    x_others, y_others = others.times[:, None], others.positions
    rim_z = float(via.positions[list(via.labels).index("end"), 2] + task.INSERT_DEPTH)

    def prior_at(hole_via: task.ViaPoints) -> task.HoleUncertainPosterior:
        return task.HoleUncertainPosterior(model, hole_via, covariance)

    first = search_via_points(via, np.zeros(2), None, timing, float(times[-1]), pattern)  # the perceived hole
    planner = make_planner(prior_at(first), times, via_variance=float(np.max(other_variance)))
    result = planner.update(0.0, np.r_[start, 0.0, 0.0, 0.0], x_others, y_others)
    if not result.replanned:
        raise RuntimeError(f"the initial plan failed: {result.reasons}")
    controller = plant_controller(panda, plant, **(TEACHER_CONTROLLER if controller_options is None
                                                   else controller_options))
    outcome = SearchOutcome(reach_m=pattern.reach)
    loop = _SearchLoop(panda, controller, planner, CartesianPlan.from_lqr(result.plan), via, timing, pattern,
                       float(times[-1]), outcome, prior_at, x_others, y_others, rim_z, blend_steps)
    log = simulate(panda, CartesianPlan.from_lqr(result.plan), controller, plant=plant,
                   duration=float(times[-1]) + positive(settle, "settle", allow_zero=True), callback=loop)
    if outcome.status == "searching":  # still searching at the horizon's end
        outcome.status = "out of time"
    evaluation = physical_verdict(plant, log, keep_log=keep_log)
    evaluation.search = outcome.to_dict()
    return evaluation


class _SearchLoop:
    """The simulation's callback of :func:`search_run`: the stall test every ``pattern.period_steps`` steps and, on
    a stall, the next search point's re-plan (see the module)."""

    def __init__(self, panda, controller, planner, plan, via, timing, pattern, end_time, outcome, prior_at,
                 x_others, y_others, rim_z, blend_steps):
        self.panda, self.controller, self.planner, self.plan, self.via = panda, controller, planner, plan, via
        self.timing, self.pattern, self.end_time, self.outcome, self.prior_at = timing, pattern, end_time, outcome, \
            prior_at
        self.x_others, self.y_others, self.rim_z, self.blend_steps = x_others, y_others, rim_z, blend_steps
        self.offsets, self.next_check, self.history, self.done = pattern.offsets(), timing.rim_time, [], False
        self.window = max(int(round(pattern.stall_window / (pattern.period_steps * 1e-3))), 1)

    def __call__(self, k: int, t: float, q: np.ndarray, dq: np.ndarray) -> None:
        pattern, outcome, history = self.pattern, self.outcome, self.history
        if k == 0 or k % pattern.period_steps or self.done:
            return
        tip = self.panda.tool_state(q, dq)
        history.append(tip[:3].copy())
        if len(history) > self.window + 1:
            del history[0]
        if tip[2] < self.rim_z - pattern.entered:  # in the bore
            if outcome.stalls:
                outcome.status, outcome.found_at = "found", t
            self.done = True
            return
        if t < self.next_check or len(history) <= self.window:
            return
        speed = np.linalg.norm(history[-1] - history[0]) / (self.window * pattern.period_steps * 1e-3)
        reference = self.plan.sample(np.array([t])).position[0]
        if speed < pattern.stall_speed and reference[2] < tip[2] - pattern.lead:  # stalled on the surface
            self._next_point(k, t, tip)

    def _next_point(self, k: int, t: float, tip: np.ndarray) -> None:
        outcome = self.outcome
        outcome.stalls.append(t)
        if outcome.points_tried >= len(self.offsets):
            outcome.status, self.done = "exhausted", True
            return
        moved = search_via_points(self.via, self.offsets[outcome.points_tried], t, self.timing, self.end_time,
                                  self.pattern)
        if moved is None:
            outcome.status, self.done = "out of time", True
            return
        outcome.points_tried += 1
        outcome.status = "searching"
        update = self.planner.update(t, tip, self.x_others, self.y_others, prior=self.prior_at(moved))
        if not update.replanned:
            outcome.replan_failures.append("; ".join(update.reasons))
            return
        self.plan = CartesianPlan.from_lqr(update.plan)
        self.controller.set_plan(self.plan, k, self.blend_steps)
        self.next_check = t + self.pattern.move_time + self.pattern.settle
        self.history.clear()
