"""Robust deformable registration of a source frame onto a target mesh.

Süßmuth, Zollhöfer & Greiner (2010), Sec. 3, in three phases:

1. **Pre-alignment** (:func:`transplant.rigid.prealign`): a user-given 4x4
   similarity, or an automatic one (PCA hypotheses + trimmed similarity ICP).
2. **Coarse non-rigid registration** with an embedded deformation graph
   (:class:`transplant.deformation_graph.DeformationGraph`): Gauss-Newton on
   the 12 affine unknowns per node minimising

   .. math::

       E_{reg2} = w_{dist} \\sum_i f_P(\\mathrm{Trans}(v_i))^2
                + w_{rot} \\sum_j \\mathrm{Rot}(n_j)
                + w_{con} \\sum_{(i,j)} \\mathrm{Con}(e_{ij}),

   with ``f_P`` the target's Hermite-RBF signed distance (target vertices and
   vertex normals), plus a target-to-source term (see *Deviations*),
   ``w_con = 30`` (paper: 10) and ``w_rot = 10`` (paper: 1; both in another
   unit, see :func:`register`) and ``w_dist`` doubling each step from 1/128
   to 32 (the schedule of Li et al. 2008), then further steps at the top
   weight until converged. The data term runs on an evenly spread subset of
   the vertices (about ten per node, each weighted by the number of vertices
   it stands for), so a step costs the same for any mesh size.
   Correspondences are pruned with the tests of Sec. 2: the
   pseudo-correspondence farther than ``prune_distance`` target point
   spacings from the nearest target point, or the angle between the deformed
   mesh's vertex normal and the HRBF gradient above ``prune_angle``.
3. **Final warp** (:class:`transplant.track.Tracker`, Sec. 2): ARAP +
   point-to-plane against the same ``f_P`` registers the small-scale detail.
   Its rest shape is the coarse result: the remaining motion from there is
   small and local, and ARAP then preserves the coarse result's (already
   target-like) proportions instead of pulling back towards the source's.

**Frame of the target and units.** The pre-alignment ``P`` (source ->
target similarity) maps the target into the source's frame, ``P^{-1}(V_T)``,
and all phases run there in normalised coordinates ``(x - c) / D``, ``c``
the bounding-box centre and ``D`` the bounding-box diagonal of the mapped
target; results are mapped back to target coordinates by ``P``. The
weights (``w_dist``, ``w_con``; ``Rot`` is unitless) therefore mean the
same in any unit, and a target given in other units or another placement,
``S(V_T)`` with the matching pre-alignment ``S P``, lands in exactly the
same normalised coordinates: the result is ``S`` of the result on ``V_T``
(the target's HRBF is fitted in those coordinates when not given; a given
one is seen through ``P``, :class:`NormalisedSDF`).

**Data term.** The residual per vertex is ``f / |grad f|`` with the unit
normal ``grad f / |grad f|`` as its Jacobian direction (first-order distance
to the zero set; equals ``f`` for an exact signed distance), which keeps the
point-to-plane behaviour of Sec. 2 also where the HRBF is not a unit-slope
distance. The angle test uses the gradient at the current position.

**Deviations from the paper** (each measured on the demo pairs of
:func:`transplant.demo.make_demo`, seed 0, as the mean correspondence error
against ``true_correspondence`` in units of the target's bounding-box
diagonal):

* *Projected pseudo-correspondences* (``projection_steps``). The paper's
  ``x - f n`` is the first-order estimate of the closest target point. In
  tracking (Sec. 2) ``|f|`` is small; in registration the source starts up
  to 14% of the diagonal away, where that estimate misses the surface by
  more than 3 spacings of a dense target, so the hole test prunes valid
  correspondences (11% in the first step on the 11K -> 53K pair, error
  5.9%; 4.8% on seed 3 of the 3K -> 9K pair). The hole test here uses
  Newton steps ``x <- x - f g / |g|^2`` onto the zero set (the first one is
  the paper's estimate), so it tests for holes rather than for distance; the
  threshold stays the paper's 3 target spacings.
* *Coarse target chosen by accuracy* (``coarse_levels_skip='auto'``): the
  coarse stage leaves out as many of the HRBF's finest levels as it can
  while the truncated distance's zero set still passes the hole test at the
  target's own points (:func:`coarse_skip`). A fixed number of levels is no
  fixed length scale: without its finest level the HRBF of a 1200-vertex
  target has 11 centres and a zero set 2.6% of the diagonal off the target
  (600 -> 1200 pair: 41% error, 8.5% off the surface); ``'auto'`` keeps all
  levels there and leaves out one on the 3K -> 9K and 11K -> 53K targets.
* *Target-to-source term* (``w_reverse``): ``E_dist2`` only pulls source
  vertices onto the target; a source smaller than the target (the demo's is
  about 20% shorter) can leave parts of it uncovered. Evenly spread target
  samples ``q`` with normals ``n_q`` add
  ``w_dist w_reverse sum_q w_q (n_q . (y(q) - q))^2``, ``y(q)`` the nearest
  deformed source vertex (recomputed every step; pruned at source boundary
  vertices and by the angle test), with the weights ``w_q`` summing to the
  source vertex count so that both directions weigh alike.
* ``w_con = 30`` instead of 10 (see :func:`register`).

**Solver.** The block sparsity of ``J^T J`` (12x12 blocks for node pairs that
share a vertex or an edge; unknowns node-major, so the blocks are dense) never
changes: it is built once, CHOLMOD analyses it once (supernodal, METIS
ordering; :class:`transplant.solve.SPDSolver`), and every Gauss-Newton step
only refactorises the new values, written straight into the fixed CSC data
array. The data term's blocks come from one fixed sparse operator applied to
the six distinct entries of ``n_i n_i^T`` per data vertex (the blending
products never change). A step that raises the energy (at the same weight
and active set) is rejected and retried with more Levenberg damping; the
damping follows the steps' gain ratios (Nielsen 1999).

References
----------
.. [1] C. Süßmuth, M. Zollhöfer, G. Greiner, "Animation transplantation",
   Computer Animation and Virtual Worlds 21 (2010), Secs. 2 and 3.
.. [2] R. W. Sumner, J. Schmid, M. Pauly, "Embedded deformation for shape
   manipulation", ACM SIGGRAPH 2007 (Rot, Con; Eqs. 5-6).
.. [3] H. Li, R. W. Sumner, M. Pauly, "Global correspondence optimization
   for non-rigid registration of depth scans", SGP 2008 (weight schedule).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from .deformation_graph import DeformationGraph, farthest_point_sampling
from .mesh import bbox_diagonal, boundary_vertices, validate_mesh, vertex_normals
from .rigid import PrealignResult, prealign
from .track import prune_masks
from .solve import SPDSolver

__all__ = ["RegistrationResult", "GraphRegistration", "CoarseResult", "register", "surface_distance", "data_subset"]

log = logging.getLogger(__name__)


class NormalisedSDF:
    """A signed-distance object seen in normalised coordinates ``y = (x - c) / D``.

    Wraps any object with the HRBF interface (``evaluate``, ``points``,
    ``spacing``, ``nearest_point_distance``). Without ``frame`` the wrapped
    object is defined in the coordinates ``x``; with ``frame``, a similarity
    ``x -> s R x + t`` (:class:`transplant.rigid.Similarity`), it is defined
    in ``frame(x)``: distances are divided by ``s D`` and gradients turned
    by ``R^T``, so the wrapped distance is seen exactly as if it had been
    fitted in ``x``.
    """

    def __init__(self, sdf, centre: np.ndarray, diag: float, frame=None):
        self.sdf = sdf
        self.centre = np.asarray(centre, dtype=np.float64)
        self.diag = float(diag)
        self.frame = frame
        scale = 1.0 if frame is None else float(frame.scale)
        self._unit = scale * self.diag
        P = np.asarray(sdf.points, dtype=np.float64)
        if frame is not None:
            P = ((P - frame.translation) @ frame.rotation) / scale
        self.points = (P - self.centre) / self.diag
        self.spacing = float(sdf.spacing) / self._unit

    def _outer(self, X) -> np.ndarray:
        Xt = np.asarray(X) * self.diag + self.centre
        return Xt if self.frame is None else self.frame.apply(Xt)

    def evaluate(self, X, max_level=None):
        Xt = self._outer(X)
        f, g = self.sdf.evaluate(Xt) if max_level is None else self.sdf.evaluate(Xt, max_level=max_level)
        g = np.asarray(g)
        if self.frame is not None:
            g = g @ self.frame.rotation
        return np.asarray(f) / self._unit, g

    def value(self, X, max_level=None):
        return self.evaluate(X, max_level)[0]

    def gradient(self, X, max_level=None):
        return self.evaluate(X, max_level)[1]

    def nearest_point_distance(self, X):
        return np.asarray(self.sdf.nearest_point_distance(self._outer(X))) / self._unit


class SmoothedSDF:
    """The coarse part of a hierarchical distance: ``sdf.evaluate(X, max_level=max_level)``.

    Wraps an HRBF (or :class:`NormalisedSDF` of one) so that the coarse
    registration stage sees the target without its finest levels, i.e.
    without the small-scale detail they carry (``max_level=None``: all
    levels). ``points`` and ``nearest_point_distance`` are the wrapped
    object's; ``spacing``, the unit of the hole test, may be overridden.
    """

    def __init__(self, sdf, max_level: int | None, spacing: float | None = None):
        self.sdf = sdf
        self.max_level = None if max_level is None else int(max_level)
        self.points = sdf.points
        self.spacing = sdf.spacing if spacing is None else float(spacing)

    def evaluate(self, X):
        if self.max_level is None:
            return self.sdf.evaluate(X)
        return self.sdf.evaluate(X, max_level=self.max_level)

    def value(self, X):
        return self.evaluate(X)[0]

    def gradient(self, X):
        return self.evaluate(X)[1]

    def nearest_point_distance(self, X):
        return self.sdf.nearest_point_distance(X)


@dataclass
class CoarseResult:
    """Outcome of the deformation-graph stage (:meth:`GraphRegistration.run`).

    Attributes
    ----------
    X : (m, 3, 4) float64
        Node affine maps ``[M_j | t_j]``.
    V : (n, 3) float64
        Deformed vertices ``Trans(v_i)``.
    steps : list of dict
        Per accepted Gauss-Newton step: ``w_dist``, ``E_dist``, ``E_rot``,
        ``E_con``, ``E`` (weighted total at the step's weight), ``rms``
        (RMS data residual of active vertices), ``pruned_distance``,
        ``pruned_angle``, ``damping``.
    converged : bool
    """

    X: np.ndarray
    V: np.ndarray
    steps: list
    converged: bool


class _Linearisation(NamedTuple):
    """The data term at one state (internal)."""

    Y: np.ndarray  # (n, 3) deformed vertices, all of them
    r: np.ndarray  # (s,) residuals at the data vertices, 0 where pruned
    N: np.ndarray  # (s, 3) unit gradients, 0 where pruned
    far: np.ndarray  # (s,) bool
    bad: np.ndarray  # (s,) bool
    r_raw: np.ndarray  # (s,) residuals before pruning
    rev: "_Reverse | None" = None  # target-to-source term, None when unused


class _Reverse(NamedTuple):
    """The target-to-source term at one state (internal)."""

    nearest: np.ndarray  # (t,) nearest deformed source vertex of every target sample
    r: np.ndarray  # (t,) residuals n_q . (y_i - q), 0 where pruned
    active: np.ndarray  # (t,) bool


class GraphRegistration:
    """Gauss-Newton solver for ``E_reg2`` over one deformation graph.

    Precomputes what does not change: the block sparsity pattern of the
    normal equations and its CHOLMOD analysis, the constant ``Con`` Hessian,
    and two fixed sparse operators that turn the per-vertex unit normals
    into the data term's Hessian blocks and gradient. Coordinates are
    whatever the graph and ``sdf`` share (:func:`register` passes normalised
    ones).

    The data term may run on a subset of the vertices (``data_vertices``),
    each weighted by the number of vertices it stands for (``data_weights``),
    so that the energy keeps its meaning: with a few hundred nodes a few
    thousand evenly spread vertices determine the node maps as well as all
    of them do, and the per-step cost (one distance evaluation per data
    vertex) no longer grows with the mesh.

    Parameters
    ----------
    graph : DeformationGraph
    F : (f, 3) int64
        Faces of the source mesh (for the deformed normals of the angle test).
    w_rot, w_con : float
        Weights of ``Rot`` and ``Con`` (paper: 1 and 10).
    damping : float
        Minimal Levenberg damping, relative to the mean diagonal of ``J^T J``.
    data_vertices : (s,) int array_like, optional
        Vertices of the data term (distinct indices); default all.
    data_weights : (s,) float array_like, optional
        Their weights in ``E_dist2``; default ``n / s`` each (all ones when
        every vertex is used).
    reverse_points, reverse_normals : (t, 3) array_like, optional
        Target samples ``q`` and their normals for the target-to-source term
        ``sum_q w_q (n_q . (y(q) - q))^2`` (``y(q)``: nearest deformed
        vertex, re-found at every linearisation; pruned at mesh boundary
        vertices and where ``n_q`` and the deformed vertex normal differ by
        more than ``prune_angle``). Default: no such term.
    reverse_weights : (t,) array_like, optional
        ``w_q``; default ``n / t`` each.
    solver_options : dict, optional
        Keyword arguments of :class:`transplant.solve.SPDSolver`; default
        ``mode='supernodal', ordering='metis'``: the factor of the
        ``12 m x 12 m`` system is dense in 12-column node blocks, which the
        supernodal (BLAS-3) factorisation exploits.
    projection_steps : int
        Newton steps ``x <- x - f g / |g|^2`` that place the hole test's
        pseudo-correspondence on the zero set, ``>= 1`` (1: the paper's
        first-order ``x - f n``).

    References
    ----------
    Sumner et al. 2007, Sec. 4 (Gauss-Newton on the graph); Süßmuth et al.
    2010, Sec. 3.
    """

    def __init__(
        self,
        graph: DeformationGraph,
        F: np.ndarray,
        *,
        w_rot: float = 1.0,
        w_con: float = 10.0,
        damping: float = 1e-4,
        data_vertices=None,
        data_weights=None,
        reverse_points=None,
        reverse_normals=None,
        reverse_weights=None,
        solver_options: dict | None = None,
        projection_steps: int = 1,
    ):
        self.projection_steps = int(projection_steps)
        if self.projection_steps < 1:
            raise ValueError(f"projection_steps must be >= 1, got {projection_steps}")
        if not (w_rot >= 0 and w_con >= 0 and np.isfinite(w_rot) and np.isfinite(w_con)):
            raise ValueError(f"w_rot and w_con must be finite and >= 0, got {w_rot}, {w_con}")
        if not damping > 0:
            raise ValueError(f"damping must be > 0, got {damping}")
        self.graph = graph
        self.F = np.ascontiguousarray(F, dtype=np.int64)
        self.w_rot = float(w_rot)
        self.w_con = float(w_con)
        self.damping = float(damping)
        self.solver_options = dict(mode="supernodal", ordering="metis") if solver_options is None else dict(solver_options)
        g = graph
        n, k, m = len(g.V), g.k, g.n_nodes
        self.n, self.k, self.m = n, k, m
        if data_vertices is None:
            idx = np.arange(n, dtype=np.int64)
        else:
            idx = np.asarray(data_vertices, dtype=np.int64).ravel()
            if idx.size == 0 or idx.min() < 0 or idx.max() >= n or len(np.unique(idx)) != idx.size:
                raise ValueError(f"data_vertices must be distinct vertex indices in [0, {n}), got {idx.size} entries")
        s = len(idx)
        if data_weights is None:
            wd = np.full(s, n / s)
        else:
            wd = np.asarray(data_weights, dtype=np.float64).ravel()
            if wd.shape != (s,) or not np.isfinite(wd).all() or (wd < 0).any():
                raise ValueError(f"data_weights must be {s} finite non-negative numbers, got shape {wd.shape}")
        self.data_index = idx
        self.data_weights = wd
        self.s = s
        vn = g.vertex_nodes[idx]
        # blending vectors wu[i, a] = w_ia [v_i - p_a, 1]  (s, k, 4)
        U = np.concatenate([g.V[idx, None, :] - g.nodes[vn], np.ones((s, k, 1))], axis=2)
        wu = g.vertex_weights[idx, :, None] * U
        self.wu = wu
        # block pattern: diagonal, graph edges (both ways), node pairs of every vertex
        aa, bb = np.meshgrid(np.arange(k), np.arange(k), indexing="ij")
        aa, bb = aa.ravel(), bb.ravel()
        vall = g.vertex_nodes
        e = g.edges
        keys = np.concatenate(
            [np.arange(m) * (m + 1), (vall[:, aa] * m + vall[:, bb]).ravel(), e[:, 0] * m + e[:, 1], e[:, 1] * m + e[:, 0]]
        )
        ukeys = np.unique(keys)
        self.nb = len(ukeys)
        bi, bj = np.divmod(ukeys, m)
        self.diag_bid = np.searchsorted(ukeys, np.arange(m) * (m + 1))
        # block data -> CSC data permutation (fixed pattern, analysed once)
        indptr = np.searchsorted(bi, np.arange(m + 1))
        probe = np.arange(1, self.nb * 144 + 1, dtype=np.float64).reshape(self.nb, 12, 12)
        C = sp.bsr_matrix((probe, bj, indptr), shape=(12 * m, 12 * m)).tocsc()
        C.sort_indices()
        if C.nnz != self.nb * 144:  # pragma: no cover - scipy conversion invariant
            raise RuntimeError("block pattern conversion lost entries")
        self._perm = C.data.astype(np.int64) - 1
        self._indices = C.indices.copy()
        self._indptr = C.indptr.copy()
        # data Hessian operator: block (a, b) of J^T J at entry
        # ((alpha, beta), (gamma, delta)) is sum_i G_i[alpha, gamma] wu_ia[beta] wu_ib[delta]
        # with G_i = n_i n_i^T; the wu products are fixed, so one sparse
        # (nb * 16, s) matrix maps the six distinct entries of G to all blocks
        vbid = np.searchsorted(ukeys, (vn[:, aa] * m + vn[:, bb]))  # (s, k k)
        outer = wu[:, aa, :, None] * wu[:, bb, None, :]  # (s, k k, 4, 4)
        rows = vbid[:, :, None] * 16 + np.arange(16)
        cols = np.broadcast_to(np.arange(s)[:, None, None], rows.shape)
        self._T_hess = sp.csr_matrix((outer.reshape(-1), (rows.reshape(-1), cols.reshape(-1))), shape=(self.nb * 16, s))
        self._T_hess.sum_duplicates()
        iu, ju = np.triu_indices(3)
        self._g_pairs = (iu, ju)
        sym = np.zeros((3, 3), dtype=np.int64)
        sym[iu, ju] = np.arange(6)
        sym[ju, iu] = np.arange(6)
        self._g_sym = sym
        # data gradient operator: node a, entry (alpha, beta) is sum_i (r n)_i[alpha] wu_ia[beta]
        rows = vn[:, :, None] * 4 + np.arange(4)
        cols = np.broadcast_to(np.arange(s)[:, None, None], rows.shape)
        self._T_grad = sp.csr_matrix((wu.reshape(-1), (rows.reshape(-1), cols.reshape(-1))), shape=(4 * m, s))
        self._T_grad.sum_duplicates()
        # Con: constant Hessian blocks and residual data, both edge directions
        src = np.concatenate([e[:, 0], e[:, 1]])
        dst = np.concatenate([e[:, 1], e[:, 0]])
        self._con_src, self._con_dst = src, dst
        dt = np.concatenate([g.nodes[dst] - g.nodes[src], np.ones((len(src), 1))], axis=1)  # [p_j - p_i, 1]
        self._con_dt = dt
        self._con_dp = g.nodes[src] - g.nodes[dst]
        # Con gradient scatter: rows of (m, 12) from the 2e edge terms
        ne = len(src)
        self._con_scatter_i = sp.csr_matrix((np.ones(ne), (src, np.arange(ne))), shape=(m, ne))
        self._con_scatter_j = sp.csr_matrix((np.ones(ne), (dst, np.arange(ne))), shape=(m, ne))
        self._init_reverse(reverse_points, reverse_normals, reverse_weights, ukeys, aa, bb)
        et = np.array([0.0, 0.0, 0.0, 1.0])
        I3 = np.eye(3)
        Hc = np.zeros((self.nb, 12, 12))
        blk_ii = np.einsum("ac,eb,ed->eabcd", I3, dt, dt).reshape(-1, 12, 12)
        blk_jj = np.kron(I3, np.outer(et, et))
        blk_ij = -np.einsum("ac,eb,d->eabcd", I3, dt, et).reshape(-1, 12, 12)
        bid_ii = self.diag_bid[src]
        bid_jj = self.diag_bid[dst]
        bid_ij = np.searchsorted(ukeys, src * m + dst)
        bid_ji = np.searchsorted(ukeys, dst * m + src)
        np.add.at(Hc, bid_ii, blk_ii)
        np.add.at(Hc, bid_jj, np.broadcast_to(blk_jj, (len(src), 12, 12)))
        np.add.at(Hc, bid_ij, blk_ij)
        np.add.at(Hc, bid_ji, blk_ij.transpose(0, 2, 1))
        self._H_con = Hc
        self._solver: SPDSolver | None = None

    def _init_reverse(self, Q, NQ, WQ, ukeys, aa, bb) -> None:
        """Precompute the target-to-source term (operators over all vertices)."""
        self.has_reverse = Q is not None
        if not self.has_reverse:
            return
        g, n, m = self.graph, self.n, self.m
        Q = np.ascontiguousarray(Q, dtype=np.float64)
        NQ = np.ascontiguousarray(NQ, dtype=np.float64)
        if Q.ndim != 2 or Q.shape[1] != 3 or len(Q) == 0 or NQ.shape != Q.shape or not (np.isfinite(Q).all() and np.isfinite(NQ).all()):
            raise ValueError(f"reverse_points and reverse_normals must be finite (t, 3) arrays of one shape, got {Q.shape}, {NQ.shape}")
        nq = np.linalg.norm(NQ, axis=1)
        if not (nq > 0).all():
            raise ValueError("reverse_normals must be non-zero")
        t = len(Q)
        WQ = np.full(t, n / t) if WQ is None else np.asarray(WQ, dtype=np.float64).ravel()
        if WQ.shape != (t,) or not np.isfinite(WQ).all() or (WQ < 0).any():
            raise ValueError(f"reverse_weights must be {t} finite non-negative numbers, got shape {WQ.shape}")
        self.rev_points, self.rev_normals, self.rev_weights = Q, NQ / nq[:, None], WQ
        iu, ju = np.triu_indices(3)
        self._rev_G6 = self.rev_normals[:, iu] * self.rev_normals[:, ju] * WQ[:, None]  # (t, 6)
        self.boundary = boundary_vertices(self.F, n)
        vn = g.vertex_nodes
        U = np.concatenate([g.V[:, None, :] - g.nodes[vn], np.ones((n, self.k, 1))], axis=2)
        wu = g.vertex_weights[:, :, None] * U  # (n, k, 4)
        vbid = np.searchsorted(ukeys, vn[:, aa] * m + vn[:, bb])
        outer = wu[:, aa, :, None] * wu[:, bb, None, :]
        rows = vbid[:, :, None] * 16 + np.arange(16)
        cols = np.broadcast_to(np.arange(n)[:, None, None], rows.shape)
        self._T_hess_rev = sp.csr_matrix((outer.reshape(-1), (rows.reshape(-1), cols.reshape(-1))), shape=(self.nb * 16, n))
        self._T_hess_rev.sum_duplicates()
        rows = vn[:, :, None] * 4 + np.arange(4)
        cols = np.broadcast_to(np.arange(n)[:, None, None], rows.shape)
        self._T_grad_rev = sp.csr_matrix((wu.reshape(-1), (rows.reshape(-1), cols.reshape(-1))), shape=(4 * m, n))
        self._T_grad_rev.sum_duplicates()

    def _reverse(self, Y: np.ndarray, VN: np.ndarray, cos_max: float) -> _Reverse:
        """Nearest deformed vertex of every target sample, residuals and active set."""
        _, i = cKDTree(Y).query(self.rev_points, workers=-1)
        i = np.asarray(i, dtype=np.int64)
        r = np.einsum("ij,ij->i", self.rev_normals, Y[i] - self.rev_points)
        active = ~self.boundary[i] & (np.einsum("ij,ij->i", self.rev_normals, VN[i]) >= cos_max)
        return _Reverse(i, np.where(active, r, 0.0), active)

    def reverse_residuals(self, Y: np.ndarray, R: _Reverse) -> np.ndarray:
        """Residuals (t,) of the reverse term at vertices ``Y`` with the correspondences of ``R``."""
        r = np.einsum("ij,ij->i", self.rev_normals, Y[R.nearest] - self.rev_points)
        return np.where(R.active, r, 0.0)

    def _reverse_hessian(self, R: _Reverse) -> np.ndarray:
        G6 = np.zeros((self.n, 6))
        np.add.at(G6, R.nearest[R.active], self._rev_G6[R.active])
        HB = (self._T_hess_rev @ G6).reshape(self.nb, 4, 4, 6)
        H = HB[..., self._g_sym]
        return np.ascontiguousarray(H.transpose(0, 3, 1, 4, 2)).reshape(self.nb, 144)

    def _reverse_gradient(self, R: _Reverse) -> np.ndarray:
        rn = np.zeros((self.n, 3))
        np.add.at(rn, R.nearest, (R.r * self.rev_weights)[:, None] * self.rev_normals)
        gb = (self._T_grad_rev @ rn).reshape(self.m, 4, 3)
        return np.ascontiguousarray(gb.transpose(0, 2, 1)).reshape(self.m, 12)

    def reverse_energy(self, r: np.ndarray) -> float:
        """``sum_q w_q r_q^2`` over the target samples."""
        return float(self.rev_weights @ (r * r)) if self.has_reverse else 0.0

    # ----------------------------------------------------------------- terms
    def _con(self, X: np.ndarray):
        """Con gradient (m, 12) and energy."""
        r = np.einsum("eab,eb->ea", X[self._con_src], self._con_dt) - X[self._con_dst][:, :, 3] + self._con_dp
        gi = (r[:, :, None] * self._con_dt[:, None, :]).reshape(-1, 12)
        grad = self._con_scatter_i @ gi
        grad.reshape(self.m, 3, 4)[:, :, 3] -= self._con_scatter_j @ r
        return grad, float(np.sum(r * r))

    def _rot(self, X: np.ndarray):
        """Rot residuals' Gauss-Newton Hessian (m, 12, 12), gradient (m, 12), energy."""
        M = X[:, :, :3]
        c = [M[:, :, 0], M[:, :, 1], M[:, :, 2]]
        m = self.m
        r = np.stack(
            [
                np.einsum("ij,ij->i", c[0], c[1]),
                np.einsum("ij,ij->i", c[1], c[2]),
                np.einsum("ij,ij->i", c[2], c[0]),
                np.einsum("ij,ij->i", c[0], c[0]) - 1.0,
                np.einsum("ij,ij->i", c[1], c[1]) - 1.0,
                np.einsum("ij,ij->i", c[2], c[2]) - 1.0,
            ],
            axis=1,
        )
        J = np.zeros((m, 6, 3, 4))  # d r / d X[alpha, beta]
        J[:, 0, :, 0], J[:, 0, :, 1] = c[1], c[0]
        J[:, 1, :, 1], J[:, 1, :, 2] = c[2], c[1]
        J[:, 2, :, 2], J[:, 2, :, 0] = c[0], c[2]
        J[:, 3, :, 0] = 2.0 * c[0]
        J[:, 4, :, 1] = 2.0 * c[1]
        J[:, 5, :, 2] = 2.0 * c[2]
        J = J.reshape(m, 6, 12)
        H = np.matmul(J.transpose(0, 2, 1), J)
        grad = np.einsum("mri,mr->mi", J, r)
        return H, grad, float(np.sum(r * r))

    def _linearise(self, sdf, X: np.ndarray, prune_distance: float, prune_angle: float) -> _Linearisation:
        Y = self.graph.deform(X)
        idx = self.data_index
        Yd = Y[idx]
        f, gr = sdf.evaluate(Yd)
        f = np.asarray(f, dtype=np.float64)
        gr = np.asarray(gr, dtype=np.float64)
        gn = np.linalg.norm(gr, axis=1)
        flat = ~(gn > 1e-12)
        gn = np.where(flat, 1.0, gn)
        r_raw = f / gn
        N = gr / gn[:, None]
        pc = Yd - r_raw[:, None] * N
        pc = project_to_zero_set(sdf.evaluate, pc, self.projection_steps - 1)
        VN = vertex_normals(Y, self.F)
        cos_max = np.cos(np.radians(prune_angle))
        far, bad_angle = prune_masks(sdf, pc, VN[idx], N, prune_distance, cos_max)
        bad_angle &= ~flat
        far |= flat
        active = ~(far | bad_angle)
        r = np.where(active, r_raw, 0.0)
        N = N * active[:, None]
        rev = self._reverse(Y, VN, cos_max) if self.has_reverse else None
        return _Linearisation(Y, r, N, far, bad_angle, r_raw, rev)

    def data_terms(self, sdf, X: np.ndarray, *, prune_distance: float, prune_angle: float):
        """Deformed vertices, data residuals, unit normals and pruning masks.

        Returns
        -------
        Y : (n, 3) deformed vertices (all of them)
        r : (s,) ``f / |grad f|`` at the data vertices (0 where pruned)
        N : (s, 3) unit gradient directions (0 where pruned)
        far, bad_angle : (s,) bool
        """
        L = self._linearise(sdf, X, prune_distance, prune_angle)
        return L.Y, L.r, L.N, L.far, L.bad

    def data_energy(self, r: np.ndarray) -> float:
        """``sum_i w_i r_i^2`` over the data vertices (``w``: ``data_weights``)."""
        return float(self.data_weights @ (r * r))

    def _data_hessian(self, N: np.ndarray) -> np.ndarray:
        """``J_d^T W J_d`` block values (nb, 144) for unit normals ``N`` (s, 3) (zero rows pruned)."""
        iu, ju = self._g_pairs
        G6 = N[:, iu] * N[:, ju] * self.data_weights[:, None]  # (s, 6)
        HB = (self._T_hess @ G6).reshape(self.nb, 4, 4, 6)  # (bid, beta, delta, alpha-gamma)
        H = HB[..., self._g_sym]  # (bid, beta, delta, alpha, gamma)
        return np.ascontiguousarray(H.transpose(0, 3, 1, 4, 2)).reshape(self.nb, 144)

    def _data_gradient(self, r: np.ndarray, N: np.ndarray) -> np.ndarray:
        """``J_d^T W r`` per node, (m, 12)."""
        rn = (r * self.data_weights)[:, None] * N  # (s, 3)
        gb = (self._T_grad @ rn).reshape(self.m, 4, 3)
        return np.ascontiguousarray(gb.transpose(0, 2, 1)).reshape(self.m, 12)

    def _matrix(self, blocks: np.ndarray) -> sp.csc_matrix:
        data = blocks.reshape(-1)[self._perm]
        n = 12 * self.m
        return sp.csc_matrix((data, self._indices, self._indptr), shape=(n, n))

    # ------------------------------------------------------------------- run
    def run(
        self,
        sdf,
        X0: np.ndarray | None = None,
        *,
        w_dist_start: float = 1.0 / 128.0,
        w_dist_max: float = 32.0,
        w_dist_factor: float = 2.0,
        max_steps: int = 30,
        tolerance: float = 1e-4,
        prune_distance: float = 3.0,
        prune_angle: float = 45.0,
        max_retries: int = 6,
    ) -> CoarseResult:
        """Minimise ``E_reg2`` by Gauss-Newton with the ``w_dist`` schedule.

        Every step solves the Levenberg-damped normal equations once per
        trial; the damping follows the gain ratio of the step (actual over
        predicted decrease; Nielsen's update), so it stays at the level the
        problem needs instead of being re-raised from its minimum after every
        accepted step. Each trial evaluates ``sdf`` once, at the data
        vertices, and the accepted trial's evaluation, ``Rot`` and ``Con``
        carry over to the next step.

        Parameters
        ----------
        sdf : object
            HRBF-like target distance in the graph's coordinates
            (``evaluate``, ``spacing``, ``nearest_point_distance``).
        X0 : (m, 3, 4) float64, optional
            Initial node maps (default identity).
        w_dist_start, w_dist_max, w_dist_factor : float
            ``w_dist`` starts at ``w_dist_start`` and is multiplied by
            ``w_dist_factor`` after every accepted step up to ``w_dist_max``.
        max_steps : int
            Total accepted Gauss-Newton steps (schedule plus steps at the top
            weight).
        tolerance : float
            At the top weight: stop when the energy decreases by less than
            this fraction in a step, or no vertex moves more than ``tolerance``
            (in graph coordinates; normalised: a fraction of the target
            diagonal).
        prune_distance : float
            Prune when the pseudo-correspondence is farther than this many
            target point spacings from the target points (paper: 3).
        prune_angle : float
            Prune when the deformed normal and the gradient differ by more
            than this (degrees; paper: 45).
        max_retries : int
            Rejected trials per step (damping raised each time) before the
            solver stops.

        Returns
        -------
        CoarseResult

        Raises
        ------
        RuntimeError
            When every correspondence is pruned (no overlap with the target,
            or inward-facing normals).

        References
        ----------
        H. B. Nielsen, "Damping parameter in Marquardt's method", IMM-REP
        1999-05, DTU (gain-ratio damping update).
        """
        if not (w_dist_start > 0 and w_dist_max >= w_dist_start and w_dist_factor >= 1.0):
            raise ValueError(
                f"need 0 < w_dist_start <= w_dist_max and w_dist_factor >= 1, got "
                f"{w_dist_start}, {w_dist_max}, {w_dist_factor}"
            )
        if max_steps < 1:
            raise ValueError(f"max_steps must be >= 1, got {max_steps}")
        X = self.graph.identity() if X0 is None else np.array(X0, dtype=np.float64)
        if X.shape != (self.m, 3, 4):
            raise ValueError(f"X0 must have shape ({self.m}, 3, 4), got {X.shape}")
        L = self._linearise(sdf, X, prune_distance, prune_angle)
        rot = self._rot(X)
        con = self._con(X)
        w = float(w_dist_start)
        lam, nu = self.damping, 2.0
        steps: list[dict] = []
        converged = False
        eye = np.eye(12).reshape(144)
        H_con = self._H_con.reshape(self.nb, 144)
        trials = 0
        while len(steps) < max_steps:
            active = ~(L.far | L.bad)
            if not active.any():
                raise RuntimeError(
                    "deformable registration failed: every correspondence is pruned (no source vertex "
                    "projects onto the target within the distance / normal-angle tests); check the "
                    "pre-alignment and that both meshes' normals face outwards"
                )
            Hr, gr_, Er = rot
            gc, Ec = con
            E = w * (self.data_energy(L.r) + self.reverse_energy(L.rev.r if L.rev else None)) + self.w_rot * Er + self.w_con * Ec
            H = w * self._data_hessian(L.N)
            gd = self._data_gradient(L.r, L.N)
            if L.rev is not None:
                H += w * self._reverse_hessian(L.rev)
                gd += self._reverse_gradient(L.rev)
            H += self.w_con * H_con
            H[self.diag_bid] += self.w_rot * Hr.reshape(self.m, 144)
            grad = (w * gd + self.w_rot * gr_ + self.w_con * gc).reshape(-1)
            scale = float(np.mean(H[self.diag_bid][:, ::13].sum(axis=1))) / 12.0
            diag_blocks = H[self.diag_bid]
            accepted = False
            for _ in range(max_retries + 1):
                mu = lam * scale
                H[self.diag_bid] = diag_blocks + mu * eye
                A = self._matrix(H)
                if self._solver is None:
                    self._solver = SPDSolver(A, **self.solver_options)
                else:
                    self._solver.refactor(A)
                delta = -self._solver.solve(grad)
                Xn = X + delta.reshape(self.m, 3, 4)
                Ln = self._linearise(sdf, Xn, prune_distance, prune_angle)
                rot_n = self._rot(Xn)
                con_n = self._con(Xn)
                trials += 1
                # energy at the new state with the old active set
                r_old = np.where(active, Ln.r_raw, 0.0)
                Ed_n = self.data_energy(r_old)
                if L.rev is not None:
                    Ed_n += self.reverse_energy(self.reverse_residuals(Ln.Y, L.rev))
                En = w * Ed_n + self.w_rot * rot_n[2] + self.w_con * con_n[1]
                # decrease predicted by the damped Gauss-Newton model
                pred = float(mu * (delta @ delta) - grad @ delta)
                if En <= E * (1.0 + 1e-10):
                    accepted = True
                    rho = (E - En) / pred if pred > 0 else 1.0
                    lam = max(lam * max(1.0 / 3.0, 1.0 - (2.0 * min(rho, 1.0) - 1.0) ** 3), self.damping)
                    nu = 2.0
                    break
                if w >= w_dist_max and En - E <= tolerance * E:
                    break  # at the top weight and within tolerance: converged
                lam *= nu
                nu *= 2.0
                log.debug("coarse step %d: trial rejected (E %.6g -> %.6g, predicted %.3g), damping %.3g", len(steps) + 1, E, En, pred, lam)
            if not accepted:
                log.info("coarse registration: no further decrease (damping %.3g); stopping", lam)
                converged = True
                break
            move = float(np.max(np.linalg.norm(Ln.Y - L.Y, axis=1)))
            X, L, rot, con = Xn, Ln, rot_n, con_n
            act = ~(L.far | L.bad)
            steps.append(
                dict(
                    w_dist=w,
                    E=En,
                    E_dist=self.data_energy(L.r),
                    E_reverse=self.reverse_energy(L.rev.r) if L.rev is not None else 0.0,
                    reverse_active=float(L.rev.active.mean()) if L.rev is not None else float("nan"),
                    E_rot=rot[2],
                    E_con=con[1],
                    rms=float(np.sqrt(np.mean(L.r[act] ** 2))) if act.any() else float("nan"),
                    pruned_distance=float(L.far.mean()),
                    pruned_angle=float(L.bad.mean()),
                    move=move,
                    damping=lam,
                    trials=trials,
                )
            )
            trials = 0
            log.debug("coarse step %d: %s", len(steps), steps[-1])
            if w >= w_dist_max:
                if (E - En) <= tolerance * E or move <= tolerance:
                    converged = True
                    break
            w = min(w * w_dist_factor, w_dist_max)
        return CoarseResult(X, L.Y, steps, converged)


@dataclass
class RegistrationResult:
    """Outcome of :func:`register`.

    Attributes
    ----------
    V : (n, 3) float64
        The source frame deformed onto the target (target coordinates);
        vertex order and connectivity of the source.
    prealign : PrealignResult
        The rigid pre-alignment (source -> target coordinates).
    coarse : (n, 3) float64
        Result of the deformation-graph stage (target coordinates).
    graph : DeformationGraph
        The graph (built on the pre-aligned source in normalised coordinates).
    metrics : dict
        ``residual_mean``, ``residual_p95``: distance of ``V`` to the target
        surface as a fraction of the target's bounding-box diagonal (also
        ``coarse_residual_mean`` / ``coarse_residual_p95``);
        ``pruned_fraction`` (last coarse step; ``warp_pruned_fraction`` for
        the final warp); ``steps`` (per-step dicts of the coarse stage,
        energies included); ``warp_energies``; ``n_nodes``; ``seconds``
        (dict per phase: ``prealign``, ``hrbf_fit``, ``graph``, ``coarse``,
        ``final_warp``, ``total``); ``data_samples`` (vertices in the coarse
        data term).
    """

    V: np.ndarray
    prealign: PrealignResult
    coarse: np.ndarray
    graph: DeformationGraph
    metrics: dict = field(default_factory=dict)


def data_subset(V: np.ndarray, count: int | None):
    """Evenly spread data vertices and the number of vertices each stands for.

    Farthest-point sampling picks ``count`` vertices; every vertex is
    assigned to its nearest pick, and a pick's weight is the size of its
    cell, so ``sum_i w_i r_i^2`` over the picks estimates the sum over all
    vertices (the weights sum to ``n``).

    Parameters
    ----------
    V : (n, 3) float64
    count : int or None
        Number of data vertices; ``None`` or ``count >= n``: all vertices
        with weight 1.

    Returns
    -------
    index : (s,) int64 or None
        Chosen vertices (sorted), ``None`` for all.
    weights : (s,) float64 or None

    Examples
    --------
    >>> V = np.random.default_rng(7).random((500, 3))
    >>> idx, w = data_subset(V, 100)
    >>> len(idx), float(w.sum())
    (100, 500.0)
    """
    n = len(V)
    if count is None or count >= n:
        return None, None
    if count < 1:
        raise ValueError(f"data_samples must be >= 1 (or None for all vertices), got {count}")
    idx = np.sort(farthest_point_sampling(V, int(count)))
    _, owner = cKDTree(V[idx]).query(V, workers=-1)
    return idx, np.bincount(owner, minlength=len(idx)).astype(np.float64)


def project_to_zero_set(evaluate, X: np.ndarray, steps: int) -> np.ndarray:
    """``steps`` Newton steps ``x <- x - f g / |g|^2`` of points ``X`` (m, 3) onto ``f = 0``.

    ``evaluate(X) -> (f (m,), g (m, 3))``; points where ``g`` vanishes stay.
    """
    P = np.array(X, dtype=np.float64)
    for _ in range(int(steps)):
        f, g = evaluate(P)
        g = np.asarray(g, dtype=np.float64)
        g2 = np.einsum("ij,ij->i", g, g)
        ok = g2 > 1e-24
        P = P - np.where(ok, np.asarray(f, dtype=np.float64) / np.where(ok, g2, 1.0), 0.0)[:, None] * g
    return P


def coarse_skip(sdf, Q: np.ndarray, n_levels: int, prune_distance: float, projection_steps: int, max_fail: float = 0.01) -> int:
    """Finest levels the coarse stage may leave out of a hierarchical target distance.

    The largest ``skip`` (at most ``n_levels - 1``) for which, after leaving
    out the ``skip`` finest levels, at most ``max_fail`` of the target points
    ``Q`` fail the hole test themselves: projected onto the zero set of the
    truncated distance (``projection_steps`` steps ``x - f g / |g|^2``), they
    must stay within ``prune_distance`` point spacings of the target points.
    Skipping stops at the first truncation that fails.

    Parameters
    ----------
    sdf : object
        Hierarchical distance (``evaluate(X, max_level=...)``, ``spacing``,
        ``nearest_point_distance``), in the coordinates of ``Q``.
    Q : (q, 3) float64
        Target points (an evenly spread subset suffices).
    n_levels : int
        Levels of the hierarchy.
    prune_distance : float
        Hole-test radius in point spacings.
    projection_steps : int
        Projection steps onto the zero set (>= 1).
    max_fail : float
        Largest admissible fraction of ``Q`` failing the test.

    Returns
    -------
    int
    """
    skip = 0
    for cand in range(1, n_levels):
        P = project_to_zero_set(
            lambda X, cand=cand: sdf.evaluate(X, max_level=-1 - cand), Q, max(1, int(projection_steps))
        )
        fail = float(np.mean(np.asarray(sdf.nearest_point_distance(P)) > prune_distance * float(sdf.spacing)))
        if fail > max_fail:
            break
        skip = cand
    return skip


def surface_distance(X: np.ndarray, V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Unsigned distance of points ``X`` (m, 3) to the mesh ``(V, F)``, (m,)."""
    import igl

    d2, _, _ = igl.point_mesh_squared_distance(
        np.ascontiguousarray(X, dtype=np.float64), np.ascontiguousarray(V, dtype=np.float64), np.ascontiguousarray(F, dtype=np.int64)
    )
    return np.sqrt(np.maximum(d2, 0.0))


def register(
    V_src,
    F_src,
    V_tgt,
    F_tgt,
    *,
    target_sdf=None,
    transform=None,
    n_nodes: int | None = None,
    node_spacing: float | None = None,
    k: int = 4,
    w_rot: float = 10.0,
    w_con: float = 30.0,
    w_dist_start: float = 1.0 / 128.0,
    w_dist_max: float = 32.0,
    max_steps: int = 20,
    tolerance: float = 1e-3,
    prune_distance: float = 3.0,
    prune_angle: float = 45.0,
    final_warp: bool = True,
    warp_alpha: float = 1.0,
    warp_iterations: int = 5,
    warp_tolerance: float = 1e-4,
    data_samples: int | None = None,
    damping: float = 1e-4,
    prealign_options: dict | None = None,
    hrbf_options: dict | None = None,
    coarse_levels_skip: int | str = "auto",
    coarse_prune_spacing: str = "target",
    w_reverse: float = 1.0,
    reverse_samples: int | None = None,
    projection_steps: int = 3,
) -> RegistrationResult:
    """Register a source frame onto a target mesh (paper Sec. 3).

    Parameters
    ----------
    V_src : (n, 3) array_like
        Source frame vertices (e.g. the animation's reference frame).
    F_src : (f, 3) int array_like
        Source faces, outward oriented.
    V_tgt : (nt, 3) array_like
        Target vertices, in the target's own unit and placement.
    F_tgt : (ft, 3) int array_like
        Target faces, outward oriented.
    target_sdf : HRBF, optional
        A prefitted target distance in target coordinates (e.g.
        ``HRBF.fit(V_tgt, vertex_normals(V_tgt, F_tgt))``); fitted here to
        the target vertices and vertex normals when omitted.
    transform : (4, 4) array_like, optional
        Known source -> target similarity; found automatically when omitted
        (:func:`transplant.rigid.prealign`).
    n_nodes : int, optional
        Deformation-graph nodes; default ``clip(n / 30, 100, 600)`` (at most
        ``n``). On the demo pair (3K vertices) 100 nodes give a lower
        correspondence error than 250 (0.63% against 0.79% of the target
        diagonal): the coarse stage only has to capture the large-scale
        deformation, the final warp adds the detail.
    node_spacing : float, optional
        Node spacing in units of the target's bounding-box diagonal, instead
        of ``n_nodes``.
    k : int
        Nodes blended per vertex.
    w_rot, w_con : float
        Weights of the rigidity and consistency terms. The paper uses 1 and
        10 in its own (unstated) unit; ``Rot`` is unitless while ``Con`` and
        ``E_dist2`` scale with length squared, so the balance depends on the
        unit. In the diagonal-normalised unit used here ``w_rot = 10``
        keeps the graph from sliding tangentially once ``w_dist`` is high
        (``w_rot = 1``: 2% error on the demo pair with the paper's pruning),
        and ``w_con = 30`` keeps the coarse stage to the large-scale
        deformation, the final warp adding the detail (mean correspondence
        error, ``w_con`` 10 / 30: 1.05% / 0.96% on the 3K -> 9K demo pair,
        1.09 / 0.98, 0.99 / 0.86, 0.99 / 0.89 on seeds 1-3; 1.01% / 0.90% on
        11K -> 53K; 1.53% / 1.43% on 600 -> 1200; 50 gives 0.94% / 0.89%
        on the first two).
    w_dist_start, w_dist_max : float
        The fitting-weight schedule (paper: 1/128 doubling up to 32).
    max_steps : int
        Gauss-Newton steps in total.
    tolerance : float
        Convergence test at the top weight (see :meth:`GraphRegistration.run`).
    prune_distance, prune_angle : float
        Correspondence pruning (paper Sec. 2: 3 spacings, 45 degrees). The
        hole test of the coarse stage applies to projected
        pseudo-correspondences (``projection_steps``).
    final_warp : bool
        Run the Sec. 2 tracker from the coarse result (small-scale detail).
    warp_alpha, warp_iterations, warp_tolerance : float, int, float
        Tracker stiffness ``alpha``, iteration cap and convergence threshold
        (largest vertex move as a fraction of the diagonal). The cap follows
        the paper ("the iteration usually terminates after 3-5 steps", Sec.
        2); from the coarse result further iterations change the
        correspondence by less than 0.01% of the diagonal on the demo pair
        (they reduce the distance to the surface from 0.079% to 0.072%).
    data_samples : int, optional
        Vertices in the coarse stage's data term (farthest-point sampled,
        each weighted by the number of vertices nearest to it, see
        :func:`data_subset`); default ``10 * n_nodes``, at most ``n``. The
        final warp always uses every vertex. Pass ``n`` for all vertices.
    damping : float
        Minimal Levenberg damping of the coarse stage, relative to the mean
        diagonal of the normal equations. Weakly constrained directions
        (nodes with few vertices, the quartic ``Rot``) make undamped
        Gauss-Newton steps overshoot; ``1e-4`` removes the rejected trials
        on the demo and cactus pairs without changing the result measurably.
    prealign_options : dict, optional
        Extra keyword arguments of :func:`transplant.rigid.prealign`.
    hrbf_options : dict, optional
        Extra keyword arguments of ``HRBF.fit`` when the target is fitted here.
    coarse_levels_skip : int or 'auto'
        The coarse stage fits the target HRBF without its ``skip`` finest
        levels (``HRBF.evaluate(..., max_level=-1 - skip)``), a smoothed
        target whose small-scale detail (carried by the finest levels) cannot
        capture the source's own detail; the final warp always uses the full
        HRBF. ``'auto'`` (default): as many levels as :func:`coarse_skip`
        admits, i.e. while at most 1% of the target's own points fail the
        hole test on the truncated distance (one level on the 3K -> 9K and
        11K -> 53K demo targets, none on a 1200- or 3000-vertex target, where
        one level less gives 41% and 2.8% error against 1.5% and 1.2%).
        An integer fixes the count; 0: the full HRBF in both stages. Ignored
        for a non-hierarchical ``target_sdf`` (one without ``levels``); an
        HRBF needs more than ``coarse_levels_skip`` levels.
    coarse_prune_spacing : {'target', 'coarser'}
        Unit of the coarse stage's hole test: the target's mean point
        spacing (the paper's rule), or the larger of the target's and the
        source's.
    w_reverse : float
        Weight of the target-to-source term relative to ``E_dist2`` (module
        docstring, *Deviations*); 0 disables it (the paper's energy). Mean
        correspondence error on the demo pairs with 1 / 0: 3K -> 9K 0.96% /
        1.26%; 600 -> 1200 1.43% / 1.34%; 1000 -> 3000 1.17% / 1.11%. The
        term also guards the coarse stage against a too smooth target: with
        one HRBF level left out on 600 -> 1200 the error is 1.64% with it
        and 41% without.
    reverse_samples : int, optional
        Target samples of the target-to-source term (farthest-point
        sampled, weighted by their cells, :func:`data_subset`); default
        ``data_samples``. The same samples drive ``coarse_levels_skip='auto'``.
    projection_steps : int
        Newton steps onto the zero set of the coarse distance for the
        pseudo-correspondences of the hole test, ``>= 1`` (1: the paper's
        first-order ``x - f n``). Default 3: on the 11K -> 53K demo pair the
        first step prunes 0% instead of 11% of the correspondences (error
        0.98% against 5.9%, with ``w_con = 10`` and no target-to-source term).

    Returns
    -------
    RegistrationResult

    Raises
    ------
    ValueError
        On malformed meshes or parameters.
    RuntimeError
        When the pre-alignment finds no acceptable alignment or every
        correspondence is pruned.
    """
    t_all = time.perf_counter()
    Vs = np.ascontiguousarray(V_src, dtype=np.float64)
    Fs = np.ascontiguousarray(F_src, dtype=np.int64)
    Vt = np.ascontiguousarray(V_tgt, dtype=np.float64)
    Ft = np.ascontiguousarray(F_tgt, dtype=np.int64)
    validate_mesh(Vs, Fs, "source")
    validate_mesh(Vt, Ft, "target")
    if node_spacing is not None and not node_spacing > 0:
        raise ValueError(f"node_spacing must be positive (a fraction of the target diagonal), got {node_spacing}")
    seconds: dict[str, float] = {}

    t0 = time.perf_counter()
    pre = prealign(Vs, Vt, F_src=Fs, F_tgt=Ft, transform=transform, **(prealign_options or {}))
    seconds["prealign"] = time.perf_counter() - t0

    # the source's frame, normalised by the mapped target's box (module
    # docstring, "Frame of the target and units")
    sim = pre.similarity
    Vt_src = ((Vt - sim.translation) @ sim.rotation) / sim.scale
    lo, hi = Vt_src.min(axis=0), Vt_src.max(axis=0)
    centre = 0.5 * (lo + hi)
    D = bbox_diagonal(Vt_src)
    Ys = (Vs - centre) / D
    Yt = (Vt_src - centre) / D

    t0 = time.perf_counter()
    if target_sdf is None:
        from .hrbf import HRBF

        sdf = HRBF.fit(Yt, vertex_normals(Yt, Ft), **(hrbf_options or {}))
    else:
        for attr in ("evaluate", "spacing", "points", "nearest_point_distance"):
            if not hasattr(target_sdf, attr):
                raise ValueError(f"target_sdf lacks .{attr}; pass an HRBF (transplant.hrbf.HRBF) fitted to the target")
        sdf = NormalisedSDF(target_sdf, centre, D, frame=sim)
    seconds["hrbf_fit"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    n = len(Vs)
    if n_nodes is None and node_spacing is None:
        n_nodes = int(np.clip(n // 30, 100, 600))
        n_nodes = min(n_nodes, n)
    graph = DeformationGraph.from_mesh(Ys, Fs, n_nodes=n_nodes, spacing=node_spacing, k=k)
    if data_samples is None:
        data_samples = 10 * graph.n_nodes
    data_vertices, data_weights = data_subset(Ys, data_samples)
    target_index, target_weights = data_subset(Yt, data_samples if reverse_samples is None else reverse_samples)
    if target_index is None:
        target_index, target_weights = np.arange(len(Yt)), np.ones(len(Yt))
    rev = {}
    if w_reverse > 0:
        rev = dict(
            reverse_points=Yt[target_index],
            reverse_normals=vertex_normals(Yt, Ft)[target_index],
            reverse_weights=w_reverse * target_weights * (n / len(Yt)),
        )
    if coarse_prune_spacing not in ("target", "coarser"):
        raise ValueError(f"coarse_prune_spacing must be 'target' or 'coarser', got {coarse_prune_spacing!r}")
    if not (coarse_levels_skip == "auto" or (isinstance(coarse_levels_skip, (int, np.integer)) and coarse_levels_skip >= 0)):
        raise ValueError(f"coarse_levels_skip must be 'auto' or an integer >= 0, got {coarse_levels_skip!r}")
    unit = sdf.spacing
    if coarse_prune_spacing == "coarser":
        from .pointcloud import mean_spacing

        unit = max(unit, mean_spacing(Ys))
    hr = sdf.sdf if isinstance(sdf, NormalisedSDF) else sdf
    n_levels = len(getattr(hr, "levels", ()))
    if coarse_levels_skip == "auto":
        skip = coarse_skip(sdf, Yt[target_index], n_levels, prune_distance, projection_steps) if n_levels else 0
    else:
        skip = int(coarse_levels_skip)
        if skip and n_levels and n_levels <= skip:
            raise ValueError(
                f"coarse_levels_skip={skip} leaves no level of a target HRBF with {n_levels} levels; skip fewer levels"
            )
        if skip and not n_levels:
            log.debug("target_sdf is not hierarchical: coarse_levels_skip=%d ignored", skip)
            skip = 0
    coarse_sdf = SmoothedSDF(sdf, -1 - skip if skip else None, spacing=unit)
    solver = GraphRegistration(graph, Fs, w_rot=w_rot, w_con=w_con, data_vertices=data_vertices, data_weights=data_weights, damping=damping, projection_steps=projection_steps, **rev)
    seconds["graph"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    coarse = solver.run(
        coarse_sdf,
        w_dist_start=w_dist_start,
        w_dist_max=w_dist_max,
        max_steps=max_steps,
        tolerance=tolerance,
        prune_distance=prune_distance,
        prune_angle=prune_angle,
    )
    seconds["coarse"] = time.perf_counter() - t0
    Y = coarse.V
    metrics: dict = {
        # the source -> target similarity: retargeting places the animation with it
        "prealign": {"transform": pre.transform.tolist(), "hypothesis": pre.hypothesis, "residual": float(pre.residual)},
        "n_nodes": graph.n_nodes, "data_samples": solver.s, "coarse_levels_skip": skip, "steps": coarse.steps, "converged": coarse.converged}
    last = coarse.steps[-1] if coarse.steps else {"pruned_distance": float("nan"), "pruned_angle": float("nan")}
    metrics["pruned_fraction"] = last["pruned_distance"] + last["pruned_angle"]

    t0 = time.perf_counter()
    if final_warp:
        from .track import Tracker

        tracker = Tracker(
            Y,
            Fs,
            alpha=warp_alpha,
            max_iterations=warp_iterations,
            tolerance=warp_tolerance,
            prune_distance=prune_distance,
            prune_angle=prune_angle,
            coarse="none",  # the graph stage above is the coarse stage
        )
        tr = tracker.step(sdf, Y)
        Yw = np.asarray(tr.V, dtype=np.float64)
        metrics["warp_iterations"] = int(tr.iterations)
        metrics["warp_energies"] = [float(x) for x in tr.energies]
        metrics["warp_pruned_fraction"] = float(tr.pruned_distance + tr.pruned_angle) / n
    else:
        Yw = Y
    seconds["final_warp"] = time.perf_counter() - t0

    V_out = sim.apply(Yw * D + centre)
    V_coarse = sim.apply(Y * D + centre)
    d = surface_distance(V_out, Vt, Ft) / (sim.scale * D)
    dc = surface_distance(V_coarse, Vt, Ft) / (sim.scale * D)
    metrics["residual_mean"] = float(d.mean())
    metrics["residual_p95"] = float(np.percentile(d, 95))
    metrics["coarse_residual_mean"] = float(dc.mean())
    metrics["coarse_residual_p95"] = float(np.percentile(dc, 95))
    seconds["total"] = time.perf_counter() - t_all
    metrics["seconds"] = seconds
    log.info(
        "register: %d nodes, %d coarse steps, residual mean %.3g / p95 %.3g of the target diagonal, %.2f s",
        graph.n_nodes,
        len(coarse.steps),
        metrics["residual_mean"],
        metrics["residual_p95"],
        seconds["total"],
    )
    return RegistrationResult(V_out, pre, V_coarse, graph, metrics)
