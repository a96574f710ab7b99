"""Table 1 of the paper from the workflow's benchmark TSVs and metrics.

Every job writes a Snakemake ``benchmark:`` TSV under
``benchmarks/{dataset}/{stage}/``; per-frame stages also write metrics CSVs
under ``results/{dataset}/metrics/{stage}/``. This module sums them into the
rows of Süßmuth et al. 2010, Table 1 (times in seconds, with minutes in
brackets as the paper quotes them), plus rows for the parts of t_anirec and
the workflow's wall time. A stage without benchmark files reads
``not built``; ``t_anirec`` of an ``animation:`` dataset reads
``n/a (animation given)``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

NOT_BUILT = "not built"
ANIMATION_GIVEN = "n/a (animation given)"

#: Table rows: (label, stages whose job seconds are summed). The first eight
#: are the paper's rows; the rest break t_anirec down and add totals.
TIME_ROWS = {
    "t_anirec": ("hrbf", "template", "track"),
    "t_reg": ("hrbf_target", "register"),
    "t_retarget": ("retarget",),
    "t_transplant": ("bind", "transplant"),
    "t_hrbf": ("hrbf",),
    "t_template": ("template",),
    "t_track": ("track",),
    "t_hrbf_target": ("hrbf_target",),
    "t_bind": ("bind",),
    "t_demo_data": ("demo",),
}
PAPER_ROWS = ["# frames", "input pts", "t_anirec", "# vert_source", "# vert_target", "t_reg", "t_retarget", "t_transplant"]
EXTRA_ROWS = ["t_hrbf", "t_template", "t_track", "t_hrbf_target", "t_bind", "t_demo_data", "total job time", "workflow wall time",
              "frames failing the check"]
#: Failed frames named in the "frames failing the check" row; more are counted.
_FAILED_LISTED = 10


def read_benchmarks(bench_dir: str | Path | list) -> pd.DataFrame:
    """Benchmark TSVs as one frame.

    Parameters
    ----------
    bench_dir : path-like or list of path-like
        A directory (every ``*/*.tsv`` below it) or the list of files (the
        workflow passes exactly its current jobs' files). A file's stage is
        the name of its directory.

    Returns
    -------
    DataFrame
        Columns ``stage``, ``job``, ``s`` (wall seconds), ``end`` (file
        modification time, the job's end, in seconds since the epoch).
    """
    rows = []
    for tsv in _files(bench_dir, "*/*.tsv"):
        df = pd.read_csv(tsv, sep="\t")
        if "s" not in df.columns or df.empty:
            raise ValueError(f"benchmark file {tsv} has no 's' column; delete it and rerun the job")
        rows.append({"stage": tsv.parent.name, "job": tsv.stem, "s": float(df["s"].iloc[-1]), "end": tsv.stat().st_mtime})
    return pd.DataFrame(rows, columns=["stage", "job", "s", "end"])


def _fmt_seconds(s: float) -> str:
    return f"{s:.1f} s ({s / 60:.2f} min)" if s >= 60 else f"{s:.2f} s"


def _fmt_count(n: float) -> str:
    n = float(n)
    if n >= 1e6:
        return f"{n / 1e6:.2f}M ({int(n)})"
    if n >= 1e4:
        return f"{n / 1e3:.1f}K ({int(n)})"
    return str(int(n))


def _files(where, glob: str) -> list[Path]:
    if isinstance(where, (list, tuple)):
        return [Path(f) for f in where]
    return sorted(Path(where).glob(glob))


def _read_metrics(metrics, stage: str) -> pd.DataFrame:
    """Per-frame metrics of ``stage``: from ``metrics/{stage}/*.csv`` of a directory, or the given files' ones."""
    if isinstance(metrics, (list, tuple)):
        files = [Path(f) for f in metrics if Path(f).parent.name == stage]
    else:
        files = sorted((Path(metrics) / stage).glob("*.csv"))
    if not files:
        return pd.DataFrame()
    return pd.concat([pd.read_csv(f, dtype={"frame": str}) for f in files], ignore_index=True)


def passed_check(track: pd.DataFrame) -> pd.Series:
    """The tracking metrics' ``check_ok`` column as booleans (written as True/False, read back as either)."""
    return track["check_ok"].astype(str).str.lower().isin(["true", "1"])


def _failed_frames(track: pd.DataFrame, kind: str) -> str:
    """The Table 1 entry of the tracking check: ``0``, or the count and the first failed frames' names."""
    if kind == "animation":
        return "n/a"
    if "check_ok" not in track:
        return NOT_BUILT
    ok = passed_check(track)
    failed = list(track.loc[~ok, "frame"].astype(str))
    if not failed:
        return "0"
    names = ", ".join(failed[:_FAILED_LISTED]) + (", ..." if len(failed) > _FAILED_LISTED else "")
    return f"{len(failed)}: {names}"


def dataset_column(
    results_dir: str | Path,
    bench_dir: str | Path,
    *,
    kind: str,
    n_vert_source: int | None,
    n_vert_target: int | None,
    metrics_files: list | None = None,
    n_frames: int | None = None,
    totals_from: list | None = None,
) -> tuple[dict, dict]:
    """One dataset's Table 1 column.

    Parameters
    ----------
    results_dir : path-like
        ``results/{dataset}``; its ``metrics/`` and ``track/`` are read unless
        ``metrics_files`` and ``n_frames`` are given.
    bench_dir : path-like or list of path-like
        See :func:`read_benchmarks`.
    kind : {'scans', 'animation', 'demo'}
    n_vert_source, n_vert_target : int or None
    metrics_files : list of path-like, optional
        Exactly the metrics CSVs to read (``.../metrics/{stage}/{chunk}.csv``).
    n_frames : int, optional
        The number of frames (else the tracked frames found are counted).
    totals_from : list of path-like, optional
        Benchmark TSVs of the ``total job time`` and ``workflow wall time``
        rows (default: ``bench_dir``'s). With several targets, every job of
        the dataset: the column's own files are the reconstruction's and
        its target's.

    Returns
    -------
    (values, seconds) : (dict, dict)
        Display strings per row, and the numeric seconds of the time rows
        (NaN where not built).
    """
    results_dir = Path(results_dir)
    bench_dir = bench_dir if isinstance(bench_dir, (list, tuple)) else Path(bench_dir)
    bm = read_benchmarks(bench_dir)
    per_stage = bm.groupby("stage")["s"].sum().to_dict() if len(bm) else {}
    values, seconds = {}, {}
    if n_frames is None:
        n_frames = len(sorted((results_dir / "track").glob("*.ply")))
    values["# frames"] = str(n_frames) if n_frames else NOT_BUILT
    metrics = results_dir / "metrics" if metrics_files is None else list(metrics_files)
    hrbf_metrics = _read_metrics(metrics, "hrbf")
    if kind == "animation":
        values["input pts"] = "n/a"
    elif "n_points" in hrbf_metrics:
        values["input pts"] = _fmt_count(hrbf_metrics["n_points"].sum())
    else:
        values["input pts"] = NOT_BUILT
    values["frames failing the check"] = _failed_frames(_read_metrics(metrics, "track"), kind)
    values["# vert_source"] = _fmt_count(n_vert_source) if n_vert_source else NOT_BUILT
    values["# vert_target"] = _fmt_count(n_vert_target) if n_vert_target else NOT_BUILT
    for row, stages in TIME_ROWS.items():
        if kind == "animation" and row in ("t_anirec", "t_hrbf", "t_template", "t_track"):
            values[row], seconds[row] = ANIMATION_GIVEN, np.nan
            continue
        if kind != "demo" and row == "t_demo_data":
            values[row], seconds[row] = "n/a", np.nan
            continue
        if all(st in per_stage for st in stages):
            s = float(sum(per_stage[st] for st in stages))
            values[row], seconds[row] = _fmt_seconds(s), s
        else:
            values[row], seconds[row] = NOT_BUILT, np.nan
    tm = bm if totals_from is None else read_benchmarks(list(totals_from))
    if len(tm):
        total = float(tm["s"].sum())
        wall = float(tm["end"].max() - (tm["end"] - tm["s"]).min())
        values["total job time"], seconds["total job time"] = _fmt_seconds(total), total
        values["workflow wall time"], seconds["workflow wall time"] = _fmt_seconds(wall), wall
    else:
        for row in ("total job time", "workflow wall time"):
            values[row], seconds[row] = NOT_BUILT, np.nan
    return values, seconds


def table1(columns: dict[str, tuple[dict, dict]]) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Assemble display and numeric tables (rows as in the paper, one column per dataset)."""
    rows = PAPER_ROWS + EXTRA_ROWS
    display = pd.DataFrame({name: [vals.get(r, NOT_BUILT) for r in rows] for name, (vals, _) in columns.items()}, index=rows)
    numeric = pd.DataFrame({name: [secs.get(r, np.nan) for r in rows] for name, (_, secs) in columns.items()}, index=rows)
    display.index.name = numeric.index.name = "data set"
    return display, numeric


def to_markdown(display: pd.DataFrame, title: str = "Table 1", *, shared_note: bool = False) -> str:
    """A GitHub-flavoured markdown table (no optional dependencies).

    With ``shared_note`` (one column per target of one dataset), the note
    says which rows the targets share.
    """
    cols = list(display.columns)
    lines = [f"## {title}", "", "| data set | " + " | ".join(cols) + " |", "|---|" + "---|" * len(cols)]
    for row, vals in display.iterrows():
        lines.append(f"| {row} | " + " | ".join(str(v) for v in vals) + " |")
        if row == PAPER_ROWS[-1]:
            lines.append("| *parts and totals* |" + " |" * len(cols))
    lines += ["", "Times are sums of the jobs' wall-clock seconds (Snakemake benchmark files); "
              "t_anirec = t_hrbf + t_template + t_track, t_reg includes the target's HRBF fit, "
              "t_transplant includes the binding. Workflow wall time runs from the first job's start "
              "to the last job's end."]
    if shared_note:
        lines += ["", "One column per target. The reconstruction ran once: # frames, input pts, t_anirec, "
                  "# vert_source and their parts are the same run in every column, and total job time and workflow "
                  "wall time cover every job of the data set. t_reg, t_retarget, t_transplant, # vert_target and their "
                  "parts are the target's own."]
    return "\n".join(lines + [""])


def frame_timings(results_dir: str | Path, metrics_files: list | None = None) -> pd.DataFrame:
    """Per-frame seconds of the per-frame stages, one row per frame.

    Read from ``results_dir/metrics/{stage}/*.csv``, or from exactly
    ``metrics_files`` when given.
    """
    metrics = Path(results_dir) / "metrics" if metrics_files is None else list(metrics_files)
    out = None
    for stage in ("hrbf", "track", "retarget", "transplant"):
        df = _read_metrics(metrics, stage)
        if df.empty or "frame" not in df or "seconds" not in df:
            continue
        df = df[["frame", "seconds"]].rename(columns={"seconds": f"t_{stage}"})
        df["frame"] = df["frame"].astype(str)
        out = df if out is None else out.merge(df, on="frame", how="outer")
    if out is None:
        return pd.DataFrame(columns=["frame"])
    from .io import natural_key

    return out.sort_values("frame", key=lambda c: c.map(natural_key)).reset_index(drop=True)


ACCURACY_ROWS = {
    "track_mean": "tracking: mean vertex-to-true-surface distance, mean over frames (source diagonal)",
    "track_worst_frame": "tracking: worst frame's mean distance",
    "track_drift": "tracking: last 10 frames / first 10 frames",
    "register_corr_mean": "registration: mean correspondence error (target diagonal)",
    "register_corr_p95": "registration: 95th percentile correspondence error",
    "register_surface_mean": "registration: mean distance to the target surface",
    "transplant_mean": "transplant: mean vertex error against the target's true animation (target diagonal)",
    "transplant_worst_frame": "transplant: worst frame's mean vertex error",
    "transplant_drift": "transplant: last 10 frames / first 10 frames",
}


def accuracy_markdown(summary: dict, column: str | None = None) -> str:
    """The accuracy summary of :func:`transplant.evaluate.evaluate_demo` as a markdown table (of target ``column``)."""
    title = "Accuracy against ground truth" + (f": {column}" if column else "")
    lines = ["", f"## {title}", "", "| measure | value |", "|---|---|"]
    for key, label in ACCURACY_ROWS.items():
        if key in summary:
            v = summary[key]
            lines.append(f"| {label} | {v:.3f} |" if key.endswith("drift") else f"| {label} | {100 * v:.3f} % |")
    return "\n".join(lines) + "\n"
