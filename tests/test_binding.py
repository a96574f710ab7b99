"""Tests of transplant.binding (paper Sec. 4.2, binding of V_C to M_R)."""

import numpy as np
import pytest
import trimesh

from transplant.binding import Binding, bind
from transplant.demo import make_demo
from transplant.mesh import bbox_diagonal


@pytest.fixture(scope="module")
def setup():
    d = make_demo(seed=0, n_frames=3, source_vertices=400)
    MR = d.true_correspondence()
    return d, MR, bind(MR, d.source_faces, d.target_rest)


def test_single_triangle_exact():
    V_R = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    F_R = np.array([[0, 1, 2]])
    V_T = np.array([[0.2, 0.3, 0.5], [0.0, 0.0, 0.1], [2.0, 2.0, 0.0], [1.0, 0.0, -0.2]])
    b = bind(V_R, F_R, V_T)
    # nearest target vertex of (0,0,0) is 1, of (1,0,0) is 3, of (0,1,0) is 0
    np.testing.assert_array_equal(b.vertices, [0, 1, 3])
    np.testing.assert_array_equal(b.triangles, [0, 0, 0])
    # closest points: projections onto z = 0, all inside the triangle
    np.testing.assert_allclose(b.barycentric, [[0.5, 0.2, 0.3], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], atol=1e-12)
    np.testing.assert_allclose(b.positions(V_R), [[0.2, 0.3, 0], [0, 0, 0], [1, 0, 0]], atol=1e-12)


def test_driving_set_is_nearest_target_vertices(setup):
    d, MR, b = setup
    # brute force nearest target vertex of every M_R vertex
    D = ((MR[:, None, :] - d.target_rest[None, :, :]) ** 2).sum(axis=2)
    np.testing.assert_array_equal(b.vertices, np.unique(D.argmin(axis=1)))
    assert len(b) == b.vertices.size == len(np.unique(b.vertices))


def test_bound_points_are_closest_points(setup):
    d, MR, b = setup
    # independent closest-point query (trimesh, its own implementation)
    tm = trimesh.Trimesh(MR, d.source_faces, process=False)
    closest, dist, _ = trimesh.proximity.closest_point(tm, d.target_rest[b.vertices])
    P = b.positions(MR)
    # both are exact closest points; they can differ only by rounding (or at
    # ties between equidistant triangles, where the distance still agrees)
    diag = bbox_diagonal(MR)
    ours = np.linalg.norm(P - d.target_rest[b.vertices], axis=1)
    # the bound point is never farther than trimesh's closest point (whose
    # candidate search can miss the nearest triangle by ~1e-8 of the diagonal)
    assert (ours <= dist + 1e-9 * diag).all()
    assert np.median(np.abs(ours - dist)) <= 1e-12 * diag
    assert np.median(np.linalg.norm(P - closest, axis=1)) <= 1e-9 * diag
    assert (b.barycentric >= 0).all()
    np.testing.assert_allclose(b.barycentric.sum(axis=1), 1.0)
    np.testing.assert_array_equal(b.corners, d.source_faces[b.triangles])


def test_positions_follow_affine_motion(setup):
    _, MR, b = setup
    A = np.array([[1.2, 0.1, 0.0], [0.0, 0.9, 0.3], [0.2, 0.0, 1.1]])
    t = np.array([0.5, -1.0, 2.0])
    # barycentric interpolation commutes with affine maps (weights sum to one)
    np.testing.assert_allclose(b.positions(MR @ A.T + t), b.positions(MR) @ A.T + t, atol=1e-12)


def test_save_load_roundtrip(setup, tmp_path):
    _, MR, b = setup
    path = tmp_path / "sub" / "binding.npz"
    b.save(path)
    b2 = Binding.load(path)
    for name in ("vertices", "triangles", "barycentric", "corners"):
        np.testing.assert_array_equal(getattr(b2, name), getattr(b, name))
    assert (b2.n_reference, b2.n_target) == (b.n_reference, b.n_target)
    assert [p.name for p in path.parent.iterdir()] == ["binding.npz"]  # no temporary left behind


def test_errors(setup, tmp_path):
    d, MR, b = setup
    with pytest.raises(ValueError, match="does not exist"):
        Binding.load(tmp_path / "missing.npz")
    np.savez(tmp_path / "other.npz", vertices=b.vertices)
    with pytest.raises(ValueError, match="lacks"):
        Binding.load(tmp_path / "other.npz")
    with pytest.raises(ValueError, match="sum to 1"):
        Binding(b.vertices, b.triangles, 2.0 * b.barycentric, b.corners, b.n_reference, b.n_target)
    with pytest.raises(ValueError, match="inconsistent"):
        Binding(b.vertices[:-1], b.triangles, b.barycentric, b.corners, b.n_reference, b.n_target)
    with pytest.raises(ValueError, match="outside"):
        Binding(b.vertices, b.triangles, b.barycentric, b.corners, b.n_reference, int(b.vertices.max()))
    with pytest.raises(ValueError, match="corners outside"):
        Binding(b.vertices, b.triangles, b.barycentric, b.corners, int(b.corners.max()), b.n_target)
    with pytest.raises(ValueError, match="V_frame"):
        b.positions(MR[:-1])
    with pytest.raises(ValueError, match="V_R"):
        bind(MR[:, :2], d.source_faces, d.target_rest)
    with pytest.raises(ValueError, match="NaN"):
        bind(MR, d.source_faces, np.full_like(d.target_rest, np.nan))
    with pytest.raises(ValueError, match="F_R"):
        bind(MR, d.source_faces.astype(float), d.target_rest)
    with pytest.raises(ValueError, match="outside"):
        bind(MR, d.source_faces + 1, d.target_rest)
