"""Tests of transplant.transfer.target (paper Sec. 4.2): ARAP transfer onto the target, output."""

import numpy as np
import pymeshlab
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from transplant.deform.arap import ARAPEnergy, fit_rotations
from transplant.transfer.binding import bind
from transplant.transfer.retarget import DeformationTransfer, naive_transfer
from transplant.demo.animation import make_demo
from transplant.io.meshio import load_trimesh, read_mesh
from transplant.geometry.mesh import bbox_diagonal, edges
from transplant.geometry.solve import SPDSolver
from transplant.transfer.target import TargetTransfer, TransferSetUp, transfer_animation, write_like
from transplant.settings import TransplantSettings


def _remesh(V, F, factor=3.0):
    """Isotropic remeshing to about ``factor`` times the vertices (another triangulation)."""
    E = edges(F)
    length = np.linalg.norm(V[E[:, 0]] - V[E[:, 1]], axis=1).mean() / np.sqrt(factor)
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(V, F))
    ms.meshing_isotropic_explicit_remeshing(targetlen=pymeshlab.PureValue(length), iterations=6)
    m = ms.current_mesh()
    return np.asarray(m.vertex_matrix(), dtype=np.float64), np.asarray(m.face_matrix(), dtype=np.int64)


def _surface_distance(P, V, F):
    import igl

    d2, _, _ = igl.point_mesh_squared_distance(np.ascontiguousarray(P), np.ascontiguousarray(V), F)
    return np.sqrt(d2)


@pytest.fixture(scope="module")
def small():
    d = make_demo(seed=2, n_frames=4, source_vertices=300)
    MR = d.true_correspondence()
    return d, MR, bind(MR, d.source_faces, d.target_rest)


# --------------------------------------------------------------------------- ARAP transfer


def test_matches_plain_flip_flop_reference(small):
    d, MR, b = small
    V, F = d.target_rest, d.target_faces
    frame = d.source_frames[-1] - d.source_frames[0] + MR  # some deformed frame with M_R's connectivity
    tt = TargetTransfer(V, F, b, MR, settings=TransplantSettings(max_iterations=5, tolerance=1e-300, rotation_steps=20))
    got = tt.frame(frame)
    assert got.iterations == 5 and not got.converged
    # plain flip-flop: ARAPEnergy (per-edge sums, batched SVD), free-block solve
    E = ARAPEnergy(V, F)
    c = b.vertices
    free = np.setdiff1d(np.arange(len(V)), c)
    xc = V[c] + b.positions(frame) - b.positions(MR)
    L = E.L.tocsr()
    solver = SPDSolver(L[free][:, free])
    X = V.copy()
    X[c] = xc
    R = np.broadcast_to(np.eye(3), (len(V), 3, 3))
    for k in range(5):
        if k:
            R = fit_rotations(E.covariances(X))
        X[free] = solver.solve(0.5 * E.rhs(R)[free] - L[free][:, c] @ xc)
    # identical iteration with converged rotations: rounding only
    assert np.abs(got.V - X).max() <= 1e-8 * bbox_diagonal(V)


def test_rigid_motion_of_constraints_moves_target_rigidly(small):
    d = small[0]
    # target = M_R split at edge midpoints: every driving vertex is an M_R vertex
    # bound exactly, so rigidly moved bound points move V_C rigidly (in general
    # the copied displacement differs by (R - I)(v_c - B(V_R)), Sec. 4.2)
    MR, FR = d.true_correspondence(), d.source_faces
    V, F = trimesh.remesh.subdivide(MR, FR)
    b = bind(MR, FR, V)
    np.testing.assert_allclose(b.positions(MR), V[b.vertices], atol=1e-12)
    R = Rotation.from_rotvec([0.4, -0.8, 0.3]).as_matrix()
    t = np.array([1.0, 2.0, -0.5])
    tt = TargetTransfer(V, F, b, MR, settings=TransplantSettings(max_iterations=60, tolerance=1e-9))
    res = tt.frame(MR @ R.T + t)
    assert res.converged
    # the exact constrained ARAP solution is the rigid motion (zero energy);
    # the iteration converged to 1e-9 of the diagonal per step
    assert np.abs(res.V - (V @ R.T + t)).max() <= 1e-5 * bbox_diagonal(V)
    # warm start: the same frame again converges at once
    again = tt.frame(MR @ R.T + t)
    assert again.iterations <= 2
    # and V_init restarts from given positions
    res2 = tt.frame(MR @ R.T + t, V_init=V @ R.T + t)
    assert res2.iterations <= 2


