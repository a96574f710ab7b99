"""Benchmark of the template tracker (Süßmuth et al. 2010, Sec. 2): seconds per frame.

Builds the demo at two resolutions (n/4 and n vertices), scans every frame
with two cameras (scanner resolution chosen so that the two views give about
40K points per frame at the default settings), fits an HRBF per frame (not
timed: its own stage), then times :meth:`transplant.tracking.Tracker.step`
(HRBF evaluations included; their share is reported separately) and, on the
same mesh in the same run, libigl's ARAP (``arap_precomputation`` +
``arap_solve`` with 10 iterations and a few fixed handles).

Rows per mesh size:

* ``pcg``: the flip-flop's defaults (energy/move stopping test, inexact PCG);
* ``pcg-exact``: every frame runs all ``max_iterations`` flip-flop iterations
  with PCG solved to ``cg_tolerance`` (the settings before the stopping test
  and the forcing term existed: the in-run baseline);
* ``cholesky``: the exact 3n x 3n factorisation per iteration;
* ``defaults``: the tracker's defaults (prediction, coverage term, coarse
  stage where the start is off the frame, recovery, 8 iterations).

The first three run the flip-flop of Sec. 2 alone (``coarse='none'``, no
coverage term, no prediction, at most 5 iterations), the solver the speed
targets were set for.

Times are medians over the tracked frames of a run, then medians over
``--runs`` runs. Prints the ratios asked for: ours / libigl, and the cost
growth from n/4 to n vertices.

Usage::

    python bench/bench_track.py            # 15K vertices, ~40K-point scans
    python bench/bench_track.py --quick    # 4K vertices, ~12K-point scans, fewer frames
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

#: The flip-flop of Sec. 2 alone (no coarse stage, coverage term, prediction or recovery; at most
#: the paper's 5 iterations): the solver whose speed the ``pcg`` rows track.
_FLIP_FLOP = dict(coarse="none", coverage=0.0, predict=False, recover=0.0, max_iterations=5)

VARIANTS = {
    "pcg": dict(solver="pcg", **_FLIP_FLOP),
    "pcg-exact": dict(solver="pcg", energy_tolerance=0.0, cg_forcing=0.0, cg_max_iterations=200, **_FLIP_FLOP),
    "cholesky": dict(solver="cholesky", **_FLIP_FLOP),
    "defaults": dict(),
}


def _setup(n_vertices: int, n_frames: int, resolution: tuple[int, int]):
    from transplant.demo.animation import make_demo
    from transplant.implicit.hrbf import HRBF
    from transplant.demo.scanner import default_cameras, scan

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
    from transplant.geometry.mesh import bbox_diagonal
    from transplant.settings import TrackSettings
    from transplant.tracking import Tracker

    per_run, sdf_run, iters, cg, coarse, err = [], [], [], [], [], []
    diag = bbox_diagonal(X[0])
    for _ in range(runs):
        tr = Tracker(X[0], F, settings=TrackSettings(**opts))
        V = X[0]
        secs, sdf_secs = [], []
        for k, sdf in enumerate(sdfs[1:], start=1):
            r = tr.step(sdf, V)
            V = r.V
            secs.append(r.seconds)
            sdf_secs.append(r.sdf_seconds)
            iters.append(r.iterations)
            cg.append(r.cg_iterations)
            coarse.append(r.coarse_steps > 0)
            err.append(np.linalg.norm(V - X[k], axis=1).mean() / diag)
        per_run.append(np.median(secs))
        sdf_run.append(np.median(sdf_secs))
    return dict(
        sec=float(np.median(per_run)),
        sdf=float(np.median(sdf_run)),
        iters=float(np.mean(iters)),
        cg=float(np.mean(cg)),
        coarse=int(np.sum(coarse)) // runs,
        err=float(np.mean(err)),
    )


def _time_igl_arap(V, F, V_target, runs: int):
    import igl

    V = np.ascontiguousarray(V)
    F = np.ascontiguousarray(F, dtype=np.int64)
    b = np.unique(np.linspace(0, len(V) - 1, 8).astype(np.int64))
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
    p.add_argument("--frames", type=int, default=6, help="frames tracked per run (after the template frame), >= 5 for the median")
    p.add_argument("--runs", type=int, default=3)
    p.add_argument("--resolution", type=int, nargs=2, default=(448, 336), help="scanner image size per camera (448x336: ~39K points per frame)")
    p.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    p.add_argument("--quick", action="store_true", help="4K vertices, 5 frames, 256x192 scans, 1 run")
    a = p.parse_args(argv)
    if a.quick:
        a.vertices, a.frames, a.resolution, a.runs = 4000, 5, (256, 192), 1

    load = os.getloadavg()
    rows = []
    for n in (a.vertices // 4, a.vertices):
        X, F, sdfs, npts, fit = _setup(n, a.frames + 1, tuple(a.resolution))
        igl_sec = _time_igl_arap(X[0], F, X[1], a.runs)
        for name in a.variants:
            r = _time_tracker(X, F, sdfs, a.runs, **VARIANTS[name])
            rows.append(dict(n=len(X[0]), points=npts, variant=name, igl=igl_sec, hrbf_fit=fit, **r))

    print(f"load average at start: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}; at end: {os.getloadavg()[0]:.2f}")
    head = (
        f"{'vertices':>8} {'points':>7} {'variant':>10} {'s/frame':>8} {'sdf s':>7} {'rest s':>7} {'iters':>6} "
        f"{'cg/frame':>8} {'coarse':>6} {'err %':>6} {'igl ARAP s':>10} {'ratio':>6} {'HRBF fit s':>10}"
    )
    print(head)
    for r in rows:
        print(
            f"{r['n']:8d} {r['points']:7d} {r['variant']:>10} {r['sec']:8.3f} {r['sdf']:7.3f} {r['sec'] - r['sdf']:7.3f} "
            f"{r['iters']:6.1f} {r['cg']:8.1f} {r['coarse']:6d} {100 * r['err']:6.3f} {r['igl']:10.3f} "
            f"{r['sec'] / r['igl']:6.2f} {r['hrbf_fit']:10.2f}"
        )
    pick = {(r["n"], r["variant"]): r for r in rows}
    ns = sorted({r["n"] for r in rows})
    if "pcg" in a.variants:
        small, big = pick[(ns[0], "pcg")], pick[(ns[1], "pcg")]
        print(f"cost growth {small['n']} -> {big['n']} vertices (pcg): {big['sec'] / small['sec']:.2f}x (target <= 5x)")
        print(
            f"pcg per frame at n={big['n']}: {big['sec']:.3f} s (target <= 0.3 s), of which {big['sdf']:.3f} s in the HRBF; "
            f"ratio to libigl ARAP: {big['sec'] / big['igl']:.2f} (target <= 2)"
        )
        if "pcg-exact" in a.variants:
            ex = pick[(ns[1], "pcg-exact")]
            print(f"speed-up over pcg-exact at n={big['n']}: {ex['sec'] / big['sec']:.2f}x")


if __name__ == "__main__":
    main()
