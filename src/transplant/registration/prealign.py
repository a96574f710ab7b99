"""Rigid (similarity) pre-alignment of a source shape onto a target shape.

The deformable registration of Süßmuth, Zollhöfer & Greiner (2010), Sec. 3,
starts from a coarse rigid alignment that the paper takes from the user. This
module accepts such an alignment (a 4x4 similarity) or finds one
automatically:

1. both shapes are sampled uniformly (area-weighted surface samples when
   faces are given, otherwise their points);
2. centre and scale hypotheses come from the centroids and the RMS radii,
   rotation hypotheses from the principal axes: the four proper-rotation sign
   combinations of the axes, and additionally every axis permutation between
   axes whose principal extents are close (their order is not reliable);
   the input orientation itself (``'identity'``) is always a hypothesis;
3. every hypothesis is refined by symmetric, trimmed similarity ICP
   (point-to-point, both directions, Umeyama fit of the kept pairs);
4. the winner is the hypothesis with the smallest robust residual: the
   trimmed mean of the closest-point distances in both directions, as a
   fraction of the target's bounding-box diagonal (near-ties go to the
   hypothesis closest to the input orientation);
5. the winner is accepted when its residual is small in absolute terms
   (``max_residual``) or small relative to the shapes' own mismatch, the
   residual of the worst-fitting hypothesis (``max_relative_residual``).
   Shapes of one kind in other proportions (a horse-like quadruped onto an
   elephant-like one with a trunk, two human bodies) cannot overlap closely
   in any placement, but their hypotheses differ a lot (best / worst 0.5-0.6
   measured), while unrelated shapes (a bumpy blob onto a torus, a sphere,
   a box, a cylinder, random points) fit every placement alike (0.84-0.98).
   A refusal lists every hypothesis with its rotation and residual and the
   ``target_transform:`` line that gives the best one to the workflow.

:func:`~transplant.geometry.rigid.fit_similarity` (weighted Kabsch / Umeyama, in
:mod:`transplant.geometry.rigid`) is the kernel.

References
----------
.. [1] S. Umeyama, "Least-squares estimation of transformation parameters
   between two point patterns", IEEE TPAMI 13(4), 1991.
.. [2] P. J. Besl, N. D. McKay, "A method for registration of 3-D shapes",
   IEEE TPAMI 14(2), 1992 (ICP).
.. [3] D. Chetverikov et al., "The trimmed iterative closest point
   algorithm", ICPR 2002.
.. [4] C. Süßmuth, M. Zollhöfer, G. Greiner, "Animation transplantation",
   Computer Animation and Virtual Worlds 21 (2010), Sec. 3.
"""

from __future__ import annotations

import itertools
import logging
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from ..geometry.mesh import bbox_diagonal
from ..geometry.rigid import Similarity, _as_points, fit_similarity, similarity_from_matrix

__all__ = [
    "PrealignResult",
    "PrealignSettings",
    "prealign",
    "robust_residual",
    "target_transform_line",
]

log = logging.getLogger(__name__)


# below this many query points a k-d tree query runs in the calling thread:
# the ICP loop makes hundreds of ~2000-point queries, for which starting
# worker threads costs more than the query itself
_THREADED_QUERY = 20_000


def _workers(n_queries: int) -> int:
    return -1 if n_queries >= _THREADED_QUERY else 1


def _surface_samples(V: np.ndarray, F: np.ndarray | None, n: int, rng) -> np.ndarray:
    """``n`` area-uniform samples of a mesh surface, or a random subset of points."""
    if F is None:
        if len(V) <= n:
            return V.copy()
        return V[rng.choice(len(V), size=n, replace=False)]
    F = np.asarray(F, dtype=np.int64)
    if F.ndim != 2 or F.shape[1] != 3 or F.size == 0 or F.min() < 0 or F.max() >= len(V):
        raise ValueError(f"faces must be a non-empty (m, 3) index array into {len(V)} vertices")
    a = V[F[:, 0]]
    e1 = V[F[:, 1]] - a
    e2 = V[F[:, 2]] - a
    area = 0.5 * np.linalg.norm(np.cross(e1, e2), axis=1)
    total = area.sum()
    if not total > 0:
        return _surface_samples(V, None, n, rng)
    tri = rng.choice(len(F), size=n, p=area / total)
    u, v = rng.random((2, n))
    flip = u + v > 1.0
    u[flip], v[flip] = 1.0 - u[flip], 1.0 - v[flip]
    return a[tri] + u[:, None] * e1[tri] + v[:, None] * e2[tri]


