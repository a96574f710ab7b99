"""Error paths of the command-line stages: each bad input stops with exit
status 2 and a message naming the file and the fix, and writes no output."""

import json
import re

import numpy as np
import pytest

from transplant.cli import commands as cli
from transplant.io import meshio as io
from transplant.report import table as report


def _sphere_points(n=800, seed=7):
    rng = np.random.default_rng(seed)
    P = rng.normal(size=(n, 3))
    P /= np.linalg.norm(P, axis=1, keepdims=True)
    return P


def _run(argv, caplog):
    caplog.clear()
    with caplog.at_level("ERROR"):
        code = cli.main(argv)
    return code, caplog.text


@pytest.mark.slow
def test_hrbf_fits_a_batch(tmp_path):
    for name in ("a", "b"):
        io.write_points(tmp_path / f"{name}.ply", _sphere_points(), _sphere_points())
    outs = [str(tmp_path / "fit" / f"{n}.npz") for n in ("a", "b")]
    metrics = tmp_path / "m.csv"
    code = cli.main(["hrbf", "--scans", str(tmp_path / "a.ply"), str(tmp_path / "b.ply"), "--out", *outs,
                     "--frames", "a", "b", "--metrics", str(metrics)])
    assert code == 0
    from transplant.implicit.hrbf import HRBF

    f = HRBF.load(outs[1])
    assert abs(f.value(np.array([[0.0, 0.0, 1.0]]))[0]) < 0.01
    assert "n_points" in metrics.read_text()


def test_scan_without_normals_gets_estimated_ones(tmp_path):
    io.write_points(tmp_path / "a.xyz", _sphere_points())
    out = tmp_path / "a.npz"
    assert cli.main(["hrbf", "--scans", str(tmp_path / "a.xyz"), "--out", str(out)]) == 0
    from transplant.implicit.hrbf import HRBF

    f = HRBF.load(out)
    # estimated normals are oriented consistently: inside and outside differ in sign
    v = f.value(np.array([[0, 0, 0.8], [0, 0, 1.2]]))
    assert v[0] * v[1] < 0


@pytest.mark.parametrize(
    "content, message",
    [
        ("", "empty"),
        ("nan nan nan\nnan nan nan\n", "no finite point"),
        ("1 2\n", "expected"),
    ],
)
def test_bad_scan_stops_the_job_before_anything_is_written(tmp_path, caplog, content, message):
    io.write_points(tmp_path / "good.xyz", _sphere_points(), _sphere_points())
    bad = tmp_path / "frame_7.xyz"
    bad.write_text(content)
    outs = [str(tmp_path / "good.npz"), str(tmp_path / "bad.npz")]
    code, text = _run(["hrbf", "--scans", str(tmp_path / "good.xyz"), str(bad), "--out", *outs], caplog)
    assert code == 2
    assert "frame_7.xyz" in text and message in text
    assert not (tmp_path / "good.npz").exists() and not (tmp_path / "bad.npz").exists()


def test_unreadable_files_are_named(tmp_path, caplog):
    garbage = tmp_path / "scan.ply"
    garbage.write_bytes(b"\x00\x01garbage")
    code, text = _run(["hrbf", "--scans", str(garbage), "--out", str(tmp_path / "x.npz")], caplog)
    assert code == 2 and "scan.ply" in text
    corrupt = tmp_path / "fit.npz"
    corrupt.write_bytes(b"not an npz")
    tpl = tmp_path / "tpl.ply"
    import trimesh

    s = trimesh.creation.icosphere(subdivisions=1)
    io.write_mesh(tpl, s.vertices, s.faces)
    code, text = _run(["track", "--template", str(tpl), "--hrbf", str(corrupt), "--out", str(tmp_path / "t.ply")], caplog)
    assert code == 2 and "fit.npz" in text
    code, text = _run(["bind", "--registered", str(tmp_path / "missing.ply"), "--target", str(tpl), "--out", str(tmp_path / "b.npz")], caplog)
    assert code == 2 and "missing.ply" in text and "does not exist" in text


