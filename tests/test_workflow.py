"""The Snakemake workflow: DAG construction and end-to-end runs in a
temporary working directory (as a user runs it on their own data)."""

import json
import os
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]
SNAKEMAKE = Path(sys.executable).parent / "snakemake"


def _snakemake(workdir, *args, check=True, env_extra=None):
    env = dict(os.environ, **(env_extra or {}))
    # without the environment's bin/ on PATH, as `.venv/bin/snakemake` is run without activation:
    # the jobs must find the package through the workflow's interpreter
    venv_bin = str(Path(sys.executable).parent)
    env["PATH"] = os.pathsep.join(p for p in env.get("PATH", "").split(os.pathsep) if p and p != venv_bin) or "/usr/bin:/bin"
    proc = subprocess.run(
        [str(SNAKEMAKE), "-s", str(REPO / "Snakefile"), "--cores", "2", *args],
        cwd=workdir, env=env, capture_output=True, text=True,
    )
    if check and proc.returncode != 0:
        raise AssertionError(f"snakemake failed ({proc.returncode}):\n{proc.stdout[-4000:]}\n{proc.stderr[-6000:]}")
    return proc


def _ply_header(path, n=1):
    """A PLY file with ``n`` points: enough for the start-up checks of a dry run."""
    body = "".join("0 0 0\n" for _ in range(n))
    Path(path).write_text(f"ply\nformat ascii 1.0\nelement vertex {n}\nproperty float x\nproperty float y\nproperty float z\nend_header\n{body}")


def _target_ply(path):
    """A small valid target mesh (a tetrahedron): the start-up checks read targets whole."""
    from transplant.io.meshio import write_mesh

    write_mesh(path, np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]]), np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]]))


def _job_counts(stdout):
    """Rule -> job count from the `Job stats` table of a (dry) run."""
    counts = {}
    for line in stdout.split("Job stats:")[-1].splitlines():
        parts = line.split()
        if len(parts) == 2 and parts[1].isdigit():
            counts[parts[0]] = int(parts[1])
    return counts


def test_default_config_dag_builds_one_rule_per_stage(tmp_path):
    proc = _snakemake(tmp_path, "-n", "--quiet", "rules")
    counts = _job_counts(proc.stdout)
    # the reconstruction once, registration to evaluation once per target (target and dense)
    assert counts == {"demo_data": 1, "hrbf": 4, "hrbf_target": 2, "template": 1, "track": 4, "register": 2,
                      "bind": 2, "transfer_setup": 2, "retarget": 2, "transplant": 4, "evaluate": 2, "export": 3, "report": 1,
                      "report_figures": 1, "all": 1, "total": 32}
    rules = _snakemake(tmp_path, "--list-rules").stdout.split()
    for stage in ("demo_data", "hrbf", "hrbf_target", "template", "track", "register", "retarget", "bind", "transfer_setup", "transplant", "evaluate", "export", "report", "report_figures"):
        assert stage in rules
    assert not any(r.startswith(("hrbf_demo", "track_demo")) for r in rules)


def test_thousand_frame_chain_builds_without_recursion_error(tmp_path):
    scans = tmp_path / "scans"
    scans.mkdir()
    for i in range(1200):
        _ply_header(scans / f"s{i}.ply")
    _target_ply(tmp_path / "target.ply")
    cfg = {"datasets": {"long": {"scans": "scans/s{frame}.ply", "target": "target.ply"}}, "track": {"frames_per_job": 2}}
    (tmp_path / "my.yaml").write_text(yaml.safe_dump(cfg))
    # the last chunk of the chain needs every chunk before it: the chain is capped at 200 jobs of 6 frames
    proc = _snakemake(tmp_path, "results/long/track/1194-1199", "--configfile", "my.yaml", "-n", "--quiet", "rules")
    counts = _job_counts(proc.stdout)
    assert counts["track"] == 200 and counts["hrbf"] == 4 and "transplant" not in counts  # hrbf: auto, 300 a job
    assert "demo" not in proc.stdout  # the config file replaced the default datasets


