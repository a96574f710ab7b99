"""Per-frame plots of a run, from its metrics CSVs.

The stages write one CSV per job under ``results/{dataset}/metrics/{stage}/``
(a row per frame); :func:`read_stage_metrics` concatenates a stage's files in
frame order. The plots:

- :func:`plot_seconds`: seconds per frame of every per-frame stage (hrbf,
  track, retarget, transplant), as the stages measured them with
  ``time.perf_counter`` (the first frame of a job includes its set-up);
- :func:`plot_check`: the tracking check per frame against its thresholds,
  failed frames marked;
- :func:`plot_tracking`: the tracker's flip-flop iterations, the RMS of the
  implicit function f at the tracked vertices, and the fractions of
  correspondences pruned by distance and by angle (Sec. 2 of the paper);
- :func:`plot_accuracy`: where ground truth exists (``metrics/accuracy.csv``,
  the demo), the mean and largest vertex error per frame of tracking and of
  the transplant, as a percentage of the bounding-box diagonal.

Each function returns a caption that says what the plot shows and how it
was measured. ``transplant plots`` writes them from the command line (see
``--help``).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pandas as pd

from ..io.meshio import atomic_path, natural_key
from .table import passed_check

__all__ = ["STAGES", "read_stage_metrics", "plot_seconds", "plot_tracking", "plot_check", "worst_checked_frame", "plot_accuracy", "write_plots"]

STAGES = ("hrbf", "track", "retarget", "transplant")


def read_stage_metrics(metrics_dir: str | os.PathLike, stage: str) -> pd.DataFrame | None:
    """All per-frame rows of one stage, in natural frame order, or None when it has no CSV.

    Raises
    ------
    ValueError
        A CSV without a ``frame`` column (the message names it).
    """
    files = sorted(Path(metrics_dir, stage).glob("*.csv"), key=lambda p: natural_key(p.name))
    if not files:
        return None
    parts = []
    for f in files:
        df = pd.read_csv(f, dtype={"frame": str})
        if "frame" not in df.columns:
            raise ValueError(f"metrics file {f} has no 'frame' column; it is not a per-frame metrics CSV")
        parts.append(df)
    df = pd.concat(parts, ignore_index=True)
    order = sorted(range(len(df)), key=lambda i: natural_key(df["frame"].iloc[i]))
    return df.iloc[order].reset_index(drop=True)


def _figure(n_axes: int, height: float = 2.1):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(n_axes, 1, figsize=(7.5, height * n_axes + 0.4), squeeze=False, sharex=True)
    return plt, fig, axes[:, 0]


def _save(plt, fig, out_png) -> None:
    fig.tight_layout()
    with atomic_path(out_png) as tmp:
        fig.savefig(tmp, dpi=100, format="png", metadata={"Software": None})
    plt.close(fig)


def _xticks(ax, frames: list[str]) -> None:
    step = max(1, len(frames) // 10)
    ax.set_xticks(range(0, len(frames), step))
    ax.set_xticklabels(frames[::step], fontsize=7)
    ax.set_xlabel("frame")


def plot_seconds(metrics_dir: str | os.PathLike, out_png: str | os.PathLike) -> str:
    """Seconds per frame of each per-frame stage (log scale).

    Returns
    -------
    str
        Caption.

    Raises
    ------
    ValueError
        When no stage has metrics (names the directory).
    """
    data = {s: df for s in STAGES if (df := read_stage_metrics(metrics_dir, s)) is not None and "seconds" in df}
    if not data:
        raise ValueError(f"no per-frame metrics with a 'seconds' column under {metrics_dir}/{{{','.join(STAGES)}}}/; run the workflow first")
    frames = sorted({f for df in data.values() for f in df["frame"]}, key=natural_key)
    index = {f: i for i, f in enumerate(frames)}
    plt, fig, (ax,) = _figure(1, 2.8)
    for s, df in data.items():
        ax.plot([index[f] for f in df["frame"]], df["seconds"], marker=".", ms=3, lw=1, label=s)
    ax.set_yscale("log")
    ax.set_ylabel("seconds per frame")
    ax.legend(fontsize=7, ncol=len(data))
    ax.grid(alpha=0.3, which="both")
    _xticks(ax, frames)
    _save(plt, fig, out_png)
    med = ", ".join(f"{s} {np.median(df['seconds']):.3f} s" for s, df in data.items())
    return (
        "Seconds per frame of each per-frame stage, measured by the stage itself (time.perf_counter around the frame's work; "
        f"the first frame of each job includes its set-up, e.g. compiling kernels). Medians: {med}."
    )


def plot_tracking(metrics_dir: str | os.PathLike, out_png: str | os.PathLike, n_vertices: int | None = None) -> str:
    """Flip-flop iterations, RMS of f and pruned correspondences per tracked frame.

    Parameters
    ----------
    metrics_dir : path-like
    out_png : path-like
    n_vertices : int, optional
        Template vertex count; pruned counts become fractions with it.

    Returns
    -------
    str
        Caption.

    Raises
    ------
    ValueError
        When there are no tracking metrics (names the directory).
    """
    df = read_stage_metrics(metrics_dir, "track")
    if df is None:
        raise ValueError(f"no tracking metrics under {Path(metrics_dir) / 'track'}; run the track stage first (an animation: dataset has none)")
    frames = list(df["frame"])
    x = np.arange(len(frames))
    plt, fig, axes = _figure(3)
    axes[0].step(x, df["iterations"], where="mid", lw=1)
    axes[0].set_ylabel("flip-flop\niterations")
    axes[0].set_ylim(0, int(df["iterations"].max()) + 1)
    axes[0].yaxis.get_major_locator().set_params(integer=True)
    axes[1].plot(x, df["rms"], marker=".", ms=3, lw=1)
    axes[1].set_ylabel("RMS of f")
    scale, unit = (100.0 / n_vertices, "% of vertices") if n_vertices else (1.0, "count")
    for col, name in (("pruned_distance", "distance"), ("pruned_angle", "angle")):
        if col in df:
            axes[2].plot(x, df[col] * scale, marker=".", ms=3, lw=1, label=f"pruned by {name}")
    axes[2].set_ylabel(f"pruned\n({unit})")
    axes[2].legend(fontsize=7)
    for ax in axes:
        ax.grid(alpha=0.3)
    _xticks(axes[-1], frames)
    _save(plt, fig, out_png)
    pruned = ""
    if "pruned_distance" in df:
        pruned = f"; pruned by distance median {np.median(df['pruned_distance']) * scale:.2f} {unit}"
    return (
        "Tracking (Sec. 2) per frame, as logged by the tracker: flip-flop iterations, RMS of the frame's implicit function f at the "
        f"tracked vertices (scan units), and correspondences pruned by the distance and angle tests. Median RMS {np.median(df['rms']):.3g}{pruned}."
    )


def plot_check(metrics_dir: str | os.PathLike, out_png: str | os.PathLike, check: dict | None = None) -> str | None:
    """The tracking check per frame (:mod:`transplant.tracking.check`) with its thresholds; failed frames marked.

    Parameters
    ----------
    metrics_dir : path-like
    out_png : path-like
    check : dict, optional
        The run's ``check_residual``, ``check_holes`` and ``check_uncovered``
        (default: the shipped defaults of :class:`transplant.settings.TrackSettings`).

    Returns
    -------
    str or None
        Caption; None when the metrics have no check columns.
    """
    from ..settings import TrackSettings

    df = read_stage_metrics(metrics_dir, "track")
    if df is None or "check_ok" not in df:
        return None
    c = {k: getattr(TrackSettings(), k) for k in ("check_residual", "check_holes", "check_uncovered")}
    c.update(check or {})
    frames = list(df["frame"])
    x = np.arange(len(frames))
    ok = passed_check(df).to_numpy()
    plt, fig, axes = _figure(3)
    panels = (
        ("residual_ratio", "residual /\nbaseline", c["check_residual"], False),
        ("holes", "vertices without\nscan support (%)", c["check_holes"], True),
        ("uncovered", "scan points off\nthe mesh (%)", c["check_uncovered"], True),
    )
    for ax, (col, label, limit, relative) in zip(axes, panels):
        y = df[col].to_numpy(dtype=float) * (100.0 if relative else 1.0)
        ax.plot(x, y, marker=".", ms=3, lw=1)
        ax.plot(x[~ok], y[~ok], "o", ms=5, mfc="none", color="tab:red", label="failed its check")
        if relative:
            ax.set_title(f"threshold: the last good frames' median + {100 * limit:g}%", fontsize=7)
        elif limit:
            ax.axhline(limit, color="tab:red", lw=0.8, ls="--", label=f"threshold {limit:g}x")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        if (~ok).any() or (not relative and limit):
            ax.legend(fontsize=7)
    _xticks(axes[-1], frames)
    _save(plt, fig, out_png)
    failed = [f for f, good in zip(frames, ok) if not good]
    verdict = f"{len(failed)} frame(s) failed: {', '.join(map(str, failed[:10]))}" if failed else "every frame passed"
    return (
        "The tracking check per frame, from the data alone: the residual (RMS distance of the supported vertices to the scan) over the median of the last good frames', the share of "
        "template vertices without scan support and the share of scan points farther than the hole test's distance from the "
        f"tracked mesh, each against its threshold; {verdict}."
    )


def worst_checked_frame(metrics_dir: str | os.PathLike) -> tuple[str, str] | None:
    """The frame the tracking check rates worst and why: a failed frame first (most uncovered scan, then residual ratio),
    else the frame of highest residual ratio; None without check columns."""
    df = read_stage_metrics(metrics_dir, "track")
    if df is None or "check_ok" not in df or not len(df):
        return None
    ok = passed_check(df)
    key = pd.DataFrame({"failed": ~ok, "uncovered": df["uncovered"].fillna(0.0), "ratio": df["residual_ratio"].fillna(0.0)})
    i = key.sort_values(["failed", "uncovered", "ratio"], ascending=False, kind="stable").index[0]
    why = f"failed its check ({df.loc[i, 'check_reason']})" if not ok[i] else f"passed; highest residual ratio {key.loc[i, 'ratio']:.2f}"
    return str(df.loc[i, "frame"]), why


def plot_accuracy(accuracy_csv: str | os.PathLike, out_png: str | os.PathLike) -> str:
    """Mean and largest vertex error per frame against the ground truth.

    Returns
    -------
    str
        Caption.

    Raises
    ------
    ValueError
        When the file is missing or has none of the error columns.
    """
    p = Path(accuracy_csv)
    if not p.is_file():
        raise ValueError(f"accuracy file {p} does not exist; it is written by the evaluate stage when the dataset has ground truth")
    df = pd.read_csv(p, dtype={"frame": str})
    groups = [(g, f"{g}_mean", f"{g}_max") for g in ("track", "transplant") if f"{g}_mean" in df]
    if not groups:
        raise ValueError(f"accuracy file {p} has no track_mean or transplant_mean column")
    frames = list(df["frame"])
    x = np.arange(len(frames))
    plt, fig, axes = _figure(len(groups))
    for ax, (g, mean, worst) in zip(axes, groups):
        ax.plot(x, 100 * df[mean], marker=".", ms=3, lw=1, label="mean")
        ax.plot(x, 100 * df[worst], lw=1, alpha=0.7, label="largest")
        ax.set_ylabel(f"{g} error\n(% of diagonal)")
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
    _xticks(axes[-1], frames)
    _save(plt, fig, out_png)
    parts = [f"{g}: mean over frames {100 * df[m].mean():.3f}%, worst frame {100 * df[m].max():.3f}%" for g, m, _ in groups]
    return (
        "Error per frame against the ground truth, as a percentage of the bounding-box diagonal: tracking is the distance of the tracked "
        "vertices to the true source surface, transplant the distance of each target vertex to its true position. " + "; ".join(parts) + "."
    )


def write_plots(metrics_dir: str | os.PathLike, out_dir: str | os.PathLike, n_vertices: int | None = None,
                check: dict | None = None) -> dict:
    """Write every plot the metrics allow, record their captions (``captions.json``) and return {file name: caption}.

    ``check``: the run's tracking-check thresholds (:func:`plot_check`).
    """
    from .gallery import record_caption

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    captions = {"seconds.png": plot_seconds(metrics_dir, out / "seconds.png")}
    if read_stage_metrics(metrics_dir, "track") is not None:
        captions["tracking.png"] = plot_tracking(metrics_dir, out / "tracking.png", n_vertices)
        caption = plot_check(metrics_dir, out / "check.png", check)
        if caption:
            captions["check.png"] = caption
    acc = Path(metrics_dir) / "accuracy.csv"
    if acc.is_file():
        captions["accuracy.png"] = plot_accuracy(acc, out / "accuracy.png")
    for name, text in captions.items():
        record_caption(out / name, text)
    return captions
