"""The contact plant: the Panda and the peg-in-hole scene in MuJoCo, driven by the Pinocchio controllers.

Pinocchio stays the controller's model; MuJoCo is the world. The plant is built at run time from the same
example-robot-data URDF that :class:`~robots.Panda` loads (never vendored):

- the ``package://`` mesh paths are rewritten to the installed share folder and ``<mujoco><compiler
  discardvisual="true" strippath="false"/></mujoco>`` is added; the STL collision meshes load as shipped (MuJoCo
  collides them as convex hulls);
- the two finger joints become fixed joints at the opening of the peg (each finger at ``peg_radius``), as
  Pinocchio's reduced model locks them, so MuJoCo fuses the hand and fingers into ``panda_link7`` exactly as
  ``pinocchio.buildReducedModel`` merges them into joint 7 (the joint-space inertia and gravity agree to 1e-14);
- the peg is a massless cylinder geom on ``panda_link7`` at the pose of Pinocchio's ``peg_tip`` frame (its tip
  there, its axis along the frame's z axis, ``peg_length`` long), so the controller's model needs no peg;
- the scene is static: the table top (a box), the box obstacle and the pedestal of the scene, and the bore: a
  hollow cylinder at the scene's cylinder axis composed of ``n_segments`` boxes (a regular polygon whose inscribed
  circle has radius ``peg_radius + clearance``), each topped by a slab inclined at the chamfer angle, a ring of top
  boxes and a floor box.

Contacts: robot geoms collide with scene geoms only (``contype``/``conaffinity`` bits), never with each other.
Every geom has friction ``contact.friction`` (MuJoCo takes the larger of a pair's), condim 3 (pyramidal cone) and
the same ``solref``/``solimp``. :class:`ContactModel`'s defaults were tuned on the resting-peg test
(``tests/test_physics.py``): a 0.2 kg peg standing on the table has its weight as normal force to 0.1 % and
penetrates about 1e-5 mm, at a 1 ms time step (and at the 0.5 ms default: :attr:`ContactModel.timestep`).

What the plant adds to the controller's model (:class:`PlantExtras`): viscous joint damping, rotor armature and
dry joint friction (``frictionloss``). The controller is told the damping and the armature (it compensates
``b q̇`` and models ``M + diag(armature)``: an identified robot), never the dry friction or the contacts.
``PlantExtras.off()`` removes all three (and the URDF's 0.003 N m s/rad damping): then MuJoCo and Pinocchio's ABA
simulate the same rigid-body dynamics with the same semi-implicit Euler step.
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass, replace
from functools import cached_property
from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin

from ._checks import as_array, count, positive
from .contact import ContactRecorder
from .controller import OperationalSpaceController
from .panda import Panda
from .rotations import quaternion_from_rotation
from .scene import PegInHoleScene

if TYPE_CHECKING:
    import mujoco

__all__ = ["Bore", "ContactModel", "PlantExtras", "MujocoPlant", "mujoco_urdf", "BODY_LABELS", "FreePeg",
           "bore_boxes"]

_FINGER_JOINTS = ("panda_finger_joint1", "panda_finger_joint2")
#: Labels of the scene's parts in the contact log (the robot's parts are "peg" and the link names).
BODY_LABELS = ("table", "box", "pedestal", "bore wall", "bore chamfer", "bore top", "bore floor")


def _import_mujoco():
    try:
        import mujoco
    except ImportError as exc:
        raise ImportError(f"the contact plant needs mujoco (pip install 'gmrgp[robots]' or pip install mujoco): {exc}"
                          ) from exc
    return mujoco


@dataclass(frozen=True)
class Bore:
    """The physical bore: radial clearance and chamfer of the hollow cylinder the peg goes into.

    Parameters
    ----------
    clearance : float, default 5e-4
        Radial clearance between the peg and the bore, m (bore radius = ``peg_radius + clearance``).
    chamfer : float, default 2e-3
        Radial width of the chamfer at the rim, m (0: a sharp edge).
    chamfer_angle_deg : float, default 45
        Angle of the chamfer from the vertical, degrees (its height is ``chamfer / tan(angle)``).
    wall_thickness : float, default 0.01
        Radial thickness of the wall, m.
    n_segments : int, default 24
        Number of wall boxes around the axis (the polygon's inscribed circle is the bore: the clearance is exact at
        the faces and 0.07 mm larger at the vertices for the 8 mm peg; the cost of a step with the peg in the bore
        grows with the number of boxes).
    """

    clearance: float = 5e-4
    chamfer: float = 2e-3
    chamfer_angle_deg: float = 45.0
    wall_thickness: float = 0.01
    n_segments: int = 24

    def __post_init__(self):
        object.__setattr__(self, "clearance", positive(self.clearance, "clearance", allow_zero=True))
        object.__setattr__(self, "chamfer", positive(self.chamfer, "chamfer", allow_zero=True))
        angle = positive(self.chamfer_angle_deg, "chamfer_angle_deg")
        if angle >= 90.0:
            raise ValueError(f"chamfer_angle_deg must be below 90, got {self.chamfer_angle_deg!r}")
        object.__setattr__(self, "chamfer_angle_deg", angle)
        object.__setattr__(self, "wall_thickness", positive(self.wall_thickness, "wall_thickness"))
        object.__setattr__(self, "n_segments", count(self.n_segments, "n_segments", minimum=8))
        if self.chamfer >= self.wall_thickness:
            raise ValueError(f"chamfer={self.chamfer} m must be narrower than wall_thickness={self.wall_thickness} m")

    @property
    def chamfer_height(self) -> float:
        """Vertical extent of the chamfer, m."""
        return self.chamfer / np.tan(np.radians(self.chamfer_angle_deg))


@dataclass(frozen=True)
class ContactModel:
    """MuJoCo's contact and integration settings of the plant.

    Parameters
    ----------
    friction : float, default 0.3
        Coulomb (sliding) friction coefficient of every geom (steel on steel, lubricated: 0.1-0.3; dry: 0.5-0.8).
    timestep : float, default 5e-4
        MuJoCo time step, s (a control period is an integer number of them: two per 1 ms period). At 1 ms a peg
        arriving at 2 m/s (MOGP's plans) travelled 2 mm into the rim's boxes before its first contact step, and the
        solver's answer to that many deep, inconsistent contacts launched the arm at up to 38 m/s (136 kN "peaks");
        at 0.5 ms it enters 1 mm at most and no contact gives back more speed than it removed.
    solref : tuple of float, default (0.002, 1.0)
        Contact time constant (s, at least twice the time step) and damping ratio.
    solimp : tuple of float, default (0.99, 0.999, 0.0005, 0.5, 2.0)
        Impedance (d0, dwidth, width in m, midpoint, power): stiff within 0.5 mm of penetration.
    integrator : str, default "Euler"
        MuJoCo's integrator (semi-implicit Euler, implicit in the joint damping).
    iterations : int, default 50
        Solver iterations per step.
    """

    friction: float = 0.3
    timestep: float = 5e-4
    solref: tuple = (0.002, 1.0)
    solimp: tuple = (0.99, 0.999, 0.0005, 0.5, 2.0)
    integrator: str = "Euler"
    iterations: int = 50

    def __post_init__(self):
        object.__setattr__(self, "friction", positive(self.friction, "friction", allow_zero=True))
        object.__setattr__(self, "timestep", positive(self.timestep, "timestep"))
        object.__setattr__(self, "solref", tuple(as_array(self.solref, (2,), "solref").tolist()))
        object.__setattr__(self, "solimp", tuple(as_array(self.solimp, (5,), "solimp").tolist()))
        if self.integrator not in ("Euler", "implicitfast", "implicit", "RK4"):
            raise ValueError("integrator must be 'Euler', 'implicitfast', 'implicit' or 'RK4', got "
                             f"{self.integrator!r}")
        object.__setattr__(self, "iterations", count(self.iterations, "iterations"))


@dataclass(frozen=True)
class PlantExtras:
    """What the plant adds to the controller's rigid-body model, per joint (scalars broadcast to 7 joints).

    Parameters
    ----------
    joint_damping : float or array-like, default 0.5
        Viscous joint damping, N m s/rad.
    armature : float or array-like, default 0.05
        Rotor inertia reflected at the joint, kg m².
    frictionloss : float or array-like, default 0.02
        Dry (Coulomb) joint friction, N m: the residue a real robot's friction compensation leaves (unknown to the
        controller; 0.05 N m already moves the compliant GMR plan's tip by 2 mm).
    """

    joint_damping: object = 0.5
    armature: object = 0.05
    frictionloss: object = 0.02

    def __post_init__(self):
        for name in ("joint_damping", "armature", "frictionloss"):
            v = getattr(self, name)
            v = np.full(7, positive(v, name, allow_zero=True)) if np.ndim(v) == 0 else as_array(
                v, (7,), name, "one value per joint")
            if np.any(v < 0) or not np.all(np.isfinite(v)):
                raise ValueError(f"{name} must be finite and non-negative, got {v}")
            object.__setattr__(self, name, v)

    @classmethod
    def off(cls) -> PlantExtras:
        """No damping, armature or joint friction: the plant is the controller's rigid-body model."""
        return cls(0.0, 0.0, 0.0)


@dataclass(frozen=True)
class FreePeg:
    """A free-floating peg (no robot), for the contact tests: a solid cylinder with its tip at ``tip``.

    Parameters
    ----------
    tip : array-like, shape (3,)
        Initial position of the peg's lower end centre, m.
    mass : float, default 0.19
        kg (a steel peg of 8 mm radius and 12 cm length).
    radius, length : float
        m.
    tilt_deg : float, default 0
        Initial tilt of the peg's axis from the vertical, about world x, degrees.
    """

    tip: np.ndarray
    mass: float = 0.19
    radius: float = 0.008
    length: float = 0.12
    tilt_deg: float = 0.0

    def __post_init__(self):
        object.__setattr__(self, "tip", as_array(self.tip, (3,), "tip", "peg end position, m"))
        for name in ("mass", "radius", "length"):
            object.__setattr__(self, name, positive(getattr(self, name), name))
        object.__setattr__(self, "tilt_deg", float(as_array(self.tilt_deg, (), "tilt_deg")))


# ---------------------------------------------------------------------------------------------------- building
def mujoco_urdf(panda: Panda) -> str:
    """The Panda's URDF as MuJoCo loads it: absolute mesh paths, fingers fixed at the peg, no visuals.

    Parameters
    ----------
    panda : Panda
        Gives the URDF path, the share folder of the ``package://`` paths and the peg radius (finger opening).

    Returns
    -------
    str
        URDF text with a ``<mujoco><compiler discardvisual="true" strippath="false" fusestatic="true"/></mujoco>``
        element.
    """
    root = ET.parse(panda.urdf_path).getroot()
    for mesh in root.iter("mesh"):
        name = mesh.get("filename", "")
        if name.startswith("package://"):
            mesh.set("filename", os.path.join(panda.package_dir, name[len("package://"):]))
    for joint in root.findall("joint"):
        if joint.get("name") in _FINGER_JOINTS:  # locked at the peg's opening, as Panda's reduced model
            origin, axis = joint.find("origin"), np.array(joint.find("axis").get("xyz").split(), float)
            xyz = np.array(origin.get("xyz").split(), float)
            R = pin.rpy.rpyToMatrix(*np.array(origin.get("rpy", "0 0 0").split(), float))
            origin.set("xyz", " ".join(f"{v:.17g}" for v in xyz + R @ axis * panda.peg_radius))
            joint.set("type", "fixed")
            for tag in ("axis", "limit", "mimic", "dynamics", "safety_controller"):
                for e in joint.findall(tag):
                    joint.remove(e)
    extension = ET.SubElement(root, "mujoco")
    ET.SubElement(extension, "compiler", discardvisual="true", strippath="false", fusestatic="true")
    return ET.tostring(root, encoding="unicode")


def bore_boxes(axis_xy: np.ndarray, base_z: float, height: float, inner_radius: float, bore: Bore) -> list[dict]:
    """The static boxes of a bore: ``{"label", "pos" (3,), "quat" (4,) (w, x, y, z), "half" (3,)}`` each.

    Per segment i at angle θ_i = 2πi/n: a wall box (inner face tangent to the circle of ``inner_radius``, from the
    base up to the chamfer), the chamfer slab (inner face from (``inner_radius``, rim - h) to (``inner_radius +
    chamfer``, rim)), and a top box filling the rest of the rim up to the outer radius; then one floor box below the
    base. The tangential widths are those of the polygon at the outer radius (neighbours overlap inside the wall,
    never inside the bore).
    """
    n, ro = bore.n_segments, inner_radius + bore.wall_thickness
    rim, h = base_z + height, bore.chamfer_height if bore.chamfer > 0 else 0.0
    half_t = ro * np.tan(np.pi / n) * 1.02  # tangential half-width, overlapping at the outer radius
    boxes = []
    for i in range(n):
        th = 2.0 * np.pi * i / n
        u = np.array([np.cos(th), np.sin(th)])  # radial direction
        q_z = np.array([np.cos(th / 2), 0.0, 0.0, np.sin(th / 2)])  # box x axis radial, y tangential
        wall_top = rim - h
        radial = 0.5 * bore.wall_thickness
        boxes.append({"label": "bore wall",
                      "pos": np.r_[axis_xy + (inner_radius + radial) * u, 0.5 * (base_z + wall_top)], "quat": q_z,
                      "half": np.array([radial, half_t, 0.5 * (wall_top - base_z)])})
        if h > 0:
            # chamfer slab: local x along the inward-up normal rotated into the box frame; the slab's inner face is
            # the chamfer plane, the box extends outward/down into the wall by its half-thickness
            a = np.radians(bore.chamfer_angle_deg)  # from the vertical
            length = np.hypot(bore.chamfer, h)
            thick = 0.5 * bore.chamfer * np.cos(a) + 1e-4  # covers the triangle under the chamfer
            mid = np.array([inner_radius + 0.5 * bore.chamfer, rim - 0.5 * h])  # (ρ, z) of the face's centre
            normal = np.array([-np.cos(a), np.sin(a)])  # inward and up, in (ρ, z)
            centre = mid - thick * normal
            # rotating the radial box frame by a about its tangential y axis takes x to -normal (into the wall)
            # and z to the face's direction (sin a, cos a) in (ρ, z)
            q_tilt = np.array([np.cos(a / 2), 0.0, np.sin(a / 2), 0.0])
            boxes.append({"label": "bore chamfer", "pos": np.r_[axis_xy + centre[0] * u, centre[1]],
                          "quat": _quat_mul(q_z, q_tilt), "half": np.array([thick, half_t, 0.5 * length])})
        top_in = inner_radius + bore.chamfer
        if h > 0:
            boxes.append({"label": "bore top", "pos": np.r_[axis_xy + 0.5 * (top_in + ro) * u, rim - 0.5 * h],
                          "quat": q_z, "half": np.array([0.5 * (ro - top_in), half_t, 0.5 * h])})
    floor = 0.5 * bore.wall_thickness
    boxes.append({"label": "bore floor", "pos": np.r_[axis_xy, base_z - floor], "quat": np.array([1.0, 0, 0, 0]),
                  "half": np.array([ro, ro, floor])})
    return boxes


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])