def test_user_config_goes_over_the_defaults_with_yaml_1_2_scalars(tmp_path):
    """Snakemake's `configfile:` gives the defaults; the user's file is read as YAML 1.2 (010 stays the frame name, not
    the octal 8 of YAML 1.1), its stage sections go over the defaults key by key and its datasets replace the demo."""
    (tmp_path / "scans").mkdir()
    for name in ("009", "010", "011"):
        _ply_header(tmp_path / "scans" / f"{name}.ply")
    _target_ply(tmp_path / "target.ply")
    (tmp_path / "my.yaml").write_text(
        "datasets:\n  d: {scans: 'scans/{frame}.ply', target: target.ply, reference_frame: 010}\ntrack: {frames_per_job: 1}\n"
    )
    proc = _snakemake(tmp_path, "stage_register", "--configfile", "my.yaml", "-n", "-p")
    assert "--source=results/d/track/010/010.ply" in proc.stdout  # the reference frame, tracked in a chunk of one frame
    assert "demo" not in proc.stdout and '"alpha": 1.0' in proc.stdout.replace("\\", "")  # the track section's other defaults


@pytest.mark.parametrize(
    "cfg, message",
    [
        # (the other config errors are tested in test_config.py, without Snakemake)
        ({"datasets": {"d": {"scans": "nowhere/{frame}.ply", "target": "t.ply"}}}, "matched no files"),
        # checked when the workflow starts, not at the job that reads them
        ({"datasets": {"d": {"scans": "scans/{frame}.ply", "target": "target.fbx"}}}, "unsupported mesh format '.fbx'"),
        ({"datasets": {"d": {"scans": "scans/{frame}.ply", "target": "target.ply",
                             "target_transform": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 0, 0], [0, 0, 0, 1]]}}}, "is singular"),
        # every target is checked, with its key
        ({"datasets": {"d": {"scans": "scans/{frame}.ply", "targets": {"a": {"mesh": "target.ply"}, "b": {"mesh": "target.fbx"}}}}},
         "datasets.d.targets.b.mesh target.fbx: unsupported mesh format '.fbx'"),
        ({"datasets": {"d": {"scans": "scans/{frame}.ply", "targets": {"export": {"mesh": "target.ply"}}}}},
         "target name 'export' is taken by the dataset's own results folders"),
    ],
)
def test_bad_config_is_reported_by_snakemake(tmp_path, cfg, message):
    (tmp_path / "scans").mkdir()
    _ply_header(tmp_path / "scans" / "001.ply")
    _target_ply(tmp_path / "target.ply")
    (tmp_path / "target.fbx").write_text("Kaydara FBX Binary\n")
    (tmp_path / "bad.yaml").write_text(yaml.safe_dump(cfg))
    proc = _snakemake(tmp_path, "--configfile", "bad.yaml", "-n", check=False)
    assert proc.returncode != 0
    assert message in proc.stdout + proc.stderr


@pytest.mark.slow
def test_user_data_run_from_another_directory(tmp_path):
    """Scans and a target generated by the demo command, run as a user's own data set."""
    from transplant.cli import commands as cli

    data = tmp_path / "data"
    assert cli.main(["demo-data", "--out", str(data), "--params",
                     '{"seed": 3, "n_frames": 4, "source_vertices": 800, "target_factor": 2.0, "cameras": 2, "noise": 0.001}']) == 0
    for f in sorted((data / "scans").glob("*.ply")):
        f.rename(data / "scans" / f"scan_{int(f.stem)}.ply")
    work = tmp_path / "work"
    work.mkdir()
    cfg = {
        "datasets": {"mine": {"scans": str(data / "scans" / "scan_{frame}.ply"), "target": str(data / "target.ply"), "reference_frame": "1"}},
        "template": {"target_vertices": 800},
        "hrbf": {"frames_per_job": 3},
        "track": {"frames_per_job": 2},
    }
    (work / "my.yaml").write_text(yaml.safe_dump(cfg))
    _snakemake(work, "--configfile", "my.yaml")
    for f, hrbf_chunk, track_chunk in (("0", "0-2", "0-1"), ("1", "0-2", "0-1"), ("2", "0-2", "2-3"), ("3", "3", "2-3")):
        assert (work / "results" / "mine" / "hrbf" / hrbf_chunk / f"{f}.npz").exists()
        assert (work / "results" / "mine" / "track" / track_chunk / f"{f}.ply").exists()
        assert (work / "results" / "mine" / "target" / "transplant" / "0-3" / f"{f}.ply").exists()
    assert (work / "logs" / "mine" / "track" / "0-1.log").exists()
    assert (work / "benchmarks" / "mine" / "track" / "2-3.tsv").exists()
    table = (work / "results" / "mine" / "report" / "table1.md").read_text()
    assert "| # frames | 4 |" in table
    assert "not built" not in table
    # a second run has nothing to do: every artifact is cached
    proc = _snakemake(work, "--configfile", "my.yaml", "-n")
    assert "Nothing to be done" in proc.stdout + proc.stderr
    # the HTML report holds Table 1
    proc = _snakemake(work, "--configfile", "my.yaml", "--report", "report.html")
    assert "table1.md" in proc.stdout + proc.stderr
    assert (work / "report.html").stat().st_size > 10_000
    # the caption is rendered with the job's wildcards
    assert "timings of dataset mine in the layout of Table 1" in (work / "report.html").read_text(errors="ignore")


