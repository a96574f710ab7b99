"""Process-level helpers: BLAS and numba threading, progress lines, bounded values in messages.

* :mod:`._blas`: BLAS thread control for the solvers' inner loops (internal);
  ``single_threaded_blas``.
* :mod:`._numba`: numba set-up shared by the compiled kernels
  (``hrbf_kernel``, ``arap``); ``njit``, ``prange``.
* :mod:`._threads`: threads of the compiled kernels, requested before numba is
  loaded; ``available``, ``request``, ``apply``.
* :mod:`.lazy`: a package's public names imported from its modules on first
  use (PEP 562); ``lazy_names``.
* :mod:`.messages`: values in error messages: a bounded ``repr`` and the
  values a schema allows, in words; ``short``, ``allowed``.
* :mod:`.progress`: progress lines for jobs that loop over frames; ``Step``,
  ``Progress``, ``progress_iter``, ``parse_line``.
"""
