"""Tests of the virtual range scanner (transplant.demo.scanner)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from transplant.demo.animation import make_demo
from transplant.geometry.mesh import bbox_diagonal
from transplant.demo.scanner import Camera, ScanResult, add_outliers, default_cameras, remove_patches, scan


@pytest.fixture(scope="module")
def sphere() -> trimesh.Trimesh:
    return trimesh.creation.icosphere(subdivisions=4, radius=1.0)  # 2562 vertices, 5120 faces


@pytest.fixture(scope="module")
def creature():
    d = make_demo(seed=0, n_frames=2, source_vertices=3000)
    return d.source_frames[1], d.source_faces


def _front_camera(distance: float = 6.0) -> Camera:
    return Camera(center=(0.0, 0.0, distance), look_at=(0.0, 0.0, 0.0), up=(0.0, 1.0, 0.0), fov=25.0)


def _distance_to_mesh(P, V, F):
    import igl

    sq, _, _ = igl.point_mesh_squared_distance(np.asarray(P, float), np.asarray(V, float), np.asarray(F, np.int64))
    return np.sqrt(sq)


def test_noise_free_points_lie_on_the_mesh(sphere, creature):
    for V, F in [(sphere.vertices, sphere.faces), creature]:
        res = scan(V, F, default_cameras(V, n=2), noise=0.0, resolution=(128, 96))
        assert isinstance(res, ScanResult) and len(res.points) > 1000
        assert _distance_to_mesh(res.points, V, F).max() < 1e-9 * bbox_diagonal(V)


def test_only_the_visible_hemisphere_is_scanned(sphere):
    cam = _front_camera(6.0)
    res = scan(sphere.vertices, sphere.faces, [cam], noise=0.0, resolution=(96, 96))
    c = np.asarray(cam.center)
    # A point p of the unit sphere is visible from c iff p . c >= 1 (tangent
    # cone); the 80-degree grazing cut removes a further rim. The faceted
    # sphere deviates from the unit sphere by < 0.2% (icosphere level 4).
    assert (res.points @ c).min() > 1.0 - 0.01
    assert (res.points[:, 2] > 0.1).all()
    # The central pixel sees the pole facing the camera.
    assert res.points[:, 2].max() > 0.99
    # Count against the exact sphere: pixels whose ray meets the unit sphere
    # at incidence below 80 deg. The faceted sphere differs only near the
    # grazing rim (measured 3%); 6% allows for that.
    D = cam.rays((96, 96))
    b = D @ c
    disc = b**2 - (c @ c - 1.0)
    hit = disc > 0
    P = c + (b - np.sqrt(np.where(hit, disc, 0.0)))[:, None] * D
    incidence = np.degrees(np.arccos(np.clip(-np.einsum("ij,ij->i", P, D), -1.0, 1.0)))
    expected = int((hit & (incidence < 80.0)).sum())
    assert abs(len(res.points) - expected) < 0.06 * expected


def test_normals_face_the_camera_and_match_the_surface(sphere):
    cam = _front_camera()
    res = scan(sphere.vertices, sphere.faces, [cam], noise=0.0, resolution=(96, 96))
    np.testing.assert_allclose(np.linalg.norm(res.normals, axis=1), 1.0, atol=1e-12)
    to_cam = res.viewpoints - res.points
    assert (np.einsum("ij,ij->i", res.normals, to_cam) > 0).all()
    # Interpolated vertex normals of a level-4 icosphere are within ~2 deg of
    # the exact sphere normal p / |p|.
    exact = res.points / np.linalg.norm(res.points, axis=1, keepdims=True)
    assert np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", res.normals, exact), -1, 1))).max() < 3.0
    # Grazing hits are dropped: ray-to-normal angle below 80 deg (+ facet tolerance).
    rays = res.points - res.viewpoints
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    assert np.degrees(np.arccos(-np.einsum("ij,ij->i", rays, exact))).max() < 82.0


def test_normals_can_be_switched_off_and_noised(sphere):
    cam = _front_camera()
    res = scan(sphere.vertices, sphere.faces, [cam], noise=0.0, normals=False, resolution=(64, 64))
    assert res.normals is None
    base = scan(sphere.vertices, sphere.faces, [cam], noise=0.0, resolution=(64, 64))
    noisy = scan(sphere.vertices, sphere.faces, [cam], noise=0.0, resolution=(64, 64), normal_noise=0.05, rng=7)
    ang = np.arccos(np.clip(np.einsum("ij,ij->i", base.normals, noisy.normals), -1, 1))
    # Tilt of a 2-D Gaussian of sigma 0.05 rad: mean sigma sqrt(pi/2) ~ 0.063.
    assert 0.04 < ang.mean() < 0.08


def test_depth_noise_is_along_the_ray_with_requested_sigma(creature):
    V, F = creature
    cams = default_cameras(V, n=2)
    clean = scan(V, F, cams, noise=0.0, resolution=(128, 96))
    noisy = scan(V, F, cams, noise=0.002, rng=np.random.default_rng(7), resolution=(128, 96))
    assert len(clean.points) == len(noisy.points)  # noise does not change which pixels hit
    delta = noisy.points - clean.points
    ray = clean.points - clean.viewpoints
    ray /= np.linalg.norm(ray, axis=1, keepdims=True)
    along = np.einsum("ij,ij->i", delta, ray)
    np.testing.assert_allclose(delta, along[:, None] * ray, atol=1e-12)
    sigma = 0.002 * bbox_diagonal(V)
    # Sample std of > 5000 Gaussian draws: relative standard error < 1%.
    assert abs(along.std() / sigma - 1.0) < 0.05
    assert abs(along.mean()) < 0.05 * sigma


def test_reproducible_with_seeded_generator(creature):
    V, F = creature
    cams = default_cameras(V, n=1)
    a = scan(V, F, cams, noise=0.001, rng=np.random.default_rng(7), resolution=(64, 48))
    b = scan(V, F, cams, noise=0.001, rng=np.random.default_rng(7), resolution=(64, 48))
    c = scan(V, F, cams, noise=0.001, rng=np.random.default_rng(8), resolution=(64, 48))
    np.testing.assert_array_equal(a.points, b.points)
    assert not np.array_equal(a.points, c.points)


def test_matches_reference_ray_caster_with_occlusion():
    # Two spheres, one hiding part of the other: compare the first hits with
    # trimesh's independent (rtree, no embree) ray-triangle intersector.
    s1 = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
    s2 = trimesh.creation.icosphere(subdivisions=2, radius=0.5)
    s2.apply_translation((0.6, 0.2, 1.4))
    mesh = trimesh.util.concatenate([s1, s2])
    cam = Camera(center=(0.3, 0.5, 6.0), look_at=(0.0, 0.0, 0.0), up=(0.0, 1.0, 0.0), fov=30.0)
    res = scan(mesh.vertices, mesh.faces, [cam], noise=0.0, resolution=(48, 40), max_angle=90.0)
    D = cam.rays((48, 40))
    O = np.broadcast_to(np.asarray(cam.center), D.shape)
    loc, idx_ray, _ = trimesh.ray.ray_triangle.RayMeshIntersector(mesh).intersects_location(O, D, multiple_hits=False)
    # Rays through shared edges may be counted differently: allow 1% of hits.
    assert abs(len(loc) - len(res.points)) <= 0.01 * len(loc)
    from scipy.spatial import cKDTree

    d_ours, _ = cKDTree(loc).query(res.points)
    # Same first hit up to trimesh's float tolerance (~1e-6 of the scene size).
    assert np.quantile(d_ours, 0.99) < 1e-5
    # Occlusion: no point of the big sphere hidden behind the small one.
    hidden = (np.linalg.norm(res.points, axis=1) < 1.0 + 1e-9) & (
        np.linalg.norm(res.points - (0.6, 0.2, 1.4), axis=1) > 0.5 + 1e-6
    )
    seg = res.points[hidden] - np.asarray(cam.center)
    c2 = np.asarray((0.6, 0.2, 1.4)) - np.asarray(cam.center)
    t = np.clip((seg @ c2) / np.einsum("ij,ij->i", seg, seg), 0, 1)
    closest = np.asarray(cam.center) + t[:, None] * seg
    # Segment camera->point passes farther than the small sphere's inscribed radius.
    inscribed = 0.5 * np.cos(np.deg2rad(20.0))
    assert (np.linalg.norm(closest - (0.6, 0.2, 1.4), axis=1) > inscribed).all()


def test_viewpoints_and_multiple_cameras(sphere):
    cams = default_cameras(sphere.vertices, n=3)
    res = scan(sphere.vertices, sphere.faces, cams, noise=0.0, resolution=(64, 64))
    centres = {tuple(c.center) for c in cams}
    assert {tuple(v) for v in np.unique(res.viewpoints, axis=0)} == centres
    one = scan(sphere.vertices, sphere.faces, cams[:1], noise=0.0, resolution=(64, 64))
    # Three cameras 120 deg apart see more of the sphere than one: compare
    # covered directions on a coarse grid of the sphere's vertices.
    def covered(P):
        from scipy.spatial import cKDTree

        return len(np.unique(cKDTree(sphere.vertices).query(P)[1]))

    assert covered(res.points) > 2.0 * covered(one.points)


def test_default_cameras_geometry():
    V = np.random.default_rng(7).normal(size=(500, 3)) * (0.3, 0.5, 2.0)
    diag = bbox_diagonal(V)
    centre = 0.5 * (V.min(axis=0) + V.max(axis=0))
    for n in (1, 2, 3):
        cams = default_cameras(V, n=n)
        assert len(cams) == n
        for c in cams:
            assert np.linalg.norm(np.subtract(c.center, centre)) == pytest.approx(2.5 * diag)
            np.testing.assert_allclose(c.look_at, centre)
            # Up is the long (z) axis of the point cloud.
            assert abs(np.asarray(c.up) @ (0.0, 0.0, 1.0)) > 0.95
    # Deterministic.
    assert default_cameras(V, n=2) == default_cameras(V, n=2)


@pytest.mark.parametrize("n", [0, 4, 1.5])
def test_default_cameras_rejects_bad_count(n):
    with pytest.raises(ValueError, match="cameras"):
        default_cameras(np.eye(3), n=n)


def test_scan_error_paths(sphere):
    V, F = sphere.vertices, sphere.faces
    cam = _front_camera()
    with pytest.raises(ValueError, match="vertices"):
        scan(np.zeros((0, 3)), F, [cam])
    with pytest.raises(ValueError, match="faces"):
        scan(V, np.zeros((0, 3), dtype=np.int64), [cam])
    with pytest.raises(ValueError, match="face indices"):
        scan(V, F + len(V), [cam])
    with pytest.raises(ValueError, match="no cameras"):
        scan(V, F, [])
    with pytest.raises(ValueError, match="noise"):
        scan(V, F, [cam], noise=-0.01)
    with pytest.raises(ValueError, match="resolution"):
        scan(V, F, [cam], resolution=(0, 10))
    with pytest.raises(ValueError, match="max_angle"):
        scan(V, F, [cam], max_angle=0.0)
    with pytest.raises(ValueError, match="holes"):
        scan(V, F, [cam], holes=1.0)
    with pytest.raises(ValueError, match="hole_radius"):
        scan(V, F, [cam], holes=0.1, hole_radius=0.0)
    with pytest.raises(ValueError, match="outliers"):
        scan(V, F, [cam], outliers=-0.1)
    with pytest.raises(ValueError, match="radius"):
        remove_patches(V, 0.1, -1.0, np.random.default_rng(0))
    with pytest.raises(ValueError, match="count"):
        add_outliers(V, -1, np.random.default_rng(0))
    with pytest.raises(ValueError, match="up"):
        Camera(center=(0, 0, 5), look_at=(0, 0, 0), up=(0, 0, 1))
    with pytest.raises(ValueError, match="fov"):
        Camera(center=(0, 0, 5), look_at=(0, 0, 0), up=(0, 1, 0), fov=180.0)


def test_holes_remove_exact_fractions_in_patches(sphere):
    """20% of the points go, in a few ball-shaped patches, not scattered."""
    V, F = sphere.vertices, sphere.faces
    cam = _front_camera()
    full = scan(V, F, [cam], noise=0.0, resolution=(96, 96))
    holed = scan(V, F, [cam], noise=0.0, resolution=(96, 96), holes=0.2, hole_radius=0.1, rng=3)
    n = len(full.points)
    assert len(holed.points) == n - round(0.2 * n)
    # the removed points are the full scan's points not in the holed one
    from scipy.spatial import cKDTree

    d, _ = cKDTree(holed.points).query(full.points)
    removed = full.points[d > 1e-12]
    assert len(removed) == round(0.2 * n)
    # patches: a removed point's nearest removed neighbour is as close as in the full scan,
    # whereas 20% scattered points would be about 2.2x (1/sqrt(0.2)) farther apart
    dr, _ = cKDTree(removed).query(removed, k=2)
    df, _ = cKDTree(full.points).query(full.points, k=2)
    assert np.median(dr[:, 1]) < 1.2 * np.median(df[:, 1])
    # each patch spans at most 2 radii (0.1 x diagonal 3.46): few patches for 20% of a hemisphere
    assert np.ptp(removed, axis=0).max() > 0.35
    np.testing.assert_array_equal(holed.points, scan(V, F, [cam], noise=0.0, resolution=(96, 96), holes=0.2, hole_radius=0.1, rng=3).points)


def test_outliers_fill_the_bounding_box(sphere):
    V, F = sphere.vertices, sphere.faces
    cam = _front_camera()
    clean = scan(V, F, [cam], noise=0.0, resolution=(64, 64))
    dirty = scan(V, F, [cam], noise=0.0, resolution=(64, 64), outliers=0.1, rng=5)
    k = round(0.1 * len(clean.points))
    assert len(dirty.points) == len(clean.points) + k
    extra = dirty.points[-k:]
    assert (extra >= V.min(axis=0)).all() and (extra <= V.max(axis=0)).all()
    np.testing.assert_allclose(np.linalg.norm(dirty.normals[-k:], axis=1), 1.0)
    # uniform in the box: far from the unit sphere on average
    assert np.abs(np.linalg.norm(extra, axis=1) - 1.0).mean() > 0.2
    assert dirty.viewpoints.shape == dirty.points.shape
