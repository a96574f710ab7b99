"""Animation transfer onto the target mesh (paper Sec. 4.2, per frame).

The driving vertices ``V_C`` of the target (see :mod:`transplant.transfer.binding`)
follow the displacement of their bound points on the retargeted frame,
``x_c = v_c + B(V_frame) - B(V_R)`` (no rescaling: target and ``M_R`` are
aligned, paper Sec. 4.2). The copy is exact for translations; under a local
rotation ``R`` it differs from moving ``v_c`` rigidly by
``(R - I)(v_c - B(V_R))``, i.e. by the rotation angle times the (small) gap
between the target and ``M_R``. All other target vertices are placed by
as-rigid-as-possible deformation of the target's rest shape with ``V_C`` as
hard constraints (Sorkine & Alexa 2007):

    min_x  sum_i sum_{j in N(i)} w_ij || (x_i - x_j) - R_i (v_i - v_j) ||^2,   x_c fixed,

solved by flip-flop iteration: per-vertex rotations for fixed positions
(local step), then ``2 L_ff x_f = b_f - 2 L_fc x_c`` for fixed rotations
(global step). ``L_ff`` (the cotangent Laplacian restricted to the free
vertices) does not change with the frame and is factorised once.

Per frame the iteration is warm-started from the previous frame's rotations
(the first global solve then already honours the new constraints); the first
frame starts from ``R = I``, which makes the first global solve the
cotangent-harmonic interpolation of the driving displacements. It stops when
the RMS vertex movement of a global step falls below ``tolerance`` times the
target's size (its bounding-box diagonal in its principal frame,
:func:`transplant.geometry.mesh.principal_diagonal`, which does not change when the
target is turned), or after ``max_iterations`` global steps. Every step of
the iteration commutes with similarities of the target and of ``V_R``
(cotangent weights are scale-free, rotations are fitted from covariances
that conjugate, the stopping test is relative), so a target in other units
or another placement gives the same animation mapped by that similarity.
Each local step takes ``rotation_steps`` Newton steps from the previous
rotations instead of an exact fit: it still lowers the energy, and a fixed
point of the iteration (zero Newton step) has exactly fitted rotations.

**Set-up once per target.** What does not change with the frame (the
cotangent weights, the split into driving and free vertices, ``L_fc`` and
the ``L D Lᵀ`` factor of ``L_ff``) is a :class:`TransferSetUp`: computed once
(:meth:`TransferSetUp.compute`), written to a file (:meth:`TransferSetUp.save`)
and read by every job that transfers a chunk of frames onto that target
(:meth:`TransferSetUp.load`; the file names the target, faces and driving set
it was made for by a content hash, and a file made for another target is
refused). The factor is CHOLMOD's simplicial ``L D Lᵀ`` with a nested-
dissection ordering, stored as its rows; each global step solves with it by
compiled forward and back substitution (three columns at a time), the same
arithmetic as CHOLMOD's own solve.

**Per frame** the kernels are compiled loops over the rows of the weight
matrix: the covariances ``S_i = sum_j w_ij (v_i - v_j)(u_i - u_j)ᵀ`` and the
right-hand side ``b_i = sum_j w_ij (R_i + R_j)(v_i - v_j)`` in one pass each
(no per-edge or per-vertex temporaries), and the rotations come from a
batched Newton iteration on SO(3) (closed-form 3x3 algebra, warm-started:
:func:`transplant.deform.arap.rotations_newton`), with a batched-SVD fallback for
the rare vertex that does not converge. A frame costs its global steps, each
one solve and one pass of each kernel; the iteration stops as soon as a step
moves the vertices less than the tolerance (the first frame of a job needs
the most steps, later frames start from the previous frame's rotations).

References
----------
Sorkine & Alexa 2007, "As-rigid-as-possible surface modeling", SGP, Eqs. 3-9.
Süßmuth, Zollhöfer & Greiner 2010, "Animation Transplantation", Sec. 4.2.
"""

from __future__ import annotations

import hashlib
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.sparse as sp