def _principal_frame(X: np.ndarray):
    """Centroid, RMS radius, proper principal axes (columns) and principal std devs."""
    c = X.mean(axis=0)
    X0 = X - c
    C = X0.T @ X0 / len(X)
    ev, E = np.linalg.eigh(C)
    ev, E = ev[::-1], E[:, ::-1]  # descending
    if np.linalg.det(E) < 0:
        E[:, 2] *= -1.0
    rms = float(np.sqrt(max(ev.sum(), 0.0)))
    return c, rms, E, np.sqrt(np.maximum(ev, 0.0))


def _axis_maps(sd_src: np.ndarray, sd_tgt: np.ndarray, tolerance: float):
    """Signed permutation matrices (det +1) mapping source axes to target axes.

    Always the identity permutation with its four proper sign combinations;
    a permutation that swaps two axes is added (with its four sign
    combinations) when the two principal extents are within ``tolerance``
    (relative) of each other on either shape.
    """

    def close(sd, i, j):
        hi = max(sd[i], sd[j])
        return hi <= 0 or abs(sd[i] - sd[j]) <= tolerance * hi

    out = []
    for perm in itertools.permutations(range(3)):
        moved = [i for i in range(3) if perm[i] != i]
        ok = all(close(sd_src, i, perm[i]) or close(sd_tgt, i, perm[i]) for i in moved)
        if not ok:
            continue
        P = np.zeros((3, 3))
        P[list(perm), range(3)] = 1.0
        for signs in itertools.product((1.0, -1.0), repeat=3):
            Q = P * np.array(signs)
            if np.linalg.det(Q) > 0:
                out.append((perm, signs, Q))
    return out


def robust_residual(X: np.ndarray, Y: np.ndarray, *, tree_X=None, tree_Y=None, trim: float = 0.9) -> float:
    """Trimmed mean of closest-point distances in both directions.

    Parameters
    ----------
    X, Y : (m, 3), (p, 3) float64
        Two point samples (e.g. transformed source samples and target samples).
    tree_X, tree_Y : cKDTree, optional
        Prebuilt trees of ``X`` and ``Y``.
    trim : float
        Fraction in (0, 1] of the smallest distances averaged per direction.

    Returns
    -------
    float
        Mean of the two directions' trimmed means (same unit as the points).
    """
    from scipy.spatial import cKDTree

    tree_X = cKDTree(X) if tree_X is None else tree_X
    tree_Y = cKDTree(Y) if tree_Y is None else tree_Y
    d1, _ = tree_Y.query(X, workers=_workers(len(X)))
    d2, _ = tree_X.query(Y, workers=_workers(len(Y)))
    return 0.5 * (_trimmed_mean(d1, trim) + _trimmed_mean(d2, trim))


def _rotation_angle(R: np.ndarray) -> float:
    """Rotation angle of ``R`` in radians."""
    return float(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)))


def _trimmed_mean(d: np.ndarray, trim: float) -> float:
    m = max(1, int(np.ceil(trim * len(d))))
    return float(np.mean(np.partition(d, m - 1)[:m]))


