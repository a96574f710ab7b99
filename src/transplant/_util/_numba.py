"""numba set-up shared by the compiled kernels (``hrbf_kernel``, ``arap``).

The threading layer is OpenMP (libgomp) or numba's own work queue: an older
system TBB is then not tried first (and warned about). The environment's
choice (``NUMBA_THREADING_LAYER``, ``NUMBA_THREADING_LAYER_PRIORITY``) wins.
A thread count requested before numba was loaded (:mod:`transplant._util._threads`)
is applied here.
"""

from __future__ import annotations

import os

import numba
from numba import njit, prange

from . import _threads

if not {"NUMBA_THREADING_LAYER", "NUMBA_THREADING_LAYER_PRIORITY"} & set(os.environ):
    numba.config.THREADING_LAYER_PRIORITY = ["omp", "workqueue", "tbb"]
_threads.apply(numba)  # a --threads given before numba was loaded

__all__ = ["njit", "prange"]