from .._util._numba import njit, prange
from ..deform.arap import _newton_soa
from .binding import Binding
from ..settings import TransplantSettings, takes_settings
from ..io.meshio import TEXT_DIGITS, PlyMesh, atomic_path, ply_bytes
from ..geometry.mesh import cotangent_weights, laplacian, principal_diagonal, vertex_components

__all__ = ["TargetTransfer", "TransferResult", "TransferSetUp", "transfer_animation", "write_like"]


# --------------------------------------------------------------------------- compiled kernels


@njit(inline="always", cache=True, nogil=True)
def _weighted_edge(V, i, j, w):  # pragma: no cover - compiled
    """``w (v_i - v_j)`` as three scalars."""
    return w * (V[i, 0] - V[j, 0]), w * (V[i, 1] - V[j, 1]), w * (V[i, 2] - V[j, 2])


@njit(parallel=True, cache=True, nogil=True)
def _covariances(indptr, indices, w, V, U, St):  # pragma: no cover - compiled
    """``St[a, b, i] = sum_j w_ij (v_i - v_j)_a (u_i - u_j)_b`` over the CSR rows of W, (3, 3, n)."""
    n = V.shape[0]
    for i in prange(n):
        s00 = s01 = s02 = s10 = s11 = s12 = s20 = s21 = s22 = 0.0
        for k in range(indptr[i], indptr[i + 1]):
            j = indices[k]
            e0, e1, e2 = _weighted_edge(V, i, j, w[k])
            f0 = U[i, 0] - U[j, 0]
            f1 = U[i, 1] - U[j, 1]
            f2 = U[i, 2] - U[j, 2]
            s00 += e0 * f0
            s01 += e0 * f1
            s02 += e0 * f2
            s10 += e1 * f0
            s11 += e1 * f1
            s12 += e1 * f2
            s20 += e2 * f0
            s21 += e2 * f1
            s22 += e2 * f2
        St[0, 0, i] = s00
        St[0, 1, i] = s01
        St[0, 2, i] = s02
        St[1, 0, i] = s10
        St[1, 1, i] = s11
        St[1, 2, i] = s12
        St[2, 0, i] = s20
        St[2, 1, i] = s21
        St[2, 2, i] = s22


@njit(parallel=True, cache=True, nogil=True)
def _rhs(indptr, indices, w, V, R, rows, b):  # pragma: no cover - compiled
    """``b[r] = sum_j w_ij (R_i + R_j)(v_i - v_j)`` for ``i = rows[r]``; ``R`` is (n, 9), row-major 3x3 per vertex."""
    for r in prange(rows.shape[0]):
        i = rows[r]
        b0 = b1 = b2 = 0.0
        for k in range(indptr[i], indptr[i + 1]):
            j = indices[k]
            e0, e1, e2 = _weighted_edge(V, i, j, w[k])
            b0 += (R[i, 0] + R[j, 0]) * e0 + (R[i, 1] + R[j, 1]) * e1 + (R[i, 2] + R[j, 2]) * e2
            b1 += (R[i, 3] + R[j, 3]) * e0 + (R[i, 4] + R[j, 4]) * e1 + (R[i, 5] + R[j, 5]) * e2
            b2 += (R[i, 6] + R[j, 6]) * e0 + (R[i, 7] + R[j, 7]) * e1 + (R[i, 8] + R[j, 8]) * e2
        b[r, 0] = b0
        b[r, 1] = b1
        b[r, 2] = b2


