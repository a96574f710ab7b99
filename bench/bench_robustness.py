"""Robustness bench: error of each stage against the damage done to the scans.

Three sequences with per-vertex ground truth, each shortened to three frames
to keep the run affordable:

* ``demo``: :func:`transplant.demo.animation.make_demo` (3000 source vertices), frames
  0, 4, 8 of its 40; the target is the demo's own target (9000 vertices) with
  its true correspondence and true animation;
* ``horse``: horse-gallop frames 0-2 (Sumner & Popovic 2004, data distributed
  by the authors; ``../shared/data/horse-gallop``);
* ``cactus``: cactus poses 0-2 (Botsch & Sorkine 2008, courtesy Olga
  Sorkine-Hornung; ``../shared/data/cactus``).

For horse and cactus the target is the true last frame itself (same mesh):
the registration's ground truth is then the identity correspondence and the
transplant's the true frames.

Each frame is scanned (:func:`transplant.demo.scanner.scan`; 2 cameras on the
demo, 3 on the others, framing the frame) with one kind of damage at a time:

* depth noise 0, 0.1, 0.2, 0.5, 1.0% of the diagonal;
* missing data 0, 10, 20, 40% of every scan removed in patches (balls of 5%
  of the diagonal; ``scan(holes=...)``), with 0.1% noise;
* outliers 0, 1, 5, 10% of the points, uniform in the bounding box, with
  0.1% noise;
* a target in other units: scaled by 0.001, 0.01, 1, 100 or 1000 and moved
  50 of its diagonals from the origin (0.1% scan noise). The registration
  then gets no transform and aligns the target itself
  (:func:`transplant.registration.prealign.prealign`); errors stay relative to the target's
  diagonal.

Then the pipeline runs as the workflow does, with default settings (on horse
and cactus the tracker runs its deformation-graph stage on every frame and
the coverage term, as ``tests/test_track.py`` does on the cactus): an HRBF
per scan, tracking from the true first frame (the template), registration of
the tracked last frame (the reference) onto the target's HRBF with the
identity as the coarse alignment, deformation transfer of the tracked frames
onto the registered mesh, binding and the transplant. Errors, as % of the
bounding-box diagonal (source diagonal for tracking, target diagonal for
the others):

* ``track``: mean vertex error over the tracked frames 1-2;
* ``register``: mean distance of the registered vertices from their true
  correspondences;
* ``transplant``: mean vertex error of the transplanted target over all
  frames.

A stage that raises is recorded with its message and NaN errors.

Usage::

    python bench/bench_robustness.py               # all, writes bench/out/robustness.csv and .png
    python bench/bench_robustness.py --data demo   # one sequence
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from transplant.transfer.binding import bind
from transplant.transfer.retarget import DeformationTransfer
from transplant.implicit.hrbf import HRBF
from transplant.geometry.mesh import bbox_diagonal, vertex_normals
from transplant.registration.register import register
from transplant.demo.scanner import default_cameras, scan
from transplant.settings import TrackSettings
from transplant.tracking import track_sequence
from transplant.transfer.target import transfer_animation

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data"
OUT = Path(__file__).resolve().parent / "out"
BASE_NOISE = 0.001
DAMAGE = {
    "noise": [0.0, 0.001, 0.002, 0.005, 0.01],
    "holes": [0.0, 0.1, 0.2, 0.4],
    "outliers": [0.0, 0.01, 0.05, 0.1],
    "units": [0.001, 0.01, 1.0, 100.0, 1000.0],
}
FAR = 50.0  # "units": the target is also moved this many of its diagonals from the origin


def load(name: str) -> dict:
    """Source frames (3, n, 3), faces, target mesh, its true correspondence and true frames."""
    if name == "demo":
        from transplant.demo.animation import make_demo

        d = make_demo(seed=0, n_frames=40, source_vertices=3000, reference_frame=8)
        X = d.source_frames[[0, 4, 8]]
        return dict(X=X, F=d.source_faces, VT=d.target_rest, FT=d.target_faces,
                    corr=d.true_correspondence(), truth=d.target_frames[[0, 4, 8]], cameras=2, track={})
    if name == "horse":
        z = np.load(DATA / "horse-gallop" / "horse-gallop.npz")
        X = np.asarray(z["vertices"][:3], dtype=np.float64)
        F = np.asarray(z["faces"], dtype=np.int64)
    elif name == "cactus":
        from transplant.io.meshio import read_mesh

        ms = [read_mesh(DATA / "cactus" / f"cactus{k}.ply") for k in range(3)]
        X = np.stack([m.V for m in ms])
        F = ms[0].F
    else:
        raise ValueError(f"unknown data set {name!r}; use demo, horse or cactus")
    return dict(X=X, F=F, VT=X[-1], FT=F, corr=X[-1], truth=X, cameras=3,
                track=dict(coarse="graph", coverage=1.0))


def run_case(d: dict, kind: str, level: float, seed: int = 7) -> dict:
    X, F = d["X"], d["F"]
    rng = np.random.default_rng(seed)
    opts = {"noise": BASE_NOISE}
    transform = np.eye(4)
    VT, FT, corr, truth = d["VT"], d["FT"], d["corr"], d["truth"]
    if kind == "noise":
        opts["noise"] = level
    elif kind == "holes":
        opts["holes"] = level
    elif kind == "outliers":
        opts["outliers"] = level
    else:  # units: a similarity applied to the target and its truth; alignment left to the registration
        shift = FAR * level * bbox_diagonal(VT) * np.array([1.0, 0.6, 0.3])
        VT, corr, truth = (level * np.asarray(A) + shift for A in (VT, corr, truth))
        transform = None
    row = dict(kind=kind, level=level, track=np.nan, register=np.nan, transplant=np.nan, error="")
    t0 = time.perf_counter()
    try:
        cams = [default_cameras(X[k], n=d["cameras"]) for k in range(len(X))]  # framing each frame
        sdfs = [HRBF.fit(*scan(X[k], F, cams[k], rng=rng, **opts)[:2]) for k in range(len(X))]
        tracked = [r.V for r in track_sequence(X[0], F, sdfs, settings=TrackSettings(**d["track"]))]
        diag_s = bbox_diagonal(X[0])
        row["track"] = 100 * np.mean([np.linalg.norm(tracked[k] - X[k], axis=1).mean() for k in range(1, len(X))]) / diag_s
        diag_t = bbox_diagonal(VT)
        reg = register(tracked[-1], F, VT, FT, target_sdf=HRBF.fit(VT, vertex_normals(VT, FT)), transform=transform)
        row["register"] = 100 * np.linalg.norm(reg.V - corr, axis=1).mean() / diag_t
        dt = DeformationTransfer(tracked[-1], F, reg.V, frame=reg.prealign.transform)  # as the workflow places it
        retargeted = np.stack([dt.transfer(V) for V in tracked])
        out = transfer_animation(VT, FT, bind(reg.V, F, VT), reg.V, retargeted)
        row["transplant"] = 100 * np.mean([np.linalg.norm(out[k] - truth[k], axis=1).mean() for k in range(len(X))]) / diag_t
    except (ValueError, RuntimeError) as exc:  # a stage that breaks is a result here
        row["error"] = str(exc).splitlines()[0][:160]
    row["seconds"] = time.perf_counter() - t0
    return row


def plot(df, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    kinds = list(dict.fromkeys(df["kind"]))
    datasets = list(dict.fromkeys(df["data"]))
    fig, axes = plt.subplots(len(datasets), len(kinds), figsize=(4.2 * len(kinds), 3.2 * len(datasets)), squeeze=False)
    xlabel = {"noise": "depth noise (% of diagonal)", "holes": "missing data (% of points, patches)",
              "outliers": "outliers (% of points)", "units": "target scale (x), moved 50 diagonals"}
    for i, ds in enumerate(datasets):
        for j, kind in enumerate(kinds):
            ax = axes[i, j]
            sub = df[(df["data"] == ds) & (df["kind"] == kind)].sort_values("level")
            x = sub["level"] if kind == "units" else 100 * sub["level"]
            for stage, style in (("track", "o-"), ("register", "s-"), ("transplant", "^-")):
                ax.plot(x, sub[stage], style, label=stage)
            if kind == "units":
                ax.set_xscale("log")
            ax.set_yscale("log")
            ax.set_title(f"{ds}: {kind}")
            ax.set_xlabel(xlabel[kind])
            ax.set_ylabel("mean error (% of diagonal)")
            ax.grid(True, which="both", alpha=0.3)
    axes[0, 0].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main() -> None:
    import pandas as pd

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", nargs="+", default=["demo", "horse", "cactus"])
    ap.add_argument("--kinds", nargs="+", default=list(DAMAGE), choices=list(DAMAGE), help="damage kinds to run")
    ap.add_argument("--out", default=str(OUT), help="folder of robustness.csv and robustness.png")
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    t0 = time.perf_counter()
    for name in args.data:
        d = load(name)
        base = None
        for kind in args.kinds:
            levels = DAMAGE[kind]
            for level in levels:
                undamaged = (kind == "noise" and level == BASE_NOISE) or (kind in ("holes", "outliers") and level == 0.0)
                if undamaged and base is not None:  # the 0.1%-noise, undamaged case is run once
                    r = dict(base, kind=kind, level=level)
                else:
                    r = run_case(d, kind, level)
                    if undamaged:
                        base = r
                r["data"] = name
                rows.append(r)
                print(f"{name:7s} {kind:8s} {level:8.3g}  track {r['track']:7.3f}  register {r['register']:7.3f}  "
                      f"transplant {r['transplant']:7.3f}  ({r['seconds']:.1f} s) {r['error']}", flush=True)
    df = pd.DataFrame(rows)[["data", "kind", "level", "track", "register", "transplant", "seconds", "error"]]
    df.to_csv(out / "robustness.csv", index=False)
    plot(df, out / "robustness.png")
    print(f"wrote {out / 'robustness.csv'} and {out / 'robustness.png'} in {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