@dataclass
class PrealignResult:
    """Outcome of :func:`prealign`.

    Attributes
    ----------
    transform : (4, 4) float64
        The similarity mapping source coordinates onto the target.
    similarity : Similarity
        The same as rotation, scale and translation.
    hypothesis : str
        Label of the winning hypothesis (``'given'`` for a user transform).
    residual : float
        Robust residual of the winner (trimmed mean closest-point distance
        both ways) as a fraction of the target's bounding-box diagonal.
    residuals : dict[str, float]
        Residual of every refined hypothesis, same unit.
    iterations : int
        ICP iterations of the winner.
    relative_residual : float
        ``residual`` over the largest residual of the hypotheses (the shapes'
        own mismatch); NaN with a single hypothesis or a given transform.
    accepted_by : str
        ``'given'``, ``'max_residual'`` (absolute) or ``'max_relative_residual'``.
    """

    transform: np.ndarray
    similarity: Similarity
    hypothesis: str
    residual: float
    residuals: dict = field(default_factory=dict)
    iterations: int = 0
    relative_residual: float = float("nan")
    accepted_by: str = "given"

    def apply(self, X: np.ndarray) -> np.ndarray:
        """Transform source points ``X`` (m, 3) onto the target."""
        return self.similarity.apply(X)


def target_transform_line(sim: Similarity) -> str:
    """The workflow's ``target_transform:`` YAML line for a source -> target similarity.

    The config gives the inverse map (target -> source coordinates), row
    major, with 9 significant digits (enough for the orthogonality check of
    :func:`similarity_from_matrix`).

    Examples
    --------
    >>> target_transform_line(Similarity(np.eye(3), 2.0, np.array([1.0, 0.0, 0.0])))
    'target_transform: [[0.5, 0, 0, -0.5], [0, 0.5, 0, 0], [0, 0, 0.5, 0], [0, 0, 0, 1]]'
    """
    T = np.eye(4)
    T[:3, :3] = sim.rotation.T / sim.scale
    T[:3, 3] = -(sim.rotation.T @ sim.translation) / sim.scale
    rows = ", ".join("[" + ", ".join(f"{v + 0.0:.9g}" for v in row) + "]" for row in T)
    return f"target_transform: [{rows}]"


def _rotation_text(R: np.ndarray) -> str:
    """``R`` as an angle in degrees about a unit axis, e.g. ``'180.0 deg about (0, 1, 0)'``."""
    angle = _rotation_angle(R)
    if angle < 1e-9:
        return "0.0 deg"
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if np.linalg.norm(w) < 1e-6:  # 180 degrees: the axis from R + I
        B = R + np.eye(3)
        w = B[:, int(np.argmax(np.linalg.norm(B, axis=0)))]
    w = w / np.linalg.norm(w)
    return f"{np.degrees(angle):.1f} deg about ({w[0]:.2f}, {w[1]:.2f}, {w[2]:.2f})"


