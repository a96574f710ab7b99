"""Tracking on the product's path: scan files as a user has them, the jobs' own commands, the shipped defaults.

Every frame of a shared sequence is scanned by a rig the project was not
tuned on (:func:`transplant.demo.scanner.ring_cameras`), written as a binary PLY
of points only (no normals, no camera), fitted by ``transplant hrbf`` and
tracked by ``transplant track`` in two chained jobs, as the workflow's
``hrbf`` and ``track`` rules run them; the true first frame is the
template. The cells are the matrix's hard corners (fewest cameras, most
noise, fewest points); ``bench/bench_track_workflow.py`` runs the same
through Snakemake and quotes the figures.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from transplant.cli import commands as cli
from transplant.io import meshio as io
from transplant.demo.scanner import ring_cameras, scan


def _track_files(tmp_path, X, F, up, cameras, noise, points, seed):
    """Scan (about ``points`` points a frame), write, fit and track ``X`` through the CLI.

    Returns the per-frame mean vertex error (fraction of the diagonal), the
    fits' inside-out shares and the tracking metrics.
    """
    cams = ring_cameras(X, cameras, up, np.random.default_rng(seed))
    probe = len(scan(X[0], F, cams, noise=noise, normals=False, resolution=(160, 120)).points)
    w = int(160 * np.sqrt(points / probe))
    resolution = (w, w * 3 // 4)
    scans, fits, outs = [], [], []
    for t in range(len(X)):
        s = scan(X[t], F, cams, noise=noise, rng=np.random.default_rng([seed, t]), normals=False, resolution=resolution)
        scans.append(str(tmp_path / "scans" / f"{t:03d}.ply"))
        io.write_points(scans[-1], s.points)
        fits.append(str(tmp_path / "hrbf" / f"{t:03d}.npz"))
        outs.append(str(tmp_path / "track" / f"{t:03d}.ply"))
    tpl = tmp_path / "template.ply"
    io.write_mesh(tpl, X[0], F)
    assert cli.main(["hrbf", "--scans", *scans, "--out", *fits, "--metrics", str(tmp_path / "hrbf.csv")]) == 0
    half = len(X) // 2
    first = ["track", f"--template={tpl}", "--hrbf", *fits[:half], "--out", *outs[:half],
             f"--metrics={tmp_path / 'a.csv'}", f"--state={tmp_path / 'a.json'}"]
    second = ["track", f"--template={tpl}", "--hrbf", *fits[half:], "--out", *outs[half:], f"--metrics={tmp_path / 'b.csv'}",
              f"--init={outs[half - 1]}", f"--before={outs[half - 2]}", f"--resume={tmp_path / 'a.json'}"]
    assert cli.main(first) == 0 and cli.main(second) == 0
    diag = np.linalg.norm(X[0].max(axis=0) - X[0].min(axis=0))
    err = np.array([np.linalg.norm(io.read_mesh(o).V - X[t], axis=1).mean() / diag for t, o in enumerate(outs)])
    inside_out = pd.read_csv(tmp_path / "hrbf.csv")["inside_out"]
    metrics = pd.concat([pd.read_csv(tmp_path / f"{c}.csv") for c in "ab"], ignore_index=True)
    return err, inside_out, metrics


@pytest.mark.slow
@pytest.mark.parametrize(
    "cameras, noise, points, mean_max, worst_max, failing_max",
    [
        # the hardest corner: 2 cameras, 0.3% noise, about 5K points. Measured on this rig 1.31% mean, 1.73%
        # worst, drift 0.96, 1 frame failing its check (bench_track_workflow's rig: 1.27% / 2.31%): the
        # 1% / 2% aimed for is not reached there
        (2, 0.003, 5000, 0.015, 0.022, 0.5),
        # 3 cameras, 0.1% noise, about 15K points. Measured on this rig 1.07% mean, 1.97% worst, drift 1.28,
        # none failing (bench_track_workflow's rig: 0.73% / 1.08%)
        (3, 0.001, 15000, 0.012, 0.022, 0.2),
    ],
)
def test_horse_gallop_from_point_files(shared_data, tmp_path, cameras, noise, points, mean_max, worst_max, failing_max):
    z = np.load(shared_data / "horse-gallop" / "horse-gallop.npz")
    X, F = z["vertices"].astype(np.float64), z["faces"].astype(np.int64)
    err, inside_out, metrics = _track_files(tmp_path, X, F, (0.0, 1.0, 0.0), cameras, noise, points, seed=cameras)
    print(f"\n{cameras} cameras: points {len(io.read_points(tmp_path / 'scans' / '000.ply').points)}, mean {100 * err.mean():.3f}%, "
          f"worst {100 * err.max():.3f}%, drift {err[-10:].mean() / err[:10].mean():.2f}, failed {int((~metrics['check_ok']).sum())}")
    assert (inside_out < 0.5).all()  # no fit was inside out (before the check flipped it)
    assert err.mean() <= mean_max and err.max() <= worst_max, (err.mean(), err.max())
    assert err[-10:].mean() <= 1.5 * err[:10].mean()
    assert len(metrics) == len(X) and (~metrics["check_ok"]).mean() <= failing_max


@pytest.mark.slow
def test_dance_from_point_files(shared_data, tmp_path):
    """The first 60 frames of the dance (7061 vertices; motion up to 11% of the diagonal per frame), 2 cameras, 0.3% noise.

    Measured: 0.54% mean, 0.75% worst, last 20 / first 20 frames 1.25, no
    frame failing its check (the 0.5% mean aimed for is just missed).
    """
    z = np.load(shared_data / "dance" / "dance.npz")
    X, F = z["vertices"][:60].astype(np.float64), z["faces"].astype(np.int64)
    err, inside_out, metrics = _track_files(tmp_path, X, F, (0.0, 1.0, 0.0), 2, 0.003, 5000, seed=11)
    print(f"\ndance: points {len(io.read_points(tmp_path / 'scans' / '000.ply').points)}, mean {100 * err.mean():.3f}%, worst {100 * err.max():.3f}%, "
          f"drift {err[-20:].mean() / err[:20].mean():.2f}, failed {int((~metrics['check_ok']).sum())}")
    assert (inside_out < 0.5).all()
    assert err.mean() <= 0.006 and err.max() <= 0.010, (err.mean(), err.max())
    assert metrics["check_ok"].all()
    assert err[-20:].mean() <= 1.5 * err[:20].mean()
