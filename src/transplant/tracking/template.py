"""Template mesh from the first range scan: reconstruct, trim, remesh.

The tracker of Süßmuth, Zollhöfer & Greiner (2010, Sec. 2) deforms one
template mesh through all frames. The paper computes it "directly from the
first input frame using standard surface reconstruction techniques" and
removes marching-cubes artifacts "by uniformly re-meshing the template mesh".
:func:`build_template` does exactly that with pymeshlab:

1. screened Poisson reconstruction (Kazhdan & Hoppe 2013) from points and
   normals;
2. trimming: Poisson closes every hole of a partial scan with invented
   surface, so faces farther than ``trim_spacings`` mean point spacings from
   the nearest scan point are removed;
3. the largest connected component is kept;
4. isotropic explicit remeshing (Hoppe et al. 1993; Botsch & Kobbelt 2004)
   to a uniform edge length;
5. cleaning (duplicate/degenerate faces, non-manifold edges, unreferenced
   vertices) and validation with :func:`transplant.geometry.mesh.validate_mesh`.

References
----------
Süßmuth, Zollhöfer & Greiner 2010, "Animation Transplantation", CAVW 21, Sec. 2.
Kazhdan & Hoppe 2013, "Screened Poisson surface reconstruction", ACM TOG 32(3).
Botsch & Kobbelt 2004, "A remeshing approach to multiresolution modeling", SGP.
"""

from __future__ import annotations

import os

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from ..io.meshio import Mesh, read_mesh
from ..geometry.mesh import validate_mesh, vertex_normals
from ..geometry.pointcloud import as_points, mean_spacing, outward_score
from ..settings import TemplateSettings, takes_settings

_MIN_POINTS = 100  # fewer scan points cannot carry a remeshed template

__all__ = ["build_template", "load_template", "trim_to_points", "largest_component", "edge_length_for"]


def edge_length_for(area: float, target_vertices: int) -> float:
    """Edge length of a uniform triangulation of ``area`` with ``target_vertices``.

    A closed equilateral triangulation has about ``2 n`` faces of area
    ``sqrt(3)/4 h^2``, hence ``h = sqrt(2 area / (sqrt(3) n))``.

    Examples
    --------
    >>> round(edge_length_for(4 * np.pi, 1000), 4)
    0.1205
    """
    if not (area > 0 and np.isfinite(area)):
        raise ValueError(f"surface area must be positive and finite, got {area}")
    if target_vertices < 4:
        raise ValueError(f"target_vertices must be >= 4, got {target_vertices}")
    return float(np.sqrt(2.0 * area / (np.sqrt(3.0) * target_vertices)))


def largest_component(V: np.ndarray, F: np.ndarray) -> Mesh:
    """Faces of the largest (by face count) vertex-connected component, compacted.

    Parameters
    ----------
    V : (n, 3) float64
    F : (m, 3) int64

    Returns
    -------
    Mesh
        Only the vertices referenced by the kept faces, in their original order.
    """
    F = np.asarray(F, dtype=np.int64)
    n = len(V)
    I = np.concatenate([F[:, 0], F[:, 1], F[:, 2]])
    J = np.concatenate([F[:, 1], F[:, 2], F[:, 0]])
    G = sp.coo_matrix((np.ones(len(I)), (I, J)), shape=(n, n))
    _, label = connected_components(G, directed=False)
    face_label = label[F[:, 0]]
    keep = face_label == np.argmax(np.bincount(face_label))
    return _compact(V, F[keep])


def _compact(V: np.ndarray, F: np.ndarray) -> Mesh:
    used = np.zeros(len(V), dtype=bool)
    used[F.ravel()] = True
    remap = np.cumsum(used) - 1
    return Mesh(np.ascontiguousarray(V[used], dtype=np.float64), remap[F].astype(np.int64))


def trim_to_points(V: np.ndarray, F: np.ndarray, points: np.ndarray, max_distance: float) -> Mesh:
    """Remove faces whose centroid or any corner is farther than ``max_distance`` from ``points``.

    Parameters
    ----------
    V : (n, 3) float64
    F : (m, 3) int64
    points : (p, 3) float64
        The scan the surface was reconstructed from.
    max_distance : float
        Trimming radius (e.g. 3 mean point spacings).

    Returns
    -------
    Mesh
        The kept faces and their vertices (unreferenced vertices removed).
    """
    tree = cKDTree(points)
    dv, _ = tree.query(V, workers=-1)
    dc, _ = tree.query(V[F].mean(axis=1), workers=-1)
    keep = (dc <= max_distance) & (dv[F].max(axis=1) <= max_distance)
    return _compact(V, np.asarray(F)[keep])


def _meshset(V: np.ndarray, F: np.ndarray | None = None, normals: np.ndarray | None = None):
    import pymeshlab

    ms = pymeshlab.MeshSet()
    if F is None:
        ms.add_mesh(pymeshlab.Mesh(vertex_matrix=V, v_normals_matrix=normals))
    else:
        ms.add_mesh(pymeshlab.Mesh(vertex_matrix=V, face_matrix=F.astype(np.int32)))
    return ms