@dataclass(frozen=True)
class PrealignSettings:
    """Options of :func:`prealign` (its only defaults).

    Attributes
    ----------
    refine : bool
        Refine a given ``transform`` by ICP.
    orientation : {'pca', 'keep'}
        Rotation hypotheses: ``'pca'`` tries the principal-axis frames
        (unknown orientation) besides the input orientation; ``'keep'``
        starts from the input orientation only (shapes already roughly
        oriented alike) and lets ICP refine it.
    scale : bool
        Estimate a uniform scale (similarity); ``False``: rigid motion only
        (the initial hypotheses still use scale 1).
    n_samples : int
        Samples per shape used by ICP and the residual (trees hold 4x as
        many, so closest-point distances have a small sampling floor).
    trim : float
        Fraction in (0.5, 1] of closest pairs kept by the trimmed ICP and the
        residual.
    axis_tolerance : float
        Relative difference of principal extents below which the two axes
        count as "close" and their permutations are tried as well.
    max_iterations : int
        ICP iterations per hypothesis.
    tolerance : float
        Relative decrease of the ICP error below which ICP stops.
    max_residual : float
        Largest robust residual accepted on its own, as a fraction of the
        target's bounding-box diagonal.
    max_relative_residual : float
        A winner above ``max_residual`` is still accepted when its residual
        is at most this fraction of the worst hypothesis's (the shapes'
        own mismatch: how far apart they stay when placed wrongly). Shapes
        of one kind in other proportions have a distinct best placement
        (ratio 0.5-0.6 on a horse-like quadruped onto an elephant-like one
        with a trunk and on two human bodies); unrelated shapes fit every
        placement alike (0.84-0.98 for a bumpy blob onto a torus, a sphere,
        a box, a cylinder or random points). 0 disables the test; it needs
        at least two hypotheses (not with ``orientation='keep'``).
    tie_tolerance : float
        Hypotheses whose residual is within this relative margin of the best
        count as ties (symmetric shapes); among ties the one with the
        smallest rotation angle (closest to the input orientation, i.e. the
        ``'identity'`` hypothesis when it ties) wins. Between two different
        shapes a near-symmetric flip can fit slightly better than the true
        placement: on the demo pair (an end-to-end near-symmetric creature
        onto a differently proportioned one) the 180 degree flip leaves
        0.0122 of the diagonal and the input placement 0.0129 (6% more).
    seed : int
        Seed of the surface sampling.
    """

    refine: bool = False
    orientation: str = "pca"
    scale: bool = True
    n_samples: int = 2000
    trim: float = 0.9
    axis_tolerance: float = 0.25
    max_iterations: int = 60
    tolerance: float = 1e-5
    max_residual: float = 0.02
    max_relative_residual: float = 0.7
    tie_tolerance: float = 0.10
    seed: int = 0

    def check(self) -> None:
        """Raise ``ValueError`` on an option outside its range."""
        if not 0.5 < self.trim <= 1.0:
            raise ValueError(f"trim must be in (0.5, 1], got {self.trim}")
        if self.n_samples < 10:
            raise ValueError(f"n_samples must be >= 10, got {self.n_samples}")
        if not self.max_residual > 0:
            raise ValueError(f"max_residual must be positive, got {self.max_residual}")
        if not 0.0 <= self.max_relative_residual < 1.0:
            raise ValueError(f"max_relative_residual must be in [0, 1), got {self.max_relative_residual}")
        if self.orientation not in ("pca", "keep"):
            raise ValueError(f"orientation must be 'pca' or 'keep', got {self.orientation!r}")


class _Samples(NamedTuple):
    """Surface samples of both shapes, their trees and query subsets (internal to :func:`prealign`)."""

    S: np.ndarray  # (4 n_samples, 3) source samples
    T: np.ndarray  # (4 n_samples, 3) target samples
    tree_S: "cKDTree"
    tree_T: "cKDTree"
    q_S: np.ndarray  # (n_samples,) query samples of S
    q_T: np.ndarray  # (n_samples,) query samples of T
    diag: float  # the target's bounding-box diagonal

    @classmethod
    def draw(cls, Vs: np.ndarray, Vt: np.ndarray, F_src, F_tgt, s: PrealignSettings) -> "_Samples":
        """Area-uniform samples (points without faces), seeded by ``s.seed``."""
        from scipy.spatial import cKDTree  # imported here: a job that only fits similarities (retargeting) does not load it

        rng = np.random.default_rng(s.seed)
        S = _surface_samples(Vs, F_src, 4 * s.n_samples, rng)
        T = _surface_samples(Vt, F_tgt, 4 * s.n_samples, rng)
        tree_S = cKDTree(S)
        tree_T = cKDTree(T)
        q_S = rng.choice(len(S), size=min(s.n_samples, len(S)), replace=False)
        q_T = rng.choice(len(T), size=min(s.n_samples, len(T)), replace=False)
        return cls(S, T, tree_S, tree_T, q_S, q_T, bbox_diagonal(Vt))

    def residual(self, sim: Similarity, trim: float) -> float:
        """Symmetric trimmed closest-sample distance of ``sim`` over the target diagonal."""
        X = sim.apply(self.S[self.q_S])
        Tinv = ((self.T[self.q_T] - sim.translation) @ sim.rotation) / sim.scale
        d1, _ = self.tree_T.query(X, workers=_workers(len(X)))
        d2, _ = self.tree_S.query(Tinv, workers=_workers(len(Tinv)))
        return 0.5 * (_trimmed_mean(d1, trim) + _trimmed_mean(d2 * sim.scale, trim)) / self.diag