@pytest.mark.slow
def test_animation_dataset_skips_reconstruction(tmp_path, shared_data):
    """The cactus poses (Botsch & Sorkine 2008, provided by O. Sorkine-Hornung) as a given animation."""
    work = tmp_path
    frames = work / "anim"
    frames.mkdir()
    for i in range(4):
        shutil.copy(shared_data / "cactus" / f"cactus{i}.ply", frames / f"cactus{i}.ply")
    from transplant.io import meshio as io

    m = io.read_mesh(shared_data / "cactus" / "cactus0.ply")
    io.write_mesh(work / "target.ply", m.V * 2.0 + [0.5, 0, 0], m.F)
    cfg = {"datasets": {"cactus": {"animation": "anim/cactus{frame}.ply", "target": "target.ply"}}}
    (work / "my.yaml").write_text(yaml.safe_dump(cfg))
    _snakemake(work, "--configfile", "my.yaml")
    table = (work / "results" / "cactus" / "report" / "table1.md").read_text()
    assert "n/a (animation given)" in table
    out = io.read_mesh(work / "results" / "cactus" / "target" / "transplant" / "0-3" / "3.ply")
    assert out.V.shape == m.V.shape


# --- end-to-end runs on a tiny dataset: spaces in paths, re-chunking, a bad frame ---------------


def _tiny_dataset(work):
    """Four scans of the demo creature (800 vertices) and its target, as a user's own data."""
    from transplant.cli import commands as cli

    data = work / "my data"
    assert cli.main(["demo-data", "--out", str(data), "--params",
                     '{"seed": 3, "n_frames": 4, "source_vertices": 800, "target_factor": 2.0, "cameras": 2, "noise": 0.001}']) == 0
    cfg = {
        "datasets": {"tiny": {"scans": "my data/scans/{frame}.ply", "target": "my data/target.ply"}},
        "template": {"target_vertices": 800},
        "hrbf": {"frames_per_job": 2},
        "track": {"frames_per_job": 2},
        "retarget": {"frames_per_job": 4},
        "transplant": {"frames_per_job": 4},
    }
    (work / "my config.yaml").write_text(yaml.safe_dump(cfg))
    return cfg


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """A complete run of the tiny dataset in a directory whose path has spaces."""
    work = tmp_path_factory.mktemp("runs") / "a folder with spaces"
    work.mkdir()
    cfg = _tiny_dataset(work)
    _snakemake(work, "--configfile", "my config.yaml")
    return work, cfg


def _copy_run(run, tmp_path):
    work = tmp_path / "copy of the run"
    shutil.copytree(run, work, symlinks=True)  # copy2 keeps the modification times
    return work


@pytest.mark.slow
def test_paths_with_spaces_run_and_logs_hold_stderr(tiny_run):
    work, _ = tiny_run
    for f in ("000", "001", "002", "003"):
        assert (work / "results" / "tiny" / "target" / "transplant" / "000-003" / f"{f}.ply").exists()
    assert (work / "results" / "tiny" / "metrics" / "track" / "002-003.csv").exists()
    # the job's stderr (the package's log lines) is in the rule's log
    assert "HRBF fitted" in (work / "logs" / "tiny" / "hrbf" / "000-001.log").read_text()
    # a second run has nothing to do
    proc = _snakemake(work, "--configfile", "my config.yaml", "-n")
    assert "Nothing to be done" in proc.stdout + proc.stderr


