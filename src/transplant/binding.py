"""Binding of target vertices to the registered reference mesh (paper Sec. 4.2).

Every target vertex that is the closest target vertex to some vertex of the
registered reference mesh ``M_R`` joins the driving set ``V_C``; each is bound
to its closest point on ``M_R``'s triangles, stored as a triangle index and
barycentric coordinates. The binding is computed once and then evaluated on
every retargeted frame (same connectivity as ``M_R``).

References
----------
Süßmuth, Zollhöfer & Greiner 2010, "Animation Transplantation", Sec. 4.2.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from .io import atomic_path

__all__ = ["Binding", "bind"]


@dataclass(frozen=True)
class Binding:
    """Driving target vertices and their bound points on ``M_R``.

    Attributes
    ----------
    vertices : (c,) int64
        Indices of the driving target vertices ``V_C``, sorted, unique.
    triangles : (c,) int64
        Index of the ``M_R`` triangle holding each bound point.
    barycentric : (c, 3) float64
        Barycentric coordinates of the bound point in its triangle (rows sum to 1).
    corners : (c, 3) int64
        ``F_R[triangles]``: the ``M_R`` vertices of each bound triangle.
    n_reference : int
        Vertex count of ``M_R`` (and of every retargeted frame).
    n_target : int
        Vertex count of the target mesh.
    """

    vertices: np.ndarray
    triangles: np.ndarray
    barycentric: np.ndarray
    corners: np.ndarray
    n_reference: int
    n_target: int

    def __post_init__(self):
        c = len(self.vertices)
        if (
            np.shape(self.vertices) != (c,)
            or np.shape(self.triangles) != (c,)
            or np.shape(self.barycentric) != (c, 3)
            or np.shape(self.corners) != (c, 3)
        ):
            raise ValueError(
                f"inconsistent binding shapes: vertices {np.shape(self.vertices)}, triangles "
                f"{np.shape(self.triangles)}, barycentric {np.shape(self.barycentric)}, corners "
                f"{np.shape(self.corners)}; expected (c,), (c,), (c, 3), (c, 3)"
            )
        if c and (self.vertices.min() < 0 or self.vertices.max() >= self.n_target):
            raise ValueError(f"binding vertices outside [0, {self.n_target}) of the target mesh")
        if c and (self.corners.min() < 0 or self.corners.max() >= self.n_reference):
            raise ValueError(f"binding corners outside [0, {self.n_reference}) of M_R")
        if not np.allclose(np.sum(self.barycentric, axis=1), 1.0, atol=1e-6):
            raise ValueError("binding barycentric coordinates must sum to 1 per row; the file is corrupt or not a binding")

    def __len__(self) -> int:
        return len(self.vertices)

    def positions(self, V_frame: np.ndarray) -> np.ndarray:
        """Bound points on a frame with ``M_R``'s connectivity.

        Parameters
        ----------
        V_frame : (n_reference, 3) float64
            ``M_R`` or a retargeted frame.

        Returns
        -------
        P : (c, 3) float64
            ``sum_k barycentric[:, k] * V_frame[corners[:, k]]``.
        """
        V_frame = np.asarray(V_frame, dtype=np.float64)
        if V_frame.shape != (self.n_reference, 3):
            raise ValueError(
                f"V_frame has shape {V_frame.shape}; the binding was made on M_R with ({self.n_reference}, 3) vertices"
            )
        return np.einsum("ck,cka->ca", self.barycentric, V_frame[self.corners])

    def save(self, path: str | os.PathLike) -> None:
        """Write the binding to an ``.npz`` file atomically."""
        with atomic_path(path, suffix=".npz") as tmp:
            with open(tmp, "wb") as fh:
                np.savez(
                    fh,
                    vertices=self.vertices,
                    triangles=self.triangles,
                    barycentric=self.barycentric,
                    corners=self.corners,
                    n_reference=np.int64(self.n_reference),
                    n_target=np.int64(self.n_target),
                )

    @classmethod
    def load(cls, path: str | os.PathLike) -> "Binding":
        """Read a binding written by :meth:`save`.

        Raises
        ------
        ValueError
            If the file is missing or lacks a binding field.
        """
        if not os.path.isfile(path):
            raise ValueError(f"binding file {path} does not exist; run the binding stage first")
        with np.load(path) as z:
            keys = ("vertices", "triangles", "barycentric", "corners", "n_reference", "n_target")
            missing = [k for k in keys if k not in z.files]
            if missing:
                raise ValueError(f"binding file {path} lacks {missing}; it was not written by Binding.save")
            return cls(
                vertices=z["vertices"].astype(np.int64),
                triangles=z["triangles"].astype(np.int64),
                barycentric=z["barycentric"].astype(np.float64),
                corners=z["corners"].astype(np.int64),
                n_reference=int(z["n_reference"]),
                n_target=int(z["n_target"]),
            )


def bind(V_R: np.ndarray, F_R: np.ndarray, V_T: np.ndarray) -> Binding:
    """Select the driving target vertices and bind them to ``M_R`` (paper Sec. 4.2).

    Parameters
    ----------
    V_R : (n, 3) float64
        Registered reference mesh ``M_R`` (source connectivity, target shape).
    F_R : (m, 3) int64
        Triangles of ``M_R``.
    V_T : (nt, 3) float64
        Target mesh vertices (aligned with ``M_R``).

    Returns
    -------
    Binding
        ``V_C`` = the target vertices nearest to at least one ``M_R`` vertex
        (k-d tree), each with its closest point on ``M_R``'s triangles
        (``igl.point_mesh_squared_distance``, AABB tree).

    Raises
    ------
    ValueError
        On malformed or non-finite input.

    References
    ----------
    Süßmuth, Zollhöfer & Greiner 2010, "Animation Transplantation", Sec. 4.2.
    """
    import igl
    from scipy.spatial import cKDTree

    V_R = np.ascontiguousarray(V_R, dtype=np.float64)
    V_T = np.ascontiguousarray(V_T, dtype=np.float64)
    F_R = np.ascontiguousarray(F_R)
    for name, V in (("V_R", V_R), ("V_T", V_T)):
        if V.ndim != 2 or V.shape[1] != 3 or len(V) == 0:
            raise ValueError(f"{name} must be a non-empty (n, 3) array, got shape {V.shape}")
        if not np.isfinite(V).all():
            raise ValueError(f"{name} has NaN or infinite coordinates")
    if F_R.ndim != 2 or F_R.shape[1] != 3 or len(F_R) == 0 or not np.issubdtype(F_R.dtype, np.integer):
        raise ValueError(f"F_R must be a non-empty (m, 3) integer array, got shape {F_R.shape}")
    if F_R.min() < 0 or F_R.max() >= len(V_R):
        raise ValueError(f"F_R has indices outside [0, {len(V_R)}) of V_R")
    F_R = F_R.astype(np.int64)

    _, nearest = cKDTree(V_T).query(V_R, k=1, workers=-1)
    vertices = np.unique(nearest).astype(np.int64)
    _, tri, closest = igl.point_mesh_squared_distance(V_T[vertices], V_R, F_R)
    tri = np.asarray(tri, dtype=np.int64)
    corners = F_R[tri]
    bary = np.asarray(
        igl.barycentric_coordinates(
            np.ascontiguousarray(closest),
            np.ascontiguousarray(V_R[corners[:, 0]]),
            np.ascontiguousarray(V_R[corners[:, 1]]),
            np.ascontiguousarray(V_R[corners[:, 2]]),
        )
    )
    # the closest point lies in its triangle: clip rounding and renormalise
    bary = np.clip(np.where(np.isfinite(bary), bary, 1.0 / 3.0), 0.0, 1.0)
    bary /= bary.sum(axis=1, keepdims=True)
    return Binding(vertices, tri, bary, corners, n_reference=len(V_R), n_target=len(V_T))
