import numpy as np
import pytest
import scipy.sparse as sp

from transplant import mesh
from transplant.solve import SPDSolver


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
