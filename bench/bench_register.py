"""Benchmark: deformable registration (transplant.register) vs trimesh's nricp_sumner.

Two demo pairs (:func:`transplant.demo.animation.make_demo`): the default 3K -> 9K
vertices, and 11K -> 53K (the size of the paper's timing example: an
11K-vertex source onto a 53K-vertex target, 2.1 min there). Both methods get
the same placement (the demo's frames share one; ``transform=eye(4)``) and
are timed in the same process, alternating run by run, so machine load
affects both alike. The error is the correspondence error against the
demo's ground truth (``DemoData.true_correspondence``) as a fraction of the
target's bounding-box diagonal.

Our time excludes the target's HRBF fit (a per-target precomputation, a
separate job in the workflow); it is timed separately and the speed-up is
printed both without and with it.

Usage::

    python bench/bench_register.py            # small pair x3, big pair x1
    python bench/bench_register.py --quick    # small pair x1, no big pair
    python bench/bench_register.py --runs 5   # small pair x5, big pair x1
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from transplant.demo.animation import make_demo
from transplant.implicit.hrbf import HRBF
from transplant.geometry.mesh import bbox_diagonal, vertex_normals
from transplant.registration.register import register


def _errors(V, gt, diag):
    e = np.linalg.norm(V - gt, axis=1) / diag
    return float(e.mean()), float(np.percentile(e, 95))


def _nricp(Vs, Fs, Vt, Ft):
    import trimesh
    from trimesh.registration import nricp_sumner

    src = trimesh.Trimesh(Vs, Fs, process=False)
    tgt = trimesh.Trimesh(Vt, Ft, process=False)
    return np.asarray(nricp_sumner(src, tgt))


def bench_pair(name, n_src, factor, runs, seed=0):
    d = make_demo(seed=seed, n_frames=1, source_vertices=n_src, target_factor=factor)
    Vs = d.source_frames[d.reference_frame]
    Fs, Vt, Ft = d.source_faces, d.target_rest, d.target_faces
    gt = d.true_correspondence()
    diag = bbox_diagonal(Vt)
    T = np.eye(4)  # the demo's frames share a placement (the paper's user-given alignment)
    fit_t, ours_t, theirs_t = [], [], []
    res = Vn = None
    for _ in range(runs):
        t0 = time.perf_counter()
        sdf = HRBF.fit(Vt, vertex_normals(Vt, Ft))
        fit_t.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        res = register(Vs, Fs, Vt, Ft, target_sdf=sdf, transform=T)
        ours_t.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        Vn = _nricp(Vs, Fs, Vt, Ft)
        theirs_t.append(time.perf_counter() - t0)
    return dict(
        pair=name,
        n_src=len(Vs),
        n_tgt=len(Vt),
        runs=runs,
        fit_s=float(np.median(fit_t)),
        ours_s=float(np.median(ours_t)),
        nricp_s=float(np.median(theirs_t)),
        ours_all=ours_t,
        nricp_all=theirs_t,
        ours=_errors(res.V, gt, diag),
        coarse=_errors(res.coarse, gt, diag),
        nricp=_errors(Vn, gt, diag),
        phases=res.metrics["seconds"],
        n_nodes=res.metrics["n_nodes"],
        steps=len(res.metrics["steps"]),
    )


def report(r) -> str:
    om, op = r["ours"]
    nm, np95 = r["nricp"]
    cm, cp = r["coarse"]
    with_fit = r["ours_s"] + r["fit_s"]
    phases = ", ".join(f"{k} {v:.2f}" for k, v in r["phases"].items())
    runs = "median of %d" % r["runs"] if r["runs"] > 1 else "1 run"
    return "\n".join(
        [
            f"{r['pair']}: {r['n_src']} -> {r['n_tgt']} vertices ({runs}; {r['n_nodes']} nodes, {r['steps']} Gauss-Newton steps)",
            f"  ours          {r['ours_s']:7.2f} s   (+ target HRBF fit {r['fit_s']:.2f} s = {with_fit:.2f} s)"
            f"   error mean {100 * om:.3f}%  p95 {100 * op:.3f}%   (coarse stage {100 * cm:.3f}% / {100 * cp:.3f}%)",
            f"  nricp_sumner  {r['nricp_s']:7.2f} s"
            f"   error mean {100 * nm:.3f}%  p95 {100 * np95:.3f}%",
            f"  error ratio (ours/nricp): mean {om / nm:.2f}, p95 {op / np95:.2f}",
            f"  speed-up (nricp/ours): {r['nricp_s'] / r['ours_s']:.2f}x without the HRBF fit, {r['nricp_s'] / with_fit:.2f}x with it",
            f"  our phases (s, last run): {phases}",
            f"  all runs (s): ours {', '.join(f'{t:.2f}' for t in r['ours_all'])}; nricp {', '.join(f'{t:.2f}' for t in r['nricp_all'])}",
        ]
    )


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small pair once, skip the big pair")
    ap.add_argument("--runs", type=int, default=3, help="runs of the small pair (default 3)")
    args = ap.parse_args()
    pairs = [("demo 3K->9K", 3000, 3.0, 1 if args.quick else args.runs)]
    if not args.quick:
        pairs.append(("demo 11K->53K", 11000, 53.0 / 11.0, 1))
    for p in pairs:
        print(report(bench_pair(*p)), flush=True)
    print("errors: correspondence error / target bounding-box diagonal; times: wall clock, same process, runs alternate")


if __name__ == "__main__":
    main()
