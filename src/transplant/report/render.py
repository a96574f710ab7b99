"""Headless, deterministic pictures of meshes and scans: the report's strips.

A strip is a grid like the paper's Figs. 1 and 9: one row per kind of data
(the range scans, the reconstructed mesh, each transplanted target, an error
heat map), one column per chosen frame. Everything is drawn from files with
matplotlib's Agg backend (no display, no GPU): triangles are projected
orthographically, back faces are culled, the rest are painted far to near
(painter's algorithm on the triangle centroids) with Lambert shading under a
fixed light, and scans are drawn as points shaded by their normals. The same
files give the same PNG bytes.

``transplant render`` draws one from the command line (see ``--help``).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import NamedTuple, Sequence

import numpy as np

from ..io.meshio import atomic_path, read_mesh, read_points

__all__ = ["Camera", "Row", "camera_for", "shade", "draw_mesh", "draw_points", "render_strip", "render_scan_distance"]

ROW_KINDS = ("points", "mesh", "error")
LIGHT = np.array([0.35, 0.45, 0.82])
BASE_COLOUR = np.array([0.78, 0.74, 0.66])
POINT_COLOUR = np.array([0.45, 0.62, 0.85])


class Camera(NamedTuple):
    """An orthographic view.

    Attributes
    ----------
    R : (3, 3) float64
        Rotation world -> view; view x is right, y up, z towards the viewer.
    centre : (3,) float64
        World point at the image centre.
    half_extent : float
        Half the side of the square field of view, in world units.
    """

    R: np.ndarray
    centre: np.ndarray
    half_extent: float

    def project(self, X: np.ndarray) -> np.ndarray:
        """View coordinates (n, 3) of world points (n, 3); x, y in [-1, 1] inside the view.

        Examples
        --------
        >>> cam = Camera(np.eye(3), np.zeros(3), 2.0)
        >>> cam.project(np.array([[1.0, -2.0, 5.0]]))
        array([[ 0.5, -1. ,  5. ]])
        """
        Y = (np.asarray(X, dtype=np.float64) - self.centre) @ self.R.T
        Y[:, :2] /= self.half_extent
        return Y


class Row(NamedTuple):
    """One row of a strip.

    Attributes
    ----------
    label : str
        Row title, drawn at its left.
    kind : {'points', 'mesh', 'error'}
        Scans, shaded meshes, or meshes coloured by their per-vertex distance
        to ``truth`` (fraction of the truth's bounding-box diagonal).
    pattern : str or dict
        Path with ``{frame}``, or a map of frame name to path (frames stored
        in per-job directories that no one pattern covers).
    truth : str or dict, optional
        The same for the true mesh (``error`` rows; same vertex order).
    """

    label: str
    kind: str
    pattern: str | dict
    truth: str | dict | None = None


def _frame_path(pattern: str | dict, frame: str) -> str:
    if isinstance(pattern, dict):
        if frame not in pattern:
            raise ValueError(f"no file given for frame {frame!r}; the map has frames {', '.join(list(pattern)[:5])} ...")
        return str(pattern[frame])
    return pattern.format(frame=frame)


def _rotation(elev: float, azim: float) -> np.ndarray:
    """World -> view rotation for a +Y-up scene seen from azimuth and elevation (degrees)."""
    a, e = np.radians(azim), np.radians(elev)
    Ry = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    Rx = np.array([[1, 0, 0], [0, np.cos(e), -np.sin(e)], [0, np.sin(e), np.cos(e)]])
    return Rx @ Ry


def camera_for(points: Sequence[np.ndarray], elev: float = 15.0, azim: float = -30.0, up_axis: str = "Y", margin: float = 1.05) -> Camera:
    """An orthographic camera that frames all the given point sets.

    Parameters
    ----------
    points : sequence of (n_i, 3) float
        Everything the view must contain (all frames of all rows, so the
        scale is the same in every cell).
    elev, azim : float
        Elevation and azimuth in degrees.
    up_axis : {'Y', 'Z'}
        The data's up axis (drawn upwards).
    margin : float
        Field of view relative to the tightest fit.
    """
    R = _rotation(elev, azim)
    if str(up_axis).upper() == "Z":
        R = R @ np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])
    P = np.vstack([np.asarray(p, dtype=np.float64) for p in points])
    lo, hi = P.min(0), P.max(0)
    centre = (lo + hi) / 2
    Y = (P - centre) @ R.T
    half = float(np.abs(Y[:, :2]).max()) * margin
    return Camera(R, centre, half if half > 0 else 1.0)


def shade(normals: np.ndarray, colour: np.ndarray) -> np.ndarray:
    """Lambert shading with an ambient term: (n, 3) RGB in [0, 1] for view-space unit normals (n, 3)."""
    lam = np.clip(normals @ (LIGHT / np.linalg.norm(LIGHT)), 0, 1)
    c = np.asarray(colour, dtype=np.float64)
    c = np.broadcast_to(c, (len(normals), 3)) if c.ndim == 1 else c
    return np.clip(c * (0.3 + 0.7 * lam[:, None]), 0, 1)


def draw_mesh(ax, V: np.ndarray, F: np.ndarray, cam: Camera, vertex_colours: np.ndarray | None = None) -> None:
    """Draw a shaded triangle mesh into a matplotlib axes (painter's algorithm, back faces culled).

    Parameters
    ----------
    ax : matplotlib.axes.Axes
    V : (n, 3) float
    F : (m, 3) int
    cam : Camera
    vertex_colours : (n, 3) float, optional
        Per-vertex RGB, averaged per face (default: a uniform clay colour).
    """
    from matplotlib.collections import PolyCollection

    Y = cam.project(V)
    T = Y[F]
    n = np.cross(T[:, 1] - T[:, 0], T[:, 2] - T[:, 0])
    front = n[:, 2] > 0
    T, n = T[front], n[front]
    n /= np.linalg.norm(n, axis=1, keepdims=True) + 1e-300
    base = BASE_COLOUR if vertex_colours is None else np.asarray(vertex_colours)[F[front]].mean(axis=1)
    col = shade(n, base)
    order = np.argsort(T[:, :, 2].mean(axis=1), kind="stable")
    pc = PolyCollection(T[order, :, :2], facecolors=col[order], edgecolors=col[order], linewidths=0.15, antialiaseds=False)
    ax.add_collection(pc)


def draw_points(ax, P: np.ndarray, N: np.ndarray | None, cam: Camera, size: float = 1.5) -> None:
    """Draw a scan as points (shaded by their normals when given), far to near."""
    Y = cam.project(P)
    if N is not None:
        Nv = np.asarray(N, dtype=np.float64) @ cam.R.T
        Nv *= np.sign(Nv[:, 2:3] + 1e-12)  # a scan's normals face its camera; show both sides lit
        col = shade(Nv, POINT_COLOUR)
    else:
        col = np.broadcast_to(POINT_COLOUR, (len(P), 3))
    order = np.argsort(Y[:, 2], kind="stable")
    ax.scatter(Y[order, 0], Y[order, 1], s=size, c=col[order], marker=".", linewidths=0, rasterized=False)


def error_colours(err: np.ndarray, vmax: float) -> np.ndarray:
    """Per-vertex RGB of errors on the ``viridis`` map over [0, vmax]."""
    from matplotlib import colormaps

    return colormaps["viridis"](np.clip(err / vmax, 0, 1))[:, :3]


def _load_row(row: Row, frames: Sequence[str]):
    """Per frame: ('points', P, N) or ('mesh', V, F, colours-or-None, err-or-None)."""
    out = []
    for fr in frames:
        path = _frame_path(row.pattern, fr)
        if row.kind == "points":
            ps = read_points(path)
            out.append(("points", ps.points, ps.normals))
        else:
            m = read_mesh(path)
            err = None
            if row.kind == "error":
                if not row.truth:
                    raise ValueError(f"row {row.label!r} is an error row but has no truth pattern; give the true mesh's path with {{frame}}")
                tpath = _frame_path(row.truth, fr)
                t = read_mesh(tpath)
                if t.V.shape != m.V.shape:
                    raise ValueError(f"truth {tpath} has {len(t.V)} vertices but {path} has {len(m.V)}; an error row needs meshes in the same vertex order")
                diag = float(np.linalg.norm(np.ptp(t.V, axis=0)))
                err = np.linalg.norm(m.V - t.V, axis=1) / diag
            out.append(("mesh", m.V, m.F, err))
    return out


def render_strip(
    rows: Sequence[Row],
    frames: Sequence[str],
    out_png: str | os.PathLike,
    cell_inches: float = 2.2,
    dpi: int = 110,
    elev: float = 15.0,
    azim: float = -30.0,
    up_axis: str = "Y",
    error_max: float | None = None,
    title: str | None = None,
) -> dict:
    """Render rows x frames into one PNG.

    Parameters
    ----------
    rows : sequence of Row
    frames : sequence of str
        Frame names substituted for ``{frame}``.
    out_png : path-like
    cell_inches, dpi : float, int
        Size of one cell.
    elev, azim : float
        View direction in degrees; one camera frames every cell.
    up_axis : {'Y', 'Z'}
    error_max : float, optional
        Top of the heat-map scale (fraction of the diagonal); the largest
        error in the strip by default.
    title : str, optional

    Returns
    -------
    dict
        ``{'error_max': ..., 'errors': {row label: [mean error per frame]},
        'caption': str}`` (empty ``errors`` without error rows). The
        caption is also recorded beside the PNG
        (:func:`transplant.report.gallery.record_caption`).

    Raises
    ------
    ValueError
        No rows or frames, an unknown row kind, or a file that cannot be
        read (the message names it).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not rows or not frames:
        raise ValueError("a strip needs at least one row and one frame")
    for r in rows:
        if r.kind not in ROW_KINDS:
            raise ValueError(f"row {r.label!r} has kind {r.kind!r}; use one of {list(ROW_KINDS)}")
    data = [_load_row(r, frames) for r in rows]
    cam = camera_for([cell[1] for row in data for cell in row], elev=elev, azim=azim, up_axis=up_axis)
    errs = {r.label: [float(c[3].mean()) for c in row] for r, row in zip(rows, data) if r.kind == "error"}
    emax = error_max or max([float(c[3].max()) for row in data for c in row if c[0] == "mesh" and c[3] is not None] or [1.0])
    emax = emax if emax > 0 else 1e-9  # every shown vertex exactly on its truth: keep the scale finite
    fig, axes = plt.subplots(len(rows), len(frames), figsize=(cell_inches * len(frames) + 0.6, cell_inches * len(rows) + 0.4), squeeze=False)
    for i, (r, row) in enumerate(zip(rows, data)):
        for j, cell in enumerate(row):
            ax = axes[i, j]
            ax.set_xlim(-1, 1)
            ax.set_ylim(-1, 1)
            ax.set_aspect("equal")
            ax.set_xticks([])
            ax.set_yticks([])
            for s in ax.spines.values():
                s.set_visible(False)
            if cell[0] == "points":
                draw_points(ax, cell[1], cell[2], cam)
            else:
                draw_mesh(ax, cell[1], cell[2], cam, None if cell[3] is None else error_colours(cell[3], emax))
            if i == 0:
                ax.set_title(f"frame {frames[j]}", fontsize=9)
            if j == 0:
                ax.set_ylabel(r.label, fontsize=9)
    if errs:
        from matplotlib import cm, colors

        sm = cm.ScalarMappable(norm=colors.Normalize(0, 100 * emax), cmap="viridis")
        cax = fig.add_axes([0.93, 0.1, 0.012, 0.3])
        cb = fig.colorbar(sm, cax=cax)
        cb.set_label("error, % of diagonal", fontsize=7)
        cb.ax.tick_params(labelsize=6)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.subplots_adjust(left=0.05, right=0.92, bottom=0.02, top=0.9 if title else 0.94, wspace=0.02, hspace=0.04)
    with atomic_path(out_png) as tmp:
        fig.savefig(tmp, dpi=dpi, format="png", metadata={"Software": None})
    plt.close(fig)
    caption = (
        f"Rows: {', '.join(r.label for r in rows)}; columns: frames {', '.join(map(str, frames))}. Rendered headless from the files by "
        "transplant.report.render: one orthographic camera for every cell, back faces culled, triangles painted far to near with Lambert "
        "shading; scans as points shaded by their normals."
    )
    for label, e in errs.items():
        caption += (
            f" {label}: per-vertex distance to the true mesh as a fraction of its bounding-box diagonal, colour scale 0 to "
            f"{100 * emax:.2f}%; mean per shown frame " + ", ".join(f"{100 * x:.2f}%" for x in e) + "."
        )
    from .gallery import record_caption

    record_caption(out_png, caption)
    return {"error_max": emax, "errors": errs, "caption": caption}


def render_scan_distance(
    mesh_path: str | os.PathLike,
    hrbf_path: str | os.PathLike,
    out_png: str | os.PathLike,
    *,
    title: str,
    up_axis: str = "Y",
    vmax_spacings: float = 3.0,
    dpi: int = 110,
) -> str:
    """Heat map of one tracked frame: each vertex's distance to the frame's scan points, front and back.

    The distance is in mean scan spacings (``HRBF.nearest_point_distance``
    over ``spacing``), shown on ``viridis`` up to ``vmax_spacings`` (the
    hole test's default distance): bright regions are where the mesh has
    no scan under it, as a limb that left the scan or a part the scan never
    saw. Used for the frame that fails the tracking check worst.

    Returns
    -------
    str
        Caption (also recorded beside the PNG).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .gallery import record_caption
    from ..implicit.hrbf import HRBF

    m = read_mesh(mesh_path)
    sdf = HRBF.load(hrbf_path)
    d = np.asarray(sdf.nearest_point_distance(m.V), dtype=np.float64) / float(sdf.spacing)
    colours = error_colours(d, vmax_spacings)
    fig, axes = plt.subplots(1, 2, figsize=(5.2, 2.9), squeeze=False)
    for ax, azim in zip(axes[0], (-30.0, 150.0)):
        cam = camera_for([m.V], azim=azim, up_axis=up_axis)
        draw_mesh(ax, m.V, m.F, cam, colours)
        ax.set_xlim(-1, 1)
        ax.set_ylim(-1, 1)
        ax.set_aspect("equal")
        ax.axis("off")
    fig.suptitle(title, fontsize=8)
    sm = plt.cm.ScalarMappable(cmap="viridis", norm=plt.Normalize(0, vmax_spacings))
    fig.colorbar(sm, ax=axes[0].tolist(), shrink=0.7, label="distance to the scan (spacings)")
    with atomic_path(out_png) as tmp:
        fig.savefig(tmp, dpi=dpi, format="png", metadata={"Software": None})
    plt.close(fig)
    far = float(np.mean(d > vmax_spacings))
    caption = (f"{title}: each tracked vertex's distance to the frame's scan points in mean scan spacings (front and back); "
               f"{100 * far:.1f}% of the vertices are farther than {vmax_spacings:g} spacings (no scan under them).")
    record_caption(out_png, caption)
    return caption
