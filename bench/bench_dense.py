"""Benchmark: HRBF fits of dense scans (50K, 500K, 5M points): time, peak memory, accuracy.

The surface is the cactus of Botsch & Sorkine 2008 (``../shared/data/cactus/
cactus0.ply``, courtesy Olga Sorkine-Hornung), Loop-subdivided twice so that
its interpolated vertex normals are a smooth ground truth. Each cloud samples
it uniformly by area with depth noise along the true normal (0.1% of the
bounding-box diagonal by default) and carries the true normals, as a
structured-light frame does; it is written as a binary PLY.

Every fit runs in a fresh process under ``/usr/bin/time -v`` (read the PLY,
estimate normals when the file has none, fit :class:`transplant.implicit.hrbf.HRBF`
with the given ``voxel``, save the .npz),
so the printed wall time and peak resident memory are those of the whole
job. Accuracy is measured on 20K held-out noise-free surface points: ``|f|``
(median and 95th percentile, % of the diagonal) and the angle between
``grad f`` and the true normal (median and 95th percentile, degrees).

Usage::

    python bench/bench_dense.py                 # 50K (every point and default), 500K, 5M (with and without normals)
    python bench/bench_dense.py --quick         # 20K and 200K only
    python bench/bench_dense.py --fit-one IN OUT [--voxel none|FRACTION]   # one job (used internally)
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

CACTUS = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "cactus" / "cactus0.ply"


def smooth_cactus(path: Path = CACTUS):
    """Vertices, faces and unit vertex normals of the twice Loop-subdivided cactus."""
    import trimesh

    from transplant.io.meshio import read_mesh
    from transplant.geometry.mesh import vertex_normals

    m = read_mesh(path)
    V, F = trimesh.remesh.subdivide_loop(m.V, m.F, iterations=2)
    return V, F, vertex_normals(V, F)


def sample(V, F, VN, n: int, noise: float, seed: int):
    """``n`` area-uniform samples with smooth normals and depth noise ``noise`` x diagonal."""
    import trimesh

    mesh = trimesh.Trimesh(V, F, process=False)
    P, fi = trimesh.sample.sample_surface(mesh, n, seed=seed)
    bary = trimesh.triangles.points_to_barycentric(V[F[fi]], P)
    N = np.einsum("nk,nkj->nj", bary, VN[F[fi]])
    N /= np.linalg.norm(N, axis=1, keepdims=True)
    diag = float(np.linalg.norm(V.max(axis=0) - V.min(axis=0)))
    rng = np.random.default_rng(seed)
    return P + rng.normal(0.0, noise * diag, size=(n, 1)) * N, N


def fit_one(src: str, out: str, voxel: str) -> None:
    """One job: read, estimate normals if the file has none, fit, save; prints the stage times."""
    from transplant.implicit.hrbf import HRBF
    from transplant.io.meshio import read_points
    from transplant.geometry.pointcloud import estimate_normals
    from transplant.settings import HrbfSettings

    t0 = time.perf_counter()
    ps = read_points(src)
    t1 = time.perf_counter()
    N = estimate_normals(ps.points) if ps.normals is None else ps.normals
    tn = time.perf_counter()
    s = HrbfSettings() if voxel == "default" else HrbfSettings(voxel=None if voxel == "none" else float(voxel))
    f = HRBF.fit(ps.points, N, source=src, settings=s)
    t2 = time.perf_counter()
    f.save(out)
    normals = "" if ps.normals is not None else f"normals estimated {tn - t1:.2f} s, "
    print(f"read {t1 - t0:.2f} s, {normals}fit {t2 - tn:.2f} s, {len(f.points)} points fitted, "
          f"{sum(len(lv.centres) for lv in f.levels)} centres")


def _timed_job(src: Path, out: Path, voxel: str) -> dict:
    cmd = ["/usr/bin/time", "-v", sys.executable, __file__, "--fit-one", str(src), str(out), "--voxel", voxel]
    res = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if res.returncode != 0:
        raise RuntimeError(f"fit of {src} failed:\n{res.stdout}\n{res.stderr}")
    wall = re.search(r"Elapsed \(wall clock\) time.*: (?:(\d+):)?(\d+):([\d.]+)", res.stderr)
    h, m, s = wall.groups()
    rss = int(re.search(r"Maximum resident set size \(kbytes\): (\d+)", res.stderr).group(1))
    return {"wall": 3600 * int(h or 0) + 60 * int(m) + float(s), "rss_gb": rss / 1024**2, "log": res.stdout.strip()}


def accuracy(path: Path, Q: np.ndarray, QN: np.ndarray, diag: float) -> dict:
    from transplant.implicit.hrbf import HRBF

    v, g = HRBF.load(path).evaluate(Q)
    cos = np.einsum("ij,ij->i", g / np.maximum(np.linalg.norm(g, axis=1, keepdims=True), 1e-300), QN)
    ang = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    a = 100.0 * np.abs(v) / diag
    return {"f_med": np.median(a), "f_p95": np.percentile(a, 95), "ang_med": np.median(ang), "ang_p95": np.percentile(ang, 95)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="20K and 200K points only")
    ap.add_argument("--noise", type=float, default=0.001, help="depth noise, fraction of the diagonal")
    ap.add_argument("--fit-one", nargs=2, metavar=("IN", "OUT"), help=argparse.SUPPRESS)
    ap.add_argument("--voxel", default="default", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.fit_one:
        fit_one(*args.fit_one, args.voxel)
        return
    V, F, VN = smooth_cactus()
    diag = float(np.linalg.norm(V.max(axis=0) - V.min(axis=0)))
    Q, QN = sample(V, F, VN, 20_000, 0.0, seed=99)
    # (points, voxel, normals in the file)
    runs = [(20_000, "none", True), (20_000, "default", True), (200_000, "default", True), (200_000, "default", False)]
    if not args.quick:
        runs = [(50_000, "none", True), (50_000, "default", True), (500_000, "default", True),
                (5_000_000, "default", True), (5_000_000, "default", False)]
    print(f"cactus (Loop x2, {len(V)} vertices), depth noise {100 * args.noise:g}% of the diagonal, "
          f"{os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}")
    print(f"{'points':>9} {'voxel':>15} | {'wall s':>7} {'peak GB':>7} | {'|f| med %':>9} {'|f| p95 %':>9} | "
          f"{'angle med':>9} {'angle p95':>9} | job")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for n, voxel, with_normals in runs:
            src = tmp / f"scan_{n}{'' if with_normals else '_no_normals'}.ply"
            if not src.exists():
                from transplant.io.meshio import write_points

                P, N = sample(V, F, VN, n, args.noise, seed=1)
                write_points(src, P, N if with_normals else None)
                del P, N
            out = tmp / f"fit_{n}_{voxel}_{with_normals}.npz"
            job = _timed_job(src, out, voxel)
            acc = accuracy(out, Q, QN, diag)
            label = ("every pt" if voxel == "none" else voxel) + ("" if with_normals else ", no N")
            print(f"{n:>9} {label:>15} | {job['wall']:7.2f} {job['rss_gb']:7.2f} | {acc['f_med']:9.4f} {acc['f_p95']:9.4f} | "
                  f"{acc['ang_med']:9.2f} {acc['ang_p95']:9.2f} | {job['log']}", flush=True)


if __name__ == "__main__":
    main()
