"""Threads of the compiled kernels, requested before numba is loaded.

The command-line stages take ``--threads``. A command that never runs a
compiled kernel (e.g. ``retarget``) must not pay for importing numba to set
it, so :func:`request` checks the count and, when numba is not loaded yet,
records it; :mod:`transplant._util._numba` applies it (:func:`apply`) when it loads
numba for the first kernel module. Nothing is passed through the environment,
so processes started later (e.g. by a test that runs the CLI in-process)
keep numba's own default.
"""

from __future__ import annotations

import os
import sys

#: the count asked for before numba was loaded, applied when it is
requested: int | None = None


def available() -> int:
    """The most threads numba may use: its ``NUMBA_NUM_THREADS`` (the environment's value, else the usable cores)."""
    numba = sys.modules.get("numba")
    if numba is not None:
        return int(numba.config.NUMBA_NUM_THREADS)
    if os.environ.get("NUMBA_NUM_THREADS"):  # what numba.core.config will read
        return int(os.environ["NUMBA_NUM_THREADS"])
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def request(n: int) -> None:
    """Run the compiled kernels on ``n`` threads: now if numba is loaded, else as soon as it is.

    Raises
    ------
    ValueError
        ``n`` is not between 1 and :func:`available`.
    """
    global requested
    top = available()
    if not 1 <= n <= top:
        raise ValueError(f"--threads must be between 1 and {top} (the cores numba may use), got {n}")
    numba = sys.modules.get("numba")
    if numba is not None:
        numba.set_num_threads(n)
        requested = None
    else:
        requested = n


def apply(numba) -> None:
    """Set the recorded count on the just-loaded ``numba`` module (called by :mod:`transplant._util._numba`)."""
    global requested
    if requested is not None:
        numba.set_num_threads(requested)
        requested = None
