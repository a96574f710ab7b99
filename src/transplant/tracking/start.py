"""Where the tracker starts a frame: the previous result, a prediction, or the coarse stage (deviations from the paper).

Point-to-plane flip-flop only converges to the right pose when the frame is
close to the current mesh, and the paper starts every frame from the
previous one. Three additions carry the tracker across large inter-frame
motion (limbs moving a tenth of the diagonal and more between frames), with
the recovery of :mod:`transplant.tracking.check`:

1. **Prediction** (``predict=True``). When the two previous results are
   known and the previous result does not fit the frame (more than
   ``coarse_fraction`` of an evenly spread subset of its vertices, outside
   the scan's holes, farther than ``coarse_threshold`` spacings), the last
   motion is fitted by one rigid motion per node of a deformation graph
   (:meth:`transplant.deform.graph.DeformationGraph.rigid_maps`) and
   applied once more: a constant-velocity guess in which rotating limbs
   keep their length. On gentle frames, which the previous result already
   fits, the frame starts from that result as in the paper: extrapolating
   the tracked motion there also extrapolates its tangential error (the
   demo: 0.35% mean vertex error with the prediction on every frame, 0.32%
   without it on gentle frames; docs/measurements.md, Stage 2).
2. **Coarse stage** (``coarse='auto'``: on the frames that need it). The
   paper (Sec. 3) notes that the per-vertex model is too unstable for
   significantly different shapes and registers them with a reduced
   deformation-graph model instead. Before the flip-flop, the frame is
   registered with the embedded deformation graph
   (:class:`transplant.deform.graph_solver.GraphRegistration`, Gauss-Newton
   with a short ``w_dist`` schedule) whose rest positions are the previous
   result and whose node maps start at the prediction, so ``Rot`` and
   ``Con`` measure the deviation from a rigid motion of the previous pose,
   never a pull back towards it. The flip-flop then starts from that result,
   the ARAP rest shape staying the template. The solver (nodes, blending
   weights, data vertices, block pattern, CHOLMOD analysis) is built once per
   tracker on the template and re-based onto the previous result every
   frame (:meth:`~transplant.deform.graph_solver.GraphRegistration.rebase`);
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
   truncated energy (:meth:`~transplant.tracking.solver.FrameSolver.score`)
   goes on to the flip-flop. ``coarse='graph'``
   runs the stage on every frame.

References
----------
Süßmuth, Zollhöfer & Greiner 2010, "Animation Transplantation", CAVW 21,
Secs. 2 and 3. Sumner, Schmid & Pauly 2007, "Embedded deformation for shape
manipulation", SIGGRAPH. Li, Sumner & Pauly 2008, "Global correspondence
optimization for non-rigid registration of depth scans", SGP.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from typing import NamedTuple

import numpy as np

from ..deform.graph import DeformationGraph
from ..deform.graph_solver import CoarseResult, GraphRegistration, NoCorrespondences, data_subset
from ..implicit.sdf import NormalisedSDF, SignedDistance, hole_mask
from ..settings import RegisterSettings
from .solver import FrameSolver, _State

log = logging.getLogger("transplant")

__all__ = ["StartChooser", "Start"]

#: Vertices (an evenly spread fixed subset) on which the prediction's median ``|f_P|`` is compared
#: with the previous result's.
_PROBE_SAMPLES = 2000


class Start(NamedTuple):
    """Where a frame's flip-flop starts (:meth:`StartChooser.choose`)."""

    state: _State  #: linearisation at the start of the flip-flop
    V_start: np.ndarray  #: (n, 3) the previous result the frame was given
    prediction: tuple | None  #: (positions, node maps) of the constant-velocity prediction, when computed
    predicted: bool  #: the start comes from the prediction
    prediction_coarse: tuple | None  #: the coarse stage's quick run from a rejected prediction, once done
    coarse_steps: int  #: accepted Gauss-Newton steps of the coarse stage (0: it did not run)
    coarse_retried: bool  #: the full schedule ran
    coarse_seconds: float  #: seconds spent in the coarse stage
    distance_initial: float  #: median |f_P| at the start, in spacings
    off_initial: float  #: fraction of the start's vertices off the frame
    evaluations: int  #: evaluations of f_P at all vertices


