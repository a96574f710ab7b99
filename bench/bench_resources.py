"""Measured cost of the per-target jobs at large target sizes, for the resource estimates (transplant.cli.resources).

Generates the demo (its source animation is the ground-truth frames), splits
the target's triangles (4 per triangle per level, trimesh
``subdivide``) to the vertex counts asked for, and runs the stage commands
of the per-target rules under ``/usr/bin/time -v``: ``hrbf --mesh`` (the
``hrbf_target`` rule), ``register``, ``bind`` and ``transplant`` over
``--frames`` frames. Each line of the output is one job: stage, target
vertices, frames, wall seconds and peak memory (maximum resident set, MB).

Usage: ``python bench/bench_resources.py [--levels 3 4] [--frames 2] [--stages register ...] [--out bench/out/resources.tsv]
[--record bind] [--merge]`` (levels 2, 3 and 4 give 144K, 576K and 2.3M vertices from the demo's 9K-vertex target).
``--record`` keeps only the rows of the stages named (the others run as inputs of
the later ones); ``--merge`` updates the ``--out`` table in place: a recorded row
replaces the row (and note) of the same stage and vertex count, the other rows stay.
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np


def timed(cmd: list[str]) -> tuple[float, float]:
    """Wall seconds and peak resident memory (MB) of ``cmd``, from ``/usr/bin/time -v``."""
    proc = subprocess.run(["/usr/bin/time", "-v", *cmd], capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed:\n{proc.stderr[-3000:]}")
    wall = re.search(r"Elapsed \(wall clock\) time \(h:mm:ss or m:ss\): (\S+)", proc.stderr).group(1)
    seconds = sum(float(x) * 60**i for i, x in enumerate(reversed(wall.split(":"))))
    rss_kb = int(re.search(r"Maximum resident set size \(kbytes\): (\d+)", proc.stderr).group(1))
    return seconds, rss_kb / 1024


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--levels", type=int, nargs="+", default=[3, 4], help="subdivision levels of the demo target")
    ap.add_argument("--frames", type=int, default=2, help="frames transplanted per job")
    ap.add_argument("--out", default=None, help="also write the table here (TSV)")
    ap.add_argument("--stages", nargs="+", default=["hrbf_target", "register", "retarget", "bind", "transplant"],
                    help="the stages to run (each needs the ones before it in this order, except retarget and bind)")
    ap.add_argument("--record", nargs="+", default=None, help="the stages whose rows are kept (default: every stage run)")
    ap.add_argument("--merge", action="store_true", help="update the --out table: replace its rows of the recorded stages and sizes")
    args = ap.parse_args(argv)
    record = set(args.record or args.stages)
    import trimesh

    from transplant.io.meshio import read_mesh, write_mesh

    cli = [sys.executable, "-m", "transplant.cli"]
    rows = ["stage\ttarget_vertices\tframes\tseconds\tmax_rss_mb"]
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        params = {"seed": 0, "n_frames": max(2, args.frames), "source_vertices": 3000, "target_factor": 3.0, "cameras": 1}
        subprocess.run([*cli, "demo-data", "--out", str(tmp / "demo"), "--params", json.dumps(params)], check=True, capture_output=True)
        truth = sorted((tmp / "demo" / "truth").glob("*.ply"))[: args.frames]
        V, F = read_mesh(tmp / "demo" / "target.ply")
        for level in args.levels:
            Vs, Fs = V, F
            for _ in range(level):
                Vs, Fs = trimesh.remesh.subdivide(Vs, Fs)
            d = tmp / f"level{level}"
            d.mkdir()
            target = d / "target.ply"
            write_mesh(target, np.asarray(Vs), np.asarray(Fs))
            n = len(Vs)
            jobs = {
                "hrbf_target": [*cli, "hrbf", f"--mesh={target}", f"--out={d / 'target.npz'}", "--threads=2"],
                "register": [*cli, "register", f"--source={truth[0]}", f"--target={target}", f"--target-hrbf={d / 'target.npz'}",
                             f"--out={d / 'reg.ply'}", f"--metrics={d / 'reg.json'}", "--threads=2",
                             "--params=" + json.dumps({"target_transform": np.eye(4).tolist()})],
                "retarget": [*cli, "retarget", f"--reference={truth[0]}", f"--registered={d / 'reg.ply'}", f"--frame={d / 'reg.json'}",
                             *[f"--input={t}" for t in truth], *[f"--out={d / 'rt' / t.name}" for t in truth], "--threads=1"],
                "bind": [*cli, "bind", f"--registered={d / 'reg.ply'}", f"--target={target}", f"--out={d / 'bind.npz'}", "--threads=1"],
                "transplant": [*cli, "transplant", f"--target={target}", f"--binding={d / 'bind.npz'}", f"--registered={d / 'reg.ply'}",
                               *[f"--input={d / 'rt' / t.name}" for t in truth], *[f"--out={d / 'tp' / t.name}" for t in truth],
                               "--threads=1"],
            }
            for stage, cmd in jobs.items():
                if stage not in args.stages:
                    continue
                seconds, rss = timed(cmd)
                if stage not in record:
                    continue
                rows.append(f"{stage}\t{n}\t{len(truth) if stage in ('retarget', 'transplant') else 1}\t{seconds:.1f}\t{rss:.0f}")
                print(rows[-1], flush=True)
    if args.out:
        out = Path(args.out)
        if args.merge and out.exists():
            rows = merged(out.read_text().splitlines(), rows)
        out.write_text("\n".join(rows) + "\n")
    return 0


def merged(old: list[str], new: list[str]) -> list[str]:
    """The table ``old`` (header, rows, ``#`` notes) with the rows of ``new`` in place of those of the same stage and size.

    A note (``# <stage> at <vertices> ...``) about a stage and size measured
    anew goes; new rows of other stages and sizes are added after the old rows.
    """
    fresh = {tuple(r.split("\t")[:2]): r for r in new[1:]}
    rows, notes, done = [old[0] if old else new[0]], [], set()
    for line in old[1:]:
        if line.startswith("#"):
            words = line[1:].split()
            if not (len(words) >= 3 and words[1] == "at" and (words[0], words[2]) in fresh):
                notes.append(line)
            continue
        key = tuple(line.split("\t")[:2])
        rows.append(fresh.get(key, line))
        done.add(key)
    rows += [r for k, r in fresh.items() if k not in done]
    return rows + notes


if __name__ == "__main__":
    sys.exit(main())
