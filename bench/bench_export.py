"""Benchmark of the animation export (transplant.export.animation): file sizes, writing times, the SVD-basis glb.

1. Real data: the galloping horse of Sumner & Popović, "Deformation Transfer
   for Triangle Meshes" (SIGGRAPH 2004; 48 frames, 8431 vertices, from
   /work/shared/data/horse-gallop), written as frame PLYs and exported in
   every format by ``export_animation``; median of 3 runs per format.
2. The ``glb-pca`` basis on the same data: size and reconstruction error
   (RMS and largest vertex error, % of the bounding-box diagonal) for
   several K.
3. Growth of the per-frame glb with frames x vertices (synthetic waves on a
   sphere), against the model 12 T n + 4 T^2 bytes (one float32 xyz offset
   per vertex per frame, and a T x T weight matrix).

Usage: ``python bench/bench_export.py [--quick]``
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from transplant.export import animation as export
from transplant.io.meshio import write_mesh
from transplant.geometry.mesh import bbox_diagonal
from transplant.settings import ExportSettings

HORSE = Path(os.environ.get("TRANSPLANT_DATA", "/work/shared/data")) / "horse-gallop" / "horse-gallop.npz"


def horse(tmp: Path, frames: int | None):
    d = np.load(HORSE)
    V, F = d["vertices"].astype(np.float64), d["faces"].astype(np.int64)
    if frames:
        V = V[:frames]
    write_mesh(tmp / "rest.ply", V[0], F)
    paths = []
    for t, W in enumerate(V):
        p = tmp / "frames" / f"{t:03d}.ply"
        write_mesh(p, W, F)
        paths.append(p)
    return V, F, paths


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    print(f"load average {os.getloadavg()[0]:.2f}")
    with tempfile.TemporaryDirectory() as td:
        tmp = Path(td)
        V, F, paths = horse(tmp, 12 if args.quick else None)
        T, n = V.shape[:2]
        print(f"\n1. horse gallop: {T} frames, {n} vertices, {len(F)} faces; median of 3 runs")
        print("| format | file | MB | seconds |")
        print("|---|---|---|---|")
        for fmt in export.FORMATS:
            secs, size = [], 0
            for _ in range(3):
                t = time.perf_counter()
                res = export.export_animation(tmp / "rest.ply", paths, tmp / "out", settings=ExportSettings(formats=(fmt,), pca_components=16))
                secs.append(time.perf_counter() - t)
                size = res.bytes[fmt]
            write_s = res.seconds[fmt]
            print(f"| {fmt} | {export.FILENAMES[fmt]} | {size / 1e6:.2f} | {np.median(secs):.2f} (writing alone {write_s:.2f}) |")
        print("(seconds include reading the frame PLYs; 'writing alone' is the last run's time for the file itself)")

        diag = bbox_diagonal(V[0])
        print(f"\n2. glb-pca on the horse: size and reconstruction error (% of the diagonal {diag:.3f})")
        print("| K | MB | of per-frame glb | RMS error | largest error |")
        print("|---|---|---|---|---|")
        full = tmp / "full.glb"
        export.write_glb(full, V[0], F, V)
        for K in (4, 8, 16, 24, 32):
            if K >= T:
                continue
            b = export.morph_basis(V[0], V, K)
            p = tmp / f"pca{K}.glb"
            export.write_glb(p, V[0], F, basis=b)
            print(f"| {K} | {p.stat().st_size / 1e6:.2f} | {p.stat().st_size / full.stat().st_size:.2f} | {100 * b.rms_error / diag:.3f}% | {100 * b.max_error / diag:.3f}% |")

        for tol in (1e-3, 5e-4, 1e-4):
            b = export.morph_basis(V[0], V, T, rms_tolerance=tol * diag)
            print(f"RMS tolerance {100 * tol:.2f}% of the diagonal: K = {len(b.targets)} (RMS {100 * b.rms_error / diag:.4f}%, largest {100 * b.max_error / diag:.3f}%)")

        print("\n3. per-frame glb size and writing time against frames T x vertices n")
        print("| T | n | MB | model 12Tn + 4T^2 (MB) | seconds |")
        print("|---|---|---|---|---|")
        import trimesh

        sizes = [(40, 2562), (200, 2562), (40, 10242), (200, 10242)] if args.quick else [(40, 10242), (200, 10242), (1000, 10242), (40, 40962), (200, 40962)]
        for T_, n_ in sizes:
            sub = {2562: 4, 10242: 5, 40962: 6}[n_]
            s = trimesh.creation.icosphere(subdivisions=sub)
            S, SF = np.asarray(s.vertices), np.asarray(s.faces)
            ph = np.linspace(0, 2 * np.pi, T_)[:, None]
            frames = S[None] * (1 + 0.1 * np.sin(3 * S[None, :, 2] + ph))[..., None]
            p = tmp / "grow.glb"
            t = time.perf_counter()
            export.write_glb(p, S, SF, frames)
            dt = time.perf_counter() - t
            print(f"| {T_} | {n_} | {p.stat().st_size / 1e6:.1f} | {(12 * T_ * n_ + 4 * T_ * T_) / 1e6:.1f} | {dt:.2f} |")
            p.unlink()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
