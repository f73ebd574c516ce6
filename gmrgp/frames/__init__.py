"""Task frames: priors that follow the objects of a task. The task-parameterized GMM, GMR and GMR-based GP
(:mod:`.tp`), their pose counterpart on R^d × S³ (:mod:`.tp_pose`), and a posterior moved by one rigid transform
(:mod:`.transform`).
"""

from .tp import TaskFrames, TaskParameterizedGMM, TaskParameterizedGMRGP
from .tp_pose import PoseTaskFrames, TaskParameterizedPoseGMR, pose_frames_from_affine
from .transform import Transformed

__all__ = ["TaskFrames", "TaskParameterizedGMM", "TaskParameterizedGMRGP", "PoseTaskFrames",
           "TaskParameterizedPoseGMR", "pose_frames_from_affine", "Transformed"]
