"""Online adaptation of the peg-in-hole task: a scene that changes during the motion, perceived by a
:class:`~robots.perception.PerceptionStub`, and a simulation that re-plans from the measured state.

robots imports no planner: :func:`replanning_run` is given one (``prepare() -> planner`` and
``update(t, state, x_via=None, y_via=None) -> result`` with ``replanned``, ``plan``, ``status``, ``latency``,
``reasons``, ``ignored_via_points``, ``switch_jump``: a ``control.RecedingPlanner``), and :func:`run_online_seed`
a factory ``make_planner(model, times, *, via_variance, reachable)``, e.g.
``functools.partial(control.RecedingPlanner, settings=...)``. The learners are those of
:mod:`robots.experiment`; the task-parameterized re-planner (:data:`FRAME_REPLANNED`, a frame learner of
:mod:`robots.peg_frames` fitted on that module's multi-position demonstrations of the same seed) moves the hole's
frame to every perceived cylinder: the planner's ``update(..., prior=model.at_frames(frames))`` swaps its prior,
and the via-point rule gives only the start and the obstacle's via-points. The summaries (:func:`method_summary`,
:func:`latency_summary`, :func:`faults_summary`, :func:`events`) reduce the runs to plain numbers.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np

from ..controller import OperationalSpaceController
from ..panda import REACH, Panda
from ..perception import PerceptionStub, piecewise_motion
from ..plan import CartesianPlan
from ..scene import PegInHoleScene
from ..simulation import simulate
from . import task
from .frames import draw_frame_seed
from .runs import PRIOR, MethodRun, SeedRun, fit_learners, fit_models, frame_prior, in_process, prior_mean
from .stats import finite_stats

#: The online experiment's demonstrations keep the earlier tables' timing (the scene moves at 0.6–1.4 s of a 3 s
#: motion).
TIMING = "legacy"

__all__ = ["METHODS", "REPLANNED", "FRAME_REPLANNED", "Scenario", "Cycle", "OnlineRun", "replanning_run",
           "run_online_seed",
           "run_online_seed_in_process", "method_summary", "latency_summary", "faults_summary", "events"]

#: The plan made once at t = 0 (from the GMR-based GP), and the re-planning methods (the last one only when
#: :func:`run_online_seed` is given frame learners).
METHODS = ("plan once", "GMR-based GP", "MOGP", "GMR-based GP (task frames)")
#: Re-planning method -> learner of :mod:`robots.experiment` whose model it conditions.
REPLANNED = {"GMR-based GP": "gp", "MOGP": "mogp"}
#: Task-parameterized re-planning method -> frame learner (``(demos, dt, frames) -> model`` with ``at_frames``).
FRAME_REPLANNED = {"GMR-based GP (task frames)": "frames"}


@dataclass(frozen=True)
class Scenario:
    """The changing scene, the perception and the re-planning rates (metres, seconds).

    The scene at t = 0 and the two motions are derived once, at construction (perception and the via-point rule
    ask for them on every report); they travel with the object to joblib processes.
    """

    box_fraction: float = 0.62  # the box ends this far along the demonstrated route (task.route_point)
    box_offset: float = 0.13  # ... and starts this far to its side
    box_slide: tuple[float, float] = (0.6, 0.2)  # begin, duration
    hole_move: tuple[float, float, tuple[float, float, float]] = (1.2, 0.2, (0.02, -0.02, 0.0))
    rate: float = 30.0  # perception, Hz
    noise_std: float = 0.003  # perception noise per axis, m
    latency: float = 0.05  # perception latency, s
    dropout: tuple[float, float] = (1.55, 1.85)  # no report delivered
    outlier: tuple[float, float, tuple[float, float, float]] = (1.4, 1.45, (1.2, 0.0, 0.0))  # cylinder out of reach
    period_steps: int = 20  # re-planning period in 1 ms control steps (50 Hz)
    blend_steps: int = 5  # ms over which a new plan is blended in

    def __post_init__(self):
        scene = task.new_situation_scene(obstacle_xy=task.route_point(self.box_fraction, self.box_offset))
        c0 = scene.obstacle.center
        shift = np.r_[task.route_point(self.box_fraction) - c0[:2], 0.0]
        object.__setattr__(self, "_initial_scene", scene)  # frozen: derived values set once here
        object.__setattr__(self, "_box_centre", piecewise_motion(c0, [(*self.box_slide, shift)]))
        object.__setattr__(self, "_hole_base", piecewise_motion(scene.cylinder.base_center, [self.hole_move]))

    @property
    def period(self) -> float:
        """Re-planning period, s."""
        return self.period_steps * 1e-3

    @property
    def initial_scene(self) -> PegInHoleScene:
        return self._initial_scene

    def truth(self, t: float) -> dict[str, np.ndarray]:
        """Where the box (centre) and the cylinder (base centre) are at time t."""
        return {"obstacle": self._box_centre(t), "cylinder": self._hole_base(t)}

    def scene_from(self, positions: Mapping[str, np.ndarray]) -> PegInHoleScene:
        """The scene with the box and cylinder at ``positions`` (the cylinder stays on the table: its z is known)."""
        s0 = self.initial_scene
        hole_by = np.array(positions["cylinder"], float) - s0.cylinder.base_center
        hole_by[2] = 0.0
        return task.moved_scene(s0, obstacle_by=positions["obstacle"] - s0.obstacle.center, hole_by=hole_by)

    def scene_at(self, t: float) -> PegInHoleScene:
        """The true scene at time t."""
        return self.scene_from(self.truth(t))

    @property
    def final_scene(self) -> PegInHoleScene:
        return self.scene_at(task.DURATION)

    def perception(self, random_state: int) -> PerceptionStub:
        """The perception of this scenario, its noise seeded by ``random_state``."""
        t0, t1, offset = self.outlier
        return PerceptionStub(self.truth, self.rate, self.noise_std, self.latency, dropouts=[self.dropout],
                              outliers=[(t0, t1, "cylinder", offset)], random_state=random_state)

    def to_dict(self) -> dict:
        """JSON-ready description (positions, times, rates, the Panda's reach used to reject via-points)."""
        return {"box_start": self.initial_scene.obstacle.center.tolist(),
                "box_end": self.final_scene.obstacle.center.tolist(), "box_slide_s": list(self.box_slide),
                "cylinder_start": self.initial_scene.cylinder.base_center.tolist(),
                "cylinder_end": self.final_scene.cylinder.base_center.tolist(),
                "cylinder_move_s": list(self.hole_move[:2]),
                "hole_tolerance_m": self.initial_scene.cylinder.inner_radius - self.initial_scene.peg_radius,
                "perception_rate_hz": self.rate,
                "perception_noise_m": self.noise_std, "perception_latency_s": self.latency,
                "dropout_s": list(self.dropout), "outlier": {"reports_taken_s": list(self.outlier[:2]),
                                                             "cylinder_offset_m": list(self.outlier[2])},
                "replan_period_s": self.period, "blend_s": self.blend_steps * 1e-3, "reach_m": REACH}


@dataclass(frozen=True)
class Cycle:
    """One re-planning cycle: planner latency (``latency``, s: wall time) and the whole cycle incl. the controller
    switch; ``cpu_s`` is the planner's CPU time (its thread's, when the planner reports ``cpu_time``: what the cycle
    cost on a loaded machine, where the wall time includes pre-emption)."""

    t: float
    status: str
    latency: float
    cycle_s: float
    reasons: tuple[str, ...] = ()
    ignored: tuple[int, ...] = ()
    switch_jump: float = float("nan")
    outlier: bool = False
    plan_from: float = float("nan")  # start time of the plan followed after the cycle (the last feasible one)
    cpu_s: float = float("nan")


#: One method's run (its log, evaluation and cycles): :class:`robots.peg.runs.MethodRun`, from
#: :meth:`SeedRun.method_runs() <robots.peg.runs.SeedRun.method_runs>`.
OnlineRun = MethodRun


def replanning_run(panda: Panda, planner, via_of: Callable, perception: PerceptionStub, start: np.ndarray,
                   initial_via: tuple[np.ndarray, np.ndarray], scenario: Scenario):
    """Simulate with re-planning every ``scenario.period_steps`` control steps; returns (log, cycles, first plan).

    ``planner`` should be prepared (its Riccati functions compiled); its first cycle (t = 0, the initial scene)
    gives the plan the robot starts on. ``via_of(report) -> (x_via, y_via)`` applies the via-point rule to a
    perception report; ``(x_via, y_via, prior)``: also a new prior for the planner (``update(..., prior=prior)``).

    Raises
    ------
    RuntimeError
        When the initial plan fails (with the planner's reasons).
    """
    first = planner.update(0.0, np.r_[start, 0.0, 0.0, 0.0], *initial_via)
    if not first.replanned:
        raise RuntimeError(f"the initial plan failed: {first.reasons}")
    controller = OperationalSpaceController(panda)
    cycles: list[Cycle] = []

    def callback(k: int, t: float, q: np.ndarray, dq: np.ndarray) -> None:
        if k == 0 or k % scenario.period_steps:
            return
        clock = time.perf_counter()
        report = perception.poll(t)
        state = panda.tool_state(q, dq)
        if report is None:
            result = planner.update(t, state)
        else:
            x_via, y_via, *prior = via_of(report)
            result = planner.update(t, state, x_via, y_via, **({"prior": prior[0]} if prior else {}))
        if result.replanned:
            controller.set_plan(CartesianPlan.from_lqr(result.plan), k, scenario.blend_steps)
        cycles.append(Cycle(t, result.status.value, result.latency, time.perf_counter() - clock, result.reasons,
                            result.ignored_via_points, result.switch_jump, bool(report is not None and report.outlier),
                            float(result.plan.times[0]), float(getattr(result, "cpu_time", float("nan")))))

    log = simulate(panda, CartesianPlan.from_lqr(first.plan), controller, callback=callback)
    return log, cycles, first.plan


def run_online_seed(seed: int, learners: Mapping[str, Callable], make_planner: Callable, *,
                    panda: Panda | None = None, scenario: Scenario = Scenario(), keep: bool = False,
                    riccati_counter: Callable[[], int] | None = None,
                    frame_learners: Mapping[str, Callable] | None = None) -> SeedRun:
    """Every method of :data:`METHODS` on one seed (demonstrations, start, via-point jitter).

    Parameters
    ----------
    seed : int
        The robustness run (``SeedSpec(seed=seed)``) and the perception's ``random_state``.
    learners : mapping
        As in :func:`robots.peg.runs.run_seed`; needs :data:`~robots.peg.runs.PRIOR` and the learners of
        :data:`REPLANNED`.
    make_planner : callable
        ``make_planner(model, times, *, via_variance, reachable)`` -> a re-planner (see the module).
    panda : Panda, optional
    scenario : Scenario
    keep : bool
        Keep the logs, the draw and the models (else the run is :meth:`SeedRun.light`).
    riccati_counter : callable, optional
        ``() -> int``, the planner library's count of compiled functions (``control.riccati_functions_built``):
        ``details["built_in_loop"]`` holds its increase during each method's run (0 when not given).
    frame_learners : mapping, optional
        name -> ``(demos, dt, frames) -> model`` (with ``at_frames``), as :func:`robots.peg.frames.run_frame_seed`'s;
        with the learners of :data:`FRAME_REPLANNED` it adds those methods: fitted on the seed's multi-position
        demonstrations (:func:`~robots.peg.frames.draw_frame_seed`), started from the same start with the same
        via-point jitter and perception, and judged at the same via-points.

    Returns
    -------
    SeedRun
        ``evaluations`` by method (measured at ``via``, the final scene's via-points), and ``details``:
        ``cycles`` and ``built_in_loop`` by method, ``initial_via`` and ``prior_route_clearance`` (the prior mean's
        clearance to the box, at t = 0 and at the end); :meth:`~robots.peg.runs.SeedRun.method_runs` gives each
        method's :class:`OnlineRun`.
    """
    wall, cpu = time.perf_counter(), time.process_time()
    panda = Panda() if panda is None else panda
    count = riccati_counter or (lambda: 0)
    draw = task.draw_seed(task.SeedSpec(seed=seed, timing=TIMING))
    models, caught = fit_learners(draw.demos, learners, TIMING)
    mean_of = prior_mean(models[PRIOR])

    def via_for(scene: PegInHoleScene) -> task.ViaPoints:
        return task.via_point_rule(mean_of, draw.start, scene, jitter=draw.via_jitter, timing=TIMING)

    initial = via_for(scenario.initial_scene).without("above-hole")
    truth = via_for(scenario.final_scene)  # the via-points of the final scene: what the errors are measured at
    runs = _replanned(panda, models, make_planner, via_for, initial, truth, draw.start, scenario, seed, count)
    if frame_learners:
        chosen = {name: frame_learners[learner] for name, learner in FRAME_REPLANNED.items()}
        frame_models, more = _frame_models(seed, chosen)
        models.update(frame_models)
        caught += more
        for name, model in frame_models.items():
            runs[name] = _frame_replanned(panda, model, make_planner, truth, draw.start, draw.via_jitter, scenario,
                                          seed, count)
    runs = {name: runs[name] for name in METHODS if name in runs}
    route = mean_of(task.plan_times(TIMING)[:, None])
    clearance = {"initial": float(scenario.initial_scene.obstacle_clearance(route).min()),
                 "final": float(scenario.final_scene.obstacle_clearance(route).min())}
    details = {"cycles": {name: r.cycles for name, r in runs.items() if r.cycles},
               "built_in_loop": {name: r.built_in_loop for name, r in runs.items()}, "initial_via": initial,
               "prior_route_clearance": clearance}
    run = SeedRun(seed, draw.start, truth, None, {name: r.evaluation for name, r in runs.items()}, caught,
                  wall_s=time.perf_counter() - wall, cpu_s=time.process_time() - cpu, draw=draw, models=models,
                  details=details)
    return run if keep else run.light()


def _replanned(panda, models, make_planner, via_for, initial, truth, start, scenario, seed, count) -> dict:
    """The re-planning methods of plain learners (and "plan once", the GMR-based GP's first plan kept)."""

    def via_of(report) -> tuple[np.ndarray, np.ndarray]:
        x, y, _ = via_for(scenario.scene_from(report.positions)).without("above-hole")
        return x, y

    runs = {}
    for name, learner in REPLANNED.items():
        planner = make_planner(models[learner], task.plan_times(TIMING), via_variance=task.VIA_VARIANCE,
                               reachable=panda.reachable).prepare()
        built = count()
        log, cycles, first_plan = replanning_run(panda, planner, via_of, scenario.perception(seed), start,
                                                 tuple(initial)[:2], scenario)
        runs[name] = MethodRun(log, task.measure(scenario.final_scene, log, truth), cycles, count() - built)
        if name == "GMR-based GP":  # the same first plan, never changed
            once = simulate(panda, CartesianPlan.from_lqr(first_plan))
            runs["plan once"] = MethodRun(once, task.measure(scenario.final_scene, once, truth))
    return runs


def _frame_models(seed: int, frame_learners: Mapping[str, Callable]) -> tuple[dict, tuple[str, ...]]:
    """The frame learners fitted on the seed's multi-position demonstrations (:func:`draw_frame_seed`)."""
    demos = draw_frame_seed(task.SeedSpec(seed=seed, timing=TIMING))
    return fit_models(demos.demos, frame_learners, demos.frames, dt=task.DEMO_DT)


def _frame_replanned(panda, model, make_planner, truth, start, jitter, scenario, seed, count) -> MethodRun:
    """A task-parameterized re-planning method: the prior moves with the perceived hole's frame."""

    def frame_via_of(report) -> tuple[np.ndarray, np.ndarray, object]:
        prior, via = frame_prior(model, start, scenario.scene_from(report.positions), jitter, TIMING)
        return via.times[:, None], via.positions, prior

    prior, via = frame_prior(model, start, scenario.initial_scene, jitter, TIMING)
    planner = make_planner(prior, task.plan_times(TIMING), via_variance=task.VIA_VARIANCE,
                           reachable=panda.reachable).prepare()
    built = count()
    log, cycles, _ = replanning_run(panda, planner, frame_via_of, scenario.perception(seed), start,
                                    (via.times[:, None], via.positions), scenario)
    return MethodRun(log, task.measure(scenario.final_scene, log, truth), cycles, count() - built)


def run_online_seed_in_process(seed: int, learners: Mapping[str, Callable], make_planner: Callable,
                               **kwargs) -> SeedRun:
    """:func:`run_online_seed` with its own Panda and one BLAS thread (:func:`robots.peg.runs.in_process`)."""
    return in_process(run_online_seed, seed, learners, make_planner, **kwargs)


# ---------------------------------------------------------------------------------------------------- summaries
def _replanning(all_runs: list[SeedRun]) -> list[str]:
    """The re-planning methods of the runs, in :data:`METHODS` order."""
    return [m for m in METHODS if (m in REPLANNED or m in FRAME_REPLANNED) and m in all_runs[0].evaluations]


def _cycles(run: SeedRun, method: str) -> list[Cycle]:
    return run.details.get("cycles", {}).get(method, [])


def method_summary(runs: list[MethodRun]) -> dict:
    """The numbers of one method over the seeds: rates, clearance, end error, stiffness per phase, cycles."""
    ev = [r.evaluation for r in runs]
    phases = ev[0].stiffness.keys()
    out = {"task": float(np.mean([e.task_success for e in ev])), "insertion": float(np.mean([e.success for e in ev])),
           "collision": float(np.mean([e.obstacle_collision for e in ev])),
           "clearance_m": finite_stats([e.obstacle_clearance for e in ev]),
           "end_error_m": finite_stats([e.via_point_error["end"] for e in ev]),
           "stiffness_N_per_m": {ph: finite_stats([e.stiffness[ph]["N_per_m"] for e in ev]) for ph in phases},
           "torque_saturation": finite_stats([e.torque_saturation for e in ev])}
    if runs[0].cycles:
        status = [[c.status for c in r.cycles] for r in runs]
        out["cycles"] = {s: finite_stats([st.count(s) for st in status])
                         for s in ("replanned", "no update", "rejected")}
        out["cycles"]["with_ignored_via_points"] = finite_stats([sum(bool(c.ignored) for c in r.cycles) for r in runs])
        out["switch_jump_m_s2"] = finite_stats([max((c.switch_jump for c in r.cycles if np.isfinite(c.switch_jump)),
                                              default=np.nan) for r in runs])
    return out


def latency_summary(all_runs: list[SeedRun], period: float) -> dict:
    """Planner latency of every re-planning cycle (and the whole cycle with the switch) over methods and seeds."""
    replanning = _replanning(all_runs)
    cycles = [c for r in all_runs for m in replanning for c in _cycles(r, m) if c.status == "replanned"]

    def stats(cs: list[Cycle]) -> dict:
        lat, full = np.array([c.latency for c in cs]), np.array([c.cycle_s for c in cs])
        median, p99 = float(np.median(lat)), float(np.percentile(lat, 99))
        cpu = np.array([c.cpu_s for c in cs])
        cpu_stats = ({"median_s": float(np.median(cpu)), "p99_s": float(np.percentile(cpu, 99)),
                      "what": "the planner's update, CPU time of its thread (time.thread_time)"}
                     if cpu.size and np.isfinite(cpu).all() else None)
        return {"median_s": median, "p99_s": p99, "period_s": period, "median_over_period": median / period,
                "p99_over_period": p99 / period, "cycles": int(lat.size), "cpu": cpu_stats,
                "with_switch": {"median_s": float(np.median(full)), "p99_s": float(np.percentile(full, 99)),
                                "what": "perception poll + via-point rule + planner cycle + CartesianPlan + set_plan"}}

    out = stats(cycles)
    out["per_method"] = {m: stats([c for r in all_runs for c in _cycles(r, m) if c.status == "replanned"])
                         for m in replanning}
    return out


def faults_summary(all_runs: list[SeedRun], scenario: Scenario) -> dict:
    """How the three faults were handled, counted over the re-planning runs."""
    cycles = [c for r in all_runs for m in _replanning(all_runs) for c in _cycles(r, m)]
    d0, d1 = scenario.dropout
    in_dropout = [c for c in cycles if d0 + scenario.latency <= c.t < d1]
    rejected = [c for c in cycles if c.status == "rejected"]
    return {"dropout": {"cycles": len(in_dropout),
                        "kept_last_plan": sum(c.status == "no update" for c in in_dropout)},
            "unreachable": {"outlier_cycles": sum(c.outlier for c in cycles),
                            "rejected_kept_last_plan": sum(c.outlier and c.status == "rejected" for c in cycles),
                            "example": next((c.reasons[-1] for c in rejected if c.reasons), None)},
            "past_via_points": {"cycles_with_ignored": sum(bool(c.ignored) for c in cycles),
                                "example": next((c.reasons[0] for c in cycles if c.ignored), None)}}


def events(cycles: list[Cycle], scenario: Scenario) -> list[dict]:
    """The cycles of one run worth reading: the faults (drop-out, rejected, first ignored past via-points)."""
    d0, d1 = scenario.dropout
    out, n_ignored = [], 0
    for c in cycles:
        n_ignored += bool(c.ignored)
        if (c.status in ("rejected", "finished") or (c.status == "no update" and d0 + scenario.latency <= c.t < d1)
                or (c.ignored and n_ignored <= 2)):
            out.append({"t": round(c.t, 3), "status": c.status, "reasons": list(c.reasons)})
    return out
