"""A virtual range scanner: pinhole cameras, first-hit ray casting, depth noise.

Each camera casts one ray through every pixel centre of its image. Triangles
are rasterised (projected, and the pixels inside each projected bounding box
enumerated in vectorised chunks); every candidate pixel is tested with an
exact ray-triangle intersection (Möller & Trumbore 1997) and a z-buffer keeps
the nearest hit, so self-occlusion leaves holes exactly as a real scanner
does. Hits seen at a grazing angle (the angle between ray and face normal
above ``max_angle``) are dropped, the measured depth is perturbed along the
ray, and each point carries the interpolated vertex normal turned towards
its camera.

References
----------
Süßmuth, Zollhöfer & Greiner 2010, "Animation Transplantation", CAVW 21,
Sec. 2: the input is a sequence of single-view range scans with holes and
noise from a real-time scanner. Möller & Trumbore 1997, "Fast, minimum
storage ray-triangle intersection", J. Graphics Tools 2(1).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple, Sequence

import numpy as np

from transplant.geometry.mesh import bbox_diagonal, vertex_normals

__all__ = ["Camera", "ScanResult", "default_cameras", "ring_cameras", "scan", "remove_patches", "add_outliers", "DEFAULT_RESOLUTION"]

DEFAULT_RESOLUTION = (256, 192)
"""Image size ``(W, H)``: about 12-16K points per frame on the demo with 2 cameras."""

_CHUNK = 1 << 20  # candidate (triangle, pixel) pairs processed at once


@dataclass(frozen=True)
class Camera:
    """A pinhole camera.

    Attributes
    ----------
    center : (3,) float64
        Centre of projection (the viewpoint).
    look_at : (3,) float64
        Point on the optical axis.
    up : (3,) float64
        Approximate up direction of the image (need not be orthogonal to the
        optical axis, but not parallel to it).
    fov : float
        Vertical field of view in degrees, in (0, 180).
    """

    center: tuple
    look_at: tuple
    up: tuple = (0.0, 0.0, 1.0)
    fov: float = 30.0

    def __post_init__(self):
        for name in ("center", "look_at", "up"):
            v = np.asarray(getattr(self, name), dtype=np.float64)
            if v.shape != (3,) or not np.isfinite(v).all():
                raise ValueError(f"camera {name}={getattr(self, name)!r} must be 3 finite numbers")
            object.__setattr__(self, name, tuple(float(x) for x in v))
        if not (0.0 < float(self.fov) < 180.0):
            raise ValueError(f"camera fov={self.fov} must be in (0, 180) degrees")
        f = np.subtract(self.look_at, self.center)
        if np.linalg.norm(f) == 0:
            raise ValueError(f"camera center and look_at coincide at {self.center}; move the camera")
        if np.linalg.norm(np.cross(f, self.up)) <= 1e-9 * np.linalg.norm(f) * np.linalg.norm(self.up):
            raise ValueError(f"camera up={self.up} is parallel to the viewing direction; pick another up vector")

    def basis(self) -> np.ndarray:
        """Rows ``(right, up, forward)`` (3, 3) of the orthonormal camera frame."""
        fwd = np.subtract(self.look_at, self.center)
        fwd = fwd / np.linalg.norm(fwd)
        right = np.cross(fwd, self.up)
        right /= np.linalg.norm(right)
        up = np.cross(right, fwd)
        return np.stack([right, up, fwd])

    def focal(self, height: int) -> float:
        """Focal length in pixels for an image ``height`` pixels tall."""
        return 0.5 * height / np.tan(np.deg2rad(self.fov) / 2.0)

    def rays(self, resolution: tuple[int, int]) -> np.ndarray:
        """Unit ray directions (H * W, 3) through the pixel centres, row-major from the top."""
        W, H = resolution
        f = self.focal(H)
        cols, rows = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
        x = (cols.ravel() - 0.5 * W) / f
        y = (0.5 * H - rows.ravel()) / f
        R = self.basis()
        D = x[:, None] * R[0] + y[:, None] * R[1] + R[2]
        return D / np.linalg.norm(D, axis=1, keepdims=True)

    def to_dict(self) -> dict:
        """JSON-ready description."""
        return {"center": list(self.center), "look_at": list(self.look_at), "up": list(self.up), "fov": float(self.fov)}


class ScanResult(NamedTuple):
    """A range scan.

    Attributes
    ----------
    points : (k, 3) float64
        Measured surface points.
    normals : (k, 3) float64 or None
        Unit normals oriented towards the camera that saw the point.
    viewpoints : (k, 3) float64
        Centre of the camera each point was seen from.
    """

    points: np.ndarray
    normals: np.ndarray | None
    viewpoints: np.ndarray


def default_cameras(V: np.ndarray, n: int = 2, *, distance: float = 2.5, elevation: float = 15.0) -> list[Camera]:
    """Cameras around ``V``'s bounding box, looking at its centre from outside.

    The up direction is the principal axis of largest extent; the central
    view looks along the axis of smallest extent (a flat object is seen
    face-on); cameras are spread by 120 degrees of azimuth around the up axis
    (``n = 3`` surrounds the object) and raised by ``elevation`` degrees. The
    field of view just contains the bounding sphere.

    Parameters
    ----------
    V : (n_v, 3) float64
        Points to frame (e.g. all frames of an animation stacked).
    n : int
        Number of cameras, ``{1, 2, 3}``.
    distance : float
        Distance from the bounding-box centre, in bounding-box diagonals (> 0.5).
    elevation : float
        Degrees above the plane orthogonal to the up axis.

    Returns
    -------
    list of Camera
    """
    V = np.asarray(V, dtype=np.float64)
    if V.ndim != 2 or V.shape[1] != 3 or len(V) < 3 or not np.isfinite(V).all():
        raise ValueError(f"V must be a finite (n, 3) array with n >= 3 points, got shape {V.shape}")
    if int(n) != n or not 1 <= int(n) <= 3:
        raise ValueError(f"n={n} cameras is not supported; use 1, 2 or 3")
    if not distance > 0.5:
        raise ValueError(f"distance={distance} bounding-box diagonals puts the camera inside the bounding sphere; use > 0.5")
    diag = bbox_diagonal(V)
    if diag == 0:
        raise ValueError("V has zero extent; the cameras cannot be placed")
    centre = 0.5 * (V.min(axis=0) + V.max(axis=0))
    evals, evecs = np.linalg.eigh(np.cov((V - V.mean(axis=0)).T))
    up, view = evecs[:, 2], evecs[:, 0]
    # Deterministic signs: the largest component of each axis is positive.
    up = up * np.sign(up[np.argmax(np.abs(up))])
    view = view * np.sign(view[np.argmax(np.abs(view))])
    side = np.cross(up, view)
    dist = distance * diag
    fov = 2.0 * np.degrees(np.arcsin(min(0.5 / distance, 1.0))) * 1.05
    el = np.deg2rad(elevation)
    cams = []
    for k in range(int(n)):
        az = np.deg2rad(120.0 * (k - (int(n) - 1) / 2.0))
        direction = np.cos(el) * (np.cos(az) * view + np.sin(az) * side) + np.sin(el) * up
        cams.append(Camera(center=tuple(centre + dist * direction), look_at=tuple(centre), up=tuple(up), fov=float(fov)))
    return cams


def ring_cameras(
    V: np.ndarray,
    n: int,
    up,
    rng: np.random.Generator | int | None = None,
    *,
    elevation: tuple[float, float] = (-10.0, 45.0),
    distance: tuple[float, float] = (1.5, 3.5),
    jitter: float = 20.0,
) -> list[Camera]:
    """``n`` cameras on a ring around the ``up`` axis, each at its own random height and distance.

    A capture rig as studios build one: the cameras stand around the
    subject, evenly spread in azimuth (from a random phase, each moved by up
    to ``jitter`` degrees), each at a random elevation and distance, all
    looking at the centre of ``V``'s bounding box with a field of view that
    just contains its bounding sphere.

    Parameters
    ----------
    V : (n_v, 3) float64
        Points to frame (e.g. all frames of an animation stacked).
    n : int
        Number of cameras, ``>= 1``.
    up : (3,) array_like
        Vertical axis of the rig.
    rng : numpy.random.Generator or int, optional
        Source of the placement; ``None`` means seed 0.
    elevation : (float, float)
        Range of the elevation above the horizontal plane, in degrees.
    distance : (float, float)
        Range of the distance from the box centre, in bounding-box diagonals (> 0.5).
    jitter : float
        Largest deviation from the even azimuth spread, in degrees.

    Returns
    -------
    list of Camera

    Examples
    --------
    >>> V = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 2]])
    >>> cams = ring_cameras(V, 3, up=(0, 0, 1), rng=1)
    >>> len(cams), all(c.up == (0.0, 0.0, 1.0) for c in cams)
    (3, True)
    """
    V = np.asarray(V, dtype=np.float64).reshape(-1, 3)
    if int(n) != n or int(n) < 1:
        raise ValueError(f"n={n} cameras: use a positive whole number")
    if not min(distance) > 0.5:
        raise ValueError(f"distance={distance} bounding-box diagonals puts a camera inside the bounding sphere; use > 0.5")
    u = np.asarray(up, dtype=np.float64)
    if u.shape != (3,) or not np.linalg.norm(u) > 0:
        raise ValueError(f"up={up!r} must be a non-zero 3-vector")
    u = u / np.linalg.norm(u)
    rng = np.random.default_rng(0 if rng is None else rng)
    centre = 0.5 * (V.min(axis=0) + V.max(axis=0))
    diag = bbox_diagonal(V)
    a = np.cross(u, [1.0, 0.0, 0.0] if abs(u[0]) < 0.9 else [0.0, 0.0, 1.0])
    a /= np.linalg.norm(a)
    b = np.cross(u, a)
    phase = rng.uniform(0.0, 2.0 * np.pi)
    cams = []
    for k in range(int(n)):
        az = phase + 2.0 * np.pi * k / int(n) + np.deg2rad(rng.uniform(-jitter, jitter))
        el = np.deg2rad(rng.uniform(*elevation))
        dist = rng.uniform(*distance)
        direction = np.cos(el) * (np.cos(az) * a + np.sin(az) * b) + np.sin(el) * u
        fov = 2.0 * np.degrees(np.arcsin(min(0.5 / dist, 1.0))) * 1.05
        cams.append(Camera(center=tuple(centre + dist * diag * direction), look_at=tuple(centre), up=tuple(u), fov=float(fov)))
    return cams


def _ragged_arange(counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For ``counts`` (m,), the owner index and the local index of each of ``sum(counts)`` items."""
    owner = np.repeat(np.arange(len(counts)), counts)
    starts = np.cumsum(counts) - counts
    return owner, np.arange(len(owner)) - starts[owner]