class StartChooser:
    """The choice of a frame's start and the coarse stage, for one template.

    Parameters
    ----------
    solver : FrameSolver
        The template's per-frame solver (its linearisation and state).
    settings : transplant.settings.TrackSettings
        ``rigid_iterations``, ``rigid_samples``, ``coarse*``, ``predict``.
    coarse_options : dict, optional
        Keyword arguments of
        :class:`transplant.deform.graph_solver.GraphRegistration` and of its
        ``run`` (see :class:`transplant.tracking.Tracker`).
    """

    def __init__(self, solver: FrameSolver, settings, coarse_options: dict | None = None):
        s = settings
        n = solver.n
        self.solver = solver
        self.diagonal = solver.diagonal
        self.rigid_iterations = int(s.rigid_iterations)
        # an evenly spread, fixed vertex subset for the 6-DOF pre-alignment
        self._rigid_idx = np.unique(np.linspace(0, n - 1, min(int(s.rigid_samples), n)).astype(np.int64))
        # an evenly spread, fixed vertex subset on which a prediction is compared with the previous result
        self._probe_idx = np.unique(np.linspace(0, n - 1, min(_PROBE_SAMPLES, n)).astype(np.int64))
        self.coarse = s.coarse
        self.coarse_threshold = float(s.coarse_threshold)
        self.coarse_fraction = float(s.coarse_fraction)
        self.coarse_nodes = min(100 if s.coarse_nodes is None else int(s.coarse_nodes), n)
        self.coarse_samples = None if s.coarse_samples is None else int(s.coarse_samples)
        self.coarse_options = dict(coarse_options or {})
        self.predict = bool(s.predict)
        self.coarse_retry = float(s.coarse_retry)
        self._coarse_solver = None  # built on first use (the deformation-graph stage)
        V_rest = solver.V_rest
        self._centre = 0.5 * (V_rest.min(axis=0) + V_rest.max(axis=0))
        opts = dict(self.coarse_options)
        self._coarse_solver_options = opts.pop("solver_options", None)
        self._coarse_solve = dict(refactor="run", **{k: opts.pop(k) for k in ("refactor", "cg_iterations", "max_retries") if k in opts})
        self._coarse_settings = dataclasses.replace(
            RegisterSettings(w_rot=1.0, w_con=10.0, projection_steps=1, two_way=None, w_dist_start=1.0, w_dist_max=32.0, w_dist_factor=2.0,
                             max_steps=8, tolerance=1e-3, prune_distance=solver.prune_distance, prune_angle=solver.prune_angle),
            **opts,
        )
        self._coarse_full = dataclasses.replace(self._coarse_settings, w_dist_start=1.0 / 128.0, max_steps=40)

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
        tol = self.solver.tolerance * self.diagonal
        for k in range(1, self.rigid_iterations + 1):
            f, N, _, _ = self.solver.linearise(sdf, V, idx)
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
            Registered positions; ``V`` itself, with a record of no steps,
            when no data vertex meets the frame within the pruning tests (the
            frame's check then judges the flip-flop's result, and the repair
            tries its other starts, instead of the tracking job stopping).
        result : transplant.deform.graph_solver.CoarseResult
            The Gauss-Newton record (normalised coordinates).

        References
        ----------
        Süßmuth, Zollhöfer & Greiner 2010, Sec. 3 (``E_reg2``); Sumner et
        al. 2007; Li et al. 2008 (``w_dist`` schedule).
        """
        solve = dict(self._coarse_solve, refactor="schedule") if full else self._coarse_solve
        D = self.diagonal
        reg = self.coarse_solver()
        reg.rebase((V - self._centre) / D)
        try:
            res = reg.run(NormalisedSDF(sdf, self._centre, D), X0, settings=self._coarse_full if full else self._coarse_settings, **solve)
        except NoCorrespondences as exc:
            log.info("coarse stage: no step (%s)", str(exc).split(";")[0])
            X = np.zeros((reg.m, 3, 4))
            X[:, 0, 0] = X[:, 1, 1] = X[:, 2, 2] = 1.0  # the identity: V as it was
            return np.array(V, dtype=np.float64), CoarseResult(X, (V - self._centre) / D, [], False)
        return res.V * D + self._centre, res

    def coarse_solver(self) -> GraphRegistration:
        """The coarse stage's Gauss-Newton solver, built on the first call (on the template) and kept.

        Graph nodes, blending weights, edges, data vertices, block pattern
        and CHOLMOD analysis are chosen once per tracker;
        :meth:`coarse_align` re-bases it onto the current mesh every frame.
        Coordinates are normalised by the template's bounding box.
        """
        if self._coarse_solver is None:
            Y0 = (self.solver.V_rest - self._centre) / self.diagonal
            g = DeformationGraph.from_mesh(Y0, self.solver.F, n_nodes=self.coarse_nodes)
            idx, w = data_subset(Y0, self.coarse_samples)
            self._coarse_solver = GraphRegistration(g, self.solver.F, self._coarse_settings, data_vertices=idx, data_weights=w,
                                                    solver_options=self._coarse_solver_options)
        return self._coarse_solver

    def predicted_start(self, V_init: np.ndarray, V_before: np.ndarray | None, history=None):
        """Constant-velocity prediction of the next frame from ``V_before`` -> ``V_init``, or None without a history.

        The last motion is fitted by rigid motions of the coarse stage's
        graph nodes (:meth:`transplant.deform.graph.DeformationGraph.rigid_maps`
        on the graph at ``V_before``) and applied once more to ``V_init``,
        so that rotating parts keep their length (a linear extrapolation of
        positions shortens them). ``V_before`` defaults to the start of the
        last step when ``history`` (that step's start and result) is given
        and ``V_init`` is its result.

        Returns
        -------
        V : (n, 3) float64
            Predicted positions.
        X : (m, 3, 4) float64
            The node maps that give them from the graph re-based at ``V_init``
            (normalised coordinates).
        """
        if V_before is None and history is not None and np.array_equal(V_init, history[1]):
            V_before = history[0]
        if V_before is None:
            return None
        V_before = np.asarray(V_before, dtype=np.float64)
        if V_before.shape != V_init.shape or not np.isfinite(V_before).all():
            raise ValueError(f"V_before must be a finite ({self.solver.n}, 3) array (the frame before V_init), got shape {V_before.shape}")
        g = self.coarse_solver().graph
        c, D = self._centre, self.diagonal
        Yb, Y = (V_before - c) / D, (V_init - c) / D
        X = dataclasses.replace(g, V=Yb, nodes=Yb[g.node_index]).rigid_maps(Y)
        P = dataclasses.replace(g, V=Y, nodes=Y[g.node_index]).deform(X)
        return P * D + c, X

    def off_fraction(self, f: np.ndarray, far: np.ndarray, spacing: float) -> float:
        """Fraction of the points outside the scan's holes (``~far``) whose ``|f|`` exceeds ``coarse_threshold`` spacings (1 when all are in holes)."""
        inside = ~far
        return float(np.mean(np.abs(f[inside]) > self.coarse_threshold * spacing)) if inside.any() else 1.0

    def probe(self, sdf: SignedDistance, X: np.ndarray) -> tuple[np.ndarray, float]:
        """``f_P`` at points ``X`` (m, 3) and the fraction of those off the frame (:meth:`_off_fraction`)."""
        ts = time.perf_counter()
        f, g = sdf.evaluate(X)
        f = np.asarray(f, dtype=np.float64).reshape(-1)
        g = np.asarray(g, dtype=np.float64)
        gl = np.linalg.norm(g, axis=1)
        far = hole_mask(sdf, X - (f / np.maximum(gl, 1e-300))[:, None] * g, self.solver.prune_distance)
        self.solver._sdf_seconds += time.perf_counter() - ts
        return f, self.off_fraction(f, far, float(sdf.spacing))


    def choose(self, sdf: SignedDistance, V: np.ndarray, V_before, history, holes_last, samples) -> Start:
        """The start of a frame's flip-flop from the previous result ``V`` (module notes).

        Parameters
        ----------
        sdf : SignedDistance
        V : (n, 3) float64
            The previous result (checked by the caller).
        V_before : (n, 3) float64 or None
            The frame before it, when the caller gives it.
        history : tuple or None
            (start, result) of the tracker's last step: the prediction's
            default ``V_before``.
        holes_last : float or None
            Fraction of vertices in the hole test at the end of the last
            step (the scans' own holes; None on the first frame).
        samples : tuple or None
            The coverage term's scan samples of the frame.
        """
        solver = self.solver
        spacing = float(sdf.spacing)
        V_start = V
        X0 = None
        probe = self._probe_idx
        f_prev = pred = None
        pred_coarse = None  # the quick coarse run from a rejected prediction, once done
        if self.predict and (V_before is not None or history is not None):
            # the previous result on an evenly spread fixed subset: does it fit the frame already?
            f_prev, off_prev = self.probe(sdf, V_start[probe])
            if off_prev > self.coarse_fraction:
                pred = self.predicted_start(V, V_before, history)
        if pred is not None and not self.rigid_iterations:
            V, X0 = pred
        if self.rigid_iterations:
            V, _ = self.rigid_align(sdf, V)
        st = solver.state(sdf, V, None, samples)
        evaluations = 1
        predicted = X0 is not None
        if predicted and np.median(np.abs(f_prev)) < np.median(np.abs(st.f[probe])):
            # the prediction fits the frame worse than the previous result: not used
            predicted, X0 = False, None
            st = solver.state(sdf, V_start, None, samples)
            evaluations += 1
        distance_initial = float(np.median(np.abs(st.f))) / spacing
        off = self.off_fraction(st.f, st.far, spacing)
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
                holes = float(st.far.mean()) if holes_last is None else holes_last
                if last is not None and last["pruned_distance"] > holes + self.coarse_retry:
                    # still far from the frame: the full schedule from the previous pose
                    V, cres = self.coarse_align(sdf, base, None, full=True)
                    retried = True
            coarse_steps = len(cres.steps)
            R0 = st.R
            st = solver.state(sdf, V, R0, samples)
            evaluations += 1
            if pred is not None and not predicted and not self.rigid_iterations:
                # the prediction fitted worse than the previous result, yet it can be the better start
                # (a limb past its turning point): a quick run from it too, the lower truncated energy kept
                pred_coarse = self.coarse_align(sdf, base, pred[1])
                V2, cres2 = pred_coarse
                st2 = solver.state(sdf, V2, R0, samples)
                evaluations += 1
                if solver.score(st2, spacing) < solver.score(st, spacing):
                    st, coarse_steps, retried, predicted = st2, len(cres2.steps), False, True
            coarse_seconds = time.perf_counter() - tc
        return Start(st, V_start, pred, predicted, pred_coarse, coarse_steps, retried, coarse_seconds,
                     distance_initial, off, evaluations)
