"""Tests of the procedural demo data (transplant.demo.animation)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from transplant.demo.animation import CreatureShape, DemoData, creature_mesh, frame_names, make_demo, spiral_param, write_demo
from transplant.io.meshio import read_mesh, read_points
from transplant.geometry.mesh import bbox_diagonal


@pytest.fixture(scope="module")
def demo() -> DemoData:
    return make_demo(seed=0, n_frames=40, source_vertices=3000, target_factor=3.0, reference_frame=0)


def _rigid_rms(A: np.ndarray, B: np.ndarray) -> float:
    """RMS residual of the best rigid (Kabsch) fit of ``A`` onto ``B``."""
    a, b = A - A.mean(axis=0), B - B.mean(axis=0)
    U, _, Vt = np.linalg.svd(a.T @ b)
    D = np.eye(3)
    D[2, 2] = np.sign(np.linalg.det(U @ Vt))
    R = U @ D @ Vt
    return float(np.sqrt(((a @ R - b) ** 2).sum(axis=1).mean()))


def _arrays(d: DemoData) -> list[np.ndarray]:
    return [d.source_faces, d.source_frames, d.source_param, d.target_faces, d.target_rest, d.target_frames, d.target_param]


def test_same_seed_bit_identical_other_seed_differs():
    a = make_demo(seed=3, n_frames=4, source_vertices=400)
    b = make_demo(seed=3, n_frames=4, source_vertices=400)
    c = make_demo(seed=4, n_frames=4, source_vertices=400)
    for x, y in zip(_arrays(a), _arrays(b)):
        assert x.dtype == y.dtype and np.array_equal(x, y)
    assert not np.array_equal(a.source_frames, c.source_frames)
    assert not np.array_equal(a.target_rest, c.target_rest)


def test_shapes_and_dtypes(demo):
    n, nt, T = 3000, 9000, 40
    assert demo.source_frames.shape == (T, n, 3) and demo.source_frames.dtype == np.float64
    assert demo.source_param.shape == (n, 2)
    assert demo.source_faces.shape == (2 * n - 4, 3) and demo.source_faces.dtype == np.int64
    assert demo.target_rest.shape == (nt, 3)
    assert demo.target_frames.shape == (T, nt, 3)
    assert demo.target_param.shape == (nt, 2)
    assert demo.target_faces.shape == (2 * nt - 4, 3) and demo.target_faces.dtype == np.int64
    assert demo.reference_frame == 0 and demo.n_frames == T
    s, th = demo.source_param[:, 0], demo.source_param[:, 1]
    assert (s > 0).all() and (s < 1).all() and (th >= 0).all() and (th < 2 * np.pi).all()


@pytest.mark.parametrize("which", ["source", "target"])
def test_meshes_closed_manifold_well_shaped(demo, which):
    V = demo.source_frames[0] if which == "source" else demo.target_rest
    F = demo.source_faces if which == "source" else demo.target_faces
    tm = trimesh.Trimesh(V, F, process=False)
    assert tm.is_watertight and tm.is_winding_consistent
    assert tm.euler_number == 2  # genus 0
    assert tm.volume > 0  # outward orientation
    # Every vertex used; no duplicate faces.
    assert len(np.unique(F)) == len(V)
    assert len(np.unique(np.sort(F, axis=1), axis=0)) == len(F)
    # Conformal spherical Delaunay triangulation: smallest angle measured at
    # ~38 deg for both meshes; 20 deg is the usual "no sliver" threshold.
    assert np.degrees(tm.face_angles.min()) > 20.0


def test_frame_zero_is_the_rest_pose(demo):
    # At tau = 0 the creature is straight along z, centred at the origin:
    # every cross-section's centre is on the axis, so x and y average to ~0.
    V0 = demo.source_frames[0]
    rest = demo.motion.pose(demo.source_shape, demo.source_param, 0.0)
    np.testing.assert_array_equal(V0, rest)
    # Symmetric spiral sampling; rings and ridges have zero mean and the few
    # warts and dimples shift the centroid little (measured 0.1% of the
    # radius): centroid within 2% of the radius.
    assert np.abs(V0[:, :2].mean(axis=0)).max() < 0.02 * demo.source_shape.radius


def test_motion_is_non_rigid_and_rigid_part_is_present(demo):
    diag = bbox_diagonal(demo.source_frames[0])
    rms = [_rigid_rms(demo.source_frames[0], demo.source_frames[t]) / diag for t in range(demo.n_frames)]
    assert rms[0] == pytest.approx(0.0, abs=1e-12)
    # A 65-degree bend of a creature ~3x longer than wide leaves a rigid-fit
    # residual of several percent of the diagonal (measured ~4.9%); 2% would
    # mean the bend is essentially missing.
    assert max(rms) > 0.02
    # The global rigid motion is present: the centroid moves by more than 5%
    # of the diagonal (the translation alone is ~9%) between first and last frame.
    c0, c1 = demo.source_frames[0].mean(axis=0), demo.source_frames[-1].mean(axis=0)
    assert np.linalg.norm(c1 - c0) > 0.05 * diag


def test_motion_is_smooth_in_time(demo):
    diag = bbox_diagonal(demo.source_frames[0])
    step = np.linalg.norm(np.diff(demo.source_frames, axis=0), axis=2) / diag
    # Design bound: about 1.5% of the diagonal per frame at most, so that a
    # tracker started at the previous frame can follow (measured: 95th
    # percentile ~0.9%, maximum ~1.6%, on a wart of an end cap).
    assert np.percentile(step, 95) < 0.015
    assert step.max() < 0.02
    # Second differences much smaller than first: no jerks.
    accel = np.linalg.norm(np.diff(demo.source_frames, n=2, axis=0), axis=2) / diag
    assert accel.max() < 0.25 * step.max()


def _rotation(axis, angle: float) -> np.ndarray:
    a = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    K = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    return np.eye(3) + np.sin(angle) * K + (1.0 - np.cos(angle)) * (K @ K)


def _self_alignment_residual(V: np.ndarray, F: np.ndarray, R: np.ndarray) -> float:
    """RMS distance of the rotated vertices ``V R^T`` to the mesh ``(V, F)`` itself."""
    import igl

    sq, _, _ = igl.point_mesh_squared_distance(V @ R.T, V, F)
    return float(np.sqrt(sq.mean()))


@pytest.mark.slow
def test_creature_has_no_rotational_or_end_to_end_symmetry(demo):
    """The detail makes every rigid self-alignment visible in the geometry.

    The rest creature lies along ``z`` through the origin. Rotating it about
    that axis, or turning it end over end, and measuring how far the rotated
    vertices are from the surface gives the residual of the self-alignment;
    a surface of revolution (checked first, as the control) gives zero up to
    its discretisation.
    """
    V, F = demo.source_frames[0], demo.source_faces
    shape = demo.source_shape
    R = shape.radius
    detail = shape.ridge_amp * R

    # Control: the same body without ridges and warts is a surface of
    # revolution, so the measure is small under any rotation about the axis
    # (measured 0.45% of the radius at 20 degrees: the piecewise-linear
    # error of the rings).
    plain = CreatureShape(
        meridian_length=shape.meridian_length,
        elongation=shape.elongation,
        wrinkle_amp=shape.wrinkle_amp,
        wrinkle_freq=shape.wrinkle_freq,
        ridge_amp=0.0,
    )
    P = spiral_param(plain, 3000)
    Vp = demo.motion.pose(plain, P, 0.0)
    Fp = creature_mesh(plain, P)
    assert _self_alignment_residual(Vp, Fp, _rotation((0, 0, 1), np.deg2rad(20.0))) < 0.01 * R

    # No continuous symmetry: the best rotation about the axis by 10 to 40
    # degrees leaves a residual of about half the ridge height (measured
    # 0.42 ridge heights, at 10 degrees); bound: a quarter.
    angles = np.deg2rad(np.arange(10.0, 41.0, 1.0))
    res = [_self_alignment_residual(V, F, _rotation((0, 0, 1), a)) for a in angles]
    assert min(res) > 0.25 * detail
    # The warts also break the ridges' 5-fold symmetry (measured minimum
    # 0.37 ridge heights over 10..350 degrees, at 288 = 360 - 72 degrees).
    angles = np.deg2rad(np.arange(10.0, 351.0, 2.0))
    res = [_self_alignment_residual(V, F, _rotation((0, 0, 1), a)) for a in angles]
    assert min(res) > 0.25 * detail
    # End to end (half turns about axes orthogonal to z): measured 0.97 and
    # 1.3 ridge heights (neck, rings and warts all differ); bound: a half.
    for axis in [(1, 0, 0), (0, 1, 0)]:
        assert _self_alignment_residual(V, F, _rotation(axis, np.pi)) > 0.5 * detail


def test_warts_are_localised_bumps_at_their_positions():
    shape = CreatureShape(ridge_amp=0.0, wrinkle_amp=0.0, warts=((0.4, 1.0, 0.1, 0.3), (0.02, 0.0, -0.08, 0.3)))
    at = np.array([[0.4, 1.0], [0.02, 0.0], [0.4, 1.0 + np.pi], [0.7, 1.0]])
    h = shape.detail_height(at)
    # Heights at the centres (the other wart's tail adds < 1e-6), nothing far away.
    np.testing.assert_allclose(h[:2], [0.1, -0.08], atol=1e-6)
    np.testing.assert_allclose(h[2:], 0.0, atol=1e-6)
    # The detail moves the surface along the base normal by R times the height.
    rho, z = shape.detailed_profile(at[:1])
    r, zb = shape.base_profile(at[:1, 0])
    nr, nz = shape.base_normals(at[:1, 0])
    np.testing.assert_allclose(rho, r * shape.neck_factor(at[:1, 0]) + 0.1 * shape.radius * nr)
    np.testing.assert_allclose(z, zb + 0.1 * shape.radius * nz)


def test_target_has_own_denser_triangulation_and_other_shape(demo):
    assert len(demo.target_rest) == 3 * len(demo.source_frames[0])
    src, tgt = demo.source_shape, demo.target_shape
    # Other proportions: aspect (half-length / radius) differs by > 10%.
    a_src, a_tgt = src.half_length / src.radius, tgt.half_length / tgt.radius
    assert abs(a_src - a_tgt) / a_src > 0.1
    # Other geometry: the target is not a scaled copy of the source. Compare
    # the normalised radius profile at common parameters.
    P = demo.source_param
    r_s = np.linalg.norm(demo.source_frames[0][:, :2], axis=1) / src.radius
    smooth_t = demo.motion.pose(tgt, P, 0.0)
    r_t = np.linalg.norm(smooth_t[:, :2], axis=1) / tgt.radius
    assert np.sqrt(np.mean((r_s - r_t) ** 2)) > 0.02


def test_true_correspondence_lies_on_target_surface(demo):
    import igl

    C = demo.true_correspondence()
    assert C.shape == demo.source_frames[0].shape
    diag = bbox_diagonal(demo.target_rest)
    sq, _, _ = igl.point_mesh_squared_distance(C, demo.target_rest, demo.target_faces)
    assert np.sqrt(sq).max() < 1e-9 * diag
    # Same parameters: close to the smooth target surface evaluated at the
    # source parameters (PL interpolation error, O(h^2): measured 3e-4 diag).
    smooth = demo.motion.pose(demo.target_shape, demo.source_param, 0.0)
    assert np.linalg.norm(C - smooth, axis=1).max() < 3e-3 * diag


def test_reference_frame_pose_of_target():
    d = make_demo(seed=1, n_frames=6, source_vertices=300, reference_frame=4)
    np.testing.assert_array_equal(d.target_frames[4], d.target_rest)
    assert not np.allclose(d.target_frames[0], d.target_rest)
    import igl

    C = d.true_correspondence()
    sq, _, _ = igl.point_mesh_squared_distance(C, d.target_rest, d.target_faces)
    assert np.sqrt(sq).max() < 1e-9 * bbox_diagonal(d.target_rest)


def test_duration_slows_the_motion():
    fast = make_demo(seed=0, n_frames=5, source_vertices=300)
    slow = make_demo(seed=0, n_frames=5, source_vertices=300, duration=40)
    step_fast = np.linalg.norm(fast.source_frames[1] - fast.source_frames[0], axis=1).max()
    step_slow = np.linalg.norm(slow.source_frames[1] - slow.source_frames[0], axis=1).max()
    assert step_slow < 0.5 * step_fast


def test_profile_and_centreline_match_plain_quadrature():
    from scipy.integrate import quad

    from transplant.demo.animation import _centreline

    shape = CreatureShape(meridian_length=3.0, elongation=0.85)
    s = np.array([0.0, 0.013, 0.2, 0.5, 0.77, 0.999, 1.0])
    r, z = shape.base_profile(s)
    psi = shape._psi
    r_ref = [3.0 * quad(lambda u: np.cos(psi(u)), 0.0, x, epsabs=1e-13)[0] for x in s]
    z_ref = [3.0 * quad(lambda u: np.sin(psi(u)), 0.5, x, epsabs=1e-13)[0] for x in s]
    # Hermite tables with exact slopes: O(h^4) ~ 1e-11 of the length.
    np.testing.assert_allclose(r, r_ref, atol=1e-9)
    np.testing.assert_allclose(z, z_ref, atol=1e-9)

    def phi(u):
        return 0.7 * np.sin(0.5 * np.pi * u) + 0.2 * np.sin(np.pi * u)

    xi = np.array([-1.0, -0.31, 0.0, 0.42, 1.0])
    cs, cc = _centreline(phi, xi)
    cs_ref = [quad(lambda u: np.sin(phi(u)), 0.0, x, epsabs=1e-13)[0] for x in xi]
    cc_ref = [quad(lambda u: np.cos(phi(u)), 0.0, x, epsabs=1e-13)[0] for x in xi]
    np.testing.assert_allclose(cs, cs_ref, atol=1e-9)
    np.testing.assert_allclose(cc, cc_ref, atol=1e-9)


def test_conformal_latitude_has_the_isothermal_derivative():
    # (w, theta) are conformal iff dw/ds = M / r(s); check by central differences.
    shape = CreatureShape()
    s = np.linspace(0.05, 0.95, 19)
    h = 1e-5
    dw = (shape.conformal_latitude(s + h) - shape.conformal_latitude(s - h)) / (2 * h)
    expected = shape.meridian_length / shape.base_profile(s)[0]
    # Trapezoidal table of the smooth remainder (h = 1/4096), linearly
    # interpolated: measured 7e-5 relative; a wrong factor would be O(1).
    np.testing.assert_allclose(dw, expected, rtol=1e-3)


def test_spiral_param_is_area_uniform():
    shape = CreatureShape()
    P = spiral_param(shape, 2000)
    grid = np.linspace(0.0, 1.0, 4097)
    area = shape.cumulative_area(grid)
    frac = np.interp(P[:, 0], grid, area) / area[-1]
    np.testing.assert_allclose(frac, (np.arange(2000) + 0.5) / 2000, atol=1e-6)


def test_frame_names():
    assert frame_names(3) == ["000", "001", "002"]
    assert frame_names(1001)[-1] == "1000"


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"n_frames": 0}, "n_frames"),
        ({"source_vertices": 10}, "source_vertices"),
        ({"target_factor": 0.0}, "target_factor"),
        ({"reference_frame": 5, "n_frames": 5}, "reference_frame"),
        ({"reference_frame": -1}, "reference_frame"),
        ({"duration": 0}, "duration"),
    ],
)
def test_make_demo_rejects_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        make_demo(**kwargs)


def test_shape_rejects_bad_parameters():
    with pytest.raises(ValueError, match="elongation"):
        CreatureShape(elongation=1.0)
    with pytest.raises(ValueError, match="meridian_length"):
        CreatureShape(meridian_length=-1.0)
    with pytest.raises(ValueError, match="neck_depth"):
        CreatureShape(neck_depth=0.95)
    with pytest.raises(ValueError, match="wart"):
        CreatureShape(warts=((0.5, 0.0, 0.1),))
    with pytest.raises(ValueError, match="wart"):
        CreatureShape(warts=((0.5, 0.0, 0.1, 0.0),))


def test_write_demo_layout_and_round_trip(tmp_path):
    d = make_demo(seed=2, n_frames=3, source_vertices=300, reference_frame=1)
    meta = write_demo(tmp_path, d, cameras=2, noise=0.001, seed=0, normals=True, resolution=(96, 72))
    names = ["000", "001", "002"]
    for sub in ("scans", "truth", "target_truth"):
        assert sorted(p.stem for p in (tmp_path / sub).glob("*.ply")) == names
    on_disk = json.loads((tmp_path / "meta.json").read_text())
    assert on_disk == json.loads(json.dumps(meta))
    assert on_disk["seed"] == 2 and on_disk["reference_frame"] == 1 and on_disk["frames"] == names
    assert len(on_disk["cameras"]) == 2
    # Meshes round-trip (binary PLY of float64 or float32 coordinates).
    diag = bbox_diagonal(d.source_frames[0])
    m = read_mesh(tmp_path / "truth" / "002.ply")
    np.testing.assert_array_equal(m.F, d.source_faces)
    np.testing.assert_allclose(m.V, d.source_frames[2], atol=1e-6 * diag)
    t = read_mesh(tmp_path / "target.ply")
    np.testing.assert_allclose(t.V, d.target_rest, atol=1e-6 * diag)
    tmpl = read_mesh(tmp_path / "template_true.ply")
    np.testing.assert_allclose(tmpl.V, d.source_frames[0], atol=1e-6 * diag)
    # Scans: points with unit normals, count as recorded.
    s = read_points(tmp_path / "scans" / "001.ply")
    assert s.normals is not None and len(s.points) == on_disk["scan_points"][1] > 100
    np.testing.assert_allclose(np.linalg.norm(s.normals, axis=1), 1.0, atol=1e-5)
    corr = read_points(tmp_path / "correspondence.ply")
    assert corr.points.shape == (300, 3)