def test_argument_count_mismatch(tmp_path, caplog):
    io.write_points(tmp_path / "a.xyz", _sphere_points(), _sphere_points())
    code, text = _run(["hrbf", "--scans", str(tmp_path / "a.xyz"), "--out", "x.npz", "y.npz"], caplog)
    assert code == 2 and "one per frame" in text


def test_animation_frames_must_share_connectivity(tmp_path, caplog):
    import trimesh

    a = trimesh.creation.icosphere(subdivisions=1)
    b = trimesh.creation.icosphere(subdivisions=2)
    io.write_mesh(tmp_path / "f0.ply", a.vertices, a.faces)
    io.write_mesh(tmp_path / "f1.ply", b.vertices, b.faces)
    # the retarget job reads the animation's frames: one of other connectivity stops it
    code, text = _run(["retarget", "--reference", str(tmp_path / "f0.ply"), "--registered", str(tmp_path / "f0.ply"),
                       "--input", str(tmp_path / "f0.ply"), str(tmp_path / "f1.ply"),
                       "--out", str(tmp_path / "o0.ply"), str(tmp_path / "o1.ply")], caplog)
    assert code == 2 and "f1.ply" in text and "same connectivity" in text


def test_params_are_passed_to_the_stage(tmp_path, caplog):
    io.write_points(tmp_path / "a.xyz", _sphere_points(), _sphere_points())
    code, text = _run(["hrbf", "--scans", str(tmp_path / "a.xyz"), "--out", str(tmp_path / "a.npz"),
                       "--params", json.dumps({"no_such_option": 1})], caplog)
    assert code == 2 and "no_such_option" in text and "known settings" in text


def _register_inputs(tmp_path, shift):
    from transplant.demo.animation import make_demo
    from transplant.implicit.hrbf import HRBF
    from transplant.geometry.mesh import vertex_normals

    d = make_demo(seed=0, n_frames=1, source_vertices=1500, target_factor=3.0)
    Vt = d.target_rest + shift
    io.write_mesh(tmp_path / "src.ply", d.source_frames[0], d.source_faces)
    io.write_mesh(tmp_path / "tgt.ply", Vt, d.target_faces)
    HRBF.fit(Vt, vertex_normals(Vt, d.target_faces)).save(tmp_path / "tgt.npz")
    return d, Vt


@pytest.mark.slow
def test_register_uses_the_given_target_transform(tmp_path):
    """target_transform maps the target into the source's frame (here: undoes a shift)."""
    shift = np.array([5.0, -2.0, 1.0])
    d, Vt = _register_inputs(tmp_path, shift)
    T = np.eye(4)
    T[:3, 3] = -shift
    args = ["register", "--source", str(tmp_path / "src.ply"), "--target", str(tmp_path / "tgt.ply"),
            "--target-hrbf", str(tmp_path / "tgt.npz"), "--out", str(tmp_path / "reg.ply"),
            "--metrics", str(tmp_path / "reg.json"), "--params", json.dumps({"target_transform": T.tolist()})]
    assert cli.main(args) == 0
    reg = io.read_mesh(tmp_path / "reg.ply").V
    from transplant.geometry.mesh import bbox_diagonal

    # the registered reference lies on the (shifted) target, near the true
    # correspondence (measured 1.5% of the diagonal at this size, unshifted)
    err = np.linalg.norm(reg - (d.true_correspondence() + shift), axis=1).mean() / bbox_diagonal(Vt)
    assert err < 0.03


def test_register_takes_the_landmarks_of_its_params(tmp_path):
    """landmarks in --params reach the registration and come back with their residuals in the metrics."""
    d, Vt = _register_inputs(tmp_path, np.zeros(3))
    truth = d.true_correspondence()
    lms = [[0, truth[0].tolist()], [5, truth[5].tolist()]]
    args = ["register", "--source", str(tmp_path / "src.ply"), "--target", str(tmp_path / "tgt.ply"),
            "--target-hrbf", str(tmp_path / "tgt.npz"), "--out", str(tmp_path / "reg.ply"),
            "--metrics", str(tmp_path / "reg.json"), "--params", json.dumps({"landmarks": lms, "w_landmark": 500.0})]
    assert cli.main(args) == 0
    m = json.loads((tmp_path / "reg.json").read_text())
    assert [x["source_vertex"] for x in m["landmarks"]] == [0, 5]
    assert all(x["residual"] < 0.05 for x in m["landmarks"])


