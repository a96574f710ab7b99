"""Gauss-Newton solver of the embedded deformation graph: one object per graph, re-based per use.

Minimises over the node maps ``X`` (12 unknowns per node) of a
:class:`transplant.deform.graph.DeformationGraph`

.. math::

    E_{reg2} = w_{dist} \\sum_i f_P(\\mathrm{Trans}(v_i))^2
             + w_{rot} \\sum_j \\mathrm{Rot}(n_j)
             + w_{con} \\sum_{(i,j)} \\mathrm{Con}(e_{ij})

(Süßmuth, Zollhöfer & Greiner 2010, Sec. 3, ``E_reg2``; Sumner et al. 2007),
optionally with a target-to-source term and user landmark pairs (soft
point-to-point constraints), by Gauss-Newton with the ``w_dist``
schedule of Li et al. 2008. Used by the registration
(:func:`transplant.registration.register.register`) and by the tracker's coarse stage
(:class:`transplant.tracking.Tracker`).

**Data term.** The residual per data vertex is ``f / |grad f|`` with the unit
normal ``grad f / |grad f|`` as its Jacobian direction (first-order distance
to the zero set; equals ``f`` for an exact signed distance). It may run on an
evenly spread subset of the vertices (:func:`data_subset`), each weighted by
the number of vertices it stands for, so a step costs the same for any mesh
size. Correspondences are pruned with the tests of Sec. 2
(:func:`transplant.implicit.sdf.prune_masks`), the hole test on pseudo-correspondences
projected onto the zero set (``projection_steps``), and optionally by a
two-way test (``two_way``; not in the paper): a vertex whose
pseudo-correspondence lies much nearer to another part of the deformed
source is not pulled there.

**Built once, re-based per use.** The block sparsity of ``J^T J`` (12x12
blocks for node pairs that share a vertex or an edge; unknowns node-major) and
the patterns of the fixed sparse operators that turn per-vertex normals into
the data term's Hessian blocks and gradient depend only on the graph's
topology and the data vertices. They are built, and the normal equations
analysed by CHOLMOD (:class:`transplant.geometry.solve.SPDSolver`), once.
:meth:`GraphRegistration.rebase` moves the graph's rest positions (vertices
and nodes) to a new shape, e.g. the mesh tracked at the previous frame: only
the operators' values and the constant ``Con`` Hessian are recomputed, the
patterns and the symbolic factorisation are kept. Each Gauss-Newton step only
refactorises new values, written straight into the fixed CSC data array. A
step that raises the energy (at the same weight and active set) is rejected
and retried with more Levenberg damping; the damping follows the steps' gain
ratios (Nielsen 1999).

References
----------
Süßmuth, Zollhöfer & Greiner 2010, "Animation Transplantation", CAVW 21,
Sec. 3 (``E_reg2``, pruning of Sec. 2).
Sumner, Schmid & Pauly 2007, "Embedded deformation for shape manipulation",
SIGGRAPH (Rot, Con).
Li, Sumner & Pauly 2008, "Global correspondence optimization for non-rigid
registration of depth scans", SGP (the ``w_dist`` schedule).
Nielsen 1999, "Damping parameter in Marquardt's method", IMM-REP 1999-05.
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from .._util._blas import single_threaded_blas
from .graph import DeformationGraph
from ..geometry.mesh import boundary_vertices, vertex_normals
from ..implicit.sdf import project_to_zero_set, prune_masks
from ..settings import RegisterSettings
from ..geometry.solve import SPDSolver

__all__ = ["GraphRegistration", "CoarseResult", "NoCorrespondences", "WeightStep", "weight_schedule", "data_subset"]

log = logging.getLogger(__name__)


class NoCorrespondences(RuntimeError):
    """Every correspondence of the data term was pruned (:meth:`GraphRegistration.run`)."""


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
        ``pruned_angle`` (the two-way test's prunes included),
        ``pruned_two_way``, ``damping``.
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
    cross: "np.ndarray | None" = None  # (s,) bool, fails the two-way test (None: test off)


class _Reverse(NamedTuple):
    """The target-to-source term at one state (internal)."""

    nearest: np.ndarray  # (t,) nearest deformed source vertex of every target sample
    r: np.ndarray  # (t,) residuals n_q . (y_i - q), 0 where pruned
    active: np.ndarray  # (t,) bool


class _BlendOperators:
    """Fixed sparse operators of a data term over vertices ``idx`` of a graph (internal).

    With the blending vectors ``wu[i, a] = w_ia [v_i - p_a, 1]`` (``a`` over
    the vertex's ``k`` nodes), ``hess`` (nb * 16, s) maps the six distinct
    entries of ``n_i n_i^T`` to the data term's Hessian blocks (block (a, b)
    at entry ((alpha, beta), (gamma, delta)) is
    ``sum_i G_i[alpha, gamma] wu_ia[beta] wu_ib[delta]``) and ``grad``
    (4 m, s) maps ``r_i n_i`` to the gradient (node a, entry (alpha, beta):
    ``sum_i (r n)_i[alpha] wu_ia[beta]``). Their patterns depend on the
    topology only; :meth:`rebase` refills the values for new rest positions.
    """

    def __init__(self, graph: DeformationGraph, idx: np.ndarray, ukeys: np.ndarray, aa: np.ndarray, bb: np.ndarray):
        m, k, s = graph.n_nodes, graph.k, len(idx)
        self.idx, self.aa, self.bb = idx, aa, bb
        self.vn = graph.vertex_nodes[idx]
        self.w = graph.vertex_weights[idx]
        vbid = np.searchsorted(ukeys, self.vn[:, aa] * m + self.vn[:, bb])  # (s, k k)
        # one column per vertex with its k k * 16 (resp. k * 4) entries in a fixed
        # order: new values are written straight into the CSC data array
        rows = (vbid[:, :, None] * 16 + np.arange(16)).reshape(s, -1)
        self.hess = sp.csc_matrix(
            (np.zeros(rows.size), rows.ravel(), np.arange(0, rows.size + 1, rows.shape[1])), shape=(len(ukeys) * 16, s)
        )
        rows = (self.vn[:, :, None] * 4 + np.arange(4)).reshape(s, -1)
        self.grad = sp.csc_matrix((np.zeros(rows.size), rows.ravel(), np.arange(0, rows.size + 1, rows.shape[1])), shape=(4 * m, s))

    def rebase(self, graph: DeformationGraph) -> None:
        """Refill the values for the graph's current rest positions."""
        U = np.concatenate([graph.V[self.idx, None, :] - graph.nodes[self.vn], np.ones(self.vn.shape + (1,))], axis=2)
        wu = self.w[:, :, None] * U  # (s, k, 4)
        outer = wu[:, self.aa, :, None] * wu[:, self.bb, None, :]  # (s, k k, 4, 4)
        self.hess.data[:] = outer.ravel()
        self.grad.data[:] = wu.ravel()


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
    settings : transplant.settings.RegisterSettings, optional
        The solver's options (default ``RegisterSettings()``): ``w_rot``,
        ``w_con`` (weights of ``Rot`` and ``Con``; the paper's 1 and 10 in
        its own unit), ``damping`` (minimal Levenberg damping, relative to
        the mean diagonal of ``J^T J``), ``projection_steps`` (Newton steps
        ``x <- x - f g / |g|^2`` that place the hole test's
        pseudo-correspondence on the zero set, ``>= 1``; 1: the paper's
        first-order ``x - f n``), ``w_landmark`` (weight of the landmark
        term) and ``two_way`` (ratio of the two-way correspondence test, not
        in the paper, off when ``None``: a data vertex ``y_i`` with
        pseudo-correspondence ``c_i`` is pruned when another deformed vertex
        is much nearer to ``c_i``, ``|c_i - y_i| > two_way d_Y(c_i) +
        sdf.spacing``, ``d_Y`` the distance to the nearest deformed vertex,
        i.e. when ``c_i`` belongs to another part of the source, a hand
        beside the hip pulled onto the hip). :meth:`run` takes the schedule
        and pruning from its own ``settings``.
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
        Keyword arguments of :class:`transplant.geometry.solve.SPDSolver`; default
        ``mode='supernodal', ordering='metis'``: the factor of the
        ``12 m x 12 m`` system is dense in 12-column node blocks, which the
        supernodal (BLAS-3) factorisation exploits.
    landmark_vertices : (l,) int array_like, optional
        Source vertices of user landmark pairs (soft constraints, not in the
        paper): ``w_landmark sum_l |Trans(v_l) - q_l|^2`` at a constant weight
        through the ``w_dist`` schedule, so they steer the early, nearly rigid
        steps most.
    landmark_points : (l, 3) array_like, optional
        Their target points ``q_l``, in the graph's coordinates.

    References
    ----------
    Sumner et al. 2007, Sec. 4 (Gauss-Newton on the graph); Süßmuth et al.
    2010, Sec. 3.
    """

    def __init__(
        self,
        graph: DeformationGraph,
        F: np.ndarray,
        settings: RegisterSettings | None = None,
        *,
        data_vertices=None,
        data_weights=None,
        reverse_points=None,
        reverse_normals=None,
        reverse_weights=None,
        landmark_vertices=None,
        landmark_points=None,
        solver_options: dict | None = None,
    ):
        s = RegisterSettings() if settings is None else settings
        self._set_options(s)
        self.graph = graph
        self.F = np.ascontiguousarray(F, dtype=np.int64)
        self.solver_options = dict(mode="supernodal", ordering="metis") if solver_options is None else dict(solver_options)
        self.n, self.k, self.m = len(graph.V), graph.k, graph.n_nodes
        self._init_data(data_vertices, data_weights)
        ukeys, aa, bb = self._init_pattern()
        self._data_ops = _BlendOperators(graph, self.data_index, ukeys, aa, bb)
        self._init_con(ukeys)
        self._init_deform()
        self._init_reverse(reverse_points, reverse_normals, reverse_weights, ukeys, aa, bb)
        self._init_landmarks(landmark_vertices, landmark_points, s.w_landmark, ukeys, aa, bb)
        self._set_positions()
        self._solver: SPDSolver | None = None

    def _set_options(self, s: RegisterSettings) -> None:
        """Check and store the solver's options from the settings (``w_rot``, ``w_con``, ``damping``, ``projection_steps``, ``two_way``)."""
        two_way, w_rot, w_con = s.two_way, s.w_rot, s.w_con
        if two_way is not None and not (np.isfinite(two_way) and two_way >= 1.0):
            raise ValueError(f"two_way must be None or a finite ratio >= 1, got {two_way}")
        self.two_way = None if two_way is None else float(two_way)
        self.projection_steps = int(s.projection_steps)
        if self.projection_steps < 1:
            raise ValueError(f"projection_steps must be >= 1, got {s.projection_steps}")
        if not (w_rot >= 0 and w_con >= 0 and np.isfinite(w_rot) and np.isfinite(w_con)):
            raise ValueError(f"w_rot and w_con must be finite and >= 0, got {w_rot}, {w_con}")
        if not s.damping > 0:
            raise ValueError(f"damping must be > 0, got {s.damping}")
        self.w_rot = float(w_rot)
        self.w_con = float(w_con)
        self.damping = float(s.damping)

    def _init_data(self, data_vertices, data_weights) -> None:
        """Check and store the data vertices (s,) and their weights (s,) (default all vertices, ``n / s`` each)."""
        n = self.n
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

    def _init_pattern(self):
        """The block pattern of ``J^T J`` and its block -> CSC permutation.

        Returns
        -------
        ukeys : (nb,) int64
            Block keys ``i m + j`` (sorted): the diagonal, graph edges both
            ways and the node pairs of every vertex.
        aa, bb : (k k,) int64
            Node slot pairs of a vertex's blending.
        """
        g, k, m = self.graph, self.k, self.m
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
        iu, ju = np.triu_indices(3)
        self._g_pairs = (iu, ju)
        sym = np.zeros((3, 3), dtype=np.int64)
        sym[iu, ju] = np.arange(6)
        sym[ju, iu] = np.arange(6)
        self._g_sym = sym
        return ukeys, aa, bb

    def _init_con(self, ukeys: np.ndarray) -> None:
        """``Con``'s edge lists, block ids, Hessian scatter and constant ``(j, j)`` blocks, gradient scatters."""
        e, m = self.graph.edges, self.m
        # Con: residual data and Hessian blocks of both edge directions
        src = np.concatenate([e[:, 0], e[:, 1]])
        dst = np.concatenate([e[:, 1], e[:, 0]])
        self._con_src, self._con_dst = src, dst
        self._con_bid = (self.diag_bid[src], self.diag_bid[dst], np.searchsorted(ukeys, src * m + dst), np.searchsorted(ukeys, dst * m + src))
        # Con Hessian: the 3 per-edge blocks that depend on the rest positions summed into their
        # block ids by one sparse product; the constant (j, j) blocks summed once
        ne = len(src)
        bid_ii, bid_jj, bid_ij, bid_ji = self._con_bid
        rows = np.concatenate([bid_ii, bid_ij, bid_ji])
        self._con_scatter_H = sp.csr_matrix((np.ones(3 * ne), (rows, np.arange(3 * ne))), shape=(self.nb, 3 * ne))
        et = np.array([0.0, 0.0, 0.0, 1.0])
        self._con_H_jj = np.bincount(bid_jj, minlength=self.nb)[:, None] * np.kron(np.eye(3), np.outer(et, et)).reshape(1, 144)
        # Con gradient scatter: rows of (m, 12) from the 2e edge terms
        self._con_scatter_i = sp.csr_matrix((np.ones(ne), (src, np.arange(ne))), shape=(m, ne))
        self._con_scatter_j = sp.csr_matrix((np.ones(ne), (dst, np.arange(ne))), shape=(m, ne))

    def _init_deform(self) -> None:
        """The pattern of the deformation of all vertices as one sparse product: ``Y = D X^T + offset``."""
        n, m = self.n, self.m
        vn = self.graph.vertex_nodes
        cols = (vn[:, :, None] * 4 + np.arange(4)).reshape(n, -1)
        self._deform_op = sp.csr_matrix(
            (np.zeros(cols.size), cols.ravel(), np.arange(0, cols.size + 1, cols.shape[1])), shape=(n, 4 * m)
        )

    def rebase(self, V: np.ndarray) -> None:
        """Move the graph's rest positions to ``V`` (n, 3): vertices and nodes (``V[node_index]``).

        Topology, blending weights, data vertices, the block pattern and the
        CHOLMOD analysis are kept; the blending operators' values and the
        ``Con`` Hessian are recomputed. The identity maps then reproduce ``V``
        and ``Rot`` / ``Con`` measure the deviation from a rigid motion of it.

        Raises
        ------
        ValueError
            ``V`` not a finite (n, 3) array.
        """
        V = np.ascontiguousarray(V, dtype=np.float64)
        if V.shape != (self.n, 3) or not np.isfinite(V).all():
            raise ValueError(f"rebase needs finite positions of the graph's {self.n} vertices, shape ({self.n}, 3); got {V.shape}")
        self.graph = dataclasses.replace(self.graph, V=V, nodes=V[self.graph.node_index])
        self._set_positions()

    def _set_positions(self) -> None:
        """The values that depend on the graph's rest positions (blending operators, ``Con``)."""
        g = self.graph
        self._data_ops.rebase(g)
        if self.has_reverse:
            self._rev_ops.rebase(g)
        if self.has_landmarks:
            # point-to-point in all three axes: G = I for every pair, a constant Hessian per rest shape
            self._lm_ops.rebase(g)
            self._lm_H = self.w_landmark * self._blocks(self._lm_ops, np.tile([1.0, 0.0, 0.0, 1.0, 0.0, 1.0], (len(self.landmark_vertices), 1)))
        src, dst = self._con_src, self._con_dst
        dt = np.concatenate([g.nodes[dst] - g.nodes[src], np.ones((len(src), 1))], axis=1)  # [p_j - p_i, 1]
        self._con_dt = dt
        self._con_dp = g.nodes[src] - g.nodes[dst]
        et = np.array([0.0, 0.0, 0.0, 1.0])
        I3 = np.eye(3)
        blk_ii = np.einsum("ac,eb,ed->eabcd", I3, dt, dt).reshape(-1, 12, 12)
        blk_ij = -np.einsum("ac,eb,d->eabcd", I3, dt, et).reshape(-1, 12, 12)
        blocks = np.concatenate([blk_ii, blk_ij, blk_ij.transpose(0, 2, 1)]).reshape(-1, 144)
        self._H_con = (self._con_H_jj + self._con_scatter_H @ blocks).reshape(self.nb, 12, 12)
        # the deformation operator's values: w_ia [v_i - p_a, 1], and sum_a w_ia p_a
        U = np.concatenate([g.V[:, None, :] - g.nodes[g.vertex_nodes], np.ones(g.vertex_nodes.shape + (1,))], axis=2)
        self._deform_op.data[:] = (g.vertex_weights[:, :, None] * U).ravel()
        self._deform_offset = np.einsum("nk,nka->na", g.vertex_weights, g.nodes[g.vertex_nodes])

    def deform(self, X: np.ndarray) -> np.ndarray:
        """Deformed vertices (n, 3) for node maps ``X`` (m, 3, 4): the graph's
        :meth:`~transplant.deform.graph.DeformationGraph.deform` as one sparse product."""
        return self._deform_op @ np.ascontiguousarray(X.transpose(0, 2, 1)).reshape(4 * self.m, 3) + self._deform_offset

    def _init_reverse(self, Q, NQ, WQ, ukeys, aa, bb) -> None:
        """Check and store the target-to-source term's samples; its operators cover all vertices."""
        self.has_reverse = Q is not None
        if not self.has_reverse:
            return
        n = self.n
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
        self._rev_ops = _BlendOperators(self.graph, np.arange(n), ukeys, aa, bb)

    def _reverse(self, tree: cKDTree, Y: np.ndarray, VN: np.ndarray, cos_max: float) -> _Reverse:
        """Nearest deformed vertex of every target sample (``tree``: over ``Y``), residuals and active set."""
        _, i = tree.query(self.rev_points, workers=-1)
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
        return self._blocks(self._rev_ops, G6)

    def _reverse_gradient(self, R: _Reverse) -> np.ndarray:
        rn = np.zeros((self.n, 3))
        np.add.at(rn, R.nearest, (R.r * self.rev_weights)[:, None] * self.rev_normals)
        return self._node_gradient(self._rev_ops, rn)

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
        Y = self.deform(X)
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
        tree = cKDTree(Y) if (self.has_reverse or self.two_way is not None) else None
        cross = None
        if self.two_way is not None:
            d_other, _ = tree.query(pc, workers=-1)
            cross = ~(far | bad_angle) & (np.linalg.norm(pc - Yd, axis=1) > self.two_way * d_other + float(sdf.spacing))
            bad_angle = bad_angle | cross
        active = ~(far | bad_angle)
        r = np.where(active, r_raw, 0.0)
        N = N * active[:, None]
        rev = self._reverse(tree, Y, VN, cos_max) if self.has_reverse else None
        return _Linearisation(Y, r, N, far, bad_angle, r_raw, rev, cross)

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

    def _blocks(self, ops: _BlendOperators, G6: np.ndarray) -> np.ndarray:
        """Hessian block values (nb, 144) of a term over ``ops``' vertices with per-vertex ``G6`` (six entries of ``G``)."""
        HB = (ops.hess @ G6).reshape(self.nb, 4, 4, 6)  # (bid, beta, delta, alpha-gamma)
        H = HB[..., self._g_sym]  # (bid, beta, delta, alpha, gamma)
        return np.ascontiguousarray(H.transpose(0, 3, 1, 4, 2)).reshape(self.nb, 144)

    def _node_gradient(self, ops: _BlendOperators, rn: np.ndarray) -> np.ndarray:
        """Gradient per node (m, 12) of a term over ``ops``' vertices with per-vertex weighted residual vectors ``rn``."""
        gb = (ops.grad @ rn).reshape(self.m, 4, 3)
        return np.ascontiguousarray(gb.transpose(0, 2, 1)).reshape(self.m, 12)

    def _data_hessian(self, N: np.ndarray) -> np.ndarray:
        """``J_d^T W J_d`` block values (nb, 144) for unit normals ``N`` (s, 3) (zero rows pruned)."""
        iu, ju = self._g_pairs
        return self._blocks(self._data_ops, N[:, iu] * N[:, ju] * self.data_weights[:, None])

    def _data_gradient(self, r: np.ndarray, N: np.ndarray) -> np.ndarray:
        """``J_d^T W r`` per node, (m, 12)."""
        return self._node_gradient(self._data_ops, (r * self.data_weights)[:, None] * N)

    # --------------------------------------------------------------- landmarks
    def _init_landmarks(self, vertices, points, weight, ukeys, aa, bb) -> None:
        """Check and store the landmark pairs (source vertex -> point); their Hessian is constant per rest shape."""
        self.has_landmarks = vertices is not None and len(vertices) > 0
        if not self.has_landmarks:
            return
        idx = np.asarray(vertices, dtype=np.int64).ravel()
        Q = np.ascontiguousarray(points, dtype=np.float64)
        if idx.min() < 0 or idx.max() >= self.n:
            raise ValueError(f"landmark source vertices must be in [0, {self.n}), got {idx.min()}..{idx.max()}")
        if Q.shape != (len(idx), 3) or not np.isfinite(Q).all():
            raise ValueError(f"landmark points must be a finite ({len(idx)}, 3) array, got shape {Q.shape}")
        if not (np.isfinite(weight) and weight >= 0):
            raise ValueError(f"landmark weight must be finite and >= 0, got {weight}")
        self.landmark_vertices, self.landmark_points, self.w_landmark = idx, Q, float(weight)
        self._lm_ops = _BlendOperators(self.graph, idx, ukeys, aa, bb)

    def landmark_residuals(self, Y: np.ndarray) -> np.ndarray:
        """``Trans(v_l) - q_l`` (l, 3) of the landmark pairs at deformed vertices ``Y`` (n, 3)."""
        return Y[self.landmark_vertices] - self.landmark_points

    def landmark_energy(self, Y: np.ndarray) -> float:
        """``w_landmark sum_l |Trans(v_l) - q_l|^2`` (0 without landmarks)."""
        if not self.has_landmarks:
            return 0.0
        r = self.landmark_residuals(Y)
        return self.w_landmark * float(np.sum(r * r))

    def _pcg(self, A: sp.csc_matrix, b: np.ndarray, iterations: int, rtol: float = 1e-3) -> np.ndarray:
        """Solve ``A x = b`` by CG from 0, preconditioned with the stored factor (at most ``iterations``)."""
        x = np.zeros_like(b)
        r = b.copy()
        z = self._solver.solve(r)
        p = z.copy()
        rz = float(r @ z)
        stop = rtol * float(np.sqrt(b @ b))
        for _ in range(int(iterations)):
            Ap = A @ p
            a = rz / float(p @ Ap)
            x += a * p
            r -= a * Ap
            if float(np.sqrt(r @ r)) <= stop:
                break
            z = self._solver.solve(r)
            rz_new = float(r @ z)
            p = z + (rz_new / rz) * p
            rz = rz_new
        return x

    def _matrix(self, blocks: np.ndarray) -> sp.csc_matrix:
        data = blocks.reshape(-1)[self._perm]
        n = 12 * self.m
        return sp.csc_matrix((data, self._indices, self._indptr), shape=(n, n))

    # ------------------------------------------------------------------- run
    @single_threaded_blas
    def run(
        self,
        sdf,
        X0: np.ndarray | None = None,
        *,
        settings: RegisterSettings | None = None,
        refactor: str = "step",
        cg_iterations: int = 8,
        max_retries: int = 6,
    ) -> CoarseResult:
        """Minimise ``E_reg2`` by Gauss-Newton along the ``w_dist`` schedule.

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
        settings : transplant.settings.RegisterSettings, optional
            The schedule (:func:`weight_schedule`: ``w_dist_start``,
            ``w_dist_factor``, ``w_dist_max``, ``max_steps``), ``tolerance``
            (at the top weight: stop when the energy decreases by less than
            this fraction in a step, or no vertex moves more than it, in
            graph coordinates) and the pruning (``prune_distance`` target
            point spacings, ``prune_angle`` degrees). Default
            ``RegisterSettings()``.
        refactor : {'step', 'run', 'schedule'}
            ``'step'``: every trial factorises its normal equations (exact
            Gauss-Newton steps). ``'run'``: the first trial's factor is kept
            for the whole run and later trials solve their own normal
            equations by at most ``cg_iterations`` conjugate-gradient
            iterations preconditioned with it (inexact steps; for runs that
            start near the solution, e.g. the tracker's per-frame stage,
            where the normal equations change little between steps).
            ``'schedule'``: exact steps while ``w_dist`` rises; at the top
            weight, where only the linearisation changes, the first trial's
            factor is kept as with ``'run'``.
        cg_iterations : int
            Cap on the preconditioned CG iterations per inexact trial, ``>= 1``.
        max_retries : int
            Rejected trials per step (damping raised each time) before the
            solver stops.

        Returns
        -------
        CoarseResult

        Raises
        ------
        NoCorrespondences
            When every correspondence is pruned (no overlap with the target,
            or inward-facing normals).
        ValueError
            A bad schedule, ``refactor``, ``cg_iterations`` or ``X0``.

        References
        ----------
        H. B. Nielsen, "Damping parameter in Marquardt's method", IMM-REP
        1999-05, DTU (gain-ratio damping update).
        """
        s = RegisterSettings() if settings is None else settings
        schedule = weight_schedule(s)
        if refactor not in ("step", "run", "schedule"):
            raise ValueError(f"refactor must be 'step', 'run' or 'schedule', got {refactor!r}")
        if int(cg_iterations) < 1:
            raise ValueError(f"cg_iterations must be >= 1, got {cg_iterations}")
        X = self.graph.identity() if X0 is None else np.array(X0, dtype=np.float64)
        if X.shape != (self.m, 3, 4):
            raise ValueError(f"X0 must have shape ({self.m}, 3, 4), got {X.shape}")
        st = _RunState(X, self._linearise(sdf, X, s.prune_distance, s.prune_angle), self._rot(X), self._con(X), self.damping)
        trial = _Trials(refactor, int(cg_iterations), int(max_retries))
        steps: list[dict] = []
        converged = False
        for step in schedule:
            _require_correspondences(st.L)
            done = self._damped_step(sdf, st, step, s, trial)
            if done is None:
                log.info("coarse registration: no further decrease (damping %.3g); stopping", st.lam)
                converged = True
                break
            E, En, move = done
            steps.append(self._step_record(st, step.w_dist, En, move))
            st.trials = 0
            log.debug("coarse step %d: %s", len(steps), steps[-1])
            if step.top and ((E - En) <= s.tolerance * E or move <= s.tolerance):
                converged = True
                break
        return CoarseResult(st.X, st.L.Y, steps, converged)

    def _normal_equations(self, L: _Linearisation, rot, con, w: float):
        """Energy, Hessian blocks (nb, 144) and gradient (12 m,) of ``E_reg2`` at weight ``w`` about ``L``."""
        Hr, gr_, Er = rot
        gc, Ec = con
        E = w * (self.data_energy(L.r) + self.reverse_energy(L.rev.r if L.rev else None)) + self.w_rot * Er + self.w_con * Ec
        E += self.landmark_energy(L.Y)
        H = w * self._data_hessian(L.N)
        gd = self._data_gradient(L.r, L.N)
        if L.rev is not None:
            H += w * self._reverse_hessian(L.rev)
            gd += self._reverse_gradient(L.rev)
        H += self.w_con * self._H_con.reshape(self.nb, 144)
        H[self.diag_bid] += self.w_rot * Hr.reshape(self.m, 144)
        grad = (w * gd + self.w_rot * gr_ + self.w_con * gc).reshape(-1)
        if self.has_landmarks:
            H += self._lm_H
            grad += self.w_landmark * self._node_gradient(self._lm_ops, self.landmark_residuals(L.Y)).reshape(-1)
        return E, H, grad

    def _trial_energy(self, Ln: _Linearisation, L: _Linearisation, w: float, rot_n, con_n) -> float:
        """Energy at the trial state ``Ln`` with the active set and reverse correspondences of ``L``."""
        r_old = np.where(~(L.far | L.bad), Ln.r_raw, 0.0)
        Ed_n = self.data_energy(r_old)
        if L.rev is not None:
            Ed_n += self.reverse_energy(self.reverse_residuals(Ln.Y, L.rev))
        return w * Ed_n + self.w_rot * rot_n[2] + self.w_con * con_n[1] + self.landmark_energy(Ln.Y)

    def _solve_trial(self, A: sp.csc_matrix, grad: np.ndarray, st: "_RunState", step: WeightStep, trial: "_Trials") -> np.ndarray:
        """Solution of ``A x = grad``: factorised (refactorised as ``trial.refactor`` says) or by preconditioned CG."""
        refactor = trial.refactor
        if self._solver is None:
            self._solver = SPDSolver(A, **self.solver_options)
            st.factored = True
        elif refactor == "step" or not st.factored or (refactor == "schedule" and not st.top_factored):
            self._solver.refactor(A)
            st.factored = True
        exact = refactor == "step" or (refactor == "schedule" and not st.top_factored)
        st.top_factored = st.top_factored or (refactor == "schedule" and step.top)
        if exact:
            return self._solver.solve(grad)
        return self._pcg(A, grad, trial.cg_iterations)

    def _damped_step(self, sdf, st: "_RunState", step: WeightStep, s: RegisterSettings, trial: "_Trials"):
        """One accepted Levenberg-damped Gauss-Newton step from ``st`` (updated in place), or None.

        Returns
        -------
        (E, En, move) or None
            Energies before and after and the largest vertex move; None when
            no trial lowered the energy within ``trial.max_retries`` retries
            (or, at the top weight, the rise is within ``tolerance``).
        """
        w = step.w_dist
        L = st.L
        E, H, grad = self._normal_equations(L, st.rot, st.con, w)
        scale = float(np.mean(H[self.diag_bid][:, ::13].sum(axis=1))) / 12.0
        diag_blocks = H[self.diag_bid]
        for _ in range(trial.max_retries + 1):
            mu = st.lam * scale
            H[self.diag_bid] = diag_blocks + mu * _EYE12
            A = self._matrix(H)
            delta = -self._solve_trial(A, grad, st, step, trial)
            Xn = st.X + delta.reshape(self.m, 3, 4)
            Ln = self._linearise(sdf, Xn, s.prune_distance, s.prune_angle)
            rot_n = self._rot(Xn)
            con_n = self._con(Xn)
            st.trials += 1
            En = self._trial_energy(Ln, L, w, rot_n, con_n)
            # decrease predicted by the damped Gauss-Newton model
            pred = float(mu * (delta @ delta) - grad @ delta)
            if En <= E * (1.0 + 1e-10):
                rho = (E - En) / pred if pred > 0 else 1.0
                st.lam = max(st.lam * max(1.0 / 3.0, 1.0 - (2.0 * min(rho, 1.0) - 1.0) ** 3), self.damping)
                st.nu = 2.0
                move = float(np.max(np.linalg.norm(Ln.Y - L.Y, axis=1)))
                st.X, st.L, st.rot, st.con = Xn, Ln, rot_n, con_n
                return E, En, move
            if step.top and En - E <= s.tolerance * E:
                break  # at the top weight and within tolerance: converged
            st.lam *= st.nu
            st.nu *= 2.0
            log.debug("coarse step at w_dist %.3g: trial rejected (E %.6g -> %.6g, predicted %.3g), damping %.3g", w, E, En, pred, st.lam)
        return None

    def _step_record(self, st: "_RunState", w: float, En: float, move: float) -> dict:
        """The record of an accepted step (:attr:`CoarseResult.steps`) at the new state ``st``."""
        L, rot, con = st.L, st.rot, st.con
        act = ~(L.far | L.bad)
        return dict(
            w_dist=w,
            E=En,
            E_dist=self.data_energy(L.r),
            E_reverse=self.reverse_energy(L.rev.r) if L.rev is not None else 0.0,
            reverse_active=float(L.rev.active.mean()) if L.rev is not None else float("nan"),
            E_rot=rot[2],
            E_con=con[1],
            E_landmark=self.landmark_energy(L.Y),
            rms=float(np.sqrt(np.mean(L.r[act] ** 2))) if act.any() else float("nan"),
            pruned_distance=float(L.far.mean()),
            pruned_angle=float(L.bad.mean()),
            pruned_two_way=float(L.cross.mean()) if L.cross is not None else 0.0,
            move=move,
            damping=st.lam,
            trials=st.trials,
        )


