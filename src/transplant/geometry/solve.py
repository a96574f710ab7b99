"""Sparse symmetric positive-definite solves with CHOLMOD.

A :class:`SPDSolver` analyses a sparsity pattern once and refactorises numeric
values as they change; all right-hand-side columns are solved in one call.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp


class SPDSolver:
    """Cholesky solver for a fixed sparsity pattern (CHOLMOD via scikit-sparse).

    Parameters
    ----------
    A : (n, n) scipy.sparse matrix
        Symmetric positive definite. Its pattern is analysed (fill-reducing
        ordering, symbolic factorisation) once.
    mode : {'auto', 'simplicial', 'supernodal'}
        CHOLMOD's factorisation kind. For mesh-Laplacian-like systems solved
        with a few right-hand sides, ``'simplicial'`` back-substitutes several
        times faster than the supernodal factor (about 6 ms against 40 ms for
        3 columns at 90K unknowns, measured by bench/bench_transfer.py).
    ordering : {'default', 'metis', 'amd', 'natural', ...}
        Fill-reducing ordering; ``'metis'`` (nested dissection) falls back to
        CHOLMOD's default when CHOLMOD was built without METIS.

    Examples
    --------
    >>> import scipy.sparse as sp, numpy as np
    >>> A = sp.csc_matrix(np.array([[4.0, 1.0], [1.0, 3.0]]))
    >>> s = SPDSolver(A)
    >>> np.allclose(A @ s.solve(np.ones(2)), 1.0)
    True
    """

    def __init__(self, A: sp.spmatrix, *, mode: str = "auto", ordering: str = "default"):
        from sksparse.cholmod import CholmodError, analyze

        A = sp.csc_matrix(A, dtype=np.float64)
        self.shape = A.shape
        try:
            self._factor = analyze(A, mode=mode, ordering_method=ordering)
        except CholmodError:  # CHOLMOD built without METIS
            self._factor = analyze(A, mode=mode)
        self.refactor(A)

    def refactor(self, A: sp.spmatrix) -> None:
        """Numeric refactorisation with the stored symbolic analysis.

        Raises
        ------
        RuntimeError
            If ``A`` is not positive definite.
        """
        from sksparse.cholmod import CholmodNotPositiveDefiniteError

        A = sp.csc_matrix(A, dtype=np.float64)
        try:
            self._factor.cholesky_inplace(A)
        except CholmodNotPositiveDefiniteError as exc:
            raise RuntimeError(f"system matrix is not positive definite ({exc}); the problem is under-constrained") from exc
        # the simplicial LDL^T factorisation does not fail on indefinite matrices
        if self._factor.D().min() <= 0:
            raise RuntimeError("system matrix is not positive definite (a non-positive pivot); the problem is under-constrained")

    def solve(self, b: np.ndarray) -> np.ndarray:
        """Solve ``A x = b`` for ``b`` of shape (n,) or (n, k)."""
        return self._factor(np.asarray(b, dtype=np.float64))

    def ldl(self) -> tuple[sp.csr_matrix, np.ndarray, np.ndarray]:
        """The factor as arrays: ``A[perm][:, perm] = L D Lᵀ``.

        Returns
        -------
        L : (n, n) csr_matrix
            Unit lower triangular.
        d : (n,) float64
            Diagonal of ``D``.
        perm : (n,) int64
            The fill-reducing permutation.
        """
        L, D = self._factor.L_D()
        return sp.csr_matrix(L), np.asarray(D.diagonal(), dtype=np.float64), np.asarray(self._factor.P(), dtype=np.int64)
