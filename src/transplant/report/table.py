"""The workflow's report: Table 1 of the paper from the benchmark TSVs and metrics, and the pictures.

Every job writes a Snakemake ``benchmark:`` TSV under
``benchmarks/{dataset}/{stage}/``; per-frame stages also write metrics CSVs
under ``results/{dataset}/metrics/{stage}/``. This module sums them into the
rows of Süßmuth et al. 2010, Table 1 (times in seconds, with minutes in
brackets as the paper quotes them), plus rows for the parts of t_anirec and
the workflow's wall time. A stage without benchmark files reads
``not built``; ``t_anirec`` of an ``animation:`` dataset reads
``n/a (animation given)``. :func:`write_table1` writes the table (markdown
and CSV) and the per-frame timings; :func:`write_figures` the strips, plots,
viewer and captioned picture page (:mod:`transplant.report.render`, :mod:`transplant.report.plots`,
:mod:`transplant.export.viewer`, :mod:`transplant.report.gallery`), and :func:`self_contained`
any of those pages as one HTML file for Snakemake's report.
"""

from __future__ import annotations

import json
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
    from ..io.meshio import natural_key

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
    """The accuracy summary of :func:`transplant.report.evaluate.evaluate_demo` as a markdown table (of target ``column``)."""
    title = "Accuracy against ground truth" + (f": {column}" if column else "")
    lines = ["", f"## {title}", "", "| measure | value |", "|---|---|"]
    for key, label in ACCURACY_ROWS.items():
        if key in summary:
            v = summary[key]
            lines.append(f"| {label} | {v:.3f} |" if key.endswith("drift") else f"| {label} | {100 * v:.3f} % |")
    return "\n".join(lines) + "\n"


def write_table1(
    dataset: str,
    columns: dict,
    *,
    results: str | Path | None = None,
    benchmarks: list | None = None,
    metrics: list | None = None,
    kind: str = "scans",
    source_mesh: str | None = None,
    n_frames: int | None = None,
    warnings: list | tuple = (),
    out_dir: str | Path | None = None,
    out_md: str | Path | None = None,
    out_csv: str | Path | None = None,
    out_frames: str | Path | None = None,
) -> str:
    """Write Table 1 of ``dataset`` (markdown, CSV) and its per-frame timings; return the markdown.

    The 13 parameters are the table's inputs (the per-target files, the
    source's benchmarks and metrics, what the dataset is) and its four
    output paths, each a file of the workflow's rule: every one is optional
    but ``dataset`` and ``columns``, and a record of them would only move the
    same list into a second place.

    Parameters
    ----------
    dataset : str
        Dataset name (the table's title; ``results/{dataset}`` and
        ``benchmarks/{dataset}`` are the defaults of ``results`` and ``benchmarks``).
    columns : dict
        ``{target: {mesh, benchmarks, metrics, accuracy}}``, one column per
        target, each with that target's files; ``{None: {mesh, accuracy}}``
        for a single column from ``benchmarks`` and ``metrics`` alone.
    results : path, optional
        ``results/{dataset}``.
    benchmarks : list of path, optional
        Benchmark TSVs of the reconstruction, shared by every column (a
        single folder is read whole); default every one below
        ``benchmarks/{dataset}``.
    metrics : list of path, optional
        Per-frame metrics CSVs of the reconstruction (default: every one below
        ``results/{dataset}/metrics``).
    kind : {'scans', 'animation', 'demo'}
        The dataset's kind.
    source_mesh : path, optional
        The template, for ``# vert_source``.
    n_frames : int, optional
        Number of frames (default: the tracked frames found).
    warnings : list of str
        Listed under the table.
    out_dir : path, optional
        Folder of ``table1.md``, ``table1.csv`` and ``frame_timings.csv``
        (default ``results/report``); ``out_md``, ``out_csv`` and
        ``out_frames`` name the files one by one.

    Returns
    -------
    str
        The markdown written.
    """
    from ..io.meshio import atomic_path, read_mesh

    results = Path(results or f"results/{dataset}")
    # the workflow passes exactly its current jobs' files; without them the folders are read
    bench = benchmarks or [str(Path(f"benchmarks/{dataset}"))]
    bench = bench if len(bench) > 1 or Path(bench[0]).suffix == ".tsv" else bench[0]
    n_src = len(read_mesh(source_mesh).V) if source_mesh and Path(source_mesh).exists() else None
    several = len(columns) > 1
    table, accuracy, metrics_of = {}, {}, {}
    if None not in columns:
        shared = list(bench) if isinstance(bench, list) else []
        every = shared + [f for c in columns.values() for f in c.get("benchmarks", [])]
    for target, c in columns.items():
        name = dataset if not several else f"{dataset}/{target}"
        mesh = c["mesh"]
        n_tgt = len(read_mesh(mesh).V) if mesh and Path(mesh).exists() else None
        if target is None:
            b, m, totals = bench, metrics, None
        else:
            b = shared + list(c.get("benchmarks", []))
            m = list(metrics or []) + list(c.get("metrics", []))
            totals = every
        table[name] = dataset_column(results, b, kind=kind, n_vert_source=n_src, n_vert_target=n_tgt,
                                     metrics_files=m, n_frames=n_frames, totals_from=totals)
        metrics_of[target] = m
        if c.get("accuracy") and Path(c["accuracy"]).exists():
            accuracy[name] = json.loads(Path(c["accuracy"]).read_text())
    display, numeric = table1(table)
    out = Path(out_dir or results / "report")
    text = to_markdown(display, f"Table 1: {dataset}", shared_note=several)
    for name, summary in accuracy.items():
        text += accuracy_markdown(summary, name if several else None)
    if warnings:
        text += "\n## Warnings\n\n" + "".join(f"- {w}\n" for w in warnings)
    with atomic_path(out_md or out / "table1.md") as tmp:
        Path(tmp).write_text(text)
    csv = display.copy()
    for name in table:
        csv[f"{name} [s]"] = numeric[name]
    with atomic_path(out_csv or out / "table1.csv") as tmp:
        csv.to_csv(tmp)
    with atomic_path(out_frames or out / "frame_timings.csv") as tmp:
        timings = None
        for target, m in metrics_of.items():
            df = frame_timings(results, metrics_files=m)
            if several and target is not None:
                # the reconstruction's columns once, each target's under its name
                df = df.rename(columns={c: f"{c}[{target}]" for c in ("t_retarget", "t_transplant") if c in df})
            timings = df if timings is None else timings.merge(df.drop(columns=[c for c in ("t_hrbf", "t_track") if c in df]), on="frame", how="outer")
        timings.to_csv(tmp, index=False)
    return text


