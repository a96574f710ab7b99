"""Tests for transplant.geometry.pointcloud."""

import numpy as np
import pytest

from scipy.spatial import cKDTree

from transplant.geometry.pointcloud import (
    estimate_normals,
    mean_spacing,
    poisson_disk_subsample,
    sparse_frames,
    voxel_average,
    voxel_subsample,
)


def test_mean_spacing_grid():
    g = np.stack(np.meshgrid(np.arange(5.0), np.arange(5.0), [0.0]), -1).reshape(-1, 3)
    assert mean_spacing(g) == pytest.approx(1.0)
    assert mean_spacing(0.5 * g, k=1) == pytest.approx(0.5)


def test_plane_normals_toward_viewpoint():
    rng = np.random.default_rng(7)
    P = np.c_[rng.uniform(-1, 1, (500, 2)), np.zeros(500)]
    N = estimate_normals(P, viewpoint=[0.0, 0.0, -5.0])
    np.testing.assert_allclose(N, np.tile([0.0, 0.0, -1.0], (500, 1)), atol=1e-9)
    Nv = estimate_normals(P, viewpoint=np.tile([0.0, 0.0, 5.0], (500, 1)))
    np.testing.assert_allclose(Nv[:, 2], 1.0, atol=1e-9)


def test_sphere_and_torus_normals_outward_without_viewpoint():
    rng = np.random.default_rng(7)
    P = rng.normal(size=(3000, 3))
    P /= np.linalg.norm(P, axis=1, keepdims=True)
    N = estimate_normals(P, k=12)
    # PCA on 12 neighbours of a unit sphere sampled at ~0.03 spacing: the
    # measured worst error is 5 deg (irregular random neighbourhoods)
    assert np.einsum("ij,ij->i", N, P).min() > np.cos(np.radians(6))
    u, v = rng.uniform(0, 2 * np.pi, (2, 4000))
    Nt = np.stack([np.cos(v) * np.cos(u), np.cos(v) * np.sin(u), np.sin(v)], 1)
    Pt = np.stack([np.cos(u), np.sin(u), 0 * u], 1) + 0.4 * Nt
    Ne = estimate_normals(Pt, k=12)
    # consistent (MST propagation) and outward: no normal flipped
    assert np.einsum("ij,ij->i", Ne, Nt).min() > 0.9


def test_voxel_subsample():
    rng = np.random.default_rng(7)
    P = rng.uniform(0, 1, (5000, 3))
    idx = voxel_subsample(P, 0.25)
    assert idx.size == 64 and np.all(np.diff(idx) > 0)
    cells = np.floor((P[idx] - P.min(0)) / 0.25).astype(int)
    assert len({tuple(c) for c in cells}) == 64


def test_poisson_disk_subsample_is_a_maximal_separated_set():
    rng = np.random.default_rng(7)
    P = rng.normal(size=(5000, 3))
    P /= np.linalg.norm(P, axis=1, keepdims=True)
    r = 0.1
    idx = poisson_disk_subsample(P, r)
    assert np.all(np.diff(idx) > 0)
    S = P[idx]
    # separated: no two chosen points closer than r
    d, _ = cKDTree(S).query(S, k=2)
    assert d[:, 1].min() >= r * (1 - 1e-9)
    # maximal: every input point is within r of a chosen point
    d, _ = cKDTree(S).query(P, k=1)
    assert d.max() < r
    # a unit sphere holds at most ~4 pi / (pi (r/2)^2 * 0.9) disks of radius r/2
    assert 0.3 * 4 / (0.25 * r * r) < idx.size < 4 / (0.9 * 0.25 * r * r)
    np.testing.assert_array_equal(idx, poisson_disk_subsample(P, r))  # seeded
    # far-apart points are all kept
    np.testing.assert_array_equal(poisson_disk_subsample(np.eye(3) * 10, 1.0), [0, 1, 2])


@pytest.mark.parametrize(
    "call",
    [
        lambda: mean_spacing(np.zeros((0, 3))),
        lambda: estimate_normals(np.array([[0, 0, np.nan]] * 5)),
        lambda: estimate_normals(np.zeros((10, 3)), k=2),
        lambda: estimate_normals(np.eye(3) * np.arange(1, 4), viewpoint=np.ones(2)),
        lambda: voxel_subsample(np.ones((4, 3)), 0.0),
        lambda: poisson_disk_subsample(np.ones((4, 3)), -1.0),
        lambda: voxel_average(np.ones((4, 3)), np.ones((4, 3)), 0.0),
        lambda: sparse_frames([]),
        lambda: sparse_frames([10, 20], ratio=1.5),
        lambda: sparse_frames([10, 20], names=["a"]),
        lambda: voxel_average(np.ones((4, 3)), np.ones((3, 3)), 1.0),
        lambda: voxel_average(np.array([[0.0, 0, 0], [1e7, 1e7, 1e7]]), np.ones((2, 3)), 1e-3),
    ],
)
def test_errors(call):
    with pytest.raises(ValueError):
        call()


