"""robots: the Franka Panda through Pinocchio — kinematics, operational-space impedance control driven by
Cartesian (LQR) plans, forward-dynamics simulation, the peg-in-hole scene and task (``robots.peg_in_hole``:
demonstrations, via-point rule, evaluation), the experiment's runs (``robots.experiment``: one robustness run from
the learners and the planner it is given; ``robots.replanning``: a moving scene and re-planning during the motion)
and its meshcat visualisation.

The package never imports ``gmrgp`` or ``control``: plans arrive as plain arrays
(:class:`CartesianPlan`, :meth:`CartesianPlan.from_lqr`), learners and planners as callables. ``robots.viz``
imports meshcat lazily. Errors: a wrong type raises ``TypeError``, a wrong value ``ValueError``, both naming the
argument.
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
from .simulation import Push, SimulationDivergedError, SimulationLog, SimulationWarning, simulate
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
    "SimulationDivergedError",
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


def __getattr__(name: str):
    if name == "SimulationDiverged":  # the former name, for one release (warns)
        from . import simulation

        return simulation.__getattr__(name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