def test_identity_transplant_reproduces_source():
    # target = the source's reference frame remeshed (other triangulation,
    # ~3x the vertices) and M_R = the source reference itself (the ideal
    # registration onto a remesh of itself)
    d = make_demo(seed=0, n_frames=16, source_vertices=1500)
    V0, F = d.source_frames[0], d.source_faces
    VT, FT = _remesh(V0, F)
    assert 2.5 * len(V0) < len(VT) < 3.5 * len(V0)
    dt = DeformationTransfer(V0, F, V0)
    tt = TargetTransfer(VT, FT, bind(V0, F, VT), V0)
    for frame in d.source_frames:
        out = tt.frame(dt.transfer(frame)).V
        err = _surface_distance(out, frame, F).mean() / bbox_diagonal(frame)
        # acceptance bound of the brief: 0.5% of the diagonal, every frame
        assert err <= 0.005


def test_demo_against_target_ground_truth():
    d = make_demo(seed=0, n_frames=20, source_vertices=1500)
    V0, F = d.source_frames[d.reference_frame], d.source_faces
    MR = d.true_correspondence()  # the ideal registration (Sec. 3's goal)
    dt = DeformationTransfer(V0, F, MR)
    b = bind(MR, F, d.target_rest)
    retargeted = np.stack([dt.transfer(f) for f in d.source_frames])
    naive = naive_transfer(V0, MR, d.source_frames)
    ours = transfer_animation(d.target_rest, d.target_faces, b, MR, retargeted)
    base = transfer_animation(d.target_rest, d.target_faces, b, MR, naive)
    diag = bbox_diagonal(d.target_rest)
    err = np.linalg.norm(ours - d.target_frames, axis=2).mean() / diag
    err_naive = np.linalg.norm(base - d.target_frames, axis=2).mean() / diag
    # acceptance bound of the brief (1.5% of the target diagonal, averaged
    # over frames) and the paper's Fig. 7 claim: better than naive transfer
    assert err <= 0.015
    assert err < err_naive


@pytest.mark.slow
def test_real_animation_onto_remeshed_cactus(shared_data):
    # cactus: provided by Olga Sorkine-Hornung; from Botsch & Sorkine, "On Linear
    # Variational Surface Deformation Methods", IEEE TVCG 14(1) 2008
    folder = shared_data / "cactus"
    V0, F = read_mesh(folder / "cactus0.ply")
    VT, FT = _remesh(V0, F)
    dt = DeformationTransfer(V0, F, V0)
    tt = TargetTransfer(VT, FT, bind(V0, F, VT), V0)
    for k in range(1, 19, 3):
        Vk = read_mesh(folder / f"cactus{k}.ply").V
        out = tt.frame(dt.transfer(Vk)).V
        # same acceptance bound as the synthetic identity test
        assert _surface_distance(out, Vk, F).mean() / bbox_diagonal(Vk) <= 0.005


# --------------------------------------------------------------------------- set-up once per target


def _previous_transfer(V, F, b, MR, frames, max_iterations=6, tolerance=1e-4, rotation_steps=2):
    """The transfer as it was before the compiled kernels and the stored set-up: covariances and right-hand
    sides by sparse products (ARAPKernel), CHOLMOD's own solve, the rotations of a given V_init fitted from R = I."""
    from transplant.deform.arap import ARAPKernel, _newton_soa
    from transplant.geometry.mesh import cotangent_weights, laplacian, principal_diagonal

    W = cotangent_weights(V, F)
    kernel, L = ARAPKernel(V, W), laplacian(W).tocsr()
    c = b.vertices
    free = np.setdiff1d(np.arange(len(V)), c)
    L_fc, solver = L[free][:, c], SPDSolver(L[free][:, free], mode="simplicial", ordering="metis")
    limit, rest, out, X_prev = tolerance * principal_diagonal(V), b.positions(MR), [], None

    def solve(R, xc):
        X = np.empty_like(V)
        X[c], X[free] = xc, solver.solve(0.5 * kernel.rhs(R)[free] - L_fc @ xc)
        return X

    for frame in frames:
        xc = V[c] + b.positions(frame) - rest
        if X_prev is None:
            R = np.zeros((3, 3, len(V)))
            R[0, 0] = R[1, 1] = R[2, 2] = 1.0
        else:
            R = _newton_soa(kernel.covariances(X_prev), None, 12, 1e-10)
        X = solve(R, xc)
        for _ in range(max_iterations - 1):
            R = _newton_soa(kernel.covariances(X), R, rotation_steps, 1e-10, fallback=False)
            X_new = solve(R, xc)
            step = np.sqrt(np.mean(np.sum((X_new - X) ** 2, axis=1)))
            X = X_new
            if step < limit:
                break
        out.append(X)
        X_prev = X
    return np.stack(out)


