"""BLAS thread control for the solvers' inner loops (internal)."""

from __future__ import annotations

import functools

from threadpoolctl import ThreadpoolController

_CONTROLLER: ThreadpoolController | None = None


def _blas_controller() -> ThreadpoolController:
    """The process's thread-pool controller (the loaded BLAS libraries are inspected once)."""
    global _CONTROLLER
    if _CONTROLLER is None:
        _CONTROLLER = ThreadpoolController()
    return _CONTROLLER


def single_threaded_blas(func):
    """Run ``func`` with BLAS limited to one thread.

    The solvers call BLAS on small dense blocks and on vectors of a few
    thousand entries (dot products, CHOLMOD's supernodal blocks), where
    OpenBLAS's threads mostly busy-wait against each other, other processes
    and the compiled HRBF kernel's threads.
    """

    @functools.wraps(func)
    def wrapper(*args, **kwargs):
        with _blas_controller().limit(limits=1, user_api="blas"):
            return func(*args, **kwargs)

    return wrapper