def test_register_writes_the_frame_the_retargeting_reads(tmp_path, caplog):
    """register --frame writes the pre-alignment (the state retarget --frame takes over); a file without it stops the retargeting."""
    _register_inputs(tmp_path, np.zeros(3))
    args = ["register", "--source", str(tmp_path / "src.ply"), "--target", str(tmp_path / "tgt.ply"),
            "--target-hrbf", str(tmp_path / "tgt.npz"), "--out", str(tmp_path / "reg.ply"), "--metrics", str(tmp_path / "reg.json"),
            "--frame", str(tmp_path / "frame.json"), "--params", json.dumps({"final_warp": False, "max_steps": 2})]
    assert cli.main(args) == 0
    frame = json.loads((tmp_path / "frame.json").read_text())
    assert frame == {"transform": json.loads((tmp_path / "reg.json").read_text())["prealign"]["transform"]}
    assert np.array_equal(cli._registration_frame(str(tmp_path / "frame.json")), np.asarray(frame["transform"]))
    (tmp_path / "bad.json").write_text(json.dumps({"prealign": frame}))
    code, text = _run(["retarget", "--reference", str(tmp_path / "src.ply"), "--registered", str(tmp_path / "reg.ply"),
                       "--frame", str(tmp_path / "bad.json"), "--input", str(tmp_path / "src.ply"), "--out", str(tmp_path / "o.ply")], caplog)
    assert code == 2 and "registration frame" in text and "bad.json" in text and "rerun the registration" in text


def test_register_rejects_a_singular_target_transform(tmp_path, caplog):
    _register_inputs(tmp_path, np.zeros(3))
    T = np.zeros((4, 4)).tolist()
    code, text = _run(["register", "--source", str(tmp_path / "src.ply"), "--target", str(tmp_path / "tgt.ply"),
                       "--target-hrbf", str(tmp_path / "tgt.npz"), "--out", str(tmp_path / "reg.ply"),
                       "--params", json.dumps({"target_transform": T})], caplog)
    assert code == 2 and "target_transform" in text and "invertible" in text
    assert not (tmp_path / "reg.ply").exists()


def test_threads_option_sets_the_kernel_threads_and_rejects_bad_counts(tmp_path, caplog):
    import numba

    io.write_points(tmp_path / "a.ply", _sphere_points(), _sphere_points())
    out = tmp_path / "a.npz"
    before = numba.get_num_threads()
    try:
        assert cli.main(["hrbf", "--scans", str(tmp_path / "a.ply"), "--out", str(out), "--threads", "1"]) == 0
        assert numba.get_num_threads() == 1 and out.exists()
    finally:
        numba.set_num_threads(before)
    top = numba.config.NUMBA_NUM_THREADS
    for bad in ("0", str(top + 1)):
        out2 = tmp_path / f"b{bad}.npz"
        code, text = _run(["hrbf", "--scans", str(tmp_path / "a.ply"), "--out", str(out2), "--threads", bad], caplog)
        assert code == 2 and "--threads must be between 1 and" in text and not out2.exists()


@pytest.mark.parametrize("umask, mode", [(0o022, 0o644), (0o002, 0o664), (0o077, 0o600)])
def test_results_get_the_mode_of_a_new_file(tmp_path, umask, mode):
    """The atomic writer's temporary file is created 0600; a result must get 0666 & ~umask."""
    import os
    import stat

    io.write_points(tmp_path / "a.xyz", _sphere_points(200), _sphere_points(200))
    old = os.umask(umask)
    try:
        assert cli.main(["hrbf", "--scans", str(tmp_path / "a.xyz"), "--out", str(tmp_path / "fit" / "a.npz"),
                         "--metrics", str(tmp_path / "m.csv")]) == 0
    finally:
        os.umask(old)
    for f in (tmp_path / "fit" / "a.npz", tmp_path / "m.csv"):
        assert stat.S_IMODE(f.stat().st_mode) == mode, f


