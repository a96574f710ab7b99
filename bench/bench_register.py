"""Benchmark: deformable registration (transplant.register) vs trimesh's nricp_sumner.

Both methods get the same pre-alignment (ours, computed once per pair) and
the same pairs; the error is the correspondence error against the demo's
ground truth (``DemoData.true_correspondence``) as a fraction of the target's
bounding-box diagonal. Our time excludes the target's HRBF fit, which is
timed and reported separately (it is a per-target precomputation).

Usage::

    python bench/bench_register.py            # small pair x3, big pair x1
    python bench/bench_register.py --quick    # small pair x1, no big pair
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from transplant.demo import make_demo
from transplant.hrbf import HRBF
from transplant.mesh import bbox_diagonal, vertex_normals
from transplant.register import register
from transplant.rigid import apply_transform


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
    t0 = time.perf_counter()
    sdf = HRBF.fit(Vt, vertex_normals(Vt, Ft))
    t_fit = time.perf_counter() - t0
    T = np.eye(4)  # the demo's frames share a placement (the paper's user-given alignment)
    ours_t, ours_e = [], None
    for _ in range(runs):
        t0 = time.perf_counter()
        res = register(Vs, Fs, Vt, Ft, target_sdf=sdf, transform=T)
        ours_t.append(time.perf_counter() - t0)
        ours_e = _errors(res.V, gt, diag)
    theirs_t, theirs_e = [], None
    Vp = apply_transform(res.prealign.transform, Vs)
    for _ in range(runs):
        t0 = time.perf_counter()
        Vn = _nricp(Vp, Fs, Vt, Ft)
        theirs_t.append(time.perf_counter() - t0)
        theirs_e = _errors(Vn, gt, diag)
    return dict(
        pair=name,
        n_src=len(Vs),
        n_tgt=len(Vt),
        runs=runs,
        hrbf_fit_s=t_fit,
        ours_s=float(np.median(ours_t)),
        nricp_s=float(np.median(theirs_t)),
        ours_mean=ours_e[0],
        ours_p95=ours_e[1],
        nricp_mean=theirs_e[0],
        nricp_p95=theirs_e[1],
        phases=res.metrics["seconds"],
    )


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small pair once, skip the big pair")
    args = ap.parse_args()
    rows = [bench_pair("demo 3K->9K", 3000, 3.0, 1 if args.quick else 3)]
    if not args.quick:
        rows.append(bench_pair("demo 11K->53K", 11000, 53.0 / 11.0, 1))
    hdr = f"{'pair':16s} {'n_src':>6s} {'n_tgt':>6s} {'runs':>4s} {'hrbf fit s':>10s} {'ours s':>8s} {'nricp s':>8s} {'speedup':>7s} {'ours mean':>9s} {'ours p95':>8s} {'nricp mean':>10s} {'nricp p95':>9s} {'err ratio':>9s}"
    print(hdr)
    for r in rows:
        print(
            f"{r['pair']:16s} {r['n_src']:6d} {r['n_tgt']:6d} {r['runs']:4d} {r['hrbf_fit_s']:10.2f} {r['ours_s']:8.2f} {r['nricp_s']:8.2f} "
            f"{r['nricp_s'] / r['ours_s']:7.2f} {100 * r['ours_mean']:8.3f}% {100 * r['ours_p95']:7.3f}% {100 * r['nricp_mean']:9.3f}% "
            f"{100 * r['nricp_p95']:8.3f}% {r['ours_mean'] / r['nricp_mean']:9.2f}"
        )
    for r in rows:
        print(r["pair"], "our phases (s):", {k: round(v, 2) for k, v in r["phases"].items()})
    print("times: medians over 'runs'; ours excludes the HRBF fit (column 'hrbf fit s'); errors: correspondence error / target diagonal")


if __name__ == "__main__":
    main()
