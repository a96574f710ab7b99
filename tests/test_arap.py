"""ARAP energy: the plain per-edge reference and the fast sparse-product kernels."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from transplant.deform.arap import ARAPEnergy, ARAPKernel, fit_rotations, rotations_newton
from transplant.demo.animation import make_demo


def _icosphere():
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=2)
    return np.asarray(m.vertices), np.asarray(m.faces)


# --------------------------------------------------------------------------- kernels


@pytest.mark.slow
def test_rotations_newton_matches_svd():
    rng = np.random.default_rng(7)
    S = rng.standard_normal((5000, 3, 3))
    # closed-form Newton + SVD fallback against the batched-SVD reference
    np.testing.assert_allclose(rotations_newton(S), fit_rotations(S), atol=1e-9)
    S[:, :, 2] = 0.0  # rank 2 (planar one-rings): rotation still unique
    np.testing.assert_allclose(rotations_newton(S), fit_rotations(S), atol=1e-9)
    R = Rotation.random(1000, random_state=7).as_matrix()
    near = R.transpose(0, 2, 1) @ np.diag([3.0, 2.0, 0.5]) + 0.01 * rng.standard_normal((1000, 3, 3))
    warm = R @ Rotation.from_rotvec(0.1 * rng.standard_normal((1000, 3))).as_matrix()
    np.testing.assert_allclose(rotations_newton(near, warm), fit_rotations(near), atol=1e-9)
    out = rotations_newton(S)
    np.testing.assert_allclose(np.linalg.det(out), 1.0, atol=1e-12)


def test_sparse_kernels_match_arap_energy():
    d = make_demo(seed=2, n_frames=2, source_vertices=400)
    V, F = d.target_rest, d.target_faces
    E = ARAPEnergy(V, F)
    K = ARAPKernel(V, E.W)
    rng = np.random.default_rng(7)
    U = V @ Rotation.from_rotvec([0.2, 0.4, -0.1]).as_matrix().T + 0.01 * rng.standard_normal(V.shape) + 3.0
    S = K.covariances(U).transpose(2, 0, 1)
    S0 = E.covariances(U)
    # same sums in another order: agreement to rounding of the expanded terms
    assert np.abs(S - S0).max() <= 1e-10 * np.abs(S0).max()
    R = E.rotations(U)
    b0 = E.rhs(R)
    assert np.abs(K.rhs(np.ascontiguousarray(R.transpose(1, 2, 0))) - b0).max() <= 1e-11 * np.abs(b0).max()


def test_arap_energy_zero_under_rigid_motion_and_rotations_recovered():
    from scipy.spatial.transform import Rotation

    V, F = _icosphere()
    A = ARAPEnergy(V, F)
    Q = Rotation.from_rotvec([0.3, -1.1, 0.4]).as_matrix()
    V2 = V @ Q.T + [1.0, 2.0, -3.0]
    assert A.energy(V2) < 1e-20
    np.testing.assert_allclose(A.rotations(V2), np.broadcast_to(Q, (len(V), 3, 3)), atol=1e-10)
    # fixed-rotation minimiser: 2 L V = rhs holds exactly for the rigid motion
    np.testing.assert_allclose(2 * (A.L @ V2), A.rhs(A.rotations(V2)), atol=1e-10)
    # a non-rigid deformation has positive energy
    assert A.energy(V * [1.3, 1.0, 1.0]) > 1e-3


def test_fit_rotations_fixes_reflections():
    S = np.diag([1.0, 1.0, -1.0])[None]
    R = fit_rotations(S)
    assert np.linalg.det(R[0]) == pytest.approx(1.0)
