"""What tracking one frame returns (paper Sec. 2): :class:`TrackResult`."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["TrackResult"]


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
    check_ok : bool
        The frame passed its check (:mod:`transplant.tracking.check`), after
        the repair when one ran.
    check_reason : str
        The tests it failed ('' when it passed).
    residual : float
        RMS of ``f_P`` over the vertices with scan support, in scan spacings.
    residual_ratio : float
        ``residual`` over the median of the last good frames' (taken as at
        least 0.1 spacings; NaN on the first frame).
    uncovered : float
        Share of the scan's points farther than ``prune_distance`` spacings
        from the tracked surface.
    repaired : bool
        The frame failed its check and was registered again; the result the
        check prefers was kept.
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
    check_ok: bool = True
    check_reason: str = ""
    residual: float = float("nan")
    residual_ratio: float = float("nan")
    uncovered: float = float("nan")
    repaired: bool = False
