"""The compliance experiment: plans to a perceived hole, inserted into the true one on the MuJoCo plant, beside
constant-stiffness controls; its per-seed runs and per-cell summaries. The verdict is :mod:`robots.peg.judge`'s.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace

import numpy as np

from .._checks import as_array, critical_damping, positive
from ..panda import Panda
from ..physics import Bore, MujocoPlant
from ..plan import CartesianPlan
from ..scene import PegInHoleScene
from . import runs as experiment
from .judge import PhysicalEvaluation, cell_entry, evaluate_physical
from .runs import METHODS, PRIOR, SeedRun, fit_learners, in_process, plan_reproduction, posteriors, prior_mean
from .search import SearchPattern, search_run
from .stats import finite_median
from .task import (
    HoleUncertainPosterior,
    SeedSpec,
    draw_seed,
    hole_via_variance,
    moved_scene,
    new_situation_scene,
    timing_of,
    via_point_rule,
)

__all__ = ["constant_stiffness_plan", "median_stiffness", "perceived_scene", "error_direction", "physical_plants",
           "CONSTANT_METHODS", "REFERENCE_METHOD", "compliance_runs", "compliance_cells", "compliance_seed",
           "DIRECTION_STREAM", "PERCEPTION_STD", "TEACHER_METHODS", "TeacherControl", "teacher_runs"]

#: The standard deviation perception states for the hole's position, per axis, m (the perception stub's default
#: ``noise_std``): the covariance the teacher-timed controls are given, the same whatever the error drawn.
PERCEPTION_STD = 0.003


# ---------------------------------------------------------------------------------------------------- experiment
def median_stiffness(plan: CartesianPlan) -> float:
    """Median over the plan's intervals of the mean eigenvalue of ``K_p`` (trace / 3), 1/s²."""
    if not isinstance(plan, CartesianPlan):
        raise TypeError(f"plan must be a robots.CartesianPlan, got {type(plan).__name__}")
    return float(np.median(np.trace(plan.stiffness, axis1=1, axis2=2) / 3.0))


def constant_stiffness_plan(plan: CartesianPlan, stiffness: float) -> CartesianPlan:
    """``plan``'s reference and feedforward tracked with constant isotropic gains: ``K_p = stiffness I`` (1/s²),
    ``K_d = 2 sqrt(stiffness) I`` (critical damping)."""
    k = positive(stiffness, "stiffness")
    kp = np.broadcast_to(k * np.eye(3), plan.stiffness.shape).copy()
    return CartesianPlan(plan.times, plan.position, plan.velocity, plan.acceleration, kp, critical_damping(kp))


def error_direction(random_state: int | np.random.Generator | None) -> np.ndarray:
    """A horizontal unit vector of uniform angle, (3,): the direction of a perception error."""
    angle = np.random.default_rng(random_state).uniform(0.0, 2.0 * np.pi)
    return np.array([np.cos(angle), np.sin(angle), 0.0])


def perceived_scene(scene: PegInHoleScene, error: float, direction: np.ndarray) -> PegInHoleScene:
    """``scene`` with its hole (cylinder and pedestal) moved by ``error`` (m) along ``direction`` (3,): where
    perception puts the hole when the true one is in ``scene``."""
    d = as_array(direction, (3,), "direction", "unit vector")
    return moved_scene(scene, hole_by=positive(error, "error", allow_zero=True) * d / np.linalg.norm(d))


def physical_plants(panda: Panda, scene: PegInHoleScene, clearances: Sequence[float],
                    bore: Bore = Bore(), **options) -> Mapping[float, MujocoPlant]:
    """One plant per clearance (m) of the true ``scene`` (``options``: ``contact``, ``extras``)."""
    return {float(c): MujocoPlant(panda, scene, replace(bore, clearance=float(c)), **options) for c in clearances}



#: The two constant-stiffness controls of the compliance experiment: the GMR-based GP's reference tracked with
#: the median stiffness of the named method's plan.
CONSTANT_METHODS = {"constant K (GMR-based GP median)": "GMR-based GP", "constant K (MOGP median)": "MOGP"}
#: The plan whose reference the constant-stiffness controls track.
REFERENCE_METHOD = "GMR-based GP"


