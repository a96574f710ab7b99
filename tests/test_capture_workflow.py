"""Real captures through the workflow: depth images with a cameras file, mesh frames, PCD files, and the
dataset keys crop, unit, up_axis, frames and stride, from the start-up checks to tracked frames."""

import json

import numpy as np
import pytest
import yaml
from test_workflow import _job_counts, _shell_commands, _snakemake

from transplant.cli import commands as cli
from transplant.io.capture import convert, load_cameras, read_depth_frame
from transplant.io.meshio import read_points, write_mesh
from transplant.settings import CaptureSettings

#: depth image size of the test captures (the scanner's default is 256 x 192)
RESOLUTION = (128, 96)


@pytest.fixture(scope="module")
def captures(tmp_path_factory):
    """Three frames of the demo creature as depth images of two cameras, as OBJ meshes in millimetres with Z
    up, and as PCD point clouds; the target; the true frames."""
    from pypcd4 import PointCloud

    from transplant.demo.animation import make_demo
    from transplant.demo.scanner import default_cameras, scan, write_depth_capture

    work = tmp_path_factory.mktemp("captures")
    d = make_demo(seed=0, n_frames=40, source_vertices=1500, target_factor=1.0)
    cams = default_cameras(d.source_frames.reshape(-1, 3), n=2)
    rng = np.random.default_rng(0)
    frames = ["000", "001", "002"]
    scans = [(f, scan(d.source_frames[i], d.source_faces, cams, noise=0.0005, rng=rng, resolution=RESOLUTION)) for i, f in enumerate(frames)]
    write_depth_capture(work / "depth", scans, cams, RESOLUTION)
    y_to_z = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])  # the capture's Z is the pipeline's Y
    for i, f in enumerate(frames):
        write_mesh(work / "mesh" / f"f{f}.obj", 1000.0 * d.source_frames[i] @ y_to_z.T, d.source_faces)
        PointCloud.from_xyz_points(scans[i][1].points.astype(np.float32)).save(work / f"pcd_{int(f)}.pcd")
    write_mesh(work / "target.ply", d.target_rest, d.target_faces)
    return {"work": work, "demo": d, "frames": frames}


def _config(work, datasets, **sections):
    (work / "my.yaml").write_text(yaml.safe_dump({"datasets": datasets, "hrbf": {"frames_per_job": 3}, **sections}))
    return "my.yaml"


DATASETS = {
    "dep": {"depth": {"images": "depth/{camera}/{frame}.png", "cameras": "depth/cameras.json"}, "target": "target.ply"},
    "obj": {"scans": "mesh/f{frame}.obj", "unit": "mm", "up_axis": "Z", "crop": [[-5000, -5000, -5000], [5000, 5000, 5000]],
            "target": "target.ply"},
    "pcd": {"scans": "pcd_{frame}.pcd", "frames": [1, 2], "target": "target.ply"},
}


def test_every_capture_key_is_wired_into_the_jobs(captures):
    work = captures["work"]
    proc = _snakemake(work, "--configfile", _config(work, DATASETS), "-n", "-p")
    counts = _job_counts(proc.stdout)
    assert counts["capture"] == 2  # depth and obj; the PCD files are read where they are
    commands = [(m, cli.build_parser().parse_args(argv)) for m, argv in _shell_commands(proc.stdout) if m == "transplant.cli"]
    capture = {a.out[0].split("/")[1]: a for _, a in commands if a.command == "capture"}
    assert capture["dep"].depth_images == "depth/{camera}/{frame}.png" and capture["dep"].cameras == "depth/cameras.json"
    assert capture["dep"].frames == captures["frames"]
    assert json.loads(capture["obj"].params) == {"unit": "mm", "up_axis": "Z", "crop": DATASETS["obj"]["crop"], "to_up_axis": "Y",
                                                 "meters_per_unit": 1.0}
    hrbf = {a.out[0].split("/")[1]: a for _, a in commands if a.command == "hrbf" and a.scans}
    assert hrbf["dep"].scans == [f"results/dep/capture/000-002/{f}.ply" for f in captures["frames"]]
    assert hrbf["obj"].scans == [f"results/obj/capture/000-002/{f}.ply" for f in captures["frames"]]
    assert hrbf["pcd"].scans == ["pcd_1.pcd", "pcd_2.pcd"] and hrbf["pcd"].frames == ["1", "2"]  # frames: [1, 2] of 0, 1, 2
    template = {a.out.split("/")[1]: a for _, a in commands if a.command == "template"}
    assert template["obj"].scan == "results/obj/capture/000-002/000.ply"