# --- the report's pictures --------------------------------------------------------------


def figure_spec(text: str) -> dict:
    """The report pictures' description (JSON ``text``, written by the workflow's ``report_figures`` rule).

    Raises
    ------
    ValueError
        ``text`` is not JSON, or lacks ``frames``, ``source`` or ``targets``.
    """
    try:
        spec = json.loads(text)
    except ValueError as exc:
        raise ValueError(f"--spec is not JSON ({exc}); the workflow's report_figures rule writes it") from None
    missing = [k for k in ("frames", "source", "targets") if k not in spec]
    if missing:
        raise ValueError(f"--spec has no {', '.join(map(repr, missing))}; give frames, source ({{frame: mesh}}) and targets")
    return spec


def write_figures(spec: dict, figures: str | Path, viewer: str | Path, gallery: str | Path) -> list[Path]:
    """The report's pictures: strips, per-frame plots, the side-by-side viewer and the captioned page.

    Parameters
    ----------
    spec : dict
        From :func:`figure_spec`: ``dataset``, ``frames`` (those shown),
        ``scans`` and ``source`` (``{frame: file}``), ``source_label``,
        ``template``, ``metrics`` (folder), ``check``, ``check_frames``,
        ``source_glb``, ``fps``, ``up_axis`` and ``targets``
        (``{name: {frames, truth, metrics, glb}}``).
    figures : path
        Folder of the strips and plots.
    viewer : path
        Folder of the viewer page (``index.html``; a page saying why there is
        no viewer when the exports have no glb or three.js is missing).
    gallery : path
        The captioned picture page (HTML).

    Returns
    -------
    list of Path
        The images on the picture page.
    """
    import html
    import logging
    import time

    from .gallery import write_gallery
    from ..io.meshio import atomic_path, read_mesh
    from .plots import worst_checked_frame, write_plots
    from .render import Row, render_scan_distance, render_strip
    from ..export.viewer import Model, find_three, write_viewer

    log = logging.getLogger("transplant")
    frames = spec["frames"]
    figures = Path(figures)
    figures.mkdir(parents=True, exist_ok=True)
    up = spec.get("up_axis", "Y")
    images = []
    t = time.perf_counter()
    # the source: scans (where there are) and the reconstructed (or given) animation, in its own frame
    rows = ([Row("scans", "points", spec["scans"])] if spec.get("scans") else []) + [Row(spec.get("source_label", "source"), "mesh", spec["source"])]
    images.append(figures / "strip-source.png")
    render_strip(rows, frames, images[-1], up_axis=up, title="source")
    # every target in its own frame: its transplanted frames and, with ground truth, their error
    for name, tgt in spec["targets"].items():
        rows = [Row(name, "mesh", tgt["frames"])]
        if tgt.get("truth"):
            rows.append(Row(f"{name} error", "error", tgt["frames"], tgt["truth"]))
        images.append(figures / f"strip-{name}.png")
        render_strip(rows, frames, images[-1], up_axis=up, title=f"target {name}")
    log.info("strips rendered in %.2f s", time.perf_counter() - t)
    # per-frame plots: the reconstruction's (hrbf, track) once, each target's (retarget, transplant, accuracy)
    n_template = len(read_mesh(spec["template"]).V) if spec.get("template") else None
    groups = ([("reconstruction", spec["metrics"])] if spec.get("metrics") else []) + [(n, t["metrics"]) for n, t in spec["targets"].items()]
    for name, metrics in groups:
        caps = write_plots(metrics, figures / "plots" / name, n_template, spec.get("check"))
        images += [figures / "plots" / name / f for f in caps]
    worst = worst_checked_frame(spec["metrics"]) if spec.get("metrics") and spec.get("check_frames") else None
    if worst:
        frame, why = worst
        images.append(figures / "plots" / "reconstruction" / "check-frame.png")
        render_scan_distance(spec["check_frames"][frame]["mesh"], spec["check_frames"][frame]["hrbf"], images[-1],
                             title=f"frame {frame}, the tracking check's worst: {why}", up_axis=up)
    # the viewer: the source and every target side by side, playing the exported glbs
    viewer = Path(viewer)
    glbs = [("source", spec.get("source_glb"), "the reconstructed source animation")] + [
        (n, t.get("glb"), f"the animation transplanted onto target {n}") for n, t in spec["targets"].items()
    ]
    links, missing = [], None
    if not all(g for _, g, _ in glbs):
        missing = "the export formats do not include glb (config export.formats)"
    else:
        try:
            find_three()
        except ValueError as exc:  # three.js is installed by set-up (make setup); the rest of the report does not need it
            missing = str(exc)
    if missing is None:
        page = write_viewer([Model(n, g, c) for n, g, c in glbs], viewer, fps=spec.get("fps", 25.0),
                            title=f"transplant: {spec.get('dataset', '')} source and targets")
        links.append(("viewer", str(page), "the source and every target playing side by side (the exported animation.glb files, "
                      "three.js; drag to orbit); it works offline, opened from disk"))
    else:
        viewer.mkdir(parents=True, exist_ok=True)
        with atomic_path(viewer / "index.html") as tmp:
            Path(tmp).write_text(f"<!doctype html><p>No viewer: {html.escape(missing)}.</p>\n")
        log.warning("no viewer page: %s", missing)
    write_gallery(gallery, images, links, title=f"transplant report: {spec.get('dataset', '')}")
    return images