def test_retarget_rejects_an_animation_frame_with_other_connectivity(tmp_path, caplog):
    """An `animation:` dataset's frames go straight to retargeting, which checks each one."""
    import trimesh

    a = trimesh.creation.icosphere(subdivisions=1)
    b = trimesh.creation.icosphere(subdivisions=2)
    io.write_mesh(tmp_path / "f0.ply", a.vertices, a.faces)
    io.write_mesh(tmp_path / "f1.ply", b.vertices, b.faces)
    code, text = _run(["retarget", "--reference", str(tmp_path / "f0.ply"), "--registered", str(tmp_path / "f0.ply"),
                       "--input", str(tmp_path / "f1.ply"), "--out", str(tmp_path / "o1.ply")], caplog)
    assert code == 2 and "f1.ply" in text and "same connectivity" in text
    assert not (tmp_path / "o1.ply").exists()


def test_retarget_logs_a_progress_line_per_frame(tmp_path, caplog):
    import trimesh

    a = trimesh.creation.icosphere(subdivisions=1)
    io.write_mesh(tmp_path / "f0.ply", a.vertices, a.faces)
    io.write_mesh(tmp_path / "f1.ply", a.vertices * 1.1, a.faces)
    with caplog.at_level("INFO"):
        code = cli.main(["retarget", "--reference", str(tmp_path / "f0.ply"), "--registered", str(tmp_path / "f0.ply"),
                         "--input", str(tmp_path / "f0.ply"), str(tmp_path / "f1.ply"), "--frames", "a", "b",
                         "--out", str(tmp_path / "o0.ply"), str(tmp_path / "o1.ply")])
    text = caplog.text
    assert code == 0, text
    assert re.search(r"retarget a \(1/2\): \d+\.\d\d s, elapsed .* s, ETA .* s", text)
    assert re.search(r"retarget b \(2/2\): .*ETA 0\.0 s", text)


def test_report_figures_rejects_a_bad_spec(tmp_path, caplog):
    out = ["--figures", str(tmp_path / "f"), "--viewer", str(tmp_path / "v"), "--gallery", str(tmp_path / "g.html")]
    code, text = _run(["report-figures", "--spec", "{not json", *out], caplog)
    assert code == 2 and "--spec is not JSON" in text
    code, text = _run(["report-figures", "--spec", '{"frames": ["0"]}', *out], caplog)
    assert code == 2 and "--spec has no 'source', 'targets'" in text


def test_self_contained_page_inlines_scripts_and_images(tmp_path):
    import base64

    (tmp_path / "v").mkdir()
    (tmp_path / "v" / "a.js").write_text("var s = '</script>';")
    png = b"\x89PNG fake"
    (tmp_path / "v" / "p.png").write_bytes(png)
    (tmp_path / "v" / "index.html").write_text("<script src=\"a.js\"></script><img src='p.png' alt='p'><a href='x.html'>x</a>")
    out = report.self_contained(tmp_path / "v" / "index.html", tmp_path / "one.html").read_text()
    assert "<script>var s = '<\\/script>';</script>" in out
    assert "<img src='data:image/png;base64," + base64.b64encode(png).decode() + "'" in out
    assert "<a href='x.html'>" in out
    (tmp_path / "v" / "a.js").unlink()
    with pytest.raises(ValueError, match=r"loads a.js, which is not beside it"):
        report.self_contained(tmp_path / "v" / "index.html", tmp_path / "one.html")


def test_report_rejects_bad_columns(tmp_path, caplog):
    base = ["report", "--dataset", "d", "--out-dir", str(tmp_path)]
    code, text = _run([*base, "--columns", "[1"], caplog)
    assert code == 2 and "--columns is not JSON" in text
    code, text = _run([*base, "--columns", '{"a": {"benchmarks": []}}'], caplog)
    assert code == 2 and "--columns must map every target name to an object with at least 'mesh'" in text
    assert not (tmp_path / "table1.md").exists()


