"""Contact forces of a physical run, per pair of bodies at the control rate, and the physical judge.

:class:`ContactRecorder` reads MuJoCo's contacts after each control period (``mj_contactForce``, rotated to world
axes) and sums them per pair (robot part, scene part): "peg" or a link name against one of
:data:`robots.physics.BODY_LABELS`. :class:`ContactLog` holds the force on the robot part, (N, 3) per pair.

The judge (:func:`judge`), with ``depth`` the planned insertion depth below the rim:

- **insertion**: at the end the peg tip is inside the bore (within the bore's radius of its axis) and at least
  ``0.9 depth`` below the rim;
- **jam**: not inserted, and at the end the peg is stalled (tip speed below ``stall_speed`` over the last
  ``stall_window`` seconds) while touching the bore;
- **collision**: any contact of the robot or the peg with the box.

Force metrics (:func:`force_metrics`), over the insertion window (from the first control instant at which the tip is
below ``rim + window_above`` to the end): the peak and RMS of the total contact force on the peg, its impulse
``∫ |F| dt``; over the whole run: the largest force of the bore's wall (wall and chamfer) on the peg, the largest
force on the box, and the time at which the tip first reaches ``0.9 depth`` (time to insert).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from ._checks import positive

__all__ = ["ContactRecorder", "ContactLog", "Verdict", "ForceMetrics", "judge", "force_metrics",
           "INSERTED_FRACTION"]

#: Fraction of the planned depth the tip must reach for an insertion.
INSERTED_FRACTION = 0.9
_BORE = ("bore wall", "bore chamfer", "bore top", "bore floor")
_WALL = ("bore wall", "bore chamfer")


@dataclass(frozen=True, eq=False)
class ContactLog:
    """Contact forces per pair at the control instants.

    Row k holds the contacts of the MuJoCo step that ended at ``t[k]`` (MuJoCo computes them from the state at the
    step's start, ``t[k-1]``; row 0 is empty unless the run starts in contact).

    Attributes
    ----------
    t : numpy.ndarray, shape (N,)
    forces : dict of (str, str) to numpy.ndarray, shape (N, 3)
        Force on the first (robot) part from the second (scene) part, world axes, N.
    points : dict of (str, str) to numpy.ndarray, shape (N, 3)
        Force-weighted mean contact point of the pair (NaN without contact), m.
    penetration : numpy.ndarray, shape (N,)
        Deepest penetration of any contact, m (0 without contact).
    n_contacts : numpy.ndarray of int, shape (N,)
    """

    t: np.ndarray
    forces: dict
    points: dict
    penetration: np.ndarray
    n_contacts: np.ndarray

    def force(self, robot: str | None = None, scene: tuple | str | None = None) -> np.ndarray:
        """Sum of the pairs' forces (N, 3) whose robot part is ``robot`` and scene part in ``scene`` (None: any)."""
        scene = (scene,) if isinstance(scene, str) else scene
        total = np.zeros((len(self.t), 3))
        for (a, b), f in self.forces.items():
            if (robot is None or a == robot) and (scene is None or b in scene):
                total += f
        return total


class ContactRecorder:
    """Reads a plant's contacts into per-pair arrays, one row per control instant (see the module notes)."""

    def __init__(self, plant, n_rows: int):
        import mujoco

        self._mujoco, self._labels, self._n = mujoco, plant.geom_labels, n_rows
        self._scene_geom = np.isin(plant.geom_labels, _SCENE_SET)
        self._forces: dict = {}
        self._points: dict = {}
        self._pen = np.zeros(n_rows)
        self._count = np.zeros(n_rows, dtype=int)
        self._buf = np.zeros(6)
        self._model = plant.model

    def record(self, k: int, data) -> None:
        """Row ``k`` from the current contacts of ``data``."""
        n = data.ncon
        self._count[k] = n
        if n == 0:
            return
        con, labels, buf, scene_geom = data.contact, self._labels, self._buf, self._scene_geom
        self._pen[k] = max(0.0, -float(np.min(con.dist[:n])))
        sums = {}
        for i in range(n):
            g1, g2 = int(con.geom1[i]), int(con.geom2[i])
            self._mujoco.mj_contactForce(self._model, data, i, buf)
            f_world = con.frame[i].reshape(3, 3).T @ buf[:3]  # force of geom1 on geom2, world axes
            if scene_geom[g1]:  # scene part first: the robot part (geom2) receives +f
                pair, f = (labels[g2], labels[g1]), f_world
            else:
                pair, f = (labels[g1], labels[g2]), -f_world
            s = sums.setdefault(pair, [np.zeros(3), np.zeros(3), 0.0])
            s[0] += f
            w = float(np.linalg.norm(f))
            s[1] += w * con.pos[i]
            s[2] += w
        for pair, (f, p, w) in sums.items():
            if pair not in self._forces:
                self._forces[pair] = np.zeros((self._n, 3))
                self._points[pair] = np.full((self._n, 3), np.nan)
            self._forces[pair][k] = f
            if w > 0:
                self._points[pair][k] = p / w

    def log(self, t: np.ndarray) -> ContactLog:
        return ContactLog(np.asarray(t, float).copy(), dict(self._forces), dict(self._points), self._pen.copy(),
                          self._count.copy())


_SCENE_SET = np.array(("table", "box", "pedestal") + _BORE, dtype=object)


@dataclass(frozen=True)
class Verdict:
    """The physical judge's verdict (see the module notes); truthy when inserted.

    Attributes
    ----------
    inserted, jammed, collided : bool
    depth : float
        Final tip depth below the rim, m.
    radial_offset : float
        Final tip distance from the bore's axis, m.
    final_speed : float
        Mean tip speed over the stall window, m/s.
    touching_bore : bool
        The peg touches the bore at the end.
    reasons : tuple of str
    """

    inserted: bool
    jammed: bool
    collided: bool
    depth: float
    radial_offset: float
    final_speed: float
    touching_bore: bool
    reasons: tuple = field(default=())

    def __bool__(self) -> bool:
        return self.inserted


@dataclass(frozen=True)
class ForceMetrics:
    """Force measurements of a physical run (N, N s, s); ``time_to_insert`` is ``None`` when never inserted."""

    peak_force_N: float
    rms_force_N: float
    impulse_Ns: float
    max_wall_force_N: float
    box_force_N: float
    time_to_insert_s: float | None

    def to_dict(self) -> dict:
        return asdict(self)


def _tip_checks(t, tip, axis_xy, rim_z):
    t = np.asarray(t, float)
    tip = np.asarray(tip, float)
    if tip.ndim != 2 or tip.shape[1] != 3 or len(tip) != len(t) or len(t) < 2:
        raise ValueError(f"tip has shape {tip.shape}, expected (N, 3) with N = len(t) >= 2")
    return t, tip, np.asarray(axis_xy, float), float(rim_z)


def judge(t: np.ndarray, tip: np.ndarray, contacts: ContactLog, axis_xy: np.ndarray, rim_z: float,
          bore_radius: float, depth: float, *, stall_speed: float = 2e-3, stall_window: float = 0.1,
          touch_force: float = 0.5) -> Verdict:
    """The physical verdict of a run (see the module notes).

    Parameters
    ----------
    t : array-like, shape (N,)
        Control instants, s.
    tip : array-like, shape (N, 3)
        Peg-tip positions, m.
    contacts : ContactLog
    axis_xy : array-like, shape (2,)
        The (true) bore's axis, m.
    rim_z : float
        Height of the bore's rim, m.
    bore_radius : float
        Inner radius of the bore, m.
    depth : float
        Planned insertion depth below the rim, m.
    stall_speed : float, default 2e-3
        m/s; slower than this over the last ``stall_window`` s is stalled.
    stall_window : float, default 0.1
        s.
    touch_force : float, default 0.5
        N; a bore force above this at the end is touching.
    """
    t, tip, axis_xy, rim_z = _tip_checks(t, tip, axis_xy, rim_z)
    depth = positive(depth, "depth")
    bore_radius = positive(bore_radius, "bore_radius")
    if not isinstance(contacts, ContactLog):
        raise TypeError(f"contacts must be a robots.contact.ContactLog, got {type(contacts).__name__}")
    final_depth = rim_z - float(tip[-1, 2])
    radial = float(np.hypot(*(tip[-1, :2] - axis_xy)))
    window = t >= t[-1] - positive(stall_window, "stall_window")
    window[-2:] = True
    path = np.linalg.norm(np.diff(tip[window], axis=0), axis=1).sum()
    speed = float(path / max(t[window][-1] - t[window][0], 1e-12))
    bore_force = np.linalg.norm(contacts.force("peg", _BORE)[-1])
    touching = bool(bore_force > touch_force)
    inserted = bool(final_depth >= INSERTED_FRACTION * depth and radial <= bore_radius + 1e-4)
    jammed = bool(not inserted and touching and speed < stall_speed)
    collided = bool(np.any(np.linalg.norm(contacts.force(None, "box"), axis=1) > 0.0))
    reasons = []
    if not inserted:
        reasons.append(f"the tip ends {1000 * final_depth:.1f} mm below the rim, {1000 * radial:.2f} mm from the axis "
                       f"(needs >= {1000 * INSERTED_FRACTION * depth:.1f} mm within {1000 * bore_radius:.2f} mm)")
    if jammed:
        reasons.append(f"stalled ({1000 * speed:.2f} mm/s) against the bore ({bore_force:.1f} N)")
    if collided:
        reasons.append("contact with the box")
    return Verdict(inserted, jammed, collided, final_depth, radial, speed, touching, tuple(reasons))


def force_metrics(t: np.ndarray, tip: np.ndarray, contacts: ContactLog, rim_z: float, depth: float,
                  window_above: float = 0.01) -> ForceMetrics:
    """Peak, RMS and impulse of the peg's contact force during the insertion; wall and box forces; time to insert.

    Parameters
    ----------
    t, tip, contacts, rim_z, depth
        As :func:`judge`.
    window_above : float, default 0.01
        The insertion window starts when the tip first goes below ``rim_z + window_above``, m.
    """
    t, tip, _, rim_z = _tip_checks(t, tip, np.zeros(2), rim_z)
    depth = positive(depth, "depth")
    f_peg = np.linalg.norm(contacts.force("peg"), axis=1)
    below = np.flatnonzero(tip[:, 2] < rim_z + positive(window_above, "window_above", allow_zero=True))
    if below.size:
        w = slice(int(below[0]), None)
        fw, tw = f_peg[w], t[w]
        peak = float(fw.max())
        impulse = float(np.sum(0.5 * (fw[1:] + fw[:-1]) * np.diff(tw))) if len(fw) > 1 else 0.0
        rms = float(np.sqrt(np.mean(fw ** 2)))
    else:
        peak = rms = impulse = 0.0
    wall = float(np.linalg.norm(contacts.force("peg", _WALL), axis=1).max())
    box = float(np.linalg.norm(contacts.force(None, "box"), axis=1).max())
    reached = np.flatnonzero(rim_z - tip[:, 2] >= INSERTED_FRACTION * depth)
    return ForceMetrics(peak, rms, impulse, wall, box, float(t[reached[0]] - t[0]) if reached.size else None)
