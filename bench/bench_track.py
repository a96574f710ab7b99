"""Benchmark of the template tracker (Süßmuth et al. 2010, Sec. 2): seconds per frame.

Builds the demo at two resolutions (n/4 and n vertices), scans every frame
with two cameras, fits an HRBF per frame (not timed: its own stage), then
times :meth:`transplant.track.Tracker.step` (HRBF evaluations included) and,
on the same mesh, libigl's ARAP (``arap_precomputation`` + ``arap_solve``
with 10 iterations and a few fixed handles). Prints a table of medians over
``--runs`` repetitions and the ratios asked for: ours / libigl, and the cost
growth from n/4 to n vertices.

Usage::

    python bench/bench_track.py            # 15K vertices, ~40K-point scans
    python bench/bench_track.py --quick    # 4K vertices, fewer frames
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def _setup(n_vertices: int, n_frames: int, resolution: tuple[int, int]):
    from transplant.demo import make_demo
    from transplant.hrbf import HRBF
    from transplant.scanner import default_cameras, scan

    d = make_demo(seed=0, n_frames=n_frames, source_vertices=n_vertices, duration=40)
    X, F = d.source_frames, d.source_faces
    cams = default_cameras(X.reshape(-1, 3), n=2)
    rng = np.random.default_rng(7)
    scans = [scan(X[k], F, cams, noise=0.001, rng=rng, normals=True, resolution=resolution) for k in range(n_frames)]
    t = time.perf_counter()
    sdfs = [HRBF.fit(s.points, s.normals) for s in scans]
    fit = (time.perf_counter() - t) / n_frames
    return X, F, sdfs, int(np.mean([len(s.points) for s in scans])), fit


def _time_tracker(X, F, sdfs, runs: int, **opts):
    from transplant.track import Tracker

    per_run, iters, cg = [], [], []
    for _ in range(runs):
        tr = Tracker(X[0], F, **opts)
        V = X[0]
        secs = []
        for sdf in sdfs[1:]:
            r = tr.step(sdf, V)
            V = r.V
            secs.append(r.seconds)
            iters.append(r.iterations)
            cg.append(r.cg_iterations)
        per_run.append(np.mean(secs))
    return float(np.median(per_run)), float(np.mean(iters)), float(np.mean(cg))


def _time_igl_arap(V, F, V_target, runs: int):
    import igl

    V = np.ascontiguousarray(V)
    F = np.ascontiguousarray(F, dtype=np.int64)
    b = np.unique(np.linspace(0, len(V) - 1, 8).astype(np.int32))
    bc = np.ascontiguousarray(V_target[b])
    out = []
    for _ in range(runs):
        t = time.perf_counter()
        data = igl.ARAPData()
        data.max_iter = 10
        igl.arap_precomputation(V, F, 3, b, data)
        U = np.array(V, copy=True)
        U = igl.arap_solve(bc, data, U)
        out.append(time.perf_counter() - t)
    return float(np.median(out))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--vertices", type=int, default=15000)
    p.add_argument("--frames", type=int, default=6, help="frames tracked per run (after the template frame)")
    p.add_argument("--runs", type=int, default=3)
    p.add_argument("--resolution", type=int, nargs=2, default=(512, 384), help="scanner image size per camera")
    p.add_argument("--quick", action="store_true", help="4K vertices, 3 frames, 256x192 scans")
    a = p.parse_args(argv)
    if a.quick:
        a.vertices, a.frames, a.resolution = 4000, 3, (256, 192)

    rows = []
    for n in (a.vertices // 4, a.vertices):
        X, F, sdfs, npts, fit = _setup(n, a.frames + 1, tuple(a.resolution))
        for solver in ("pcg", "cholesky"):
            sec, it, cg = _time_tracker(X, F, sdfs, a.runs, solver=solver)
            rows.append(dict(n=len(X[0]), points=npts, solver=solver, sec=sec, iters=it, cg=cg, hrbf_fit=fit))
        rows[-1]["igl"] = rows[-2]["igl"] = _time_igl_arap(X[0], F, X[1], a.runs)

    print(f"{'vertices':>8} {'points':>7} {'solver':>9} {'s/frame':>8} {'iters':>6} {'cg/frame':>8} {'igl ARAP s':>10} {'ratio':>6} {'HRBF fit s':>10}")
    for r in rows:
        print(
            f"{r['n']:8d} {r['points']:7d} {r['solver']:>9} {r['sec']:8.3f} {r['iters']:6.1f} {r['cg']:8.1f} "
            f"{r['igl']:10.3f} {r['sec'] / r['igl']:6.2f} {r['hrbf_fit']:10.2f}"
        )
    small, big = rows[0], rows[2]
    print(f"cost growth n/4 -> n (pcg): {big['sec'] / small['sec']:.2f}x (target <= 5x)")
    print(f"pcg per frame at n={big['n']}: {big['sec']:.3f} s (target <= 0.3 s); ratio to libigl ARAP: {big['sec'] / big['igl']:.2f} (target <= 2)")


if __name__ == "__main__":
    main()
