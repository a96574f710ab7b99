"""Tests for transplant.pointcloud."""

import numpy as np
import pytest

from scipy.spatial import cKDTree

from transplant.pointcloud import (
    estimate_normals,
    mean_spacing,
    poisson_disk_subsample,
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
    ],
)
def test_errors(call):
    with pytest.raises(ValueError):
        call()
