"""Benchmark of retargeting and transfer (paper Sec. 4): accuracy against naive transfer, speed.

Accuracy (the demo, ideal registration M_R = true correspondence): errors of
deformation transfer and of the naive transfer of Fig. 7 (source vertex
displacements copied), per group of frames, at two levels:

* retargeted M_R frames against the target's own true animation sampled at
  the corresponding points;
* the final transplanted target against ``d.target_frames``.

Each group is described by the source's deformation: the angle of its rigid
part, the mean rotation of the triangles relative to that rigid part (bending)
and the mean |log area ratio| of its triangles (stretching / shrinking).

Speed: one-off set-up costs (factorisations, binding) and per-frame medians of
retargeting at 15K source vertices and of the transplant at 90K target
vertices. ``--quick`` uses smaller sizes.

Usage: ``python bench/bench_transfer.py [--quick]``
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from transplant.transfer.binding import bind
from transplant.transfer.retarget import DeformationTransfer, _rigid_fits, naive_transfer
from transplant.demo.animation import make_demo
from transplant.geometry.mesh import bbox_diagonal
from transplant.transfer.target import TargetTransfer


def _median_time(fn, repeats=3):
    times, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), out


def _true_positions_on_target(d, points):
    """Target's true animation at surface points ``points`` of its rest pose, (T, n, 3)."""
    import igl

    F = np.ascontiguousarray(d.target_faces, dtype=np.int64)
    _, I, C = igl.point_mesh_squared_distance(np.ascontiguousarray(points), d.target_rest, F)
    tri = F[I]
    W = igl.barycentric_coordinates(C, d.target_rest[tri[:, 0]], d.target_rest[tri[:, 1]], d.target_rest[tri[:, 2]])
    return np.einsum("nk,tnka->tna", W, d.target_frames[:, tri])


