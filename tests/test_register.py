"""Tests of transplant.register: Gauss-Newton on the deformation graph, full pipeline."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from transplant.deform.graph import DeformationGraph
from transplant.demo.animation import make_demo
from transplant.geometry.mesh import bbox_diagonal, vertex_normals
from transplant.deform.graph_solver import GraphRegistration, data_subset
from transplant.registration.register import register
from transplant.settings import RegisterSettings


def _graph_settings(**changes) -> RegisterSettings:
    """Solver settings of the Gauss-Newton tests: Sumner's weights (w_rot 1, w_con 10), the paper's first-order
    projection, no two-way test, the doubling schedule over 30 steps to a tolerance of 1e-4; ``changes`` on top."""
    base = RegisterSettings(w_rot=1.0, w_con=10.0, projection_steps=1, two_way=None, w_dist_factor=2.0, max_steps=30, tolerance=1e-4)
    return dataclasses.replace(base, **changes)

SHARED = Path(__file__).resolve().parents[2] / "shared"
CACTUS = SHARED / "data" / "cactus"


class MeshSDF:
    """Exact signed distance to a mesh (igl), with the HRBF interface."""

    def __init__(self, V, F):
        self.V = np.ascontiguousarray(V, dtype=np.float64)
        self.F = np.ascontiguousarray(F, dtype=np.int64)
        self.points = self.V
        self.spacing = float(np.mean(cKDTree(self.V).query(self.V, k=2)[0][:, 1]))
        self._tree = cKDTree(self.V)

    def evaluate(self, X):
        import igl

        X = np.ascontiguousarray(X, dtype=np.float64)
        s, _, _, N = igl.signed_distance(X, self.V, self.F, sign_type=igl.SIGNED_DISTANCE_TYPE_PSEUDONORMAL)
        # gradient: the closest point's pseudonormal (well defined also on the surface)
        return s, N / np.linalg.norm(N, axis=1, keepdims=True)

    def nearest_point_distance(self, X):
        return self._tree.query(X)[0]


class SphereSDF:
    """Analytic distance to a sphere of radius ``R`` (smooth everywhere but 0)."""

    def __init__(self, R=1.0):
        self.R = R
        s = trimesh.creation.icosphere(4)
        self.points = s.vertices * R
        self.spacing = float(np.mean(cKDTree(self.points).query(self.points, k=2)[0][:, 1]))
        self._tree = cKDTree(self.points)

    def evaluate(self, X):
        r = np.linalg.norm(X, axis=1)
        return r - self.R, X / r[:, None]

    def nearest_point_distance(self, X):
        return self._tree.query(X)[0]


def _energy(solver, sdf, X, w):
    Y, r, N, far, bad = solver.data_terms(sdf, X, prune_distance=1e9, prune_angle=180.0)
    return w * solver.data_energy(r) + solver.w_rot * solver._rot(X)[2] + solver.w_con * solver._con(X)[1]


@pytest.fixture
def small_problem():
    s = trimesh.creation.icosphere(2)
    V = s.vertices * [1.2, 0.9, 0.8]
    g = DeformationGraph.from_mesh(V, s.faces, n_nodes=20)
    solver = GraphRegistration(g, s.faces, _graph_settings(w_rot=1.0, w_con=10.0))
    rng = np.random.default_rng(7)
    X = g.identity() + 0.05 * rng.normal(size=(g.n_nodes, 3, 4))
    return solver, X


@pytest.fixture
def subset_problem(small_problem):
    solver, X = small_problem
    g = solver.graph
    idx, w = data_subset(g.V, 60)
    return GraphRegistration(g, solver.F, _graph_settings(w_rot=1.0, w_con=10.0), data_vertices=idx, data_weights=w), X


@pytest.mark.parametrize("problem", ["small_problem", "subset_problem"])
def test_gradient_matches_finite_differences(problem, request):
    solver, X = request.getfixturevalue(problem)
    sdf = SphereSDF()
    w = 2.0
    _, r, N, _, _ = solver.data_terms(sdf, X, prune_distance=1e9, prune_angle=180.0)
    grad = w * solver._data_gradient(r, N) + solver.w_rot * solver._rot(X)[1] + solver.w_con * solver._con(X)[0]
    rng = np.random.default_rng(7)
    for _ in range(5):
        D = rng.normal(size=X.shape)
        h = 1e-6
        fd = (_energy(solver, sdf, X + h * D, w) - _energy(solver, sdf, X - h * D, w)) / (2 * h)
        # grad is J^T r = half the derivative of the sum of squares; central
        # differences are exact to O(h^2) ~ 1e-10 relative here
        assert np.isclose(2.0 * float(np.sum(grad * D.reshape(grad.shape))), fd, rtol=1e-5)


@pytest.mark.parametrize("problem", ["small_problem", "subset_problem"])
def test_normal_equations_match_plain_jacobian(problem, request):
    solver, X = request.getfixturevalue(problem)
    sdf = SphereSDF()
    g = solver.graph
    _, r, N, _, _ = solver.data_terms(sdf, X, prune_distance=1e9, prune_angle=180.0)
    m, s = g.n_nodes, len(solver.data_index)
    # plain dense reference: J_ij = w_ij n_i (x) [v_i - p_j, 1] over the data vertices
    J = np.zeros((s, 12 * m))
    for row, i in enumerate(solver.data_index):
        for a in range(g.k):
            j = g.vertex_nodes[i, a]
            u = np.r_[g.V[i] - g.nodes[j], 1.0] * g.vertex_weights[i, a]
            J[row, 12 * j : 12 * j + 12] += np.kron(N[row], u)
    W = solver.data_weights
    H = solver._matrix(solver._data_hessian(N)).toarray()
    assert np.allclose(H, J.T @ (W[:, None] * J), atol=1e-12)
    assert np.allclose(solver._data_gradient(r, N).reshape(-1), J.T @ (W * r), atol=1e-12)
    # Con is linear: its constant Hessian equals the FD Jacobian of its gradient
    Hc = solver._matrix(solver._H_con.reshape(solver.nb, 144)).toarray()
    D = np.random.default_rng(7).normal(size=X.shape)
    dg = (solver._con(X + D)[0] - solver._con(X)[0]).reshape(-1)
    assert np.allclose(Hc @ D.reshape(-1), dg, atol=1e-9)


def test_data_subset_weights_and_errors():
    V = np.random.default_rng(7).random((400, 3))
    idx, w = data_subset(V, 50)
    assert len(np.unique(idx)) == 50 and np.all(np.diff(idx) > 0)
    assert w.sum() == 400 and w.min() >= 1  # every pick owns at least itself
    assert data_subset(V, None) == (None, None)
    assert data_subset(V, 400) == (None, None)
    with pytest.raises(ValueError, match="data_samples"):
        data_subset(V, 0)
    s = trimesh.creation.icosphere(2)
    g = DeformationGraph.from_mesh(s.vertices, s.faces, n_nodes=20)
    with pytest.raises(ValueError, match="data_vertices"):
        GraphRegistration(g, s.faces, _graph_settings(), data_vertices=[0, 0, 1])
    with pytest.raises(ValueError, match="data_vertices"):
        GraphRegistration(g, s.faces, _graph_settings(), data_vertices=[len(s.vertices)])
    with pytest.raises(ValueError, match="data_weights"):
        GraphRegistration(g, s.faces, _graph_settings(), data_vertices=[0, 1, 2], data_weights=[1.0, -1.0, 1.0])


@pytest.mark.slow
def test_subsampled_data_term_matches_full():
    # the coarse stage on an evenly spread quarter of the vertices (~3 per
    # node) fits the target as well as the full data term: measured surface
    # residuals 0.49% / 0.49% of the diagonal (start: 2.7%); bound 10% apart.
    # (A sphere slides freely along itself, so vertex positions are not
    # compared.)
    s = trimesh.creation.icosphere(3)
    t = trimesh.creation.icosphere(4)
    Vt = t.vertices * [1.3, 1.0, 0.8]
    sdf = MeshSDF(Vt, t.faces)
    kw = dict(target_sdf=sdf, transform=np.eye(4))
    base = RegisterSettings(final_warp=False, n_nodes=60)
    full = register(s.vertices, s.faces, Vt, t.faces, **kw, settings=dataclasses.replace(base, data_samples=len(s.vertices)))
    part = register(s.vertices, s.faces, Vt, t.faces, **kw, settings=dataclasses.replace(base, data_samples=160))
    assert part.metrics["residual_mean"] < 1.1 * full.metrics["residual_mean"]
    assert part.V.shape == full.V.shape


def test_coarse_registration_sphere_to_mesh():
    # a unit sphere registered onto a scaled, bumped target: residual small
    s = trimesh.creation.icosphere(3)
    t = trimesh.creation.icosphere(4)
    Vt = t.vertices * [1.3, 1.0, 0.8]
    sdf = MeshSDF(Vt, t.faces)
    res = register(s.vertices, s.faces, Vt, t.faces, target_sdf=sdf, transform=np.eye(4), settings=RegisterSettings(final_warp=False, n_nodes=60))
    # the regularised coarse stage (Rot resists the 30% stretch, so it bends
    # rather than scales) must remove most of the initial distance (measured:
    # 84%; bound 75%)
    from transplant.registration.register import surface_distance

    start = float(np.mean(surface_distance(s.vertices, Vt, t.faces))) / bbox_diagonal(Vt)
    assert res.metrics["residual_mean"] < 0.25 * start
    assert res.V.shape == s.vertices.shape
    steps = res.metrics["steps"]
    assert steps[0]["w_dist"] == pytest.approx(1 / 128)
    assert max(st["w_dist"] for st in steps) == pytest.approx(32.0)
    assert set(res.metrics["seconds"]) >= {"prealign", "hrbf_fit", "graph", "coarse", "final_warp", "total"}


@pytest.mark.slow
def test_unit_invariance():
    # asymmetric shapes (no ties in farthest-point sampling or closest features)
    s = trimesh.creation.icosphere(3)
    t = trimesh.creation.icosphere(4)
    Vs = s.vertices * (1.0 + 0.2 * np.exp(-4.0 * np.sum((s.vertices - [0.6, 0.5, 0.62]) ** 2, axis=1)))[:, None]
    Vt = t.vertices * [1.3, 1.0, 0.8] * (1.0 + 0.1 * np.exp(-3.0 * np.sum((t.vertices - [-0.5, 0.7, 0.5]) ** 2, axis=1)))[:, None]
    out = []
    for scale in (1.0, 100.0):
        sdf = MeshSDF(scale * Vt, t.faces)
        T = np.diag([scale, scale, scale, 1.0])
        res = register(Vs, s.faces, scale * Vt, t.faces, target_sdf=sdf, transform=T, settings=RegisterSettings(final_warp=False, n_nodes=40, max_steps=14))
        out.append(res.V / scale)
    # normalised coordinates: the same problem in another unit gives the same answer
    assert np.allclose(out[0], out[1], atol=1e-6)


def test_register_errors():
    s = trimesh.creation.icosphere(2)
    V, F = s.vertices, np.asarray(s.faces)
    with pytest.raises(ValueError, match="node_spacing"):
        register(V, F, V, F, transform=np.eye(4), settings=RegisterSettings(node_spacing=-1.0, final_warp=False))
    with pytest.raises(ValueError, match="target_sdf lacks"):
        register(V, F, V, F, target_sdf=object(), transform=np.eye(4), settings=RegisterSettings(final_warp=False))
    with pytest.raises(ValueError, match="source"):
        register(V[:, :2], F, V, F)
    with pytest.raises(ValueError, match="w_rot"):
        register(V, F, V, F, target_sdf=MeshSDF(V, F), transform=np.eye(4), settings=RegisterSettings(w_rot=-1.0))
    with pytest.raises(ValueError, match="w_dist_start"):
        register(V, F, V, F, target_sdf=MeshSDF(V, F), transform=np.eye(4), settings=RegisterSettings(w_dist_start=64.0))
    # inward-facing source normals: every correspondence fails the angle test
    with pytest.raises(RuntimeError, match="every correspondence is pruned"):
        register(V, F[:, ::-1], V, F, target_sdf=MeshSDF(V, F), transform=np.eye(4), settings=RegisterSettings(final_warp=False))


def _correspondence_error(V, gt, diag):
    e = np.linalg.norm(V - gt, axis=1) / diag
    return float(e.mean()), float(np.percentile(e, 95))


@pytest.mark.slow
def test_demo_accuracy():
    from transplant.demo.animation import make_demo

    d = make_demo(seed=0, n_frames=1)
    Vs = d.source_frames[d.reference_frame]
    res = register(Vs, d.source_faces, d.target_rest, d.target_faces, transform=np.eye(4))
    mean, p95 = _correspondence_error(res.V, d.true_correspondence(), bbox_diagonal(d.target_rest))
    # task bounds: mean <= 1%, p95 <= 2.5% of the target diagonal (measured
    # 0.96% / 1.81%; one HRBF level left out in the coarse stage)
    assert res.metrics["coarse_levels_skip"] == 1
    assert mean <= 0.01
    assert p95 <= 0.025
    # the final warp keeps part of the source's strong rings (8% of its
    # radius) against the target's own detail: measured 0.35% of the diagonal
    assert res.metrics["residual_mean"] < 0.004


def test_coarse_levels_skip_validation():
    m = trimesh.creation.icosphere(subdivisions=3)
    V, F = np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64)
    with pytest.raises(ValueError, match="coarse_levels_skip"):
        register(V, F, V, F, transform=np.eye(4), settings=RegisterSettings(coarse_levels_skip=-1))
    with pytest.raises(ValueError, match="coarse_levels_skip"):
        register(V, F, V, F, transform=np.eye(4), settings=RegisterSettings(coarse_levels_skip=50))


def _remeshed(V, F, target_edge):
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(V, F))
    ms.meshing_isotropic_explicit_remeshing(targetlen=pymeshlab.PureValue(target_edge), iterations=5)
    m = ms.current_mesh()
    return m.vertex_matrix().astype(np.float64), m.face_matrix().astype(np.int64)


@pytest.mark.slow
@pytest.mark.skipif(not CACTUS.exists(), reason="shared data not available")
def test_cactus_remeshed_scaled_rotated():
    # cactus: provided by Olga Sorkine-Hornung; from Botsch & Sorkine, On Linear
    # Variational Surface Deformation Methods, IEEE TVCG 14(1) 2008
    from transplant.io.meshio import read_mesh

    rng = np.random.default_rng(7)
    src = read_mesh(CACTUS / "cactus0.ply")
    tgt = read_mesh(CACTUS / "cactus4.ply")
    edge = float(np.mean(np.linalg.norm(tgt.V[tgt.F[:, 0]] - tgt.V[tgt.F[:, 1]], axis=1)))
    Vr, Fr = _remeshed(tgt.V, tgt.F, 0.8 * edge)
    scale = 3.0
    R = Rotation.from_rotvec(np.radians(60.0) * np.array([1.0, 2.0, 0.5]) / np.linalg.norm([1.0, 2.0, 0.5])).as_matrix()
    t = np.array([5.0, -2.0, 1.0])
    Vt = scale * Vr @ R.T + t
    gt = scale * tgt.V @ R.T + t  # true correspondence: the same vertex of the other pose
    res = register(src.V, src.F, Vt, Fr)
    mean, p95 = _correspondence_error(res.V, gt, bbox_diagonal(Vt))
    # task bounds (1% / 2.5% of the target diagonal); the remeshed surface is
    # within ~0.1% of the original, so the ground truth is that accurate
    assert mean <= 0.01
    assert p95 <= 0.025


def test_coarse_prune_spacing_validation():
    d = make_demo(seed=0, n_frames=1, source_vertices=300)
    with pytest.raises(ValueError, match="coarse_prune_spacing"):
        register(d.source_frames[0], d.source_faces, d.target_rest, d.target_faces, transform=np.eye(4), settings=RegisterSettings(coarse_prune_spacing="source"))


@pytest.mark.slow
def test_dense_target_default_settings():
    """11K source vertices onto a 53K-vertex target (the paper's Hand sizes).

    With the first-order pseudo-correspondences the hole test (3 target
    spacings) pruned 11% of the correspondences in the first step (error
    5.9%); projected onto the zero set none are pruned. Measured 0.90% /
    1.78%; bounds: the task's 1% / 2.5%.
    """
    from transplant.implicit.hrbf import HRBF

    d = make_demo(seed=0, n_frames=1, source_vertices=11000, target_factor=53.0 / 11.0)
    Vt, Ft = d.target_rest, d.target_faces
    sdf = HRBF.fit(Vt, vertex_normals(Vt, Ft))
    r = register(d.source_frames[0], d.source_faces, Vt, Ft, target_sdf=sdf, transform=np.eye(4))
    mean, p95 = _correspondence_error(r.V, d.true_correspondence(), bbox_diagonal(Vt))
    assert r.metrics["steps"][0]["pruned_distance"] < 0.01
    assert mean <= 0.01 and p95 <= 0.025


@pytest.mark.slow
def test_coarse_meshes_register():
    """600 source vertices onto a 1200-vertex target.

    Leaving out the finest level of this target's HRBF (11 centres left)
    ended at 41% error; the coarse stage now keeps every level
    (``coarse_levels_skip='auto'``). Measured 1.43% / 2.33% of the diagonal,
    residual distance 0.63%; bounds 2.5% / 4% and 1%.
    """
    d = make_demo(seed=0, n_frames=1, source_vertices=600, target_factor=2.0)
    r = register(d.source_frames[0], d.source_faces, d.target_rest, d.target_faces, transform=np.eye(4))
    mean, p95 = _correspondence_error(r.V, d.true_correspondence(), bbox_diagonal(d.target_rest))
    assert r.metrics["coarse_levels_skip"] == 0
    assert mean < 0.025 and p95 < 0.04
    assert r.metrics["residual_mean"] < 0.01


def test_coarse_skip_keeps_the_zero_set_on_the_target():
    from transplant.implicit.hrbf import HRBF
    from transplant.registration.register import coarse_skip

    for n, expected in ((600, 0), (3000, 1)):
        d = make_demo(seed=0, n_frames=1, source_vertices=n, target_factor=2.0 if n == 600 else 3.0)
        Vt = d.target_rest
        sdf = HRBF.fit(Vt, vertex_normals(Vt, d.target_faces))
        idx, _ = data_subset(Vt, 1000)
        assert coarse_skip(sdf, Vt[idx], len(sdf.levels), 3.0, 3) == expected


def _reverse_problem():
    s = trimesh.creation.icosphere(2)
    V = s.vertices * [1.2, 0.9, 0.8]
    g = DeformationGraph.from_mesh(V, s.faces, n_nodes=20)
    t = trimesh.creation.icosphere(3)
    Q = t.vertices * [1.3, 1.0, 0.85]
    NQ = vertex_normals(Q, t.faces)
    wq = np.random.default_rng(7).uniform(0.5, 2.0, len(Q))
    solver = GraphRegistration(g, s.faces, _graph_settings(w_rot=1.0, w_con=10.0), reverse_points=Q, reverse_normals=NQ, reverse_weights=wq)
    X = g.identity() + 0.03 * np.random.default_rng(7).normal(size=(g.n_nodes, 3, 4))
    return solver, X


def test_reverse_term_derivatives():
    # at fixed correspondences the reverse term is linear least squares: its
    # gradient and Gauss-Newton Hessian equal the plain Jacobian's
    solver, X = _reverse_problem()
    g = solver.graph
    L = solver._linearise(SphereSDF(), X, 1e9, 180.0)
    R = L.rev
    assert R.active.any()
    m = g.n_nodes
    J = np.zeros((len(R.nearest), 12 * m))
    for row, (i, on) in enumerate(zip(R.nearest, R.active)):
        if not on:
            continue
        for a in range(g.k):
            j = g.vertex_nodes[i, a]
            u = np.r_[g.V[i] - g.nodes[j], 1.0] * g.vertex_weights[i, a]
            J[row, 12 * j : 12 * j + 12] += np.kron(solver.rev_normals[row], u)
    W = solver.rev_weights
    H = solver._matrix(solver._reverse_hessian(R)).toarray()
    assert np.allclose(H, J.T @ (W[:, None] * J), atol=1e-12)
    assert np.allclose(solver._reverse_gradient(R).reshape(-1), J.T @ (W * R.r), atol=1e-12)
    D = np.random.default_rng(8).normal(size=X.shape)
    h = 1e-6
    e = [solver.reverse_energy(solver.reverse_residuals(g.deform(X + sgn * h * D), R)) for sgn in (1, -1)]
    assert np.isclose((e[0] - e[1]) / (2 * h), 2.0 * float(solver._reverse_gradient(R).reshape(-1) @ D.reshape(-1)), rtol=1e-5)


def test_reverse_term_prunes_boundary_vertices():
    s = trimesh.creation.icosphere(2)
    keep = np.flatnonzero(s.vertices[s.faces].mean(axis=1)[:, 2] < 0.5)  # open the top cap
    o = s.submesh([keep], append=True)
    V, F = np.asarray(o.vertices), np.asarray(o.faces)
    g = DeformationGraph.from_mesh(V, F, n_nodes=20)
    Q = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, -1.0]])
    solver = GraphRegistration(g, F, _graph_settings(), reverse_points=Q, reverse_normals=Q)
    L = solver._linearise(SphereSDF(), g.identity(), 1e9, 180.0)
    assert solver.boundary[L.rev.nearest[0]] and not L.rev.active[0]
    assert L.rev.active[1]
    with pytest.raises(ValueError, match="reverse_points"):
        GraphRegistration(g, F, _graph_settings(), reverse_points=Q[:, :2], reverse_normals=Q[:, :2])
    with pytest.raises(ValueError, match="projection_steps"):
        GraphRegistration(g, F, _graph_settings(projection_steps=0))


def test_rebase_equals_a_solver_built_on_the_new_rest_shape():
    """Re-basing keeps patterns and analysis and gives the operators of a fresh build on the new shape."""
    s = trimesh.creation.icosphere(2)
    V = np.asarray(s.vertices) * [1.2, 0.9, 0.8]
    g = DeformationGraph.from_mesh(V, s.faces, n_nodes=20)
    idx, w = data_subset(V, 60)
    Q = V[::3] * 1.05
    rev = dict(reverse_points=Q, reverse_normals=Q, reverse_weights=np.ones(len(Q)))
    reg = GraphRegistration(g, s.faces, _graph_settings(), data_vertices=idx, data_weights=w, **rev)
    Rm = Rotation.from_rotvec([0.2, -0.4, 0.3]).as_matrix()
    rng = np.random.default_rng(7)
    V1 = V @ Rm.T + [0.1, 0.0, -0.2] + 0.01 * rng.normal(size=V.shape)
    reg.run(SphereSDF(), settings=_graph_settings(max_steps=2))  # analyse the pattern on the first shape
    solver = reg._solver
    reg.rebase(V1)
    fresh = GraphRegistration(dataclasses.replace(g, V=V1, nodes=V1[g.node_index]), s.faces, _graph_settings(), data_vertices=idx, data_weights=w, **rev)
    assert reg._solver is solver  # the symbolic analysis is kept
    for a, b in ((reg._data_ops, fresh._data_ops), (reg._rev_ops, fresh._rev_ops)):
        assert abs(a.hess - b.hess).max() < 1e-12 and abs(a.grad - b.grad).max() < 1e-12
    assert np.abs(reg._H_con - fresh._H_con).max() < 1e-12
    assert np.allclose(reg.graph.deform(reg.graph.identity()), V1)
    ra = reg.run(SphereSDF(), settings=_graph_settings(max_steps=4))
    rb = fresh.run(SphereSDF(), settings=_graph_settings(max_steps=4))
    assert np.abs(ra.V - rb.V).max() < 1e-8
    with pytest.raises(ValueError, match="rebase needs finite positions"):
        reg.rebase(V1[:-1])


def test_preconditioned_steps_reach_the_exact_steps_result(small_problem):
    """refactor='run' (one factorisation, CG steps) and 'schedule' (exact steps while w_dist rises, one
    factorisation at the top weight) converge to the same registration as exact steps."""
    solver, _ = small_problem
    exact = solver.run(SphereSDF(), settings=_graph_settings(w_dist_start=1.0, max_steps=30, tolerance=1e-8))
    inexact = solver.run(SphereSDF(), refactor="run", cg_iterations=20, settings=_graph_settings(w_dist_start=1.0, max_steps=30, tolerance=1e-8))
    diag = bbox_diagonal(solver.graph.V)
    assert np.abs(exact.V - inexact.V).max() < 1e-3 * diag
    full = solver.run(SphereSDF(), settings=_graph_settings(max_steps=30, tolerance=1e-8))
    scheduled = solver.run(SphereSDF(), refactor="schedule", cg_iterations=20, settings=_graph_settings(max_steps=30, tolerance=1e-8))
    assert np.abs(full.V - scheduled.V).max() < 1e-3 * diag
    # the rising part of the schedule is exact: identical steps until the top weight
    rising = [k for k, s in enumerate(full.steps) if s["w_dist"] < 32.0]
    assert rising and all(scheduled.steps[k]["E"] == full.steps[k]["E"] for k in rising)
    with pytest.raises(ValueError, match="refactor must be 'step', 'run' or 'schedule'"):
        solver.run(SphereSDF(), refactor="never", settings=_graph_settings())
    with pytest.raises(ValueError, match="cg_iterations must be >= 1"):
        solver.run(SphereSDF(), refactor="run", cg_iterations=0, settings=_graph_settings())


def test_pruned_everything_is_diagnosed():
    # the registration says why nothing corresponds (the other causes, scale
    # and no overlap, are tested on transplant.registration.diagnose itself)
    s = trimesh.creation.icosphere(2)
    V, F = s.vertices * [1.0, 0.8, 0.6], np.asarray(s.faces)
    with pytest.raises(RuntimeError, match="Diagnosis: inverted normals"):
        register(V, F[:, ::-1], V, F, target_sdf=MeshSDF(V, F), transform=np.eye(4), settings=RegisterSettings(final_warp=False))


# ---------------------------------------------------------------- landmarks


def _faust_pair(data, src, tgt):
    f = np.load(data / "faust-dev" / "faust-dev.npz")
    o, q = f["remeshed_vertex_offsets"], f["remeshed_face_offsets"]
    Vt = f["remeshed_vertices"][o[tgt] : o[tgt + 1]].astype(float)
    Ft = f["remeshed_faces"][q[tgt] : q[tgt + 1]].astype(np.int64)
    return f["vertices"][src].astype(float), f["faces"].astype(np.int64), Vt, Ft


@pytest.mark.slow
def test_landmarks_stop_the_arms_sliding(shared_data):
    # faust-dev body 0 onto body 20 (another subject, remeshed; its first 6890 vertices are the truth):
    # the arms lie against the torso and slide without landmarks; three pairs (the vertices of
    # the worst 5% of the run without them, farthest-point picked) fix it
    from transplant.registration.register import register

    Vs, Fs, Vt, Ft = _faust_pair(shared_data, 0, 20)
    diag = bbox_diagonal(Vt)
    plain = register(Vs, Fs, Vt, Ft, settings=RegisterSettings(two_way=None))
    e0 = np.linalg.norm(plain.V - Vt[:6890], axis=1) / diag
    assert e0.mean() > 0.02  # without the two-way test: measured 3.16% / 22% (p95)
    lms = [[2401, 2401], [2719, 2719], [2274, Vt[2274].tolist()]]  # a target vertex index or a point
    r = register(Vs, Fs, Vt, Ft, landmarks=lms)
    e = np.linalg.norm(r.V - Vt[:6890], axis=1) / diag
    assert e.mean() <= 0.008 and np.percentile(e, 95) <= 0.02  # measured 0.57% / 1.19%
    res = r.metrics["landmarks"]
    assert [x["source_vertex"] for x in res] == [2401, 2719, 2274]
    for x, (i, _) in zip(res, lms):
        # (metrics divide by the diagonal of the target box in the source frame)
        assert x["residual"] == pytest.approx(np.linalg.norm(r.V[i] - Vt[i]) / diag, rel=0.01)
        assert x["residual"] < 0.01 and x["residual_coarse"] < 0.01


@pytest.mark.slow
def test_two_way_test_keeps_the_hand_off_the_hip(shared_data):
    # faust-dev body 0 (arms down) onto body 20 (arms raised): without the two-way test the hand,
    # which starts beside the hip, is pulled onto the hip and the arm folds (3.16% / 22%, see
    # test_landmarks_stop_the_arms_sliding); with the default test: measured 0.78% / 2.72%
    from transplant.registration.register import register

    Vs, Fs, Vt, Ft = _faust_pair(shared_data, 0, 20)
    r = register(Vs, Fs, Vt, Ft)
    e = np.linalg.norm(r.V - Vt[:6890], axis=1) / bbox_diagonal(Vt)
    assert e.mean() <= 0.01 and np.percentile(e, 95) <= 0.035
    assert max(st["pruned_two_way"] for st in r.metrics["steps"]) > 0


def test_landmarks_pull_and_are_reported():
    from transplant.registration.register import register

    d = make_demo(seed=0, n_frames=1, source_vertices=400, target_factor=2.0)
    V0 = d.source_frames[0]
    truth = d.true_correspondence()
    diag = bbox_diagonal(d.target_rest)
    # a pair that disagrees with the truth by 5% of the diagonal: a heavy landmark wins in the coarse stage
    i = 17
    q = truth[i] + 0.05 * diag * np.array([0.0, 0.0, 1.0])
    base = RegisterSettings(final_warp=False, max_steps=8)
    free = register(V0, d.source_faces, d.target_rest, d.target_faces, settings=base)
    pulled = register(V0, d.source_faces, d.target_rest, d.target_faces, landmarks=[[V0[i].tolist(), q.tolist()]],
                      settings=dataclasses.replace(base, w_landmark=1e5))
    (lm,) = pulled.metrics["landmarks"]
    assert lm["source_vertex"] == i and lm["target"] == pytest.approx(q.tolist())
    assert lm["residual"] < 0.5 * np.linalg.norm(free.V[i] - q) / diag
    assert "landmarks" not in free.metrics


def test_landmark_errors():
    from transplant.deform.graph_solver import GraphRegistration
    from transplant.registration.register import landmark_pairs

    V = np.random.default_rng(0).normal(size=(10, 3))
    with pytest.raises(ValueError, match=r"landmarks\[0\].*not a pair"):
        landmark_pairs([[1, 2, 3]], V, V)
    with pytest.raises(ValueError, match=r"landmarks\[1\]: target vertex 10 is outside"):
        landmark_pairs([[0, 0], [1, 10]], V, V)
    with pytest.raises(ValueError, match=r"landmarks\[0\]: the source side"):
        landmark_pairs([[[1.0, 2.0], 0]], V, V)
    with pytest.raises(ValueError, match="several pairs on source vertex 3"):
        landmark_pairs([[3, 0], [V[3].tolist(), 1]], V, V)
    assert landmark_pairs(None, V, V)[0].shape == (0,)
    s = trimesh.creation.icosphere(2)
    g = DeformationGraph.from_mesh(np.asarray(s.vertices), np.asarray(s.faces), n_nodes=20)
    with pytest.raises(ValueError, match="landmark source vertices"):
        GraphRegistration(g, s.faces, _graph_settings(w_landmark=1.0), landmark_vertices=[len(s.vertices)], landmark_points=[[0.0, 0.0, 0.0]])
    with pytest.raises(ValueError, match="landmark points"):
        GraphRegistration(g, s.faces, _graph_settings(w_landmark=1.0), landmark_vertices=[0], landmark_points=[[0.0, 0.0]])
    with pytest.raises(ValueError, match="landmark weight|w_landmark"):  # the solver or the settings object
        GraphRegistration(g, s.faces, _graph_settings(w_landmark=-1.0), landmark_vertices=[0], landmark_points=[[0.0, 0.0, 0.0]])


def test_weight_schedule_is_the_runs_w_dist_sequence(small_problem):
    from transplant.deform.graph_solver import weight_schedule

    s = _graph_settings(w_dist_start=0.5, w_dist_factor=4.0, max_steps=6)
    assert [(x.w_dist, x.top) for x in weight_schedule(s)] == [
        (0.5, False), (2.0, False), (8.0, False), (32.0, True), (32.0, True), (32.0, True)
    ]
    solver, _ = small_problem
    res = solver.run(SphereSDF(), settings=s)
    assert [st["w_dist"] for st in res.steps] == [x.w_dist for x in weight_schedule(s)][: len(res.steps)]
    with pytest.raises(ValueError, match="w_dist_start"):
        weight_schedule(_graph_settings(w_dist_start=64.0))


def test_timed_adds_the_seconds_of_each_block():
    import time

    from transplant.registration.register import timed

    seconds = {}
    with timed(seconds, "a"):
        time.sleep(0.02)
    first = seconds["a"]
    with timed(seconds, "a"):
        pass
    with pytest.raises(KeyError), timed(seconds, "b"):
        raise KeyError("the block's error passes through")
    assert first >= 0.02 and seconds["a"] >= first and seconds["b"] >= 0.0


def test_frame_maps_the_target_to_the_unit_box_and_back():
    from transplant.registration.register import Frame
    from transplant.geometry.rigid import Similarity

    rng = np.random.default_rng(3)
    sim = Similarity(Rotation.random(random_state=3).as_matrix(), 2.5, np.array([1.0, -2.0, 3.0]))
    Vt = rng.normal(size=(200, 3)) * [3.0, 1.0, 2.0]
    f = Frame.of(sim, Vt)
    Y = f.from_target(Vt)
    assert np.allclose(Y.max(axis=0) + Y.min(axis=0), 0.0) and np.isclose(bbox_diagonal(Y), 1.0)
    assert np.allclose(f.to_target(Y), Vt)
    assert np.isclose(f.diagonal, 2.5 * bbox_diagonal(((Vt - sim.translation) @ sim.rotation) / 2.5))
    assert np.allclose(f.from_source(((Vt - sim.translation) @ sim.rotation) / 2.5), Y)
