"""The tracker's per-frame check and repair (transplant.tracking.check)."""

import numpy as np
import pytest
import trimesh

from transplant.tracking import Tracker
from transplant.tracking.check import FrameCheck
from transplant.settings import TrackSettings


class _Scan:
    """The smallest signed-distance stand-in the check needs: points and their spacing."""

    def __init__(self, points, spacing):
        self.points, self.spacing = np.asarray(points, dtype=np.float64), float(spacing)


@pytest.fixture
def sphere():
    s = trimesh.creation.icosphere(3)
    return np.asarray(s.vertices), np.asarray(s.faces)


def test_uncovered_share_counts_the_scan_the_mesh_has_left(sphere):
    V, F = sphere
    rng = np.random.default_rng(0)
    on = rng.normal(size=(900, 3))
    on /= np.linalg.norm(on, axis=1, keepdims=True)
    limb = np.c_[np.linspace(1.2, 2.0, 100), np.zeros(100), np.zeros(100)]  # a "leg" the mesh does not reach
    check = FrameCheck(F, 3.0, residual=2.5, holes=0.05, uncovered=0.02, window=10)
    assert check.uncovered_share(_Scan(on, 0.02), V) == 0.0
    assert check.uncovered_share(_Scan(np.r_[on, limb], 0.02), V) == pytest.approx(0.1, abs=0.005)


def test_the_check_fails_frames_against_the_baseline_of_good_ones(sphere):
    V, F = sphere
    scan = _Scan(V, 0.05)
    check = FrameCheck(F, 3.0, residual=2.5, holes=0.05, uncovered=0.02, window=3)
    first = check.measure(scan, V, 1.0, 0.02)
    assert first.ok and np.isnan(first.residual_ratio)  # no baseline yet: nothing to compare with
    check.accept(first)
    for res in (1.1, 0.9):
        q = check.measure(scan, V, res, 0.02)
        assert q.ok
        check.accept(q)
    jump = check.measure(scan, V, 3.0, 0.02)
    assert not jump.ok and jump.reason == "residual 3.0x" and jump.residual_ratio == pytest.approx(3.0)
    holes = check.measure(scan, V, 1.0, 0.2)
    assert not holes.ok and holes.reason == "holes +18.0%"
    # failed frames do not enter the baseline; the window keeps the last good ones
    check.accept(jump)
    assert len(check.baseline) == 3 and max(r for r, _, _ in check.baseline) == 1.1
    check.accept(check.measure(scan, V, 1.2, 0.02))
    assert [e for e, _, _ in check.baseline] == [1.1, 0.9, 1.2]
    # the order of results the repair keeps: passed first, then less uncovered scan, then a smaller residual
    assert FrameCheck.worse(jump, holes._replace(ok=True))
    assert FrameCheck.worse(first._replace(residual=2.0), first)
    # 0 turns the residual test off
    off = FrameCheck(F, 3.0, residual=0, holes=0.05, uncovered=0.02, window=3)
    off.accept(off.measure(scan, V, 1.0, 0.02))
    assert off.measure(scan, V, 100.0, 0.02).ok


def test_bad_check_settings_are_refused(sphere):
    V, F = sphere
    for kwargs, match in (
        (dict(check_residual=0.5), r"track.check_residual has bad value 0.5; allowed: 0, or a number >= 1"),
        (dict(check_holes=0.0), r"track.check_holes has bad value 0.0; allowed: a number > 0 and <= 1"),
        (dict(check_uncovered=1.5), r"track.check_uncovered has bad value 1.5; allowed: a number > 0 and <= 1"),
        (dict(check_window=0), r"track.check_window has bad value 0; allowed: a whole number >= 1"),
    ):
        with pytest.raises(ValueError, match=match):
            Tracker(V, F, settings=TrackSettings(**kwargs))