def _icp(smp: _Samples, init: Similarity, s: PrealignSettings):
    """Symmetric trimmed similarity ICP from ``init``.

    Pairs are (source query -> nearest target sample) and (nearest source
    sample <- target query); the reverse queries are made in source
    coordinates through the inverse similarity, so both trees stay fixed.
    The fraction ``s.trim`` of the closest pairs of each direction is kept.

    Returns
    -------
    sim : Similarity
    iterations : int
    """
    S, T, trim = smp.S, smp.T, s.trim
    sim = init
    prev = np.inf
    it = 0
    for it in range(1, s.max_iterations + 1):
        A1 = S[smp.q_S]
        Y1 = sim.apply(A1)
        d1, j1 = smp.tree_T.query(Y1, workers=_workers(len(Y1)))
        B1 = T[j1]
        Tq = T[smp.q_T]
        Tinv = ((Tq - sim.translation) @ sim.rotation) / sim.scale
        d2, j2 = smp.tree_S.query(Tinv, workers=_workers(len(Tinv)))
        d2 = d2 * sim.scale
        A2 = S[j2]
        keep1 = d1 <= np.quantile(d1, trim)
        keep2 = d2 <= np.quantile(d2, trim)
        A = np.concatenate([A1[keep1], A2[keep2]])
        B = np.concatenate([B1[keep1], Tq[keep2]])
        err = 0.5 * (d1[keep1].mean() + d2[keep2].mean())
        try:
            sim = fit_similarity(A, B, scale=s.scale)
        except ValueError:
            break
        if np.isfinite(prev) and prev - err <= s.tolerance * prev:
            break
        prev = err
    return sim, it


def _initial_hypotheses(smp: _Samples, s: PrealignSettings) -> list[tuple[str, Similarity]]:
    """Labelled initial similarities: the input orientation ('identity', centred and scaled), and with ``'pca'`` the principal-axis frames."""
    cs, rs, Es, sds = _principal_frame(smp.S)
    ct, rt, Et, sdt = _principal_frame(smp.T)
    s0 = rt / rs if s.scale else 1.0
    maps = [("identity", np.eye(3))]
    if s.orientation == "pca":
        for perm, signs, Q in _axis_maps(sds, sdt, s.axis_tolerance):
            label = "perm=%s signs=%s" % ("".join(map(str, perm)), "".join("+" if x > 0 else "-" for x in signs))
            maps.append((label, Et @ Q @ Es.T))
    return [(label, Similarity(R0, s0, ct - s0 * (R0 @ cs))) for label, R0 in maps]


def _best_hypothesis(refined: list, tie_tolerance: float):
    """The ``(residual, label, sim, iterations)`` kept among ``refined``: among those within ``tie_tolerance`` of the lowest residual, the smallest rotation.

    Symmetric shapes give several equally good hypotheses; the one closest
    to the input's own orientation wins.
    """
    best = None
    for h in refined:
        if best is None or h[0] < best[0]:
            best = h
    ties = [h for h in refined if h[0] <= best[0] * (1.0 + tie_tolerance)]
    return min(ties, key=lambda h: (_rotation_angle(h[2].rotation), h[0]))


def _acceptance(refined: list, best, s: PrealignSettings) -> tuple[float, str]:
    """Relative residual of the winner (over the worst hypothesis's) and the test that accepts it.

    Raises
    ------
    RuntimeError
        Neither ``max_residual`` nor ``max_relative_residual`` accepts it;
        the message lists every hypothesis and the best one's
        ``target_transform:`` line.
    """
    r, label, sim, _ = best
    worst = max(h[0] for h in refined)
    relative = r / worst if len(refined) > 1 and worst > 0 else float("nan")
    if r <= s.max_residual:
        return relative, "max_residual"
    if relative <= s.max_relative_residual:
        log.info("prealign: residual %.3g above max_residual, accepted at %.2f of the worst hypothesis's", r, relative)
        return relative, "max_relative_residual"
    listing = "; ".join(
        f"{h[1]}: {_rotation_text(h[2].rotation)}, scale {h[2].scale:.4g}, residual {h[0]:.3g}"
        for h in sorted(refined, key=lambda h: h[0])
    )
    raise RuntimeError(
        f"rigid pre-alignment failed: the best of {len(refined)} hypotheses ({label}) leaves a "
        f"residual of {r:.3g} of the target diagonal (> max_residual={s.max_residual}), "
        f"{relative:.2f} of the worst one's (> max_relative_residual={s.max_relative_residual}); the "
        f"shapes do not overlap in any tried alignment, or overlap alike in all. Hypotheses: {listing}. "
        f"If the best one is right, add to the target's config entry: {target_transform_line(sim)} "
        "(or pass transform=, the 4x4 source->target similarity)"
    )