def _cast(V: np.ndarray, F: np.ndarray, cam: Camera, resolution: tuple[int, int]):
    """Nearest hit per pixel: pixel ids, face ids, ray parameters, barycentrics (v, w)."""
    W, H = resolution
    c = np.asarray(cam.center)
    R = cam.basis()
    f = cam.focal(H)
    P = (V - c) @ R.T  # camera coordinates (x right, y up, z forward)
    depth = P[:, 2]
    near = 1e-9 * max(np.abs(P).max(), 1e-300)
    tri_ok = (depth[F] > near).all(axis=1)  # triangles crossing behind the camera are skipped
    u = 0.5 * W + f * P[:, 0] / np.where(depth > near, depth, 1.0)
    v = 0.5 * H - f * P[:, 1] / np.where(depth > near, depth, 1.0)
    U, Vv = u[F], v[F]
    c0 = np.clip(np.ceil(U.min(axis=1) - 0.5), 0, W).astype(np.int64)
    c1 = np.clip(np.floor(U.max(axis=1) - 0.5), -1, W - 1).astype(np.int64)
    r0 = np.clip(np.ceil(Vv.min(axis=1) - 0.5), 0, H).astype(np.int64)
    r1 = np.clip(np.floor(Vv.max(axis=1) - 0.5), -1, H - 1).astype(np.int64)
    w = np.maximum(c1 - c0 + 1, 0)
    h = np.maximum(r1 - r0 + 1, 0)
    counts = np.where(tri_ok, w * h, 0)
    faces = np.flatnonzero(counts)
    if len(faces) == 0:
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty, np.zeros(0), np.zeros(0), np.zeros(0)
    A, B, C = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    E1, E2 = B - A, C - A
    # Chunks of whole triangles, each with at most ~_CHUNK candidate pixels.
    cum = np.cumsum(counts[faces])
    bounds = np.searchsorted(cum, np.arange(_CHUNK, cum[-1], _CHUNK), side="right")
    out = []
    for chunk in np.split(faces, bounds):
        if len(chunk) == 0:
            continue
        owner, local = _ragged_arange(counts[chunk])
        fi = chunk[owner]
        col = c0[fi] + local % w[fi]
        row = r0[fi] + local // w[fi]
        x = (col + 0.5 - 0.5 * W) / f
        y = (0.5 * H - (row + 0.5)) / f
        D = x[:, None] * R[0] + y[:, None] * R[1] + R[2]
        D /= np.linalg.norm(D, axis=1, keepdims=True)
        # Möller-Trumbore.
        e1, e2 = E1[fi], E2[fi]
        pv = np.cross(D, e2)
        det = np.einsum("ij,ij->i", e1, pv)
        ok = np.abs(det) > 1e-300
        inv = 1.0 / np.where(ok, det, 1.0)
        tv = c - A[fi]
        bu = np.einsum("ij,ij->i", tv, pv) * inv
        qv = np.cross(tv, e1)
        bv = np.einsum("ij,ij->i", D, qv) * inv
        t = np.einsum("ij,ij->i", e2, qv) * inv
        eps = 1e-12
        ok &= (bu >= -eps) & (bv >= -eps) & (bu + bv <= 1.0 + eps) & (t > 0)
        out.append((row[ok] * W + col[ok], fi[ok], t[ok], bu[ok], bv[ok]))
    pid, fid, t, bu, bv = (np.concatenate(a) for a in zip(*out))
    order = np.lexsort((t, pid))
    first = order[np.concatenate([[True], pid[order][1:] != pid[order][:-1]])] if len(order) else order
    return pid[first], fid[first], t[first], bu[first], bv[first]