def test_report_figures_without_glb_writes_the_rest_and_says_why(tmp_path, caplog):
    import trimesh

    from transplant.report.gallery import gallery_images

    m = trimesh.creation.icosphere(subdivisions=1)
    src, tgt = {}, {}
    for i, f in enumerate(("0", "1")):
        io.write_mesh(tmp_path / "src" / f"{f}.ply", m.vertices * (1 + 0.1 * i), m.faces)
        io.write_mesh(tmp_path / "tgt" / f"{f}.ply", m.vertices * (2 + 0.1 * i), m.faces)
        src[f], tgt[f] = str(tmp_path / "src" / f"{f}.ply"), str(tmp_path / "tgt" / f"{f}.ply")
    (tmp_path / "metrics" / "transplant").mkdir(parents=True)
    (tmp_path / "metrics" / "transplant" / "0-1.csv").write_text("frame,iterations,seconds\n0,2,0.1\n1,3,0.2\n")
    spec = {"dataset": "d", "frames": ["0", "1"], "source": src, "template": src["0"],
            "targets": {"t": {"frames": tgt, "truth": tgt, "metrics": str(tmp_path / "metrics"), "glb": None}}}
    rep = tmp_path / "report"
    with caplog.at_level("INFO"):
        code = cli.main(["report-figures", "--spec", json.dumps(spec), "--figures", str(rep / "figures"), "--viewer", str(rep / "viewer"),
                         "--gallery", str(rep / "index.html"), "--gallery-page", str(rep / "pictures.html")])
    assert code == 0, caplog.text
    assert "no viewer page: the export formats do not include glb" in caplog.text
    assert "export.formats" in (rep / "viewer" / "index.html").read_text()
    names = sorted(p.name for p in gallery_images(rep / "index.html"))
    assert names == ["seconds.png", "strip-source.png", "strip-t.png"]
    assert "data:image/png;base64," in (rep / "pictures.html").read_text()


def test_chunked_tracking_starts_each_chunk_from_the_prediction(tmp_path):
    """Frames 0-5 tracked in one call and in two chunks (``--init`` / ``--before``) give the same meshes.

    The second chunk's first frame is predicted from the last two frames of
    the first, as in the single call; without ``--before`` it is not.
    """
    import pandas as pd

    from transplant.demo.animation import make_demo
    from transplant.implicit.hrbf import HRBF
    from transplant.demo.scanner import default_cameras, scan

    d = make_demo(seed=0, n_frames=6, source_vertices=600, duration=10)
    X, F = d.source_frames, d.source_faces
    cams = default_cameras(X.reshape(-1, 3), n=2)
    rng = np.random.default_rng(7)
    hrbf = []
    for k in range(len(X)):
        s = scan(X[k], F, cams, noise=0.001, rng=rng, normals=True, resolution=(128, 96))
        hrbf.append(str(tmp_path / f"{k}.npz"))
        HRBF.fit(s.points, s.normals).save(hrbf[-1])
    tpl = tmp_path / "template.ply"
    io.write_mesh(tpl, X[0], F)

    def track(frames, out, *extra):
        outs = [str(tmp_path / out / f"{k}.ply") for k in frames]
        metrics = tmp_path / f"{out}.csv"
        argv = ["track", "--template", str(tpl), "--hrbf", *[hrbf[k] for k in frames], "--out", *outs, "--metrics", str(metrics),
                "--state", str(tmp_path / out / "state.json"), *extra]
        assert cli.main(argv) == 0
        return np.array([io.read_mesh(o).V for o in outs]), pd.read_csv(metrics)

    whole, m_whole = track(range(6), "whole")
    first, _ = track(range(3), "a")
    a = str(tmp_path / "a")
    second, m_second = track(range(3, 6), "b", "--init", f"{a}/2.ply", "--before", f"{a}/1.ply", "--resume", f"{a}/state.json")
    assert bool(m_whole["predicted"].iloc[3]) and bool(m_second["predicted"].iloc[0])
    diag = np.linalg.norm(X[0].max(axis=0) - X[0].min(axis=0))
    assert np.abs(np.concatenate([first, second]) - whole).max() < 1e-9 * diag
    np.testing.assert_allclose(m_second["energy"], m_whole["energy"].iloc[3:], rtol=1e-9)
    # the check's baseline went on too: the same ratios as in the single call
    np.testing.assert_allclose(m_second["residual_ratio"], m_whole["residual_ratio"].iloc[3:], rtol=1e-9)
    assert m_whole["check_ok"].all()
    _, m_plain = track(range(3, 6), "c", "--init", f"{a}/2.ply")
    assert not bool(m_plain["predicted"].iloc[0])