@njit(cache=True, nogil=True)
def _ldl_solve(indptr, indices, data, d, perm, b, x):  # pragma: no cover - compiled
    """Solve ``A x = b`` (three columns) with ``A[perm][:, perm] = L D Lᵀ``.

    ``L`` is unit lower triangular, given by the CSR arrays of its strictly
    lower part; ``d`` is ``D``'s diagonal. Forward substitution row by row,
    the diagonal scaling, then back substitution by columns of ``Lᵀ``.
    """
    n = d.shape[0]
    y = np.empty((n, 3))
    for i in range(n):
        p = perm[i]
        s0 = b[p, 0]
        s1 = b[p, 1]
        s2 = b[p, 2]
        for k in range(indptr[i], indptr[i + 1]):
            j = indices[k]
            lk = data[k]
            s0 -= lk * y[j, 0]
            s1 -= lk * y[j, 1]
            s2 -= lk * y[j, 2]
        y[i, 0] = s0
        y[i, 1] = s1
        y[i, 2] = s2
    for i in range(n):
        y[i, 0] /= d[i]
        y[i, 1] /= d[i]
        y[i, 2] /= d[i]
    for i in range(n - 1, -1, -1):
        y0 = y[i, 0]
        y1 = y[i, 1]
        y2 = y[i, 2]
        for k in range(indptr[i], indptr[i + 1]):
            j = indices[k]
            lk = data[k]
            y[j, 0] -= lk * y0
            y[j, 1] -= lk * y1
            y[j, 2] -= lk * y2
    for i in range(n):
        p = perm[i]
        x[p, 0] = y[i, 0]
        x[p, 1] = y[i, 1]
        x[p, 2] = y[i, 2]


# --------------------------------------------------------------------------- set-up

#: Layout version of a set-up file; a file of another version is refused.
SETUP_VERSION = 1


class _LDLFactor:
    """``A[perm][:, perm] = L D Lᵀ`` of a sparse SPD matrix: CHOLMOD's simplicial factor, kept as arrays.

    Parameters
    ----------
    indptr, indices, data : arrays
        CSR rows of the strictly lower part of the unit lower-triangular ``L``.
    d : (n,) float64
        Diagonal of ``D`` (positive).
    perm : (n,) int64
        The fill-reducing permutation.
    """

    def __init__(self, indptr, indices, data, d, perm):
        self.indptr = np.ascontiguousarray(indptr, dtype=np.int64)
        self.indices = np.ascontiguousarray(indices, dtype=np.int32)
        self.data = np.ascontiguousarray(data, dtype=np.float64)
        self.d = np.ascontiguousarray(d, dtype=np.float64)
        self.perm = np.ascontiguousarray(perm, dtype=np.int64)
        self.n = len(self.d)

    @classmethod
    def factorise(cls, A: sp.spmatrix) -> "_LDLFactor":
        """Factorise ``A`` (symmetric positive definite) with CHOLMOD (:class:`transplant.geometry.solve.SPDSolver`,
        simplicial, nested-dissection ordering).

        Raises
        ------
        RuntimeError
            If ``A`` is not positive definite.
        """
        from ..geometry.solve import SPDSolver

        L, d, perm = SPDSolver(A, mode="simplicial", ordering="metis").ldl()
        L = sp.tril(L, k=-1, format="csr")
        L.sort_indices()
        return cls(L.indptr, L.indices, L.data, d, perm)

    def solve(self, b: np.ndarray) -> np.ndarray:
        """``x`` with ``A x = b`` for ``b`` of shape (n, 3)."""
        b = np.ascontiguousarray(b, dtype=np.float64)
        x = np.empty_like(b)
        _ldl_solve(self.indptr, self.indices, self.data, self.d, self.perm, b, x)
        return x


def _fingerprint(V_T: np.ndarray, F_T: np.ndarray, constrained: np.ndarray) -> str:
    """Content hash of what a set-up depends on: the target's vertices and faces and the driving set."""
    h = hashlib.blake2b(digest_size=16)
    for a, dtype in ((V_T, np.float64), (F_T, np.int64), (constrained, np.int64)):
        a = np.ascontiguousarray(a, dtype=dtype)
        h.update(str(a.shape).encode())
        h.update(a.data)
    return h.hexdigest()