@pytest.mark.slow
def test_report_reads_only_the_current_chunking(tiny_run, tmp_path):
    """Re-chunking leaves the old chunks' benchmarks and metrics on disk; Table 1 must not sum them in."""
    import pandas as pd

    work = _copy_run(tiny_run[0], tmp_path)
    cfg = dict(tiny_run[1], track={"frames_per_job": 1}, hrbf={"frames_per_job": 4})
    (work / "other chunks.yaml").write_text(yaml.safe_dump(cfg))
    _snakemake(work, "--configfile", "other chunks.yaml")
    assert (work / "benchmarks" / "tiny" / "track" / "000-001.tsv").exists()  # the old chunking's files are still there
    timings = pd.read_csv(work / "results" / "tiny" / "report" / "frame_timings.csv", dtype={"frame": str})
    assert list(timings["frame"]) == ["000", "001", "002", "003"]
    table = pd.read_csv(work / "results" / "tiny" / "report" / "table1.csv", index_col=0)
    current = sum(float(pd.read_csv(work / "benchmarks" / "tiny" / "track" / f"{f}.tsv", sep="\t")["s"].iloc[-1])
                  for f in ("000", "001", "002", "003"))
    assert table.loc["t_track", "tiny [s]"] == pytest.approx(current, rel=1e-6)
    hrbf = pd.read_csv(work / "results" / "tiny" / "metrics" / "hrbf" / "000-003.csv")
    assert f"({hrbf['n_points'].sum()})" in table.loc["input pts", "tiny"]


@pytest.mark.slow
def test_bad_frame_after_a_complete_run_loses_nothing_and_is_seen(tiny_run, tmp_path):
    work = _copy_run(tiny_run[0], tmp_path)
    results = work / "results" / "tiny"
    before = {p: p.read_bytes() for p in sorted(results.rglob("*.np[yz]")) + sorted(results.rglob("*.ply"))}
    scan = work / "my data" / "scans" / "003.ply"
    good = scan.read_bytes()
    scan.write_bytes(b"")
    for _ in range(2):  # the first run and every later one see the bad frame
        proc = _snakemake(work, "--configfile", "my config.yaml", check=False)
        assert proc.returncode != 0
        assert "003.ply is empty" in proc.stdout + proc.stderr
    # nothing already computed was lost
    assert {p: p.read_bytes() for p in before} == before
    # restored, the scan is what the results were computed from: nothing to redo, nothing missing
    scan.write_bytes(good)
    proc = _snakemake(work, "--configfile", "my config.yaml", "-n")
    assert "Nothing to be done" in proc.stdout + proc.stderr
    # a changed scan is seen, and only its chunks (and what follows them) are redone
    from transplant.io import meshio as io

    ps = io.read_points(scan)
    io.write_points(scan, ps.points * 1.001, ps.normals)
    counts = _job_counts(_snakemake(work, "--configfile", "my config.yaml", "-n", "--quiet", "rules").stdout)
    assert {k: counts.get(k) for k in ("hrbf", "track", "retarget", "transplant", "template", "register")} == {
        "hrbf": 1, "track": 1, "retarget": 1, "transplant": 1, "template": None, "register": None}


# --- cluster execution ---------------------------------------------------------------------


def test_slurm_profile_parses_and_jobs_carry_resources(tmp_path):
    proc = _snakemake(tmp_path, "-n", "--profile", str(REPO / "profiles" / "slurm"))
    out = proc.stdout + proc.stderr
    jobs = [block for block in out.split("rule ")[1:] if block.startswith(("hrbf:", "track:", "register:", "transplant:"))]
    assert len(jobs) == 4 + 4 + 2 + 4  # hrbf, track, register and transplant of the demo's two targets
    for block in jobs:
        res = block.split("resources:")[1].splitlines()[0]
        assert "slurm_partition=your-partition" in res and "slurm_account=your-account" in res
        assert re.search(r"\bmem_mb=\d+", res) and re.search(r"\bruntime=\d+", res)
    # the tracking chain's jobs get the threads of the critical path
    assert "threads: 2" in [b for b in jobs if b.startswith("track:")][0]