def _get(ms) -> Mesh:
    m = ms.current_mesh()
    return Mesh(np.asarray(m.vertex_matrix(), dtype=np.float64), np.asarray(m.face_matrix(), dtype=np.int64))


def _remesh(V: np.ndarray, F: np.ndarray, edge_length: float, iterations: int) -> Mesh:
    import pymeshlab

    ms = _meshset(V, F)
    ms.meshing_isotropic_explicit_remeshing(
        iterations=iterations,
        targetlen=pymeshlab.PureValue(edge_length),
        maxsurfdist=pymeshlab.PureValue(edge_length),
        featuredeg=60.0,
    )
    _clean(ms)
    return _drop_slivers(_get(ms))


def _drop_slivers(mesh: Mesh, rel_area: float = 1e-3) -> Mesh:
    """Remove needle triangles (area below ``rel_area`` x the median) and the vertices left unreferenced.

    Remeshing a trimmed (open) surface can leave a boundary vertex on a single
    sliver triangle; its cotangent weights and deformation gradient are
    meaningless, so such triangles go, and the largest component is kept.
    """
    V, F = mesh
    a = 0.5 * np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)
    keep = a > rel_area * np.median(a)
    if keep.all():
        return mesh
    return largest_component(V, F[keep])


def _clean(ms) -> None:
    ms.meshing_remove_duplicate_faces()
    ms.meshing_remove_null_faces()
    ms.meshing_repair_non_manifold_edges()
    ms.meshing_remove_unreferenced_vertices()


def _area(V: np.ndarray, F: np.ndarray) -> float:
    return float(0.5 * np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1).sum())


@takes_settings(TemplateSettings)
def build_template(
    points: np.ndarray,
    normals: np.ndarray,
    *,
    name: str = "template",
    settings: TemplateSettings | None = None,
) -> Mesh:
    """Template mesh from one scan (paper Sec. 2, first paragraph).

    Parameters
    ----------
    points : (p, 3) float64
        Scan points of the first frame.
    normals : (p, 3) float64
        Their normals (oriented outward; need not be unit length).
    name : str
        Name used in error messages (e.g. the scan's path).
    settings : transplant.settings.TemplateSettings, optional
        Every option of the reconstruction (default ``TemplateSettings()``),
        its fields:

        edge_length : float, optional
            Target edge length of the uniform remeshing as a fraction of the
            scan's bounding-box diagonal (so the template does not depend on the
            scan's unit).
        target_vertices : int
            Used when ``edge_length`` is None: approximate vertex count of the
            result. The edge length is derived from the trimmed surface area and
            corrected once from the count the first remeshing gives.
        poisson_depth : int
            Octree depth of the screened Poisson reconstruction (``>= 1``).
        trim_spacings : float
            Faces farther than ``trim_spacings * mean point spacing`` from every
            scan point are invented by Poisson over holes and removed (``> 0``).
        remesh_iterations : int
            Iterations of the isotropic remeshing (``>= 1``).

    Returns
    -------
    Mesh
        ``V`` (n, 3) float64, ``F`` (m, 3) int64: one connected, cleaned,
        validated component.

    Raises
    ------
    ValueError
        Bad shapes or parameters (the message names the value), or fewer
        than 100 points.
    RuntimeError
        When reconstruction or trimming leaves no surface, or the surface is
        inside out (normals that point into the body).

    References
    ----------
    Süßmuth, Zollhöfer & Greiner 2010, Sec. 2; Kazhdan & Hoppe 2013.
    """
    P, N = _scan_input(points, normals, name)
    edge_length = settings.edge_length
    if edge_length is not None and not (np.isfinite(edge_length) and edge_length > 0):
        raise ValueError(f"edge_length must be a positive number, got {edge_length}")
    poisson_depth, trim_spacings, remesh_iterations = settings.poisson_depth, settings.trim_spacings, settings.remesh_iterations

    # Poisson and the remesher run on the scan normalised to unit diagonal
    # about its box centre: their internal tolerances are absolute, and the
    # template must not depend on the scan's unit or placement (a scan in
    # millimetres gives the template in metres times 1000)
    lo, hi = P.min(axis=0), P.max(axis=0)
    centre, diag = 0.5 * (lo + hi), float(np.linalg.norm(hi - lo))
    if not diag > 0:
        raise ValueError(f"{name}: all {len(P)} scan points coincide; the scan has no extent")
    P = (P - centre) / diag
    spacing = mean_spacing(P)
    ms = _meshset(P, normals=N)
    # one thread: the OpenMP build busy-waits and slows down badly on a loaded machine
    ms.generate_surface_reconstruction_screened_poisson(depth=int(poisson_depth), preclean=True, threads=1)
    V, F = _get(ms)
    if len(F) == 0:
        raise RuntimeError(f"{name}: screened Poisson reconstruction produced no surface from {len(P)} points")
    V, F = trim_to_points(V, F, P, trim_spacings * spacing)
    if len(F) == 0:
        raise RuntimeError(
            f"{name}: trimming at {trim_spacings} spacings removed the whole Poisson surface; "
            "increase trim_spacings or poisson_depth"
        )
    V, F = largest_component(V, F)

    V, F = _remesh(V, F, _remesh_length(V, F, settings), int(remesh_iterations))
    V, F = largest_component(V, F)
    V = V * diag + centre
    validate_mesh(V, F, name)
    if outward_score(V, vertex_normals(V, F)) < 0:
        raise RuntimeError(
            f"{name}: the reconstructed template is inside out (its faces turn into the body): the scan's normals "
            "point inwards where its convex hull says outwards; check the scan's normals or give a template "
            "mesh (the dataset's template: in the config)"
        )
    return Mesh(V, F)


