"""Per-frame plots from metrics CSVs (transplant.report.plots)."""

import json

import numpy as np
import pandas as pd
import pytest
from PIL import Image

from transplant.report import plots


@pytest.fixture
def metrics(tmp_path):
    """Metrics of 12 frames in the stages' layout: one CSV per job, frames 2 before 10."""
    m = tmp_path / "metrics"
    frames = [str(i) for i in range(12)]
    rng = np.random.default_rng(7)
    jobs = [frames[:6], frames[6:]]
    for stage in plots.STAGES:
        (m / stage).mkdir(parents=True)
        for k, job in enumerate(jobs):
            df = pd.DataFrame({"frame": job, "seconds": [0.1 * (int(f) + 1) for f in job]})
            if stage == "track":
                df["iterations"] = 5
                df["rms"] = rng.uniform(1e-3, 2e-3, len(job))
                df["pruned_distance"] = [10 * (int(f) % 3) for f in job]
                df["pruned_angle"] = 1
            df.to_csv(m / stage / f"{job[0]}-{job[-1]}.csv", index=False)
    pd.DataFrame({"frame": frames, "track_mean": 0.001, "track_max": 0.004, "transplant_mean": np.linspace(0, 0.01, 12), "transplant_max": 0.02}).to_csv(m / "accuracy.csv", index=False)
    return m


def test_stage_metrics_in_natural_frame_order(metrics):
    df = plots.read_stage_metrics(metrics, "track")
    assert list(df["frame"]) == [str(i) for i in range(12)]
    assert plots.read_stage_metrics(metrics, "nothing") is None


def test_every_plot_is_written_with_its_caption(metrics, tmp_path):
    out = tmp_path / "plots"
    caps = plots.write_plots(metrics, out, n_vertices=200)
    assert set(caps) == {"seconds.png", "tracking.png", "accuracy.png"}
    for name in caps:
        img = np.asarray(Image.open(out / name).convert("L"))
        assert img.shape[0] > 100 and (img < 128).mean() > 0.005  # axes, lines and labels drawn
    assert json.loads((out / "captions.json").read_text()) == caps
    # medians of the metrics above: seconds 0.1 * (1..12) -> 0.65; pruned 0, 10, 20 per 200 vertices -> 5%
    assert "track 0.650 s" in caps["seconds.png"]
    assert "pruned by distance median 5.00 % of vertices" in caps["tracking.png"]
    # transplant mean error over frames: mean of linspace(0, 1%) = 0.5%, worst 1%
    assert "transplant: mean over frames 0.500%, worst frame 1.000%" in caps["accuracy.png"]


def test_plots_command(metrics, tmp_path):
    from transplant.cli import commands as cli
    from transplant.io.meshio import write_mesh

    write_mesh(tmp_path / "t.ply", np.eye(3), np.array([[0, 1, 2]]))
    assert cli.main(["plots", "--metrics", str(metrics), "--out-dir", str(tmp_path / "o"), "--template", str(tmp_path / "t.ply")]) == 0
    assert "% of vertices" in json.loads((tmp_path / "o" / "captions.json").read_text())["tracking.png"]


def test_errors(metrics, tmp_path):
    with pytest.raises(ValueError, match="no per-frame metrics"):
        plots.plot_seconds(tmp_path / "none", tmp_path / "x.png")
    with pytest.raises(ValueError, match="no tracking metrics"):
        plots.plot_tracking(tmp_path / "none", tmp_path / "x.png")
    with pytest.raises(ValueError, match="accuracy file .* does not exist"):
        plots.plot_accuracy(tmp_path / "none.csv", tmp_path / "x.png")
    pd.DataFrame({"frame": ["0"], "other": [1]}).to_csv(tmp_path / "acc.csv", index=False)
    with pytest.raises(ValueError, match="no track_mean or transplant_mean"):
        plots.plot_accuracy(tmp_path / "acc.csv", tmp_path / "x.png")
    pd.DataFrame({"seconds": [1]}).to_csv(metrics / "hrbf" / "bad.csv", index=False)
    with pytest.raises(ValueError, match=r"bad\.csv has no 'frame' column"):
        plots.read_stage_metrics(metrics, "hrbf")


def test_check_plot_marks_the_failed_frames(metrics, tmp_path):
    assert plots.plot_check(metrics, tmp_path / "none.png") is None  # metrics without the check's columns
    for f in (metrics / "track").glob("*.csv"):
        df = pd.read_csv(f, dtype={"frame": str})
        df["residual_ratio"] = [1.0 if fr != "7" else 4.0 for fr in df["frame"]]
        df["holes"] = 0.02
        df["uncovered"] = 0.0
        df["check_ok"] = df["frame"] != "7"
        df.to_csv(f, index=False)
    caps = plots.write_plots(metrics, tmp_path / "plots", check={"check_residual": 3.0})
    assert "check.png" in caps and "1 frame(s) failed: 7" in caps["check.png"]
    img = np.asarray(Image.open(tmp_path / "plots" / "check.png").convert("RGB")).astype(int)
    red = (img[..., 0] > 180) & (img[..., 1] < 90) & (img[..., 2] < 90)  # the threshold line and the failed frame's marker
    assert red.sum() > 50


def test_worst_checked_frame_prefers_failed_frames(metrics):
    assert plots.worst_checked_frame(metrics) is None  # no check columns
    for f in (metrics / "track").glob("*.csv"):
        df = pd.read_csv(f, dtype={"frame": str})
        df["residual_ratio"] = [float(fr) for fr in df["frame"]]  # frame 11 has the highest ratio
        df["uncovered"] = [0.05 if fr in ("3", "5") else 0.0 for fr in df["frame"]]
        df["check_ok"] = ~df["frame"].isin(["3", "5"])
        df["check_reason"] = ["uncovered +5.0%" if fr in ("3", "5") else "" for fr in df["frame"]]
        df.to_csv(f, index=False)
    frame, why = plots.worst_checked_frame(metrics)
    assert frame == "5" and why == "failed its check (uncovered +5.0%)"  # equal uncovered: the higher ratio


def test_scan_distance_heat_map_shows_where_the_scan_is_missing(tmp_path):
    import trimesh

    from transplant.io import meshio as io
    from transplant.implicit.hrbf import HRBF
    from transplant.report.render import render_scan_distance

    s = trimesh.creation.icosphere(3)
    V, F = np.asarray(s.vertices), np.asarray(s.faces)
    seen = V[:, 2] > -0.5  # the scan misses the bottom cap
    HRBF.fit(V[seen], V[seen]).save(tmp_path / "f.npz")
    io.write_mesh(tmp_path / "m.ply", V, F)
    cap = render_scan_distance(tmp_path / "m.ply", tmp_path / "f.npz", tmp_path / "heat.png", title="frame 7")
    far = float(cap.split("% of the vertices")[0].split()[-1])
    assert 5.0 < far < 100 * np.mean(~seen)  # the cap's inner part is farther than 3 spacings from every scan point
    img = np.asarray(Image.open(tmp_path / "heat.png").convert("RGB")).astype(int)
    yellow = (img[..., 0] > 180) & (img[..., 1] > 180) & (img[..., 2] < 100)  # viridis' top: no scan under the mesh
    assert yellow.sum() > 100
    assert json.loads((tmp_path / "captions.json").read_text())["heat.png"] == cap
