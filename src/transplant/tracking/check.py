"""The tracker's check of a frame and its repair (deviations from the paper).

**Check.** Every tracked frame is measured from the data alone
(:class:`FrameCheck`), against a running baseline (the medians of the last
``check_window`` frames that passed):

* the residual: the RMS of ``f_P`` over the vertices with scan support,
  in scan spacings, as a multiple of the baseline's (``check_residual``;
  the energy itself grows with the pose, the residual does not);
* the share of template vertices whose correspondence lies in a hole of
  the scan (no scan support), above the baseline by ``check_holes``;
* the share of scan points farther than ``prune_distance`` spacings from
  the tracked surface (a part of the scan the mesh has left, as a limb
  lost to a wrong local minimum), above the baseline by
  ``check_uncovered``.

A frame that fails is registered again (``repair``) as the recovery below
does, and the better result by the check is kept (after a frame that still
fails, the next are repaired only once one passes: the same starts do not
mend a streak, and each costs two full registrations); a frame that still fails
is reported (``TrackResult.check_ok``), listed in Table 1 and named in the
run's log. The baseline only takes frames that pass, so one bad frame does
not lower the bar for the next.

**Recovery** (``recover=2``, a deviation from the paper). A frame lost in a wrong local minimum
shows as a jump of the final energy (the ARAP energy against the
template grows with a misplaced limb). When the energy exceeds
``recover`` times the previous frame's, the frame is registered again
with the full schedule from the previous pose and from the template
(and, when the prediction was not the start, by a quick run from it),
each followed by the flip-flop, and of the results the one with the
lowest truncated energy (every vertex's ``f^2`` capped at the hole
test's distance, so that results with different pruned sets compare) is
kept.

References
----------
Süßmuth, Zollhöfer & Greiner 2010, "Animation Transplantation", CAVW 21,
Secs. 2 and 3.
"""

from __future__ import annotations

import time
from collections import deque
from typing import NamedTuple

import numpy as np

from ..implicit.sdf import SignedDistance
from .solver import FlipFlop, FrameSolver
from .start import Start, StartChooser

__all__ = ["energy_jumped", "recover", "residual", "FrameCheck", "Quality"]


def energy_jumped(solver: FrameSolver, ff: FlipFlop, E_last: float | None, recover: float, spacing: float) -> bool:
    """Whether a frame's final energy exceeds ``recover`` times the previous frame's.

    Jumps below the energy of every vertex 0.1 spacings off the frame are
    not failures (exact data). ``recover == 0`` or no previous frame: never.
    """
    if not recover or E_last is None:
        return False
    floor = solver.alpha * solver.n * (0.1 * spacing) ** 2
    return ff.energies[-1] > recover * max(E_last, floor)


def recover(solver: FrameSolver, chooser: StartChooser, sdf: SignedDistance, start: Start, ff: FlipFlop, samples,
            better=None):
    """Register the frame again and keep the best result: by default the one of lowest truncated energy.

    The candidates: a quick coarse run from a rejected prediction (reused
    when the coarse stage already made it), and the full ``w_dist``
    schedule from the previous pose and from the template, each followed
    by the flip-flop. Compared by :meth:`FrameSolver.score`, or by
    ``better(candidate, kept) -> bool`` when given (both FlipFlop).

    Returns
    -------
    ff : FlipFlop
        The kept result (``ff`` itself when no candidate is better).
    recovered : bool
        A candidate was kept.
    coarse_steps : int
        Its coarse stage's steps (``start.coarse_steps`` when none was kept).
    retried : bool
        It came from the full schedule (``start.coarse_retried`` when none was kept).
    extra : tuple of (int, int, float)
        Evaluations, CG iterations and coarse-stage seconds the candidates cost.
    """
    spacing = float(sdf.spacing)
    score = solver.score(ff.state, spacing)
    starts = [(start.V_start, None, True), (solver.V_rest, None, True)]
    if start.prediction is not None and not start.predicted:
        starts.insert(0, (start.V_start, start.prediction[1], False))
    recovered, coarse_steps, retried = False, start.coarse_steps, start.coarse_retried
    evaluations, cg, seconds = 0, 0, 0.0
    for base, X_start, full in starts:
        tc = time.perf_counter()
        if X_start is not None and start.prediction_coarse is not None:
            V2, cres2 = start.prediction_coarse  # already registered by the coarse stage
        else:
            V2, cres2 = chooser.coarse_align(sdf, base, X_start, full=full)
        seconds += time.perf_counter() - tc
        alt = solver.flip_flop(sdf, solver.state(sdf, V2, None, samples), samples)
        evaluations += alt.evaluations + 1
        cg += alt.cg_iterations
        score2 = solver.score(alt.state, spacing)
        if (score2 < score) if better is None else better(alt, ff):
            # the kept result's CG count is the sum over the step; the caller adds ``cg``
            ff, score, recovered = alt._replace(cg_iterations=ff.cg_iterations), score2, True
            coarse_steps, retried = len(cres2.steps), full
    return ff, recovered, coarse_steps, retried, (evaluations, cg, seconds)


