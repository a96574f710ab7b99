"""Procedural test data with ground truth: an animated source creature and a target.

The creature is a closed genus-0 surface of revolution around a centreline,
parameterised by ``s`` in [0, 1] (normalised meridian arc length from the pole
at ``s = 0`` to the pole at ``s = 1``) and ``theta`` in [0, 2 pi) around the
axis. Its shape is a strictly convex *base* surface (the meridian's tangent
angle ``psi(s) = (pi / 2) (1 + (1 - e) x + e x^5)``, ``x = 2 s - 1``, strictly
increasing for elongation ``e`` in [0, 1): a sphere at ``e = 0``, a capsule
about 3 times longer than wide at ``e = 0.9``; scaled to meridian length
``M``), narrowed by a neck and displaced along its normal by small-scale
detail whose preservation can be checked by eye: wrinkle rings along ``s``
and ridges in ``theta`` (the source's 8% and 4% of the radius; the rings
reach onto the end caps) and a few round warts and dimples at seeded
positions. Source and target are of one kind, like two faces: they share
the warts (same ``(s, theta)``, sizes relative to each one's radius) and
differ in proportions and in the frequencies, phases and height (3.5%) of
their rings and ridges. The warts leave the creature without any
rotational or end-to-end symmetry, and the
detail makes motion along the surface visible in the geometry: a vertex
that slides by a fraction of a wrinkle's wavelength lands on a differently
shaped patch.

Triangulation. Vertices are placed on the base surface at area-uniform
spiral positions (a Fibonacci spiral generalised to surfaces of revolution:
the ``k``-th of ``N`` points at cumulative area ``(k + 1/2) / N`` and azimuth
``k`` times the golden angle), mapped conformally to the unit sphere and
triangulated there by their convex hull (spherical Delaunay): a closed,
manifold, well-shaped triangulation with no pole slivers. The
same connectivity is then carried by the detailed shape and by every frame.
The target uses its own spiral (another count and azimuth offset), so its
triangulation is not a refinement of the source's.

Motion. Defined in the parameter domain, so it applies to any creature: the
centreline bends (total bend angle up to ``bend`` radians, in a slowly
turning plane, plus an S-shaped wave), a radius bulge travels along ``s``, a
Gaussian "expression" bump rises and falls at ``(s0, theta0)``, and a global
rigid motion (rotation about the origin and a translation) is applied last.
The cross-sections can also twist about the centreline (``Motion.twist``);
the demo leaves it at zero, because a twist of a nearly round body moves
the surface along itself, which no scan shows. Frame ``0`` is the rest
pose. The target's ground-truth animation is the same motion applied to the
target shape; as in the paper (Sec. 4) the rigid part is transferred
unchanged.

References
----------
Süßmuth, Zollhöfer & Greiner 2010, "Animation Transplantation", CAVW 21:
Sec. 2 (input: range scans of a deforming object), Sec. 3 (registration of
one frame to a target in the same pose), Sec. 4 (transfer; the rigid part of
the source motion positions the target).
"""

from __future__ import annotations

import functools
import json
import os
from dataclasses import asdict, dataclass, field
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from ..geometry.mesh import barycentric
from ..settings import DemoSettings, takes_settings

__all__ = [
    "CreatureShape",
    "Motion",
    "RestSample",
    "rest_sample",
    "barycentric",
    "DemoData",
    "make_demo",
    "write_demo",
    "write_demo_dataset",
    "write_demo_target",
    "creature_mesh",
    "spiral_param",
    "frame_names",
]

_GOLDEN_ANGLE = np.pi * (3.0 - np.sqrt(5.0))
# 8-point Gauss-Legendre rule on [0, 1], applied per grid cell.
_GL_X, _GL_W = np.polynomial.legendre.leggauss(8)
_GL_X = 0.5 * (_GL_X + 1.0)
_GL_W = 0.5 * _GL_W


def _antiderivative(f, grid: np.ndarray, anchor: int):
    """Tabulate ``G(x) = int_{grid[anchor]}^x f(u) du`` of a smooth ``f`` (vector-valued).

    Each cell is integrated with the Gauss rule; ``f`` maps abscissae (n, q)
    to values (n, q, k). Returns the node values ``G`` (g, k) and the
    derivatives ``f(grid)`` (g, k), the data of a cubic Hermite interpolant
    (:func:`_hermite`) whose error is O(h^4).
    """
    h = np.diff(grid)
    u = grid[:-1, None] + h[:, None] * _GL_X[None, :]
    cells = h[:, None] * np.einsum("nqk,q->nk", f(u), _GL_W)
    G = np.concatenate([np.zeros((1, cells.shape[1])), np.cumsum(cells, axis=0)])
    return G - G[anchor], f(grid[:, None])[:, 0, :]


