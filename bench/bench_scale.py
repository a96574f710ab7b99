"""Benchmark: the dense-target transfer (paper Sec. 4.2) at production size: set-up once, seconds per frame, peak memory.

The animation is the galloping horse of Sumner & Popović (SIGGRAPH 2004;
``../shared/data/horse-gallop``, 48 frames of 8431 vertices), given with its
alignment: its first frame is ``M_R`` and every frame is a retargeted frame.
The target is the horse remeshed isotropically to about 42K vertices
(pymeshlab) and Loop-subdivided (trimesh) ``--levels`` times: 672K vertices
after two levels, 2.7M after three. Targets and bindings are cached in
``bench/out/scale/``.

Each job runs as the workflow runs it, one process under ``/usr/bin/time -v``
(wall time, peak resident memory), with ``--threads=1``:
``transplant transfer-setup`` (the rule that runs once per target) and
``transplant transplant --setup=...`` over ``--frames`` frames (one chunk
job; its metrics give the seconds of each frame, reading the frame and
writing the target's PLY included, and its log the seconds it took to read
the set-up). ``--no-setup-job`` runs the transplant job without the stored
set-up as well (each chunk job factorising the system itself, as before).

The binding is :func:`transplant.transfer.binding.bind` without the target's faces
(the paper's rule) unless ``--bind-faces``: the correspondence tests take
tens of minutes at this size (the binding is its own job, not measured here).

Usage::

    python bench/bench_scale.py                      # 672K vertices, 48 frames
    python bench/bench_scale.py --levels 2 3 --frames 48 8
"""

from __future__ import annotations

import argparse
import csv
import re
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np


HERE = Path(__file__).resolve().parent
HORSE = HERE.parents[0] / ".." / "shared" / "data" / "horse-gallop" / "horse-gallop.npz"
CACHE = HERE / "out" / "scale"
CLI = [sys.executable, "-m", "transplant.cli"]


