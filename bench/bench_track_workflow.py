"""Tracking through the product's path: scan files as a user has them, the workflow's own jobs.

For each sequence and capture cell, every frame is scanned by the virtual
scanner (:func:`transplant.demo.scanner.ring_cameras` rigs: cameras on a ring,
each at its own height and distance) and written as a binary PLY file:
points only, or points with the scanner's normals (turned towards the
camera that saw them, as a scanner exports them). No camera position goes
into the files. The template is the true first frame. The workflow itself
(``snakemake`` on this checkout's ``Snakefile``, the shipped default
config, a config file of a dataset and nothing else) runs the ``hrbf``
and ``track`` jobs; the bench asks for the tracking metrics of every chunk.

Scores, per cell, against the true vertex positions (``../shared/data``):
mean vertex error over frames and the worst frame (% of the first frame's
bounding-box diagonal), the mean distance from the tracked vertices to the
true surface (the part of the error the distance term sees: the rest is
sliding along the surface), the drift ratio (mean error of the last 10
frames over the first 10; last / first 20 on sequences of 100+ frames),
the track jobs' wall seconds per frame from the workflow's benchmark files
(``benchmarks/.../track/*.tsv``) and the slowest frame from the jobs'
metrics. Written to ``bench/out/track_workflow.{md,csv}`` (the CSV keeps
every cell run so far: reruns of a cell replace its row).

Sequences: ``horse`` (horse-gallop, 48 frames), ``dance`` (201 frames,
``--frames`` takes the first N), ``dance-cycle`` (the dance played
forwards and backwards in turn to ``--frames`` frames, 2000 unless given: a
long capture), ``cactus`` (19 poses), ``demo`` (the 40-frame demo
animation). Cells: ``--cells`` lists
``cameras:noise%:points:normals:draw`` items, e.g. ``2:0.3:5000:no:0``;
``--matrix`` runs every combination of 2, 3, 4 cameras, 0.05, 0.1, 0.3%
noise, 5K, 15K, 40K points, with and without normals, two draws.

Usage::

    python bench/bench_track_workflow.py --data horse --cells 3:0.1:15000:no:0
    python bench/bench_track_workflow.py --data horse,cactus,demo --hard
"""

from __future__ import annotations

import argparse
import csv
import itertools
import os
import subprocess
import sys
import time
import zlib
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared" / "data"
if not SHARED.exists():
    SHARED = Path("/work/shared/data")
OUT = REPO / "bench" / "out"

#: the hardest corners of the matrix: fewest cameras, most noise, fewest points, no normals
HARD = ["2:0.3:5000:no:0", "2:0.1:15000:no:1", "3:0.3:5000:no:0", "4:0.05:40000:no:0", "2:0.2:15000:yes:0"]


def load_sequence(name: str, frames: int | None):
    """True frames (T, n, 3), faces (m, 3) and the up axis of a sequence."""
    if name == "horse":
        z = np.load(SHARED / "horse-gallop" / "horse-gallop.npz")
        X, F, up = z["vertices"], z["faces"], (0.0, 1.0, 0.0)
    elif name in ("dance", "dance-cycle"):
        z = np.load(SHARED / "dance" / "dance.npz")
        X, F, up = z["vertices"], z["faces"], (0.0, 1.0, 0.0)
        if name == "dance-cycle":  # played forwards and backwards in turn (no jump), to --frames frames (2000 unless given)
            n = len(X)
            t = np.arange(frames or 2000) % (2 * n - 2)
            X = X[np.where(t < n, t, 2 * n - 2 - t)]
    elif name == "cactus":
        import trimesh

        meshes = [trimesh.load(SHARED / "cactus" / f"cactus{i}.ply", process=False) for i in range(19)]
        X = np.stack([np.asarray(m.vertices) for m in meshes])
        F, up = np.asarray(meshes[0].faces), (0.0, 0.0, 1.0)
    elif name == "demo":
        from transplant.demo.animation import make_demo

        d = make_demo(seed=0, n_frames=40, source_vertices=3000)
        X, F = d.source_frames, d.source_faces
        _, vecs = np.linalg.eigh(np.cov((X.reshape(-1, 3) - X.reshape(-1, 3).mean(axis=0)).T))
        up = tuple(vecs[:, 2])
    else:
        raise SystemExit(f"unknown sequence {name!r}; use horse, dance, dance-cycle, cactus or demo")
    X = np.asarray(X, dtype=np.float64)
    if frames:
        X = X[:frames]
    return X, np.asarray(F, dtype=np.int64), np.asarray(up, dtype=np.float64)


