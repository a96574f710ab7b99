"""Benchmark: a FAUST-size registration job, ours against trimesh's nricp_sumner in the same run.

The pair: the demo source with 6890 vertices (FAUST's template size) onto the
demo target with its own triangulation of 10000 vertices (another creature of
the same kind, same pose), no ``target_transform``: the automatic
pre-alignment runs, as in a ``register`` job without a given alignment.
Our time is the whole :func:`transplant.registration.register.register` call with the
target's HRBF fit (the job's work); its phases are printed from the
result's ``metrics['seconds']``. ``nricp_sumner`` gets the pair in the
placement our pre-alignment found (it has no pre-alignment of its own), so
its time excludes that step. The error is the correspondence error against
``DemoData.true_correspondence`` in % of the target's diagonal. Runs
alternate between the two methods so machine load affects both alike;
medians over ``--runs``.

Usage::

    python bench/bench_register_faust.py             # 3 runs
    python bench/bench_register_faust.py --runs 1
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from transplant.demo.animation import make_demo
from transplant.implicit.hrbf import HRBF
from transplant.geometry.mesh import bbox_diagonal, vertex_normals
from transplant.registration.register import register
from transplant.geometry.rigid import apply_transform


def _errors(V, gt, diag):
    e = np.linalg.norm(V - gt, axis=1) / diag
    return 100 * float(e.mean()), 100 * float(np.percentile(e, 95))


def _nricp(Vs, Fs, Vt, Ft):
    import trimesh
    from trimesh.registration import nricp_sumner

    return np.asarray(nricp_sumner(trimesh.Trimesh(Vs, Fs, process=False), trimesh.Trimesh(Vt, Ft, process=False)))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-nricp", action="store_true", help="time ours only")
    args = ap.parse_args(argv)
    d = make_demo(seed=args.seed, n_frames=1, source_vertices=6890, target_factor=10000 / 6890)
    Vs, Fs = d.source_frames[d.reference_frame], d.source_faces
    Vt, Ft = d.target_rest, d.target_faces
    gt = d.true_correspondence()
    diag = bbox_diagonal(Vt)
    print(f"load average {os.getloadavg()[0]:.1f}; {len(Vs)} -> {len(Vt)} vertices, no target_transform")
    ours, theirs, phases, res, Vn = [], [], [], None, None
    for _ in range(args.runs):
        t = time.perf_counter()
        sdf = HRBF.fit(Vt, vertex_normals(Vt, Ft))
        res = register(Vs, Fs, Vt, Ft, target_sdf=sdf)
        ours.append(time.perf_counter() - t)
        phases.append(dict(res.metrics["seconds"], hrbf_fit=ours[-1] - res.metrics["seconds"]["total"]))
        if not args.no_nricp:
            Vp = apply_transform(res.prealign.transform, Vs)
            t = time.perf_counter()
            Vn = _nricp(Vp, Fs, Vt, Ft)
            theirs.append(time.perf_counter() - t)
    e_ours = _errors(res.V, gt, diag)
    print("| | ours (whole register job) | nricp_sumner (from our pre-alignment) |")
    print("|---|---|---|")
    if theirs:
        e_n = _errors(Vn, gt, diag)
        print(f"| correspondence error mean / p95 | {e_ours[0]:.2f}% / {e_ours[1]:.2f}% | {e_n[0]:.2f}% / {e_n[1]:.2f}% |")
        print(f"| seconds (median of {args.runs}) | {np.median(ours):.2f} | {np.median(theirs):.2f} |")
        print(f"speed-up {np.median(theirs) / np.median(ours):.2f}x (runs: {', '.join(f'{b / a:.2f}' for a, b in zip(ours, theirs))})")
    else:
        print(f"| correspondence error mean / p95 | {e_ours[0]:.2f}% / {e_ours[1]:.2f}% | |")
        print(f"| seconds (median of {args.runs}) | {np.median(ours):.2f} | |")
    keys = ["hrbf_fit", "prealign", "graph", "coarse", "final_warp"]
    print("phases (median s): " + ", ".join(f"{k} {np.median([p.get(k, np.nan) for p in phases]):.2f}" for k in keys))


if __name__ == "__main__":
    main()
