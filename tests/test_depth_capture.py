"""Depth captures: the demo scanner's 16-bit depth images and cameras JSON, read back, fused and tracked."""

import json

import numpy as np
import pytest

from transplant.io.capture import load_cameras, read_depth_frame
from transplant.demo.animation import make_demo
from transplant.geometry.mesh import bbox_diagonal
from transplant.demo.scanner import default_cameras, scan, write_depth_capture


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    d = make_demo(seed=0, n_frames=40, source_vertices=3000)
    cams = default_cameras(d.source_frames.reshape(-1, 3), n=3)
    rng = np.random.default_rng(0)
    frames = [0, 1, 2, 3, 4, 5]
    scans = [(f"{i:03d}", scan(d.source_frames[i], d.source_faces, cams, noise=0.001, rng=rng)) for i in frames]
    out = tmp_path_factory.mktemp("depth")
    pattern = write_depth_capture(out, scans, cams)
    return {"demo": d, "frames": frames, "scans": scans, "pattern": pattern, "cameras": load_cameras(out / "cameras.json"),
            "cams": cams, "dir": out}


def test_depth_images_give_back_the_scan_with_normals_facing_each_camera(capture):
    from scipy.spatial import cKDTree

    name, res = capture["scans"][0]
    ps = read_depth_frame(capture["pattern"], name, capture["cameras"])
    diag = bbox_diagonal(capture["demo"].source_frames[0])
    dist, idx = cKDTree(res.points).query(ps.points)
    assert dist.max() < 1e-4 * diag  # 16-bit quantisation only
    assert len(ps.points) > 0.98 * len(res.points)  # pixels with fewer than 5 neighbours (no normal) are left out
    cos = np.einsum("ij,ij->i", ps.normals, res.normals[idx])
    assert np.median(np.degrees(np.arccos(np.clip(cos, -1, 1)))) < 6.0
    eye = res.viewpoints[idx]
    assert (np.einsum("ij,ij->i", ps.normals, eye - ps.points) > 0).all()


def test_the_cameras_file_is_the_scanners_intrinsics_and_poses(capture):
    spec = json.loads((capture["dir"] / "cameras.json").read_text())
    assert list(spec["cameras"]) == ["cam0", "cam1", "cam2"]
    for cam, c in zip(capture["cams"], capture["cameras"]):
        assert np.allclose(c.center, cam.center)
        assert np.allclose(c.pose[:3, 2], cam.basis()[2])  # looks along +z
        assert (c.width, c.height) == (256, 192)


def test_bad_depth_inputs_name_the_file(capture, tmp_path):
    from PIL import Image

    cams = capture["cameras"]
    pattern = str(tmp_path / "{camera}" / "{frame}.png")
    for cam in cams:
        (tmp_path / cam.name).mkdir()
        Image.fromarray(np.zeros((cam.height, cam.width), np.uint8)).save(tmp_path / cam.name / "000.png")
    with pytest.raises(ValueError, match=r"cam0.000\.png is a L image; depth images must be 16-bit"):
        read_depth_frame(pattern, "000", cams)
    with pytest.raises(ValueError, match=r"001\.png of camera 'cam0' does not exist"):
        read_depth_frame(pattern, "001", cams)
    bad = tmp_path / "cameras.json"
    bad.write_text(json.dumps({"cameras": {"a": {"fx": 1, "fy": 1, "cx": 0, "cy": 0, "width": 4, "height": 4, "depth_scale": 1,
                                                  "pose": [[2, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]}}}))
    with pytest.raises(ValueError, match=r"cameras\.json, camera 'a': 'pose' must be a finite rigid"):
        load_cameras(bad)
    bad.write_text("{not json")
    with pytest.raises(ValueError, match=r"cameras\.json is not JSON"):
        load_cameras(bad)


def _demo_run(root, capture):
    """The shipped demo (its first target only) run by the workflow from ``capture``; its accuracy.json."""
    import yaml

    from test_workflow import REPO, _snakemake

    cfg = yaml.safe_load((REPO / "config" / "config.yaml").read_text())
    cfg["datasets"]["demo"]["demo"].update(capture=capture)
    cfg["datasets"]["demo"]["demo"].pop("extra_targets", None)
    work = root / capture
    work.mkdir()
    (work / "cfg.yaml").write_text(yaml.safe_dump(cfg))
    _snakemake(work, "--configfile", "cfg.yaml", "--quiet", "all", "--", "results/demo/target/metrics/accuracy.json")
    return json.loads((work / "results" / "demo" / "target" / "metrics" / "accuracy.json").read_text())


@pytest.mark.slow
def test_a_depth_image_run_of_the_demo_is_within_ten_percent_of_the_point_cloud_run(tmp_path):
    """The demo through the workflow from its point clouds (the scanner's normals) and from depth images of the same scans.

    The depth run's normals are fitted in the images by the capture stage.
    Measured (seed 0): tracking 0.0672% / 0.0724% of the diagonal (1.077),
    transplant 0.576% / 0.571% (0.991); ``bench/bench_depth_capture.py``
    runs more seeds.
    """
    points, depth = _demo_run(tmp_path, "points"), _demo_run(tmp_path, "depth")
    assert points["track_mean"] < 0.001 and points["transplant_mean"] < 0.01, points
    for key in ("track_mean", "transplant_mean"):
        assert depth[key] <= 1.10 * points[key], (key, points[key], depth[key])
