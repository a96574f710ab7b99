"""Animation reconstruction: track a template mesh through a scan sequence (paper Sec. 2).

:class:`Tracker` holds what one template needs and tracks one frame per
:meth:`Tracker.step`, in three parts, each a module of this package:

* :mod:`~transplant.tracking.start`: where the frame starts (the previous
  result, a constant-velocity prediction, the deformation-graph coarse
  stage);
* :mod:`~transplant.tracking.solver`: the per-frame solver, ARAP +
  point-to-plane flip-flop (Eqs. 1-5), precomputed once per template;
* :mod:`~transplant.tracking.check`: the frame's check and its repair.

References
----------
Süßmuth, Zollhöfer & Greiner 2010, "Animation Transplantation", CAVW 21,
Secs. 2 and 3, Eqs. 1-5.
"""

from __future__ import annotations

import time
from typing import Iterable

import numpy as np

from .._util._blas import single_threaded_blas
from ..geometry.mesh import validate_mesh
from ..implicit.sdf import SignedDistance
from ..settings import TrackSettings, takes_settings
from .check import FrameCheck, energy_jumped, recover
from .result import TrackResult
from .solver import FrameSolver
from .start import StartChooser

__all__ = ["Tracker", "track_sequence"]


class Tracker:
    """Template tracker for one template mesh: everything that does not change is precomputed.

    Parameters
    ----------
    V_rest : (n, 3) float64
        Template (rest) vertex positions; the ARAP energy is measured against them.
    F : (m, 3) int64
        Template faces.
    coarse_options : dict, optional
        Keyword arguments of
        :class:`transplant.deform.graph_solver.GraphRegistration` (default
        ``w_rot=1, w_con=10``, the paper's Sec. 3 values in
        template-diagonal-normalised units)
        and of its ``run`` (default ``w_dist_start=1, w_dist_max=32,
        max_steps=8, tolerance=1e-3, refactor='run'``: the stage starts at
        the prediction, near the frame, so it needs neither the long
        schedule of the registration nor a new factorisation per step);
        pruning defaults to the tracker's tests.
    settings : transplant.settings.TrackSettings, optional
        Every option of the tracker (default ``TrackSettings()``), its
        fields:

        alpha : float
            Weight of the distance term (paper Eq. 3; the paper uses 1.0), ``> 0``.
            It multiplies ``sum_i f_i^2`` directly, as in the paper: with
            dimensionless cotangent weights both terms are squared lengths.
        max_iterations : int
            Cap on flip-flop iterations per frame, ``>= 1``. Default 8 (the
            paper: "usually 3-5"): on fast motion every frame uses all of them,
            and 5 leaves horse-gallop less converged (docs/measurements.md, Stage 2).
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
            Linear solver of Eq. 5 (:mod:`transplant.tracking.solver`).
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
            pre-alignment per frame (:meth:`StartChooser.rigid_align <transplant.tracking.start.StartChooser.rigid_align>`), ``>= 0``; 0 (the
            default) is the paper's method.
        rigid_samples : int
            Vertices (an evenly spread fixed subset) used by the pre-alignment.
        coarse : {'auto', 'graph', 'none'}
            Deformation-graph stage before the flip-flop: on the frames that
            need it (``'auto'``, the default: see ``coarse_fraction``), on every
            frame (``'graph'``), or never (``'none'``, the paper's Sec. 2). A
            deviation from the paper, see :mod:`transplant.tracking.start`.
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
        coverage : float
            Weight of the scan-to-mesh coverage term relative to the paper's
            distance term (:mod:`transplant.tracking.solver`), ``>= 0``; default 1; 0 is the paper's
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
            (:meth:`StartChooser.predicted_start <transplant.tracking.start.StartChooser.predicted_start>`) when the previous two frames are known:
            given as ``V_before`` to :meth:`step`, or this tracker's own last two
            results. A deviation from the paper, which starts from the previous
            frame. A prediction whose median ``|f_P|`` (over an evenly spread
            fixed subset of 2000 vertices) is larger than the previous result's
            is not the start; the coarse stage then also registers the frame
            from it and keeps the better of the two (:mod:`transplant.tracking.solver`).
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
            result of lowest truncated energy (:meth:`FrameSolver.score <transplant.tracking.solver.FrameSolver.score>`) is kept: a
            deviation from the paper that recovers from a frame lost in a wrong
            local minimum instead of carrying it on. 0 never does; else ``>= 1``.
        check_residual : float
            The check (:mod:`transplant.tracking.check`) fails a frame whose
            residual (RMS of ``f_P`` over the vertices with scan support, in
            spacings) exceeds this many times the median of the last good
            frames'; 0 (no residual test) or ``>= 1``.
        check_holes : float
            ... whose share of vertices without scan support exceeds the good
            frames' median by more than this, in ``(0, 1]`` (1: no test).
        check_uncovered : float
            ... whose share of scan points farther than ``prune_distance``
            spacings from the tracked surface exceeds the good frames' median
            by more than this, in ``(0, 1]`` (1: no test).
        check_window : int
            Good frames in the check's baseline, ``>= 1``.
        repair : bool
            Register a frame that fails its check again (the recovery's starts)
            and keep the result the check prefers; after a frame that still
            fails, the next frames are repaired again only once one passes.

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
    >>> # on the sphere up to the coverage term's O(h^2 curvature) bias (:mod:`transplant.tracking.solver`)
    >>> bool(np.abs(np.linalg.norm(res.V - Sphere.c, axis=1) - 1.0).max() < 2e-3), res.converged
    (True, True)
    """

    @takes_settings(TrackSettings)
    def __init__(
        self,
        V_rest: np.ndarray,
        F: np.ndarray,
        *,
        coarse_options: dict | None = None,
        settings: TrackSettings | None = None,
    ):
        V_rest = np.ascontiguousarray(V_rest, dtype=np.float64)
        F = np.ascontiguousarray(F, dtype=np.int64)
        validate_mesh(V_rest, F, "template")
        # the settings checked every value against its allowed values (transplant.settings); what depends on the mesh is checked here
        n = len(V_rest)
        if settings.coarse_nodes is not None and int(settings.coarse_nodes) > n:
            raise ValueError(f"track.coarse_nodes must be at most the template's {n} vertices, got {settings.coarse_nodes}")

        self.V_rest, self.F, self.n = V_rest, F, n
        self.settings = settings
        self.solver = FrameSolver(V_rest, F, self.settings)
        self.start = StartChooser(self.solver, self.settings, coarse_options)
        self.recover = float(settings.recover)
        self.repair = bool(settings.repair)
        self.check = FrameCheck(F, self.solver.prune_distance, residual=settings.check_residual, holes=settings.check_holes,
                                uncovered=settings.check_uncovered, window=settings.check_window)
        self._E_last: float | None = None  # energy of the last step's result
        self._far_last: float | None = None  # fraction of vertices in the hole test at the end of the last step
        self._history: tuple[np.ndarray, np.ndarray] | None = None  # (start, result) of the last step
        self._failed_last = False  # the last frame failed its check, its repair included

    def resume(self, energy: float, holes: float, baseline=(), failed_last: bool = False) -> None:
        """Continue a run whose last frame ended with final energy ``energy`` and hole fraction ``holes``.

        What :meth:`step` carries from one frame to the next besides the
        positions: the recovery's reference energy (``TrackResult.energies[-1]``),
        the retry test's hole fraction (``TrackResult.pruned_distance /
        n``) and the check's baseline (``baseline``: the (residual, holes,
        uncovered) rows of the last good frames, oldest first; ``failed_last``:
        the last frame failed its check). With these
        and ``V_before`` (the frame before the last), a run split into
        several trackers gives the same frames as one tracker
        (:meth:`state` gives all three).

        Raises
        ------
        ValueError
            ``energy`` negative or not finite, ``holes`` outside ``[0, 1]``,
            a baseline row that is not three finite numbers.
        """
        energy, holes = float(energy), float(holes)
        if not (np.isfinite(energy) and energy >= 0):
            raise ValueError(f"energy must be a finite number >= 0 (the last frame's final energy), got {energy}")
        if not 0 <= holes <= 1:
            raise ValueError(f"holes must be a fraction in [0, 1] (the last frame's pruned_distance / n), got {holes}")
        rows = [tuple(float(x) for x in row) for row in baseline]
        if any(len(r) != 3 or not np.isfinite(r).all() for r in rows):
            raise ValueError("baseline rows must be (residual, holes, uncovered), three finite numbers each")
        self._E_last, self._far_last, self._failed_last = energy, holes, bool(failed_last)
        self.check.baseline.clear()
        self.check.baseline.extend(rows)

    def state(self) -> dict:
        """What a later tracker needs to continue this run (:meth:`resume`); None values before the first step."""
        return {"energy": self._E_last, "holes": self._far_last, "baseline": [list(r) for r in self.check.baseline],
                "failed_last": self._failed_last}

    def save_state(self, path) -> None:
        """Write :meth:`state` as JSON to ``path`` (atomically): what the next chunk job of a chain resumes from."""
        import json

        from ..io.meshio import atomic_path

        with atomic_path(path) as tmp, open(tmp, "w") as fh:
            json.dump(self.state(), fh)

    def resume_from(self, path) -> None:
        """:meth:`resume` from a file written by :meth:`save_state`.

        Raises
        ------
        ValueError
            Naming the file, when it cannot be read or holds no state of a
            tracked frame.
        """
        import json

        try:
            with open(path) as fh:
                st = json.load(fh)
            self.resume(st["energy"], st["holes"], st["baseline"], st.get("failed_last", False))
        except OSError as e:
            raise ValueError(f"tracking state {path} cannot be read ({e.strerror}); rerun the tracking job that writes it") from e
        except (json.JSONDecodeError, KeyError, TypeError, ValueError) as e:
            raise ValueError(f"tracking state {path} is not the state of a tracked frame ({e}); rerun the tracking job that writes it") from e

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
                raise ValueError(f"sdf {type(sdf).__name__} has no {attr!r}; pass a transplant.implicit.hrbf.HRBF or an object with the same methods")
        if not (np.isfinite(float(sdf.spacing)) and float(sdf.spacing) > 0):
            raise ValueError(f"sdf.spacing must be a positive number, got {sdf.spacing}")
        return np.array(V, copy=True)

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
        V_before : (n, 3) float64, optional
            The frame before ``V_init`` (the prediction's history; default
            this tracker's own last step).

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
        solver = self.solver
        sdf0 = solver._sdf_seconds
        V = self._check(V_init, sdf)
        spacing = float(sdf.spacing)
        samples = solver.coverage_samples_of(sdf) if solver.coverage > 0 else None
        start = self.start.choose(sdf, V, V_before, self._history, self._far_last, samples)
        ff = solver.flip_flop(sdf, start.state, samples)
        evaluations, cg_total = start.evaluations + ff.evaluations, ff.cg_iterations
        coarse_steps, retried, coarse_seconds, recovered = start.coarse_steps, start.coarse_retried, start.coarse_seconds, False
        if energy_jumped(solver, ff, self._E_last, self.recover, spacing):
            ff, recovered, coarse_steps, retried, (ev, cg, sec) = recover(solver, self.start, sdf, start, ff, samples)
            evaluations, cg_total, coarse_seconds = evaluations + ev, cg_total + cg, coarse_seconds + sec
        q = self.check.measure_state(sdf, ff.state)
        repaired = False
        # a frame that failed after its repair starts a streak the same starts cannot mend: the next
        # frames are repaired again only after one passes
        if not q.ok and self.repair and not recovered and not self._failed_last:
            kept = [q]  # the check of the result kept so far

            def better(alt, _):  # by the check: passed first, then less uncovered scan, then a smaller residual
                qa = self.check.measure_state(sdf, alt.state)
                if FrameCheck.worse(kept[0], qa):
                    kept[0] = qa
                    return True
                return False

            ff2, repaired, cs2, rt2, (ev, cg, sec) = recover(solver, self.start, sdf, start, ff, samples, better)
            evaluations, cg_total, coarse_seconds = evaluations + ev, cg_total + cg, coarse_seconds + sec
            if repaired:
                ff, q, coarse_steps, retried = ff2, kept[0], cs2, rt2
        self.check.accept(q)
        self._failed_last = not q.ok
        st = ff.state
        f, active = st.f, st.active
        self._history = (start.V_start, st.V)
        self._E_last = ff.energies[-1]
        self._far_last = float(st.far.mean())
        return TrackResult(
            V=st.V,
            iterations=ff.iterations,
            converged=ff.stop != "max_iterations",
            rms=float(np.sqrt(np.mean(f**2))),
            rms_active=float(np.sqrt(np.mean(f[active] ** 2))) if active.any() else float("nan"),
            pruned_distance=int(st.far.sum()),
            pruned_angle=int(st.turned.sum()),
            seconds=time.perf_counter() - t0,
            energies=ff.energies,
            max_move=ff.move,
            cg_iterations=cg_total,
            stop=ff.stop,
            distance_initial=start.distance_initial,
            off_initial=start.off_initial,
            coarse_steps=coarse_steps,
            evaluations=evaluations,
            sdf_seconds=solver._sdf_seconds - sdf0,
            coarse_seconds=coarse_seconds,
            coverage_pairs=0 if st.cov is None else st.cov.pairs,
            predicted=start.predicted,
            coarse_retried=retried,
            recovered=recovered,
            check_ok=q.ok,
            check_reason=q.reason,
            residual=q.residual,
            residual_ratio=q.residual_ratio,
            uncovered=q.uncovered,
            repaired=repaired,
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
