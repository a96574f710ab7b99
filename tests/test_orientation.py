"""Normals that cannot come out inside out: orientation without viewpoints, and the fit's check.

Scans written to files carry no camera positions; the normals the ``hrbf``
and ``template`` jobs use are estimated and oriented from the points alone
(:func:`transplant.geometry.pointcloud.scan_normals`), and every fit checks its sign
outside the data (:func:`transplant.implicit.sdf.inside_out_share`).
"""

import logging

import igl
import numpy as np
import pytest
import trimesh

from transplant.implicit.hrbf import HRBF
from transplant.geometry.mesh import vertex_normals
from transplant.geometry.pointcloud import estimate_normals, outside_probes, outward_score, scan_normals
from transplant.demo.scanner import ring_cameras, scan
from transplant.implicit.sdf import inside_out_share


def _wrong_share(P, N, V, F) -> float:
    """Share of normals ``N`` at ``P`` pointing against the true face normal of mesh ``(V, F)``."""
    _, face, _ = igl.point_mesh_squared_distance(P, V, F)
    FN = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    return float(np.mean(np.einsum("ij,ij->i", N, FN[face]) < 0))


def _sphere(n=2000, seed=0):
    P = np.random.default_rng(seed).normal(size=(n, 3))
    return P / np.linalg.norm(P, axis=1, keepdims=True)


def test_outward_score_tells_outward_from_inward():
    P = _sphere()
    assert outward_score(P, P) > 0.99
    assert outward_score(P, -P) < -0.99
    # a flat cloud has no inside: no verdict
    flat = np.c_[np.random.default_rng(1).uniform(size=(200, 2)), np.zeros(200)]
    assert outward_score(flat, np.tile([0.0, 0.0, 1.0], (200, 1))) == 0.0
    with pytest.raises(ValueError, match="shape of points"):
        outward_score(P, P[:10])


def test_outside_probes_lie_outside_the_hull():
    P = _sphere()
    Q = outside_probes(P, 0.05)
    assert len(Q) > 100
    np.testing.assert_allclose(np.linalg.norm(Q, axis=1), 1.05, atol=2e-3)
    with pytest.raises(ValueError, match="offset"):
        outside_probes(P, 0.0)


def test_a_sharp_tip_does_not_decide_the_orientation():
    """The point farthest from the centroid is a cone's tip, whose PCA normal says nothing about outside."""
    cone = trimesh.creation.cone(radius=0.15, height=2.0, sections=64)
    body = trimesh.creation.icosphere(4, radius=0.5)
    m = trimesh.util.concatenate([body, cone])
    P, face = trimesh.sample.sample_surface_even(m, 6000, seed=3)
    N = estimate_normals(P, k=12)
    truth = m.face_normals[face]
    assert np.mean(np.einsum("ij,ij->i", N, truth) > 0) > 0.97


def test_given_normals_pointing_inwards_are_flipped_with_a_warning(caplog):
    P = _sphere()
    with caplog.at_level(logging.WARNING, logger="transplant.geometry.pointcloud"):
        N = scan_normals(P, -P, name="inverted.ply")
    np.testing.assert_allclose(N, P)
    assert "inverted.ply" in caplog.text and "point into the body" in caplog.text
    caplog.clear()
    np.testing.assert_allclose(scan_normals(P, P, name="fine.ply"), P)
    assert caplog.text == ""
    with pytest.raises(ValueError, match="bad.ply.*shape"):
        scan_normals(P, P[:5], name="bad.ply")