# ---------------------------------------------------------------------------------------------------- the plant
class MujocoPlant:
    """The Panda with its peg and the scene in MuJoCo: the world the controller acts on.

    Parameters
    ----------
    panda : Panda or None
        The robot (its URDF, peg and tool frame); ``None``: no robot (a :class:`FreePeg` scene).
    scene : PegInHoleScene, optional
        Table, box, pedestal and the bore's axis, base and height (its cylinder); ``None``: the robot alone over a
        table at z = 0.
    bore : Bore, default Bore()
        Clearance and chamfer of the bore (its radius is ``peg_radius + clearance``).
    contact : ContactModel, default ContactModel()
    extras : PlantExtras, default PlantExtras()
    free_peg : FreePeg, optional
        A free-floating peg instead of the robot's (``panda`` then ``None``).

    Attributes
    ----------
    model : mujoco.MjModel
        Compiled on first access.
    geom_labels : numpy.ndarray of object, shape (ngeom,)
        The part each geom belongs to: "peg", a robot link name, or one of :data:`BODY_LABELS`.
    """

    def __init__(self, panda: Panda | None, scene: PegInHoleScene | None = None, bore: Bore = Bore(),
                 contact: ContactModel = ContactModel(), extras: PlantExtras = PlantExtras(),
                 free_peg: FreePeg | None = None):
        if panda is not None and not isinstance(panda, Panda):
            raise TypeError(f"panda must be a robots.Panda or None, got {type(panda).__name__}")
        if scene is not None and not isinstance(scene, PegInHoleScene):
            raise TypeError(f"scene must be a robots.PegInHoleScene or None, got {type(scene).__name__}")
        for name, value, kind in (("bore", bore, Bore), ("contact", contact, ContactModel),
                                  ("extras", extras, PlantExtras)):
            if not isinstance(value, kind):
                raise TypeError(f"{name} must be a robots.physics.{kind.__name__}, got {type(value).__name__}")
        if free_peg is not None and not isinstance(free_peg, FreePeg):
            raise TypeError(f"free_peg must be a robots.physics.FreePeg or None, got {type(free_peg).__name__}")
        if (panda is None) == (free_peg is None):
            raise ValueError("give exactly one of panda (the robot's peg) and free_peg")
        self.panda, self.scene, self.bore, self.contact, self.extras, self.free_peg = (
            panda, scene, bore, contact, extras, free_peg)

    def __repr__(self) -> str:
        return (f"MujocoPlant(clearance={self.bore.clearance}, chamfer={self.bore.chamfer}, "
                f"friction={self.contact.friction}, timestep={self.contact.timestep})")

    @property
    def peg_radius(self) -> float:
        """Radius of the peg, m (the Panda's, or the free peg's)."""
        return self.panda.peg_radius if self.panda is not None else self.free_peg.radius

    @property
    def bore_radius(self) -> float:
        """Inner radius of the bore, m."""
        return self.peg_radius + self.bore.clearance

    def with_bore(self, **changes) -> MujocoPlant:
        """A new plant with the bore's fields changed (``clearance=...``)."""
        return MujocoPlant(self.panda, self.scene, replace(self.bore, **changes), self.contact, self.extras,
                           self.free_peg)

    @cached_property
    def _compiled(self):
        mujoco = _import_mujoco()
        spec = mujoco.MjSpec.from_string(mujoco_urdf(self.panda)) if self.panda is not None else mujoco.MjSpec()
        c = self.contact
        spec.option.timestep = c.timestep
        spec.option.integrator = getattr(mujoco.mjtIntegrator, f"mjINT_{c.integrator.upper()}")
        spec.option.iterations = c.iterations
        labels = {}
        if self.panda is not None:
            self._robot(spec, mujoco, labels)
        else:
            self._free_peg(spec, mujoco, labels)
        self._scene(spec, mujoco, labels)
        for g in spec.geoms:  # one contact model for every geom
            g.friction = [c.friction, 0.005, 1e-4]
            g.solref, g.solimp, g.condim = list(c.solref), list(c.solimp), 3
        model = spec.compile()
        geom_labels = np.array([labels.get(model.geom(i).name, model.body(model.geom_bodyid[i]).name)
                                for i in range(model.ngeom)], dtype=object)
        return model, geom_labels

    @property
    def model(self) -> mujoco.MjModel:
        """The compiled ``mujoco.MjModel`` (built on first use)."""
        return self._compiled[0]

    @property
    def geom_labels(self) -> np.ndarray:
        """The part each geom of :attr:`model` belongs to (``"peg"``, ``"box"``, ``"bore wall"``, ...), (n_geom,)."""
        return self._compiled[1]

    def _robot(self, spec, mujoco, labels):
        panda, extras = self.panda, self.extras
        for i, name in enumerate(f"panda_joint{j}" for j in range(1, 8)):
            joint = spec.joint(name)
            joint.damping = [float(extras.joint_damping[i]), 0.0, 0.0]  # linear damping (no higher orders)
            joint.armature, joint.frictionloss = float(extras.armature[i]), float(extras.frictionloss[i])
        for g in spec.geoms:  # robot: collides with the scene only
            g.contype, g.conaffinity = 1, 0
        frame = panda.model.frames[panda.tool_frame_id]
        link7 = spec.body("panda_link7")  # the URDF link of joint 7 = Pinocchio's joint frame
        tip = frame.placement  # relative to joint 7
        L, r = panda.peg_length, panda.peg_radius
        centre = tip.act(np.array([0.0, 0.0, -0.5 * L]))  # the peg runs from the tip up the tool's -z axis
        link7.add_geom(name="peg", type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[r, 0.5 * L, 0.0], pos=centre,
                       quat=quaternion_from_rotation(tip.rotation), mass=0.0, contype=1, conaffinity=0,
                       rgba=[0.85, 0.65, 0.13, 1.0])
        link7.add_site(name="peg_tip", pos=tip.translation, quat=quaternion_from_rotation(tip.rotation))
        labels["peg"] = "peg"

    def _free_peg(self, spec, mujoco, labels):
        p = self.free_peg
        a = np.radians(p.tilt_deg)
        axis = np.array([0.0, -np.sin(a), np.cos(a)])  # tilted about x
        body = spec.worldbody.add_body(name="peg_body", pos=p.tip + 0.5 * p.length * axis,
                                       quat=[np.cos(a / 2), np.sin(a / 2), 0.0, 0.0])
        body.add_freejoint()
        body.add_geom(name="peg", type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[p.radius, 0.5 * p.length, 0.0],
                      mass=p.mass, contype=1, conaffinity=0)
        body.add_site(name="peg_tip", pos=[0.0, 0.0, -0.5 * p.length])
        labels["peg"] = "peg"

    def _scene(self, spec, mujoco, labels):
        scene, world, box_type = self.scene, spec.worldbody, mujoco.mjtGeom.mjGEOM_BOX
        table_z = 0.0 if scene is None else scene.table_height

        def add(label, name, pos, half, quat=(1.0, 0.0, 0.0, 0.0), rgba=(0.6, 0.6, 0.6, 1.0)):
            world.add_geom(name=name, type=box_type, pos=np.asarray(pos, float), size=np.asarray(half, float),
                           quat=np.asarray(quat, float), contype=0, conaffinity=1, rgba=list(rgba))
            labels[name] = label

        # the table top, with a hole under the robot's base (link 1's hull reaches down to the base plate)
        add("table", "table", [0.5, 0.0, table_z - 0.025], [0.5, 0.8, 0.025])
        if scene is None:
            return
        for label, part in (("box", scene.obstacle), ("pedestal", scene.pedestal)):
            if part is not None:
                add(label, label, part.center, 0.5 * part.size)
        c = scene.cylinder
        for i, b in enumerate(bore_boxes(c.base_center[:2], float(c.base_center[2]), c.height, self.bore_radius,
                                         self.bore)):
            add(b["label"], f"bore_{i}", b["pos"], b["half"], b["quat"], rgba=(0.2, 0.45, 0.75, 1.0))

    @property
    def timestep(self) -> float:
        """MuJoCo's time step, s (:func:`robots.simulate` runs an integer number of them per control period)."""
        return float(self.model.opt.timestep)

    def new_data(self, q: np.ndarray | None = None, dq: np.ndarray | None = None) -> mujoco.MjData:
        """A fresh ``mujoco.MjData`` of :attr:`model`; with ``q`` and ``dq`` (7,), the robot at that state
        (forward-computed: its contacts are those of that state)."""
        mujoco = _import_mujoco()
        data = mujoco.MjData(self.model)
        if q is not None:
            data.qpos[:7], data.qvel[:7] = q, dq
            mujoco.mj_forward(self.model, data)
        return data

    @cached_property
    def _stepping(self) -> tuple:
        mujoco, model = _import_mujoco(), self.model
        return mujoco.mj_step, mujoco.mj_applyFT, model.site("peg_tip").id, model.body("panda_link7").id

    def step(self, data: mujoco.MjData, tau: np.ndarray, wrench: np.ndarray | None = None) -> tuple:
        """One MuJoCo step of the robot under joint torques ``tau`` (7,) and ``wrench`` (6,) ``[force, moment]`` at
        the peg tip (world axes, or None): the plant side of :func:`robots.simulate` (:class:`robots.simulation.Plant`).

        Returns
        -------
        q, dq : numpy.ndarray, shape (7,)
            The new joint state (fresh arrays).
        contacts : mujoco.MjData or None
            ``data`` when the step has contacts (what :meth:`contact_recorder`'s recorder reads), else None.
        """
        mj_step, apply_ft, tip_site, hand = self._stepping
        model, qfrc = self.model, data.qfrc_applied
        qfrc[:] = tau
        if wrench is not None:
            apply_ft(model, data, wrench[:3], wrench[3:], data.site_xpos[tip_site], hand, qfrc)
        mj_step(model, data)
        return data.qpos[:7].copy(), data.qvel[:7].copy(), data if data.ncon else None

    def contact_recorder(self, data: mujoco.MjData, n_rows: int) -> ContactRecorder:
        """A :class:`robots.contact.ContactRecorder` of ``n_rows`` control instants, row 0 holding the contacts of
        ``data``'s state."""
        recorder = ContactRecorder(self, n_rows)
        if data.ncon:
            recorder.record(0, data)
        return recorder

    def geom_ids(self, label: str) -> np.ndarray:
        """Indices of the geoms of one part (``"peg"``, ``"box"``, ``"bore wall"``, ...)."""
        return np.flatnonzero(self.geom_labels == label)


