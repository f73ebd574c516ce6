"""The layer's one BLAS-thread limit: small dense problems (7-vectors, 3 × 3 gains, a seed's fits) only lose from
BLAS threads, and parallel runs of one process per core must not oversubscribe the cores."""

from __future__ import annotations

from contextlib import AbstractContextManager, nullcontext

try:
    from threadpoolctl import threadpool_limits
except ImportError:  # optional: only affects speed
    threadpool_limits = None

__all__ = ["single_blas_thread"]


def single_blas_thread(enabled: bool = True) -> AbstractContextManager:
    """A context in which BLAS (and any OpenMP pool) runs on one thread (threadpoolctl, when installed; else, or
    when not ``enabled``, a context that changes nothing)."""
    if enabled and threadpool_limits is not None:
        return threadpool_limits(limits=1)
    return nullcontext()
