"""The peg-in-hole task judged physically: a plan run on the MuJoCo plant, its verdict and its force numbers.

Plans arrive as :class:`~robots.CartesianPlan` (robots never imports a model library). The physical run lasts the
plan's duration plus ``SETTLE`` seconds (the plan holds its last sample), so a peg still sliding down at the end of
the plan is given the time to arrive; the verdict is :func:`robots.contact.judge` with the planned depth
``INSERT_DEPTH``, against the *true* bore (the plant's scene).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from .._checks import positive
from ..contact import force_metrics, judge, sensor_force
from ..limits import DEFAULT_COLLISION, CollisionThresholds, stop_rates, stop_summary, would_stop
from ..panda import Panda
from ..physics import Bore, ContactModel, MujocoPlant, PlantExtras, plant_controller
from ..plan import CartesianPlan
from ..scene import PegInHoleScene
from ..simulation import SimulationLog, simulate
from .stats import finite_median
from .task import INSERT_DEPTH

__all__ = ["SETTLE", "FORCE_THRESHOLD_N", "PRESS_FORCE_N", "TEACHER_CONTROLLER", "PhysicalEvaluation",
           "evaluate_physical",
           "summarise_physical", "cell_entry", "plant_config", "finite_median", "over_limit", "rim_speed",
           "physical_verdict", "verdict_of_log"]

#: Seconds simulated after the plan's end, s.
SETTLE = 0.3
#: The contact force a Franka's collision reflex stops at, N: the Cartesian force threshold libfranka's examples
#: set (``setCollisionBehavior``), read through the 30 Hz sensor filter (``over_limit``).
FORCE_THRESHOLD_N = 20.0
#: The teacher-timed controls' controller (``robots.physics.plant_controller`` keywords): the press bounded to
#: :data:`PRESS_FORCE_N` along the insertion axis and the peg held upright four times stiffer than the default
#: (orientation gain 1600 1/s²): with the compliance sideways at the tip, a tilted peg wedges in a 0.2 mm bore.
TEACHER_CONTROLLER = {"force_limit": 5.0, "orientation_stiffness": 1600.0}
#: The controller's bound on the static press along the insertion axis, N (``OperationalSpaceController``'s
#: ``force_limit``): a quarter of the threshold. A sudden stop of the arm's axial mass m at speed v reads about
#: m v / τ more through the 30 Hz filter (τ = 5.3 ms; 5.8 kg at 1 cm/s: 11 N), and friction adds to it.
PRESS_FORCE_N = 5.0


@dataclass(eq=False)
class PhysicalEvaluation:
    """The physical outcome of one reproduction (see :func:`evaluate_physical`); :meth:`to_dict` gives the numbers.

    Forces in N, impulse in N s, times in s, lengths in m; ``time_to_insert_s`` is ``None`` when never inserted.
    ``peak_force_N`` is read through the sensor's bandwidth, ``raw_peak_force_N`` is the logged peak
    (:class:`robots.contact.ForceMetrics`). ``would_stop`` is None or ``{"time_s", "reason", "detail"}``: when and
    why a real Franka would have halted (:func:`robots.limits.would_stop`: the arm's published limits and the
    collision thresholds of :data:`robots.limits.DEFAULT_COLLISION` against the logged contacts).
    """

    inserted: bool
    jammed: bool
    collided: bool
    depth: float
    radial_offset: float
    peak_force_N: float
    rms_force_N: float
    impulse_Ns: float
    max_wall_force_N: float
    box_force_N: float
    time_to_insert_s: float | None
    reasons: list = field(default_factory=list)
    raw_peak_force_N: float | None = None
    over_limit: bool | None = None  # the sensor-filtered force on the peg ever above FORCE_THRESHOLD_N (any time)
    rim_speed: float | None = None  # m/s, the tip's speed where it first goes below the rim (None: never)
    search: dict | None = None  # a search's outcome (robots.peg.search), None without one
    would_stop: dict | None = None
    log: SimulationLog | None = field(default=None, repr=False)

    def to_dict(self) -> dict:
        """The numbers as a JSON-ready dict (without the log)."""
        return {k: getattr(self, k) for k in _FIELDS}

    @classmethod
    def from_dict(cls, record: Mapping) -> PhysicalEvaluation:
        """The evaluation of a record written by :meth:`to_dict` (other keys of ``record`` are ignored)."""
        return cls(**{k: record[k] for k in _FIELDS if k in record})


_FIELDS = ("inserted", "jammed", "collided", "depth", "radial_offset", "peak_force_N", "rms_force_N", "impulse_Ns",
           "max_wall_force_N", "box_force_N", "time_to_insert_s", "reasons", "raw_peak_force_N", "over_limit",
           "rim_speed", "search", "would_stop")


def evaluate_physical(panda: Panda, scene: PegInHoleScene, plan: CartesianPlan, bore: Bore = Bore(), *,
                      contact: ContactModel = ContactModel(), extras: PlantExtras = PlantExtras(),
                      plant: MujocoPlant | None = None, settle: float = SETTLE, depth: float = INSERT_DEPTH,
                      keep_log: bool = False, force_limit: float | None = None,
                      controller_options: Mapping | None = None) -> PhysicalEvaluation:
    """Run ``plan`` on the MuJoCo plant of ``scene`` and judge it physically.

    Parameters
    ----------
    panda : Panda
    scene : PegInHoleScene
        The true scene (the bore stands at its cylinder's axis and base, with its height).
    plan : CartesianPlan
    bore, contact, extras
        The plant's parameters (ignored when ``plant`` is given).
    plant : MujocoPlant, optional
        A prebuilt plant of ``scene`` (reused across runs: its model is compiled once).
    settle : float, default SETTLE
        Seconds simulated after the plan's end.
    depth : float, default INSERT_DEPTH
        The planned depth below the rim, m.
    keep_log : bool, default False
        Keep the simulation log (with its contacts) in ``log``.
    force_limit : float, optional
        N: the controller bounds its press along the insertion axis to this (``OperationalSpaceController``'s
        ``force_limit``, e.g. :data:`PRESS_FORCE_N`); None: the plan's impedance alone.
    controller_options : mapping, optional
        More keywords of the plant's controller (``robots.physics.plant_controller``), e.g.
        ``orientation_stiffness``.
    """
    if not isinstance(plan, CartesianPlan):
        raise TypeError(f"plan must be a robots.CartesianPlan (use CartesianPlan.from_lqr), got {type(plan).__name__}")
    if plant is None:
        plant = MujocoPlant(panda, scene, bore, contact, extras)
    elif not isinstance(plant, MujocoPlant):
        raise TypeError(f"plant must be a robots.physics.MujocoPlant, got {type(plant).__name__}")
    settle = positive(settle, "settle", allow_zero=True)
    options = dict(controller_options or {})
    if force_limit is not None:
        options["force_limit"] = force_limit
    controller = plant_controller(panda, plant, **options) if options else None
    log = simulate(panda, plan, controller, plant=plant, duration=plan.duration + settle)
    return physical_verdict(plant, log, depth, keep_log)


def physical_verdict(plant: MujocoPlant, log: SimulationLog, depth: float = INSERT_DEPTH, keep_log: bool = False,
                     threshold: float = FORCE_THRESHOLD_N) -> PhysicalEvaluation:
    """The :class:`PhysicalEvaluation` of a run's log on ``plant`` (the verdict against the plant's true bore)."""
    return verdict_of_log(log, plant.scene, plant.bore_radius, depth, keep_log, threshold)


def verdict_of_log(log: SimulationLog, scene: PegInHoleScene, bore_radius: float, depth: float = INSERT_DEPTH,
                   keep_log: bool = False, threshold: float = FORCE_THRESHOLD_N, *, robot: Panda | None = None,
                   collision: CollisionThresholds = DEFAULT_COLLISION, cls: type = PhysicalEvaluation,
                   **extra) -> PhysicalEvaluation:
    """The physical verdict of any run with contacts (the MuJoCo plant's, franky-sim's): the insertion against the
    bore of radius ``bore_radius`` at ``scene``'s cylinder, the forces, and ``would_stop`` (``robot``'s limits,
    default ``log.panda``'s, unless ``extra`` gives it). ``cls``: :class:`PhysicalEvaluation` or a subclass, with
    its ``extra`` fields."""
    c = scene.cylinder
    verdict = judge(log.t, log.tool_position, log.contacts, c.base_center[:2], c.rim_height, bore_radius, depth)
    f = force_metrics(log.t, log.tool_position, log.contacts, c.rim_height, depth)
    if "would_stop" not in extra:
        extra["would_stop"] = stop_summary(would_stop(log, log.panda if robot is None else robot,
                                                      collision=collision))
    return cls(verdict.inserted, verdict.jammed, verdict.collided, verdict.depth, verdict.radial_offset,
               f.peak_force_N, f.rms_force_N, f.impulse_Ns, f.max_wall_force_N, f.box_force_N,
               f.time_to_insert_s, list(verdict.reasons), log=log if keep_log else None,
               raw_peak_force_N=f.raw_peak_force_N, over_limit=over_limit(log, threshold),
               rim_speed=rim_speed(log.t, log.tool_position, c.rim_height), **extra)


def over_limit(log: SimulationLog, threshold: float = FORCE_THRESHOLD_N) -> bool:
    """Whether the contact force on the peg, read through the 30 Hz sensor filter
    (:func:`robots.contact.sensor_force`), ever exceeds ``threshold`` N during the run (the collision reflex of a
    Franka set to that threshold would have stopped the arm)."""
    threshold = positive(threshold, "threshold")
    if log.contacts is None:
        raise ValueError("log has no contacts: over_limit needs a run on the MuJoCo plant")
    return bool(np.linalg.norm(sensor_force(log.t, log.contacts.force("peg")), axis=1).max() > threshold)


def rim_speed(t: np.ndarray, tip: np.ndarray, rim_height: float) -> float | None:
    """The tip's speed (central differences) at its first sample below ``rim_height``, m/s; None when never below."""
    t, tip = np.asarray(t, float), np.asarray(tip, float)
    below = np.flatnonzero(tip[:, 2] < rim_height)
    if not below.size:
        return None
    return float(np.linalg.norm(np.gradient(tip, t, axis=0)[below[0]]))