class TransferSetUp:
    """What the transfer precomputes for one target and driving set (paper Sec. 4.2).

    Everything here depends on the target's rest shape and faces and on the
    binding's driving vertices only, never on a frame: the cotangent weights
    ``W`` (Sorkine & Alexa 2007, Eq. 9), the driving (``constrained``) and
    free vertices, the coupling block ``L_fc`` of the Laplacian and the
    factor of its free block ``L_ff``.

    Attributes
    ----------
    key : str
        Content hash of ``(V_T, F_T, binding.vertices)``.
    n_target : int
    W : (nt, nt) csr_matrix
        Cotangent weights (:func:`transplant.geometry.mesh.cotangent_weights`).
    constrained : (c,) int64
        Driving vertices ``V_C`` (the binding's vertices).
    free : (nt - c,) int64
        The other vertices.
    L_fc : (nt - c, c) csr_matrix
    factor : _LDLFactor or None
        ``L D Lᵀ`` of ``L_ff`` (None when every vertex drives).

    Notes
    -----
    Made by :meth:`compute`; :meth:`save` and :meth:`load` move it between
    jobs (one uncompressed ``.npz``; at 672K target vertices about 330 MB,
    most of it the factor).
    """

    def __init__(self, key, n_target, W, constrained, free, L_fc, factor):
        self.key, self.n_target = key, int(n_target)
        self.W, self.constrained, self.free, self.L_fc, self.factor = W, constrained, free, L_fc, factor

    @classmethod
    def compute(cls, V_T: np.ndarray, F_T: np.ndarray, binding: Binding) -> "TransferSetUp":
        """The set-up of target ``(V_T, F_T)`` driven by ``binding``'s vertices.

        Parameters
        ----------
        V_T : (nt, 3) float64
        F_T : (mt, 3) int64
        binding : Binding

        Returns
        -------
        TransferSetUp

        Raises
        ------
        ValueError
            As :class:`TargetTransfer` (malformed input, a binding made for
            another target, an empty driving set, an undriven component).
        RuntimeError
            If ``L_ff`` is not positive definite.
        """
        V_T, F_T = _checked_target(V_T, F_T, binding)
        nt = len(V_T)
        constrained = np.asarray(binding.vertices, dtype=np.int64)
        mask = np.zeros(nt, dtype=bool)
        mask[constrained] = True
        k, labels = vertex_components(F_T, nt)
        driven = np.zeros(k, dtype=bool)
        driven[labels[mask]] = True
        if not driven.all():
            bad = np.flatnonzero(~driven)
            raise ValueError(
                f"{len(bad)} of {k} connected components of the target have no driving vertex (e.g. the one holding "
                f"vertex {int(np.flatnonzero(labels == bad[0])[0])}); remove them from the target or extend the "
                "registered reference mesh over them"
            )
        free = np.flatnonzero(~mask)
        W = sp.csr_matrix(cotangent_weights(V_T, F_T))
        W.sort_indices()
        L = laplacian(W).tocsr()
        Lf = L[free]
        factor = _LDLFactor.factorise(Lf[:, free]) if len(free) else None
        return cls(_fingerprint(V_T, F_T, constrained), nt, W, constrained, free, Lf[:, constrained].tocsr(), factor)

    def save(self, path: str | os.PathLike) -> None:
        """Write the set-up to an uncompressed ``.npz`` file atomically."""
        f = self.factor
        arrays = {
            "version": np.int64(SETUP_VERSION), "key": np.str_(self.key), "n_target": np.int64(self.n_target),
            "W_indptr": self.W.indptr, "W_indices": self.W.indices, "W_data": self.W.data,
            "constrained": self.constrained, "free": self.free,
            "Lfc_indptr": self.L_fc.indptr, "Lfc_indices": self.L_fc.indices, "Lfc_data": self.L_fc.data,
        }
        if f is not None:
            arrays.update(L_indptr=f.indptr, L_indices=f.indices, L_data=f.data, L_d=f.d, L_perm=f.perm)
        with atomic_path(path, suffix=".npz") as tmp:
            with open(tmp, "wb") as fh:
                np.savez(fh, **arrays)

    @classmethod
    def load(cls, path: str | os.PathLike) -> "TransferSetUp":
        """Read a set-up written by :meth:`save`.

        Raises
        ------
        ValueError
            If the file is missing, of another layout version, or lacks a field.
        """
        if not os.path.isfile(path):
            raise ValueError(f"transfer set-up file {path} does not exist; run the transfer set-up stage first")
        with np.load(path) as z:
            need = ("version", "key", "n_target", "W_indptr", "W_indices", "W_data", "constrained", "free",
                    "Lfc_indptr", "Lfc_indices", "Lfc_data")
            missing = [k for k in need if k not in z.files]
            if missing:
                raise ValueError(f"transfer set-up file {path} lacks {missing}; it was not written by TransferSetUp.save")
            if int(z["version"]) != SETUP_VERSION:
                raise ValueError(f"transfer set-up file {path} has layout version {int(z['version'])}, this version reads "
                                 f"{SETUP_VERSION}; run the transfer set-up stage again")
            nt = int(z["n_target"])
            constrained, free = z["constrained"].astype(np.int64), z["free"].astype(np.int64)
            W = sp.csr_matrix((z["W_data"], z["W_indices"], z["W_indptr"]), shape=(nt, nt))
            L_fc = sp.csr_matrix((z["Lfc_data"], z["Lfc_indices"], z["Lfc_indptr"]), shape=(len(free), len(constrained)))
            factor = None
            if "L_d" in z.files:
                factor = _LDLFactor(z["L_indptr"], z["L_indices"], z["L_data"], z["L_d"], z["L_perm"])
            return cls(str(z["key"]), nt, W, constrained, free, L_fc, factor)

    def matches(self, V_T: np.ndarray, F_T: np.ndarray, binding: Binding) -> bool:
        """Whether this set-up was made for target ``(V_T, F_T)`` and ``binding``'s driving set."""
        return self.n_target == len(V_T) and self.key == _fingerprint(V_T, F_T, binding.vertices)