def test_state_round_trip_and_bad_baseline(sphere, tmp_path):
    V, F = sphere
    tr = Tracker(V, F)
    tr.resume(2.0, 0.1, [(1.0, 0.1, 0.0), (1.5, 0.1, 0.01)])
    tr.save_state(tmp_path / "state.json")
    other = Tracker(V, F)
    other.resume_from(tmp_path / "state.json")
    assert other.state() == tr.state() == {"energy": 2.0, "holes": 0.1, "baseline": [[1.0, 0.1, 0.0], [1.5, 0.1, 0.01]],
                                           "failed_last": False}
    tr.resume(2.0, 0.1, [], failed_last=True)
    assert tr.state()["failed_last"] is True
    with pytest.raises(ValueError, match="baseline rows must be"):
        tr.resume(1.0, 0.1, [(1.0, 0.1)])
    with pytest.raises(ValueError, match=r"nope\.json.*cannot be read"):
        other.resume_from(tmp_path / "nope.json")


@pytest.mark.slow
def test_lost_frames_are_flagged_and_repaired(shared_data):
    """Horse-gallop's first 14 frames tracked by the paper's method alone (no prediction, coarse stage or recovery).

    Its legs move 10-23% of the diagonal between frames, so the paper's
    tracker loses them; the check flags those frames (holes in the scan
    support) and the repair registers them again. Measured: 6 of 13 frames
    failed, mean error 1.85% without the repair, 1.23% with it (none
    failing); the shipped defaults pass every frame at 0.68%.
    """
    from transplant.implicit.hrbf import HRBF
    from transplant.geometry.pointcloud import scan_normals
    from transplant.demo.scanner import ring_cameras, scan

    z = np.load(shared_data / "horse-gallop" / "horse-gallop.npz")
    X, F = z["vertices"][:14].astype(np.float64), z["faces"].astype(np.int64)
    cams = ring_cameras(X, 3, (0.0, 1.0, 0.0), 5)
    sdfs = []
    for t in range(len(X)):
        s = scan(X[t], F, cams, noise=0.001, rng=t, normals=False, resolution=(240, 180))
        sdfs.append(HRBF.fit(s.points, scan_normals(s.points, None)))
    diag = np.linalg.norm(X[0].max(axis=0) - X[0].min(axis=0))
    paper = dict(coarse="none", predict=False, recover=0.0)

    def run(**opts):
        tr, V, err, failed, repaired = Tracker(X[0], F, settings=TrackSettings(**opts)), X[0], [], 0, 0
        for t in range(1, len(X)):
            r = tr.step(sdfs[t], V)
            V = r.V
            err.append(np.linalg.norm(V - X[t], axis=1).mean() / diag)
            failed += not r.check_ok
            repaired += r.repaired
        return np.mean(err), failed, repaired

    e_plain, failed_plain, _ = run(**paper, repair=False)
    e_repaired, _, repaired = run(**paper)
    e_default, failed_default, _ = run()
    assert failed_plain >= 4 and e_plain > 0.015
    assert repaired >= 2 and e_repaired < 0.8 * e_plain
    assert failed_default == 0 and e_default < 0.01


class _InsideOut:
    """A frame's signed distance turned inside out: every normal-angle test of the coarse stage fails."""

    def __init__(self, sdf):
        self.sdf, self.spacing = sdf, sdf.spacing

    def evaluate(self, X):
        f, g = self.sdf.evaluate(X)
        return -f, -g

    def nearest_point_distance(self, X):
        return self.sdf.nearest_point_distance(X)


def test_a_frame_the_coarse_stage_cannot_meet_fails_the_check_and_the_chain_goes_on():
    """No data vertex passes the coarse stage's pruning: the frame is flagged, the job does not stop.

    (A 2000-frame capture stopped its tracking job there, losing the chunk.)
    """
    from test_track import _asymmetric_blob, _blob_sdfs

    from transplant.geometry.mesh import bbox_diagonal
    from transplant.settings import TrackSettings
    from transplant.tracking import track_sequence

    V0, F = _asymmetric_blob()
    sdfs = _blob_sdfs([V0, V0 * 1.02, V0], F)
    sdfs[1] = _InsideOut(sdfs[1])
    results = track_sequence(V0, F, sdfs, settings=TrackSettings(coarse="graph", coverage=0.0))
    assert [r.check_ok for r in results] == [True, False, True]
    assert results[1].coarse_steps == 0 and results[1].check_reason.startswith("residual")
    assert np.abs(results[2].V - V0).max() < 1e-4 * bbox_diagonal(V0)  # back on the next good frame
