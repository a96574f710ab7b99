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

from .._util._numba import njit, prange
from ..geometry.mesh import cotangent_weights, laplacian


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
        Symmetric edge weights (e.g. from :func:`transplant.geometry.mesh.cotangent_weights`).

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


# --------------------------------------------------------------------------- fast kernels


def rotations_newton(
    S: np.ndarray, R0: np.ndarray | None = None, *, max_iterations: int = 12, tol: float = 1e-10
) -> np.ndarray:
    """Closest rotations ``R_i = argmax tr(R S_i)`` by Newton's method on SO(3).

    Same result as :func:`transplant.deform.arap.fit_rotations` (``R = V U^T`` for
    ``S = U Σ V^T``) but with closed-form 3x3 algebra, compiled and run in
    parallel over the matrices. With ``A = S^T`` and ``M = R^T A``, the objective along
    ``R exp([ω]x)`` is ``tr M + ω·m - ½ ωᵀ (tr M I - sym M) ω + O(ω³)``, with
    ``m`` the axial vector of ``M - Mᵀ``. The Newton step solves that 3x3
    system (adjugate); where the model is not concave it is replaced by the
    gradient step ``m / |tr M|`` (Müller et al. 2016); steps are capped at one
    radian and applied with the Cayley map. Matrices not converged after
    ``max_iterations`` are finished by the batched SVD.

    Parameters
    ----------
    S : (n, 3, 3) float64
        Covariances ``S_i = sum_j w_ij e_ij ê_ijᵀ``.
    R0 : (n, 3, 3) float64, optional
        Warm start (e.g. the previous iteration's rotations); identity if
        not given.
    max_iterations : int
    tol : float
        Convergence threshold: a matrix stops once its Newton step angle
        ``θ`` (radians) has ``θ² <= tol``; the remaining error is ``O(θ²)``.

    Returns
    -------
    R : (n, 3, 3) float64
        Proper rotations.

    References
    ----------
    Müller, Bender, Chentanez & Macklin 2016, "A robust method to extract the
    rotational part of deformations", MIG (the gradient step; here with the
    exact Hessian).
    """
    S = np.asarray(S, dtype=np.float64)
    St = np.ascontiguousarray(S.transpose(1, 2, 0))
    R0t = None if R0 is None else np.ascontiguousarray(np.asarray(R0, dtype=np.float64).transpose(1, 2, 0))
    return np.ascontiguousarray(_newton_soa(St, R0t, max_iterations, tol).transpose(2, 0, 1))


def _newton_soa(
    St: np.ndarray, R0t: np.ndarray | None, max_iterations: int, tol: float, fallback: bool = True
) -> np.ndarray:
    """:func:`rotations_newton` on component-layout arrays ``St[a, b] = S[:, a, b]``, (3, 3, n) -> (3, 3, n).

    Each matrix iterates until its own step passes the test (compiled,
    parallel over the matrices). With ``fallback=False`` unconverged
    matrices keep their last iterate (an improvement on ``R0t``; used as an
    inexact local step of the ARAP iteration, whose fixed points are
    unchanged).
    """
    St = np.ascontiguousarray(St, dtype=np.float64)
    n = St.shape[2]
    out = np.empty((3, 3, n))
    converged = np.zeros(n, dtype=np.bool_)
    if n == 0:
        return out
    R0 = np.ascontiguousarray(R0t, dtype=np.float64) if R0t is not None else np.empty((3, 3, 0))
    _newton_kernel(St, R0, R0t is not None, int(max_iterations), float(tol), out, converged)
    todo = ~converged
    if fallback and todo.any():
        out[:, :, todo] = fit_rotations(np.ascontiguousarray(St[:, :, todo].transpose(2, 0, 1))).transpose(1, 2, 0)
    return out


