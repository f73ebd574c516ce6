"""robots: the robot platform — the Franka Panda through Pinocchio, its controllers, its plants and its views.

- :class:`Panda` (:mod:`robots.panda`): kinematics, inverse kinematics and the reach of a 7-joint Panda with a peg.
- Controllers (:mod:`robots.controller`): operational-space impedance driven by a :class:`CartesianPlan`
  (:mod:`robots.plan`: the LQR's gains as stiffness), gravity compensation, joint torques.
- Plants: :func:`simulate` (:mod:`robots.simulation`) is the one loop; it steps Pinocchio's forward dynamics at
  1 kHz, the MuJoCo contact plant of :mod:`robots.physics` (contact forces in :mod:`robots.contact`, its physical
  sanity checks in :mod:`robots.sanity`), or any object with the small interface of
  :class:`robots.simulation.Plant`. Rotations and quaternions: :mod:`robots.rotations`.
- The world: :class:`PegInHoleScene` and its geometric checks (:mod:`robots.scene`), perception
  (:mod:`robots.perception`), reach checks and rigid moves of a plan (:mod:`robots.workspace`), plan files for
  other controllers (:mod:`robots.export`), meshcat pages (:mod:`robots.viz`).

The paper's peg-in-hole task and its experiments live in :mod:`robots.peg`, on top of the platform, which never
imports it. The package never imports ``gmrgp`` or ``control``: plans arrive as plain arrays
(:class:`CartesianPlan`, :meth:`CartesianPlan.from_lqr`), learners and planners as callables. meshcat and mujoco are
imported lazily. Errors: a wrong type raises ``TypeError``, a wrong value ``ValueError``, both naming the argument.
"""

from ._deprecation import alias_modules as _alias_modules
from ._deprecation import moved_name as _moved_name
from .controller import GravityCompensation, OperationalSpaceController, TorqueController
from .panda import Q_HOME, VERTICAL_ROTATION, IKError, Panda, panda_urdf_path
from .plan import CartesianPlan, PlanSamples
from .sanity import PenetrationError
from .scene import Box, Clearances, HollowCylinder, InsertionResult, PegInHoleScene
from .simulation import Push, SimulationDivergedError, SimulationLog, SimulationWarning, simulate
from .workspace import ReachCheck, check_reach, rotation_about_z, transform_plan

__all__ = [
    "Box",
    "CartesianPlan",
    "Clearances",
    "GravityCompensation",
    "HollowCylinder",
    "IKError",
    "InsertionResult",
    "OperationalSpaceController",
    "Panda",
    "PegInHoleScene",
    "PenetrationError",
    "PlanSamples",
    "Push",
    "Q_HOME",
    "SimulationDivergedError",
    "SimulationLog",
    "SimulationWarning",
    "ReachCheck",
    "check_reach",
    "rotation_about_z",
    "transform_plan",
    "TorqueController",
    "VERTICAL_ROTATION",
    "panda_urdf_path",
    "simulate",
]

#: names of the peg task that this package re-exported before robots.peg: they work for one release, with a warning
_TASK_NAMES = ("CYLINDER_XY", "START_POSITION", "demonstration_scene", "new_situation_scene")

# the task's flat modules of 0.1 import as their robots.peg homes for one release, with a warning
_alias_modules({
    "robots.peg_in_hole": "robots.peg.task", "robots.experiment": "robots.peg.runs",
    "robots.peg_frames": "robots.peg.frames", "robots.replanning": "robots.peg.online",
    "robots.tilted_hole": "robots.peg.tilted", "robots.contact_task": "robots.peg.compliance",
})


def __getattr__(name: str):
    if name == "SimulationDiverged":  # the former name, for one release (warns)
        return _moved_name("robots.SimulationDiverged", "robots.simulation", "SimulationDivergedError")
    if name in _TASK_NAMES:
        return _moved_name(f"robots.{name}", "robots.peg.task", name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