def _sphere_track_inputs(tmp_path):
    """A 42-vertex sphere template and an HRBF of its vertices: the smallest inputs of ``transplant track``."""
    import trimesh

    from transplant.implicit.hrbf import HRBF

    s = trimesh.creation.icosphere(subdivisions=1)
    tpl = tmp_path / "tpl.ply"
    io.write_mesh(tpl, s.vertices, s.faces)
    fit = tmp_path / "f.npz"
    HRBF.fit(np.asarray(s.vertices), np.asarray(s.vertex_normals)).save(fit)
    return ["track", "--template", str(tpl), "--hrbf", str(fit), "--out", str(tmp_path / "t.ply")], tpl


def test_resume_errors_name_the_state_file(tmp_path, caplog):
    base, tpl = _sphere_track_inputs(tmp_path)
    old = tmp_path / "old.json"
    old.write_text('{"energy": 1.0}')
    bad = tmp_path / "bad.json"
    bad.write_text('{"energy": "x", "holes": 0.1, "baseline": []}')
    garbage = tmp_path / "garbage.json"
    garbage.write_text("frame,energy\n")
    for extra, words in (
        (["--resume", str(old)], ["--resume", "--init"]),
        (["--init", str(tpl), "--resume", str(tmp_path / "missing.json")], ["missing.json", "cannot be read", "rerun"]),
        (["--init", str(tpl), "--resume", str(old)], ["old.json", "'holes'", "rerun"]),
        (["--init", str(tpl), "--resume", str(bad)], ["bad.json", "rerun"]),
        (["--init", str(tpl), "--resume", str(garbage)], ["garbage.json", "not the state", "rerun"]),
    ):
        code, text = _run(base + extra, caplog)
        assert code == 2 and all(w in text for w in words), text
        assert not (tmp_path / "t.ply").exists()


def test_before_needs_init(tmp_path, caplog):
    import trimesh

    base, tpl = _sphere_track_inputs(tmp_path)
    code, text = _run(base + ["--before", str(tpl)], caplog)
    assert code == 2 and "--before" in text and "--init" in text
    other = trimesh.creation.icosphere(subdivisions=2)
    io.write_mesh(tmp_path / "other.ply", other.vertices, other.faces)
    code, text = _run(base + ["--init", str(tpl), "--before", str(tmp_path / "other.ply")], caplog)
    assert code == 2 and "other.ply" in text and "connectivity" in text


def test_threads_requested_before_numba_is_loaded_are_applied_when_it_is(monkeypatch):
    """A job that never loads numba (retarget) does not import it for --threads: the count is
    recorded and set when transplant._util._numba loads numba; bad counts are still rejected, and
    nothing goes into the environment of processes started later."""
    import os
    import sys

    from transplant._util import _threads

    monkeypatch.delitem(sys.modules, "numba", raising=False)
    monkeypatch.setattr(_threads, "requested", None)
    monkeypatch.setenv("NUMBA_NUM_THREADS", "")  # unset for numba; restored afterwards
    top = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    for bad in (0, top + 1):
        with pytest.raises(ValueError, match=rf"--threads must be between 1 and {top} "):
            cli._set_threads(bad)
    cli._set_threads(1)
    assert _threads.requested == 1 and "numba" not in sys.modules and os.environ["NUMBA_NUM_THREADS"] == ""

    class FakeNumba:
        calls = []

        def set_num_threads(self, n):
            self.calls.append(n)

    fake = FakeNumba()
    _threads.apply(fake)
    assert fake.calls == [1] and _threads.requested is None
    _threads.apply(fake)  # nothing recorded: nothing set
    assert fake.calls == [1]
    monkeypatch.setenv("NUMBA_NUM_THREADS", "1")  # the environment's limit is numba's
    with pytest.raises(ValueError, match=r"--threads must be between 1 and 1 "):
        cli._set_threads(2)


