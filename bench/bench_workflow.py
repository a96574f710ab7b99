"""Workflow throughput on a long given animation: dry-run time, wall time, job start-up share.

Usage: ``python bench/bench_workflow.py [--frames 1000] [--cores 2] [--quick] [--workdir DIR]``

Builds the case itself: the demo creature's true animation (``transplant.demo``,
``n_frames`` frames, about 3000 vertices) as an ``animation:`` dataset, onto
the demo's 9000-vertex target, in a fresh working directory. Then it times
the dry run (median of 3), runs the workflow once with ``--cores`` and reads
the jobs' benchmark TSVs and per-frame metrics: per stage the number of jobs,
the summed job seconds, the summed per-frame computing seconds the jobs
report, and the share of job time that is not per-frame computing
(interpreter start-up, imports, set-up, file handling). ``--quick`` uses 200
frames.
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
    from transplant.demo import make_demo
    from transplant.io import write_mesh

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
    t = time.perf_counter()
    proc = subprocess.run([*SNAKEMAKE, "--configfile", "bench.yaml", *args], cwd=work, capture_output=True, text=True)
    if proc.returncode:
        sys.exit(f"snakemake failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}")
    return time.perf_counter() - t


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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=1000)
    ap.add_argument("--cores", type=int, default=2)
    ap.add_argument("--quick", action="store_true", help="200 frames")
    ap.add_argument("--workdir", help="where to build and run the case (default: a new temporary directory)")
    args, _ = ap.parse_known_args(argv)
    n = 200 if args.quick else args.frames
    work = Path(args.workdir or tempfile.mkdtemp(prefix="bench_workflow_"))
    work.mkdir(parents=True, exist_ok=True)
    load = Path("/proc/loadavg").read_text().split()[0] if Path("/proc/loadavg").exists() else "?"
    t = time.perf_counter()
    case = build_case(work, n)
    print(f"case: {case['frames']} frames, {case['source_vertices']} -> {case['target_vertices']} vertices, "
          f"built in {time.perf_counter() - t:.1f} s in {work} (load average {load})")
    dry = [run(work, "-n", "--quiet", "--cores", str(args.cores)) for _ in range(3)]
    print(f"dry run: median {statistics.median(dry):.2f} s of {', '.join(f'{x:.2f}' for x in dry)}")
    wall = run(work, "--cores", str(args.cores), "--quiet")
    print(f"workflow wall time, {args.cores} cores: {wall:.1f} s")
    table = stage_table(work)
    print(table.to_string(index=False, float_format=lambda x: f"{x:.2f}"))
    print(f"total job time {table['job s'].sum():.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
