"""gmrgp — learning from demonstration with GMR-based Gaussian processes.

Implements Jaquier, Ginsbourger & Calinon, "Learning from demonstration with model-based Gaussian process"
(CoRL 2019): a Gaussian mixture model fitted by EM, Gaussian mixture regression, and the multi-output GP whose
prior mean and kernel come from the GMR, conditioned on via-points.
"""

from ._checks import NotFittedError
from ._gp_engine import BoundHit, BoundWarning
from ._linalg import IllConditionedError
from .demos import make_letter_b, resample_demos, stack_demos, time_input
from .gmm import GaussianMixture
from .gmr import GMR
from .gp import GMRGP
from .io import ModelFileError, load, save
from .kernels import RBF, Kernel, Matern12, Matern32, Matern52, Product, Stationary, Sum

__version__ = "0.1.0"

__all__ = [
    "GaussianMixture", "GMR", "GMRGP",
    "Kernel", "Stationary", "Matern52", "Matern32", "Matern12", "RBF", "Sum", "Product",
    "stack_demos", "resample_demos", "make_letter_b", "time_input",
    "save", "load", "ModelFileError", "IllConditionedError", "NotFittedError", "BoundWarning", "BoundHit",
]

# baselines of the paper's comparison (MOGP with an LMC kernel, GMR with via-points, ProMP, KMP); your own
# demonstrations: reading files, alignment and the choice of the number of components
from . import manifolds, pose_eval
from ._via import ViaPointMissWarning, ViaResiduals
from .align import Alignment, align_demos, dtw
from .data import DemoFileError, Demonstrations, read_demos
from .gmr_via import GMRViaPoints, condition_gmr
from .kmp import KMP
from .mogp import MOGP
from .pose import PoseChart, PoseGMM, PoseGMR, PoseGMRGP
from .promp import ProMP
from .selection import ComponentSelection, select_n_components
from .struct_demos import read_struct_demos

# task-parameterized priors (issue 21): frames per demonstration, TP-GMM / TP-GMR / the GMR-based GP at new frames
from .tp import TaskDemonstrations, TaskFrames, TaskParameterizedGMM, TaskParameterizedGMRGP, read_task_demos
from .tp_pose import PoseTaskFrames, TaskParameterizedPoseGMR, pose_frames_from_affine
from .transform import Transformed

__all__ += ["KMP", "MOGP", "GMRViaPoints", "ProMP", "condition_gmr"]
__all__ += ["read_demos", "Demonstrations", "DemoFileError"]
__all__ += ["align_demos", "Alignment", "dtw"]
__all__ += ["select_n_components", "ComponentSelection"]
__all__ += ["TaskFrames", "TaskParameterizedGMM", "TaskParameterizedGMRGP", "TaskDemonstrations", "read_task_demos"]
__all__ += ["PoseTaskFrames", "TaskParameterizedPoseGMR", "pose_frames_from_affine"]

__all__ += ["ViaResiduals", "ViaPointMissWarning", "Transformed"]
# poses as outputs (R^d × S³, quaternions (w, x, y, z)): gmrgp.manifolds has the exp/log maps and transports
__all__ += ["manifolds", "pose_eval", "PoseChart", "PoseGMM", "PoseGMR", "PoseGMRGP", "read_struct_demos"]
