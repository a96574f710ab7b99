"""Tests of transplant.geometry.rigid: Umeyama fit and automatic similarity pre-alignment."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from transplant.registration.prealign import PrealignSettings, prealign
from transplant.geometry.rigid import Similarity, apply_transform, fit_similarity

SHARED = Path(__file__).resolve().parents[2] / "shared"
CACTUS = SHARED / "data" / "cactus"


def _angle_deg(R1, R2):
    return float(np.degrees(np.arccos(np.clip((np.trace(R1.T @ R2) - 1) / 2, -1, 1))))


def _bumpy_blob(rng, subdiv=3):
    """An asymmetric closed surface: an anisotropic sphere with random bumps."""
    s = trimesh.creation.icosphere(subdiv)
    V = s.vertices * [2.0, 1.0, 0.6]
    c = rng.normal(size=(6, 3))
    c /= np.linalg.norm(c, axis=1, keepdims=True)
    bump = np.exp(-8.0 * np.sum((s.vertices[:, None, :] - c[None]) ** 2, axis=2)) @ rng.uniform(0.2, 0.5, 6)
    return V * (1.0 + bump)[:, None], np.asarray(s.faces)


def _random_similarity(rng, scale):
    R = Rotation.random(random_state=rng).as_matrix()
    return Similarity(R, scale, rng.normal(size=3) * 10.0 * scale)


def test_fit_similarity_exact_and_weighted():
    rng = np.random.default_rng(7)
    A = rng.normal(size=(50, 3))
    S = _random_similarity(rng, 3.5)
    B = S.apply(A)
    fit = fit_similarity(A, B)
    assert np.allclose(fit.rotation, S.rotation, atol=1e-10)
    assert np.isclose(fit.scale, 3.5)
    assert np.allclose(fit.translation, S.translation)
    assert np.allclose(fit.matrix, S.matrix)
    # outliers with zero weight are ignored exactly
    B2 = B.copy()
    B2[:10] += rng.normal(size=(10, 3)) * 100.0
    w = np.ones(50)
    w[:10] = 0.0
    fit2 = fit_similarity(A, B2, weights=w)
    assert np.allclose(fit2.matrix, S.matrix, atol=1e-9)
    # rigid fit: scale fixed to 1, rotation still exact
    fit3 = fit_similarity(A, A @ S.rotation.T, scale=False)
    assert fit3.scale == 1.0 and np.allclose(fit3.rotation, S.rotation, atol=1e-10)
    assert np.allclose(apply_transform(fit.matrix, A), B)


def test_fit_similarity_never_reflects():
    rng = np.random.default_rng(7)
    A = rng.normal(size=(30, 3))
    fit = fit_similarity(A, A * [1.0, 1.0, -1.0])  # a mirror image: best proper rotation
    assert np.linalg.det(fit.rotation) > 0.999


def test_fit_similarity_errors():
    rng = np.random.default_rng(7)
    A = rng.normal(size=(10, 3))
    with pytest.raises(ValueError, match="same shape"):
        fit_similarity(A, A[:9])
    with pytest.raises(ValueError, match="non-negative"):
        fit_similarity(A, A, weights=-np.ones(10))
    with pytest.raises(ValueError, match="weights must have shape"):
        fit_similarity(A, A, weights=np.ones(3))
    with pytest.raises(ValueError, match=">= 3 points"):
        fit_similarity(A, A, weights=np.r_[1.0, 1.0, np.zeros(8)])
    with pytest.raises(ValueError, match="collinear"):
        line = np.outer(np.arange(10.0), [1.0, 2.0, 3.0])
        fit_similarity(line, line)
    with pytest.raises(ValueError, match="NaN"):
        fit_similarity(np.full((5, 3), np.nan), A[:5])
    with pytest.raises(ValueError, match="shape"):
        fit_similarity(A[:, :2], A[:, :2])


@pytest.mark.parametrize("scale", [0.01, 1.0, 100.0])
def test_prealign_recovers_similarity_on_blobs(scale):
    rng = np.random.default_rng(7)
    V, F = _bumpy_blob(rng)
    S = _random_similarity(rng, scale)
    res = prealign(V, S.apply(V), F_src=F, F_tgt=F)
    # the same surface on both sides: ICP converges to the exact pose up to
    # the sampling floor (independent samples of 8000 points); measured
    # ~0.02 deg and 1e-4 relative scale, bounds 10x looser
    assert _angle_deg(res.similarity.rotation, S.rotation) < 0.3
    assert abs(res.similarity.scale / scale - 1.0) < 2e-3
    assert res.residual < 0.01
    assert len(res.residuals) >= 4
    assert res.hypothesis in res.residuals
    assert np.allclose(res.transform, res.similarity.matrix)


@pytest.mark.skipif(not CACTUS.exists(), reason="shared data not available")
def test_prealign_cactus_other_units_and_pose():
    from transplant.io.meshio import read_mesh

    rng = np.random.default_rng(7)
    m0 = read_mesh(CACTUS / "cactus0.ply")
    m4 = read_mesh(CACTUS / "cactus4.ply")
    for scale, mesh in [(0.01, m0), (100.0, m4)]:
        S = _random_similarity(rng, scale)
        res = prealign(m0.V, S.apply(mesh.V), F_src=m0.F, F_tgt=mesh.F)
        # same pose: exact up to sampling (0.3 deg); another pose (arms bent,
        # mean vertex motion 5% of the diagonal): the best rigid fit of the
        # body differs from the true frame by a few degrees (measured ~10)
        tol = 0.3 if mesh is m0 else 15.0
        assert _angle_deg(res.similarity.rotation, S.rotation) < tol
        assert abs(res.similarity.scale / scale - 1.0) < (2e-3 if mesh is m0 else 0.02)


@pytest.mark.slow
def test_prealign_rejects_unrelated_shapes_and_garbage():
    rng = np.random.default_rng(7)
    V, F = _bumpy_blob(rng)
    torus = trimesh.creation.torus(1.0, 0.3)
    with pytest.raises(RuntimeError, match="pre-alignment failed"):
        prealign(V, torus.vertices, F_src=F, F_tgt=torus.faces)
    with pytest.raises(RuntimeError, match="transform="):
        prealign(V, rng.uniform(-1, 1, size=(3000, 3)), F_src=F)


def test_prealign_keeps_orientation_on_symmetric_shape():
    # an ellipsoid is symmetric under the four sign flips: all hypotheses tie,
    # and the one closest to the input orientation must win
    s = trimesh.creation.icosphere(3)
    V = s.vertices * [3.0, 2.0, 1.0]
    res = prealign(V, 2.0 * V + 1.0, F_src=s.faces, F_tgt=s.faces)
    assert _angle_deg(res.similarity.rotation, np.eye(3)) < 0.5
    assert np.isclose(res.similarity.scale, 2.0, rtol=2e-3)


def test_prealign_given_transform():
    rng = np.random.default_rng(7)
    V, F = _bumpy_blob(rng)
    S = _random_similarity(rng, 2.0)
    Vt = S.apply(V)
    res = prealign(V, Vt, F_src=F, F_tgt=F, transform=S.matrix)
    assert res.hypothesis == "given"
    assert np.allclose(res.transform, S.matrix)
    # a perturbed transform is improved by refine=True
    P = Similarity(Rotation.from_rotvec([0.05, 0.0, 0.0]).as_matrix() @ S.rotation, 2.04, S.translation + 0.05)
    rough = prealign(V, Vt, F_src=F, F_tgt=F, transform=P.matrix)
    fine = prealign(V, Vt, F_src=F, F_tgt=F, transform=P.matrix, settings=PrealignSettings(refine=True))
    # the residual has a sampling floor (~0.004 of the diagonal here), so
    # compare the recovered pose, which is exact up to sampling
    assert fine.residual < rough.residual
    assert abs(fine.similarity.scale / 2.0 - 1.0) < 2e-3
    assert _angle_deg(fine.similarity.rotation, S.rotation) < 0.3


def test_prealign_takes_its_options_from_the_settings_object():
    rng = np.random.default_rng(7)
    V, F = _bumpy_blob(rng)
    Vt = V + [0.1, -0.05, 0.02]
    # a rigid refinement keeps the scale at exactly 1; the similarity one estimates it
    rigid = prealign(V, Vt, F_src=F, F_tgt=F, transform=np.eye(4), settings=PrealignSettings(refine=True, scale=False))
    assert rigid.similarity.scale == 1.0 and rigid.iterations > 0
    assert np.allclose(rigid.similarity.translation, [0.1, -0.05, 0.02], atol=0.01)
    # the seed draws other samples: another residual of the same placement
    a = prealign(V, Vt, F_src=F, F_tgt=F, transform=np.eye(4), settings=PrealignSettings(seed=1))
    b = prealign(V, Vt, F_src=F, F_tgt=F, transform=np.eye(4))
    assert a.residual != b.residual
    with pytest.raises(TypeError, match="n_samples"):
        prealign(V, Vt, n_samples=100)  # options only through the settings object


def test_prealign_errors():
    rng = np.random.default_rng(7)
    V, F = _bumpy_blob(rng, 2)
    with pytest.raises(ValueError, match="4x4"):
        prealign(V, V, transform=np.eye(3))
    bad = np.eye(4)
    bad[3, 0] = 1.0
    with pytest.raises(ValueError, match="last row"):
        prealign(V, V, transform=bad)
    with pytest.raises(ValueError, match="reflection"):
        prealign(V, V, transform=np.diag([1.0, 1.0, -1.0, 1.0]))
    with pytest.raises(ValueError, match="scaled rotation"):
        prealign(V, V, transform=np.diag([1.0, 2.0, 1.0, 1.0]))
    with pytest.raises(ValueError, match="NaN"):
        prealign(V, np.full_like(V, np.nan))
    with pytest.raises(ValueError, match="trim"):
        prealign(V, V, settings=PrealignSettings(trim=0.2))
    with pytest.raises(ValueError, match="orientation"):
        prealign(V, V, settings=PrealignSettings(orientation="random"))
    with pytest.raises(ValueError, match="coincide"):
        prealign(V, np.ones_like(V))
    with pytest.raises(ValueError, match="faces"):
        prealign(V, V, F_src=F + len(V))


@pytest.mark.slow
def test_prealign_identity_is_a_hypothesis_and_wins_near_ties():
    # the demo pair: the source creature onto a differently proportioned one,
    # both given in one placement; the input placement must win
    from transplant.demo.animation import make_demo

    d = make_demo(seed=0, n_frames=1)
    Vs = d.source_frames[d.reference_frame]
    res = prealign(Vs, d.target_rest, F_src=d.source_faces, F_tgt=d.target_faces)
    assert "identity" in res.residuals
    assert _angle_deg(res.similarity.rotation, np.eye(3)) < 2.0
    strict = prealign(Vs, d.target_rest, F_src=d.source_faces, F_tgt=d.target_faces, settings=PrealignSettings(tie_tolerance=0.0))
    assert strict.residual <= min(strict.residuals.values()) + 1e-12  # no tolerance: the best residual wins
    # an exact tie: an ellipsoid matches itself equally well flipped end to end
    # (rotation by 180 degrees about any principal axis); the input placement wins
    import trimesh

    e = trimesh.creation.icosphere(subdivisions=3)
    E = np.asarray(e.vertices) * [3.0, 1.5, 1.0]
    tie = prealign(E, E * 1.2 + [0.3, -0.2, 0.1], F_src=e.faces, F_tgt=e.faces)
    assert _angle_deg(tie.similarity.rotation, np.eye(3)) < 2.0
    assert tie.similarity.scale == pytest.approx(1.2, rel=1e-3)
    # orientation='keep' tries the input orientation only
    keep = prealign(Vs, d.target_rest, F_src=d.source_faces, F_tgt=d.target_faces, settings=PrealignSettings(orientation="keep"))
    assert list(keep.residuals) == ["identity"]


def test_prealign_accepts_other_proportions_and_a_refusal_says_what_to_add():
    # a horse-like quadruped onto an elephant-like one with a trunk, both Y up facing +Z:
    # no placement overlaps within max_residual, but the best is clearly better than the worst
    import yaml

    from transplant.demo.parts import make_parts_demo

    d = make_parts_demo(n_frames=1, source_vertices=1000, target_vertices=1500, resolution=50)
    args = (d.source_frames[0], d.target_rest)
    kw = dict(F_src=d.source_faces, F_tgt=d.target_faces)
    base = PrealignSettings(n_samples=1000, max_iterations=30)
    res = prealign(*args, **kw, settings=base)
    assert res.residual > 0.02 and res.accepted_by == "max_relative_residual"
    assert res.relative_residual == pytest.approx(res.residual / max(res.residuals.values()))
    assert res.relative_residual < 0.7
    assert _angle_deg(res.similarity.rotation, np.eye(3)) < 5.0
    # without the relative test it refuses, listing every hypothesis and the config line of the best
    with pytest.raises(RuntimeError, match="pre-alignment failed") as exc:
        prealign(*args, **kw, settings=dataclasses.replace(base, max_relative_residual=0.0))
    msg = str(exc.value)
    for label in res.residuals:
        assert f"{label}: " in msg
    assert "deg" in msg and "residual" in msg
    line = msg[msg.index("target_transform: ") : msg.index("]]") + 2]
    T = np.asarray(yaml.safe_load(line)["target_transform"])
    # the line maps the target into the source's frame: the inverse of the accepted similarity
    np.testing.assert_allclose(np.linalg.inv(T), res.transform, rtol=1e-6, atol=1e-7)
    from transplant.cli.config import check_transform

    check_transform(T.tolist(), "target_transform")
    with pytest.raises(ValueError, match="max_relative_residual"):
        prealign(*args, **kw, settings=dataclasses.replace(base, max_relative_residual=1.0))


def test_target_transform_line_and_rotation_text():
    from transplant.registration.prealign import _rotation_text, target_transform_line

    S = _random_similarity(np.random.default_rng(3), 2.5)
    import yaml

    T = np.asarray(yaml.safe_load(target_transform_line(S))["target_transform"])
    X = np.random.default_rng(4).normal(size=(5, 3))
    np.testing.assert_allclose(apply_transform(T, S.apply(X)), X, atol=1e-7)
    assert _rotation_text(np.eye(3)) == "0.0 deg"
    assert _rotation_text(np.diag([-1.0, 1.0, -1.0])) == "180.0 deg about (0.00, 1.00, 0.00)"
    Rz = Rotation.from_rotvec([0.0, 0.0, np.pi / 2]).as_matrix()
    assert _rotation_text(Rz) == "90.0 deg about (0.00, 0.00, 1.00)"
