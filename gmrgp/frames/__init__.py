"""Task frames: priors that follow the objects of a task. The task-parameterized GMM, GMR and GMR-based GP
(:mod:`.tp`), their pose counterpart on R^d × S³ (:mod:`.tp_pose`: frames and the GMR per frame;
:mod:`.tp_pose_gmm`: the joint EM on poses; :mod:`.tp_pose_gp`: its GMR-based GP), and a posterior moved by one
rigid transform (:mod:`.transform`).
"""

from .tp import TaskFrames, TaskParameterizedGMM, TaskParameterizedGMRGP
from .tp_pose import PoseTaskFrames, TaskParameterizedPoseGMR, pose_frames_from_affine
from .tp_pose_gmm import TaskParameterizedPoseGMM
from .tp_pose_gp import TaskParameterizedPoseGMRGP
from .transform import Transformed

__all__ = ["TaskFrames", "TaskParameterizedGMM", "TaskParameterizedGMRGP", "PoseTaskFrames",
           "TaskParameterizedPoseGMR", "TaskParameterizedPoseGMM", "TaskParameterizedPoseGMRGP",
           "pose_frames_from_affine", "Transformed"]
