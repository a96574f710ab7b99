"""Animation reconstruction: track a template mesh through a scan sequence.

Per frame, the template tracked at the previous frame is deformed to
minimise (Süßmuth, Zollhöfer & Greiner 2010, Eqs. 1-3)

.. math::

    E = \\alpha \\sum_i f_P(\\hat v_i)^2
        + \\sum_i \\sum_{j \\in N(i)} w_{ij}
          \\| (\\hat v_i - \\hat v_j) - R_i (v_i - v_j) \\|^2 ,

the distance to the frame's implicit surface ``f_P`` plus the ARAP energy
(Sorkine & Alexa 2007) against the rest template with cotangent weights
``w_ij``. Flip-flop optimisation alternates

1. linearising ``f_P`` at the current positions (value ``f_i``, unit gradient
   ``n_i``, ``c_i = <v_i, n_i> - f_i``), pruning vertices whose pseudo
   correspondence ``v_i - f_i n_i`` lies in a hole of the scan or whose
   normal disagrees with ``n_i``;
2. fitting the rotations ``R_i`` (closest rotation to the covariance,
   Newton's method on SO(3) warm-started from the previous iteration's
   rotations, :func:`transplant.arap.rotations_newton`);
3. solving the 3n x 3n SPD system of Eq. 5,

   .. math::

      \\alpha n_i n_i^T \\hat v_i + \\sum_j 4 w_{ij} (\\hat v_i - \\hat v_j)
      = \\alpha c_i n_i + \\sum_j 2 w_{ij} (R_i + R_j)(v_i - v_j)

   (with ``R_i + R_j``: the derivative of E_def printed above Eq. 4; the text
   of Eq. 5 prints a minus sign).

Stopping
--------
With noisy scans the vertices keep jittering by a fraction of the noise, so
a test on the largest vertex move alone rarely fires. An iteration stops the
frame when either its largest vertex move is below ``tolerance`` bounding-box
diagonals (``'move'``) or it lowered the energy by less than
``energy_tolerance`` of its value (``'energy'``; both energies summed over
the vertices active at the earlier linearisation, so that a change of the
pruned set does not count as progress). An iteration that raises the energy
is discarded and stops the frame. The surface is evaluated once per
iteration, at all vertices: that evaluation serves the stopping test, the
reported residuals and the next linearisation.

Coverage term (a deviation from the paper)
------------------------------------------
``E_dist`` is one-sided: it measures how far each vertex is from the scan,
never whether the scan is covered by the mesh. Where a deformation stretches
a smooth part (the scan shows a longer body) the ARAP term prefers to slide
the unstretched template along the surface and leave part of the scan
uncovered; the vertices at the retracted end see the scan's side wall as
their nearest surface and are pruned by the angle test, so nothing pulls
them back. With ``coverage > 0`` the energy gets the scan-to-mesh
counterpart of the point-to-plane term,

.. math::

    E_{cov} = \\frac{n}{s} \\sum_k \\langle v_{i(k)} - p_k, m_{i(k)} \\rangle^2 ,

over ``s`` evenly spread scan points ``p_k`` (``sdf.points``), with
``i(k)`` the vertex nearest to ``p_k`` and ``m_i`` the unit vertex normal,
both taken at the linearisation like ``n_i`` and ``c_i``; ``n / s`` makes
the two data terms commensurate. It is added as ``alpha * coverage *
E_cov``. A pair is dropped when its vertex lies on the template's boundary
(scan parts the template does not contain) or when ``m_i`` and the
gradient of ``f_P`` at ``p_k`` differ by more than ``coverage_angle``
(default 90 degrees: only opposite-facing pairs, e.g. the two sides of a
thin part). The paper's 45 degrees would drop exactly the pairs that
matter: at a retracted end the end cap's normals are nearly orthogonal to
the side wall's gradient.
The system of Eq. 5 keeps its structure: the diagonal block of vertex ``i``
becomes ``alpha (n_i n_i^T + coverage c_i m_i m_i^T)`` with ``c_i`` the
pair count (scaled by ``n / s``), the right-hand side gains ``alpha
coverage (n / s) sum_k <p_k, m_i> m_i``. Scan points lie on flat faces
between the vertices' tangent planes, which biases a static frame by
``O(h^2 kappa)``; the README quotes the term's measured effect and cost.
The default is 1; 0 is the paper's energy.

Prediction, coarse stage and recovery for large motion (deviations from the paper)
-----------------------------------------------------------------------------------
Point-to-plane flip-flop only converges to the right pose when the frame is
close to the current mesh, and the paper starts every frame from the
previous one. Three additions carry the tracker across large inter-frame
motion (limbs moving a tenth of the diagonal and more between frames):

1. **Prediction** (``predict=True``). When the two previous results are
   known and the previous result does not fit the frame (more than
   ``coarse_fraction`` of an evenly spread subset of its vertices, outside
   the scan's holes, farther than ``coarse_threshold`` spacings), the last
   motion is fitted by one rigid motion per node of a deformation graph
   (:meth:`transplant.deformation_graph.DeformationGraph.rigid_maps`) and
   applied once more: a constant-velocity guess in which rotating limbs
   keep their length. On gentle frames, which the previous result already
   fits, the frame starts from that result as in the paper: extrapolating
   the tracked motion there also extrapolates its tangential error (the
   demo: 0.35% mean vertex error with the prediction on every frame, 0.32%
   without it on gentle frames; README, Stage 2).
2. **Coarse stage** (``coarse='auto'``: on the frames that need it). The
   paper (Sec. 3) notes that the per-vertex model is too unstable for
   significantly different shapes and registers them with a reduced
   deformation-graph model instead. Before the flip-flop, the frame is
   registered with the embedded deformation graph
   (:class:`transplant.graph_registration.GraphRegistration`, Gauss-Newton
   with a short ``w_dist`` schedule) whose rest positions are the previous
   result and whose node maps start at the prediction, so ``Rot`` and
   ``Con`` measure the deviation from a rigid motion of the previous pose,
   never a pull back towards it. The flip-flop then starts from that result,
   the ARAP rest shape staying the template. The solver (nodes, blending
   weights, data vertices, block pattern, CHOLMOD analysis) is built once per
   tracker on the template and re-based onto the previous result every
   frame (:meth:`~transplant.graph_registration.GraphRegistration.rebase`);
   within a frame one factorisation preconditions the inexact steps of a
   quick run from ``w_dist = 1`` (``refactor='run'``). A frame that starts
   far (median ``|f_P|`` above ``coarse_threshold`` spacings), or whose
   quick run leaves ``coarse_retry`` more of the data vertices in the hole
   test than the previous result had, is registered with the full schedule
   instead (from ``w_dist = 1/128``, exact steps while the weight rises,
   then one factorisation for the steps at the top weight:
   ``refactor='schedule'``). The stage runs on a frame
   whose start (the prediction, or the previous result) has more than
   ``coarse_fraction`` of its vertices off the frame, as above, and is
   skipped on the others. A prediction that fits the frame worse than the
   previous result (a larger median ``|f_P|``) is not the start, but it can
   still be the better one (a limb past its turning point): the stage then
   also runs a quick registration from it, and the result of lower
   truncated energy (below) goes on to the flip-flop. ``coarse='graph'``
   runs the stage on every frame.
3. **Recovery** (``recover=2``). A frame lost in a wrong local minimum
   shows as a jump of the final energy (the ARAP energy against the
   template grows with a misplaced limb). When the energy exceeds
   ``recover`` times the previous frame's, the frame is registered again
   with the full schedule from the previous pose and from the template
   (and, when the prediction was not the start, by a quick run from it),
   each followed by the flip-flop, and of the results the one with the
   lowest truncated energy (every vertex's ``f^2`` capped at the hole
   test's distance, so that results with different pruned sets compare) is
   kept.

Solver design
-------------
The system matrix ``A = 4 L (x) I_3 + alpha blockdiag(n_i n_i^T)`` changes
every iteration through the normals, but the cotangent Laplacian ``L`` never
changes. A direct Cholesky factorisation of the 3n system costs about 15x a
factorisation of ``L`` alone, so the default ``solver='pcg'`` runs a
preconditioned conjugate gradient on the 3n system, warm-started from the
current positions, whose preconditioner ``4 L + (alpha / 3) I`` (the
isotropic average of the data term: ``trace(n n^T) / 3 = 1/3``) is factorised
by CHOLMOD once per template and applied to the three coordinate columns in
one back-substitution. The inner solves are inexact (a Newton-Krylov forcing
term): PCG stops when its residual has dropped by the factor
``min(cg_forcing, max(cg_forcing_min, relative energy decrease of the
previous iteration))``, so early, far-from-converged iterations solve
loosely and late ones more tightly. The floor ``cg_forcing_min`` (0.05)
keeps the late iterations of a slowly converging frame (fast motion: 1-2%
energy decrease per iteration) from solving tighter than that progress
needs; without it horse-gallop at 10K vertices takes 10% longer per frame
(README, Stage 2).
The coverage term's blocks enter the matrix-vector products only, not the
preconditioner.
Warm-started CG lowers the quadratic model monotonically, so an inexact
solve is still a descent step. ``solver='cholesky'`` is the exact reference:
the 3n system's symbolic analysis is done once, its numeric factorisation is
redone each iteration.

The ARAP covariances and right-hand sides are those of
:class:`transplant.arap.ARAPKernel` (sparse products of the weight matrix
with (n, 12) arrays, no per-edge Python work). The energy needs no per-edge
pass either:
``E_def = 2 tr(V̂^T L V̂) - 2 sum_i tr(R_i S_i) + sum_ij w_ij |e_ij|^2``.

References
----------
Süßmuth, Zollhöfer & Greiner 2010, "Animation Transplantation", CAVW 21,
Secs. 2 and 3, Eqs. 1-5.
Sorkine & Alexa 2007, "As-rigid-as-possible surface modeling", SGP.
Sumner, Schmid & Pauly 2007, "Embedded deformation for shape manipulation",
SIGGRAPH.
Eisenstat & Walker 1996, "Choosing the forcing terms in an inexact Newton
method", SIAM J. Sci. Comput. 17(1).
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from typing import Iterable, NamedTuple

import numpy as np
import scipy.sparse as sp
from sksparse.cholmod import analyze, cholesky

from ._blas import single_threaded_blas
from .arap import ARAPKernel, fit_rotations, rotations_newton
from .deformation_graph import DeformationGraph
from .graph_registration import GraphRegistration, data_subset
from .hrbf_kernel import PointGrid
from .mesh import bbox_diagonal, boundary_vertices, cotangent_weights, laplacian, validate_mesh, vertex_normals
from .sdf import NormalisedSDF, SignedDistance, hole_mask, prune_masks
from .settings import TrackSettings, takes_settings

__all__ = ["Tracker", "TrackResult", "track_sequence", "polar_rotations", "SignedDistance"]


@dataclass
class TrackResult:
    """Outcome of tracking one frame.

    Attributes
    ----------
    V : (n, 3) float64
        Tracked vertex positions.
    iterations : int
        Flip-flop iterations done (rotation fit + linear solve each),
        including a discarded last one that raised the energy.
    converged : bool
        Whether a stopping test fired (``stop`` is ``'move'`` or
        ``'energy'``) within ``max_iterations``.
    rms : float
        Root mean square of ``f_P`` at the final vertices (all vertices).
    rms_active : float
        Same over the vertices not pruned at the final positions.
    pruned_distance : int
        Vertices pruned at the last linearisation because their pseudo
        correspondence is far from every scan point (a hole).
    pruned_angle : int
        Vertices pruned because their normal and the gradient of ``f_P``
        differ by more than the prune angle (counted among the not
        distance-pruned ones).
    seconds : float
        Wall-clock time of the step (coarse stage included).
    energies : list of float
        Total energy ``alpha E_dist + E_def`` (over the vertices active at
        each linearisation) of the starting positions and after every kept
        iteration; the last entry is the energy of ``V``.
    max_move : float
        Largest vertex move of the last iteration (scene units).
    cg_iterations : int
        Conjugate-gradient iterations summed over the step (0 for Cholesky).
    stop : {'move', 'energy', 'max_iterations'}
        Which test ended the flip-flop: the largest move fell below the
        tolerance, the relative energy decrease fell below
        ``energy_tolerance`` (or the energy rose), or the cap was reached.
    distance_initial : float
        Median of ``|f_P|`` at the starting positions, in mean scan spacings
        (above ``coarse_threshold``: the full schedule).
    off_initial : float
        Fraction of the starting vertices outside the scan's holes farther
        than ``coarse_threshold`` spacings from the frame (the quantity the
        ``coarse='auto'`` test compares with ``coarse_fraction``).
    coarse_steps : int
        Accepted Gauss-Newton steps of the deformation-graph stage (0 when it
        did not run).
    evaluations : int
        Evaluations of ``f_P`` at all vertices (the coarse stage evaluates at
        its data vertices only and is not counted).
    sdf_seconds : float
        Part of ``seconds`` spent in ``sdf.evaluate`` and
        ``sdf.nearest_point_distance`` at all vertices (coarse stage
        excluded).
    coarse_seconds : float
        Part of ``seconds`` spent in the coarse stage.
    coverage_pairs : int
        Scan-to-mesh pairs of the coverage term at the last linearisation
        (0 when the term is off).
    predicted : bool
        The step's result comes from the constant-velocity prediction: it
        started there (the previous result did not fit the frame and the
        prediction fitted it better), or the coarse stage's run from it won
        over the run from the previous result.
    coarse_retried : bool
        The frame was registered with the full schedule of the coarse stage
        (it started far, or the quick run left ``coarse_retry`` more of its
        data vertices in the hole test than the previous frame had).
    recovered : bool
        The frame's final energy jumped by more than ``recover`` times the
        previous frame's, and registering it again with the full schedule
        (from the previous pose or from the template) gave a lower truncated
        energy; that result was kept.
    """

    V: np.ndarray
    iterations: int
    converged: bool
    rms: float
    rms_active: float
    pruned_distance: int
    pruned_angle: int
    seconds: float
    energies: list = field(default_factory=list)
    max_move: float = 0.0
    cg_iterations: int = 0
    stop: str = "max_iterations"
    distance_initial: float = float("nan")
    off_initial: float = float("nan")
    coarse_steps: int = 0
    evaluations: int = 0
    sdf_seconds: float = 0.0
    coarse_seconds: float = 0.0
    coverage_pairs: int = 0
    predicted: bool = False
    coarse_retried: bool = False
    recovered: bool = False


#: Vertices (an evenly spread fixed subset) on which the prediction's median ``|f_P|`` is compared
#: with the previous result's.
_PROBE_SAMPLES = 2000


class _State(NamedTuple):
    """Linearisation, rotations and energy at one set of positions (internal)."""

    V: np.ndarray  # (n, 3)
    f: np.ndarray  # (n,) values of f_P
    N: np.ndarray  # (n, 3) unit gradients, zero rows where pruned
    far: np.ndarray  # (n,) bool
    turned: np.ndarray  # (n,) bool
    active: np.ndarray  # (n,) bool
    R: np.ndarray  # (n, 3, 3) ARAP rotations fitted to V
    E_def: float  # ARAP energy with R
    cov: "_Coverage | None"  # scan-to-mesh pairs linearised at V (None: term off)


class _Coverage(NamedTuple):
    """The coverage term linearised at one set of positions (internal).

    ``E_cov(X) = sum_i (c_i (m_i . x_i)^2 - 2 b_i (m_i . x_i)) + e0``, the
    pairs and normals fixed (weights included).
    """

    M: np.ndarray  # (n, 3) unit vertex normals at the linearisation
    c: np.ndarray  # (n,) weighted pair count per vertex
    b: np.ndarray  # (n,) weighted sum of <p_k, m_i>
    e0: float  # weighted sum of <p_k, m_i>^2
    pairs: int  # pairs kept

    def energy(self, X: np.ndarray) -> float:
        """``E_cov`` (weights included) at positions ``X`` (n, 3) with these pairs and normals."""
        t = np.einsum("ij,ij->i", X, self.M)
        return max(_dot(self.c, t * t) - 2.0 * _dot(self.b, t) + self.e0, 0.0)


def _dot(a: np.ndarray, b: np.ndarray) -> float:
    """``sum(a * b)`` without BLAS.

    OpenBLAS runs dot products longer than 10^4 entries on all cores, and its
    threads then busy-wait, taking the cores from the compiled HRBF kernel
    that runs next (measured: 0.43 s against 0.27 s per 15K-vertex frame).
    """
    return float(np.einsum("i,i->", a.ravel(), b.ravel()))


def _norm(a: np.ndarray) -> float:
    """Euclidean norm of all entries, without BLAS (see :func:`_dot`)."""
    return float(np.sqrt(np.einsum("i,i->", a.ravel(), a.ravel())))


#: The SVD rotation fit with the reflection fix (Sorkine & Alexa 2007): the
#: reference the tracker's Newton iteration (:func:`transplant.arap.rotations_newton`)
#: is tested against.
polar_rotations = fit_rotations


class Tracker:
    """Template tracker for one template mesh: everything that does not change is precomputed.

    Parameters
    ----------
    V_rest : (n, 3) float64
        Template (rest) vertex positions; the ARAP energy is measured against them.
    F : (m, 3) int64
        Template faces.
    alpha : float
        Weight of the distance term (paper Eq. 3; the paper uses 1.0), ``> 0``.
        It multiplies ``sum_i f_i^2`` directly, as in the paper: with
        dimensionless cotangent weights both terms are squared lengths.
    max_iterations : int
        Cap on flip-flop iterations per frame, ``>= 1``. Default 8 (the
        paper: "usually 3-5"): on fast motion every frame uses all of them,
        and 5 leaves horse-gallop less converged (README, Stage 2).
    tolerance : float
        Stop when the largest vertex move of an iteration is below
        ``tolerance`` times the template's bounding-box diagonal, ``> 0``.
    energy_tolerance : float
        Stop when an iteration lowers the energy by less than this fraction
        of it, ``>= 0`` (0 disables the test; an energy rise always stops).
    prune_distance : float
        Prune a vertex when its pseudo correspondence ``v - f n`` is farther
        than ``prune_distance`` mean scan spacings from every scan point
        (paper: 3), ``> 0``.
    prune_angle : float
        Prune a vertex when the angle between its normal and the gradient
        exceeds this many degrees (paper: 45), in ``(0, 180]``.
    solver : {'pcg', 'cholesky'}
        Linear solver of Eq. 5 (see the module notes).
    cg_tolerance : float
        PCG stops at the latest when ``|r| <= cg_tolerance |rhs|`` (Frobenius
        norms over the three columns), ``> 0``.
    cg_max_iterations : int
        Cap on PCG iterations per solve, ``>= 1``.
    cg_forcing : float
        Largest forcing term of the inexact solves, in ``[0, 1)``: PCG also
        stops when its residual is below ``eta |r_0|`` with ``eta =
        min(cg_forcing, max(cg_forcing_min, previous relative energy
        decrease))``; 0 solves every system to ``cg_tolerance``.
    cg_forcing_min : float
        Smallest forcing term (see ``cg_forcing``), ``>= 0``; 0 lets the
        forcing term follow the energy decrease all the way down.
    rigid_iterations : int
        Gauss-Newton iterations of an optional 6-DOF point-to-plane
        pre-alignment per frame (:meth:`rigid_align`), ``>= 0``; 0 (the
        default) is the paper's method.
    rigid_samples : int
        Vertices (an evenly spread fixed subset) used by the pre-alignment.
    coarse : {'auto', 'graph', 'none'}
        Deformation-graph stage before the flip-flop: on the frames that
        need it (``'auto'``, the default: see ``coarse_fraction``), on every
        frame (``'graph'``), or never (``'none'``, the paper's Sec. 2). A
        deviation from the paper, see the module notes.
    coarse_threshold : float
        Distance, in mean scan spacings, beyond which a starting vertex
        counts as off the frame, ``> 0``. A frame whose median ``|f_P|`` at
        the starting vertices exceeds it is far: the coarse stage registers
        it with the full ``w_dist`` schedule of the registration (from
        1/128, exact Gauss-Newton steps) instead of the quick run.
    coarse_fraction : float
        Fraction of the starting vertices outside the scan's holes (where
        ``f_P`` is extrapolated and can be large at any pose) that may be
        off the frame (farther than ``coarse_threshold`` spacings) for the
        start to count as fitting it, in ``[0, 1)``. A previous result that
        fits is the start, without a prediction; with ``coarse='auto'`` the
        coarse stage is skipped on a frame whose start fits and runs on
        every other frame. Gentle motion leaves almost no vertex off (noise
        and thin parts: up to 2.4% on the demo, about 5% at the true pose
        on horse-gallop's points-only scans); a limb that moves faster than
        the prediction leaves its whole region off (18-34% on horse-gallop).
    coarse_nodes : int, optional
        Deformation-graph nodes (farthest-point samples of the template);
        default 100 (at most ``n``): the stage only has to carry the
        large-scale motion, the flip-flop adds the detail.
    coarse_samples : int, optional
        Data vertices of the coarse stage (farthest-point samples weighted by
        the vertices they stand for); ``None``: all. Default 2000.
    coarse_options : dict, optional
        Keyword arguments of
        :class:`transplant.graph_registration.GraphRegistration` (default
        ``w_rot=1, w_con=10``, the paper's Sec. 3 values in
        template-diagonal-normalised units)
        and of its ``run`` (default ``w_dist_start=1, w_dist_max=32,
        max_steps=8, tolerance=1e-3, refactor='run'``: the stage starts at
        the prediction, near the frame, so it needs neither the long
        schedule of the registration nor a new factorisation per step);
        pruning defaults to the tracker's tests.
    coverage : float
        Weight of the scan-to-mesh coverage term relative to the paper's
        distance term (module notes), ``>= 0``; default 1; 0 is the paper's
        energy. Requires ``sdf.points``.
    coverage_angle : float
        The coverage term drops a pair whose vertex normal and scan gradient
        differ by more than this many degrees, in ``(0, 180]``.
    coverage_samples : int, optional
        Scan points used by the coverage term per frame (an evenly spread
        fixed subset when the scan has more), ``>= 1``; default ``n``, about
        one pair per vertex.
    predict : bool
        Start a frame that the previous result does not fit
        (``coarse_fraction``) from a constant-velocity prediction
        (:meth:`predicted_start`) when the previous two frames are known:
        given as ``V_before`` to :meth:`step`, or this tracker's own last two
        results. A deviation from the paper, which starts from the previous
        frame. A prediction whose median ``|f_P|`` (over an evenly spread
        fixed subset of 2000 vertices) is larger than the previous result's
        is not the start; the coarse stage then also registers the frame
        from it and keeps the better of the two (module notes).
    coarse_retry : float
        When the fraction of the quick coarse run's data vertices failing the
        hole test exceeds that of the previous frame's result (the scans'
        own holes; on the tracker's first frame: that of the starting
        vertices) by more than this, the frame is registered again from the
        previous pose with the registration's full ``w_dist`` schedule (from
        1/128), in ``[0, 1]``; 1 never retries.
    recover : float
        When a frame's final energy exceeds ``recover`` times the previous
        frame's (and the energy of every vertex 0.1 spacings off), the
        frame is registered again with the full schedule from the previous
        pose and from the template, each followed by the flip-flop, and the
        result of lowest truncated energy (:meth:`_score`) is kept: a
        deviation from the paper that recovers from a frame lost in a wrong
        local minimum instead of carrying it on. 0 never does; else ``>= 1``.
    settings : transplant.settings.TrackSettings, optional
        The stage's settings object: it gives every option above that is not
        passed as a keyword (:func:`transplant.settings.takes_settings`).

    Examples
    --------
    >>> import trimesh
    >>> s = trimesh.creation.icosphere(3)
    >>> tr = Tracker(s.vertices, s.faces)
    >>> class Sphere:  # exact signed distance of the unit sphere moved by c
    ...     spacing, c = 0.02, np.array([0.03, 0.0, 0.0])
    ...     points = trimesh.creation.icosphere(4).vertices + c  # the "scan"
    ...     def evaluate(self, X):
    ...         r = np.linalg.norm(X - self.c, axis=1)
    ...         return r - 1.0, (X - self.c) / r[:, None]
    ...     def nearest_point_distance(self, X):  # a complete scan: no holes
    ...         return np.abs(np.linalg.norm(X - self.c, axis=1) - 1.0)
    >>> res = tr.step(Sphere(), s.vertices)
    >>> # on the sphere up to the coverage term's O(h^2 curvature) bias (module notes)
    >>> bool(np.abs(np.linalg.norm(res.V - Sphere.c, axis=1) - 1.0).max() < 2e-3), res.converged
    (True, True)
    """

    @takes_settings(TrackSettings)
    def __init__(
        self,
        V_rest: np.ndarray,
        F: np.ndarray,
        *,
        alpha: float = 1.0,
        max_iterations: int = 8,
        tolerance: float = 1e-4,
        energy_tolerance: float = 1e-3,
        prune_distance: float = 3.0,
        prune_angle: float = 45.0,
        solver: str = "pcg",
        cg_tolerance: float = 1e-5,
        cg_max_iterations: int = 30,
        cg_forcing: float = 0.1,
        cg_forcing_min: float = 0.05,
        rigid_iterations: int = 0,
        rigid_samples: int = 4000,
        coarse: str = "auto",
        coarse_threshold: float = 1.0,
        coarse_fraction: float = 0.05,
        coarse_nodes: int | None = None,
        coarse_samples: int | None = 2000,
        coarse_options: dict | None = None,
        coverage: float = 1.0,
        coverage_angle: float = 90.0,
        coverage_samples: int | None = None,
        predict: bool = True,
        coarse_retry: float = 0.04,
        recover: float = 2.0,
    ):
        V_rest = np.ascontiguousarray(V_rest, dtype=np.float64)
        F = np.ascontiguousarray(F, dtype=np.int64)
        validate_mesh(V_rest, F, "template")
        if not (np.isfinite(alpha) and alpha > 0):
            raise ValueError(f"alpha must be a positive number, got {alpha}")
        if int(max_iterations) < 1:
            raise ValueError(f"max_iterations must be >= 1, got {max_iterations}")
        if not (np.isfinite(tolerance) and tolerance > 0):
            raise ValueError(f"tolerance must be positive, got {tolerance}")
        if not (np.isfinite(energy_tolerance) and energy_tolerance >= 0):
            raise ValueError(f"energy_tolerance must be >= 0 (0 disables the energy test), got {energy_tolerance}")
        if not (np.isfinite(prune_distance) and prune_distance > 0):
            raise ValueError(f"prune_distance must be positive (in mean scan spacings), got {prune_distance}")
        if not (0 < prune_angle <= 180):
            raise ValueError(f"prune_angle must be in (0, 180] degrees, got {prune_angle}")
        if solver not in {"pcg", "cholesky"}:
            raise ValueError(f"solver must be 'pcg' or 'cholesky', got {solver!r}")
        if not (np.isfinite(cg_tolerance) and cg_tolerance > 0):
            raise ValueError(f"cg_tolerance must be positive, got {cg_tolerance}")
        if int(cg_max_iterations) < 1:
            raise ValueError(f"cg_max_iterations must be >= 1, got {cg_max_iterations}")
        if not (0 <= cg_forcing < 1):
            raise ValueError(f"cg_forcing must be in [0, 1) (0 solves every system to cg_tolerance), got {cg_forcing}")
        if not (np.isfinite(cg_forcing_min) and cg_forcing_min >= 0):
            raise ValueError(f"cg_forcing_min must be >= 0 (0: no floor on the forcing term), got {cg_forcing_min}")
        if int(rigid_iterations) < 0:
            raise ValueError(f"rigid_iterations must be >= 0 (0 disables the rigid pre-alignment), got {rigid_iterations}")
        if int(rigid_samples) < 6:
            raise ValueError(f"rigid_samples must be >= 6, got {rigid_samples}")
        if coarse not in {"auto", "graph", "none"}:
            raise ValueError(f"coarse must be 'auto', 'graph' or 'none', got {coarse!r}")
        if not (np.isfinite(coarse_threshold) and coarse_threshold > 0):
            raise ValueError(f"coarse_threshold must be positive (in mean scan spacings), got {coarse_threshold}")
        if not (np.isfinite(coarse_fraction) and 0 <= coarse_fraction < 1):
            raise ValueError(f"coarse_fraction must be a fraction in [0, 1) (0: the coarse stage runs wherever a starting vertex is off the frame), got {coarse_fraction}")
        n = len(V_rest)
        if coarse_nodes is not None and not 5 <= int(coarse_nodes) <= n:
            raise ValueError(f"coarse_nodes must be in [5, {n}] (the template has {n} vertices), got {coarse_nodes}")
        if coarse_samples is not None and int(coarse_samples) < 1:
            raise ValueError(f"coarse_samples must be >= 1 (or None for all vertices), got {coarse_samples}")
        if not (np.isfinite(coverage) and coverage >= 0):
            raise ValueError(f"coverage must be >= 0 (0 disables the scan-to-mesh term), got {coverage}")
        if not (0 < coverage_angle <= 180):
            raise ValueError(f"coverage_angle must be in (0, 180] degrees, got {coverage_angle}")
        if not (np.isfinite(coarse_retry) and 0 <= coarse_retry <= 1):
            raise ValueError(f"coarse_retry must be a fraction in [0, 1] (1 never retries), got {coarse_retry}")
        if not (np.isfinite(recover) and (recover == 0 or recover >= 1)):
            raise ValueError(f"recover must be 0 (off) or a factor >= 1, got {recover}")
        if coverage_samples is not None and int(coverage_samples) < 1:
            raise ValueError(f"coverage_samples must be >= 1 (or None for the vertex count), got {coverage_samples}")

        self.V_rest, self.F = V_rest, F
        self.n = n
        self.alpha = float(alpha)
        self.max_iterations = int(max_iterations)
        self.tolerance = float(tolerance)
        self.energy_tolerance = float(energy_tolerance)
        self.prune_distance = float(prune_distance)
        self.prune_angle = float(prune_angle)
        self._cos_prune = float(np.cos(np.radians(prune_angle)))
        self.solver = solver
        self.cg_tolerance = float(cg_tolerance)
        self.cg_max_iterations = int(cg_max_iterations)
        self.cg_forcing = float(cg_forcing)
        self.cg_forcing_min = float(cg_forcing_min)
        self.diagonal = bbox_diagonal(V_rest)
        self.rigid_iterations = int(rigid_iterations)
        # an evenly spread, fixed vertex subset for the 6-DOF pre-alignment
        self._rigid_idx = np.unique(np.linspace(0, n - 1, min(int(rigid_samples), n)).astype(np.int64))
        # an evenly spread, fixed vertex subset on which a prediction is compared with the previous result
        self._probe_idx = np.unique(np.linspace(0, n - 1, min(_PROBE_SAMPLES, n)).astype(np.int64))
        self.coarse = coarse
        self.coarse_threshold = float(coarse_threshold)
        self.coarse_fraction = float(coarse_fraction)
        self.coarse_nodes = 100 if coarse_nodes is None else int(coarse_nodes)
        self.coarse_nodes = min(self.coarse_nodes, n)
        self.coarse_samples = None if coarse_samples is None else int(coarse_samples)
        self.coarse_options = dict(coarse_options or {})
        self.coverage = float(coverage)
        self.coverage_samples = n if coverage_samples is None else int(coverage_samples)
        self.coverage_angle = float(coverage_angle)
        self._cos_coverage = float(np.cos(np.radians(coverage_angle)))
        self.predict = bool(predict)
        self.coarse_retry = float(coarse_retry)
        self.recover = float(recover)
        self._E_last: float | None = None  # energy of the last step's result
        self._far_last: float | None = None  # fraction of vertices in the hole test at the end of the last step
        self._history: tuple[np.ndarray, np.ndarray] | None = None  # (start, result) of the last step
        self._coarse_solver = None  # built on first use (the deformation-graph stage)
        self._centre = 0.5 * (V_rest.min(axis=0) + V_rest.max(axis=0))
        opts = dict(self.coarse_options)
        init_keys = ("w_rot", "w_con", "damping", "solver_options", "projection_steps")
        self._coarse_init = dict(w_rot=1.0, w_con=10.0)
        self._coarse_init.update({k: opts.pop(k) for k in init_keys if k in opts})
        self._coarse_run = dict(
            w_dist_start=1.0,
            w_dist_max=32.0,
            max_steps=8,
            tolerance=1e-3,
            refactor="run",
            prune_distance=self.prune_distance,
            prune_angle=self.prune_angle,
        )
        self._coarse_run.update(opts)
        self._coarse_full = dict(w_dist_start=1.0 / 128.0, max_steps=40, refactor="schedule")
        self._sdf_seconds = 0.0  # running total of the time spent in the sdf at all vertices

        W = sp.csr_matrix(cotangent_weights(V_rest, F))
        W.sort_indices()
        self.W = W
        self.L = laplacian(W).tocsr()
        self._K = (4.0 * self.L).tocsr()  # the 4 w_ij (v_i - v_j) block of Eq. 5, per coordinate
        # ARAP covariances and right-hand sides by sparse products (transplant.arap)
        self._arap = ARAPKernel(V_rest, W)
        i = np.repeat(np.arange(n), np.diff(W.indptr))
        j = W.indices.astype(np.int64)
        self._w_i, self._w_j, self._w = i, j, W.data.copy()
        self._e = V_rest[i] - V_rest[j]
        self._we2 = float(np.sum(W.data * np.einsum("ea,ea->e", self._e, self._e)))  # sum_ij w_ij |e_ij|^2
        # grid cell of the coverage term's nearest-vertex search: two mean edge lengths
        self._pair_cell = 2.0 * float(np.sqrt(np.einsum("ea,ea->e", self._e, self._e)).mean())
        # template boundary vertices: the coverage term pairs no scan point with them
        self._boundary = boundary_vertices(F, n)
        # a tiny pull to the current positions keeps the system definite when every vertex is pruned
        self._eps = 1e-9 * float(self.L.diagonal().mean())

        if solver == "pcg":
            beta = self.alpha / 3.0
            self._precond = cholesky(sp.csc_matrix(self._K + sp.identity(n) * (beta + self._eps)), mode="simplicial")
        else:
            self._Kbig = sp.kron(self._K, sp.identity(3), format="csc")
            # pattern of the 3x3 diagonal blocks of alpha n n^T
            bi = np.repeat(np.arange(3 * n).reshape(n, 3), 3, axis=1).ravel()
            bj = np.tile(np.arange(3 * n).reshape(n, 3), (1, 3)).ravel()
            self._blk_i, self._blk_j = bi, bj
            self._chol = analyze(self._assemble_big(np.ones((n, 3)) / np.sqrt(3.0)))

    # ------------------------------------------------------------------ kernels
    def resume(self, energy: float, holes: float) -> None:
        """Continue a run whose last frame ended with final energy ``energy`` and hole fraction ``holes``.

        What :meth:`step` carries from one frame to the next besides the
        positions: the recovery's reference energy (``TrackResult.energies[-1]``)
        and the retry test's hole fraction (``TrackResult.pruned_distance /
        n``). With these and ``V_before`` (the frame before the last), a run
        split into several trackers gives the same frames as one tracker.

        Raises
        ------
        ValueError
            ``energy`` negative or not finite, ``holes`` outside ``[0, 1]``.
        """
        energy, holes = float(energy), float(holes)
        if not (np.isfinite(energy) and energy >= 0):
            raise ValueError(f"energy must be a finite number >= 0 (the last frame's final energy), got {energy}")
        if not 0 <= holes <= 1:
            raise ValueError(f"holes must be a fraction in [0, 1] (the last frame's pruned_distance / n), got {holes}")
        self._E_last, self._far_last = energy, holes

    def vertex_normals(self, V: np.ndarray) -> np.ndarray:
        """Area-weighted unit vertex normals of the template connectivity at positions ``V`` (n, 3)."""
        return vertex_normals(V, self.F)

    def covariances(self, V: np.ndarray) -> np.ndarray:
        """ARAP covariances ``S_i = sum_j w_ij e_ij ê_ij^T`` of positions ``V`` (n, 3) -> (n, 3, 3).

        :meth:`transplant.arap.ARAPKernel.covariances` (one sparse product).
        """
        return self._arap.covariances(V).transpose(2, 0, 1)

    def rotations(self, V: np.ndarray, R0: np.ndarray | None = None) -> np.ndarray:
        """Optimal ARAP rotations for positions ``V`` (n, 3) -> (n, 3, 3).

        Newton's method on SO(3) (:func:`transplant.arap.rotations_newton`),
        warm-started from ``R0`` (n, 3, 3) when given; the result does not
        depend on the start beyond the iteration's tolerance.
        """
        return rotations_newton(self.covariances(V), R0)

    def arap_rhs(self, R: np.ndarray) -> np.ndarray:
        """``b_i = sum_j w_ij (R_i + R_j)(v_i - v_j)`` for rotations ``R`` (n, 3, 3) -> (n, 3).

        :meth:`transplant.arap.ARAPKernel.rhs` (one sparse product).
        """
        return self._arap.rhs(R.transpose(1, 2, 0))

    def arap_energy(self, V: np.ndarray, R: np.ndarray | None = None) -> float:
        """ARAP energy (paper Eq. 2) of positions ``V``; rotations fitted when not given.

        Sums the residual of every edge (the reference the fast expression in
        :meth:`step` is checked against).
        """
        if R is None:
            R = polar_rotations(self.covariances(V))
        i, j = self._w_i, self._w_j
        r = (V[i] - V[j]) - np.einsum("eab,eb->ea", R[i], self._e)
        return float(np.sum(self._w * np.einsum("ea,ea->e", r, r)))

    def _arap_energy_fast(self, V: np.ndarray, R: np.ndarray, S: np.ndarray) -> float:
        """``2 tr(V^T L V) - 2 sum_i tr(R_i S_i) + sum w |e|^2`` (no per-edge pass)."""
        e = 2.0 * _dot(V, self.L @ V) - 2.0 * float(np.einsum("iab,iba->", R, S)) + self._we2
        return max(e, 0.0)

    def _assemble_big(self, N: np.ndarray, cov: _Coverage | None = None) -> sp.csc_matrix:
        n = self.n
        blk = self.alpha * (N[:, :, None] * N[:, None, :]) + self._eps * np.eye(3)
        if cov is not None:
            blk += (self.alpha * cov.c)[:, None, None] * (cov.M[:, :, None] * cov.M[:, None, :])
        D = sp.csc_matrix((blk.ravel(), (self._blk_i, self._blk_j)), shape=(3 * n, 3 * n))
        return (self._Kbig + D).tocsc()

    def _matvec(self, X: np.ndarray, N: np.ndarray, cov: _Coverage | None = None) -> np.ndarray:
        Y = self._K @ X
        Y += (self.alpha * np.einsum("ij,ij->i", N, X))[:, None] * N
        if cov is not None:
            Y += (self.alpha * cov.c * np.einsum("ij,ij->i", cov.M, X))[:, None] * cov.M
        Y += self._eps * X
        return Y

    def _solve(
        self, N: np.ndarray, rhs: np.ndarray, X0: np.ndarray, eta: float = 0.0, cov: _Coverage | None = None
    ) -> tuple[np.ndarray, int]:
        """Solve Eq. 5 (with the coverage blocks of ``cov``) for (n, 3) positions.

        Returns the solution and the CG iteration count. PCG from ``X0``
        stops when ``|r| <= max(cg_tolerance |rhs|, eta |r_0|)``. The test is
        relative, so it does not depend on the unit; it does depend on where
        the scans lie relative to the origin (``|rhs|`` grows with it).
        """
        if self.solver == "cholesky":
            self._chol.cholesky_inplace(self._assemble_big(N, cov))
            return self._chol(rhs.ravel()).reshape(self.n, 3), 0
        X = X0.copy()
        R = rhs - self._matvec(X, N, cov)
        r0 = _norm(R)
        stop = max(self.cg_tolerance * _norm(rhs), eta * r0)
        if r0 <= stop:
            return X, 0
        Z = self._precond(R)
        P = Z.copy()
        rz = _dot(R, Z)
        for k in range(1, self.cg_max_iterations + 1):
            AP = self._matvec(P, N, cov)
            a = rz / _dot(P, AP)
            X += a * P
            R -= a * AP
            if _norm(R) <= stop:
                return X, k
            Z = self._precond(R)
            rz_new = _dot(R, Z)
            P *= rz_new / rz
            P += Z
            rz = rz_new
        return X, self.cg_max_iterations

    # ---------------------------------------------------------------- tracking
    def linearise(self, sdf: SignedDistance, V: np.ndarray, idx: np.ndarray | None = None):
        """Value, unit gradient (zero where pruned) and prune masks of ``sdf`` at ``V``.

        One ``sdf.evaluate`` (value and gradient together) and one
        ``sdf.nearest_point_distance`` (the hole test) per call.

        Returns
        -------
        f : (n,) float64
        N : (n, 3) float64
            Unit gradients, zero rows for pruned vertices.
        far : (n,) bool
            Pseudo correspondence ``v - f n`` farther than ``prune_distance``
            spacings from every scan point.
        turned : (n,) bool
            Not ``far``, but the vertex normal and the gradient differ by
            more than ``prune_angle`` (or the gradient vanishes).
        """
        VN = self.vertex_normals(V)
        if idx is not None:
            V, VN = V[idx], VN[idx]
        m = len(V)
        ts = time.perf_counter()
        f, g = sdf.evaluate(V)
        f = np.asarray(f, dtype=np.float64).reshape(-1)
        g = np.asarray(g, dtype=np.float64)
        if f.shape != (m,) or g.shape != (m, 3):
            raise ValueError(f"sdf.evaluate must return f ({m},) and grad ({m}, 3), got {f.shape} and {g.shape}")
        if not (np.isfinite(f).all() and np.isfinite(g).all()):
            raise RuntimeError("the signed distance function returned NaN or infinite values at the mesh vertices")
        gl = np.linalg.norm(g, axis=1)
        N = g / np.maximum(gl, 1e-300)[:, None]
        pc = V - f[:, None] * N
        far, turned = prune_masks(sdf, pc, VN, N, self.prune_distance, self._cos_prune)
        if idx is None:
            self._sdf_seconds += time.perf_counter() - ts
        turned |= ~far & (gl < 1e-12)
        N[far | turned] = 0.0
        return f, N, far, turned

    def coverage_samples_of(self, sdf: SignedDistance) -> tuple[np.ndarray, np.ndarray]:
        """The coverage term's scan points of one frame and the unit gradients of ``f_P`` there.

        Returns
        -------
        P : (s, 3) float64
            ``sdf.points``, or an evenly spread fixed subset of
            ``coverage_samples`` of them.
        G : (s, 3) float64
            Unit gradients of ``sdf`` at ``P`` (zero where it vanishes).
        """
        P = getattr(sdf, "points", None)
        if P is None:
            raise ValueError(
                f"coverage > 0 needs the scan points: sdf {type(sdf).__name__} has no 'points' "
                "(pass a transplant.hrbf.HRBF, or coverage=0)"
            )
        P = np.asarray(P, dtype=np.float64).reshape(-1, 3)
        if len(P) > self.coverage_samples:
            P = P[np.unique(np.linspace(0, len(P) - 1, self.coverage_samples).astype(np.int64))]
        ts = time.perf_counter()
        _, g = sdf.evaluate(P)
        self._sdf_seconds += time.perf_counter() - ts
        g = np.asarray(g, dtype=np.float64)
        gl = np.linalg.norm(g, axis=1, keepdims=True)
        return np.ascontiguousarray(P), np.where(gl > 1e-12, g / np.maximum(gl, 1e-300), 0.0)

    def coverage_pairs(self, V: np.ndarray, P: np.ndarray, G: np.ndarray) -> _Coverage:
        """Linearise the coverage term at positions ``V`` (n, 3) for scan points ``P`` (s, 3), gradients ``G`` (s, 3).

        Each scan point is paired with its nearest vertex; pairs on the
        template boundary or whose vertex normal and ``G`` differ by more
        than ``coverage_angle`` are dropped. Weights ``coverage * n / s``.
        """
        M = self.vertex_normals(V)
        _, i = PointGrid(V, self._pair_cell).nearest(P)
        keep = ~self._boundary[i] & (np.einsum("ij,ij->i", M[i], G) >= self._cos_coverage)
        i, Pk = i[keep], P[keep]
        w = self.coverage * self.n / len(P)
        pm = np.einsum("ij,ij->i", Pk, M[i])
        c = w * np.bincount(i, minlength=self.n).astype(np.float64)
        b = w * np.bincount(i, weights=pm, minlength=self.n)
        return _Coverage(M, c, b, w * _dot(pm, pm), int(keep.sum()))

    def _state(self, sdf: SignedDistance, V: np.ndarray, R0: np.ndarray | None, samples=None) -> _State:
        f, N, far, turned = self.linearise(sdf, V)
        S = self.covariances(V)
        R = rotations_newton(S, R0)
        cov = None if samples is None else self.coverage_pairs(V, *samples)
        return _State(V, f, N, far, turned, ~(far | turned), R, self._arap_energy_fast(V, R, S), cov)

    def _energy(self, st: _State, active: np.ndarray | None = None, cov: _Coverage | None = None) -> float:
        """``alpha (E_dist + coverage E_cov) + E_def`` of ``st`` over ``active``, ``E_cov`` with the pairs of ``cov``."""
        act = st.active if active is None else active
        E = self.alpha * float(np.sum(st.f[act] ** 2)) + st.E_def
        cov = st.cov if cov is None else cov
        if cov is not None:
            E += self.alpha * cov.energy(st.V)
        return E

    def rigid_align(self, sdf: SignedDistance, V: np.ndarray) -> tuple[np.ndarray, int]:
        """Rigidly move ``V`` onto the frame: point-to-plane Gauss-Newton over 6 DOF.

        Minimises ``sum_i (f_i + <n_i, w x (v_i - c) + t>)^2`` over the
        unpruned vertices of a fixed subset, re-linearising ``f`` each step,
        until the largest move is below the tracking tolerance.

        Returns
        -------
        V : (n, 3) float64
        iterations : int
        """
        idx = self._rigid_idx
        tol = self.tolerance * self.diagonal
        for k in range(1, self.rigid_iterations + 1):
            f, N, _, _ = self.linearise(sdf, V, idx)
            act = np.any(N != 0.0, axis=1)
            if act.sum() < 6:
                return V, k - 1
            c = V[idx[act]].mean(axis=0)
            P = V[idx[act]] - c
            J = np.hstack([np.cross(P, N[act]), N[act]])  # d r / d (w, t)
            H = J.T @ J
            H += 1e-9 * np.trace(H) * np.eye(6)
            x = -np.linalg.solve(H, J.T @ f[act])
            w, t = x[:3], x[3:]
            theta = float(np.linalg.norm(w))
            K = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
            Rm = np.eye(3) if theta < 1e-15 else (
                np.eye(3) + np.sin(theta) / theta * K + (1.0 - np.cos(theta)) / theta**2 * (K @ K)
            )
            V_new = (V - c) @ Rm.T + c + t
            move = float(np.sqrt(np.max(np.sum((V_new - V) ** 2, axis=1))))
            V = V_new
            if move < tol:
                return V, k
        return V, self.rigid_iterations

    def coarse_align(self, sdf: SignedDistance, V: np.ndarray, X0: np.ndarray | None = None, *, full: bool = False):
        """Deformation-graph registration of the current mesh ``V`` onto the frame (paper Sec. 3).

        The graph (nodes, blending weights, edges and data vertices chosen
        once on the template) is re-based on ``V``: its rest positions are
        the current mesh, so the identity maps reproduce ``V`` and ``Rot`` /
        ``Con`` measure the deviation from a rigid motion of it. Runs in
        diagonal-normalised coordinates of the template.

        Parameters
        ----------
        sdf : SignedDistance
        V : (n, 3) float64
            Current positions (the graph's rest positions).
        X0 : (m, 3, 4) float64, optional
            Initial node maps (normalised coordinates), e.g. a prediction;
            default the identity.
        full : bool
            Run the registration's full ``w_dist`` schedule (from 1/128,
            exact Gauss-Newton steps while the weight rises, inexact ones at
            the top weight, up to 40 steps; ``refactor='schedule'``) instead
            of the quick run of ``coarse_options``.

        Returns
        -------
        V : (n, 3) float64
            Registered positions.
        result : transplant.graph_registration.CoarseResult
            The Gauss-Newton record (normalised coordinates).

        References
        ----------
        Süßmuth, Zollhöfer & Greiner 2010, Sec. 3 (``E_reg2``); Sumner et
        al. 2007; Li et al. 2008 (``w_dist`` schedule).
        """
        run = dict(self._coarse_run, **self._coarse_full) if full else dict(self._coarse_run)
        D = self.diagonal
        reg = self.coarse_solver()
        reg.rebase((V - self._centre) / D)
        res = reg.run(NormalisedSDF(sdf, self._centre, D), X0, **run)
        return res.V * D + self._centre, res

    def coarse_solver(self) -> GraphRegistration:
        """The coarse stage's Gauss-Newton solver, built on the first call (on the template) and kept.

        Graph nodes, blending weights, edges, data vertices, block pattern
        and CHOLMOD analysis are chosen once per tracker;
        :meth:`coarse_align` re-bases it onto the current mesh every frame.
        Coordinates are normalised by the template's bounding box.
        """
        if self._coarse_solver is None:
            Y0 = (self.V_rest - self._centre) / self.diagonal
            g = DeformationGraph.from_mesh(Y0, self.F, n_nodes=self.coarse_nodes)
            idx, w = data_subset(Y0, self.coarse_samples)
            self._coarse_solver = GraphRegistration(g, self.F, data_vertices=idx, data_weights=w, **self._coarse_init)
        return self._coarse_solver

    def _check(self, V_init: np.ndarray, sdf) -> np.ndarray:
        V = np.asarray(V_init, dtype=np.float64)
        if V.shape != (self.n, 3):
            raise ValueError(f"V_init must have the template's shape ({self.n}, 3), got {V.shape}")
        if not np.isfinite(V).all():
            raise ValueError(
                f"V_init has {int((~np.isfinite(V)).any(axis=1).sum())} vertices with NaN or infinite "
                "coordinates; pass the previous frame's finite result"
            )
        for attr in ("evaluate", "nearest_point_distance", "spacing"):
            if not hasattr(sdf, attr):
                raise ValueError(f"sdf {type(sdf).__name__} has no {attr!r}; pass a transplant.hrbf.HRBF or an object with the same methods")
        if not (np.isfinite(float(sdf.spacing)) and float(sdf.spacing) > 0):
            raise ValueError(f"sdf.spacing must be a positive number, got {sdf.spacing}")
        return np.array(V, copy=True)

    def predicted_start(self, V_init: np.ndarray, V_before: np.ndarray | None):
        """Constant-velocity prediction of the next frame from ``V_before`` -> ``V_init``, or None without a history.

        The last motion is fitted by rigid motions of the coarse stage's
        graph nodes (:meth:`transplant.deformation_graph.DeformationGraph.rigid_maps`
        on the graph at ``V_before``) and applied once more to ``V_init``,
        so that rotating parts keep their length (a linear extrapolation of
        positions shortens them). ``V_before`` defaults to the result of the
        step before the one that returned ``V_init`` (when ``V_init`` is this
        tracker's last result).

        Returns
        -------
        V : (n, 3) float64
            Predicted positions.
        X : (m, 3, 4) float64
            The node maps that give them from the graph re-based at ``V_init``
            (normalised coordinates).
        """
        if V_before is None and self._history is not None and np.array_equal(V_init, self._history[1]):
            V_before = self._history[0]
        if V_before is None:
            return None
        V_before = np.asarray(V_before, dtype=np.float64)
        if V_before.shape != V_init.shape or not np.isfinite(V_before).all():
            raise ValueError(f"V_before must be a finite ({self.n}, 3) array (the frame before V_init), got shape {V_before.shape}")
        g = self.coarse_solver().graph
        c, D = self._centre, self.diagonal
        Yb, Y = (V_before - c) / D, (V_init - c) / D
        X = dataclasses.replace(g, V=Yb, nodes=Yb[g.node_index]).rigid_maps(Y)
        P = dataclasses.replace(g, V=Y, nodes=Y[g.node_index]).deform(X)
        return P * D + c, X

    def _off_fraction(self, f: np.ndarray, far: np.ndarray, spacing: float) -> float:
        """Fraction of the points outside the scan's holes (``~far``) whose ``|f|`` exceeds ``coarse_threshold`` spacings (1 when all are in holes)."""
        inside = ~far
        return float(np.mean(np.abs(f[inside]) > self.coarse_threshold * spacing)) if inside.any() else 1.0

    def _probe(self, sdf: SignedDistance, X: np.ndarray) -> tuple[np.ndarray, float]:
        """``f_P`` at points ``X`` (m, 3) and the fraction of those off the frame (:meth:`_off_fraction`)."""
        ts = time.perf_counter()
        f, g = sdf.evaluate(X)
        f = np.asarray(f, dtype=np.float64).reshape(-1)
        g = np.asarray(g, dtype=np.float64)
        gl = np.linalg.norm(g, axis=1)
        far = hole_mask(sdf, X - (f / np.maximum(gl, 1e-300))[:, None] * g, self.prune_distance)
        self._sdf_seconds += time.perf_counter() - ts
        return f, self._off_fraction(f, far, float(sdf.spacing))

    def _flip_flop(self, sdf: SignedDistance, st: _State, samples):
        """The flip-flop iterations of Sec. 2 from state ``st``: (state, energies, stop, move, CG iterations, iterations, evaluations)."""
        tol = self.tolerance * self.diagonal
        evaluations = 0
        energies = [self._energy(st)]
        stop, move, cg_total, it = "max_iterations", np.inf, 0, 0
        eta = self.cg_forcing
        while it < self.max_iterations:
            c = np.einsum("ij,ij->i", st.V, st.N) - st.f * st.active
            rhs = (self.alpha * c)[:, None] * st.N + 2.0 * self.arap_rhs(st.R) + self._eps * st.V
            if st.cov is not None:
                rhs += (self.alpha * st.cov.b)[:, None] * st.cov.M
            V_new, k = self._solve(st.N, rhs, st.V, eta, st.cov)
            cg_total += k
            it += 1
            move = float(np.sqrt(np.max(np.sum((V_new - st.V) ** 2, axis=1))))
            new = self._state(sdf, V_new, st.R, samples)
            evaluations += 1
            E_old = energies[-1]
            E_same = self._energy(new, st.active, st.cov)  # same active set and pairs as E_old
            if E_same > E_old:  # the linearisation overshot: keep the better iterate
                stop = "energy"
                break
            st = new
            energies.append(self._energy(st))
            decrease = (E_old - E_same) / E_old if E_old > 0 else 0.0
            if move < tol:
                stop = "move"
                break
            if decrease < self.energy_tolerance:
                stop = "energy"
                break
            eta = min(self.cg_forcing, max(self.cg_forcing_min, decrease))
        return st, energies, stop, move, cg_total, it, evaluations

    def _score(self, st: _State, spacing: float) -> float:
        """Truncated energy of a state, comparable across active sets: ``E_def`` plus ``alpha`` times
        ``min(f^2, (prune_distance spacing)^2)`` over all vertices (a pruned vertex counts the cap)
        and the coverage term."""
        tau2 = (self.prune_distance * spacing) ** 2
        f2 = np.minimum(st.f * st.f, tau2)
        f2[~st.active] = tau2
        E = self.alpha * float(f2.sum()) + st.E_def
        if st.cov is not None:
            E += self.alpha * st.cov.energy(st.V)
        return E

    @single_threaded_blas
    def step(self, sdf: SignedDistance, V_init: np.ndarray, V_before: np.ndarray | None = None) -> TrackResult:
        """Fit the template to one frame, starting from ``V_init`` (the previous frame).

        Parameters
        ----------
        sdf : SignedDistance
            The frame's implicit surface: ``evaluate(X) -> (f, grad)``,
            ``nearest_point_distance(X)``, ``spacing``.
        V_init : (n, 3) float64
            Starting positions (the mesh tracked at the previous frame).

        Returns
        -------
        TrackResult
            Non-convergence within ``max_iterations`` is reported in
            ``converged``; it is not an error.

        Raises
        ------
        ValueError
            ``V_init`` of the wrong shape or non-finite; ``sdf`` missing a method.
        RuntimeError
            The signed distance function returns non-finite values, or the
            coarse stage finds no correspondence at all.

        References
        ----------
        Süßmuth, Zollhöfer & Greiner 2010, Sec. 2, Eqs. 3-5 and pruning;
        Sec. 3 for the coarse stage.
        """
        t0 = time.perf_counter()
        sdf0 = self._sdf_seconds
        V = self._check(V_init, sdf)
        spacing = float(sdf.spacing)
        V_start = V
        X0 = None
        probe = self._probe_idx
        f_prev = pred = None
        pred_coarse = None  # the quick coarse run from a rejected prediction, once done
        if self.predict and (V_before is not None or self._history is not None):
            # the previous result on an evenly spread fixed subset: does it fit the frame already?
            f_prev, off_prev = self._probe(sdf, V_start[probe])
            if off_prev > self.coarse_fraction:
                pred = self.predicted_start(V, V_before)
        if pred is not None and not self.rigid_iterations:
            V, X0 = pred
        if self.rigid_iterations:
            V, _ = self.rigid_align(sdf, V)
        samples = self.coverage_samples_of(sdf) if self.coverage > 0 else None
        st = self._state(sdf, V, None, samples)
        evaluations = 1
        predicted = X0 is not None
        if predicted and np.median(np.abs(f_prev)) < np.median(np.abs(st.f[probe])):
            # the prediction fits the frame worse than the previous result: not used
            predicted, X0 = False, None
            st = self._state(sdf, V_start, None, samples)
            evaluations += 1
        distance_initial = float(np.median(np.abs(st.f))) / spacing
        off = self._off_fraction(st.f, st.far, spacing)
        coarse_steps, coarse_seconds, retried = 0, 0.0, False
        if self.coarse == "graph" or (self.coarse == "auto" and off > self.coarse_fraction):
            tc = time.perf_counter()
            # the graph on the previous result (after a rigid pre-alignment: on that), maps from the prediction
            base = st.V if self.rigid_iterations else V_start
            if distance_initial > self.coarse_threshold:  # far: the registration's full schedule
                V, cres = self.coarse_align(sdf, base, X0, full=True)
                retried = True
            else:
                V, cres = self.coarse_align(sdf, base, X0)
                last = cres.steps[-1] if cres.steps else None
                # the scan's own holes: the last result's hole fraction (first frame: the start's)
                holes = float(st.far.mean()) if self._far_last is None else self._far_last
                if last is not None and last["pruned_distance"] > holes + self.coarse_retry:
                    # still far from the frame: the full schedule from the previous pose
                    V, cres = self.coarse_align(sdf, base, None, full=True)
                    retried = True
            coarse_steps = len(cres.steps)
            R0 = st.R
            st = self._state(sdf, V, R0, samples)
            evaluations += 1
            if pred is not None and not predicted and not self.rigid_iterations:
                # the prediction fitted worse than the previous result, yet it can be the better start
                # (a limb past its turning point): a quick run from it too, the lower truncated energy kept
                pred_coarse = self.coarse_align(sdf, base, pred[1])
                V2, cres2 = pred_coarse
                st2 = self._state(sdf, V2, R0, samples)
                evaluations += 1
                if self._score(st2, spacing) < self._score(st, spacing):
                    st, coarse_steps, retried, predicted = st2, len(cres2.steps), False, True
            coarse_seconds = time.perf_counter() - tc
        st, energies, stop, move, cg_total, it, ev = self._flip_flop(sdf, st, samples)
        evaluations += ev
        recovered = False
        # jumps below the energy of every vertex 0.1 spacings off are not failures (exact data)
        floor = self.alpha * self.n * (0.1 * spacing) ** 2
        if self.recover and self._E_last is not None and energies[-1] > self.recover * max(self._E_last, floor):
            # an energy jump: the frame is registered again from a rejected prediction (quick run) and
            # with the full schedule from the previous pose and from the template; the result of
            # lowest truncated energy is kept
            score = self._score(st, spacing)
            starts = [(V_start, None, True), (self.V_rest, None, True)]
            if pred is not None and not predicted:
                starts.insert(0, (V_start, pred[1], False))
            for base, X_start, full in starts:
                tc = time.perf_counter()
                if X_start is not None and pred_coarse is not None:
                    V2, cres2 = pred_coarse  # already registered by the coarse stage
                else:
                    V2, cres2 = self.coarse_align(sdf, base, X_start, full=full)
                coarse_seconds += time.perf_counter() - tc
                alt = self._state(sdf, V2, None, samples)
                alt, energies2, stop2, move2, cg2, it2, ev2 = self._flip_flop(sdf, alt, samples)
                evaluations += ev2 + 1
                cg_total += cg2
                score2 = self._score(alt, spacing)
                if score2 < score:
                    st, energies, stop, move, it, score, recovered = alt, energies2, stop2, move2, it2, score2, True
                    coarse_steps, retried = len(cres2.steps), full
        f, active = st.f, st.active
        self._history = (V_start, st.V)
        self._E_last = energies[-1]
        self._far_last = float(st.far.mean())
        return TrackResult(
            V=st.V,
            iterations=it,
            converged=stop != "max_iterations",
            rms=float(np.sqrt(np.mean(f**2))),
            rms_active=float(np.sqrt(np.mean(f[active] ** 2))) if active.any() else float("nan"),
            pruned_distance=int(st.far.sum()),
            pruned_angle=int(st.turned.sum()),
            seconds=time.perf_counter() - t0,
            energies=energies,
            max_move=move,
            cg_iterations=cg_total,
            stop=stop,
            distance_initial=distance_initial,
            off_initial=off,
            coarse_steps=coarse_steps,
            evaluations=evaluations,
            sdf_seconds=self._sdf_seconds - sdf0,
            coarse_seconds=coarse_seconds,
            coverage_pairs=0 if st.cov is None else st.cov.pairs,
            predicted=predicted,
            coarse_retried=retried,
            recovered=recovered,
        )


def track_sequence(
    V_rest: np.ndarray,
    F: np.ndarray,
    sdfs: Iterable[SignedDistance],
    *,
    V_init: np.ndarray | None = None,
    **options,
) -> list[TrackResult]:
    """Track a template through a sequence of frames (paper Sec. 2).

    Parameters
    ----------
    V_rest : (n, 3) float64
        Template positions (rest shape of the ARAP energy).
    F : (m, 3) int64
    sdfs : iterable of SignedDistance
        One implicit surface per frame, in time order (e.g. fitted HRBFs).
    V_init : (n, 3) float64, optional
        Starting positions for the first frame (default: ``V_rest``).
    **options
        Keyword arguments of :class:`Tracker`.

    Returns
    -------
    list of TrackResult
        One per frame; frame ``t`` starts from the result of frame ``t - 1``.
    """
    tracker = Tracker(V_rest, F, **options)
    V = tracker.V_rest if V_init is None else V_init
    results = []
    for sdf in sdfs:
        res = tracker.step(sdf, V)
        results.append(res)
        V = res.V
    return results
