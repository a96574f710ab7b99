"""Compiled evaluation of the hierarchical Hermite RBF sum (paper Eq. 1).

The tracker evaluates a frame's ``f_P`` and its gradient at every template
vertex in every flip-flop iteration (Süßmuth et al. 2010, Sec. 2), so this
sum is the innermost loop of the pipeline. Each level's centres are bucketed
in a uniform grid whose cells are at least one kernel support wide; a query
visits the 27 cells around its own and sums only the centres within the
support, with no padding and no temporaries. Queries run in parallel
(``numba.prange``); each writes only its own output row, so the result does
not depend on the thread count.

With ``x = (X - c_j) / s``, ``t = |x|``, Wendland C4 ``psi`` and the derivative
factors ``A = psi'(t) / t``, ``B = (psi'' - psi'/t) / t^2``
(:func:`transplant.implicit.hrbf.wendland_c4`), centre ``j`` with coefficients
``(alpha_j, b_j)`` (``beta_j = s b_j``) contributes

.. math::

    f \\mathrel{+}= \\alpha_j \\psi + A \\langle x, b_j \\rangle, \\qquad
    \\nabla f \\mathrel{+}= \\bigl((B \\langle x, b_j \\rangle + A \\alpha_j) x
    + A b_j\\bigr) / s.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.spatial import cKDTree

from .._util._numba import njit, prange

__all__ = ["Grid", "PointGrid", "build_grid", "evaluate_grids", "wendland_c4_factors"]

_CELLS_PER_SUPPORT = 2  # cell edge support / 2: 5^3 cells of (s/2)^3 hold fewer candidates than 3^3 of s^3
_MAX_CELLS_PER_AXIS = 256  # caps the grid memory of levels with tiny supports
_MAX_RING = 16  # nearest-point searches farther than this many cells go to a KD-tree
_SORT_MIN = 50_000  # query sets this large are evaluated in cell order


def wendland_c4_factors(t):
    """Wendland C4 ``psi`` and the factors ``A``, ``B`` at ``0 <= t <= 1``.

    ``psi = (1-t)^6 (35 t^2 + 18 t + 3)``, ``A = psi'(t) / t`` and
    ``B = (psi'' - psi'/t) / t^2`` (:func:`transplant.implicit.hrbf.wendland_c4`,
    which clamps ``t`` to 1 first). One definition for both callers: numpy
    arrays (the fit's blocks) and, compiled as ``_wendland_c4_factors``, the
    scalar inner loop of :func:`evaluate_grids`.
    """
    u = 1.0 - t
    u2 = u * u
    u4 = u2 * u2
    u5 = u4 * u
    psi = u5 * u * ((35.0 * t + 18.0) * t + 3.0)
    A = -56.0 * u5 * (5.0 * t + 1.0)
    B = 1680.0 * u4
    return psi, A, B


_wendland_c4_factors = njit(inline="always")(wendland_c4_factors)  # the same formula, inlined in the compiled kernel


class Grid(NamedTuple):
    """One level's centres bucketed by cell (all arrays C-contiguous)."""

    centres: np.ndarray  #: (m, 3) float64, sorted by cell
    coef: np.ndarray  #: (m, 4) float64, alpha and b, same order
    start: np.ndarray  #: (cells + 1,) int64, cell c holds rows start[c]:start[c+1]
    dims: np.ndarray  #: (3,) int64, cells per axis
    origin: np.ndarray  #: (3,) float64, corner of cell (0, 0, 0)
    cell: float  #: cell edge
    reach: int  #: cells searched on each side of a query's cell, ``ceil(support / cell)``
    support: float  #: kernel support s


def _bucket(P: np.ndarray, cell: float):
    """Cell-sorted order of points ``P`` (m, 3): order, cell starts, dims, origin.

    A stable counting sort by linear cell index (points of one cell keep
    their input order), compiled.
    """
    P = np.ascontiguousarray(P, dtype=np.float64)
    lo = P.min(axis=0) if P.shape[0] else np.zeros(3)
    hi = P.max(axis=0) if P.shape[0] else np.zeros(3)
    dims = np.floor((hi - lo) / cell).astype(np.int64) + 1
    start = np.zeros(int(np.prod(dims)) + 1, dtype=np.int64)
    order = np.empty(P.shape[0], dtype=np.int64)
    _bucket_kernel(P, lo, float(cell), dims, start, order)
    return order, start, dims, lo


@njit(cache=True, nogil=True)
def _bucket_kernel(P, lo, cell, dims, start, order):  # pragma: no cover - compiled
    m = P.shape[0]
    lin = np.empty(m, dtype=np.int64)
    for q in range(m):
        k = 0
        for a in range(3):
            c = int(np.floor((P[q, a] - lo[a]) / cell))
            if c > dims[a] - 1:
                c = dims[a] - 1
            k = k * dims[a] + c
        lin[q] = k
        start[k + 1] += 1
    for c in range(1, start.shape[0]):
        start[c] += start[c - 1]
    fill = start[:-1].copy()
    for q in range(m):
        k = lin[q]
        order[fill[k]] = q
        fill[k] += 1


def _cell_edge(P: np.ndarray, edge: float) -> float:
    extent = float((P.max(axis=0) - P.min(axis=0)).max()) if P.shape[0] else 0.0
    return max(float(edge), extent / _MAX_CELLS_PER_AXIS)


def build_grid(centres: np.ndarray, coef: np.ndarray, support: float) -> Grid:
    """Bucket a level's centres in cells of edge ``max(support / 2, extent / 256)``.

    Parameters
    ----------
    centres : (m, 3) float64
    coef : (m, 4) float64
        ``alpha`` and ``b`` per centre.
    support : float
        Kernel support ``s`` of the level.

    Returns
    -------
    Grid
    """
    C = np.ascontiguousarray(centres, dtype=np.float64)
    cell = _cell_edge(C, float(support) / _CELLS_PER_SUPPORT)
    reach = int(np.ceil(float(support) / cell - 1e-12))
    order, start, dims, lo = _bucket(C, cell)
    return Grid(
        np.ascontiguousarray(C[order]),
        np.ascontiguousarray(np.asarray(coef, dtype=np.float64)[order]),
        start,
        dims,
        lo,
        cell,
        reach,
        float(support),
    )


class PointGrid:
    """Exact nearest points of a fixed point set: distances (:meth:`distance`) and indices (:meth:`nearest`).

    The points are bucketed in cells of edge ``cell``. The compiled search
    visits the rings of cells around a query's cell, nearest first; after
    ring ``r`` it has seen every point within ``r * cell`` of the query, so
    it stops exactly once the best distance is below that. Queries with no
    point within 16 cells (far from the data) are answered by a KD-tree.

    Parameters
    ----------
    points : (n, 3) float64
    cell : float
        Smallest cell edge, e.g. twice the mean point spacing; raised so
        that there are at most about as many cells as points, and at most
        256 per axis.
    """

    def __init__(self, points: np.ndarray, cell: float):
        P = np.ascontiguousarray(points, dtype=np.float64)
        if P.shape[0]:  # at most about one cell per point: a cheap build
            box = np.maximum(P.max(axis=0) - P.min(axis=0), 1e-12 * max(float(np.abs(P).max()), 1.0))
            cell = max(float(cell), float(np.prod(box) / P.shape[0]) ** (1.0 / 3.0))
        self.cell = _cell_edge(P, cell)
        order, self.start, self.dims, self.origin = _bucket(P, self.cell)
        self.order = order
        self.points = np.ascontiguousarray(P[order])
        self._tree = None

    def distance(self, X: np.ndarray) -> np.ndarray:
        """Distance of every query (m, 3) to the nearest point, (m,) float64 (NaN for NaN queries)."""
        return self.nearest(X)[0]

    def nearest(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distance to and index of the nearest point of every query (m, 3).

        Returns
        -------
        d : (m,) float64
            NaN for NaN queries.
        index : (m,) int64
            Row of ``points`` as given to the constructor; -1 for NaN queries.
            Among points at the same distance the one found first is returned.
        """
        X = np.ascontiguousarray(X, dtype=np.float64).reshape(-1, 3)
        d = np.empty(X.shape[0])
        j = np.empty(X.shape[0], dtype=np.int64)
        if X.shape[0] == 0:
            return d, j
        _nearest_kernel(X, self.points, self.start, self.dims, self.origin, self.cell, _MAX_RING, d, j)
        rest = np.flatnonzero(d < 0.0)  # nothing within _MAX_RING cells
        if rest.size:
            if self._tree is None:
                self._tree = cKDTree(self.points)
            d[rest], j[rest] = self._tree.query(X[rest], k=1)
        ok = j >= 0
        j[ok] = self.order[j[ok]]
        return d, j


def evaluate_grids(grids: list[Grid], X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sum of the levels' values and gradients at ``X``.

    Parameters
    ----------
    grids : list of Grid
        One per level, from :func:`build_grid`.
    X : (q, 3) float64
        Query points.

    Returns
    -------
    f : (q,) float64
    g : (q, 3) float64
    """
    X = np.ascontiguousarray(X, dtype=np.float64)
    q = X.shape[0]
    f = np.zeros(q)
    g = np.zeros((q, 3))
    if q == 0 or not grids:
        return f, g
    L = len(grids)
    C = np.concatenate([gr.centres for gr in grids])
    K = np.concatenate([gr.coef for gr in grids])
    coff = np.zeros(L + 1, dtype=np.int64)
    soff = np.zeros(L + 1, dtype=np.int64)
    coff[1:] = np.cumsum([gr.centres.shape[0] for gr in grids])
    soff[1:] = np.cumsum([gr.start.size for gr in grids])
    start = np.concatenate([gr.start for gr in grids])
    dims = np.stack([gr.dims for gr in grids])
    origin = np.stack([gr.origin for gr in grids])
    cell = np.array([gr.cell for gr in grids])
    reach = np.array([gr.reach for gr in grids], dtype=np.int64)
    support = np.array([gr.support for gr in grids])
    if q < _SORT_MIN:
        _kernel(X, C, K, coff, start, soff, dims, origin, cell, reach, support, f, g)
        return f, g
    fine = min(grids, key=lambda gr: gr.cell)
    # many queries in the order of the finest grid's cells: neighbouring
    # queries then read the same centres (measured 1.5x on 100K random
    # queries; below ~50K queries the centres stay in cache and sorting costs)
    key = np.floor((X - fine.origin) / fine.cell).astype(np.int64)
    key -= key.min(axis=0)
    ext = key.max(axis=0) + 1
    order = np.argsort((key[:, 0] * ext[1] + key[:, 1]) * ext[2] + key[:, 2])
    fs = np.empty(q)
    gs = np.empty((q, 3))
    _kernel(np.ascontiguousarray(X[order]), C, K, coff, start, soff, dims, origin, cell, reach, support, fs, gs)
    f[order] = fs
    g[order] = gs
    return f, g


@njit(parallel=True, cache=True, nogil=True)
def _kernel(X, C, K, coff, start, soff, dims, origin, cell, reach, support, f, g):  # pragma: no cover - compiled
    """Values ``f`` (q,) and gradients ``g`` (q, 3) at ``X`` summed over every level, written in place.

    The 13 parameters are the levels' flattened arrays (centres, coefficients,
    cell offsets and starts, grid dimensions, origins, cell sizes, reaches,
    supports) and the outputs: a compiled parallel kernel takes arrays, not
    the level objects.
    """
    q = X.shape[0]
    for i in prange(q):
        px, py, pz = X[i, 0], X[i, 1], X[i, 2]
        if not (np.isfinite(px) and np.isfinite(py) and np.isfinite(pz)):
            f[i] = np.nan
            g[i, 0] = np.nan
            g[i, 1] = np.nan
            g[i, 2] = np.nan
            continue
        fi = 0.0
        g0 = 0.0
        g1 = 0.0
        g2 = 0.0
        for lev in range(coff.size - 1):
            s = support[lev]
            inv_s = 1.0 / s
            s2 = s * s
            h = cell[lev]
            nx, ny, nz = dims[lev, 0], dims[lev, 1], dims[lev, 2]
            r = reach[lev]
            # clamped before the integer conversion (far queries)
            cx = int(min(max(np.floor((px - origin[lev, 0]) / h), -1.0 - r), nx + r))
            cy = int(min(max(np.floor((py - origin[lev, 1]) / h), -1.0 - r), ny + r))
            cz = int(min(max(np.floor((pz - origin[lev, 2]) / h), -1.0 - r), nz + r))
            # every centre within s lies within `reach` cells of the query's cell
            ax0, ax1 = max(cx - r, 0), min(cx + r, nx - 1)
            ay0, ay1 = max(cy - r, 0), min(cy + r, ny - 1)
            az0, az1 = max(cz - r, 0), min(cz + r, nz - 1)
            c0 = coff[lev]
            s0 = soff[lev]
            lf = 0.0
            l0 = 0.0
            l1 = 0.0
            l2 = 0.0
            for ix in range(ax0, ax1 + 1):
                for iy in range(ay0, ay1 + 1):
                    row = (ix * ny + iy) * nz
                    a = start[s0 + row + az0]
                    b = start[s0 + row + az1 + 1]
                    for j in range(c0 + a, c0 + b):
                        dx = px - C[j, 0]
                        dy = py - C[j, 1]
                        dz = pz - C[j, 2]
                        d2 = dx * dx + dy * dy + dz * dz
                        if d2 >= s2:
                            continue
                        x0 = dx * inv_s
                        x1 = dy * inv_s
                        x2 = dz * inv_s
                        psi, A, B = _wendland_c4_factors(np.sqrt(d2) * inv_s)
                        al = K[j, 0]
                        b0 = K[j, 1]
                        b1 = K[j, 2]
                        b2 = K[j, 3]
                        xb = x0 * b0 + x1 * b1 + x2 * b2
                        lf += al * psi + A * xb
                        w = B * xb + A * al
                        l0 += w * x0 + A * b0
                        l1 += w * x1 + A * b1
                        l2 += w * x2 + A * b2
            fi += lf
            g0 += l0 * inv_s
            g1 += l1 * inv_s
            g2 += l2 * inv_s
        f[i] = fi
        g[i, 0] = g0
        g[i, 1] = g1
        g[i, 2] = g2


@njit(inline="always")
def _scan_cells(px, py, pz, P, a, b, best, arg):  # pragma: no cover - compiled
    for j in range(a, b):
        dx = px - P[j, 0]
        dy = py - P[j, 1]
        dz = pz - P[j, 2]
        d2 = dx * dx + dy * dy + dz * dz
        if d2 < best:
            best = d2
            arg = j
    return best, arg


@njit(parallel=True, cache=True, nogil=True)
def _nearest_kernel(X, P, start, dims, origin, cell, max_ring, out, arg):  # pragma: no cover - compiled
    q = X.shape[0]
    nx, ny, nz = dims[0], dims[1], dims[2]
    for i in prange(q):
        px, py, pz = X[i, 0], X[i, 1], X[i, 2]
        arg[i] = -1
        if not (np.isfinite(px) and np.isfinite(py) and np.isfinite(pz)):
            out[i] = np.nan
            continue
        lim = max_ring + 1.0
        cx = int(min(max(np.floor((px - origin[0]) / cell), -lim), nx + lim))
        cy = int(min(max(np.floor((py - origin[1]) / cell), -lim), ny + lim))
        cz = int(min(max(np.floor((pz - origin[2]) / cell), -lim), nz + lim))
        best = np.inf
        j = -1
        out[i] = -1.0
        # ring r: the cells at Chebyshev distance r from the query's cell;
        # after ring r every point within r cells of the query has been seen
        for r in range(max_ring + 1):
            for ix in range(max(cx - r, 0), min(cx + r, nx - 1) + 1):
                for iy in range(max(cy - r, 0), min(cy + r, ny - 1) + 1):
                    row = (ix * ny + iy) * nz
                    if abs(ix - cx) == r or abs(iy - cy) == r:  # the whole z-run is on the ring
                        z0, z1 = max(cz - r, 0), min(cz + r, nz - 1)
                        if z0 <= z1:
                            best, j = _scan_cells(px, py, pz, P, start[row + z0], start[row + z1 + 1], best, j)
                    else:  # only the two end cells of the z-run
                        z = cz - r
                        if 0 <= z < nz:
                            best, j = _scan_cells(px, py, pz, P, start[row + z], start[row + z + 1], best, j)
                        z = cz + r
                        if r > 0 and 0 <= z < nz:
                            best, j = _scan_cells(px, py, pz, P, start[row + z], start[row + z + 1], best, j)
            reach = r * cell
            if best <= reach * reach:
                out[i] = np.sqrt(best)
                arg[i] = j
                break
