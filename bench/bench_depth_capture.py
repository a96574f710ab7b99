"""Depth images against point clouds: the demo run from either capture, through the workflow.

For each demo seed, the workflow (``snakemake`` on this checkout's
``Snakefile``, the shipped default config with the demo's second target
left out) runs twice on the same virtual scans: once from the scanner's
point clouds with its normals (``demo: {capture: points}``, the default)
and once from the 16-bit depth images and cameras JSON the scanner writes
of the same scans (``demo: {capture: depth}``), whose normals the
``capture`` stage fits in each image. The scores are the run's own
``results/demo/target/metrics/accuracy.json`` against the demo's ground
truth: the tracked surface's mean distance to the true one and the
transplanted target's mean vertex error, with their depth / points ratios.
Written to ``bench/out/depth_capture.{md,csv}``.

Usage::

    python bench/bench_depth_capture.py --seeds 0,1,2
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
OUT = REPO / "bench" / "out"

#: accuracy.json keys scored, and their column names
SCORES = {"track_mean": "track", "track_worst_frame": "track_worst", "transplant_mean": "transplant",
          "transplant_worst_frame": "transplant_worst"}


def config(seed: int, capture: str) -> str:
    """The default config's demo data set with ``seed`` and ``capture``, and only its first target."""
    import yaml

    cfg = yaml.safe_load((REPO / "config" / "config.yaml").read_text())
    demo = cfg["datasets"]["demo"]["demo"]
    demo.update(seed=seed, capture=capture)
    demo.pop("extra_targets", None)
    return yaml.safe_dump(cfg, sort_keys=False)


def run(seed: int, capture: str, root: Path) -> dict:
    work = root / f"seed{seed}-{capture}"
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    (work / "cfg.yaml").write_text(config(seed, capture))
    snakemake = str(Path(sys.executable).with_name("snakemake"))
    target = "results/demo/target/metrics/accuracy.json"
    t0 = time.perf_counter()
    proc = subprocess.run([snakemake, "-s", str(REPO / "Snakefile"), "--cores", "2", "--configfile", "cfg.yaml", "--quiet", "all",
                           "--", target], cwd=work, capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"seed {seed}, {capture}: the workflow failed:\n{proc.stderr[-3000:]}")
    acc = json.loads((work / target).read_text())
    return {"seed": seed, "capture": capture, **{col: 100 * acc[key] for key, col in SCORES.items()},
            "wall_s": time.perf_counter() - t0}


def write_tables(rows: list[dict], command: str) -> None:
    import pandas as pd

    df = pd.DataFrame(rows)
    wide = df.pivot(index="seed", columns="capture", values=list(SCORES.values()))
    ratio = pd.DataFrame({f"{col} depth/points": wide[(col, "depth")] / wide[(col, "points")] for col in SCORES.values()})
    OUT.mkdir(parents=True, exist_ok=True)
    df.to_csv(OUT / "depth_capture.csv", index=False)
    worst = ratio.max()
    lines = [
        "# Depth images against point clouds (the demo through the workflow)",
        "",
        f"Command: `{command}`",
        "",
        "Errors in % of the diagonal (the source's for tracking, the target's for the transplant), from each run's "
        "`results/demo/target/metrics/accuracy.json`; the same virtual scans as point clouds with the scanner's normals "
        "and as 16-bit depth images with the cameras JSON.",
        "",
        "Every run:",
        "",
        df.to_markdown(index=False, floatfmt=".4g"),
        "",
        "Depth / points per seed:",
        "",
        ratio.reset_index().to_markdown(index=False, floatfmt=".3f"),
        "",
        "Worst ratio over the seeds: " + ", ".join(f"{k} {v:.3f}" for k, v in worst.items()),
        "",
    ]
    (OUT / "depth_capture.md").write_text("\n".join(lines))
    print("\n".join(lines))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--work", default="/tmp/depth_capture", help="folder of the workflow runs")
    args = ap.parse_args(argv)
    rows = []
    for seed in (int(s) for s in args.seeds.split(",")):
        for capture in ("points", "depth"):
            rows.append(run(seed, capture, Path(args.work)))
            print(rows[-1], flush=True)
    write_tables(rows, " ".join(["python bench/bench_depth_capture.py", *(argv if argv is not None else sys.argv[1:])]))


if __name__ == "__main__":
    main()