def scan(
    V: np.ndarray,
    F: np.ndarray,
    cameras: Camera | Sequence[Camera],
    noise: float = 0.001,
    rng: np.random.Generator | int | None = None,
    normals: bool = True,
    resolution: tuple[int, int] = DEFAULT_RESOLUTION,
    *,
    max_angle: float = 80.0,
    normal_noise: float = 0.0,
    holes: float = 0.0,
    hole_radius: float = 0.05,
    outliers: float = 0.0,
) -> ScanResult:
    """Range-scan a triangle mesh from one or more pinhole cameras.

    Parameters
    ----------
    V : (n, 3) float64
    F : (m, 3) int64
    cameras : Camera or sequence of Camera
    noise : float
        Standard deviation of the depth error along each ray, as a fraction
        of ``V``'s bounding-box diagonal (>= 0; 0 gives points exactly on the
        surface).
    rng : numpy.random.Generator or int, optional
        Source of the noise; an int seeds a new generator; ``None`` means seed 0.
    normals : bool
        Return normals (interpolated vertex normals of the hit triangle,
        oriented towards the camera).
    resolution : (int, int)
        Image size ``(W, H)`` of every camera.
    max_angle : float
        Hits whose angle between the ray and the face normal exceeds this
        many degrees are dropped (grazing views).
    normal_noise : float
        Standard deviation, in radians, of a random tilt of each normal.
    holes : float
        Fraction of the scanned points removed in patches (occlusion holes,
        :func:`remove_patches`), in [0, 1).
    hole_radius : float
        Radius of one patch, as a fraction of ``V``'s bounding-box diagonal.
    outliers : float
        Outliers added, as a fraction of the (remaining) scanned points:
        uniform in the bounding box of ``V`` (:func:`add_outliers`), with
        random unit normals and the first camera as viewpoint.

    Returns
    -------
    ScanResult
        Points of all cameras, in camera order.

    Examples
    --------
    >>> import trimesh
    >>> s = trimesh.creation.icosphere(3)
    >>> cam = Camera(center=(0.0, 0.0, 5.0), look_at=(0.0, 0.0, 0.0), up=(0.0, 1.0, 0.0), fov=30.0)
    >>> res = scan(s.vertices, s.faces, [cam], noise=0.0, resolution=(64, 64))
    >>> bool((res.points[:, 2] > 0).all())
    True
    """
    V, F, cameras = _scan_input(V, F, cameras)
    _check_scan_options(noise, normal_noise, max_angle, holes, hole_radius, outliers)
    W, H = (int(x) for x in resolution)
    if W < 1 or H < 1:
        raise ValueError(f"resolution={resolution} must be two positive pixel counts (W, H)")
    if not isinstance(rng, np.random.Generator):
        rng = np.random.default_rng(0 if rng is None else rng)

    sigma = float(noise) * bbox_diagonal(V)
    fn = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    fn /= np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-300)
    VN = vertex_normals(V, F) if normals else None
    cos_max = np.cos(np.deg2rad(max_angle))
    pts, nrm, vps = [], [], []
    for cam in cameras:
        pid, fid, t, bu, bv = _cast(V, F, cam, (W, H))
        c = np.asarray(cam.center)
        D = cam.rays((W, H))[pid]
        cosang = np.einsum("ij,ij->i", D, fn[fid])
        keep = np.abs(cosang) >= cos_max
        D, fid, t, bu, bv, cosang = D[keep], fid[keep], t[keep], bu[keep], bv[keep], cosang[keep]
        # The exact hit, then depth noise along the ray.
        bary = np.column_stack([1.0 - bu - bv, bu, bv])
        hit = np.einsum("nk,nkj->nj", bary, V[F[fid]])
        if sigma > 0:
            hit = hit + rng.normal(0.0, sigma, size=len(hit))[:, None] * D
        pts.append(hit)
        vps.append(np.broadcast_to(c, hit.shape))
        if normals:
            N = np.einsum("nk,nkj->nj", bary, VN[F[fid]])
            bad = np.linalg.norm(N, axis=1) < 1e-12  # cancelling vertex normals: use the face's
            N[bad] = fn[fid[bad]]
            if normal_noise > 0:
                N = N / np.linalg.norm(N, axis=1, keepdims=True) + rng.normal(0.0, normal_noise, size=N.shape)
            N /= np.maximum(np.linalg.norm(N, axis=1, keepdims=True), 1e-300)
            N[np.einsum("ij,ij->i", N, D) > 0] *= -1.0  # towards the camera
            nrm.append(N)
    points = np.concatenate(pts)
    N = np.concatenate(nrm) if normals else None
    vp = np.concatenate(vps)
    if holes > 0 and len(points):
        keep = remove_patches(points, holes, hole_radius * bbox_diagonal(V), rng)
        points, vp = points[keep], vp[keep]
        N = None if N is None else N[keep]
    if outliers > 0 and len(points):
        Po = add_outliers(V, int(round(outliers * len(points))), rng)
        points = np.concatenate([points, Po])
        vp = np.concatenate([vp, np.broadcast_to(np.asarray(cameras[0].center), Po.shape)])
        if N is not None:
            No = rng.normal(size=Po.shape)
            N = np.concatenate([N, No / np.linalg.norm(No, axis=1, keepdims=True)])
    return ScanResult(points=points, normals=N, viewpoints=np.ascontiguousarray(vp))