SUBMIT = """#!/usr/bin/env bash
# a stand-in for a cluster's submit command: keep a copy of the job script
# and run it as its own process; print its process id as the job id
script="${@: -1}"
cp "$script" "$JOBSCRIPTS/"
nohup bash "$script" > "$JOBSCRIPTS/$(basename "$script").out" 2>&1 < /dev/null &
echo $!
"""


@pytest.mark.slow
def test_cluster_run_gives_the_local_run_results(tiny_run, tmp_path):
    """Each job runs as its own submitted process (snakemake-executor-plugin-cluster-generic)."""
    local, cfg = tiny_run
    work = tmp_path / "cluster run"
    work.mkdir()
    shutil.copytree(local / "my data", work / "my data")
    (work / "my config.yaml").write_text(yaml.safe_dump(cfg))
    jobscripts = tmp_path / "jobscripts"
    jobscripts.mkdir()
    submit = tmp_path / "submit.sh"
    submit.write_text(SUBMIT)
    submit.chmod(0o755)
    profile = tmp_path / "profile"
    profile.mkdir()
    (profile / "config.yaml").write_text(yaml.safe_dump({
        "executor": "cluster-generic", "cluster-generic-submit-cmd": shlex.quote(str(submit)), "jobs": 2, "latency-wait": 5,
    }))
    env_extra = {"JOBSCRIPTS": str(jobscripts)}
    proc = _snakemake(work, "--configfile", "my config.yaml", "--profile", str(profile), env_extra=env_extra)
    assert "Nothing to be done" not in proc.stdout + proc.stderr
    for f in ("000", "001", "002", "003"):
        a = (local / "results" / "tiny" / "target" / "transplant" / "000-003" / f"{f}.ply").read_bytes()
        b = (work / "results" / "tiny" / "target" / "transplant" / "000-003" / f"{f}.ply").read_bytes()
        assert a == b, f
    import json

    props = [json.loads(p.read_text().split("# properties = ", 1)[1].splitlines()[0]) for p in jobscripts.glob("*.sh")]
    rules = sorted(p["rule"] for p in props)
    # every job but the local rules was submitted, and its script carries the declared resources
    assert rules == ["export", "export", "hrbf", "hrbf", "hrbf_target", "register", "retarget", "template", "track", "track",
                     "transfer_setup", "transplant"]
    for p in props:
        assert p["resources"]["mem_mb"] >= 300 and p["resources"]["runtime"] >= 1


def read_pc2(path):
    """(frames, vertices, 3) float32 of a PC2 point cache, read with struct from the format's description."""
    import struct

    data = Path(path).read_bytes()
    magic, version, n, start, rate, T = struct.unpack("<12siiffi", data[:32])
    assert magic == b"POINTCACHE2\0" and version == 1
    assert len(data) == 32 + 12 * n * T
    return np.array(struct.unpack(f"<{3 * n * T}f", data[32:]), dtype=np.float32).reshape(T, n, 3)


