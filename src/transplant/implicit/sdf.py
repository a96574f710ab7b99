"""What the solvers need of an implicit surface: adapters, projection, pruning tests.

The tracker (Sec. 2) and the deformation-graph stage (Sec. 3) of Süßmuth,
Zollhöfer & Greiner (2010) see a frame's or a target's surface only through a
signed distance object with the interface of :class:`transplant.implicit.hrbf.HRBF`:
``evaluate(X) -> (f, grad)``, ``nearest_point_distance(X)``, ``spacing`` and
(for the scan-to-mesh and target-to-source terms) ``points``. This module
holds

* :class:`SignedDistance`, that interface;
* :class:`NormalisedSDF`, a distance seen in coordinates ``(x - c) / D``, so
  that solver weights have the same meaning in any unit;
* :class:`SmoothedSDF`, the coarse part of a hierarchical distance (its finest
  levels left out);
* :func:`project_to_zero_set`, Newton steps onto ``f = 0``;
* :func:`prune_masks`, the correspondence tests of Sec. 2 (hole and angle);
  :func:`hole_mask`, the hole test alone;
* :func:`inside_out_share`, the check that a fitted distance is positive
  outside its points.

References
----------
Süßmuth, Zollhöfer & Greiner 2010, "Animation Transplantation", CAVW 21,
Sec. 2 (pruning) and Sec. 3.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

__all__ = [
    "SignedDistance",
    "NormalisedSDF",
    "SmoothedSDF",
    "project_to_zero_set",
    "prune_masks",
    "hole_mask",
    "inside_out_share",
]


class SignedDistance(Protocol):
    """What the solvers need from an implicit surface (e.g. :class:`transplant.implicit.hrbf.HRBF`)."""

    spacing: float
    points: np.ndarray  # (k, 3) the points the distance was fitted to (scan-to-mesh terms only)

    def evaluate(self, X: np.ndarray):  # -> (f (m,), grad (m, 3))
        ...

    def nearest_point_distance(self, X: np.ndarray) -> np.ndarray:  # (m,)
        ...


class NormalisedSDF:
    """A signed distance seen in normalised coordinates ``(x - c) / D``.

    Values and nearest-point distances are divided by ``D``; gradients are
    unchanged. ``points`` (when the wrapped object has them) and ``spacing``
    are given in the normalised coordinates. ``max_level`` is passed through
    to a hierarchical distance. With ``frame``, a similarity ``x -> s R x + t``
    (:class:`transplant.geometry.rigid.Similarity`), the wrapped distance is defined
    in ``frame(x)`` instead: values are divided by ``s D`` and gradients
    turned by ``R^T``, so it is seen exactly as if it had been fitted in
    ``x`` (the registration's view of a target in other units or placement).

    Parameters
    ----------
    sdf : SignedDistance
        Defined in the original coordinates.
    centre : (3,) float64
    diag : float
        ``D > 0``.
    frame : Similarity, optional
        Maps the coordinates ``x`` into the wrapped distance's.

    Examples
    --------
    >>> class Plane:  # f(x) = x_z
    ...     spacing = 0.5
    ...     def evaluate(self, X):
    ...         return X[:, 2].copy(), np.tile([0.0, 0.0, 1.0], (len(X), 1))
    ...     def nearest_point_distance(self, X):
    ...         return np.abs(X[:, 2])
    >>> s = NormalisedSDF(Plane(), np.array([0.0, 0.0, 1.0]), 2.0)
    >>> float(s.evaluate(np.array([[0.0, 0.0, 0.0]]))[0][0]), s.spacing
    (0.5, 0.25)
    """

    def __init__(self, sdf, centre: np.ndarray, diag: float, frame=None):
        if not (np.isfinite(diag) and diag > 0):
            raise ValueError(f"the normalising diagonal must be a positive number, got {diag}")
        self.sdf = sdf
        self.centre = np.asarray(centre, dtype=np.float64)
        self.diag = float(diag)
        self.frame = frame
        scale = 1.0 if frame is None else float(frame.scale)
        self._unit = scale * self.diag
        self.spacing = float(sdf.spacing) / self._unit
        P = getattr(sdf, "points", None)
        if P is not None:
            P = np.asarray(P, dtype=np.float64)
            if frame is not None:
                P = ((P - frame.translation) @ frame.rotation) / scale
            self.points = (P - self.centre) / self.diag

    @property
    def levels(self):
        """The wrapped distance's levels (empty when it is not hierarchical)."""
        return getattr(self.sdf, "levels", ())

    def _outer(self, X) -> np.ndarray:
        Xt = np.asarray(X) * self.diag + self.centre
        return Xt if self.frame is None else self.frame.apply(Xt)

    def evaluate(self, X, max_level=None):
        Xt = self._outer(X)
        f, g = self.sdf.evaluate(Xt) if max_level is None else self.sdf.evaluate(Xt, max_level=max_level)
        g = np.asarray(g, dtype=np.float64)
        if self.frame is not None:
            g = g @ self.frame.rotation
        return np.asarray(f, dtype=np.float64) / self._unit, g

    def value(self, X, max_level=None):
        return self.evaluate(X, max_level)[0]

    def gradient(self, X, max_level=None):
        return self.evaluate(X, max_level)[1]

    def nearest_point_distance(self, X):
        return np.asarray(self.sdf.nearest_point_distance(self._outer(X))) / self._unit


class SmoothedSDF:
    """The coarse part of a hierarchical distance: ``sdf.evaluate(X, max_level=max_level)``.

    Wraps an HRBF (or a :class:`NormalisedSDF` of one) so that a coarse stage
    sees the surface without its finest levels, i.e. without the small-scale
    detail they carry (``max_level=None``: all levels). ``points`` and
    ``nearest_point_distance`` are the wrapped object's; ``spacing``, the unit
    of the hole test, may be overridden.
    """

    def __init__(self, sdf, max_level: int | None, spacing: float | None = None):
        self.sdf = sdf
        self.max_level = None if max_level is None else int(max_level)
        self.points = getattr(sdf, "points", None)
        self.spacing = sdf.spacing if spacing is None else float(spacing)

    def evaluate(self, X):
        if self.max_level is None:
            return self.sdf.evaluate(X)
        return self.sdf.evaluate(X, max_level=self.max_level)

    def value(self, X):
        return self.evaluate(X)[0]

    def gradient(self, X):
        return self.evaluate(X)[1]

    def nearest_point_distance(self, X):
        return self.sdf.nearest_point_distance(X)


def project_to_zero_set(evaluate, X: np.ndarray, steps: int) -> np.ndarray:
    """``steps`` Newton steps ``x <- x - f g / |g|^2`` of points ``X`` (m, 3) onto ``f = 0``.

    ``evaluate(X) -> (f (m,), g (m, 3))``; points where ``g`` vanishes stay.

    Examples
    --------
    >>> sphere = lambda X: (np.linalg.norm(X, axis=1) - 1.0, X / np.linalg.norm(X, axis=1)[:, None])
    >>> P = project_to_zero_set(sphere, np.array([[3.0, 0.0, 0.0]]), 1)
    >>> P.tolist()
    [[1.0, 0.0, 0.0]]
    """
    P = np.array(X, dtype=np.float64)
    for _ in range(int(steps)):
        f, g = evaluate(P)
        g = np.asarray(g, dtype=np.float64)
        g2 = np.einsum("ij,ij->i", g, g)
        ok = g2 > 1e-24
        P = P - np.where(ok, np.asarray(f, dtype=np.float64) / np.where(ok, g2, 1.0), 0.0)[:, None] * g
    return P


def hole_mask(sdf, pc: np.ndarray, prune_distance: float) -> np.ndarray:
    """The hole test of paper Sec. 2: pseudo-correspondences ``pc`` (m, 3) farther than ``prune_distance`` ``sdf.spacing`` from every scan point, (m,) bool."""
    return np.asarray(sdf.nearest_point_distance(pc)).reshape(-1) > prune_distance * float(sdf.spacing)


def prune_masks(sdf, pc: np.ndarray, VN: np.ndarray, N: np.ndarray, prune_distance: float, cos_max: float):
    """The correspondence tests of paper Sec. 2, shared by tracking and registration.

    Parameters
    ----------
    sdf : SignedDistance
        Provides ``nearest_point_distance`` and ``spacing``.
    pc : (m, 3) float64
        Pseudo-correspondences ``v - f n``.
    VN : (m, 3) float64
        Unit vertex normals of the deformed mesh.
    N : (m, 3) float64
        Unit gradients of the distance.
    prune_distance : float
        Hole test: ``pc`` farther than this many ``sdf.spacing`` from every point.
    cos_max : float
        Cosine of the largest allowed angle between ``VN`` and ``N``.

    Returns
    -------
    far : (m,) bool
        Fails the hole test.
    turned : (m,) bool
        Passes the hole test but fails the angle test.
    """
    far = hole_mask(sdf, pc, prune_distance)
    turned = ~far & (np.einsum("ij,ij->i", VN, N) < cos_max)
    return far, turned


def inside_out_share(sdf, probe_spacings: float = 3.0) -> float:
    """Share of points known to be outside at which ``sdf`` is negative, in [0, 1].

    The probes are the convex hull's vertices of ``sdf.points`` moved
    ``probe_spacings * sdf.spacing`` outward
    (:func:`transplant.geometry.pointcloud.outside_probes`): outside every surface
    the points sample. A distance fitted with outward normals is positive
    at nearly all of them (a few probes over holes of an open scan may
    not be); above one half, the distance is inside out (its normals
    pointed into the body) and must be flipped. A flat cloud, whose hull
    has no outside, gives 0.

    Parameters
    ----------
    sdf : SignedDistance
        With ``points`` and ``spacing`` (e.g. :class:`transplant.implicit.hrbf.HRBF`).
    probe_spacings : float
        Probe offset in point spacings (> 0).

    Returns
    -------
    float

    Examples
    --------
    >>> from transplant.implicit.hrbf import HRBF
    >>> rng = np.random.default_rng(1)
    >>> P = rng.normal(size=(1500, 3)); P /= np.linalg.norm(P, axis=1)[:, None]
    >>> f = HRBF.fit(P, P)
    >>> inside_out_share(f), inside_out_share(f.flipped())
    (0.0, 1.0)
    """
    from ..geometry.pointcloud import outside_probes

    probes = outside_probes(sdf.points, probe_spacings * float(sdf.spacing))
    if probes.shape[0] == 0:
        return 0.0
    f = np.asarray(sdf.evaluate(probes)[0], dtype=np.float64)
    return float(np.mean(f < 0))