def compliance_runs(panda: Panda, scene: PegInHoleScene, plans_for: Callable[[PegInHoleScene, float],
                    Mapping[str, CartesianPlan]], errors: Sequence[float], clearances: Sequence[float],
                    scales: Sequence[float], direction: np.ndarray, bore: Bore = Bore(), **plant_options) -> list[dict]:
    """One seed of the compliance experiment: plan to the perceived hole, insert into the true one.

    For every perception error ``e`` (m) the hole is perceived ``e`` along ``direction`` from where it is
    (:func:`perceived_scene`); ``plans_for(perceived, scale)`` gives the learned methods' plans (at least
    :data:`REFERENCE_METHOD` and the methods named in :data:`CONSTANT_METHODS`); the constant-stiffness controls are
    added (:func:`constant_stiffness_plan` at :func:`median_stiffness`); every plan runs on the true scene's plant
    of every clearance (m) and is judged physically.

    Returns
    -------
    list of dict
        One record per (error, scale, clearance, method): ``hole_error_mm``, ``clearance_mm``,
        ``precision_scale``, ``method``, ``stiffness_per_s2`` (the plan's median) and
        :meth:`PhysicalEvaluation.to_dict`.
    """
    if not callable(plans_for):
        raise TypeError(f"plans_for must be callable, got {type(plans_for).__name__}")
    plants = physical_plants(panda, scene, clearances, bore, **plant_options)
    records = []
    for e in errors:
        perceived = perceived_scene(scene, e, direction)
        for s in scales:
            plans = dict(plans_for(perceived, float(s)))
            missing = {REFERENCE_METHOD, *CONSTANT_METHODS.values()} - set(plans)
            if missing:
                raise ValueError(f"plans_for returned no plan for {sorted(missing)}")
            for name, source in CONSTANT_METHODS.items():
                plans[name] = constant_stiffness_plan(plans[REFERENCE_METHOD], median_stiffness(plans[source]))
            for c, plant in plants.items():
                for name, plan in plans.items():
                    ev = evaluate_physical(panda, scene, plan, plant=plant)
                    records.append({"hole_error_mm": round(1000 * float(e), 6), "clearance_mm": round(1000 * c, 6),
                                    "precision_scale": float(s), "method": name,
                                    "stiffness_per_s2": median_stiffness(plan), **ev.to_dict()})
    return records


def compliance_cells(records: Sequence[dict]) -> list[dict]:
    """Records of :func:`compliance_runs` (all seeds) -> the cells of ``contact.json``.

    Each cell: ``{"hole_error_mm", "clearance_mm", "precision_scale", "n_seeds", "methods": {name:
    {"insertion", "jam", "peak_force_N", "impulse_Ns", ...}}}`` with rates and medians over the seeds
    (:func:`cell_entry`, and the median plan stiffness ``stiffness_per_s2``).
    """
    groups: dict = {}
    for r in records:
        key = (r["hole_error_mm"], r["clearance_mm"], r["precision_scale"])
        groups.setdefault(key, {}).setdefault(r["method"], []).append(r)
    cells = []
    for (e, c, s), methods in sorted(groups.items()):
        entry = {}
        for name, rs in methods.items():
            evs = [PhysicalEvaluation.from_dict(r) for r in rs]
            entry[name] = {**cell_entry(evs), "stiffness_per_s2": finite_median([r["stiffness_per_s2"] for r in rs])}
        n = min(len(rs) for rs in methods.values())
        cells.append({"hole_error_mm": e, "clearance_mm": c, "precision_scale": s, "n_seeds": n, "methods": entry})
    return cells


@dataclass(frozen=True)
class TeacherControl:
    """A teacher-timed control of the compliance experiment: the GMR-based GP on the teacher's demonstrations
    (:data:`robots.peg.task.TEACHER_TIMING`), its press bounded (:data:`robots.peg.judge.TEACHER_CONTROLLER`), and
    what it does with perception's covariance of the hole ``C`` (``PERCEPTION_STD² I``):

    - ``hole``: ``"firm"`` (the hole's via-points firm: ``AXIAL_VIA_VARIANCE`` along the axis, ``VIA_NOISE``
      sideways), ``"via_variance"`` (conditioned with ``C`` as their variance, lateral and axial apart:
      :func:`robots.peg.task.hole_via_variance`) or ``"uncertain"`` (firm, and ``C`` carried into the posterior's
      covariance: :class:`robots.peg.task.HoleUncertainPosterior`);
    - ``search``: re-plan from contact along a :class:`robots.peg.search.SearchPattern` when stalled on the
      surface (``"uncertain"`` only).
    """

    hole: str = "firm"
    search: bool = False

    def __post_init__(self):
        if self.hole not in ("firm", "via_variance", "uncertain"):
            raise ValueError(f"TeacherControl.hole is {self.hole!r}, expected 'firm', 'via_variance' or 'uncertain'")
        if self.search and self.hole != "uncertain":
            raise ValueError("TeacherControl.search needs hole='uncertain'")


