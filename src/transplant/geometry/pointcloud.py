"""Point-cloud helpers: spacing, PCA normals, voxel averaging, voxel and Poisson-disk subsampling.

All functions are vectorised over the points (``scipy.spatial.cKDTree`` with
``workers=-1`` for neighbour queries, batched ``numpy.linalg.eigh`` for the
local covariance analysis); none loops over points in Python.

References
----------
.. [1] H. Hoppe, T. DeRose, T. Duchamp, J. McDonald, W. Stuetzle, "Surface
   reconstruction from unorganized points", SIGGRAPH 1992 (PCA normals,
   consistent orientation over the k-NN graph).
.. [2] M. Luby, "A simple parallel algorithm for the maximal independent set
   problem", SIAM J. Computing 15(4) (1986).
.. [3] L.-Y. Wei, "Parallel Poisson disk sampling", SIGGRAPH 2008.
.. [4] M. Alexa, J. Behr, D. Cohen-Or, S. Fleishman, D. Levin, C. T. Silva,
   "Computing and rendering point set surfaces", IEEE TVCG 9(1) (2003).
"""

from __future__ import annotations

import logging
from typing import NamedTuple, Sequence

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse import diags as sp_diags
from scipy.spatial import cKDTree

__all__ = [
    "as_points",
    "mean_spacing",
    "estimate_normals",
    "scan_normals",
    "outward_score",
    "outside_probes",
    "voxel_subsample",
    "voxel_average",
    "VoxelAverage",
    "occupied_voxels",
    "poisson_disk_subsample",
    "sparse_frames",
]

log = logging.getLogger(__name__)

_NORMAL_CHUNK = 1 << 18  # points per block of the PCA normal estimation
_ORIENT_MAX = 300_000  # larger clouds are oriented on their voxel means
_PROJECT_MIN_COUNT = 4  # neighbourhoods averaging fewer input points per cluster are not projected


def as_points(points, name: str = "points") -> np.ndarray:
    """Validate and convert a point array.

    Parameters
    ----------
    points : (n, 3) array_like
        Point coordinates.
    name : str
        Name used in error messages.

    Returns
    -------
    P : (n, 3) float64
        C-contiguous copy-free view where possible.

    Raises
    ------
    ValueError
        If the array is not (n, 3) with n >= 1, or holds NaN/inf.
    """
    P = np.ascontiguousarray(points, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] != 3:
        raise ValueError(f"{name} must have shape (n, 3), got {P.shape}")
    if P.shape[0] == 0:
        raise ValueError(f"{name} is empty (0 points); pass at least one point")
    if not np.all(np.isfinite(P)):
        bad = int(np.count_nonzero(~np.isfinite(P).all(axis=1)))
        raise ValueError(
            f"{name} holds {bad} row(s) with NaN or inf; remove them before fitting"
        )
    return P


def mean_spacing(points, k: int = 1) -> float:
    """Average distance from a point to its ``k`` nearest neighbours.

    Parameters
    ----------
    points : (n, 3) array_like
        Point coordinates, n >= 2.
    k : int
        Number of neighbours averaged per point (``k=1``: the nearest
        neighbour, i.e. the "average spacing" of Süßmuth et al. 2010).

    Returns
    -------
    float
        ``mean_i mean_{j in kNN(i)} |p_i - p_j|``.

    Examples
    --------
    >>> import numpy as np
    >>> g = np.stack(np.meshgrid(np.arange(4.0), np.arange(4.0), [0.0]), -1)
    >>> mean_spacing(g.reshape(-1, 3))
    1.0
    """
    P = as_points(points)
    if k < 1:
        raise ValueError(f"k must be >= 1, got {k}")
    if P.shape[0] < 2:
        raise ValueError("mean_spacing needs at least 2 points")
    k = min(k, P.shape[0] - 1)
    d, _ = cKDTree(P).query(P, k=k + 1, workers=-1)
    return float(np.mean(d[:, 1:]))