#: Scan points (an evenly spread subset) measured by the coverage test of the check.
_CHECK_SAMPLES = 4000
#: Residuals are compared with the baseline's, but never with less than this many spacings: on exact
#: data the baseline is near zero and any change would be a jump.
_RESIDUAL_FLOOR = 0.1


class Quality(NamedTuple):
    """The check of one tracked frame (:meth:`FrameCheck.measure`)."""

    residual: float  #: RMS of f_P over the vertices with scan support, in scan spacings
    holes: float  #: share of template vertices without scan support
    uncovered: float  #: share of scan points farther than prune_distance spacings from the mesh
    residual_ratio: float  #: ``residual`` over the baseline's, at least 0.1 spacings (NaN without a baseline)
    ok: bool  #: passed every test
    reason: str  #: the failed tests, e.g. ``'residual 3.1x, uncovered +6.2%'`` ('' when ok)


def residual(state, spacing: float) -> float:
    """RMS of ``f_P`` over the vertices with scan support (not in the hole test), in scan spacings (0 when none has)."""
    f = state.f[~state.far]
    return float(np.sqrt(np.mean(f * f))) / spacing if f.size else 0.0


class FrameCheck:
    """Per-frame quality from the data alone against a running baseline of good frames (module notes).

    Parameters
    ----------
    F : (m, 3) int64
        Template faces.
    prune_distance : float
        The hole test's distance in scan spacings; scan points farther from
        the mesh count as uncovered.
    residual : float
        ``check_residual`` (0: no residual test).
    holes, uncovered : float
        ``check_holes``, ``check_uncovered`` (1: no such test).
    window : int
        ``check_window``.
    """

    def __init__(self, F: np.ndarray, prune_distance: float, *, residual: float, holes: float, uncovered: float, window: int):
        self.F = np.ascontiguousarray(F, dtype=np.int64)
        self.prune_distance = float(prune_distance)
        self.residual, self.holes, self.uncovered = float(residual), float(holes), float(uncovered)
        self.baseline: deque = deque(maxlen=int(window))  # (residual, holes, uncovered) of good frames

    def uncovered_share(self, sdf: SignedDistance, V: np.ndarray) -> float:
        """Share of the scan's points (an evenly spread subset) farther than ``prune_distance`` spacings from the mesh at ``V``."""
        import igl

        P = getattr(sdf, "points", None)
        if P is None or len(P) == 0:
            return 0.0
        P = np.asarray(P, dtype=np.float64)
        P = np.ascontiguousarray(P[np.unique(np.linspace(0, len(P) - 1, min(_CHECK_SAMPLES, len(P))).astype(np.int64))])
        d2, _, _ = igl.point_mesh_squared_distance(P, np.ascontiguousarray(V, dtype=np.float64), self.F)
        return float(np.mean(d2 > (self.prune_distance * float(sdf.spacing)) ** 2))

    def measure(self, sdf: SignedDistance, V: np.ndarray, residual: float, holes: float) -> Quality:
        """Check one tracked frame (positions ``V``, ``residual`` in spacings, hole share ``holes``) against the baseline."""
        uncovered = self.uncovered_share(sdf, V)
        if not self.baseline:
            return Quality(residual, holes, uncovered, float("nan"), True, "")
        E0, H0, U0 = (float(np.median(c)) for c in zip(*self.baseline))
        ratio = residual / max(E0, _RESIDUAL_FLOOR)
        reasons = []
        if self.residual and ratio > self.residual:
            reasons.append(f"residual {ratio:.1f}x")
        if holes > H0 + self.holes:
            reasons.append(f"holes +{100 * (holes - H0):.1f}%")
        if uncovered > U0 + self.uncovered:
            reasons.append(f"uncovered +{100 * (uncovered - U0):.1f}%")
        return Quality(residual, holes, uncovered, ratio, not reasons, ", ".join(reasons))

    def measure_state(self, sdf: SignedDistance, state) -> Quality:
        """:meth:`measure` of a solver state (its positions, :func:`residual` and hole share)."""
        return self.measure(sdf, state.V, residual(state, float(sdf.spacing)), float(state.far.mean()))

    def accept(self, q: Quality) -> None:
        """Add a frame that passed to the baseline."""
        if q.ok:
            self.baseline.append((q.residual, q.holes, q.uncovered))

    @staticmethod
    def worse(a: Quality, b: Quality) -> bool:
        """Whether ``a`` is worse than ``b``: failed where ``b`` passed, or more uncovered scan, then a larger residual."""
        if a.ok != b.ok:
            return b.ok
        return (a.uncovered, a.residual) > (b.uncovered, b.residual)
