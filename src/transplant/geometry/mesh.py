"""Mesh operators: cotangent weights and Laplacian, vertex normals, validation, same connectivity.

Thin layers over libigl's operators (``igl.cotmatrix_entries``) so the
kernels that need only weights can take them precomputed.
"""

from __future__ import annotations

import logging

import numpy as np
import scipy.sparse as sp

log = logging.getLogger(__name__)


def bbox_diagonal(V: np.ndarray) -> float:
    """Length of the axis-aligned bounding-box diagonal of ``V`` (n, 3)."""
    V = np.asarray(V)
    return float(np.linalg.norm(V.max(axis=0) - V.min(axis=0)))


def principal_diagonal(V: np.ndarray) -> float:
    """Bounding-box diagonal of ``V`` (n, 3) in the frame of its principal axes.

    Unlike :func:`bbox_diagonal` it does not change when ``V`` is rotated
    (nor translated), and it scales with ``V``; for a shape whose principal
    axes are the coordinate axes both are equal. Length thresholds that must
    not depend on the orientation of the input use it.
    """
    V = np.asarray(V, dtype=np.float64)
    X = V - V.mean(axis=0)
    _, vecs = np.linalg.eigh(X.T @ X)
    P = X @ vecs
    return float(np.linalg.norm(P.max(axis=0) - P.min(axis=0)))


def same_connectivity(V: np.ndarray, F: np.ndarray, V_ref: np.ndarray, F_ref: np.ndarray) -> bool:
    """Whether the mesh ``(V, F)`` is a pose of ``(V_ref, F_ref)``: as many vertices, the same faces.

    Parameters
    ----------
    V, V_ref : (n, 3) float arrays
        Vertex positions (only their counts are compared).
    F, F_ref : (m, 3) int arrays
        Faces, compared entry by entry (same order, same corners).

    Returns
    -------
    bool
        True when a frame of the one can be read as a frame of the other.
    """
    return V.shape == V_ref.shape and F.shape == F_ref.shape and bool(np.array_equal(F, F_ref))


def edges(F: np.ndarray) -> np.ndarray:
    """Unique undirected edges ``(e, 2)`` int64 of a triangle mesh, ``i < j``."""
    F = np.asarray(F, dtype=np.int64)
    E = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    E.sort(axis=1)
    return np.unique(E, axis=0)


def vertex_components(F: np.ndarray, n: int) -> tuple[int, np.ndarray]:
    """Connected components of the vertices of a triangle mesh (vertices joined by a face edge).

    Union-find on the edges, vectorised: each round hooks the root of every
    edge's larger root onto the smaller one, then halves paths until every
    vertex points at its root; no scipy.sparse.csgraph (whose import loads
    scipy's dense and sparse linear algebra).

    Parameters
    ----------
    F : (m, 3) int
        Triangles.
    n : int
        Number of vertices; a vertex in no triangle is a component of its own.

    Returns
    -------
    k : int
        Number of components.
    labels : (n,) int64
        Component of each vertex, ``0 .. k-1`` in the order of each
        component's lowest vertex index (the labels of
        ``scipy.sparse.csgraph.connected_components``).

    Examples
    --------
    >>> vertex_components(np.array([[0, 1, 2], [3, 4, 5], [2, 6, 1]]), 8)
    (3, array([0, 0, 0, 1, 1, 1, 0, 2]))
    """
    F = np.asarray(F, dtype=np.int64).reshape(-1, 3)
    a = F.ravel()
    b = F[:, [1, 2, 0]].ravel()
    root = np.arange(int(n), dtype=np.int64)
    while True:
        ra, rb = root[a], root[b]
        differ = ra != rb
        if not differ.any():
            break
        # hook: every root seen across an edge points at the smallest root it meets
        np.minimum.at(root, np.maximum(ra, rb)[differ], np.minimum(ra, rb)[differ])
        while True:  # compress until root[v] is a root for every v
            up = root[root]
            if np.array_equal(up, root):
                break
            root = up
    _, labels = np.unique(root, return_inverse=True)
    return int(labels.max(initial=-1) + 1), labels.astype(np.int64)


def boundary_vertices(F: np.ndarray, n: int) -> np.ndarray:
    """(n,) bool mask of the vertices on an edge that only one face uses."""
    F = np.asarray(F, dtype=np.int64)
    E = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    E.sort(axis=1)
    Eu, cnt = np.unique(E, axis=0, return_counts=True)
    mask = np.zeros(int(n), dtype=bool)
    mask[Eu[cnt == 1].ravel()] = True
    return mask


