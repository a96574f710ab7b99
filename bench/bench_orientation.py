"""Normal orientation of scans without normals, over a matrix of captures.

A scan file without normals gets PCA normals oriented by
:func:`transplant.geometry.pointcloud.estimate_normals` (no camera positions: a
file does not carry them). A frame whose normals come out pointing into the
body gives an inside-out distance ``f_P`` and the tracking is lost there.
This bench scans every sequence with the virtual scanner
(:mod:`transplant.demo.scanner`) in every cell of a capture matrix, keeps only
the points (as a user's PLY or XYZ file has them), estimates and orients
the normals exactly as the ``hrbf`` job does, and scores each normal
against the true surface normal at the nearest point of the true mesh.

Capture matrix (every combination): 2, 3 and 4 cameras on a ring around
the vertical axis, each at its own random height (-10 to 45 degrees of
elevation), distance (1.5 to 3.5 bounding-box diagonals) and azimuth
jitter (+-20 degrees); depth noise 0.05%, 0.1% and 0.3% of the diagonal;
about 5K, 15K and 40K points per frame (the image size is calibrated per
sequence and camera count on its first frame); two draws (camera placement
and noise) per cell. Each cell scores ``--frames-per-cell`` frames of each
sequence, spread evenly and shifted from cell to cell so that the cells
together cover the sequence.

Sequences (``../shared/data``, see its README for credits): horse-gallop
(48 frames), dance (201 frames), cactus (19 poses), and the demo animation
(40 frames, :func:`transplant.demo.animation.make_demo`).

Per frame: the share of normals pointing against the truth ("wrong"). A
frame is *inverted* when more than half are wrong; the table gives, per
sequence, the inverted frames, the worst frame's wrong share, and the share
of frames with more than 5% wrong (locally flipped regions), over all
cells, and also per cell in the CSV. Written to ``bench/out/orientation.md``
and ``bench/out/orientation.csv``.

Usage::

    python bench/bench_orientation.py                     # the whole matrix
    python bench/bench_orientation.py --data horse --frames-per-cell 2
"""

from __future__ import annotations

import argparse
import itertools
import time
import zlib
from pathlib import Path

import numpy as np

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"
if not SHARED.exists():
    SHARED = Path("/work/shared/data")
OUT = Path(__file__).resolve().parent / "out"

CAMERAS = (2, 3, 4)
NOISE = (0.0005, 0.001, 0.003)
DENSITY = (5_000, 15_000, 40_000)
DRAWS = (0, 1)


def _sequences(names):
    import trimesh

    out = {}
    if "horse" in names:
        z = np.load(SHARED / "horse-gallop" / "horse-gallop.npz")
        out["horse"] = (z["vertices"].astype(np.float64), z["faces"].astype(np.int64), 1)
    if "dance" in names:
        z = np.load(SHARED / "dance" / "dance.npz")
        out["dance"] = (z["vertices"].astype(np.float64), z["faces"].astype(np.int64), 1)
    if "cactus" in names:
        meshes = [trimesh.load(SHARED / "cactus" / f"cactus{i}.ply", process=False) for i in range(19)]
        X = np.stack([np.asarray(m.vertices, dtype=np.float64) for m in meshes])
        out["cactus"] = (X, np.asarray(meshes[0].faces, dtype=np.int64), None)
    if "demo" in names:
        from transplant.demo.animation import make_demo

        d = make_demo(seed=0, n_frames=40, source_vertices=3000)
        out["demo"] = (d.source_frames, d.source_faces, None)
    return out


def _up_axis(X: np.ndarray, up) -> np.ndarray:
    if up is not None:
        e = np.zeros(3)
        e[up] = 1.0
        return e
    V = X.reshape(-1, 3)
    _, vecs = np.linalg.eigh(np.cov((V - V.mean(axis=0)).T))
    return vecs[:, 2]


def wrong_share(points: np.ndarray, normals: np.ndarray, V: np.ndarray, F: np.ndarray) -> float:
    """Share of ``normals`` pointing against the true face normal at the nearest point of the mesh ``(V, F)``."""
    import igl

    _, face, _ = igl.point_mesh_squared_distance(points, V, F)
    FN = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    return float(np.mean(np.einsum("ij,ij->i", normals, FN[face]) < 0))