def _scan_input(V, F, cameras) -> tuple[np.ndarray, np.ndarray, list]:
    """:func:`scan`'s mesh (V float64, F int64) and list of cameras, checked (``ValueError`` naming what is wrong)."""
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F)
    if V.ndim != 2 or V.shape[1] != 3 or len(V) == 0:
        raise ValueError(f"mesh vertices must be a non-empty (n, 3) array, got shape {V.shape}")
    if F.ndim != 2 or F.shape[1] != 3 or len(F) == 0:
        raise ValueError(f"mesh faces must be a non-empty (m, 3) triangle array, got shape {F.shape}")
    F = F.astype(np.int64)
    if F.min() < 0 or F.max() >= len(V):
        raise ValueError(f"face indices span [{F.min()}, {F.max()}] but the mesh has {len(V)} vertices")
    if not np.isfinite(V).all():
        raise ValueError("mesh vertices contain NaN or infinite coordinates")
    if isinstance(cameras, Camera):
        cameras = [cameras]
    cameras = list(cameras)
    if len(cameras) == 0:
        raise ValueError("no cameras given; pass at least one Camera (see default_cameras)")
    if not all(isinstance(c, Camera) for c in cameras):
        raise ValueError("cameras must be Camera instances (see default_cameras)")
    return V, F, cameras