def cotangent_weights(V: np.ndarray, F: np.ndarray, *, clamp: tuple[float, float] = (0.0, 1e3)) -> sp.csr_matrix:
    """Symmetric cotangent edge weights w_ij = (cot a_ij + cot b_ij) / 2.

    Negative weights (obtuse opposite angles) and huge weights (degenerate
    triangles) make the ARAP system indefinite or ill-conditioned, so weights
    are clamped to ``clamp`` after being scaled relative to their mean.

    Parameters
    ----------
    V : (n, 3) float64
    F : (m, 3) int64
    clamp : (float, float)
        Bounds, in units of the mean positive weight, applied to every w_ij.

    Returns
    -------
    W : (n, n) scipy.sparse.csr_matrix
        Symmetric, zero diagonal, non-negative.

    References
    ----------
    Sorkine & Alexa 2007, "As-rigid-as-possible surface modeling", Sec. 3.
    """
    import igl

    V = np.ascontiguousarray(V, dtype=np.float64)
    F = np.ascontiguousarray(F, dtype=np.int64)
    C = np.asarray(igl.cotmatrix_entries(V, F))  # (m, 3): half-cotangents for edges [1,2],[2,0],[0,1]
    C = np.where(np.isfinite(C), C, 0.0)
    I = np.concatenate([F[:, 1], F[:, 2], F[:, 0]])
    J = np.concatenate([F[:, 2], F[:, 0], F[:, 1]])
    w = np.concatenate([C[:, 0], C[:, 1], C[:, 2]])
    n = len(V)
    W = sp.coo_matrix((w, (I, J)), shape=(n, n)).tocsr()
    W = W + W.T
    pos = W.data[W.data > 0]
    scale = float(pos.mean()) if len(pos) else 1.0
    W.data = np.clip(W.data, clamp[0] * scale, clamp[1] * scale)
    # an edge with clamped-to-zero weight still couples its vertices a little,
    # so the Laplacian of a connected mesh stays connected
    W.data = np.maximum(W.data, 1e-6 * scale)
    W.eliminate_zeros()
    return W.tocsr()


def laplacian(W: sp.spmatrix) -> sp.csc_matrix:
    """Graph Laplacian ``L = diag(W 1) - W`` (positive semi-definite) from edge weights."""
    W = sp.csr_matrix(W)
    d = np.asarray(W.sum(axis=1)).ravel()
    return (sp.diags(d) - W).tocsc()


