"""Animation transfer onto the target mesh (paper Sec. 4.2, per frame).

The driving vertices ``V_C`` of the target (see :mod:`transplant.binding`)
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
target's bounding-box diagonal, or after ``max_iterations`` global steps.
Each local step takes ``rotation_steps`` Newton steps from the previous
rotations instead of an exact fit: it still lowers the energy, and a fixed
point of the iteration (zero Newton step) has exactly fitted rotations.

The kernels are private and vectorised over vertices with sparse products
only: covariances and right-hand sides are expanded into products of the
weight matrix with per-vertex arrays (no per-edge (E, 3, 3) temporaries), and
rotations come from a batched Newton iteration on SO(3) (closed-form 3x3
algebra, warm-started), with a batched-SVD fallback for the rare vertex that
does not converge.

References
----------
Sorkine & Alexa 2007, "As-rigid-as-possible surface modeling", SGP, Eqs. 3-9.
Süßmuth, Zollhöfer & Greiner 2010, "Animation Transplantation", Sec. 4.2.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from .arap import fit_rotations
from .binding import Binding
from .solve import SPDSolver
from .io import atomic_path
from .mesh import bbox_diagonal, cotangent_weights, laplacian

__all__ = ["TargetTransfer", "TransferResult", "transfer_animation", "write_like"]


# --------------------------------------------------------------------------- kernels


def _mul(X, Y):
    """Batched 3x3 products of matrices stored as nested lists of (n,) arrays."""
    return [[X[a][0] * Y[0][b] + X[a][1] * Y[1][b] + X[a][2] * Y[2][b] for b in range(3)] for a in range(3)]


def _cayley(w0: np.ndarray, w1: np.ndarray, w2: np.ndarray):
    """Rotations ``(I - [w/2]x)^{-1} (I + [w/2]x)`` (Cayley map) as nested lists of (n,) arrays.

    Agrees with ``exp([w]x)`` to second order and needs no trigonometry.
    """
    t2 = w0 * w0 + w1 * w1 + w2 * w2
    a = 1.0 / (1.0 + 0.25 * t2)
    b = 0.5 * a
    c = 1.0 - b * t2
    bw0, bw1, bw2 = b * w0, b * w1, b * w2
    aw0, aw1, aw2 = a * w0, a * w1, a * w2
    return [
        [c + bw0 * w0, bw0 * w1 - aw2, bw0 * w2 + aw1],
        [bw0 * w1 + aw2, c + bw1 * w1, bw1 * w2 - aw0],
        [bw0 * w2 - aw1, bw1 * w2 + aw0, c + bw2 * w2],
    ]


def rotations_newton(
    S: np.ndarray, R0: np.ndarray | None = None, *, max_iterations: int = 12, tol: float = 1e-10
) -> np.ndarray:
    """Closest rotations ``R_i = argmax tr(R S_i)`` by Newton's method on SO(3).

    Same result as :func:`transplant.arap.fit_rotations` (``R = V U^T`` for
    ``S = U Σ V^T``) but with closed-form 3x3 algebra vectorised over the
    matrices. With ``A = S^T`` and ``M = R^T A``, the objective along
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
        Convergence threshold: a block stops when every Newton step angle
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

    With ``fallback=False`` unconverged matrices keep their last iterate (an
    improvement on ``R0t``; used as an inexact local step of the ARAP
    iteration, whose fixed points are unchanged).
    """
    n = St.shape[2]
    A = [[St[b, k] for b in range(3)] for k in range(3)]  # A = S^T
    if R0t is None:
        one, zero = np.ones(n), np.zeros(n)
        R = [[one if a == b else zero for b in range(3)] for a in range(3)]
    else:
        R = [[R0t[a, b] for b in range(3)] for a in range(3)]
    scale = np.sqrt(np.einsum("abn,abn->n", St, St)) + 1e-300
    eps1, eps2, eps3 = 1e-12 * scale, 1e-12 * scale**2, 1e-12 * scale**3
    converged = np.zeros(n, dtype=bool)
    for _ in range(max_iterations):
        Rt_ = [[R[b][a] for b in range(3)] for a in range(3)]
        M = _mul(Rt_, A)
        tr = M[0][0] + M[1][1] + M[2][2]
        m0, m1, m2 = M[2][1] - M[1][2], M[0][2] - M[2][0], M[1][0] - M[0][1]
        h00, h11, h22 = tr - M[0][0], tr - M[1][1], tr - M[2][2]
        h01, h02, h12 = -0.5 * (M[0][1] + M[1][0]), -0.5 * (M[0][2] + M[2][0]), -0.5 * (M[1][2] + M[2][1])
        c00, c11, c22 = h11 * h22 - h12 * h12, h00 * h22 - h02 * h02, h00 * h11 - h01 * h01
        c01, c02, c12 = h02 * h12 - h01 * h22, h01 * h12 - h02 * h11, h01 * h02 - h00 * h12
        det = h00 * c00 + h01 * c01 + h02 * c02
        pd = (h00 > eps1) & (c22 > eps2) & (det > eps3)
        pdf = pd.astype(np.float64)
        inv_det = pdf / (det + (1.0 - pdf))  # Newton where the model is concave
        inv_g = (1.0 - pdf) / (np.abs(tr) + eps1)  # gradient step elsewhere
        w0 = (c00 * m0 + c01 * m1 + c02 * m2) * inv_det + m0 * inv_g
        w1 = (c01 * m0 + c11 * m1 + c12 * m2) * inv_det + m1 * inv_g
        w2 = (c02 * m0 + c12 * m1 + c22 * m2) * inv_det + m2 * inv_g
        theta2 = w0 * w0 + w1 * w1 + w2 * w2
        if theta2.max() > 1.0:  # cap steps at one radian
            cap = 1.0 / np.sqrt(np.maximum(theta2, 1.0))
            w0, w1, w2 = w0 * cap, w1 * cap, w2 * cap
        R = _mul(R, _cayley(w0, w1, w2))
        # a Newton step of angle θ leaves an error O(θ²): done once θ² <= tol
        converged = pd & (theta2 <= tol)
        if converged.all():
            break
    out = np.array(R)
    todo = ~converged
    if fallback and todo.any():
        out[:, :, todo] = fit_rotations(np.ascontiguousarray(St[:, :, todo].transpose(2, 0, 1))).transpose(1, 2, 0)
    return out


class _ARAPKernel:
    """Covariances and right-hand sides of the ARAP energy via sparse products.

    With centred rest positions ``v`` and current positions ``u``,
    ``S_i = d_i v_i u_iᵀ - v_i (W u)_iᵀ - (W v)_i u_iᵀ + (W [v ⊗ u])_i`` and
    ``b_i = R_i (L v)_i + (W R)_i v_i - (W [R v])_i``, equal to the per-edge
    sums of :class:`transplant.arap.ARAPEnergy`. Each needs one product of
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
        From :func:`transplant.binding.bind` on ``(V_R, F_R, V_T)``.
    V_R : (n, 3) float64
        Registered reference mesh ``M_R`` the binding was made on.
    max_iterations : int
        Cap on global steps per frame (each preceded by a rotation fit).
    tolerance : float
        Stop when the RMS vertex movement of a global step is below
        ``tolerance * bbox_diagonal(V_T)``.
    rotation_steps : int
        Newton steps per local step, warm-started from the previous
        rotations (:func:`rotations_newton`). The local step then increases
        rather than maximises the rotation fit, which leaves the fixed points
        of the flip-flop iteration (exact ARAP solutions) unchanged.

    Raises
    ------
    ValueError
        Malformed input, a binding that does not match the meshes, an empty
        driving set, or a target component without driving vertex (its
        position would be undetermined).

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

    def __init__(
        self,
        V_T: np.ndarray,
        F_T: np.ndarray,
        binding: Binding,
        V_R: np.ndarray,
        *,
        max_iterations: int = 6,
        tolerance: float = 1e-4,
        rotation_steps: int = 2,
    ):
        V_T = np.ascontiguousarray(V_T, dtype=np.float64)
        V_R = np.ascontiguousarray(V_R, dtype=np.float64)
        F_T = np.asarray(F_T)
        if V_T.ndim != 2 or V_T.shape[1] != 3 or len(V_T) == 0 or not np.isfinite(V_T).all():
            raise ValueError(f"V_T must be a finite non-empty (nt, 3) array, got shape {V_T.shape}")
        if F_T.ndim != 2 or F_T.shape[1] != 3 or len(F_T) == 0 or F_T.min() < 0 or F_T.max() >= len(V_T):
            raise ValueError(f"F_T must be a non-empty (mt, 3) array of indices into V_T ({len(V_T)} vertices)")
        if not isinstance(binding, Binding):
            raise ValueError(f"binding must be a transplant.binding.Binding, got {type(binding).__name__}")
        if binding.n_target != len(V_T):
            raise ValueError(
                f"binding was made for a target with {binding.n_target} vertices but V_T has {len(V_T)}; "
                "re-run bind() on this target"
            )
        if V_R.shape != (binding.n_reference, 3):
            raise ValueError(
                f"V_R has shape {V_R.shape} but the binding was made on M_R with ({binding.n_reference}, 3) vertices"
            )
        if len(binding) == 0:
            raise ValueError("binding has no driving vertices; the target and M_R do not overlap")
        if max_iterations < 1:
            raise ValueError(f"max_iterations={max_iterations}; it must be at least 1")
        if not tolerance > 0:
            raise ValueError(f"tolerance={tolerance}; it must be positive")
        F_T = F_T.astype(np.int64)
        nt = len(V_T)
        self.V_T, self.F_T, self.binding = V_T, F_T, binding
        if rotation_steps < 1:
            raise ValueError(f"rotation_steps={rotation_steps}; it must be at least 1")
        self.max_iterations, self.tolerance = int(max_iterations), float(tolerance)
        self.rotation_steps = int(rotation_steps)
        self.diagonal = bbox_diagonal(V_T)

        constrained = np.zeros(nt, dtype=bool)
        constrained[binding.vertices] = True
        adj = sp.coo_matrix((np.ones(3 * len(F_T)), (F_T.ravel(), np.roll(F_T, 1, axis=1).ravel())), shape=(nt, nt))
        k, labels = connected_components(adj, directed=False)
        driven = np.zeros(k, dtype=bool)
        driven[labels[constrained]] = True
        if not driven.all():
            bad = np.flatnonzero(~driven)
            raise ValueError(
                f"{len(bad)} of {k} connected components of the target have no driving vertex (e.g. the one holding "
                f"vertex {int(np.flatnonzero(labels == bad[0])[0])}); remove them from the target or extend the "
                "registered reference mesh over them"
            )
        self.constrained = binding.vertices
        self.free = np.flatnonzero(~constrained)
        self._bound_rest = binding.positions(V_R)  # B(V_R)

        W = cotangent_weights(V_T, F_T)
        self._kernel = _ARAPKernel(V_T, W)
        L = laplacian(W).tocsr()
        self._L_fc = L[self.free][:, self.constrained].tocsr()
        self._solver = SPDSolver(L[self.free][:, self.free], mode="simplicial", ordering="metis") if len(self.free) else None
        self._R_prev: np.ndarray | None = None

    def reset(self) -> None:
        """Forget the warm start; the next frame starts from ``R = I``."""
        self._R_prev = None

    def constraints(self, V_retargeted_frame: np.ndarray) -> np.ndarray:
        """Positions ``x_c = v_c + B(V_frame) - B(V_R)`` of the driving vertices, (c, 3)."""
        return self.V_T[self.constrained] + (self.binding.positions(V_retargeted_frame) - self._bound_rest)

    def _global(self, R: np.ndarray, x_c: np.ndarray) -> np.ndarray:
        X = np.empty_like(self.V_T)
        X[self.constrained] = x_c
        if self._solver is not None:
            b = 0.5 * self._kernel.rhs(R)[self.free] - self._L_fc @ x_c
            X[self.free] = self._solver.solve(b)
        return X

    def frame(self, V_retargeted_frame: np.ndarray, V_init: np.ndarray | None = None) -> TransferResult:
        """Transfer one retargeted frame onto the target.

        Parameters
        ----------
        V_retargeted_frame : (n, 3) float64
            Frame with ``M_R``'s connectivity (output of
            :class:`transplant.deformation_transfer.DeformationTransfer`).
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
            R = _newton_soa(self._kernel.covariances(V_init), None, 12, 1e-10)
        elif self._R_prev is not None:
            R = self._R_prev
        else:
            R = np.zeros((3, 3, len(self.V_T)))
            R[0, 0] = R[1, 1] = R[2, 2] = 1.0
        limit = self.tolerance * self.diagonal
        X = self._global(R, x_c)
        iterations, converged = 1, False
        while iterations < self.max_iterations:
            R = _newton_soa(self._kernel.covariances(X), R, self.rotation_steps, 1e-10, fallback=False)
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

    ``options`` are passed to :class:`TargetTransfer`.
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
    template : trimesh.Trimesh
        The target as loaded by :func:`transplant.io.load_trimesh`.
    V : (nt, 3) float64
        New vertex positions in the template's vertex order.

    Raises
    ------
    ValueError
        If ``V`` does not match the template's vertex count, or the suffix
        is not supported.
    """
    import trimesh

    path = Path(path)
    V = np.asarray(V, dtype=np.float64)
    if not isinstance(template, trimesh.Trimesh):
        raise ValueError(f"template must be a trimesh.Trimesh (io.load_trimesh), got {type(template).__name__}")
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
    if suffix == ".obj":
        text, extra = trimesh.exchange.obj.export_obj(mesh, return_texture=True, mtl_name=f"{path.stem}.mtl")
        for name, data in extra.items():
            with atomic_path(path.parent / name) as tmp:
                Path(tmp).write_bytes(data)
        with atomic_path(path) as tmp:
            Path(tmp).write_text(text)
    else:
        with atomic_path(path) as tmp:
            mesh.export(tmp, file_type=suffix.lstrip("."))
