"""Alembic export through Blender: the written .abc imported back in Blender frame by frame."""

import sys

import numpy as np
import pytest

from transplant.export import alembic, animation as export
from transplant.io.asset import read_asset
from transplant.io.meshio import write_mesh
from transplant.settings import ExportSettings

from test_asset import textured_sphere, write_textured_obj


def _blender_or_skip():
    try:
        return alembic.blender_command()
    except RuntimeError as exc:
        pytest.skip(str(exc))


def _frames(V, T):
    """A growing twist about y and a drift: non-rigid motion, (T, n, 3)."""
    out = []
    for t in range(T):
        a = 0.5 * t / (T - 1) * V[:, 1]
        c, s = np.cos(a), np.sin(a)
        out.append(np.column_stack([c * V[:, 0] + s * V[:, 2], V[:, 1] * (1 + 0.04 * t), -s * V[:, 0] + c * V[:, 2]]) + 0.03 * t)
    return np.stack(out)


@pytest.fixture(scope="module")
def textured(tmp_path_factory):
    d = tmp_path_factory.mktemp("abc")
    V, F, uv, _ = textured_sphere()
    obj = write_textured_obj(d / "asset", V, F, uv)
    return {"dir": d, "obj": obj, "V": V, "F": F, "uv": uv, "frames": _frames(V, 5)}


@pytest.mark.parametrize("up_axis", ["Y", "Z"])
def test_blender_reads_back_every_frame_vertex_order_and_uvs(textured, up_axis, tmp_path):
    _blender_or_skip()
    frames = textured["frames"]
    check = tmp_path / "check.npz"
    alembic.write_abc(tmp_path / "a.abc", read_asset(textured["obj"]), frames, fps=24.0, start_frame=1, up_axis=up_axis, check=check)
    z = np.load(check)
    # Blender shows the data upright: Y-up data turned onto its Z up, Z-up data as it is
    R = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]]) if up_axis == "Y" else np.eye(3)
    for k, W in enumerate(frames):
        np.testing.assert_allclose(z[f"abc_{k}"], W @ R.T, atol=1e-5)  # float32 in the file
        np.testing.assert_allclose(z[f"abc_{k}"], z[f"cache_{k}"], atol=1e-5)
    assert not np.allclose(z["abc_0"], z[f"abc_{len(frames) - 1}"])  # it moves
    np.testing.assert_array_equal(z["faces"], textured["F"])  # same vertices, same faces
    assert int(z["uv_layers"]) == 1
    np.testing.assert_allclose(z["uv"], textured["uv"], atol=1e-6)  # the file's UV of every corner, seams kept


def test_export_animation_writes_abc_beside_the_other_formats(textured, tmp_path):
    _blender_or_skip()
    paths = []
    for t, W in enumerate(textured["frames"]):
        paths.append(tmp_path / "frames" / f"{t:03d}.ply")
        write_mesh(paths[-1], W, textured["F"])
    res = export.export_animation(textured["obj"], paths, tmp_path / "out", settings=ExportSettings(fps=25, formats=["obj", "abc"]))
    abc = tmp_path / "out" / "animation.abc"
    assert abc.is_file() and res.bytes["abc"] == abc.stat().st_size > 0 and res.files["abc"] == str(abc)
    assert abc.read_bytes()[:5] == b"Ogawa"  # Alembic's Ogawa container
    assert not [p for p in (tmp_path / "out").iterdir() if p.name.startswith(".abc-")]  # no temporary folder left


def test_no_blender_names_the_fix(monkeypatch, textured, tmp_path):
    monkeypatch.setattr(alembic.importlib.util, "find_spec", lambda name: None)
    monkeypatch.setattr(alembic.shutil, "which", lambda name: None)
    with pytest.raises(RuntimeError, match=r"needs Blender with Alembic: the bpy module \(pip install bpy==4\.2\.0.* leave abc out of export\.formats"):
        alembic.write_abc(tmp_path / "a.abc", read_asset(textured["obj"]), textured["frames"], fps=25.0)
    assert not (tmp_path / "a.abc").exists()


def test_a_failing_blender_run_is_reported_with_its_output(monkeypatch, textured, tmp_path):
    fail = [sys.executable, "-c", "import sys; print('Error: no Alembic in this build'); sys.exit(3)"]
    monkeypatch.setattr(alembic, "blender_command", lambda: fail)
    with pytest.raises(RuntimeError, match=r"Blender could not write .*a\.abc \(exit 3\):\nError: no Alembic in this build"):
        alembic.write_abc(tmp_path / "a.abc", read_asset(textured["obj"]), textured["frames"], fps=25.0)
    assert not (tmp_path / "a.abc").exists()
    assert not list(tmp_path.iterdir())  # nor its temporary folder


def test_frames_that_do_not_fit_the_rest_mesh_are_refused(textured, tmp_path):
    with pytest.raises(ValueError, match=r"frames of 161 vertices do not fit the rest mesh of 162"):
        alembic.write_abc(tmp_path / "a.abc", read_asset(textured["obj"]), textured["frames"][:, :-1], fps=25.0)


def test_a_blender_without_alembic_says_so(monkeypatch, tmp_path, textured):
    """Debian 12's blender 3.4 has no Alembic: the run stops with that, not with a missing operator."""
    import shutil
    import subprocess

    exe = shutil.which("blender")
    if exe is None:
        pytest.skip("no blender executable")
    probe = subprocess.run([exe, "-b", "--factory-startup", "--python-expr", "import bpy; print('ALEMBIC', bpy.app.build_options.alembic)"],
                           capture_output=True, text=True)
    if "ALEMBIC True" in probe.stdout:
        pytest.skip("this blender has Alembic")
    cmd = [exe, "-b", "--factory-startup", "--python-exit-code", "1", "--python", str(alembic.SCRIPT), "--"]
    monkeypatch.setattr(alembic, "blender_command", lambda: cmd)
    with pytest.raises(RuntimeError, match=r"built without Alembic; install the bpy module"):
        alembic.write_abc(tmp_path / "a.abc", read_asset(textured["obj"]), textured["frames"], fps=25.0)