def _checked_target(V_T, F_T, binding):
    """``(V_T, F_T)`` as float64 / int64 arrays, after the checks of :class:`TargetTransfer`."""
    V_T = np.ascontiguousarray(V_T, dtype=np.float64)
    F_T = np.asarray(F_T)
    if V_T.ndim != 2 or V_T.shape[1] != 3 or len(V_T) == 0 or not np.isfinite(V_T).all():
        raise ValueError(f"V_T must be a finite non-empty (nt, 3) array, got shape {V_T.shape}")
    if F_T.ndim != 2 or F_T.shape[1] != 3 or len(F_T) == 0 or F_T.min() < 0 or F_T.max() >= len(V_T):
        raise ValueError(f"F_T must be a non-empty (mt, 3) array of indices into V_T ({len(V_T)} vertices)")
    if not isinstance(binding, Binding):
        raise ValueError(f"binding must be a transplant.transfer.binding.Binding, got {type(binding).__name__}")
    if binding.n_target != len(V_T):
        raise ValueError(
            f"binding was made for a target with {binding.n_target} vertices but V_T has {len(V_T)}; "
            "re-run bind() on this target"
        )
    if len(binding) == 0:
        raise ValueError("binding has no driving vertices; the target and M_R do not overlap")
    return V_T, np.ascontiguousarray(F_T, dtype=np.int64)


# --------------------------------------------------------------------------- transfer


@dataclass(frozen=True)
class TransferResult:
    """One transferred target frame.

    Attributes
    ----------
    V : (nt, 3) float64
        Target vertex positions (the target's vertex order).
    iterations : int
        Global (linear-solve) steps taken.
    seconds : float
        Wall time of the frame.
    converged : bool
        Whether the RMS step fell below the tolerance within ``max_iterations``.
    """

    V: np.ndarray
    iterations: int
    seconds: float
    converged: bool