def test_tiny_animation_runs_end_to_end_onto_two_targets(tmp_path):
    """The fast suite's whole-workflow run: a 3-frame given animation (400 vertices) onto two targets
    (the target creature triangulated with 600 and with 1000 vertices, each with its true animation)."""
    from transplant.io import meshio as io
    from transplant.demo.animation import make_demo
    from transplant.geometry.mesh import bbox_diagonal

    d = make_demo(seed=1, n_frames=3, source_vertices=400, target_factor=1.5)
    fine = make_demo(seed=1, n_frames=3, source_vertices=400, target_factor=2.5)
    assert np.array_equal(fine.source_frames, d.source_frames)
    for i, V in enumerate(d.source_frames):
        io.write_mesh(tmp_path / "pose" / f"{i}.ply", V, d.source_faces)
    io.write_mesh(tmp_path / "target.ply", d.target_rest, d.target_faces)
    io.write_mesh(tmp_path / "fine mesh.ply", fine.target_rest, fine.target_faces)
    eye = np.eye(4).tolist()
    cfg = {"datasets": {"tiny": {"animation": "pose/{frame}.ply", "targets": {
        "coarse": {"mesh": "target.ply", "target_transform": eye}, "fine": {"mesh": "fine mesh.ply", "target_transform": eye}}}}}
    (tmp_path / "my.yaml").write_text(yaml.safe_dump(cfg))
    _snakemake(tmp_path, "--configfile", "my.yaml")
    for name, truth in (("coarse", d), ("fine", fine)):
        out = [io.read_mesh(tmp_path / "results" / "tiny" / name / "transplant" / "0-2" / f"{i}.ply") for i in range(3)]
        assert all(m.V.shape == truth.target_rest.shape and np.array_equal(m.F, truth.target_faces) for m in out)
        # against the target's true animation (the frames move 7% and 11% of the diagonal; measured
        # errors 0.8% and 0.5% on the coarse one, the demo's 3K -> 9K run has 0.6% mean): bound 2% of the diagonal
        diag = bbox_diagonal(truth.target_rest)
        for m, V in zip(out, truth.target_frames):
            assert np.linalg.norm(m.V - V, axis=1).mean() < 0.02 * diag, name
        assert (tmp_path / "results" / "tiny" / name / "metrics" / "register.json").is_file()
        assert "transform" in json.loads((tmp_path / "results" / "tiny" / name / "register" / "frame.json").read_text())
        assert (tmp_path / "benchmarks" / "tiny" / name / "register" / "reference.tsv").is_file()
        assert (tmp_path / "logs" / "tiny" / name / "transplant" / "0-2.log").is_file()
        # the export round-trips: the point cache holds every transplanted frame
        assert np.array_equal(read_pc2(tmp_path / "results" / "tiny" / "export" / name / "animation.pc2"),
                              np.stack([m.V for m in out]).astype(np.float32))
    source = read_pc2(tmp_path / "results" / "tiny" / "export" / "source" / "animation.pc2")
    assert np.array_equal(source, d.source_frames.astype(np.float32))
    table = (tmp_path / "results" / "tiny" / "report" / "table1.md").read_text()
    assert "n/a (animation given)" in table
    # one Table 1 column per target, each with its own vertex count
    header = next(line for line in table.splitlines() if line.startswith("| data set |"))
    assert header == "| data set | tiny/coarse | tiny/fine |"
    row = next(line for line in table.splitlines() if line.startswith("| # vert_target |"))
    assert row == f"| # vert_target | {len(d.target_rest)} | {len(fine.target_rest)} |"
    import pandas as pd

    timings = pd.read_csv(tmp_path / "results" / "tiny" / "report" / "frame_timings.csv", dtype={"frame": str})
    assert list(timings.columns) == ["frame", "t_retarget[coarse]", "t_transplant[coarse]", "t_retarget[fine]", "t_transplant[fine]"]
    assert list(timings["frame"]) == ["0", "1", "2"] and timings.notna().all().all()
    # the report's pictures: the given animation's strip and one per target
    figures = tmp_path / "results" / "tiny" / "report" / "figures"
    for f in ("strip-source.png", "strip-coarse.png", "strip-fine.png", "plots/coarse/seconds.png", "plots/fine/seconds.png"):
        assert (figures / f).stat().st_size > 1000, f