def _check_scan_options(noise, normal_noise, max_angle, holes, hole_radius, outliers) -> None:
    """Raise ``ValueError`` on an option of :func:`scan` outside its range."""
    if not (np.isfinite(noise) and noise >= 0):
        raise ValueError(f"noise={noise} must be a non-negative fraction of the bounding-box diagonal")
    if not (np.isfinite(normal_noise) and normal_noise >= 0):
        raise ValueError(f"normal_noise={normal_noise} must be a non-negative angle in radians")
    if not (0.0 < max_angle <= 90.0):
        raise ValueError(f"max_angle={max_angle} must be in (0, 90] degrees")
    if not (0.0 <= holes < 1.0):
        raise ValueError(f"holes={holes} must be a fraction of the points in [0, 1)")
    if not (np.isfinite(hole_radius) and hole_radius > 0):
        raise ValueError(f"hole_radius={hole_radius} must be a positive fraction of the bounding-box diagonal")
    if not (np.isfinite(outliers) and outliers >= 0):
        raise ValueError(f"outliers={outliers} must be a non-negative fraction of the points")


def remove_patches(points: np.ndarray, fraction: float, radius: float, rng: np.random.Generator) -> np.ndarray:
    """Keep-mask (n,) bool that removes ``fraction`` of ``points`` in ball-shaped patches.

    Patch centres are drawn one at a time among the points still kept; each
    removes the kept points within ``radius`` of it, and the last patch
    only its nearest points needed to reach exactly ``round(fraction * n)``
    removed. Real scans lose data this way (occlusion, dark or specular
    regions), not as isolated points.

    Parameters
    ----------
    points : (n, 3) float64
    fraction : float
        In [0, 1).
    radius : float
        Patch radius, in the units of ``points`` (> 0).
    rng : numpy.random.Generator

    Returns
    -------
    keep : (n,) bool
    """
    P = np.asarray(points, dtype=np.float64)
    if not (0.0 <= fraction < 1.0):
        raise ValueError(f"fraction={fraction} must be in [0, 1)")
    if not (np.isfinite(radius) and radius > 0):
        raise ValueError(f"radius={radius} must be positive")
    from scipy.spatial import cKDTree

    tree = cKDTree(P)
    keep = np.ones(len(P), dtype=bool)
    todo = int(round(fraction * len(P)))
    while todo > 0:
        centre = P[rng.choice(np.flatnonzero(keep))]
        near = np.asarray(tree.query_ball_point(centre, radius), dtype=np.int64)
        near = near[keep[near]]
        if len(near) > todo:  # the last patch: its nearest points only
            near = near[np.argsort(np.linalg.norm(P[near] - centre, axis=1), kind="stable")[:todo]]
        keep[near] = False
        todo -= len(near)
    return keep


