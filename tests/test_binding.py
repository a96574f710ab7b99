"""Tests of transplant.transfer.binding (paper Sec. 4.2, binding of V_C to M_R)."""

import numpy as np
import pytest
import trimesh

from transplant.transfer.binding import Binding, bind
from transplant.demo.animation import make_demo
from transplant.geometry.mesh import bbox_diagonal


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
    from transplant.demo.parts import Gait, PartsDemo, quadruped, skeleton_mesh, skin, without
    from transplant.demo.parts import _rotation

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
    from transplant.transfer.binding import correspondence_tests, medial_radius
    from transplant.geometry.mesh import vertex_normals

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


# ---------------------------------------------------------------- the compiled rule against the vectorised one


def _reference_medial_radius(V, N, exclude=0.0, max_iterations=50):
    """The shrinking-ball loop of binding.medial_radius written with a scipy k-d tree, all vertices per step."""
    from scipy.spatial import cKDTree

    diag = float(np.linalg.norm(V.max(axis=0) - V.min(axis=0)))
    r = np.full(len(V), diag)
    tree = cKDTree(V)
    excl = np.broadcast_to(np.asarray(exclude, dtype=np.float64), (len(V),))
    active = np.flatnonzero(np.linalg.norm(N, axis=1) > 0)
    k = min(8, len(V))
    for _ in range(max_iterations):
        if not len(active):
            break
        d, J = tree.query(V[active] - r[active, None] * N[active], k=k)
        d, J = d.reshape(len(active), k), J.reshape(len(active), k)
        far = np.linalg.norm(V[J] - V[active, None, :], axis=2) >= np.maximum(excl[active, None], 1e-300)
        first = np.argmax(far, axis=1)
        rows = np.arange(len(active))
        d, j = np.where(far.any(axis=1), d[rows, first], np.inf), J[rows, first]
        inside = d < r[active] * (1.0 - 1e-9)
        a, u = active[inside], V[j[inside]]
        depth = 2.0 * np.einsum("ij,ij->i", V[a] - u, N[a])
        r_new = np.einsum("ij,ij->i", u - V[a], u - V[a]) / np.maximum(depth, 1e-300)
        r[a] = np.minimum(r[a], r_new)
        active = a
    return r


def _reference_tests(V_R, F_R, V_T, F_T, max_distance=0.5, max_angle=60.0, max_jump=3.0, min_consistent=0.5, rings=3):
    """binding.correspondence_tests with numpy and scipy.sparse only (edge arrays, k-ring matrix indexed by pairs)."""
    import scipy.sparse as sp

    from transplant.transfer.binding import _closest
    from transplant.geometry.mesh import edges, vertex_normals

    nt = len(V_T)
    dist, tri, bary, _ = _closest(V_R, F_R, V_T)
    NT, NR = vertex_normals(V_T, F_T), vertex_normals(V_R, F_R)
    corners = F_R[tri]
    nR = np.einsum("ck,cka->ca", bary, NR[corners])
    nR /= np.maximum(np.linalg.norm(nR, axis=1, keepdims=True), 1e-300)
    E = edges(F_T)
    elen = np.linalg.norm(V_T[E[:, 0]] - V_T[E[:, 1]], axis=1)
    deg = np.bincount(E.ravel(), minlength=nt).astype(np.float64)
    h_T = np.bincount(E.ravel(), weights=np.repeat(elen, 2), minlength=nt) / np.maximum(deg, 1.0)
    lfs = np.maximum(_reference_medial_radius(V_T, NT, 2.0 * h_T), h_T)
    near = dist <= max_distance * lfs
    normal = np.einsum("ij,ij->i", NT, nR) >= np.cos(np.radians(max_angle))
    a, b = np.concatenate([E[:, 0], E[:, 1]]), np.concatenate([E[:, 1], E[:, 0]])
    gap = np.concatenate([elen, elen])
    tri_e = V_R[F_R]
    h_R = np.mean(np.linalg.norm(tri_e - np.roll(tri_e, 1, axis=1), axis=2), axis=1)[tri]
    P = np.einsum("ck,cka->ca", bary, V_R[corners])
    jump = np.linalg.norm(P[a] - P[b], axis=1) <= max_jump * (gap + h_R[a])
    ER = edges(F_R)
    n = len(V_R)
    A = sp.coo_matrix((np.ones(2 * len(ER), dtype=bool), (np.r_[ER[:, 0], ER[:, 1]], np.r_[ER[:, 1], ER[:, 0]])), shape=(n, n))
    A = (A + sp.identity(n, dtype=bool, format="csr")).tocsr()
    R = A
    for _ in range(rings - 1):
        R = (R @ A).astype(bool)
    R = R.tocsr()
    close = np.zeros(len(a), dtype=bool)
    for i in range(3):
        for j in range(3):
            close |= np.asarray(R[corners[a, i], corners[b, j]]).ravel()
    close |= gap > (rings - 1) * h_R[a]
    agree = near[b] & normal[b] & jump & close
    frac = np.bincount(a, weights=agree.astype(np.float64), minlength=nt) / np.maximum(deg, 1.0)
    return dist, tri, bary, lfs, near, normal, frac >= min_consistent


