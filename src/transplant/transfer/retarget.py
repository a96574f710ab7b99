"""Deformation transfer: retarget a source animation onto the registered reference mesh.

The registered reference mesh ``M_R`` has the source's connectivity and the
target's shape (paper Sec. 3). Each source frame's deformation relative to
the source reference frame is transferred to ``M_R`` through per-triangle
deformation gradients (Sumner & Popović 2004), and the result is placed in
space by the rigid part of the source motion (paper Sec. 4.1).

Method
------
Every triangle ``j`` with corners ``v1, v2, v3`` gets a fourth vertex
``v4 = v1 + n / sqrt(|n|)``, ``n = (v2 - v1) x (v3 - v1)``, and the frame
``V_j = [v2 - v1, v3 - v1, v4 - v1]`` (3, 3). The source deformation gradient
of frame ``t`` is ``S_j = Ṽ_j V_j^{-1}``. On ``M_R`` the unknown positions
``x`` and one unknown fourth vertex per triangle give ``T_j = X_j W_j^{-1}``
(``W_j`` the frame of ``M_R``), and the retargeted frame minimises

    E(x) = sum_j a_j || T_j - S_j ||_F^2           (Sumner & Popović 2004, Eq. 5)

with ``a_j`` the area of triangle ``j`` of ``M_R`` (so the energy does not
depend on the sampling density). Writing ``T_j^T = G_j P_j`` with
``G_j = W_j^{-T} D`` (3, 4) and ``P_j`` the (4, 3) stacked corners, the
normal equations are ``A^T diag(a) A x = A^T diag(a) c``; ``A`` depends on
``M_R`` only. The fourth vertices couple to their own triangle only, so they
are eliminated exactly (Schur complement on a diagonal block), leaving an
``n x n`` system with the sparsity of the mesh. Its null space is one
translation per connected component; one vertex per component is pinned.
The system is factorised once (CHOLMOD); each frame costs a batched 3x3
product for ``S_j``, one sparse product for the right-hand side and one
back-substitution of the three coordinate columns.

Global placement
----------------
Deformation gradients carry rotation and stretch but no translation, so the
result ``x*`` has a free position. It is placed by the rigid part of the
source motion: let ``(R_s, t_s)`` be the area-weighted least-squares rigid
fit (Kabsch) of the source reference frame onto source frame ``t``, and
``(R_x, t_x)`` the fit of ``M_R`` onto ``x*`` (weights: vertex areas of the
respective reference mesh). The output is

    y = R_s R_x^T (x* - t_x) + t_s,

i.e. the rigid part of ``x*`` relative to ``M_R`` is replaced by the
source's rigid part; by equivariance of the Kabsch fit, the fit of ``M_R``
onto ``y`` is exactly ``(R_s, t_s)``. A source motion that is rigid is thus
reproduced on ``M_R`` exactly, and the reference frame maps to ``M_R``.
Meshes with several connected components are placed component by component
(each component's fits use its own vertices).

Frame of the target
-------------------
``M_R`` lives in the target's unit and placement, which in general differ
from the source's by a similarity ``S(x) = s Q x + t`` (other units, a
rotation, a translation). Deformation gradients and rigid motions are
expressed in world coordinates, so they must be carried into the target's
frame by conjugation (``Q S_j Q^T``; a source translation ``d`` becomes
``s Q d``; rotations turn about the target's own centroid), not applied
as they are. Equivalently, and exactly: ``M_R`` is mapped into the
source's frame by ``S^{-1}``, the transfer and placement above run there,
and every output frame is mapped back by ``S``.

``S`` is the ``frame`` argument: the workflow passes the registration's
pre-alignment (the inverse of the given ``target_transform``, or the
automatic one), so a target that shares the source's frame moves by the
source's own translation whatever its size. Without it, ``S`` is fitted as
the area-weighted least-squares similarity of the source reference frame
onto ``M_R`` (Umeyama 1991); that fit also absorbs a difference in size
between source and target, whose global translation then scales with it.
Either way, for any similarity ``S'`` the retargeting onto ``S'(M_R)`` (with
``S' S`` as ``frame``) is ``S'`` of the retargeting onto ``M_R`` to
rounding, and ``M_R = S(V_src_ref)`` gives ``S(V_src_frame)`` for every
frame.

References
----------
Sumner & Popović 2004, "Deformation transfer for triangle meshes", SIGGRAPH,
Sec. 3-4 (deformation gradients with a fourth vertex, Eq. 5).
Süßmuth, Zollhöfer & Greiner 2010, "Animation Transplantation", Sec. 4.1
(retargeting onto ``M_R``; global position from the source's rigid part; the
naive baseline of Fig. 7).
Kabsch 1976 / Umeyama 1991 (weighted least-squares rigid fit).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from ..geometry.mesh import vertex_components
from ..geometry.rigid import Similarity, fit_similarity, similarity_from_matrix
from ..settings import RetargetSettings, takes_settings
from ..geometry.solve import SPDSolver

__all__ = ["DeformationTransfer", "retarget", "naive_transfer", "triangle_frames"]


def _normal_offsets(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Fourth-vertex offsets ``n / sqrt(|n|)``, ``n = (v2 - v1) x (v3 - v1)``, (m, 3)."""
    x, y, z = np.ascontiguousarray(V.T)  # component layout: gathers and products on (m,) arrays
    i, j, k = F.T
    ax, ay, az = x[j] - x[i], y[j] - y[i], z[j] - z[i]
    bx, by, bz = x[k] - x[i], y[k] - y[i], z[k] - z[i]
    n = np.empty((len(F), 3))
    n[:, 0] = ay * bz - az * by
    n[:, 1] = az * bx - ax * bz
    n[:, 2] = ax * by - ay * bx
    length = np.sqrt(n[:, 0] ** 2 + n[:, 1] ** 2 + n[:, 2] ** 2)
    n /= np.sqrt(np.maximum(length, 1e-300))[:, None]
    return n