# ---------------------------------------------------------------------------------------------------- wiring
def resolve_plant(plant: object, panda: Panda) -> MujocoPlant:
    """``"mujoco"`` -> ``MujocoPlant(panda)`` (the robot over a table); a :class:`MujocoPlant` is returned as is."""
    if isinstance(plant, str):
        if plant != "mujoco":
            raise ValueError(f"plant must be 'pinocchio', 'mujoco' or a robots.physics.MujocoPlant, got {plant!r}")
        return MujocoPlant(panda)
    if not isinstance(plant, MujocoPlant):
        raise TypeError(f"plant must be 'pinocchio', 'mujoco' or a robots.physics.MujocoPlant, got "
                        f"{type(plant).__name__}")
    if plant.panda is None:
        raise ValueError("plant has no robot (it was built with a free peg)")
    return plant


def identified_panda(panda: Panda, extras: PlantExtras) -> Panda:
    """A copy of ``panda`` whose Pinocchio model knows the plant's rotor armature (an identified robot)."""
    twin = Panda(panda.peg_length, panda.peg_radius, panda.q_home)
    twin.model.armature[:] = extras.armature
    return twin


def plant_controller(panda: Panda, plant: MujocoPlant, **options) -> OperationalSpaceController:
    """The operational-space controller for ``plant``: its damping compensated, its armature modelled.

    The dry joint friction and the contacts stay unknown to the controller. ``options`` go to
    :class:`~robots.OperationalSpaceController`.
    """
    model_panda = panda if not np.any(plant.extras.armature) else identified_panda(panda, plant.extras)
    return OperationalSpaceController(model_panda, joint_damping=plant.extras.joint_damping, **options)
