"""Robust deformable registration of a source frame onto a target mesh.

Süßmuth, Zollhöfer & Greiner (2010), Sec. 3, in three phases:

1. **Pre-alignment** (:func:`transplant.registration.prealign.prealign`): a user-given 4x4
   similarity, or an automatic one (PCA hypotheses + trimmed similarity ICP).
2. **Coarse non-rigid registration** with an embedded deformation graph
   (:class:`transplant.deform.graph.DeformationGraph`): Gauss-Newton on
   the 12 affine unknowns per node minimising

   .. math::

       E_{reg2} = w_{dist} \\sum_i f_P(\\mathrm{Trans}(v_i))^2
                + w_{rot} \\sum_j \\mathrm{Rot}(n_j)
                + w_{con} \\sum_{(i,j)} \\mathrm{Con}(e_{ij}),

   with ``f_P`` the target's Hermite-RBF signed distance (target vertices and
   vertex normals), plus a target-to-source term (see *Deviations*),
   ``w_con = 30`` (paper: 10) and ``w_rot = 10`` (paper: 1; both in another
   unit, see *Settings*) and ``w_dist`` growing by ``w_dist_factor = 4``
   each step from 1/128 to 32 (Li et al. 2008 double it), then further steps at the top
   weight until converged. The data term runs on an evenly spread subset of
   the vertices (about ten per node, each weighted by the number of vertices
   it stands for), so a step costs the same for any mesh size.
   Correspondences are pruned with the tests of Sec. 2: the
   pseudo-correspondence farther than ``prune_distance`` target point
   spacings from the nearest target point, or the angle between the deformed
   mesh's vertex normal and the HRBF gradient above ``prune_angle``.
3. **Final warp** (:class:`transplant.tracking.Tracker`, Sec. 2): ARAP +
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
one is seen through ``P``, :class:`transplant.implicit.sdf.NormalisedSDF`).

**Data term.** The residual per vertex is ``f / |grad f|`` with the unit
normal ``grad f / |grad f|`` as its Jacobian direction (first-order distance
to the zero set; equals ``f`` for an exact signed distance), which keeps the
point-to-plane behaviour of Sec. 2 also where the HRBF is not a unit-slope
distance. The angle test uses the gradient at the current position.

**Deviations from the paper** (each measured on the demo pairs of
:func:`transplant.demo.animation.make_demo`, seed 0, as the mean correspondence error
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
* *Two-way correspondence test* (``two_way = 1.5``): a data vertex ``y_i``
  is pruned when another deformed vertex lies much nearer to its
  pseudo-correspondence ``c_i`` (``|c_i - y_i| > 1.5 d_Y(c_i) + spacing``):
  ``c_i`` then belongs to another part of the source. On real bodies whose
  arms hang beside the hips in the source and are raised in the target
  (faust-dev body 0 onto body 20), the hand was pulled onto the hip and the
  arm folded: 3.16% mean / 22% p95 correspondence error, 0.78% / 2.66%
  with the test. It changes nothing on the demo pair (0.98% / 1.84%).
* ``w_con = 30`` instead of 10 (see *Settings*).
* *Faster schedule* (``w_dist_factor = 4``): ``w_dist`` grows by 4 per step
  instead of doubling, so the top weight is reached in 7 steps instead of
  13 (docs/measurements.md, registration speed).

**Settings.** :func:`register` takes every option from one
:class:`transplant.settings.RegisterSettings` (its defaults are the only
ones); the coarse stage's ``w_dist`` schedule is the list of step records
:func:`transplant.deform.graph_solver.weight_schedule` builds from it. The
fields, with the measurements behind their defaults:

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
w_dist_start, w_dist_max, w_dist_factor : float
    The fitting-weight schedule: ``w_dist`` starts at ``w_dist_start`` and
    is multiplied by ``w_dist_factor`` per step up to ``w_dist_max``
    (paper: 1/128 doubling up to 32).
max_steps : int
    Gauss-Newton steps in total.
tolerance : float
    Convergence test at the top weight (see :meth:`transplant.deform.graph_solver.GraphRegistration.run`).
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
    :func:`transplant.deform.graph_solver.data_subset`); default ``10 * n_nodes``, at most ``n``. The
    final warp always uses every vertex. Pass ``n`` for all vertices.
damping : float
    Minimal Levenberg damping of the coarse stage, relative to the mean
    diagonal of the normal equations. Weakly constrained directions
    (nodes with few vertices, the quartic ``Rot``) make undamped
    Gauss-Newton steps overshoot; ``1e-4`` removes the rejected trials
    on the demo and cactus pairs without changing the result measurably.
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
    Weight of the target-to-source term relative to ``E_dist2`` (*Deviations*); 0 disables it (the paper's energy). Mean
    correspondence error on the demo pairs with 1 / 0: 3K -> 9K 0.96% /
    1.26%; 600 -> 1200 1.43% / 1.34%; 1000 -> 3000 1.17% / 1.11%. The
    term also guards the coarse stage against a too smooth target: with
    one HRBF level left out on 600 -> 1200 the error is 1.64% with it
    and 41% without.
reverse_samples : int, optional
    Target samples of the target-to-source term (farthest-point
    sampled, weighted by their cells, :func:`transplant.deform.graph_solver.data_subset`); default
    ``data_samples``. The same samples drive ``coarse_levels_skip='auto'``.
projection_steps : int
    Newton steps onto the zero set of the coarse distance for the
    pseudo-correspondences of the hole test, ``>= 1`` (1: the paper's
    first-order ``x - f n``). Default 3: on the 11K -> 53K demo pair the
    first step prunes 0% instead of 11% of the correspondences (error
    0.98% against 5.9%, with ``w_con = 10`` and no target-to-source term).
w_landmark : float
    Weight of the landmark term ``w_landmark sum_l |Trans(v_l) - q_l|^2``
    (normalised coordinates) at every coarse step; the fitting term's
    weight grows from ``w_dist_start`` to ``w_dist_max`` per vertex, so
    the landmarks steer the early, nearly rigid steps and the data
    decides at the end.
two_way : float or None
    Ratio of the coarse stage's two-way correspondence test (*Deviations*;
    :class:`transplant.deform.graph_solver.GraphRegistration`); ``None``
    disables it. Its pruned share per step is ``pruned_two_way`` in
    ``metrics['steps']`` (also counted in ``pruned_angle``).

**Solver.** :class:`transplant.deform.graph_solver.GraphRegistration`
(patterns and CHOLMOD analysis built once, Levenberg-damped Gauss-Newton).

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
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import NamedTuple

import igl
import numpy as np

from ..deform.graph import DeformationGraph
from .diagnose import diagnose_pruning
from ..deform.graph_solver import CoarseResult, GraphRegistration, NoCorrespondences, data_subset
from ..implicit.hrbf import HRBF
from ..geometry.mesh import bbox_diagonal, validate_mesh, vertex_normals
from ..geometry.pointcloud import mean_spacing
from .prealign import PrealignResult, PrealignSettings, prealign
from ..geometry.rigid import Similarity
from ..implicit.sdf import NormalisedSDF, SmoothedSDF, project_to_zero_set
from ..settings import HrbfSettings, RegisterSettings, TrackSettings, takes_settings
from ..tracking import Tracker

__all__ = [
    "RegistrationResult",
    "register",
    "surface_distance",
    "coarse_skip",
    "landmark_pairs",
    "PREALIGN_SETTINGS",
    "timed",
]

log = logging.getLogger(__name__)

#: Settings of :func:`transplant.registration.prealign.prealign` used by :func:`register` unless
#: ``prealign_settings`` is given: half the samples and ICP iterations of
#: its own defaults. The pre-alignment only has to bring the source within the
#: coarse stage's reach; the graph stage does the rest.
PREALIGN_SETTINGS = PrealignSettings(n_samples=1000, max_iterations=30)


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


def landmark_pairs(landmarks, V_src: np.ndarray, V_tgt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Source vertices and target points of user landmark pairs.

    Parameters
    ----------
    landmarks : sequence of (source, target) pairs or None
        Each side a vertex index (int) or a point (3 numbers) of its mesh;
        a source point stands for its nearest source vertex.
    V_src : (n, 3) float64
    V_tgt : (nt, 3) float64

    Returns
    -------
    vertices : (l,) int64
    points : (l, 3) float64
        Target coordinates.

    Raises
    ------
    ValueError
        A pair that is not two entries, an index outside its mesh, a point
        that is not 3 finite numbers, or two pairs on one source vertex;
        the message names the pair (``landmarks[i]``).
    """
    if landmarks is None or len(landmarks) == 0:
        return np.zeros(0, dtype=np.int64), np.zeros((0, 3))
    from scipy.spatial import cKDTree

    def side(value, V, what, i):
        if isinstance(value, (int, np.integer)) and not isinstance(value, bool):
            if not 0 <= int(value) < len(V):
                raise ValueError(f"landmarks[{i}]: {what} vertex {value} is outside [0, {len(V)}) of the {what} mesh")
            return int(value), V[int(value)]
        try:
            p = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError):
            p = None
        if p is None or p.shape != (3,) or not np.isfinite(p).all():
            raise ValueError(f"landmarks[{i}]: the {what} side {value!r} is neither a vertex index nor a point [x, y, z]")
        return None, p

    src, tgt = [], []
    for i, pair in enumerate(landmarks):
        if not isinstance(pair, (list, tuple, np.ndarray)) or len(pair) != 2:
            raise ValueError(f"landmarks[{i}] = {pair!r} is not a pair [source, target] (each a vertex index or a point [x, y, z])")
        j, p = side(pair[0], V_src, "source", i)
        src.append(int(cKDTree(V_src).query(p)[1]) if j is None else j)
        tgt.append(side(pair[1], V_tgt, "target", i)[1])
    src = np.asarray(src, dtype=np.int64)
    u, c = np.unique(src, return_counts=True)
    if (c > 1).any():
        raise ValueError(f"landmarks: several pairs on source vertex {int(u[c > 1][0])}; give each source vertex one target")
    return src, np.asarray(tgt, dtype=np.float64)


