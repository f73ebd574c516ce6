"""The engines under the models (private): the repeated-input likelihood and its gradients, the optimiser call and
the incremental Cholesky factor (:mod:`.dense`), the exact O(T) state-space likelihood (:mod:`.statespace`), the
via-point machinery every conditioning model shares (:mod:`.via`) and linear algebra (:mod:`.linalg`).
"""
