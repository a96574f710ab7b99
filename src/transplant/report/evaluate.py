"""Accuracy of a workflow run against ground truth (the demo keeps it).

Measures, per frame, how far the tracked animation is from the true surface,
how well the registered reference matches the true correspondence on the
target, and how far the transplanted target is from the target's own true
animation. All errors are fractions of a bounding-box diagonal.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from ..io.meshio import read_mesh, read_points
from ..geometry.mesh import barycentric, bbox_diagonal


def surface_distance(X: np.ndarray, V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Distances from points to a triangle mesh (AABB tree, libigl).

    Returns
    -------
    d : (m,) float64
        Euclidean distance of every point of ``X`` to the surface (V, F).
    tri : (m,) int64
        Index of the closest triangle.
    closest : (m, 3) float64
        The closest surface points.
    """
    import igl

    d2, tri, closest = igl.point_mesh_squared_distance(
        np.ascontiguousarray(X, dtype=np.float64), np.ascontiguousarray(V, dtype=np.float64), np.ascontiguousarray(F, dtype=np.int64)
    )
    return np.sqrt(np.maximum(d2, 0.0)), np.asarray(tri, dtype=np.int64), np.asarray(closest)


def evaluate_demo(
    results: str | Path,
    demo_dir: str | Path,
    frames: list[str],
    reference: str,
    *,
    track_files: list | None = None,
    transplant_files: list | None = None,
    registered: str | Path | None = None,
    target_dir: str | Path | None = None,
) -> tuple[pd.DataFrame, dict]:
    """Per-frame and summary accuracy of a demo run.

    Parameters
    ----------
    results : path-like
        ``results/{dataset}`` of the run.
    demo_dir : path-like
        The generated demo data (``truth/``, ``target_truth/``,
        ``correspondence.ply``, ``target.ply``).
    frames : list of str
    reference : str
        The reference frame name.
    track_files, transplant_files : list of path-like, optional
        The tracked and transplanted mesh of each frame, in the order of
        ``frames`` (default: ``results/{track,transplant}/{frame}.ply``).
    registered : path-like, optional
        The registered reference (default: ``results/register/reference.ply``).
    target_dir : path-like, optional
        Where the target's ground truth is (``target.ply``,
        ``target_truth/``, ``correspondence.ply``): an extra demo target's
        directory. Default: ``demo_dir``.

    Returns
    -------
    per_frame : DataFrame
        ``frame``, ``track_mean`` / ``track_max`` (tracked vertices to the true
        source surface, fraction of the source diagonal), ``transplant_mean``
        / ``transplant_max`` (transplanted target vertices to their true
        positions, fraction of the target diagonal).
    summary : dict
        Means over frames, first/last-ten drift ratio, and the registration's
        correspondence error (mean, 95th percentile, fraction of the target
        diagonal): each registered vertex against the true target point of
        the source surface point it sits on in the reference frame.
    """
    results, demo_dir = Path(results), Path(demo_dir)
    target_dir = Path(target_dir) if target_dir else demo_dir
    target_rest = read_mesh(target_dir / "target.ply")
    diag_t = bbox_diagonal(target_rest.V)
    track_of = dict(zip(frames, map(Path, track_files))) if track_files else {f: results / "track" / f"{f}.ply" for f in frames}
    out_of = dict(zip(frames, map(Path, transplant_files))) if transplant_files else {f: results / "transplant" / f"{f}.ply" for f in frames}
    rows = []
    for f in frames:
        row = {"frame": f}
        track = track_of[f]
        if track.exists():
            truth = read_mesh(demo_dir / "truth" / f"{f}.ply")
            d, _, _ = surface_distance(read_mesh(track).V, truth.V, truth.F)
            diag_s = bbox_diagonal(truth.V)
            row.update(track_mean=float(d.mean() / diag_s), track_max=float(d.max() / diag_s))
        out = out_of[f]
        if out.exists():
            truth_t = read_mesh(target_dir / "target_truth" / f"{f}.ply")
            e = np.linalg.norm(read_mesh(out).V - truth_t.V, axis=1)
            row.update(transplant_mean=float(e.mean() / diag_t), transplant_max=float(e.max() / diag_t))
        rows.append(row)
    per_frame = pd.DataFrame(rows)
    summary: dict = {}
    for col in ("track_mean", "transplant_mean"):
        if col in per_frame:
            vals = per_frame[col].to_numpy()
            k = min(10, len(vals))
            summary[col] = float(vals.mean())
            summary[col.replace("_mean", "_worst_frame")] = float(vals.max())
            summary[col.replace("_mean", "_drift")] = float(vals[-k:].mean() / max(vals[:k].mean(), 1e-300))
    registered = Path(registered) if registered else results / "register" / "reference.ply"
    if registered.exists():
        reg = read_mesh(registered)
        truth_ref = read_mesh(demo_dir / "truth" / f"{reference}.ply")
        corr = read_points(target_dir / "correspondence.ply").points
        tracked_ref = read_mesh(track_of[reference])
        # the true target point of each tracked vertex: locate it on the true
        # source surface, interpolate the per-vertex true correspondence there
        _, tri, closest = surface_distance(tracked_ref.V, truth_ref.V, truth_ref.F)
        T = truth_ref.F[tri]
        bc = barycentric(closest, truth_ref.V[T[:, 0]], truth_ref.V[T[:, 1]], truth_ref.V[T[:, 2]])
        target_point = np.einsum("mk,mkd->md", bc, corr[T])
        e = np.linalg.norm(reg.V - target_point, axis=1) / diag_t
        d_surf, _, _ = surface_distance(reg.V, target_rest.V, target_rest.F)
        summary.update(
            register_corr_mean=float(e.mean()),
            register_corr_p95=float(np.percentile(e, 95)),
            register_surface_mean=float(d_surf.mean() / diag_t),
        )
    return per_frame, summary