def add_outliers(V: np.ndarray, count: int, rng: np.random.Generator) -> np.ndarray:
    """``count`` points (count, 3) uniform in the axis-aligned bounding box of ``V``."""
    V = np.asarray(V, dtype=np.float64)
    if count < 0:
        raise ValueError(f"count={count} must be >= 0")
    lo, hi = V.min(axis=0), V.max(axis=0)
    return lo + rng.uniform(size=(int(count), 3)) * (hi - lo)


def depth_camera(cam: Camera, resolution: tuple[int, int], depth_scale: float, name: str):
    """The :class:`transplant.io.capture.DepthCamera` of a virtual camera: OpenCV intrinsics and camera-to-world pose.

    The virtual camera's pixel (column c, row r) has its centre at image
    coordinates (c, r), so ``cx = W / 2 - 1/2`` and ``cy = H / 2 - 1/2``; its
    axes are right, down (the negated up) and forward.
    """
    from transplant.io.capture import DepthCamera

    W, H = resolution
    right, up, fwd = cam.basis()
    pose = np.eye(4)
    pose[:3, :3] = np.column_stack([right, -up, fwd])
    pose[:3, 3] = cam.center
    f = cam.focal(H)
    return DepthCamera(name, f, f, 0.5 * W - 0.5, 0.5 * H - 0.5, int(W), int(H), float(depth_scale), pose)


