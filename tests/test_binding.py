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


# ---------------------------------------------------------------- the binding rule on shapes that differ


@pytest.fixture(scope="module")
def glued_leg():
    """A registration gone wrong: M_R is the trunkless elephant with its front-left leg swung
    forward against the trunk of the target (the elephant at rest). Parts of both are known."""
    from transplant.demo_parts import Gait, PartsDemo, quadruped, skeleton_mesh, skin, without
    from transplant.demo_parts import _rotation

    E = quadruped("elephant")
    S = without(E, "trunk")
    Vs, Fs = skeleton_mesh(S, 1500, 50)
    Vt, Ft = skeleton_mesh(E, 2500, 50)
    Ws, Wt = S.weights(Vs), E.weights(Vt)
    MR = skin(S, Vs, Ws, {"leg_fl_upper": _rotation((1, 0, 0), np.deg2rad(-55.0))})
    return PartsDemo(Fs, MR[None], Ft, Vt, Vt[None], Ws, Wt, S, E, Gait())


def _wrong(d, b):
    tp, sp = d.target_parts, d.source_triangle_parts()
    return [int(v) for v, t in zip(b.vertices, b.triangles) if not (tp[v] & sp[t])]


def test_rule_never_binds_a_part_to_another(glued_leg):
    d = glued_leg
    MR, F = d.source_frames[0], d.source_faces
    trunk = d.unmatched_target_vertices()
    assert len(trunk) > 50
    paper = bind(MR, F, d.target_rest)
    # the paper's rule ties trunk vertices to the leg that lies against it (the tear of the issue)
    assert len(_wrong(d, paper)) >= 5 and len(np.intersect1d(paper.vertices, trunk)) >= 5
    b = bind(MR, F, d.target_rest, d.target_faces)
    assert _wrong(d, b) == []
    assert len(np.intersect1d(b.vertices, trunk)) == 0
    # the rest of the body stays driven: at least 90% of the paper's driving set
    assert len(b) >= 0.9 * len(paper)
    assert set(b.vertices) <= set(paper.vertices)


def test_rule_keeps_a_corresponding_target(setup):
    # the demo pair with the true correspondence as M_R: (almost) every candidate binds
    d, MR, b = setup
    ruled = bind(MR, d.source_faces, d.target_rest, d.target_faces)
    assert len(ruled) >= 0.98 * len(b)
    P = ruled.positions(MR)
    diag = bbox_diagonal(MR)
    assert np.linalg.norm(P - d.target_rest[ruled.vertices], axis=1).max() < 0.02 * diag


def test_each_test_of_the_rule():
    from transplant.binding import correspondence_tests, medial_radius
    from transplant.mesh import vertex_normals

    # medial radius: a sphere's inner ball is the sphere itself; a thin cylinder's its radius
    s = trimesh.creation.icosphere(4, radius=2.0)
    V, F = np.asarray(s.vertices), np.asarray(s.faces)
    h = np.linalg.norm(V[F[:, 0]] - V[F[:, 1]], axis=1).mean()
    assert np.median(medial_radius(V, V / 2.0)) == pytest.approx(2.0, rel=1e-9)  # exact normals: exact
    # vertex normals are off by up to 0.3 degrees, which tilts the ball; neighbours within 2 edges are ignored
    r = medial_radius(V, vertex_normals(V, F), 2.0 * h)
    assert np.median(r) == pytest.approx(2.0, rel=0.1) and r.min() > 1.6 and r.max() <= 2.0 + 1e-9
    c = trimesh.creation.cylinder(radius=0.1, height=4.0, sections=48)
    c = c.subdivide().subdivide()
    Vc, Fc = np.asarray(c.vertices), np.asarray(c.faces)
    rc = medial_radius(Vc, vertex_normals(Vc, Fc), 0.02)
    side = np.abs(Vc[:, 2]) < 1.5
    assert np.median(rc[side]) == pytest.approx(0.1, rel=0.2)
    # distance: a copy of the sphere moved off by more than half its radius fails, by less passes
    for shift, expect in ((0.4, True), (1.4, False)):
        t = correspondence_tests(V + [shift, 0.0, 0.0], F, V, F)
        opposite = V[:, 0] < -1.9  # where the moved copy is farthest
        assert t.near[opposite].all() == expect
    # normals: an inside-out M_R fails the normal test everywhere, the distance test nowhere
    t = correspondence_tests(V, F[:, ::-1], V, F)
    assert not t.normal.any() and t.near.all() and not t.passed.any()
    with pytest.raises(ValueError, match="binding tests"):
        bind(V, F[:, ::-1], V, F)
    with pytest.raises(ValueError, match="F_T"):
        bind(V, F, V, F + len(V))