def test_the_capture_jobs_fuse_the_depth_images_and_convert_the_meshes(captures, tmp_path):
    work = captures["work"]
    _snakemake(work, "results/dep/capture/000-002", "results/obj/capture/000-002", "--configfile", _config(work, DATASETS))
    cams = load_cameras(work / "depth" / "cameras.json")
    for f in captures["frames"]:
        fused = read_depth_frame(str(work / "depth" / "{camera}" / "{frame}.png"), f, cams)
        got = read_points(work / "results" / "dep" / "capture" / "000-002" / f"{f}.ply")
        assert np.allclose(got.points, fused.points, atol=1e-6) and np.allclose(got.normals, fused.normals, atol=1e-6)
        obj = read_points(work / "results" / "obj" / "capture" / "000-002" / f"{f}.ply")
        want = convert(read_points(work / "mesh" / f"f{f}.obj"), settings=CaptureSettings(unit="mm", up_axis="Z"))
        assert np.allclose(obj.points, want.points, atol=1e-6)
        truth = captures["demo"].source_frames[int(f)]
        assert np.allclose(np.sort(obj.points, axis=0), np.sort(np.unique(truth, axis=0), axis=0), atol=1e-5)  # back in metres, Y up
    rows = (work / "results" / "dep" / "metrics" / "capture" / "000-002.csv").read_text().splitlines()
    assert rows[0] == "frame,n_read,n_points,seconds" and len(rows) == 4
    assert "capture 002 (3/3)" in (work / "logs" / "dep" / "capture" / "000-002.log").read_text()


def test_a_missing_depth_image_stops_the_start_naming_it(captures, tmp_path):
    import shutil

    work = tmp_path / "w"
    shutil.copytree(captures["work"] / "depth", work / "depth")
    shutil.copy(captures["work"] / "target.ply", work / "target.ply")
    (work / "depth" / "cam1" / "001.png").unlink()
    proc = _snakemake(work, "--configfile", _config(work, {"dep": DATASETS["dep"]}), "-n", check=False)
    assert proc.returncode != 0
    assert "depth image depth/cam1/001.png of camera 'cam1' does not exist" in proc.stdout + proc.stderr


def test_the_demo_runs_from_its_scanners_depth_images(tmp_path):
    cfg = {"datasets": {"demo": {"demo": {"n_frames": 3, "capture": "depth"}}}}
    (tmp_path / "my.yaml").write_text(yaml.safe_dump(cfg))
    proc = _snakemake(tmp_path, "--configfile", "my.yaml", "-n", "-p")
    commands = [cli.build_parser().parse_args(argv) for m, argv in _shell_commands(proc.stdout) if m == "transplant.cli"]
    capture = [a for a in commands if a.command == "capture"]
    assert len(capture) == 1 and capture[0].depth_images == "results/demo/data/depth/{camera}/{frame}.png"
    hrbf = [a for a in commands if a.command == "hrbf" and a.scans]
    assert hrbf[0].scans[0] == "results/demo/capture/000-002/000.ply"


@pytest.mark.slow
def test_depth_images_and_mesh_frames_run_to_tracked_frames(captures):
    """Three frames of depth images and three OBJ frames (millimetres, Z up) through snakemake to tracked frames
    on the true surface."""
    from transplant.report.evaluate import surface_distance
    from transplant.io.meshio import read_mesh
    from transplant.geometry.mesh import bbox_diagonal

    work, d = captures["work"], captures["demo"]
    datasets = {k: DATASETS[k] for k in ("dep", "obj")}
    _snakemake(work, "results/dep/track/000-002", "results/obj/track/000-002", "--configfile",
               _config(work, datasets, template={"target_vertices": 1500}))
    for name in datasets:
        for f in captures["frames"]:
            m = read_mesh(work / "results" / name / "track" / "000-002" / f"{f}.ply")
            truth = d.source_frames[int(f)]
            err = float(np.mean(surface_distance(m.V, truth, d.source_faces)[0])) / bbox_diagonal(truth)
            assert err < 0.004, (name, f, err)
