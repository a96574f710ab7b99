"""Headless strips (transplant.report.render) and the picture page (transplant.report.gallery)."""

import json

import numpy as np
import pytest
import trimesh
from PIL import Image

from transplant.report import render
from transplant.report.gallery import gallery_images, read_caption, record_caption, write_gallery
from transplant.io.meshio import write_mesh, write_points

BG = np.array([255, 255, 255])


@pytest.fixture
def files(tmp_path):
    """Two frames of a sphere (moved), their truth (offset by 1% of the diagonal) and a scan."""
    m = trimesh.creation.icosphere(subdivisions=3)
    V, F = np.asarray(m.vertices), np.asarray(m.faces)
    diag = np.linalg.norm(np.ptp(V, axis=0))
    rng = np.random.default_rng(7)
    for k, name in enumerate(["a", "b"]):
        W = V + [0.3 * k, 0, 0]
        write_mesh(tmp_path / f"mesh_{name}.ply", W, F)
        write_mesh(tmp_path / f"truth_{name}.ply", W + [0.01 * diag, 0, 0], F)
        d = rng.normal(size=(3000, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        write_points(tmp_path / f"scan_{name}.ply", d + [0.3 * k, 0, 0], d)
    return tmp_path


def rows(d):
    return [
        render.Row("scan", "points", str(d / "scan_{frame}.ply")),
        render.Row("mesh", "mesh", str(d / "mesh_{frame}.ply")),
        render.Row("error", "error", str(d / "mesh_{frame}.ply"), str(d / "truth_{frame}.ply")),
    ]


def cell_images(png, n_rows, n_cols):
    """The image cut into its grid cells (the strip's layout: left 5%, right 8%, top 6%, bottom 2%)."""
    A = np.asarray(Image.open(png).convert("RGB")).astype(int)
    h, w, _ = A.shape
    x0, x1, y0, y1 = int(0.05 * w), int(0.92 * w), int(0.06 * h), int(0.98 * h)
    xs, ys = np.linspace(x0, x1, n_cols + 1).astype(int), np.linspace(y0, y1, n_rows + 1).astype(int)
    return [[A[ys[i] : ys[i + 1], xs[j] : xs[j + 1]] for j in range(n_cols)] for i in range(n_rows)]


def test_strip_draws_every_cell_and_is_deterministic(files):
    out1, out2 = files / "s1.png", files / "s2.png"
    info = render.render_strip(rows(files), ["a", "b"], out1)
    render.render_strip(rows(files), ["a", "b"], out2)
    assert out1.read_bytes() == out2.read_bytes()  # same files, same bytes
    for row in cell_images(out1, 3, 2):
        for cell in row:
            drawn = (np.abs(cell - BG).sum(axis=2) > 30).mean()
            assert drawn > 0.05, drawn  # the sphere covers a good part of the cell
    # the error row: every vertex is 1% of the diagonal from its truth
    np.testing.assert_allclose(info["errors"]["error"], [0.01, 0.01], rtol=1e-6)
    assert "mean per shown frame 1.00%, 1.00%" in info["caption"]
    assert read_caption(out1) == info["caption"]


def test_error_colours_follow_the_scale(files):
    c = render.error_colours(np.array([0.0, 0.5, 1.0, 2.0]), vmax=1.0)
    from matplotlib import colormaps

    np.testing.assert_allclose(c, colormaps["viridis"]([0.0, 0.5, 1.0, 1.0])[:, :3])


def test_camera_frames_everything():
    rng = np.random.default_rng(7)
    P = [rng.normal(size=(100, 3)) * [5, 1, 1] + 20, rng.normal(size=(50, 3))]
    for up in ("Y", "Z"):
        cam = render.camera_for(P, up_axis=up)
        Y = cam.project(np.vstack(P))
        assert np.abs(Y[:, :2]).max() <= 1.0 and np.abs(Y[:, :2]).max() > 0.9
    # +Z up draws z upwards
    cam = render.camera_for(P, elev=0, azim=0, up_axis="Z")
    up = cam.project(np.array([[0, 0, 1.0]]) + cam.centre)[0]
    assert up[1] > 0.99 * np.abs(up).max()


def test_render_command_and_errors(files, capsys):
    from transplant.cli import commands as cli

    out = files / "cli.png"
    rc = cli.main(["render", "--frames", "a", "--out", str(out), "--row", "mesh", "mesh", str(files / "mesh_{frame}.ply")])
    assert rc == 0 and out.stat().st_size > 0
    assert cli.main(["render", "--frames", "zz", "--out", str(out), "--row", "mesh", "mesh", str(files / "mesh_{frame}.ply")]) == 2
    assert "mesh_zz.ply does not exist" in capsys.readouterr().err
    assert cli.main(["render", "--frames", "a", "--out", str(out), "--row", "only", "two"]) == 2
    assert "--row only two: expected LABEL KIND PATTERN [TRUTH]" in capsys.readouterr().err
    with pytest.raises(ValueError, match="kind 'surface'"):
        render.render_strip([render.Row("x", "surface", "p")], ["a"], out)
    with pytest.raises(ValueError, match="no truth pattern"):
        render.render_strip([render.Row("e", "error", str(files / "mesh_{frame}.ply"))], ["a"], out)
    with pytest.raises(ValueError, match="at least one row"):
        render.render_strip([], ["a"], out)
    write_mesh(files / "small_a.ply", np.eye(3), np.array([[0, 1, 2]]))
    with pytest.raises(ValueError, match="same vertex order"):
        render.render_strip([render.Row("e", "error", str(files / "mesh_{frame}.ply"), str(files / "small_{frame}.ply"))], ["a"], out)


def test_gallery_holds_every_image_with_its_caption(files):
    a, b = files / "pics" / "a.png", files / "pics" / "b.png"
    a.parent.mkdir()
    for p in (a, b):
        Image.new("RGB", (4, 4), (200, 10, 10)).save(p)
    record_caption(a, "first <picture>")
    record_caption(b, "second")
    assert json.loads((a.parent / "captions.json").read_text()) == {"a.png": "first <picture>", "b.png": "second"}
    (files / "view.html").write_text("<html></html>")
    page = write_gallery(files / "out" / "index.html", [a, b], [("viewer", files / "view.html", "plays")])
    text = page.read_text()
    assert "first &lt;picture&gt;" in text and "../view.html" in text
    imgs = gallery_images(page)
    assert [p.resolve() for p in imgs] == [a.resolve(), b.resolve()]
    assert all(p.stat().st_size > 0 for p in imgs)
    (files / "pics" / "empty.png").write_bytes(b"")
    with pytest.raises(ValueError, match="empty.png does not exist or is empty"):
        write_gallery(files / "x.html", [files / "pics" / "empty.png"])
    with pytest.raises(ValueError, match="linked page .*nope.html"):
        write_gallery(files / "x.html", [a], [("v", files / "nope.html", "")])
