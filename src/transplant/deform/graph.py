"""Embedded deformation graph (Sumner, Schmid & Pauly 2007).

A reduced space deformation for the robust registration of Süßmuth, Zollhöfer
& Greiner (2010), Sec. 3. Nodes sit on a uniform subset of the mesh vertices
(farthest-point sampling); node ``j`` at ``p_j`` carries an affine map
``A_j(x) = M_j (x - p_j) + p_j + t_j``. A vertex ``v`` is deformed by
blending its ``k`` nearest nodes,

.. math::

    \\mathrm{Trans}(v) = \\sum_{j \\in I(v)} w_j(v) A_j(v), \\qquad
    w_j(v) \\propto (1 - \\|v - p_j\\| / d_{max})^2,

with ``d_max`` the distance to the ``(k+1)``-th nearest node and the weights
normalised to sum to one (Sumner et al. 2007, Eq. 3-4).

Geodesic sense: "nearest" is Euclidean, but only among nodes that are
geodesically close: every vertex belongs to the geodesic Voronoi region of
one node (multi-source Dijkstra over the mesh edges), and its candidates are
that node and the nodes up to two region-adjacencies away. Two parts that
touch in space without sharing mesh edges therefore never share nodes.
Graph edges connect nodes that influence a common vertex (Sumner et al.
2007, Sec. 3), not nodes that are merely close in space.

The affine maps are stored as ``X`` of shape (m, 3, 4): ``X[j] = [M_j | t_j]``;
flattened row-major this is the 12-vector of unknowns per node that
:mod:`transplant.registration.register` solves for.

References
----------
.. [1] R. W. Sumner, J. Schmid, M. Pauly, "Embedded deformation for shape
   manipulation", ACM SIGGRAPH 2007.
.. [2] C. Süßmuth, M. Zollhöfer, G. Greiner, "Animation transplantation",
   Computer Animation and Virtual Worlds 21 (2010), Sec. 3.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components, dijkstra
from scipy.spatial import cKDTree

from .arap import rotations_newton
from ..geometry.mesh import edges as mesh_edges

__all__ = ["DeformationGraph", "farthest_point_sampling"]

_FULL_PASSES = 200  # farthest-point steps that update every distance before the ball queries


def farthest_point_sampling(V: np.ndarray, n: int | None = None, spacing: float | None = None, start: int | None = None) -> np.ndarray:
    """Indices of a farthest-point subset of ``V``.

    Greedy: starts at ``start`` (default the vertex nearest the centroid) and
    repeatedly adds the vertex farthest from the chosen set. Stops after
    ``n`` points, or once every vertex is within ``spacing`` of the set.
    Each chosen point updates only the distances within the current
    covering radius (a KD-tree ball query), about ``|V| / n`` points when the
    samples are even.

    Parameters
    ----------
    V : (N, 3) float64
    n : int, optional
        Number of points, ``1 <= n <= N``.
    spacing : float, optional
        Covering radius to reach (used when ``n`` is None).
    start : int, optional
        First index.

    Returns
    -------
    idx : (m,) int64
        Chosen indices in selection order.

    Examples
    --------
    >>> farthest_point_sampling(np.array([[0.0, 0, 0], [1, 0, 0], [5, 0, 0]]), 2, start=0).tolist()
    [0, 2]
    """
    V = np.asarray(V, dtype=np.float64)
    N = len(V)
    if n is None and spacing is None:
        raise ValueError("farthest_point_sampling needs n or spacing")
    if n is not None and not 1 <= n <= N:
        raise ValueError(f"n must be in [1, {N}], got {n}")
    if spacing is not None and not spacing > 0:
        raise ValueError(f"spacing must be positive, got {spacing}")
    cap = N if n is None else n
    if start is None:
        start = int(np.argmin(np.einsum("ij,ij->i", V - V.mean(0), V - V.mean(0))))
    # squared distances as |v|^2 - 2 v.c + |c|^2 (one matrix-vector product
    # per chosen point), on centred coordinates to keep the cancellation small;
    # once the covering radius is small, a new point j can only lower d where
    # |v - v_j|^2 < d[j] = max d, and only that ball (a KD-tree query) is updated
    P = V - V.mean(axis=0)
    sq = np.einsum("ij,ij->i", P, P)
    idx = np.empty(cap, dtype=np.int64)
    idx[0] = start
    d = sq - 2.0 * (P @ P[start]) + sq[start]
    m = 1
    s2 = None if spacing is None else spacing * spacing
    tree = None
    while m < cap:
        j = int(np.argmax(d))
        if n is None and d[j] <= s2:
            break
        idx[m] = j
        m += 1
        if m <= _FULL_PASSES:
            dj = P @ P[j]
            dj *= -2.0
            dj += sq
            dj += sq[j]
            np.minimum(d, dj, out=d)
            continue
        if tree is None:
            tree = cKDTree(P)
        near = np.asarray(tree.query_ball_point(P[j], np.sqrt(max(d[j], 0.0))), dtype=np.int64)
        diff = P[near] - P[j]
        d[near] = np.minimum(d[near], np.einsum("ij,ij->i", diff, diff))
    return idx[:m]


def _edge_length_graph(V: np.ndarray, E: np.ndarray) -> sp.csr_matrix:
    """The mesh graph (n, n), symmetric, weighted by the Euclidean lengths of the edges ``E`` (e, 2)."""
    n = len(V)
    length = np.linalg.norm(V[E[:, 0]] - V[E[:, 1]], axis=1) + 1e-300
    G = sp.coo_matrix((length, (E[:, 0], E[:, 1])), shape=(n, n)).tocsr()
    return G + G.T


def _cover_components(G: sp.csr_matrix, node_index: np.ndarray) -> np.ndarray:
    """``node_index`` (m,) with the first vertex of every connected component of ``G`` that has no node appended."""
    n = G.shape[0]
    ncomp, comp = connected_components(G, directed=False)
    has = np.zeros(ncomp, dtype=bool)
    has[comp[node_index]] = True
    if has.all():
        return node_index
    first = np.full(ncomp, -1)
    first[comp[::-1]] = np.arange(n)[::-1]
    return np.concatenate([node_index, first[~has]])


def _candidate_nodes(G: sp.csr_matrix, E: np.ndarray, node_index: np.ndarray) -> np.ndarray:
    """Candidate nodes per vertex, (n, C) int64 padded with ``m``: the 2-ring of its geodesic Voronoi region.

    The regions are found by a multi-source Dijkstra from the nodes over the
    mesh graph ``G``; two regions are adjacent when a mesh edge of ``E``
    crosses between them.
    """
    n, m = G.shape[0], len(node_index)
    _, _, source = dijkstra(G, directed=False, indices=node_index, min_only=True, return_predecessors=True)
    region = np.empty(n, dtype=np.int64)
    lookup = np.full(n, -1, dtype=np.int64)
    lookup[node_index] = np.arange(m)
    region[:] = lookup[source]
    # region adjacency (mesh edges across regions) and its 2-ring
    ri, rj = region[E[:, 0]], region[E[:, 1]]
    cross = ri != rj
    A = sp.coo_matrix(
        (np.ones(2 * cross.sum() + m), (np.concatenate([ri[cross], rj[cross], np.arange(m)]), np.concatenate([rj[cross], ri[cross], np.arange(m)]))),
        shape=(m, m),
    ).tocsr()
    A.data[:] = 1.0
    A2 = (A @ A).tocsr()
    A2.sort_indices()
    deg = np.diff(A2.indptr)
    C = int(deg.max())
    table = np.full((m, C), m, dtype=np.int64)  # m = padding
    col = np.arange(A2.nnz) - np.repeat(A2.indptr[:-1], deg)
    table[np.repeat(np.arange(m), deg), col] = A2.indices
    return table[region]


def _blend_weights(V: np.ndarray, P: np.ndarray, cand: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """The ``k`` nearest candidate nodes of every vertex and their weights ``(1 - d / d_max)^2`` (Sumner et al. 2007, Eq. 3).

    Parameters
    ----------
    V : (n, 3) float64
    P : (m, 3) float64
        Node positions.
    cand : (n, C) int64
        Candidate nodes per vertex (:func:`_candidate_nodes`), ``m`` for padding.
    k : int

    Returns
    -------
    vertex_nodes : (n, k) int64
    weights : (n, k) float64
        Rows sum to 1; ``d_max`` is the distance of the ``(k + 1)``-th
        candidate. Vertices with too few candidates are padded (zero weight)
        and their ``d_max`` widened; equidistant candidates get uniform weights.
    """
    n, C = cand.shape
    m = len(P)
    Ppad = np.vstack([P, np.full((1, 3), np.inf)])
    d = np.linalg.norm(V[:, None, :] - Ppad[cand], axis=2)
    d[cand == m] = np.inf
    kk = min(k + 1, C)
    part = np.argpartition(d, kk - 1, axis=1)[:, :kk] if kk < C else np.argsort(d, axis=1)[:, :kk]
    dsel = np.take_along_axis(d, part, axis=1)
    order = np.argsort(dsel, axis=1)
    part = np.take_along_axis(part, order, axis=1)
    dsel = np.take_along_axis(dsel, order, axis=1)
    nodes_sel = np.take_along_axis(cand, part, axis=1)
    kn = min(k, kk)
    vn = nodes_sel[:, :kn]
    dn = dsel[:, :kn]
    if kk > kn:
        dmax = dsel[:, kn]
    else:
        dmax = np.full(n, np.inf)
    # vertices with too few geodesic candidates: pad and widen d_max
    valid = np.isfinite(dn)
    fallback = ~np.isfinite(dmax)
    if fallback.any():
        dmax[fallback] = 1.5 * np.where(valid[fallback], dn[fallback], 0.0).max(axis=1) + 1e-12
    dn = np.where(valid, dn, dmax[:, None])
    vn = np.where(valid, vn, vn[:, :1])
    w = (1.0 - dn / dmax[:, None]) ** 2
    w = np.where(valid, w, 0.0)
    s = w.sum(axis=1)
    flat = s <= 1e-300  # all candidates equidistant: uniform weights
    if flat.any():
        w[flat] = valid[flat] / valid[flat].sum(axis=1, keepdims=True)
        s = w.sum(axis=1)
    w /= s[:, None]
    if kn < k:  # tiny graphs: pad to k columns with zero weight
        pad = k - kn
        vn = np.hstack([vn, np.repeat(vn[:, :1], pad, axis=1)])
        w = np.hstack([w, np.zeros((n, pad))])
    return vn, w


def _shared_vertex_edges(vn: np.ndarray, w: np.ndarray, k: int) -> np.ndarray:
    """Graph edges (e, 2) int64, sorted pairs ``i < j``: the node pairs that influence a common vertex."""
    inf = (w > 0)
    a, b = np.triu_indices(k, 1)
    ea = vn[:, a][inf[:, a] & inf[:, b]]
    eb = vn[:, b][inf[:, a] & inf[:, b]]
    e = np.stack([np.minimum(ea, eb), np.maximum(ea, eb)], axis=1)
    e = e[e[:, 0] != e[:, 1]]
    e = np.unique(e, axis=0) if len(e) else np.zeros((0, 2), dtype=np.int64)
    return e.astype(np.int64)


@dataclass
class DeformationGraph:
    """An embedded deformation graph on a triangle mesh.

    Build with :meth:`from_mesh`.

    Attributes
    ----------
    V : (n, 3) float64
        Rest vertex positions.
    node_index : (m,) int64
        Vertex index of every node.
    nodes : (m, 3) float64
        Node positions ``p_j = V[node_index[j]]``.
    vertex_nodes : (n, k) int64
        The ``k`` nodes blended at every vertex.
    vertex_weights : (n, k) float64
        Their weights (rows sum to 1).
    weights : (n, m) csr_matrix
        The same as a sparse vertex-node weight matrix.
    edges : (e, 2) int64
        Undirected graph edges ``i < j``: nodes influencing a common vertex.
    """

    V: np.ndarray
    node_index: np.ndarray
    nodes: np.ndarray
    vertex_nodes: np.ndarray
    vertex_weights: np.ndarray
    weights: sp.csr_matrix
    edges: np.ndarray

    @property
    def n_nodes(self) -> int:
        return len(self.nodes)

    @property
    def k(self) -> int:
        return self.vertex_nodes.shape[1]

    @classmethod
    def from_mesh(
        cls,
        V,
        F,
        *,
        n_nodes: int | None = None,
        spacing: float | None = None,
        k: int = 4,
    ) -> "DeformationGraph":
        """Sample nodes on a mesh and precompute weights and edges.

        Parameters
        ----------
        V : (n, 3) array_like
            Rest vertices.
        F : (f, 3) int array_like
            Triangles.
        n_nodes : int, optional
            Number of nodes (farthest-point sampling). Default when neither
            this nor ``spacing`` is given: ``min(n, max(k + 1, n // 20))``
            capped at 1000.
        spacing : float, optional
            Node spacing (covering radius of the sampling) instead of a count.
        k : int
            Nodes blended per vertex, ``>= 1``.

        Returns
        -------
        DeformationGraph

        Raises
        ------
        ValueError
            On malformed input or when fewer than ``k + 1`` nodes result.
        """
        V = np.ascontiguousarray(V, dtype=np.float64)
        F = np.ascontiguousarray(F, dtype=np.int64)
        if V.ndim != 2 or V.shape[1] != 3 or len(V) == 0 or not np.isfinite(V).all():
            raise ValueError(f"V must be a finite non-empty (n, 3) array, got shape {V.shape}")
        if F.ndim != 2 or F.shape[1] != 3 or F.size == 0 or F.min() < 0 or F.max() >= len(V):
            raise ValueError(f"F must be a non-empty (f, 3) index array into {len(V)} vertices")
        if not (isinstance(k, (int, np.integer)) and k >= 1):
            raise ValueError(f"k must be an integer >= 1, got {k}")
        n = len(V)
        if n_nodes is None and spacing is None:
            n_nodes = int(min(n, 1000, max(k + 1, n // 20)))
        if n_nodes is not None and not k + 1 <= n_nodes <= n:
            raise ValueError(f"n_nodes must be in [k + 1, n] = [{k + 1}, {n}], got {n_nodes}")
        E = mesh_edges(F)
        G = _edge_length_graph(V, E)
        node_index = _cover_components(G, farthest_point_sampling(V, n_nodes, spacing))
        m = len(node_index)
        if m < k + 1:
            raise ValueError(
                f"the graph has {m} nodes but k + 1 = {k + 1} are needed; lower k or the spacing, or raise n_nodes"
            )
        P = V[node_index]
        cand = _candidate_nodes(G, E, node_index)
        vn, w = _blend_weights(V, P, cand, k)
        Wm = sp.coo_matrix((w.ravel(), (np.repeat(np.arange(n), k), vn.ravel())), shape=(n, m)).tocsr()
        return cls(V, node_index.astype(np.int64), P, vn.astype(np.int64), w, Wm, _shared_vertex_edges(vn, w, k))

    def identity(self) -> np.ndarray:
        """The identity deformation ``X`` (m, 3, 4): ``M_j = I``, ``t_j = 0``."""
        X = np.zeros((self.n_nodes, 3, 4))
        X[:, :, :3] = np.eye(3)
        return X

    def rigid_maps(self, Y: np.ndarray) -> np.ndarray:
        """Node maps ``X`` (m, 3, 4) of rigid motions fitted to vertex positions ``Y`` (n, 3).

        Per node ``j``, the rotation and translation that best map the rest
        vertices it influences onto ``Y``, each vertex weighted by its
        blending weight ``w_j(v_i)`` (weighted Procrustes: the rotation
        closest to the weighted covariance, Sorkine & Alexa 2007). A smooth
        motion of the mesh becomes maps with ``Rot = 0``; e.g. the motion of
        the previous frame, applied again, extrapolates rotating parts
        without the shortening of a linear extrapolation of positions.

        Examples
        --------
        >>> import trimesh
        >>> s = trimesh.creation.icosphere(2)
        >>> g = DeformationGraph.from_mesh(s.vertices, s.faces, n_nodes=20)
        >>> c, si = np.cos(0.3), np.sin(0.3)
        >>> R = np.array([[c, -si, 0.0], [si, c, 0.0], [0.0, 0.0, 1.0]])
        >>> Y = s.vertices @ R.T + [0.1, 0.0, 0.0]
        >>> bool(np.allclose(g.deform(g.rigid_maps(Y)), Y))
        True
        """
        Y = np.asarray(Y, dtype=np.float64)
        if Y.shape != self.V.shape or not np.isfinite(Y).all():
            raise ValueError(f"Y must be finite positions of the graph's {len(self.V)} vertices, shape {self.V.shape}; got {Y.shape}")
        W = self.weights  # (n, m)
        mass = np.asarray(W.sum(axis=0)).ravel() + 1e-300  # (m,)
        WT = W.T.tocsr()
        c = (WT @ self.V) / mass[:, None]
        cy = (WT @ Y) / mass[:, None]
        VY = (WT @ (self.V[:, :, None] * Y[:, None, :]).reshape(-1, 9)).reshape(-1, 3, 3)
        S = VY - mass[:, None, None] * (c[:, :, None] * cy[:, None, :])  # sum w (v - c)(y - cy)^T
        R = rotations_newton(S)
        X = np.empty((self.n_nodes, 3, 4))
        X[:, :, :3] = R
        X[:, :, 3] = cy - self.nodes - np.einsum("mab,mb->ma", R, c - self.nodes)
        return X

    def deform(self, X: np.ndarray) -> np.ndarray:
        """Deformed vertices ``Trans(v_i)`` for node maps ``X`` (m, 3, 4) -> (n, 3).

        Examples
        --------
        >>> import trimesh
        >>> s = trimesh.creation.icosphere(2)
        >>> g = DeformationGraph.from_mesh(s.vertices, s.faces, n_nodes=20)
        >>> bool(np.allclose(g.deform(g.identity()), s.vertices))
        True
        """
        X = np.asarray(X, dtype=np.float64)
        if X.shape != (self.n_nodes, 3, 4):
            raise ValueError(f"X must have shape ({self.n_nodes}, 3, 4), got {X.shape}")
        U = self.V[:, None, :] - self.nodes[self.vertex_nodes]  # (n, k, 3)
        Xa = X[self.vertex_nodes]  # (n, k, 3, 4)
        out = np.einsum("nkab,nkb->nka", Xa[..., :3], U) + Xa[..., 3] + self.nodes[self.vertex_nodes]
        return np.einsum("nk,nka->na", self.vertex_weights, out)