@njit(parallel=True, cache=True, nogil=True)
def _newton_kernel(St, R0, warm, max_iterations, tol, out, converged):  # pragma: no cover - compiled
    n = St.shape[2]
    for i in prange(n):
        A = np.empty((3, 3))  # A = S^T
        R = np.empty((3, 3))
        M = np.empty((3, 3))
        Q = np.empty((3, 3))
        sc = 0.0
        for a in range(3):
            for b in range(3):
                A[a, b] = St[b, a, i]
                sc += St[a, b, i] * St[a, b, i]
                R[a, b] = R0[a, b, i] if warm else (1.0 if a == b else 0.0)
        scale = np.sqrt(sc) + 1e-300
        eps1 = 1e-12 * scale
        eps2 = eps1 * scale
        eps3 = eps2 * scale
        done = False
        for _ in range(max_iterations):
            for a in range(3):  # M = R^T A
                for b in range(3):
                    M[a, b] = R[0, a] * A[0, b] + R[1, a] * A[1, b] + R[2, a] * A[2, b]
            tr = M[0, 0] + M[1, 1] + M[2, 2]
            m0 = M[2, 1] - M[1, 2]
            m1 = M[0, 2] - M[2, 0]
            m2 = M[1, 0] - M[0, 1]
            h00 = tr - M[0, 0]
            h11 = tr - M[1, 1]
            h22 = tr - M[2, 2]
            h01 = -0.5 * (M[0, 1] + M[1, 0])
            h02 = -0.5 * (M[0, 2] + M[2, 0])
            h12 = -0.5 * (M[1, 2] + M[2, 1])
            c00 = h11 * h22 - h12 * h12
            c11 = h00 * h22 - h02 * h02
            c22 = h00 * h11 - h01 * h01
            c01 = h02 * h12 - h01 * h22
            c02 = h01 * h12 - h02 * h11
            c12 = h01 * h02 - h00 * h12
            det = h00 * c00 + h01 * c01 + h02 * c02
            pd = h00 > eps1 and c22 > eps2 and det > eps3
            if pd:  # Newton where the model is concave
                w0 = (c00 * m0 + c01 * m1 + c02 * m2) / det
                w1 = (c01 * m0 + c11 * m1 + c12 * m2) / det
                w2 = (c02 * m0 + c12 * m1 + c22 * m2) / det
            else:  # gradient step elsewhere
                g = 1.0 / (abs(tr) + eps1)
                w0 = m0 * g
                w1 = m1 * g
                w2 = m2 * g
            theta2 = w0 * w0 + w1 * w1 + w2 * w2
            if theta2 > 1.0:  # cap steps at one radian
                cap = 1.0 / np.sqrt(theta2)
                w0 *= cap
                w1 *= cap
                w2 *= cap
            # Cayley map (I - [w/2]x)^{-1} (I + [w/2]x): second-order exp([w]x)
            t2 = w0 * w0 + w1 * w1 + w2 * w2
            ca = 1.0 / (1.0 + 0.25 * t2)
            cb = 0.5 * ca
            cc = 1.0 - cb * t2
            Q[0, 0] = cc + cb * w0 * w0
            Q[0, 1] = cb * w0 * w1 - ca * w2
            Q[0, 2] = cb * w0 * w2 + ca * w1
            Q[1, 0] = cb * w0 * w1 + ca * w2
            Q[1, 1] = cc + cb * w1 * w1
            Q[1, 2] = cb * w1 * w2 - ca * w0
            Q[2, 0] = cb * w0 * w2 - ca * w1
            Q[2, 1] = cb * w1 * w2 + ca * w0
            Q[2, 2] = cc + cb * w2 * w2
            for a in range(3):  # M = R Q, copied back into R
                for b in range(3):
                    M[a, b] = R[a, 0] * Q[0, b] + R[a, 1] * Q[1, b] + R[a, 2] * Q[2, b]
            for a in range(3):
                for b in range(3):
                    R[a, b] = M[a, b]
            # a Newton step of angle theta leaves an error O(theta^2)
            if pd and theta2 <= tol:
                done = True
                break
        for a in range(3):
            for b in range(3):
                out[a, b, i] = R[a, b]
        converged[i] = done


class ARAPKernel:
    """Covariances and right-hand sides of the ARAP energy via sparse products.

    With centred rest positions ``v`` and current positions ``u``,
    ``S_i = d_i v_i u_iᵀ - v_i (W u)_iᵀ - (W v)_i u_iᵀ + (W [v ⊗ u])_i`` and
    ``b_i = R_i (L v)_i + (W R)_i v_i - (W [R v])_i``, equal to the per-edge
    sums of :class:`ARAPEnergy` (the plain per-edge reference the tests
    compare against). Each needs one product of
    the weight matrix with an (n, 12) array; everything else is done on
    component arrays (3x3 matrices as (3, 3, n)).
    """

    def __init__(self, V_rest: np.ndarray, W: sp.csr_matrix):
        self.W = sp.csr_matrix(W)
        self.n = W.shape[0]
        v = V_rest - V_rest.mean(axis=0)
        self.d = np.asarray(self.W.sum(axis=1)).ravel()
        self.vt = np.ascontiguousarray(v.T)  # (3, n)
        self.Wvt = np.ascontiguousarray((self.W @ v).T)
        self.Lvt = self.d * self.vt - self.Wvt

    def covariances(self, U: np.ndarray) -> np.ndarray:
        """``S[a, b] = sum_j w_ij (v_i - v_j)_a (u_i - u_j)_b`` for positions ``U`` (n, 3), as (3, 3, n)."""
        ut = np.ascontiguousarray((U - U.mean(axis=0)).T)
        v = self.vt
        Z = np.empty((self.n, 12))
        for a in range(3):
            for b in range(3):
                Z[:, 3 * a + b] = v[a] * ut[b]
        Z[:, 9:] = ut.T
        WZ = (self.W @ Z).T  # (12, n)
        S = np.empty((3, 3, self.n))
        for a in range(3):
            for b in range(3):
                S[a, b] = self.d * Z[:, 3 * a + b] + WZ[3 * a + b] - v[a] * WZ[9 + b] - self.Wvt[a] * ut[b]
        return S

    def rhs(self, R: np.ndarray) -> np.ndarray:
        """``b_i = sum_j w_ij (R_i + R_j)(v_i - v_j)`` for rotations ``R`` (3, 3, n), as (n, 3)."""
        v, Lv = self.vt, self.Lvt
        Z = np.empty((self.n, 12))
        for a in range(3):
            for b in range(3):
                Z[:, 3 * a + b] = R[a, b]
            Z[:, 9 + a] = R[a, 0] * v[0] + R[a, 1] * v[1] + R[a, 2] * v[2]
        WZ = (self.W @ Z).T
        b = np.empty((self.n, 3))
        for a in range(3):
            b[:, a] = (
                R[a, 0] * Lv[0] + R[a, 1] * Lv[1] + R[a, 2] * Lv[2]
                + WZ[3 * a] * v[0] + WZ[3 * a + 1] * v[1] + WZ[3 * a + 2] * v[2]
                - WZ[9 + a]
            )
        return b