class TargetTransfer:
    """Drive the target mesh with retargeted frames (paper Sec. 4.2).

    Parameters
    ----------
    V_T : (nt, 3) float64
        Target mesh vertices: the ARAP rest shape.
    F_T : (mt, 3) int64
        Target triangles.
    binding : Binding
        From :func:`transplant.transfer.binding.bind` on ``(V_R, F_R, V_T)``.
    V_R : (n, 3) float64
        Registered reference mesh ``M_R`` the binding was made on.
    setup : TransferSetUp, optional
        The target's precomputed set-up (:meth:`TransferSetUp.load`); computed
        here when not given.
    settings : transplant.settings.TransplantSettings, optional
        Every option of the transfer (default ``TransplantSettings()``),
        its fields:

        max_iterations : int
            Cap on global steps per frame (each preceded by a rotation fit).
        tolerance : float
            Stop when the RMS vertex movement of a global step is below
            ``tolerance * principal_diagonal(V_T)`` (a fraction of the target's
            size, independent of its orientation).
        rotation_steps : int
            Newton steps per local step, warm-started from the previous
            rotations (:func:`transplant.deform.arap.rotations_newton`). The local step then increases
            rather than maximises the rotation fit, which leaves the fixed points
            of the flip-flop iteration (exact ARAP solutions) unchanged.

    Raises
    ------
    ValueError
        Malformed input, a binding that does not match the meshes, an empty
        driving set, a target component without driving vertex (its
        position would be undetermined), or a ``setup`` made for another
        target or driving set.

    Notes
    -----
    The object remembers the last frame's rotations and warm-starts the next
    :meth:`frame` call from them; :meth:`reset` forgets them (e.g. before a
    jump in the sequence).

    References
    ----------
    Sorkine & Alexa 2007, "As-rigid-as-possible surface modeling".
    Süßmuth, Zollhöfer & Greiner 2010, "Animation Transplantation", Sec. 4.2.
    """

    @takes_settings(TransplantSettings)
    def __init__(
        self,
        V_T: np.ndarray,
        F_T: np.ndarray,
        binding: Binding,
        V_R: np.ndarray,
        *,
        setup: TransferSetUp | None = None,
        settings: TransplantSettings | None = None,
    ):
        V_T, F_T = _checked_target(V_T, F_T, binding)
        V_R = np.ascontiguousarray(V_R, dtype=np.float64)
        if V_R.shape != (binding.n_reference, 3):
            raise ValueError(
                f"V_R has shape {V_R.shape} but the binding was made on M_R with ({binding.n_reference}, 3) vertices"
            )
        if setup is None:
            setup = TransferSetUp.compute(V_T, F_T, binding)
        elif not isinstance(setup, TransferSetUp) or not setup.matches(V_T, F_T, binding):
            raise ValueError(
                "the transfer set-up was made for another target or driving set; make it again from this target "
                "and binding (TransferSetUp.compute, or the workflow's transfer set-up stage)"
            )
        self.V_T, self.F_T, self.binding, self.setup = V_T, F_T, binding, setup
        self.max_iterations, self.tolerance = int(settings.max_iterations), float(settings.tolerance)
        self.rotation_steps = int(settings.rotation_steps)
        self.diagonal = principal_diagonal(V_T)
        self.constrained, self.free = setup.constrained, setup.free
        self._bound_rest = binding.positions(V_R)  # B(V_R)
        W = setup.W
        self._W = (W.indptr.astype(np.int64), W.indices.astype(np.int64), W.data)
        self._L_fc = setup.L_fc
        self._R_prev: np.ndarray | None = None

    def reset(self) -> None:
        """Forget the warm start; the next frame starts from ``R = I``."""
        self._R_prev = None

    def constraints(self, V_retargeted_frame: np.ndarray) -> np.ndarray:
        """Positions ``x_c = v_c + B(V_frame) - B(V_R)`` of the driving vertices, (c, 3)."""
        return self.V_T[self.constrained] + (self.binding.positions(V_retargeted_frame) - self._bound_rest)

    def _global(self, R: np.ndarray, x_c: np.ndarray) -> np.ndarray:
        """Positions for fixed rotations ``R`` (3, 3, nt): ``2 L_ff x_f = b_f - 2 L_fc x_c``, ``x_c`` fixed."""
        X = np.empty_like(self.V_T)
        X[self.constrained] = x_c
        factor = self.setup.factor
        if factor is not None:
            b = np.empty((len(self.free), 3))
            # rotations vertex by vertex (the kernel gathers a neighbour's 9 entries at once)
            _rhs(*self._W, self.V_T, np.ascontiguousarray(R.reshape(9, -1).T), self.free, b)
            b *= 0.5
            b -= self._L_fc @ x_c
            X[self.free] = factor.solve(b)
        return X

    def _covariances(self, U: np.ndarray) -> np.ndarray:
        """Covariances ``S_i = sum_j w_ij (v_i - v_j)(u_i - u_j)ᵀ`` of positions ``U`` (nt, 3), as (3, 3, nt)."""
        St = np.empty((3, 3, len(self.V_T)))
        _covariances(*self._W, self.V_T, np.ascontiguousarray(U, dtype=np.float64), St)
        return St

    def frame(self, V_retargeted_frame: np.ndarray, V_init: np.ndarray | None = None) -> TransferResult:
        """Transfer one retargeted frame onto the target.

        Parameters
        ----------
        V_retargeted_frame : (n, 3) float64
            Frame with ``M_R``'s connectivity (output of
            :class:`transplant.transfer.retarget.DeformationTransfer`).
        V_init : (nt, 3) float64, optional
            Initial target positions; rotations are fitted to it. By default
            the previous frame's rotations, or ``R = I`` for the first frame.

        Returns
        -------
        TransferResult

        Raises
        ------
        ValueError
            Wrong shapes or non-finite input.
        RuntimeError
            If the solve produces non-finite positions.
        """
        t0 = time.perf_counter()
        V_frame = np.asarray(V_retargeted_frame, dtype=np.float64)
        if not np.isfinite(V_frame).all():
            raise ValueError("V_retargeted_frame has NaN or infinite coordinates")
        x_c = self.constraints(V_frame)
        if V_init is not None:
            V_init = np.asarray(V_init, dtype=np.float64)
            if V_init.shape != self.V_T.shape or not np.isfinite(V_init).all():
                raise ValueError(f"V_init has shape {V_init.shape} or non-finite values; expected finite {self.V_T.shape}")
            # warm-started from the previous frame's rotations: the same fit in fewer Newton steps
            R = _newton_soa(self._covariances(V_init), self._R_prev, 12, 1e-10)
        elif self._R_prev is not None:
            R = self._R_prev
        else:
            R = np.zeros((3, 3, len(self.V_T)))
            R[0, 0] = R[1, 1] = R[2, 2] = 1.0
        limit = self.tolerance * self.diagonal
        X = self._global(R, x_c)
        iterations, converged = 1, False
        while iterations < self.max_iterations:
            R = _newton_soa(self._covariances(X), R, self.rotation_steps, 1e-10, fallback=False)
            X_new = self._global(R, x_c)
            iterations += 1
            step = float(np.sqrt(np.mean(np.einsum("ij,ij->i", X_new - X, X_new - X))))
            X = X_new
            if step < limit:
                converged = True
                break
        if not np.isfinite(X).all():
            raise RuntimeError("ARAP transfer produced non-finite positions; the target Laplacian is ill-conditioned")
        self._R_prev = R
        return TransferResult(X, iterations, time.perf_counter() - t0, converged)