def summarise_physical(evaluations: Sequence[PhysicalEvaluation], kinematic_success: Sequence[bool] | None = None
                       ) -> dict:
    """Rates and medians of one method's physical evaluations over seeds, and the agreement with the kinematic judge.

    Parameters
    ----------
    evaluations : sequence of PhysicalEvaluation
    kinematic_success : sequence of bool, optional
        The kinematic verdicts of the same runs (``robots.peg_in_hole.Evaluation.success``): adds
        ``agreement_rate``, the fraction of runs where both judges agree.
    """
    rs = list(evaluations)
    if not rs:
        raise ValueError("evaluations is empty, expected at least one PhysicalEvaluation")
    out = {"insertion_rate": float(np.mean([r.inserted for r in rs])),
           "jam_rate": float(np.mean([r.jammed for r in rs])),
           "collision_rate": float(np.mean([r.collided for r in rs]))}
    flagged = [r.over_limit for r in rs if r.over_limit is not None]
    out["over_limit_rate"] = float(np.mean(flagged)) if flagged else None
    out["n_over_limit"] = int(np.sum(flagged)) if flagged else None
    for name in ("peak_force_N", "raw_peak_force_N", "rms_force_N", "impulse_Ns", "max_wall_force_N", "box_force_N",
                 "time_to_insert_s", "rim_speed"):
        out[f"median_{name}"] = finite_median([getattr(r, name) for r in rs])
    peaks = [r.peak_force_N for r in rs if r.peak_force_N is not None]
    out["max_peak_force_N"] = float(np.max(peaks)) if peaks else None
    out.update(stop_rates([r.would_stop for r in rs]))
    for name in ("time_to_insert_s", "rim_speed"):
        values = [getattr(r, name) for r in rs if getattr(r, name) is not None]
        out[f"max_{name}"] = float(np.max(values)) if values else None
    if kinematic_success is not None:
        k = [bool(v) for v in kinematic_success]
        if len(k) != len(rs):
            raise ValueError(f"kinematic_success has {len(k)} verdicts for {len(rs)} evaluations")
        out["agreement_rate"] = float(np.mean([a == r.inserted for a, r in zip(k, rs)]))
    return out