@pytest.mark.slow
def test_demo_runs_through_export_and_report(tmp_path):
    """`make demo`'s run: two targets, their exports, the pictures, the viewer and Snakemake's report."""
    import json

    from transplant.io import meshio as io
    from transplant.report.gallery import gallery_images

    _snakemake(tmp_path)
    proc = _snakemake(tmp_path, "--report", "report.html")
    assert "Report created" in proc.stdout + proc.stderr
    results = tmp_path / "results" / "demo"
    frames = [f"{i:03d}" for i in range(40)]

    def frame_files(stage_dir):
        found = {p.stem: p for p in stage_dir.glob("*/*.ply")}
        return [found[f] for f in frames]

    for name, stage_dir in (("source", results / "track"), ("target", results / "target" / "transplant"),
                            ("dense", results / "dense" / "transplant")):
        out = results / "export" / name
        for f in ("rest.obj", "animation.pc2", "animation.mdd", "animation.usdc", "animation.glb", "export.json"):
            assert (out / f).stat().st_size > 0, out / f
        # the point cache round-trips: every frame equals the frame's PLY (float32)
        cache = read_pc2(out / "animation.pc2")
        assert np.array_equal(cache, np.stack([io.read_mesh(p).V for p in frame_files(stage_dir)]).astype(np.float32)), name
        assert json.loads((out / "export.json").read_text())["frames"] == 40
    # accuracy is measured per target against its own ground truth (measured 0.63% and 0.62% mean)
    for name in ("target", "dense"):
        acc = json.loads((results / name / "metrics" / "accuracy.json").read_text())
        assert acc["transplant_mean"] < 0.01, (name, acc)
    # every picture of the captioned page exists and is not empty; the viewer has the three models
    images = gallery_images(results / "report" / "index.html")
    names = {p.relative_to(results / "report").as_posix() for p in images}
    assert {"figures/strip-source.png", "figures/strip-target.png", "figures/strip-dense.png",
            "figures/plots/reconstruction/tracking.png", "figures/plots/target/accuracy.png", "figures/plots/dense/accuracy.png"} <= names
    assert all(p.stat().st_size > 10_000 for p in images)
    models = (results / "report" / "viewer" / "models.js").read_text()
    assert all(f'"name": "{n}"' in models for n in ("source", "target", "dense"))
    viewer_page = (results / "report" / "viewer.html").read_text()
    assert "<script src=" not in viewer_page and "TRANSPLANT_MODELS" in viewer_page
    # the self-contained viewer (the report's copy) draws the three models in headless Chromium
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe:
        dom = subprocess.run([exe, "--headless", "--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
                              "--window-size=1200,560", "--virtual-time-budget=20000", "--dump-dom",
                              (results / "report" / "viewer.html").as_uri() + "?t=0.5"], capture_output=True, text=True, timeout=180)
        assert 'data-status="ready"' in dom.stdout, dom.stderr[-2000:]
    report_html = (tmp_path / "report.html").read_text()
    for item in ("table1.md", "strip-dense.png", "viewer.html", "pictures.html"):
        assert item in report_html, item


# --- hostile and careless input: argv, frame names, content changes, planted links --------------


def _sphere(path, subdivisions=2):
    import trimesh

    from transplant.io.meshio import write_mesh

    s = trimesh.creation.icosphere(subdivisions)
    write_mesh(path, np.asarray(s.vertices), np.asarray(s.faces))


def _shell_commands(stdout):
    """The stage commands of a dry run with --printshellcmds, as argument lists after the module."""
    out = []
    for line in stdout.splitlines():
        line = line.strip()
        if "-m transplant." not in line:
            continue
        argv = shlex.split(line.split(" 2> ")[0])
        module = argv.index("-m") + 1
        out.append((argv[module], argv[module + 1:]))
    return out


def test_job_command_lines_carry_values_that_look_like_options_as_values(tmp_path):
    from transplant.cli import commands as cli

    scans = tmp_path / "-scans"
    scans.mkdir()
    for f in ("a", "b"):
        _ply_header(scans / f"{f}.ply")
    _target_ply(tmp_path / "-t.ply")
    cfg = {"datasets": {"d": {"scans": "-scans/{frame}.ply", "targets": {"t": {"mesh": "-t.ply"}}}}}
    (tmp_path / "my.yaml").write_text(yaml.safe_dump(cfg))
    proc = _snakemake(tmp_path, "--configfile", "my.yaml", "-n", "-p")
    commands = _shell_commands(proc.stdout)
    assert {c[1][0] for c in commands if c[0] == "transplant.cli"} >= {"hrbf", "template", "track", "register", "bind", "transfer-setup",
                                                                        "transplant"}
    assert {c[0] for c in commands} == {"transplant.cli"}  # every job runs a subcommand of the one command
    for module, argv in commands:
        args = cli.build_parser().parse_args(argv)
        if getattr(args, "command", None) == "hrbf" and args.scans:
            assert args.scans == ["-scans/a.ply", "-scans/b.ply"] and args.frames == ["a", "b"]
        if getattr(args, "command", None) in ("register", "bind", "transfer-setup", "transplant"):
            assert args.target == "-t.ply"