def parse_cell(text: str) -> dict:
    cams, noise, points, normals, draw = text.split(":")
    if normals not in {"yes", "no"}:
        raise SystemExit(f"cell {text!r}: normals must be yes or no")
    return dict(cameras=int(cams), noise=float(noise) / 100.0, points=int(points), normals=normals == "yes", draw=int(draw))


def cell_name(c: dict) -> str:
    return f"c{c['cameras']}_n{100 * c['noise']:g}_p{c['points']}_{'normals' if c['normals'] else 'points'}_d{c['draw']}"


def write_scans(X, F, up, cell: dict, folder: Path, seq: str) -> int:
    """Scan every frame with the cell's rig and write ``f_NNN.ply``; returns the median point count."""
    from transplant.io.meshio import write_points
    from transplant.demo.scanner import ring_cameras, scan

    seed = [zlib.crc32(seq.encode()), cell["cameras"], int(round(cell["noise"] * 1e5)), cell["points"], cell["draw"]]
    cams = ring_cameras(X, cell["cameras"], up, np.random.default_rng(seed))
    probe = len(scan(X[0], F, cams, noise=cell["noise"], normals=False, resolution=(160, 120)).points)
    w = max(16, int(160 * np.sqrt(cell["points"] / max(probe, 1))))
    folder.mkdir(parents=True, exist_ok=True)
    counts = []
    for t in range(X.shape[0]):
        s = scan(X[t], F, cams, noise=cell["noise"], rng=np.random.default_rng([*seed, t]),
                 normals=cell["normals"], resolution=(w, w * 3 // 4))
        write_points(folder / f"f_{frame_name(t, X.shape[0])}.ply", s.points, s.normals if cell["normals"] else None)
        counts.append(len(s.points))
    return int(np.median(counts))


def frame_name(t: int, n_frames: int) -> str:
    """Frame ``t``'s name: zero-padded to at least 3 digits, to the digits of the last frame on longer sequences."""
    return f"{t:0{max(3, len(str(n_frames - 1)))}d}"


def track_chunks(n_frames: int) -> list[str]:
    """The track chunk names the workflow plans for frames ``000 .. n-1`` with the shipped defaults."""
    import yaml

    from transplant.cli import config as tconfig

    frames = [frame_name(t, n_frames) for t in range(n_frames)]
    per_job = yaml.safe_load((REPO / "config" / "config.yaml").read_text())["track"]["frames_per_job"]
    size = tconfig.frames_per_job(per_job, n_frames, "track")
    parts = tconfig.chunks(frames, size, chained=True)
    return [p[0] if len(p) == 1 else f"{p[0]}-{p[-1]}" for p in parts]


def run_cell(seq: str, X, F, up, cell: dict, root: Path) -> dict:
    from transplant.io.meshio import read_mesh, write_mesh
    from transplant.geometry.mesh import bbox_diagonal

    work = root / seq / cell_name(cell)
    if work.exists():
        subprocess.run(["rm", "-rf", str(work)], check=True)
    median_points = write_scans(X, F, up, cell, work / "scans", seq)
    write_mesh(work / "template.ply", X[0], F)
    (work / "cfg.yaml").write_text(
        "datasets:\n"
        f"  {seq}:\n"
        f"    scans: {work / 'scans'}/f_{{frame}}.ply\n"
        f"    template: {work / 'template.ply'}\n"
        f"    target: {work / 'template.ply'}\n"
    )
    chunks = track_chunks(X.shape[0])
    targets = [f"results/{seq}/metrics/track/{c}.csv" for c in chunks]
    snakemake = str(Path(sys.executable).with_name("snakemake"))
    t0 = time.perf_counter()
    proc = subprocess.run(
        [snakemake, "-s", str(REPO / "Snakefile"), "--cores", "2", "--configfile", "cfg.yaml", "--quiet", "all", "--", *targets],
        cwd=work, capture_output=True, text=True,
    )
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"{seq} {cell_name(cell)}: the workflow failed:\n{proc.stderr[-3000:]}")
    import igl
    import pandas as pd

    diag = bbox_diagonal(X[0])
    err, surf, slowest = [], [], 0.0
    track_wall = 0.0
    for c in chunks:
        m = pd.read_csv(work / "results" / seq / "metrics" / "track" / f"{c}.csv", dtype={"frame": str})
        slowest = max(slowest, float(m["seconds"].max()))
        track_wall += float(pd.read_csv(work / "benchmarks" / seq / "track" / f"{c}.tsv", sep="\t")["s"].iloc[0])
        for frame in m["frame"]:
            V = read_mesh(work / "results" / seq / "track" / c / f"{frame}.ply").V
            t = int(frame)
            err.append(np.linalg.norm(V - X[t], axis=1).mean() / diag)
            d2, _, _ = igl.point_mesh_squared_distance(V, X[t], F)
            surf.append(np.sqrt(d2).mean() / diag)
    hrbf_wall = sum(
        float(pd.read_csv(p, sep="\t")["s"].iloc[0]) for p in (work / "benchmarks" / seq / "hrbf").glob("*.tsv")
    )
    err, surf = np.array(err), np.array(surf)
    k = 20 if len(err) >= 100 else 10
    return dict(
        sequence=seq, cell=cell_name(cell), **cell, frames=len(err), points_median=median_points,
        mean=100 * err.mean(), worst=100 * err.max(), worst_frame=int(np.argmax(err)), surface=100 * surf.mean(),
        drift=float(err[-k:].mean() / err[:k].mean()) if len(err) >= 2 * k else float("nan"), drift_window=k,
        track_s_per_frame=track_wall / len(err), slowest_frame_s=slowest, hrbf_s_per_frame=hrbf_wall / len(err),
        workflow_wall_s=wall,
    )


def write_tables(rows: list[dict], command: str) -> None:
    import pandas as pd

    path = OUT / "track_workflow.csv"
    old = pd.read_csv(path) if path.exists() else pd.DataFrame()
    df = pd.DataFrame(rows)
    if len(old):
        keep = ~old.set_index(["sequence", "cell"]).index.isin(df.set_index(["sequence", "cell"]).index)
        df = pd.concat([old[keep], df], ignore_index=True)
    df = df.sort_values(["sequence", "cell"]).reset_index(drop=True)
    OUT.mkdir(parents=True, exist_ok=True)
    df.to_csv(path, index=False)
    cols = ["sequence", "cell", "frames", "points_median", "mean", "worst", "surface", "drift", "track_s_per_frame", "slowest_frame_s"]
    worst = df.loc[df.groupby("sequence")["worst"].idxmax(), cols]
    lines = [
        "# Tracking through the workflow, scans as files",
        "",
        f"Last command: `{command}`",
        "",
        "Errors in % of the first frame's bounding-box diagonal; `surface` is the mean distance to the true surface; "
        "`drift` the last 10 (20 on 100+ frames) frames' mean error over the first ones'; seconds from the workflow's "
        "benchmark files (track jobs' wall over the frames) and the jobs' per-frame metrics.",
        "",
        "Every cell:",
        "",
        df[cols].to_markdown(index=False, floatfmt=".3g"),
        "",
        "Worst cell per sequence (by worst frame):",
        "",
        worst.to_markdown(index=False, floatfmt=".3g"),
        "",
    ]
    (OUT / "track_workflow.md").write_text("\n".join(lines))
    print("\n".join(lines))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="horse,cactus,demo")
    ap.add_argument("--cells", default="3:0.1:15000:no:0", help="comma-separated cameras:noise%%:points:normals:draw")
    ap.add_argument("--hard", action="store_true", help="the hard corners: " + ", ".join(HARD))
    ap.add_argument("--matrix", action="store_true", help="every cell of the capture matrix")
    ap.add_argument("--frames", type=int, help="only the first N frames of each sequence")
    ap.add_argument("--work", default="/tmp/track_workflow", help="folder of the scans and the workflow's results")
    args = ap.parse_args(argv)
    if args.matrix:
        cells = [f"{c}:{n}:{p}:{m}:{d}" for c, n, p, m, d in itertools.product((2, 3, 4), (0.05, 0.1, 0.3), (5000, 15000, 40000), ("no", "yes"), (0, 1))]
    elif args.hard:
        cells = HARD
    else:
        cells = args.cells.split(",")
    rows = []
    for seq in args.data.split(","):
        X, F, up = load_sequence(seq, args.frames)
        for text in cells:
            row = run_cell(seq, X, F, up, parse_cell(text), Path(args.work))
            print({k: (round(v, 4) if isinstance(v, float) else v) for k, v in row.items()}, flush=True)
            rows.append(row)
    write_tables(rows, " ".join(["python bench/bench_track_workflow.py", *(argv if argv is not None else sys.argv[1:])]))


if __name__ == "__main__":
    main()
