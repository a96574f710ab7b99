"""Results do not depend on the units and placement of the target or of the scans.

A target in other units, turned and moved, ``S(target)`` for a similarity
``S``, must receive ``S`` of the animation that ``target`` receives; scans
in millimetres must give the animation in metres times 1000. Errors are
measured as the largest (or mean) vertex distance in units of the
bounding-box diagonal of the unmapped result.
"""

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from transplant.transfer.binding import bind
from transplant.transfer.retarget import DeformationTransfer, retarget
from transplant.demo.animation import make_demo
from transplant.geometry.mesh import bbox_diagonal, principal_diagonal
from transplant.registration.register import register
from transplant.transfer.target import TargetTransfer
from transplant.settings import TemplateSettings

CACTUS = Path(__file__).resolve().parents[2] / "shared" / "data" / "cactus"

# (scale, rotation angle in degrees, translation in units of the scaled size):
# the range the workflow promises, 1e-3 to 1e3, any rotation, up to 1e4 sizes away
SIMILARITIES = [
    (1.0, 0.0, 10.0),
    (100.0, 0.0, 0.0),
    (1000.0, 0.0, 1e4),
    (1.0, 90.0, 0.0),
    (0.01, 45.0, -3.0),
    (1e-3, 123.0, 1e4),
    (1e3, 250.0, -1e4),
    (20.0, 70.0, 50.0),
]


def similarity(scale: float, degrees: float, offset: float, size: float) -> np.ndarray:
    """4x4 matrix ``x -> scale R x + t`` with ``|t| = offset * scale * size`` along a fixed direction."""
    axis = np.array([0.3, 0.5, 0.8]) / np.linalg.norm([0.3, 0.5, 0.8])
    M = np.eye(4)
    M[:3, :3] = scale * Rotation.from_rotvec(np.radians(degrees) * axis).as_matrix()
    M[:3, 3] = offset * scale * size * np.array([0.6, -0.48, 0.64])
    return M


def apply(M: np.ndarray, X: np.ndarray) -> np.ndarray:
    return X @ M[:3, :3].T + M[:3, 3]


def worst(A: np.ndarray, B: np.ndarray, size: float) -> float:
    """Largest vertex distance over all frames, in units of ``size``."""
    return float(np.linalg.norm(np.asarray(A) - np.asarray(B), axis=-1).max() / size)


@pytest.fixture(scope="module")
def demo():
    return make_demo(seed=0, n_frames=6, source_vertices=800, target_factor=2.0)


def _bent_reference(d) -> np.ndarray:
    """A non-trivial ``M_R``: the reference frame stretched unevenly along its length."""
    V = d.source_frames[0]
    c = V.mean(axis=0)
    u = (V - c) @ np.linalg.svd(V - c, full_matrices=False)[2][0]
    return c + (V - c) * (1.0 + 0.25 * np.tanh(3.0 * u / np.abs(u).max()))[:, None]


@pytest.mark.parametrize("s, deg, off", SIMILARITIES)
def test_retarget_onto_a_similar_reference_gives_the_similar_animation(demo, s, deg, off):
    # M_R = S(A0) -> every frame is S(frame): translations scale with S, and
    # rotations turn about the target's own centre in the target's frame
    A, F = demo.source_frames, demo.source_faces
    size = bbox_diagonal(A[0])
    M = similarity(s, deg, off, size)
    out = retarget(A[0], F, apply(M, A[0]), A)
    assert worst(out, apply(M, A), s * size) <= 1e-6


@pytest.mark.parametrize("s, deg, off", SIMILARITIES[2:6])
def test_retarget_and_transfer_commute_with_similarities(demo, s, deg, off):
    A, F = demo.source_frames, demo.source_faces
    Vt, Ft = demo.target_rest, demo.target_faces
    VR = _bent_reference(demo)
    size = bbox_diagonal(VR)
    M = similarity(s, deg, off, size)

    def transplant(VR, Vt):
        frames = retarget(A[0], F, VR, A)
        tt = TargetTransfer(Vt, Ft, bind(VR, F, Vt), VR)
        return frames, np.stack([tt.frame(f).V for f in frames])

    frames, out = transplant(VR, Vt)
    frames_S, out_S = transplant(apply(M, VR), apply(M, Vt))
    assert worst(frames_S, apply(M, frames), s * size) <= 1e-6
    assert worst(out_S, apply(M, out), s * size) <= 1e-6


