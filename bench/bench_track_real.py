"""Tracking accuracy and speed on real captured motion, one row per tracker setting.

Three sequences with per-vertex ground truth, each scanned by the virtual
scanner (:mod:`transplant.demo.scanner`, 0.1% depth noise) and tracked from the
true first frame:

* ``horse``: horse-gallop (Sumner & Popović 2004; ``../shared/data``), all
  48 frames, 8431 vertices; legs move 10-23% of the diagonal between frames.
  3 cameras framing the whole sequence, points only: the normals of the
  HRBF fit are PCA normals (:func:`transplant.geometry.pointcloud.estimate_normals`)
  turned towards the camera that saw the point.
* ``horse10k``: horse-gallop with its longest edges split at their
  midpoints (no two in one triangle) to 10000 vertices, scanned the same
  way: the speed target's vertex count on the same fast motion.
* ``cactus``: the 19 cactus poses (Botsch & Sorkine 2008, courtesy Olga
  Sorkine-Hornung), as in ``tests/test_track.py``: 3 cameras framing each
  pose, the scanner's normals.
* ``demo``: the 40-frame demo with 3000 vertices, 2 cameras, the scanner's
  normals, as in ``tests/test_track.py::test_demo_tracking_with_hrbf``.

The HRBF fits are cached under ``--cache`` (default ``/tmp/trackbench``), so
variants and reruns only pay for the tracking. Per variant and sequence the
table gives the mean vertex error over frames (% of the first frame's
bounding-box diagonal), the worst frame, the drift ratio (mean of the last 10
frames over the first 10; last / first 5 on the 19-frame cactus) and the
median and mean seconds per frame (``Tracker.step``, coarse stage included),
the fraction of frames on which the coarse stage ran and on which it was
retried with the full schedule, and the fraction started from the prediction.

Usage::

    python bench/bench_track_real.py                       # defaults on all three
    python bench/bench_track_real.py --data horse --variants default,none
    python bench/bench_track_real.py --list                # the variants
    python bench/bench_track_real.py --seeds 7,8,9         # three scan-noise draws: median and range
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"
if not SHARED.exists():
    SHARED = Path("/work/shared/data")

#: Tracker settings compared, by name; ``default`` is the shipped defaults.
VARIANTS: dict[str, dict] = {
    "default": {},
    "paper": dict(coarse="none", predict=False, coverage=0.0, recover=0.0, max_iterations=5),
    "no-predict": dict(predict=False),
    "no-coverage": dict(coverage=0.0),
    "coarse-none": dict(coarse="none"),
    "coarse-graph": dict(coarse="graph"),
    "no-recover": dict(recover=0.0),
    "iterations-5": dict(max_iterations=5),
}




def _load_horse():
    z = np.load(SHARED / "horse-gallop" / "horse-gallop.npz")
    return z["vertices"].astype(np.float64), z["faces"].astype(np.int64)


def _split_edges(X: np.ndarray, F: np.ndarray, n_new: int) -> tuple[np.ndarray, np.ndarray]:
    """Split the ``n_new`` longest edges of frame 0 (no two in one face) at their midpoints, in every frame.

    The sequence keeps one vertex order and its ground truth (a new vertex is
    its edge's midpoint in every frame); used to measure the tracker at a
    given vertex count on the same motion.
    """
    E = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    E, inverse = np.unique(E, axis=0, return_inverse=True)
    face_edges = inverse.reshape(3, -1).T  # (m, 3): edge of (0,1), (1,2), (2,0)
    length = np.linalg.norm(X[0, E[:, 0]] - X[0, E[:, 1]], axis=1)
    used = np.zeros(len(F), dtype=bool)
    faces_of = [[] for _ in range(len(E))]
    for f, row in enumerate(face_edges):
        for e in row:
            faces_of[e].append(f)
    chosen = []
    for e in np.argsort(-length, kind="stable"):
        if len(chosen) == n_new:
            break
        fs = faces_of[e]
        if not used[fs].any():
            used[fs] = True
            chosen.append(e)
    n = X.shape[1]
    mid = {int(e): n + k for k, e in enumerate(chosen)}
    faces = []
    for f, (a, b, c) in enumerate(F):
        split = [(k, mid[int(face_edges[f, k])]) for k in range(3) if int(face_edges[f, k]) in mid]
        if not split:
            faces.append((a, b, c))
            continue
        k, m = split[0]
        a, b, c = np.roll([a, b, c], -k)  # the split edge is (a, b)
        faces += [(a, m, c), (m, b, c)]
    ends = E[chosen]
    X2 = np.concatenate([X, 0.5 * (X[:, ends[:, 0]] + X[:, ends[:, 1]])], axis=1)
    return X2, np.asarray(faces, dtype=np.int64)


def _load_horse10k():
    X, F = _load_horse()
    return _split_edges(X, F, 10000 - X.shape[1])


def _load_cactus():
    from transplant.io.meshio import read_mesh

    D = SHARED / "cactus"
    X = np.stack([read_mesh(D / f"cactus{k}.ply").V for k in range(19)])
    return X, read_mesh(D / "cactus0.ply").F


def _load_demo():
    from transplant.demo.animation import make_demo

    d = make_demo(seed=0, n_frames=40, source_vertices=3000)
    return d.source_frames, d.source_faces


def sequence(name: str, cache: Path, seed: int = 7):
    """Frames ``X`` (T, n, 3), faces ``F`` and one HRBF per frame (fitted once, then read from ``cache``).

    ``seed`` draws the scanner's depth noise; seed 7 is the reference scan set.
    """
    from transplant.implicit.hrbf import HRBF
    from transplant.geometry.pointcloud import estimate_normals
    from transplant.demo.scanner import default_cameras, scan

    X, F = {"horse": _load_horse, "horse10k": _load_horse10k, "cactus": _load_cactus, "demo": _load_demo}[name]()
    folder = cache / (name if seed == 7 else f"{name}-seed{seed}")
    folder.mkdir(parents=True, exist_ok=True)
    paths = [folder / f"hrbf_{k:03d}.npz" for k in range(len(X))]
    if all(p.exists() for p in paths):
        return X, F, [HRBF.load(p) for p in paths]
    rng = np.random.default_rng(seed)
    sdfs = []
    for k in range(len(X)):
        if name in ("horse", "horse10k"):
            cams = default_cameras(X.reshape(-1, 3), n=3)
            s = scan(X[k], F, cams, noise=0.001, rng=rng, normals=False)
            N = estimate_normals(s.points, viewpoint=s.viewpoints)
        elif name == "cactus":
            s = scan(X[k], F, default_cameras(X[k], n=3), noise=0.001, rng=rng)
            N = s.normals
        else:
            cams = default_cameras(X.reshape(-1, 3), n=2)
            s = scan(X[k], F, cams, noise=0.001, rng=rng, normals=True)
            N = s.normals
        h = HRBF.fit(s.points, N)
        h.save(paths[k])
        sdfs.append(h)
    return X, F, sdfs


def run(X, F, sdfs, **options):
    """Track ``sdfs`` from ``X[0]``; per-frame errors (fraction of the diagonal), seconds and coarse flags."""
    from transplant.geometry.mesh import bbox_diagonal
    from transplant.settings import TrackSettings
    from transplant.tracking import track_sequence

    results = track_sequence(X[0], F, sdfs, settings=TrackSettings(**options))
    diag = bbox_diagonal(X[0])
    err = np.array([np.linalg.norm(r.V - X[k], axis=1).mean() / diag for k, r in enumerate(results)])
    secs = np.array([r.seconds for r in results])
    coarse = np.array([r.coarse_steps > 0 for r in results])
    retried = np.array([r.coarse_retried for r in results])
    predicted = np.array([r.predicted for r in results])
    return err, secs, coarse, retried, predicted


def drift(err: np.ndarray) -> float:
    w = 10 if len(err) >= 30 else 5
    return float(err[-w:].mean() / err[:w].mean())


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="horse,cactus,demo", help="comma-separated: horse, horse10k, cactus, demo")
    ap.add_argument("--variants", default="default", help="comma-separated names of VARIANTS")
    ap.add_argument("--cache", default="/tmp/trackbench", help="folder of the cached HRBF fits")
    ap.add_argument("--frames", type=int, default=None, help="track only the first N frames (quick looks)")
    ap.add_argument("--per-frame", action="store_true", help="also print every frame's error")
    ap.add_argument("--set", default="{}", help="JSON dict of extra Tracker options applied to every variant")
    ap.add_argument("--list", action="store_true", help="print the variants and exit")
    ap.add_argument("--seeds", default="7", help="comma-separated noise seeds of the scans: one row per seed, then the median and range over them")
    args = ap.parse_args(argv)
    if args.list:
        for k, v in VARIANTS.items():
            print(f"{k:16s} {v}")
        return
    names = [v for v in args.variants.split(",") if v]
    unknown = [v for v in names if v not in VARIANTS]
    if unknown:
        raise SystemExit(f"unknown variant(s) {unknown}; known: {', '.join(VARIANTS)}")
    extra = json.loads(args.set)
    print(f"load average {os.getloadavg()[0]:.1f}; errors in % of the diagonal")
    print("| data | variant | mean | worst frame | drift | s/frame median | s/frame mean | coarse / full-schedule frames | predicted frames |")
    print("|---|---|---|---|---|---|---|---|---|")
    seeds = [int(x) for x in args.seeds.split(",") if x]
    spread = {}
    for data in [d for d in args.data.split(",") if d]:
        for seed in seeds:
            t = time.perf_counter()
            X, F, sdfs = sequence(data, Path(args.cache), seed)
            if args.frames:
                X, sdfs = X[: args.frames], sdfs[: args.frames]
            load = time.perf_counter() - t
            label = data if len(seeds) == 1 else f"{data} seed {seed}"
            for v in names:
                err, secs, coarse, retried, predicted = run(X, F, sdfs, **{**VARIANTS[v], **extra})
                spread.setdefault((data, v), []).append((err.mean(), err.max(), drift(err), np.mean(secs[1:])))
                print(
                    f"| {label} ({len(X)} fr., {X.shape[1]} v.) | {v} | {100 * err.mean():.2f} | {100 * err.max():.2f} "
                    f"(fr. {int(err.argmax())}) | {drift(err):.2f} | {np.median(secs[1:]):.2f} | {np.mean(secs[1:]):.2f} "
                    f"| {coarse[1:].mean():.0%} / {retried[1:].mean():.0%} | {predicted[1:].mean():.0%} |",
                    flush=True,
                )
                if args.per_frame:
                    print("   per frame:", " ".join(f"{100 * e:.2f}" for e in err))
            print(f"   ({label}: scans and fits {load:.1f} s)", flush=True)
    if len(seeds) > 1:
        print(f"\nover the {len(seeds)} scan seeds {args.seeds}: median [min, max]")
        print("| data | variant | mean | worst frame | drift | s/frame mean |")
        print("|---|---|---|---|---|---|")
        for (data, v), rows in spread.items():
            a = np.array(rows)
            cell = lambda j, scale=100.0, fmt=".2f": f"{scale * np.median(a[:, j]):{fmt}} [{scale * a[:, j].min():{fmt}}, {scale * a[:, j].max():{fmt}}]"
            print(f"| {data} | {v} | {cell(0)} | {cell(1)} | {cell(2, 1.0)} | {cell(3, 1.0)} |")


if __name__ == "__main__":
    main()
