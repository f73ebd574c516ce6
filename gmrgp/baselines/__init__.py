"""The paper's baselines, each a trajectory model with the same verbs as :class:`gmrgp.GMRGP`: the multi-output GP
with a linear model of coregionalisation (:mod:`.mogp`), probabilistic movement primitives (:mod:`.promp`), kernelised
movement primitives (:mod:`.kmp`) and GMR conditioned on via-points (:mod:`.gmr_via`).
"""

from .gmr_via import GMRViaPoints, condition_gmr
from .kmp import KMP
from .mogp import MOGP
from .promp import ProMP

__all__ = ["MOGP", "ProMP", "KMP", "GMRViaPoints", "condition_gmr"]