def self_contained(page: str | Path, out: str | Path) -> Path:
    """Write ``page`` as one file: its local scripts inlined and its images as data URIs.

    Snakemake's HTML report embeds single files only; the viewer directory
    (page, ``models.js``, ``vendor/``) and the picture page (page and PNGs)
    become one HTML file each this way. Links stay as they are.

    Parameters
    ----------
    page : path
        An HTML page whose ``<script src>`` and ``<img src>`` (PNG) name files
        beside it.
    out : path
        The single file to write.

    Returns
    -------
    Path
        ``out``.

    Raises
    ------
    ValueError
        A script or image the page names is not beside it.
    """
    import base64
    import re

    from ..io.meshio import atomic_path

    page = Path(page)
    text = page.read_text()

    def script(m):
        src = page.parent / m.group(2)
        if not src.is_file():
            raise ValueError(f"{page} loads {m.group(2)}, which is not beside it; write the page's files first")
        return "<script>" + src.read_text().replace("</script", "<\\/script") + "</script>"

    def image(m):
        src = page.parent / m.group(2)
        if not src.is_file():
            raise ValueError(f"{page} shows {m.group(2)}, which is not beside it; write the image first")
        return f"<img src={m.group(1)}data:image/png;base64," + base64.b64encode(src.read_bytes()).decode("ascii") + m.group(1)

    text = re.sub(r"<script src=([\"'])([^\"']+)\1></script>", script, text)
    text = re.sub(r"<img src=([\"'])([^\"':]+\.png)\1", image, text)
    with atomic_path(out) as tmp:
        Path(tmp).write_text(text)
    return Path(out)