def vertex_normals(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals (n, 3); zero rows for vertices in no face.

    Each face adds its cross product (twice its area times its unit normal)
    to its three corners; compiled, one pass over the faces. The kernel
    (:mod:`transplant.geometry._mesh_kernels`) is imported here, so that the
    module's other operators do not load numba.
    """
    from ._mesh_kernels import vertex_normals_kernel

    V = np.ascontiguousarray(V, dtype=np.float64)
    F = np.ascontiguousarray(F, dtype=np.int64)
    N = np.zeros_like(V)
    vertex_normals_kernel(V, F, N)
    return N


def validate_mesh(V: np.ndarray, F: np.ndarray, name: str = "mesh") -> None:
    """Check a mesh is usable as a deformation template.

    Raises
    ------
    ValueError
        NaN/infinite coordinates, face indices out of range, isolated
        vertices, or degenerate (zero-area) faces making up more than 1% of
        the faces. The message names ``name`` and the fix.
    """
    V = np.asarray(V)
    F = np.asarray(F)
    if V.ndim != 2 or V.shape[1] != 3 or len(V) == 0:
        raise ValueError(f"{name}: vertices must be a non-empty (n, 3) array, got shape {V.shape}")
    if F.ndim != 2 or F.shape[1] != 3 or len(F) == 0:
        raise ValueError(f"{name}: faces must be a non-empty (m, 3) triangle array, got shape {F.shape}")
    if not np.isfinite(V).all():
        raise ValueError(f"{name}: {int((~np.isfinite(V)).any(axis=1).sum())} vertices have NaN or infinite coordinates")
    if F.min() < 0 or F.max() >= len(V):
        raise ValueError(f"{name}: face indices out of range [0, {len(V)})")
    used = np.zeros(len(V), dtype=bool)
    used[F.ravel()] = True
    if not used.all():
        raise ValueError(
            f"{name}: {int((~used).sum())} of {len(V)} vertices are isolated (in no triangle); remove them "
            "(trimesh remove_unreferenced_vertices or pymeshlab meshing_remove_unreferenced_vertices) before use"
        )
    area2 = np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)
    tiny = area2 <= 1e-12 * max(bbox_diagonal(V), 1e-300) ** 2
    if tiny.mean() > 0.01:
        raise ValueError(
            f"{name}: {int(tiny.sum())} of {len(F)} triangles are degenerate (zero area); "
            "remesh it (pymeshlab meshing_isotropic_explicit_remeshing) before use"
        )


def _warn(message: str, collected: list | None) -> None:
    """Log ``message`` as a warning and append it to ``collected`` when given."""
    log.warning("%s", message)
    if collected is not None:
        collected.append(message)


def check_target_mesh(
    V: np.ndarray,
    F: np.ndarray,
    source: str = "target",
    *,
    min_component: int = 10,
    seams: str = "error",
    warnings: list | None = None,
) -> int:
    """Check a target mesh before it is fitted, registered and transplanted.

    Beyond :func:`validate_mesh` (shapes, NaN, index range, isolated
    vertices, degenerate faces) this finds what otherwise surfaces late and
    under another name: vertices at exactly the same position (a mesh split
    along its seams, or a triangle soup with one vertex per face corner, whose
    HRBF fit and deformation gradients see no connectivity), and debris
    components too small for any correspondence to drive.

    Parameters
    ----------
    V : (n, 3) float64
    F : (m, 3) int64
    source : str
        Name of the file, used in every message.
    min_component : int
        Components with fewer vertices are debris (an error); larger extra
        components are reported with a warning on the ``transplant.geometry.mesh``
        logger, since each must overlap the registered reference mesh.
    seams : {'error', 'warn'}
        What a mesh split along seams (some vertices at the same position,
        as a textured OBJ's UV seams give) is: an error, or a warning on the
        ``transplant.geometry.mesh`` logger (the transfer then moves the two sides of
        a seam independently, and they can part slightly). A triangle soup
        is always an error.
    warnings : list, optional
        Every warning is also appended here as a string (e.g. for a report).

    Returns
    -------
    int
        The number of connected components.

    Raises
    ------
    ValueError
        Naming ``source``, the count and the fix.

    Examples
    --------
    >>> V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]])
    >>> check_target_mesh(V, np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]]))
    1
    """
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F)
    validate_mesh(V, F, f"target {source}")
    _, inverse, count = np.unique(V, axis=0, return_inverse=True, return_counts=True)
    dup = int((count[inverse.ravel()] > 1).sum())
    if dup:
        if dup == len(V) and len(V) == 3 * len(F):
            raise ValueError(
                f"target {source} is a triangle soup: each of its {len(F)} triangles has its own 3 vertices, "
                "so no two triangles share an edge; weld it (trimesh merge_vertices, or pymeshlab "
                "meshing_merge_close_vertices) before using it as a target"
            )
        message = (
            f"target {source}: {dup} of {len(V)} vertices share their position with another vertex "
            "(the mesh is split along seams); weld them (trimesh merge_vertices, or pymeshlab "
            "meshing_merge_close_vertices) so the surface is connected"
        )
        if seams == "error":
            raise ValueError(message)
        if seams != "warn":
            raise ValueError(f"seams must be 'error' or 'warn', got {seams!r}")
        _warn(f"{message}; the two sides of a seam are moved independently and can part slightly", warnings)
    n = len(V)
    F = F.astype(np.int64)
    k, label = vertex_components(F, n)
    if k > 1:
        sizes = np.bincount(label)
        small = int((sizes < min_component).sum())
        if small:
            raise ValueError(
                f"target {source}: {small} of its {k} connected components have fewer than "
                f"{min_component} vertices (debris no correspondence can drive); remove them "
                "(pymeshlab meshing_remove_connected_component_by_face_number) or keep the largest "
                "component (transplant.tracking.template.largest_component)"
            )
        listed = ", ".join(str(int(c)) for c in np.sort(sizes)[::-1][:6]) + (", ..." if k > 6 else "")
        _warn(
            f"target {source} has {k} connected components ({listed} vertices); each must overlap the "
            "registered reference mesh, or transplanting fails at its first frame",
            warnings,
        )
    return int(k)


def barycentric(P: np.ndarray, A: np.ndarray, B: np.ndarray, C: np.ndarray) -> np.ndarray:
    """Barycentric coordinates (n, 3) of points ``P`` in triangles ``(A, B, C)``, all (n, 3).

    Points off the plane are treated by their orthogonal projection; the
    coordinates are clipped to the triangle and renormalised.
    """
    v0, v1, v2 = B - A, C - A, P - A
    d00 = np.einsum("ij,ij->i", v0, v0)
    d01 = np.einsum("ij,ij->i", v0, v1)
    d11 = np.einsum("ij,ij->i", v1, v1)
    d20 = np.einsum("ij,ij->i", v2, v0)
    d21 = np.einsum("ij,ij->i", v2, v1)
    den = d00 * d11 - d01 * d01
    den = np.where(np.abs(den) > 0, den, 1.0)
    v = (d11 * d20 - d01 * d21) / den
    w = (d00 * d21 - d01 * d20) / den
    W = np.clip(np.column_stack([1.0 - v - w, v, w]), 0.0, None)
    return W / W.sum(axis=1, keepdims=True)