def cell_entry(evaluations: Sequence[PhysicalEvaluation]) -> dict:
    """One method's entry of a compliance cell: ``{"insertion", "jam", "peak_force_N", "impulse_Ns"}`` (rates,
    medians over the seeds) plus the collision rate and median largest wall force."""
    s = summarise_physical(evaluations)
    return {"insertion": s["insertion_rate"], "jam": s["jam_rate"], "peak_force_N": s["median_peak_force_N"],
            "impulse_Ns": s["median_impulse_Ns"], "collision": s["collision_rate"],
            "max_wall_force_N": s["median_max_wall_force_N"], "raw_peak_force_N": s["median_raw_peak_force_N"],
            "over_limit": s["over_limit_rate"], "max_peak_force_N": s["max_peak_force_N"],
            "rim_speed": s["median_rim_speed"], "max_rim_speed": s["max_rim_speed"],
            "time_to_insert_s": s["median_time_to_insert_s"], "max_time_to_insert_s": s["max_time_to_insert_s"]}


def plant_config(bore: Bore = Bore(), contact: ContactModel = ContactModel(), extras: PlantExtras = PlantExtras(),
                 settle: float = SETTLE) -> dict:
    """The plant's parameters, JSON-ready (lengths in mm where named so)."""
    return {"clearance_mm": 1000 * bore.clearance, "chamfer_mm": 1000 * bore.chamfer,
            "chamfer_angle_deg": bore.chamfer_angle_deg, "bore_segments": bore.n_segments,
            "friction": contact.friction, "timestep_s": contact.timestep, "solref": list(contact.solref),
            "solimp": list(contact.solimp), "integrator": contact.integrator,
            "joint_damping_Nms_per_rad": extras.joint_damping.tolist(), "armature_kgm2": extras.armature.tolist(),
            "frictionloss_Nm": extras.frictionloss.tolist(), "settle_s": settle}