def triangle_frames(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Per-triangle frames ``[v2 - v1, v3 - v1, n / sqrt(|n|)]`` as matrix columns.

    Parameters
    ----------
    V : (n, 3) float64
    F : (m, 3) int64

    Returns
    -------
    frames : (m, 3, 3) float64
        ``frames[j] = [e1 | e2 | e3]`` with the scaled normal ``e3 = n / sqrt(|n|)``
        (the fourth vertex offset of Sumner & Popović 2004, Eq. 1).
    """
    p0 = V[F[:, 0]]
    return np.stack([V[F[:, 1]] - p0, V[F[:, 2]] - p0, _normal_offsets(V, F)], axis=2)


def _vertex_areas(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Barycentric vertex areas (n,): one third of the adjacent triangle areas."""
    a = 0.5 * np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)
    return np.bincount(F.ravel(), weights=np.repeat(a / 3.0, 3), minlength=len(V))


def _rigid_fits(A: np.ndarray, B: np.ndarray, w: np.ndarray, labels: np.ndarray, k: int):
    """Weighted rigid fits ``B ≈ R A + t`` for ``k`` vertex groups at once.

    Parameters
    ----------
    A, B : (n, 3) float64
    w : (n,) float64, non-negative
    labels : (n,) int64 in ``[0, k)``
    k : int

    Returns
    -------
    R : (k, 3, 3) float64, proper rotations
    t : (k, 3) float64
    """
    if k == 1:
        ws = w / w.sum()
        ca, cb = ws @ A, ws @ B
        H = ((B - cb) * ws[:, None]).T @ (A - ca)
        U, _, Vt = np.linalg.svd(H)
        if np.linalg.det(U @ Vt) < 0:
            U[:, 2] *= -1.0
        R = U @ Vt
        return R[None], (cb - R @ ca)[None]
    wsum = np.bincount(labels, weights=w, minlength=k)
    ca = np.stack([np.bincount(labels, weights=w * A[:, d], minlength=k) for d in range(3)], axis=1) / wsum[:, None]
    cb = np.stack([np.bincount(labels, weights=w * B[:, d], minlength=k) for d in range(3)], axis=1) / wsum[:, None]
    a = A - ca[labels]
    b = B - cb[labels]
    outer = (w[:, None, None] * b[:, :, None] * a[:, None, :]).reshape(-1, 9)  # sum w b a^T
    H = np.stack([np.bincount(labels, weights=outer[:, q], minlength=k) for q in range(9)], axis=1).reshape(k, 3, 3)
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(U @ Vt))
    d[d == 0] = 1.0
    U[:, :, 2] *= d[:, None]
    R = U @ Vt
    t = cb - np.einsum("kab,kb->ka", R, ca)
    return R, t


