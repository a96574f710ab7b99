"""Workflow throughput on a long given animation: dry-run time, wall time, job start-up share, memory.

Usage: ``python bench/bench_workflow.py [--frames 1000 [10000 ...]] [--cores 2] [--quick] [--workdir DIR]``

Builds the case itself: the demo creature's true animation (``transplant.demo.animation``,
``n_frames`` frames, about 3000 vertices) as an ``animation:`` dataset, onto
the demo's 9000-vertex target, in a fresh working directory. Then it times
the dry run (median of 3), runs the workflow once with ``--cores`` and reads
the jobs' benchmark TSVs and per-frame metrics: per stage the number of jobs,
the summed job seconds, the summed per-frame computing seconds the jobs
report, and the share of job time that is not per-frame computing
(interpreter start-up, imports, set-up, file handling). ``--quick`` uses 200
frames. The peak resident memory of the Snakemake process itself (its
``VmHWM``, polled while it runs) and the number of jobs it ran are recorded
too. With several ``--frames`` values each case is built and run in turn,
and ``bench/out/workflow_long.md`` gets a table of all of them with each
wall time over the first case's scaled by the frame counts (1.0: linear).
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd
import yaml

REPO = Path(__file__).resolve().parents[1]
SNAKEMAKE = [sys.executable, "-m", "snakemake", "-s", str(REPO / "Snakefile")]


def build_case(work: Path, n_frames: int) -> dict:
    from transplant.demo.animation import make_demo
    from transplant.io.meshio import write_mesh

    d = make_demo(seed=0, n_frames=n_frames, source_vertices=3000, target_factor=3.0)
    width = len(str(n_frames - 1))
    for i, V in enumerate(d.source_frames):
        write_mesh(work / "anim" / f"{i:0{width}d}.ply", V, d.source_faces)
    write_mesh(work / "target.ply", d.target_rest, d.target_faces)
    cfg = {"datasets": {"anim": {"animation": "anim/{frame}.ply", "target": "target.ply",
                                 "target_transform": np.eye(4).tolist()}}}
    (work / "bench.yaml").write_text(yaml.safe_dump(cfg))
    return {"frames": n_frames, "source_vertices": len(d.source_frames[0]), "target_vertices": len(d.target_rest)}


def run(work: Path, *args: str) -> float:
    return run_watched(work, *args)[0]


def _peak_kb(pid: int) -> int | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1])
    except OSError:
        return None
    return None


def run_watched(work: Path, *args: str) -> tuple[float, float]:
    """Wall seconds of one Snakemake run and the peak resident memory (MB) of the Snakemake process itself."""
    t = time.perf_counter()
    with open(work / "snakemake.out", "w") as out, open(work / "snakemake.err", "w") as err:
        proc = subprocess.Popen([*SNAKEMAKE, "--configfile", "bench.yaml", *args], cwd=work, stdout=out, stderr=err)
        peak = 0
        while proc.poll() is None:
            peak = max(peak, _peak_kb(proc.pid) or 0)
            time.sleep(0.5)
    wall = time.perf_counter() - t
    if proc.returncode:
        sys.exit(f"snakemake failed:\n{(work / 'snakemake.out').read_text()[-3000:]}\n{(work / 'snakemake.err').read_text()[-3000:]}")
    return wall, peak / 1024.0


def stage_table(work: Path) -> pd.DataFrame:
    rows = []
    bench = work / "benchmarks" / "anim"
    # benchmarks/anim/{stage}/ for the dataset's jobs, benchmarks/anim/{target}/{stage}/ for a target's
    for stage_dir in sorted({t.parent for t in bench.rglob("*.tsv")}):
        *target, stage = stage_dir.relative_to(bench).parts
        tsvs = sorted(stage_dir.glob("*.tsv"))
        job_s = sum(float(pd.read_csv(t, sep="\t")["s"].iloc[-1]) for t in tsvs)
        metrics = sorted(work.joinpath("results", "anim", *target, "metrics", stage).glob("*.csv"))
        compute = sum(float(pd.read_csv(m)["seconds"].sum()) for m in metrics) if metrics else np.nan
        rows.append({"stage": "/".join([*target, stage]), "jobs": len(tsvs), "job s": job_s, "per-frame computing s": compute,
                     "not computing": 1 - compute / job_s if metrics else np.nan})
    return pd.DataFrame(rows)


def run_case(work: Path, n: int, cores: int) -> dict:
    work.mkdir(parents=True, exist_ok=True)
    load = Path("/proc/loadavg").read_text().split()[0] if Path("/proc/loadavg").exists() else "?"
    t = time.perf_counter()
    case = build_case(work, n)
    print(f"case: {case['frames']} frames, {case['source_vertices']} -> {case['target_vertices']} vertices, "
          f"built in {time.perf_counter() - t:.1f} s in {work} (load average {load})")
    dry = [run(work, "-n", "--quiet", "--cores", str(cores)) for _ in range(3)]
    print(f"dry run: median {statistics.median(dry):.2f} s of {', '.join(f'{x:.2f}' for x in dry)}")
    wall, peak = run_watched(work, "--cores", str(cores), "--quiet")
    print(f"workflow wall time, {cores} cores: {wall:.1f} s; Snakemake process peak memory {peak:.0f} MB")
    table = stage_table(work)
    print(table.to_string(index=False, float_format=lambda x: f"{x:.2f}"))
    print(f"total job time {table['job s'].sum():.1f} s")
    return {"frames": n, "dry run s (median of 3)": statistics.median(dry), "wall s": wall, "snakemake peak MB": peak,
            "jobs": int(table["jobs"].sum()), "total job s": float(table["job s"].sum()), "load at start": load,
            "jobs per stage": ", ".join(f"{r.stage} {r.jobs}" for r in table.itertuples())}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, nargs="+", default=[1000])
    ap.add_argument("--cores", type=int, default=2)
    ap.add_argument("--quick", action="store_true", help="200 frames")
    ap.add_argument("--workdir", help="where to build and run the cases (default: a new temporary directory)")
    args, _ = ap.parse_known_args(argv)
    counts = [200] if args.quick else args.frames
    root = Path(args.workdir or tempfile.mkdtemp(prefix="bench_workflow_"))
    rows = [run_case(root / f"frames{n}" if len(counts) > 1 else root, n, args.cores) for n in counts]
    if len(rows) > 1:
        df = pd.DataFrame(rows)
        df.insert(3, "wall / first, per frame", df["wall s"] / df["wall s"].iloc[0] * df["frames"].iloc[0] / df["frames"])
        command = " ".join(["python bench/bench_workflow.py", *(argv if argv is not None else sys.argv[1:])])
        text = "\n".join([
            "# The workflow on long given animations", "", f"Command: `{command}` ({args.cores} cores)", "",
            "The demo creature's true animation (3000 vertices) as an `animation:` data set onto the demo's 9000-vertex "
            "target, the shipped defaults; wall time and memory of one `snakemake` run, the job count from the benchmark "
            "files. `wall / first, per frame` is the wall time per frame over the first case's (1.0: linear).", "",
            df.to_markdown(index=False, floatfmt=".3g"), ""])
        out = REPO / "bench" / "out" / "workflow_long.md"
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text)
        print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