def prealign(V_src, V_tgt, *, F_src=None, F_tgt=None, transform=None, settings: PrealignSettings | None = None) -> PrealignResult:
    """Coarse similarity alignment of a source shape onto a target shape.

    Parameters
    ----------
    V_src : (n, 3) array_like
        Source vertices (or points).
    V_tgt : (m, 3) array_like
        Target vertices (or points).
    F_src, F_tgt : (f, 3) int array_like, optional
        Faces; when given, shapes are represented by area-uniform surface
        samples (robust to uneven vertex density), otherwise by their points.
    transform : (4, 4) array_like, optional
        A known similarity source -> target. It is validated and returned
        (``hypothesis='given'``), ICP-refined first with ``settings.refine``.
    settings : PrealignSettings, optional
        The options (hypotheses, ICP, acceptance); default
        ``PrealignSettings()``.

    Returns
    -------
    PrealignResult

    Raises
    ------
    ValueError
        On malformed input, settings out of range or an invalid ``transform``.
    RuntimeError
        When the winner passes neither ``max_residual`` nor
        ``max_relative_residual``: the shapes do not overlap after any tried
        alignment, or overlap equally badly in all of them (unrelated shapes,
        or a pose too different for a rigid fit). The message lists every
        hypothesis (rotation, residual) and the ``target_transform:`` line
        of the best one; pass ``transform`` explicitly.

    Examples
    --------
    >>> rng = np.random.default_rng(7)
    >>> X = rng.normal(size=(500, 3)) * [3.0, 2.0, 1.0]
    >>> c, s = np.cos(0.5), np.sin(0.5)
    >>> R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    >>> res = prealign(X, 0.01 * X @ R.T + 5.0)
    >>> bool(np.allclose(res.similarity.scale, 0.01, rtol=1e-3))
    True
    """
    s = PrealignSettings() if settings is None else settings
    Vs = _as_points(V_src, "V_src", 4)
    Vt = _as_points(V_tgt, "V_tgt", 4)
    s.check()
    if not bbox_diagonal(Vt) > 0:
        raise ValueError("V_tgt: all target points coincide; the target has no extent")
    if not bbox_diagonal(Vs) > 0:
        raise ValueError("V_src: all source points coincide; the source has no extent")
    smp = _Samples.draw(Vs, Vt, F_src, F_tgt, s)
    if transform is not None:
        sim = similarity_from_matrix(transform)
        it = 0
        if s.refine:
            sim, it = _icp(smp, sim, s)
        r = smp.residual(sim, s.trim)
        log.info("prealign: given transform, residual %.4g of the target diagonal", r)
        return PrealignResult(sim.matrix, sim, "given", r, {"given": r}, it)
    refined = []
    for label, init in _initial_hypotheses(smp, s):
        sim, it = _icp(smp, init, s)
        r = smp.residual(sim, s.trim)
        log.debug("prealign: hypothesis %s -> residual %.4g (%d ICP iterations)", label, r, it)
        refined.append((r, label, sim, it))
    residuals = {label: r for r, label, _, _ in refined}
    best = _best_hypothesis(refined, s.tie_tolerance)
    r, label, sim, it = best
    log.info(
        "prealign: %d hypotheses, best %s residual %.4g of the target diagonal (scale %.4g); all: %s",
        len(residuals), label, r, sim.scale,
        ", ".join(f"{k}: {v:.3g}" for k, v in sorted(residuals.items(), key=lambda kv: kv[1])),
    )
    relative, accepted_by = _acceptance(refined, best, s)
    return PrealignResult(sim.matrix, sim, label, r, residuals, it, relative, accepted_by)