def test_a_frame_named_dotdot_stops_the_start_and_the_results_stay(tmp_path):
    (tmp_path / "scans").mkdir()
    for f in ("a", ".."):
        _ply_header(tmp_path / "scans" / f"f_{f}.ply")
    _target_ply(tmp_path / "target.ply")
    kept = tmp_path / "results" / "d" / "target" / "hrbf" / "target.npz"
    kept.parent.mkdir(parents=True)
    kept.write_text("finished")
    cfg = {"datasets": {"d": {"scans": "scans/f_{frame}.ply", "target": "target.ply"}}, "retarget": {"frames_per_job": 1}}
    (tmp_path / "my.yaml").write_text(yaml.safe_dump(cfg))
    for args in (["-n"], []):
        proc = _snakemake(tmp_path, "--configfile", "my.yaml", *args, check=False)
        assert proc.returncode != 0 and "has the frame name '..', which cannot name a frame" in proc.stderr + proc.stdout
    assert kept.read_text() == "finished"


def test_inputs_count_by_content_and_a_planted_benchmark_link_is_replaced(tmp_path):
    """A template job (a given template: quick): its inputs' content, not their time stamps, decides a rerun."""
    (tmp_path / "scans").mkdir()
    for f in ("1", "2"):
        _ply_header(tmp_path / "scans" / f"{f}.ply", 5)
    _target_ply(tmp_path / "target.ply")
    _sphere(tmp_path / "template.ply")
    cfg = {"datasets": {"d": {"scans": "scans/{frame}.ply", "target": "target.ply", "template": "template.ply"}}}
    (tmp_path / "my.yaml").write_text(yaml.safe_dump(cfg))
    outside = tmp_path / "outside.tsv"
    outside.write_text("not the workflow's\n")
    bench = tmp_path / "benchmarks" / "d" / "template" / "template.tsv"
    bench.parent.mkdir(parents=True)
    bench.symlink_to(outside)
    _snakemake(tmp_path, "results/d/template.ply", "--configfile", "my.yaml")
    assert outside.read_text() == "not the workflow's\n" and not bench.is_symlink() and "max_rss" in bench.read_text()

    def todo():
        return _job_counts(_snakemake(tmp_path, "results/d/template.ply", "-n", "--configfile", "my.yaml").stdout).get("template", 0)

    assert todo() == 0
    os.utime(tmp_path / "template.ply")  # touched, same content: nothing to redo
    os.utime(tmp_path / "scans" / "1.ply")
    assert todo() == 0
    # another template restored with an older time stamp (cp -p, rsync -a)
    _sphere(tmp_path / "other.ply", 3)
    os.utime(tmp_path / "other.ply", (1_000_000, 1_000_000))
    os.replace(tmp_path / "other.ply", tmp_path / "template.ply")
    assert todo() == 1


@pytest.mark.slow
def test_a_mirrored_target_is_animated_as_the_mirror_of_its_original(tmp_path):
    """A target given as the mirror image of another, with the reflecting target_transform: its frames are the mirror of the other's."""
    from transplant.io import meshio as io
    from transplant.demo.animation import make_demo

    d = make_demo(seed=1, n_frames=2, source_vertices=400, target_factor=1.5)
    for i, V in enumerate(d.source_frames):
        io.write_mesh(tmp_path / "pose" / f"{i}.ply", V, d.source_faces)
    io.write_mesh(tmp_path / "target.ply", d.target_rest, d.target_faces)
    io.write_mesh(tmp_path / "mirror.ply", d.target_rest * [-1, 1, 1], d.target_faces[:, ::-1])
    mirror = np.diag([-1.0, 1, 1, 1]).tolist()
    cfg = {"datasets": {"tiny": {"animation": "pose/{frame}.ply", "targets": {
        "plain": {"mesh": "target.ply", "target_transform": np.eye(4).tolist()},
        "mirrored": {"mesh": "mirror.ply", "target_transform": mirror}}}}}
    (tmp_path / "my.yaml").write_text(yaml.safe_dump(cfg))
    _snakemake(tmp_path, "--configfile", "my.yaml", "--until", "transplant")
    for i in range(2):
        plain = io.read_mesh(tmp_path / "results" / "tiny" / "plain" / "transplant" / "0-1" / f"{i}.ply")
        mirrored = io.read_mesh(tmp_path / "results" / "tiny" / "mirrored" / "transplant" / "0-1" / f"{i}.ply")
        assert np.array_equal(mirrored.F, d.target_faces[:, ::-1])
        assert np.allclose(mirrored.V, plain.V * [-1, 1, 1], atol=1e-9 * np.abs(plain.V).max())
