"""As-rigid-as-possible deformation energy: rotations, energy, right-hand side.

Precomputes the per-edge data of a rest shape once; every call is vectorised
over edges (CSR order) and vertices.

References
----------
Sorkine & Alexa 2007, "As-rigid-as-possible surface modeling", SGP.
Süßmuth, Zollhöfer & Greiner 2010, "Animation Transplantation", Eqs. 2 and 5.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .mesh import cotangent_weights, laplacian


def fit_rotations(S: np.ndarray) -> np.ndarray:
    """Closest rotations to a stack of 3x3 covariance matrices.

    For ``S_i = sum_j w_ij e_ij ê_ij^T`` returns ``R_i = V_i U_i^T`` from the SVD
    ``S_i = U_i Σ_i V_i^T``, flipping the sign of the column of ``U_i`` of the
    smallest singular value when ``det(R_i) < 0`` (the reflection fix of
    Sorkine & Alexa 2007).

    Parameters
    ----------
    S : (n, 3, 3) float64

    Returns
    -------
    R : (n, 3, 3) float64
        Proper rotations, ``R_i e ≈ ê``.
    """
    U, _, Vt = np.linalg.svd(S)
    R = np.einsum("nji,nkj->nik", Vt, U)  # V U^T
    neg = np.linalg.det(R) < 0
    if neg.any():
        U = U.copy()
        U[neg, :, 2] *= -1.0
        R[neg] = np.einsum("nji,nkj->nik", Vt[neg], U[neg])
    return R


class ARAPEnergy:
    """ARAP energy of deformations of one rest shape.

    ``E_def(V̂) = sum_i sum_{j in N(i)} w_ij || (v̂_i - v̂_j) - R_i (v_i - v_j) ||^2``
    (paper Eq. 2) with cotangent weights ``w_ij``.

    Parameters
    ----------
    V_rest : (n, 3) float64
        Rest (template) vertex positions.
    F : (m, 3) int64, optional
        Faces; used to compute cotangent weights when ``W`` is not given.
    W : (n, n) sparse, optional
        Symmetric edge weights (e.g. from :func:`transplant.mesh.cotangent_weights`).

    Attributes
    ----------
    W : (n, n) csr_matrix
    L : (n, n) csc_matrix
        Weighted graph Laplacian ``diag(W 1) - W``.
    """

    def __init__(self, V_rest: np.ndarray, F: np.ndarray | None = None, W: sp.spmatrix | None = None):
        if W is None:
            if F is None:
                raise ValueError("ARAPEnergy needs faces F or edge weights W")
            W = cotangent_weights(V_rest, F)
        W = sp.csr_matrix(W)
        W.sort_indices()
        self.V_rest = np.ascontiguousarray(V_rest, dtype=np.float64)
        self.n = len(self.V_rest)
        self.W = W
        self.L = laplacian(W)
        self._indptr = W.indptr
        self._i = np.repeat(np.arange(self.n), np.diff(W.indptr))
        self._j = W.indices.astype(np.int64)
        self._w = W.data.copy()
        self._e = self.V_rest[self._i] - self.V_rest[self._j]  # rest edge vectors (E, 3)
        self._we = self._w[:, None] * self._e
        # vertices with no edge (cannot happen for validated meshes) keep R = I
        self._has_edges = np.diff(W.indptr) > 0

    def _row_sum(self, X: np.ndarray) -> np.ndarray:
        """Sum per-edge rows of X (E, ...) into per-vertex rows (n, ...)."""
        out = np.zeros((self.n,) + X.shape[1:])
        starts = self._indptr[:-1][self._has_edges]
        out[self._has_edges] = np.add.reduceat(X, starts, axis=0)
        return out

    def covariances(self, V: np.ndarray) -> np.ndarray:
        """Per-vertex covariance ``S_i = sum_j w_ij e_ij ê_ij^T``, (n, 3, 3)."""
        e_hat = V[self._i] - V[self._j]
        return self._row_sum(np.einsum("ea,eb->eab", self._we, e_hat))

    def rotations(self, V: np.ndarray) -> np.ndarray:
        """Optimal per-vertex rotations for deformed positions ``V`` (n, 3) -> (n, 3, 3)."""
        R = fit_rotations(self.covariances(V))
        R[~self._has_edges] = np.eye(3)
        return R

    def rhs(self, R: np.ndarray) -> np.ndarray:
        """``b_i = sum_j w_ij (R_i + R_j) (v_i - v_j)``, (n, 3).

        The minimiser of ``E_def`` for fixed rotations solves ``2 L V̂ = b``;
        the paper's Eq. 5 writes the same system scaled by 2 (``4 L V̂ = 2 b``).
        """
        Rsum = R[self._i] + R[self._j]
        return self._row_sum(np.einsum("eab,eb->ea", Rsum, self._we))

    def energy(self, V: np.ndarray, R: np.ndarray | None = None) -> float:
        """ARAP energy (paper Eq. 2); rotations fitted to ``V`` when not given."""
        if R is None:
            R = self.rotations(V)
        e_hat = V[self._i] - V[self._j]
        r = e_hat - np.einsum("eab,eb->ea", R[self._i], self._e)
        return float(np.sum(self._w * np.einsum("ea,ea->e", r, r)))