def test_threads_requested_before_numba_reach_the_kernels():
    import subprocess
    import sys

    code = "from transplant.cli import commands as cli\ncli._set_threads(1)\nimport transplant.deform.arap, numba\nprint(numba.get_num_threads())"
    assert subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip() == "1"


def test_retarget_job_loads_only_what_it_uses(tmp_path):
    """Start-up of a retarget job: it reads and writes the package's own PLYs with numpy, so the
    libraries it does not need stay unloaded (each costs a sizeable part of a job's start-up)."""
    import subprocess
    import sys
    import textwrap

    import trimesh

    a = trimesh.creation.icosphere(subdivisions=2)
    io.write_mesh(tmp_path / "f0.ply", a.vertices, a.faces)
    io.write_mesh(tmp_path / "f1.ply", a.vertices * 1.1, a.faces)
    argv = ["retarget", "--reference", str(tmp_path / "f0.ply"), "--registered", str(tmp_path / "f0.ply"),
            "--input", str(tmp_path / "f0.ply"), str(tmp_path / "f1.ply"), "--frames", "a", "b",
            "--out", str(tmp_path / "o0.ply"), str(tmp_path / "o1.ply"), "--metrics", str(tmp_path / "m.csv"),
            "--params", "{}", "--threads", "1"]
    code = textwrap.dedent(f"""
        import sys
        from transplant.cli import commands as cli
        assert cli.main({argv!r}) == 0
        print(sorted(m for m in ("numba", "trimesh", "pandas", "scipy.sparse.csgraph", "scipy.spatial", "jsonschema") if m in sys.modules))
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]", out
    np.testing.assert_allclose(io.read_mesh(tmp_path / "o1.ply").V, a.vertices * 1.1, atol=1e-9)
    assert (tmp_path / "m.csv").read_text().splitlines()[0] == "frame,seconds"


def _transplant_inputs(tmp_path):
    import trimesh

    reg = trimesh.creation.icosphere(subdivisions=2)
    tgt = trimesh.creation.icosphere(subdivisions=3)
    io.write_mesh(tmp_path / "reg.ply", reg.vertices, reg.faces)
    io.write_mesh(tmp_path / "frame.ply", reg.vertices * [1.2, 1.0, 0.9] + 0.1, reg.faces)
    assert cli.main(["bind", "--registered", str(tmp_path / "reg.ply"), "--target", str(tmp_path / "reg.ply"), "--out", str(tmp_path / "b0.npz")]) == 0
    return tgt


def test_transplant_gives_the_same_frames_for_an_own_ply_target_and_another_file(tmp_path):
    """The target in the package's PLY layout (numpy path) and as OBJ (trimesh path) transplant alike."""
    tgt = _transplant_inputs(tmp_path)
    V = np.asarray(tgt.vertices) * 1.01
    io.write_mesh(tmp_path / "target.ply", V, tgt.faces)
    io.write_mesh(tmp_path / "target.obj", V, tgt.faces)  # 17 digits: the same doubles
    assert io.read_ply_mesh(tmp_path / "target.ply") is not None
    assert cli.main(["bind", "--registered", str(tmp_path / "reg.ply"), "--target", str(tmp_path / "target.ply"),
                     "--out", str(tmp_path / "b.npz")]) == 0
    outs = {}
    for ext in ("ply", "obj"):
        out = tmp_path / f"out_{ext}.ply"
        assert cli.main(["transplant", "--target", str(tmp_path / f"target.{ext}"), "--binding", str(tmp_path / "b.npz"),
                         "--registered", str(tmp_path / "reg.ply"), "--input", str(tmp_path / "frame.ply"),
                         "--out", str(out), "--params", "{}"]) == 0
        outs[ext] = io.read_mesh(out)
    np.testing.assert_allclose(outs["ply"].V, outs["obj"].V, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(outs["ply"].F, outs["obj"].F)
    assert np.abs(outs["ply"].V - V).max() > 0.05  # it moved


def test_values_that_look_like_options_are_values_in_the_name_equals_form():
    args = cli.build_parser().parse_args([
        "hrbf", "--scans=-scans/a.ply", "--scans=--target=evil.ply", "--out=a.npz", "--out=b.npz",
        "--frames=-rf", "--frames=--target=evil.ply", "--metrics=m.csv",
    ])
    assert args.scans == ["-scans/a.ply", "--target=evil.ply"] and args.frames == ["-rf", "--target=evil.ply"]
    assert args.out == ["a.npz", "b.npz"] and args.mesh is None
    # the list options still take several values after one flag, as typed by hand
    assert cli.build_parser().parse_args(["hrbf", "--scans", "a.ply", "b.ply", "--out", "a.npz", "b.npz"]).scans == ["a.ply", "b.ply"]


def test_a_full_disk_ends_the_stage_with_one_line(tmp_path):
    import shlex
    import shutil
    import subprocess
    import sys

    if not shutil.which("unshare") or subprocess.run(["unshare", "-rm", "true"], capture_output=True).returncode != 0:
        pytest.skip("needs unshare -rm (user and mount namespaces) to mount a small tmpfs")
    import trimesh

    s = trimesh.creation.icosphere(4)
    V, F = np.asarray(s.vertices), np.asarray(s.faces)
    io.write_mesh(tmp_path / "a.ply", V, F)
    full = tmp_path / "full"
    full.mkdir()
    cmd = [sys.executable, "-m", "transplant.cli", "template", f"--scan={tmp_path / 'a.ply'}",
           f"--given={tmp_path / 'a.ply'}", f"--out={full / 'a.ply'}"]
    script = f"mount -t tmpfs -o size=16k tmpfs {full} && {shlex.join(cmd)}"
    proc = subprocess.run(["unshare", "-rm", "sh", "-c", script], capture_output=True, text=True)
    assert proc.returncode == 4, proc.stderr
    assert f"transplant template: cannot write {full / 'a.ply'}: no space left on the device; free space" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_a_reflecting_transform_needs_the_mirror_option(tmp_path, caplog):
    M = np.diag([-1.0, 1, 1, 1]).tolist()
    code, text = _run(["register", "--source=s.ply", "--target=t.ply", "--target-hrbf=t.npz", f"--out={tmp_path / 'r.ply'}",
                       "--params=" + json.dumps({"target_transform": M})], caplog)
    assert code == 2 and "target_transform reflects" in text and "--mirror" in text


def test_a_mirrored_target_keeps_outward_normals(tmp_path):
    import trimesh

    s = trimesh.creation.icosphere(2)
    V, F = np.asarray(s.vertices), np.asarray(s.faces)
    V = V + [2.0, 0, 0]
    io.write_mesh(tmp_path / "t.ply", V, F)
    m = cli._target(str(tmp_path / "t.ply"), mirror=True)

    def volume(V, F):
        return np.einsum("ij,ij->i", V[F[:, 0]], np.cross(V[F[:, 1]], V[F[:, 2]])).sum() / 6

    assert np.allclose(m.V, V * [-1, 1, 1]) and volume(m.V, m.F) > 0 and np.isclose(volume(m.V, m.F), volume(V, F))


def test_check_config_names_the_line_of_a_yaml_error(tmp_path, caplog):
    (tmp_path / "my.yaml").write_text("datasets:\n  d:\n    scans: 'x/{frame}.ply'\n   target: t.ply\n")
    code, text = _run(["check-config", str(tmp_path / "my.yaml")], caplog)
    assert code == 2 and "my.yaml is not valid YAML at line 4, column 4" in text
    (tmp_path / "ok.yaml").write_text("datasets:\n  d:\n    demo: {n_frames: 12}\n    reference_frame: 010\n")
    code, text = _run(["check-config", str(tmp_path / "ok.yaml")], caplog)
    assert code == 0