def test_same_frames_as_the_previous_transfer():
    """The compiled kernels, the exported factor and the warm-started fit of V_init change rounding only:
    the demo's frames (9000 target vertices, the workflow's V_init chaining) agree within 1e-9 of the diagonal."""
    d = make_demo(seed=0, n_frames=8, source_vertices=3000)
    V0, F = d.source_frames[d.reference_frame], d.source_faces
    MR = d.true_correspondence()
    dt = DeformationTransfer(V0, F, MR)
    b = bind(MR, F, d.target_rest, d.target_faces)
    frames = [dt.transfer(f) for f in d.source_frames]
    tt, got, V = TargetTransfer(d.target_rest, d.target_faces, b, MR), [], None
    for f in frames:
        V = tt.frame(f, V_init=V).V
        got.append(V)
    ref = _previous_transfer(d.target_rest, d.target_faces, b, MR, frames)
    # measured: 3e-15 of the diagonal
    assert np.abs(np.stack(got) - ref).max() <= 1e-9 * bbox_diagonal(d.target_rest)


def test_stored_setup_gives_the_same_frames(small, tmp_path):
    d, MR, b = small
    V, F = d.target_rest, d.target_faces
    setup = TransferSetUp.compute(V, F, b)
    setup.save(tmp_path / "transfer.npz")
    loaded = TransferSetUp.load(tmp_path / "transfer.npz")
    assert loaded.key == setup.key and loaded.matches(V, F, b)
    frames = d.source_frames - d.source_frames[0] + MR
    a, c = TargetTransfer(V, F, b, MR), TargetTransfer(V, F, b, MR, setup=loaded)
    for f in frames:
        assert np.array_equal(a.frame(f).V, c.frame(f).V)


def test_setup_solves_the_free_block():
    """The stored L D L^T factor solves L_ff x = b as a sparse direct solve does (three columns)."""
    import scipy.sparse.linalg as spla

    from transplant.geometry.mesh import laplacian

    d = make_demo(seed=1, n_frames=1, source_vertices=300)
    V, F = d.target_rest, d.target_faces
    b = bind(d.true_correspondence(), d.source_faces, V)
    setup = TransferSetUp.compute(V, F, b)
    L = laplacian(setup.W).tocsr()
    A = L[setup.free][:, setup.free].tocsc()
    rhs = np.random.default_rng(0).standard_normal((A.shape[0], 3))
    np.testing.assert_allclose(setup.factor.solve(rhs), spla.spsolve(A, rhs), rtol=1e-9, atol=1e-12)


def test_setup_of_another_target_is_refused(small, tmp_path):
    d, MR, b = small
    V, F = d.target_rest, d.target_faces
    setup = TransferSetUp.compute(V, F, b)
    moved = V.copy()
    moved[0] += 1e-3
    assert not setup.matches(moved, F, b)
    with pytest.raises(ValueError, match="another target or driving set"):
        TargetTransfer(moved, F, b, MR, setup=setup)
    fewer = type(b)(b.vertices[1:], b.triangles[1:], b.barycentric[1:], b.corners[1:], b.n_reference, b.n_target)
    with pytest.raises(ValueError, match="another target or driving set"):
        TargetTransfer(V, F, fewer, MR, setup=setup)
    with pytest.raises(ValueError, match="does not exist"):
        TransferSetUp.load(tmp_path / "missing.npz")
    np.savez(tmp_path / "other.npz", vertices=b.vertices)
    with pytest.raises(ValueError, match="not written by TransferSetUp.save"):
        TransferSetUp.load(tmp_path / "other.npz")