_EYE12 = np.eye(12).reshape(144)


@dataclass
class _RunState:
    """The state of :meth:`GraphRegistration.run` between steps (internal)."""

    X: np.ndarray  # (m, 3, 4) node maps
    L: _Linearisation  # the data term at X
    rot: tuple  # Rot Hessian, gradient, energy at X
    con: tuple  # Con gradient, energy at X
    lam: float  # Levenberg damping, relative
    nu: float = 2.0  # its growth on the next rejection
    factored: bool = False  # the factor was computed in this run
    top_factored: bool = False  # 'schedule': the factor of the top weight is kept
    trials: int = 0  # trials since the last accepted step


class _Trials(NamedTuple):
    """How :meth:`GraphRegistration.run` solves a step's trials (internal)."""

    refactor: str
    cg_iterations: int
    max_retries: int


def _require_correspondences(L: _Linearisation) -> None:
    """Raise :class:`NoCorrespondences` when every data vertex of ``L`` is pruned."""
    if not (~(L.far | L.bad)).any():
        raise NoCorrespondences(
            "deformable registration failed: every correspondence is pruned (no source vertex "
            "projects onto the target within the distance / normal-angle tests); check the "
            "pre-alignment and that both meshes' normals face outwards"
        )


class WeightStep(NamedTuple):
    """One Gauss-Newton step of the ``w_dist`` schedule (:func:`weight_schedule`).

    Attributes
    ----------
    w_dist : float
        Weight of the fitting terms (``E_dist2`` and the target-to-source
        term) at this step.
    top : bool
        The step is at the top weight ``w_dist_max``: the convergence tests
        apply, and ``refactor='schedule'`` keeps its factor from here on.
    """

    w_dist: float
    top: bool