def timed(cmd: list[str]) -> tuple[float, float, float]:
    """Wall seconds, CPU seconds (user + system) and peak resident MB of ``cmd``, from ``/usr/bin/time -v``.

    On a shared machine the CPU seconds are the job's own cost; the wall time includes waiting for a core.
    """
    proc = subprocess.run(["/usr/bin/time", "-v", *cmd], capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed:\n{proc.stderr[-3000:]}")
    field = {k.strip(): v.strip() for k, v in (ln.rsplit(": ", 1) for ln in proc.stderr.splitlines() if ": " in ln)}
    wall = field["Elapsed (wall clock) time (h:mm:ss or m:ss)"]
    seconds = sum(float(x) * 60**i for i, x in enumerate(reversed(wall.split(":"))))
    cpu = float(field["User time (seconds)"]) + float(field["System time (seconds)"])
    return seconds, cpu, int(field["Maximum resident set size (kbytes)"]) / 1024


def base_target() -> tuple[np.ndarray, np.ndarray]:
    """The horse's first frame remeshed isotropically to about 42K vertices (cached)."""
    path = CACHE / "base.npz"
    if not path.exists():
        import pymeshlab

        z = np.load(HORSE)
        ms = pymeshlab.MeshSet()
        ms.add_mesh(pymeshlab.Mesh(z["vertices"][0].astype(np.float64), z["faces"].astype(np.int64)))
        ms.meshing_isotropic_explicit_remeshing(targetlen=pymeshlab.PercentageValue(0.344), iterations=4)
        m = ms.current_mesh()
        CACHE.mkdir(parents=True, exist_ok=True)
        np.savez(path, V=m.vertex_matrix(), F=m.face_matrix())
    z = np.load(path)
    return z["V"].astype(np.float64), z["F"].astype(np.int64)


def prepare(level: int, frames: int, bind_faces: bool) -> dict:
    """Target, ``M_R``, frames and binding files of a level (written once into the cache)."""
    import trimesh

    from transplant.transfer.binding import bind
    from transplant.io.meshio import write_mesh

    z = np.load(HORSE)
    F_R = z["faces"].astype(np.int64)
    anim = z["vertices"].astype(np.float64)
    d = CACHE / f"level{level}"
    (d / "frames").mkdir(parents=True, exist_ok=True)
    files = {"target": d / "target.ply", "registered": d / "registered.ply",
             "binding": d / ("binding_faces.npz" if bind_faces else "binding.npz"),
             "frames": [d / "frames" / f"{i:03d}.ply" for i in range(frames)]}
    if not files["target"].exists():
        V, F = trimesh.remesh.subdivide_loop(*base_target(), iterations=level)
        write_mesh(files["target"], V, F)
    write_mesh(files["registered"], anim[0], F_R)
    for i, f in enumerate(files["frames"]):
        if not f.exists():
            write_mesh(f, anim[i % len(anim)], F_R)
    if not files["binding"].exists():
        T = workflow_mesh(files["target"])
        t = time.perf_counter()
        b = bind(anim[0], F_R, T.V, T.F if bind_faces else None)
        b.save(files["binding"])
        print(f"level {level}: bound {len(b.vertices)} of {len(T.V)} vertices in {time.perf_counter() - t:.1f} s", flush=True)
    return files


def workflow_mesh(path: Path):
    """The target as the stage commands read it: welded along seams (:meth:`transplant.io.asset.Asset.mesh`)."""
    from transplant.io.asset import read_asset

    return read_asset(path, attributes=False).mesh()


def transplant_job(files: dict, out: Path, setup: Path | None) -> dict:
    """One transplant chunk job under /usr/bin/time -v: wall, peak MB, per-frame seconds and iterations."""
    out.mkdir(parents=True, exist_ok=True)
    log = out / "job.log"
    cmd = [*CLI, "transplant", f"--target={files['target']}", f"--binding={files['binding']}",
           f"--registered={files['registered']}", *(f"--input={f}" for f in files["frames"]),
           *(f"--out={out / f.name}" for f in files["frames"]), f"--metrics={out / 'metrics.csv'}", "--threads=1"]
    if setup is not None:
        cmd.append(f"--setup={setup}")
    wall, cpu, mb = timed(["bash", "-c", " ".join(f"'{c}'" for c in cmd) + f" 2> '{log}'"])
    with open(out / "metrics.csv") as fh:
        rows = list(csv.DictReader(fh))
    secs = [float(r["seconds"]) for r in rows]
    its = [int(r["iterations"]) for r in rows]
    m = re.search(r"transfer set up in ([\d.]+) s", log.read_text())
    return {"wall": wall, "cpu": cpu, "mb": mb, "setup_s": float(m.group(1)) if m else float("nan"), "seconds": secs, "iterations": its}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--levels", type=int, nargs="+", default=[2], help="Loop subdivision levels of the 42K-vertex base")
    ap.add_argument("--frames", type=int, nargs="+", default=[48], help="frames of the transplant job, one entry per level")
    ap.add_argument("--bind-faces", action="store_true", help="bind with the target's faces (the workflow's binding)")
    ap.add_argument("--no-setup-job", action="store_true", help="also run the transplant job without the stored set-up")
    ap.add_argument("--out", default=str(HERE / "out" / "scale.md"))
    args = ap.parse_args(argv)
    frames = args.frames + [args.frames[-1]] * (len(args.levels) - len(args.frames))
    load = Path("/proc/loadavg").read_text().split()[0]
    lines = [
        "| target vertices | driving | set-up job: wall (CPU), peak | transplant job: frames, wall (CPU), peak | set-up read | per frame: median, max | iterations |",
        "|---|---|---|---|---|---|---|",
    ]
    from transplant.transfer.binding import Binding

    for level, n in zip(args.levels, frames):
        files = prepare(level, n, args.bind_faces)
        nt = len(workflow_mesh(files["target"]).V)
        nc = len(Binding.load(files["binding"]).vertices)
        setup = CACHE / f"level{level}" / "transfer.npz"
        s_wall, s_cpu, s_mb = timed([*CLI, "transfer-setup", f"--target={files['target']}", f"--binding={files['binding']}",
                              f"--out={setup}", "--threads=1"])
        print(f"{nt} vertices: set-up job {s_wall:.1f} s ({s_cpu:.1f} s CPU), {s_mb:.0f} MB", flush=True)
        runs = [("stored set-up", transplant_job(files, CACHE / f"level{level}" / "out", setup))]
        if args.no_setup_job:
            runs.append(("set-up in the job", transplant_job(files, CACHE / f"level{level}" / "out_nosetup", None)))
        for name, r in runs:
            secs = r["seconds"]
            print(f"  {name}: {r['wall']:.1f} s ({r['cpu']:.1f} s CPU), {r['mb']:.0f} MB, set-up {r['setup_s']:.2f} s, per frame median "
                  f"{statistics.median(secs):.2f} s max {max(secs):.2f} s", flush=True)
            lines.append(
                f"| {nt:,} | {nc:,} | {s_wall:.1f} s ({s_cpu:.1f} s), {s_mb / 1024:.2f} GB | {name}: {len(secs)}, "
                f"{r['wall']:.1f} s ({r['cpu']:.1f} s), "
                f"{r['mb'] / 1024:.2f} GB | {r['setup_s']:.2f} s | {statistics.median(secs):.2f} s, {max(secs):.2f} s | "
                f"{min(r['iterations'])}-{max(r['iterations'])} (median {statistics.median(r['iterations']):g}) |"
            )
    text = "\n".join([
        f"`python bench/bench_scale.py {' '.join(argv if argv is not None else sys.argv[1:])}`; load average {load} at the start; "
        "every job single-threaded (`--threads=1`), wall, CPU (user + system) and peak memory from `/usr/bin/time -v`; "
        "per-frame seconds (wall) from the job's metrics (reading the frame, transfer, writing the target PLY).",
        "",
        *lines,
        "",
    ])
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