def test_the_frame_similarity_is_recovered(demo):
    A, F = demo.source_frames, demo.source_faces
    M = similarity(7.0, 33.0, 5.0, bbox_diagonal(A[0]))
    dt = DeformationTransfer(A[0], F, apply(M, A[0]))
    assert dt.frame.scale == pytest.approx(7.0, rel=1e-12)
    assert np.allclose(dt.frame.scale * dt.frame.rotation, M[:3, :3], atol=1e-9)
    # solve_unplaced is reported in the target's frame: at the reference frame it is M_R
    assert worst(dt.solve_unplaced(A[0]), apply(M, A[0]), 7.0 * bbox_diagonal(A[0])) <= 1e-9


def test_principal_diagonal_ignores_rotation_and_translation(demo):
    V = demo.target_rest
    M = similarity(3.0, 77.0, 100.0, bbox_diagonal(V))
    assert principal_diagonal(apply(M, V)) == pytest.approx(3.0 * principal_diagonal(V), rel=1e-9)
    # the axis-aligned diagonal does change with the rotation
    assert abs(bbox_diagonal(apply(M, V)) / (3.0 * bbox_diagonal(V)) - 1.0) > 1e-3


def _pipeline(d, Vt, transform):
    """The workflow's stages after tracking: register, retarget, bind, transfer."""
    A, F, Ft = d.source_frames, d.source_faces, d.target_faces
    reg = register(A[0], F, Vt, Ft, transform=transform)
    frames = retarget(A[0], F, reg.V, A, frame=reg.prealign.transform)
    tt = TargetTransfer(Vt, Ft, bind(reg.V, F, Vt), reg.V)
    return reg.V, np.stack([tt.frame(f).V for f in frames])


@pytest.mark.slow
def test_given_transform_pipeline_is_equivariant(demo):
    Vt = demo.target_rest
    size = bbox_diagonal(Vt)
    reg, out = _pipeline(demo, Vt, np.eye(4))
    M = similarity(1000.0, 70.0, 1e4, size)
    reg_S, out_S = _pipeline(demo, apply(M, Vt), M)  # transform: source -> the moved target
    assert worst(reg_S, apply(M, reg), 1000.0 * size) <= 1e-4
    assert worst(out_S, apply(M, out), 1000.0 * size) <= 1e-4


@pytest.mark.slow
@pytest.mark.parametrize("s, deg, off", [(1e-3, 45.0, -3.0), (20.0, 70.0, 50.0), (1.0, 180.0, 1e4)])
def test_given_transform_pipeline_is_equivariant_over_the_range(demo, s, deg, off):
    Vt = demo.target_rest
    size = bbox_diagonal(Vt)
    reg, out = _pipeline(demo, Vt, np.eye(4))
    M = similarity(s, deg, off, size)
    reg_S, out_S = _pipeline(demo, apply(M, Vt), M)
    assert worst(reg_S, apply(M, reg), s * size) <= 1e-4
    assert worst(out_S, apply(M, out), s * size) <= 1e-4


@pytest.mark.slow
@pytest.mark.skipif(not CACTUS.exists(), reason="../shared/data/cactus is not beside this checkout")
def test_automatic_prealignment_pipeline_is_equivariant():
    # cactus: provided by Olga Sorkine-Hornung; from Botsch & Sorkine, "On Linear
    # Variational Surface Deformation Methods", IEEE TVCG 14(1), 2008.
    # Source animation: poses 0-4; target: pose 4 remeshed (its own triangulation)
    import pymeshlab

    from transplant.io.meshio import read_mesh

    poses = [read_mesh(CACTUS / f"cactus{i}.ply") for i in range(5)]
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(poses[4].V, poses[4].F))
    edge = float(np.mean(np.linalg.norm(poses[4].V[poses[4].F[:, 0]] - poses[4].V[poses[4].F[:, 1]], axis=1)))
    ms.meshing_isotropic_explicit_remeshing(targetlen=pymeshlab.PureValue(0.8 * edge), iterations=5)
    Vt = ms.current_mesh().vertex_matrix().astype(np.float64)
    Ft = ms.current_mesh().face_matrix().astype(np.int64)

    class Seq:  # the fields _pipeline reads
        source_frames = np.stack([p.V for p in poses])
        source_faces = poses[0].F
        target_faces = Ft

    size = bbox_diagonal(Vt)
    reg, out = _pipeline(Seq, Vt, None)
    for s, deg, off in [(20.0, 70.0, 50.0), (1e-3, 150.0, 1e4)]:
        M = similarity(s, deg, off, size)
        reg_S, out_S = _pipeline(Seq, apply(M, Vt), None)
        d = np.linalg.norm(out_S - apply(M, out), axis=-1) / (s * size)
        assert d.mean(axis=1).max() <= 1e-3  # every frame within 0.1% of the diagonal on average


