"""Does the transplanted animation depend on the target's units and placement?

For similarities S (scale, rotation, translation) the stages after tracking
(register -> retarget -> bind -> transfer, as the workflow's jobs run them)
are run onto the target T and onto S(T); the table gives the largest and the
mean vertex distance between S(result on T) and the result on S(T), in units
of the (scaled) target diagonal. With the given transform (the matching
``target_transform``) and with the automatic pre-alignment.

Data: the demo pair (``transplant.demo.animation``, 800 -> 1600 vertices, 6 frames)
and the cactus (poses 0-4 onto pose 4 remeshed; provided by Olga
Sorkine-Hornung, from Botsch & Sorkine, IEEE TVCG 14(1), 2008).

    python bench/bench_equivariance.py [--quick]
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from transplant.transfer.binding import bind
from transplant.transfer.retarget import retarget
from transplant.demo.animation import make_demo
from transplant.io.meshio import read_mesh
from transplant.geometry.mesh import bbox_diagonal
from transplant.registration.register import register
from transplant.transfer.target import TargetTransfer

CACTUS = Path(__file__).resolve().parents[2] / "shared" / "data" / "cactus"
CASES = [(1.0, 0.0, 10.0), (100.0, 0.0, 0.0), (1000.0, 0.0, 1e4), (1.0, 90.0, 0.0), (0.01, 45.0, -3.0), (20.0, 70.0, 50.0)]


def similarity(scale, degrees, offset, size):
    axis = np.array([0.3, 0.5, 0.8]) / np.linalg.norm([0.3, 0.5, 0.8])
    M = np.eye(4)
    M[:3, :3] = scale * Rotation.from_rotvec(np.radians(degrees) * axis).as_matrix()
    M[:3, 3] = offset * scale * size * np.array([0.6, -0.48, 0.64])
    return M


def apply(M, X):
    return X @ M[:3, :3].T + M[:3, 3]


def pipeline(frames, F, Vt, Ft, transform):
    reg = register(frames[0], F, Vt, Ft, transform=transform)
    R = retarget(frames[0], F, reg.V, frames, frame=reg.prealign.transform)
    tt = TargetTransfer(Vt, Ft, bind(reg.V, F, Vt), reg.V)
    return np.stack([tt.frame(f).V for f in R])


def cactus():
    import pymeshlab

    poses = [read_mesh(CACTUS / f"cactus{i}.ply") for i in range(5)]
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(poses[4].V, poses[4].F))
    edge = float(np.mean(np.linalg.norm(poses[4].V[poses[4].F[:, 0]] - poses[4].V[poses[4].F[:, 1]], axis=1)))
    ms.meshing_isotropic_explicit_remeshing(targetlen=pymeshlab.PureValue(0.8 * edge), iterations=5)
    m = ms.current_mesh()
    return np.stack([p.V for p in poses]), poses[0].F, m.vertex_matrix().astype(np.float64), m.face_matrix().astype(np.int64)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="the demo pair only")
    args = ap.parse_args()
    print(f"load average {os.getloadavg()[0]:.1f}")
    d = make_demo(seed=0, n_frames=6, source_vertices=800, target_factor=2.0)
    data = [("demo", (d.source_frames, d.source_faces, d.target_rest, d.target_faces), [True, False])]
    if not args.quick and CACTUS.exists():
        data.append(("cactus", cactus(), [True, False]))
    print("| data | pre-alignment | scale | rotation | translation (sizes) | worst vertex | mean | seconds |")
    print("|---|---|---|---|---|---|---|---|")
    for name, (frames, F, Vt, Ft), modes in data:
        size = bbox_diagonal(Vt)
        for given in modes:
            base = pipeline(frames, F, Vt, Ft, np.eye(4) if given else None)
            for s, deg, off in CASES:
                M = similarity(s, deg, off, size)
                t0 = time.perf_counter()
                out = pipeline(frames, F, apply(M, Vt), Ft, M if given else None)
                dt = time.perf_counter() - t0
                err = np.linalg.norm(out - apply(M, base), axis=-1) / (s * size)
                print(f"| {name} | {'given' if given else 'automatic'} | {s:g} | {deg:g}° | {off:g} | "
                      f"{err.max():.2e} | {err.mean():.2e} | {dt:.1f} |")
            sys.stdout.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())
