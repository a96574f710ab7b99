"""transplant.run and `transplant run`: the config written, the workflow run with a progress bar, the result paths,
and every error path (bad pattern, missing target, unknown option, a failed job's log)."""

import importlib
import io
import json
import runpy
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

trun = importlib.import_module("transplant.cli.run")  # the module (transplant.run, the package's name, is the function)

REPO = Path(__file__).resolve().parents[1]


def _target(path):
    from transplant.io.meshio import write_mesh

    write_mesh(path, np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]]), np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]]))
    return path


def test_a_folder_of_frames_gives_its_pattern_and_a_bad_one_is_refused(tmp_path):
    (tmp_path / "s").mkdir()
    for f in ("scan_1.ply", "scan_2.ply", "scan_10.ply", "notes.md"):
        (tmp_path / "s" / f).write_text("x")
    assert trun.scans_pattern(tmp_path / "s") == str(tmp_path / "s" / "scan_{frame}.ply")
    assert trun.scans_pattern("a/{frame}.obj") == "a/{frame}.obj"
    with pytest.raises(ValueError, match=r"scans 'nowhere/scan.ply' is neither a path pattern with \{frame\} .* nor a folder"):
        trun.scans_pattern("nowhere/scan.ply")
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match=r"scans folder .*empty holds no scan or mesh files"):
        trun.scans_pattern(tmp_path / "empty")


def test_the_config_holds_one_dataset_with_absolute_paths_and_the_merged_settings(tmp_path):
    target = _target(tmp_path / "head.ply")
    (tmp_path / "T.yaml").write_text("[[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0.5], [0, 0, 0, 1]]\n")
    (tmp_path / "more.yaml").write_text("track: {alpha: 2.0}\ndatasets: {capture: {stride: 2}}\n")
    path = trun.write_config("scans/{frame}.ply", target, tmp_path / "out", target_transform=tmp_path / "T.yaml", unit="mm",
                             config=tmp_path / "more.yaml")
    cfg = json.loads(path.read_text())
    entry = cfg["datasets"]["capture"]
    assert entry["scans"] == str(Path("scans/{frame}.ply").resolve()) and entry["target"] == str(target)
    assert entry["target_transform"][2][3] == 0.5 and entry["unit"] == "mm" and entry["stride"] == 2
    assert cfg["track"] == {"alpha": 2.0}
    animation = json.loads(trun.write_config("a/{frame}.obj", target, tmp_path / "o2", animation=True).read_text())
    assert "animation" in animation["datasets"]["capture"]
    depth = json.loads(trun.write_config("d/{camera}/{frame}.png", target, tmp_path / "o3", cameras="cams.json").read_text())
    assert depth["datasets"]["capture"]["depth"]["cameras"] == str(Path("cams.json").resolve())


def test_bad_options_are_refused_before_anything_runs(tmp_path):
    target = _target(tmp_path / "t.ply")
    with pytest.raises(ValueError, match=r"target .*missing\.obj does not exist or is not a file"):
        trun.run("s/{frame}.ply", tmp_path / "missing.obj", tmp_path / "out")
    with pytest.raises(ValueError, match=r"unknown option\(s\) strid; known options: .*stride"):
        trun.run("s/{frame}.ply", target, tmp_path / "out", strid=2)
    with pytest.raises(ValueError, match=r"target_transform file .*nope\.yaml does not exist"):
        trun.run("s/{frame}.ply", target, tmp_path / "out", target_transform=tmp_path / "nope.yaml")
    (tmp_path / "c.yaml").write_text("datasets: {other: {}}\n")
    with pytest.raises(ValueError, match=r"its datasets: may hold only the dataset 'capture'"):
        trun.run("s/{frame}.ply", target, tmp_path / "out", config=tmp_path / "c.yaml")
    assert not (tmp_path / "out" / "results").exists()


def test_a_start_up_error_is_the_workflows_message(tmp_path):
    target = _target(tmp_path / "t.ply")
    with pytest.raises(trun.RunError, match=r"stopped before any job:(.|\n)*matched no files") as err:
        trun.run(str(tmp_path / "none_{frame}.ply"), target, tmp_path / "out", progress=False)
    assert err.value.log is None


def test_a_failed_job_is_reported_with_its_log(tmp_path):
    """A scan whose header promises more points than its body holds passes the start-up check and fails its job."""
    target = _target(tmp_path / "t.ply")
    (tmp_path / "s").mkdir()
    for f in ("1", "2"):
        (tmp_path / "s" / f"{f}.ply").write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 1000\nproperty float x\n"
                                                  b"property float y\nproperty float z\nend_header\n" + b"\0" * 100)
    out = io.StringIO()
    with pytest.raises(trun.RunError, match=r"job (hrbf|template) failed; see its log .*logs/capture/(hrbf|template)/") as err:
        trun.run(tmp_path / "s", target, tmp_path / "out", progress=out)
    assert err.value.log.is_file() and "error" in err.value.log.read_text().lower()
    assert "jobs" in out.getvalue()  # plain progress lines (not a terminal)


def test_the_monitor_reads_snakemakes_progress_and_the_jobs_frame_lines(tmp_path):
    (tmp_path / "logs").mkdir()
    (tmp_path / "logs" / "h.log").write_text("2026-01-01 INFO transplant: hrbf 004 (5/10): 0.50 s, elapsed 2.5 s, ETA 2.5 s\n")
    m = trun._Monitor(tmp_path)
    for line in ["rule hrbf:", "    jobid: 3", "    log: logs/h.log", "    wildcards: dataset=d, chunk=000-009", "2 of 9 steps (22%) done"]:
        m.feed(line)
    assert m.status() == "[#####...................] 2/9 jobs | hrbf 004 (5/10, ETA 2 s)"
    for line in ["Finished jobid: 3 (Rule: hrbf)", "Error in rule track:", "    jobid: 4", "    log: logs/t.log (check log file(s) for error details)"]:
        m.feed(line)
    assert m.running == {} and m.failed["log"] == "logs/t.log"


def test_the_command_line_errors_name_the_problem(tmp_path):
    target = _target(tmp_path / "t.ply")

    def cli(*args):
        return subprocess.run([sys.executable, "-m", "transplant.cli", "run", *map(str, args)], capture_output=True, text=True,
                              cwd=tmp_path)

    proc = cli("scans.ply", target)
    assert proc.returncode == 2 and "scans 'scans.ply' is neither a path pattern with {frame}" in proc.stderr
    proc = cli("s/{frame}.ply", tmp_path / "no.ply")
    assert proc.returncode == 2 and "no.ply does not exist" in proc.stderr
    proc = cli("s/{frame}.ply", target, "--strid", "2")
    assert proc.returncode == 2 and "unrecognized arguments: --strid" in proc.stderr
    assert "transplant run" in cli("--help").stdout


@pytest.mark.slow
def test_the_example_script_runs_the_demo_end_to_end(tmp_path):
    """examples/run_demo.py: three frames of the demo's scans onto its target (about 60-150 s on 2 loaded cores)."""
    ns = runpy.run_path(str(REPO / "examples" / "run_demo.py"))
    result = ns["main"](str(tmp_path / "demo"))
    assert set(result.exports) == {"source", "target"}
    assert (result.exports["target"] / "animation.pc2").stat().st_size > 0
    assert [p.stem for p in result.frames["target"]] == ["000", "001", "002"]
    assert result.table1.is_file() and result.report.is_file()
