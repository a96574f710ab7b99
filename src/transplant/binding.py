"""Binding of target vertices to the registered reference mesh (paper Sec. 4.2).

Every target vertex that is the closest target vertex to some vertex of the
registered reference mesh ``M_R`` is a candidate for the driving set ``V_C``;
each is bound to its closest point on ``M_R``'s triangles, stored as a
triangle index and barycentric coordinates. The binding is computed once and
then evaluated on every retargeted frame (same connectivity as ``M_R``).

**Only where the shapes correspond.** The paper assumes that the target and
``M_R`` "represent the same geometry". Where they do not (a part of the
target the source lacks, such as a trunk; a registration that left an arm
glued to the torso), the closest point lies on a part the vertex does not
belong to, and binding it makes the target tear along with that part. When
the target's faces are given, a candidate therefore joins ``V_C`` only if

1. *distance*: its closest point is within ``max_distance`` local feature
   sizes, the radius of the largest empty ball that touches the target at the
   vertex from inside (shrinking-ball medial radius: half the thickness of a
   limb, or the radius of curvature), at least the vertex's mean edge length;
2. *normals*: the target's vertex normal and ``M_R``'s interpolated normal
   at the closest point differ by at most ``max_angle``;
3. *neighbourhood*: at least ``min_consistent`` of its mesh neighbours pass
   1 and 2 and bind nearby: their closest points are within ``max_jump``
   times (their distance on the target plus the local edge length of
   ``M_R``) of its own, and within a few edge rings of it on ``M_R``
   (geodesically close, not only across a gap between touching parts).

The other target vertices are free: the transfer
(:class:`transplant.transfer.TargetTransfer`) places them by the locally
rigid (ARAP) solve that the paper's Sec. 4.2 uses for all vertices outside
``V_C``, so an unmatched part follows its attachment rigidly instead of a
part it does not belong to. Without the target's faces the paper's rule is
applied unchanged.

References
----------
Süßmuth, Zollhöfer & Greiner 2010, "Animation Transplantation", Sec. 4.2.
Amenta, Choi & Kolluri 2001, "The power crust, unions of balls, and the
medial axis transform", Comput. Geom. 19 (local feature size, medial balls).
Ma, Bae & Kwon 2012, "3D medial axis point approximation using nearest
neighbors and the normal field", Visual Computer 28 (shrinking balls).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from .io import atomic_path

__all__ = ["Binding", "CorrespondenceTests", "bind", "correspondence_tests", "medial_radius"]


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


def medial_radius(V: np.ndarray, N: np.ndarray, exclude: np.ndarray | float = 0.0, *, max_iterations: int = 50) -> np.ndarray:
    """Radius of the largest empty inner ball touching each vertex (shrinking-ball algorithm).

    Parameters
    ----------
    V : (n, 3) float64
        Surface points (mesh vertices).
    N : (n, 3) float64
        Their outward unit normals.
    exclude : (n,) float64 or float
        Points closer than this to a vertex do not shrink its ball. A
        normal off by ``e`` radians lets a neighbour at distance ``h`` shrink
        the ball of a sphere of radius ``R`` to about ``R / (1 + R e / h)``;
        :func:`correspondence_tests` excludes two mean edge lengths.
    max_iterations : int
        Shrinking steps (a vertex typically needs fewer than ten).

    Returns
    -------
    r : (n,) float64
        Radius of the ball with centre ``v - r n`` that holds no other point;
        at most the bounding-box diagonal. It is the local feature size of a
        closed surface sampled densely enough: half the thickness of a thin
        part, the radius of curvature on a convex cap.

    Notes
    -----
    A ball of radius ``r`` at ``v - r n`` holds a point ``u`` iff
    ``|u - v|^2 < 2 r (v - u) . n``; the ball through ``u`` has radius
    ``|u - v|^2 / (2 (v - u) . n)``. Starting from the diagonal, each step
    shrinks every ball to pass through the nearest point to its centre,
    until none is inside (Ma et al. 2012).
    """
    from scipy.spatial import cKDTree

    V = np.ascontiguousarray(V, dtype=np.float64)
    N = np.ascontiguousarray(N, dtype=np.float64)
    diag = float(np.linalg.norm(V.max(axis=0) - V.min(axis=0)))
    r = np.full(len(V), diag)
    tree = cKDTree(V)
    excl = np.broadcast_to(np.asarray(exclude, dtype=np.float64), (len(V),))
    active = np.flatnonzero(np.linalg.norm(N, axis=1) > 0)
    k = min(8, len(V))
    for _ in range(int(max_iterations)):
        if not len(active):
            break
        d, J = tree.query(V[active] - r[active, None] * N[active], k=k, workers=-1)
        d, J = d.reshape(len(active), k), J.reshape(len(active), k)
        # the nearest of the k points to the centre that is not excluded
        far = np.linalg.norm(V[J] - V[active, None, :], axis=2) >= np.maximum(excl[active, None], 1e-300)
        first = np.argmax(far, axis=1)
        rows = np.arange(len(active))
        d, j = np.where(far.any(axis=1), d[rows, first], np.inf), J[rows, first]
        inside = d < r[active] * (1.0 - 1e-9)
        a, u = active[inside], V[j[inside]]
        depth = 2.0 * np.einsum("ij,ij->i", V[a] - u, N[a])
        r_new = np.einsum("ij,ij->i", u - V[a], u - V[a]) / np.maximum(depth, 1e-300)
        r[a] = np.minimum(r[a], r_new)
        active = a
    return r


def _hops(F: np.ndarray, n: int, k: int):
    """Boolean sparse (n, n): vertices at most ``k`` edges apart on the mesh ``F``."""
    import scipy.sparse as sp

    from .mesh import edges

    E = edges(F)
    A = sp.coo_matrix((np.ones(2 * len(E), dtype=bool), (np.r_[E[:, 0], E[:, 1]], np.r_[E[:, 1], E[:, 0]])), shape=(n, n))
    A = (A + sp.identity(n, dtype=bool, format="csr")).tocsr()
    R = A
    for _ in range(k - 1):
        R = (R @ A).astype(bool)
    return R.tocsr()


def _closest(V_R: np.ndarray, F_R: np.ndarray, X: np.ndarray):
    """Closest points of ``X`` on ``(V_R, F_R)``: distance, triangle, barycentric coordinates (clipped, renormalised)."""
    import igl

    d2, tri, closest = igl.point_mesh_squared_distance(np.ascontiguousarray(X), V_R, F_R)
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
    return np.sqrt(np.maximum(np.asarray(d2), 0.0)), tri, bary, np.asarray(closest)


class CorrespondenceTests(NamedTuple):
    """The binding rule's tests for every target vertex (:func:`correspondence_tests`).

    Attributes
    ----------
    distance, triangles : (nt,) float64, (nt,) int64
        Distance to the closest point on ``M_R`` and its triangle.
    barycentric : (nt, 3) float64
    feature_size : (nt,) float64
        Local feature size used by the distance test.
    near, normal, consistent : (nt,) bool
        Passing the distance, normal and neighbourhood tests.
    """

    distance: np.ndarray
    triangles: np.ndarray
    barycentric: np.ndarray
    feature_size: np.ndarray
    near: np.ndarray
    normal: np.ndarray
    consistent: np.ndarray

    @property
    def passed(self) -> np.ndarray:
        """(nt,) bool: all three tests."""
        return self.near & self.normal & self.consistent


def correspondence_tests(
    V_R: np.ndarray,
    F_R: np.ndarray,
    V_T: np.ndarray,
    F_T: np.ndarray,
    *,
    max_distance: float = 0.5,
    max_angle: float = 60.0,
    max_jump: float = 3.0,
    min_consistent: float = 0.5,
    rings: int = 3,
) -> CorrespondenceTests:
    """Which target vertices correspond to the part of ``M_R`` they are closest to (module docstring).

    Parameters
    ----------
    V_R : (n, 3) float64
    F_R : (m, 3) int64
        ``M_R``.
    V_T : (nt, 3) float64
    F_T : (mt, 3) int64
        The target mesh, outward oriented.
    max_distance : float
        Largest distance to ``M_R`` in local feature sizes (:func:`medial_radius`,
        at least the vertex's mean edge length).
    max_angle : float
        Largest angle (degrees) between the target's normal and ``M_R``'s at
        the closest point.
    max_jump : float
        Neighbours' closest points must lie within ``max_jump`` times (their
        distance on the target + the mean edge length of ``M_R``'s triangle).
    min_consistent : float
        Fraction of a vertex's neighbours that must pass the distance and
        normal tests and bind nearby.
    rings : int
        Neighbours' closest triangles must be at most this many edge rings
        apart on ``M_R`` (not checked for neighbours farther apart than
        ``rings - 1`` edge lengths of ``M_R``).

    Returns
    -------
    CorrespondenceTests
    """
    from .mesh import edges, vertex_normals

    nt = len(V_T)
    dist, tri, bary, _ = _closest(V_R, F_R, V_T)
    NT = vertex_normals(V_T, F_T)
    NR = vertex_normals(V_R, F_R)
    corners = F_R[tri]
    nR = np.einsum("ck,cka->ca", bary, NR[corners])
    nR /= np.maximum(np.linalg.norm(nR, axis=1, keepdims=True), 1e-300)
    E = edges(F_T)
    elen = np.linalg.norm(V_T[E[:, 0]] - V_T[E[:, 1]], axis=1)
    deg = np.bincount(E.ravel(), minlength=nt).astype(np.float64)
    h_T = np.bincount(E.ravel(), weights=np.repeat(elen, 2), minlength=nt) / np.maximum(deg, 1.0)
    lfs = np.maximum(medial_radius(V_T, NT, 2.0 * h_T), h_T)
    near = dist <= max_distance * lfs
    normal = np.einsum("ij,ij->i", NT, nR) >= np.cos(np.radians(max_angle))
    # neighbourhood: both directions of every target edge
    a = np.concatenate([E[:, 0], E[:, 1]])
    b = np.concatenate([E[:, 1], E[:, 0]])
    gap = np.concatenate([elen, elen])
    tri_e = V_R[F_R]
    h_R = np.mean(np.linalg.norm(tri_e - np.roll(tri_e, 1, axis=1), axis=2), axis=1)[tri]  # (nt,)
    P = np.einsum("ck,cka->ca", bary, V_R[corners])
    jump = np.linalg.norm(P[a] - P[b], axis=1) <= max_jump * (gap + h_R[a])
    R = _hops(F_R, len(V_R), int(rings))
    ca, cb = corners[a], corners[b]
    close = np.zeros(len(a), dtype=bool)
    for i in range(3):
        for j in range(3):
            close |= np.asarray(R[ca[:, i], cb[:, j]]).ravel()
    close |= gap > (int(rings) - 1) * h_R[a]
    agree = near[b] & normal[b] & jump & close
    frac = np.bincount(a, weights=agree.astype(np.float64), minlength=nt) / np.maximum(deg, 1.0)
    consistent = frac >= min_consistent
    return CorrespondenceTests(dist, tri, bary, lfs, near, normal, consistent)


def bind(
    V_R: np.ndarray,
    F_R: np.ndarray,
    V_T: np.ndarray,
    F_T: np.ndarray | None = None,
    *,
    max_distance: float = 0.5,
    max_angle: float = 60.0,
    max_jump: float = 3.0,
    min_consistent: float = 0.5,
) -> Binding:
    """Select the driving target vertices and bind them to ``M_R`` (paper Sec. 4.2).

    Parameters
    ----------
    V_R : (n, 3) float64
        Registered reference mesh ``M_R`` (source connectivity, target shape).
    F_R : (m, 3) int64
        Triangles of ``M_R``.
    V_T : (nt, 3) float64
        Target mesh vertices (aligned with ``M_R``).
    F_T : (mt, 3) int64, optional
        Target triangles. When given, a candidate binds only where the shapes
        correspond (:func:`correspondence_tests`, module docstring);
        without them, every candidate binds (the paper's rule).
    max_distance, max_angle, max_jump, min_consistent : float
        The tests' thresholds (see :func:`correspondence_tests`).

    Returns
    -------
    Binding
        ``V_C`` = the target vertices nearest to at least one ``M_R`` vertex
        (k-d tree) that pass the tests, each with its closest point on
        ``M_R``'s triangles (``igl.point_mesh_squared_distance``, AABB tree).

    Raises
    ------
    ValueError
        On malformed or non-finite input, or when no candidate passes the
        tests (the target and ``M_R`` do not correspond anywhere).

    References
    ----------
    Süßmuth, Zollhöfer & Greiner 2010, "Animation Transplantation", Sec. 4.2.
    """
    from scipy.spatial import cKDTree

    V_R = np.ascontiguousarray(V_R, dtype=np.float64)
    V_T = np.ascontiguousarray(V_T, dtype=np.float64)
    F_R = _faces(F_R, len(V_R), "F_R", "V_R")
    for name, V in (("V_R", V_R), ("V_T", V_T)):
        if V.ndim != 2 or V.shape[1] != 3 or len(V) == 0:
            raise ValueError(f"{name} must be a non-empty (n, 3) array, got shape {V.shape}")
        if not np.isfinite(V).all():
            raise ValueError(f"{name} has NaN or infinite coordinates")

    _, nearest = cKDTree(V_T).query(V_R, k=1, workers=-1)
    vertices = np.unique(nearest).astype(np.int64)
    if F_T is None:
        _, tri, bary, _ = _closest(V_R, F_R, V_T[vertices])
    else:
        F_T = _faces(F_T, len(V_T), "F_T", "V_T")
        tests = correspondence_tests(
            V_R, F_R, V_T, F_T, max_distance=max_distance, max_angle=max_angle, max_jump=max_jump, min_consistent=min_consistent
        )
        keep = tests.passed[vertices]
        if not keep.any():
            raise ValueError(
                f"none of the {len(vertices)} candidate target vertices passes the binding tests (distance within "
                f"max_distance={max_distance} feature sizes, normals within max_angle={max_angle} deg, consistent "
                "neighbours): the target and the registered reference do not correspond; check the registration"
            )
        vertices = vertices[keep]
        tri, bary = tests.triangles[vertices], tests.barycentric[vertices]
    return Binding(vertices, tri, bary, F_R[tri], n_reference=len(V_R), n_target=len(V_T))


def _faces(F: np.ndarray, n: int, name: str, vname: str) -> np.ndarray:
    """Validated (m, 3) int64 faces into ``n`` vertices."""
    F = np.ascontiguousarray(F)
    if F.ndim != 2 or F.shape[1] != 3 or len(F) == 0 or not np.issubdtype(F.dtype, np.integer):
        raise ValueError(f"{name} must be a non-empty (m, 3) integer array, got shape {F.shape}")
    if F.min() < 0 or F.max() >= n:
        raise ValueError(f"{name} has indices outside [0, {n}) of {vname}")
    return F.astype(np.int64)
