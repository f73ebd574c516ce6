"""robots: the Franka Panda through Pinocchio — kinematics, operational-space impedance control driven by
Cartesian (LQR) plans, forward-dynamics simulation, the peg-in-hole scene and task (``robots.peg_in_hole``:
demonstrations, via-point rule, evaluation) and its meshcat visualisation.

The package never imports ``gmrgp`` or ``control``: plans arrive as plain arrays
(:class:`CartesianPlan`, :meth:`CartesianPlan.from_lqr`). ``robots.viz`` imports meshcat lazily.
"""

from .controller import GravityCompensation, OperationalSpaceController, TorqueController
from .panda import Q_HOME, VERTICAL_ROTATION, IKError, Panda, panda_urdf_path
from .peg_in_hole import demonstration_scene, new_situation_scene
from .plan import CartesianPlan, PlanSamples
from .scene import (
    CYLINDER_XY,
    START_POSITION,
    Box,
    Clearances,
    HollowCylinder,
    InsertionResult,
    PegInHoleScene,
)
from .simulation import Push, SimulationDiverged, SimulationLog, SimulationWarning, simulate
from .workspace import ReachCheck, check_reach, rotation_about_z, transform_plan

__all__ = [
    "CYLINDER_XY",
    "START_POSITION",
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
    "PlanSamples",
    "Push",
    "Q_HOME",
    "SimulationDiverged",
    "SimulationLog",
    "SimulationWarning",
    "ReachCheck",
    "check_reach",
    "rotation_about_z",
    "transform_plan",
    "TorqueController",
    "VERTICAL_ROTATION",
    "demonstration_scene",
    "new_situation_scene",
    "panda_urdf_path",
    "simulate",
]
