"""Tests of transplant.transfer.retarget (paper Sec. 4.1; Sumner & Popović 2004)."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from transplant.transfer.retarget import DeformationTransfer, naive_transfer, retarget, triangle_frames
from transplant.demo.animation import make_demo
from transplant.io.meshio import read_mesh
from transplant.geometry.mesh import bbox_diagonal
from transplant.geometry.rigid import fit_similarity


@pytest.fixture(scope="module")
def demo():
    return make_demo(seed=0, n_frames=12, source_vertices=600)


def _m_r(d):
    """Ideal registered reference mesh: source reference vertices moved onto the target."""
    return d.true_correspondence()


def _vertex_areas(V, F):
    a = 0.5 * np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)
    return np.bincount(F.ravel(), weights=np.repeat(a / 3.0, 3), minlength=len(V))


def _reference_solution(V_src_ref, F, V_tgt_ref, V_frame):
    """Plain Sumner-Popović 2004: explicit fourth-vertex unknowns, dense least squares.

    Unknowns: n vertices and one fourth vertex per triangle; per triangle the
    3x3 block T_j - S_j = 0, rows weighted by sqrt(area of M_R's triangle).
    One vertex is pinned at its M_R position.
    """
    n, m = len(V_src_ref), len(F)

    def frame(V, j):
        a, b, c = V[F[j]]
        nrm = np.cross(b - a, c - a)
        return np.column_stack([b - a, c - a, nrm / np.sqrt(np.linalg.norm(nrm))])

    rows, rhs = [], []
    for j in range(m):
        S = frame(V_frame, j) @ np.linalg.inv(frame(V_src_ref, j))
        Wj = frame(V_tgt_ref, j)
        area = 0.5 * np.linalg.norm(np.cross(Wj[:, 0], Wj[:, 1]))
        Winv = np.linalg.inv(Wj)
        # T_j = [x2-x1, x3-x1, x4-x1] Winv ; entry (r, k) of T_j for coordinate r
        # T_j[r, k] = sum_l E[r, l] Winv[l, k], E[:, l] = x_{l+1} - x_0
        corner = [F[j, 0], F[j, 1], F[j, 2], n + j]
        for k in range(3):
            row = np.zeros(n + m)
            for l in range(3):
                row[corner[l + 1]] += Winv[l, k]
                row[corner[0]] -= Winv[l, k]
            rows.append(np.sqrt(area) * row)
            rhs.append(np.sqrt(area) * S[:, k])
    A, c = np.array(rows), np.array(rhs)  # A x[:, r] = c[:, r]
    pin = np.zeros(n + m)
    pin[0] = 1e6
    A = np.vstack([A, pin])
    c = np.vstack([c, 1e6 * V_tgt_ref[0]])
    x = np.linalg.lstsq(A, c, rcond=None)[0]
    return x[:n]


def test_triangle_frames_fourth_vertex():
    V = np.array([[0.0, 0, 0], [2, 0, 0], [0, 2, 0]])
    fr = triangle_frames(V, np.array([[0, 1, 2]]))[0]
    # |n| = 4, fourth vertex offset n / sqrt(|n|) = (0, 0, 2)
    np.testing.assert_allclose(fr, [[2, 0, 0], [0, 2, 0], [0, 0, 2]])


def test_matches_plain_reference_implementation():
    d = make_demo(seed=3, n_frames=6, source_vertices=60)
    V0, F = d.source_frames[0], d.source_faces
    MR = _m_r(d)
    # source and M_R share one frame: the plain method in world coordinates
    dt = DeformationTransfer(V0, F, MR, frame=np.eye(4))
    for t in (2, 5):
        ref = _reference_solution(V0, F, MR, d.source_frames[t])
        got = dt.solve_unplaced(d.source_frames[t])
        # same minimiser, same pin (vertex 0 at its M_R position); the dense
        # solve with the pin as a 1e6-weighted row is accurate to ~1e-9
        assert np.abs(got - ref).max() <= 1e-7 * bbox_diagonal(MR)


def test_identity_transfer_returns_m_r(demo):
    V0, F = demo.source_frames[0], demo.source_faces
    MR = _m_r(demo)
    dt = DeformationTransfer(V0, F, MR)
    # S_j = I for every triangle, so M_R itself is the exact minimiser; only
    # rounding remains (factorisation of a well-conditioned system)
    assert np.abs(dt.transfer(V0) - MR).max() <= 1e-10 * bbox_diagonal(MR)


def test_rigid_source_motion_moves_m_r_rigidly(demo):
    rng = np.random.default_rng(7)
    V0, F = demo.source_frames[0], demo.source_faces
    MR = _m_r(demo)
    dt = DeformationTransfer(V0, F, MR)
    diag = bbox_diagonal(MR)
    frames = []
    for _ in range(4):
        R = Rotation.random(random_state=rng.integers(1 << 31)).as_matrix()
        t = rng.normal(scale=3.0 * diag, size=3)
        frames.append((V0 @ R.T + t, MR @ R.T + t))
    # source and M_R in one frame: the motion is applied as it is
    out = retarget(V0, F, MR, np.stack([f for f, _ in frames]), frame=np.eye(4))
    for Y, (_, expected) in zip(out, frames):
        # rigid source motion: S_j = R everywhere, and the placement applies
        # exactly (R, t); only rounding remains (translations of 3 diagonals)
        assert np.abs(Y - expected).max() <= 1e-9 * diag


def test_rigid_source_motion_in_the_fitted_frame(demo):
    # without a given frame, the similarity S = s Q x + t of the source onto
    # M_R is fitted, and a rigid source motion (R, t_s) moves M_R rigidly by
    # the conjugated motion S (R, t_s) S^-1
    V0, F = demo.source_frames[0], demo.source_faces
    MR = _m_r(demo)
    dt = DeformationTransfer(V0, F, MR)
    S = dt.frame
    R = Rotation.from_rotvec([0.2, 0.7, -0.4]).as_matrix()
    d = np.array([0.3, -0.2, 0.5]) * bbox_diagonal(V0)
    c = _vertex_areas(V0, F) @ V0 / _vertex_areas(V0, F).sum()
    Y = dt.transfer((V0 - c) @ R.T + c + d)
    fit = fit_similarity(MR, Y, weights=_vertex_areas(MR, F), scale=False)
    np.testing.assert_allclose(fit.apply(MR), Y, atol=1e-9 * bbox_diagonal(MR))  # rigid
    np.testing.assert_allclose(fit.rotation, S.rotation @ R @ S.rotation.T, atol=1e-9)
    # the whole motion is S (R, t_s) S^-1, t_s = c + d - R c (the source's motion
    # about its centroid c): x -> Q R Q^T (x - t) + s Q t_s + t
    t_s = c + d - R @ c
    expected_t = S.scale * S.rotation @ t_s + S.translation - fit.rotation @ S.translation
    np.testing.assert_allclose(fit.translation, expected_t, atol=1e-9 * bbox_diagonal(MR))


def test_frame_argument_is_validated(demo):
    V0, F = demo.source_frames[0], demo.source_faces
    MR = _m_r(demo)
    with pytest.raises(ValueError, match="4x4"):
        DeformationTransfer(V0, F, MR, frame=np.eye(3))
    with pytest.raises(ValueError, match="scaled rotation"):
        DeformationTransfer(V0, F, MR, frame=np.diag([1.0, 2.0, 1.0, 1.0]))
    with pytest.raises(ValueError, match="determinant"):
        DeformationTransfer(V0, F, MR, frame=np.diag([1.0, 1.0, -1.0, 1.0]))


def test_placement_uses_the_source_rigid_part(demo):
    V0, F = demo.source_frames[0], demo.source_faces
    MR = _m_r(demo)
    dt = DeformationTransfer(V0, F, MR, frame=np.eye(4))
    R = Rotation.from_rotvec([0.3, -0.5, 0.9]).as_matrix()
    frame = demo.source_frames[-1] @ R.T + [1.0, -2.0, 0.5]  # bent, then moved
    Y = dt.transfer(frame)
    src = fit_similarity(V0, frame, weights=_vertex_areas(V0, F), scale=False)
    out = fit_similarity(MR, Y, weights=_vertex_areas(MR, F), scale=False)
    # by construction the area-weighted rigid fit of M_R onto the result is
    # the source's rigid part (Kabsch equivariance); rounding only
    np.testing.assert_allclose(out.rotation, src.rotation, atol=1e-9)
    np.testing.assert_allclose(out.translation, src.translation, atol=1e-9 * bbox_diagonal(MR))


def test_self_transfer_reproduces_real_animation(shared_data):
    # cactus: provided by Olga Sorkine-Hornung; from Botsch & Sorkine, "On Linear
    # Variational Surface Deformation Methods", IEEE TVCG 14(1) 2008
    V0, F = read_mesh(shared_data / "cactus" / "cactus0.ply")
    dt = DeformationTransfer(V0, F, V0)
    diag = bbox_diagonal(V0)
    for k in (1, 7, 18):
        Vk = read_mesh(shared_data / "cactus" / f"cactus{k}.ply").V
        # onto itself the source gradients are reproduced exactly, and the
        # rigid part of the result relative to M_R is the source's: exact
        assert np.abs(dt.transfer(Vk) - Vk).max() <= 1e-9 * diag


def test_components_are_placed_independently():
    d = make_demo(seed=1, n_frames=2, source_vertices=200)
    V0, F = d.source_frames[0], d.source_faces
    shift = np.array([5.0 * bbox_diagonal(V0), 0, 0])
    V2 = np.vstack([V0, V0 + shift])
    F2 = np.vstack([F, F + len(V0)])
    MR = V2 * [1.1, 0.9, 1.0]
    dt = DeformationTransfer(V2, F2, MR, frame=np.eye(4))
    assert dt.n_components == 2
    Ra = Rotation.from_rotvec([0, 0, 0.7]).as_matrix()
    Rb = Rotation.from_rotvec([0.4, 0, 0]).as_matrix()
    frame = np.vstack([V2[: len(V0)] @ Ra.T + 1.0, V2[len(V0):] @ Rb.T - 2.0])
    expected = np.vstack([MR[: len(V0)] @ Ra.T + 1.0, MR[len(V0):] @ Rb.T - 2.0])
    # each component is rigidly moved, so each follows its own motion exactly
    assert np.abs(dt.transfer(frame) - expected).max() <= 1e-9 * bbox_diagonal(V2)


def test_naive_transfer_copies_displacements(demo):
    V0, MR = demo.source_frames[0], _m_r(demo)
    frames = demo.source_frames[:3]
    out = naive_transfer(V0, MR, frames)
    np.testing.assert_allclose(out - MR, frames - V0, atol=1e-12)
    np.testing.assert_allclose(naive_transfer(V0, MR, frames[1]), out[1])


def test_errors(demo):
    V0, F = demo.source_frames[0], demo.source_faces
    MR = _m_r(demo)
    with pytest.raises(ValueError, match="V_src_ref"):
        DeformationTransfer(V0[:, :2], F, MR)
    with pytest.raises(ValueError, match="same vertices"):
        DeformationTransfer(V0, F, MR[:-1])
    with pytest.raises(ValueError, match="integer"):
        DeformationTransfer(V0, F.astype(float), MR)
    with pytest.raises(ValueError, match="outside"):
        DeformationTransfer(V0, np.vstack([F, [0, 1, len(V0)]]), MR)
    bad = MR.copy()
    bad[3] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        DeformationTransfer(V0, F, bad)
    # a collapsed triangle of M_R is left out of the energy; the rest still
    # reproduces M_R for the identity
    flat = MR.copy()
    flat[F[0, 2]] = 0.5 * (flat[F[0, 0]] + flat[F[0, 1]])
    dt_flat = DeformationTransfer(V0, F, flat)
    assert 0 in dt_flat.excluded_triangles
    np.testing.assert_allclose(dt_flat.transfer(V0), flat, atol=1e-8 * bbox_diagonal(flat))
    # a vertex on collapsed triangles only has no deformation gradient at all
    lone = np.vstack([V0, V0[F[0, 0]]])
    F_lone = np.vstack([F, [[F[0, 0], F[0, 1], len(V0)]]])
    with pytest.raises(ValueError, match="zero-area"):
        DeformationTransfer(lone, F_lone, np.vstack([MR, MR[F[0, 0]]]))
    dt = DeformationTransfer(V0, F, MR)
    with pytest.raises(ValueError, match="expected"):
        dt.transfer(V0[:-1])
    frame = V0.copy()
    frame[0, 0] = np.inf
    with pytest.raises(ValueError, match="NaN"):
        dt.transfer(frame)
    with pytest.raises(ValueError, match="frames"):
        retarget(V0, F, MR, V0)
    with pytest.raises(ValueError, match="shapes differ"):
        naive_transfer(V0, MR[:-1], V0)