class DeformationTransfer:
    """Transfer source deformations onto the registered reference mesh ``M_R``.

    Set-up builds and factorises the least-squares system of ``M_R`` once;
    :meth:`transfer` then costs one back-substitution per frame.

    Parameters
    ----------
    V_src_ref : (n, 3) float64
        Source mesh in the reference frame (the frame that was registered).
    F : (m, 3) int64
        Triangles shared by the source animation and ``M_R``.
    V_tgt_ref : (n, 3) float64
        ``M_R``: the reference frame deformed onto the target shape (paper
        Sec. 3), same vertex order as ``V_src_ref``.
    frame : (4, 4) array_like or Similarity, optional
        Similarity from the source's frame into the target's (units and
        placement), e.g. the registration's pre-alignment
        (:attr:`transplant.registration.prealign.PrealignResult.transform`). Default: the
        least-squares similarity of ``V_src_ref`` onto ``V_tgt_ref``
        (module docstring, "Frame of the target").
    settings : transplant.settings.RetargetSettings, optional
        The stage's settings object; it holds no option of the transfer
        itself yet, only the workflow's chunking.

    Raises
    ------
    ValueError
        Mismatched shapes, faces out of range, non-finite coordinates, or a
        vertex that lies only on zero-area triangles. Zero-area triangles
        themselves (slivers of a remesher) are left out of the energy and
        listed in ``excluded_triangles``.

    Notes
    -----
    See the module docstring for the energy and the global placement.

    References
    ----------
    Sumner & Popović 2004, "Deformation transfer for triangle meshes", Eq. 5.
    Süßmuth, Zollhöfer & Greiner 2010, "Animation Transplantation", Sec. 4.1.

    Examples
    --------
    >>> import numpy as np
    >>> V = np.array([[0., 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
    >>> F = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    >>> dt = DeformationTransfer(V, F, 2.0 * V)

    The target is the source at twice the size, so a move by 5 is a move by 10 there:

    >>> bool(np.allclose(dt.transfer(V + [5.0, 0, 0]), 2.0 * V + [10.0, 0, 0]))
    True
    """

    @takes_settings(RetargetSettings)
    def __init__(self, V_src_ref: np.ndarray, F: np.ndarray, V_tgt_ref: np.ndarray, frame=None, *,
                 settings: RetargetSettings | None = None):
        V_src_ref = np.asarray(V_src_ref, dtype=np.float64)
        V_tgt_ref = np.asarray(V_tgt_ref, dtype=np.float64)
        F = np.asarray(F)
        if V_src_ref.ndim != 2 or V_src_ref.shape[1] != 3 or len(V_src_ref) == 0:
            raise ValueError(f"V_src_ref must be a non-empty (n, 3) array, got shape {V_src_ref.shape}")
        if V_tgt_ref.shape != V_src_ref.shape:
            raise ValueError(
                f"V_tgt_ref has shape {V_tgt_ref.shape} but V_src_ref has {V_src_ref.shape}; M_R must be the "
                "registered source reference frame (same vertices, same order)"
            )
        if F.ndim != 2 or F.shape[1] != 3 or len(F) == 0 or not np.issubdtype(F.dtype, np.integer):
            raise ValueError(f"F must be a non-empty (m, 3) integer array, got shape {F.shape} dtype {F.dtype}")
        n = len(V_src_ref)
        if F.min() < 0 or F.max() >= n:
            raise ValueError(f"F has indices outside [0, {n}); faces must index the source vertices")
        for name, V in (("V_src_ref", V_src_ref), ("V_tgt_ref", V_tgt_ref)):
            if not np.isfinite(V).all():
                raise ValueError(f"{name} has NaN or infinite coordinates")
        F = np.ascontiguousarray(F, dtype=np.int64)
        # Slivers (a remesher's or a tracker's near-zero-area triangles) have no
        # meaningful deformation gradient and, weighted by their area, no
        # influence on the solution: they are left out of the energy.
        keep = np.ones(len(F), dtype=bool)
        for V in (V_src_ref, V_tgt_ref):
            det = np.abs(np.linalg.det(triangle_frames(V, F)))
            keep &= det > 1e-8 * max(float(np.median(det)), 1e-300)
        if not keep.all():
            F = F[keep]
            lost = np.bincount(F.ravel(), minlength=n) == 0
            if lost.any():
                raise ValueError(
                    f"{int(lost.sum())} vertices (first: {int(np.flatnonzero(lost)[0])}) lie only on zero-area "
                    "triangles of the reference meshes; remove degenerate faces (pymeshlab meshing_remove_null_faces)"
                )
        m = len(F)
        self.n, self.m, self.F = n, m, F
        self.V_src_ref = V_src_ref.copy()
        self.V_tgt_ref = V_tgt_ref.copy()
        # the similarity between the source's and the target's frames (module
        # docstring, "Frame of the target"): the solve runs in the source's frame
        self._w_src = _vertex_areas(V_src_ref, F)
        if frame is None:
            self.frame = fit_similarity(V_src_ref, V_tgt_ref, self._w_src)
        elif isinstance(frame, Similarity):
            self.frame = frame
        else:
            self.frame = similarity_from_matrix(frame)
        V_tgt_ref = self._to_source_frame(V_tgt_ref)
        self.excluded_triangles = np.flatnonzero(~keep)

        src_frames = triangle_frames(V_src_ref, F)
        tgt_frames = triangle_frames(V_tgt_ref, F)
        self._src_inv = np.linalg.inv(src_frames)  # V_j^{-1}, (m, 3, 3)
        self._src_frames = src_frames

        # G_j = W_j^{-T} D, D = [[-1,1,0,0],[-1,0,1,0],[-1,0,0,1]]  ->  (m, 3, 4)
        WinvT = np.linalg.inv(tgt_frames).transpose(0, 2, 1)
        G = np.concatenate([-WinvT.sum(axis=2, keepdims=True), WinvT], axis=2)
        area = 0.5 * np.linalg.norm(np.cross(tgt_frames[:, :, 0], tgt_frames[:, :, 1]), axis=1)
        sw = np.sqrt(area)
        cols = np.concatenate([F, n + np.arange(m)[:, None]], axis=1)  # (m, 4)
        rows = np.broadcast_to(3 * np.arange(m)[:, None, None] + np.arange(3)[None, :, None], (m, 3, 4))
        A = sp.coo_matrix(
            ((sw[:, None, None] * G).ravel(), (rows.ravel(), np.broadcast_to(cols[:, None, :], (m, 3, 4)).ravel())),
            shape=(3 * m, n + m),
        ).tocsc()
        self._sw = sw
        Av, A4 = A[:, :n], A[:, n:]
        K44 = np.asarray(A4.multiply(A4).sum(axis=0)).ravel()  # diagonal: each x4 lives in one triangle
        Kv4 = (Av.T @ A4).tocsr()
        # eliminated system K_s = Kvv - Kv4 K44^{-1} K4v and right-hand-side operator
        # b = (Av^T - Kv4 K44^{-1} A4^T) diag(sqrt a) c
        Kv4_s = Kv4 @ sp.diags(1.0 / K44)
        Ks = (Av.T @ Av - Kv4_s @ Kv4.T).tocsr()
        self._rhs_op = (Av.T - Kv4_s @ A4.T).tocsr()  # (n, 3m), includes the sqrt(a) row weights

        # one pinned vertex per connected component fixes the translation null space
        k, labels = vertex_components(F, n)
        self.n_components = int(k)
        self._labels = labels.astype(np.int64)
        _, pins = np.unique(labels, return_index=True)  # first vertex of each component
        pins = pins.astype(np.int64)
        free = np.ones(n, dtype=bool)
        free[pins] = False
        self._pins, self._free = pins, np.flatnonzero(free)
        self._pin_values = V_tgt_ref[pins]
        Kfp = Ks[self._free][:, pins]
        self._pin_rhs = Kfp @ self._pin_values  # constant part moved to the right-hand side
        self._rhs_op_free = self._rhs_op[self._free]
        self._solver = SPDSolver(Ks[self._free][:, self._free], mode="simplicial", ordering="metis")

        # The right-hand side is linear in the source frame's edges and fourth-vertex
        # offsets: c_j = sqrt(a_j) S_j^T = P_j [e1; e2; e3] with P_j = sqrt(a_j) V_j^{-T}.
        # Folding P and the edge operator into the sparse operator gives
        # b = K1 @ V_frame + K3 @ E3 with E3 = n / sqrt(|n|) the only non-linear input.
        P = sw[:, None, None] * self._src_inv.transpose(0, 2, 1)
        Pblk = sp.coo_matrix(
            (P.ravel(), (rows[:, :, :3].ravel(), (3 * np.arange(m)[:, None, None] + np.arange(3)[None, None, :]).repeat(3, 1).ravel())),
            shape=(3 * m, 3 * m),
        ).tocsr()
        er = np.repeat(3 * np.arange(m)[:, None] + np.arange(2)[None, :], 2, axis=1).ravel()  # rows 3j, 3j, 3j+1, 3j+1
        ec = np.stack([F[:, 0], F[:, 1], F[:, 0], F[:, 2]], axis=1).ravel()
        ev = np.tile([-1.0, 1.0, -1.0, 1.0], m)
        Dfull = sp.coo_matrix((ev, (er, ec)), shape=(3 * m, n)).tocsr()
        J3 = sp.coo_matrix((np.ones(m), (3 * np.arange(m) + 2, np.arange(m))), shape=(3 * m, m)).tocsr()
        MP = (self._rhs_op_free @ Pblk).tocsr()
        self._K1 = (MP @ Dfull).tocsr()
        self._K3 = (MP @ J3).tocsr()

        self._w_tgt = _vertex_areas(V_tgt_ref, F)
        self._V_tgt_canonical = V_tgt_ref

    def _to_source_frame(self, X: np.ndarray) -> np.ndarray:
        """``S^{-1}(X)`` (n, 3): target-frame points in the source's frame."""
        S = self.frame
        return ((X - S.translation) @ S.rotation) / S.scale

    def _to_target_frame(self, X: np.ndarray) -> np.ndarray:
        """``S(X)`` (n, 3): source-frame points in the target's frame."""
        return self.frame.apply(X)

    def _check_frame(self, V: np.ndarray, name: str) -> np.ndarray:
        V = np.asarray(V, dtype=np.float64)
        if V.shape != (self.n, 3):
            raise ValueError(
                f"{name} has shape {V.shape}; expected ({self.n}, 3), the source animation's vertex count and order"
            )
        if not np.isfinite(V).all():
            raise ValueError(f"{name} has NaN or infinite coordinates")
        return V

    def gradients(self, V_src_frame: np.ndarray) -> np.ndarray:
        """Source deformation gradients ``S_j = Ṽ_j V_j^{-1}`` of one frame, (m, 3, 3)."""
        V = self._check_frame(V_src_frame, "V_src_frame")
        return triangle_frames(V, self.F) @ self._src_inv

    def _solve_canonical(self, V: np.ndarray) -> np.ndarray:
        """``x*`` in the source's frame, (n, 3)."""
        b = self._K1 @ V + self._K3 @ _normal_offsets(V, self.F) - self._pin_rhs
        X = np.empty((self.n, 3))
        X[self._free] = self._solver.solve(b)
        X[self._pins] = self._pin_values
        return X

    def solve_unplaced(self, V_src_frame: np.ndarray) -> np.ndarray:
        """Least-squares positions ``x*`` (n, 3) before global placement.

        In the target's frame; each connected component's first vertex keeps
        its ``M_R`` position.
        """
        V = self._check_frame(V_src_frame, "V_src_frame")
        return self._to_target_frame(self._solve_canonical(V))

    def rigid_motion(self, V_src_frame: np.ndarray):
        """Rigid part ``(R_s, t_s)`` of the source motion, per connected component.

        Returns
        -------
        R : (k, 3, 3) float64
        t : (k, 3) float64
            Area-weighted least-squares fit ``V_src_frame ≈ R V_src_ref + t``.
        """
        V = self._check_frame(V_src_frame, "V_src_frame")
        return _rigid_fits(self.V_src_ref, V, self._w_src, self._labels, self.n_components)

    def transfer(self, V_src_frame: np.ndarray) -> np.ndarray:
        """Retarget one source frame onto ``M_R``, globally placed.

        Parameters
        ----------
        V_src_frame : (n, 3) float64
            Source frame, same vertex order as ``V_src_ref``.

        Returns
        -------
        Y : (n, 3) float64
            ``M_R`` deformed like the source, placed so that its rigid part
            relative to ``M_R`` equals the source's (module docstring).
        """
        V = self._check_frame(V_src_frame, "V_src_frame")
        X = self._solve_canonical(V)
        Rs, ts = _rigid_fits(self.V_src_ref, V, self._w_src, self._labels, self.n_components)
        Rx, tx = _rigid_fits(self._V_tgt_canonical, X, self._w_tgt, self._labels, self.n_components)
        Q = Rs @ Rx.transpose(0, 2, 1)  # y = Q (x - t_x) + t_s
        if self.n_components == 1:
            Y = (X - tx[0]) @ Q[0].T + ts[0]
        else:
            lab = self._labels
            Y = np.einsum("nab,nb->na", Q[lab], X - tx[lab]) + ts[lab]
        return self._to_target_frame(Y)


