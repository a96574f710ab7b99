"""Tests of transplant.tracking: the template tracker of Süßmuth et al. 2010, Sec. 2.

Ground truth comes from the procedural demo (true vertex positions of every
frame) and, when /work/shared exists, from the cactus poses (same vertex
order in every pose; provided by Olga Sorkine-Hornung; from Botsch &
Sorkine, "On Linear Variational Surface Deformation Methods", IEEE TVCG
14(1) 2008) and the horse gallop (48 frames, same connectivity; Sumner &
Popović, "Deformation Transfer for Triangle Meshes", SIGGRAPH 2004, mesh
data distributed by the authors for research).
"""

from __future__ import annotations

from pathlib import Path

import igl
import numpy as np
import pytest
from scipy.spatial import cKDTree

from transplant.deform.arap import ARAPEnergy
from transplant.demo.animation import make_demo
from transplant.geometry.mesh import bbox_diagonal
from transplant.demo.scanner import default_cameras, scan
from transplant.deform.arap import fit_rotations
from transplant.tracking import Tracker, TrackResult, track_sequence
from transplant.settings import TrackSettings

SHARED = Path(__file__).resolve().parents[2] / "shared"


class MeshSDF:
    """Exact signed distance to a mesh, with the HRBF's interface (an analytic stand-in)."""

    def __init__(self, V, F, points):
        self.V = np.ascontiguousarray(V, dtype=np.float64)
        self.F = np.ascontiguousarray(F, dtype=np.int64)
        self.points = np.asarray(points, dtype=np.float64)
        self._tree = cKDTree(self.points)
        d, _ = self._tree.query(self.points, k=2)
        self.spacing = float(d[:, 1].mean())

    def evaluate(self, X):
        X = np.ascontiguousarray(X, dtype=np.float64)
        S, _, C, N = igl.signed_distance(X, self.V, self.F, sign_type=igl.SIGNED_DISTANCE_TYPE_PSEUDONORMAL)
        D = X - C
        L = np.linalg.norm(D, axis=1)
        G = np.where((L > 1e-12)[:, None], D / np.maximum(L, 1e-300)[:, None] * np.sign(S)[:, None], N)
        return S, G

    def nearest_point_distance(self, X):
        return self._tree.query(X)[0]


