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
(:class:`transplant.transfer.target.TargetTransfer`) places them by the locally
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

from .._util._numba import njit, prange
from ..io.meshio import atomic_path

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
    until none is inside (Ma et al. 2012). A step looks at the ``k = 8``
    points nearest to the centre: the ball passes through the nearest of
    them that is not excluded, and stops shrinking when that one is not
    inside or all ``k`` are excluded.

    Each vertex shrinks its own ball in a compiled loop (:func:`_shrink_balls`,
    vertices in parallel) over a k-d tree whose nodes bound their points by
    a box, a sphere and a slab normal to the points' mean normal
    (:func:`_point_tree`), searching only inside the current ball. Building
    is ``O(n log n)``; a step's search opens about a tree depth of nodes
    near where the ball's sphere meets the surface, whatever the distance of
    its centre. (A k-d tree of splitting cells, ``scipy.spatial.cKDTree``,
    opens a growing share of the surface for a centre a bounding box away
    from it, the first steps.) Memory ``O(n)``: the tree is about 20 floats
    a point.
    """
    V = np.ascontiguousarray(V, dtype=np.float64)
    N = np.ascontiguousarray(N, dtype=np.float64)
    n = len(V)
    diag = float(np.linalg.norm(V.max(axis=0) - V.min(axis=0)))
    excl = np.ascontiguousarray(np.broadcast_to(np.asarray(exclude, dtype=np.float64), (n,)))
    tree = _point_tree(V, N)
    r = np.full(n, diag)
    _shrink_balls(V, N, excl, diag, min(8, n), int(max_iterations), *tree, r)
    return r


_LEAF = 16  #: points per leaf of the k-d tree of :func:`_point_tree`


class _PointTree(NamedTuple):
    """A k-d tree over points with, per node, the box, a bounding sphere and a slab of its points (:func:`_point_tree`).

    Node 0 is the root; node ``j``'s children are ``nodes[j, 2]`` and ``nodes[j, 2] + 1``.
    """

    order: np.ndarray  #: (n,) int64, the input rows in leaf order
    points: np.ndarray  #: (n, 3) float64, the points in leaf order
    nodes: np.ndarray  #: (nodes, 3) int64, first and end row of each node's points, first child (-1: a leaf)
    bounds: np.ndarray  #: (nodes, 15) float64, box (lower, upper corner), sphere (centre, radius), slab (unit normal m, lowest and highest p.m) of each node's points
    tol: float  #: the distances' rounding: a lower bound is trusted only beyond it


def _point_tree(P: np.ndarray, N: np.ndarray | None = None) -> _PointTree:
    """Median-split k-d tree over the rows of ``P`` (n, 3) (compiled build, ``O(n log n)``).

    Parameters
    ----------
    P : (n, 3) float64
        Points.
    N : (n, 3) float64, optional
        Their normals: a leaf's slab is normal to their mean (else to the
        box's shortest side). Any direction gives valid bounds; the mean
        normal of a surface patch gives a thin slab.
    """
    P = np.ascontiguousarray(P, dtype=np.float64)
    perm, box, nodes = _build_tree(P, _LEAF)
    points = np.ascontiguousarray(P[perm])
    normals = np.ascontiguousarray(N[perm], dtype=np.float64) if N is not None else np.zeros_like(points)
    bounds = _node_bounds(points, normals, box, nodes)
    tol = 1e-10 * (float(np.abs(P).max()) + float(np.linalg.norm(P.max(axis=0) - P.min(axis=0))))
    return _PointTree(perm, points, nodes, bounds, tol)


@njit(cache=True, nogil=True)
def _select(perm, P, axis, lo, hi, m):  # pragma: no cover - compiled
    """Reorder ``perm[lo:hi]`` so that ``perm[m]`` has the rank ``m - lo`` of ``P[perm, axis]`` (quickselect)."""
    hi -= 1
    while hi > lo:
        a, b, c = P[perm[lo], axis], P[perm[(lo + hi) // 2], axis], P[perm[hi], axis]
        pivot = max(min(a, b), min(max(a, b), c))  # median of three
        i, j = lo, hi
        while i <= j:
            while P[perm[i], axis] < pivot:
                i += 1
            while P[perm[j], axis] > pivot:
                j -= 1
            if i <= j:
                perm[i], perm[j] = perm[j], perm[i]
                i += 1
                j -= 1
        if m <= j:
            hi = j
        elif m >= i:
            lo = i
        else:
            break


@njit(cache=True, nogil=True)
def _build_tree(P, leaf):  # pragma: no cover - compiled
    """Nodes of the k-d tree of :func:`_point_tree`: split at the median of the box's longest side."""
    n = P.shape[0]
    perm = np.arange(n)
    cap = 2 * (n // ((leaf + 1) // 2) + 1)
    box = np.empty((cap, 6))
    nodes = np.full((cap, 3), -1, dtype=np.int64)
    stack = np.empty(128, dtype=np.int64)
    nodes[0, 0], nodes[0, 1], count, top = 0, n, 1, 1
    stack[0] = 0
    while top:
        top -= 1
        node = stack[top]
        s, e = nodes[node, 0], nodes[node, 1]
        for a in range(3):
            box[node, a] = np.inf
            box[node, 3 + a] = -np.inf
        for t in range(s, e):
            for a in range(3):
                x = P[perm[t], a]
                box[node, a] = min(box[node, a], x)
                box[node, 3 + a] = max(box[node, 3 + a], x)
        if e - s <= leaf:
            continue
        axis = 0
        for a in range(1, 3):
            if box[node, 3 + a] - box[node, a] > box[node, 3 + axis] - box[node, axis]:
                axis = a
        m = (s + e) // 2
        _select(perm, P, axis, s, e, m)
        nodes[node, 2] = count
        nodes[count, 0], nodes[count, 1], nodes[count + 1, 0], nodes[count + 1, 1] = s, m, m, e
        stack[top], stack[top + 1] = count, count + 1
        top += 2
        count += 2
    return perm, box[:count].copy(), nodes[:count].copy()


@njit(cache=True, nogil=True)
def _node_bounds(points, normals, box, nodes):  # pragma: no cover - compiled
    """Each node's box, bounding sphere (about the box's centre) and slab (normal to its points' mean normal)."""
    bounds = np.zeros((nodes.shape[0], 15))
    for j in range(nodes.shape[0]):
        s, e = nodes[j, 0], nodes[j, 1]
        q0, q1, q2 = 0.5 * (box[j, 0] + box[j, 3]), 0.5 * (box[j, 1] + box[j, 4]), 0.5 * (box[j, 2] + box[j, 5])
        m0 = m1 = m2 = 0.0
        rho = 0.0
        for t in range(s, e):
            d0, d1, d2 = points[t, 0] - q0, points[t, 1] - q1, points[t, 2] - q2
            rho = max(rho, np.sqrt(d0 * d0 + d1 * d1 + d2 * d2))
            m0, m1, m2 = m0 + normals[t, 0], m1 + normals[t, 1], m2 + normals[t, 2]
        length = np.sqrt(m0 * m0 + m1 * m1 + m2 * m2)
        if length > 0:
            m0, m1, m2 = m0 / length, m1 / length, m2 / length
        else:  # the shortest side of the box
            a = 0
            for b in range(1, 3):
                if box[j, 3 + b] - box[j, b] < box[j, 3 + a] - box[j, a]:
                    a = b
            m0, m1, m2 = 1.0 if a == 0 else 0.0, 1.0 if a == 1 else 0.0, 1.0 if a == 2 else 0.0
        lo, hi = np.inf, -np.inf
        for t in range(s, e):
            x = points[t, 0] * m0 + points[t, 1] * m1 + points[t, 2] * m2
            lo, hi = min(lo, x), max(hi, x)
        bounds[j, :6] = box[j]
        bounds[j, 6], bounds[j, 7], bounds[j, 8], bounds[j, 9] = q0, q1, q2, rho
        bounds[j, 10], bounds[j, 11], bounds[j, 12], bounds[j, 13], bounds[j, 14] = m0, m1, m2, lo, hi
    return bounds


@njit(cache=True, nogil=True, inline="always")
def _node_d2(bounds, tol, j, c0, c1, c2, limit):  # pragma: no cover - compiled
    """A lower bound of the squared distance from ``c`` to the points of node ``j`` (exact enough above ``limit``).

    The larger of the distance to the node's box and ``a^2 + b^2``, with
    ``a`` the distance to its slab and ``b`` the distance, across the slab's
    normal, from its sphere to ``c``: a surface patch nearly tangent to a
    ball's sphere is within its box's reach but outside the ball. A box
    already beyond ``limit`` is returned as it is.
    """
    g0 = max(bounds[j, 0] - c0, 0.0, c0 - bounds[j, 3])
    g1 = max(bounds[j, 1] - c1, 0.0, c1 - bounds[j, 4])
    g2 = max(bounds[j, 2] - c2, 0.0, c2 - bounds[j, 5])
    d2 = g0 * g0 + g1 * g1 + g2 * g2
    if d2 > limit:
        return d2
    m0, m1, m2 = bounds[j, 10], bounds[j, 11], bounds[j, 12]
    x = c0 * m0 + c1 * m1 + c2 * m2
    a = max(max(bounds[j, 13] - x, 0.0, x - bounds[j, 14]) - tol, 0.0)
    if a * a > limit:
        return a * a
    q0, q1, q2 = bounds[j, 6] - c0, bounds[j, 7] - c1, bounds[j, 8] - c2
    along = q0 * m0 + q1 * m1 + q2 * m2
    l0, l1, l2 = q0 - along * m0, q1 - along * m1, q2 - along * m2
    b = max(np.sqrt(l0 * l0 + l1 * l1 + l2 * l2) - bounds[j, 9] - tol, 0.0)
    return max(d2, a * a + b * b)


@njit(cache=True, nogil=True)
def _nearest_kept(points, nodes, bounds, tol, c0, c1, c2, bound, v0, v1, v2, e, seed, stack, stack_d2):  # pragma: no cover - compiled
    """The point nearest to ``c`` closer than ``bound`` and not closer than ``e`` to ``v``:
    its row of ``points`` and squared distance to ``c`` (-1 and inf if there is none).

    ``seed`` (a row, or -1) is tried first: a point near the answer (a
    neighbouring vertex's) narrows the search from its start. The 15
    parameters are what a compiled kernel takes instead of objects: the
    tree's arrays, the query and excluded points as scalars (no temporary
    arrays per call) and the caller's reusable stacks.
    """
    best, best_d2 = -1, np.inf
    limit = bound * bound * (1.0 + 1e-12)  # a node is skipped only when it is farther by more than rounding
    if seed >= 0:
        d0, d1, d2 = c0 - points[seed, 0], c1 - points[seed, 1], c2 - points[seed, 2]
        q2 = d0 * d0 + d1 * d1 + d2 * d2
        w0, w1, w2 = points[seed, 0] - v0, points[seed, 1] - v1, points[seed, 2] - v2
        if np.sqrt(q2) < bound and np.sqrt(w0 * w0 + w1 * w1 + w2 * w2) >= e:
            best, best_d2 = seed, q2
            limit = q2 * (1.0 + 1e-12)
    top = 1
    stack[0], stack_d2[0] = 0, _node_d2(bounds, tol, 0, c0, c1, c2, limit)
    while top:
        top -= 1
        node = stack[top]
        if stack_d2[top] > limit:
            continue
        if nodes[node, 2] < 0:
            for t in range(nodes[node, 0], nodes[node, 1]):
                d0, d1, d2 = c0 - points[t, 0], c1 - points[t, 1], c2 - points[t, 2]
                q2 = d0 * d0 + d1 * d1 + d2 * d2
                if not q2 < best_d2 or not np.sqrt(q2) < bound:
                    continue
                w0, w1, w2 = points[t, 0] - v0, points[t, 1] - v1, points[t, 2] - v2
                if np.sqrt(w0 * w0 + w1 * w1 + w2 * w2) < e:
                    continue
                best, best_d2 = t, q2
                limit = q2 * (1.0 + 1e-12)
            continue
        a, b = nodes[node, 2], nodes[node, 2] + 1
        da, db = _node_d2(bounds, tol, a, c0, c1, c2, limit), _node_d2(bounds, tol, b, c0, c1, c2, limit)
        if da > db:
            a, b, da, db = b, a, db, da
        # the nearer child is searched first
        if db <= limit:
            stack[top], stack_d2[top] = b, db
            top += 1
        if da <= limit:
            stack[top], stack_d2[top] = a, da
            top += 1
    return best, best_d2


@njit(cache=True, nogil=True)
def _within(points, nodes, bounds, v0, v1, v2, e, out, stack):  # pragma: no cover - compiled
    """The rows of ``points`` closer than ``e`` to ``v``, written to ``out`` as far as it holds them; returns their count."""
    m, top = 0, 1
    stack[0] = 0
    limit = e * e * (1.0 + 1e-12)
    while top:
        top -= 1
        j = stack[top]
        g0 = max(bounds[j, 0] - v0, 0.0, v0 - bounds[j, 3])
        g1 = max(bounds[j, 1] - v1, 0.0, v1 - bounds[j, 4])
        g2 = max(bounds[j, 2] - v2, 0.0, v2 - bounds[j, 5])
        if g0 * g0 + g1 * g1 + g2 * g2 > limit:
            continue
        if nodes[j, 2] < 0:
            for t in range(nodes[j, 0], nodes[j, 1]):
                w0, w1, w2 = points[t, 0] - v0, points[t, 1] - v1, points[t, 2] - v2
                if np.sqrt(w0 * w0 + w1 * w1 + w2 * w2) < e:
                    if m < out.shape[0]:
                        out[m] = t
                    m += 1
            continue
        stack[top], stack[top + 1] = nodes[j, 2], nodes[j, 2] + 1
        top += 2
    return m


@njit(parallel=True, cache=True, nogil=True)
def _shrink_balls(V, N, excl, diag, k, iterations, order, points, nodes, bounds, tol, r):  # pragma: no cover - compiled
    """The shrinking-ball loop of :func:`medial_radius` for every vertex, in parallel; ``r`` (n,) in/out.

    A step's ``k`` points nearest to the centre hold a point that is not
    excluded iff fewer than ``k`` excluded points are nearer than the
    nearest one that is not: each step searches that one point
    (:func:`_nearest_kept`, within the ball) and counts the vertex's
    excluded points (:func:`_within`, once per vertex) nearer than it.
    Vertices run in ``order`` (tree order: neighbouring searches share nodes).
    """
    n = V.shape[0]
    block = 1024
    for chunk in prange((n + block - 1) // block):
        stack = np.empty(256, dtype=np.int64)
        stack_d2 = np.empty(256)
        near = np.empty(64, dtype=np.int64)
        seeds = np.full(iterations, -1, dtype=np.int64)  # the previous vertex's answer at each step
        for i in order[chunk * block:min(n, (chunk + 1) * block)]:
            n0, n1, n2 = N[i, 0], N[i, 1], N[i, 2]
            if not np.sqrt(n0 * n0 + n1 * n1 + n2 * n2) > 0:
                continue
            v0, v1, v2 = V[i, 0], V[i, 1], V[i, 2]
            e = max(excl[i], 1e-300)
            m = _within(points, nodes, bounds, v0, v1, v2, e, near, stack)
            if m > near.shape[0]:
                near = np.empty(2 * m, dtype=np.int64)
                m = _within(points, nodes, bounds, v0, v1, v2, e, near, stack)
            ri = r[i]
            for step in range(iterations):
                c0, c1, c2 = v0 - ri * n0, v1 - ri * n1, v2 - ri * n2
                u, u_d2 = _nearest_kept(points, nodes, bounds, tol, c0, c1, c2, ri * (1.0 - 1e-9),
                                        v0, v1, v2, e, seeds[step], stack, stack_d2)
                if u < 0:
                    break  # no point that is not excluded inside the ball
                seeds[step] = u
                if m >= k:
                    closer = 0
                    for q in range(m):
                        t = near[q]
                        d0, d1, d2 = c0 - points[t, 0], c1 - points[t, 1], c2 - points[t, 2]
                        closer += d0 * d0 + d1 * d1 + d2 * d2 < u_d2
                    if closer >= k:
                        break  # the k points nearest to the centre are excluded
                w0, w1, w2 = points[u, 0] - v0, points[u, 1] - v1, points[u, 2] - v2
                # three-term sums in the order of numpy's einsum: the radii of the vectorised formula, bit for bit
                depth = 2.0 * ((-w0 * n0 + -w2 * n2) + -w1 * n1)
                r_new = ((w0 * w0 + w2 * w2) + w1 * w1) / max(depth, 1e-300)
                if not r_new < ri:
                    break  # the same ball again: every further step would repeat this one
                ri = r_new
            r[i] = ri


def _edges(F: np.ndarray, n: int) -> np.ndarray:
    """Unique undirected edges ``(e, 2)`` int64 of the triangles ``F`` into ``n`` vertices, ``i < j``, sorted.

    The edges of :func:`transplant.geometry.mesh.edges`, from one sort of ``i n + j``
    (int64) instead of a sort of rows.
    """
    F = np.asarray(F, dtype=np.int64)
    a = np.concatenate([F[:, 0], F[:, 1], F[:, 2]])
    b = np.concatenate([F[:, 1], F[:, 2], F[:, 0]])
    key = np.minimum(a, b) * np.int64(n) + np.maximum(a, b)
    del a, b
    key.sort()
    key = key[np.r_[True, key[1:] != key[:-1]]]
    return np.stack(np.divmod(key, np.int64(n)), axis=1)


def _hops(F: np.ndarray, n: int, k: int):
    """Boolean sparse (n, n) CSR with sorted indices: vertices at most ``k`` edges apart on the mesh ``F``.

    Row ``i`` holds the ``k``-ring of vertex ``i``: ``O(n k^2)`` entries on a
    mesh of bounded valence.
    """
    import scipy.sparse as sp

    E = _edges(F, n)
    A = sp.coo_matrix((np.ones(2 * len(E), dtype=bool), (np.r_[E[:, 0], E[:, 1]], np.r_[E[:, 1], E[:, 0]])), shape=(n, n))
    A = (A + sp.identity(n, dtype=bool, format="csr")).tocsr()
    R = A
    for _ in range(k - 1):
        R = (R @ A).astype(bool)
    R = R.tocsr()
    R.eliminate_zeros()
    R.sort_indices()
    return R


@njit(cache=True, nogil=True)
def _in_row(indptr, indices, i, j):  # pragma: no cover - compiled
    """Whether column ``j`` is stored in row ``i`` of a CSR matrix with sorted indices (binary search)."""
    lo, hi = indptr[i], indptr[i + 1]
    while lo < hi:
        mid = (lo + hi) // 2
        if indices[mid] < j:
            lo = mid + 1
        else:
            hi = mid
    return lo < indptr[i + 1] and indices[lo] == j


@njit(cache=True, nogil=True)
def _agreeing_neighbours(E, gap, P, ok, h_R, corners, max_jump, far, R_indptr, R_indices, count):  # pragma: no cover - compiled
    """Count, for every target vertex ``a``, the neighbours ``b`` that pass and bind near ``a``'s bound point.

    ``b`` counts for ``a`` when ``ok[b]`` (distance and normal tests), the
    bound points are within ``max_jump (gap + h_R[a])`` and either the edge is
    longer than ``far h_R[a]`` or some corner of ``b``'s triangle is within
    the rings of ``R`` of some corner of ``a``'s. Both directions of every
    edge of ``E`` (e, 2); ``count`` (nt,) is incremented in place.
    """
    for e in range(E.shape[0]):
        g = gap[e]
        for a, b in ((E[e, 0], E[e, 1]), (E[e, 1], E[e, 0])):
            if not ok[b]:
                continue
            d0, d1, d2 = P[a, 0] - P[b, 0], P[a, 1] - P[b, 1], P[a, 2] - P[b, 2]
            if not np.sqrt(d0 * d0 + d1 * d1 + d2 * d2) <= max_jump * (g + h_R[a]):
                continue
            close = g > far * h_R[a]
            for x in range(3):
                for y in range(3):
                    if not close and _in_row(R_indptr, R_indices, corners[a, x], corners[b, y]):
                        close = True
            if close:
                count[a] += 1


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

    Notes
    -----
    Precomputed once per target, then tested: closest points (libigl AABB
    tree), normals, edges (one sort of int64 keys), feature sizes
    (:func:`medial_radius`), ``M_R``'s ``rings``-ring matrix (CSR,
    ``O(n rings^2)``); the neighbourhood test is one compiled pass over the
    target's edges (:func:`_agreeing_neighbours`). Time ``O(nt log nt)``,
    memory ``O(nt)``.
    """
    from ..geometry.mesh import vertex_normals

    nt = len(V_T)
    dist, tri, bary, _ = _closest(V_R, F_R, V_T)
    NT = vertex_normals(V_T, F_T)
    NR = vertex_normals(V_R, F_R)
    corners = F_R[tri]
    nR = np.einsum("ck,cka->ca", bary, NR[corners])
    nR /= np.maximum(np.linalg.norm(nR, axis=1, keepdims=True), 1e-300)
    E = _edges(F_T, nt)
    elen = np.linalg.norm(V_T[E[:, 0]] - V_T[E[:, 1]], axis=1)
    deg = np.bincount(E.ravel(), minlength=nt).astype(np.float64)
    h_T = np.bincount(E.ravel(), weights=np.repeat(elen, 2), minlength=nt) / np.maximum(deg, 1.0)
    lfs = np.maximum(medial_radius(V_T, NT, 2.0 * h_T), h_T)
    near = dist <= max_distance * lfs
    normal = np.einsum("ij,ij->i", NT, nR) >= np.cos(np.radians(max_angle))
    # neighbourhood: both directions of every target edge, one compiled pass over the edges
    tri_e = V_R[F_R]
    h_R = np.mean(np.linalg.norm(tri_e - np.roll(tri_e, 1, axis=1), axis=2), axis=1)[tri]  # (nt,)
    P = np.einsum("ck,cka->ca", bary, V_R[corners])
    R = _hops(F_R, len(V_R), int(rings))
    count = np.zeros(nt, dtype=np.int64)
    _agreeing_neighbours(E, elen, P, near & normal, h_R, corners, float(max_jump), float(int(rings) - 1),
                         R.indptr.astype(np.int64), R.indices.astype(np.int64), count)
    frac = count / np.maximum(deg, 1.0)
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
