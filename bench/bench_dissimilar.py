"""Benchmark of the transplant between shapes that differ (horse-like onto elephant-like, with truth).

The pair of :func:`transplant.demo.parts.make_parts_demo`: a walking
horse-like source and an elephant-like target with other limb proportions
and a trunk the source lacks, whose true animation is the same walk on its
own skeleton. The pipeline of the paper (Secs. 3-4) runs in-process:

1. ``register`` of the source's rest frame onto the target with the
   automatic pre-alignment (no ``transform``);
2. binding of the target to ``M_R``, the paper's rule and the rule with the
   correspondence tests (:func:`transplant.transfer.binding.bind` with the target's
   faces);
3. deformation transfer of every source frame onto ``M_R`` and the ARAP
   transfer onto the target.

Reported: whether the pre-alignment accepted (and by which test), the
registration's surface residual, the binding's counts (vertices bound, bound
to a source part they do not belong to, trunk vertices bound), and the mean
vertex error of the transplanted target against its truth per frame, in %
of the target's bounding-box diagonal (mean over frames and worst frame),
against the target left standing. Writes ``bench/out/dissimilar.md``.

Usage: ``python bench/bench_dissimilar.py [--frames 24] [--source 3000] [--target 6000]``
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from transplant.transfer.binding import bind
from transplant.transfer.retarget import DeformationTransfer
from transplant.demo.parts import make_parts_demo
from transplant.geometry.mesh import bbox_diagonal
from transplant.registration.register import register
from transplant.transfer.target import TargetTransfer

OUT = Path(__file__).resolve().parent / "out" / "dissimilar.md"


def wrong_parts(d, b) -> int:
    """Bound target vertices none of whose parts the bound source triangle has."""
    tp, sp = d.target_parts, d.source_triangle_parts()
    return sum(1 for v, t in zip(b.vertices, b.triangles) if not (tp[v] & sp[t]))


def transplant_errors(d, V0, F, MR, frame, b) -> np.ndarray:
    """Per-frame mean vertex error of the transplanted target against its truth, fraction of the diagonal."""
    diag = bbox_diagonal(d.target_rest)
    dt = DeformationTransfer(V0, F, MR, frame=frame)
    tt = TargetTransfer(d.target_rest, d.target_faces, b, MR)
    out = []
    for k, fr in enumerate(d.source_frames):
        X = tt.frame(dt.transfer(fr)).V
        out.append(np.linalg.norm(X - d.target_frames[k], axis=1).mean() / diag)
    return np.array(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=24)
    ap.add_argument("--source", type=int, default=3000)
    ap.add_argument("--target", type=int, default=6000)
    args = ap.parse_args()
    t0 = time.perf_counter()
    d = make_parts_demo(n_frames=args.frames, source_vertices=args.source, target_vertices=args.target)
    t_gen = time.perf_counter() - t0
    V0, F = d.source_frames[0], d.source_faces
    diag = bbox_diagonal(d.target_rest)
    t0 = time.perf_counter()
    r = register(V0, F, d.target_rest, d.target_faces)
    t_reg = time.perf_counter() - t0
    pre = r.metrics["prealign"]
    trunk = d.unmatched_target_vertices()
    still = np.array([np.linalg.norm(d.target_rest - T, axis=1).mean() / diag for T in d.target_frames])
    lines = [
        "# Transplant between shapes that differ: horse-like onto elephant-like (bench/bench_dissimilar.py)",
        "",
        f"Source {len(V0)} vertices, target {len(d.target_rest)} vertices ({len(trunk)} on the trunk the source "
        f"lacks), {d.n_frames} frames; generated in {t_gen:.1f} s.",
        "",
        f"- pre-alignment: accepted by `{pre['accepted_by']}`, hypothesis `{pre['hypothesis']}`, residual "
        f"{pre['residual']:.4f} of the diagonal, {pre['relative_residual']:.2f} of the worst hypothesis's",
        f"- registration: {t_reg:.1f} s, surface residual mean {100 * r.metrics['residual_mean']:.2f}% / p95 "
        f"{100 * r.metrics['residual_p95']:.2f}%",
        f"- target left standing: {100 * still.mean():.2f}% mean, {100 * still.max():.2f}% worst frame",
        "",
        "| binding | bound | wrong part | trunk bound | transplant error mean | worst frame |",
        "|---|---|---|---|---|---|",
    ]
    for label, F_T in (("paper's rule", None), ("with the correspondence tests", d.target_faces)):
        b = bind(r.V, F, d.target_rest, F_T)
        e = transplant_errors(d, V0, F, r.V, r.prealign.transform, b)
        lines.append(
            f"| {label} | {len(b)} | {wrong_parts(d, b)} | {len(np.intersect1d(b.vertices, trunk))} | "
            f"{100 * e.mean():.3f}% | {100 * e.max():.3f}% |"
        )
    text = "\n".join(lines) + "\n"
    print(text)
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(text)


if __name__ == "__main__":
    main()