def test_an_inside_out_fit_is_flipped_with_a_warning(caplog):
    P = _sphere(1500)
    with caplog.at_level(logging.WARNING, logger="transplant.implicit.hrbf"):
        f = HRBF.fit(P, -P, source="frame_007.ply")
    assert "frame_007.ply" in caplog.text and "inside out" in caplog.text
    assert f.inside_out > 0.9
    assert inside_out_share(f) == 0.0
    # positive outside, negative inside, as a fit to outward normals
    g = HRBF.fit(P, P)
    x = np.array([[0.0, 0.0, 1.1], [0.0, 0.0, 0.5]])
    np.testing.assert_allclose(f.value(x), g.value(x), rtol=1e-6, atol=1e-9)
    assert g.value(x)[0] > 0 > g.value(x)[1]
    assert g.inside_out == 0.0
    np.testing.assert_allclose(g.flipped().value(x), -g.value(x))


def _frames(shared_data, name):
    if name == "horse":
        z = np.load(shared_data / "horse-gallop" / "horse-gallop.npz")
        return z["vertices"].astype(np.float64), z["faces"].astype(np.int64), (0.0, 1.0, 0.0)
    if name == "dance":
        z = np.load(shared_data / "dance" / "dance.npz")
        return z["vertices"].astype(np.float64), z["faces"].astype(np.int64), (0.0, 1.0, 0.0)
    meshes = [trimesh.load(shared_data / "cactus" / f"cactus{i}.ply", process=False) for i in range(19)]
    X = np.stack([np.asarray(m.vertices, dtype=np.float64) for m in meshes])
    return X, np.asarray(meshes[0].faces, dtype=np.int64), (0.0, 0.0, 1.0)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["horse", "dance", "cactus"])
def test_no_inverted_frame_over_random_captures(shared_data, name):
    """Random rigs (2-4 cameras at random heights and distances), noise and density, points only.

    Before the hull vote, 8 of 54 such horse-gallop frames came out with
    more than 99% of their normals pointing into the body. Bounds: no frame
    inverted (more than half wrong), no frame with more than 15% wrong
    (locally flipped parts of sparse, noisy thin limbs), median under 2%.
    """
    X, F, up = _frames(shared_data, name)
    rng = np.random.default_rng(11)
    shares = []
    for draw in range(12):
        t = int(rng.integers(X.shape[0]))
        cams = ring_cameras(X, int(rng.integers(2, 5)), up, rng)
        noise = float(rng.choice([0.0005, 0.001, 0.003]))
        # image size for about 5K, 15K or 40K points
        probe = len(scan(X[t], F, cams, noise=noise, normals=False, resolution=(160, 120)).points)
        w = int(160 * np.sqrt(float(rng.choice([5000, 15000, 40000])) / probe))
        s = scan(X[t], F, cams, noise=noise, rng=rng, normals=False, resolution=(w, w * 3 // 4))
        shares.append(_wrong_share(s.points, estimate_normals(s.points, k=12), X[t], F))
    shares = np.array(shares)
    assert shares.max() < 0.15, shares
    assert np.median(shares) < 0.02, shares


def test_template_job_builds_an_outward_template_from_inverted_normals(tmp_path, caplog):
    """A scan file whose normals all point inwards: flipped on reading, the template is outward."""
    from transplant.cli.commands import main
    from transplant.io.meshio import read_mesh, write_points

    m = trimesh.creation.icosphere(4)
    P = np.asarray(m.vertices)
    scan_file = tmp_path / "f_000.ply"
    write_points(scan_file, P, -vertex_normals(P, np.asarray(m.faces)))
    out = tmp_path / "template.ply"
    with caplog.at_level(logging.WARNING):
        main(["template", "--scan", str(scan_file), "--out", str(out)])
    assert "point into the body" in caplog.text
    t = read_mesh(out)
    assert outward_score(t.V, vertex_normals(t.V, t.F)) > 0.9


def test_a_given_template_wound_inwards_is_refused(tmp_path):
    from transplant.io.meshio import write_mesh
    from transplant.tracking.template import load_template

    m = trimesh.creation.icosphere(3)
    path = tmp_path / "inverted.obj"
    write_mesh(path, np.asarray(m.vertices), np.asarray(m.faces)[:, ::-1])
    with pytest.raises(ValueError, match=r"inverted\.obj.*wound inwards.*invert"):
        load_template(path)