def depth_images(result: ScanResult, cameras: Sequence, resolution: tuple[int, int] = DEFAULT_RESOLUTION) -> list[np.ndarray]:
    """The depth image of each camera of a scan: every point in its pixel, with its depth along the optical axis.

    Each point of :func:`scan` lies on the ray through its pixel's centre
    (the depth noise moves it along the ray), so projecting it back gives
    its pixel and its depth ``z``.

    Parameters
    ----------
    result : ScanResult
        A scan by ``cameras`` without outliers.
    cameras : sequence of Camera
    resolution : (int, int)
        The scan's image size ``(W, H)``.

    Returns
    -------
    list of (H, W) float64
        Depth in the scan's units, 0 where the camera saw nothing.
    """
    W, H = resolution
    images = []
    for cam in cameras:
        mine = np.all(result.viewpoints == np.asarray(cam.center), axis=1)
        q = (result.points[mine] - np.asarray(cam.center)) @ cam.basis().T
        f = cam.focal(H)
        col = np.rint(f * q[:, 0] / q[:, 2] + 0.5 * W - 0.5).astype(np.int64)
        row = np.rint(0.5 * H - 0.5 - f * q[:, 1] / q[:, 2]).astype(np.int64)
        inside = (col >= 0) & (col < W) & (row >= 0) & (row < H) & (q[:, 2] > 0)
        D = np.zeros((H, W))
        D[row[inside], col[inside]] = q[inside, 2]
        images.append(D)
    return images


def write_depth_capture(
    out_dir,
    scans: Sequence[tuple[str, ScanResult]],
    cameras: Sequence[Camera],
    resolution: tuple[int, int] = DEFAULT_RESOLUTION,
) -> str:
    """Write scans as a depth capture: 16-bit PNG depth images per camera and frame, and the cameras JSON.

    Layout of ``out_dir``: ``cam{k}/{frame}.png`` and ``cameras.json``
    (:func:`transplant.io.capture.load_cameras` reads it). One depth step is
    the largest depth over 65000, so the quantisation error stays below
    1/130000 of the farthest depth.

    Parameters
    ----------
    out_dir : path-like
    scans : sequence of (str, ScanResult)
        Frame name and its scan by ``cameras`` (:func:`scan`, no outliers).
    cameras : sequence of Camera
    resolution : (int, int)

    Returns
    -------
    str
        The images' path pattern, ``out_dir/{camera}/{frame}.png``.
    """
    from pathlib import Path

    from PIL import Image

    from transplant.io.capture import write_cameras
    from transplant.io.meshio import atomic_path

    out = Path(out_dir)
    frames = [(name, depth_images(res, cameras, resolution)) for name, res in scans]
    top = max(max(float(D.max()) for D in images) for _, images in frames)
    scale = max(top, 1e-300) / 65000.0
    names = [f"cam{k}" for k in range(len(cameras))]
    for name, images in frames:
        for cam_name, D in zip(names, images):
            raw = np.rint(D / scale).astype(np.uint16)
            path = out / cam_name / f"{name}.png"
            with atomic_path(path) as tmp:
                Image.fromarray(raw).save(tmp, format="PNG")
    write_cameras(out / "cameras.json", [depth_camera(c, resolution, scale, n) for c, n in zip(cameras, names)])
    return str(out / "{camera}" / "{frame}.png")