def _noisy_plane(n, sigma, rng, z0=0.0):
    P = np.column_stack([rng.uniform(0, 1, n), rng.uniform(0, 1, n), z0 + rng.normal(0, sigma, n)])
    return P, np.tile([0.0, 0.0, 1.0], (n, 1))


@pytest.mark.parametrize("z0", [0.0, 0.05])
def test_voxel_average_reduces_noise_without_layer_bias(z0):
    """Depth noise averages out, also where the plane runs along a voxel face.

    200K points with sigma 0.01 in voxels of 0.05 (about 500 points per
    voxel). The grid is anchored at the lowest point, so the plane runs
    0.4-0.5 sigma from a voxel face for both offsets. A plain per-voxel mean
    splits it into layers biased by up to 1.2 sigma (measured); after the
    plane projection the residual must stay below 0.1 sigma (measured 0.07).
    """
    rng = np.random.default_rng(7)
    sigma, h = 0.01, 0.05
    P, N = _noisy_plane(200_000, sigma, rng, z0)
    r = voxel_average(P, N, h)
    assert r.counts.sum() == len(P)
    # about one cluster per voxel column of the 20 x 20 grid
    assert 400 <= len(r.points) <= 480
    dev = r.points[:, 2] - z0
    assert np.abs(dev).max() < 0.1 * sigma
    np.testing.assert_allclose(r.normals, np.tile([0, 0, 1.0], (len(r.points), 1)), atol=1e-12)
    plain = voxel_average(P, N, h, plane_radius=0)
    assert plain.counts.sum() == len(P)
    assert np.abs(plain.points[:, 2] - z0).max() > 0.5 * sigma  # the bias the projection removes


def test_voxel_average_keeps_the_two_sides_of_a_thin_sheet():
    """Two faces 0.2 voxels apart with opposite normals are not averaged into one."""
    rng = np.random.default_rng(7)
    top, ntop = _noisy_plane(5000, 0.0, rng, 0.01)
    bot, nbot = _noisy_plane(5000, 0.0, rng, -0.01)
    P = np.vstack([top, bot])
    N = np.vstack([ntop, -nbot])
    r = voxel_average(P, N, 0.1)
    up = r.normals[:, 2] > 0
    assert up.any() and (~up).any()
    np.testing.assert_allclose(r.points[up, 2], 0.01, atol=1e-9)
    np.testing.assert_allclose(r.points[~up, 2], -0.01, atol=1e-9)
    assert r.counts[up].sum() == 5000 and r.counts[~up].sum() == 5000


def test_voxel_average_of_sparse_points_is_the_identity():
    """Points farther apart than the voxel stay as they are."""
    g = np.stack(np.meshgrid(np.arange(5.0), np.arange(5.0), [0.0]), -1).reshape(-1, 3)
    N = np.tile([0.0, 0.0, 1.0], (len(g), 1))
    r = voxel_average(g + 0.5, N, 0.3)
    assert len(r.points) == len(g) and (r.counts == 1).all()
    np.testing.assert_allclose(np.sort(r.points, axis=0), np.sort(g + 0.5, axis=0), atol=1e-12)


def test_dense_normals_come_from_voxel_means(monkeypatch):
    """The dense-cloud path on a small cloud (the threshold lowered to 1000
    points, PCA blocks of 300): a noisy sphere of 20K points. Every normal
    must point outward and the median lie within 6 degrees of the radius
    (measured 4.3 degrees; per-point PCA 4.9), also with a viewpoint."""
    import transplant.geometry.pointcloud as pc

    rng = np.random.default_rng(7)
    U = rng.normal(size=(20000, 3))
    U /= np.linalg.norm(U, axis=1, keepdims=True)
    P = U * (1.0 + rng.normal(0.0, 0.005, size=(len(U), 1)))
    monkeypatch.setattr(pc, "_NORMAL_CHUNK", 300)
    monkeypatch.setattr(pc, "_ORIENT_MAX", 1000)
    N = estimate_normals(P)
    cos = np.einsum("ij,ij->i", N, U)
    assert (cos > 0).all()
    assert np.degrees(np.arccos(np.clip(np.median(cos), -1, 1))) < 6.0
    Nv = estimate_normals(P, viewpoint=np.zeros(3))  # all normals turned inward
    np.testing.assert_allclose(Nv, -N, atol=1e-12)


def test_sparse_frames_are_flagged_in_the_log(caplog):
    import logging

    counts = [12000, 11800, 10, 12100, 5000]
    names = [f"scans/{i:03d}.ply" for i in range(len(counts))]
    with caplog.at_level(logging.WARNING, logger="transplant.geometry.pointcloud"):
        flagged = sparse_frames(counts, names)
    assert flagged == [2]  # 5000 is above a quarter of the median (11800)
    assert "scans/002.ply has only 10 points" in caplog.text and "median frame" in caplog.text
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="transplant.geometry.pointcloud"):
        # every frame sparse against a 30K-vertex template
        assert sparse_frames([6000, 6100, 5900], names[:3], template_vertices=30000) == [0, 1, 2]
    assert "template" in caplog.text and "scans/001.ply" in caplog.text
