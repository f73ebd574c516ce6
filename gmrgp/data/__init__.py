"""Your own demonstrations: reading files (:mod:`.readers`: CSV, NPZ, MATLAB cell arrays; :mod:`.matlab`: MATLAB
struct arrays, pbdlib's task-parameterized layout), aligning them in time (:mod:`.align`), choosing the number of
components (:mod:`.selection`) or the whole model by leave-one-demonstration-out conditioning
(:mod:`.model_selection`), and stacking, resampling and the synthetic letter B (:mod:`.demos`).
"""

from .align import Alignment, align_demos, dtw
from .demos import make_letter_b, resample_demos, stack_demos, time_input
from .matlab import TaskDemonstrations, read_struct_demos, read_task_demos
from .model_selection import ModelCandidate, ModelSelection, select_model
from .readers import DemoFileError, Demonstrations, DemoSequence, read_demos
from .selection import ComponentSelection, select_n_components

__all__ = ["read_demos", "Demonstrations", "DemoSequence", "DemoFileError", "read_struct_demos", "read_task_demos",
           "TaskDemonstrations", "align_demos", "Alignment", "dtw", "select_n_components", "ComponentSelection",
           "select_model", "ModelSelection", "ModelCandidate",
           "make_letter_b", "resample_demos", "stack_demos", "time_input"]
