import numpy as np
import pytest
import scipy.sparse as sp

from transplant.geometry import mesh
from transplant.geometry.solve import SPDSolver


def _icosphere():
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=2)
    return np.asarray(m.vertices), np.asarray(m.faces)


def test_cotangent_laplacian_rows_sum_to_zero_and_psd():
    V, F = _icosphere()
    L = mesh.laplacian(mesh.cotangent_weights(V, F))
    assert abs(L.sum(axis=1)).max() < 1e-12
    assert (abs(L - L.T) > 1e-14).nnz == 0
    x = np.random.default_rng(7).normal(size=len(V))
    assert x @ (L @ x) >= 0


def test_cotangent_weights_match_igl_on_good_mesh():
    import igl

    V, F = _icosphere()
    W = mesh.cotangent_weights(V, F, clamp=(0.0, np.inf))
    C = igl.cotmatrix(V, F)  # off-diagonal entries are the cotangent weights
    off = sp.csr_matrix(C - sp.diags(C.diagonal()))
    np.testing.assert_allclose(W.toarray(), off.toarray(), rtol=1e-9, atol=1e-12)


def test_negative_weights_are_clamped():
    # a flat quad split along its long diagonal has an obtuse angle -> negative cot weight
    V = np.array([[0, 0, 0], [4, 0, 0], [4.2, 1, 0], [0.2, 1, 0]], dtype=float)
    V = np.vstack([V, [[2, 0.5, 1.0]]])
    F = np.array([[0, 1, 2], [0, 2, 3], [0, 4, 1], [1, 4, 2], [2, 4, 3], [3, 4, 0]])
    W = mesh.cotangent_weights(V, F)
    assert W.data.min() > 0


def test_vertex_normals_point_outward_on_sphere():
    V, F = _icosphere()
    N = mesh.vertex_normals(V, F)
    assert (np.einsum("ij,ij->i", N, V / np.linalg.norm(V, axis=1, keepdims=True)) > 0.99).all()


def test_validate_mesh_errors():
    V, F = _icosphere()
    mesh.validate_mesh(V, F)
    with pytest.raises(ValueError, match="isolated"):
        mesh.validate_mesh(np.vstack([V, [[5, 5, 5]]]), F, "tpl.ply")
    Vn = V.copy()
    Vn[0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        mesh.validate_mesh(Vn, F)
    with pytest.raises(ValueError, match="out of range"):
        mesh.validate_mesh(V, F + 1)
    with pytest.raises(ValueError, match="degenerate"):
        mesh.validate_mesh(np.vstack([V, V[:1], V[:1]]), np.vstack([F, [[0, len(V), len(V) + 1]] * (len(F) // 50 + 1)]))


def test_spd_solver_refactor_and_not_pd():
    A = sp.csc_matrix(np.array([[4.0, 1.0], [1.0, 3.0]]))
    s = SPDSolver(A)
    s.refactor(A * 2)
    np.testing.assert_allclose((A * 2) @ s.solve(np.eye(2)), np.eye(2), atol=1e-12)
    with pytest.raises(RuntimeError, match="positive definite"):
        s.refactor(sp.csc_matrix(np.array([[1.0, 2.0], [2.0, 1.0]])))


def _octahedron():
    V = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
    F = np.array([[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]])
    return V, F


def test_check_target_mesh_names_the_file_and_the_fix(caplog):
    import logging

    V, F = _icosphere()
    assert mesh.check_target_mesh(V, F, "t.ply") == 1
    # triangle soup: one vertex per face corner
    with pytest.raises(ValueError, match=r"target soup.obj is a triangle soup.*merge_vertices"):
        mesh.check_target_mesh(V[F.ravel()], np.arange(3 * len(F)).reshape(-1, 3), "soup.obj")
    # a seam: one vertex duplicated and one face re-pointed at the copy
    Vd = np.vstack([V, V[:1]])
    Fd = F.copy()
    face = np.flatnonzero((F == 0).any(axis=1))[0]
    Fd[face][Fd[face] == 0] = len(V)
    with pytest.raises(ValueError, match=r"target seam.ply: 2 of 163 vertices share their position.*weld"):
        mesh.check_target_mesh(Vd, Fd, "seam.ply")
    # an unused vertex
    with pytest.raises(ValueError, match=r"target u.off: 1 of 163 vertices are isolated.*remove"):
        mesh.check_target_mesh(np.vstack([V, [[5.0, 5, 5]]]), F, "u.off")
    # debris: a lone octahedron beside the sphere (6 < 10 vertices)
    Vo, Fo = _octahedron()
    V2 = np.vstack([V, 0.1 * Vo + 3.0])
    F2 = np.vstack([F, Fo + len(V)])
    with pytest.raises(ValueError, match=r"target d.ply: 1 of its 2 connected components have fewer than 10 vertices"):
        mesh.check_target_mesh(V2, F2, "d.ply")
    # two real components: a warning, not an error
    V3 = np.vstack([V, V + 3.0])
    F3 = np.vstack([F, F + len(V)])
    with caplog.at_level(logging.WARNING, logger="transplant.geometry.mesh"):
        assert mesh.check_target_mesh(V3, F3, "two.ply") == 2
    assert "target two.ply has 2 connected components (162, 162 vertices)" in caplog.text


def test_seams_can_be_a_warning(caplog):
    import logging

    import trimesh

    from transplant.geometry.mesh import check_target_mesh

    s = trimesh.creation.icosphere(2)
    V = np.vstack([s.vertices, s.vertices[:1]])  # vertex 0 split in two along a "seam"
    F = np.asarray(s.faces).copy()
    k = np.flatnonzero((F == 0).any(axis=1))[0]  # one face around vertex 0 takes the copy
    F[k][F[k] == 0] = len(V) - 1
    with pytest.raises(ValueError, match="split along seams"):
        check_target_mesh(V, F, "seam.obj")
    with caplog.at_level(logging.WARNING, logger="transplant.geometry.mesh"):
        assert check_target_mesh(V, F, "seam.obj", seams="warn") == 1
    assert "seam.obj" in caplog.text and "part slightly" in caplog.text
    with pytest.raises(ValueError, match="seams must be"):
        check_target_mesh(V, F, "seam.obj", seams="ignore")


def test_vertex_components_match_scipy_csgraph():
    """The numpy union-find gives scipy's count and labels (components in order of their lowest vertex)."""
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components

    from transplant.geometry.mesh import vertex_components

    rng = np.random.default_rng(7)
    for n, m in [(1, 0), (5, 0), (50, 10), (200, 60), (300, 400), (1000, 2000)]:
        F = rng.integers(0, n, size=(m, 3))
        F[: m // 2] = np.sort(F[: m // 2], axis=1)  # some structure: long chains through low indices
        n_isolated = 3
        N = n + n_isolated  # vertices in no face are components of their own
        adj = sp.coo_matrix((np.ones(3 * m), (F.ravel(), np.roll(F, 1, axis=1).ravel())), shape=(N, N))
        k_ref, labels_ref = connected_components(adj, directed=False)
        k, labels = vertex_components(F, N)
        assert k == k_ref and labels.dtype == np.int64
        np.testing.assert_array_equal(labels, labels_ref)
    # a long path whose vertex order is shuffled needs several rounds
    perm = rng.permutation(5000)
    path = np.column_stack([perm[:-2], perm[1:-1], perm[2:]])
    assert vertex_components(path, 5000)[0] == 1
    assert vertex_components(np.zeros((0, 3), dtype=int), 0)[0] == 0