def transfer_animation(
    V_T: np.ndarray,
    F_T: np.ndarray,
    binding: Binding,
    V_R: np.ndarray,
    frames: np.ndarray,
    **options,
) -> np.ndarray:
    """Transfer a retargeted animation (T, n, 3) onto the target; returns (T, nt, 3).

    ``options`` (``setup``, ``settings``) are passed to :class:`TargetTransfer`.
    """
    frames = np.asarray(frames, dtype=np.float64)
    if frames.ndim != 3:
        raise ValueError(f"frames has shape {frames.shape}; expected (T, n, 3)")
    tt = TargetTransfer(V_T, F_T, binding, V_R, **options)
    return np.stack([tt.frame(f).V for f in frames]) if len(frames) else np.zeros((0,) + np.shape(V_T))


# --------------------------------------------------------------------------- output


def _copy_visual(visual):
    """Copy of a trimesh visual; a texture's material is shared when it cannot be copied.

    Deep-copying a loaded material needs Pillow; the material is only read
    by the exporters, so sharing it is safe.
    """
    import trimesh

    try:
        return visual.copy()
    except ImportError:
        return trimesh.visual.TextureVisuals(uv=np.array(visual.uv), material=visual.material)


def write_like(path: str | os.PathLike, template, V: np.ndarray) -> None:
    """Write ``template`` with new vertex positions, keeping faces, order and attributes.

    Parameters
    ----------
    path : path-like
        ``.ply`` (vertex colours, UVs as ``s, t``), ``.obj`` (UVs, material
        written beside it as ``<stem>.mtl``) or ``.off``.
    template : trimesh.Trimesh or transplant.io.meshio.PlyMesh
        The target as loaded by :func:`transplant.io.meshio.load_trimesh`, or, for
        ``.ply`` output, by :func:`transplant.io.meshio.read_ply_mesh` (the
        package's own PLY layout; every vertex property is kept as stored,
        without trimesh).
    V : (nt, 3) float64
        New vertex positions in the template's vertex order.

    Raises
    ------
    ValueError
        If ``V`` does not match the template's vertex count, the suffix is
        not supported, or a ``PlyMesh`` template is to be written other
        than as ``.ply``.
    """
    path = Path(path)
    V = np.asarray(V, dtype=np.float64)
    if isinstance(template, PlyMesh):
        if path.suffix.lower() != ".ply":
            raise ValueError(
                f"cannot write {path} from a PlyMesh template: it writes .ply only; "
                "load the target with io.load_trimesh to write .obj or .off"
            )
        data = template.ply_bytes(V)
        with atomic_path(path) as tmp:
            Path(tmp).write_bytes(data)
        return
    import trimesh

    if not isinstance(template, trimesh.Trimesh):
        raise ValueError(
            f"template must be a trimesh.Trimesh (io.load_trimesh) or an io.PlyMesh (io.read_ply_mesh), got {type(template).__name__}"
        )
    if V.shape != template.vertices.shape:
        raise ValueError(
            f"V has shape {V.shape} but the template has {template.vertices.shape}; pass target-frame positions "
            "in the template's vertex order"
        )
    suffix = path.suffix.lower()
    if suffix not in (".ply", ".obj", ".off"):
        raise ValueError(f"cannot write {path}: unsupported suffix {path.suffix!r}; use .ply, .obj or .off")
    mesh = trimesh.Trimesh(
        vertices=V,
        faces=np.array(template.faces),
        visual=_copy_visual(template.visual),
        vertex_attributes={k: np.array(v) for k, v in template.vertex_attributes.items()},
        face_attributes={k: np.array(v) for k, v in template.face_attributes.items()},
        process=False,
        validate=False,
    )
    if suffix == ".ply":
        # double-precision coordinates (io.ply_bytes); colours, UVs and scalar attributes kept
        colors = uv = None
        visual = mesh.visual
        if getattr(visual, "kind", None) == "vertex":
            colors = np.asarray(visual.vertex_colors)
        uv_attr = getattr(visual, "uv", None)
        if uv_attr is not None and np.shape(uv_attr) == (len(V), 2):
            uv = np.asarray(uv_attr)
        data = ply_bytes(V, mesh.faces, colors=colors, uv=uv, vertex_attributes=template.vertex_attributes)
        with atomic_path(path) as tmp:
            Path(tmp).write_bytes(data)
    elif suffix == ".obj":
        text, extra = trimesh.exchange.obj.export_obj(
            mesh, return_texture=True, mtl_name=f"{path.stem}.mtl", digits=TEXT_DIGITS
        )
        for name, data in extra.items():
            with atomic_path(path.parent / name) as tmp:
                Path(tmp).write_bytes(data)
        with atomic_path(path) as tmp:
            Path(tmp).write_text(text)
    else:
        with atomic_path(path) as tmp:
            mesh.export(tmp, file_type=suffix.lstrip("."), digits=TEXT_DIGITS)