#: The teacher-timed controls beside today's (:data:`CONSTANT_METHODS` and the learned methods).
TEACHER_METHODS: dict[str, TeacherControl] = {
    "teacher GMR-based GP": TeacherControl("firm"),
    "teacher + perception via_variance": TeacherControl("via_variance"),
    "teacher + hole uncertainty": TeacherControl("uncertain"),
    "teacher + hole uncertainty + search": TeacherControl("uncertain", search=True)}


def teacher_runs(panda: Panda, scene: PegInHoleScene, model: object, prior_mean: Callable, draw,
                 errors: Sequence[float],
                 clearances: Sequence[float], direction: np.ndarray, planner: Callable,
                 make_planner: Callable | None = None, methods: Sequence[str] = tuple(TEACHER_METHODS),
                 perception_std: float = PERCEPTION_STD, bore: Bore = Bore(), pattern: SearchPattern = SearchPattern(),
                 **plant_options) -> list[dict]:
    """The teacher-timed controls of one seed: plan to the perceived hole, insert into the true one.

    ``model`` is the GMR-based GP fitted on the seed's teacher-timed demonstrations (``draw``, from
    :func:`robots.peg.task.draw_seed` of a teacher-timed :class:`SeedSpec`), ``prior_mean`` its prior's mean (the
    via-point rule's), ``planner`` ``(posterior, times, x0) -> plan`` (precision scale 1), ``make_planner`` the
    re-planner factory of the search (:func:`robots.peg.search.search_run`). Records as :func:`compliance_runs`'s
    (``precision_scale`` 1), with ``over_limit``, ``rim_speed`` and, for the search, ``search``.
    """
    unknown = [m for m in methods if m not in TEACHER_METHODS]
    if unknown:
        raise ValueError(f"methods {unknown} are not in TEACHER_METHODS {list(TEACHER_METHODS)}")
    timing = timing_of(draw.timing)
    plants = physical_plants(panda, scene, clearances, bore, **plant_options)
    cov = positive(perception_std, "perception_std", allow_zero=True) ** 2 * np.eye(3)
    records = []
    for e in errors:
        perceived = perceived_scene(scene, e, direction)
        firm = via_point_rule(prior_mean, draw.start, perceived, jitter=draw.via_jitter, timing=timing)
        firm = firm.without("above-hole")
        plans, searches = {}, {}
        for name in methods:
            control = TEACHER_METHODS[name]
            if control.search:
                if make_planner is None:
                    raise ValueError(f"{name!r} needs make_planner (the re-planner of the search)")
                searches[name] = firm
                continue
            if control.hole == "firm":
                posterior = model.condition(*firm)
            elif control.hole == "via_variance":
                loose = via_point_rule(prior_mean, draw.start, perceived, jitter=draw.via_jitter, timing=timing,
                                       hole_variance=hole_via_variance(cov)).without("above-hole")
                posterior = model.condition(*loose)
            else:
                posterior = HoleUncertainPosterior(model, firm, cov)
            plans[name] = experiment.plan_reproduction(planner, posterior, draw.start, timing)
        for c, plant in plants.items():
            for name in methods:
                if name in searches:
                    ev = search_run(panda, plant, model, searches[name], draw.start, make_planner, cov, timing=timing,
                                    pattern=pattern)
                    stiffness = float("nan")
                else:
                    ev = evaluate_physical(panda, scene, plans[name], plant=plant,
                                           **experiment.physical_controller(timing))
                    stiffness = median_stiffness(plans[name])
                records.append({"hole_error_mm": round(1000 * float(e), 6), "clearance_mm": round(1000 * c, 6),
                                "precision_scale": 1.0, "method": name, "stiffness_per_s2": stiffness,
                                **ev.to_dict()})
    return records


#: The error direction's generator of a seed: ``SeedSequence([seed, DIRECTION_STREAM])``, apart from the seed's draws.
DIRECTION_STREAM = 19