def surface_distance(X: np.ndarray, V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Unsigned distance of points ``X`` (m, 3) to the mesh ``(V, F)``, (m,)."""
    d2, _, _ = igl.point_mesh_squared_distance(
        np.ascontiguousarray(X, dtype=np.float64), np.ascontiguousarray(V, dtype=np.float64), np.ascontiguousarray(F, dtype=np.int64)
    )
    return np.sqrt(np.maximum(d2, 0.0))


@contextmanager
def timed(seconds: dict, stage: str):
    """Context manager: add the wall seconds of its block to ``seconds[stage]``.

    Examples
    --------
    >>> seconds = {}
    >>> with timed(seconds, "work"):
    ...     pass
    >>> list(seconds)
    ['work']
    """
    t0 = time.perf_counter()
    try:
        yield
    finally:
        seconds[stage] = seconds.get(stage, 0.0) + (time.perf_counter() - t0)


class Frame(NamedTuple):
    """The normalised source frame of a registration (module docstring, *Frame of the target and units*).

    Target coordinates ``x`` map to ``(P^{-1}(x) - centre) / D``.

    Attributes
    ----------
    sim : transplant.geometry.rigid.Similarity
        The pre-alignment ``P`` (source -> target).
    centre : (3,) float64
        Bounding-box centre of the mapped target ``P^{-1}(V_T)``.
    D : float
        Its bounding-box diagonal.
    """

    sim: Similarity
    centre: np.ndarray
    D: float

    @classmethod
    def of(cls, sim: Similarity, Vt: np.ndarray) -> "Frame":
        """The frame of the target vertices ``Vt`` (nt, 3) seen through the pre-alignment ``sim``."""
        Vt_src = ((Vt - sim.translation) @ sim.rotation) / sim.scale
        lo, hi = Vt_src.min(axis=0), Vt_src.max(axis=0)
        return cls(sim, 0.5 * (lo + hi), bbox_diagonal(Vt_src))

    def from_source(self, V: np.ndarray) -> np.ndarray:
        """Source coordinates (n, 3) -> normalised coordinates (n, 3)."""
        return (V - self.centre) / self.D

    def from_target(self, X: np.ndarray) -> np.ndarray:
        """Target coordinates (m, 3) -> normalised coordinates (m, 3)."""
        sim = self.sim
        return (((X - sim.translation) @ sim.rotation) / sim.scale - self.centre) / self.D

    def to_target(self, Y: np.ndarray) -> np.ndarray:
        """Normalised coordinates (n, 3) -> target coordinates (n, 3)."""
        return self.sim.apply(Y * self.D + self.centre)

    @property
    def diagonal(self) -> float:
        """The normalising diagonal in target units, ``scale * D``."""
        return self.sim.scale * self.D


def check_settings(s: RegisterSettings) -> None:
    """Raise ``ValueError`` on a ``node_spacing``, ``coarse_prune_spacing`` or ``coarse_levels_skip`` outside its range."""
    if s.node_spacing is not None and not s.node_spacing > 0:
        raise ValueError(f"node_spacing must be positive (a fraction of the target diagonal), got {s.node_spacing}")
    if s.coarse_prune_spacing not in ("target", "coarser"):
        raise ValueError(f"coarse_prune_spacing must be 'target' or 'coarser', got {s.coarse_prune_spacing!r}")
    skip = s.coarse_levels_skip
    if not (skip == "auto" or (isinstance(skip, (int, np.integer)) and skip >= 0)):
        raise ValueError(f"coarse_levels_skip must be 'auto' or an integer >= 0, got {skip!r}")


def target_distance(target_sdf, Yt: np.ndarray, Ft: np.ndarray, frame: Frame, hrbf_settings: HrbfSettings | None):
    """The target's distance in normalised coordinates: ``target_sdf`` seen through ``frame``, or an HRBF fitted to ``Yt`` (nt, 3).

    Raises
    ------
    ValueError
        ``target_sdf`` lacks part of the HRBF interface.
    """
    if target_sdf is None:
        return HRBF.fit(Yt, vertex_normals(Yt, Ft), settings=hrbf_settings)
    for attr in ("evaluate", "spacing", "points", "nearest_point_distance"):
        if not hasattr(target_sdf, attr):
            raise ValueError(f"target_sdf lacks .{attr}; pass an HRBF (transplant.implicit.hrbf.HRBF) fitted to the target")
    return NormalisedSDF(target_sdf, frame.centre, frame.D, frame=frame.sim)


def build_graph(Ys: np.ndarray, Fs: np.ndarray, s: RegisterSettings) -> DeformationGraph:
    """The deformation graph on the pre-aligned source ``Ys`` (n, 3): ``n_nodes`` (default ``clip(n / 30, 100, 600)``) or ``node_spacing``."""
    n_nodes = s.n_nodes
    if n_nodes is None and s.node_spacing is None:
        n_nodes = min(int(np.clip(len(Ys) // 30, 100, 600)), len(Ys))
    return DeformationGraph.from_mesh(Ys, Fs, n_nodes=n_nodes, spacing=s.node_spacing, k=s.k)


def target_samples(Yt: np.ndarray, count: int | None) -> tuple[np.ndarray, np.ndarray]:
    """Evenly spread target samples (:func:`data_subset`): indices (t,) and weights (t,), all points with weight 1 for ``None``."""
    index, weights = data_subset(Yt, count)
    if index is None:
        return np.arange(len(Yt)), np.ones(len(Yt))
    return index, weights


def reverse_term(Yt: np.ndarray, Ft: np.ndarray, index: np.ndarray, weights: np.ndarray, n: int, w_reverse: float) -> dict:
    """Keyword arguments of :class:`GraphRegistration` for the target-to-source term (empty when ``w_reverse`` is 0).

    The samples' weights ``w_reverse * weights * n / nt`` sum to ``w_reverse n``
    (``n`` source vertices), so both directions weigh alike.
    """
    if not w_reverse > 0:
        return {}
    return dict(
        reverse_points=Yt[index],
        reverse_normals=vertex_normals(Yt, Ft)[index],
        reverse_weights=w_reverse * weights * (n / len(Yt)),
    )


def coarse_distance(sdf, Ys: np.ndarray, Q: np.ndarray, s: RegisterSettings):
    """The coarse stage's target distance: ``sdf`` without its ``skip`` finest levels, with the hole test's unit.

    Parameters
    ----------
    sdf : object
        The target distance (normalised coordinates).
    Ys : (n, 3) float64
        The pre-aligned source (for ``coarse_prune_spacing='coarser'``).
    Q : (q, 3) float64
        Target samples for ``coarse_levels_skip='auto'`` (:func:`coarse_skip`).
    s : RegisterSettings

    Returns
    -------
    coarse_sdf : SmoothedSDF
    skip : int
        Finest levels left out.

    Raises
    ------
    ValueError
        A fixed ``coarse_levels_skip`` that leaves no level of the HRBF.
    """
    unit = sdf.spacing
    if s.coarse_prune_spacing == "coarser":
        unit = max(unit, mean_spacing(Ys))
    hr = sdf.sdf if isinstance(sdf, NormalisedSDF) else sdf
    n_levels = len(getattr(hr, "levels", ()))
    if s.coarse_levels_skip == "auto":
        skip = coarse_skip(sdf, Q, n_levels, s.prune_distance, s.projection_steps) if n_levels else 0
    else:
        skip = int(s.coarse_levels_skip)
        if skip and n_levels and n_levels <= skip:
            raise ValueError(
                f"coarse_levels_skip={skip} leaves no level of a target HRBF with {n_levels} levels; skip fewer levels"
            )
        if skip and not n_levels:
            log.debug("target_sdf is not hierarchical: coarse_levels_skip=%d ignored", skip)
            skip = 0
    return SmoothedSDF(sdf, -1 - skip if skip else None, spacing=unit), skip


def run_coarse(solver: GraphRegistration, coarse_sdf, sdf, Ys: np.ndarray, Fs: np.ndarray, s: RegisterSettings) -> CoarseResult:
    """The coarse stage from the identity maps; a run that prunes every correspondence raises with a diagnosis.

    Raises
    ------
    RuntimeError
        Every correspondence pruned; the message says why (a scale
        mismatch, no overlap or inverted normals,
        :func:`transplant.registration.diagnose.diagnose_pruning`).
    """
    try:
        return solver.run(coarse_sdf, settings=s)
    except NoCorrespondences as exc:
        why = diagnose_pruning(Ys, vertex_normals(Ys, Fs), sdf)
        raise RuntimeError(f"{exc}. Diagnosis: {why.message}") from None


def final_warp(Y: np.ndarray, Fs: np.ndarray, sdf, s: RegisterSettings) -> tuple[np.ndarray, dict]:
    """The Sec. 2 tracker from the coarse result ``Y`` (n, 3) against the full distance ``sdf``.

    Returns
    -------
    V : (n, 3) float64
        ``Y`` itself when ``final_warp`` is off.
    metrics : dict
        ``warp_iterations``, ``warp_energies``, ``warp_pruned_fraction`` (empty when off).
    """
    if not s.final_warp:
        return Y, {}
    tracker = Tracker(Y, Fs, settings=TrackSettings(
        alpha=s.warp_alpha,
        max_iterations=s.warp_iterations,
        tolerance=s.warp_tolerance,
        prune_distance=s.prune_distance,
        prune_angle=s.prune_angle,
        coarse="none",  # the graph stage is the coarse stage
        predict=False,
        coverage=0.0,
    ))
    tr = tracker.step(sdf, Y)
    return np.asarray(tr.V, dtype=np.float64), {
        "warp_iterations": int(tr.iterations),
        "warp_energies": [float(x) for x in tr.energies],
        "warp_pruned_fraction": float(tr.pruned_distance + tr.pruned_angle) / len(Y),
    }


def coarse_metrics(pre: PrealignResult, graph: DeformationGraph, solver: GraphRegistration, skip: int, coarse: CoarseResult) -> dict:
    """The pre-alignment's and the coarse stage's entries of :attr:`RegistrationResult.metrics`."""
    metrics: dict = {
        # the source -> target similarity: retargeting places the animation with it
        "prealign": {"transform": pre.transform.tolist(), "hypothesis": pre.hypothesis, "residual": float(pre.residual),
                     "relative_residual": float(pre.relative_residual), "accepted_by": pre.accepted_by},
        "n_nodes": graph.n_nodes, "data_samples": solver.s, "coarse_levels_skip": skip, "steps": coarse.steps, "converged": coarse.converged}
    last = coarse.steps[-1] if coarse.steps else {"pruned_distance": float("nan"), "pruned_angle": float("nan")}
    metrics["pruned_fraction"] = last["pruned_distance"] + last["pruned_angle"]
    return metrics


def residual_metrics(V_out: np.ndarray, V_coarse: np.ndarray, Vt: np.ndarray, Ft: np.ndarray, diagonal: float) -> dict:
    """Distances of the result and of the coarse result to the target surface, mean and p95 over ``diagonal``."""
    d = surface_distance(V_out, Vt, Ft) / diagonal
    dc = surface_distance(V_coarse, Vt, Ft) / diagonal
    return {
        "residual_mean": float(d.mean()),
        "residual_p95": float(np.percentile(d, 95)),
        "coarse_residual_mean": float(dc.mean()),
        "coarse_residual_p95": float(np.percentile(dc, 95)),
    }


def landmark_metrics(vertices: np.ndarray, points: np.ndarray, V_coarse: np.ndarray, V_out: np.ndarray, diagonal: float) -> list:
    """Per landmark pair: source vertex, target point, and the residuals of the coarse and final results over ``diagonal``."""
    return [
        {"source_vertex": int(i), "target": q.tolist(), "residual_coarse": float(np.linalg.norm(V_coarse[i] - q) / diagonal),
         "residual": float(np.linalg.norm(V_out[i] - q) / diagonal)}
        for i, q in zip(vertices, points)
    ]


@takes_settings(RegisterSettings)
def register(
    V_src,
    F_src,
    V_tgt,
    F_tgt,
    *,
    target_sdf=None,
    transform=None,
    landmarks=None,
    settings: RegisterSettings | None = None,
    prealign_settings: PrealignSettings | None = None,
    hrbf_settings: HrbfSettings | None = None,
) -> RegistrationResult:
    """Register a source frame onto a target mesh (paper Sec. 3).

    Parameters
    ----------
    V_src : (n, 3) array_like
        Source vertices (the reference frame).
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
        (:func:`transplant.registration.prealign.prealign`).
    landmarks : sequence of (source, target) pairs, optional
        A few user correspondences, soft constraints of the coarse stage
        (not in the paper): ``source`` a source vertex index or a point
        (source coordinates; its nearest source vertex is used), ``target``
        a target vertex index or a point (target coordinates). Weighted by
        ``w_landmark``; reported with their residuals in
        ``metrics['landmarks']``.
    settings : transplant.settings.RegisterSettings, optional
        Every option of the registration (module docstring, *Settings*);
        default ``RegisterSettings()``.
    prealign_settings : transplant.registration.prealign.PrealignSettings, optional
        Options of the automatic pre-alignment; default
        :data:`PREALIGN_SETTINGS`.
    hrbf_settings : transplant.settings.HrbfSettings, optional
        Options of ``HRBF.fit`` when the target is fitted here.

    Returns
    -------
    RegistrationResult

    Raises
    ------
    ValueError
        On malformed meshes or settings.
    RuntimeError
        When the pre-alignment finds no acceptable alignment or every
        correspondence is pruned.
    """
    s = settings
    seconds: dict[str, float] = {}
    with timed(seconds, "total"):
        Vs = np.ascontiguousarray(V_src, dtype=np.float64)
        Fs = np.ascontiguousarray(F_src, dtype=np.int64)
        Vt = np.ascontiguousarray(V_tgt, dtype=np.float64)
        Ft = np.ascontiguousarray(F_tgt, dtype=np.int64)
        validate_mesh(Vs, Fs, "source")
        validate_mesh(Vt, Ft, "target")
        check_settings(s)
        with timed(seconds, "prealign"):
            pre = prealign(Vs, Vt, F_src=Fs, F_tgt=Ft, transform=transform,
                           settings=PREALIGN_SETTINGS if prealign_settings is None else prealign_settings)
        frame = Frame.of(pre.similarity, Vt)
        Ys, Yt = frame.from_source(Vs), frame.from_target(Vt)
        with timed(seconds, "hrbf_fit"):
            sdf = target_distance(target_sdf, Yt, Ft, frame, hrbf_settings)
        with timed(seconds, "graph"):
            graph = build_graph(Ys, Fs, s)
            data_samples = 10 * graph.n_nodes if s.data_samples is None else s.data_samples
            data_vertices, data_weights = data_subset(Ys, data_samples)
            t_index, t_weights = target_samples(Yt, data_samples if s.reverse_samples is None else s.reverse_samples)
            coarse_sdf, skip = coarse_distance(sdf, Ys, Yt[t_index], s)
            lm_src, lm_tgt = landmark_pairs(landmarks, Vs, Vt)
            lm = dict(landmark_vertices=lm_src, landmark_points=frame.from_target(lm_tgt)) if len(lm_src) else {}
            solver = GraphRegistration(graph, Fs, s, data_vertices=data_vertices, data_weights=data_weights,
                                       **reverse_term(Yt, Ft, t_index, t_weights, len(Vs), s.w_reverse), **lm)
        with timed(seconds, "coarse"):
            coarse = run_coarse(solver, coarse_sdf, sdf, Ys, Fs, s)
        metrics = coarse_metrics(pre, graph, solver, skip, coarse)
        with timed(seconds, "final_warp"):
            Yw, warp = final_warp(coarse.V, Fs, sdf, s)
        metrics.update(warp)
        V_out, V_coarse = frame.to_target(Yw), frame.to_target(coarse.V)
        metrics.update(residual_metrics(V_out, V_coarse, Vt, Ft, frame.diagonal))
        if len(lm_src):
            metrics["landmarks"] = landmark_metrics(lm_src, lm_tgt, V_coarse, V_out, frame.diagonal)
    metrics["seconds"] = seconds
    log.info(
        "register: %d nodes, %d coarse steps, residual mean %.3g / p95 %.3g of the target diagonal, %.2f s",
        graph.n_nodes, len(coarse.steps), metrics["residual_mean"], metrics["residual_p95"], seconds["total"],
    )
    return RegistrationResult(V_out, pre, V_coarse, graph, metrics)
