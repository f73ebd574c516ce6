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
from ..contact import force_metrics, judge
from ..panda import Panda
from ..physics import Bore, ContactModel, MujocoPlant, PlantExtras
from ..plan import CartesianPlan
from ..scene import PegInHoleScene
from ..simulation import SimulationLog, simulate
from .stats import finite_median
from .task import INSERT_DEPTH

__all__ = ["SETTLE", "PhysicalEvaluation", "evaluate_physical", "summarise_physical", "cell_entry", "plant_config",
           "finite_median"]

#: Seconds simulated after the plan's end, s.
SETTLE = 0.3


@dataclass(eq=False)
class PhysicalEvaluation:
    """The physical outcome of one reproduction (see :func:`evaluate_physical`); :meth:`to_dict` gives the numbers.

    Forces in N, impulse in N s, times in s, lengths in m; ``time_to_insert_s`` is ``None`` when never inserted.
    ``peak_force_N`` is read through the sensor's bandwidth, ``raw_peak_force_N`` is the logged peak
    (:class:`robots.contact.ForceMetrics`).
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
    log: SimulationLog | None = field(default=None, repr=False)

    def to_dict(self) -> dict:
        """The numbers as a JSON-ready dict (without the log)."""
        return {k: getattr(self, k) for k in _FIELDS}

    @classmethod
    def from_dict(cls, record: Mapping) -> PhysicalEvaluation:
        """The evaluation of a record written by :meth:`to_dict` (other keys of ``record`` are ignored)."""
        return cls(**{k: record[k] for k in _FIELDS if k in record})


_FIELDS = ("inserted", "jammed", "collided", "depth", "radial_offset", "peak_force_N", "rms_force_N", "impulse_Ns",
           "max_wall_force_N", "box_force_N", "time_to_insert_s", "reasons", "raw_peak_force_N")


def evaluate_physical(panda: Panda, scene: PegInHoleScene, plan: CartesianPlan, bore: Bore = Bore(), *,
                      contact: ContactModel = ContactModel(), extras: PlantExtras = PlantExtras(),
                      plant: MujocoPlant | None = None, settle: float = SETTLE, depth: float = INSERT_DEPTH,
                      keep_log: bool = False) -> PhysicalEvaluation:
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
    """
    if not isinstance(plan, CartesianPlan):
        raise TypeError(f"plan must be a robots.CartesianPlan (use CartesianPlan.from_lqr), got {type(plan).__name__}")
    if plant is None:
        plant = MujocoPlant(panda, scene, bore, contact, extras)
    elif not isinstance(plant, MujocoPlant):
        raise TypeError(f"plant must be a robots.physics.MujocoPlant, got {type(plant).__name__}")
    settle = positive(settle, "settle", allow_zero=True)
    log = simulate(panda, plan, plant=plant, duration=plan.duration + settle)
    c = plant.scene.cylinder
    verdict = judge(log.t, log.tool_position, log.contacts, c.base_center[:2], c.rim_height, plant.bore_radius, depth)
    f = force_metrics(log.t, log.tool_position, log.contacts, c.rim_height, depth)
    return PhysicalEvaluation(verdict.inserted, verdict.jammed, verdict.collided, verdict.depth, verdict.radial_offset,
                              f.peak_force_N, f.rms_force_N, f.impulse_Ns, f.max_wall_force_N, f.box_force_N,
                              f.time_to_insert_s, list(verdict.reasons), log=log if keep_log else None,
                              raw_peak_force_N=f.raw_peak_force_N)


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
    for name in ("peak_force_N", "raw_peak_force_N", "rms_force_N", "impulse_Ns", "max_wall_force_N", "box_force_N",
                 "time_to_insert_s"):
        out[f"median_{name}"] = finite_median([getattr(r, name) for r in rs])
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
            "max_wall_force_N": s["median_max_wall_force_N"], "raw_peak_force_N": s["median_raw_peak_force_N"]}


def plant_config(bore: Bore = Bore(), contact: ContactModel = ContactModel(), extras: PlantExtras = PlantExtras(),
                 settle: float = SETTLE) -> dict:
    """The plant's parameters, JSON-ready (lengths in mm where named so)."""
    return {"clearance_mm": 1000 * bore.clearance, "chamfer_mm": 1000 * bore.chamfer,
            "chamfer_angle_deg": bore.chamfer_angle_deg, "bore_segments": bore.n_segments,
            "friction": contact.friction, "timestep_s": contact.timestep, "solref": list(contact.solref),
            "solimp": list(contact.solimp), "integrator": contact.integrator,
            "joint_damping_Nms_per_rad": extras.joint_damping.tolist(), "armature_kgm2": extras.armature.tolist(),
            "frictionloss_Nm": extras.frictionloss.tolist(), "settle_s": settle}