def retarget(V_src_ref: np.ndarray, F: np.ndarray, V_tgt_ref: np.ndarray, frames: np.ndarray, frame=None) -> np.ndarray:
    """Retarget a whole source animation onto ``M_R`` (paper Sec. 4.1).

    Parameters
    ----------
    V_src_ref : (n, 3) float64
    F : (m, 3) int64
    V_tgt_ref : (n, 3) float64
        The registered reference mesh ``M_R``.
    frames : (T, n, 3) float64
        Source animation.
    frame : (4, 4) array_like or Similarity, optional
        Source -> target similarity; see :class:`DeformationTransfer`.

    Returns
    -------
    (T, n, 3) float64
        Retargeted frames; see :class:`DeformationTransfer`.
    """
    frames = np.asarray(frames, dtype=np.float64)
    if frames.ndim != 3 or frames.shape[1:] != np.shape(V_src_ref):
        raise ValueError(f"frames has shape {frames.shape}; expected (T, {len(V_src_ref)}, 3) matching V_src_ref")
    dt = DeformationTransfer(V_src_ref, F, V_tgt_ref, frame=frame)
    return np.stack([dt.transfer(f) for f in frames]) if len(frames) else np.zeros((0,) + np.shape(V_src_ref))


def naive_transfer(V_src_ref: np.ndarray, V_tgt_ref: np.ndarray, V_src_frame: np.ndarray) -> np.ndarray:
    """Naive retargeting: source vertex displacements copied to ``M_R`` (paper Fig. 7).

    Parameters
    ----------
    V_src_ref, V_tgt_ref, V_src_frame : (n, 3) float64
        Same vertex order; ``V_src_frame`` may also be a (T, n, 3) stack.

    Returns
    -------
    Y : same shape as ``V_src_frame``
        ``V_tgt_ref + (V_src_frame - V_src_ref)``.
    """
    V_src_ref = np.asarray(V_src_ref, dtype=np.float64)
    V_tgt_ref = np.asarray(V_tgt_ref, dtype=np.float64)
    V_src_frame = np.asarray(V_src_frame, dtype=np.float64)
    if V_tgt_ref.shape != V_src_ref.shape or V_src_frame.shape[-2:] != V_src_ref.shape:
        raise ValueError(
            f"shapes differ: V_src_ref {V_src_ref.shape}, V_tgt_ref {V_tgt_ref.shape}, V_src_frame {V_src_frame.shape}; "
            "all must share the source's vertex count and order"
        )
    return V_tgt_ref + (V_src_frame - V_src_ref)