def compliance_seed(seed: int, learners: Mapping[str, Callable], planners: Mapping[float, Callable],
                    errors_mm: Sequence[float], clearances_mm: Sequence[float],
                    methods: Sequence[str] = (REFERENCE_METHOD, "MOGP"), *, timing: str = "legacy",
                    teacher_methods: Sequence[str] = (), make_planner: Callable | None = None,
                    teacher_clearances_mm: Sequence[float] | None = None,
                    teacher_errors_mm: Mapping[str, Sequence[float]] | None = None,
                    teacher_cells_mm: Mapping[str, Sequence[tuple[float, float]]] | None = None) -> SeedRun:
    """One seed of the compliance experiment, the unit of work of a process or a cluster worker (one BLAS thread).

    The seed's demonstrations, start and via-point jitter (:func:`robots.peg.task.draw_seed`), the models of
    ``learners`` (:func:`robots.peg.runs.fit_learners`), and for every perception error and precision scale the
    plans of ``methods`` to the perceived hole (``planners[scale]``: the planner of
    :func:`robots.peg.runs.plan_reproduction`), run by :func:`compliance_runs` on the true scene (the paper's new
    situation) for every clearance. Learners and planners are picklable pieces of installed packages.

    Today's controls run on the ``timing``'s demonstrations (``"legacy"``: the earlier tables'); the
    ``teacher_methods`` (:data:`TEACHER_METHODS`) on the same seed's teacher-timed demonstrations, at precision
    scale 1 (``planners[1.0]``), the search with ``make_planner`` (:func:`teacher_runs`), at
    ``teacher_clearances_mm`` (default: ``clearances_mm``) and ``teacher_errors_mm[method]`` (default:
    ``errors_mm``), or at the (error, clearance) pairs ``teacher_cells_mm[method]`` when given.

    Returns
    -------
    SeedRun
        Its ``details``: ``direction`` (the error's unit vector) and ``records`` (:func:`compliance_runs`); no
        kinematic evaluations (``via`` is None: the via-points follow each perceived hole).
    """
    return in_process(_compliance_seed, seed, learners, planners, errors_mm, clearances_mm, methods, timing,
                      teacher_methods, make_planner, teacher_clearances_mm, teacher_errors_mm, teacher_cells_mm)


def _compliance_seed(seed, learners, planners, errors_mm, clearances_mm, methods, timing="legacy",
                     teacher_methods=(), make_planner=None, teacher_clearances_mm=None, teacher_errors_mm=None,
                     teacher_cells_mm=None) -> SeedRun:
    wall, cpu = time.perf_counter(), time.process_time()
    panda = Panda()
    direction = error_direction(np.random.SeedSequence([seed, DIRECTION_STREAM]))
    errors, clearances = [e / 1000 for e in errors_mm], [c / 1000 for c in clearances_mm]
    records, caught, start = [], (), None
    if methods:
        draw = draw_seed(SeedSpec(seed, timing=timing))
        models, caught = fit_learners(draw.demos, learners, timing)
        chosen = {m: METHODS[m] for m in methods}
        prior = prior_mean(models[PRIOR])
        start = draw.start

        def plans_for(perceived: PegInHoleScene, scale: float) -> dict:
            via = via_point_rule(prior, draw.start, perceived, jitter=draw.via_jitter, timing=timing)
            posts = posteriors(models, via, chosen)
            return {m: plan_reproduction(planners[scale], posts[m], draw.start, timing) for m in chosen}

        records += compliance_runs(panda, new_situation_scene(), plans_for, errors, clearances, list(planners),
                                   direction)
    if teacher_methods:
        draw = draw_seed(SeedSpec(seed, timing="teacher"))
        models, more = fit_learners(draw.demos, {k: learners[k] for k in (PRIOR, "gp")}, "teacher")
        caught, start = caught + more, draw.start if start is None else start
        teacher_clearances = clearances if teacher_clearances_mm is None else [
            c / 1000 for c in teacher_clearances_mm]
        groups: dict = {}  # the methods by their (error, clearance) pairs
        for name in teacher_methods:
            if teacher_cells_mm is not None and name in teacher_cells_mm:
                pairs = [(float(e), float(c) / 1000) for e, c in teacher_cells_mm[name]]
            else:
                own = (teacher_errors_mm or {}).get(name, errors_mm)
                pairs = [(float(e), c) for e in own for c in teacher_clearances]
            for e, c in pairs:
                groups.setdefault((e, c), []).append(name)
        for (e, c), names in sorted(groups.items()):
            records += teacher_runs(panda, new_situation_scene(), models["gp"], prior_mean(models[PRIOR]), draw,
                                    [e / 1000], [c], direction, planners[1.0], make_planner, names)
    return SeedRun(int(seed), start, None, None, {}, caught, wall_s=time.perf_counter() - wall,
                   cpu_s=time.process_time() - cpu, details={"direction": direction.tolist(), "records": records})
