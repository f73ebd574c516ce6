"""gmrgp — learning from demonstration with GMR-based Gaussian processes.

Implements Jaquier, Ginsbourger & Calinon, "Learning from demonstration with model-based Gaussian process"
(CoRL 2019): a Gaussian mixture model fitted by EM, Gaussian mixture regression, and the multi-output GP whose
prior mean and kernel come from the GMR, conditioned on via-points. Needs numpy and scipy only.

The package is read as a map; every public name is also here, as ``gmrgp.X``:

- :mod:`gmrgp.models`: ``GaussianMixture``, ``GMR``, ``GMRGP`` (the paper's models); :mod:`gmrgp.kernels`.
- :mod:`gmrgp.baselines`: ``MOGP``, ``ProMP``, ``KMP``, ``GMRViaPoints`` (the paper's comparison).
- :mod:`gmrgp.pose`: the models on R^d × S³ (``PoseGMM``, ``PoseGMR``, ``PoseGMRGP``, ``PoseChart``), the manifold
  functions (:mod:`gmrgp.manifolds`) and the pose baselines (:mod:`gmrgp.pose_eval`).
- :mod:`gmrgp.frames`: task frames (``TaskFrames``, the task-parameterized GMM / GMR-based GP, their pose
  counterpart) and ``Transformed``.
- :mod:`gmrgp.data`: your demonstrations (``read_demos``, ``read_struct_demos``, ``read_task_demos``,
  ``align_demos``, ``select_n_components``, ``make_letter_b``, ``stack_demos``).
- :mod:`gmrgp.io` (``save`` / ``load``), :mod:`gmrgp.pipeline` (demonstrations to a fitted model in one call).

The engines underneath (``gmrgp._engine``) are private.
"""

import sys as _sys

from ._checks import NotFittedError
from ._deprecation import alias_modules as _alias_modules
from ._engine.dense import BoundHit, BoundWarning
from ._engine.linalg import IllConditionedError
from ._engine.via import ViaPointMissWarning, ViaResiduals
from .baselines import KMP, MOGP, GMRViaPoints, ProMP, condition_gmr
from .data import (
    Alignment,
    ComponentSelection,
    DemoFileError,
    Demonstrations,
    ModelCandidate,
    ModelSelection,
    TaskDemonstrations,
    align_demos,
    dtw,
    make_letter_b,
    read_demos,
    read_struct_demos,
    read_task_demos,
    resample_demos,
    select_model,
    select_n_components,
    stack_demos,
    time_input,
)
from .frames import (
    PoseTaskFrames,
    TaskFrames,
    TaskParameterizedGMM,
    TaskParameterizedGMRGP,
    TaskParameterizedPoseGMM,
    TaskParameterizedPoseGMR,
    TaskParameterizedPoseGMRGP,
    Transformed,
    pose_frames_from_affine,
)
from .io import ModelFileError, load, save
from .kernels import RBF, Kernel, Matern12, Matern32, Matern52, Product, Stationary, Sum
from .models import GMR, GMRGP, GaussianMixture
from .pose import PoseChart, PoseGMM, PoseGMR, PoseGMRGP, manifolds
from .pose import baselines as pose_eval

__version__ = "0.1.0"

__all__ = [
    # the paper's models and kernels
    "GaussianMixture", "GMR", "GMRGP",
    "Kernel", "Stationary", "Matern52", "Matern32", "Matern12", "RBF", "Sum", "Product",
    # the baselines
    "KMP", "MOGP", "GMRViaPoints", "ProMP", "condition_gmr",
    # poses (R^d × S³, quaternions (w, x, y, z))
    "manifolds", "pose_eval", "PoseChart", "PoseGMM", "PoseGMR", "PoseGMRGP",
    # task frames
    "TaskFrames", "TaskParameterizedGMM", "TaskParameterizedGMRGP", "PoseTaskFrames", "TaskParameterizedPoseGMR",
    "TaskParameterizedPoseGMM", "TaskParameterizedPoseGMRGP", "pose_frames_from_affine", "Transformed",
    # your demonstrations
    "read_demos", "Demonstrations", "DemoFileError", "read_struct_demos", "read_task_demos", "TaskDemonstrations",
    "align_demos", "Alignment", "dtw", "select_n_components", "ComponentSelection",
    "select_model", "ModelSelection", "ModelCandidate",
    "stack_demos", "resample_demos", "make_letter_b", "time_input",
    # files, errors and warnings
    "save", "load", "ModelFileError", "IllConditionedError", "NotFittedError", "BoundWarning", "BoundHit",
    "ViaResiduals", "ViaPointMissWarning",
]

_sys.modules.setdefault("gmrgp.manifolds", manifolds)  # the documented path of the manifold functions

# the flat modules of 0.1 (gmrgp.tp, gmrgp.gmm, ...) import as their new homes for one release, with a warning
_alias_modules({
    "gmrgp.gmm": "gmrgp.models.gmm", "gmrgp.gmr": "gmrgp.models.gmr", "gmrgp.gp": "gmrgp.models.gp",
    "gmrgp.mogp": "gmrgp.baselines.mogp", "gmrgp.promp": "gmrgp.baselines.promp", "gmrgp.kmp": "gmrgp.baselines.kmp",
    "gmrgp.gmr_via": "gmrgp.baselines.gmr_via", "gmrgp.pose_eval": "gmrgp.pose.baselines",
    "gmrgp.tp": "gmrgp.frames.tp", "gmrgp.tp_pose": "gmrgp.frames.tp_pose", "gmrgp.transform": "gmrgp.frames.transform",
    "gmrgp.struct_demos": "gmrgp.data.matlab", "gmrgp.align": "gmrgp.data.align",
    "gmrgp.selection": "gmrgp.data.selection", "gmrgp.demos": "gmrgp.data.demos",
})
