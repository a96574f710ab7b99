"""The tracker's check of a frame and its repair (a deviation from the paper).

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

from ..sdf import SignedDistance
from .solver import FlipFlop, FrameSolver
from .start import Start, StartChooser

__all__ = ["energy_jumped", "recover"]


def energy_jumped(solver: FrameSolver, ff: FlipFlop, E_last: float | None, recover: float, spacing: float) -> bool:
    """Whether a frame's final energy exceeds ``recover`` times the previous frame's.

    Jumps below the energy of every vertex 0.1 spacings off the frame are
    not failures (exact data). ``recover == 0`` or no previous frame: never.
    """
    if not recover or E_last is None:
        return False
    floor = solver.alpha * solver.n * (0.1 * spacing) ** 2
    return ff.energies[-1] > recover * max(E_last, floor)


def recover(solver: FrameSolver, chooser: StartChooser, sdf: SignedDistance, start: Start, ff: FlipFlop, samples):
    """Register the frame again and keep the result of lowest truncated energy.

    The candidates: a quick coarse run from a rejected prediction (reused
    when the coarse stage already made it), and the full ``w_dist``
    schedule from the previous pose and from the template, each followed
    by the flip-flop. Compared by :meth:`FrameSolver.score`.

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
        if score2 < score:
            # the kept result's CG count is the sum over the step; the caller adds ``cg``
            ff, score, recovered = alt._replace(cg_iterations=ff.cg_iterations), score2, True
            coarse_steps, retried = len(cres2.steps), full
    return ff, recovered, coarse_steps, retried, (evaluations, cg, seconds)
