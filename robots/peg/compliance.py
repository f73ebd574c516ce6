"""The compliance experiment: plans to a perceived hole, inserted into the true one on the MuJoCo plant, beside
constant-stiffness controls; its per-seed runs and per-cell summaries. The verdict is :mod:`robots.peg.judge`'s.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import replace

import numpy as np

from .._checks import as_array, critical_damping, positive
from ..panda import Panda
from ..physics import Bore, MujocoPlant
from ..plan import CartesianPlan
from ..scene import PegInHoleScene
from .judge import PhysicalEvaluation, cell_entry, evaluate_physical
from .runs import METHODS, PRIOR, SeedRun, fit_learners, in_process, plan_reproduction, posteriors, prior_mean
from .stats import finite_median
from .task import SeedSpec, draw_seed, moved_scene, new_situation_scene, via_point_rule

__all__ = ["constant_stiffness_plan", "median_stiffness", "perceived_scene", "error_direction", "physical_plants",
           "CONSTANT_METHODS", "REFERENCE_METHOD", "compliance_runs", "compliance_cells", "compliance_seed",
           "DIRECTION_STREAM"]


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


#: The error direction's generator of a seed: ``SeedSequence([seed, DIRECTION_STREAM])``, apart from the seed's draws.
DIRECTION_STREAM = 19


def compliance_seed(seed: int, learners: Mapping[str, Callable], planners: Mapping[float, Callable],
                    errors_mm: Sequence[float], clearances_mm: Sequence[float],
                    methods: Sequence[str] = (REFERENCE_METHOD, "MOGP")) -> SeedRun:
    """One seed of the compliance experiment, the unit of work of a process or a cluster worker (one BLAS thread).

    The seed's demonstrations, start and via-point jitter (:func:`robots.peg.task.draw_seed`), the models of
    ``learners`` (:func:`robots.peg.runs.fit_learners`), and for every perception error and precision scale the
    plans of ``methods`` to the perceived hole (``planners[scale]``: the planner of
    :func:`robots.peg.runs.plan_reproduction`), run by :func:`compliance_runs` on the true scene (the paper's new
    situation) for every clearance. Learners and planners are picklable pieces of installed packages.

    Returns
    -------
    SeedRun
        Its ``details``: ``direction`` (the error's unit vector) and ``records`` (:func:`compliance_runs`); no
        kinematic evaluations (``via`` is None: the via-points follow each perceived hole).
    """
    return in_process(_compliance_seed, seed, learners, planners, errors_mm, clearances_mm, methods)


def _compliance_seed(seed, learners, planners, errors_mm, clearances_mm, methods) -> SeedRun:
    wall, cpu = time.perf_counter(), time.process_time()
    panda = Panda()
    draw = draw_seed(SeedSpec(seed))
    models, caught = fit_learners(draw.demos, learners)
    chosen = {m: METHODS[m] for m in methods}
    prior = prior_mean(models[PRIOR])

    def plans_for(perceived: PegInHoleScene, scale: float) -> dict:
        via = via_point_rule(prior, draw.start, perceived, jitter=draw.via_jitter)
        posts = posteriors(models, via, chosen)
        return {m: plan_reproduction(planners[scale], posts[m], draw.start) for m in chosen}

    direction = error_direction(np.random.SeedSequence([seed, DIRECTION_STREAM]))
    records = compliance_runs(panda, new_situation_scene(), plans_for, [e / 1000 for e in errors_mm],
                              [c / 1000 for c in clearances_mm], list(planners), direction)
    return SeedRun(int(seed), draw.start, None, None, {}, caught, wall_s=time.perf_counter() - wall,
                   cpu_s=time.process_time() - cpu, details={"direction": direction.tolist(), "records": records})