def _scan_input(points, normals, name: str) -> tuple[np.ndarray, np.ndarray]:
    """The scan's points (p, 3) and unit normals (p, 3), checked (:func:`build_template`'s input).

    Raises
    ------
    ValueError
        Normals of another shape, zero or non-finite normals, or fewer than
        ``_MIN_POINTS`` points (the message names ``name``).
    """
    P = as_points(points, "points")
    N = np.ascontiguousarray(normals, dtype=np.float64)
    if N.shape != P.shape:
        raise ValueError(f"{name}: normals must have the shape of points {P.shape}, got {N.shape}; estimate them with transplant.geometry.pointcloud.estimate_normals")
    length = np.linalg.norm(N, axis=1)
    if not np.isfinite(N).all() or (length < 1e-12).any():
        raise ValueError(
            f"{name}: {int((~np.isfinite(length) | (length < 1e-12)).sum())} normals are zero or non-finite; "
            "re-estimate them (transplant.geometry.pointcloud.estimate_normals) or drop those points"
        )
    N = N / length[:, None]
    if len(P) < _MIN_POINTS:
        raise ValueError(
            f"{name}: the scan it is built from has only {len(P)} points; a template needs at least "
            f"{_MIN_POINTS} (a usable one thousands): make the first frame a complete scan or give "
            "a template mesh (the dataset's template: in the config)"
        )
    return P, N


def _remesh_length(V: np.ndarray, F: np.ndarray, settings: TemplateSettings) -> float:
    """Edge length of the uniform remeshing of the trimmed surface ``(V, F)`` (unit diagonal).

    ``settings.edge_length`` when set; else the length for
    ``settings.target_vertices``, from the surface area and corrected once
    from the vertex count a short trial remeshing gives.
    """
    if settings.edge_length is not None:
        return float(settings.edge_length)
    target_vertices = settings.target_vertices
    h = edge_length_for(_area(V, F), int(target_vertices))
    # a short trial remeshing measures how many vertices this length gives
    Vr, _ = _remesh(V, F, h, min(3, int(settings.remesh_iterations)))
    return h * np.sqrt(len(Vr) / float(target_vertices))


def load_template(path: str | os.PathLike) -> Mesh:
    """Read and validate a given template mesh.

    Parameters
    ----------
    path : path-like
        ``.ply``, ``.obj`` or ``.off`` triangle mesh.

    Returns
    -------
    Mesh

    Raises
    ------
    ValueError
        Unreadable file, NaN coordinates, isolated vertices, many degenerate
        faces (see :func:`transplant.geometry.mesh.validate_mesh`), more than one
        connected component, non-manifold edges (an edge in more than two
        triangles breaks the cotangent weights), or faces wound inwards
        (:func:`transplant.geometry.pointcloud.outward_score` < 0). The message names
        the file.
    """
    V, F = read_mesh(path)
    validate_mesh(V, F, str(path))
    E = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    _, count = np.unique(E, axis=0, return_counts=True)
    if (count > 2).any():
        raise ValueError(
            f"template {path}: {int((count > 2).sum())} non-manifold edges (in more than two triangles); "
            "repair it (pymeshlab meshing_repair_non_manifold_edges) before tracking"
        )
    n_comp, _ = connected_components(
        sp.coo_matrix((np.ones(E.shape[0]), (E[:, 0], E[:, 1])), shape=(len(V), len(V))), directed=False
    )
    if n_comp != 1:
        raise ValueError(
            f"template {path}: {n_comp} connected components; keep the largest "
            "(transplant.tracking.template.largest_component) or track each separately"
        )
    score = outward_score(V, vertex_normals(V, F))
    if score < 0:
        raise ValueError(
            f"template {path}: its faces are wound inwards (its normals point into the body: mean {score:.2f} "
            "against the convex hull's outward normals); flip every face's vertex order (trimesh: mesh.invert()) "
            "and give it again"
        )
    return Mesh(V, F)