def weight_schedule(settings: RegisterSettings) -> list[WeightStep]:
    """The ``w_dist`` schedule of :meth:`GraphRegistration.run` as one record per step.

    ``max_steps`` steps: ``w_dist`` starts at ``w_dist_start`` and is
    multiplied by ``w_dist_factor`` after every step up to ``w_dist_max``
    (Li et al. 2008 double it); the steps at the top weight repeat until the
    run converges.

    Parameters
    ----------
    settings : transplant.settings.RegisterSettings

    Returns
    -------
    list of WeightStep
        ``max_steps`` entries.

    Raises
    ------
    ValueError
        Unless ``0 < w_dist_start <= w_dist_max``, ``w_dist_factor >= 1``
        and ``max_steps >= 1``.

    Examples
    --------
    >>> from transplant.settings import RegisterSettings
    >>> [(s.w_dist, s.top) for s in weight_schedule(RegisterSettings(w_dist_start=8.0, max_steps=4))]
    [(8.0, False), (32.0, True), (32.0, True), (32.0, True)]
    """
    start, factor, top = settings.w_dist_start, settings.w_dist_factor, settings.w_dist_max
    if not (start > 0 and top >= start and factor >= 1.0):
        raise ValueError(f"need 0 < w_dist_start <= w_dist_max and w_dist_factor >= 1, got {start}, {top}, {factor}")
    if settings.max_steps < 1:
        raise ValueError(f"max_steps must be >= 1, got {settings.max_steps}")
    w = float(start)
    steps = []
    for _ in range(int(settings.max_steps)):
        steps.append(WeightStep(w, w >= top))
        w = min(w * factor, top)
    return steps


def data_subset(V: np.ndarray, count: int | None):
    """Evenly spread data vertices and the number of vertices each stands for.

    Farthest-point sampling (compiled, one pass over the vertices per
    pick, from the vertex nearest the centroid) picks ``count`` vertices; every vertex is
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
    from ..geometry._mesh_kernels import farthest_point_kernel

    P = np.ascontiguousarray(V, dtype=np.float64)
    start = int(np.argmin(np.einsum("ij,ij->i", P - P.mean(0), P - P.mean(0))))
    idx = np.empty(int(count), dtype=np.int64)
    farthest_point_kernel(P, start, int(count), idx, np.full(n, np.inf))
    idx = np.sort(idx)
    _, owner = cKDTree(V[idx]).query(V, workers=-1)
    return idx, np.bincount(owner, minlength=len(idx)).astype(np.float64)