def _source_descriptors(d):
    """Per frame: rigid angle (deg), bending (deg), mean |log area ratio| of the source."""
    from transplant.transfer.retarget import triangle_frames

    V0, F = d.source_frames[d.reference_frame], d.source_faces
    inv0 = np.linalg.inv(triangle_frames(V0, F))
    a0 = np.linalg.norm(np.cross(V0[F[:, 1]] - V0[F[:, 0]], V0[F[:, 2]] - V0[F[:, 0]]), axis=1)
    w = np.bincount(F.ravel(), weights=np.repeat(a0, 3), minlength=len(V0))
    labels = np.zeros(len(V0), dtype=np.int64)
    rows = []
    for Vt in d.source_frames:
        R, _ = _rigid_fits(V0, Vt, w, labels, 1)
        G = triangle_frames(Vt, F) @ inv0
        U, _, Wt = np.linalg.svd(G)
        Rj = U @ Wt  # rotational part of each triangle's gradient
        rel = np.einsum("ba,nbc->nac", R[0], Rj)
        cosang = np.clip((np.trace(rel, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0)
        at = np.linalg.norm(np.cross(Vt[F[:, 1]] - Vt[F[:, 0]], Vt[F[:, 2]] - Vt[F[:, 0]]), axis=1)
        rigid = np.degrees(np.arccos(np.clip((np.trace(R[0]) - 1.0) / 2.0, -1.0, 1.0)))
        rows.append((rigid, np.degrees(np.arccos(cosang)).mean(), np.abs(np.log(at / a0)).mean()))
    return np.array(rows)


def accuracy(source_vertices: int, n_frames: int, groups: int) -> None:
    d = make_demo(seed=0, n_frames=n_frames, source_vertices=source_vertices)
    V0, F = d.source_frames[d.reference_frame], d.source_faces
    MR = d.true_correspondence()
    dt = DeformationTransfer(V0, F, MR)
    b = bind(MR, F, d.target_rest)
    truth_R = _true_positions_on_target(d, MR)
    diag = bbox_diagonal(d.target_rest)
    tt_dt = TargetTransfer(d.target_rest, d.target_faces, b, MR)
    tt_nv = TargetTransfer(d.target_rest, d.target_faces, b, MR)
    err = np.zeros((d.n_frames, 4))
    for t, frame in enumerate(d.source_frames):
        Y = dt.transfer(frame)
        N = naive_transfer(V0, MR, frame)
        err[t, 0] = np.linalg.norm(Y - truth_R[t], axis=1).mean() / diag
        err[t, 1] = np.linalg.norm(N - truth_R[t], axis=1).mean() / diag
        err[t, 2] = np.linalg.norm(tt_dt.frame(Y).V - d.target_frames[t], axis=1).mean() / diag
        err[t, 3] = np.linalg.norm(tt_nv.frame(N).V - d.target_frames[t], axis=1).mean() / diag
    desc = _source_descriptors(d)
    print(f"\n## Accuracy: demo, {len(V0)} source / {len(d.target_rest)} target vertices, {d.n_frames} frames")
    print("mean vertex error in % of the target bbox diagonal; DT = deformation transfer, naive = Fig. 7")
    print(f"{'frames':>9} {'rigid°':>7} {'bend°':>6} {'|log A|':>8} | {'M_R DT':>7} {'naive':>7} | {'target DT':>9} {'naive':>7}")
    for idx in np.array_split(np.arange(d.n_frames), groups):
        e, g = err[idx].mean(axis=0) * 100, desc[idx].mean(axis=0)
        print(
            f"{idx[0]:>4}-{idx[-1]:<4} {g[0]:7.1f} {g[1]:6.1f} {g[2]:8.4f} | {e[0]:7.3f} {e[1]:7.3f} | {e[2]:9.3f} {e[3]:7.3f}"
        )
    e = err.mean(axis=0) * 100
    print(f"{'all':>9} {'':7} {'':6} {'':8} | {e[0]:7.3f} {e[1]:7.3f} | {e[2]:9.3f} {e[3]:7.3f}")


def speed(source_vertices: int, target_factor: float, n_frames: int) -> None:
    d = make_demo(seed=0, n_frames=n_frames, source_vertices=source_vertices, target_factor=target_factor)
    V0, F = d.source_frames[0], d.source_faces
    MR = d.true_correspondence()
    t_dt, dt = _median_time(lambda: DeformationTransfer(V0, F, MR))
    per, Ys = [], []
    for rep in range(3):
        for frame in d.source_frames:
            t0 = time.perf_counter()
            Y = dt.transfer(frame)
            per.append(time.perf_counter() - t0)
            if rep == 0:
                Ys.append(Y)
    t_bind, b = _median_time(lambda: bind(MR, F, d.target_rest))
    t_tt, tt = _median_time(lambda: TargetTransfer(d.target_rest, d.target_faces, b, MR))
    secs, its = [], []
    for rep in range(3):
        tt.reset()
        for Y in Ys:
            r = tt.frame(Y)
            secs.append(r.seconds)
            its.append(r.iterations)
    print(f"\n## Speed: {len(V0)} source vertices, {len(d.target_rest)} target vertices, {n_frames} frames x 3 passes")
    print(f"retargeting set-up (system + factorisation): {t_dt * 1e3:8.1f} ms")
    print(f"retargeting per frame (median):              {np.median(per) * 1e3:8.2f} ms   (target <= 20 ms at 15K)")
    print(f"binding (once):                              {t_bind * 1e3:8.1f} ms   ({len(b)} driving vertices)")
    print(f"transfer set-up (weights + factorisation):   {t_tt * 1e3:8.1f} ms")
    print(f"transfer per frame (median):                 {np.median(secs) * 1e3:8.1f} ms   (target <= 500 ms at 90K)")
    print(f"  ARAP global steps per frame: median {np.median(its):.0f}, max {np.max(its)}")


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small sizes for a fast check")
    args = parser.parse_args(argv)
    if args.quick:
        accuracy(source_vertices=1000, n_frames=16, groups=4)
        speed(source_vertices=3000, target_factor=3.0, n_frames=6)
    else:
        accuracy(source_vertices=3000, n_frames=40, groups=5)
        speed(source_vertices=15000, target_factor=6.0, n_frames=12)


if __name__ == "__main__":
    main()
