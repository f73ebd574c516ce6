"""The paper's models: the GMM fitted by EM (:mod:`.gmm`), Gaussian mixture regression (:mod:`.gmr`) and the
GMR-based Gaussian process (:mod:`.gp`). The kernels are :mod:`gmrgp.kernels`; the engines underneath are the
private ``gmrgp._engine``.
"""

from .gmm import GaussianMixture
from .gmr import GMR
from .gp import GMRGP

__all__ = ["GaussianMixture", "GMR", "GMRGP"]