def test_errors(small):
    d, MR, b = small
    V, F = d.target_rest, d.target_faces
    with pytest.raises(ValueError, match="V_T"):
        TargetTransfer(V[:, :2], F, b, MR)
    with pytest.raises(ValueError, match="F_T"):
        TargetTransfer(V, F + len(V), b, MR)
    with pytest.raises(ValueError, match="Binding"):
        TargetTransfer(V, F, "binding", MR)
    with pytest.raises(ValueError, match="re-run bind"):
        TargetTransfer(V[:-1], F[(F < len(V) - 1).all(axis=1)], b, MR)
    with pytest.raises(ValueError, match="M_R"):
        TargetTransfer(V, F, b, MR[:-1])
    with pytest.raises(ValueError, match=r"setting transplant.max_iterations has bad value 0(\.0)?; allowed: "):
        TargetTransfer(V, F, b, MR, settings=TransplantSettings(max_iterations=0))
    with pytest.raises(ValueError, match=r"setting transplant.tolerance has bad value 0(\.0)?; allowed: "):
        TargetTransfer(V, F, b, MR, settings=TransplantSettings(tolerance=0.0))
    with pytest.raises(ValueError, match=r"setting transplant.rotation_steps has bad value 0(\.0)?; allowed: "):
        TargetTransfer(V, F, b, MR, settings=TransplantSettings(rotation_steps=0))
    # a second, far-away copy of the target has no driving vertex
    far = V + 10.0 * bbox_diagonal(V)
    with pytest.raises(ValueError, match="no driving vertex"):
        TargetTransfer(np.vstack([V, far]), np.vstack([F, F + len(V)]), bind(MR, d.source_faces, np.vstack([V, far])), MR)
    empty = type(b)(b.vertices[:0], b.triangles[:0], b.barycentric[:0], b.corners[:0], b.n_reference, b.n_target)
    with pytest.raises(ValueError, match="no driving vertices"):
        TargetTransfer(V, F, empty, MR)
    tt = TargetTransfer(V, F, b, MR)
    with pytest.raises(ValueError, match="NaN"):
        tt.frame(np.full_like(MR, np.nan))
    with pytest.raises(ValueError, match="V_init"):
        tt.frame(MR, V_init=V[:-1])
    with pytest.raises(ValueError, match="frames"):
        transfer_animation(V, F, b, MR, MR)


# --------------------------------------------------------------------------- output


def _load(path):
    # trimesh.load without force="mesh": io.load_trimesh deep-copies materials,
    # which needs Pillow for textured PLY files
    return trimesh.load(str(path), process=False, maintain_order=True)


def _sphere_with(visual):
    tm = trimesh.creation.icosphere(subdivisions=2)
    tm = trimesh.Trimesh(tm.vertices, tm.faces, process=False)
    tm.visual = visual(tm)
    return tm


def test_write_like_keeps_colours(tmp_path):
    rng = np.random.default_rng(7)
    colours = lambda tm: trimesh.visual.ColorVisuals(tm, vertex_colors=rng.integers(0, 256, (len(tm.vertices), 4), dtype=np.uint8))
    src = _sphere_with(colours)
    src.export(tmp_path / "target.ply")
    template = load_trimesh(tmp_path / "target.ply")
    V = template.vertices * 2.0 + 1.0
    write_like(tmp_path / "out" / "frame_000.ply", template, V)
    out = load_trimesh(tmp_path / "out" / "frame_000.ply")
    np.testing.assert_allclose(out.vertices, V, rtol=1e-6)  # PLY stores float32
    np.testing.assert_array_equal(out.faces, template.faces)
    np.testing.assert_array_equal(out.visual.vertex_colors, src.visual.vertex_colors)
    np.testing.assert_array_equal(template.vertices, load_trimesh(tmp_path / "target.ply").vertices)  # template untouched


@pytest.mark.parametrize("suffix", [".ply", ".obj"])
def test_write_like_keeps_uvs(tmp_path, suffix):
    rng = np.random.default_rng(7)
    uv = lambda tm: trimesh.visual.TextureVisuals(uv=rng.random((len(tm.vertices), 2)), material=trimesh.visual.material.SimpleMaterial())
    src = _sphere_with(uv)
    write_like(tmp_path / f"target{suffix}", src, src.vertices)
    template = _load(tmp_path / f"target{suffix}")
    V = template.vertices + [0.0, 0.0, 1.0]
    write_like(tmp_path / f"frame{suffix}", template, V)
    out = _load(tmp_path / f"frame{suffix}")
    np.testing.assert_allclose(out.vertices, V, atol=1e-6)  # text/float32 precision
    np.testing.assert_array_equal(out.faces, src.faces)
    np.testing.assert_allclose(out.visual.uv, src.visual.uv, atol=1e-6)


def test_write_like_errors(tmp_path):
    tm = trimesh.creation.icosphere(subdivisions=1)
    with pytest.raises(ValueError, match="template has"):
        write_like(tmp_path / "a.ply", tm, tm.vertices[:-1])
    with pytest.raises(ValueError, match="unsupported suffix"):
        write_like(tmp_path / "a.stl", tm, tm.vertices)
    with pytest.raises(ValueError, match="Trimesh"):
        write_like(tmp_path / "a.ply", tm.vertices, tm.vertices)