def main(argv=None) -> None:
    from transplant.geometry.pointcloud import estimate_normals
    from transplant.demo.scanner import ring_cameras, scan
    from transplant.settings import HrbfSettings

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="horse,dance,cactus,demo")
    ap.add_argument("--frames-per-cell", type=int, default=3)
    ap.add_argument("--out", default=str(OUT / "orientation"))
    args = ap.parse_args(argv)
    k = HrbfSettings().normals_k
    seqs = _sequences(args.data.split(","))
    rows = []
    t0 = time.perf_counter()
    for name, (X, F, up_index) in seqs.items():
        up = _up_axis(X, up_index)
        T = X.shape[0]
        resolution = {}
        for c, (ncam, noise, density, draw) in enumerate(itertools.product(CAMERAS, NOISE, DENSITY, DRAWS)):
            seed = [zlib.crc32(name.encode()), ncam, int(noise * 1e5), density, draw]
            cams = ring_cameras(X, ncam, up, np.random.default_rng(seed))
            if (ncam, density, draw) not in resolution:
                probe = scan(X[0], F, cams, noise=noise, rng=0, normals=False, resolution=(256, 192))
                s = np.sqrt(density / max(len(probe.points), 1))
                resolution[(ncam, density, draw)] = (max(16, int(256 * s)), max(12, int(192 * s)))
            res = resolution[(ncam, density, draw)]
            step = T / args.frames_per_cell
            frames = sorted({int((c * 0.37 % 1.0) * step + j * step) % T for j in range(args.frames_per_cell)})
            for t in frames:
                sc = scan(X[t], F, cams, noise=noise, rng=np.random.default_rng([*seed, t]), normals=False, resolution=res)
                N = estimate_normals(sc.points, k=k)
                rows.append(
                    dict(
                        sequence=name, cameras=ncam, noise=noise, density=density, draw=draw, frame=t,
                        points=len(sc.points), wrong=wrong_share(sc.points, N, X[t], F),
                    )
                )
        print(f"{name}: {sum(r['sequence'] == name for r in rows)} frames scored, {time.perf_counter() - t0:.0f} s", flush=True)
    write_tables(rows, Path(args.out), " ".join(["python bench/bench_orientation.py", *(argv or [])]))


def write_tables(rows: list[dict], out: Path, command: str) -> None:
    import pandas as pd

    df = pd.DataFrame(rows)
    out.parent.mkdir(parents=True, exist_ok=True)
    df.to_csv(out.with_suffix(".csv"), index=False)
    g = df.groupby("sequence")
    summary = pd.DataFrame(
        {
            "frames scored": g.size(),
            "points (median)": g["points"].median().astype(int),
            "inverted frames (>50% wrong)": g["wrong"].apply(lambda w: int((w > 0.5).sum())),
            "frames >5% wrong": g["wrong"].apply(lambda w: f"{100 * (w > 0.05).mean():.1f}%"),
            "worst frame wrong": g["wrong"].max().map(lambda w: f"{100 * w:.2f}%"),
            "median frame wrong": g["wrong"].median().map(lambda w: f"{100 * w:.2f}%"),
        }
    )
    cell = df.groupby(["sequence", "cameras", "noise", "density"])["wrong"].max().reset_index()
    worst = cell.loc[cell.groupby("sequence")["wrong"].idxmax()]
    lines = [
        "# Normal orientation without normals or camera positions",
        "",
        f"Command: `{command}`",
        "",
        f"Capture matrix: cameras {CAMERAS}, depth noise {tuple(100 * n for n in NOISE)} % of the diagonal, "
        f"about {DENSITY} points per frame, draws {DRAWS}; {len(df)} frames scored.",
        "",
        summary.to_markdown(),
        "",
        "Worst cell per sequence (worst frame's share of wrong normals):",
        "",
        worst.assign(wrong=worst["wrong"].map(lambda w: f"{100 * w:.2f}%")).to_markdown(index=False),
        "",
    ]
    out.with_suffix(".md").write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
