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
target's size (its bounding-box diagonal in its principal frame,
:func:`transplant.mesh.principal_diagonal`, which does not change when the
target is turned), or after ``max_iterations`` global steps. Every step of
the iteration commutes with similarities of the target and of ``V_R``
(cotangent weights are scale-free, rotations are fitted from covariances
that conjugate, the stopping test is relative), so a target in other units
or another placement gives the same animation mapped by that similarity.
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

from .arap import ARAPKernel, _newton_soa, fit_rotations, rotations_newton  # noqa: F401 (re-exported)
from .binding import Binding
from .settings import TransplantSettings, takes_settings
from .solve import SPDSolver
from .io import TEXT_DIGITS, PlyMesh, atomic_path, ply_bytes
from .mesh import cotangent_weights, laplacian, principal_diagonal, vertex_components

__all__ = ["TargetTransfer", "TransferResult", "transfer_animation", "write_like"]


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
        ``tolerance * principal_diagonal(V_T)`` (a fraction of the target's
        size, independent of its orientation).
    rotation_steps : int
        Newton steps per local step, warm-started from the previous
        rotations (:func:`rotations_newton`). The local step then increases
        rather than maximises the rotation fit, which leaves the fixed points
        of the flip-flop iteration (exact ARAP solutions) unchanged.
    settings : transplant.settings.TransplantSettings, optional
        The stage's settings object: it gives every option above that is
        not passed as a keyword (:func:`transplant.settings.takes_settings`).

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

    @takes_settings(TransplantSettings)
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
        self.diagonal = principal_diagonal(V_T)

        constrained = np.zeros(nt, dtype=bool)
        constrained[binding.vertices] = True
        k, labels = vertex_components(F_T, nt)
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
        self._kernel = ARAPKernel(V_T, W)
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
    template : trimesh.Trimesh or transplant.io.PlyMesh
        The target as loaded by :func:`transplant.io.load_trimesh`, or, for
        ``.ply`` output, by :func:`transplant.io.read_ply_mesh` (the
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