def _orient(P: np.ndarray, N: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """Turn the unoriented normals ``N`` outward: signs from one sparse least-squares solve.

    Each point gets a sign ``s_i``; for every k-NN pair the signs should
    agree with the pair's normals, ``s_i = sigma_ij s_j`` with
    ``sigma_ij = sign(n_i . n_j)``, with confidence

        c_ij = |n_i . n_j| * max(0, 1 - |n_i . d| - |n_j . d|)**2

    for the unit edge direction ``d``: an edge that leaves the tangent plane
    (across a thin part, or from a limb to the body it lies against, whose
    normals are parallel but opposite) carries no weight. Points on the
    convex hull know which side is outside (:func:`outward_score`): there
    ``s_i`` is drawn towards ``sign(n_i . h_i)`` with weight
    ``0.1 |n_i . h_i|``. Every point is drawn, with a weight a thousand
    times smaller, towards ``sign(n_i . (p_i - c))`` about the centroid
    ``c``: the flux vote that decides pieces the hull does not reach (an
    outward closed surface has positive flux, three times its volume).
    Minimising

        sum_ij c_ij (s_i - sigma_ij s_j)**2 + sum_i w_i (s_i - b_i)**2

    is one symmetric positive-definite solve (CHOLMOD), and ``sign(s)`` is
    the orientation. Unlike propagation along a spanning tree (Hoppe et al.
    1992), where one wrong edge flips everything below it, every point is
    decided by all the paths that reach it, so a bad edge is outvoted, and
    no single root point (a sharp tip whose normal says nothing about
    outside) decides a whole component. A flat cloud (no hull volume) is
    turned towards the side its mean normal points to.
    """
    from .solve import SPDSolver

    n, k = idx.shape
    rows = np.repeat(np.arange(n), k)
    cols = idx.ravel()
    keep = rows != cols
    rows, cols = rows[keep], cols[keep]
    D = P[cols] - P[rows]
    D /= np.maximum(np.linalg.norm(D, axis=1), 1e-300)[:, None]
    dot = np.einsum("ij,ij->i", N[rows], N[cols])
    tangent = np.abs(np.einsum("ij,ij->i", N[rows], D)) + np.abs(np.einsum("ij,ij->i", N[cols], D))
    c = np.abs(dot) * np.clip(1.0 - tangent, 0.0, None) ** 2
    # symmetric: a pair found from both ends counts twice
    W = coo_matrix((np.r_[c, c], (np.r_[rows, cols], np.r_[cols, rows])), shape=(n, n)).tocsr()
    cs = c * np.sign(dot)
    Sg = coo_matrix((np.r_[cs, cs], (np.r_[rows, cols], np.r_[cols, rows])), shape=(n, n)).tocsr()
    w = np.full(n, 1e-4)
    hull = _hull_normals(P)
    if hull is None:
        _, vecs = np.linalg.eigh(N.T @ N)
        e = vecs[:, 2] * np.sign(vecs[np.argmax(np.abs(vecs[:, 2])), 2])
        b = np.where(N @ e < 0, -1.0, 1.0)
    else:
        b = np.where(np.einsum("ij,ij->i", N, P - P.mean(axis=0)) < 0, -1.0, 1.0)
        verts, H = hull
        h = np.einsum("ij,ij->i", N[verts], H)
        w[verts] += 0.1 * np.abs(h)
        b[verts] = np.where(h < 0, -1.0, 1.0)
    deg = np.asarray(W.sum(axis=1)).ravel()
    A = sp_diags(deg + w) - Sg
    sign = SPDSolver(A).solve(w * b)
    return N * np.where(sign < 0, -1.0, 1.0)[:, None]


def _hull_normals(P: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """Vertices of the convex hull of ``P`` (h,) and their outward unit normals (h, 3).

    A vertex normal is the area-weighted mean of its facets' outward
    normals. ``None`` for a degenerate (flat or collinear) cloud.
    """
    from scipy.spatial import ConvexHull, QhullError

    try:
        hull = ConvexHull(P)
    except (QhullError, ValueError):
        return None
    S = hull.simplices
    area = 0.5 * np.linalg.norm(np.cross(P[S[:, 1]] - P[S[:, 0]], P[S[:, 2]] - P[S[:, 0]]), axis=1)
    acc = np.zeros((P.shape[0], 3))
    wn = hull.equations[:, :3] * area[:, None]
    for c in range(3):
        np.add.at(acc, S[:, c], wn)
    verts = np.unique(S)
    H = acc[verts]
    length = np.linalg.norm(H, axis=1)
    ok = length > 0
    return verts[ok], H[ok] / length[ok, None]


def outward_score(points, normals) -> float:
    """How far normals point out of the shape, from the convex hull: in [-1, 1].

    Every point on the convex hull of a closed surface (or of a scan of its
    outside) has its outward normal inside the hull's normal cone there, so
    ``n . h >= 0`` for the hull's vertex normal ``h``. The score is the
    mean of ``n . h`` over the hull's vertices: near 1 for outward normals,
    near -1 for normals that point into the body, and near 0 only for
    clouds whose inside and outside the hull cannot tell (one flat patch).
    A degenerate (flat) cloud scores 0.

    Parameters
    ----------
    points : (n, 3) array_like
    normals : (n, 3) array_like
        Need not be unit length.

    Returns
    -------
    float

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> P = rng.normal(size=(500, 3)); P /= np.linalg.norm(P, axis=1)[:, None]
    >>> round(outward_score(P, P), 2), round(outward_score(P, -P), 2)
    (1.0, -1.0)
    """
    P = as_points(points)
    N = np.asarray(normals, dtype=np.float64)
    if N.shape != P.shape:
        raise ValueError(f"normals must have the shape of points {P.shape}, got {N.shape}")
    hull = _hull_normals(P)
    if hull is None:
        return 0.0
    verts, H = hull
    Nv = N[verts]
    Nv = Nv / np.maximum(np.linalg.norm(Nv, axis=1), 1e-300)[:, None]
    return float(np.mean(np.einsum("ij,ij->i", Nv, H)))


def outside_probes(points, offset: float) -> np.ndarray:
    """Points known to lie outside the shape: the convex hull's vertices moved ``offset`` outward.

    Every point outside the convex hull of a surface's samples is outside
    the surface, so a distance fitted to them with outward normals is
    positive there. Used to check that a fitted ``f_P`` is not inside out
    (:func:`transplant.implicit.sdf.inside_out_share`).

    Parameters
    ----------
    points : (n, 3) array_like
    offset : float
        Distance moved along the hull's vertex normal, ``> 0`` (a few
        point spacings: beyond the depth noise, within the reach of the
        finest levels).

    Returns
    -------
    (h, 3) float64
        Empty (0, 3) for a degenerate (flat) cloud, whose hull has no inside.
    """
    P = as_points(points)
    if not (np.isfinite(offset) and offset > 0):
        raise ValueError(f"offset must be a positive number, got {offset}")
    hull = _hull_normals(P)
    if hull is None:
        return np.empty((0, 3))
    verts, H = hull
    return P[verts] + offset * H


def estimate_normals(points, k: int = 12, viewpoint=None) -> np.ndarray:
    """Unit normals by principal component analysis of ``k`` nearest neighbours.

    Parameters
    ----------
    points : (n, 3) array_like
        Point coordinates, n >= 3.
    k : int
        Neighbourhood size (including the point itself), ``k >= 3``.
    viewpoint : (3,) or (n, 3) array_like, optional
        Scanner position(s). When given, every normal is flipped to point
        toward its viewpoint (``n . (v - p) >= 0``), the natural choice for
        range scans. When omitted (a scan file carries no camera), they are
        oriented consistently over the k-NN graph and outward by the vote of
        the convex hull's points (see :func:`_orient`: one least-squares
        solve for the signs, edges that leave the tangent plane carry no
        weight), so closed shapes and multi-view captures of them get
        outward normals with no single point deciding.

    Clouds of more than 300K points (dense scans, whose k nearest neighbours
    span less than their depth noise) are first averaged in voxels sized
    for about 150K occupied cells; the normals are estimated on the voxel
    means and every point takes that of its voxel. Memory stays a few (n,)
    arrays, and the PCA of the smaller cloud runs in blocks of 2**18 points.

    Returns
    -------
    N : (n, 3) float64
        Unit normals (eigenvector of the smallest eigenvalue of the local
        covariance).

    References
    ----------
    Hoppe et al., "Surface reconstruction from unorganized points", 1992.
    """
    P = as_points(points)
    if k < 3:
        raise ValueError(f"k must be >= 3 for a plane fit, got {k}")
    if P.shape[0] < 3:
        raise ValueError("estimate_normals needs at least 3 points")
    if P.shape[0] > _ORIENT_MAX:
        means, label = _voxel_means(P, _ORIENT_MAX // 2)
        Nm = _pca_normals(means, k)
        if viewpoint is None:
            return _orient(means, *Nm)[label]
        N = Nm[0][label]
        _flip_to_viewpoint(P, N, viewpoint)
        return N
    N, idx = _pca_normals(P, k)
    if viewpoint is not None:
        _flip_to_viewpoint(P, N, viewpoint)
        return N
    return _orient(P, N, idx)


def scan_normals(points, normals=None, *, k: int = 12, name: str = "the scan") -> np.ndarray:
    """Outward normals for a scan as read from a file: estimated when missing, checked when given.

    Without normals they are estimated and oriented by
    :func:`estimate_normals` (no viewpoint: a point file carries none).
    Given normals are kept unless :func:`outward_score` finds them
    pointing into the body (score < 0: an exporter's inverted convention),
    in which case all of them are flipped, with a warning naming the file.

    Parameters
    ----------
    points : (n, 3) array_like
    normals : (n, 3) array_like, optional
    k : int
        Neighbourhood size of the estimate.
    name : str
        The scan's name (its path) for the log.

    Returns
    -------
    (n, 3) float64
    """
    P = as_points(points, f"points of {name}")
    if normals is None:
        log.info("%s has no normals; estimating them from %d neighbours", name, k)
        return estimate_normals(P, k=k)
    N = np.asarray(normals, dtype=np.float64)
    if N.shape != P.shape:
        raise ValueError(f"{name}: normals {N.shape} must have the shape of the points {P.shape}")
    score = outward_score(P, N)
    if score < 0:
        log.warning(
            "%s: its normals point into the body (mean %.2f against the convex hull's outward normals); "
            "using them flipped", name, score,
        )
        return -N
    return N


def _pca_normals(P: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Unoriented unit PCA normals (n, 3) and the k-NN indices (n, k); queries and eigenproblems in blocks."""
    k = min(k, P.shape[0])
    tree = cKDTree(P)
    N = np.empty_like(P)
    nbr = np.empty((P.shape[0], k), dtype=np.int64)
    for a in range(0, P.shape[0], _NORMAL_CHUNK):  # bounded memory: (chunk, k, 3) at a time
        _, idx = tree.query(P[a : a + _NORMAL_CHUNK], k=k, workers=-1)
        idx = idx.reshape(-1, k)
        nbr[a : a + len(idx)] = idx
        Q = P[idx]
        Q -= Q.mean(axis=1, keepdims=True)
        _, V = np.linalg.eigh(np.einsum("nki,nkj->nij", Q, Q))
        N[a : a + len(idx)] = V[:, :, 0]
    del tree
    N /= np.linalg.norm(N, axis=1, keepdims=True)
    return N, nbr


def _flip_to_viewpoint(P: np.ndarray, N: np.ndarray, viewpoint) -> None:
    v = np.asarray(viewpoint, dtype=np.float64)
    if v.shape not in {(3,), P.shape}:
        raise ValueError(f"viewpoint must have shape (3,) or {P.shape}, got {v.shape}")
    s = np.einsum("ij,ij->i", N, np.broadcast_to(v, P.shape) - P)
    N[s < 0] *= -1.0


def _voxel_means(P: np.ndarray, cells: int) -> tuple[np.ndarray, np.ndarray]:
    """Mean point per voxel, for voxels sized to give about ``cells`` occupied ones, and each point's voxel."""
    diag = float(np.linalg.norm(P.max(axis=0) - P.min(axis=0)))
    h = diag / 1000.0
    for _ in range(4):  # occupied cells scale like h**-2 on a surface
        _, label = np.unique(_cell_keys(P, h), return_inverse=True)
        m = int(label.max()) + 1
        if m <= cells:
            break
        h *= np.sqrt(m / cells)
    _, label = np.unique(_cell_keys(P, h), return_inverse=True)
    m = int(label.max()) + 1
    means = _group_sums(label, m, P) / np.bincount(label, minlength=m)[:, None]
    return means, label


def voxel_subsample(points, h: float) -> np.ndarray:
    """Indices of one representative point per occupied voxel of size ``h``.

    The representative of a voxel is the point closest to the voxel centre, so
    the subsample is roughly uniform with spacing about ``h`` (a cheap
    stand-in for Poisson-disk sampling).

    Parameters
    ----------
    points : (n, 3) array_like
        Point coordinates.
    h : float
        Voxel edge length, ``h > 0``.

    Returns
    -------
    idx : (m,) int64
        Sorted indices into ``points``, one per occupied voxel.

    Examples
    --------
    >>> import numpy as np
    >>> voxel_subsample(np.array([[0.1, 0, 0], [0.2, 0, 0], [1.5, 0, 0]]), 1.0)
    array([1, 2])
    """
    P = as_points(points)
    if not (np.isfinite(h) and h > 0):
        raise ValueError(f"voxel size h must be a positive number, got {h}")
    g = (P - P.min(axis=0)) / h
    cell = np.floor(g).astype(np.int64)
    ext = cell.max(axis=0) + 1
    key = (cell[:, 0] * ext[1] + cell[:, 1]) * ext[2] + cell[:, 2]
    off = np.sum((g - cell - 0.5) ** 2, axis=1)
    order = np.lexsort((off, key))
    ks = key[order]
    first = np.ones(ks.size, dtype=bool)
    first[1:] = ks[1:] != ks[:-1]
    return np.sort(order[first])


class VoxelAverage(NamedTuple):
    """Result of :func:`voxel_average`."""

    points: np.ndarray  #: (m, 3) float64, mean position per cluster
    normals: np.ndarray  #: (m, 3) float64, unit mean normal per cluster
    counts: np.ndarray  #: (m,) int64, input points per cluster


def _cell_keys(P: np.ndarray, h: float) -> np.ndarray:
    """Linear int64 key of the voxel of edge ``h`` holding each point (n,)."""
    lo = P.min(axis=0)
    ext = np.floor((P.max(axis=0) - lo) / h).astype(np.int64) + 1
    if float(np.prod(ext.astype(np.float64))) >= 2.0**62:
        raise ValueError(
            f"voxel size {h} is too small for the extent {P.max(axis=0) - lo} of the points "
            "(more than 2**62 cells); use a larger voxel"
        )
    key = np.zeros(P.shape[0], dtype=np.int64)
    for ax in range(3):  # one (n,) temporary at a time
        c = np.floor((P[:, ax] - lo[ax]) / h).astype(np.int64)
        np.minimum(c, ext[ax] - 1, out=c)
        key *= ext[ax]
        key += c
    return key


def _group_sums(label: np.ndarray, m: int, X: np.ndarray) -> np.ndarray:
    return np.column_stack([np.bincount(label, weights=X[:, k], minlength=m) for k in range(X.shape[1])])


def occupied_voxels(points, h: float) -> int:
    """Number of voxels of edge ``h`` that hold at least one of ``points``.

    ``len(points) / occupied_voxels(points, h)`` is the mean number of
    points per occupied voxel: how much :func:`voxel_average` would merge.

    Examples
    --------
    >>> occupied_voxels(np.array([[0.1, 0, 0], [0.2, 0, 0], [1.5, 0, 0]]), 1.0)
    2
    """
    P = as_points(points)
    if not (np.isfinite(h) and h > 0):
        raise ValueError(f"voxel size h must be a positive number, got {h}")
    return int(np.unique(_cell_keys(P, float(h))).size)


def voxel_average(points, normals, h: float, *, plane_radius: float = 1.5) -> VoxelAverage:
    """Mean point and mean normal per voxel of edge ``h``, split by normal side, then denoised.

    The points of one voxel are split in two clusters by the sign of their
    normal against the normal of the voxel's first point, so the two sides of a sheet
    thinner than ``h`` stay apart; each cluster becomes one point (the mean
    position) with the normalised mean normal. Averaging ``k`` samples of a
    surface with independent depth noise divides the noise by about
    ``sqrt(k)``; a dense scan shrinks to about one point per ``h**2`` of
    surface. Memory is a few (n,) arrays; no neighbour search over the
    input is needed.

    Voxel faces cut the noise distribution across the surface: where the
    surface runs close to a face, the points above it and those below it
    form two clusters whose means are biased apart by about the noise
    level. The second step removes that bias: each cluster mean is moved
    along its normal onto the plane through the count-weighted mean of the
    clusters within ``plane_radius * h`` whose normals agree (dot > 0.5),
    and takes their weighted mean normal (one step of a moving-least-squares
    plane projection, Alexa et al. 2003, on the averaged cloud). Only
    clusters whose neighbourhood averages at least 4 input points per
    cluster move: a plane would pull the isolated samples of a sparse scan
    of a curved surface inwards, and they carry no layer bias. Clusters
    that the projection brings into one voxel are merged.

    Parameters
    ----------
    points : (n, 3) array_like
    normals : (n, 3) array_like
        Oriented normals (need not be unit length; zero rows count as
        pointing along the voxel's mean normal).
    h : float
        Voxel edge, ``h > 0``, in the units of ``points``.
    plane_radius : float
        Radius of the plane-projection neighbourhood in voxels (0 skips the
        step).

    Returns
    -------
    VoxelAverage
        ``points`` (m, 3), ``normals`` (m, 3) unit, ``counts`` (m,), ordered
        by voxel (deterministic).

    Examples
    --------
    >>> P = np.array([[0.1, 0, 0], [0.3, 0, 0], [1.5, 0, 0]])
    >>> N = np.array([[0, 0, 1.0], [0, 0, 1], [0, 0, 1]])
    >>> r = voxel_average(P, N, 1.0)
    >>> r.points[:, 0].round(2).tolist(), r.counts.tolist()
    ([0.2, 1.5], [2, 1])
    """
    P = as_points(points)
    N = as_points(normals, "normals")
    if N.shape != P.shape:
        raise ValueError(f"points {P.shape} and normals {N.shape} must have the same shape")
    if not (np.isfinite(h) and h > 0):
        raise ValueError(f"voxel size h must be a positive number, got {h}")
    Pm, Nm, counts = _cluster_means(P, N, None, float(h))
    if plane_radius > 0 and Pm.shape[0] > 1:
        Pm, Nm = _project_to_local_planes(Pm, Nm, counts, plane_radius * float(h))
        # clusters of one patch split across a voxel face now nearly coincide: merge them
        Pm, Nm, counts = _cluster_means(Pm, Nm, counts, float(h))
    return VoxelAverage(np.ascontiguousarray(Pm), np.ascontiguousarray(Nm), counts)


def _cluster_means(P: np.ndarray, N: np.ndarray, w: np.ndarray | None, h: float):
    """Weighted mean position and unit mean normal per (voxel, normal side) cluster, and total weights."""
    key = _cell_keys(P, h)
    _, first, cell = np.unique(key, return_index=True, return_inverse=True)
    del key
    m = first.size
    wN = N if w is None else N * w[:, None]
    # side of each point: its normal against that of the voxel's first point
    label = 2 * cell + (np.einsum("ij,ij->i", N, N[first][cell]) < 0)
    del cell
    # compact the labels of the non-empty (voxel, side) clusters without a second sort
    used = np.bincount(label, minlength=2 * m) > 0
    label = (np.cumsum(used) - 1)[label]
    m = int(used.sum())
    if w is None:
        counts = np.bincount(label, minlength=m)
        Pm = _group_sums(label, m, P) / counts[:, None]
    else:
        counts = np.bincount(label, weights=w, minlength=m).round().astype(np.int64)
        Pm = _group_sums(label, m, P * w[:, None]) / np.bincount(label, weights=w, minlength=m)[:, None]
    Nm = _group_sums(label, m, wN)
    length = np.linalg.norm(Nm, axis=1)
    keep = length > 1e-12 * counts  # mutually cancelling normals carry no direction
    return Pm[keep], Nm[keep] / length[keep, None], counts[keep]


def _project_to_local_planes(P: np.ndarray, N: np.ndarray, w: np.ndarray, r: float):
    """Move each point along its plane normal onto the weighted mean plane of its ``r``-ball."""
    m = P.shape[0]
    pairs = cKDTree(P).query_pairs(r, output_type="ndarray")
    i = np.concatenate([pairs[:, 0], pairs[:, 1], np.arange(m)])
    j = np.concatenate([pairs[:, 1], pairs[:, 0], np.arange(m)])
    same_side = np.einsum("ij,ij->i", N[i], N[j]) > 0.5
    i, j = i[same_side], j[same_side]
    W = coo_matrix((w[j].astype(np.float64), (i, j)), shape=(m, m)).tocsr()
    total = np.asarray(W.sum(axis=1))
    mean = (W @ P) / total
    Nw = W @ N
    length = np.linalg.norm(Nw, axis=1, keepdims=True)
    # only clusters in averaged neighbourhoods move: sparse samples have no
    # layer bias, and the plane would pull them off a curved surface
    dense = total[:, 0] >= _PROJECT_MIN_COUNT * np.bincount(i, minlength=m)
    move = (length[:, 0] > 1e-12) & dense
    Nw = np.where(move[:, None], Nw / np.maximum(length, 1e-300), N)
    return P - (move * np.einsum("ij,ij->i", P - mean, Nw))[:, None] * Nw, Nw


def poisson_disk_subsample(points, r: float, *, seed: int = 0) -> np.ndarray:
    """Indices of a maximal subset of ``points`` with pairwise distances >= ``r``.

    The subset is a maximal independent set of the graph joining points closer
    than ``r``, computed with Luby's parallel algorithm (random priorities;
    a point joins when its priority beats every undecided neighbour). Hence
    no two chosen points are closer than ``r`` and every input point lies
    within ``r`` of a chosen one: a Poisson-disk sample of the cloud (Wei
    2008), with none of the near-coincident representatives that a voxel
    subsample (:func:`voxel_subsample`) yields across voxel faces.

    Parameters
    ----------
    points : (n, 3) array_like
        Point coordinates.
    r : float
        Minimum distance between chosen points, ``r > 0``.
    seed : int
        Seed of the random priorities (the result is deterministic).

    Returns
    -------
    idx : (m,) int64
        Sorted indices into ``points``.

    References
    ----------
    Luby 1986 (maximal independent set); Wei 2008 (parallel Poisson disk).

    Examples
    --------
    >>> import numpy as np
    >>> idx = poisson_disk_subsample(np.array([[0.0, 0, 0], [0.5, 0, 0], [2.0, 0, 0]]), 1.0)
    >>> len(idx), 2 in idx
    (2, True)
    """
    P = as_points(points)
    if not (np.isfinite(r) and r > 0):
        raise ValueError(f"Poisson-disk radius r must be a positive number, got {r}")
    n = P.shape[0]
    pairs = cKDTree(P).query_pairs(r * (1.0 - 1e-12), output_type="ndarray")
    # priorities: a random permutation, ties impossible
    prio = np.random.default_rng(seed).permutation(n)
    if pairs.size == 0:
        return np.arange(n)
    i = np.concatenate([pairs[:, 0], pairs[:, 1]])
    j = np.concatenate([pairs[:, 1], pairs[:, 0]])
    state = np.zeros(n, dtype=np.int8)  # 0 undecided, 1 chosen, -1 excluded
    while True:
        live = (state[i] == 0) & (state[j] == 0)
        i, j = i[live], j[live]
        und = state == 0
        if i.size == 0:
            state[und] = 1  # isolated undecided points join
            break
        best = np.full(n, n, dtype=np.int64)
        np.minimum.at(best, i, prio[j])
        win = und & (prio < best)
        state[win] = 1
        state[j[win[i]]] = -1
    return np.flatnonzero(state == 1)


def sparse_frames(
    counts: Sequence[int],
    names: Sequence[str] | None = None,
    *,
    template_vertices: int | None = None,
    ratio: float = 0.25,
) -> list[int]:
    """Frames with very few points relative to the others or to the template, each logged as a warning.

    A frame far sparser than its neighbours (a dropped camera, an export
    cut short) gives the tracker data for only part of the template: it
    prunes the other vertices, which then follow only the deformation prior,
    and the frame ends off. The test is cheap (point counts only) and runs
    before any fit.

    Parameters
    ----------
    counts : sequence of int
        Point count of each frame (after NaN rows are dropped).
    names : sequence of str, optional
        Frame names (file paths) for the messages; default ``frame <index>``.
    template_vertices : int, optional
        Vertex count of the template; a frame with fewer points than
        ``ratio`` times this is also flagged.
    ratio : float
        Threshold, in (0, 1): a frame is flagged when it has fewer than
        ``ratio`` times the median count of all frames.

    Returns
    -------
    list of int
        Indices of the flagged frames (also logged as warnings on the
        ``transplant.geometry.pointcloud`` logger, one line each, naming the frame).

    Examples
    --------
    >>> sparse_frames([12000, 11800, 10, 12100])
    [2]
    """
    c = np.asarray(counts, dtype=np.int64)
    if c.ndim != 1 or len(c) == 0 or (c < 0).any():
        raise ValueError(f"counts must be a non-empty list of non-negative point counts, got {counts!r}")
    if not 0.0 < ratio < 1.0:
        raise ValueError(f"ratio must be in (0, 1), got {ratio}")
    names = [f"frame {k}" for k in range(len(c))] if names is None else [str(n) for n in names]
    if len(names) != len(c):
        raise ValueError(f"{len(names)} names for {len(c)} frames; give one name per frame")
    median = float(np.median(c))
    flagged = []
    for k, n in enumerate(c):
        why = []
        if n < ratio * median:
            why.append(f"{100.0 * n / median:.1f}% of the median frame ({median:.0f} points)")
        if template_vertices is not None and n < ratio * template_vertices:
            why.append(f"fewer than {ratio:g} x the template's {int(template_vertices)} vertices")
        if why:
            flagged.append(k)
            log.warning(
                "%s has only %d points (%s): the tracker will prune most template vertices there "
                "and the frame can end off; check the scan or drop the frame",
                names[k], int(n), "; ".join(why),
            )
    return flagged
