"""Why a registration found no correspondence: inverted normals, a scale mismatch, or no overlap.

The registration of the source reference mesh onto the target (Süßmuth et
al. 2010, Sec. 3) prunes every correspondence whose distance or normal
disagrees too much. When it prunes all of them, the cause is usually one of
three input mistakes that call for different fixes:

* **inverted target normals**: the target's faces are wound the other way,
  so its signed distance ``f`` is negative outside. Test: ``f`` at points
  just outside the target's extreme points (positive for outward normals),
  and the angle between the source normals and ``grad f`` where the two
  surfaces meet;
* **a scale mismatch**: the target is in other units (millimetres against
  metres) and the transform gives none. Test: the ratio of the RMS radii of
  the two shapes about their centroids;
* **no overlap**: right scale, but placed elsewhere. Test: the distance
  between the centroids against the shapes' size, and the share of source
  vertices within a few target spacings of a target point.

:func:`diagnose_pruning` runs the three tests and returns one verdict with a
message that names the fix.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..geometry.mesh import bbox_diagonal
from ..geometry.pointcloud import as_points

__all__ = ["Diagnosis", "diagnose_pruning"]

_SCALE_TOLERANCE = 2.0  # RMS radius ratios beyond [1/2, 2] are a scale mismatch
_NEAR_SPACINGS = 3.0  # a source vertex this many target spacings from a target point overlaps


class Diagnosis(NamedTuple):
    """Verdict of :func:`diagnose_pruning`.

    Attributes
    ----------
    kind : {'inverted_normals', 'scale', 'no_overlap', 'unknown'}
    message : str
        One line naming the cause and the fix.
    scale_ratio : float
        RMS radius of the target points over that of the source vertices.
    offset : float
        Distance between the centroids in source bounding-box diagonals.
    overlap : float
        Share of source vertices within 3 target spacings of a target point.
    outside_sign : float
        Share of six probe points just outside the target's extreme points
        along each axis where ``f`` is negative (1 for inverted normals, 0
        for outward ones).
    normal_agreement : float
        Median cosine between the source normals and ``grad f`` at the
        overlapping source vertices (NaN without overlap).
    """

    kind: str
    message: str
    scale_ratio: float
    offset: float
    overlap: float
    outside_sign: float
    normal_agreement: float


def _rms_radius(P: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum((P - P.mean(axis=0)) ** 2, axis=1))))


def _outside_probes(P: np.ndarray, step: float) -> np.ndarray:
    """Six points just outside the extreme points of ``P`` along each axis, (6, 3).

    The extreme point along ``+e`` lies on the convex hull with outward
    direction ``+e``, so ``f`` at ``p + step e`` is positive for outward
    normals, within the band where ``f`` is a signed distance.
    """
    out = []
    for ax in range(3):
        for sign in (-1.0, 1.0):
            p = P[np.argmax(sign * P[:, ax])].copy()
            p[ax] += sign * step
            out.append(p)
    return np.array(out)


def diagnose_pruning(V, N, target) -> Diagnosis:
    """Tell why every correspondence between a source mesh and a target was pruned.

    Parameters
    ----------
    V : (n, 3) array_like
        Source vertices, already in the target's coordinates (after the
        initial transform).
    N : (n, 3) array_like
        Their outward unit normals.
    target : HRBF-like
        The target's signed distance: an object with ``evaluate(X) ->
        (value, gradient)``, ``points`` (p, 3) and ``spacing`` (e.g.
        :class:`transplant.implicit.hrbf.HRBF`).

    Returns
    -------
    Diagnosis
        ``kind`` is the first cause found in the order scale, no overlap,
        inverted normals; ``'unknown'`` when none applies (then the pruning
        thresholds are the suspects).

    Raises
    ------
    ValueError
        Malformed ``V``/``N`` or a target without points.

    Examples
    --------
    >>> from transplant.implicit.hrbf import HRBF
    >>> rng = np.random.default_rng(7)
    >>> P = rng.normal(size=(2000, 3)); P /= np.linalg.norm(P, axis=1)[:, None]
    >>> diagnose_pruning(1000 * P, P, HRBF.fit(P, P)).kind
    'scale'
    """
    V = as_points(V, "source vertices")
    N = as_points(N, "source normals")
    if N.shape != V.shape:
        raise ValueError(f"source normals {N.shape} must have the shape of the vertices {V.shape}")
    T = as_points(getattr(target, "points", np.zeros((0, 3))), "target points")
    diag_s = bbox_diagonal(V)
    r_s, r_t = _rms_radius(V), _rms_radius(T)
    ratio = r_t / max(r_s, 1e-300)
    offset = float(np.linalg.norm(V.mean(axis=0) - T.mean(axis=0))) / max(diag_s, 1e-300)

    from scipy.spatial import cKDTree

    d, _ = cKDTree(T).query(V, workers=-1)
    near = d <= _NEAR_SPACINGS * float(target.spacing)
    overlap = float(near.mean())
    f_out = np.asarray(target.evaluate(_outside_probes(T, _NEAR_SPACINGS * float(target.spacing)))[0])
    outside_sign = float(np.mean(f_out < 0))
    agreement = np.nan
    if near.any():
        g = np.asarray(target.evaluate(V[near])[1])
        g = g / np.maximum(np.linalg.norm(g, axis=1, keepdims=True), 1e-300)
        n = N[near] / np.maximum(np.linalg.norm(N[near], axis=1, keepdims=True), 1e-300)
        agreement = float(np.median(np.einsum("ij,ij->i", g, n)))

    stats = dict(scale_ratio=ratio, offset=offset, overlap=overlap, outside_sign=outside_sign, normal_agreement=agreement)
    if not 1.0 / _SCALE_TOLERANCE <= ratio <= _SCALE_TOLERANCE:
        return Diagnosis(
            "scale",
            f"scale mismatch: the target is {ratio:.3g} times the size of the source (RMS radii "
            f"{r_t:.4g} and {r_s:.4g}); it is probably in other units: give the target's transform a "
            f"scale of about {1.0 / ratio:.3g}",
            **stats,
        )
    if overlap < 0.05:
        return Diagnosis(
            "no_overlap",
            f"no overlap: only {100 * overlap:.1f}% of the source vertices lie within "
            f"{_NEAR_SPACINGS:g} target spacings of the target, whose centroid is {offset:.3g} source "
            "diagonals away; give the target's transform the translation (and rotation) that places it "
            "on the source",
            **stats,
        )
    if outside_sign > 0.5 or (np.isfinite(agreement) and agreement < -0.5):
        return Diagnosis(
            "inverted_normals",
            f"inverted normals: the target's signed distance is negative at {100 * outside_sign:.0f}% of "
            f"the probes outside it and its gradient opposes the source normals (median cosine "
            f"{agreement:.2f}); flip the target's faces (trimesh invert, or pymeshlab "
            "meshing_invert_face_orientation) or fix the source's orientation",
            **stats,
        )
    return Diagnosis(
        "unknown",
        f"the shapes overlap ({100 * overlap:.0f}% of the source within {_NEAR_SPACINGS:g} target spacings), "
        f"with matching scale (ratio {ratio:.2f}) and orientation (median cosine {agreement:.2f}); the "
        "pruning thresholds may be too strict for how far apart the shapes are",
        **stats,
    )