def _hermite(grid: np.ndarray, G: np.ndarray, dG: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Cubic Hermite interpolation (n, k) of node values ``G`` and slopes ``dG`` at ``x`` (n,)."""
    i = np.clip(np.searchsorted(grid, x) - 1, 0, len(grid) - 2)
    h = grid[i + 1] - grid[i]
    t = ((x - grid[i]) / h)[:, None]
    t2, t3 = t * t, t * t * t
    h00, h10, h01, h11 = 2 * t3 - 3 * t2 + 1, t3 - 2 * t2 + t, -2 * t3 + 3 * t2, t3 - t2
    hh = h[:, None]
    return h00 * G[i] + h10 * hh * dG[i] + h01 * G[i + 1] + h11 * hh * dG[i + 1]


_S_GRID = np.linspace(0.0, 1.0, 1025)
_XI_GRID = np.linspace(-1.0, 1.0, 257)


def _meridian_angle(s: np.ndarray, e: float) -> np.ndarray:
    """Tangent angle ``psi(s) = (pi / 2) (1 + (1 - e) x + e x^5)``, ``x = 2 s - 1``."""
    x = 2.0 * s - 1.0
    return 0.5 * np.pi * (1.0 + (1.0 - e) * x + e * x**5)


@functools.lru_cache(maxsize=16)
def _unit_profile_table(e: float):
    """Hermite table of the unit-length meridian ``(r, z) = int (cos psi, sin psi) ds``.

    Anchored at the middle so ``z(1/2) = 0``; ``r`` is shifted so ``r(0) = 0``
    (the meridian is symmetric, ``psi(1 - s) = pi - psi(s)``, so ``r(1) = 0``).
    """

    def f(u):
        p = _meridian_angle(u, e)
        return np.stack([np.cos(p), np.sin(p)], axis=-1)

    G, dG = _antiderivative(f, _S_GRID, len(_S_GRID) // 2)
    G[:, 0] -= G[0, 0]
    G.flags.writeable = False
    dG.flags.writeable = False
    return G, dG


@dataclass(frozen=True)
class CreatureShape:
    """A creature of the demo family: a detailed surface of revolution.

    Attributes
    ----------
    meridian_length : float
        Length ``M`` of the meridian curve from pole to pole.
    elongation : float
        ``e`` in [0, 1): 0 is a sphere, values near 1 a long capsule (the
        meridian's tangent angle is ``(pi / 2) (1 + (1 - e) x + e x^5)``,
        ``x = 2 s - 1``).
    neck_depth, neck_s, neck_width : float
        Gaussian narrowing of the radius, relative depth at ``s = neck_s``.
    wrinkle_amp, wrinkle_freq, wrinkle_phase : float
        Rings along ``s``: height ``amp sin(2 pi freq s + phase)`` (in units
        of :attr:`radius` ``R``), faded out only within a few percent of
        ``s`` from the poles.
    ridge_amp, ridge_count, ridge_phase : float / int / float
        Ridges around the axis: height ``amp (r / R)^2 cos(count theta + phase)``
        (``r`` the base radius; the factor makes them vanish smoothly at the
        poles).
    warts : tuple of (s, theta, height, width) tuples
        Localised round bumps (``height > 0``) or dimples (``< 0``) of
        height ``height exp(-|p - p_k|^2 / (width R)^2)``, ``p`` and ``p_k``
        base-surface points (``p_k`` at ``(s, theta)``); smooth everywhere,
        also on the end caps. They break the rotational and the end-to-end
        symmetry of the creature.

    Notes
    -----
    The neck scales the base surface's distance to the axis; the detail
    (rings, ridges, warts) then displaces it along the base surface's unit
    normal by ``R`` times the summed heights.
    """

    meridian_length: float = 3.6
    elongation: float = 0.9
    neck_depth: float = 0.18
    neck_s: float = 0.3
    neck_width: float = 0.06
    wrinkle_amp: float = 0.08
    wrinkle_freq: float = 12.0
    wrinkle_phase: float = 0.0
    ridge_amp: float = 0.08
    ridge_count: int = 5
    ridge_phase: float = 0.0
    warts: tuple = ()

    def __post_init__(self):
        if not (0.0 <= self.elongation < 1.0):
            raise ValueError(f"elongation={self.elongation} must be in [0, 1) so the base surface stays convex")
        if not self.meridian_length > 0:
            raise ValueError(f"meridian_length={self.meridian_length} must be positive")
        if not (0.0 <= self.neck_depth < 0.9):
            raise ValueError(f"neck_depth={self.neck_depth} must be in [0, 0.9) to keep the radius positive")
        for w in self.warts:
            if len(w) != 4 or not (0.0 <= w[0] <= 1.0) or not w[3] > 0 or not abs(w[2]) < 0.5:
                raise ValueError(
                    f"wart {w} must be (s, theta, height, width) with s in [0, 1], |height| < 0.5 and width > 0"
                )

    # --- base (convex) surface -------------------------------------------
    def _psi(self, s: np.ndarray) -> np.ndarray:
        return _meridian_angle(s, self.elongation)

    def base_profile(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Radius and axial coordinate of the convex base meridian.

        Parameters
        ----------
        s : (n,) float64
            Normalised arc length in [0, 1].

        Returns
        -------
        r : (n,) float64
            Distance to the axis (0 at both poles).
        z : (n,) float64
            Axial coordinate, centred so that ``z(0.5) = 0``.
        """
        s = np.asarray(s, dtype=np.float64)
        rz = self.meridian_length * _hermite(_S_GRID, *self._profile_table(), s)
        return np.maximum(rz[:, 0], 0.0), rz[:, 1]

    def _profile_table(self):
        return _unit_profile_table(float(self.elongation))

    @property
    def radius(self) -> float:
        """Largest base radius ``r(1/2)``."""
        return float(self.base_profile(np.array([0.5]))[0][0])

    @property
    def half_length(self) -> float:
        """Half the pole-to-pole length of the base surface."""
        return float(self.base_profile(np.array([1.0]))[1][0])

    def base_points(self, param: np.ndarray) -> np.ndarray:
        """Points (n, 3) of the convex base surface at ``param`` (n, 2) = (s, theta)."""
        r, z = self.base_profile(param[:, 0])
        th = param[:, 1]
        return np.column_stack([r * np.cos(th), r * np.sin(th), z])

    def conformal_latitude(self, s: np.ndarray) -> np.ndarray:
        """Isothermal (Mercator-like) coordinate ``w(s) = int_{1/2}^s M / r(u) du`` (n,).

        ``(w, theta)`` are conformal coordinates of the base surface of
        revolution; ``w`` diverges logarithmically at the poles. The
        ``1/u`` and ``1/(1 - u)`` singularities are integrated analytically,
        the smooth remainder numerically.
        """
        s = np.asarray(s, dtype=np.float64)
        # The regular part is tabulated on a fine grid (it is smooth and
        # bounded) and integrated by the trapezoidal rule from s = 1/2.
        g = np.linspace(0.0, 1.0, 4097)[1:-1]
        r = self.base_profile(g)[0]
        regular = self.meridian_length / r - 1.0 / g - 1.0 / (1.0 - g)
        cum = np.concatenate([[0.0], np.cumsum(0.5 * (regular[1:] + regular[:-1]) * np.diff(g))])
        cum -= cum[len(g) // 2]  # g[len(g) // 2] == 0.5
        return np.interp(s, g, cum) + np.log(s / 0.5) - np.log((1.0 - s) / 0.5)

    def sphere_points(self, param: np.ndarray) -> np.ndarray:
        """Conformal image (n, 3) of ``param`` on the unit sphere (the pole ``s = 0`` at ``-e_z``)."""
        w = self.conformal_latitude(param[:, 0])
        polar = 2.0 * np.arctan(np.exp(w))  # inverse Mercator
        th = param[:, 1]
        return np.column_stack([np.sin(polar) * np.cos(th), np.sin(polar) * np.sin(th), -np.cos(polar)])

    # --- detailed shape ---------------------------------------------------
    def neck_factor(self, s: np.ndarray) -> np.ndarray:
        """Relative distance to the axis (n,) of the necked surface over the base, at ``s`` (n,)."""
        return 1.0 - self.neck_depth * np.exp(-(((np.asarray(s) - self.neck_s) / self.neck_width) ** 2))

    def base_normals(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Radial and axial components (n,), (n,) of the base meridian's outward unit normal."""
        p = self._psi(np.asarray(s, dtype=np.float64))
        return np.sin(p), -np.cos(p)

    def detail_height(self, param: np.ndarray) -> np.ndarray:
        """Height (n,) of the detail along the base normal at ``param`` (n, 2), in units of :attr:`radius`."""
        param = np.asarray(param, dtype=np.float64)
        s, th = param[:, 0], param[:, 1]
        R = self.radius
        r = self.base_profile(s)[0]
        pole = 1.0 - np.exp(-((np.minimum(s, 1.0 - s) / 0.025) ** 2))
        h = pole * self.wrinkle_amp * np.sin(2.0 * np.pi * self.wrinkle_freq * s + self.wrinkle_phase)
        h = h + self.ridge_amp * (r / R) ** 2 * np.cos(self.ridge_count * th + self.ridge_phase)
        if self.warts:
            W = np.asarray(self.warts, dtype=np.float64)
            P, C = self.base_points(param), self.base_points(W[:, :2])
            d2 = (P * P).sum(axis=1)[:, None] - 2.0 * P @ C.T + (C * C).sum(axis=1)[None, :]
            h = h + np.exp(-np.maximum(d2, 0.0) / (W[None, :, 3] * R) ** 2) @ W[:, 2]
        return h

    def detailed_profile(self, param: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distance to the axis and axial coordinate (n,), (n,) of the detailed surface at ``param`` (n, 2)."""
        param = np.asarray(param, dtype=np.float64)
        r, z = self.base_profile(param[:, 0])
        nr, nz = self.base_normals(param[:, 0])
        h = self.radius * self.detail_height(param)
        return r * self.neck_factor(param[:, 0]) + h * nr, z + h * nz

    def cumulative_area(self, grid: np.ndarray) -> np.ndarray:
        """Base-surface area between the pole ``s = 0`` and each ``s`` of an increasing ``grid``.

        ``dA = 2 pi r(s) M ds``, integrated by the trapezoidal rule on
        ``grid`` (which must start at 0); used only to place sample points.
        """
        grid = np.asarray(grid, dtype=np.float64)
        r = self.base_profile(grid)[0]
        dA = 0.5 * (r[1:] + r[:-1]) * np.diff(grid)
        return 2.0 * np.pi * self.meridian_length * np.concatenate([[0.0], np.cumsum(dA)])


@dataclass(frozen=True)
class Motion:
    """A procedural, parameter-domain animation of a creature.

    Time ``tau`` runs from 0 (rest) to 1 over ``duration`` frames. All angles
    in radians; amplitudes relative to the creature's radius unless noted.

    Attributes
    ----------
    bend : float
        Peak total bend angle of the centreline (end to end).
    bend_plane, bend_plane_sweep : float
        Azimuth of the bending plane at ``tau = 0`` and its change over the sequence.
    wave : float
        Amplitude of an S-shaped (second-mode) bend, oscillating once.
    twist : float
        Peak end-to-end twist of the cross-sections (0 in the demo: a twist
        slides the surface of a nearly round body along itself).
    bulge, bulge_width, bulge_start, bulge_end : float
        A radius bulge of relative height ``bulge`` and width ``bulge_width`` in
        ``s`` that travels from ``bulge_start`` to ``bulge_end``.
    bump, bump_s, bump_theta, bump_width_s, bump_width_theta : float
        The "expression": a Gaussian radial bump of height ``bump`` times the
        local base radius, rising and falling twice over the sequence.
    rotation : float
        Global rotation angle reached at the end, about ``rotation_axis``
        through the origin.
    rotation_axis : (3,) tuple
    translation : (3,) tuple
        Global translation reached at the end, in absolute units.
    """

    bend: float = np.deg2rad(65.0)
    bend_plane: float = 0.0
    bend_plane_sweep: float = np.deg2rad(60.0)
    wave: float = np.deg2rad(15.0)
    twist: float = 0.0
    bulge: float = 0.15
    bulge_width: float = 0.12
    bulge_start: float = 0.35
    bulge_end: float = 0.85
    bump: float = 0.3
    bump_s: float = 0.16
    bump_theta: float = 0.5 * np.pi
    bump_width_s: float = 0.05
    bump_width_theta: float = 0.5
    rotation: float = np.deg2rad(20.0)
    rotation_axis: tuple = (0.2, 1.0, 0.3)
    translation: tuple = (0.25, -0.1, 0.15)

    def rigid(self, tau: float) -> tuple[np.ndarray, np.ndarray]:
        """Global rotation (3, 3) and translation (3,) at time ``tau``."""
        w = _smoothstep(tau)
        axis = np.asarray(self.rotation_axis, dtype=np.float64)
        axis = axis / np.linalg.norm(axis)
        angle = self.rotation * w
        K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
        R = np.eye(3) + np.sin(angle) * K + (1.0 - np.cos(angle)) * (K @ K)
        return R, w * np.asarray(self.translation, dtype=np.float64)

    def pose(self, shape: CreatureShape, param: np.ndarray, tau: float, *, rest: RestSample | None = None) -> np.ndarray:
        """Pose the creature ``shape`` at time ``tau``.

        Parameters
        ----------
        shape : CreatureShape
        param : (n, 2) float64
            ``(s, theta)`` of the points to pose (mesh vertices, or any
            surface points).
        tau : float
            Normalised time; 0 is the rest pose (reproduced exactly), 1 the
            end of the script. Values above 1 continue it.
        rest : RestSample, optional
            ``rest_sample(shape, param)``, to share the time-independent work
            between frames.

        Returns
        -------
        (n, 3) float64
        """
        if rest is None:
            rest = rest_sample(shape, param)
        s, th = rest.param[:, 0], rest.param[:, 1]
        # Cross-section radius: detail, travelling bulge, expression bump.
        sb = self.bulge_start + (self.bulge_end - self.bulge_start) * tau
        bulge = 1.0 + self.bulge * np.sin(np.pi * tau) * np.exp(-(((s - sb) / self.bulge_width) ** 2))
        dth = np.angle(np.exp(1j * (th - self.bump_theta)))
        bump = (self.bump * np.sin(2.0 * np.pi * tau) ** 2) * np.exp(
            -((s - self.bump_s) / self.bump_width_s) ** 2 - (dth / self.bump_width_theta) ** 2
        )
        rho = rest.rho * bulge + rest.r_base * bump
        # Twist grows linearly along the normalised axis xi in [-1, 1].
        xi = rest.z / rest.half_length
        th_t = th + 0.5 * self.twist * np.sin(np.pi * tau) * xi
        x, y = rho * np.cos(th_t), rho * np.sin(th_t)
        # Bending in the plane spanned by e_z and d = (cos b, sin b, 0).
        beta = self.bend_plane + self.bend_plane_sweep * tau
        d = np.array([np.cos(beta), np.sin(beta), 0.0])
        b = np.array([-np.sin(beta), np.cos(beta), 0.0])
        a_d = x * d[0] + y * d[1]
        a_b = x * b[0] + y * b[1]
        alpha = self.bend * np.sin(0.75 * np.pi * tau) ** 2
        alpha2 = self.wave * np.sin(2.0 * np.pi * tau)

        def phi(u):  # tangent angle of the centreline at normalised axis u
            return 0.5 * alpha * np.sin(0.5 * np.pi * u) + 0.5 * alpha2 * np.sin(np.pi * u)

        # Centreline C(xi) = H int_0^xi (sin phi d + cos phi e_z) du.
        cs, cc = _centreline(phi, xi)
        cs, cc = cs * rest.half_length, cc * rest.half_length
        p = phi(xi)
        # In-plane normal n = cos(phi) d - sin(phi) e_z carries the d-offset.
        P = (cs + a_d * np.cos(p))[:, None] * d[None, :] + a_b[:, None] * b[None, :]
        P[:, 2] += cc - a_d * np.sin(p)
        R, t = self.rigid(tau)
        return P @ R.T + t


@dataclass(frozen=True)
class RestSample:
    """Time-independent per-point quantities of a creature (see :func:`rest_sample`).

    Attributes
    ----------
    param : (n, 2) float64
    r_base : (n,) float64
        Base radius (distance of the convex base surface to the axis).
    rho, z : (n,) float64
        Distance to the axis and axial coordinate of the detailed surface.
    half_length : float
    """

    param: np.ndarray
    r_base: np.ndarray
    rho: np.ndarray
    z: np.ndarray
    half_length: float


def rest_sample(shape: CreatureShape, param: np.ndarray) -> RestSample:
    """Evaluate the time-independent part of ``shape`` at ``param`` (n, 2)."""
    param = np.asarray(param, dtype=np.float64)
    r = shape.base_profile(param[:, 0])[0]
    rho, z = shape.detailed_profile(param)
    return RestSample(param, r, rho, z, shape.half_length)


def _centreline(phi, xi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``int_0^xi (sin phi, cos phi) du`` for each entry of ``xi`` (n,) in [-1, 1].

    Integrated with a Gauss rule per cell of a grid on [-1, 1] and
    interpolated by cubic Hermite splines with the exact derivatives
    (error below 1e-10 of the length).
    """

    def f(u):
        p = phi(u)
        return np.stack([np.sin(p), np.cos(p)], axis=-1)

    G, dG = _antiderivative(f, _XI_GRID, len(_XI_GRID) // 2)
    out = _hermite(_XI_GRID, G, dG, xi)
    return out[:, 0], out[:, 1]


def _smoothstep(x: float) -> float:
    x = min(max(float(x), 0.0), 1.0)
    return x * x * (3.0 - 2.0 * x)


def spiral_param(shape: CreatureShape, n: int, *, theta_offset: float = 0.0) -> np.ndarray:
    """Area-uniform spiral sampling (n, 2) of ``(s, theta)`` on ``shape``'s base surface.

    The ``k``-th point lies at cumulative base area ``(k + 1/2) / n`` of the
    total and at azimuth ``k`` times the golden angle plus ``theta_offset``
    (the spherical Fibonacci lattice when the base is a sphere).

    Parameters
    ----------
    shape : CreatureShape
    n : int
        Number of points, at least 8.
    theta_offset : float
        Azimuth of the first point.

    Returns
    -------
    param : (n, 2) float64
        ``s`` in (0, 1) increasing with ``k``, ``theta`` in [0, 2 pi).
    """
    if int(n) < 8:
        raise ValueError(f"n={n} spiral points are too few for a closed mesh; use at least 8")
    n = int(n)
    grid = np.linspace(0.0, 1.0, 4097)
    area = shape.cumulative_area(grid)
    q = (np.arange(n) + 0.5) / n * area[-1]
    s = np.interp(q, area, grid)
    theta = np.mod(np.arange(n) * _GOLDEN_ANGLE + theta_offset, 2.0 * np.pi)
    return np.column_stack([s, theta])


def creature_mesh(shape: CreatureShape, param: np.ndarray) -> np.ndarray:
    """Triangulate the points ``param`` (n, 2) of ``shape``.

    The points are mapped conformally to the unit sphere
    (:meth:`CreatureShape.sphere_points`) and triangulated by their convex
    hull, i.e. the spherical Delaunay triangulation. Because the map
    preserves angles, the triangles keep their shape on the creature (a hull
    of the elongated surface itself would produce slivers along its axis).

    Returns
    -------
    F : (m, 3) int64
        Outward-oriented triangles of a closed genus-0 manifold with every
        point as a vertex (``m = 2 n - 4``).

    Raises
    ------
    RuntimeError
        If some point is not a hull vertex (coincident points).
    """
    from scipy.spatial import ConvexHull

    S = shape.sphere_points(param)
    hull = ConvexHull(S)
    F = np.asarray(hull.simplices, dtype=np.int64)
    if len(np.unique(F)) != len(S):
        raise RuntimeError(
            f"{len(S) - len(np.unique(F))} of {len(S)} points are not hull vertices (coincident points); "
            "use fewer points"
        )
    fn = np.cross(S[F[:, 1]] - S[F[:, 0]], S[F[:, 2]] - S[F[:, 0]])
    flip = np.einsum("ij,ij->i", fn, hull.equations[:, :3]) < 0
    F[flip] = F[flip][:, [0, 2, 1]]
    return F


def frame_names(n_frames: int) -> list[str]:
    """Zero-padded frame names ``"000"``, ``"001"``, ... (at least 3 digits)."""
    width = max(3, len(str(max(n_frames - 1, 0))))
    return [f"{i:0{width}d}" for i in range(n_frames)]


@dataclass
class DemoData:
    """A procedural source animation, a target mesh and their ground truth.

    Attributes
    ----------
    source_faces : (m, 3) int64
    source_frames : (T, n, 3) float64
        True source vertex positions; frame 0 is the rest pose.
    source_param : (n, 2) float64
        ``(s, theta)`` of every source vertex.
    target_faces : (mt, 3) int64
    target_rest : (nt, 3) float64
        The target in the pose of ``reference_frame``.
    target_frames : (T, nt, 3) float64
        The target driven by the same motion (ground truth of the transplant).
    target_param : (nt, 2) float64
    reference_frame : int
    source_shape, target_shape : CreatureShape
    motion : Motion
    seed : int
    duration : int
        Number of frames over which the motion script plays.
    """

    source_faces: np.ndarray
    source_frames: np.ndarray
    source_param: np.ndarray
    target_faces: np.ndarray
    target_rest: np.ndarray
    target_frames: np.ndarray
    target_param: np.ndarray
    reference_frame: int
    source_shape: CreatureShape = field(repr=False)
    target_shape: CreatureShape = field(repr=False)
    motion: Motion = field(repr=False)
    seed: int = 0
    duration: int = 40

    @property
    def n_frames(self) -> int:
        """Number of frames ``T``."""
        return int(self.source_frames.shape[0])

    def true_correspondence(self) -> np.ndarray:
        """Ground-truth registration: target surface points (n, 3) matching the source vertices.

        For every source vertex, the point on the target mesh (reference
        pose) with the same ``(s, theta)``: the source parameters are mapped
        to the target's conformal sphere (:meth:`CreatureShape.sphere_points`),
        projected onto the target's spherical triangulation (a convex hull,
        so the projection is unique), and the barycentric coordinates found
        there are applied to ``target_rest``. The result lies exactly on the target mesh; its
        parameters agree with the source vertex's up to the piecewise-linear
        interpolation error (second order in the target's edge length).

        Returns
        -------
        (n, 3) float64
        """
        import igl

        Bt = self.target_shape.sphere_points(self.target_param)
        Q = self.target_shape.sphere_points(self.source_param)
        F = np.ascontiguousarray(self.target_faces, dtype=np.int64)
        _, I, C = igl.point_mesh_squared_distance(Q, Bt, F)
        W = barycentric(C, Bt[F[I, 0]], Bt[F[I, 1]], Bt[F[I, 2]])
        T = self.target_rest
        return np.einsum("nk,nkj->nj", W, T[F[I]])


def _warts(rng: np.random.Generator, count: int, height: float, width: float) -> tuple:
    """``count`` warts (see :class:`CreatureShape`) spread from cap to cap at random azimuths.

    Stratified in ``s`` over [0.03, 0.97] (one per equal interval, jittered),
    so that the end caps carry some too; heights ``height`` times a factor
    in [0.7, 1.3], every third one a dimple; widths ``width`` times a factor
    in [0.8, 1.2].
    """
    u = rng.uniform(0.0, 1.0, size=(count, 4))
    s = 0.03 + 0.94 * (np.arange(count) + 0.2 + 0.6 * u[:, 0]) / count
    theta = 2.0 * np.pi * u[:, 1]
    sign = np.where(np.arange(count) % 3 == 1, -1.0, 1.0)
    h = sign * height * (0.7 + 0.6 * u[:, 2])
    w = width * (0.8 + 0.4 * u[:, 3])
    return tuple((float(a), float(b), float(c), float(d)) for a, b, c, d in zip(s, theta, h, w))


def _shapes(rng: np.random.Generator) -> tuple[CreatureShape, CreatureShape]:
    """Source and target shapes: creatures of one kind, like two faces.

    The coarse, asymmetric features are shared: both carry the same warts
    and dimples at the same ``(s, theta)`` with the same relative width
    (widths and heights are in units of each creature's own radius), the
    target's heights varied by up to 15%; the source's ridges are half as
    high as its rings (8%). The target differs in its
    proportions (longer, relatively thicker, another neck) and in its
    small-scale detail: other ring and ridge frequencies and phases, at a
    moderate 3.5% of the radius against the source's 8%.
    """
    j = rng.uniform(-1.0, 1.0, size=6)
    warts = _warts(rng, 8, 0.18, 0.35)
    vary = 1.0 + 0.15 * rng.uniform(-1.0, 1.0, size=len(warts))
    source = CreatureShape(
        meridian_length=3.6,
        elongation=0.9 + 0.02 * j[0],
        neck_depth=0.18,
        neck_s=0.3,
        neck_width=0.06,
        wrinkle_amp=0.08,
        wrinkle_freq=12.0,
        wrinkle_phase=float(np.pi * j[1]),
        ridge_amp=0.04,
        ridge_count=5,
        ridge_phase=float(np.pi * j[2]),
        warts=warts,
    )
    target = CreatureShape(
        meridian_length=4.4,  # longer
        elongation=0.78 + 0.02 * j[3],  # relatively thicker
        neck_depth=0.12,
        neck_s=0.33,
        neck_width=0.08,
        wrinkle_amp=0.035,
        wrinkle_freq=15.0,
        wrinkle_phase=float(np.pi * j[4]),
        ridge_amp=0.035,
        ridge_count=8,
        ridge_phase=float(np.pi * j[5]),
        warts=tuple((s, th, float(h * f), w) for (s, th, h, w), f in zip(warts, vary)),
    )
    return source, target


def _motion(rng: np.random.Generator) -> Motion:
    j = rng.uniform(-1.0, 1.0, size=6)
    axis = np.array([0.2, 1.0, 0.3]) + 0.2 * rng.uniform(-1.0, 1.0, size=3)
    return Motion(
        bend=float(np.deg2rad(65.0 + 5.0 * j[0])),
        bend_plane=float(np.pi * j[1]),
        bump_theta=float(np.pi * (1.0 + j[2])),
        bulge_start=float(0.35 + 0.03 * j[3]),
        rotation=float(np.deg2rad(20.0 + 2.0 * j[4])),
        rotation_axis=tuple(float(a) for a in axis),
        translation=tuple(float(a) for a in np.array([0.25, -0.1, 0.15]) * (1.0 + 0.2 * j[5])),
    )


def make_demo(
    seed: int = 0,
    n_frames: int = 40,
    source_vertices: int = 3000,
    target_factor: float = 3.0,
    reference_frame: int = 0,
    *,
    duration: int | None = None,
) -> DemoData:
    """Build the demo: source animation, target mesh in the reference pose, ground truth.

    Parameters
    ----------
    seed : int
        Seeds the small random variations of shapes (detail phases,
        proportions) and motion (bend plane, bump position, rigid motion).
        Same seed, bit-identical arrays.
    n_frames : int
        Number of frames ``T`` (at least 1).
    source_vertices : int
        Vertex count ``n`` of the source mesh (at least 50).
    target_factor : float
        The target has ``round(target_factor * n)`` vertices (its own
        triangulation).
    reference_frame : int
        Frame in ``[0, T)`` whose pose the target is given in.
    duration : int, optional
        Frames over which the motion script runs from rest (``tau = 0``) to
        its end (``tau = 1``); defaults to ``n_frames``. With the default 40
        frames no vertex moves more than about 1.5% of the bounding-box
        diagonal per frame; a shorter ``duration`` gives faster motion.

    Returns
    -------
    DemoData

    Examples
    --------
    >>> d = make_demo(seed=1, n_frames=3, source_vertices=200)
    >>> d.source_frames.shape, d.target_rest.shape
    ((3, 200, 3), (600, 3))
    """
    if int(n_frames) < 1:
        raise ValueError(f"n_frames={n_frames} must be at least 1")
    if int(source_vertices) < 50:
        raise ValueError(f"source_vertices={source_vertices} is too coarse for the creature; use at least 50")
    if not target_factor > 0 or int(round(target_factor * source_vertices)) < 50:
        raise ValueError(f"target_factor={target_factor} gives fewer than 50 target vertices; use a larger factor")
    n_frames = int(n_frames)
    if not (0 <= int(reference_frame) < n_frames):
        raise ValueError(f"reference_frame={reference_frame} is outside [0, {n_frames}); pick an existing frame")
    duration = n_frames if duration is None else int(duration)
    if duration < 1:
        raise ValueError(f"duration={duration} must be at least 1 frame")

    rng = np.random.default_rng(seed)
    source_shape, target_shape = _shapes(rng)
    motion = _motion(rng)
    offsets = rng.uniform(0.0, 2.0 * np.pi, size=2)
    n = int(source_vertices)
    nt = int(round(target_factor * n))
    source_param = spiral_param(source_shape, n, theta_offset=float(offsets[0]))
    target_param = spiral_param(target_shape, nt, theta_offset=float(offsets[1]))
    source_faces = creature_mesh(source_shape, source_param)
    target_faces = creature_mesh(target_shape, target_param)

    taus = np.arange(n_frames) / max(duration - 1, 1)
    rs, rt = rest_sample(source_shape, source_param), rest_sample(target_shape, target_param)
    source_frames = np.stack([motion.pose(source_shape, source_param, t, rest=rs) for t in taus])
    target_frames = np.stack([motion.pose(target_shape, target_param, t, rest=rt) for t in taus])
    return DemoData(
        source_faces=source_faces,
        source_frames=source_frames,
        source_param=source_param,
        target_faces=target_faces,
        target_rest=target_frames[int(reference_frame)].copy(),
        target_frames=target_frames,
        target_param=target_param,
        reference_frame=int(reference_frame),
        source_shape=source_shape,
        target_shape=target_shape,
        motion=motion,
        seed=int(seed),
        duration=duration,
    )


def write_demo(
    out_dir: str | os.PathLike,
    d: DemoData,
    *,
    cameras: int = 2,
    noise: float = 0.001,
    seed: int = 0,
    normals: bool = True,
    resolution: tuple[int, int] | None = None,
    capture: str = "points",
) -> dict:
    """Write the demo's scans, ground truth and metadata.

    Layout of ``out_dir``: ``scans/{frame}.ply`` (virtual range scans, point
    clouds with normals when ``normals``), ``truth/{frame}.ply`` (true source
    meshes), ``template_true.ply`` (true first-frame mesh), ``target.ply``
    (target in the reference pose), ``target_truth/{frame}.ply`` (true
    target animation), ``correspondence.ply`` (points of
    :meth:`DemoData.true_correspondence`, one per source vertex) and
    ``meta.json``. Frames are named ``"000"``, ``"001"``, ...

    The cameras are fixed for the whole sequence, placed around the bounding
    box of all frames (:func:`transplant.demo.scanner.default_cameras`).

    Parameters
    ----------
    out_dir : path-like
    d : DemoData
    cameras : int
        Number of cameras, ``{1, 2, 3}``.
    noise : float
        Depth noise, a fraction of the bounding-box diagonal (>= 0).
    seed : int
        Seeds the scan noise.
    normals : bool
        Write scan normals.
    resolution : (int, int), optional
        Image size ``(W, H)`` of every camera; scanner default if omitted.
    capture : {'points', 'depth'}
        With ``'depth'`` the scans are also written as 16-bit depth images
        per camera and frame with their cameras file, into ``depth/``
        (:func:`transplant.demo.scanner.write_depth_capture`: ``depth/cam{k}/{frame}.png``,
        ``depth/cameras.json``).

    Returns
    -------
    dict
        The metadata written to ``meta.json``.
    """
    from transplant.io.meshio import atomic_path, write_mesh, write_points
    from transplant.demo.scanner import DEFAULT_RESOLUTION, default_cameras, scan

    out = Path(out_dir)
    names = frame_names(d.n_frames)
    cams = default_cameras(d.source_frames.reshape(-1, 3), n=cameras)
    resolution = DEFAULT_RESOLUTION if resolution is None else tuple(int(x) for x in resolution)
    rng = np.random.default_rng(seed)
    counts, scans = [], []
    for name, V in zip(names, d.source_frames):
        res = scan(V, d.source_faces, cams, noise=noise, rng=rng, normals=normals, resolution=resolution)
        write_points(out / "scans" / f"{name}.ply", res.points, res.normals)
        counts.append(int(len(res.points)))
        write_mesh(out / "truth" / f"{name}.ply", V, d.source_faces)
        if capture == "depth":
            scans.append((name, res))
    if capture == "depth":
        from transplant.demo.scanner import write_depth_capture

        write_depth_capture(out / "depth", scans, cams, resolution)
    elif capture != "points":
        raise ValueError(f"demo capture {capture!r} is not 'points' or 'depth'")
    for name, V in zip(names, d.target_frames):
        write_mesh(out / "target_truth" / f"{name}.ply", V, d.target_faces)
    write_mesh(out / "template_true.ply", d.source_frames[0], d.source_faces)
    write_mesh(out / "target.ply", d.target_rest, d.target_faces)
    write_points(out / "correspondence.ply", d.true_correspondence())
    meta = {
        "seed": d.seed,
        "scan_seed": int(seed),
        "n_frames": d.n_frames,
        "duration": d.duration,
        "frames": names,
        "reference_frame": d.reference_frame,
        "source_vertices": int(d.source_frames.shape[1]),
        "target_vertices": int(d.target_rest.shape[0]),
        "noise": float(noise),
        "normals": bool(normals),
        "resolution": list(resolution),
        "scan_points": counts,
        "cameras": [c.to_dict() for c in cams],
        "source_shape": asdict(d.source_shape),
        "target_shape": asdict(d.target_shape),
        "motion": {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(d.motion).items()},
    }
    with atomic_path(out / "meta.json") as tmp:
        with open(tmp, "w") as fh:
            json.dump(meta, fh, indent=2)
    return meta



@takes_settings(DemoSettings)
def write_demo_dataset(
    out_dir: str | os.PathLike,
    *,
    reference_frame: int = 0,
    settings: DemoSettings | None = None,
) -> dict:
    """Generate and write the whole demo data set: what the workflow's ``demo_data`` job writes.

    :func:`make_demo` and :func:`write_demo` for the source, its scans and
    the first target, then one folder ``targets/{name}`` per entry of
    ``extra_targets`` (:func:`write_demo_target`).

    Parameters
    ----------
    out_dir : path
    reference_frame : int
        The target's pose (see :func:`make_demo`).
    settings : transplant.settings.DemoSettings, optional
        Every option of the generator (default ``DemoSettings()``), its
        fields:

        seed, n_frames, source_vertices, target_factor : see :func:`make_demo`
        cameras, noise : see :func:`write_demo`
        extra_targets : mapping of str to float
            More targets: name -> vertex count as a multiple of the source's.
        capture : {'points', 'depth'}
            Also write the scans as depth images (see :func:`write_demo`).

    Returns
    -------
    dict
        The metadata :func:`write_demo` wrote.
    """
    s = settings
    seed, n_frames, source_vertices = s.seed, s.n_frames, s.source_vertices
    d = make_demo(seed=seed, n_frames=n_frames, source_vertices=source_vertices, target_factor=s.target_factor,
                  reference_frame=reference_frame)
    meta = write_demo(out_dir, d, cameras=s.cameras, noise=s.noise, seed=seed, capture=s.capture)
    (Path(out_dir) / "targets").mkdir(parents=True, exist_ok=True)
    for name, factor in s.extra_targets.items():
        write_demo_target(Path(out_dir) / "targets" / name, factor, seed=seed, n_frames=n_frames,
                          source_vertices=source_vertices, reference_frame=reference_frame)
    return meta


def write_demo_target(
    out: str | os.PathLike, factor: float, *, seed: int = 0, n_frames: int = 40, source_vertices: int = 3000, reference_frame: int = 0
) -> None:
    """An extra demo target: the target creature with ``factor`` times the source's vertex count.

    Writes what the evaluation reads for a target: ``target.ply`` (reference
    pose), ``target_truth/{frame}.ply`` (its true animation) and
    ``correspondence.ply`` (the true target point of every source vertex).
    The source animation is the same as the first target's (the generator
    is seeded), so one reconstruction serves every target.
    """
    from ..io.meshio import write_mesh, write_points

    out = Path(out)
    e = make_demo(seed=seed, n_frames=n_frames, source_vertices=source_vertices, target_factor=factor,
                  reference_frame=reference_frame)
    for name, V in zip(frame_names(e.n_frames), e.target_frames):
        write_mesh(out / "target_truth" / f"{name}.ply", V, e.target_faces)
    write_mesh(out / "target.ply", e.target_rest, e.target_faces)
    write_points(out / "correspondence.ply", e.true_correspondence())