def _rotation(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


@pytest.fixture(scope="module")
def demo():
    # 20 frames at the speed of the 40-frame demo (duration=40): per-frame
    # motion up to ~2% of the diagonal, as in the full sequence
    return make_demo(seed=0, n_frames=20, source_vertices=1500, duration=40)


@pytest.fixture(scope="module")
def demo_scans(demo):
    X, F = demo.source_frames, demo.source_faces
    cams = default_cameras(X.reshape(-1, 3), n=2)
    rng = np.random.default_rng(7)
    return [scan(X[k], F, cams, noise=0.001, rng=rng, normals=True) for k in range(len(X))]


def _errors(results, X):
    diag = bbox_diagonal(X[0])
    return np.array([np.linalg.norm(r.V - X[k], axis=1).mean() / diag for k, r in enumerate(results)])


# ---------------------------------------------------------------- kernels
def test_kernels_match_reference_arap(demo):
    """The sparse-product ARAP kernels equal the per-edge reference in transplant.deform.arap."""
    X, F = demo.source_frames, demo.source_faces
    tr, ref = Tracker(X[0], F), ARAPEnergy(X[0], F)
    V = X[-1]
    R = tr.solver.rotations(V)
    assert np.abs(R - ref.rotations(V)).max() < 1e-10
    assert np.abs(tr.solver.arap_rhs(R) - ref.rhs(R)).max() < 1e-12 * np.abs(ref.rhs(R)).max() + 1e-14
    assert tr.solver.arap_energy(V) == pytest.approx(ref.energy(V), rel=1e-10)
    # the trace form used inside the step equals the per-edge sum
    assert tr.solver._arap_energy_fast(V, R, tr.solver.covariances(V)) == pytest.approx(ref.energy(V), rel=1e-8)
    # Newton rotations equal the SVD reference
    assert np.abs(R - fit_rotations(tr.solver.covariances(V))).max() < 1e-8


def test_fit_rotations_are_proper_and_closest():
    rng = np.random.default_rng(7)
    S = rng.normal(size=(500, 3, 3))
    R = fit_rotations(S)
    assert np.abs(R @ R.transpose(0, 2, 1) - np.eye(3)).max() < 1e-12
    assert np.allclose(np.linalg.det(R), 1.0)
    # trace(R S) is maximal over rotations (Procrustes): no random rotation beats it
    Q = fit_rotations(rng.normal(size=(500, 3, 3)))
    assert (np.einsum("nij,nji->n", R, S) >= np.einsum("nij,nji->n", Q, S) - 1e-12).all()
    # a reflection-only covariance gives a proper rotation, not the reflection
    assert np.linalg.det(fit_rotations(np.diag([1.0, 1.0, -1.0])[None]))[0] == pytest.approx(1.0)


def test_arap_energy_of_rigid_motion_is_zero(demo):
    X, F = demo.source_frames, demo.source_faces
    tr = Tracker(X[0], F)
    V = X[0] @ _rotation([1, 2, 3], 0.7).T + [0.3, -1.0, 2.0]
    # round-off level relative to sum w |e|^2 (~ the energy of a unit strain)
    scale = float(np.sum(tr.solver._w * np.sum(tr.solver._e**2, axis=1)))
    assert tr.solver.arap_energy(V) < 1e-20 * scale + 1e-24
    assert tr.solver.arap_energy(X[10]) > 1e-6 * scale  # a real deformation is not rigid


def test_pcg_matches_exact_cholesky(demo, demo_scans):
    """The warm-started PCG solve of Eq. 5 agrees with the direct 3n x 3n factorisation."""
    X, F = demo.source_frames, demo.source_faces
    sdf = MeshSDF(X[3], F, demo_scans[3].points)
    opts = dict(max_iterations=3, tolerance=1e-12, energy_tolerance=0.0, coarse="none")
    # exact inner solves: no forcing term, no cap short of convergence
    a = Tracker(X[0], F, settings=TrackSettings(**opts, solver="pcg", cg_tolerance=1e-10, cg_forcing=0.0, cg_max_iterations=500)).step(sdf, X[2])
    b = Tracker(X[0], F, settings=TrackSettings(**opts, solver="cholesky")).step(sdf, X[2])
    diag = bbox_diagonal(X[0])
    # both run the same 3 flip-flop iterations; PCG to 1e-10 relative residual
    assert np.abs(a.V - b.V).max() < 1e-6 * diag
    assert a.cg_iterations > 0 and b.cg_iterations == 0


# ------------------------------------------------------------- invariants
def test_static_sequence_leaves_template_in_place(demo, demo_scans):
    X, F = demo.source_frames, demo.source_faces
    sdf = MeshSDF(X[0], F, demo_scans[0].points)
    # the paper's energy: the coverage term biases a static frame by O(h^2
    # curvature) (test_coverage_term_follows_a_stretch)
    results = track_sequence(X[0], F, [sdf] * 3, settings=TrackSettings(coverage=0.0))
    diag = bbox_diagonal(X[0])
    for r in results:
        assert np.abs(r.V - X[0]).max() < 1e-6 * diag
        assert r.converged and r.rms < 1e-6 * diag


def _asymmetric_blob(subdivisions=3):
    """A closed mesh with no symmetry: an ellipsoid with three bumps of different sizes."""
    import trimesh

    s = trimesh.creation.icosphere(subdivisions)
    V = np.asarray(s.vertices) * [1.0, 0.7, 0.5]
    for centre, height, width in (([1, 0, 0], 0.35, 0.4), ([0, 0.7, 0.3], 0.25, 0.3), ([-0.4, -0.3, 0.5], 0.15, 0.25)):
        c = np.asarray(centre, float)
        c = c / np.linalg.norm(c / [1.0, 0.7, 0.5])  # onto the ellipsoid
        w = np.exp(-np.sum((V - c) ** 2, axis=1) / width**2)
        V = V + height * w[:, None] * (c / np.linalg.norm(c))
    return V, np.asarray(s.faces, dtype=np.int64)


def _rigid_sequence(V, n_frames, angle, step):
    c = V.mean(axis=0)
    return [(V - c) @ _rotation([0.3, 1.0, 0.2], angle * k).T + c + step * k * np.array([1.0, -0.5, 0.3]) for k in range(n_frames)]


def _blob_sdfs(frames, F):
    cams = default_cameras(np.vstack(frames), n=2)
    rng = np.random.default_rng(7)
    return [MeshSDF(V, F, scan(V, F, cams, noise=0.0, rng=rng).points) for V in frames]


@pytest.mark.slow  # more than 3 s with the coarse stage on every frame
def test_rigidly_moved_sequence_gives_rigidly_moved_template():
    """On a shape without symmetry a rigid motion gives a rigidly moved template.

    Per frame 3 degrees of rotation and 1% of the diagonal of translation;
    exact distances to noise-free scans (so the only error is the tracker's).
    The deformation-graph stage represents the rigid motion exactly. The
    flip-flop alone converges slowly on rotations (the rotation spreads
    through the local/global alternation a ring per iteration): measured
    0.37% of the diagonal after one frame of 10 iterations, which is why the
    bound is asserted with the coarse stage.
    """
    V0, F = _asymmetric_blob()
    diag = bbox_diagonal(V0)
    frames = _rigid_sequence(V0, 8, np.radians(3.0), 0.01 * diag / np.linalg.norm([1.0, -0.5, 0.3]))
    # without the coverage term's O(h^2 curvature) bias (test_coverage_term_follows_a_stretch)
    results = track_sequence(V0, F, _blob_sdfs(frames, F), settings=TrackSettings(coarse="graph", coverage=0.0))
    err = _errors(results, np.array(frames))
    # bound from the brief: a rigid motion is reproduced to 0.05% of the diagonal
    assert err.max() < 5e-4
    for r in results:
        assert r.converged and r.coarse_steps > 0
        assert r.energies[-1] < 1e-6 * diag**2


def test_auto_coarse_stage_runs_where_the_start_is_off_the_frame():
    """``coarse='auto'`` on a steady rigid motion (3 degrees and 5% of the diagonal per frame).

    Every frame is the one before moved by the same rigid motion. The
    template frame starts on itself: no vertex is off, and neither the
    prediction nor the coarse stage is needed. The first moved frame has no
    prediction that carries the motion (the history is the static template
    frame): most vertices start off and the stage runs. From the third frame
    on the prediction repeats the motion, almost no vertex is off, and the
    stage is skipped.
    """
    V0, F = _asymmetric_blob()
    diag = bbox_diagonal(V0)
    # frame k + 1 = T(frame k) for one rigid motion T: the motion the prediction repeats
    R, c, t = _rotation([0.3, 1.0, 0.2], np.radians(3.0)), V0.mean(axis=0), 0.05 * diag * np.array([1.0, -0.5, 0.3]) / np.linalg.norm([1.0, -0.5, 0.3])
    frames = [V0]
    for _ in range(3):
        frames.append((frames[-1] - c) @ R.T + c + t)
    sdfs = _blob_sdfs(frames, F)
    results = track_sequence(V0, F, sdfs, settings=TrackSettings(coarse="auto", coverage=0.0))
    assert [r.coarse_steps > 0 for r in results] == [False, True, False, False]
    assert results[0].off_initial <= 0.05 and not results[0].predicted
    assert results[1].off_initial > 0.5 and results[1].distance_initial > 1.5
    assert all(r.predicted and r.off_initial <= 0.05 for r in results[2:])
    assert _errors(results, np.array(frames)).max() < 5e-4  # 0.05% of the diagonal
    # without the coarse stage the flip-flop does not reach the frame
    plain = track_sequence(V0, F, sdfs, settings=TrackSettings(coarse="none", predict=False, coverage=0.0))
    assert _errors(plain, np.array(frames)).max() > 10 * 5e-4
    # without a prediction the stage runs on every frame that starts off
    unpredicted = track_sequence(V0, F, sdfs, settings=TrackSettings(coarse="auto", predict=False, coverage=0.0))
    assert [r.coarse_steps > 0 for r in unpredicted] == [False, True, True, True]
    assert _errors(unpredicted, np.array(frames)).max() < 5e-4


def test_gentle_frames_start_from_the_previous_result():
    """A frame the previous result already fits (at most ``coarse_fraction`` of its vertices off) is tracked
    from that result, as in the paper: no prediction, no coarse stage; a frame it does not fit is predicted."""
    V0, F = _asymmetric_blob()
    diag = bbox_diagonal(V0)
    c = V0.mean(axis=0)

    def move(V, degrees, t):
        return (V - c) @ _rotation([0.0, 0.0, 1.0], np.radians(degrees)).T + c + t

    # two frames of a tiny motion (0.05% of the diagonal), then two of a large one (5%)
    small, large = 5e-4 * diag * np.array([1.0, 0.0, 0.0]), 5e-2 * diag * np.array([1.0, 0.0, 0.0])
    frames = [V0, move(V0, 0.05, small)]
    frames.append(move(frames[-1], 0.05, small))
    frames.append(move(frames[-1], 3.0, large))
    frames.append(move(frames[-1], 3.0, large))
    res = track_sequence(V0, F, _blob_sdfs(frames, F), settings=TrackSettings(coarse="auto", coverage=0.0))
    assert [r.predicted for r in res[:3]] == [False, False, False]
    assert [r.coarse_steps for r in res[:3]] == [0, 0, 0]
    assert all(r.off_initial <= 0.05 for r in res[:3])
    assert res[4].predicted  # the large motion does not fit: the prediction carries it on
    assert _errors(res, np.array(frames)).max() < 1e-3


def test_a_rejected_prediction_is_registered_too():
    """When the prediction fits the frame worse (median ``|f|``) than the previous result, the coarse stage
    runs from both and keeps the lower truncated energy.

    The median test is made to reject every prediction (the previous result's probe reports zero
    distances while counting all its vertices off the frame); on a steady rigid motion of 12 degrees and
    5% of the diagonal per frame the run from the prediction still wins on the third frame.
    """
    V0, F = _asymmetric_blob()
    diag = bbox_diagonal(V0)
    frames = _rigid_sequence(V0, 3, np.radians(12.0), 0.05 * diag / np.linalg.norm([1.0, -0.5, 0.3]))
    sdfs = _blob_sdfs(frames, F)

    class Rejecting(Tracker):
        def _probe(self, sdf, X):
            return np.zeros(len(X)), 1.0

    tr = Rejecting(V0, F, settings=TrackSettings(coverage=0.0))
    r0 = tr.step(sdfs[0], V0)
    r1 = tr.step(sdfs[1], r0.V)
    r2 = tr.step(sdfs[2], r1.V)
    assert r2.predicted and r2.coarse_steps > 0
    assert np.linalg.norm(r2.V - frames[2], axis=1).mean() / diag < 5e-4


@pytest.mark.slow  # more than 3 s with the coarse stage on every frame
def test_prediction_carries_a_rigid_motion_on():
    """Constant-velocity prediction by rigid node maps starts the next frame of a steady rigid motion on it.

    12 degrees about the moving centroid and 5% of the diagonal per frame.
    Repeating the last motion per node (rotation about the node, the node's
    displacement) differs from that motion by the turn of the lever arms,
    second order in the angle: measured 0.9% of the diagonal mean vertex
    error against 5.7% for the previous frame as the start (bound: a
    quarter of it).
    """
    V0, F = _asymmetric_blob()
    diag = bbox_diagonal(V0)
    frames = _rigid_sequence(V0, 4, np.radians(12.0), 0.05 * diag / np.linalg.norm([1.0, -0.5, 0.3]))
    sdfs = _blob_sdfs(frames, F)
    tr = Tracker(V0, F, settings=TrackSettings(coarse="graph", coverage=0.0))
    r0 = tr.step(sdfs[0], V0)
    r1 = tr.step(sdfs[1], r0.V)
    assert r1.distance_initial > 1.5  # no history yet: starts from frame 0
    r2 = tr.step(sdfs[2], r1.V)  # the tracker's own history: frames 0 -> 1 predict 2
    assert r2.distance_initial < 0.5 * r1.distance_initial
    assert np.linalg.norm(r2.V - frames[2], axis=1).mean() / diag < 5e-4
    # the prediction itself, with an explicit history; a wrong-shaped one is an error
    P, X = tr.start.predicted_start(r1.V, r0.V)
    assert X.shape == (tr.start.coarse_solver().m, 3, 4)
    stay = np.linalg.norm(r1.V - frames[2], axis=1).mean()
    assert np.linalg.norm(P - frames[2], axis=1).mean() < 0.25 * stay
    with pytest.raises(ValueError, match="V_before must be a finite"):
        tr.step(sdfs[3], r2.V, V_before=r2.V[:-1])
    # without the history (another start than the last result) nothing is predicted
    assert tr.start.predicted_start(r2.V + 1e-3, None, tr._history) is None


def _stretched_capsule(factor):
    """A capsule (axis z) and the same capsule stretched along its axis by ``factor``, bottom end fixed."""
    import trimesh

    m = trimesh.creation.capsule(height=2.0, radius=0.3, count=[24, 24])
    V0 = np.asarray(m.vertices)
    V1 = V0.copy()
    V1[:, 2] = V0[:, 2].min() + (V0[:, 2] - V0[:, 2].min()) * factor
    return V0, V1, np.asarray(m.faces, dtype=np.int64)


def test_coverage_term_follows_a_stretch():
    """A stretch along a smooth body: the one-sided distance lets the template stay short, the coverage term does not.

    The capsule is stretched by 20% along its axis (the top end moves by
    20% of the diagonal); exact distances to noise-free scans from 2
    cameras. The paper's energy keeps the unstretched length: the top of the
    tracked mesh stays inside the scanned body, where its vertices see the
    side wall as nearest surface and are pruned by the angle test (measured:
    top end 0.52 below the scan's, 9.0% mean error). With the coverage term
    the top reaches the scan (measured: 0.01 below, 2.6% mean error; the
    rest is the stretch distributed along the body by ARAP).
    """
    V0, V1, F = _stretched_capsule(1.2)
    sdfs = _blob_sdfs([V0, V1], F)
    diag = bbox_diagonal(V0)
    top = V1[:, 2].max()
    plain = track_sequence(V0, F, sdfs, settings=TrackSettings(coarse="none", coverage=0.0))
    cov = track_sequence(V0, F, sdfs, settings=TrackSettings(coarse="none", coverage=1.0))
    assert top - plain[1].V[:, 2].max() > 0.15 * diag
    assert abs(top - cov[1].V[:, 2].max()) < 0.02 * diag
    err = _errors(cov, np.array([V0, V1]))
    assert err[1] < 0.5 * _errors(plain, np.array([V0, V1]))[1]
    assert cov[1].coverage_pairs > 0 and plain[1].coverage_pairs == 0
    # the static frame stays put up to the term's discretisation bias (scan
    # points on the flat faces vs the vertices' tangent planes; measured
    # 0.08% of the diagonal on this 578-vertex mesh)
    assert err[0] < 2e-3


def test_coverage_energy_and_system_are_consistent(demo, demo_scans):
    """The linearised coverage energy equals its per-pair sum, and PCG agrees with Cholesky with the term on."""
    from scipy.spatial import cKDTree

    X, F = demo.source_frames, demo.source_faces
    sdf = MeshSDF(X[3], F, demo_scans[3].points)
    tr = Tracker(X[0], F, settings=TrackSettings(coverage=1.0, coverage_samples=2000))
    P, G = tr.solver.coverage_samples_of(sdf)
    assert len(P) == 2000
    cov = tr.solver.coverage_pairs(X[2], P, G)
    M = tr.solver.vertex_normals(X[2])
    _, i = cKDTree(X[2]).query(P)
    keep = ~tr.solver._boundary[i] & (np.einsum("ij,ij->i", M[i], G) >= 0.0)
    Y = X[2] + 0.01 * np.random.default_rng(0).normal(size=X[2].shape)
    ref = tr.n / len(P) * np.sum(np.einsum("ij,ij->i", Y[i[keep]] - P[keep], M[i[keep]]) ** 2)
    assert cov.pairs == int(keep.sum())
    assert cov.energy(Y) == pytest.approx(ref, rel=1e-9)
    opts = dict(max_iterations=3, tolerance=1e-12, energy_tolerance=0.0, coarse="none", coverage=1.0)
    a = Tracker(X[0], F, settings=TrackSettings(**opts, solver="pcg", cg_tolerance=1e-10, cg_forcing=0.0, cg_max_iterations=1000)).step(sdf, X[2])
    b = Tracker(X[0], F, settings=TrackSettings(**opts, solver="cholesky")).step(sdf, X[2])
    assert np.abs(a.V - b.V).max() < 1e-6 * bbox_diagonal(X[0])
    # an sdf without scan points cannot give the term
    class NoPoints:
        spacing = sdf.spacing
        evaluate = sdf.evaluate
        nearest_point_distance = sdf.nearest_point_distance

    with pytest.raises(ValueError, match="coverage > 0 needs the scan points"):
        tr.step(NoPoints(), X[2])


@pytest.mark.slow
@pytest.mark.skipif(not SHARED.exists(), reason="shared data folder not available")
def test_cactus_rigidly_moved_gives_rigidly_moved_template():
    """The same invariant on the cactus (real, asymmetric geometry; exact distances)."""
    from transplant.io.meshio import read_mesh

    m = read_mesh(SHARED / "data" / "cactus" / "cactus0.ply")
    diag = bbox_diagonal(m.V)
    frames = _rigid_sequence(m.V, 6, np.radians(3.0), 0.01 * diag / np.linalg.norm([1.0, -0.5, 0.3]))
    results = track_sequence(m.V, m.F, _blob_sdfs(frames, m.F), settings=TrackSettings(coarse="graph", coverage=0.0))
    assert _errors(results, np.array(frames)).max() < 5e-4  # 0.05% of the diagonal (the brief's bound)


# --------------------------------------------------------------- accuracy
@pytest.mark.slow  # more than 3 s with the coarse stage on every frame
def test_demo_tracking_exact_distance(demo, demo_scans):
    """Tracking the demo through its scans (occlusion from 2 cameras) with exact distances.

    Measured: mean vertex error 1.3% of the diagonal, max 2.3%, while the
    tracked vertices lie within 0.1% of the true surface. The paper's energy
    (ARAP against the rest shape + distance) is lower for the tracked result
    than for the ground truth: the creature is nearly rotationally symmetric,
    so the motion tangential to the surface (spin about its axis, twist) is
    only weakly visible in the data. The bounds below are those measurements
    plus a margin; the surface-distance bound is the real fit criterion.
    """
    X, F = demo.source_frames, demo.source_faces
    sdfs = [MeshSDF(X[k], F, demo_scans[k].points) for k in range(len(X))]
    results = track_sequence(X[0], F, sdfs)
    err = _errors(results, X)
    assert err.mean() < 0.02 and err.max() < 0.03
    diag = bbox_diagonal(X[0])
    for k, r in enumerate(results):
        seen = sdfs[k].nearest_point_distance(r.V) < 3 * sdfs[k].spacing
        d = np.abs(sdfs[k].evaluate(r.V)[0][seen])
        # the seen part fits the surface: measured mean <= 0.1% of the diagonal
        # (the scan noise is 0.1% rms), bound 0.2%
        assert d.mean() < 2e-3 * diag
        assert isinstance(r, TrackResult) and r.iterations >= 1


@pytest.mark.slow
def test_demo_tracking_with_hrbf():
    """The issue's case: the 40-frame demo (3000 vertices), 2 cameras, 0.1% depth
    noise, an HRBF fitted to every scan, the true first frame as template."""
    from transplant.implicit.hrbf import HRBF

    d = make_demo(seed=0, n_frames=40, source_vertices=3000)
    X, F = d.source_frames, d.source_faces
    cams = default_cameras(X.reshape(-1, 3), n=2)
    rng = np.random.default_rng(7)
    sdfs = [HRBF.fit(*scan(X[k], F, cams, noise=0.001, rng=rng, normals=True)[:2]) for k in range(len(X))]
    err = _errors(track_sequence(X[0], F, sdfs), X)
    # the bounds: mean over frames <= 0.5% of the diagonal, no frame
    # above 1.5%, last 10 frames at most 2x the first 10 (measured with the
    # defaults: README.md)
    assert err.mean() <= 0.005
    assert err.max() <= 0.015
    assert err[-10:].mean() <= 2.0 * err[:10].mean()


@pytest.mark.slow
@pytest.mark.skipif(not SHARED.exists(), reason="shared data folder not available")
def test_cactus_sequence_default_settings():
    """All 19 cactus poses (Botsch & Sorkine 2008 data, courtesy Olga Sorkine-Hornung), scanned and tracked with the defaults.

    Consecutive poses differ by 4-17% of the diagonal, in no temporal order
    (the prediction rarely fits better than the previous pose). Per pose: 3
    cameras framing it, 0.1% depth noise, an HRBF fitted to the scan;
    tracked 0 -> 1 -> ... -> 18 from pose 0 with the tracker's defaults
    (prediction, coverage term, coarse stage where the start is off the
    frame, recovery).

    Poses 1-3 are not as-rigid-as-possible deformations of pose 0: the lower
    body is stretched by 14% along its axis with the base fixed. Without the
    coverage term the tracker slides the unstretched body up its own axis
    (transplant.tracking.solver, module notes).

    The bounds are the issue's: mean <= 0.5% of the diagonal, no frame above
    1.5%, last 5 frames at most 1.5x the first 5 (measured: docs/measurements.md,
    ``python bench/bench_track_real.py --data cactus``).
    """
    from transplant.implicit.hrbf import HRBF
    from transplant.io.meshio import read_mesh

    D = SHARED / "data" / "cactus"
    X = np.stack([read_mesh(D / f"cactus{k}.ply").V for k in range(19)])
    F = read_mesh(D / "cactus0.ply").F
    rng = np.random.default_rng(7)
    scans = [scan(X[k], F, default_cameras(X[k], n=3), noise=0.001, rng=rng) for k in range(len(X))]
    sdfs = [HRBF.fit(s.points, s.normals) for s in scans]
    err = _errors(track_sequence(X[0], F, sdfs), X)
    assert err[0] < 2e-3  # the template frame stays put (the scan noise and the coverage term's bias)
    assert err.mean() <= 0.005
    assert err.max() <= 0.015
    assert err[-5:].mean() <= 1.5 * err[:5].mean()


@pytest.mark.slow
@pytest.mark.skipif(not SHARED.exists(), reason="shared data folder not available")
def test_horse_gallop_default_settings():
    """The 48-frame horse gallop (Sumner & Popović 2004 data), scanned and tracked with the defaults.

    The legs move 10-23% of the diagonal between frames, the body 1-2%.
    3 cameras framing the whole sequence, 0.1% depth noise, points only (PCA
    normals turned towards their camera), an HRBF per scan, the true first
    frame as template. Bounds from the issue: mean vertex error <= 1% of the
    diagonal, no frame above 2%, mean of the last 10 frames at most 1.5x the
    first 10 (measured: docs/measurements.md, ``python bench/bench_track_real.py
    --data horse``).
    """
    from transplant.implicit.hrbf import HRBF
    from transplant.geometry.pointcloud import estimate_normals

    z = np.load(SHARED / "data" / "horse-gallop" / "horse-gallop.npz")
    X, F = z["vertices"].astype(np.float64), z["faces"].astype(np.int64)
    cams = default_cameras(X.reshape(-1, 3), n=3)
    rng = np.random.default_rng(7)
    sdfs = []
    for k in range(len(X)):
        s = scan(X[k], F, cams, noise=0.001, rng=rng, normals=False)
        sdfs.append(HRBF.fit(s.points, estimate_normals(s.points, viewpoint=s.viewpoints)))
    err = _errors(track_sequence(X[0], F, sdfs), X)
    assert err.mean() <= 0.010
    assert err.max() <= 0.020
    assert err[-10:].mean() <= 1.5 * err[:10].mean()


# ------------------------------------------------------------- error paths
class _NaNSDF(MeshSDF):
    def evaluate(self, X):
        f, g = super().evaluate(X)
        f[0] = np.nan
        return f, g


def test_step_rejects_bad_input(demo, demo_scans):
    X, F = demo.source_frames, demo.source_faces
    tr = Tracker(X[0], F)
    sdf = MeshSDF(X[1], F, demo_scans[1].points)
    with pytest.raises(ValueError, match=r"V_init must have the template's shape"):
        tr.step(sdf, X[0][:-1])
    bad = X[0].copy()
    bad[5, 1] = np.nan
    with pytest.raises(ValueError, match="1 vertices with NaN"):
        tr.step(sdf, bad)
    with pytest.raises(ValueError, match="has no 'evaluate'"):
        tr.step(object(), X[0])
    sdf_bad = MeshSDF(X[1], F, demo_scans[1].points)
    sdf_bad.spacing = 0.0
    with pytest.raises(ValueError, match="spacing must be a positive"):
        tr.step(sdf_bad, X[0])
    with pytest.raises(RuntimeError, match="NaN or infinite"):
        tr.step(_NaNSDF(X[1], F, demo_scans[1].points), X[0])


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(alpha=0.0), r"track.alpha has bad value 0.0; allowed: a number > 0"),
        (dict(max_iterations=0), r"track.max_iterations has bad value 0; allowed: a whole number >= 1"),
        (dict(tolerance=-1.0), r"track.tolerance has bad value -1.0; allowed: a number > 0"),
        (dict(prune_distance=0.0), r"track.prune_distance has bad value 0.0; allowed: a number > 0"),
        (dict(prune_angle=0.0), r"track.prune_angle has bad value 0.0; allowed: a number > 0 and <= 180"),
        (dict(solver="lu"), r"track.solver has bad value 'lu'; allowed: one of 'pcg', 'cholesky'"),
        (dict(cg_tolerance=0.0), r"track.cg_tolerance has bad value 0.0; allowed: a number > 0"),
        (dict(cg_max_iterations=0), r"track.cg_max_iterations has bad value 0; allowed: a whole number >= 1"),
        (dict(rigid_iterations=-1), r"track.rigid_iterations has bad value -1; allowed: a whole number >= 0"),
        (dict(rigid_samples=3), r"track.rigid_samples has bad value 3; allowed: a whole number >= 6"),
        (dict(energy_tolerance=-1e-3), r"track.energy_tolerance has bad value -0.001; allowed: a number >= 0"),
        (dict(cg_forcing=1.0), r"track.cg_forcing has bad value 1.0; allowed: a number >= 0 and < 1"),
        (dict(cg_forcing_min=-0.1), r"track.cg_forcing_min has bad value -0.1; allowed: a number >= 0"),
        (dict(cg_forcing_min=float("nan")), r"track.cg_forcing_min has bad value nan \(not finite\); allowed: a number >= 0"),
        (dict(coarse="always"), r"track.coarse has bad value 'always'; allowed: one of 'auto', 'graph', 'none'"),
        (dict(coarse_threshold=0.0), r"track.coarse_threshold has bad value 0.0; allowed: a number > 0"),
        (dict(coarse_nodes=2), r"track.coarse_nodes has bad value 2; allowed: a whole number >= 5, or null"),
        (dict(coarse_samples=0), r"track.coarse_samples has bad value 0; allowed: a whole number >= 1, or null"),
        (dict(coverage=-1.0), r"track.coverage has bad value -1.0; allowed: a number >= 0"),
        (dict(coverage_angle=0.0), r"track.coverage_angle has bad value 0.0; allowed: a number > 0 and <= 180"),
        (dict(coverage_samples=0), r"track.coverage_samples has bad value 0; allowed: a whole number >= 1, or null"),
        (dict(coarse_retry=1.5), r"track.coarse_retry has bad value 1.5; allowed: a number >= 0 and <= 1"),
        (dict(coarse_fraction=1.0), r"track.coarse_fraction has bad value 1.0; allowed: a number >= 0 and < 1"),
        (dict(coarse_fraction=-0.1), r"track.coarse_fraction has bad value -0.1; allowed: a number >= 0 and < 1"),
        (dict(recover=0.5), r"track.recover has bad value 0.5; allowed: 0, or a number >= 1"),
    ],
)
def test_tracker_rejects_bad_options(demo, kwargs, match):
    with pytest.raises(ValueError, match=match):
        Tracker(demo.source_frames[0], demo.source_faces, settings=TrackSettings(**kwargs))


