"""The offline viewer page (transplant.export.viewer) in headless Chromium, and a whole report's pictures."""

import shutil
import subprocess

import numpy as np
import pytest
import trimesh
from PIL import Image

from transplant.export import animation as export, viewer
from transplant.report import plots, render
from transplant.report.gallery import gallery_images, write_gallery
from transplant.io.meshio import write_mesh
from transplant.settings import ExportSettings


def _animation(tmp_path, name, scale):
    """A bending capsule, 8 frames, exported as glb; returns the frame paths and the glb."""
    m = trimesh.creation.capsule(height=2.0 * scale, radius=0.4 * scale, count=[24, 24])
    V, F = np.asarray(m.vertices), np.asarray(m.faces)
    paths = []
    for t in range(8):
        a = 0.5 * t / 7 * V[:, 2]
        W = np.column_stack([V[:, 0] + 0.3 * scale * np.sin(a), V[:, 1], V[:, 2]])
        p = tmp_path / name / f"{t:03d}.ply"
        write_mesh(p, W, F)
        paths.append(p)
    write_mesh(tmp_path / name / "rest.ply", V, F)
    res = export.export_animation(tmp_path / name / "rest.ply", paths, tmp_path / name / "export", settings=ExportSettings(formats=("glb",), up_axis="Z"))
    return paths, res.files["glb"]


def _chromium():
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        pytest.skip("chromium is not installed (scripts/system-packages.sh installs Debian's chromium when run as root)")
    try:
        viewer.find_three()
    except ValueError as exc:
        pytest.skip(str(exc))
    return exe


def _headless(exe, *args):
    cmd = [exe, "--headless", "--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--window-size=1000,560", "--virtual-time-budget=10000", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=120)


def test_errors(tmp_path):
    with pytest.raises(ValueError, match="at least one model"):
        viewer.write_viewer([], tmp_path)
    with pytest.raises(ValueError, match="nope.glb of model 'x' does not exist"):
        viewer.write_viewer([viewer.Model("x", str(tmp_path / "nope.glb"))], tmp_path)
    with pytest.raises(ValueError, match="three.js not found in .*make setup"):
        viewer.find_three(tmp_path)
    from transplant.cli import commands as cli

    assert cli.main(["viewer", "--model", "only-a-name", "--out-dir", str(tmp_path)]) == 2


@pytest.mark.slow
def test_report_pictures_and_viewer_in_headless_chromium(tmp_path):
    exe = _chromium()
    src_frames, src_glb = _animation(tmp_path, "source", 1.0)
    tgt_frames, tgt_glb = _animation(tmp_path, "target", 1.5)
    rep = tmp_path / "report"
    page = viewer.write_viewer([viewer.Model("source", src_glb, "reconstructed"), viewer.Model("target", tgt_glb, "transplanted")], rep / "viewer")
    frames = ["000", "004", "007"]
    render.render_strip([render.Row("source", "mesh", str(tmp_path / "source" / "{frame}.ply")), render.Row("target", "mesh", str(tmp_path / "target" / "{frame}.ply"))], frames, rep / "strip.png", up_axis="Z")
    m = tmp_path / "metrics" / "transplant"
    m.mkdir(parents=True)
    (m / "000-007.csv").write_text("frame,iterations,seconds\n" + "".join(f"{t:03d},2,0.{t + 1}\n" for t in range(8)))
    plots.write_plots(tmp_path / "metrics", rep / "plots")
    index = write_gallery(rep / "index.html", [rep / "strip.png", rep / "plots" / "seconds.png"], [("viewer", page, "plays the glbs")])

    # every image the report page shows exists and is not empty
    imgs = gallery_images(index)
    assert len(imgs) == 2 and all(p.is_file() and p.stat().st_size > 0 for p in imgs)

    # the page loads both models and reports it
    dom = _headless(exe, "--dump-dom", page.as_uri() + "?t=0.2")
    assert 'data-status="ready"' in dom.stdout, dom.stdout[:500] + dom.stderr[-2000:]
    # the screenshot shows both models drawn inside their canvases, not a blank page
    shot = tmp_path / "shot.png"
    _headless(exe, f"--screenshot={shot}", page.as_uri() + "?t=0.2")
    A = np.asarray(Image.open(shot).convert("RGB")).astype(int)
    canvas_rows = A[90:450]
    drawn = np.abs(canvas_rows - 244).max(axis=2) > 40  # background #f4f4f4
    left, right = drawn[:, 20:480], drawn[:, 520:980]
    assert left.mean() > 0.02 and right.mean() > 0.02, (left.mean(), right.mean())


@pytest.mark.slow
def test_viewer_shows_the_textured_target_in_headless_chromium(tmp_path):
    """The glb of a textured OBJ target (its material and texture embedded) is drawn with the texture's colours."""
    from test_asset import COLOURS, textured_sphere, write_textured_obj

    exe = _chromium()
    V, F, uv, _ = textured_sphere(3)
    obj = write_textured_obj(tmp_path / "target", V, F, uv)
    paths = []
    for t in range(3):
        paths.append(tmp_path / "frames" / f"{t:03d}.ply")
        write_mesh(paths[-1], V * (1 + 0.05 * t), F)
    res = export.export_animation(obj, paths, tmp_path / "export", settings=ExportSettings(formats=("glb",)))
    page = viewer.write_viewer([viewer.Model("target", res.files["glb"], "textured")], tmp_path / "viewer")
    shot = tmp_path / "shot.png"
    run = _headless(exe, f"--screenshot={shot}", page.as_uri() + "?t=0")
    assert shot.is_file(), run.stderr[-2000:]
    # the texture's colours under the page's lights: saturated pixels of each colour's hue
    hsv = np.asarray(Image.open(shot).convert("HSV"))[90:450].reshape(-1, 3).astype(int)
    vivid = (hsv[:, 1] > 128) & (hsv[:, 2] > 40)
    for c in COLOURS:
        hue = int(np.asarray(Image.fromarray(c.reshape(1, 1, 3)).convert("HSV"))[0, 0, 0])
        near = np.abs((hsv[:, 0] - hue + 128) % 256 - 128) < 12
        assert (vivid & near).mean() > 0.005, (c, (vivid & near).mean())