def _same_rule(V_R, F_R, V_T, F_T, ties=False):
    """The tests of both implementations agree; ``ties``: a regular mesh, whose points equidistant from a
    ball's centre may be taken in another order (the radii then differ by rounding)."""
    from transplant.transfer.binding import correspondence_tests

    new = correspondence_tests(V_R, F_R, V_T, F_T)
    ref = _reference_tests(V_R, F_R, V_T, F_T)
    for name, want in zip(("distance", "triangles", "barycentric", "feature_size", "near", "normal", "consistent"), ref):
        if ties and name == "feature_size":
            np.testing.assert_allclose(new.feature_size, want, rtol=1e-12)
        else:
            np.testing.assert_array_equal(getattr(new, name), want, err_msg=name)
    return new


def _demo_target():
    d = make_demo(seed=0, n_frames=2, source_vertices=3000, target_factor=3.0)
    return d.true_correspondence(), d.source_faces, d.target_rest, d.target_faces


def test_compiled_rule_equals_vectorised_rule(setup, glued_leg):
    from scipy.spatial import cKDTree

    # the same feature sizes (bit for bit), tests and therefore driving set on every pair of the tests and the
    # workflow's demo target (9000 vertices, the size the resource bench splits to 576K and 2.3M)
    d, MR, _ = setup
    s = trimesh.creation.icosphere(4, radius=2.0)
    V, F = np.asarray(s.vertices), np.asarray(s.faces)
    pairs = [
        (MR, d.source_faces, d.target_rest, d.target_faces, False),
        (glued_leg.source_frames[0], glued_leg.source_faces, glued_leg.target_rest, glued_leg.target_faces, False),
        (V + [0.4, 0.0, 0.0], F, V, F, True),
        (V, F[:, ::-1], V, F, True),
        (*_demo_target(), False),
    ]
    for V_R, F_R, V_T, F_T, ties in pairs:
        t = _same_rule(V_R, F_R, V_T, F_T, ties)
        if t.passed.any():
            b = bind(V_R, F_R, V_T, F_T)
            _, nearest = cKDTree(V_T).query(V_R)
            want = np.unique(nearest)
            want = want[t.passed[want]]
            np.testing.assert_array_equal(b.vertices, want)
            np.testing.assert_array_equal(b.triangles, t.triangles[want])
            np.testing.assert_array_equal(b.barycentric, t.barycentric[want])


def test_medial_radius_equals_the_scipy_loop():
    # thin and thick parts, no exclusion and a per-vertex one, a few steps only; the regular shapes jittered, so
    # that no two points are equidistant from a centre (which the two searches may take in either order)
    from transplant.transfer.binding import medial_radius
    from transplant.geometry.mesh import vertex_normals

    rng = np.random.default_rng(3)
    c = trimesh.creation.cylinder(radius=0.1, height=4.0, sections=48).subdivide()
    Vc, Fc = np.asarray(c.vertices) + rng.normal(scale=1e-3, size=c.vertices.shape), np.asarray(c.faces)
    s = trimesh.creation.icosphere(3, radius=2.0)
    Vs, Fs = np.asarray(s.vertices) + rng.normal(scale=1e-2, size=s.vertices.shape), np.asarray(s.faces)
    Nc = vertex_normals(Vc, Fc)
    for V, N, excl, steps in ((Vc, Nc, 0.02, 50), (Vc, Nc, 0.0, 50), (Vs, vertex_normals(Vs, Fs), 0.3, 50),
                              (Vc, Nc, np.linspace(0.0, 0.1, len(Vc)), 3)):
        np.testing.assert_array_equal(medial_radius(V, N, excl, max_iterations=steps),
                                      _reference_medial_radius(V, N, excl, steps))
    # a vertex without a normal keeps the diagonal; a single point
    N0 = Nc.copy()
    N0[5] = 0.0
    r = medial_radius(Vc, N0, 0.02)
    assert r[5] == pytest.approx(np.linalg.norm(Vc.max(axis=0) - Vc.min(axis=0)))
    np.testing.assert_array_equal(r, _reference_medial_radius(Vc, N0, 0.02))
    assert medial_radius(np.zeros((1, 3)), np.array([[0.0, 0.0, 1.0]])).tolist() == [0.0]


def test_edges_and_rings():
    from transplant.transfer.binding import _edges, _hops
    from transplant.geometry.mesh import edges

    d = make_demo(seed=1, n_frames=2, source_vertices=400)
    F = d.target_faces
    np.testing.assert_array_equal(_edges(F, len(d.target_rest)), edges(F))
    R = _hops(d.source_faces, len(d.source_frames[0]), 3)
    assert R.has_sorted_indices and (np.diff(R.indptr) > 0).all() and R.diagonal().all()