@pytest.fixture(scope="module")
def scanned():
    from transplant.demo.scanner import default_cameras, scan

    d = make_demo(seed=1, n_frames=3, source_vertices=1000)
    cams = default_cameras(d.source_frames[0], 3)
    return d, [scan(V, d.source_faces, cams, noise=0.001, rng=t) for t, V in enumerate(d.source_frames)]


MM = (1000.0, np.array([5e4, -2e4, 1e4]))  # the scans in millimetres, far from the origin
MM_IN_PLACE = (1000.0, np.zeros(3))  # the scans in millimetres


@pytest.mark.slow
def test_scans_in_other_units_give_the_same_tracking(scanned):
    # HRBF fits and the tracked frames of a given template are the same up to
    # the unit, vertex by vertex; far from the origin the relative stopping
    # test of the inner conjugate-gradient solves sees a larger right-hand
    # side, which changes the result slightly
    from transplant.implicit.hrbf import HRBF
    from transplant.tracking import Tracker

    d, clouds = scanned
    size = bbox_diagonal(d.source_frames[0])

    def track(s: float, offset: np.ndarray) -> np.ndarray:
        V = d.source_frames[0] * s + offset
        tracker = Tracker(V, d.source_faces)
        out = [V]
        for c in clouds[1:]:
            V = tracker.step(HRBF.fit(c.points * s + offset, c.normals), V).V
            out.append(V)
        return np.stack(out)

    out1 = track(1.0, np.zeros(3))
    out2 = track(*MM_IN_PLACE)
    assert worst(out2 / MM_IN_PLACE[0], out1, size) <= 1e-6
    out3 = track(*MM)
    d = np.linalg.norm((out3 - MM[1]) / MM[0] - out1, axis=-1) / size
    assert d.mean() <= 5e-4 and d.max() <= 2e-3  # measured: worst vertex 1.0e-3 of the diagonal


@pytest.mark.slow
def test_scans_in_other_units_give_the_same_template(scanned):
    # The remesher's triangulation reacts to rounding-level differences (a
    # relative perturbation of 1e-12 of the scan changes it as much as the
    # unit does), so the templates are compared with the true surface: from
    # scans in millimetres far from the origin the template is as accurate
    # and as fine as from scans in metres.
    from transplant.registration.register import surface_distance
    from transplant.tracking.template import build_template

    d, clouds = scanned
    truth = (d.source_frames[0], d.source_faces)
    size = bbox_diagonal(truth[0])
    m1 = build_template(clouds[0].points, clouds[0].normals, settings=TemplateSettings(target_vertices=800))
    m2 = build_template(clouds[0].points * MM[0] + MM[1], clouds[0].normals, settings=TemplateSettings(target_vertices=800))
    V2 = (m2.V - MM[1]) / MM[0]
    e1 = surface_distance(m1.V, *truth).mean() / size
    e2 = surface_distance(V2, *truth).mean() / size
    assert abs(len(m2.V) / len(m1.V) - 1.0) <= 0.05
    assert e1 <= 1e-3 and e2 <= 1e-3
    assert abs(e2 / e1 - 1.0) <= 0.1


# every setting that is a length, and the unit its description must name
LENGTH_SETTINGS = {
    ("demo", "noise"): "fraction of",
    ("template", "edge_length"): "fraction of",
    ("template", "trim_spacings"): "spacings",
    ("track", "tolerance"): "fraction of",
    ("track", "prune_distance"): "spacings",
    ("track", "coarse_threshold"): "spacings",
    ("register", "node_spacing"): "fraction of",
    ("register", "prune_distance"): "spacings",
    ("register", "warp_tolerance"): "diagonal",
    ("transplant", "tolerance"): "fraction of",
}


def test_every_length_setting_names_its_unit():
    from transplant.settings import STAGES

    import dataclasses

    for (stage, key), unit in LENGTH_SETTINGS.items():
        fields = {f.name: f for f in dataclasses.fields(STAGES[stage])}
        text = fields[key].metadata["description"]
        assert unit in text, (stage, key, text)
    for cls in STAGES.values():
        for f in dataclasses.fields(cls):
            text = f.metadata["description"]
            assert "source units" not in text and "scan units" not in text, (cls.stage, f.name, text)
