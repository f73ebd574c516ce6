"""The contact plant's physical sanity checks: what no physical robot does, refused or reported.

A rigid-contact simulator accepts states that no robot reaches: a peg that starts inside the table is pushed out by
the solver's full stiffness in one step, and the arm is thrown across the workspace while the log stays finite.
These checks catch that, with thresholds far beyond any physical robot's, so that a sane run never trips them:

- **Before the run** (:func:`check_start`): a start whose deepest contact penetration exceeds
  :data:`START_PENETRATION_M` (1 mm; a peg resting on the table penetrates 0.1 mm at most) raises
  :class:`PenetrationError` naming the bodies, the depth and the tool position: start the plan above the surface.
- **After the run** (:func:`physical_checks`, in ``log.summary()``; :func:`physical_warnings`, a
  :class:`robots.SimulationWarning` each): a contact force above :data:`CONTACT_FORCE_WARN_N` (50 kN, the mean
  over one control period; a 7 kg reflected mass stopped from 2 m/s within 1 ms gives 14 kN, and the task's own
  hardest strikes 10 kN) and a joint speed above :data:`JOINT_SPEED_WARN_RAD_S` (10 rad/s, four times the Panda's
  fastest joint, 2.61 rad/s), each named with its time and, for the force, the pair of bodies.

The functions read only a plant, its data and a log (duck-typed: ``t``, ``dq``, ``contacts``): the simulation loop
calls :func:`check_start` once, after the plant's ``new_data``, and ``SimulationLog.summary()`` and
:func:`robots.simulate`'s warnings call the others.
"""

from __future__ import annotations

import numpy as np

__all__ = ["PenetrationError", "check_start", "physical_checks", "physical_warnings", "START_PENETRATION_M",
           "CONTACT_FORCE_WARN_N", "JOINT_SPEED_WARN_RAD_S"]

#: deepest contact penetration accepted at the start of a run, m
START_PENETRATION_M = 1e-3
#: a contact force (per control period, N) above this is beyond any physical robot's: a SimulationWarning
CONTACT_FORCE_WARN_N = 5e4
#: a joint speed (rad/s) above this is beyond any physical robot's: a SimulationWarning
JOINT_SPEED_WARN_RAD_S = 10.0


class PenetrationError(ValueError):
    """A physical run would start with a body inside another (deeper than :data:`START_PENETRATION_M`)."""


def check_start(plant, data) -> None:
    """Raise :class:`PenetrationError` when the state in ``data`` (after ``mj_forward``) has a contact deeper than
    :data:`START_PENETRATION_M`, naming the two bodies, the depth and where the tool is.

    Parameters
    ----------
    plant : robots.physics.MujocoPlant
        For its geoms' labels (``plant.geom_labels``); a plant without them is not checked.
    data : mujoco.MjData
        The initial state, contacts computed (``plant.new_data(q, dq)``).
    """
    n = int(getattr(data, "ncon", 0))  # another kind of plant (robots.simulation.Plant) has no MuJoCo contacts
    if n == 0 or not hasattr(plant, "geom_labels"):
        return
    dist = np.asarray(data.contact.dist[:n], dtype=float)
    i = int(np.argmin(dist))
    depth = -float(dist[i])
    if depth <= START_PENETRATION_M:
        return
    labels = plant.geom_labels
    a, b = labels[int(data.contact.geom1[i])], labels[int(data.contact.geom2[i])]
    where = ""
    try:
        tip = np.asarray(data.site("peg_tip").xpos, dtype=float)
        where = f" (the peg tip at {np.round(tip, 4).tolist()} m)"
    except KeyError:  # a plant without the peg's site
        pass
    raise PenetrationError(
        f"the run would start with {a!r} {1e3 * depth:.1f} mm inside {b!r}{where}, more than "
        f"{1e3 * START_PENETRATION_M:g} mm (robots.sanity.START_PENETRATION_M): the contact solver would throw the "
        "arm out at once. Start the plan (or q0) above the surface")


def physical_checks(log) -> dict:
    """The largest joint speed and contact force of a physical run, with their times and bodies, as plain values.

    Returns
    -------
    dict
        ``max_joint_speed_rad_s``, ``t_max_joint_speed_s``, ``max_speed_joint`` (1-based), ``max_contact_force_N``,
        ``t_max_contact_force_s``, ``max_contact_pair`` ("robot part / scene part", or "" without contact), the
        thresholds ``joint_speed_warn_rad_s`` and ``contact_force_warn_N``, and ``physical_warnings`` (the
        messages of :func:`physical_warnings`, empty for a sane run). Empty for a log without contacts (a
        kinematic plant).
    """
    contacts = getattr(log, "contacts", None)
    if contacts is None:
        return {}
    t = np.asarray(log.t, dtype=float)
    speed = np.abs(np.asarray(log.dq, dtype=float))
    k, j = np.unravel_index(int(np.argmax(speed)), speed.shape) if speed.size else (0, 0)
    peak, when, pair = 0.0, float(t[0]), ""
    for (robot, scene), f in contacts.forces.items():
        norm = np.linalg.norm(f, axis=1)
        if norm.size and norm.max() > peak:
            r = int(np.argmax(norm))
            peak, when, pair = float(norm[r]), float(contacts.t[r]), f"{robot} / {scene}"
    out = {"max_joint_speed_rad_s": float(speed[k, j]) if speed.size else 0.0, "t_max_joint_speed_s": float(t[k]),
           "max_speed_joint": int(j) + 1, "max_contact_force_N": peak, "t_max_contact_force_s": when,
           "max_contact_pair": pair, "joint_speed_warn_rad_s": JOINT_SPEED_WARN_RAD_S,
           "contact_force_warn_N": CONTACT_FORCE_WARN_N}
    out["physical_warnings"] = _messages(out)
    return out


def _messages(s: dict) -> list[str]:
    out = []
    if s["max_contact_force_N"] > CONTACT_FORCE_WARN_N:
        out.append(f"a contact force of {s['max_contact_force_N'] / 1e3:.1f} kN between {s['max_contact_pair']} at "
                   f"t = {s['t_max_contact_force_s']:.3f} s, beyond any physical robot's (more than "
                   f"{CONTACT_FORCE_WARN_N / 1e3:g} kN, robots.sanity.CONTACT_FORCE_WARN_N): the simulated contact "
                   "is not physical (a strike too fast for the time step, or a start inside a body); do not read "
                   "forces or outcomes from this run")
    if s["max_joint_speed_rad_s"] > JOINT_SPEED_WARN_RAD_S:
        out.append(f"joint {s['max_speed_joint']} reached {s['max_joint_speed_rad_s']:.1f} rad/s at "
                   f"t = {s['t_max_joint_speed_s']:.3f} s, beyond any physical robot's (more than "
                   f"{JOINT_SPEED_WARN_RAD_S:g} rad/s, robots.sanity.JOINT_SPEED_WARN_RAD_S; the Panda's limit is "
                   "2.61 rad/s): the arm was thrown by the contact solver")
    return out


def physical_warnings(log) -> list[str]:
    """The messages of the checks of :func:`physical_checks` that a run failed (empty for a sane run)."""
    s = physical_checks(log)
    return s.get("physical_warnings", [])