def test_tracker_rejects_more_coarse_nodes_than_template_vertices(demo):
    n = len(demo.source_frames[0])
    with pytest.raises(ValueError, match=rf"track.coarse_nodes must be at most the template's {n} vertices, got {n + 1}"):
        Tracker(demo.source_frames[0], demo.source_faces, settings=TrackSettings(coarse_nodes=n + 1))


def test_tracker_rejects_bad_template(demo):
    V = demo.source_frames[0].copy()
    V[0] = np.inf
    with pytest.raises(ValueError, match="NaN or infinite"):
        Tracker(V, demo.source_faces)


def test_non_convergence_is_reported_not_raised(demo, demo_scans):
    X, F = demo.source_frames, demo.source_faces
    sdf = MeshSDF(X[6], F, demo_scans[6].points)
    r = Tracker(X[0], F, settings=TrackSettings(max_iterations=1, tolerance=1e-12)).step(sdf, X[0])
    assert not r.converged and r.iterations == 1 and r.max_move > 0
    assert len(r.energies) == 2 and r.energies[1] < r.energies[0]


@pytest.mark.slow  # four full-schedule registrations
def test_an_energy_jump_is_recovered_from_the_template():
    """A wrong previous result (the shape turned by 90 degrees about its centre) makes the frame's
    energy jump; the tracker registers the frame again from the previous pose and from the
    template and keeps the result of lowest truncated energy: the template's, on the truth.
    With ``recover=0`` the frame fails its check and the repair mends it; with the repair off
    too, the wrong start stays wrong."""
    V0, F = _asymmetric_blob()
    sdfs = _blob_sdfs([V0, V0], F)
    diag = bbox_diagonal(V0)
    c = V0.mean(axis=0)
    wrong = (V0 - c) @ _rotation([0.2, 0.3, 1.0], np.radians(90.0)).T + c
    err = {}
    for recover, repair in ((2.0, True), (0.0, True), (0.0, False)):
        tr = Tracker(V0, F, settings=TrackSettings(recover=recover, coverage=0.0, repair=repair))
        r0 = tr.step(sdfs[0], V0)
        assert not r0.recovered  # no previous frame: nothing to compare with
        r1 = tr.step(sdfs[1], wrong)
        err[recover, repair] = np.linalg.norm(r1.V - V0, axis=1).mean() / diag
        assert r1.recovered == (recover > 0)
        assert r1.repaired == (recover == 0 and repair)
        assert r1.check_ok == (recover > 0 or repair)
    assert max(err[2.0, True], err[0.0, True]) < 1e-3 < 0.1 < err[0.0, False]


def test_resume_rejects_bad_state(demo):
    tr = Tracker(demo.source_frames[0], demo.source_faces)
    with pytest.raises(ValueError, match=r"energy must be a finite number >= 0"):
        tr.resume(float("nan"), 0.1)
    with pytest.raises(ValueError, match=r"holes must be a fraction in \[0, 1\]"):
        tr.resume(1.0, 1.5)
    tr.resume(1.0, 0.2)
    assert (tr._E_last, tr._far_last) == (1.0, 0.2)
